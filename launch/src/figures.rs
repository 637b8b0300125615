//! The figures of a run (`plots/` of the run directory), after the thesis's chapter 4:
//!
//! | file | thesis figure |
//! |---|---|
//! | `map_start.png` | 4.1 / 4.16: initial chain, C* of target 1, path, polygons, ellipses |
//! | `phase<k>_start.png` | 4.7 / 4.19: the planner's C* for target k (k >= 2), strategy |
//! | `phase<k>_mid.png` | 4.2 / 4.9 / 4.17: the tick halfway through phase k |
//! | `phase<k>_exit.png` | 4.8 / 4.20 / 4.24: the tick a backtrack ended |
//! | `map_end.png` | 4.6 / 4.13 / 4.18 / 4.21: trajectories and final configuration |
//! | `positions.png` | 4.4 / 4.11: x and y of every drone, C* dashed, references as dots |
//! | `velocities.png` | 4.5 / 4.12: vx and vy with the bounds |
//! | `distances.png` | 4.14: tether lengths (distances of consecutive nodes), d_min, tether_max |
//! | `compute.png` | 4.15: compute time per tick and stage, with the means |
//!
//! Phase 1 starts at tick 0, so its start is `map_start.png` (no `phase1_start.png`).
//!
//! Every map snapshot of tick k shows the obstacles, the polygons `D_j` the MPC used at tick k
//! and the free space's optimal LP ellipses (both read from the record), the merged readings
//! that hit something (the LiDAR re-cast from the record, [`scans_at`]), the path being
//! followed (`Γ`: GS -> C*_Nd -> ... -> C*_1 sampled every `tau`; during a backtrack also the
//! backtrack path), the targets C* (stars), the goals x_g (small dots), the MPC's predicted
//! trajectories (lines with crosses), the leader's mission targets (crosses T1, T2, ...) and
//! the chain. The time series carry dotted event lines: each replanning (`T<k>: strategy`), the
//! end of a backtrack, the end of the run (its outcome).

use crate::CliError;
use crate::plot::{
    FigureStyle, HLine, LegendEntry, Marker, Panel, Series, Swatch, VLine, WorldMap, drone_color,
    time_series_panels,
};
use plotters::style::RGBColor;
use std::path::Path;
use stem_core::Vec2;
use stem_core::freespace::{MergedReading, merged_readings};
use stem_core::geometry::{ConvexPolygon, Ellipse};
use stem_core::lidar::{Lidar, Scan};
use stem_core::map::row_ellipse;
use stem_core::model::DroneState;
use stem_core::path::Path as SampledPath;
use stem_core::plant::StateNoise;
use stem_core::scenario::Scenario;
use stem_core::sim::{Summary, TickRecord, collect_hits, scan_all_estimated};
use stem_core::strategy::{exit_triangle, name_or_none};
use stem_core::supervisor::PhaseRecord;

fn v(p: &[f64; 2]) -> Vec2 {
    Vec2::new(p[0], p[1])
}

fn vs(ps: &[[f64; 2]]) -> Vec<Vec2> {
    ps.iter().map(v).collect()
}

fn err(e: impl std::fmt::Display) -> CliError {
    CliError::Internal(format!("plot: {e}"))
}

/// The merged readings `L_{j,j+1}` of every pair at tick `r` (3.14-3.15), of the scans as the
/// run took them ([`scans_at`]), placed at the tick's state estimate as the free space placed
/// them.
fn merged_at(scenario: &Scenario, r: &TickRecord) -> Vec<Vec<MergedReading>> {
    let (states, scans, gs_scan) = scans_at(scenario, r);
    let positions: Vec<Vec2> = states.iter().map(|s| s.p).collect();
    merged_readings(
        &positions,
        scenario.ground_station,
        &scans,
        gs_scan.as_ref(),
    )
}

/// The state estimate and the scans of every sensor at tick `r`, as the run had them. The
/// figures read the free space's polygons and LP ellipses from the record and re-cast only
/// the LiDAR: the scans are a pure function of the recorded true states, the true world and
/// the tick (its seeded noise and dropouts), and so is the state estimate they are placed at
/// (`[plant]` estimate noise, seeded per tick), while recording every reading would take
/// several times the rest of `ticks.jsonl`.
fn scans_at(scenario: &Scenario, r: &TickRecord) -> (Vec<DroneState>, Vec<Scan>, Option<Scan>) {
    let truth: Vec<DroneState> = r
        .positions
        .iter()
        .zip(&r.velocities)
        .map(|(p, vel)| DroneState { p: v(p), v: v(vel) })
        .collect();
    let estimate = StateNoise::new(&scenario.plant).observe(&truth, r.tick);
    let lidar = Lidar::new(&scenario.lidar);
    let world = scenario.all_obstacles();
    let (scans, gs) = scan_all_estimated(&lidar, scenario, &truth, &estimate, &world, r.tick);
    (estimate, scans, gs)
}

