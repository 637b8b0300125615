//! The checks of design 3.1: shapes and ranges of every value, then the geometry of the chain,
//! the targets and the obstacles.

use super::*;

/// Collects the problems of one validation pass.
pub(super) struct Checker<'l, 't> {
    pub(super) loc: &'l Locator<'t>,
    pub(super) issues: Vec<Issue>,
}

impl Checker<'_, '_> {
    pub(super) fn push(&mut self, location: Option<Location>, message: String) {
        self.issues.push(Issue { location, message });
    }

    pub(super) fn at(&mut self, path: &[Seg<'_>], message: String) {
        let location = self.loc.find(path);
        self.push(location, message);
    }

    pub(super) fn finite_point(&mut self, path: &[Seg<'_>], what: &str, p: [f64; 2]) {
        if !(p[0].is_finite() && p[1].is_finite()) {
            self.at(
                path,
                format!("{what} = {} must be finite (no nan or inf)", fmt_point(p)),
            );
        } else {
            self.bounded_point(path, what, p);
        }
    }

    pub(super) fn bounded_point(&mut self, path: &[Seg<'_>], what: &str, p: [f64; 2]) {
        if p[0].abs() > MAX_COORDINATE || p[1].abs() > MAX_COORDINATE {
            self.at(
                path,
                format!(
                    "{what} = {} must be within +-{MAX_COORDINATE:e} m",
                    fmt_point(p)
                ),
            );
        }
    }
}

/// A range rule for one parameter.
pub(super) enum Rule {
    Positive,
    NonNegative,
    Negative,
}

pub(super) fn check_f64(
    c: &mut Checker<'_, '_>,
    section: &str,
    name: &str,
    value: f64,
    rule: Rule,
) {
    let (ok, want) = match rule {
        Rule::Positive => (value > 0.0, "must be positive"),
        Rule::NonNegative => (value >= 0.0, "must be zero or positive"),
        Rule::Negative => (value < 0.0, "must be negative"),
    };
    if !ok {
        c.at(
            &[K(section), K(name)],
            format!("{section}.{name} = {} {want}", fmt_num(value)),
        );
    }
}

pub(super) fn check_count(
    c: &mut Checker<'_, '_>,
    section: &str,
    name: &str,
    value: usize,
    lo: usize,
    hi: usize,
) {
    if value < lo || value > hi {
        let want = if hi == usize::MAX {
            format!("must be at least {lo}")
        } else {
            format!("must be in {lo}..={hi}")
        };
        c.at(
            &[K(section), K(name)],
            format!("{section}.{name} = {value} {want}"),
        );
    }
}

pub(super) fn check_params(c: &mut Checker<'_, '_>, p: &Params, l: &LidarParams, pl: &PlantParams) {
    use Rule::{NonNegative as NN, Positive as Pos};
    let f = [
        ("ts", p.ts, Pos),
        ("d_emergency", p.d_emergency, NN),
        ("tether_max", p.tether_max, Pos),
        ("tether_min", p.tether_min, NN),
        ("d_min", p.d_min, NN),
        ("v_max", p.v_max, Pos),
        ("a_max", p.a_max, Pos),
        ("delta", p.delta, NN),
        ("sigma", p.sigma, NN),
        ("tau", p.tau, Pos),
        ("drone_radius", p.drone_radius, NN),
        ("clearance_margin", p.clearance_margin, NN),
        ("k_pos", p.k_pos, Pos),
        ("k_vel", p.k_vel, Pos),
        ("substep", p.substep, Pos),
        ("alpha", p.alpha, Pos),
        ("beta", p.beta, NN),
        ("q_weight", p.q_weight, Pos),
        ("tu_weight", p.tu_weight, Pos),
        ("ellipse_q", p.ellipse_q, Pos),
        ("epsilon", p.epsilon, Pos),
        ("shrink_distance", p.shrink_distance, NN),
        ("lambda", p.lambda, Pos),
        ("check_distance", p.check_distance, Pos),
        ("goal_tolerance", p.goal_tolerance, Pos),
        ("target_tolerance", p.target_tolerance, Pos),
        ("near_target", p.near_target, NN),
        ("rest_speed", p.rest_speed, Pos),
        ("backtrack_exit_distance", p.backtrack_exit_distance, Pos),
        (
            "backtrack_resume_distance",
            p.backtrack_resume_distance,
            Pos,
        ),
        ("offset_max", p.offset_max, NN),
    ];
    for (name, value, rule) in f {
        check_f64(c, "params", name, value, rule);
    }
    if !(0.0..=1.0).contains(&p.offset_gain) {
        c.at(
            &[K("params"), K("offset_gain")],
            format!("params.offset_gain = {} must be in [0, 1]", p.offset_gain),
        );
    }
    for (name, margin, bound, bound_name) in [
        ("v_margin", p.v_margin, p.v_max, "v_max"),
        ("a_margin", p.a_margin, p.a_max, "a_max"),
    ] {
        if margin >= 0.0 && bound > 0.0 && margin > 0.5 * bound {
            c.at(
                &[K("params"), K(name)],
                format!(
                    "params.{name} = {margin} must be at most half of params.{bound_name} = {bound} (negative derives it from [plant])"
                ),
            );
        }
    }
    check_count(c, "params", "horizon", p.horizon, 1, MAX_HORIZON);
    check_count(c, "params", "v_follow", p.v_follow, 1, usize::MAX);
    check_count(c, "params", "v_backtrack", p.v_backtrack, 1, usize::MAX);
    check_count(c, "params", "np", p.np, 3, MAX_NP);
    check_count(c, "params", "goal_spacing", p.goal_spacing, 1, usize::MAX);
    if p.tether_max > 0.0 && p.tether_min > p.tether_max {
        let location = c.loc.find_any(&[
            &[K("params"), K("tether_min")],
            &[K("params"), K("tether_max")],
        ]);
        c.push(
            location,
            format!(
                "params.tether_min = {} must not exceed params.tether_max = {}",
                p.tether_min, p.tether_max
            ),
        );
    }
    check_substep(
        c,
        "params",
        p.substep,
        0.01,
        "design: 10 ms or finer",
        p.ts,
        true,
    );
    check_count(c, "lidar", "rays", l.rays, 1, MAX_RAYS);
    check_f64(c, "lidar", "range", l.range, Rule::Positive);
    if l.range > MAX_RANGE {
        c.at(
            &[K("lidar"), K("range")],
            format!(
                "lidar.range = {} m must be at most {MAX_RANGE} m (a beam that hits nothing reads the range, and the free space grows towards it)",
                fmt_num(l.range)
            ),
        );
    } else if p.epsilon > 0.0 && l.range / p.epsilon > MAX_GROWTH_STEPS {
        let location = c
            .loc
            .find_any(&[&[K("lidar"), K("range")], &[K("params"), K("epsilon")]]);
        c.push(
            location,
            format!(
                "lidar.range / params.epsilon = {} / {} = {} growth steps per free-space vertex; at most {MAX_GROWTH_STEPS}",
                fmt_num(l.range),
                fmt_num(p.epsilon),
                fmt_num(l.range / p.epsilon)
            ),
        );
    }
    check_f64(c, "lidar", "noise_std", l.noise_std, Rule::NonNegative);
    if !(0.0..=1.0).contains(&l.dropout) {
        c.at(
            &[K("lidar"), K("dropout")],
            format!("lidar.dropout = {} must be in [0, 1]", l.dropout),
        );
    }
    check_plant(c, p, pl);
}

/// `[section] substep` (s, positive, checked elsewhere): at most `max` (`note` says why), at
/// most `ts`, and, when `counted` (the plant integrates with it), at most
/// [`MAX_SUBSTEPS_PER_TICK`] substeps per tick.
pub(super) fn check_substep(
    c: &mut Checker<'_, '_>,
    section: &str,
    substep: f64,
    max: f64,
    note: &str,
    ts: f64,
    counted: bool,
) {
    if substep <= 0.0 || ts <= 0.0 {
        return;
    }
    let both = |first: &str| {
        let (a, b) = if first == "ts" {
            ([K("params"), K("ts")], [K(section), K("substep")])
        } else {
            ([K(section), K("substep")], [K("params"), K("ts")])
        };
        c.loc.find_any(&[&a, &b])
    };
    if substep > max {
        c.at(
            &[K(section), K("substep")],
            format!("{section}.substep = {substep} s must be at most {max} s ({note})"),
        );
    } else if substep > ts {
        let location = both("substep");
        c.push(
            location,
            format!(
                "{section}.substep = {} s must not exceed params.ts = {} s",
                fmt_num(substep),
                fmt_num(ts)
            ),
        );
    } else if counted && ts / substep > MAX_SUBSTEPS_PER_TICK {
        let location = both("ts");
        c.push(
            location,
            format!(
                "params.ts = {} s is {} substeps of {section}.substep = {} s; at most {MAX_SUBSTEPS_PER_TICK} per tick",
                fmt_num(ts),
                fmt_num(ts / substep),
                fmt_num(substep)
            ),
        );
    }
}

pub(super) fn check_plant(c: &mut Checker<'_, '_>, p: &Params, pl: &PlantParams) {
    use Rule::{Negative as Neg, NonNegative as NN, Positive as Pos};
    let f = [
        ("substep", pl.substep, Pos),
        ("drone_mass", pl.drone_mass, Pos),
        ("winch_mass", pl.winch_mass, Pos),
        ("winch_radius", pl.winch_radius, Pos),
        ("winch_inner_radius", pl.winch_inner_radius, NN),
        ("winch_friction", pl.winch_friction, NN),
        ("winch_torque_min", pl.winch_torque_min, Neg),
        ("winch_torque_max", pl.winch_torque_max, Pos),
        ("cable_density", pl.cable_density, NN),
        ("tether_stiffness", pl.tether_stiffness, Pos),
        ("tension_ref", pl.tension_ref, NN),
        ("winch_stiffness", pl.winch_stiffness, NN),
        ("winch_damping", pl.winch_damping, NN),
        ("state_noise_std", pl.state_noise_std, NN),
        ("velocity_noise_std", pl.velocity_noise_std, NN),
    ];
    for (name, value, rule) in f {
        check_f64(c, "plant", name, value, rule);
    }
    check_substep(
        c,
        "plant",
        pl.substep,
        MAX_TETHERED_SUBSTEP,
        "1 ms or finer",
        p.ts,
        pl.model == PlantModel::Tethered,
    );
    if pl.winch_radius > 0.0 && pl.winch_inner_radius >= pl.winch_radius {
        let location = c.loc.find_any(&[
            &[K("plant"), K("winch_inner_radius")],
            &[K("plant"), K("winch_radius")],
        ]);
        c.push(
            location,
            format!(
                "plant.winch_inner_radius = {} must be less than plant.winch_radius = {}",
                pl.winch_inner_radius, pl.winch_radius
            ),
        );
    }
}

/// The scenario name becomes part of the run directory `runs/<name>-<time>` (design 3.3).
pub(super) fn check_name(c: &mut Checker<'_, '_>, name: &str) {
    let path = [K("name")];
    if name.trim().is_empty() {
        c.at(&path, "name must not be empty".to_string());
    } else if name
        .chars()
        .any(|ch| ch == '/' || ch == '\\' || ch.is_control())
        || name == "."
        || name == ".."
    {
        c.at(
            &path,
            format!("name = {name:?} must be usable as a directory name (no '/', '\\' or control characters)"),
        );
    }
}

/// The ground station's position as written (the origin when left out).
pub(super) fn ground_station(raw: &RawScenario) -> [f64; 2] {
    raw.chain.ground_station.unwrap_or([0.0, 0.0])
}

/// The chain's and the mission's shapes and ranges: Nd, finite positions, targets, limits.
pub(super) fn check_chain_and_mission(c: &mut Checker<'_, '_>, raw: &RawScenario) {
    let nd = raw.chain.initial.len();
    if !(1..=MAX_DRONES).contains(&nd) {
        c.at(
            &[K("chain"), K("initial")],
            format!("chain.initial lists {nd} drones; Nd must be in 1..={MAX_DRONES}"),
        );
    }
    let gs_raw = raw.chain.ground_station.unwrap_or([0.0, 0.0]);
    c.finite_point(
        &[K("chain"), K("ground_station")],
        "chain.ground_station",
        gs_raw,
    );
    for (i, p) in raw.chain.initial.iter().enumerate() {
        c.finite_point(
            &[K("chain"), K("initial"), I(i)],
            &format!("drone {} position", i + 1),
            *p,
        );
    }
    if raw.mission.targets.is_empty() {
        c.at(
            &[K("mission"), K("targets")],
            "mission.targets is empty: give at least one leader target".to_string(),
        );
    }
    for (i, p) in raw.mission.targets.iter().enumerate() {
        c.finite_point(
            &[K("mission"), K("targets"), I(i)],
            &format!("target {}", i + 1),
            *p,
        );
    }
    if let Some(t) = raw.mission.max_ticks
        && !(1..=MAX_TICKS).contains(&t)
    {
        c.at(
            &[K("mission"), K("max_ticks")],
            format!("mission.max_ticks = {t} must be in 1..={MAX_TICKS} (the recording grows with every tick)"),
        );
    }
    if let Some(r) = raw.mission.max_replans
        && r > MAX_REPLANS
    {
        c.at(
            &[K("mission"), K("max_replans")],
            format!("mission.max_replans = {r} must be in 0..={MAX_REPLANS} (each replan is a planner call)"),
        );
    }
    if raw.mission.targets.len() > MAX_TARGETS {
        c.at(
            &[K("mission"), K("targets")],
            format!(
                "mission.targets lists {} targets; at most {MAX_TARGETS}",
                raw.mission.targets.len()
            ),
        );
    }
}

/// Every obstacle: the count, a finite center, finite positive bounded semi-axes, a finite angle.
pub(super) fn check_obstacles(c: &mut Checker<'_, '_>, raw: &RawScenario) {
    if raw.obstacles.len() > MAX_OBSTACLES {
        c.at(
            &[K("obstacle")],
            format!(
                "{} obstacles; at most {MAX_OBSTACLES} (every LiDAR beam is cast against each, every tick)",
                raw.obstacles.len()
            ),
        );
    }
    for (j, o) in raw.obstacles.iter().enumerate() {
        let n = j + 1;
        c.finite_point(
            &[K("obstacle"), I(j), K("center")],
            &format!("obstacle {n} center"),
            o.center,
        );
        let [a, b] = o.semi_axes;
        if !(a.is_finite() && b.is_finite()) {
            c.at(
                &[K("obstacle"), I(j), K("semi_axes")],
                format!(
                    "obstacle {n} semi_axes = {} must be finite (no nan or inf)",
                    fmt_point(o.semi_axes)
                ),
            );
        } else if a <= 0.0 || b <= 0.0 {
            c.at(
                &[K("obstacle"), I(j), K("semi_axes")],
                format!(
                    "obstacle {n} semi_axes = {} must both be positive",
                    fmt_point(o.semi_axes)
                ),
            );
        } else {
            c.bounded_point(
                &[K("obstacle"), I(j), K("semi_axes")],
                &format!("obstacle {n} semi_axes"),
                o.semi_axes,
            );
        }
        if !o.angle.is_finite() {
            c.at(
                &[K("obstacle"), I(j), K("angle")],
                format!(
                    "obstacle {n} angle = {} must be finite (no nan or inf)",
                    o.angle
                ),
            );
        }
    }
}

/// All checks of design 3.1, in two passes: shapes and ranges first; geometry only when the
/// first pass found nothing (it needs finite values and valid parameters).
pub(super) fn validate(
    raw: &RawScenario,
    file: &str,
    loc: &Locator<'_>,
) -> Result<Scenario, ScenarioError> {
    let mut c = Checker {
        loc,
        issues: Vec::new(),
    };
    check_name(&mut c, &raw.name);

    check_chain_and_mission(&mut c, raw);
    check_obstacles(&mut c, raw);
    for (section, names) in [
        ("params", raw.params.non_finite_fields()),
        ("lidar", raw.lidar.non_finite_fields()),
        ("plant", raw.plant.non_finite_fields()),
    ] {
        for name in names {
            c.at(
                &[K(section), K(name)],
                format!("{section}.{name} must be finite (no nan or inf)"),
            );
        }
    }
    let (params, mut param_rows) = raw.params.resolve();
    let (lidar, lidar_rows) = raw.lidar.resolve();
    param_rows.extend(lidar_rows);
    let (plant, plant_rows) = raw.plant.resolve();
    param_rows.extend(plant_rows);
    let (freespace, rows) = raw.freespace.resolve();
    param_rows.extend(rows);
    let (mpc, rows) = raw.mpc.resolve();
    param_rows.extend(rows);
    let (planner, rows) = raw.planner.resolve();
    param_rows.extend(rows);
    let methods = Methods {
        freespace: freespace.method,
        mpc: mpc.method,
        planner: planner.method,
    };
    if c.issues.is_empty() {
        check_params(&mut c, &params, &lidar, &plant);
    }
    if !c.issues.is_empty() {
        return Err(ScenarioError {
            file: file.to_string(),
            kind: ErrorKind::Invalid,
            issues: c.issues,
        });
    }

    let v = |p: [f64; 2]| Vec2::new(p[0], p[1]);
    let gs_raw = ground_station(raw);
    let scenario = Scenario {
        name: raw.name.clone(),
        description: raw.description.clone().unwrap_or_default(),
        ground_station: v(gs_raw),
        initial: raw.chain.initial.iter().copied().map(v).collect(),
        targets: raw.mission.targets.iter().copied().map(v).collect(),
        max_ticks: raw.mission.max_ticks.unwrap_or(DEFAULT_MAX_TICKS),
        on_unknown: raw.mission.on_unknown.unwrap_or_default(),
        max_replans: raw.mission.max_replans.unwrap_or(DEFAULT_MAX_REPLANS),
        on_unreachable: raw.mission.on_unreachable.unwrap_or_else(|| {
            OnUnreachable::default_for(raw.mission.on_unknown.unwrap_or_default())
        }),
        obstacles: raw
            .obstacles
            .iter()
            .map(|o| Obstacle {
                ellipse: Ellipse::new(v(o.center), o.semi_axes[0], o.semi_axes[1], o.angle),
                known: o.known.unwrap_or(true),
            })
            .collect(),
        params,
        lidar,
        plant,
        methods,
        param_rows,
        source: String::new(),
    };
    check_geometry(&mut c, &scenario);
    if c.issues.is_empty() {
        Ok(scenario)
    } else {
        Err(ScenarioError {
            file: file.to_string(),
            kind: ErrorKind::Invalid,
            issues: c.issues,
        })
    }
}

/// A vehicle of the chain: drone `i` (1-based) or the ground station.
#[derive(Clone, Copy, PartialEq)]
pub(super) enum Vehicle {
    Drone(usize),
    Gs,
}

impl std::fmt::Display for Vehicle {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Vehicle::Drone(i) => write!(f, "drone {i}"),
            Vehicle::Gs => f.write_str("the ground station"),
        }
    }
}

pub(super) fn check_geometry(c: &mut Checker<'_, '_>, s: &Scenario) {
    let r = s.params.drone_radius;
    let vehicles: Vec<(Vehicle, Vec2)> = s
        .initial
        .iter()
        .enumerate()
        .map(|(i, p)| (Vehicle::Drone(i + 1), *p))
        .chain(std::iter::once((Vehicle::Gs, s.ground_station)))
        .collect();
    let path_of = |v: Vehicle| -> Vec<Seg<'static>> {
        match v {
            Vehicle::Drone(i) => vec![K("chain"), K("initial"), I(i - 1)],
            Vehicle::Gs => vec![K("chain"), K("ground_station")],
        }
    };
    let pt = |p: Vec2| fmt_point([p.x, p.y]);
    let kind = |o: &Obstacle| if o.known { "known" } else { "unknown" };

