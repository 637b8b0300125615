//! Process-graph files (`launch/graphs/*.toml`): role -> command, arguments, restart policy.
//! See `launch/graphs/default.toml` for the format.

use serde::Deserialize;
use std::path::{Path, PathBuf};
use stem_core::scenario::{MAX_DRONES, Scenario};

/// The default graph, built in (the same text as `launch/graphs/default.toml`).
pub const DEFAULT_GRAPH: &str = include_str!("../graphs/default.toml");

/// What the launcher does when a process dies before the run ends.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Policy {
    /// The run is aborted.
    Never,
    /// Started again, with backoff, at most `max` times.
    OnFailure,
}

/// A restart policy.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Restart {
    /// What to do.
    pub policy: Policy,
    /// Most restarts over the run.
    #[serde(default = "default_max")]
    pub max: u32,
    /// Wait before the first restart, ms (doubled each time).
    #[serde(default = "default_backoff")]
    pub backoff_ms: u64,
}

fn default_max() -> u32 {
    3
}
fn default_backoff() -> u64 {
    100
}

impl Default for Restart {
    fn default() -> Self {
        Self {
            policy: Policy::Never,
            max: 0,
            backoff_ms: default_backoff(),
        }
    }
}

/// When a process entry applies.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum When {
    /// Only when the ground station carries a LiDAR.
    GsLidar,
}

