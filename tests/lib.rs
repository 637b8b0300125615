//! Helpers shared by the end-to-end tests: find (and build) the real `stem` binary, run it,
//! and look at what it printed.
//!
//! `env!("CARGO_BIN_EXE_stem")` exists only in the tests of the package that owns the binary
//! (`stem-cli`), and cargo does not build other packages' binaries for this package's tests.
//! So [`stem_bin`] builds the binaries itself, once per test process, with
//! `cargo build -p stem-cli -p stem-physics ... --bins` in the same target directory and profile as the test
//! executable (cargo releases its build lock before it runs the tests, so this does not
//! deadlock; when the binary is up to date it costs a fraction of a second). Set `STEM_BIN` to
//! use a given binary instead and skip the build.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use std::sync::OnceLock;

/// The workspace root (the parent of this package's directory).
pub fn workspace_root() -> PathBuf {
    let here = Path::new(env!("CARGO_MANIFEST_DIR"));
    here.parent()
        .map_or_else(|| here.to_path_buf(), Path::to_path_buf)
}

/// A path relative to the workspace root, e.g. `launch/scenarios/thesis-known.toml`.
pub fn workspace_path(relative: &str) -> PathBuf {
    workspace_root().join(relative)
}

/// The profile directory of the running test executable, `<target>/<profile>`, found from
/// `<target>/<profile>/deps/<test>-<hash>`.
fn profile_dir() -> Result<PathBuf, String> {
    let exe = std::env::current_exe().map_err(|e| format!("current_exe: {e}"))?;
    exe.parent()
        .and_then(Path::parent)
        .map(Path::to_path_buf)
        .ok_or_else(|| format!("unexpected test executable path {}", exe.display()))
}

/// The packages whose binaries the end-to-end tests run: `stem` and one service per role.
pub const PACKAGES: [&str; 10] = [
    "stem-cli",
    "stem-bridge",
    "stem-replay",
    "stem-physics",
    "stem-lidar",
    "stem-freespace",
    "stem-mpc",
    "stem-planner",
    "stem-supervisor",
    "stem-rogue",
];

/// Builds the `stem` binary and the services next to the test executable and returns the
/// path of `stem` (the launcher finds the services beside it).
fn build_stem() -> Result<PathBuf, String> {
    if let Some(bin) = std::env::var_os("STEM_BIN") {
        return Ok(PathBuf::from(bin));
    }
    let dir = profile_dir()?;
    let target_dir = dir
        .parent()
        .ok_or_else(|| format!("no target directory above {}", dir.display()))?;
    let profile = match dir.file_name().and_then(|n| n.to_str()) {
        Some("debug") => "dev".to_string(),
        Some(name) => name.to_string(),
        None => return Err(format!("no profile name in {}", dir.display())),
    };
    let cargo = std::env::var("CARGO").unwrap_or_else(|_| "cargo".to_string());
    let output = Command::new(&cargo)
        .current_dir(workspace_root())
        .args(["build", "--quiet"])
        .args(PACKAGES.iter().flat_map(|p| ["-p", p]))
        .args(["--bins", "--profile", &profile])
        .arg("--target-dir")
        .arg(target_dir)
        .output()
        .map_err(|e| format!("running {cargo}: {e}"))?;
    if !output.status.success() {
        return Err(format!(
            "cargo build -p stem-cli failed:\n{}",
            String::from_utf8_lossy(&output.stderr)
        ));
    }
    let bin = dir.join(format!("stem{}", std::env::consts::EXE_SUFFIX));
    if bin.is_file() {
        Ok(bin)
    } else {
        Err(format!("{} is missing after the build", bin.display()))
    }
}

/// The path of an up-to-date `stem` binary (built once per test process).
///
/// # Panics
///
/// If the binary cannot be built; the message says why. Test-only helper.
pub fn stem_bin() -> &'static Path {
    static BIN: OnceLock<Result<PathBuf, String>> = OnceLock::new();
    match BIN.get_or_init(build_stem) {
        Ok(p) => p,
        Err(e) => panic!("cannot provide the stem binary: {e}"),
    }
}

/// What a run of `stem` did.
#[derive(Debug)]
pub struct Run {
    /// Exit code; `None` if a signal ended the process.
    pub code: Option<i32>,
    /// Standard output.
    pub stdout: String,
    /// Standard error.
    pub stderr: String,
}

