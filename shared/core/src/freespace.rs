//! Convex approximation of the free space from merged LiDAR readings (thesis 3.3).
//!
//! One [`PairPolygon`] per tether `j = 1..Nd` (tether `j` joins drone `j` and drone `j+1`, tether
//! `Nd` joins drone `Nd` and the ground station). For each pair the stage
//!
//! 1. **merges** the two scans (3.14-3.15): every hit of either sensor is kept; a max-range
//!    reading of one sensor (nothing hit) is dropped when it lies strictly inside the range disc
//!    of the other sensor, if that sensor scanned ([`merge_scans`]);
//! 2. **removes the encumbrance** by treating every merged reading as a disc of radius
//!    `drone_radius`: the polygon is built to keep its every point at least `drone_radius` from
//!    every reading, so a drone disc centred anywhere in it contains no reading;
//! 3. solves the **ellipse LP** (3.16-3.26) in `k1 = 1/a^2`, `k2 = 1/b^2`, centred on the tether
//!    midpoint and aligned with the tether, exactly ([`solve_ellipse_lp`], a walk along the
//!    convex piecewise-linear objective; [`solve_ellipse_lp_clarabel`] solves the same LP with
//!    Clarabel and is kept for comparison);
//! 4. **discretises** the ellipse into `Np` vertices at a constant polar angle step from the
//!    centre, starting on the tether axis; shrinks that seed just enough to keep `drone_radius`
//!    from every reading (a homothety about the centre, or the convex hull with the drones);
//! 5. **expands** the vertices one at a time along their centre rays by steps of `epsilon`, as
//!    far as the polygon stays convex, free of readings and within `expansion_limit` of the
//!    centre, and repeats passes until no vertex moves; then **unlocks** straight runs of
//!    vertices, which lock each other, by tent moves ([`unlock`]) and expands again, until
//!    neither moves a vertex (the thesis's aim, the largest convex set);
//! 6. **shrinks** the polygon by `d_emergency` (3.28-3.31) when the caller asks for it, never so
//!    far that a drone of the pair leaves it.
//!
//! See `docs/freespace.md` for the choices where the thesis is vague and what is guaranteed.
//!
//! The geometry helpers at the end ([`convex_polygon_unit_disc_area`],
//! [`polygon_ellipse_overlap_area`]) belong with `geometry.rs`; they live here because this stage
//! is their only user so far.

use crate::Vec2;
use crate::geometry::{ConvexPolygon, Ellipse, Halfspace, cross};
use crate::lidar::Scan;
use crate::scenario::{LidarParams, Params};
use std::f64::consts::TAU;

/// Lower bound of `k1` and `k2` in the ellipse LP (1/m^2): the strict inequalities `k > 0` of
/// (3.24) become `k >= K_MIN`, so the semi-axes never exceed `1/sqrt(K_MIN)` (about 31.6 km).
pub const K_MIN: f64 = 1e-9;

/// Margin, m, by which a drone stays inside an edge whose `d_emergency` shrink was limited.
pub const SHRINK_MARGIN: f64 = 1e-6;

/// Below this distance, m, the two drones of a pair count as coincident: the tether direction
/// is meaningless and the world x axis is used instead.
pub const DEGENERATE_LENGTH: f64 = 1e-6;

/// Smallest clearance, m, kept between the polygon and every reading (used when
/// `drone_radius` is 0, so that a reading never lies in the closed polygon).
pub const MIN_CLEARANCE: f64 = 1e-9;

/// m, the room a reduced pair's tether keeps towards its nearest reading
/// ([`PolygonFlags::reduced`]): its clearance is what the tether has less this, never less than
/// `drone_radius`.
pub const REDUCED_ROOM: f64 = 0.01;

/// Halvings of the seed scale tried before a pair is declared blocked.
const SEED_HALVINGS: usize = 48;

/// Which solver the production path uses for the ellipse LP.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum LpMethod {
    /// The exact two-variable solver [`solve_ellipse_lp`] (default; several hundred times
    /// faster than Clarabel on 720 readings).
    Exact,
    /// Clarabel, [`solve_ellipse_lp_clarabel`].
    Clarabel,
}

/// Parameters of the free-space stage.
#[derive(Clone, Debug, PartialEq)]
pub struct FreeSpaceParams {
    /// m, vehicle encumbrance: every reading is a disc of this radius (3.3).
    pub drone_radius: f64,
    /// m, kept from every reading beyond `drone_radius` (`[params] clearance_margin` plus, for
    /// noisy sensors, the reading allowance of [`crate::mpc::robust_margins`]). A pair whose
    /// tether is nearer a reading than the full clearance keeps what it has (never less than
    /// `drone_radius`): see [`PolygonFlags::reduced`].
    pub clearance_margin: f64,
    /// m, offset of the reduction (3.28-3.31).
    pub d_emergency: f64,
    /// Axis-ratio bound `q` of the ellipse, `a/b >= q`, i.e. `k1 q^2 <= k2` (3.24).
    pub q: f64,
    /// Requested vertex count `Np`; see [`FreeSpaceParams::vertex_count`].
    pub np: usize,
    /// m, vertex expansion step `epsilon`; 0 disables the expansion.
    pub epsilon: f64,
    /// m, largest distance of a vertex from the ellipse centre (default: the LiDAR range).
    pub expansion_limit: f64,
    /// Solver of the ellipse LP.
    pub lp: LpMethod,
}

impl FreeSpaceParams {
    /// The stage's parameters from a scenario's `[params]` and `[lidar]`.
    pub fn new(p: &Params, l: &LidarParams) -> Self {
        Self {
            drone_radius: p.drone_radius,
            clearance_margin: p.clearance_margin,
            d_emergency: p.d_emergency,
            q: p.ellipse_q,
            np: p.np,
            epsilon: p.epsilon,
            expansion_limit: l.range,
            lp: LpMethod::Exact,
        }
    }

    /// Vertices actually used: `np` rounded up to an even number, at least 4, so that both
    /// tether-axis directions carry a vertex (the drones lie on the axis).
    pub fn vertex_count(&self) -> usize {
        let n = self.np.max(4);
        n + n % 2
    }

    /// The stage's parameters for a scenario: [`FreeSpaceParams::new`] with the reading
    /// allowance for sensor and estimate noise added to the clearance margin.
    pub fn for_scenario(s: &crate::scenario::Scenario) -> Self {
        let mut p = Self::new(&s.params, &s.lidar);
        p.clearance_margin += crate::mpc::robust_margins(s).clearance;
        p
    }

    /// Clearance the polygon keeps from every reading when it can: `drone_radius` plus
    /// `clearance_margin`, at least [`MIN_CLEARANCE`].
    pub fn clearance(&self) -> f64 {
        let m = if self.clearance_margin.is_finite() {
            self.clearance_margin.max(0.0)
        } else {
            0.0
        };
        self.physical_clearance() + m
    }

    /// The least clearance a safe polygon keeps: `drone_radius` (the physical bound of a drone
    /// centred in it), at least [`MIN_CLEARANCE`].
    pub fn physical_clearance(&self) -> f64 {
        if self.drone_radius.is_finite() {
            self.drone_radius.max(MIN_CLEARANCE)
        } else {
            MIN_CLEARANCE
        }
    }
}

/// What happened while building one pair's polygon.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct PolygonFlags {
    /// The `d_emergency` shrink was requested and applied.
    pub shrunk: bool,
    /// At least one edge moved less than `d_emergency` to keep both drones inside.
    pub shrink_limited: bool,
    /// The ellipse LP (3.16-3.26) is infeasible (a reading on the open tether segment or at the
    /// centre); [`PairPolygon::ellipse`] is `None`.
    pub lp_infeasible: bool,
    /// The drones nearly coincide (closer than [`DEGENERATE_LENGTH`]); the x axis replaced the
    /// tether direction.
    pub degenerate_pair: bool,
    /// No merged reading is a hit: both scans saw nothing.
    pub all_max_range: bool,
    /// No safe polygon exists: a reading is closer than `drone_radius` to the tether segment
    /// (or no polygon of positive area clears the readings). The polygon ignores those readings
    /// and still contains the pair, for the plots; it is not safe ([`PolygonFlags::is_safe`]),
    /// and the MPC does not use the tick's set S(k) but its last feasible set (3.4.4).
    pub blocked: bool,
    /// A reading is nearer the tether than the full clearance (`drone_radius` +
    /// `clearance_margin`) but not nearer than `drone_radius`: the polygon keeps the clearance
    /// the tether has now ([`PairPolygon::clearance`]), so the margin is phased back in as
    /// the pair moves away instead of leaving no polygon at all.
    pub reduced: bool,
    /// The exact check after the build found a reading nearer the polygon than its clearance
    /// (a fault of the construction): the polygon is not safe.
    pub reading_violation: bool,
    /// The ellipse seed could not be scaled about the centre without losing a drone; the seed is
    /// the convex hull of a smaller copy and the drones.
    pub hull_seed: bool,
}

