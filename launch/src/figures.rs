//! The figures of a run (`plots/` of the run directory), after the thesis's chapter 4:
//!
//! | file | thesis figure |
//! |---|---|
//! | `map_start.png` | 4.1 / 4.16: initial chain, targets, first polygons |
//! | `phase<k>_start.png` | 4.7 / 4.19: the planner's C* for target k, polygons, goals |
//! | `phase<k>_exit.png` | 4.8 / 4.20 / 4.24: the tick a backtrack ended |
//! | `map_end.png` | 4.6 / 4.13 / 4.18 / 4.21: trajectories and final configuration |
//! | `positions.png` | 4.4 / 4.11: x and y of every drone, C* dashed, references as dots |
//! | `velocities.png` | 4.5 / 4.12: vx and vy with the bounds |
//! | `distances.png` | 4.14: consecutive inter-drone distances with d_min; tether lengths |
//! | `compute.png` | 4.15: compute time per tick with its mean |

use crate::CliError;
use crate::plot::{
    FigureStyle, HLine, Marker, Panel, Series, WorldMap, drone_color, time_series_panels,
};
use std::path::Path;
use stem_core::Vec2;
use stem_core::geometry::ConvexPolygon;
use stem_core::scenario::Scenario;
use stem_core::sim::{Summary, TickRecord};

fn v(p: &[f64; 2]) -> Vec2 {
    Vec2::new(p[0], p[1])
}

fn err(e: impl std::fmt::Display) -> CliError {
    CliError::Internal(format!("plot: {e}"))
}

