//! The process graph (`stem launch`, `launch/graph.sh`): the same run as `stem sim` in lockstep,
//! swaps, several graphs at once, shared-memory hygiene, bad input.

use serde_json::Value;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::{Duration, Instant};
use stem_tests::{
    assert_same_run, read, scratch_dir, sim_to, stem, stem_bin, stem_env, summary_without_timing,
    ticks_without_times, workspace_path, workspace_root,
};

fn launch(scenario: &str, out: &Path, extra: &[&str]) -> stem_tests::Run {
    launch_env(scenario, out, extra, &[])
}

fn launch_env(
    scenario: &str,
    out: &Path,
    extra: &[&str],
    envs: &[(&str, &str)],
) -> stem_tests::Run {
    let sc = workspace_path(scenario);
    let mut args: Vec<String> = vec!["launch".into(), sc.display().to_string()];
    args.extend([
        "--out".into(),
        out.display().to_string(),
        "--no-plots".into(),
    ]);
    args.extend(extra.iter().map(|s| s.to_string()));
    let r = stem_env(&args, envs);
    assert!(!r.panicked(), "{}", r.stderr);
    r
}

/// Writes `text` as a scenario under `dir`, flies it with `stem sim` and with the lockstep
/// graph, checks the two runs are the same, and returns the graph's run directory.
fn same_in_lockstep_graph(dir: &Path, text: &str) -> PathBuf {
    let sc = dir.join("scenario.toml");
    std::fs::write(&sc, text).expect("scenario");
    let sc = sc.display().to_string();
    let (a, b) = (dir.join("sim"), dir.join("launch"));
    sim_to(&sc, &a, &[]);
    let r = launch(&sc, &b, &["--rate", "lockstep"]);
    assert!(matches!(r.code, Some(0 | 3)), "{}\n{}", r.stdout, r.stderr);
    assert_same_run(&a, &b);
    b
}

#[test]
fn lockstep_launch_writes_the_same_run_as_sim() {
    let dir = scratch_dir("graph-lockstep");
    let (a, b) = (dir.join("sim"), dir.join("launch"));
    sim_to("launch/scenarios/thesis-known.toml", &a, &[]);
    let r = launch(
        "launch/scenarios/thesis-known.toml",
        &b,
        &["--rate", "lockstep"],
    );
    assert_eq!(r.code, Some(0), "{}\n{}", r.stdout, r.stderr);
    assert_same_run(&a, &b);
    // The free space's LP ellipses crossed the graph: one per tether on every tick, the same
    // numbers as in process (`assert_same_run` compared them).
    for t in ticks_without_times(&b) {
        let e = t["ellipses"].as_array().cloned().unwrap_or_default();
        assert!(e.len() == 3 && e.iter().all(|x| x.is_array()), "{t}");
    }
    let s = summary_without_timing(&b);
    assert_eq!(s["outcome"], "completed");
    assert_eq!(s["safety"]["collisions"], 0);
    // Every role left its log.
    for role in [
        "physics",
        "lidar-1",
        "lidar-2",
        "lidar-3",
        "lidar-gs",
        "freespace",
        "mpc",
        "planner",
        "supervisor",
    ] {
        assert!(
            b.join("logs").join(format!("{role}.log")).is_file(),
            "{role}"
        );
    }
}

/// Replanning around a mapped wall (issue 18) in the process graph: the supervisor maps the
/// scans it receives and sends the mapped obstacles with its plan request; the lockstep graph
/// flies the same ticks, phases and replans as `stem sim`.
#[test]
fn a_replan_around_a_mapped_wall_is_the_same_in_the_graph() {
    let dir = scratch_dir("graph-wall");
    let (a, b) = (dir.join("sim"), dir.join("launch"));
    let sc = "launch/scenarios/unknown-wall.toml";
    sim_to(sc, &a, &[]);
    let r = launch(sc, &b, &["--rate", "lockstep"]);
    assert_eq!(r.code, Some(0), "{}\n{}", r.stdout, r.stderr);
    assert_same_run(&a, &b);
    let s = summary_without_timing(&b);
    assert_eq!(s["outcome"], "completed");
    let phases = s["phases"].as_array().cloned().unwrap_or_default();
    assert!(
        phases.len() >= 2
            && phases[1]["mapped"]
                .as_array()
                .is_some_and(|m| !m.is_empty()),
        "{s}"
    );
}

