//! `stem ps`: the live runs of this user, their roles, PIDs and state (issue 20).

use crate::CliError;
use std::collections::BTreeMap;

/// Arguments of `stem ps`.
#[derive(clap::Args, Debug)]
pub struct PsArgs {
    /// Print JSON (one object per node) instead of the table.
    #[arg(long)]
    pub json: bool,
}

/// Lists every iceoryx2 node under this user's STEM prefix, grouped by run.
pub fn run(args: &PsArgs) -> Result<u8, CliError> {
    let nodes = stem_runtime::nodes().map_err(|e| CliError::Internal(e.to_string()))?;
    if args.json {
        for n in &nodes {
            println!(
                "{}",
                serde_json::json!({
                    "run": n.run, "role": n.role, "pid": n.pid,
                    "executable": n.executable, "state": n.state,
                })
            );
        }
        return Ok(0);
    }
    if nodes.is_empty() {
        println!("no STEM processes of this user (prefix {})", prefix());
        return Ok(0);
    }
    let mut runs: BTreeMap<&str, Vec<&stem_runtime::NodeInfo>> = BTreeMap::new();
    for n in &nodes {
        runs.entry(n.run.as_str()).or_default().push(n);
    }
    for (run, ns) in runs {
        let alive = ns.iter().filter(|n| n.state == "alive").count();
        let name = if run.is_empty() { "(no run)" } else { run };
        println!("run {name}: {alive} of {} nodes alive", ns.len());
        println!("  {:<14} {:>8}  {:<12} executable", "role", "pid", "state");
        for n in ns {
            let pid = n.pid.map_or_else(|| "-".into(), |p| p.to_string());
            println!(
                "  {:<14} {pid:>8}  {:<12} {}",
                n.role, n.state, n.executable
            );
        }
    }
    Ok(0)
}

fn prefix() -> String {
    stem_runtime::config().map_or_else(|_| "?".into(), |c| c.global.prefix.to_string())
}
