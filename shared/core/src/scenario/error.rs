//! A scenario's errors and where they are: [`ScenarioError`], its [`Issue`]s, and the
//! line and column of a key path in the file's text.

use super::*;

/// A 1-based line and column (in characters) of a scenario file.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Location {
    /// Line, from 1.
    pub line: usize,
    /// Column in characters, from 1.
    pub column: usize,
}

impl Location {
    /// The line and column of byte `offset` of `text` (clamped to the text's end).
    pub fn from_offset(text: &str, offset: usize) -> Location {
        let mut end = offset.min(text.len());
        while !text.is_char_boundary(end) {
            end -= 1;
        }
        let before = &text[..end];
        let line = before.matches('\n').count() + 1;
        let line_start = before.rfind('\n').map_or(0, |i| i + 1);
        let column = before[line_start..].chars().count() + 1;
        Location { line, column }
    }
}

/// What kind of problem a [`ScenarioError`] reports.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ErrorKind {
    /// The file could not be read.
    Io,
    /// The TOML is malformed, a value has the wrong type, a required key is missing or a key is
    /// unknown.
    Syntax,
    /// The file is well-formed TOML of the right shape, but a value is out of range or the
    /// scenario is unsafe to start (design 3.1).
    Invalid,
}

/// One problem of a scenario file.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Issue {
    /// Where in the file, when known.
    pub location: Option<Location>,
    /// What is wrong: names the field and the value.
    pub message: String,
}

/// Why a scenario file was rejected. Displays one line per problem, each
/// `FILE:LINE:COLUMN: message` (or `FILE: message` when the place is unknown).
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct ScenarioError {
    /// The file, as given by the caller.
    pub file: String,
    /// The kind of the problems.
    pub kind: ErrorKind,
    /// The problems, at least one, in file order as far as it is known.
    pub issues: Vec<Issue>,
}

impl ScenarioError {
    pub(super) fn single(
        file: &str,
        kind: ErrorKind,
        location: Option<Location>,
        message: String,
    ) -> Self {
        ScenarioError {
            file: file.to_string(),
            kind,
            issues: vec![Issue { location, message }],
        }
    }
}

impl std::fmt::Display for ScenarioError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        for (i, issue) in self.issues.iter().take(MAX_LISTED_ISSUES).enumerate() {
            if i > 0 {
                writeln!(f)?;
            }
            match issue.location {
                Some(l) => write!(
                    f,
                    "{}:{}:{}: {}",
                    self.file, l.line, l.column, issue.message
                )?,
                None => write!(f, "{}: {}", self.file, issue.message)?,
            }
        }
        if self.issues.len() > MAX_LISTED_ISSUES {
            write!(
                f,
                "\n{}: and {} more problems",
                self.file,
                self.issues.len() - MAX_LISTED_ISSUES
            )?;
        }
        Ok(())
    }
}

impl std::error::Error for ScenarioError {}

/// One step of a path into the TOML document.
#[derive(Clone, Copy, Debug)]
pub(super) enum Seg<'a> {
    Key(&'a str),
    Index(usize),
}

pub(super) use Seg::{Index as I, Key as K};

/// Finds places in the file from key paths, by a second, span-keeping parse of the text.
pub(super) struct Locator<'t> {
    pub(super) text: &'t str,
    pub(super) doc: Option<toml::Spanned<toml::de::DeTable<'t>>>,
}

impl<'t> Locator<'t> {
    pub(super) fn new(text: &'t str) -> Self {
        Locator {
            text,
            doc: toml::de::DeTable::parse(text).ok(),
        }
    }

    /// No file: every place is unknown.
    pub(super) fn none() -> Self {
        Locator {
            text: "",
            doc: None,
        }
    }

    /// The place of the deepest part of `path` present in the file (the key itself when that
    /// part is a key, the element when it is an index), and whether all of `path` is present.
    pub(super) fn walk(&self, path: &[Seg<'_>]) -> (Option<Location>, bool) {
        let Some(doc) = self.doc.as_ref() else {
            return (None, false);
        };
        let mut table: Option<&toml::de::DeTable<'t>> = Some(doc.get_ref());
        let mut value: Option<&toml::de::DeValue<'t>> = None;
        let mut best: Option<usize> = None;
        let mut complete = true;
        for seg in path {
            let found = match *seg {
                Seg::Key(k) => table
                    .and_then(|t| t.get_key_value(k))
                    .map(|(key, v)| (key.span().start, v.get_ref())),
                Seg::Index(i) => value
                    .and_then(|v| v.as_array())
                    .and_then(|a| a.get(i))
                    .map(|item| (item.span().start, item.get_ref())),
            };
            let Some((start, v)) = found else {
                complete = false;
                break;
            };
            best = Some(start);
            table = v.as_table();
            value = Some(v);
        }
        (best.map(|o| Location::from_offset(self.text, o)), complete)
    }

    /// The place of the deepest part of `path` present in the file.
    pub(super) fn find(&self, path: &[Seg<'_>]) -> Option<Location> {
        self.walk(path).0
    }

    /// The place of the first of `paths` written in full in the file, else the place of the
    /// first path's deepest present part.
    pub(super) fn find_any(&self, paths: &[&[Seg<'_>]]) -> Option<Location> {
        paths
            .iter()
            .find_map(|p| match self.walk(p) {
                (Some(l), true) => Some(l),
                _ => None,
            })
            .or_else(|| paths.first().and_then(|p| self.find(p)))
    }

    /// What the byte `offset` of the file falls on: a key of a table or a value, with the
    /// path of tables leading to it (an element `k` of an array of tables as `obstacle k`,
    /// 1-based).
    pub(super) fn context_at(&self, offset: usize) -> Option<Context> {
        fn walk(
            table: &toml::de::DeTable<'_>,
            offset: usize,
            prefix: &mut Vec<String>,
        ) -> Option<Context> {
            for (k, v) in table.iter() {
                let name = k.get_ref().to_string();
                if k.span().contains(&offset) {
                    return Some(Context::Key {
                        table: prefix.clone(),
                    });
                }
                let inner = match v.get_ref() {
                    toml::de::DeValue::Table(t) => {
                        prefix.push(name.clone());
                        let r = walk(t, offset, prefix);
                        prefix.pop();
                        r
                    }
                    toml::de::DeValue::Array(a) => a.iter().enumerate().find_map(|(i, item)| {
                        let t = item.get_ref().as_table()?;
                        prefix.push(format!("{name} {}", i + 1));
                        let r = walk(t, offset, prefix);
                        prefix.pop();
                        r
                    }),
                    _ => None,
                };
                if inner.is_some() {
                    return inner;
                }
                if v.span().contains(&offset) && !v.get_ref().is_table() {
                    let mut path = prefix.clone();
                    path.push(name);
                    return Some(Context::Value { path });
                }
            }
            None
        }
        walk(self.doc.as_ref()?.get_ref(), offset, &mut Vec::new())
    }
}

/// See [`Locator::context_at`].
pub(super) enum Context {
    /// On a key of the table at this path (empty: the top level).
    Key { table: Vec<String> },
    /// On the value of this key path.
    Value { path: Vec<String> },
}

/// A number as written in messages: plain decimals in the everyday range, exponent notation
/// outside it (`1e308`, not 309 digits).
pub(super) fn fmt_num(x: f64) -> String {
    if x == 0.0 || !x.is_finite() || (1e-5..1e16).contains(&x.abs()) {
        format!("{x}")
    } else {
        format!("{x:e}")
    }
}

pub(super) fn fmt_point(p: [f64; 2]) -> String {
    format!("({}, {})", fmt_num(p[0]), fmt_num(p[1]))
}