/// A stage method chosen in the scenario file (issue 19: `[freespace] method = "corridor"`,
/// the second free-space estimator) runs in the process graph as in `stem sim`: the same
/// ticks, and the polygons are the corridor's rectangles (four vertices), not the thesis's,
/// with no LP ellipse.
#[test]
fn a_second_free_space_method_flies_the_same_in_the_graph() {
    let dir = scratch_dir("graph-corridor");
    // The first 60 ticks of thesis-known are enough to compare.
    let text = std::fs::read_to_string(workspace_path("launch/scenarios/thesis-known.toml"))
        .expect("scenario");
    assert!(text.contains("max_ticks = 3000"));
    let text = format!(
        "{}\n[freespace]\nmethod = \"corridor\"\n",
        text.replace("max_ticks = 3000", "max_ticks = 60")
    );
    let b = same_in_lockstep_graph(&dir, &text);
    let ticks = ticks_without_times(&b);
    assert!(ticks.len() > 50);
    for t in &ticks {
        for poly in t["polytopes"].as_array().into_iter().flatten() {
            assert_eq!(poly.as_array().map(Vec::len), Some(4), "{t}");
        }
        // The corridor has no LP ellipse: `null` for every tether, in both runs.
        let e = t["ellipses"].as_array().cloned().unwrap_or_default();
        assert!(e.len() == 3 && e.iter().all(Value::is_null), "{t}");
    }
    let s = summary_without_timing(&b);
    assert_eq!(s["safety"]["collisions"], 0);
}

/// The largest chain (Nd = 16: 22 processes, 17 of them LiDARs) comes up and flies the same
/// ticks as `stem sim`. Every stage notifies `report` at the end, 21 of them here.
#[test]
fn a_sixteen_drone_graph_writes_the_same_run_as_sim() {
    let dir = scratch_dir("graph-nd16");
    let initial: Vec<String> = (0..16)
        .map(|i| format!("[{:.1}, 0.0]", 1.5 * (16 - i) as f64))
        .collect();
    let text = format!(
        "name = \"chain-16\"\n\n[chain]\ninitial = [{}]\n\n[mission]\ntargets = [[26.0, 4.0]]\nmax_ticks = 12\n\n[[obstacle]]\ncenter = [12.0, 5.0]\nsemi_axes = [2.0, 1.0]\nangle = 0.0\n",
        initial.join(", ")
    );
    let b = same_in_lockstep_graph(&dir, &text);
    let s = summary_without_timing(&b);
    assert_eq!(s["drones"], 16);
    assert_eq!(s["ticks"], 13, "{s}");
}

