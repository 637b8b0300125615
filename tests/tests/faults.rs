//! Faults in the process graph: a killed stage is detected, the chain holds, the launcher
//! restarts it and the mission completes; a stalled MPC in real time is survived; Ctrl-C stops
//! everything cleanly; a killed launcher loses at most the tick in progress.

use serde_json::Value;
use std::path::Path;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};
use stem_tests::{scratch_dir, stem_bin, stem_env, workspace_path, workspace_root};

fn summary(dir: &Path) -> Value {
    let p = dir.join("summary.json");
    let text = std::fs::read_to_string(&p).unwrap_or_else(|e| panic!("{}: {e}", p.display()));
    serde_json::from_str(&text).expect("summary.json parses")
}

fn launch(out: &Path, extra: &[&str]) -> stem_tests::Run {
    let sc = workspace_path("launch/scenarios/thesis-known.toml");
    let mut args: Vec<String> = vec!["launch".into(), sc.display().to_string()];
    args.extend([
        "--out".into(),
        out.display().to_string(),
        "--no-plots".into(),
    ]);
    args.extend(extra.iter().map(|s| s.to_string()));
    let r = stem_env(&args, &[]);
    assert!(!r.panicked(), "{}", r.stderr);
    r
}

#[test]
fn each_killed_stage_is_restarted_and_the_mission_completes() {
    let dir = scratch_dir("faults-kill");
    for role in ["lidar-2", "freespace", "mpc", "supervisor"] {
        let out = dir.join(role);
        let kill = format!("{role}@40");
        let r = launch(&out, &["--kill", &kill]);
        assert_eq!(r.code, Some(0), "{role}: {}\n{}", r.stdout, r.stderr);
        let s = summary(&out);
        assert_eq!(s["outcome"], "completed", "{role}");
        assert_eq!(s["safety"]["collisions"], 0, "{role}");
        let faults = s["faults"]
            .as_array()
            .unwrap_or_else(|| panic!("{role}: no faults list in {s}"));
        let f = faults
            .iter()
            .find(|f| f["role"] == role)
            .unwrap_or_else(|| panic!("{role}: no fault recorded: {faults:?}"));
        let detected = f["detected_tick"].as_u64().expect("detected");
        assert!(
            (40..=45).contains(&detected),
            "{role}: detected at {detected}"
        );
        let recovered = f["recovered_tick"].as_u64().expect("recovered");
        assert!(recovered > detected, "{role}");
        assert!(f["held_ticks"].as_u64() >= Some(1), "{role}: {f}");
        // The restart notice reaches stderr, which is not a terminal here (a hidden progress
        // bar used to swallow it), and the process's log.
        assert!(
            r.stderr.contains(&format!("{role}: exited")) && r.stderr.contains("restart 1 of"),
            "{role}: {}",
            r.stderr
        );
        // The restarted process left its second start in the same log.
        let log = std::fs::read_to_string(out.join("logs").join(format!("{role}.log")))
            .unwrap_or_default();
        assert!(log.contains("restart 1 of"), "{role}: {log}");
        if role == "supervisor" {
            assert!(log.contains("resuming the mission"), "{log}");
        }
    }
}

#[test]
fn a_stalled_mpc_in_real_time_is_survived() {
    let dir = scratch_dir("faults-stall");
    let out = dir.join("x20");
    // 600 ms at x20 is 24 periods of 25 ms.
    let r = launch(&out, &["--rate", "x20", "--stall", "mpc@40:600"]);
    assert_eq!(r.code, Some(0), "{}", r.stderr);
    let s = summary(&out);
    assert_eq!(s["outcome"], "completed");
    assert_eq!(s["safety"]["collisions"], 0);
    // The stalled MPC missed its deadlines, and the physics held the chain on the tail of the
    // last plan for as many ticks. Whether the MPC's own recursive-feasibility fallback runs
    // afterwards depends on where the hold left the chain, and on the timing (0 to 3 ticks
    // seen): not asserted.
    assert!(
        s["deadline_misses"]["mpc"].as_u64() >= Some(10),
        "{}",
        s["deadline_misses"]
    );
    assert!(
        s["deadline_misses"]["physics"].as_u64() >= Some(10),
        "{}",
        s["deadline_misses"]
    );
}

