//! The chain across hosts (issue 22): `launch/graphs/hosts.toml` puts the ground station and
//! each drone on a host of its own, each an iceoryx2 domain, joined by `stem-bridge` over Zenoh
//! on loopback. The run is `stem sim`'s tick for tick; a killed bridge is a fault the chain
//! holds through; bad host input is refused before anything starts.

use serde_json::Value;
use std::path::{Path, PathBuf};

use stem_tests::{
    assert_same_run, read, scratch_dir, sim_to, stem_env, summary_without_timing, workspace_path,
};

const HOSTS: &str = "launch/graphs/hosts.toml";

fn launch_hosts(scenario: &str, out: &Path, extra: &[&str], prefix: &str) -> stem_tests::Run {
    launch_hosts_env(scenario, out, extra, prefix, &[])
}

/// [`launch_hosts`] with more environment variables for the graph's processes.
fn launch_hosts_env(
    scenario: &str,
    out: &Path,
    extra: &[&str],
    prefix: &str,
    envs: &[(&str, &str)],
) -> stem_tests::Run {
    let mut args: Vec<String> = vec![
        "launch".into(),
        workspace_path(scenario).display().to_string(),
        "--graph".into(),
        workspace_path(HOSTS).display().to_string(),
        "--out".into(),
        out.display().to_string(),
        "--no-plots".into(),
    ];
    args.extend(extra.iter().map(|s| s.to_string()));
    let mut all = vec![("STEM_IPC_PREFIX", prefix)];
    all.extend_from_slice(envs);
    let r = stem_env(&args, &all);
    assert!(!r.panicked(), "{}", r.stderr);
    r
}

/// STEM's iceoryx2 files of universe `prefix` in every domain: shared memory and each host's
/// root (the global id counter of iceoryx2 excepted).
fn ipc_files(prefix: &str, hosts: &[&str]) -> Vec<PathBuf> {
    let root = std::env::temp_dir()
        .join(format!("stem-{}", stem_tests::uid()))
        .join("iceoryx2");
    let mut dirs = vec![PathBuf::from("/dev/shm")];
    for h in hosts {
        dirs.push(root.join(h).join("services"));
        dirs.push(root.join(h).join("nodes"));
    }
    let mut out = Vec::new();
    for d in dirs {
        for e in std::fs::read_dir(d).into_iter().flatten().flatten() {
            let name = e.file_name().to_string_lossy().into_owned();
            if name.starts_with(prefix) && !name.ends_with("global_mgmt") {
                out.push(e.path());
            }
        }
    }
    out
}

/// thesis-known flown in scratch directory `name` by `stem sim` (`sim`) and by the hosts graph
/// (`hosts`, under IPC prefix `tag` and the process id, `envs` for its processes), which must
/// exit 0: the two run directories, the launch and the prefix.
fn sim_and_hosts(
    name: &str,
    tag: &str,
    envs: &[(&str, &str)],
) -> (PathBuf, PathBuf, stem_tests::Run, String) {
    let dir = scratch_dir(name);
    let (a, b) = (dir.join("sim"), dir.join("hosts"));
    let (prefix, _counters) = stem_tests::universe(tag);
    sim_to("launch/scenarios/thesis-known.toml", &a, &[]);
    let r = launch_hosts_env("launch/scenarios/thesis-known.toml", &b, &[], &prefix, envs);
    assert_eq!(r.code, Some(0), "{}\n{}", r.stdout, r.stderr);
    (a, b, r, prefix)
}

/// One GS host and one host per drone, bridged over Zenoh on loopback: outcome, phases,
/// `ticks.jsonl`, `trajectory.csv` and `summary.json` equal `stem sim`'s; every bridged topic
/// went through the bridges (each LiDAR's scans into the GS host, the state out to each drone),
/// and no shared memory of any host is left.
#[test]
fn the_hosts_graph_over_zenoh_writes_the_same_run_as_sim() {
    let (a, b, r, prefix) = sim_and_hosts("hosts-lockstep", "stemhost", &[]);
    assert!(
        r.stderr.contains("bridge-gs") && r.stderr.contains("bridge-drone-3"),
        "{}",
        r.stderr
    );
    assert_same_run(&a, &b);
    let s = summary_without_timing(&b);
    assert_eq!(s["outcome"], "completed");
    assert_eq!(s["safety"]["collisions"], 0);
    let ticks = s["ticks"].as_u64().expect("ticks");
    let gs = read(&b.join("logs/bridge-gs.log"));
    for i in 1..=3 {
        // Every tick's scan of each drone came into the GS host.
        let want = format!("scan/{i} 0 out / {ticks} in");
        assert!(gs.contains(&want), "{want} in:\n{gs}");
        let d = read(&b.join(format!("logs/bridge-drone-{i}.log")));
        assert!(d.contains(&format!("scan/{i} {ticks} out")), "{d}");
        assert!(d.contains("re-publishes `state` here"), "{d}");
    }
    let hosts = ["gs", "drone-1", "drone-2", "drone-3"];
    assert_eq!(ipc_files(&prefix, &hosts), Vec::<PathBuf>::new());
}