    // Vehicles inside an obstacle inflated by the vehicle radius (known or not: the true world).
    let mut inside: Vec<(Vehicle, usize)> = Vec::new();
    for &(who, p) in &vehicles {
        for (j, o) in s.obstacles.iter().enumerate() {
            let d = o.ellipse.signed_distance(p);
            // A distance the geometry cannot compute (NaN) is a problem too.
            if d.is_nan() || d < r {
                inside.push((who, j));
                let what = if d.is_nan() {
                    format!(
                        "has no computable distance to {} obstacle {} (its semi-axes differ too much in scale)",
                        kind(o),
                        j + 1
                    )
                } else if d < 0.0 {
                    format!("is inside {} obstacle {}", kind(o), j + 1)
                } else {
                    format!(
                        "is {d:.3} m from {} obstacle {}, closer than params.drone_radius = {r} m",
                        kind(o),
                        j + 1
                    )
                };
                c.at(&path_of(who), format!("{who} at {} {what}", pt(p)));
            }
        }
    }

    // Overlapping vehicles: any two closer than two radii (or coinciding).
    for (a, &(va, pa)) in vehicles.iter().enumerate() {
        for &(vb, pb) in &vehicles[a + 1..] {
            let d = (pa - pb).norm();
            if d < 2.0 * r || d == 0.0 {
                let at = match (va, vb) {
                    (_, Vehicle::Drone(_)) => path_of(vb),
                    _ => path_of(va),
                };
                c.at(
                    &at,
                    format!(
                        "{va} at {} and {vb} at {} overlap: {d:.3} m apart, less than 2 * params.drone_radius = {} m",
                        pt(pa),
                        pt(pb),
                        2.0 * r
                    ),
                );
            }
        }
    }

