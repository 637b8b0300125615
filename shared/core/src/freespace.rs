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
//! The geometry helpers of `freespace/area.rs` ([`convex_polygon_unit_disc_area`],
//! [`polygon_ellipse_overlap_area`]) belong with `geometry.rs`; they live here because this stage
//! is their only user so far.

use crate::Vec2;
use crate::geometry::{ConvexPolygon, Ellipse, Halfspace, cross, point_segment_distance};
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
    /// The optimal LP ellipse (3.16-3.26), for plots; `None` when the LP is infeasible or the
    /// method has none.
    pub ellipse: Option<Ellipse>,
    /// What happened.
    pub flags: PolygonFlags,
    /// Area of `polygon`, m^2.
    pub area: f64,
    /// m, the clearance the polygon was built to keep from every reading: the full clearance,
    /// or less for a [`PolygonFlags::reduced`] pair.
    pub clearance: f64,
    /// m, the exact distance from the polygon to the nearest merged reading (negative: a
    /// reading inside), checked after the build, when it is below [`PairPolygon::clearance`];
    /// otherwise some value of at least that clearance (readings that far are not measured
    /// exactly); infinite without readings near the polygon.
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
    // Without branches (the merge's loops): for a finite `p`, the same as `!at_max ||
    // other.is_none_or(|o| |p - o|^2 >= R^2)`.
    let inside = other.is_some_and(|o| (p - o.origin).norm_squared() < o.range_max * o.range_max);
    !at_max | !inside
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
// The stage
// ---------------------------------------------------------------------------------------------

/// Tether frame: origin at the midpoint, x along the tether.
#[derive(Clone, Copy, Debug)]
struct Frame {
    c: Vec2,
    e1: Vec2,
}

impl Frame {
    /// The frame of the pair `a`, `b` and half the tether's length; a pair closer than
    /// [`DEGENERATE_LENGTH`] (or not finite) takes the world x axis and half-length 0, and
    /// `true` says so.
    fn of_pair(a: Vec2, b: Vec2) -> (Frame, f64, bool) {
        let d = b - a;
        let len = d.norm();
        let (e1, half, degenerate) = if len.is_finite() && len >= DEGENERATE_LENGTH {
            (d / len, 0.5 * len, false)
        } else {
            (Vec2::new(1.0, 0.0), 0.0, true)
        };
        let frame = Frame {
            c: (a + b) * 0.5,
            e1,
        };
        (frame, half, degenerate)
    }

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
    /// Squared distance of each of `all` to the tether segment.
    seg2: Vec<f64>,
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
    /// The readings nearer the tether than the clearance (a blocked pair's polygon ignores
    /// them), tether frame.
    near: Vec<Vec2>,
    /// Per sector: the fan triangle's vertices, its outer edge's unit normal and offset
    /// ([`screened_check`]).
    fans: Vec<(Vec2, Vec2, Vec2, f64)>,
    /// Build without the shortcuts (the far readings left out, the final check's screen, and in
    /// the LP the dominance filter, the pruning and the start near the optimum: the plain walk
    /// over every line): the reference the tests compare the stage with. Never set outside
    /// tests.
    reference: bool,
}