/// A drone host's bridge slow to open its proxies (300 ms before each resize): nothing that
/// host's LiDAR publishes is lost, because the GS re-publishes its scans, and the physics
/// starts, only once those proxies are in place. The run is `stem sim`'s, tick for tick (the
/// bridge once announced that it forwarded the scans before its proxies were open, and a
/// loaded machine lost drone 1's first scan: one held tick more than `stem sim`).
#[test]
fn a_drone_bridge_slow_to_open_its_proxies_loses_no_scan() {
    let (a, b, _, _) = sim_and_hosts(
        "hosts-slow-proxies",
        "stemhostq",
        &[("STEM_BRIDGE_RESIZE_DELAY", "drone-1:300")],
    );
    let physics = read(&b.join("logs/physics.log"));
    assert!(!physics.contains("is missing at tick"), "{physics}");
    assert_same_run(&a, &b);
    let ticks = summary_without_timing(&b)["ticks"].as_u64().expect("ticks");
    let gs = read(&b.join("logs/bridge-gs.log"));
    let want = format!("scan/1 0 out / {ticks} in");
    assert!(gs.contains(&want), "{want} in:\n{gs}");
}

/// Killing the bridge of a drone host mid-run (its link to the GS gone with it): the chain
/// holds, nothing collides, the fault is in the summary with its held ticks, the bridge is
/// restarted, and the mission completes.
#[test]
fn a_killed_drone_bridge_is_a_fault_the_chain_holds_through() {
    let dir = scratch_dir("hosts-kill");
    let (prefix, _counters) = stem_tests::universe("stemhostk");
    let out = dir.join("run");
    let r = launch_hosts(
        "launch/scenarios/thesis-known.toml",
        &out,
        &["--kill", "bridge-drone-2@40"],
        &prefix,
    );
    assert_eq!(r.code, Some(0), "{}\n{}", r.stdout, r.stderr);
    let s: Value = serde_json::from_str(&read(&out.join("summary.json"))).expect("summary");
    assert_eq!(s["outcome"], "completed", "{s}");
    assert_eq!(s["safety"]["collisions"], 0);
    assert_eq!(s["safety"]["polygon_violations"]["count"], 0, "{s}");
    let faults = s["faults"].as_array().cloned().unwrap_or_default();
    let f = faults
        .iter()
        .find(|f| f["role"] == "bridge-drone-2")
        .unwrap_or_else(|| panic!("no fault of the bridge: {s}"));
    // Killed when tick 40 is recorded; its exit is seen then or a tick or two later.
    let at = f["detected_tick"].as_u64().expect("detected");
    assert!((40..=43).contains(&at), "{f}");
    assert!(f["recovered_tick"].as_u64().is_some_and(|t| t > at), "{f}");
    assert!(f["held_ticks"].as_u64().is_some_and(|t| t >= 1), "{f}");
    assert!(
        f["cause"].as_str().is_some_and(|c| c.contains("SIGKILL")),
        "{f}"
    );
    assert!(r.stderr.contains("restart 1 of 3"), "{}", r.stderr);
}

/// A host the graph does not have, a graph whose processes name hosts only in part, and
/// `--host` on a one-host graph: exit 2, nothing started.
#[test]
fn bad_host_input_is_refused_before_anything_starts() {
    let dir = scratch_dir("hosts-bad");
    let (prefix, _counters) = stem_tests::universe("stemhostb");
    let r = launch_hosts(
        "launch/scenarios/thesis-known.toml",
        &dir.join("a"),
        &["--host", "drone-9"],
        &prefix,
    );
    assert_eq!(r.code, Some(2), "{}", r.stderr);
    assert!(
        r.stderr.contains("--host drone-9: not a host of the graph"),
        "{}",
        r.stderr
    );
    assert!(r.stderr.contains("hosts: gs, drone-1"), "{}", r.stderr);
    let text = read(&workspace_path(HOSTS)).replacen("host = \"gs\"\n", "", 1);
    let g = dir.join("partial.toml");
    std::fs::write(&g, text).expect("write graph");
    let r = stem_env(
        [
            "launch",
            &workspace_path("launch/scenarios/thesis-known.toml")
                .display()
                .to_string(),
            "--graph",
            &g.display().to_string(),
            "--out",
            &dir.join("b").display().to_string(),
        ],
        &[("STEM_IPC_PREFIX", prefix.as_str())],
    );
    assert_eq!(r.code, Some(2), "{}", r.stderr);
    assert!(
        r.stderr.contains("role `physics` has no `host`"),
        "{}",
        r.stderr
    );
    let r = stem_env(
        [
            "launch",
            &workspace_path("launch/scenarios/thesis-known.toml")
                .display()
                .to_string(),
            "--host",
            "gs",
            "--out",
            &dir.join("c").display().to_string(),
        ],
        &[("STEM_IPC_PREFIX", prefix.as_str())],
    );
    assert_eq!(r.code, Some(2), "{}", r.stderr);
    assert!(r.stderr.contains("names no hosts"), "{}", r.stderr);
}