impl PolygonFlags {
    /// True when the polygon may be used as a safe set: not blocked, and the exact check
    /// against the readings passed.
    pub fn is_safe(&self) -> bool {
        !self.blocked && !self.reading_violation
    }
}

/// The free-space polygon `D_j` of one tether.
#[derive(Clone, Debug, PartialEq)]
pub struct PairPolygon {
    /// The polygon, counter-clockwise vertices and one unit-normal half-plane per edge.
    pub polygon: ConvexPolygon,
    /// The optimal LP ellipse (3.16-3.26), for plots; `None` when the LP is infeasible.
    pub ellipse: Option<Ellipse>,
    /// What happened.
    pub flags: PolygonFlags,
    /// Area of `polygon`, m^2.
    pub area: f64,
    /// m, the clearance the polygon was built to keep from every reading: the full clearance,
    /// or less for a [`PolygonFlags::reduced`] pair.
    pub clearance: f64,
    /// m, the exact distance from the polygon to the nearest merged reading (negative: a
    /// reading inside), checked after the build; infinite without readings.
    pub reading_clearance: f64,
}

impl PairPolygon {
    /// m, how much deeper than the polygon's edges its drones should keep: the full clearance
    /// of `params` minus the clearance the polygon was built with. 0 for a pair built with the
    /// full clearance; for a reduced pair, the margin the tether gave up, which the MPC asks
    /// the drones to win back ([`crate::mpc::MpcInput::insets`]): a drone at depth `d` inside
    /// a polygon whose edges keep `c` from every reading keeps `c + d` itself, and so does
    /// the tether between two such drones. Without it, the clearance of a reduced pair
    /// ratchets down tick after tick to `drone_radius` (issue 16).
    pub fn inset(&self, params: &FreeSpaceParams) -> f64 {
        let d = params.clearance() - self.clearance;
        if d.is_finite() { d.max(0.0) } else { 0.0 }
    }
}

/// One reading of a merged pair scan `L_{i,i+1}` (3.15).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct MergedReading {
    /// World position of the reading.
    pub point: Vec2,
    /// 0 for the first sensor of the pair (drone `j`), 1 for the second (drone `j+1` or the GS).
    pub sensor: u8,
    /// Beam index in its scan.
    pub beam: u32,
    /// The beam hit something (its range is below `R_L`).
    pub hit: bool,
}

/// The two ends of pair `j` (0-based: pair `j` is tether `j+1`) and their scans.
#[derive(Clone, Copy, Debug)]
pub struct PairInput<'a> {
    /// Drone `j+1` (1-based), position.
    pub a: Vec2,
    /// Drone `j+2` (1-based) or, for the last pair, the ground station.
    pub b: Vec2,
    /// Scan of `a`, if any.
    pub scan_a: Option<&'a Scan>,
    /// Scan of `b`, if any (the GS may carry no LiDAR).
    pub scan_b: Option<&'a Scan>,
}

/// Pair `j` (0-based, `j < positions.len()`) of a chain: drone `j` and drone `j+1`, or drone
/// `Nd` and the ground station for the last pair. A drone without a scan in `drone_scans`
/// contributes no readings.
pub fn pair_input<'a>(
    j: usize,
    positions: &[Vec2],
    ground_station: Vec2,
    drone_scans: &'a [Scan],
    gs_scan: Option<&'a Scan>,
) -> PairInput<'a> {
    let nd = positions.len();
    let a = positions.get(j).copied().unwrap_or(ground_station);
    let (b, scan_b) = if j + 1 < nd {
        (positions[j + 1], drone_scans.get(j + 1))
    } else {
        (ground_station, gs_scan)
    };
    PairInput {
        a,
        b,
        scan_a: drone_scans.get(j),
        scan_b,
    }
}

#[inline]
fn keeps(p: Vec2, at_max: bool, other: Option<&Scan>) -> bool {
    // (3.14): a max-range reading strictly inside the other sensor's range disc is in L_d.
    !at_max || other.is_none_or(|o| (p - o.origin).norm_squared() >= o.range_max * o.range_max)
}

/// Merges the scans of a pair (3.14-3.15) into `out` (cleared first): every hit of either
/// sensor, and every max-range reading of one sensor that is not strictly inside the range disc
/// of the other (`||d - P_other|| < R_L`). A sensor without a scan removes nothing. Readings that
/// are not finite are dropped. Allocation-free once `out` has grown.
pub fn merge_scans(a: Option<&Scan>, b: Option<&Scan>, out: &mut Vec<MergedReading>) {
    out.clear();
    for (sensor, scan, other) in [(0u8, a, b), (1u8, b, a)] {
        let Some(s) = scan else { continue };
        for i in 0..s.len() {
            let p = s.point(i);
            let at_max = s.is_max(i);
            if p.x.is_finite() && p.y.is_finite() && keeps(p, at_max, other) {
                out.push(MergedReading {
                    point: p,
                    sensor,
                    beam: i as u32,
                    hit: !at_max,
                });
            }
        }
    }
}

/// The merged readings of every pair of a chain, pair 1 first (see [`pair_input`]).
pub fn merged_readings(
    positions: &[Vec2],
    ground_station: Vec2,
    drone_scans: &[Scan],
    gs_scan: Option<&Scan>,
) -> Vec<Vec<MergedReading>> {
    (0..positions.len())
        .map(|j| {
            let p = pair_input(j, positions, ground_station, drone_scans, gs_scan);
            let mut out = Vec::new();
            merge_scans(p.scan_a, p.scan_b, &mut out);
            out
        })
        .collect()
}

/// The readings of the obstacle check (3.37): the merged readings strictly within `range` of
/// both drones of the pair. (The text asks for the readings "not at maximum distance"; the
/// formula is stricter and also drops hits farther than `range` from the other drone. For the
/// text's reading, filter [`MergedReading::hit`].)
pub fn obstacle_readings(merged: &[MergedReading], a: Vec2, b: Vec2, range: f64) -> Vec<Vec2> {
    let r2 = range * range;
    merged
        .iter()
        .map(|m| m.point)
        .filter(|p| (p - a).norm_squared() < r2 && (p - b).norm_squared() < r2)
        .collect()
}

// ---------------------------------------------------------------------------------------------
// The ellipse LP (3.16-3.26)
// ---------------------------------------------------------------------------------------------

/// An optimal point of the ellipse LP.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct LpSolution {
    /// `1/a^2`, along the tether.
    pub k1: f64,
    /// `1/b^2`, across the tether.
    pub k2: f64,
}

impl LpSolution {
    /// The objective `k1 + k2` (3.16a).
    pub fn objective(&self) -> f64 {
        self.k1 + self.k2
    }

    /// Semi-axes `(a, b)`.
    pub fn semi_axes(&self) -> (f64, f64) {
        (1.0 / self.k1.sqrt(), 1.0 / self.k2.sqrt())
    }
}

/// Solves the LP (3.16-3.26) exactly. `local` are the readings in the tether frame (origin at
/// the midpoint, x along the tether), the drones are at `(+-half_length, 0)`:
///
/// `min k1 + k2` s.t. `k1 x^2 + k2 y^2 >= 1` for every reading, `k1 half_length^2 <= 1` (both
/// drones inside), `k1 q^2 <= k2`, `k1, k2 >= k_min`.
///
/// Returns `None` when infeasible (a reading on the open segment between the drones or at the
/// midpoint). For fixed `k1` the best `k2` is the largest of the lower bounds, a convex
/// piecewise-linear function of `k1`; the solver walks its breakpoints from the smallest
/// feasible `k1` while the objective decreases. Exact up to rounding (no tolerance); `O(n)` per
/// breakpoint, a handful of breakpoints in practice. Allocates one buffer of `n` lines.
pub fn solve_ellipse_lp(
    local: &[Vec2],
    half_length: f64,
    q: f64,
    k_min: f64,
) -> Option<LpSolution> {
    lp_exact(local, half_length, q, k_min, &mut LpScratch::default())
}

fn lp_exact(
    local: &[Vec2],
    half_length: f64,
    q: f64,
    k_min: f64,
    scratch: &mut LpScratch,
) -> Option<LpSolution> {
    let (lo, hi) = lp_lines(local, half_length, q, k_min, &mut scratch.lines)?;
    if scratch.lines.len() >= PRUNE_LINES
        && let Some(sol) = walk_pruned(scratch, lo, hi)
    {
        return Some(sol);
    }
    Some(walk(&scratch.lines, lo, hi))
}