/// Step 8 of [`build_pair`] with the readings that cannot fail it passed over: the smallest
/// [`polygon_distance`] from `polygon` (the result, after any shrink) to a merged reading,
/// exact whenever it is below `r`.
///
/// The polygon lies inside the grown star polygon `w.rad` on the rays, which lies within `cap`
/// of the centre: a far reading (left out of `w.pts`) is farther than `r` from it. A reading
/// of `w.pts` whose disc of radius `r` misses every fan triangle of the star in the sectors it
/// meets (its span) by a relative 1e-6 is farther than `r` too (the star is the union of its
/// fan triangles). Every other reading, and every reading nearer the tether than the
/// clearance (`w.near`), is measured exactly. A reading farther than `r` only counts with a
/// value of at least `r` (so a minimum below `r` is the exact one, and `r` or more means no
/// reading is nearer than `r`).
fn screened_check(
    rays: &[Vec2],
    w: &mut Work,
    polygon: &ConvexPolygon,
    frame: &Frame,
    r: f64,
) -> f64 {
    let np = rays.len();
    let clear2 = r * r * (1.0 + 1e-6);
    let clear = r * (1.0 + 1e-6);
    let exact = |q: Vec2| polygon_distance(polygon, frame.to_world(q), r);
    // Per sector: the fan triangle's vertices and its outer edge's unit normal and offset (a
    // reading beyond that line by more than r is clear without the exact distance).
    let mut fans = std::mem::take(&mut w.fans);
    fans.clear();
    fans.extend((0..np).map(|j| {
        let jn = wrap(j + 1, np);
        let (v1, v2) = (rays[j] * w.rad[j], rays[jn] * w.rad[jn]);
        let e = v2 - v1;
        let n = Vec2::new(e.y, -e.x);
        let nl = n.norm();
        if nl > 0.0 {
            (v1, v2, n / nl, (n / nl).dot(&v1))
        } else {
            (v1, v2, Vec2::zeros(), f64::INFINITY)
        }
    }));
    let mut best = w.near.iter().fold(f64::INFINITY, |m, &q| m.min(exact(q)));
    for (i, &q) in w.pts.iter().enumerate() {
        let (first, count) = w.span[i];
        let clear = (0..count as usize).all(|k| {
            let (v1, v2, n, off) = fans[wrap(first as usize + k, np)];
            n.dot(&q) - off > clear || fan_triangle_dist2(q, v1, v2) > clear2
        });
        if !clear {
            best = best.min(exact(q));
        }
    }
    w.fans = fans;
    best
}

/// Squared radius beyond which a reading is farther than `r` from every polygon within `cap`
/// of the centre, with a relative margin of 1e-9 over rounding.
fn far_radius2(cap: f64, r: f64) -> f64 {
    let f = (cap + r) * (1.0 + 1e-9) + 1e-9;
    f * f
}

/// A free-space estimator, the seam `[freespace] method` selects ([`estimator`]): one convex
/// polygon per tether on every tick, containing its pair, keeping its
/// [`PairPolygon::clearance`] from every merged reading of the pair, or flagged
/// ([`PolygonFlags::is_safe`]). The thesis's is [`FreeSpace`]; [`corridor::Corridor`] is a
/// second, simple one. A new method is one file implementing this and one `method` value
/// (`scenario::FreeSpaceMethod`).
pub trait Estimator: Send {
    /// The parameters in force (the clearances the insets count from).
    fn params(&self) -> &FreeSpaceParams;

    /// One polygon per tether, tether 1 first (see [`pair_input`] for the numbering):
    /// `positions` are the drones, leader first; `drone_scans[i]` is drone `i+1`'s scan;
    /// `gs_scan` the ground station's, if it carries a LiDAR; `shrink[j]` asks for the
    /// `d_emergency` shrink of pair `j` (a missing entry counts as `true`).
    fn compute(
        &mut self,
        positions: &[Vec2],
        ground_station: Vec2,
        drone_scans: &[Scan],
        gs_scan: Option<&Scan>,
        shrink: &[bool],
    ) -> Vec<PairPolygon>;

    /// Told ahead of the next [`Estimator::compute`] that other work comes first (the
    /// physics, the LiDARs): an estimator that hands pairs to helper threads wakes them now
    /// ([`FreeSpace::wake_helpers`]). Changes no result; does nothing by default.
    fn prepare(&self) {}
}

/// The estimator a scenario's `[freespace] method` names, with the scenario's parameters.
pub fn estimator(s: &crate::scenario::Scenario) -> Box<dyn Estimator> {
    use crate::scenario::FreeSpaceMethod;
    let inner: Box<dyn Estimator> = match s.methods.freespace {
        FreeSpaceMethod::Thesis => Box::new(FreeSpace::for_scenario(s)),
        FreeSpaceMethod::Corridor => Box::new(corridor::Corridor::for_scenario(s)),
    };
    // A beam that read nothing takes an obstacle point in its wedge that some sensor saw in
    // a narrow run now or in its last scans, where nearer than both its neighbours' readings;
    // with dropouts, also its own sensor's recent hits (memory.rs).
    let remembering: Box<dyn Estimator> = Box::new(memory::Remembering::for_scenario(inner, s));
    // The known obstacles bound the polygons too: one that overlaps a known obstacle (one
    // narrower than the beam spacing, between two beams) is cut off it (known.rs).
    let known = s.known_obstacles();
    if known.is_empty() {
        remembering
    } else {
        Box::new(known::KnownMap::new(remembering, known))
    }
}