    // Tethers: i joins drone i and drone i+1; tether Nd joins drone Nd and the GS.
    let nd = s.initial.len();
    for i in 0..nd {
        let (p0, v0) = (s.initial[i], Vehicle::Drone(i + 1));
        let (p1, v1) = if i + 1 < nd {
            (s.initial[i + 1], Vehicle::Drone(i + 2))
        } else {
            (s.ground_station, Vehicle::Gs)
        };
        let len = (p1 - p0).norm();
        if len > s.params.tether_max {
            c.at(
                &path_of(v0),
                format!(
                    "tether {} from {v0} at {} to {v1} at {} is {len:.3} m long, more than params.tether_max = {} m",
                    i + 1,
                    pt(p0),
                    pt(p1),
                    s.params.tether_max
                ),
            );
        }
        for (j, o) in s.obstacles.iter().enumerate() {
            let already = inside.contains(&(v0, j)) || inside.contains(&(v1, j));
            // Touching, crossing, or not computable (NaN).
            let gap = o.ellipse.segment_distance(p0, p1);
            if !already && (gap.is_nan() || gap <= 0.0) {
                c.at(
                    &path_of(v0),
                    format!(
                        "tether {} from {v0} at {} to {v1} at {} crosses {} obstacle {}",
                        i + 1,
                        pt(p0),
                        pt(p1),
                        kind(o),
                        j + 1
                    ),
                );
            }
        }
    }

    // Targets inside a known obstacle inflated by the drone radius.
    for (t, p) in s.targets.iter().enumerate() {
        for (j, o) in s.obstacles.iter().enumerate().filter(|(_, o)| o.known) {
            let d = o.ellipse.signed_distance(*p);
            if d.is_nan() || d < r {
                let what = if d.is_nan() {
                    "has no computable distance to".to_string()
                } else if d < 0.0 {
                    "is inside".to_string()
                } else {
                    format!("is {d:.3} m, closer than params.drone_radius = {r} m, from")
                };
                c.at(
                    &[K("mission"), K("targets"), I(t)],
                    format!(
                        "target {} at {} {what} known obstacle {}",
                        t + 1,
                        pt(*p),
                        j + 1
                    ),
                );
            }
        }
    }
}