/// Expansion of a process entry.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Per {
    /// One process per drone.
    Drone,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct Defaults {
    #[serde(default)]
    restart: Option<Restart>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct Entry {
    role: String,
    command: String,
    #[serde(default)]
    args: Vec<String>,
    #[serde(default)]
    per: Option<Per>,
    #[serde(default)]
    when: Option<When>,
    #[serde(default)]
    restart: Option<Restart>,
    /// The host (computer) the process runs on, in a multi-host graph (may name {drone}).
    #[serde(default)]
    host: Option<String>,
}

/// A host of a multi-host graph: how its bridge reaches the others over Zenoh (used by
/// `stem launch --host NAME`; on one machine the launcher joins every host on loopback).
#[derive(Clone, Debug, Default, PartialEq, Eq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct HostSpec {
    /// Host name (may name {drone}: one host per drone).
    pub name: String,
    /// Zenoh endpoints its bridge listens on (`tcp/0.0.0.0:7447`).
    #[serde(default)]
    pub listen: Vec<String>,
    /// Zenoh endpoints its bridge connects to (`tcp/192.168.1.10:7447`).
    #[serde(default)]
    pub connect: Vec<String>,
    /// A Zenoh configuration file (JSON5) for its bridge.
    #[serde(default)]
    pub zenoh_config: Option<String>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct GraphFile {
    #[serde(default)]
    defaults: Option<Defaults>,
    #[serde(default)]
    process: Vec<Entry>,
    #[serde(default)]
    host: Vec<HostSpec>,
}

/// One process of an expanded graph.
#[derive(Clone, Debug, PartialEq)]
pub struct Process {
    /// Role name (`physics`, `lidar-2`, ...).
    pub role: String,
    /// Program.
    pub command: String,
    /// Arguments, substituted.
    pub args: Vec<String>,
    /// Restart policy.
    pub restart: Restart,
    /// Its host, in a multi-host graph.
    pub host: Option<String>,
}

/// A graph file, parsed and checked, not yet expanded for a scenario.
#[derive(Debug)]
pub struct Graph {
    entries: Vec<Entry>,
    hosts: Vec<HostSpec>,
    /// The restart policy of processes that name none (the bridges' too).
    pub default_restart: Restart,
    /// Where it came from (for messages).
    pub source: String,
}

/// Line and column (1-based) of a byte offset.
fn line_col(text: &str, offset: usize) -> (usize, usize) {
    let before = &text[..offset.min(text.len())];
    let line = before.matches('\n').count() + 1;
    let col = before.rsplit('\n').next().map_or(0, |l| l.chars().count()) + 1;
    (line, col)
}

/// The roles every graph must have (design 3.2); `lidar-N` per drone comes on top.
pub const CORE_ROLES: [&str; 5] = ["physics", "freespace", "mpc", "planner", "supervisor"];

impl Graph {
    /// The built-in default graph.
    pub fn default_graph() -> Result<Self, String> {
        Self::parse(DEFAULT_GRAPH, "launch/graphs/default.toml (built in)")
    }

    /// Reads a graph file.
    pub fn load(path: &Path) -> Result<Self, String> {
        // The same guard as a scenario file: a regular file of at most 1 MiB.
        let text = stem_core::scenario::read_scenario_text(path)
            .map_err(|e| format!("{}: {e}", path.display()))?;
        Self::parse(&text, &path.display().to_string())
    }

    /// Parses a graph text; `source` names it in messages (`FILE:LINE:COL: problem`).
    pub fn parse(text: &str, source: &str) -> Result<Self, String> {
        let file: GraphFile = toml::from_str(text).map_err(|e| {
            let (l, c) = e.span().map_or((1, 1), |s| line_col(text, s.start));
            // One line: the message may quote a multi-line value.
            format!(
                "{source}:{l}:{c}: {}",
                e.message().trim().replace('\n', " ")
            )
        })?;
        let default_restart = file.defaults.and_then(|d| d.restart).unwrap_or_default();
        let locate = |needle: &str| text.find(needle).map_or((1, 1), |o| line_col(text, o));
        let mut seen: Vec<&str> = Vec::new();
        for e in &file.process {
            let (l, c) = locate(&format!("\"{}\"", e.role));
            if e.role.is_empty() || e.command.trim().is_empty() {
                return Err(format!(
                    "{source}:{l}:{c}: a process needs a role and a command"
                ));
            }
            let plain = e.role.replace("{drone}", "");
            if !plain
                .chars()
                .all(|ch| ch.is_ascii_alphanumeric() || ch == '-' || ch == '_')
            {
                return Err(format!(
                    "{source}:{l}:{c}: role `{}`: a role name is ASCII letters, digits, `-` and `_` (and {{drone}}): it names the log file and the ROLE of --swap, --kill and --stall",
                    e.role.escape_debug()
                ));
            }
            if e.when.is_some()
                && (CORE_ROLES.contains(&e.role.as_str()) || e.role == "lidar-{drone}")
            {
                return Err(format!(
                    "{source}:{l}:{c}: role `{}` is part of every run, so it cannot have a `when` condition",
                    e.role
                ));
            }
            if e.per == Some(Per::Drone) && !e.role.contains("{drone}") {
                return Err(format!(
                    "{source}:{l}:{c}: role `{}` is started per drone, so its name must contain {{drone}}",
                    e.role
                ));
            }
            if e.per.is_none() && e.role.contains("{drone}") {
                return Err(format!(
                    "{source}:{l}:{c}: role `{}` names {{drone}} but has no `per = \"drone\"`",
                    e.role
                ));
            }
            if seen.contains(&e.role.as_str()) {
                return Err(format!("{source}:{l}:{c}: role `{}` appears twice", e.role));
            }
            if let Some(h) = &e.host {
                check_host(h).map_err(|m| format!("{source}:{l}:{c}: role `{}`: {m}", e.role))?;
                if h.contains("{drone}") && e.per.is_none() {
                    return Err(format!(
                        "{source}:{l}:{c}: role `{}`: host `{h}` names {{drone}} but the role has no `per = \"drone\"`",
                        e.role
                    ));
                }
            }
            seen.push(&e.role);
            for a in &e.args {
                let mut rest = a.as_str();
                while let Some(i) = rest.find('{') {
                    let Some(j) = rest[i..].find('}') else { break };
                    let name = &rest[i + 1..i + j];
                    if !["scenario", "run", "rate", "drone", "out"].contains(&name) {
                        return Err(format!(
                            "{source}:{l}:{c}: role `{}`: unknown placeholder {{{}}} (expected {{scenario}}, {{run}}, {{rate}}, {{out}} or {{drone}})",
                            e.role,
                            name.escape_debug()
                        ));
                    }
                    if name == "drone" && e.per.is_none() {
                        return Err(format!(
                            "{source}:{l}:{c}: role `{}` passes {{drone}} in its args but has no `per = \"drone\"`",
                            e.role
                        ));
                    }
                    rest = &rest[i + j + 1..];
                }
            }
        }
        // Distinct entries may still expand to one name (`lidar-1` next to `lidar-{drone}`).
        let mut names: Vec<(String, &str)> = Vec::new();
        for e in &file.process {
            let expanded: Vec<String> = match e.per {
                Some(Per::Drone) => (1..=MAX_DRONES)
                    .map(|d| e.role.replace("{drone}", &d.to_string()))
                    .collect(),
                None => vec![e.role.clone()],
            };
            for name in expanded {
                if let Some((_, other)) = names.iter().find(|(n, _)| *n == name) {
                    let (l, c) = locate(&format!("\"{}\"", e.role));
                    return Err(format!(
                        "{source}:{l}:{c}: role `{}` and role `{other}` both name process `{name}` (with up to {MAX_DRONES} drones)",
                        e.role
                    ));
                }
                names.push((name, &e.role));
            }
        }
        for r in CORE_ROLES {
            if !seen.contains(&r) {
                return Err(format!("{source}: the graph has no `{r}` process"));
            }
        }
        if !seen.contains(&"lidar-{drone}") {
            return Err(format!(
                "{source}: the graph has no per-drone `lidar-{{drone}}` process"
            ));
        }
        for h in &file.host {
            let (l, c) = locate(&format!("\"{}\"", h.name));
            check_host(&h.name).map_err(|m| format!("{source}:{l}:{c}: [[host]]: {m}"))?;
        }
        let hosted = file.process.iter().filter(|e| e.host.is_some()).count();
        if hosted > 0 && hosted < file.process.len() {
            let e = file
                .process
                .iter()
                .find(|e| e.host.is_none())
                .map_or("", |e| &e.role);
            return Err(format!(
                "{source}: role `{e}` has no `host`: in a multi-host graph every process names its host"
            ));
        }
        Ok(Self {
            entries: file.process,
            hosts: file.host,
            default_restart,
            source: source.into(),
        })
    }

    /// The `[[host]]` entry of host `name` (an entry naming {drone} matches each drone's).
    pub fn host_spec(&self, name: &str) -> Option<HostSpec> {
        self.hosts.iter().find_map(|h| {
            if h.name == name {
                return Some(h.clone());
            }
            (1..=MAX_DRONES)
                .find(|d| h.name.replace("{drone}", &d.to_string()) == name)
                .map(|d| HostSpec {
                    name: name.to_string(),
                    listen: h
                        .listen
                        .iter()
                        .map(|x| x.replace("{drone}", &d.to_string()))
                        .collect(),
                    connect: h
                        .connect
                        .iter()
                        .map(|x| x.replace("{drone}", &d.to_string()))
                        .collect(),
                    zenoh_config: h.zenoh_config.clone(),
                })
        })
    }

    /// Every process for `scenario`, with placeholders replaced.
    pub fn expand(
        &self,
        scenario: &Scenario,
        scenario_path: &Path,
        run: &str,
        rate: &str,
        out_dir: &Path,
    ) -> Vec<Process> {
        let sub = |s: &str, drone: Option<usize>| {
            let mut s = s
                .replace("{scenario}", &scenario_path.display().to_string())
                .replace("{run}", run)
                .replace("{rate}", rate)
                .replace("{out}", &out_dir.display().to_string());
            if let Some(d) = drone {
                s = s.replace("{drone}", &d.to_string());
            }
            s
        };
        let mut out = Vec::new();
        for e in &self.entries {
            if e.when == Some(When::GsLidar) && !scenario.lidar.ground_station {
                continue;
            }
            let drones: Vec<Option<usize>> = match e.per {
                Some(Per::Drone) => (1..=scenario.nd()).map(Some).collect(),
                None => vec![None],
            };
            for d in drones {
                out.push(Process {
                    role: sub(&e.role, d),
                    command: e.command.clone(),
                    args: e.args.iter().map(|a| sub(a, d)).collect(),
                    restart: e.restart.unwrap_or(self.default_restart),
                    host: e.host.as_ref().map(|h| sub(h, d)),
                });
            }
        }
        out
    }
}

/// A host name is what an iceoryx2 domain and a role may carry: ASCII letters, digits, `-`
/// and `_` (and {drone}), at most 24 characters.
fn check_host(h: &str) -> Result<(), String> {
    let plain = h.replace("{drone}", "1");
    if matches!(plain.as_str(), "nodes" | "services" | "events" | "tmp") {
        return Err(format!(
            "host `{h}`: the name of one of iceoryx2's own directories (the host's domain lives beside them)"
        ));
    }
    if plain.is_empty()
        || plain.len() > 24
        || !plain
            .chars()
            .all(|ch| ch.is_ascii_alphanumeric() || ch == '-' || ch == '_')
    {
        return Err(format!(
            "host `{}`: a host name is 1 to 24 ASCII letters, digits, `-` and `_` (and {{drone}})",
            h.escape_debug()
        ));
    }
    Ok(())
}

/// Resolves a command: one without a `/` is looked up next to the running `stem` binary
/// first, then left to PATH.
pub fn resolve(command: &str) -> PathBuf {
    if !command.contains('/')
        && let Ok(exe) = std::env::current_exe()
        && let Some(dir) = exe.parent()
    {
        let here = dir.join(command);
        if here.is_file() {
            return here;
        }
    }
    PathBuf::from(command)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn default_graph_parses_and_expands() {
        let g = Graph::default_graph().expect("default graph");
        let sc = stem_core::scenario::Scenario::from_toml_str(
            "name = \"t\"\n[chain]\ninitial = [[3.0, 0.0], [1.5, 0.0]]\n[mission]\ntargets = [[5.0, 0.0]]\n",
            "t.toml",
        )
        .expect("scenario");
        let p = g.expand(
            &sc,
            Path::new("s.toml"),
            "r1",
            "lockstep",
            Path::new("runs/x"),
        );
        let roles: Vec<&str> = p.iter().map(|p| p.role.as_str()).collect();
        assert_eq!(
            roles,
            [
                "physics",
                "lidar-1",
                "lidar-2",
                "lidar-gs",
                "freespace",
                "planner",
                "supervisor",
                "mpc"
            ]
        );
        assert!(p[1].args.windows(2).any(|w| w == ["--drone", "1"]));
        assert!(p[0].args.windows(2).any(|w| w == ["--run", "r1"]));
        assert_eq!(p[0].restart.policy, Policy::Never);
        assert_eq!(p[4].restart.policy, Policy::OnFailure);
    }

    #[test]
    fn bad_graphs_name_the_place() {
        let e = Graph::parse(
            "[[process]]\nrole = \"physics\"\ncomand = \"x\"\n",
            "g.toml",
        )
        .expect_err("unknown key");
        assert!(
            e.starts_with("g.toml:1:1") || e.starts_with("g.toml:"),
            "{e}"
        );
        assert!(e.contains("comand"), "{e}");
        let e = Graph::parse(
            "[[process]]\nrole = \"physics\"\ncommand = \"x\"\n",
            "g.toml",
        )
        .expect_err("missing roles");
        assert!(e.contains("no `freespace`"), "{e}");
        let e = Graph::parse(
            "[[process]]\nrole = \"lidar\"\nper = \"drone\"\ncommand = \"x\"\n",
            "g.toml",
        )
        .expect_err("per drone without {drone}");
        assert!(e.starts_with("g.toml:2:8"), "{e}");
        let text = DEFAULT_GRAPH.replace("\"{run}\", \"--rate\"", "\"{rnu}\", \"--rate\"");
        let e = Graph::parse(&text, "g.toml").expect_err("placeholder");
        assert!(e.contains("{rnu}"), "{e}");
        // Found by the fuzz tests (tests/tests/fuzz.rs, tests/fuzz-corpus/graph).
        let text = DEFAULT_GRAPH.replace(
            "role = \"physics\"",
            "role = \"physics\"\nwhen = \"gs-lidar\"",
        );
        let e = Graph::parse(&text, "g.toml").expect_err("a condition on a core role");
        assert!(e.contains("physics` is part of every run"), "{e}");
        let text = format!("{DEFAULT_GRAPH}\n[[process]]\nrole = \"lidar-1\"\ncommand = \"x\"\n");
        let e = Graph::parse(&text, "g.toml").expect_err("lidar-1 twice");
        assert!(e.contains("both name process `lidar-1`"), "{e}");
        let text = format!("{DEFAULT_GRAPH}\n[[process]]\nrole = \"../x\"\ncommand = \"x\"\n");
        let e = Graph::parse(&text, "g.toml").expect_err("not a file name");
        assert!(e.contains("a role name is"), "{e}");
        let text = DEFAULT_GRAPH.replace("\"--gs\"]", "\"--gs\", \"{drone}\"]");
        let e = Graph::parse(&text, "g.toml").expect_err("{drone} once");
        assert!(e.contains("role `lidar-gs` passes {drone}"), "{e}");
        let text = DEFAULT_GRAPH.replace("when = \"gs-lidar\"", "when = \"\"\"\ngs\"\"\"");
        let e = Graph::parse(&text, "g.toml").expect_err("a bad variant");
        assert!(!e.contains('\n'), "one line: {e}");
    }
}