impl Estimator for FreeSpace {
    fn params(&self) -> &FreeSpaceParams {
        FreeSpace::params(self)
    }

    fn prepare(&self) {
        self.wake_helpers();
    }

    fn compute(
        &mut self,
        positions: &[Vec2],
        ground_station: Vec2,
        drone_scans: &[Scan],
        gs_scan: Option<&Scan>,
        shrink: &[bool],
    ) -> Vec<PairPolygon> {
        FreeSpace::compute(
            self,
            positions,
            ground_station,
            drone_scans,
            gs_scan,
            shrink,
        )
    }
}

/// The free-space stage of the thesis (3.14-3.31): a plain struct with a step function
/// ([`FreeSpace::compute`]).
#[derive(Debug)]
pub struct FreeSpace {
    params: FreeSpaceParams,
    /// Unit rays of the vertices in the tether frame, angle `2 pi i / Np`.
    rays: Vec<Vec2>,
    /// Per thread building pairs: the beam directions of a scan of `beams.len()` beams, as
    /// [`Scan::point`] computes them, and the scratch buffers (one set each, so that pairs run
    /// in parallel).
    pool: Vec<(Vec<Vec2>, Work)>,
    /// The pool's helpers kept awake ahead of the next [`FreeSpace::compute`]
    /// ([`FreeSpace::wake_helpers`]).
    warm: std::sync::Arc<Warm>,
    /// Pairs times beams of the last [`FreeSpace::compute`] (0 before the first).
    last_work: usize,
}

/// The helpers' wake-up ahead of a [`FreeSpace::compute`]: how many were asked to spin, how
/// many are spinning now (awake), and the word that ends their spin.
#[derive(Debug, Default)]
struct Warm {
    spinning: std::sync::atomic::AtomicUsize,
    awake: std::sync::atomic::AtomicUsize,
    go: std::sync::atomic::AtomicBool,
}

/// The most `yield_now` calls a woken helper spins through before it goes back to sleep
/// ([`FreeSpace::wake_helpers`]): about 3 ms on this machine (0.55 us a yield), more than a
/// tick's physics and LiDARs at 16 drones. Counted, not timed, so that the stage reads no clock.
const WARM_SPINS: usize = 5_000;

/// From this much work on, [`FreeSpace::compute`] builds the pairs in parallel when its helpers
/// were woken ahead ([`FreeSpace::wake_helpers`]): 2 pairs at 1440 beams, 8 at 360.
pub const WARM_PARALLEL_WORK: usize = 2880;