/// The LP of [`lp_exact`] as lines `k2 >= c + m k1` (into `lines`, reading order, then the
/// bounds `k_min` and `q^2 k1`) and the interval `[lo, hi]` of feasible `k1`; `None` when
/// infeasible.
fn lp_lines(
    local: &[Vec2],
    half_length: f64,
    q: f64,
    k_min: f64,
    lines: &mut Vec<(f64, f64)>,
) -> Option<(f64, f64)> {
    // Lower bounds of k2 as lines k2 >= c + m k1.
    lines.clear();
    let mut lo = k_min;
    for p in local {
        let (x2, y2) = (p.x * p.x, p.y * p.y);
        if y2 > 0.0 {
            lines.push((1.0 / y2, -x2 / y2));
        } else if x2 > 0.0 {
            lo = lo.max(1.0 / x2);
        } else {
            return None;
        }
    }
    lines.push((k_min, 0.0));
    lines.push((0.0, q * q));
    let hi = if half_length > 0.0 {
        1.0 / (half_length * half_length)
    } else {
        f64::INFINITY
    };
    // Also rejects NaN bounds.
    if lo
        .partial_cmp(&hi)
        .is_none_or(|o| o == std::cmp::Ordering::Greater)
    {
        return None;
    }
    Some((lo, hi))
}

/// [`lp_exact`] without the pruning: the reference the tests compare it with.
#[cfg(test)]
fn lp_exact_unpruned(local: &[Vec2], half_length: f64, q: f64, k_min: f64) -> Option<LpSolution> {
    let mut lines = Vec::new();
    let (lo, hi) = lp_lines(local, half_length, q, k_min, &mut lines)?;
    Some(walk(&lines, lo, hi))
}

/// From this many lines on, [`lp_exact`] first drops the lines that can never be active
/// ([`walk_pruned`]); below it the walk is cheap anyway.
const PRUNE_LINES: usize = 1024;

/// How much wider the margin at a line's own breakpoints is in [`walk_pruned`].
const OWN_MARGIN: f64 = 1e3;

/// Reused buffers of [`lp_exact`].
#[derive(Clone, Debug, Default)]
struct LpScratch {
    /// Every lower bound `k2 >= c + m k1`, in reading order.
    lines: Vec<(f64, f64)>,
    /// Line indices sorted by slope.
    order: Vec<u32>,
    /// The upper envelope, by increasing slope.
    env: Vec<(f64, f64)>,
    /// The lines [`walk_pruned`] keeps, in reading order.
    kept: Vec<(f64, f64)>,
    /// The envelope's breakpoints: position, value, largest terms.
    bps: Vec<(f64, f64, f64)>,
    /// Breakpoint indices by decreasing terms.
    by_terms: Vec<u32>,
}

/// [`walk`] on the lines that can matter, with bit for bit the same answer (issue 23: at 1440
/// beams a pair has about 1800 lines and the walk about 140 breakpoints, each a pass over
/// every line). The upper envelope of all lines is built in `O(n log n)` (lines by slope, the
/// usual hull of lines). A line is dropped only when it lies below the envelope, over the whole
/// of `[lo, hi]`, by more than 1e-9 of the largest terms `|c| + |m k|` of the envelope lines
/// there: a million times what rounding can move a value or an intersection with those lines,
/// so it can never be the walk's active line, its next breakpoint (even where a steep line of
/// huge terms, from a reading almost on the tether's axis, makes every intersection with it
/// equal to rounding) nor the final maximum. `envelope - line` is convex, so its minimum is at
/// the breakpoint where the envelope's slope passes the line's, found by bisection and checked
/// with a margin a thousand times wider; breakpoints of larger terms than that are checked one
/// by one, and the ends of the interval always. The answer is then checked against every line
/// at both ends of the walk (the maximum at `lo` and at the final `k1`); `None` on a mismatch,
/// and the caller runs the full walk.
fn walk_pruned(s: &mut LpScratch, lo: f64, hi: f64) -> Option<LpSolution> {
    let LpScratch {
        lines,
        order,
        env,
        kept,
        bps,
        by_terms,
    } = s;
    order.clear();
    order.extend(0..lines.len() as u32);
    order.sort_unstable_by(|&a, &b| {
        let (la, lb) = (lines[a as usize], lines[b as usize]);
        la.1.total_cmp(&lb.1).then(la.0.total_cmp(&lb.0))
    });
    // Upper envelope (max) of the lines: increasing slope; of equal slopes the highest.
    env.clear();
    let cross = |a: (f64, f64), b: (f64, f64)| (a.0 - b.0) / (b.1 - a.1);
    for (n, &i) in order.iter().enumerate() {
        let l = lines[i as usize];
        if let Some(&nx) = order.get(n + 1)
            && lines[nx as usize].1 == l.1
        {
            continue; // a higher line of the same slope follows
        }
        while env.len() >= 2 {
            let (a, b) = (env[env.len() - 2], env[env.len() - 1]);
            if cross(a, l) <= cross(a, b) {
                env.pop();
            } else {
                break;
            }
        }
        env.push(l);
    }
    if env.is_empty() || !lo.is_finite() {
        return None;
    }
    let h = env.len();
    let at = |l: (f64, f64), x: f64| l.0 + l.1 * x;
    let terms = |l: (f64, f64), x: f64| l.0.abs() + (l.1 * x).abs();
    // Breakpoint u, where env[u] hands over to env[u + 1], clipped to [lo, hi], with the
    // envelope's value there and the largest terms of the two lines.
    bps.clear();
    for u in 0..h.saturating_sub(1) {
        let (a, b) = (env[u], env[u + 1]);
        let x = (a.0 - b.0) / (b.1 - a.1);
        let x = if x.is_nan() { lo } else { x.clamp(lo, hi) };
        if x.is_finite() {
            bps.push((x, at(a, x).max(at(b, x)), terms(a, x).max(terms(b, x))));
        }
    }
    // The breakpoints by decreasing terms: the few with large terms (near-axis readings make
    // lines of huge coefficients) are checked against every line.
    by_terms.clear();
    by_terms.extend(0..bps.len() as u32);
    by_terms.sort_unstable_by(|&a, &b| bps[b as usize].2.total_cmp(&bps[a as usize].2));
    let ends = [lo, hi].map(|x| {
        let (v, m) = env.iter().fold((f64::NEG_INFINITY, 0.0_f64), |(v, m), &e| {
            (v.max(at(e, x)), m.max(terms(e, x)))
        });
        (x, v, m)
    });
    let near = |l: (f64, f64), &(x, env_v, env_m): &(f64, f64, f64)| {
        at(l, x) >= env_v - (1e-9 * (env_m + terms(l, x)) + f64::MIN_POSITIVE)
    };
    kept.clear();
    for &l in lines.iter() {
        // `envelope - l` is convex: its minimum is at the breakpoint where the envelope's
        // slope passes l's (the first envelope line at least as steep is env[t]).
        let t = env.partition_point(|e| e.1 < l.1);
        let own = t.saturating_sub(2)..(t + 1).min(bps.len());
        // There the margin is taken a thousand times larger, so that it covers the margin of
        // every breakpoint whose terms are up to a thousand times those near the minimum
        // (`g` is nowhere below its minimum); breakpoints of larger terms still are checked
        // one by one (the few of near-axis lines).
        let own_terms = bps[own.clone()].iter().fold(0.0_f64, |m, p| m.max(p.2));
        let wide = |p: &(f64, f64, f64)| near(l, &(p.0, p.1, OWN_MARGIN * p.2.max(own_terms)));
        let mut keep =
            ends.iter().any(|p| p.0.is_finite() && near(l, p)) || bps[own].iter().any(wide);
        if !keep {
            for &b in by_terms.iter() {
                let p = &bps[b as usize];
                if p.2 <= OWN_MARGIN * own_terms {
                    break;
                }
                if near(l, p) {
                    keep = true;
                    break;
                }
            }
        }
        if keep {
            kept.push(l);
        }
    }
    let sol = walk(kept, lo, hi);
    // Both ends of the walk against every line.
    let max_at = |ls: &[(f64, f64)], x: f64| {
        ls.iter()
            .map(|&l| at(l, x))
            .fold(f64::NEG_INFINITY, f64::max)
    };
    (max_at(lines, sol.k1) == sol.k2 && max_at(lines, lo) == max_at(kept, lo)).then_some(sol)
}

/// The breakpoint walk of [`lp_exact`] on `lines` over `[lo, hi]`.
fn walk(lines: &[(f64, f64)], lo: f64, hi: f64) -> LpSolution {
    // The active line at lo (ties: the steeper one, which stays active to the right).
    let mut k = lo;
    let (mut ca, mut ma) = (f64::NEG_INFINITY, f64::NEG_INFINITY);
    let mut best = f64::NEG_INFINITY;
    for &(c, m) in lines.iter() {
        let v = c + m * k;
        if v > best || (v == best && m > ma) {
            best = v;
            ca = c;
            ma = m;
        }
    }
    // Walk right while the objective's slope 1 + ma is negative. Every step strictly increases
    // the active slope, so at most n steps.
    while 1.0 + ma < 0.0 && k < hi {
        let va = ca + ma * k;
        let mut next_k = f64::INFINITY;
        let mut next = (ca, ma);
        for &(c, m) in lines.iter() {
            if m <= ma {
                continue;
            }
            let kj = if c + m * k >= va {
                k
            } else {
                (ca - c) / (m - ma)
            };
            if kj < next_k || (kj == next_k && m > next.1) {
                next_k = kj;
                next = (c, m);
            }
        }
        if next_k >= hi {
            k = hi;
            break;
        }
        k = next_k.max(k);
        (ca, ma) = next;
    }
    let k2 = lines
        .iter()
        .map(|&(c, m)| c + m * k)
        .fold(f64::NEG_INFINITY, f64::max);
    LpSolution { k1: k, k2 }
}

