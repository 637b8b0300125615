//! `stem check SCENARIO`: validate a scenario file and describe it (design 3.2).
//!
//! Prints the scenario (chain, obstacles, targets) and every parameter in force with its
//! source, and exits 0; an invalid or unreadable file prints the problems to stderr and exits 2.

use crate::CliError;
use std::fmt::Write as _;
use std::io::Write as _;
use std::path::Path;
use stem_core::Vec2;
use stem_core::scenario::{RawScenario, Scenario, Source};

/// `stem check SCENARIO --json`: the scenario as the stack resolves it, with every default in
/// force, the obstacles (known and unknown), and the MPC's bounds and margins: what a stage
/// written in another language reads instead of parsing the TOML itself (docs/graph.md).
pub fn json(path: &Path) -> Result<u8, CliError> {
    let s = Scenario::load(path).map_err(|e| CliError::Input(e.to_string()))?;
    let m = stem_core::mpc::MpcConfig::from_scenario(&s);
    let v = |p: Vec2| [p.x, p.y];
    let obstacles: Vec<serde_json::Value> = s
        .obstacles
        .iter()
        .map(|o| {
            let (a, b) = o.ellipse.semi_axes();
            serde_json::json!({
                "center": v(o.ellipse.center()),
                "semi_axes": [a, b],
                "angle": o.ellipse.angle(),
                "known": o.known,
            })
        })
        .collect();
    let out = serde_json::json!({
        "name": s.name,
        "nd": s.nd(),
        "ground_station": v(s.ground_station),
        "initial": s.initial.iter().map(|p| v(*p)).collect::<Vec<_>>(),
        "targets": s.targets.iter().map(|p| v(*p)).collect::<Vec<_>>(),
        "max_ticks": s.max_ticks,
        "obstacles": obstacles,
        "params": s.params,
        "lidar": s.lidar,
        "plant": s.plant,
        "mpc": {
            "horizon": m.horizon,
            "ts": m.ts,
            "k_pos": s.params.k_pos,
            "k_vel": s.params.k_vel,
            "substeps": m.substeps,
            "v_max": m.v_max,
            "a_max": m.a_max,
            "d_min": m.d_min,
            "d_margin": m.d_margin,
            "tether_max": m.tether_max,
            "tether_margin": m.tether_margin,
            "q_weight": m.q_weight,
            "tu_weight": m.tu_weight,
            "margin": m.margin,
            "predicted_margin": m.predicted_margin,
            "gs_keep_out": m.gs_keep_out,
        },
    });
    println!(
        "{}",
        serde_json::to_string_pretty(&out).map_err(|e| CliError::Internal(e.to_string()))?
    );
    Ok(0)
}

/// Validates the scenario at `path` and prints its description to stdout.
///
/// Returns `Ok(0)` for a valid scenario. A missing, unreadable or invalid file is a
/// [`CliError::Input`] (exit 2) whose message names the file, the place and the problem; a
/// failure to write the report is a [`CliError::Internal`] (exit 1), except a closed pipe
/// (`stem check x | head`), which ends the command quietly with 0.
pub fn run(path: &Path) -> Result<u8, CliError> {
    let file = path.display().to_string();
    let text = stem_core::scenario::read_scenario_text(path)
        .map_err(|e| CliError::Input(format!("{file}: cannot read the scenario file: {e}")))?;
    let scenario =
        Scenario::from_toml_str(&text, &file).map_err(|e| CliError::Input(e.to_string()))?;
    // The validated scenario has its defaults filled in; the raw form says which were written.
    let raw =
        RawScenario::from_toml_str(&text, &file).map_err(|e| CliError::Input(e.to_string()))?;
    let report = describe(&scenario, &raw, &file)
        .map_err(|e| CliError::Internal(format!("formatting the report failed: {e}")))?;
    let mut out = std::io::stdout().lock();
    match out.write_all(report.as_bytes()).and_then(|()| out.flush()) {
        Ok(()) => Ok(0),
        Err(e) if e.kind() == std::io::ErrorKind::BrokenPipe => Ok(0),
        Err(e) => Err(CliError::Internal(format!(
            "writing the report failed: {e}"
        ))),
    }
}

fn source_word(written: bool) -> &'static str {
    if written { "file" } else { "default" }
}

fn source_name(s: Source) -> &'static str {
    match s {
        Source::File => "file",
        Source::Default => "default",
    }
}

/// The smallest exact distance from `p` to the boundary of any obstacle (negative inside);
/// `None` without obstacles.
fn clearance(s: &Scenario, p: Vec2, known_only: bool) -> Option<f64> {
    s.obstacles
        .iter()
        .filter(|o| o.known || !known_only)
        .map(|o| o.ellipse.signed_distance(p))
        .min_by(f64::total_cmp)
}