/// The exit triangle `T_E = (P1, P_j, C*_j)` (table 3.4) that ended a backtrack at tick `r`:
/// the first free drone `j >= 2` whose triangle holds no reading, as the supervisor found it.
fn exit_triangle_at(
    scenario: &Scenario,
    r: &TickRecord,
    free: usize,
) -> Option<(usize, [Vec2; 3])> {
    let pos = vs(&r.positions);
    let cstar = vs(&r.targets);
    if cstar.len() != pos.len() {
        return None;
    }
    let (_, scans, gs_scan) = scans_at(scenario, r);
    let hits = collect_hits(&scans, gs_scan.as_ref());
    let j = exit_triangle(&pos, &cstar, free, &hits)?;
    Some((j + 1, [pos[0], pos[j], cstar[j]]))
}

/// The phase tick `tick` belongs to: the last one started at or before it.
fn phase_of(summary: &Summary, tick: u64) -> Option<(usize, &PhaseRecord)> {
    summary
        .phases
        .iter()
        .enumerate()
        .rev()
        .find(|(_, p)| p.start_tick <= tick)
}

/// The path `Γ` of a configuration (3.36): GS -> C*_Nd -> ... -> C*_1, every `tau`.
fn gamma(scenario: &Scenario, cstar: &[Vec2]) -> Vec<Vec2> {
    let mut vertices = vec![scenario.ground_station];
    vertices.extend(cstar.iter().rev());
    SampledPath::sample(&vertices, scenario.params.tau).points
}

/// The map of tick `records[idx]` (see the module documentation for what it shows).
fn snapshot(
    scenario: &Scenario,
    records: &[TickRecord],
    summary: &Summary,
    idx: usize,
    title: &str,
    path: &Path,
) -> Result<(), CliError> {
    let Some(rec) = records.get(idx) else {
        return Ok(());
    };
    let nd = scenario.nd();
    let mut map = WorldMap::new(title);
    map.obstacles(&scenario.obstacles);
    if let Some((_, ph)) = phase_of(summary, rec.tick) {
        map.mapped_obstacles(&ph.mapped);
    }
    let pos = vs(&rec.positions);
    map.ground_station(scenario.ground_station);
    map.drones(&pos);
    map.tethers(scenario.ground_station, &pos);
    let cstar = vs(&rec.targets);
    if cstar.len() == nd {
        map.configuration(&cstar, Marker::Star, "targets C*");
    }
    map.goals(&vs(&rec.goals));
    map.leader_targets_as(&scenario.targets, Marker::Cross);
    // Where the chain went since the phase started.
    if let Some((_, ph)) = phase_of(summary, rec.tick) {
        for i in 0..nd {
            let traj: Vec<Vec2> = records
                .iter()
                .filter(|r| r.tick >= ph.start_tick && r.tick <= rec.tick)
                .filter_map(|r| r.positions.get(i))
                .map(v)
                .collect();
            if traj.len() >= 2 {
                map.trajectory(i + 1, &traj);
            }
        }
    }
    // The free space as recorded: the polygons, the LP ellipses, and the merged readings that
    // hit something (as `WorldMap::free_space` draws them).
    let polys: Vec<ConvexPolygon> = rec
        .polytopes
        .iter()
        .map(|p| ConvexPolygon::from_ccw(vs(p)))
        .collect();
    let ellipses: Vec<Option<Ellipse>> = rec
        .ellipses
        .iter()
        .map(|e| e.as_ref().and_then(row_ellipse))
        .collect();
    map.polytopes(&polys).optimal_ellipses(&ellipses);
    for (k, m) in merged_at(scenario, rec).iter().enumerate() {
        map.merged_readings(k + 1, m, false);
    }
    // The path being followed: Γ while following along it, the backtrack path while
    // backtracking (and Γ, followed once the backtrack ends).
    let phase = phase_of(summary, rec.tick);
    let along_gamma = matches!(
        rec.strategy,
        Some(
            stem_core::strategy::Strategy::PathFollow | stem_core::strategy::Strategy::Backtrack(_)
        )
    );
    if cstar.len() == nd && along_gamma {
        map.path(&gamma(scenario, &cstar));
    }
    if rec.phase == stem_core::supervisor::Phase::Backtrack
        && let Some((_, ph)) = phase
        && let Some(start) = records.iter().find(|r| r.tick == ph.start_tick)
    {
        let nf = ph.free_drones.clamp(1, nd);
        let at_start = vs(&start.positions);
        let mut vertices = at_start[..nf].to_vec();
        vertices.push(at_start.get(nf).copied().unwrap_or(scenario.ground_station));
        let points = SampledPath::sample(&vertices, scenario.params.tau).points;
        map.samples(&points, "backtrack path", BACKTRACK_COLOR, 4.0);
    }
    // The exit triangle, on the tick a backtrack ended by it (figure 3.26, 4.8 right).
    if let Some((_, ph)) = phase
        && ph.backtrack_exit_tick == Some(rec.tick)
        && ph.backtrack_exit == Some(stem_core::supervisor::BacktrackExit::Triangle)
        && let Some((j, tri)) = exit_triangle_at(scenario, rec, ph.free_drones)
    {
        map.polygon(&tri, EXIT_COLOR);
        map.legend_entry(
            format!("exit triangle (P1, P{j}, C*{j}) free"),
            Swatch::Fill {
                fill: EXIT_COLOR,
                alpha: 0.33,
                edge: EXIT_COLOR,
            },
        );
    }
    for i in 0..nd {
        let pred: Vec<Vec2> = rec
            .predicted
            .iter()
            .filter_map(|step| step.get(i))
            .map(v)
            .collect();
        if pred.len() >= 2 {
            map.predicted(i + 1, &pred);
        }
    }
    map.save(path).map(|_| ()).map_err(err)
}