/// `stem launch --latency` (issue 7): the percentiles of every edge the issue names, of every
/// stage's compute time and of the end-to-end tick are in `summary.json`, and the run is
/// still the one of `stem sim`.
#[test]
fn launch_with_latency_records_every_edge_stage_and_tick() {
    let dir = scratch_dir("graph-latency");
    let (a, b) = (dir.join("sim"), dir.join("launch"));
    sim_to("launch/scenarios/thesis-known.toml", &a, &[]);
    let r = launch(
        "launch/scenarios/thesis-known.toml",
        &b,
        &["--rate", "lockstep", "--latency"],
    );
    assert_eq!(r.code, Some(0), "{}\n{}", r.stdout, r.stderr);
    // The same run as `stem sim`, the latency section aside.
    assert_eq!(ticks_without_times(&a), ticks_without_times(&b));
    assert!(read(&a.join("trajectory.csv")) == read(&b.join("trajectory.csv")));
    let mut with = summary_without_timing(&b);
    if let Some(o) = with.as_object_mut() {
        o.remove("latency");
    }
    assert_eq!(summary_without_timing(&a), with);
    let text = std::fs::read_to_string(b.join("summary.json")).unwrap_or_default();
    let s: serde_json::Value = serde_json::from_str(&text).unwrap_or_default();
    let ticks = s["ticks"].as_u64().unwrap_or(0);
    let lat = &s["latency"];
    let ordered = |v: &serde_json::Value| {
        let q = |k: &str| v[k].as_f64().unwrap_or(f64::NAN);
        q("p50_us") > 0.0
            && q("p50_us") <= q("p90_us")
            && q("p90_us") <= q("p99_us")
            && q("p99_us") <= q("max_us")
    };
    let find = |list: &str, name: &str| {
        lat[list]
            .as_array()
            .and_then(|v| v.iter().find(|e| e["name"] == name).cloned())
            .unwrap_or_else(|| panic!("no {list} entry {name} in {lat}"))
    };
    for edge in [
        "physics->lidar-1",
        "physics->lidar-gs",
        "lidar-1->freespace",
        "lidar-gs->freespace",
        "freespace->mpc",
        "supervisor->mpc",
        "mpc->physics",
    ] {
        let e = find("edges", edge);
        assert!(ordered(&e), "{e}");
        assert!(e["bytes"].as_u64().unwrap_or(0) > 0, "{e}");
        // One sample per tick, give or take the last (it ends the mission: a final state
        // goes out, no inputs come back).
        let n = e["n"].as_u64().unwrap_or(0);
        assert!(
            n + 1 >= ticks && n <= ticks + 1,
            "{edge}: {n} samples for {ticks} ticks"
        );
    }
    for stage in ["physics", "lidar-1", "freespace", "supervisor", "mpc"] {
        assert!(ordered(&find("stages", stage)), "{stage}");
    }
    let tick = &lat["tick"];
    assert!(ordered(tick), "{tick}");
    assert!(tick["ticks_per_s"].as_f64().unwrap_or(0.0) > 0.0, "{tick}");
    // thesis-known plans twice: the first plan is offline, before tick 0; the tick of the
    // second is left out of `without_planning`.
    let all = tick["n"].as_u64().unwrap_or(0);
    let control = tick["without_planning"]["n"].as_u64().unwrap_or(0);
    assert_eq!(all - control, 1, "{tick}");
}

#[test]
fn two_graphs_run_at_once_without_crosstalk() {
    let dir = scratch_dir("graph-two");
    let cases = [
        ("launch/scenarios/thesis-known.toml", "known"),
        ("launch/scenarios/thesis-unknown-blocked.toml", "blocked"),
    ];
    for (sc, name) in cases {
        sim_to(sc, &dir.join(format!("sim-{name}")), &[]);
    }
    let handles: Vec<_> = cases
        .iter()
        .map(|(sc, name)| {
            let out = dir.join(format!("launch-{name}"));
            let sc = sc.to_string();
            std::thread::spawn(move || launch(&sc, &out, &[]))
        })
        .collect();
    for h in handles {
        let r = h.join().expect("launch thread");
        assert!(r.code == Some(0) || r.code == Some(3), "{}", r.stderr);
    }
    for (_, name) in cases {
        assert_same_run(
            &dir.join(format!("sim-{name}")),
            &dir.join(format!("launch-{name}")),
        );
    }
}

