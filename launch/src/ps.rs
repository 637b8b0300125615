//! `stem ps`: the live runs of this user, their roles, PIDs and state (issue 20).

use crate::CliError;
use std::collections::BTreeMap;

/// Arguments of `stem ps`.
#[derive(clap::Args, Debug)]
pub struct PsArgs {
    /// Print JSON (one object per node) instead of the table.
    #[arg(long)]
    pub json: bool,
    /// Remove what dead nodes left (runs killed with SIGKILL) before listing.
    #[arg(long)]
    pub clean: bool,
    /// Print the iceoryx2 config file (TOML) that lets iceoryx2's own `iox2` tool see this
    /// user's STEM services: save it as `config/iceoryx2.toml` where you run `iox2`.
    #[arg(long)]
    pub iox2_config: bool,
}

/// Lists every iceoryx2 node under this user's STEM prefix, grouped by run. A closed pipe
/// (`stem ps | head`) ends it quietly.
pub fn run(args: &PsArgs) -> Result<u8, CliError> {
    use std::io::Write;
    if args.iox2_config {
        let cfg = stem_runtime::config().map_err(|e| CliError::Internal(e.to_string()))?;
        println!(
            "# iceoryx2 config of this user's STEM universe (stem ps --iox2-config)\n[global]\nprefix = \"{}\"\nroot-path = \"{}\"",
            cfg.global.prefix,
            cfg.global.root_path()
        );
        return Ok(0);
    }
    let mut text = Vec::new();
    list(args, &mut text)?;
    let _ = std::io::stdout().lock().write_all(&text);
    Ok(0)
}

fn list(args: &PsArgs, o: &mut Vec<u8>) -> Result<u8, CliError> {
    use std::io::Write;
    macro_rules! println {
        ($($t:tt)*) => { let _ = writeln!(o, $($t)*); };
    }
    let dead = |v: &[stem_runtime::NodeInfo]| v.iter().filter(|n| n.state != "alive").count();
    if args.clean {
        let before = all_nodes()?;
        let mut n = 0;
        for d in domains() {
            n += stem_runtime::clean_dead_nodes_in(d.as_deref())
                .map_err(|e| CliError::Internal(e.to_string()))?;
        }
        let after = all_nodes()?;
        eprintln!(
            "stem ps: {} dead nodes before, {} after (iceoryx2 reported {n} cleaned; what it \
             lists again is a node directory under the root with only service tags left, which \
             blocks nothing)",
            dead(&before),
            dead(&after)
        );
    }
    let nodes = all_nodes()?;
    if args.json {
        for n in &nodes {
            println!(
                "{}",
                serde_json::json!({
                    "run": n.run, "role": n.role, "pid": n.pid,
                    "executable": n.executable, "state": n.state, "host": n.host,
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
        if run.is_empty() {
            let dead = ns.iter().filter(|n| n.state != "alive").count();
            println!(
                "{} nodes without a run ({dead} dead: what killed processes left)",
                ns.len()
            );
            continue;
        }
        let alive = ns.iter().filter(|n| n.state == "alive").count();
        println!("run {run}: {alive} of {} nodes alive", ns.len());
        let hosts = ns.iter().any(|n| !n.host.is_empty());
        if hosts {
            println!(
                "  {:<10} {:<20} {:>8}  {:<12} executable",
                "host", "role", "pid", "state"
            );
        } else {
            println!("  {:<14} {:>8}  {:<12} executable", "role", "pid", "state");
        }
        for n in ns {
            let pid = n.pid.map_or_else(|| "-".into(), |p| p.to_string());
            if hosts {
                println!(
                    "  {:<10} {:<20} {pid:>8}  {:<12} {}",
                    n.host, n.role, n.state, n.executable
                );
            } else {
                println!(
                    "  {:<14} {pid:>8}  {:<12} {}",
                    n.role, n.state, n.executable
                );
            }
        }
    }
    Ok(0)
}

/// The one-host domain and every host domain of this user on this machine.
fn domains() -> Vec<Option<String>> {
    let mut d = vec![None];
    d.extend(stem_runtime::domains().into_iter().map(Some));
    d
}

/// The nodes of every domain (the hosts of multi-host graphs run here too).
fn all_nodes() -> Result<Vec<stem_runtime::NodeInfo>, CliError> {
    let mut out = Vec::new();
    for d in domains() {
        out.extend(
            stem_runtime::nodes_in(d.as_deref()).map_err(|e| CliError::Internal(e.to_string()))?,
        );
    }
    out.sort_by(|a, b| (&a.run, &a.host, &a.role, a.pid).cmp(&(&b.run, &b.host, &b.role, b.pid)));
    Ok(out)
}

fn prefix() -> String {
    stem_runtime::config().map_or_else(|_| "?".into(), |c| c.global.prefix.to_string())
}