/// The title of a snapshot: what, then the tick and time.
fn titled(what: &str, rec: &TickRecord) -> String {
    format!("{what} (tick {}, t = {} s)", rec.tick, rec.t)
}

/// The event lines of the time series: every replanning after the first plan, every backtrack
/// exit, and the end of the run labelled with its outcome.
fn events(records: &[TickRecord], summary: &Summary, ts: f64) -> Vec<VLine> {
    let mut out = Vec::new();
    for (k, ph) in summary.phases.iter().enumerate() {
        if ph.start_tick > 0 {
            out.push(VLine::new(
                ph.start_tick as f64 * ts,
                format!("T{}: {}", k + 1, name_or_none(&ph.strategy)),
            ));
        }
        if let Some(exit) = ph.backtrack_exit_tick {
            out.push(VLine::new(exit as f64 * ts, "backtrack ends"));
        }
    }
    // How the run ended, at the tick it did (the chain may stop and finish in one tick, so
    // no record need show the "blocked" phase).
    if let Some(last) = records.last() {
        out.push(VLine::new(last.t, summary.outcome.name()));
    }
    out
}

/// The same lines without their labels (the panels under the first).
fn unlabelled(lines: &[VLine]) -> Vec<VLine> {
    lines.iter().map(|l| VLine::new(l.x, "")).collect()
}

/// One legend row per drone, in its colour.
fn drone_rows(nd: usize) -> Vec<LegendEntry> {
    (1..=nd)
        .map(|i| LegendEntry {
            label: if i == 1 {
                "drone 1 (leader)".into()
            } else {
                format!("drone {i}")
            },
            swatch: Swatch::Line {
                color: drone_color(i),
                width: 3,
            },
        })
        .collect()
}

/// A legend row for a line style, drawn in dark grey.
fn style_row(label: &str, swatch: Swatch) -> LegendEntry {
    LegendEntry {
        label: label.into(),
        swatch,
    }
}

/// Colour of the line-style rows of the legends.
const KEY: RGBColor = RGBColor(60, 60, 60);

/// Colour of the exit triangle of a backtrack.
const EXIT_COLOR: RGBColor = RGBColor(70, 70, 70);

/// Colour of the backtrack path's samples.
const BACKTRACK_COLOR: RGBColor = RGBColor(120, 120, 120);

/// Writes every figure into `dir`.
pub fn write_all(
    scenario: &Scenario,
    records: &[TickRecord],
    summary: &Summary,
    dir: &Path,
) -> Result<(), CliError> {
    std::fs::create_dir_all(dir).map_err(|e| CliError::Input(format!("{}: {e}", dir.display())))?;
    let Some(first) = records.first() else {
        return Ok(());
    };
    write_snapshots(scenario, records, summary, first, dir)?;
    write_map_end(scenario, records, summary, &dir.join("map_end.png"))?;
    let style = FigureStyle::sized(1400, 1000);
    let lines = events(records, summary, scenario.params.ts);
    write_positions(
        records,
        scenario.nd(),
        &lines,
        &style,
        &dir.join("positions.png"),
    )?;
    write_velocities(
        scenario,
        records,
        &lines,
        &style,
        &dir.join("velocities.png"),
    )?;
    write_distances(scenario, records, &lines, &dir.join("distances.png"))?;
    write_compute(records, summary, &lines, &dir.join("compute.png"))
}