/// Result of [`solve_ellipse_lp_clarabel`].
#[derive(Clone, Debug, PartialEq)]
pub enum ClarabelLp {
    /// Solved (or almost solved) to the tightened tolerances.
    Solved(LpSolution),
    /// Clarabel found a certificate of primal infeasibility.
    Infeasible,
    /// Any other status, or a setup error, as text.
    Failed(String),
}

/// The same LP as [`solve_ellipse_lp`] in the matrix form of (3.26), `A k <= b`, solved by
/// Clarabel with tolerances tightened to 1e-12 (no warm start). Kept to cross-check the exact
/// solver; about two orders of magnitude slower.
pub fn solve_ellipse_lp_clarabel(
    local: &[Vec2],
    half_length: f64,
    q: f64,
    k_min: f64,
) -> ClarabelLp {
    use clarabel::algebra::CscMatrix;
    use clarabel::solver::{
        DefaultSettingsBuilder, DefaultSolver, IPSolver, NonnegativeConeT, SolverStatus,
    };
    let n_r = local.len();
    let m = n_r + 5;
    // Column-major A: rows 0..n_r readings (A1), 2 drones (A2), 3 rows of A3.
    let mut colptr = vec![0usize];
    let mut rowval = Vec::with_capacity(2 * m);
    let mut nzval = Vec::with_capacity(2 * m);
    let h2 = half_length * half_length;
    let push = |row: usize, v: f64, rowval: &mut Vec<usize>, nzval: &mut Vec<f64>| {
        if v != 0.0 {
            rowval.push(row);
            nzval.push(v);
        }
    };
    for (i, p) in local.iter().enumerate() {
        push(i, -p.x * p.x, &mut rowval, &mut nzval);
    }
    push(n_r, h2, &mut rowval, &mut nzval);
    push(n_r + 1, h2, &mut rowval, &mut nzval);
    push(n_r + 2, -1.0, &mut rowval, &mut nzval);
    push(n_r + 4, q * q, &mut rowval, &mut nzval);
    colptr.push(rowval.len());
    for (i, p) in local.iter().enumerate() {
        push(i, -p.y * p.y, &mut rowval, &mut nzval);
    }
    push(n_r + 3, -1.0, &mut rowval, &mut nzval);
    push(n_r + 4, -1.0, &mut rowval, &mut nzval);
    colptr.push(rowval.len());
    let a = CscMatrix::new(m, 2, colptr, rowval, nzval);
    let mut b = vec![-1.0; n_r];
    b.extend_from_slice(&[1.0, 1.0, -k_min, -k_min, 0.0]);
    let p = CscMatrix::<f64>::zeros((2, 2));
    let cost = [1.0, 1.0];
    let cones = [NonnegativeConeT(m)];
    let settings = match DefaultSettingsBuilder::default()
        .verbose(false)
        .tol_gap_abs(1e-12)
        .tol_gap_rel(1e-12)
        .tol_feas(1e-12)
        .max_iter(200)
        .build()
    {
        Ok(s) => s,
        Err(e) => return ClarabelLp::Failed(e.to_string()),
    };
    let mut solver = match DefaultSolver::new(&p, &cost, &a, &b, &cones, settings) {
        Ok(s) => s,
        Err(e) => return ClarabelLp::Failed(e.to_string()),
    };
    solver.solve();
    let sol = &solver.solution;
    match sol.status {
        SolverStatus::Solved | SolverStatus::AlmostSolved => ClarabelLp::Solved(LpSolution {
            k1: sol.x[0],
            k2: sol.x[1],
        }),
        SolverStatus::PrimalInfeasible | SolverStatus::AlmostPrimalInfeasible => {
            ClarabelLp::Infeasible
        }
        s => ClarabelLp::Failed(format!("{s:?}")),
    }
}

// ---------------------------------------------------------------------------------------------
// The stage
// ---------------------------------------------------------------------------------------------

/// Tether frame: origin at the midpoint, x along the tether.
#[derive(Clone, Copy, Debug)]
struct Frame {
    c: Vec2,
    e1: Vec2,
}

impl Frame {
    #[inline]
    fn to_local(self, p: Vec2) -> Vec2 {
        let d = p - self.c;
        Vec2::new(d.dot(&self.e1), cross(self.e1, d))
    }

    #[inline]
    fn to_world(self, q: Vec2) -> Vec2 {
        self.c + self.e1 * q.x + Vec2::new(-self.e1.y, self.e1.x) * q.y
    }
}

/// Reused buffers: the stage allocates only its outputs once these have grown.
#[derive(Clone, Debug, Default)]
struct Work {
    /// Every merged reading, tether frame (the LP's readings).
    all: Vec<Vec2>,
    /// The readings the polygon keeps clear of, tether frame.
    pts: Vec<Vec2>,
    /// `|p|^2` of `pts`.
    n2: Vec<f64>,
    /// First sector and sector count of each reading's disc.
    span: Vec<(u32, u32)>,
    /// CSR of the readings whose disc meets each sector cone.
    sec_start: Vec<u32>,
    sec_items: Vec<u32>,
    fill: Vec<u32>,
    lp: LpScratch,
    ellipse_radii: Vec<f64>,
    seed: Vec<f64>,
    /// Radius the `eps` steps of each vertex count from: the seed, or where [`unlock`] put it.
    base: Vec<f64>,
    rad: Vec<f64>,
    /// Steps of `eps` taken from `base`.
    steps: Vec<u32>,
    /// Candidate radii of [`unlock`].
    cand: Vec<f64>,
    /// The candidate of the largest valid count so far ([`unlock`]).
    cand_ok: Vec<f64>,
    /// Vertices whose tent move ([`unlock`]) hit a reading: it always will.
    tent_frozen: Vec<bool>,
    frozen: Vec<bool>,
    hull: Vec<usize>,
    clip: Vec<Vec2>,
    clip_tmp: Vec<Vec2>,
}

/// The free-space stage: a plain struct with a step function ([`FreeSpace::compute`]).
#[derive(Clone, Debug)]
pub struct FreeSpace {
    params: FreeSpaceParams,
    /// Unit rays of the vertices in the tether frame, angle `2 pi i / Np`.
    rays: Vec<Vec2>,
    /// Per pair: the beam directions of a scan of `beams.len()` beams, as [`Scan::point`]
    /// computes them, and the scratch buffers (one each, so that pairs run in parallel).
    pool: Vec<(Vec<Vec2>, Work)>,
}

/// From this much work on (pairs times beams per scan), [`FreeSpace::compute`] builds the pairs
/// in parallel (rayon): 4 pairs at 1440 beams, 16 at 360. Below it a rayon hand-off costs more
/// than it saves (measured: Nd = 3 at 360 beams, 0.29 ms sequential, 0.33 ms in parallel on
/// this 2-core machine). Each pair is computed by the same code from the same inputs either
/// way, so the polygons do not depend on the thread count.
pub const PARALLEL_WORK: usize = 5760;

impl FreeSpace {
    /// The stage for a scenario's parameters.
    pub fn new(p: &Params, l: &LidarParams) -> Self {
        Self::with_params(FreeSpaceParams::new(p, l))
    }

    /// The stage for a scenario ([`FreeSpaceParams::for_scenario`]: the clearance includes
    /// the allowance for sensor and estimate noise). Every host uses this one.
    pub fn for_scenario(s: &crate::scenario::Scenario) -> Self {
        Self::with_params(FreeSpaceParams::for_scenario(s))
    }

    /// The stage for explicit parameters.
    pub fn with_params(params: FreeSpaceParams) -> Self {
        let np = params.vertex_count();
        let rays = (0..np)
            .map(|i| {
                let t = TAU * i as f64 / np as f64;
                Vec2::new(t.cos(), t.sin())
            })
            .collect();
        Self {
            params,
            rays,
            pool: Vec::new(),
        }
    }

    /// The parameters in force.
    pub fn params(&self) -> &FreeSpaceParams {
        &self.params
    }

    /// One polygon per tether, tether 1 first (see [`pair_input`] for the numbering).
    ///
    /// `positions` are the drones, leader first; `drone_scans[i]` is drone `i+1`'s scan;
    /// `gs_scan` is the ground station's, if it carries a LiDAR; `shrink[j]` asks for the
    /// `d_emergency` shrink of pair `j` (the thesis's rule: while a drone of the pair is farther
    /// than `shrink_distance` from its target; a missing entry counts as `true`). The polygons
    /// contain the pair's current positions; the scans' own origins are used for the merge.
    pub fn compute(
        &mut self,
        positions: &[Vec2],
        ground_station: Vec2,
        drone_scans: &[Scan],
        gs_scan: Option<&Scan>,
        shrink: &[bool],
    ) -> Vec<PairPolygon> {
        use rayon::prelude::*;
        let nd = positions.len();
        if self.pool.len() < nd {
            self.pool.resize_with(nd, Default::default);
        }
        let Self { params, rays, pool } = self;
        let one = |(j, (beams, work)): (usize, &mut (Vec<Vec2>, Work))| {
            let p = pair_input(j, positions, ground_station, drone_scans, gs_scan);
            let s = shrink.get(j).copied().unwrap_or(true);
            build_pair(
                params, rays, beams, work, p.a, p.b, p.scan_a, p.scan_b, s, expand,
            )
        };
        let beams = drone_scans.first().map_or(0, |s| s.len());
        if nd * beams >= PARALLEL_WORK {
            pool[..nd].par_iter_mut().enumerate().map(one).collect()
        } else {
            pool[..nd].iter_mut().enumerate().map(one).collect()
        }
    }