#[test]
fn a_swapped_lidar_replays_a_recorded_run() {
    let dir = scratch_dir("graph-swap");
    let (a, b) = (dir.join("sim"), dir.join("launch"));
    sim_to(
        "launch/scenarios/thesis-unknown-occluding.toml",
        &a,
        &["--record-scans"],
    );
    assert!(a.join("scans.jsonl").is_file());
    let swap = format!("lidar-2=stem-lidar-replay --from {}", a.display());
    let r = launch(
        "launch/scenarios/thesis-unknown-occluding.toml",
        &b,
        &["--swap", &swap],
    );
    assert_eq!(r.code, Some(0), "{}", r.stderr);
    // The replayed sensor sees exactly what the live one saw, so the whole run is the same.
    assert_same_run(&a, &b);
    // And the replaying process really ran in the role.
    let cmdline = read(&b.join("logs/lidar-2.log"));
    assert!(!cmdline.contains("error"), "{cmdline}");
}

/// Issue 17, item 2: two `stem launch --run dup` at once used to share every topic and both
/// print "completed after 216 ticks" (one run alone takes 170). The second is now refused
/// (exit 2, nothing run) while the first flies on and writes the same run as `stem sim`.
#[test]
fn a_run_name_in_use_is_refused() {
    let dir = scratch_dir("graph-dup");
    let sc = "launch/scenarios/thesis-known.toml";
    sim_to(sc, &dir.join("sim"), &[]);
    let name = format!("dup-{}", std::process::id());
    let first_out = dir.join("first");
    let mut first = Command::new(stem_bin())
        .current_dir(workspace_root())
        .args([
            "launch",
            sc,
            "--no-plots",
            // Lockstep (the same run as `stem sim`), held 3 s at tick 5 by a stalled stage so
            // that the second launch surely meets it alive.
            "--stall",
            "freespace@5:3000",
            "--run",
            name.as_str(),
            "--out",
        ])
        .arg(&first_out)
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null())
        .spawn()
        .expect("stem launch starts");
    // Wait until the first run has claimed its name (its log directory comes after the claim).
    let t0 = Instant::now();
    while !first_out.join("logs").is_dir() && t0.elapsed() < Duration::from_secs(60) {
        std::thread::sleep(Duration::from_millis(20));
    }
    assert!(
        first_out.join("logs").is_dir(),
        "the first run did not start"
    );
    let second_out = dir.join("second");
    let second = launch(sc, &second_out, &["--run", name.as_str()]);
    assert_eq!(second.code, Some(2), "{}", second.stderr);
    assert!(
        second.stderr.contains("is in use by a live process"),
        "{}",
        second.stderr
    );
    assert!(
        !second_out.join("summary.json").exists(),
        "the second run ran"
    );
    let status = first.wait().expect("the first run ends");
    assert_eq!(status.code(), Some(0));
    assert_same_run(&dir.join("sim"), &first_out);
    // Once the first run has ended, its name is free again.
    let third = launch(sc, &dir.join("third"), &["--run", name.as_str()]);
    assert_eq!(third.code, Some(0), "{}", third.stderr);
}