/// The planner on a host of its own: the supervisor's requests (the first problem and the
/// replans around the mapped wall, with their mapped obstacles) and the planner's answers
/// cross the bridges as their messages' bytes; the run is `stem sim`'s tick for tick.
#[test]
fn a_planner_on_another_host_answers_across_the_bridges() {
    let dir = scratch_dir("hosts-planner");
    let text = read(&workspace_path(HOSTS)).replace(
        "role = \"planner\"\nhost = \"gs\"",
        "role = \"planner\"\nhost = \"planning\"",
    );
    assert!(text.contains("host = \"planning\""));
    let g = dir.join("hosts-planner.toml");
    std::fs::write(&g, text).expect("write graph");
    let (a, b) = (dir.join("sim"), dir.join("hosts"));
    let sc = "launch/scenarios/unknown-wall.toml";
    sim_to(sc, &a, &[]);
    let (prefix, _counters) = stem_tests::universe("stemhostp");
    let g = g.display().to_string();
    let mut args: Vec<String> = vec![
        "launch".into(),
        workspace_path(sc).display().to_string(),
        "--out".into(),
        b.display().to_string(),
        "--no-plots".into(),
        "--graph".into(),
        g,
    ];
    args.push("--rate".into());
    args.push("lockstep".into());
    let r = stem_env(&args, &[("STEM_IPC_PREFIX", prefix.as_str())]);
    assert_eq!(r.code, Some(0), "{}\n{}", r.stdout, r.stderr);
    assert_same_run(&a, &b);
    let s = summary_without_timing(&b);
    assert_eq!(s["outcome"], "completed");
    let p = read(&b.join("logs/bridge-planning.log"));
    assert!(
        p.contains("answers the plan requests of other hosts"),
        "{p}"
    );
    let answered: u64 = p
        .split("relayed plan ")
        .nth(1)
        .and_then(|t| t.split(' ').next())
        .and_then(|n| n.parse().ok())
        .unwrap_or(0);
    // The first target's problem and at least one replan round the wall.
    assert!(answered >= 2, "{p}");
    let gs = read(&b.join("logs/bridge-gs.log"));
    assert!(
        gs.contains("serves the planner of another host here"),
        "{gs}"
    );
}