/// Issue 18: in real time the replan is asked asynchronously. The planner answers the replan
/// of the unknown wall 2 s late (`--stall planner@1:2000`, its first request after the offline
/// one): the ticks go on meanwhile, the chain holding in phase `planning`, and the mission
/// completes. A planner asked synchronously would hold the supervisor, and the directive with
/// it, for the 2 s (40 periods at x10): the recorder would see no `planning` ticks.
#[test]
fn a_slow_replan_in_real_time_holds_the_chain_without_stalling_the_tick() {
    let out = scratch_dir("faults-async-plan").join("x10");
    let sc = workspace_path("launch/scenarios/unknown-wall.toml");
    let r = stem_env(
        [
            "launch",
            &sc.display().to_string(),
            "--out",
            &out.display().to_string(),
            "--no-plots",
            "--rate",
            "x10",
            "--stall",
            "planner@1:2000",
        ],
        &[],
    );
    assert!(!r.panicked(), "{}", r.stderr);
    assert_eq!(r.code, Some(0), "{}", r.stderr);
    let s = summary(&out);
    assert_eq!(s["outcome"], "completed");
    assert_eq!(s["safety"]["collisions"], 0);
    let ticks = std::fs::read_to_string(out.join("ticks.jsonl")).expect("ticks.jsonl");
    let planning = ticks
        .lines()
        .filter_map(|l| serde_json::from_str::<Value>(l).ok())
        .filter(|t| t["phase"] == "planning")
        .count();
    // 2 s at 50 ms a tick, less the tenth of a period each tick waits for the answer.
    assert!(planning >= 25, "{planning} planning ticks");
}

/// Issue 17, item 7: a stage killed as the mission ends. Before: the recorder waited out its
/// 10 s grace for the dead LiDAR's report, and the fault was missing from the summary.
#[test]
fn a_stage_killed_at_the_end_is_recorded_and_not_waited_for() {
    let out = scratch_dir("faults-late").join("run");
    let r = launch(&out, &["--kill", "lidar-1@169"]);
    assert_eq!(r.code, Some(0), "{}", r.stderr);
    let s = summary(&out);
    assert_eq!(s["outcome"], "completed");
    let f = fault_of(&s, "lidar-1");
    assert!(f["detected_tick"].as_u64() >= Some(160), "{f}");
}

/// The open or closed fault of `role` in a summary.
fn fault_of<'a>(s: &'a Value, role: &str) -> &'a Value {
    s["faults"]
        .as_array()
        .and_then(|a| a.iter().find(|f| f["role"] == role))
        .unwrap_or_else(|| panic!("no fault of {role}: {}", s["faults"]))
}

/// Issue 17, item 1: a stage alive but stuck past the watchdog. Before: every topic waited for
/// a full subscriber buffer, so in real time the physics blocked in `publish(state)` once the
/// stalled free space had 16 samples queued (tick 22) and flew nothing until it woke, with no
/// fault recorded; in lockstep the held ticks were blamed on the MPC, and the hold applied the
/// last plan's raw steps (1.0063 m/s against v_max = 1 m/s).
#[test]
fn a_stalled_stage_is_a_fault_of_its_own_and_never_freezes_the_graph() {
    let dir = scratch_dir("faults-stall-freespace");
    // Real time x10 (50 ms a tick): the free space sleeps 4 s before tick 5, 80 periods.
    let out = dir.join("x10");
    let r = launch(
        &out,
        &[
            "--rate",
            "x10",
            "--stall",
            "freespace@5:4000",
            "--watchdog",
            "1",
        ],
    );
    assert_eq!(r.code, Some(0), "{}", r.stderr);
    let s = summary(&out);
    assert_eq!(s["outcome"], "completed");
    assert_eq!(s["safety"]["collisions"], 0);
    let f = fault_of(&s, "freespace");
    let detected = f["detected_tick"].as_u64().expect("detected");
    let recovered = f["recovered_tick"].as_u64().expect("recovered");
    assert!((5..=40).contains(&detected), "{f}");
    // The physics flew on (the chain braking on the MPC's fallback) while the stage slept:
    // 60 ticks between detection and recovery on an idle machine.
    assert!(recovered >= detected + 30, "{f}");
    assert!(
        f["cause"]
            .as_str()
            .unwrap_or("")
            .contains("published nothing"),
        "{f}"
    );
    // Lockstep: the tick is held after the watchdog and blamed on the stage it waits on, and
    // the hold keeps every bound.
    let out = dir.join("lockstep");
    let r = launch(&out, &["--stall", "freespace@5:3000", "--watchdog", "1"]);
    assert_eq!(r.code, Some(0), "{}", r.stderr);
    let s = summary(&out);
    assert_eq!(s["outcome"], "completed");
    assert_eq!(s["safety"]["collisions"], 0);
    let f = fault_of(&s, "freespace");
    assert_eq!(f["detected_tick"], 5, "{f}");
    assert!(f["held_ticks"].as_u64() >= Some(1), "{f}");
    let v = s["safety"]["max_abs_velocity"].as_f64().unwrap_or(f64::NAN);
    assert!(v <= 1.0 + 1e-6, "|v| {v}");
}