fn fmt_clearance(c: Option<f64>) -> String {
    c.map_or_else(|| "-".to_string(), |d| format!("{d:.3}"))
}

/// Left-aligned columns, two spaces apart, indented by two.
fn table(out: &mut String, headers: &[&str], rows: &[Vec<String>]) -> std::fmt::Result {
    let mut widths: Vec<usize> = headers.iter().map(|h| h.chars().count()).collect();
    for row in rows {
        for (w, cell) in widths.iter_mut().zip(row) {
            *w = (*w).max(cell.chars().count());
        }
    }
    let mut line = |cells: &mut dyn Iterator<Item = &str>| -> std::fmt::Result {
        let mut s = String::from(" ");
        for (cell, w) in cells.zip(&widths) {
            write!(s, " {cell:<w$} ")?;
        }
        writeln!(out, "{}", s.trim_end())
    };
    line(&mut headers.iter().copied())?;
    for row in rows {
        line(&mut row.iter().map(String::as_str))?;
    }
    Ok(())
}

/// The whole report of `stem check`: the scenario, its chain, its obstacles, its targets and
/// the parameters in force, each a section.
fn describe(s: &Scenario, raw: &RawScenario, file: &str) -> Result<String, std::fmt::Error> {
    let mut out = String::new();
    describe_scenario(&mut out, s, raw, file)?;
    describe_chain(&mut out, s, raw)?;
    describe_obstacles(&mut out, s)?;
    describe_targets(&mut out, s)?;
    describe_parameters(&mut out, s)?;
    writeln!(out, "\nok: {file} is a valid scenario")?;
    Ok(out)
}

/// The numbers of known and of unknown obstacles.
fn obstacle_counts(s: &Scenario) -> (usize, usize) {
    let known = s.obstacles.iter().filter(|o| o.known).count();
    (known, s.obstacles.len() - known)
}

/// The first section: name, description, file, chain length, obstacle and target counts, and
/// the length of the mission.
fn describe_scenario(
    out: &mut String,
    s: &Scenario,
    raw: &RawScenario,
    file: &str,
) -> std::fmt::Result {
    let nd = s.nd();
    let (known, unknown) = obstacle_counts(s);
    let summary = vec![
        vec!["scenario".to_string(), s.name.clone()],
        vec![
            "description".to_string(),
            if s.description.is_empty() {
                "-".to_string()
            } else {
                s.description.clone()
            },
        ],
        vec!["file".to_string(), file.to_string()],
        vec![
            "drones".to_string(),
            format!(
                "{nd} (Nd; drone 1 is the leader, drone {nd} is tethered to the ground station)"
            ),
        ],
        vec![
            "obstacles".to_string(),
            format!("{} ({known} known, {unknown} unknown)", s.obstacles.len()),
        ],
        vec!["targets".to_string(), s.targets.len().to_string()],
        vec![
            "max_ticks".to_string(),
            format!(
                "{} ({}; {} s of simulated time at ts = {} s)",
                s.max_ticks,
                source_word(raw.mission.max_ticks.is_some()),
                s.max_ticks as f64 * s.params.ts,
                s.params.ts
            ),
        ],
    ];
    writeln!(out, "scenario")?;
    table(out, &["field", "value"], &summary)
}

/// The chain: every drone and the ground station, with its clearance and its tether.
fn describe_chain(out: &mut String, s: &Scenario, raw: &RawScenario) -> std::fmt::Result {
    let nd = s.nd();
    writeln!(
        out,
        "\nchain (leader first; clearance = distance to the nearest obstacle boundary, known or not)"
    )?;
    let mut rows = Vec::new();
    for (i, p) in s.initial.iter().enumerate() {
        let (next, q) = if i + 1 < nd {
            (format!("drone {}", i + 2), s.initial[i + 1])
        } else {
            ("ground station".to_string(), s.ground_station)
        };
        rows.push(vec![
            format!("drone {}", i + 1),
            p.x.to_string(),
            p.y.to_string(),
            fmt_clearance(clearance(s, *p, false)),
            format!("tether {} to {next}", i + 1),
            format!("{:.3}", (q - p).norm()),
        ]);
    }
    rows.push(vec![
        format!(
            "ground station ({})",
            source_word(raw.chain.ground_station.is_some())
        ),
        s.ground_station.x.to_string(),
        s.ground_station.y.to_string(),
        fmt_clearance(clearance(s, s.ground_station, false)),
        "-".to_string(),
        "-".to_string(),
    ]);
    table(
        out,
        &[
            "vehicle",
            "x [m]",
            "y [m]",
            "clearance [m]",
            "tether",
            "length [m]",
        ],
        &rows,
    )
}