impl Run {
    fn from_output(o: Output) -> Run {
        Run {
            code: o.status.code(),
            stdout: String::from_utf8_lossy(&o.stdout).into_owned(),
            stderr: String::from_utf8_lossy(&o.stderr).into_owned(),
        }
    }

    /// True if the process panicked (Rust's panic message on stderr) or died of a signal.
    pub fn panicked(&self) -> bool {
        self.code.is_none() || self.stderr.contains("panicked")
    }

    /// The non-empty lines of stderr.
    pub fn stderr_lines(&self) -> Vec<&str> {
        self.stderr
            .lines()
            .filter(|l| !l.trim().is_empty())
            .collect()
    }

    /// The value column of the first stdout line whose first word is `field` (the layout of
    /// `stem check`'s summary table), e.g. `"3"` for `drones  3 (Nd; ...)`.
    pub fn field(&self, field: &str) -> Option<&str> {
        self.stdout.lines().find_map(|l| {
            let mut words = l.split_whitespace();
            (words.next() == Some(field))
                .then(|| words.next())
                .flatten()
        })
    }
}

/// Runs `stem` with `args` from the workspace root.
///
/// # Panics
///
/// If the binary cannot be built or started. Test-only helper.
pub fn stem<I, S>(args: I) -> Run
where
    I: IntoIterator<Item = S>,
    S: AsRef<std::ffi::OsStr>,
{
    let output = Command::new(stem_bin())
        .current_dir(workspace_root())
        .args(args)
        .output();
    match output {
        Ok(o) => Run::from_output(o),
        Err(e) => panic!("cannot run {}: {e}", stem_bin().display()),
    }
}

/// Runs `stem` with `args` and extra environment variables from the workspace root.
///
/// # Panics
///
/// If the binary cannot be built or started. Test-only helper.
pub fn stem_env<I, S>(args: I, envs: &[(&str, &str)]) -> Run
where
    I: IntoIterator<Item = S>,
    S: AsRef<std::ffi::OsStr>,
{
    let output = Command::new(stem_bin())
        .current_dir(workspace_root())
        .args(args)
        .envs(envs.iter().copied())
        .output();
    match output {
        Ok(o) => Run::from_output(o),
        Err(e) => panic!("cannot run {}: {e}", stem_bin().display()),
    }
}

/// The user id of this process.
pub fn uid() -> u32 {
    use std::os::unix::fs::MetadataExt;
    std::fs::metadata("/proc/self").map_or(u32::MAX, |m| m.uid())
}

/// Where STEM's iceoryx2 files of this user live: `/dev/shm` (shared memory, named by the
/// prefix) and the per-user root's service and node directories.
pub fn ipc_dirs() -> Vec<PathBuf> {
    let root = std::env::temp_dir()
        .join(format!("stem-{}", uid()))
        .join("iceoryx2");
    vec![
        PathBuf::from("/dev/shm"),
        root.join("services"),
        root.join("nodes"),
    ]
}

/// Removes, when dropped (the test's end, or its panic), the iceoryx2 node-id counters that
/// the graphs of a test's own IPC universe `prefix` leave in `/dev/shm` (one 16-byte
/// `<prefix>..._global_mgmt` file per domain: iceoryx2 keeps it by design, and a prefix made of
/// the test's process id is never used again).
pub struct IdCounters(String);

/// A test's own IPC universe: the prefix `<tag><process id>_` (for `STEM_IPC_PREFIX`) and the
/// guard that removes its node-id counters when the test ends ([`IdCounters`]).
pub fn universe(tag: &str) -> (String, IdCounters) {
    let prefix = format!("{tag}{}_", std::process::id());
    let guard = IdCounters(prefix.clone());
    (prefix, guard)
}

impl Drop for IdCounters {
    fn drop(&mut self) {
        for e in std::fs::read_dir("/dev/shm")
            .into_iter()
            .flatten()
            .flatten()
        {
            let name = e.file_name().to_string_lossy().into_owned();
            if name.starts_with(&self.0) && name.ends_with("global_mgmt") {
                let _ = std::fs::remove_file(e.path());
            }
        }
    }
}

/// A scratch directory for one test, emptied first: `<target>/<profile>/e2e/<name>`.
///
/// # Panics
///
/// If the directory cannot be created. Test-only helper.
pub fn scratch_dir(name: &str) -> PathBuf {
    let base = profile_dir().unwrap_or_else(|_| std::env::temp_dir());
    let dir = base.join("e2e").join(name);
    let _ = std::fs::remove_dir_all(&dir);
    if let Err(e) = std::fs::create_dir_all(&dir) {
        panic!("cannot create {}: {e}", dir.display());
    }
    dir
}