fn ipc_files(prefix: &str) -> usize {
    ipc_names(prefix).len()
}

fn lines(path: &Path) -> usize {
    std::fs::read_to_string(path).map_or(0, |t| t.lines().count())
}

fn start_launch(out: &Path, prefix: &str) -> std::process::Child {
    Command::new(stem_bin())
        .current_dir(workspace_root())
        .arg("launch")
        .arg(workspace_path("launch/scenarios/thesis-known.toml"))
        .arg("--out")
        .arg(out)
        .arg("--no-plots")
        .args(["--rate", "x10"])
        .env("STEM_IPC_PREFIX", prefix)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("launch starts")
}

fn wait_for_ticks(out: &Path, n: usize) {
    let started = Instant::now();
    while lines(&out.join("ticks.jsonl")) < n {
        assert!(started.elapsed() < Duration::from_secs(60), "no ticks");
        std::thread::sleep(Duration::from_millis(20));
    }
}

#[test]
fn ctrl_c_stops_every_process_and_writes_the_summary() {
    let (prefix, _counters) = stem_tests::universe("stemint");
    let dir = scratch_dir("faults-sigint");
    let out = dir.join("run");
    let child = start_launch(&out, &prefix);
    wait_for_ticks(&out, 10);
    let _ = Command::new("kill")
        .args(["-INT", &child.id().to_string()])
        .status();
    let o = child.wait_with_output().expect("launcher exits");
    let stderr = String::from_utf8_lossy(&o.stderr);
    // 130: interrupted (design 3.2); 3 is kept for mission outcomes (issue 17, item 7).
    assert_eq!(o.status.code(), Some(130), "{stderr}");
    assert!(!stderr.contains("panicked"), "{stderr}");
    let s = summary(&out);
    assert_eq!(s["outcome"], "aborted");
    assert!(s["ticks"].as_u64() >= Some(10));
    assert_eq!(ipc_files(&prefix), 0, "shared memory left after Ctrl-C");
}

#[test]
fn a_killed_launcher_loses_at_most_the_tick_in_progress() {
    let (prefix, _counters) = stem_tests::universe("stemkill");
    let dir = scratch_dir("faults-launcher-killed");
    let out = dir.join("run");
    let mut child = start_launch(&out, &prefix);
    wait_for_ticks(&out, 20);
    let _ = child.kill();
    let _ = child.wait();
    // Every line written parses; the ticks are consecutive from 0.
    let text = std::fs::read_to_string(out.join("ticks.jsonl")).expect("ticks.jsonl");
    let ticks: Vec<u64> = text
        .lines()
        .map(|l| {
            let v: Value = serde_json::from_str(l).expect("a complete JSON line");
            v["tick"].as_u64().expect("tick")
        })
        .collect();
    assert!(ticks.len() >= 20);
    assert!(ticks.iter().enumerate().all(|(i, t)| *t == i as u64));
    // The stages got SIGTERM from the kernel when their parent died, and stopped cleanly.
    let started = Instant::now();
    while ipc_files(&prefix) > 0 && started.elapsed() < Duration::from_secs(40) {
        std::thread::sleep(Duration::from_millis(50));
    }
    let left = ipc_names(&prefix);
    assert!(
        left.is_empty(),
        "stages lingered after the launcher died: {} files, e.g. {:?}; stem processes: {}",
        left.len(),
        &left[..left.len().min(12)],
        stem_processes()
    );
}