#[test]
fn the_graph_started_by_hand_writes_the_same_run() {
    let dir = scratch_dir("graph-sh");
    let (a, b) = (dir.join("sim"), dir.join("byhand"));
    sim_to("launch/scenarios/thesis-known.toml", &a, &[]);
    let bin_dir = stem_bin().parent().expect("bin dir").to_path_buf();
    let out = Command::new(workspace_path("launch/graph.sh"))
        .current_dir(workspace_root())
        .arg(workspace_path("launch/scenarios/thesis-known.toml"))
        .arg(&b)
        .env("STEM_BIN", &bin_dir)
        .output()
        .expect("graph.sh runs");
    assert_eq!(
        out.status.code(),
        Some(0),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert_same_run(&a, &b);
}

/// STEM's iceoryx2 files of universe `prefix` (the global id counter of iceoryx2 excepted).
fn ipc_files(prefix: &str) -> Vec<PathBuf> {
    let mut out = Vec::new();
    for dir in stem_tests::ipc_dirs() {
        let Ok(rd) = std::fs::read_dir(dir) else {
            continue;
        };
        for e in rd.flatten() {
            let name = e.file_name().to_string_lossy().into_owned();
            if name.starts_with(prefix) && !name.ends_with("global_mgmt") {
                out.push(e.path());
            }
        }
    }
    out
}

#[test]
fn no_shared_memory_is_left_after_a_clean_stop_or_a_killed_run() {
    let (prefix, _counters) = stem_tests::universe("stemhyg");
    let envs = [("STEM_IPC_PREFIX", prefix.as_str())];
    let dir = scratch_dir("graph-hygiene");
    let r = launch_env(
        "launch/scenarios/thesis-known.toml",
        &dir.join("clean"),
        &[],
        &envs,
    );
    assert_eq!(r.code, Some(0), "{}", r.stderr);
    assert_eq!(
        ipc_files(&prefix),
        Vec::<PathBuf>::new(),
        "after a clean stop"
    );

    // A run killed with SIGKILL, launcher and stages at once, leaves its files behind ...
    let killed = dir.join("killed");
    let mut child = Command::new(stem_bin())
        .current_dir(workspace_root())
        .arg("launch")
        .arg(workspace_path("launch/scenarios/chain-5.toml"))
        .arg("--out")
        .arg(&killed)
        .arg("--no-plots")
        .env("STEM_IPC_PREFIX", &prefix)
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null())
        .spawn()
        .expect("launch starts");
    let started = Instant::now();
    while read_lines(&killed.join("ticks.jsonl")) < 5 {
        assert!(
            started.elapsed() < Duration::from_secs(60),
            "the graph did not tick"
        );
        std::thread::sleep(Duration::from_millis(20));
    }
    // Every process of this run: the stages first (the launcher's death would send them a
    // SIGTERM, which they handle cleanly), then the launcher.
    let pids: Vec<String> = children_of(child.id()).iter().map(u32::to_string).collect();
    assert!(!pids.is_empty(), "the launcher has no children");
    let _ = Command::new("kill").arg("-9").args(&pids).status();
    let _ = child.kill();
    let _ = child.wait();
    std::thread::sleep(Duration::from_millis(200));
    assert!(
        !ipc_files(&prefix).is_empty(),
        "a killed run leaves shared memory behind (else this test shows nothing)"
    );
    // ... and the next run cleans them up at its start.
    let r = launch_env(
        "launch/scenarios/thesis-known.toml",
        &dir.join("after"),
        &[],
        &envs,
    );
    assert_eq!(r.code, Some(0), "{}", r.stderr);
    assert_eq!(
        ipc_files(&prefix),
        Vec::<PathBuf>::new(),
        "stale files of the killed run"
    );
}

fn read_lines(path: &Path) -> usize {
    std::fs::read_to_string(path).map_or(0, |t| t.lines().count())
}

/// The pids whose parent is `pid` (from /proc).
fn children_of(pid: u32) -> Vec<u32> {
    let mut out = Vec::new();
    if let Ok(rd) = std::fs::read_dir("/proc") {
        for e in rd.flatten() {
            let Ok(p) = e.file_name().to_string_lossy().parse::<u32>() else {
                continue;
            };
            let stat = std::fs::read_to_string(format!("/proc/{p}/stat")).unwrap_or_default();
            // pid (comm) state ppid ...
            let after = stat.rsplit_once(')').map_or("", |(_, r)| r);
            let ppid = after.split_whitespace().nth(1).and_then(|x| x.parse().ok());
            if ppid == Some(pid) {
                out.push(p);
            }
        }
    }
    out
}