fn snapshot(
    scenario: &Scenario,
    rec: &TickRecord,
    title: &str,
    path: &Path,
) -> Result<(), CliError> {
    let mut map = WorldMap::new(title);
    map.obstacles(&scenario.obstacles);
    let polys: Vec<ConvexPolygon> = rec
        .polytopes
        .iter()
        .map(|vs| ConvexPolygon::from_ccw(vs.iter().map(v).collect()))
        .collect();
    map.polytopes(&polys);
    let pos: Vec<Vec2> = rec.positions.iter().map(v).collect();
    map.tethers(scenario.ground_station, &pos);
    map.ground_station(scenario.ground_station);
    if !rec.targets.is_empty() {
        let t: Vec<Vec2> = rec.targets.iter().map(v).collect();
        map.configuration(&t, Marker::Star, "targets C*");
    }
    let goals: Vec<Vec2> = rec.goals.iter().map(v).collect();
    map.goals(&goals);
    for (k, t) in scenario.targets.iter().enumerate() {
        map.point(
            *t,
            Marker::Cross,
            drone_color(1),
            14.0,
            Some(&format!("T{}", k + 1)),
        );
    }
    map.drones(&pos);
    map.save(path).map(|_| ()).map_err(err)
}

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
    let nd = scenario.nd();
    let p = &scenario.params;
    snapshot(
        scenario,
        first,
        &format!("{}: initial conditions", scenario.name),
        &dir.join("map_start.png"),
    )?;
    for (k, ph) in summary.phases.iter().enumerate() {
        // The first tick that tracks this phase's C*.
        if let Some(r) = records.iter().find(|r| {
            r.tick > ph.start_tick
                && r.targets.len() == nd
                && r.targets
                    .iter()
                    .zip(&ph.configuration)
                    .all(|(a, b)| (v(a) - v(b)).norm() < 1e-9)
        }) {
            let title = format!(
                "target {} ({}, {}): {}, NF = {}",
                k + 1,
                ph.target[0],
                ph.target[1],
                ph.strategy,
                ph.free_drones
            );
            snapshot(
                scenario,
                r,
                &title,
                &dir.join(format!("phase{}_start.png", k + 1)),
            )?;
        }
        if let Some(exit) = ph.backtrack_exit_tick
            && let Some(r) = records.iter().find(|r| r.tick == exit)
        {
            let title = format!(
                "target {}: backtrack ends ({})",
                k + 1,
                ph.backtrack_exit.as_deref().unwrap_or("")
            );
            snapshot(
                scenario,
                r,
                &title,
                &dir.join(format!("phase{}_exit.png", k + 1)),
            )?;
        }
    }

    // Trajectories and final configuration.
    let last = records.last().unwrap_or(first);
    let mut map = WorldMap::new(format!(
        "{}: {} after {} ticks",
        scenario.name,
        summary.outcome.name(),
        summary.ticks
    ));
    map.obstacles(&scenario.obstacles);
    for i in 0..nd {
        let traj: Vec<Vec2> = records.iter().map(|r| v(&r.positions[i])).collect();
        map.trajectory(i + 1, &traj);
    }
    let pos: Vec<Vec2> = last.positions.iter().map(v).collect();
    map.tethers(scenario.ground_station, &pos);
    map.ground_station(scenario.ground_station);
    for ph in &summary.phases {
        let c: Vec<Vec2> = ph.configuration.iter().map(v).collect();
        if c.len() == nd {
            map.configuration(&c, Marker::Star, "targets C*");
        }
    }
    map.drones(&pos);
    map.save(&dir.join("map_end.png")).map_err(err)?;

    let style = FigureStyle::sized(1400, 1000);
    let t: Vec<f64> = records.iter().map(|r| r.t).collect();
    let series_of = |f: &dyn Fn(&TickRecord, usize) -> f64, name: &str| -> Vec<Series> {
        (0..nd)
            .map(|i| {
                Series::line(
                    format!("{name}{}", i + 1),
                    records
                        .iter()
                        .zip(&t)
                        .map(|(r, &tt)| (tt, f(r, i)))
                        .collect(),
                    drone_color(i + 1),
                )
            })
            .collect()
    };
    // Positions with references (dots) and targets (dashed).
    let mut panels = Vec::new();
    for (c, axis) in ["x", "y"].iter().enumerate() {
        let mut s = series_of(&|r, i| r.positions[i][c], &format!("{axis}_"));
        for i in 0..nd {
            s.push(Series::dots(
                format!("u*_{}", i + 1),
                records.iter().map(|r| (r.t, r.references[i][c])).collect(),
                drone_color(i + 1),
            ));
            s.push(Series::dashed(
                format!("C*_{}", i + 1),
                records
                    .iter()
                    .filter(|r| r.targets.len() == nd)
                    .map(|r| (r.t, r.targets[i][c]))
                    .collect(),
                drone_color(i + 1),
            ));
        }
        panels.push(Panel {
            y_label: format!("{axis} [m]"),
            series: s,
            hlines: vec![],
        });
    }
    time_series_panels(
        &dir.join("positions.png"),
        "positions",
        "t [s]",
        &panels,
        &style,
    )
    .map_err(err)?;

    let vbounds = vec![
        HLine::new("±v_max", p.v_max),
        HLine::new("±v_max", -p.v_max),
    ];
    let panels: Vec<Panel> = ["x", "y"]
        .iter()
        .enumerate()
        .map(|(c, axis)| Panel {
            y_label: format!("v_{axis} [m/s]"),
            series: series_of(&|r, i| r.velocities[i][c], &format!("v{axis}_")),
            hlines: vbounds.clone(),
        })
        .collect();
    time_series_panels(
        &dir.join("velocities.png"),
        "velocities",
        "t [s]",
        &panels,
        &style,
    )
    .map_err(err)?;

    let mut dist = Vec::new();
    for i in 0..nd.saturating_sub(1) {
        dist.push(Series::line(
            format!("|P{} - P{}|", i + 1, i + 2),
            records
                .iter()
                .map(|r| (r.t, (v(&r.positions[i]) - v(&r.positions[i + 1])).norm()))
                .collect(),
            drone_color(i + 1),
        ));
    }
    let mut tethers = Vec::new();
    for i in 0..nd {
        let other = |r: &TickRecord| {
            if i + 1 < nd {
                v(&r.positions[i + 1])
            } else {
                scenario.ground_station
            }
        };
        tethers.push(Series::line(
            format!("tether {}", i + 1),
            records
                .iter()
                .map(|r| (r.t, (v(&r.positions[i]) - other(r)).norm()))
                .collect(),
            drone_color(i + 1),
        ));
    }
    let panels = vec![
        Panel {
            y_label: "distance [m]".into(),
            series: dist,
            hlines: vec![HLine::new("d_min", p.d_min)],
        },
        Panel {
            y_label: "tether length [m]".into(),
            series: tethers,
            hlines: vec![HLine::new("tether_max", p.tether_max)],
        },
    ];
    time_series_panels(
        &dir.join("distances.png"),
        "inter-drone distances and tether lengths",
        "t [s]",
        &panels,
        &style,
    )
    .map_err(err)?;

    let mpc: Vec<(f64, f64)> = records.iter().map(|r| (r.t, r.times_ms.mpc)).collect();
    let tick: Vec<(f64, f64)> = records.iter().map(|r| (r.t, r.times_ms.tick)).collect();
    let panels = vec![Panel {
        y_label: "compute time [ms]".into(),
        series: vec![
            Series::dots("MPC", mpc, drone_color(1)),
            Series::dots("whole tick", tick, drone_color(2)),
        ],
        hlines: vec![
            HLine::new("mean MPC", summary.timing_ms.mpc.mean),
            HLine::new("mean tick", summary.timing_ms.tick.mean),
        ],
    }];
    time_series_panels(
        &dir.join("compute.png"),
        "compute time per tick",
        "t [s]",
        &panels,
        &FigureStyle::sized(1200, 700),
    )
    .map_err(err)?;
    Ok(())
}