fn ipc_names(prefix: &str) -> Vec<String> {
    let mut v: Vec<String> = stem_tests::ipc_dirs()
        .iter()
        .filter_map(|d| std::fs::read_dir(d).ok())
        .flat_map(|rd| rd.flatten())
        .map(|e| e.file_name().to_string_lossy().into_owned())
        .filter(|n| n.starts_with(prefix) && !n.ends_with("global_mgmt"))
        .collect();
    v.sort();
    v
}

/// The `stem-*` processes alive with their parent and state (a diagnostic for failures).
fn stem_processes() -> String {
    let mut out = Vec::new();
    for e in std::fs::read_dir("/proc").into_iter().flatten().flatten() {
        let Ok(stat) = std::fs::read_to_string(e.path().join("stat")) else {
            continue;
        };
        if stat.contains("(stem") {
            out.push(
                stat.split_whitespace()
                    .take(4)
                    .collect::<Vec<_>>()
                    .join(" "),
            );
        }
    }
    out.join("; ")
}

/// Runs `args` as user `nobody` (65534) with `setpriv`.
fn as_nobody(program: &Path, args: &[&str]) -> std::process::Output {
    Command::new("setpriv")
        .args(["--reuid=65534", "--regid=65534", "--clear-groups", "--"])
        .arg(program)
        .args(args)
        .current_dir(workspace_root())
        .env_remove("STEM_IPC_PREFIX")
        .env("TMPDIR", std::env::temp_dir())
        .output()
        .expect("setpriv runs")
}

/// Per-user isolation (issue 17): iceoryx2's files live under a per-user prefix and root,
/// user-only. A second user can write into none of the first user's files, runs its own graph
/// beside the first user's, and a node-id counter another user plants under a user's prefix is
/// refused with its path (before, 16 bytes written into the one 0666 counter blocked every
/// later run of every user, and a second user got `InternalError` from the first user's root).
/// Acting as a second user needs root; as any other user the test says it was skipped.
#[test]
fn a_second_user_runs_beside_the_first_and_cannot_block_it() {
    if stem_tests::uid() != 0 {
        eprintln!("skipped: acting as a second user needs root (setpriv)");
        return;
    }
    let dir = scratch_dir("faults-second-user");
    let sc = workspace_path("launch/scenarios/thesis-known.toml");
    let sc = sc.display().to_string();
    // The first user (root): a real-time run in flight, on the default per-user prefix.
    let first_out = dir.join("first");
    let first = Command::new(stem_bin())
        .current_dir(workspace_root())
        .arg("launch")
        .arg(&sc)
        .arg("--out")
        .arg(&first_out)
        .args(["--no-plots", "--rate", "x10"])
        .env_remove("STEM_IPC_PREFIX")
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("launch starts");
    wait_for_ticks(&first_out, 5);
    let counter = std::fs::read_dir("/dev/shm")
        .expect("/dev/shm")
        .flatten()
        .map(|e| e.path())
        .find(|p| {
            let n = p.file_name().map(|n| n.to_string_lossy().into_owned());
            n.is_some_and(|n| n.starts_with("stem0_") && n.ends_with("global_mgmt"))
        })
        .expect("the first user's node-id counter");
    let mode = |p: &Path| {
        use std::os::unix::fs::PermissionsExt;
        std::fs::metadata(p).expect("metadata").permissions().mode() & 0o777
    };
    assert_eq!(mode(&counter), 0o600, "{}", counter.display());
    let root = std::env::temp_dir().join("stem-0").join("iceoryx2");
    assert_eq!(mode(&root) & 0o077, 0, "{}", root.display());
    // The second user can write into neither.
    let sh = Path::new("/bin/sh");
    let w = as_nobody(
        sh,
        &[
            "-c",
            &format!("printf '\\377\\377' > {}", counter.display()),
        ],
    );
    assert!(!w.status.success(), "the second user wrote the counter");
    let w = as_nobody(sh, &["-c", &format!("ls {}", root.display())]);
    assert!(!w.status.success(), "the second user read the first's root");
    // The second user's own run, beside the first.
    let second_out = dir.join("second");
    std::fs::create_dir_all(&second_out).expect("mkdir");
    std::os::unix::fs::chown(&second_out, Some(65534), Some(65534)).expect("chown");
    let out = second_out.join("run");
    let out = out.display().to_string();
    let second = as_nobody(stem_bin(), &["launch", &sc, "--out", &out, "--no-plots"]);
    assert_eq!(
        second.status.code(),
        Some(0),
        "{}",
        String::from_utf8_lossy(&second.stderr)
    );
    assert_eq!(summary(Path::new(&out))["outcome"], "completed");
    let first = first.wait_with_output().expect("first run ends");
    assert_eq!(
        first.status.code(),
        Some(0),
        "{}",
        String::from_utf8_lossy(&first.stderr)
    );
    assert_eq!(summary(&first_out)["outcome"], "completed");
    // A counter planted by the second user under a prefix of the first is refused, named.
    let (prefix, _counters) = stem_tests::universe("stemplant");
    let name = counter
        .file_name()
        .map(|n| n.to_string_lossy().replacen("stem0_", &prefix, 1))
        .expect("name");
    let planted = Path::new("/dev/shm").join(&name);
    let w = as_nobody(sh, &["-c", &format!("printf '' > {}", planted.display())]);
    assert!(w.status.success(), "{}", String::from_utf8_lossy(&w.stderr));
    let r = stem_tests::stem_env(
        ["launch", &sc, "--no-plots", "--out"]
            .into_iter()
            .map(String::from)
            .chain([dir.join("planted").display().to_string()]),
        &[("STEM_IPC_PREFIX", prefix.as_str())],
    );
    let _ = std::fs::remove_file(&planted);
    assert_eq!(r.code, Some(1), "{}", r.stderr);
    assert!(
        r.stderr.contains(&name) && r.stderr.contains("belongs to user 65534"),
        "{}",
        r.stderr
    );
}

