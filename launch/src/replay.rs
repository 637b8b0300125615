//! `stem replay RUN.mcap --role ROLE [--role ROLE]... [--out DIR]`: re-runs the process graph of
//! a recording with ROLE played back from it (`stem-replay`, in lockstep) and says whether the
//! new run is the recorded one, tick for tick (issue 21).
//!
//! The scenario is the one the recording carries (`scenario.toml`, attached by `stem sim` and
//! `stem launch`), or `--scenario FILE`. Roles: `lidar-N`, `lidar-gs`, `lidar` (every LiDAR)
//! and `freespace`. The other stages run live: replaying the LiDARs re-runs the free space,
//! the supervisor and the MPC against the recorded scans.
//!
//! Exit codes: 0 the replayed run is the recorded one (every tick's `/state`); 3 it differs
//! (the first tick that differs is printed); 2 a corrupt or truncated recording, an unknown
//! role, no scenario; otherwise that of the launch.

use crate::CliError;
use std::path::{Path, PathBuf};

/// Arguments of `stem replay`.
#[derive(clap::Args, Debug)]
pub struct ReplayArgs {
    /// The recording (`run.mcap`).
    pub recording: PathBuf,
    /// Role to play back from the recording: `lidar-N`, `lidar-gs`, `lidar` (all) or
    /// `freespace`; repeat for several.
    #[arg(long = "role", required = true)]
    pub roles: Vec<String>,
    /// Scenario file (default: the one the recording carries).
    #[arg(long)]
    pub scenario: Option<PathBuf>,
    /// Run directory of the new run (default `runs/replay-<time>`).
    #[arg(long)]
    pub out: Option<PathBuf>,
}

/// What a whole recording gives a replay: the scenario text it carries (if any) and the
/// `/state` message of every tick.
pub struct Recording {
    /// The attached `scenario.toml`.
    pub scenario: Option<String>,
    /// `/state` payloads in tick order.
    pub states: Vec<Vec<u8>>,
}

/// Reads a whole recording; a file that is not MCAP, or ends before its footer (a killed
/// run), is [`CliError::Input`].
pub fn read_recording(path: &Path) -> Result<Recording, CliError> {
    let bad = |m: String| CliError::Input(format!("{}: {m}", path.display()));
    let bytes = std::fs::read(path).map_err(|e| bad(e.to_string()))?;
    if !bytes.starts_with(mcap::MAGIC) {
        return Err(bad("not an MCAP file (no MCAP magic at its start)".into()));
    }
    let mut scenario = None;
    let records = mcap::read::LinearReader::new(&bytes).map_err(|e| bad(e.to_string()))?;
    for r in records {
        let r = r.map_err(|e| {
            bad(format!(
                "corrupt or truncated ({e}); a killed run's recording cannot be replayed whole"
            ))
        })?;
        if let mcap::records::Record::Attachment { header, data, .. } = r
            && header.name == crate::mcaplog::SCENARIO_ATTACHMENT
        {
            scenario = Some(String::from_utf8_lossy(&data).into_owned());
        }
    }
    let mut states = Vec::new();
    for m in mcap::MessageStream::new(&bytes).map_err(|e| bad(e.to_string()))? {
        let m = m.map_err(|e| bad(format!("corrupt ({e})")))?;
        if m.channel.topic == "/state" {
            states.push(m.data.into_owned());
        }
    }
    if states.is_empty() {
        return Err(bad("no /state message: not a stem recording".into()));
    }
    Ok(Recording { scenario, states })
}

/// Runs `stem replay`; returns the exit code.
pub fn run(args: &ReplayArgs) -> Result<u8, CliError> {
    let rec = read_recording(&args.recording)?;
    let from = std::path::absolute(&args.recording)
        .map_err(|e| CliError::Input(format!("{}: {e}", args.recording.display())))?;
    let out = args
        .out
        .clone()
        .unwrap_or_else(|| crate::sim::default_run_dir("replay"));
    std::fs::create_dir_all(&out)
        .map_err(|e| CliError::Input(format!("{}: {e}", out.display())))?;
    let scenario_path = match (&args.scenario, &rec.scenario) {
        (Some(p), _) => p.clone(),
        (None, Some(text)) => {
            let p = out.join("scenario.toml");
            std::fs::write(&p, text)
                .map_err(|e| CliError::Input(format!("{}: {e}", p.display())))?;
            p
        }
        (None, None) => {
            return Err(CliError::Input(format!(
                "{}: carries no scenario; give it with --scenario FILE",
                args.recording.display()
            )));
        }
    };
    let scenario = stem_core::scenario::Scenario::load(&scenario_path)
        .map_err(|e| CliError::Input(e.to_string()))?;
    let mut roles: Vec<String> = Vec::new();
    for r in &args.roles {
        if r == "lidar" {
            roles.extend((1..=scenario.nd()).map(|i| format!("lidar-{i}")));
            if scenario.lidar.ground_station {
                roles.push("lidar-gs".into());
            }
        } else if r == "freespace"
            || r == "lidar-gs"
            || r.strip_prefix("lidar-")
                .and_then(|n| n.parse::<usize>().ok())
                .is_some_and(|i| (1..=scenario.nd()).contains(&i))
        {
            roles.push(r.clone());
        } else {
            return Err(CliError::Input(format!(
                "--role {r}: stem replay plays lidar-1..lidar-{}, lidar-gs, lidar (all) and freespace",
                scenario.nd()
            )));
        }
    }
    let exe = std::env::current_exe().map_err(|e| CliError::Internal(e.to_string()))?;
    let mut cmd = std::process::Command::new(exe);
    cmd.arg("launch")
        .arg(&scenario_path)
        .arg("--out")
        .arg(&out)
        .arg("--no-plots");
    for r in &roles {
        let role_flag = if r == "freespace" {
            " --role freespace".to_string()
        } else {
            String::new()
        };
        cmd.arg("--swap").arg(format!(
            "{r}=stem-replay --from {}{role_flag}",
            from.display()
        ));
    }
    let status = cmd
        .status()
        .map_err(|e| CliError::Internal(format!("stem launch: {e}")))?;
    let code = status.code().unwrap_or(1);
    if code != 0 && code != 3 {
        return Ok(u8::try_from(code).unwrap_or(1));
    }
    let new = read_recording(&out.join("run.mcap"))?;
    let n = rec.states.len().max(new.states.len());
    let first_diff = (0..n).find(|&k| rec.states.get(k) != new.states.get(k));
    match first_diff {
        None => {
            println!(
                "stem replay: {} played back; all {n} ticks the same as the recording",
                roles.join(", ")
            );
            Ok(0)
        }
        Some(k) => {
            println!(
                "stem replay: {} played back; the run differs from the recording from tick {k} \
                 (recorded {} ticks, replayed {})",
                roles.join(", "),
                rec.states.len(),
                new.states.len()
            );
            Ok(3)
        }
    }
}