/// The map snapshots: `map_start.png` (tick 0, record `first`), and for every phase
/// `phase<k>_start.png` (its first tick, from phase 2 on), `phase<k>_mid.png` (halfway) and
/// `phase<k>_exit.png` (the tick its backtrack ended), each when its tick was recorded.
fn write_snapshots(
    scenario: &Scenario,
    records: &[TickRecord],
    summary: &Summary,
    first: &TickRecord,
    dir: &Path,
) -> Result<(), CliError> {
    let index_of = |tick: u64| records.iter().position(|r| r.tick == tick);
    let snap = |i: usize, what: &str, file: String| {
        snapshot(
            scenario,
            records,
            summary,
            i,
            &titled(what, &records[i]),
            &dir.join(file),
        )
    };
    let first_strategy = summary
        .phases
        .first()
        .map(|ph| format!(": target 1, {}", name_or_none(&ph.strategy)))
        .unwrap_or_default();
    snapshot(
        scenario,
        records,
        summary,
        0,
        &titled(
            &format!("{}: initial conditions{first_strategy}", scenario.name),
            first,
        ),
        &dir.join("map_start.png"),
    )?;
    for (k, ph) in summary.phases.iter().enumerate() {
        let n = k + 1;
        if ph.start_tick > 0
            && let Some(i) = index_of(ph.start_tick)
        {
            let title = format!(
                "target {n} ({}, {}): {}, NF = {}",
                ph.target[0],
                ph.target[1],
                name_or_none(&ph.strategy),
                ph.free_drones
            );
            snap(i, &title, format!("phase{n}_start.png"))?;
        }
        let mid = ph.start_tick + ph.end_tick.saturating_sub(ph.start_tick) / 2;
        if mid > ph.start_tick
            && let Some(i) = index_of(mid)
        {
            let title = format!("target {n}: {}, halfway", name_or_none(&ph.strategy));
            snap(i, &title, format!("phase{n}_mid.png"))?;
        }
        if let Some(exit) = ph.backtrack_exit_tick
            && let Some(i) = index_of(exit)
        {
            let title = format!(
                "target {n}: backtrack ends ({})",
                ph.backtrack_exit.map_or("", |e| e.name())
            );
            snap(i, &title, format!("phase{n}_exit.png"))?;
        }
    }
    Ok(())
}

/// `map_end.png`: the trajectories of the whole run, the configurations C* of every phase and
/// the chain at the last tick.
fn write_map_end(
    scenario: &Scenario,
    records: &[TickRecord],
    summary: &Summary,
    path: &Path,
) -> Result<(), CliError> {
    let Some(last) = records.last() else {
        return Ok(());
    };
    let nd = scenario.nd();
    let mut map = WorldMap::new(format!(
        "{}: {} after {} ticks ({})",
        scenario.name,
        summary.outcome.name(),
        summary.ticks,
        summary.message
    ));
    map.obstacles(&scenario.obstacles);
    for ph in &summary.phases {
        map.mapped_obstacles(&ph.mapped);
    }
    for i in 0..nd {
        let traj: Vec<Vec2> = records.iter().map(|r| v(&r.positions[i])).collect();
        map.trajectory(i + 1, &traj);
    }
    let pos = vs(&last.positions);
    map.tethers(scenario.ground_station, &pos);
    map.ground_station(scenario.ground_station);
    for ph in &summary.phases {
        let c = vs(&ph.configuration);
        if c.len() == nd {
            map.configuration(&c, Marker::Star, "targets C* (every phase)");
        }
    }
    map.leader_targets_as(&scenario.targets, Marker::Cross);
    map.drones(&pos);
    map.save(path).map(|_| ()).map_err(err)
}

/// One solid line per drone (in its colour, named `drone i`) of `f(record, drone index)`
/// over time.
fn drone_series(
    records: &[TickRecord],
    nd: usize,
    f: &dyn Fn(&TickRecord, usize) -> f64,
) -> Vec<Series> {
    (0..nd)
        .map(|i| {
            Series::line(
                format!("drone {}", i + 1),
                records.iter().map(|r| (r.t, f(r, i))).collect(),
                drone_color(i + 1),
            )
        })
        .collect()
}

/// The event lines of panel `c` of a stacked figure: labelled on the top panel only.
fn panel_events(lines: &[VLine], c: usize) -> Vec<VLine> {
    if c == 0 {
        lines.to_vec()
    } else {
        unlabelled(lines)
    }
}

/// `positions.png`: x and y of every drone over time, with its references `u*` (dots) and its
/// targets C* (dashed); the legend names the drones once and the three line styles once.
fn write_positions(
    records: &[TickRecord],
    nd: usize,
    lines: &[VLine],
    style: &FigureStyle,
    path: &Path,
) -> Result<(), CliError> {
    let mut legend = drone_rows(nd);
    legend.push(style_row(
        "position",
        Swatch::Line {
            color: KEY,
            width: 2,
        },
    ));
    legend.push(style_row(
        "reference u*",
        Swatch::Marker {
            marker: Marker::Dot,
            color: KEY,
            size: 3.0,
        },
    ));
    legend.push(style_row("target C*", Swatch::Dashed { color: KEY }));
    let mut panels = Vec::new();
    for (c, axis) in ["x", "y"].iter().enumerate() {
        let mut s = drone_series(records, nd, &|r, i| r.positions[i][c]);
        for i in 0..nd {
            s.push(Series::dots(
                format!("u*_{}", i + 1),
                records.iter().map(|r| (r.t, r.references[i][c])).collect(),
                drone_color(i + 1),
            ));
            // Breaks (NaN) where no C* is tracked, so no line joins two phases' targets.
            s.push(Series::dashed(
                format!("C*_{}", i + 1),
                records
                    .iter()
                    .map(|r| {
                        let y = r.targets.get(i).map_or(f64::NAN, |t| t[c]);
                        (r.t, y)
                    })
                    .collect(),
                drone_color(i + 1),
            ));
        }
        panels.push(Panel {
            y_label: format!("{axis} [m]"),
            series: s,
            vlines: panel_events(lines, c),
            legend: Some(if c == 0 { legend.clone() } else { Vec::new() }),
            ..Panel::default()
        });
    }
    time_series_panels(
        path,
        "positions: x and y of every drone",
        "t [s]",
        &panels,
        style,
    )
    .map_err(err)
}