    /// The polygon of one pair with drones at `a` and `b`.
    pub fn compute_pair(
        &mut self,
        a: Vec2,
        b: Vec2,
        scan_a: Option<&Scan>,
        scan_b: Option<&Scan>,
        shrink: bool,
    ) -> PairPolygon {
        if self.pool.is_empty() {
            self.pool.push(Default::default());
        }
        let Self { params, rays, pool } = self;
        let (beams, work) = &mut pool[0];
        build_pair(
            params, rays, beams, work, a, b, scan_a, scan_b, shrink, expand,
        )
    }
}

/// The expansion step of [`build_pair`]: `(rays, work, epsilon, cap, clearance)`.
type Expander = fn(&[Vec2], &mut Work, f64, f64, f64);

#[allow(clippy::too_many_arguments)]
/// The whole stage for one pair (the steps of the module docs); `expander` is [`expand`] except
/// in the test that compares it with the literal stepping.
fn build_pair(
    params: &FreeSpaceParams,
    rays: &[Vec2],
    beams: &mut Vec<Vec2>,
    w: &mut Work,
    a: Vec2,
    b: Vec2,
    scan_a: Option<&Scan>,
    scan_b: Option<&Scan>,
    shrink: bool,
    expander: Expander,
) -> PairPolygon {
    let mut flags = PolygonFlags::default();
    let np = rays.len();
    let full = params.clearance();
    let physical = params.physical_clearance();

    // Tether frame.
    let d = b - a;
    let len = d.norm();
    let (e1, half) = if len.is_finite() && len >= DEGENERATE_LENGTH {
        (d / len, 0.5 * len)
    } else {
        flags.degenerate_pair = true;
        (Vec2::new(1.0, 0.0), 0.0)
    };
    let frame = Frame {
        c: (a + b) * 0.5,
        e1,
    };
    let (la, lb) = if flags.degenerate_pair {
        (frame.to_local(a), frame.to_local(b))
    } else {
        (Vec2::new(-half, 0.0), Vec2::new(half, 0.0))
    };
    // Radius every vertex keeps so that coincident drones stay inside (degenerate pairs only).
    let floor_all = if flags.degenerate_pair {
        let h = 0.5 * (lb - la).norm();
        if h.is_finite() {
            h / (std::f64::consts::PI / np as f64).cos() * (1.0 + 1e-9) + 1e-12
        } else {
            0.0
        }
    } else {
        0.0
    };

    // 1. Merge (3.14-3.15), straight into the tether frame.
    w.all.clear();
    let mut any_hit = false;
    for (scan, other) in [(scan_a, scan_b), (scan_b, scan_a)] {
        let Some(s) = scan else { continue };
        let n = s.len();
        if beams.len() != n {
            beams.clear();
            beams.extend((0..n).map(|i| {
                let t = Scan::angle(i, n);
                Vec2::new(t.cos(), t.sin())
            }));
        }
        for (i, (&range, &dir)) in s.ranges.iter().zip(beams.iter()).enumerate() {
            // Bit for bit `s.point(i)`, without its cos and sin.
            let p = s.origin + dir * range;
            let at_max = s.is_max(i);
            if p.x.is_finite() && p.y.is_finite() && keeps(p, at_max, other) {
                any_hit |= !at_max;
                w.all.push(frame.to_local(p));
            }
        }
    }
    flags.all_max_range = !any_hit;

    // 2. The LP on every merged reading (thesis), for the plotted ellipse.
    let lp_all = match params.lp {
        LpMethod::Exact => lp_exact(&w.all, half, params.q, K_MIN, &mut w.lp),
        LpMethod::Clarabel => match solve_ellipse_lp_clarabel(&w.all, half, params.q, K_MIN) {
            ClarabelLp::Solved(s) => Some(s),
            _ => None,
        },
    };
    flags.lp_infeasible = lp_all.is_none();
    let angle = e1.y.atan2(e1.x);
    let ellipse = lp_all.map(|s| {
        let (ea, eb) = s.semi_axes();
        Ellipse::new(frame.c, ea, eb, angle)
    });

    // 3. Encumbrance and clearance. The polygon keeps the full clearance from every reading
    // when the tether has it; else the clearance the tether has now (a reduced pair), never
    // less than `drone_radius`. A reading nearer than that makes the pair blocked: no safe
    // polygon exists, and the polygon (for the plots) ignores those readings.
    let seg_all2 = w
        .all
        .iter()
        .fold(f64::INFINITY, |m, &p| m.min(seg_dist2(p, la, lb)));
    let r = if seg_all2 >= full * full {
        full
    } else {
        let have = seg_all2.sqrt();
        if have > physical {
            flags.reduced = true;
            // The tether gets a little room towards the reading, so the drones are inside
            // their polygon, not on its boundary.
            (have - REDUCED_ROOM).max(physical)
        } else {
            flags.blocked = true;
            physical
        }
    };
    w.pts.clear();
    w.n2.clear();
    let r2 = r * r;
    let mut seg_clear2 = f64::INFINITY;
    for &p in &w.all {
        let d2 = seg_dist2(p, la, lb);
        if d2 >= r2 {
            seg_clear2 = seg_clear2.min(d2);
            w.pts.push(p);
            w.n2.push(p.norm_squared());
        }
    }
    let seed_lp = if flags.blocked {
        lp_exact(&w.pts, half, params.q, K_MIN, &mut w.lp)
    } else {
        lp_all
    };
    let (k1, k2) = match seed_lp {
        Some(s) => (s.k1, s.k2),
        // Only without encumbrance: a reading exactly on the segment. A needle along it.
        None => (if half > 0.0 { 1.0 / (half * half) } else { 1.0 }, 1e12),
    };

    // 4. Sector candidate lists (rays are fixed from here on).
    build_sectors(rays, w, r);

    // 5. Seed: the ellipse polygon on the rays, capped, scaled to clear the readings.
    let cap = if params.expansion_limit.is_finite() && params.expansion_limit > 0.0 {
        params.expansion_limit.max(half).max(floor_all)
    } else {
        1e6_f64.max(half).max(floor_all)
    };
    w.ellipse_radii.clear();
    for u in rays {
        let rho = 1.0 / (k1 * u.x * u.x + k2 * u.y * u.y).sqrt();
        w.ellipse_radii
            .push(if rho.is_finite() { rho.min(cap) } else { cap });
    }
    let floor = |i: usize| {
        if i == 0 || 2 * i == np {
            half.max(floor_all)
        } else {
            floor_all
        }
    };
    // A relative margin of 1e-9 keeps the seed strictly clear of the contact readings, so that
    // rounding never puts one a hair inside the clearance.
    let sigma_h = (homothety_limit(rays, w, r) * (1.0 - 1e-9)).min(1.0);
    w.seed.clear();
    let homothety_ok = (0..np).all(|i| sigma_h * w.ellipse_radii[i] >= floor(i));
    let mut seed_valid = true;
    if homothety_ok {
        for i in 0..np {
            w.seed.push(sigma_h * w.ellipse_radii[i]);
        }
    } else {
        flags.hull_seed = true;
        let mut sigma = if sigma_h > 0.0 { sigma_h } else { 1.0 };
        seed_valid = false;
        let widest = w.ellipse_radii.iter().fold(0.0_f64, |m, &x| m.max(x));
        // Room around the tether: every point within `rho` of the segment is at least `r` from
        // every reading. The seed keeps the hexagon of those points on the rays, so the drones
        // are inside it, not on its boundary with no room to stop or turn.
        let rho = if flags.degenerate_pair || !seg_clear2.is_finite() {
            0.0
        } else {
            ((seg_clear2.sqrt() - r) * (1.0 - 1e-9)).clamp(0.0, (cap - half).max(0.0))
        };
        let hexagon = [
            Vec2::new(half + rho, 0.0),
            Vec2::new(half, rho),
            Vec2::new(-half, rho),
            Vec2::new(-half - rho, 0.0),
            Vec2::new(-half, -rho),
            Vec2::new(half, -rho),
        ];
        let room: Vec<f64> = rays
            .iter()
            .map(|&u| if rho > 0.0 { radial(&hexagon, u) } else { 0.0 })
            .collect();
        for _ in 0..SEED_HALVINGS {
            w.seed.clear();
            for i in 0..np {
                w.seed
                    .push((sigma * w.ellipse_radii[i]).max(floor(i)).max(room[i]));
            }
            convexify_star(rays, &mut w.seed, &mut w.hull);
            if star_valid(rays, w, &w.seed, r) {
                seed_valid = true;
                break;
            }
            // Below a nanometre of width the seed is the segment itself: give up.
            if sigma * widest < 1e-9 {
                break;
            }
            sigma *= 0.5;
        }
        if !seed_valid {
            flags.blocked = true;
        }
    }

    // 6. Expansion.
    w.steps.clear();
    w.steps.resize(np, 0);
    w.frozen.clear();
    w.frozen.resize(np, false);
    w.rad.clear();
    w.rad.extend_from_slice(&w.seed);
    w.base.clear();
    w.base.extend_from_slice(&w.seed);
    w.tent_frozen.clear();
    w.tent_frozen.resize(np, false);
    let eps = params.epsilon;
    if seed_valid && eps.is_finite() && eps > 0.0 {
        expander(rays, w, eps, cap, r);
        while unlock(rays, w, eps, cap, r) {
            expander(rays, w, eps, cap, r);
        }
    }

    // 7. World polygon, shrink.
    let vertices: Vec<Vec2> = (0..np)
        .map(|i| frame.to_world(rays[i] * w.rad[i]))
        .collect();
    let mut polygon = ConvexPolygon::from_ccw(vertices);
    if shrink && params.d_emergency.is_finite() && params.d_emergency > 0.0 {
        let (p, limited) = shrink_with(
            &polygon,
            params.d_emergency,
            a,
            b,
            &mut w.clip,
            &mut w.clip_tmp,
        );
        polygon = p;
        flags.shrunk = true;
        flags.shrink_limited = limited;
    }
    if !(polygon.contains(a, 1e-9) && polygon.contains(b, 1e-9)) {
        flags.blocked = true;
    }
    // 8. The exact check of the result against every merged reading (issue 16): a polygon
    // that comes nearer a reading than the clearance it was built for is never used as safe.
    let reading_clearance = w.all.iter().fold(f64::INFINITY, |m, &q| {
        m.min(polygon_distance(&polygon, frame.to_world(q), r))
    });
    if reading_clearance < r * (1.0 - 1e-6) - 1e-9 && !flags.blocked {
        flags.reading_violation = true;
    }
    let area = polygon.area();
    PairPolygon {
        polygon,
        ellipse,
        flags,
        area,
        clearance: r,
        reading_clearance,
    }
}