impl Clone for FreeSpace {
    fn clone(&self) -> Self {
        Self {
            params: self.params.clone(),
            rays: self.rays.clone(),
            pool: self.pool.clone(),
            warm: Default::default(),
            last_work: self.last_work,
        }
    }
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
            warm: Default::default(),
            last_work: 0,
        }
    }

    /// Wakes the thread pool's helpers ahead of the next [`FreeSpace::compute`], when the last
    /// one had work enough to split ([`WARM_PARALLEL_WORK`]): each spins (yielding the core to
    /// anything else that wants it) until that compute starts, or for at most [`WARM_SPINS`]
    /// yields. On a virtual machine whose idle cores halt, a sleeping helper takes from a few
    /// hundred microseconds to over a millisecond to wake, most of the stage at 1440 beams
    /// (issue 23); a caller that knows other work comes first calls this before it (the stack
    /// before its physics: woken before the MPC, the helpers' spin slowed the MPC by 4-17 % at
    /// 16 drones). Nothing here changes
    /// a polygon: each pair is built by the same code whichever thread takes it. Does nothing
    /// on a pool's own thread (a sweep's scenarios keep the pool busy).
    pub fn wake_helpers(&self) {
        use std::sync::atomic::Ordering;
        let helpers = rayon::current_num_threads().saturating_sub(1);
        if self.last_work < WARM_PARALLEL_WORK
            || helpers == 0
            || rayon::current_thread_index().is_some()
        {
            return;
        }
        self.warm.go.store(false, Ordering::Release);
        while self.warm.spinning.load(Ordering::Acquire) < helpers {
            self.warm.spinning.fetch_add(1, Ordering::AcqRel);
            let warm = std::sync::Arc::clone(&self.warm);
            rayon::spawn(move || {
                warm.awake.fetch_add(1, Ordering::AcqRel);
                for _ in 0..WARM_SPINS {
                    if warm.go.load(Ordering::Acquire) {
                        break;
                    }
                    std::thread::yield_now();
                }
                warm.awake.fetch_sub(1, Ordering::AcqRel);
                warm.spinning.fetch_sub(1, Ordering::AcqRel);
            });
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
        use std::sync::atomic::Ordering;
        let nd = positions.len();
        let beams = drone_scans.first().map_or(0, |s| s.len());
        self.last_work = nd * beams;
        // A helper asked to spin but not awake yet would make the calling thread wait for its
        // wake-up at the end (the scope waits for every job it spawned): only one spinning now
        // lowers the threshold.
        let warmed = self.warm.awake.load(Ordering::Acquire) > 0;
        let helpers = rayon::current_num_threads()
            .saturating_sub(1)
            .min(nd.saturating_sub(1));
        let least = if warmed {
            WARM_PARALLEL_WORK
        } else {
            PARALLEL_WORK
        };
        let parallel = nd * beams >= least && helpers > 0;
        let workers = if parallel { helpers + 1 } else { 1 };
        if self.pool.len() < workers {
            self.pool.resize_with(workers, Default::default);
        }
        let Self {
            params,
            rays,
            pool,
            warm,
            ..
        } = self;
        let one = |j: usize, buffers: &mut (Vec<Vec2>, Work)| {
            let p = pair_input(j, positions, ground_station, drone_scans, gs_scan);
            let s = shrink.get(j).copied().unwrap_or(true);
            let (beams, work) = buffers;
            build_pair(
                params, rays, beams, work, p.a, p.b, p.scan_a, p.scan_b, s, expand,
            )
        };
        if !parallel {
            warm.go.store(true, Ordering::Release);
            let buffers = &mut pool[0];
            return (0..nd).map(|j| one(j, buffers)).collect();
        }
        // The calling thread takes pairs from a shared counter at once, and so do the pool's
        // helpers as they wake (on a machine whose idle cores sleep, waking one takes a good
        // part of a millisecond: issue 23). Each thread has one set of scratch buffers for all
        // the pairs it takes (one set per pair made the stage's working set outgrow a core's
        // cache at 16 drones and 1440 beams); nothing in them outlives a pair, so the result
        // does not depend on who took which.
        let next = std::sync::atomic::AtomicUsize::new(0);
        let take = |buffers: &mut (Vec<Vec2>, Work)| {
            let mut out = Vec::new();
            loop {
                let j = next.fetch_add(1, Ordering::Relaxed);
                if j >= nd {
                    return out;
                }
                out.push((j, one(j, buffers)));
            }
        };
        let found = std::sync::Mutex::new(Vec::with_capacity(nd));
        let (mine, theirs) = pool[..workers].split_at_mut(1);
        let (take, found) = (&take, &found);
        rayon::in_place_scope(|s| {
            for buffers in theirs {
                s.spawn(move |_| {
                    let got = take(buffers);
                    found
                        .lock()
                        .unwrap_or_else(std::sync::PoisonError::into_inner)
                        .extend(got);
                });
            }
            // The helpers woken ahead leave their spin for the pairs.
            warm.go.store(true, Ordering::Release);
            let got = take(&mut mine[0]);
            found
                .lock()
                .unwrap_or_else(std::sync::PoisonError::into_inner)
                .extend(got);
        });
        let mut found = std::mem::take(
            &mut *found
                .lock()
                .unwrap_or_else(std::sync::PoisonError::into_inner),
        );
        found.sort_unstable_by_key(|&(i, _)| i);
        found.into_iter().map(|(_, p)| p).collect()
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
        let Self {
            params, rays, pool, ..
        } = self;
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

    // Tether frame.
    let (frame, half, degenerate) = Frame::of_pair(a, b);
    flags.degenerate_pair = degenerate;
    let (la, lb) = if flags.degenerate_pair {
        (frame.to_local(a), frame.to_local(b))
    } else {
        (Vec2::new(-half, 0.0), Vec2::new(half, 0.0))
    };
    let floor_all = if flags.degenerate_pair {
        degenerate_floor(la, lb, np)
    } else {
        0.0
    };

    // 1. Merge (3.14-3.15), straight into the tether frame.
    flags.all_max_range = !merge_in_frame(w, beams, &frame, scan_a, scan_b);

    // 2. The LP on every merged reading (thesis), for the plotted ellipse.
    let lp_all = match params.lp {
        LpMethod::Exact => lp_of(&w.all, half, params.q, w.reference, &mut w.lp),
        LpMethod::Clarabel => match solve_ellipse_lp_clarabel(&w.all, half, params.q, K_MIN) {
            ClarabelLp::Solved(s) => Some(s),
            _ => None,
        },
    };
    flags.lp_infeasible = lp_all.is_none();
    let angle = frame.e1.y.atan2(frame.e1.x);
    let ellipse = lp_all.map(|s| {
        let (ea, eb) = s.semi_axes();
        Ellipse::new(frame.c, ea, eb, angle)
    });

    // 3. Encumbrance and clearance, and the readings the growth keeps clear of.
    let cap = growth_cap(params, half, floor_all);
    let (r, seg_clear2) = select_readings(params, w, la, lb, cap, &mut flags);
    let seed_lp = if flags.blocked {
        lp_of(&w.pts, half, params.q, w.reference, &mut w.lp)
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
    let shape = SeedShape {
        half,
        floor_all,
        r,
        k1,
        k2,
        cap,
        seg_clear2,
    };
    let seed_valid = seed_polygon(rays, w, &shape, &mut flags);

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
    let reading_clearance = if w.reference {
        w.all.iter().fold(f64::INFINITY, |m, &q| {
            m.min(polygon_distance(&polygon, frame.to_world(q), r))
        })
    } else {
        screened_check(rays, w, &polygon, &frame, r)
    };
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

/// The exact ellipse LP of `local` ([`lp_exact`]), or in the reference mode of the tests the
/// plain walk over every line ([`lp_exact_unpruned`]).
fn lp_of(
    local: &[Vec2],
    half: f64,
    q: f64,
    reference: bool,
    scratch: &mut LpScratch,
) -> Option<LpSolution> {
    if reference {
        lp_exact_unpruned(local, half, q, K_MIN)
    } else {
        lp_exact(local, half, q, K_MIN, scratch)
    }
}

/// Radius every vertex of a degenerate pair's polygon keeps so that its coincident drones
/// (`la`, `lb`, tether frame) stay inside the `np`-gon.
fn degenerate_floor(la: Vec2, lb: Vec2, np: usize) -> f64 {
    let h = 0.5 * (lb - la).norm();
    if h.is_finite() {
        h / (std::f64::consts::PI / np as f64).cos() * (1.0 + 1e-9) + 1e-12
    } else {
        0.0
    }
}

/// The largest vertex radius of the growth: the expansion limit (1e6 m without one), at least
/// half the tether and the degenerate pairs' floor. Every polygon the growth tries lies within
/// it of the centre.
fn growth_cap(params: &FreeSpaceParams, half: f64, floor_all: f64) -> f64 {
    if params.expansion_limit.is_finite() && params.expansion_limit > 0.0 {
        params.expansion_limit.max(half).max(floor_all)
    } else {
        1e6_f64.max(half).max(floor_all)
    }
}

/// Step 3 of [`build_pair`]: the clearance `r` the polygon keeps from the readings and the
/// squared distance of the tether to the nearest reading it keeps clear of; fills `w.pts` (with
/// `w.n2`) and `w.near` from `w.all`.
///
/// The polygon keeps the full clearance from every reading when the tether has it; else the
/// clearance the tether has now (a reduced pair), never less than `drone_radius`. A reading
/// nearer than that makes the pair blocked: no safe polygon exists, and the polygon (for the
/// plots) ignores those readings (`w.near`).
///
/// Every polygon the growth tries has its vertices on the rays within `cap` of the centre: it
/// lies in the disc of radius `cap`, and a reading farther than `cap + r` from the centre never
/// comes within `r` of it (issue 23: half the readings of a 1440-beam pair). The growth leaves
/// them out of `w.pts`, with the same polygon; a blocked pair keeps them all, for the LP of its
/// seed.
fn select_readings(
    params: &FreeSpaceParams,
    w: &mut Work,
    la: Vec2,
    lb: Vec2,
    cap: f64,
    flags: &mut PolygonFlags,
) -> (f64, f64) {
    let full = params.clearance();
    let physical = params.physical_clearance();
    w.seg2.clear();
    w.seg2.extend(w.all.iter().map(|&p| seg_dist2(p, la, lb)));
    let seg_all2 = w.seg2.iter().fold(f64::INFINITY, |m, &d2| m.min(d2));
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
    let far2 = far_radius2(cap, r);
    let keep_far = w.reference || flags.blocked;
    w.near.clear();
    let r2 = r * r;
    let mut seg_clear2 = f64::INFINITY;
    // Every reading is written and the count moves on only for those kept (about half are far
    // at 1440 beams: a branch on it would be mispredicted half the time).
    let n_all = w.all.len();
    w.pts.resize(n_all, Vec2::zeros());
    w.n2.resize(n_all, 0.0);
    let mut kept = 0;
    for (&p, &d2) in w.all.iter().zip(&w.seg2) {
        if d2 >= r2 {
            seg_clear2 = seg_clear2.min(d2);
            let n2 = p.norm_squared();
            w.pts[kept] = p;
            w.n2[kept] = n2;
            kept += usize::from(keep_far || n2 < far2);
        } else {
            w.near.push(p);
        }
    }
    w.pts.truncate(kept);
    w.n2.truncate(kept);
    (r, seg_clear2)
}

/// Step 1 of [`build_pair`]: the two scans merged (3.14-3.15) into `w.all`, in the tether
/// frame. True when any reading is a hit (not at maximum range).
fn merge_in_frame(
    w: &mut Work,
    beams: &mut Vec<Vec2>,
    frame: &Frame,
    scan_a: Option<&Scan>,
    scan_b: Option<&Scan>,
) -> bool {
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
        // Every reading is written and the count moves on only for those kept (whether a
        // beam is at maximum range is no pattern a branch predicts).
        let start = w.all.len();
        w.all.resize(start + n, Vec2::zeros());
        let mut kept = start;
        for (i, (&range, &dir)) in s.ranges.iter().zip(beams.iter()).enumerate() {
            // Bit for bit `s.point(i)`, without its cos and sin.
            let p = s.origin + dir * range;
            let at_max = s.is_max(i);
            let keep = p.x.is_finite() & p.y.is_finite() & keeps(p, at_max, other);
            any_hit |= keep & !at_max;
            w.all[kept] = frame.to_local(p);
            kept += usize::from(keep);
        }
        w.all.truncate(kept);
    }
    any_hit
}

/// The ellipse of a pair and what its seed must keep ([`seed_polygon`]).
struct SeedShape {
    /// Half the tether length.
    half: f64,
    /// Radius every vertex keeps (degenerate pairs only).
    floor_all: f64,
    /// Clearance from every reading.
    r: f64,
    /// The ellipse, `k1 x^2 + k2 y^2 = 1`.
    k1: f64,
    k2: f64,
    /// Largest vertex radius.
    cap: f64,
    /// Squared distance of the tether to the nearest reading it keeps.
    seg_clear2: f64,
}

/// Step 5 of [`build_pair`]: the seed in `w.seed`, the ellipse polygon on the rays, capped,
/// scaled about the centre to clear the readings, or else the convex hull with the tether's
/// room halved until it does. False when no seed clears them (the pair is then blocked).
fn seed_polygon(rays: &[Vec2], w: &mut Work, shape: &SeedShape, flags: &mut PolygonFlags) -> bool {
    let SeedShape {
        half,
        floor_all,
        r,
        k1,
        k2,
        cap,
        seg_clear2,
    } = *shape;
    let np = rays.len();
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
    seed_valid
}

/// Exact signed distance from `p` to the convex `poly` (negative inside: minus the depth),
/// or any value of at least `enough` when it is that far out (the half-plane test alone
/// shows it: the distance to a convex polygon is at least the largest edge violation).
///
/// Outside, the distance is the smallest of parry2d's point-segment distances to the edges
/// ([`point_segment_distance`]); parry's own `ConvexPolygon` query is an iterative GJK, and
/// the half-plane test above comes first.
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
        m.min(point_segment_distance(p, v[i], v[wrap(i + 1, n)]))
    })
}

/// Squared distance from `p` to the closed segment `a-b`. Ours, not parry's: the growth
/// compares it with `r^2` at contact, where its last bit decides.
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
/// pi). Ours, as [`seg_dist2`]: the growth's contact tests compare it with `r^2`.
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

mod area;
pub mod corridor;
mod grow;
pub mod known;
mod lp;
pub mod memory;
mod shrink;
pub use area::*;
use grow::*;
pub use lp::*;
pub use shrink::*;

#[cfg(test)]
mod tests;