/// `velocities.png`: vx and vy of every drone over time, with the bounds `±v_max`.
fn write_velocities(
    scenario: &Scenario,
    records: &[TickRecord],
    lines: &[VLine],
    style: &FigureStyle,
    path: &Path,
) -> Result<(), CliError> {
    let (nd, p) = (scenario.nd(), &scenario.params);
    let vbounds = vec![
        HLine::new("±v_max", p.v_max),
        HLine::new("±v_max", -p.v_max),
    ];
    let mut legend = drone_rows(nd);
    legend.push(style_row("±v_max", Swatch::Dashed { color: KEY }));
    let panels: Vec<Panel> = ["x", "y"]
        .iter()
        .enumerate()
        .map(|(c, axis)| Panel {
            y_label: format!("v_{axis} [m/s]"),
            series: drone_series(records, nd, &|r, i| r.velocities[i][c]),
            hlines: vbounds.clone(),
            vlines: panel_events(lines, c),
            legend: Some(if c == 0 { legend.clone() } else { Vec::new() }),
            ..Panel::default()
        })
        .collect();
    time_series_panels(path, "velocities of every drone", "t [s]", &panels, style).map_err(err)
}

/// `distances.png`: the length of every tether over time, with `d_min` and `tether_max`.
/// Tether j joins drone j to drone j+1 (the GS for j = Nd): its length is the distance the MPC
/// keeps above d_min between drones, and the physics keeps below tether_max.
fn write_distances(
    scenario: &Scenario,
    records: &[TickRecord],
    lines: &[VLine],
    path: &Path,
) -> Result<(), CliError> {
    let (nd, p) = (scenario.nd(), &scenario.params);
    let mut tethers = Vec::new();
    for i in 0..nd {
        let (other, name) = if i + 1 < nd {
            (None, format!("tether {}: |P{} - P{}|", i + 1, i + 1, i + 2))
        } else {
            (
                Some(scenario.ground_station),
                format!("tether {}: |P{} - GS|", i + 1, i + 1),
            )
        };
        tethers.push(Series::line(
            name,
            records
                .iter()
                .map(|r| {
                    let b = other.unwrap_or_else(|| v(&r.positions[(i + 1).min(nd - 1)]));
                    (r.t, (v(&r.positions[i]) - b).norm())
                })
                .collect(),
            drone_color(i + 1),
        ));
    }
    let panels = vec![Panel {
        y_label: "length [m]".into(),
        series: tethers,
        hlines: vec![
            HLine::new(format!("d_min = {} m", p.d_min), p.d_min),
            HLine::new(format!("tether_max = {} m", p.tether_max), p.tether_max),
        ],
        vlines: lines.to_vec(),
        ..Panel::default()
    }];
    time_series_panels(
        path,
        "tether lengths: distances between consecutive drones and to the GS",
        "t [s]",
        &panels,
        &FigureStyle::sized(1400, 750),
    )
    .map_err(err)
}