/// Exact signed distance from `p` to the convex `poly` (negative inside: minus the depth),
/// or any value of at least `enough` when it is that far out (the half-plane test alone
/// shows it: the distance to a convex polygon is at least the largest edge violation).
pub fn polygon_distance(poly: &ConvexPolygon, p: Vec2, enough: f64) -> f64 {
    let viol = poly.max_violation(p);
    if viol >= enough {
        return viol;
    }
    if viol <= 0.0 {
        // Inside: the depth is the smallest slack over the edges (unit normals).
        return viol;
    }
    let v = &poly.vertices;
    let n = v.len();
    (0..n).fold(f64::INFINITY, |m, i| {
        m.min(seg_dist2(p, v[i], v[wrap(i + 1, n)]).sqrt())
    })
}

#[inline]
fn seg_dist2(p: Vec2, a: Vec2, b: Vec2) -> f64 {
    let d = b - a;
    let len2 = d.norm_squared();
    let t = if len2 > 0.0 {
        ((p - a).dot(&d) / len2).clamp(0.0, 1.0)
    } else {
        0.0
    };
    (a + d * t - p).norm_squared()
}

/// Squared distance from `p` to the triangle `(0, v1, v2)` (counter-clockwise, cone angle below
/// pi).
#[inline]
fn fan_triangle_dist2(p: Vec2, v1: Vec2, v2: Vec2) -> f64 {
    if cross(v1, p) >= 0.0 && cross(p, v2) >= 0.0 && cross(v2 - v1, p - v1) >= 0.0 {
        return 0.0;
    }
    seg_dist2(p, Vec2::zeros(), v1)
        .min(seg_dist2(p, v1, v2))
        .min(seg_dist2(p, v2, Vec2::zeros()))
}

/// Approximate polar angle in `[0, 2 pi)`, error below 1e-4 rad (corrected by exact tests).
#[inline]
fn approx_angle(p: Vec2) -> f64 {
    let (ax, ay) = (p.x.abs(), p.y.abs());
    let (mn, mx) = if ax < ay { (ax, ay) } else { (ay, ax) };
    if mx == 0.0 {
        return 0.0;
    }
    let z = mn / mx;
    let s = z * z;
    let mut t = ((-0.046_496_474_9 * s + 0.159_314_22) * s - 0.327_622_764) * s * z + z;
    if ay > ax {
        t = std::f64::consts::FRAC_PI_2 - t;
    }
    if p.x < 0.0 {
        t = std::f64::consts::PI - t;
    }
    if p.y < 0.0 {
        t = TAU - t;
    }
    t
}

/// `i mod n`, without an integer division for `i < 2 n` (every ring index of the polygon
/// once `n >= 3`; a division costs more than the rest of a sector test).
#[inline(always)]
fn wrap(i: usize, n: usize) -> usize {
    if i < n {
        i
    } else if i < 2 * n {
        i - n
    } else {
        i % n
    }
}

/// True if the closed disc `D(p, r)` meets the ray `{t u : t >= 0}`.
#[inline]
fn disc_meets_ray(p: Vec2, u: Vec2, r: f64) -> bool {
    let t = u.dot(&p);
    if t > 0.0 {
        cross(u, p).abs() <= r
    } else {
        p.norm_squared() <= r * r
    }
}

/// For every reading, the sector cones its disc meets (sector `j` lies between rays `j` and
/// `j+1`); then the CSR lists per sector.
fn build_sectors(rays: &[Vec2], w: &mut Work, r: f64) {
    let np = rays.len();
    let step = TAU / np as f64;
    w.span.clear();
    w.sec_start.clear();
    w.sec_start.resize(np + 1, 0);
    for &p in &w.pts {
        let mut j = ((approx_angle(p) / step) as usize).min(np - 1);
        for _ in 0..np {
            if cross(rays[j], p) < 0.0 {
                j = wrap(j + np - 1, np);
            } else if cross(rays[wrap(j + 1, np)], p) > 0.0 {
                j = wrap(j + 1, np);
            } else {
                break;
            }
        }
        // Walk down while the disc crosses the lower boundary ray, up likewise.
        let mut lo = 0usize;
        while lo + 1 < np && disc_meets_ray(p, rays[wrap(j + np - lo, np)], r) {
            lo += 1;
        }
        let mut hi = 0usize;
        while lo + hi + 1 < np && disc_meets_ray(p, rays[wrap(j + 1 + hi, np)], r) {
            hi += 1;
        }
        let first = wrap(j + np - lo, np);
        let count = lo + hi + 1;
        w.span.push((first as u32, count as u32));
        for k in 0..count {
            w.sec_start[wrap(first + k, np) + 1] += 1;
        }
    }
    for j in 0..np {
        w.sec_start[j + 1] += w.sec_start[j];
    }
    w.sec_items.clear();
    w.sec_items.resize(w.sec_start[np] as usize, 0);
    w.fill.clear();
    w.fill.extend_from_slice(&w.sec_start[..np]);
    for (idx, &(first, count)) in w.span.iter().enumerate() {
        for k in 0..count as usize {
            let s = wrap(first as usize + k, np);
            w.sec_items[w.fill[s] as usize] = idx as u32;
            w.fill[s] += 1;
        }
    }
}

#[inline]
fn sector(w: &Work, j: usize) -> &[u32] {
    &w.sec_items[w.sec_start[j] as usize..w.sec_start[j + 1] as usize]
}

/// Largest `sigma` such that the polygon with radii `sigma * ellipse_radii` keeps every reading
/// at least `r` away (exact: the first contact of a reading's disc with a growing fan triangle
/// is at a scaled vertex or on the scaled outer edge).
fn homothety_limit(rays: &[Vec2], w: &Work, r: f64) -> f64 {
    let np = rays.len();
    let mut best = f64::INFINITY;
    for j in 0..np {
        let jn = wrap(j + 1, np);
        let (u1, u2) = (rays[j], rays[jn]);
        let (rho1, rho2) = (w.ellipse_radii[j], w.ellipse_radii[jn]);
        let (v1, v2) = (u1 * rho1, u2 * rho2);
        let e = v2 - v1;
        let el = e.norm();
        if el <= 0.0 {
            continue;
        }
        let n = Vec2::new(e.y, -e.x) / el;
        let bb = n.dot(&v1);
        let e2 = e.norm_squared();
        for &idx in sector(w, j) {
            let p = w.pts[idx as usize];
            let mut s = f64::INFINITY;
            for (u, rho) in [(u1, rho1), (u2, rho2)] {
                let perp = cross(u, p);
                if perp.abs() <= r {
                    let t = u.dot(&p);
                    let h = (r * r - perp * perp).sqrt();
                    if t + h >= 0.0 {
                        s = s.min((t - h).max(0.0) / rho);
                    }
                }
            }
            let dist = n.dot(&p) - r;
            if dist > 0.0 && bb > 0.0 {
                let sig = dist / bb;
                let foot = p - n * r;
                let along = (foot - v1 * sig).dot(&e);
                if along >= 0.0 && along <= sig * e2 {
                    s = s.min(sig);
                }
            }
            best = best.min(s);
        }
    }
    best
}