/// Issue 17, item 5: the planner killed at tick 50, with a request in flight. Before: the
/// supervisor resent it only after its 5 s timeout, and once in three runs the chain held 17
/// ticks and the mission ended `blocked` at tick 111 instead of completing. Now the request is
/// resent as soon as no planner holds it, and the chain flies exactly as in `stem sim`.
#[test]
fn a_planner_restart_changes_nothing_of_the_flight() {
    let dir = scratch_dir("graph-planner-kill");
    let sc = "launch/scenarios/thesis-known.toml";
    sim_to(sc, &dir.join("sim"), &[]);
    let out = dir.join("kill");
    let r = launch(sc, &out, &["--kill", "planner@50"]);
    assert_eq!(r.code, Some(0), "{}", r.stderr);
    let log = read(&out.join("logs").join("supervisor.log"));
    assert!(!log.contains("no answer from the planner in"), "{log}");
    assert!(
        read(&dir.join("sim").join("trajectory.csv")) == read(&out.join("trajectory.csv")),
        "the flight differs from stem sim's"
    );
}

/// Receive-side checks (issue 17): a hostile process of the same user publishes, on every
/// topic the control loop reads, a forged role, ticks far ahead of the physics' clock, NaN, a
/// wrong Nd, counts beyond capacity, and well-formed messages from a second publisher of a live
/// role (`stem-rogue`). Every one is dropped and recorded as a fault of the role it claims, and
/// the flight is `stem sim`'s to the byte: none was acted on.
#[test]
fn a_rogue_publisher_is_dropped_recorded_and_never_acted_on() {
    let dir = scratch_dir("graph-rogue");
    let sc = "launch/scenarios/thesis-known.toml";
    sim_to(sc, &dir.join("sim"), &[]);
    let out = dir.join("rogue");
    let run = format!("rogue-{}", std::process::id());
    let rogue = Command::new(stem_bin().with_file_name("stem-rogue"))
        .args([
            "--run",
            &run,
            "--nd",
            "3",
            "--after",
            "20",
            "--timeout",
            "120",
        ])
        .stderr(std::process::Stdio::piped())
        .spawn()
        .expect("stem-rogue starts");
    // The free space sleeps 2.5 s before tick 20 (within the watchdog): the rogue's window.
    let r = launch(sc, &out, &["--run", &run, "--stall", "freespace@20:2500"]);
    let rogue = rogue.wait_with_output().expect("stem-rogue ends");
    let rogue_err = String::from_utf8_lossy(&rogue.stderr);
    assert!(rogue.status.success(), "{rogue_err}");
    assert!(rogue_err.contains("round 3 sent"), "{rogue_err}");
    assert_eq!(r.code, Some(0), "{}", r.stderr);
    let (a, b) = (
        ticks_without_times(&dir.join("sim")),
        ticks_without_times(&out),
    );
    assert_eq!(a.len(), b.len(), "tick counts differ");
    for (x, y) in a.iter().zip(&b) {
        assert_eq!(x, y, "tick {} differs", x["tick"]);
    }
    assert!(
        read(&dir.join("sim").join("trajectory.csv")) == read(&out.join("trajectory.csv")),
        "the flight differs from stem sim's"
    );
    let s: Value = serde_json::from_str(&read(&out.join("summary.json"))).expect("summary");
    assert_eq!(s["outcome"], "completed");
    assert_eq!(s["safety"]["collisions"], 0);
    let faults = s["faults"].as_array().expect("faults");
    let expected = [
        ("rogue", "`reference` (its role is `rogue`", "physics"),
        ("mpc", "ahead of the physics' clock", "physics"),
        ("mpc", "not finite", "physics"),
        ("mpc", "a second publisher", "physics"),
        ("supervisor", "nd 4, expected 3", "mpc"),
        ("supervisor", "a second publisher", "freespace"),
        ("freespace", "polygons 8, expected 3", "mpc"),
        ("freespace", "ahead of the physics' clock", "mpc"),
        ("physics", "`state` (a second publisher", "lidar-1"),
        ("lidar-1", "rays 1441", "freespace"),
    ];
    for (role, cause, by) in expected {
        let hit = faults.iter().any(|f| {
            f["role"] == role
                && f["cause"].as_str().is_some_and(|c| c.contains(cause))
                && f["dropped"].as_u64().is_some_and(|n| (1..=3).contains(&n))
                && f["dropped_by"]
                    .as_array()
                    .is_some_and(|l| l.iter().any(|x| x == by))
        });
        assert!(
            hit,
            "no fault of {role} with `{cause}` dropped by {by}: {faults:#?}"
        );
    }
    assert!(
        r.stderr.contains("none acted on"),
        "the launcher names the dropped messages: {}",
        r.stderr
    );
}