/// `compute.png`: the whole tick, the MPC and the free-space stage per tick, the planner on
/// the ticks it ran, with the means. When rare outliers would flatten everything else (the
/// slowest tick more than 2.6 times the 99th percentile), the axis stops at 1.3 times the 99th
/// percentile and the samples above are drawn as triangles on its top edge.
fn write_compute(
    records: &[TickRecord],
    summary: &Summary,
    lines: &[VLine],
    path: &Path,
) -> Result<(), CliError> {
    let col = |f: fn(&TickRecord) -> f64| -> Vec<(f64, f64)> {
        records.iter().map(|r| (r.t, f(r))).collect()
    };
    let tick = col(|r| r.times_ms.tick);
    let mpc = col(|r| r.times_ms.mpc);
    let free = col(|r| r.times_ms.freespace);
    let planner: Vec<(f64, f64)> = col(|r| r.times_ms.planner)
        .into_iter()
        .filter(|(_, ms)| *ms > 0.0)
        .collect();
    let t = &summary.timing_ms;
    let (c_tick, c_mpc, c_free, c_plan) = (
        drone_color(3),
        drone_color(1),
        drone_color(2),
        drone_color(5),
    );
    let mut series = vec![
        Series::dots("whole tick", tick.clone(), c_tick),
        Series::dots("MPC", mpc, c_mpc),
        Series::dots("free space", free, c_free),
    ];
    if !planner.is_empty() {
        series.push(Series::dots("planner", planner, c_plan));
    }
    let hlines = vec![
        HLine {
            color: c_tick,
            ..HLine::new(format!("mean tick = {:.2} ms", t.tick.mean), t.tick.mean)
        },
        HLine {
            color: c_mpc,
            ..HLine::new(format!("mean MPC = {:.2} ms", t.mpc.mean), t.mpc.mean)
        },
    ];
    let max = tick.iter().map(|q| q.1).fold(0.0, f64::max);
    let cut = 1.3 * t.tick.p99;
    let (y_range, above) = if cut > 0.0 && max > 2.0 * cut {
        let n = tick.iter().filter(|q| q.1 > cut).count();
        (Some((0.0, cut)), Some((n, max)))
    } else {
        (None, None)
    };
    let mut legend: Vec<LegendEntry> = series
        .iter()
        .map(|s| {
            style_row(
                &s.name,
                Swatch::Marker {
                    marker: Marker::Dot,
                    color: s.color,
                    size: 3.0,
                },
            )
        })
        .collect();
    for h in &hlines {
        legend.push(style_row(&h.name, Swatch::Dashed { color: h.color }));
    }
    if let Some((n, max)) = above {
        legend.push(style_row(
            &format!(
                "off the scale: {n} tick{} (max {max:.0} ms)",
                if n == 1 { "" } else { "s" }
            ),
            Swatch::Marker {
                marker: Marker::Triangle,
                color: KEY,
                size: 6.0,
            },
        ));
    }
    let panels = vec![Panel {
        y_label: "compute time [ms]".into(),
        series,
        hlines,
        vlines: lines.to_vec(),
        legend: Some(legend),
        y_range,
    }];
    time_series_panels(
        path,
        "compute time per tick",
        "t [s]",
        &panels,
        &FigureStyle::sized(1400, 750),
    )
    .map_err(err)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::plot::{KNOWN_EDGE, PALETTE, UNKNOWN_EDGE};
    use stem_core::sim::{NoClock, Stack};
    use stem_core::strategy::{Tri, Vertex, direct_triangles, order_triangles, point};
    use stem_core::supervisor::Outcome;

    fn thesis_known() -> Scenario {
        let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("scenarios/thesis-known.toml");
        Scenario::load(&path).expect("thesis-known loads")
    }

    fn unique_dir(tag: &str) -> std::path::PathBuf {
        let nanos = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map(|d| d.as_nanos())
            .unwrap_or(0);
        std::env::temp_dir().join(format!("stem-figures-{tag}-{}-{nanos}", std::process::id()))
    }

    /// The first `n` ticks of `scenario`, then stopped from outside.
    fn run(scenario: &Scenario, n: u64) -> (Vec<TickRecord>, Summary) {
        let mut stack = Stack::new(scenario);
        let mut records = Vec::new();
        while stack.finished().is_none() && stack.ticks() < n {
            records.push(stack.tick(&NoClock, &mut |_, _| {}));
        }
        if stack.finished().is_none() {
            stack.abort(Outcome::Timeout);
        }
        (records, stack.summary())
    }

    /// The ellipses the figures draw are the record's, and they are the estimator's: re-run
    /// on each recorded tick (the scans as the run took them, the shrink rule with the previous
    /// tick's C*), the free space gives the recorded polygons and LP ellipses, bit for bit.
    #[test]
    fn recorded_ellipses_are_the_estimators_on_the_recorded_tick() {
        let s = thesis_known();
        let (records, _) = run(&s, 6);
        assert_eq!(records.len(), 6);
        for (k, r) in records.iter().enumerate() {
            let (states, scans, gs_scan) = scans_at(&s, r);
            let positions: Vec<Vec2> = states.iter().map(|x| x.p).collect();
            let previous = k.checked_sub(1).map(|p| vs(&records[p].targets));
            let shrink = stem_core::sim::shrink_flags(
                &positions,
                previous.as_deref().filter(|t| !t.is_empty()),
                s.params.shrink_distance,
            );
            let pairs = stem_core::freespace::estimator(&s).compute(
                &positions,
                s.ground_station,
                &scans,
                gs_scan.as_ref(),
                &shrink,
            );
            assert_eq!(r.ellipses, stem_core::sim::ellipse_rows(&pairs), "tick {k}");
            assert_eq!(r.ellipses.len(), s.nd());
            assert!(r.ellipses.iter().all(Option::is_some), "tick {k}");
            let polygons: Vec<Vec<[f64; 2]>> = pairs
                .iter()
                .map(|p| p.polygon.vertices.iter().map(|v| [v.x, v.y]).collect())
                .collect();
            assert_eq!(r.polytopes, polygons, "tick {k}");
            // Read back as the figures read them.
            for (row, pair) in r.ellipses.iter().zip(&pairs) {
                assert_eq!(row.as_ref().and_then(row_ellipse), pair.ellipse);
            }
        }
    }

    /// The readings the figures draw are those of the scans the run used: with LiDAR noise,
    /// dropouts and state-estimate noise (thesis-known-tethered), the scans re-cast from a
    /// record are the stack's own, bit for bit, and so are the merged readings.
    #[test]
    fn the_figures_recast_the_scans_the_run_used() {
        let path =
            Path::new(env!("CARGO_MANIFEST_DIR")).join("scenarios/thesis-known-tethered.toml");
        let s = Scenario::load(&path).expect("thesis-known-tethered loads");
        assert!(s.plant.state_noise_std > 0.0 && s.lidar.noise_std > 0.0);
        let mut stack = Stack::new(&s);
        for _ in 0..4 {
            let rec = stack.tick(&NoClock, &mut |_, _| {});
            let (states, scans, gs) = scans_at(&s, &rec);
            let (used, used_gs) = stack.last_scans();
            assert_eq!(scans, used, "tick {}", rec.tick);
            assert_eq!(gs.as_ref(), used_gs, "tick {}", rec.tick);
            let truth = vs(&rec.positions);
            assert!(states.iter().zip(&truth).all(|(e, t)| e.p != *t));
            assert_eq!(merged_at(&s, &rec).len(), s.nd());
        }
    }

    #[test]
    fn a_short_run_writes_the_figure_set() {
        let s = thesis_known();
        let (records, summary) = run(&s, 12);
        let dir = unique_dir("set");
        write_all(&s, &records, &summary, &dir).expect("figures");
        for name in [
            "map_start",
            "phase1_mid",
            "map_end",
            "positions",
            "velocities",
            "distances",
            "compute",
        ] {
            let path = dir.join(format!("{name}.png"));
            let bytes = std::fs::read(&path).unwrap_or_default();
            assert!(bytes.len() > 10_000, "{name}.png: {} bytes", bytes.len());
        }
        // Phase 1 starts at tick 0: its start is map_start.png.
        assert!(!dir.join("phase1_start.png").exists());
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn events_mark_replanning_backtrack_exits_and_the_outcome() {
        let s = thesis_known();
        let (records, mut summary) = run(&s, 4);
        let mut second = summary.phases[0].clone();
        second.start_tick = 2;
        second.strategy = Some(stem_core::strategy::Strategy::Backtrack(2));
        second.backtrack_exit_tick = Some(3);
        summary.phases.push(second);
        let lines = events(&records, &summary, s.params.ts);
        let labels: Vec<&str> = lines.iter().map(|l| l.label.as_str()).collect();
        assert_eq!(labels, ["T2: backtrack_2", "backtrack ends", "timeout"]);
        assert_eq!(lines[0].x, 2.0 * s.params.ts);
        assert!(unlabelled(&lines).iter().all(|l| l.label.is_empty()));
    }

    /// Table 3.2 of the thesis (NF = Nd = 3), T1 first.
    fn table_3_2() -> [Tri; 9] {
        use Vertex::{C, P};
        [
            [P(1), P(2), C(1)],
            [P(2), C(1), C(2)],
            [P(2), P(3), C(2)],
            [P(3), C(3), C(2)],
            [P(2), C(2), C(3)],
            [P(3), P(2), C(3)],
            [P(2), P(1), C(2)],
            [P(1), C(1), C(2)],
            [P(3), P(0), C(3)],
        ]
    }

    /// The table 3.2 label (1-based) of a triangle, whatever its vertex order.
    fn label_of(t: &Tri) -> Option<usize> {
        let key = |t: &Tri| {
            let mut v = t.to_vec();
            v.sort();
            v
        };
        table_3_2()
            .iter()
            .position(|u| key(u) == key(t))
            .map(|k| k + 1)
    }

    /// The hand-made chain of `docs/img/triangles*.png`: GS, P1..P3, C*1..C*3.
    fn docs_chain() -> (Vec2, [Vec2; 3], [Vec2; 3]) {
        let p = Vec2::new;
        let gs = p(0.0, 0.0);
        let pos = [p(6.6, 1.4), p(4.3, 0.6), p(2.0, 1.3)];
        let cstar = [p(7.4, 5.6), p(4.9, 4.4), p(2.4, 3.9)];
        (gs, pos, cstar)
    }

    /// A map of the hand-made chain with the triangles `tris` filled and labelled T1..T9.
    fn triangles_map(title: &str, tris: &[Tri]) -> WorldMap {
        let (gs, pos, cstar) = docs_chain();
        let mut map = WorldMap::with_style(title, FigureStyle::sized(1100, 760));
        map.pad(0.6);
        for t in tris {
            let Some(k) = label_of(t) else { continue };
            let v: Vec<Vec2> = t.iter().map(|x| point(*x, &pos, &cstar, gs)).collect();
            // Colours after the three drone colours, so no triangle looks like a drone.
            let color = PALETTE[(k + 2) % PALETTE.len()];
            map.polygon(&v, color);
            let centroid = (v[0] + v[1] + v[2]) / 3.0;
            map.text(centroid, format!("T{k}"), darken_for_text(color));
        }
        map.tethers(gs, &pos);
        let mut fin = vec![gs];
        fin.extend(cstar.iter().rev());
        map.polyline(&fin, KNOWN_EDGE);
        map.legend_entry(
            "tether at C* (after the moves)",
            Swatch::Line {
                color: KNOWN_EDGE,
                width: 2,
            },
        );
        map.legend_entry(
            "P_i: drone i now (P0: GS)",
            Swatch::Marker {
                marker: Marker::Triangle,
                color: drone_color(1),
                size: 10.0,
            },
        );
        map.legend_entry(
            "C*_i: target of drone i",
            Swatch::Marker {
                marker: Marker::Star,
                color: drone_color(1),
                size: 11.0,
            },
        );
        map.point(gs, Marker::Triangle, BLACK_ARROW, 13.0, Some("P0 (GS)"));
        for k in 0..3 {
            let c = drone_color(k + 1);
            let (i, p, q) = (k + 1, pos[k], cstar[k]);
            map.point(p, Marker::Triangle, c, 13.0, Some(&format!("P{i}")));
            map.point(q, Marker::Star, c, 14.0, Some(&format!("C*{i}")));
        }
        map
    }

    fn darken_for_text(c: RGBColor) -> RGBColor {
        crate::plot::darken(c, 0.35)
    }

    /// Writes `docs/img/triangles.png` (the 9 triangles of direct_follow_3, labelled as in table
    /// 3.2) and `docs/img/triangles-sequence.png` (the 5 of d2t2-d1t1-d3t3, with the T6 the
    /// thesis names dashed). Run by hand after changing the figure:
    /// `cargo test --release -p stem-cli docs_triangle_figures -- --ignored`.
    #[test]
    #[ignore = "writes docs/img/triangles*.png; run by hand"]
    fn docs_triangle_figures() {
        let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../docs/img");
        let direct = direct_triangles(3, 3);
        assert_eq!(direct.len(), 9);
        assert!(direct.iter().all(|t| label_of(t).is_some()));
        let map = triangles_map(
            "direct_follow_3 (NF = Nd = 3): the 9 triangles of table 3.2",
            &direct,
        );
        map.save(&dir.join("triangles.png")).expect("triangles.png");

        let order = [2, 1, 3];
        let swept = order_triangles(&order, 3);
        let mut labels: Vec<usize> = swept.iter().filter_map(label_of).collect();
        labels.sort();
        assert_eq!(labels, [3, 4, 7, 8, 9]);
        let mut map = triangles_map(
            "d2t2-d1t1-d3t3: drone 2 sweeps T7, T3; drone 1 T8; drone 3 T4, T9",
            &swept,
        );
        let (gs, pos, cstar) = docs_chain();
        let t6: Vec<Vec2> = table_3_2()[5]
            .iter()
            .chain(std::iter::once(&table_3_2()[5][0]))
            .map(|x| point(*x, &pos, &cstar, gs))
            .collect();
        map.dashed_polyline(&t6, UNKNOWN_EDGE);
        map.text(
            (t6[0] + t6[1] + t6[2]) / 3.0 + Vec2::new(0.0, -0.35),
            "T6?",
            UNKNOWN_EDGE,
        );
        map.legend_entry(
            "T6 (thesis's list): not swept",
            Swatch::Dashed {
                color: UNKNOWN_EDGE,
            },
        );
        for (step, d) in order.iter().enumerate() {
            let (a, b) = (pos[d - 1], cstar[d - 1]);
            map.dashed_polyline(&[a, b], BLACK_ARROW);
            map.text(
                a + (b - a) * 0.62,
                format!("move {}: d{d}", step + 1),
                BLACK_ARROW,
            );
        }
        map.legend_entry(
            "move k: drone i flies P_i -> C*_i",
            Swatch::Dashed { color: BLACK_ARROW },
        );
        map.save(&dir.join("triangles-sequence.png"))
            .expect("triangles-sequence.png");
        for name in ["triangles.png", "triangles-sequence.png"] {
            let len = std::fs::metadata(dir.join(name))
                .map(|m| m.len())
                .unwrap_or(0);
            assert!(len > 10_000 && len < 150_000, "{name}: {len} bytes");
        }
    }

    const BLACK_ARROW: RGBColor = RGBColor(20, 20, 20);
}