/// Distance from the origin to the boundary of the convex polygon `v` (counter-clockwise, the
/// origin inside) along the unit ray `u`.
fn radial(v: &[Vec2], u: Vec2) -> f64 {
    let n = v.len();
    (0..n)
        .filter_map(|k| {
            let (p, q) = (v[k], v[(k + 1) % n]);
            let e = q - p;
            // Outward normal of a counter-clockwise edge.
            let nrm = Vec2::new(e.y, -e.x);
            let nu = nrm.dot(&u);
            (nu > 0.0).then(|| nrm.dot(&p) / nu)
        })
        .fold(f64::INFINITY, f64::min)
}

/// Replaces a star polygon on the rays by its convex hull, still one vertex per ray (vertices
/// that are not extreme move out onto the hull's edges).
fn convexify_star(rays: &[Vec2], radii: &mut [f64], hull: &mut Vec<usize>) {
    let np = rays.len();
    let pt = |radii: &[f64], i: usize| rays[wrap(i, np)] * radii[wrap(i, np)];
    let mut s = 0;
    for i in 1..np {
        if radii[i] > radii[s] {
            s = i;
        }
    }
    hull.clear();
    hull.push(s);
    for k in 1..=np {
        let i = s + k;
        while hull.len() >= 2 {
            let o = pt(radii, hull[hull.len() - 2]);
            let m = pt(radii, hull[hull.len() - 1]);
            if cross(m - o, pt(radii, i) - m) < 0.0 {
                hull.pop();
            } else {
                break;
            }
        }
        hull.push(i);
    }
    // hull runs from s to s + np (the same vertex); fill the rays between hull vertices.
    for h in 0..hull.len() - 1 {
        let (i0, i1) = (hull[h], hull[h + 1]);
        let p0 = pt(radii, i0);
        let p1 = pt(radii, i1);
        let e = p1 - p0;
        for i in i0 + 1..i1 {
            let u = rays[wrap(i, np)];
            let den = cross(u, e);
            if den > 0.0 {
                let rho = cross(p0, e) / den;
                if rho > radii[wrap(i, np)] {
                    radii[wrap(i, np)] = rho;
                }
            }
        }
    }
}

/// True if every reading is at least `r` from the star polygon with `radii` (exact).
fn star_valid(rays: &[Vec2], w: &Work, radii: &[f64], r: f64) -> bool {
    let np = rays.len();
    let r2 = r * r;
    (0..np).all(|j| {
        let jn = wrap(j + 1, np);
        let v1 = rays[j] * radii[j];
        let v2 = rays[jn] * radii[jn];
        sector(w, j)
            .iter()
            .all(|&idx| fan_triangle_dist2(w.pts[idx as usize], v1, v2) >= r2)
    })
}

/// First radius `rho >= 0` of the vertex `rho u` at which the triangle `(0, a, rho u)` comes
/// within `r` of `p` (the disc `D(p, r)` first touches it), or infinity. Exact: the first contact
/// of a growing fan triangle is at its moving vertex or tangent to its moving edge `a - rho u`.
#[inline]
fn contact_radius(p: Vec2, a: Vec2, u: Vec2, r: f64) -> f64 {
    let mut best = f64::INFINITY;
    let perp = cross(u, p);
    if perp.abs() <= r {
        let t = u.dot(&p);
        let h = (r * r - perp * perp).sqrt();
        if t + h >= 0.0 {
            best = t - h;
        }
    }
    let e = p - a;
    let d2 = e.norm_squared();
    if d2 <= r * r {
        return f64::NEG_INFINITY;
    }
    let l = (d2 - r * r).sqrt();
    let je = Vec2::new(-e.y, e.x);
    for s in [-r, r] {
        let wv = (e * l + je * s) / d2;
        let den = cross(u, wv);
        if den == 0.0 {
            continue;
        }
        let lam = cross(a, u) / den;
        let rho = cross(a, wv) / den;
        if lam >= l && rho >= 0.0 && rho < best {
            best = rho;
        }
    }
    best
}

/// Smallest contact radius of the readings of sector `j` for the vertex on ray `u` with fixed
/// neighbour `a`, looking no farther than `bound`.
fn sector_contact(w: &Work, j: usize, a: Vec2, u: Vec2, bound: f64, r: f64) -> f64 {
    let far = a.norm().max(bound) + r;
    let far2 = far * far;
    // Outward normal of the edge a -> bound u: readings at least r beyond it never touch.
    let vb = u * bound;
    let e = vb - a;
    let mut n = Vec2::new(e.y, -e.x);
    let nl = n.norm();
    let (n, off) = if nl > 0.0 {
        n /= nl;
        if n.dot(&a) < 0.0 {
            n = -n;
        }
        (n, n.dot(&a))
    } else {
        (Vec2::zeros(), f64::NEG_INFINITY)
    };
    let mut best = f64::INFINITY;
    for &idx in sector(w, j) {
        let i = idx as usize;
        if w.n2[i] >= far2 {
            continue;
        }
        let p = w.pts[i];
        if n.dot(&p) - off >= r {
            continue;
        }
        best = best.min(contact_radius(p, a, u, r));
    }
    best
}

/// Vertex-by-vertex expansion by steps of `eps` (thesis 3.3, figure 3.6).
///
/// Passes over the vertices in order until a pass moves none. Each visit advances one vertex
/// along its ray by the largest whole number of `eps` steps that keeps the polygon convex (the
/// angles at both neighbours: a linear bound), within `cap` of the centre, and at least `r` from
/// every reading (the exact contact radius of every candidate reading of the two fan triangles
/// that move). That is exactly what moving the vertex `eps` at a time and checking the whole
/// polygon after each step would do (the checks are monotone in the radius); the test
/// `fast_expansion_equals_literal_stepping` compares the two step by step. A vertex stopped by a
/// reading or by `cap` is frozen (neighbours only grow, so it stays stopped); one stopped by
/// convexity is retried in the next pass. Cost per visit: `O(readings of two sectors)`.
fn expand(rays: &[Vec2], w: &mut Work, eps: f64, cap: f64, r: f64) {
    let np = rays.len();
    loop {
        let mut moved = false;
        for i in 0..np {
            if w.frozen[i] {
                continue;
            }
            let rho = w.base[i] + w.steps[i] as f64 * eps;
            let ip = wrap(i + np - 1, np);
            let ipp = wrap(i + np - 2, np);
            let inx = wrap(i + 1, np);
            let inn = wrap(i + 2, np);
            let v = |k: usize| rays[k] * w.rad[k];
            let u = rays[i];
            // Convexity at the neighbours (the angle at this vertex only grows).
            let mut bound = cap;
            let e1 = v(ip) - v(ipp);
            let c1 = cross(e1, u);
            if c1 < 0.0 {
                bound = bound.min(cross(e1, v(ip)) / c1);
            }
            let e2 = v(inn) - v(inx);
            let c2 = cross(u, e2);
            if c2 > 0.0 {
                bound = bound.min(cross(v(inx), e2) / c2);
            }
            let cap_bound = bound >= cap;
            if bound < rho + eps {
                if cap_bound {
                    w.frozen[i] = true;
                }
                continue;
            }
            let tau = sector_contact(w, ip, v(ip), u, bound, r).min(sector_contact(
                w,
                i,
                v(inx),
                u,
                bound,
                r,
            ));
            let lim = bound.min(tau);
            let k = ((lim - rho) / eps).floor();
            if k >= 1.0 {
                w.steps[i] += k as u32;
                w.rad[i] = w.base[i] + w.steps[i] as f64 * eps;
                moved = true;
            }
            let now = w.rad[i];
            if tau < now + eps || (cap_bound && cap < now + eps) {
                w.frozen[i] = true;
            }
        }
        if !moved {
            break;
        }
    }
}