/// The number at `path` in a JSON document (e.g. `["safety", "collisions"]` of a
/// `summary.json`).
///
/// # Panics
///
/// If there is no number there; the message shows the document. Test-only helper.
pub fn num(v: &serde_json::Value, path: &[&str]) -> f64 {
    let mut cur = v;
    for p in path {
        cur = &cur[*p];
    }
    match cur.as_f64() {
        Some(x) => x,
        None => panic!("{path:?} is not a number in {v}"),
    }
}

/// Runs `stem sim SCENARIO --out OUT --no-plots EXTRA...` (the scenario relative to the
/// workspace root) and asserts that it did not panic.
///
/// # Panics
///
/// If the run panicked or died of a signal. Test-only helper.
pub fn sim_to(scenario: &str, out: &Path, extra: &[&str]) {
    let sc = workspace_path(scenario);
    let mut args = vec!["sim".to_string(), sc.display().to_string()];
    args.extend([
        "--out".into(),
        out.display().to_string(),
        "--no-plots".into(),
    ]);
    args.extend(extra.iter().map(|s| s.to_string()));
    let r = stem(&args);
    assert!(!r.panicked(), "{}", r.stderr);
}

/// The Python of the project's venv (`.venv/bin/python`, or `STEM_PYTHON`), made first with
/// `python/setup.sh` (the pinned packages of `python/requirements.txt`) when it is missing or
/// stale. One test process at a time runs the set-up (a lock file beside the venv).
///
/// # Panics
///
/// If the set-up fails (no `python3`, no package index): the message says what to run.
/// Test-only helper.
pub fn python() -> &'static Path {
    static PY: OnceLock<PathBuf> = OnceLock::new();
    PY.get_or_init(|| {
        if let Some(p) = std::env::var_os("STEM_PYTHON") {
            return PathBuf::from(p);
        }
        let root = workspace_root();
        let lock = std::fs::File::create(std::env::temp_dir().join("stem-python-setup.lock"))
            .expect("lock file");
        lock.lock().expect("the set-up lock");
        let out = Command::new(root.join("python/setup.sh"))
            .current_dir(&root)
            .output()
            .expect("python/setup.sh runs");
        assert!(
            out.status.success(),
            "python/setup.sh failed (it needs python3 with venv and the package index):\n{}{}",
            String::from_utf8_lossy(&out.stdout),
            String::from_utf8_lossy(&out.stderr)
        );
        root.join(".venv/bin/python")
    })
}

/// The text of a file of a run directory.
///
/// # Panics
///
/// If it cannot be read; the message names it. Test-only helper.
pub fn read(path: &Path) -> String {
    std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()))
}

/// `ticks.jsonl` of a run directory without the stage times (the one field wall clocks
/// decide), one JSON object per tick.
///
/// # Panics
///
/// If the file is missing or a line is not a JSON object. Test-only helper.
pub fn ticks_without_times(dir: &Path) -> Vec<serde_json::Value> {
    read(&dir.join("ticks.jsonl"))
        .lines()
        .map(|l| {
            let mut v: serde_json::Value = serde_json::from_str(l).expect("a JSON line");
            v.as_object_mut().expect("an object").remove("times_ms");
            v
        })
        .collect()
}

/// `summary.json` without `timing_ms`.
///
/// # Panics
///
/// If the file is missing or not a JSON object. Test-only helper.
pub fn summary_without_timing(dir: &Path) -> serde_json::Value {
    let mut v: serde_json::Value =
        serde_json::from_str(&read(&dir.join("summary.json"))).expect("summary");
    v.as_object_mut().expect("object").remove("timing_ms");
    v
}

/// Asserts that two run directories hold the same run, number for number (stage times
/// aside).
///
/// # Panics
///
/// Where they differ. Test-only helper.
pub fn assert_same_run(a: &Path, b: &Path) {
    let (ta, tb) = (ticks_without_times(a), ticks_without_times(b));
    assert_eq!(ta.len(), tb.len(), "tick counts differ");
    for (x, y) in ta.iter().zip(&tb) {
        assert_eq!(x, y, "tick {} differs", x["tick"]);
    }
    assert!(
        read(&a.join("trajectory.csv")) == read(&b.join("trajectory.csv")),
        "trajectory.csv differs"
    );
    assert_eq!(summary_without_timing(a), summary_without_timing(b));
}
