//! `run.mcap` (issue 21): read back with an independent reader (the `mcap` crate's streaming
//! reader, not the writer that wrote it), the graph's file equal to `stem sim`'s, a killed run
//! still readable, and the live view over the Foxglove WebSocket protocol.

use foxglove::Decode;
use foxglove::messages::{LaserScan, SceneUpdate};
use serde_json::Value;
use std::collections::BTreeMap;
use std::io::{BufRead, BufReader};
use std::path::Path;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};
use stem_core::scenario::Scenario;
use stem_tests::{scratch_dir, sim_to, stem, stem_bin, workspace_path, workspace_root};

/// One message as read back: log time and bytes.
type Msgs = BTreeMap<String, Vec<(u64, Vec<u8>)>>;

/// Every message of `path` by topic, with the schema name of each topic; stops at the first
/// record that cannot be read (a truncated file) and says how many were read before it.
fn read_mcap(path: &Path) -> (Msgs, BTreeMap<String, String>, Option<String>) {
    let bytes = std::fs::read(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let mut msgs = Msgs::new();
    let mut schemas = BTreeMap::new();
    let mut error = None;
    let stream = mcap::MessageStream::new(&bytes).expect("an MCAP file (magic)");
    for m in stream {
        match m {
            Ok(m) => {
                let topic = m.channel.topic.clone();
                let schema = m
                    .channel
                    .schema
                    .as_ref()
                    .map_or(String::new(), |s| s.name.clone());
                schemas.insert(topic.clone(), schema);
                msgs.entry(topic)
                    .or_default()
                    .push((m.log_time, m.data.into_owned()));
            }
            Err(e) => {
                error = Some(e.to_string());
                break;
            }
        }
    }
    (msgs, schemas, error)
}

fn ticks(dir: &Path) -> Vec<Value> {
    std::fs::read_to_string(dir.join("ticks.jsonl"))
        .expect("ticks.jsonl")
        .lines()
        .map(|l| serde_json::from_str(l).expect("a JSON line"))
        .collect()
}

/// The per-tick topics and their schemas for a chain of `nd` drones with a GS LiDAR.
fn expected_topics(nd: usize) -> Vec<(String, &'static str)> {
    let mut t: Vec<(String, &str)> = vec![
        ("/scene".into(), "foxglove.SceneUpdate"),
        ("/state".into(), "stem.State"),
        ("/reference".into(), "stem.Reference"),
        ("/directive".into(), "stem.Directive"),
        ("/times".into(), "stem.StageTimes"),
        ("/lidar/gs".into(), "foxglove.LaserScan"),
    ];
    for i in 1..=nd {
        t.push((format!("/lidar/drone-{i}"), "foxglove.LaserScan"));
    }
    t
}

#[test]
fn sim_writes_a_run_mcap_with_every_channel_one_message_per_tick_and_the_scene() {
    let dir = scratch_dir("mcap-sim");
    let name = "launch/scenarios/thesis-unknown-occluding.toml";
    sim_to(name, &dir, &[]);
    let scenario = Scenario::load(&workspace_path(name)).expect("scenario");
    let (msgs, schemas, error) = read_mcap(&dir.join("run.mcap"));
    assert_eq!(error, None, "a finished file reads to its end");
    let recs = ticks(&dir);
    let n = recs.len();
    assert!(n > 10);
    for (topic, schema) in expected_topics(scenario.nd()) {
        assert_eq!(
            schemas.get(&topic).map(String::as_str),
            Some(schema),
            "{topic}"
        );
        let m = &msgs[&topic];
        assert_eq!(m.len(), n, "{topic}: one message per tick");
        // Stamped with simulated time, in order.
        for (k, (t, _)) in m.iter().enumerate() {
            let want = (recs[k]["t"].as_f64().expect("t") * 1e9).round() as u64;
            assert_eq!(*t, want, "{topic} tick {k}");
        }
        assert!(m.windows(2).all(|w| w[0].0 < w[1].0), "{topic}: monotone");
    }
    assert_eq!(msgs["/summary"].len(), 1);
    assert_eq!(msgs["/faults"].len(), 1);
    // The MPC's counters ride with each reference.
    let last: Value = serde_json::from_slice(&msgs["/reference"][n - 1].1).expect("JSON");
    assert!(last["stats"]["fallback_ticks"].is_u64(), "{last}");
    let summary: Value = serde_json::from_slice(&msgs["/summary"][0].1).expect("JSON summary");
    assert_eq!(summary["ticks"].as_u64(), Some(n as u64));
    // The JSON state of each tick is the tick's record.
    for (k, (_, data)) in msgs["/state"].iter().enumerate() {
        let v: Value = serde_json::from_slice(data).expect("JSON state");
        assert_eq!(v["positions"], recs[k]["positions"], "tick {k}");
    }
    // The scene of tick 0: every obstacle of the scenario (known and unknown, with its size
    // and place), the chain where the scenario starts it, the tethers ending at the GS.
    let scene = SceneUpdate::decode(&msgs["/scene"][0].1[..]).expect("a SceneUpdate");
    let by_id: BTreeMap<&str, _> = scene.entities.iter().map(|e| (e.id.as_str(), e)).collect();
    for (k, o) in scenario.obstacles.iter().enumerate() {
        let kind = if o.known { "known" } else { "unknown" };
        let e = by_id
            .get(format!("obstacle/{kind}/{}", k + 1).as_str())
            .unwrap_or_else(|| panic!("obstacle {} in the scene", k + 1));
        let c = &e.cylinders[0];
        let (a, b) = o.ellipse.semi_axes();
        let size = c.size.as_ref().expect("size");
        let at = c
            .pose
            .as_ref()
            .and_then(|p| p.position.as_ref())
            .expect("pose");
        assert!((size.x - 2.0 * a).abs() < 1e-12 && (size.y - 2.0 * b).abs() < 1e-12);
        assert!((at.x - o.ellipse.center().x).abs() < 1e-12);
        assert!((at.y - o.ellipse.center().y).abs() < 1e-12);
    }
    let drones = &by_id["drones"].spheres;
    assert_eq!(drones.len(), scenario.nd());
    for (s, p) in drones.iter().zip(&scenario.initial) {
        let at = s
            .pose
            .as_ref()
            .and_then(|p| p.position.as_ref())
            .expect("pose");
        assert!((at.x - p.x).abs() < 1e-9 && (at.y - p.y).abs() < 1e-9);
    }
    let chain = &by_id["tethers"].lines[0].points;
    let gs = chain.last().expect("points");
    assert!((gs.x - scenario.ground_station.x).abs() < 1e-12);
    assert_eq!(chain.len(), scenario.nd() + 1);
    // The free space's LP ellipse of every tether, `ellipse/J`, as the tick's record holds it.
    let rows = recs[0]["ellipses"].as_array().expect("ellipses");
    assert_eq!(rows.len(), scenario.nd());
    for (j, row) in rows.iter().enumerate() {
        let row: Vec<f64> = row
            .as_array()
            .expect("an ellipse")
            .iter()
            .filter_map(Value::as_f64)
            .collect();
        let c = &by_id[format!("ellipse/{}", j + 1).as_str()].cylinders[0];
        let size = c.size.as_ref().expect("size");
        let at = c
            .pose
            .as_ref()
            .and_then(|p| p.position.as_ref())
            .expect("pose");
        assert_eq!([at.x, at.y], [row[0], row[1]], "tether {}", j + 1);
        assert_eq!([size.x, size.y], [2.0 * row[2], 2.0 * row[3]]);
    }
    // `stem show RUN.mcap` draws a tick from the file alone; a tick not recorded, and a file
    // that is no MCAP, exit 2 with one message.
    let png = dir.join("tick-3.png");
    let mcap_arg = dir.join("run.mcap").display().to_string();
    let r = stem([
        "show",
        &mcap_arg,
        "--tick",
        "3",
        "--out",
        &png.display().to_string(),
    ]);
    assert_eq!(r.code, Some(0), "{}", r.stderr);
    let bytes = std::fs::read(&png).expect("a PNG");
    assert!(bytes.len() > 10_000 && bytes.starts_with(b"\x89PNG"));
    let r = stem([
        "show",
        &mcap_arg,
        "--tick",
        "999999",
        "--out",
        &png.display().to_string(),
    ]);
    assert_eq!(r.code, Some(2));
    assert!(r.stderr.contains("not recorded"), "{}", r.stderr);
    let junk = dir.join("junk.mcap");
    std::fs::write(&junk, b"this is not an mcap file").expect("write");
    let r = stem([
        "show",
        &junk.display().to_string(),
        "--out",
        &png.display().to_string(),
    ]);
    assert_eq!(r.code, Some(2));
    assert!(r.stderr.contains("not an MCAP file"), "{}", r.stderr);
    // A scan of tick 0: one range per ray, from the leader.
    let scan = LaserScan::decode(&msgs["/lidar/drone-1"][0].1[..]).expect("a LaserScan");
    assert_eq!(scan.ranges.len(), scenario.lidar.rays);
    let o = scan.pose.and_then(|p| p.position).expect("pose");
    assert!((o.x - scenario.initial[0].x).abs() < 1e-9);
}

#[test]
fn the_graph_writes_the_same_run_mcap_as_sim() {
    let dir = scratch_dir("mcap-graph");
    let name = "launch/scenarios/thesis-known.toml";
    let (a, b) = (dir.join("sim"), dir.join("launch"));
    sim_to(name, &a, &[]);
    let r = stem([
        "launch",
        &workspace_path(name).display().to_string(),
        "--out",
        &b.display().to_string(),
        "--no-plots",
    ]);
    assert_eq!(r.code, Some(0), "{}", r.stderr);
    let (ma, _, ea) = read_mcap(&a.join("run.mcap"));
    let (mb, _, eb) = read_mcap(&b.join("run.mcap"));
    assert_eq!((ea, eb), (None, None));
    assert_eq!(
        ma.keys().collect::<Vec<_>>(),
        mb.keys().collect::<Vec<_>>(),
        "the same channels"
    );
    for (topic, xs) in &ma {
        if topic == "/times" || topic == "/summary" {
            continue; // wall-clock stage times
        }
        assert_eq!(xs.len(), mb[topic].len(), "{topic}");
        for (k, (x, y)) in xs.iter().zip(&mb[topic]).enumerate() {
            assert!(x == y, "{topic}: message {k} differs");
        }
    }
    // `--no-mcap` writes none.
    let c = dir.join("none");
    sim_to(name, &c, &["--no-mcap"]);
    assert!(!c.join("run.mcap").exists());
    assert!(c.join("ticks.jsonl").is_file());
}

/// Starts `stem sim --live 127.0.0.1:0 SCENARIO` (real-time pacing) and returns the child and
/// the address it serves on, read from its stderr.
fn live_sim(out: &Path, extra: &[&str]) -> (std::process::Child, String) {
    live("sim", out, extra)
}

/// Starts `stem COMMAND thesis-known --live 127.0.0.1:0` and returns the child and the address
/// it serves on, read from its stderr.
fn live(command: &str, out: &Path, extra: &[&str]) -> (std::process::Child, String) {
    let sc = workspace_path("launch/scenarios/thesis-known.toml");
    let mut child = Command::new(stem_bin())
        .current_dir(workspace_root())
        .args([
            command,
            &sc.display().to_string(),
            "--out",
            &out.display().to_string(),
        ])
        .args(["--no-plots", "--live", "127.0.0.1:0"])
        .args(extra)
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .expect("stem sim starts");
    let stderr = child.stderr.take().expect("stderr");
    let (tx, rx) = std::sync::mpsc::channel();
    std::thread::spawn(move || {
        for line in BufReader::new(stderr).lines().map_while(Result::ok) {
            if let Some(rest) = line.split("live on ws://").nth(1) {
                let addr = rest
                    .split_whitespace()
                    .next()
                    .unwrap_or_default()
                    .to_string();
                let _ = tx.send(addr);
            }
        }
    });
    let addr = rx
        .recv_timeout(Duration::from_secs(30))
        .expect("stem sim says where it serves");
    (child, addr)
}

#[test]
fn a_killed_run_leaves_an_mcap_readable_up_to_its_last_tick() {
    let dir = scratch_dir("mcap-killed");
    // Paced in real time (0.5 s a tick) by the live view: killed after a few ticks.
    let (mut child, _) = live_sim(&dir, &[]);
    let deadline = Instant::now() + Duration::from_secs(60);
    while ticks_written(&dir) < 4 && Instant::now() < deadline {
        std::thread::sleep(Duration::from_millis(100));
    }
    let _ = child.kill();
    let _ = child.wait();
    let written = ticks_written(&dir);
    assert!(written >= 4, "ticks written before the kill: {written}");
    let (msgs, _, error) = read_mcap(&dir.join("run.mcap"));
    assert!(error.is_some(), "a killed file has no footer");
    // Every tick flushed before the kill is there, on every per-tick channel.
    for topic in ["/scene", "/state", "/reference", "/directive", "/times"] {
        let got = msgs.get(topic).map_or(0, Vec::len);
        assert!(
            got >= written - 1 && got <= written + 1,
            "{topic}: {got} of {written}"
        );
    }
    assert!(!msgs.contains_key("/summary"));
}

fn ticks_written(dir: &Path) -> usize {
    std::fs::read_to_string(dir.join("ticks.jsonl")).map_or(0, |t| t.lines().count())
}

#[test]
fn a_client_of_the_live_view_receives_scene_and_state_messages() {
    let dir = scratch_dir("mcap-live");
    let (child, addr) = live_sim(&dir, &["--no-mcap"]);
    receive_scene_and_state(child, &addr, 3);
}

/// The same from the process graph (`stem launch --live`, paced in real time), which is then
/// stopped with Ctrl-C.
#[test]
fn a_client_of_the_graphs_live_view_receives_scene_and_state_messages() {
    let dir = scratch_dir("mcap-live-graph");
    let (child, addr) = live("launch", &dir, &["--rate", "realtime"]);
    receive_scene_and_state(child, &addr, 3);
}

/// Connects to the live view on `addr`, subscribes to `/scene` and `/state`, checks one of each
/// (a chain of `nd` drones), then stops `child` (SIGINT, as Ctrl-C).
fn receive_scene_and_state(mut child: std::process::Child, addr: &str, nd: usize) {
    use tungstenite::client::IntoClientRequest;
    let mut req = format!("ws://{addr}")
        .into_client_request()
        .expect("a request");
    req.headers_mut().insert(
        "Sec-WebSocket-Protocol",
        "foxglove.sdk.v1".parse().expect("a header"),
    );
    let (mut ws, _) = tungstenite::connect(req).expect("the live view accepts a client");
    let mut channels: BTreeMap<String, u64> = BTreeMap::new();
    let mut subscribed = false;
    let mut got: BTreeMap<u32, Vec<Vec<u8>>> = BTreeMap::new();
    let deadline = Instant::now() + Duration::from_secs(60);
    while Instant::now() < deadline && got.len() < 2 {
        let msg = ws.read().expect("a message");
        match msg {
            tungstenite::Message::Text(t) => {
                let v: Value = serde_json::from_str(t.as_str()).expect("JSON");
                if v["op"] == "advertise" {
                    for c in v["channels"].as_array().into_iter().flatten() {
                        channels.insert(
                            c["topic"].as_str().unwrap_or_default().to_string(),
                            c["id"].as_u64().unwrap_or(0),
                        );
                    }
                }
            }
            // Message data: opcode 1, subscription id (u32), log time (u64), payload.
            tungstenite::Message::Binary(b) if b.first() == Some(&1) && b.len() >= 13 => {
                let sub = u32::from_le_bytes([b[1], b[2], b[3], b[4]]);
                got.entry(sub).or_default().push(b[13..].to_vec());
            }
            _ => {}
        }
        if !subscribed && channels.contains_key("/scene") && channels.contains_key("/state") {
            let sub = serde_json::json!({ "op": "subscribe", "subscriptions": [
                { "id": 1, "channelId": channels["/scene"] },
                { "id": 2, "channelId": channels["/state"] },
            ]});
            ws.send(tungstenite::Message::text(sub.to_string()))
                .expect("subscribe");
            subscribed = true;
        }
    }
    let _ = Command::new("kill")
        .args(["-INT", &child.id().to_string()])
        .status();
    let stopped = Instant::now();
    while child.try_wait().ok().flatten().is_none() && stopped.elapsed() < Duration::from_secs(20) {
        std::thread::sleep(Duration::from_millis(50));
    }
    let _ = child.kill();
    let _ = child.wait();
    assert!(subscribed, "advertised: {channels:?}");
    let scene = SceneUpdate::decode(&got[&1][0][..]).expect("a SceneUpdate over the wire");
    assert!(scene.entities.iter().any(|e| e.id == "drones"));
    let state: Value = serde_json::from_slice(&got[&2][0]).expect("a JSON state");
    assert_eq!(state["positions"].as_array().map(Vec::len), Some(nd));
}

/// Replaying the free space and every LiDAR of a recording of `thesis-unknown-occluding`
/// (the scans that find the unknown obstacle, the polygons that keep the chain off it) in the
/// process graph flies the recorded run again, tick for tick.
#[test]
fn replaying_the_free_space_and_the_lidars_reproduces_the_run_tick_for_tick() {
    let dir = scratch_dir("mcap-replay");
    let (a, b) = (dir.join("rec"), dir.join("replay"));
    sim_to("launch/scenarios/thesis-unknown-occluding.toml", &a, &[]);
    let rec = a.join("run.mcap").display().to_string();
    let r = stem([
        "replay",
        &rec,
        "--role",
        "lidar",
        "--role",
        "freespace",
        "--out",
        &b.display().to_string(),
    ]);
    assert_eq!(r.code, Some(0), "{}\n{}", r.stdout, r.stderr);
    assert!(
        r.stdout.contains("the same as the recording"),
        "{}",
        r.stdout
    );
    let strip = |dir: &Path| -> Vec<Value> {
        ticks(dir)
            .into_iter()
            .map(|mut v| {
                v.as_object_mut().map(|o| o.remove("times_ms"));
                v
            })
            .collect()
    };
    assert_eq!(strip(&a), strip(&b));
    let traj = |d: &Path| std::fs::read_to_string(d.join("trajectory.csv")).expect("csv");
    assert!(traj(&a) == traj(&b), "trajectory.csv differs");
    // The replay's processes ran in place of the roles.
    let log = std::fs::read_to_string(b.join("logs").join("freespace.log")).unwrap_or_default();
    assert!(!log.contains("error"), "{log}");
}

/// A recording that is no MCAP, or ends early (a killed run), and a role that cannot be
/// replayed, exit 2 with one message and run nothing.
#[test]
fn a_corrupt_or_truncated_recording_given_to_stem_replay_exits_2() {
    let dir = scratch_dir("mcap-replay-bad");
    let a = dir.join("rec");
    sim_to("launch/scenarios/thesis-known.toml", &a, &[]);
    let whole = std::fs::read(a.join("run.mcap")).expect("run.mcap");
    let cut = dir.join("cut.mcap");
    std::fs::write(&cut, &whole[..whole.len() / 2]).expect("write");
    let junk = dir.join("junk.mcap");
    std::fs::write(&junk, b"not an mcap at all").expect("write");
    let out = dir.join("out").display().to_string();
    for (file, says) in [(&cut, "corrupt or truncated"), (&junk, "not an MCAP file")] {
        let r = stem([
            "replay",
            &file.display().to_string(),
            "--role",
            "freespace",
            "--out",
            &out,
        ]);
        assert_eq!(r.code, Some(2), "{}", r.stderr);
        assert!(r.stderr.contains(says), "{}", r.stderr);
        assert!(!Path::new(&out).join("ticks.jsonl").exists(), "nothing ran");
    }
    let r = stem([
        "replay",
        &a.join("run.mcap").display().to_string(),
        "--role",
        "mpc",
        "--out",
        &out,
    ]);
    assert_eq!(r.code, Some(2));
    assert!(r.stderr.contains("--role mpc"), "{}", r.stderr);
}