/// Unlocks straight runs, which the vertex-by-vertex expansion cannot leave.
///
/// Three or more vertices on one straight edge (every hull seed has them: [`convexify_star`]
/// puts the vertices between two extreme ones on the hull's edge) lock each other: moving one
/// out makes its neighbours reflex, so [`expand`] stops them all, however much free space lies
/// beyond. Measured: a pair beside an obstacle kept the thin hull around its two drones, both
/// drones on the boundary, `d_min` apart, and the chain stood still for 1500 ticks.
///
/// For every vertex not frozen by a reading or the cap, a *tent move*: the vertex goes out by
/// the largest whole number of `eps` steps such that the convex hull of the star (its
/// neighbours pushed out onto the new edges, [`convexify_star`]) still clears every reading
/// by `r` (checked exactly on the sectors that changed) and stays within `cap`. The hull only
/// grows with the vertex's radius, so the largest count is found by doubling and bisection.
/// Returns whether any vertex moved; the caller then runs the expansion again.
fn unlock(rays: &[Vec2], w: &mut Work, eps: f64, cap: f64, r: f64) -> bool {
    let np = rays.len();
    let mut cand = std::mem::take(&mut w.cand);
    let mut ok = std::mem::take(&mut w.cand_ok);
    let mut hull = std::mem::take(&mut w.hull);
    let mut moved = false;
    // The hull of the star with vertex `i` at `rad[i] + k eps`, if it is valid.
    let mut tent = |w: &Work, cand: &mut Vec<f64>, i: usize, k: u32| -> bool {
        let rho = w.base[i] + (w.steps[i] + k) as f64 * eps;
        if rho > cap {
            return false;
        }
        cand.clear();
        cand.extend_from_slice(&w.rad);
        cand[i] = rho;
        convexify_star(rays, cand, &mut hull);
        let r2 = r * r;
        (0..np).all(|j| {
            let jn = wrap(j + 1, np);
            if cand[j] == w.rad[j] && cand[jn] == w.rad[jn] {
                return true;
            }
            let (v1, v2) = (rays[j] * cand[j], rays[jn] * cand[jn]);
            // The fan triangle lies in the disc of its longer side and behind its outer edge:
            // readings farther than r from either are clear without the exact distance.
            let far = cand[j].max(cand[jn]) + r;
            let e = v2 - v1;
            let n = Vec2::new(e.y, -e.x);
            let nl = n.norm();
            let (n, off) = if nl > 0.0 {
                (n / nl, (n / nl).dot(&v1))
            } else {
                (Vec2::zeros(), f64::NEG_INFINITY)
            };
            sector(w, j).iter().all(|&idx| {
                let i = idx as usize;
                let p = w.pts[i];
                w.n2[i] >= far * far || n.dot(&p) - off >= r || fan_triangle_dist2(p, v1, v2) >= r2
            })
        })
    };
    for i in 0..np {
        if w.frozen[i] || w.tent_frozen[i] {
            continue;
        }
        if !tent(w, &mut cand, i, 1) {
            // The hull only grows: a tent that meets a reading now always will.
            w.tent_frozen[i] = true;
            continue;
        }
        // Largest valid count: double, then bisect between the last valid and the first not.
        // The hull of the last valid count is kept (the tent is deterministic, so it is the
        // one a new solve of that count would give).
        ok.clear();
        ok.extend_from_slice(&cand);
        let (mut lo, mut hi) = (1u32, 2u32);
        while hi < 1 << 20 && tent(w, &mut cand, i, hi) {
            lo = hi;
            hi *= 2;
            ok.clear();
            ok.extend_from_slice(&cand);
        }
        while hi - lo > 1 {
            let mid = lo + (hi - lo) / 2;
            if tent(w, &mut cand, i, mid) {
                lo = mid;
                ok.clear();
                ok.extend_from_slice(&cand);
            } else {
                hi = mid;
            }
        }
        for k in 0..np {
            if k == i {
                w.steps[k] += lo;
                w.rad[k] = ok[k];
            } else if ok[k] != w.rad[k] {
                w.base[k] = ok[k];
                w.steps[k] = 0;
                w.rad[k] = ok[k];
            }
        }
        moved = true;
    }
    w.cand = cand;
    w.cand_ok = ok;
    w.hull = hull;
    moved
}

/// Moves every edge of `poly` inward by `d` (3.28-3.31 with unit normals: `b_i := b_i - d`),
/// but never past the drones `a`, `b`: where the full shrink would cut a drone out, the edge
/// moves by half of the room between it and the farther drone (less [`SHRINK_MARGIN`]), so a
/// pair in a tight spot keeps room to stop and move (and no edge ever moves outward). Returns the polygon (vertices recomputed by clipping `poly` with
/// the moved half-planes, half-planes rebuilt per edge) and whether any edge was limited.
pub fn shrink_polygon(poly: &ConvexPolygon, d: f64, a: Vec2, b: Vec2) -> (ConvexPolygon, bool) {
    let (mut buf, mut tmp) = (Vec::new(), Vec::new());
    shrink_with(poly, d, a, b, &mut buf, &mut tmp)
}

/// [`shrink_polygon`] with reused clipping buffers.
fn shrink_with(
    poly: &ConvexPolygon,
    d: f64,
    a: Vec2,
    b: Vec2,
    buf: &mut Vec<Vec2>,
    tmp: &mut Vec<Vec2>,
) -> (ConvexPolygon, bool) {
    let mut limited = false;
    buf.clear();
    buf.extend_from_slice(&poly.vertices);
    for h in &poly.halfspaces {
        // Room between the pair and the edge; a limited shrink takes at most half of it, so
        // the drones keep room to stop and manoeuvre instead of sitting on the boundary.
        let room = h.b - h.n.dot(&a).max(h.n.dot(&b)) - SHRINK_MARGIN;
        let shift = d.min(0.5 * room).max(0.0);
        if shift < d {
            limited = true;
        }
        let nb = h.b - shift;
        // Sutherland-Hodgman step into `tmp`.
        let hs = Halfspace { n: h.n, b: nb };
        tmp.clear();
        let n = buf.len();
        for i in 0..n {
            let p = buf[i];
            let q = buf[(i + 1) % n];
            let (fp, fq) = (hs.eval(p), hs.eval(q));
            if fp <= 0.0 {
                tmp.push(p);
            }
            if (fp < 0.0 && fq > 0.0) || (fp > 0.0 && fq < 0.0) {
                tmp.push(p + (q - p) * (fp / (fp - fq)));
            }
        }
        std::mem::swap(buf, tmp);
    }
    (ConvexPolygon::from_ccw(buf.clone()), limited)
}

// ---------------------------------------------------------------------------------------------
// Exact overlap area of a convex polygon and an ellipse
// ---------------------------------------------------------------------------------------------

/// Signed area of `triangle(0, p, q) ∩ unit disc`.
fn edge_disc_area(p: Vec2, q: Vec2) -> f64 {
    let d = q - p;
    let a = d.norm_squared();
    // The line p + t d is inside the disc for t in [t1, t2] (empty when it misses or touches).
    let (mut t1, mut t2) = (f64::INFINITY, f64::NEG_INFINITY);
    if a > 0.0 {
        let bq = p.dot(&d);
        let c = p.norm_squared() - 1.0;
        let disc = bq * bq - a * c;
        if disc > 0.0 {
            let sq = disc.sqrt();
            t1 = (-bq - sq) / a;
            t2 = (-bq + sq) / a;
        }
    } else {
        return 0.0;
    }
    let mut ts = [0.0; 4];
    let mut n = 1;
    for t in [t1, t2] {
        if t > 0.0 && t < 1.0 {
            ts[n] = t;
            n += 1;
        }
    }
    ts[n] = 1.0;
    let mut area = 0.0;
    for k in 0..n {
        let x = p + d * ts[k];
        let y = p + d * ts[k + 1];
        let mid = 0.5 * (ts[k] + ts[k + 1]);
        if mid >= t1 && mid <= t2 {
            area += 0.5 * cross(x, y);
        } else {
            area += 0.5 * cross(x, y).atan2(x.dot(&y));
        }
    }
    area
}

/// Exact area of the intersection of the unit disc at the origin with the polygon of
/// counter-clockwise `vertices` (any simple polygon; clockwise gives the negative). Sum over
/// edges of the signed area of `triangle(0, edge) ∩ disc`: a triangle piece where the edge is
/// inside the disc, a circular sector where it is outside. `O(n)`, no allocation.
pub fn convex_polygon_unit_disc_area(vertices: &[Vec2]) -> f64 {
    let n = vertices.len();
    if n < 3 {
        return 0.0;
    }
    (0..n)
        .map(|i| edge_disc_area(vertices[i], vertices[(i + 1) % n]))
        .sum()
}

/// Exact area of `polygon ∩ e`: the affine map to the ellipse's unit-disc frame scales areas by
/// `1/(a b)`, so the overlap is `a b` times [`convex_polygon_unit_disc_area`] of the mapped
/// vertices. Allocation-free.
pub fn polygon_ellipse_overlap_area(vertices: &[Vec2], e: &Ellipse) -> f64 {
    let (ea, eb) = e.semi_axes();
    let n = vertices.len();
    if n < 3 {
        return 0.0;
    }
    let map = |p: Vec2| {
        let q = e.to_local(p);
        Vec2::new(q.x / ea, q.y / eb)
    };
    let area: f64 = (0..n)
        .map(|i| edge_disc_area(map(vertices[i]), map(vertices[(i + 1) % n])))
        .sum();
    area * ea * eb
}

mod worlds;
pub use worlds::{BenchWorld, WorldSpec, benchmark_worlds, random_world};

#[cfg(test)]
mod tests;