/// A cut link: the bridge of a drone host closes its Zenoh session at tick 40 for 3 s
/// (`--stall` on a bridge) and opens a new one. The chain holds (the physics' watchdog holds
/// the ticks the drone's scans miss), nothing collides, the silent link is a fault in the
/// summary with the ticks it lasted, and the mission completes once the link is back.
#[test]
fn a_cut_link_is_a_fault_the_chain_holds_through_and_the_run_resumes() {
    let dir = scratch_dir("hosts-cut");
    let (prefix, _counters) = stem_tests::universe("stemhostc");
    let out = dir.join("run");
    // `stem ps` sees every host's nodes while the run goes on (looked at until the launch
    // returns, however slow the machine: a 60 s budget once ran out on a loaded one).
    let done = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    let watcher = {
        let prefix = prefix.clone();
        let done = std::sync::Arc::clone(&done);
        std::thread::spawn(move || {
            while !done.load(std::sync::atomic::Ordering::Acquire) {
                let ps = stem_env(["ps", "--json"], &[("STEM_IPC_PREFIX", prefix.as_str())]);
                let hosts: Vec<String> = ps
                    .stdout
                    .lines()
                    .filter_map(|l| serde_json::from_str::<Value>(l).ok())
                    .filter(|v| v["state"] == "alive")
                    .filter_map(|v| v["host"].as_str().map(String::from))
                    .collect();
                if hosts.iter().any(|h| h == "drone-2") && hosts.iter().any(|h| h == "gs") {
                    return true;
                }
                std::thread::sleep(std::time::Duration::from_millis(200));
            }
            false
        })
    };
    let r = launch_hosts(
        "launch/scenarios/thesis-known.toml",
        &out,
        &["--stall", "bridge-drone-2@40:3000", "--watchdog", "1"],
        &prefix,
    );
    done.store(true, std::sync::atomic::Ordering::Release);
    assert_eq!(r.code, Some(0), "{}\n{}", r.stdout, r.stderr);
    assert!(
        watcher.join().unwrap_or(false),
        "stem ps never listed the nodes of hosts gs and drone-2"
    );
    let s: Value = serde_json::from_str(&read(&out.join("summary.json"))).expect("summary");
    assert_eq!(s["outcome"], "completed", "{s}");
    assert_eq!(s["safety"]["collisions"], 0);
    assert_eq!(s["safety"]["polygon_violations"]["count"], 0, "{s}");
    let faults = s["faults"].as_array().cloned().unwrap_or_default();
    let link = faults
        .iter()
        .find(|f| {
            f["role"] == "bridge-drone-2"
                && f["cause"]
                    .as_str()
                    .is_some_and(|c| c.contains("link to host `drone-2` was silent"))
        })
        .unwrap_or_else(|| panic!("no link fault: {s}"));
    let (from, to) = (
        link["detected_tick"].as_u64().expect("detected"),
        link["recovered_tick"].as_u64().expect("recovered"),
    );
    assert!(from >= 40 && to > from, "{link}");
    // The ticks the drone's LiDAR missed were held by the physics.
    assert!(
        faults
            .iter()
            .any(|f| f["role"] == "lidar-2" && f["held_ticks"].as_u64().is_some_and(|h| h >= 1)),
        "{s}"
    );
    let log = read(&out.join("logs/bridge-drone-2.log"));
    assert!(log.contains("the link is cut at tick"), "{log}");
    assert!(log.contains("the link is back"), "{log}");
}

/// One launcher per computer (`stem launch --host NAME`, four of them on this machine, the
/// endpoints from the graph's `[[host]]` entries on loopback): the GS host records the run,
/// the drone hosts run their LiDAR and bridge and end when the run ends; the run is
/// `stem sim`'s tick for tick.
#[test]
fn one_launcher_per_host_flies_the_run_of_sim() {
    let dir = scratch_dir("hosts-split");
    let port = std::net::TcpListener::bind("127.0.0.1:0")
        .and_then(|l| l.local_addr())
        .expect("a free port")
        .port();
    let text = read(&workspace_path(HOSTS))
        .replace(
            "listen = [\"tcp/0.0.0.0:7447\"]",
            &format!("listen = [\"tcp/127.0.0.1:{port}\"]"),
        )
        .replace(
            "connect = [\"tcp/ground-station.local:7447\"]",
            &format!("connect = [\"tcp/127.0.0.1:{port}\"]"),
        );
    assert!(text.contains(&format!("127.0.0.1:{port}")));
    let g = dir.join("hosts-loopback.toml");
    std::fs::write(&g, text).expect("write graph");
    let sc = workspace_path("launch/scenarios/thesis-known.toml");
    let (prefix, _counters) = stem_tests::universe("stemhosts");
    let run = format!("split{}", std::process::id());
    let start = |host: &str| {
        std::process::Command::new(stem_tests::stem_bin())
            .current_dir(stem_tests::workspace_root())
            .arg("launch")
            .arg(&sc)
            .arg("--graph")
            .arg(&g)
            .args(["--host", host, "--run", &run, "--no-plots", "--out"])
            .arg(dir.join(host))
            .env("STEM_IPC_PREFIX", &prefix)
            .stdout(std::process::Stdio::piped())
            .stderr(std::process::Stdio::piped())
            .spawn()
            .expect("stem launch starts")
    };
    let children: Vec<(String, std::process::Child)> = ["gs", "drone-1", "drone-2", "drone-3"]
        .iter()
        .map(|h| (h.to_string(), start(h)))
        .collect();
    let mut codes = Vec::new();
    for (h, c) in children {
        let o = c.wait_with_output().expect("stem launch ends");
        codes.push((
            h,
            o.status.code(),
            String::from_utf8_lossy(&o.stderr).into_owned(),
        ));
    }
    for (h, code, err) in &codes {
        assert_eq!(*code, Some(0), "host {h}:\n{err}");
    }
    let a = dir.join("sim");
    sim_to("launch/scenarios/thesis-known.toml", &a, &[]);
    assert_same_run(&a, &dir.join("gs"));
    assert!(
        codes[1].2.contains("host `drone-1` of run"),
        "{}",
        codes[1].2
    );
}