/// `stem ps` lists a running graph's roles alive with their PIDs, and `stem echo` decodes its
/// live state and measures the reference's rate (issue 20).
#[test]
fn stem_ps_and_stem_echo_see_a_running_graph() {
    let (prefix, _counters) = stem_tests::universe("stemps");
    let dir = scratch_dir("faults-ps-echo");
    let out = dir.join("run");
    let mut child = start_launch(&out, &prefix);
    wait_for_ticks(&out, 3);
    let env = [("STEM_IPC_PREFIX", prefix.as_str())];
    let ps = stem_tests::stem_env(["ps", "--json"], &env);
    assert_eq!(ps.code, Some(0), "{}", ps.stderr);
    let nodes: Vec<Value> = ps
        .stdout
        .lines()
        .map(|l| serde_json::from_str(l).expect("a JSON line"))
        .collect();
    for role in [
        "physics",
        "lidar-1",
        "lidar-gs",
        "freespace",
        "planner",
        "supervisor",
        "mpc",
    ] {
        assert!(
            nodes
                .iter()
                .any(|n| n["role"] == role && n["state"] == "alive" && n["pid"].as_u64() > Some(0)),
            "{role} missing from {}",
            ps.stdout
        );
    }
    let run = nodes[0]["run"].as_str().expect("a run name").to_string();
    let echo = stem_tests::stem_env(["echo", &run, "state", "--count", "2"], &env);
    assert_eq!(echo.code, Some(0), "{}", echo.stderr);
    let states: Vec<Value> = echo
        .stdout
        .lines()
        .map(|l| serde_json::from_str(l).expect("a JSON line"))
        .collect();
    assert_eq!(states.len(), 2);
    assert_eq!(states[0]["header"]["role"], "physics");
    assert_eq!(states[0]["nd"], 3);
    assert!(states[1]["header"]["tick"].as_u64() > states[0]["header"]["tick"].as_u64());
    let hz = stem_tests::stem_env(["echo", &run, "reference", "--hz", "--count", "1"], &env);
    let v: Value = serde_json::from_str(hz.stdout.trim()).expect("one JSON line");
    // x10 of ts = 0.5 s: 20 ticks a second, give or take the machine.
    assert!(v["hz"].as_f64().is_some_and(|h| h > 5.0 && h < 40.0), "{v}");
    let lossless = stem_tests::stem_env(["echo", &run, "physics"], &env);
    assert_eq!(lossless.code, Some(2));
    // The config that shows iceoryx2's own tool this universe.
    let cfg = stem_tests::stem_env(["ps", "--iox2-config"], &env);
    assert!(
        cfg.stdout.contains(&format!("prefix = \"{prefix}\"")),
        "{}",
        cfg.stdout
    );
    let _ = child.kill();
    let _ = child.wait();
}