/// The obstacles, one row each (or "none").
fn describe_obstacles(out: &mut String, s: &Scenario) -> std::fmt::Result {
    let (known, unknown) = obstacle_counts(s);
    writeln!(
        out,
        "\nobstacles ({known} known, {unknown} unknown; known = in the planner's map, unknown = seen only by LiDAR)"
    )?;
    if s.obstacles.is_empty() {
        return writeln!(out, "  none");
    }
    let rows: Vec<Vec<String>> = s
        .obstacles
        .iter()
        .enumerate()
        .map(|(j, o)| {
            let e = &o.ellipse;
            let (a, b) = e.semi_axes();
            vec![
                (j + 1).to_string(),
                e.center().x.to_string(),
                e.center().y.to_string(),
                a.to_string(),
                b.to_string(),
                e.angle().to_string(),
                format!("{:.1}", e.angle().to_degrees()),
                if o.known { "known" } else { "unknown" }.to_string(),
            ]
        })
        .collect();
    table(
        out,
        &[
            "#",
            "center x",
            "center y",
            "a_e",
            "b_e",
            "angle [rad]",
            "angle [deg]",
            "map",
        ],
        &rows,
    )
}

/// The leader's targets in order, with their clearance and distance to the ground station.
fn describe_targets(out: &mut String, s: &Scenario) -> std::fmt::Result {
    writeln!(
        out,
        "\ntargets (of the leader, visited in order; clearance to the known obstacles)"
    )?;
    let rows: Vec<Vec<String>> = s
        .targets
        .iter()
        .enumerate()
        .map(|(t, p)| {
            vec![
                (t + 1).to_string(),
                p.x.to_string(),
                p.y.to_string(),
                fmt_clearance(clearance(s, *p, true)),
                format!("{:.3}", (p - s.ground_station).norm()),
            ]
        })
        .collect();
    table(
        out,
        &[
            "#",
            "x [m]",
            "y [m]",
            "clearance [m]",
            "from ground station [m]",
        ],
        &rows,
    )
}

/// Every parameter in force with its source and meaning, and how many the file wrote.
fn describe_parameters(out: &mut String, s: &Scenario) -> std::fmt::Result {
    writeln!(out, "\nparameters in force")?;
    let rows: Vec<Vec<String>> = s
        .param_table()
        .iter()
        .map(|r| {
            vec![
                r.key.clone(),
                r.value.clone(),
                source_name(r.source).to_string(),
                r.doc.to_string(),
            ]
        })
        .collect();
    table(out, &["key", "value", "source", "unit and meaning"], &rows)?;
    let written = s
        .param_table()
        .iter()
        .filter(|r| r.source == Source::File)
        .count();
    writeln!(
        out,
        "  ({written} written in the file, {} defaults; see docs/parameters.md)",
        s.param_table().len() - written
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn table_aligns_columns() {
        let mut out = String::new();
        let rows = vec![
            vec!["a".to_string(), "1".to_string()],
            vec!["long".to_string(), "22".to_string()],
        ];
        table(&mut out, &["k", "v"], &rows).expect("formats");
        assert_eq!(out, "  k     v\n  a     1\n  long  22\n");
    }

    #[test]
    fn describe_reports_sources_and_counts() {
        let text = "name = \"t\"\n[chain]\ninitial = [[3.0, 0.0], [1.5, 0.0]]\n[mission]\n\
                    targets = [[5.0, 5.0]]\nmax_ticks = 10\n[[obstacle]]\ncenter = [3.0, 3.0]\n\
                    semi_axes = [1.0, 1.0]\nknown = false\n[params]\nts = 0.25\n";
        let s = Scenario::from_toml_str(text, "t.toml").expect("valid");
        let raw = RawScenario::from_toml_str(text, "t.toml").expect("valid");
        let report = describe(&s, &raw, "t.toml").expect("formats");
        assert!(report.contains("drones       2 (Nd;"), "{report}");
        assert!(report.contains("1 (0 known, 1 unknown)"), "{report}");
        assert!(
            report.contains("10 (file; 2.5 s of simulated time at ts = 0.25 s)"),
            "{report}"
        );
        assert!(report.contains("ground station (default)"), "{report}");
        assert!(
            report.contains("tether 2 to ground station  1.500"),
            "{report}"
        );
        let ts = report
            .lines()
            .find(|l| l.trim_start().starts_with("params.ts "))
            .expect("ts row");
        assert_eq!(
            ts.split_whitespace().take(3).collect::<Vec<_>>(),
            ["params.ts", "0.25", "file"]
        );
        let np = report
            .lines()
            .find(|l| l.trim_start().starts_with("params.np "))
            .expect("np row");
        assert_eq!(
            np.split_whitespace().take(3).collect::<Vec<_>>(),
            ["params.np", "16", "default"]
        );
        assert!(report.ends_with("ok: t.toml is a valid scenario\n"));
    }
}