#[test]
fn bad_graphs_and_flags_exit_2_with_one_message() {
    let dir = scratch_dir("graph-bad");
    let g = dir.join("bad.toml");
    std::fs::write(
        &g,
        "[[process]]\nrole = \"physics\"\ncomand = \"stem-physics\"\n",
    )
    .expect("write");
    let sc = workspace_path("launch/scenarios/thesis-known.toml");
    let sc = sc.display().to_string();
    let r = stem(["launch", &sc, "--graph", &g.display().to_string()]);
    assert_eq!(r.code, Some(2), "{}", r.stderr);
    assert!(!r.panicked());
    assert!(r.stderr.contains("bad.toml:"), "{}", r.stderr);
    assert!(r.stderr.contains("comand"), "{}", r.stderr);

    let r = stem(["launch", &sc, "--swap", "nosuch=foo"]);
    assert_eq!(r.code, Some(2), "{}", r.stderr);
    assert!(
        r.stderr.contains("nosuch") && r.stderr.contains("lidar-gs"),
        "{}",
        r.stderr
    );

    let r = stem(["launch", &sc, "--swap", "mpc"]);
    assert_eq!(r.code, Some(2), "{}", r.stderr);
    assert!(r.stderr.contains("ROLE=CMD"), "{}", r.stderr);

    let r = stem(["launch", &sc, "--rate", "fast"]);
    assert_eq!(r.code, Some(2), "{}", r.stderr);
    assert!(r.stderr.contains("lockstep"), "{}", r.stderr);

    let out = dir.join("nocmd");
    let r = stem([
        "launch",
        &sc,
        "--out",
        &out.display().to_string(),
        "--no-plots",
        "--swap",
        "mpc=/nonexistent/stem-mpc",
    ]);
    assert_eq!(r.code, Some(2), "{}", r.stderr);
    assert!(r.stderr.contains("cannot start"), "{}", r.stderr);
    // Found before any process starts (issue 17): no log of the roles before it.
    assert!(r.stderr.contains("nothing was started"), "{}", r.stderr);
    assert!(!out.join("logs").join("physics.log").exists());

    // A swapped process that rejects its arguments stops the graph before tick 0: exit 2.
    let r = stem([
        "launch",
        &sc,
        "--out",
        &dir.join("badarg").display().to_string(),
        "--no-plots",
        "--swap",
        "mpc=stem-mpc --no-such-flag",
    ]);
    assert_eq!(r.code, Some(2), "{}", r.stderr);
    assert!(r.stderr.contains("mpc exited"), "{}", r.stderr);
}

#[test]
fn lockstep_launch_matches_sim_with_the_tethered_plant_and_noise() {
    // State-estimate noise, LiDAR noise and dropouts, the disturbance observer, the tethered
    // plant's 1 ms substeps (several physics messages per tick) and its extra columns.
    let dir = scratch_dir("graph-lockstep-tethered");
    let (a, b) = (dir.join("sim"), dir.join("launch"));
    sim_to("launch/scenarios/thesis-known-tethered.toml", &a, &[]);
    let r = launch("launch/scenarios/thesis-known-tethered.toml", &b, &[]);
    assert_eq!(r.code, Some(0), "{}", r.stderr);
    assert_same_run(&a, &b);
    let header = read(&b.join("trajectory.csv"));
    assert!(
        header
            .lines()
            .next()
            .is_some_and(|h| h.starts_with("t,drone,x,y,vx,vy,tether_unwound")),
        "tether columns"
    );
    assert!(summary_without_timing(&b)["plant"]["max_tension"].as_f64() > Some(0.0));
}
