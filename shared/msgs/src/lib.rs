//! Message types of the STEM process graph: `#[repr(C)]` [`ZeroCopySend`] structs with fixed
//! capacities, exchanged over iceoryx2 shared memory, and the service (topic) names.
//!
//! # Layout (for replacements written in C, C++ or Python)
//!
//! Every struct is `#[repr(C)]`: fields in declaration order, natural alignment, little-endian
//! on the supported targets. Sizes are fixed ([`MAX_DRONES`], [`MAX_RAYS`], ...), and a count
//! field says how many leading entries are meaningful; the rest are zero. Floating-point fields
//! are IEEE-754 `f64`, positions in metres in the world frame, velocities in m/s. Text fields
//! are UTF-8, zero padded. The iceoryx2 type name of each struct is given by its
//! `#[type_name]` (`stem::StateMsg`, ...): a replacement must register the same name, size and
//! alignment, which the launcher checks before the first tick (`docs/graph.md` has the byte
//! offsets of every field).
//!
//! Indices: drones leader first (drone 1 at index 0); tether `j` (index `j-1`) joins drone `j`
//! and drone `j+1`, the last one the ground station (GS); LiDAR sensor 0 is the GS, sensor `i`
//! drone `i`.

use iceoryx2::prelude::ZeroCopySend;
use stem_core::Vec2;
use stem_core::geometry::{ConvexPolygon, Halfspace};
use stem_core::lidar::Scan;
use stem_core::model::DroneState;
use stem_core::mpc::{MpcOutcome, MpcStats, Prediction};
use stem_core::strategy::Strategy;
use stem_core::supervisor::{Directive, Outcome, Phase, PlanRequest, PlanResponse};

pub mod bindings;

/// Most drones in a chain (design 1: 1 <= Nd <= 16).
pub const MAX_DRONES: usize = 16;
/// Most LiDAR beams per scan.
pub const MAX_RAYS: usize = 1440;
/// Most vertices (and edges) of one free-space polygon.
pub const MAX_VERTICES: usize = 64;
/// Longest MPC horizon carried in a reference message.
pub const MAX_HORIZON: usize = 32;
/// Most physics substeps per tick carried in a physics message.
pub const MAX_SUBSTEPS: usize = 128;
/// Bytes of a short text field (phase, strategy, message).
pub const TEXT: usize = 128;
/// Most mapped obstacles carried by a plan request (`stem_core::map::MAX_MAPPED`).
pub const MAX_MAPPED: usize = stem_core::map::MAX_MAPPED;
/// Bytes of the JSON body of an end-of-run report.
pub const REPORT_BYTES: usize = 65536;

/// Why a message could not be built from core data.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum MsgError {
    /// A count exceeds the fixed capacity.
    Capacity {
        /// What overflowed.
        what: &'static str,
        /// How many were given.
        len: usize,
        /// The capacity.
        max: usize,
    },
}

impl std::fmt::Display for MsgError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            MsgError::Capacity { what, len, max } => {
                write!(f, "{what}: {len} exceeds the message capacity {max}")
            }
        }
    }
}

impl std::error::Error for MsgError {}

fn check(what: &'static str, len: usize, max: usize) -> Result<(), MsgError> {
    if len > max {
        Err(MsgError::Capacity { what, len, max })
    } else {
        Ok(())
    }
}

/// Writes `s` into a zero-padded text field (cut at a character boundary if too long).
pub fn put_text<const N: usize>(field: &mut [u8; N], s: &str) {
    *field = [0; N];
    let mut end = s.len().min(N);
    while !s.is_char_boundary(end) {
        end -= 1;
    }
    field[..end].copy_from_slice(&s.as_bytes()[..end]);
}

/// Reads a zero-padded text field.
pub fn get_text(field: &[u8]) -> String {
    let end = field.iter().position(|&b| b == 0).unwrap_or(field.len());
    String::from_utf8_lossy(&field[..end]).into_owned()
}

/// Header of every message.
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[repr(C)]
#[type_name("stem::Header")]
pub struct Header {
    /// Tick k the message belongs to.
    pub tick: u64,
    /// Simulated time of tick k, s (`k * Ts`).
    pub t: f64,
    /// Publish stamp: CLOCK_MONOTONIC, ns (comparable across processes of one machine).
    pub stamp_ns: u64,
    /// Compute time of the stage for this message, ns.
    pub compute_ns: u64,
    /// Source role (`physics`, `lidar-2`, ...), zero padded.
    pub role: [u8; 16],
}

impl Header {
    /// A header for tick `tick` at simulated time `t` from `role`; stamps are set on publish.
    pub fn new(tick: u64, t: f64, role: &str) -> Self {
        let mut h = Self {
            tick,
            t,
            stamp_ns: 0,
            compute_ns: 0,
            role: [0; 16],
        };
        put_text(&mut h.role, role);
        h
    }

    /// The source role.
    pub fn role(&self) -> String {
        get_text(&self.role)
    }
}

impl Default for Header {
    fn default() -> Self {
        Self::new(0, 0.0, "")
    }
}

/// A message type with a header (every topic's payload).
pub trait Message: ZeroCopySend + Default + std::fmt::Debug + 'static {
    /// The header.
    fn header(&self) -> &Header;
    /// The header, mutable.
    fn header_mut(&mut self) -> &mut Header;
    /// Whether a received message can be acted on in a run of `nd` drones: its counts equal
    /// the run's and within capacity, every number it carries finite (receive-side checks,
    /// issue 17). The reason when not.
    fn validate(&self, nd: usize) -> Result<(), String> {
        let _ = nd;
        Ok(())
    }
}

macro_rules! message {
    ($t:ty) => {
        impl Message for $t {
            fn header(&self) -> &Header {
                &self.header
            }
            fn header_mut(&mut self) -> &mut Header {
                &mut self.header
            }
        }
    };
    ($t:ty, $v:ident) => {
        impl Message for $t {
            fn header(&self) -> &Header {
                &self.header
            }
            fn header_mut(&mut self) -> &mut Header {
                &mut self.header
            }
            fn validate(&self, nd: usize) -> Result<(), String> {
                $v(self, nd)
            }
        }
    };
}

/// `Err` naming `what` unless `count == want`.
fn count_is(what: &str, count: u32, want: usize) -> Result<(), String> {
    if count as usize == want {
        Ok(())
    } else {
        Err(format!("{what} {count}, expected {want}"))
    }
}

/// `Err` naming `what` unless every number is finite.
fn finite<'a>(what: &str, values: impl IntoIterator<Item = &'a f64>) -> Result<(), String> {
    if values.into_iter().all(|x| x.is_finite()) {
        Ok(())
    } else {
        Err(format!("{what}: a number that is not finite"))
    }
}

fn validate_state(m: &StateMsg, nd: usize) -> Result<(), String> {
    count_is("nd", m.nd, nd)?;
    let n = nd.min(MAX_DRONES);
    finite(
        "state",
        m.positions[..n]
            .iter()
            .chain(&m.velocities[..n])
            .chain(&m.true_positions[..n])
            .chain(&m.true_velocities[..n])
            .flatten(),
    )
}

fn validate_scan(m: &ScanMsg, _nd: usize) -> Result<(), String> {
    let rays = m.rays as usize;
    if rays == 0 || rays > MAX_RAYS {
        return Err(format!("rays {rays}, expected 1 to {MAX_RAYS}"));
    }
    finite("scan origin", m.origin.iter().chain([&m.range_max]))?;
    if m.ranges[..rays].iter().any(|r| r.is_nan() || *r < 0.0) {
        return Err("scan: a range that is NaN or negative".into());
    }
    Ok(())
}

fn validate_polytopes(m: &PolytopesMsg, nd: usize) -> Result<(), String> {
    count_is("polygons", m.count, nd)?;
    for j in 0..nd.min(MAX_DRONES) {
        let (nv, nh) = (m.vertex_counts[j] as usize, m.halfspace_counts[j] as usize);
        if nv > MAX_VERTICES || nh > MAX_VERTICES {
            return Err(format!(
                "polygon {j}: {nv} vertices, {nh} half-planes (at most {MAX_VERTICES})"
            ));
        }
        finite(
            "polygon",
            m.vertices[j][..nv]
                .iter()
                .flatten()
                .chain(m.halfspaces[j][..nh].iter().flatten())
                .chain([&m.insets[j]]),
        )?;
        match m.has_ellipse[j] {
            0 => {}
            1 => finite("ellipse", m.ellipses[j].iter())?,
            f => return Err(format!("polygon {j}: has_ellipse {f}, expected 0 or 1")),
        }
    }
    Ok(())
}

fn validate_directive(m: &DirectiveMsg, nd: usize) -> Result<(), String> {
    count_is("nd", m.nd, nd)?;
    let n = nd.min(MAX_DRONES);
    finite("goals", m.goals[..n].iter().flatten())?;
    if m.has_targets != 0 {
        finite("targets", m.targets[..n].iter().flatten())?;
    }
    if m.n_mapped as usize > MAX_MAPPED {
        return Err(format!(
            "n_mapped {} over capacity {MAX_MAPPED}",
            m.n_mapped
        ));
    }
    finite("mapped", m.mapped[..m.n_mapped as usize].iter().flatten())?;
    let strategy = get_text(&m.strategy);
    if !strategy.is_empty() && Strategy::from_name(&strategy).is_none() {
        return Err(format!("strategy `{strategy}` names no strategy"));
    }
    Ok(())
}

fn validate_reference(m: &ReferenceMsg, nd: usize) -> Result<(), String> {
    count_is("nd", m.nd, nd)?;
    let steps = m.steps as usize;
    if steps > MAX_HORIZON {
        return Err(format!("plan steps {steps}, at most {MAX_HORIZON}"));
    }
    let n = nd.min(MAX_DRONES);
    finite("references", m.references[..n].iter().flatten())?;
    finite(
        "plan",
        m.inputs[..steps]
            .iter()
            .flat_map(|s| s[..n].iter().flatten())
            .chain(
                m.states[..steps + 1]
                    .iter()
                    .flat_map(|s| s[..n].iter().flatten()),
            ),
    )
}

/// `state`: the plant state at the start of tick k (physics -> everyone).
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[repr(C)]
#[type_name("stem::StateMsg")]
pub struct StateMsg {
    /// Header.
    pub header: Header,
    /// Nd.
    pub nd: u32,
    /// Bit 0: the run has ended (no more ticks; every stage exits). Bit 1: it was aborted.
    /// Bit 2: the previous tick was held (a stage was missing).
    pub flags: u32,
    /// Positions `P_i`, leader first.
    pub positions: [[f64; 2]; MAX_DRONES],
    /// Velocities `V_i`.
    pub velocities: [[f64; 2]; MAX_DRONES],
    /// Simulation only: the true positions, from which simulated sensors cast (the stack
    /// uses `positions`, the state estimate; without estimate noise the two are equal).
    pub true_positions: [[f64; 2]; MAX_DRONES],
    /// Simulation only: the true velocities.
    pub true_velocities: [[f64; 2]; MAX_DRONES],
}
message!(StateMsg, validate_state);

/// [`StateMsg::flags`]: the run has ended.
pub const FLAG_DONE: u32 = 1;
/// [`StateMsg::flags`]: the run was aborted (a stage failed).
pub const FLAG_ABORTED: u32 = 2;
/// [`StateMsg::flags`]: the previous tick was held (a stage of the control path was missing
/// and the plant applied the tail of the last plan), so its directive may not exist.
pub const FLAG_HELD: u32 = 4;

impl Default for StateMsg {
    fn default() -> Self {
        Self {
            header: Header::default(),
            nd: 0,
            flags: 0,
            positions: [[0.0; 2]; MAX_DRONES],
            velocities: [[0.0; 2]; MAX_DRONES],
            true_positions: [[0.0; 2]; MAX_DRONES],
            true_velocities: [[0.0; 2]; MAX_DRONES],
        }
    }
}

impl StateMsg {
    /// Fills from drone states (estimate and truth equal).
    pub fn set(&mut self, states: &[DroneState]) -> Result<(), MsgError> {
        self.set_estimated(states, states)
    }

    /// Fills from the state estimate the stack uses and the truth the simulated sensors use.
    pub fn set_estimated(
        &mut self,
        estimate: &[DroneState],
        truth: &[DroneState],
    ) -> Result<(), MsgError> {
        check("drones", estimate.len(), MAX_DRONES)?;
        check("drones", truth.len(), MAX_DRONES)?;
        self.nd = estimate.len() as u32;
        for (i, s) in estimate.iter().enumerate() {
            self.positions[i] = [s.p.x, s.p.y];
            self.velocities[i] = [s.v.x, s.v.y];
        }
        for (i, s) in truth.iter().enumerate() {
            self.true_positions[i] = [s.p.x, s.p.y];
            self.true_velocities[i] = [s.v.x, s.v.y];
        }
        Ok(())
    }

    /// The drone states.
    pub fn states(&self) -> Vec<DroneState> {
        (0..(self.nd as usize).min(MAX_DRONES))
            .map(|i| DroneState {
                p: v2(self.positions[i]),
                v: v2(self.velocities[i]),
            })
            .collect()
    }

    /// Whether the run has ended.
    pub fn done(&self) -> bool {
        self.flags & FLAG_DONE != 0
    }
}

fn v2(a: [f64; 2]) -> Vec2 {
    Vec2::new(a[0], a[1])
}

/// `scan/<sensor>`: one LiDAR scan of tick k (lidar -> freespace, supervisor).
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[repr(C)]
#[type_name("stem::ScanMsg")]
pub struct ScanMsg {
    /// Header.
    pub header: Header,
    /// Sensor: 0 the GS, i drone i.
    pub sensor: u32,
    /// Beams in this scan (beam i at angle 2 pi i / rays).
    pub rays: u32,
    /// Sensor position when the scan was taken.
    pub origin: [f64; 2],
    /// Maximum range R_L (a beam that hit nothing reads exactly this).
    pub range_max: f64,
    /// Ranges, m.
    pub ranges: [f64; MAX_RAYS],
}
message!(ScanMsg, validate_scan);

impl Default for ScanMsg {
    fn default() -> Self {
        Self {
            header: Header::default(),
            sensor: 0,
            rays: 0,
            origin: [0.0; 2],
            range_max: 0.0,
            ranges: [0.0; MAX_RAYS],
        }
    }
}

impl ScanMsg {
    /// Fills from a scan.
    pub fn set(&mut self, sensor: usize, scan: &Scan) -> Result<(), MsgError> {
        check("rays", scan.ranges.len(), MAX_RAYS)?;
        self.sensor = sensor as u32;
        self.rays = scan.ranges.len() as u32;
        self.origin = [scan.origin.x, scan.origin.y];
        self.range_max = scan.range_max;
        self.ranges[..scan.ranges.len()].copy_from_slice(&scan.ranges);
        Ok(())
    }

    /// The scan.
    pub fn scan(&self) -> Scan {
        Scan {
            origin: v2(self.origin),
            ranges: self.ranges[..(self.rays as usize).min(MAX_RAYS)].to_vec(),
            range_max: self.range_max,
        }
    }
}

/// [`PolytopesMsg::pair_flags`]: no safe polygon exists (a reading nearer the tether than
/// `drone_radius`).
pub const PAIR_BLOCKED: u32 = 1;
/// [`PolytopesMsg::pair_flags`]: built with less than the full clearance, still safe.
pub const PAIR_REDUCED: u32 = 2;
/// [`PolytopesMsg::pair_flags`]: the exact check found a reading nearer than the clearance.
pub const PAIR_READING_VIOLATION: u32 = 4;

/// `polytopes`: the safe set S(k), one convex polygon per tether (freespace -> mpc).
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[repr(C)]
#[type_name("stem::PolytopesMsg")]
pub struct PolytopesMsg {
    /// Header.
    pub header: Header,
    /// Polygons (= Nd).
    pub count: u32,
    /// Padding (zero).
    pub reserved: u32,
    /// Vertices of polygon j.
    pub vertex_counts: [u32; MAX_DRONES],
    /// Half-planes of polygon j.
    pub halfspace_counts: [u32; MAX_DRONES],
    /// What the free space found building polygon j: [`PAIR_BLOCKED`], [`PAIR_REDUCED`],
    /// [`PAIR_READING_VIOLATION`]. A polygon blocked or in violation is not safe, and the MPC
    /// does not use that tick's set S(k).
    pub pair_flags: [u32; MAX_DRONES],
    /// m, how much deeper than its edges the drones of polygon j keep (the clearance a reduced
    /// pair gave up; `stem_core::freespace::PairPolygon::inset`).
    pub insets: [f64; MAX_DRONES],
    /// Counter-clockwise vertices `[x, y]`.
    pub vertices: [[[f64; 2]; MAX_VERTICES]; MAX_DRONES],
    /// Half-planes `[nx, ny, b]`: `nx x + ny y <= b` inside.
    pub halfspaces: [[[f64; 3]; MAX_VERTICES]; MAX_DRONES],
    /// 1 when `ellipses[j]` holds the LP ellipse of polygon j, 0 when the LP had none (or
    /// the method has none).
    pub has_ellipse: [u32; MAX_DRONES],
    /// The free space's optimal LP ellipse of polygon j, `[cx, cy, a, b, angle]` (centre, m;
    /// semi-axes, m; angle of the `a` axis, rad), for the record and the figures; zero
    /// without one.
    pub ellipses: [[f64; 5]; MAX_DRONES],
}
message!(PolytopesMsg, validate_polytopes);

impl Default for PolytopesMsg {
    fn default() -> Self {
        Self {
            header: Header::default(),
            count: 0,
            reserved: 0,
            pair_flags: [0; MAX_DRONES],
            insets: [0.0; MAX_DRONES],
            vertex_counts: [0; MAX_DRONES],
            halfspace_counts: [0; MAX_DRONES],
            vertices: [[[0.0; 2]; MAX_VERTICES]; MAX_DRONES],
            halfspaces: [[[0.0; 3]; MAX_VERTICES]; MAX_DRONES],
            has_ellipse: [0; MAX_DRONES],
            ellipses: [[0.0; 5]; MAX_DRONES],
        }
    }
}

impl PolytopesMsg {
    /// Fills from polygons (both representations are carried, so the receiver gets exactly the
    /// sender's numbers).
    pub fn set(&mut self, polygons: &[ConvexPolygon]) -> Result<(), MsgError> {
        check("polygons", polygons.len(), MAX_DRONES)?;
        self.count = polygons.len() as u32;
        self.pair_flags = [0; MAX_DRONES];
        self.insets = [0.0; MAX_DRONES];
        self.has_ellipse = [0; MAX_DRONES];
        self.ellipses = [[0.0; 5]; MAX_DRONES];
        for (j, p) in polygons.iter().enumerate() {
            check("polygon vertices", p.vertices.len(), MAX_VERTICES)?;
            check("polygon half-planes", p.halfspaces.len(), MAX_VERTICES)?;
            self.vertex_counts[j] = p.vertices.len() as u32;
            self.halfspace_counts[j] = p.halfspaces.len() as u32;
            for (i, v) in p.vertices.iter().enumerate() {
                self.vertices[j][i] = [v.x, v.y];
            }
            for (i, h) in p.halfspaces.iter().enumerate() {
                self.halfspaces[j][i] = [h.n.x, h.n.y, h.b];
            }
        }
        Ok(())
    }

    /// Sets the free space's flags of polygon `j` (after [`PolytopesMsg::set`]).
    pub fn set_flags(&mut self, j: usize, blocked: bool, reduced: bool, reading_violation: bool) {
        if let Some(f) = self.pair_flags.get_mut(j) {
            *f = [
                (blocked, PAIR_BLOCKED),
                (reduced, PAIR_REDUCED),
                (reading_violation, PAIR_READING_VIOLATION),
            ]
            .iter()
            .filter(|(on, _)| *on)
            .fold(0, |m, (_, bit)| m | bit);
        }
    }

    /// Sets the inset of polygon `j` (after [`PolytopesMsg::set`]).
    pub fn set_inset(&mut self, j: usize, inset: f64) {
        if let Some(d) = self.insets.get_mut(j) {
            *d = inset;
        }
    }

    /// Sets the LP ellipse of polygon `j`, `[cx, cy, a, b, angle]`, or none (after
    /// [`PolytopesMsg::set`]).
    pub fn set_ellipse(&mut self, j: usize, ellipse: Option<[f64; 5]>) {
        if let (Some(has), Some(e)) = (self.has_ellipse.get_mut(j), self.ellipses.get_mut(j)) {
            *has = u32::from(ellipse.is_some());
            *e = ellipse.unwrap_or_default();
        }
    }

    /// The LP ellipse of every polygon, `[cx, cy, a, b, angle]` (`None` where there is none).
    pub fn ellipses(&self) -> Vec<Option<[f64; 5]>> {
        (0..(self.count as usize).min(MAX_DRONES))
            .map(|j| (self.has_ellipse[j] != 0).then_some(self.ellipses[j]))
            .collect()
    }

    /// The insets of every polygon.
    pub fn insets(&self) -> &[f64] {
        &self.insets[..(self.count as usize).min(MAX_DRONES)]
    }

    /// The flags of every polygon.
    pub fn flags(&self) -> &[u32] {
        &self.pair_flags[..(self.count as usize).min(MAX_DRONES)]
    }

    /// True when every polygon passed the free space's checks (S(k) may be used).
    pub fn all_safe(&self) -> bool {
        self.flags()
            .iter()
            .all(|f| f & (PAIR_BLOCKED | PAIR_READING_VIOLATION) == 0)
    }

    /// The polygons.
    pub fn polygons(&self) -> Vec<ConvexPolygon> {
        (0..(self.count as usize).min(MAX_DRONES))
            .map(|j| {
                let nv = (self.vertex_counts[j] as usize).min(MAX_VERTICES);
                let nh = (self.halfspace_counts[j] as usize).min(MAX_VERTICES);
                ConvexPolygon {
                    vertices: self.vertices[j][..nv].iter().map(|a| v2(*a)).collect(),
                    halfspaces: self.halfspaces[j][..nh]
                        .iter()
                        .map(|h| Halfspace {
                            n: Vec2::new(h[0], h[1]),
                            b: h[2],
                        })
                        .collect(),
                }
            })
            .collect()
    }
}

/// `directive`: the supervisor's goals and mission state at tick k (supervisor -> mpc,
/// freespace, physics).
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[repr(C)]
#[type_name("stem::DirectiveMsg")]
pub struct DirectiveMsg {
    /// Header.
    pub header: Header,
    /// Nd.
    pub nd: u32,
    /// 1 when `targets` holds the current C*, 0 before the first plan.
    pub has_targets: u32,
    /// -1 while the mission runs; else the outcome: 0 completed, 1 blocked, 2 infeasible,
    /// 3 timeout, 4 aborted.
    pub outcome: i32,
    /// Padding (zero).
    pub reserved: u32,
    /// Planner time spent in this tick's step, ns (0 when the planner was not asked).
    pub planner_ns: u64,
    /// 1 when the planner was asked or a plan was awaited this tick.
    pub planner_called: u32,
    /// Padding (zero).
    pub reserved2: u32,
    /// Goals x_g of every drone.
    pub goals: [[f64; 2]; MAX_DRONES],
    /// C* (when `has_targets`).
    pub targets: [[f64; 2]; MAX_DRONES],
    /// Phase name.
    pub phase: [u8; 32],
    /// Strategy name.
    pub strategy: [u8; TEXT],
    /// Mapped obstacles the planner was given on this tick, at most [`MAX_MAPPED`].
    pub n_mapped: u32,
    /// Padding (zero).
    pub reserved3: u32,
    /// The mapped obstacles, `[cx, cy, a, b, angle]` each.
    pub mapped: [[f64; 5]; MAX_MAPPED],
}
message!(DirectiveMsg, validate_directive);

impl Default for DirectiveMsg {
    fn default() -> Self {
        Self {
            header: Header::default(),
            nd: 0,
            has_targets: 0,
            outcome: -1,
            reserved: 0,
            planner_ns: 0,
            planner_called: 0,
            reserved2: 0,
            goals: [[0.0; 2]; MAX_DRONES],
            targets: [[0.0; 2]; MAX_DRONES],
            phase: [0; 32],
            strategy: [0; TEXT],
            n_mapped: 0,
            reserved3: 0,
            mapped: [[0.0; 5]; MAX_MAPPED],
        }
    }
}

const OUTCOMES: [Outcome; 5] = [
    Outcome::Completed,
    Outcome::Blocked,
    Outcome::Infeasible,
    Outcome::Timeout,
    Outcome::Aborted,
];

/// The wire code of an outcome (see [`DirectiveMsg::outcome`]).
pub fn outcome_code(o: Option<Outcome>) -> i32 {
    match o {
        None => -1,
        Some(o) => OUTCOMES
            .iter()
            .position(|x| *x == o)
            .map_or(-1, |i| i as i32),
    }
}

/// The outcome of a wire code.
pub fn outcome_of(code: i32) -> Option<Outcome> {
    usize::try_from(code)
        .ok()
        .and_then(|i| OUTCOMES.get(i).copied())
}

impl DirectiveMsg {
    /// Fills from a directive.
    pub fn set(&mut self, d: &Directive) -> Result<(), MsgError> {
        check("goals", d.goals.len(), MAX_DRONES)?;
        self.nd = d.goals.len() as u32;
        for (i, g) in d.goals.iter().enumerate() {
            self.goals[i] = [g.x, g.y];
        }
        self.has_targets = 0;
        if let Some(t) = &d.targets {
            check("targets", t.len(), MAX_DRONES)?;
            self.has_targets = 1;
            for (i, g) in t.iter().enumerate() {
                self.targets[i] = [g.x, g.y];
            }
        }
        self.outcome = outcome_code(d.outcome);
        put_text(&mut self.phase, d.phase.name());
        put_text(
            &mut self.strategy,
            &stem_core::strategy::name_or_empty(&d.strategy),
        );
        check("mapped obstacles", d.mapped.len(), MAX_MAPPED)?;
        self.n_mapped = d.mapped.len() as u32;
        for (i, r) in d.mapped.iter().enumerate() {
            self.mapped[i] = *r;
        }
        Ok(())
    }

    /// The directive.
    pub fn directive(&self) -> Directive {
        let nd = (self.nd as usize).min(MAX_DRONES);
        Directive {
            goals: self.goals[..nd].iter().map(|a| v2(*a)).collect(),
            targets: (self.has_targets != 0)
                .then(|| self.targets[..nd].iter().map(|a| v2(*a)).collect()),
            // A text that names no phase reads as missing.
            phase: Phase::from_name(&get_text(&self.phase)).unwrap_or(Phase::Missing),
            // A text that names no strategy reads as none ([`validate_directive`] drops such
            // a message).
            strategy: Strategy::from_name(&get_text(&self.strategy)),
            outcome: outcome_of(self.outcome),
            mapped: self.mapped[..(self.n_mapped as usize).min(MAX_MAPPED)].to_vec(),
        }
    }
}

/// `reference`: the MPC's answer at tick k (mpc -> physics).
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[repr(C)]
#[type_name("stem::ReferenceMsg")]
pub struct ReferenceMsg {
    /// Header.
    pub header: Header,
    /// Nd.
    pub nd: u32,
    /// Branch: 0 solved, 1 last feasible set, 2 tail of the last plan, 3 hold.
    pub outcome: u32,
    /// Horizon steps N of the plan carried.
    pub steps: u32,
    /// Padding (zero).
    pub reserved: u32,
    /// Cumulative counters of the MPC over the run: fallback ticks, infeasible ticks, tail
    /// ticks, filtered tail ticks.
    pub stats: [u64; 4],
    /// `u(0|k)` of every drone: the position references to apply over tick k.
    pub references: [[f64; 2]; MAX_DRONES],
    /// Planned inputs `u(s|k)`, `[step][drone]`, `steps` of them (the tail a plant may apply
    /// when later references fail to arrive).
    pub inputs: [[[f64; 2]; MAX_DRONES]; MAX_HORIZON],
    /// Predicted states `[px, py, vx, vy]`, `[step][drone]`, `steps + 1` of them.
    pub states: [[[f64; 4]; MAX_DRONES]; MAX_HORIZON + 1],
}
message!(ReferenceMsg, validate_reference);

impl Default for ReferenceMsg {
    fn default() -> Self {
        Self {
            header: Header::default(),
            nd: 0,
            outcome: 3,
            steps: 0,
            reserved: 0,
            stats: [0; 4],
            references: [[0.0; 2]; MAX_DRONES],
            inputs: [[[0.0; 2]; MAX_DRONES]; MAX_HORIZON],
            states: [[[0.0; 4]; MAX_DRONES]; MAX_HORIZON + 1],
        }
    }
}

const MPC_OUTCOMES: [MpcOutcome; 4] = [
    MpcOutcome::Solved,
    MpcOutcome::LastFeasibleSet,
    MpcOutcome::Tail,
    MpcOutcome::Hold,
];

impl ReferenceMsg {
    /// Fills from the MPC's output.
    pub fn set(
        &mut self,
        references: &[Vec2],
        plan: &Prediction,
        outcome: MpcOutcome,
        stats: MpcStats,
    ) -> Result<(), MsgError> {
        check("references", references.len(), MAX_DRONES)?;
        check("horizon", plan.inputs.len(), MAX_HORIZON)?;
        check("plan states", plan.states.len(), MAX_HORIZON + 1)?;
        self.nd = references.len() as u32;
        self.outcome = MPC_OUTCOMES.iter().position(|o| *o == outcome).unwrap_or(3) as u32;
        self.steps = plan.inputs.len() as u32;
        self.stats = [
            stats.fallback_ticks,
            stats.infeasible_ticks,
            stats.tail_ticks,
            stats.filtered_ticks,
        ];
        for (i, r) in references.iter().enumerate() {
            self.references[i] = [r.x, r.y];
        }
        for (s, step) in plan.inputs.iter().enumerate() {
            check("plan drones", step.len(), MAX_DRONES)?;
            self.inputs[s][..step.len()].copy_from_slice(step);
        }
        for (s, step) in plan.states.iter().enumerate() {
            check("plan drones", step.len(), MAX_DRONES)?;
            self.states[s][..step.len()].copy_from_slice(step);
        }
        Ok(())
    }

    /// The references u(0|k).
    pub fn references(&self) -> Vec<Vec2> {
        self.references[..(self.nd as usize).min(MAX_DRONES)]
            .iter()
            .map(|a| v2(*a))
            .collect()
    }

    /// The plan carried.
    pub fn plan(&self) -> Prediction {
        let nd = (self.nd as usize).min(MAX_DRONES);
        let n = (self.steps as usize).min(MAX_HORIZON);
        Prediction {
            inputs: self.inputs[..n].iter().map(|s| s[..nd].to_vec()).collect(),
            states: self.states[..n + 1]
                .iter()
                .map(|s| s[..nd].to_vec())
                .collect(),
        }
    }

    /// The branch.
    pub fn mpc_outcome(&self) -> MpcOutcome {
        MPC_OUTCOMES
            .get(self.outcome as usize)
            .copied()
            .unwrap_or(MpcOutcome::Hold)
    }

    /// The cumulative counters.
    pub fn mpc_stats(&self) -> MpcStats {
        MpcStats {
            fallback_ticks: self.stats[0],
            infeasible_ticks: self.stats[1],
            tail_ticks: self.stats[2],
            filtered_ticks: self.stats[3],
            ..MpcStats::default()
        }
    }
}

/// `tick`: the tick physics is about to publish the state of (physics -> every guard), sent
/// just before `state`. Every stage reads it only to judge a message's tick: a message of tick
/// k is one the graph can have made once the clock reads k (receive-side checks, issue 17).
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend, Default)]
#[repr(C)]
#[type_name("stem::TickMsg")]
pub struct TickMsg {
    /// Header (its tick is the clock).
    pub header: Header,
}
message!(TickMsg);

/// `physics`: the substeps the plant integrated over tick k (physics -> recorder).
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[repr(C)]
#[type_name("stem::PhysicsMsg")]
pub struct PhysicsMsg {
    /// Header.
    pub header: Header,
    /// Nd.
    pub nd: u32,
    /// Substeps carried in this message.
    pub substeps: u32,
    /// Index of this message among the tick's messages (a tick with more than
    /// [`MAX_SUBSTEPS`] substeps is sent in several).
    pub chunk: u32,
    /// 1 on the tick's last message.
    pub last: u32,
    /// Collisions counted so far (exact geometry, every substep).
    pub collisions: u64,
    /// 1 when the references of tick k did not arrive in time and the plant applied the tail
    /// of the last plan it had (real-time modes only).
    pub missed: u32,
    /// Padding (zero).
    pub reserved: u32,
    /// 1 for the message sent once before tick 0 with the initial state (substep time 0).
    pub initial: u32,
    /// Tethers carried per substep (Nd for the tethered plant, 0 for the control-oriented one).
    pub tether_count: u32,
    /// The position references applied over the tick.
    pub applied: [[f64; 2]; MAX_DRONES],
    /// Simulated time at the end of each substep, s.
    pub times: [f64; MAX_SUBSTEPS],
    /// True `[px, py, vx, vy]` of every drone after each substep, `[substep][drone]`.
    pub states: [[[f64; 4]; MAX_DRONES]; MAX_SUBSTEPS],
    /// Tethered plant: `[unwound, span, tension, slack (0/1), winch_rate, winch_torque]` of
    /// every tether after each substep, `[substep][tether]`.
    pub tethers: [[[f64; 6]; MAX_DRONES]; MAX_SUBSTEPS],
    /// Tethered plant: drone masses after each substep, kg, `[substep][drone]`.
    pub masses: [[f64; MAX_DRONES]; MAX_SUBSTEPS],
}
message!(PhysicsMsg);

impl Default for PhysicsMsg {
    fn default() -> Self {
        Self {
            header: Header::default(),
            nd: 0,
            substeps: 0,
            chunk: 0,
            last: 1,
            collisions: 0,
            missed: 0,
            reserved: 0,
            initial: 0,
            tether_count: 0,
            applied: [[0.0; 2]; MAX_DRONES],
            times: [0.0; MAX_SUBSTEPS],
            states: [[[0.0; 4]; MAX_DRONES]; MAX_SUBSTEPS],
            tethers: [[[0.0; 6]; MAX_DRONES]; MAX_SUBSTEPS],
            masses: [[0.0; MAX_DRONES]; MAX_SUBSTEPS],
        }
    }
}

/// `report`: a stage's end-of-run report, JSON (physics: the safety summary; supervisor: the
/// phases; mpc: its counters).
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[repr(C)]
#[type_name("stem::ReportMsg")]
pub struct ReportMsg {
    /// Header.
    pub header: Header,
    /// Bytes of JSON.
    pub len: u32,
    /// Padding (zero).
    pub reserved: u32,
    /// UTF-8 JSON.
    pub json: [u8; REPORT_BYTES],
}
message!(ReportMsg);

impl Default for ReportMsg {
    fn default() -> Self {
        Self {
            header: Header::default(),
            len: 0,
            reserved: 0,
            json: [0; REPORT_BYTES],
        }
    }
}

impl ReportMsg {
    /// Fills with a JSON text.
    pub fn set(&mut self, json: &str) -> Result<(), MsgError> {
        check("report bytes", json.len(), REPORT_BYTES)?;
        self.len = json.len() as u32;
        self.json[..json.len()].copy_from_slice(json.as_bytes());
        Ok(())
    }

    /// The JSON text (or one part of a long one, see [`report_parts`]).
    pub fn text(&self) -> String {
        String::from_utf8_lossy(&self.json[..(self.len as usize).min(REPORT_BYTES)]).into_owned()
    }
}

/// Prefix of one part of a report longer than [`REPORT_BYTES`]: `#part I/N` and a newline,
/// then the part's bytes. JSON never starts with `#`.
const PART_PREFIX: &str = "#part ";

/// Bytes of report text carried in one part (room left for the prefix).
pub const REPORT_PART_BYTES: usize = REPORT_BYTES - 64;

/// The texts to publish, one [`ReportMsg`] each, for a report `json`: the text itself when it
/// fits one message, else parts of at most [`REPORT_PART_BYTES`] bytes (cut at character
/// boundaries), each prefixed with `#part I/N` (1-based). [`ReportAssembler`] joins them. A
/// supervisor's report lists every phase, and a long run has hundreds (10 000 ticks of a
/// generated soak mission: 167 kB).
pub fn report_parts(json: &str) -> Vec<String> {
    if json.len() <= REPORT_BYTES {
        return vec![json.to_string()];
    }
    let mut chunks: Vec<&str> = Vec::new();
    let mut rest = json;
    while !rest.is_empty() {
        let mut cut = rest.len().min(REPORT_PART_BYTES);
        while !rest.is_char_boundary(cut) {
            cut -= 1;
        }
        let (head, tail) = rest.split_at(cut);
        chunks.push(head);
        rest = tail;
    }
    let n = chunks.len();
    chunks
        .iter()
        .enumerate()
        .map(|(i, c)| format!("{PART_PREFIX}{}/{n}\n{c}", i + 1))
        .collect()
}

/// Joins the parts of long reports (see [`report_parts`]), per sender.
#[derive(Debug, Default)]
pub struct ReportAssembler {
    partial: std::collections::BTreeMap<String, Vec<Option<String>>>,
}

impl ReportAssembler {
    /// Takes one received report text from `sender` (its role). Returns the whole report once
    /// it is complete: at once for a text that is not a part, after the last part for one that
    /// is. A malformed part header is returned as is (so the JSON parse of the caller names it).
    pub fn push(&mut self, sender: &str, text: String) -> Option<String> {
        let Some(rest) = text.strip_prefix(PART_PREFIX) else {
            return Some(text);
        };
        let parsed = rest.split_once('\n').and_then(|(head, body)| {
            let (i, n) = head.split_once('/')?;
            let (i, n) = (i.parse::<usize>().ok()?, n.parse::<usize>().ok()?);
            (i >= 1 && i <= n).then_some((i, n, body))
        });
        let Some((i, n, body)) = parsed else {
            return Some(text);
        };
        let slots = self.partial.entry(sender.to_string()).or_default();
        if slots.len() != n {
            *slots = vec![None; n];
        }
        slots[i - 1] = Some(body.to_string());
        if slots.iter().all(Option::is_some) {
            let whole = slots.iter().flatten().map(String::as_str).collect();
            self.partial.remove(sender);
            Some(whole)
        } else {
            None
        }
    }
}

/// `plan` request: a query to the planner (supervisor -> planner).
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[repr(C)]
#[type_name("stem::PlanRequestMsg")]
pub struct PlanRequestMsg {
    /// Header.
    pub header: Header,
    /// Request number (the response carries it back).
    pub id: u64,
    /// Nd.
    pub nd: u32,
    /// 0: the first offline problem; 1: replanning with the fewest free drones.
    pub replan: u32,
    /// Leader target.
    pub target: [f64; 2],
    /// Current positions, leader first.
    pub current: [[f64; 2]; MAX_DRONES],
    /// Mapped obstacles carried (`on_unknown = "replan"`), at most [`MAX_MAPPED`].
    pub n_mapped: u32,
    /// Zero.
    pub reserved: u32,
    /// The mapped obstacles, `[cx, cy, a, b, angle]` each.
    pub mapped: [[f64; 5]; MAX_MAPPED],
}
message!(PlanRequestMsg, validate_plan_request);

fn validate_plan_request(m: &PlanRequestMsg, nd: usize) -> Result<(), String> {
    count_is("nd", m.nd, nd)?;
    if m.n_mapped as usize > MAX_MAPPED {
        return Err(format!(
            "n_mapped {} over capacity {MAX_MAPPED}",
            m.n_mapped
        ));
    }
    finite("target", &m.target)?;
    finite("current", m.current[..nd.min(MAX_DRONES)].iter().flatten())?;
    let mapped = &m.mapped[..m.n_mapped as usize];
    finite("mapped", mapped.iter().flatten())?;
    if mapped.iter().any(|r| r[2] <= 0.0 || r[3] <= 0.0) {
        return Err("mapped: a semi-axis that is not positive".into());
    }
    Ok(())
}

impl Default for PlanRequestMsg {
    fn default() -> Self {
        Self {
            header: Header::default(),
            id: 0,
            nd: 0,
            replan: 0,
            target: [0.0; 2],
            current: [[0.0; 2]; MAX_DRONES],
            n_mapped: 0,
            reserved: 0,
            mapped: [[0.0; 5]; MAX_MAPPED],
        }
    }
}

impl PlanRequestMsg {
    /// Fills from a request.
    pub fn set(&mut self, q: &PlanRequest) -> Result<(), MsgError> {
        check("drones", q.current.len(), MAX_DRONES)?;
        self.nd = q.current.len() as u32;
        self.replan = u32::from(q.replan);
        self.target = [q.target.x, q.target.y];
        for (i, p) in q.current.iter().enumerate() {
            self.current[i] = [p.x, p.y];
        }
        check("mapped obstacles", q.mapped.len(), MAX_MAPPED)?;
        self.n_mapped = q.mapped.len() as u32;
        for (i, r) in q.mapped.iter().enumerate() {
            self.mapped[i] = *r;
        }
        Ok(())
    }

    /// The request.
    pub fn request(&self) -> PlanRequest {
        PlanRequest {
            current: self.current[..(self.nd as usize).min(MAX_DRONES)]
                .iter()
                .map(|a| v2(*a))
                .collect(),
            target: v2(self.target),
            replan: self.replan != 0,
            mapped: self.mapped[..(self.n_mapped as usize).min(MAX_MAPPED)].to_vec(),
        }
    }
}

/// `plan` response: the planner's answer (planner -> supervisor).
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[repr(C)]
#[type_name("stem::PlanResponseMsg")]
pub struct PlanResponseMsg {
    /// Header.
    pub header: Header,
    /// The request number answered.
    pub id: u64,
    /// Nd.
    pub nd: u32,
    /// 1 when an admissible configuration with the leader on the target was found.
    pub solved: u32,
    /// Free drones NF of the solution.
    pub free: u32,
    /// Padding (zero).
    pub reserved: u32,
    /// C*, leader first.
    pub configuration: [[f64; 2]; MAX_DRONES],
    /// Why it failed.
    pub message: [u8; TEXT],
}
message!(PlanResponseMsg);

impl Default for PlanResponseMsg {
    fn default() -> Self {
        Self {
            header: Header::default(),
            id: 0,
            nd: 0,
            solved: 0,
            free: 0,
            reserved: 0,
            configuration: [[0.0; 2]; MAX_DRONES],
            message: [0; TEXT],
        }
    }
}

impl PlanResponseMsg {
    /// Fills from a response.
    pub fn set(&mut self, a: &PlanResponse) -> Result<(), MsgError> {
        check("drones", a.configuration.len(), MAX_DRONES)?;
        self.nd = a.configuration.len() as u32;
        self.solved = u32::from(a.solved);
        self.free = a.free as u32;
        for (i, p) in a.configuration.iter().enumerate() {
            self.configuration[i] = [p.x, p.y];
        }
        put_text(&mut self.message, &a.message);
        Ok(())
    }

    /// The response.
    pub fn response(&self) -> PlanResponse {
        PlanResponse {
            solved: self.solved != 0,
            configuration: self.configuration[..(self.nd as usize).min(MAX_DRONES)]
                .iter()
                .map(|a| v2(*a))
                .collect(),
            free: self.free as usize,
            message: get_text(&self.message),
        }
    }
}

/// Topic (service) names under a run prefix, and their buffer sizes.
pub mod topic {
    /// Plant state.
    pub const STATE: &str = "state";
    /// Free-space polygons.
    pub const POLYTOPES: &str = "polytopes";
    /// Supervisor directive.
    pub const DIRECTIVE: &str = "directive";
    /// MPC references.
    pub const REFERENCE: &str = "reference";
    /// Physics substeps.
    pub const PHYSICS: &str = "physics";
    /// End-of-run reports.
    pub const REPORT: &str = "report";
    /// Planner request-response.
    pub const PLAN: &str = "plan";
    /// The physics' clock (receive-side checks).
    pub const TICK: &str = "tick";

    /// Nodes a service admits (every service of a run).
    pub const MAX_NODES: usize = 64;
    /// Listeners an event service admits.
    pub const MAX_LISTENERS: usize = 64;
    /// Samples a subscriber may hold at once.
    pub const BORROWED_SAMPLES: usize = 2;
    /// Samples a publisher may loan at once.
    pub const LOANED_SAMPLES: usize = 2;

    /// The settings every process opens a topic's two services with (the publish-subscribe
    /// service `stem/<run>/<topic>` and the event service of the same name that carries its
    /// wake-ups). iceoryx2 refuses to open a service with settings it cannot meet, so a
    /// replacement stage in any language must use these numbers (the generated bindings carry
    /// them).
    #[derive(Debug, Clone, Copy, PartialEq, Eq)]
    pub struct Qos {
        /// Samples a subscriber's buffer holds.
        pub buffer: usize,
        /// Subscribers the topic admits.
        pub max_subscribers: usize,
        /// Samples kept for a subscriber that joins late.
        pub history: usize,
        /// Publishers the topic admits.
        pub max_publishers: usize,
        /// Keep-last: a full subscriber buffer loses its oldest sample rather than make the
        /// publisher wait. Off for the recorder's lossless topics (`physics`, `report`).
        pub safe_overflow: bool,
        /// Notifiers the event service admits.
        pub max_notifiers: usize,
    }

    /// The settings of `topic` (see [`Qos`]).
    pub fn qos(topic: &str) -> Qos {
        let (buffer, max_subscribers, history) = match topic {
            // The recorder reads every topic, the keep-last ones too (16 samples each). The
            // physics waits on its lossless `physics` topic once the recorder has 8 of them
            // unread, so in lockstep the recorder never falls so far behind that a keep-last
            // topic overwrites a sample it has not read (a loaded machine once lost a
            // directive that way, and with it a tick's phase in `ticks.jsonl`).
            PHYSICS => (8, 4, 0),
            REPORT => (16, 4, 0),
            // `state` keeps its last sample for a subscriber that joins late: a stage
            // restarted after a crash starts from the tick in progress.
            STATE => (16, 40, 1),
            // Every process reads the clock (17 LiDARs, five more roles, replacements).
            TICK => (16, 40, 1),
            _ => (16, 8, 0),
        };
        // Every stage reports at the end (17 LiDARs at most, and five more roles).
        let (max_publishers, max_notifiers) = if topic == REPORT { (32, 32) } else { (4, 16) };
        Qos {
            buffer,
            max_subscribers,
            history,
            max_publishers,
            safe_overflow: !(topic == PHYSICS || topic == REPORT),
            max_notifiers,
        }
    }

    /// The scan topic of a sensor (0 the GS).
    pub fn scan(sensor: usize) -> String {
        format!("scan/{sensor}")
    }

    /// The role name of a LiDAR sensor.
    pub fn lidar_role(sensor: usize) -> String {
        if sensor == 0 {
            "lidar-gs".into()
        } else {
            format!("lidar-{sensor}")
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Each receive-side content check refuses what it must and passes a good message.
    #[test]
    fn validate_refuses_a_wrong_nd_an_overfull_count_and_any_non_finite_number() {
        let mut s = StateMsg {
            nd: 3,
            ..StateMsg::default()
        };
        assert_eq!(s.validate(3), Ok(()));
        assert_eq!(s.validate(2), Err("nd 3, expected 2".into()));
        s.true_velocities[2][1] = f64::INFINITY;
        assert!(s.validate(3).is_err_and(|e| e.contains("not finite")));
        // Beyond Nd nothing is read.
        s.true_velocities[2][1] = 0.0;
        s.positions[5][0] = f64::NAN;
        assert_eq!(s.validate(3), Ok(()));

        let mut scan = ScanMsg {
            rays: 360,
            ..ScanMsg::default()
        };
        assert_eq!(scan.validate(3), Ok(()));
        scan.ranges[10] = f64::INFINITY; // no hit
        assert_eq!(scan.validate(3), Ok(()));
        scan.ranges[11] = -1.0;
        assert!(scan.validate(3).is_err());
        scan.rays = (MAX_RAYS + 1) as u32;
        assert_eq!(
            scan.validate(3),
            Err("rays 1441, expected 1 to 1440".into())
        );

        let mut p = PolytopesMsg {
            count: 3,
            ..PolytopesMsg::default()
        };
        assert_eq!(p.validate(3), Ok(()));
        p.vertex_counts[1] = (MAX_VERTICES + 1) as u32;
        assert!(p.validate(3).is_err_and(|e| e.contains("polygon 1")));
        p.vertex_counts[1] = 4;
        p.vertices[1][3][0] = f64::NAN;
        assert!(p.validate(3).is_err());
        p.count = 8;
        assert_eq!(p.validate(3), Err("polygons 8, expected 3".into()));

        let mut d = DirectiveMsg {
            nd: 3,
            ..DirectiveMsg::default()
        };
        assert_eq!(d.validate(3), Ok(()));
        d.targets[0][0] = f64::NAN; // unread without targets
        assert_eq!(d.validate(3), Ok(()));
        d.has_targets = 1;
        assert!(d.validate(3).is_err());

        let mut r = ReferenceMsg {
            nd: 3,
            steps: 2,
            ..ReferenceMsg::default()
        };
        assert_eq!(r.validate(3), Ok(()));
        r.states[2][1][3] = f64::NAN;
        assert!(r.validate(3).is_err());
        r.states[2][1][3] = 0.0;
        r.steps = (MAX_HORIZON + 1) as u32;
        assert!(r.validate(3).is_err_and(|e| e.contains("plan steps")));
    }

    /// A report of 167 kB (a soak run's phases) crosses in parts and is joined per sender,
    /// whatever the parts of another sender in between; a short one crosses whole.
    #[test]
    fn a_long_report_crosses_in_parts() {
        let long: String = format!(
            "{{\"role\":\"supervisor\",\"phases\":[{}]}}",
            vec!["{\"note\":\"\u{e9}t\u{e9}\"}"; 12_000].join(",")
        );
        assert!(long.len() > 2 * REPORT_BYTES);
        let parts = report_parts(&long);
        assert!(parts.len() >= 3, "{}", parts.len());
        for p in &parts {
            let mut m = ReportMsg::default();
            m.set(p).expect("a part fits one message");
        }
        let mut asm = ReportAssembler::default();
        let short = "{\"role\":\"mpc\"}".to_string();
        assert_eq!(report_parts(&short), vec![short.clone()]);
        let mut whole = None;
        for (k, p) in parts.iter().enumerate() {
            assert_eq!(asm.push("mpc", short.clone()), Some(short.clone()));
            let got = asm.push("supervisor", p.clone());
            if k + 1 < parts.len() {
                assert_eq!(got, None);
            } else {
                whole = got;
            }
        }
        assert_eq!(whole.as_deref(), Some(long.as_str()));
        // A broken part header passes through as is.
        assert_eq!(
            asm.push("x", "#part 3/2\n{}".into()).as_deref(),
            Some("#part 3/2\n{}")
        );
    }

    #[test]
    fn text_roundtrip_and_cut_at_char_boundary() {
        let mut f = [0u8; 8];
        put_text(&mut f, "d1t1-d2t2");
        assert_eq!(get_text(&f), "d1t1-d2t");
        put_text(&mut f, "aé€");
        assert_eq!(get_text(&f), "aé€");
        put_text(&mut f, "ééééé");
        assert_eq!(get_text(&f), "éééé");
    }

    #[test]
    fn state_roundtrip_is_exact() {
        let states = vec![
            DroneState {
                p: Vec2::new(0.1, -3.0 / 7.0),
                v: Vec2::new(1e-300, 2.5),
            };
            3
        ];
        let mut m = StateMsg::default();
        m.set(&states).expect("fits");
        assert_eq!(m.states(), states);
        assert!(
            m.set(&vec![DroneState::at_rest(Vec2::zeros()); 17])
                .is_err()
        );
    }

    #[test]
    fn outcome_codes_roundtrip() {
        for o in OUTCOMES {
            assert_eq!(outcome_of(outcome_code(Some(o))), Some(o));
        }
        assert_eq!(outcome_of(outcome_code(None)), None);
        assert_eq!(outcome_of(99), None);
    }

    #[test]
    fn polygons_roundtrip_is_exact() {
        let p = ConvexPolygon::from_ccw(vec![
            Vec2::new(0.0, 0.0),
            Vec2::new(1.0 / 3.0, 0.0),
            Vec2::new(0.2, 0.7),
        ]);
        let mut m = PolytopesMsg::default();
        m.set(&[p.clone(), p.clone()]).expect("fits");
        assert_eq!(m.polygons(), vec![p.clone(), p.clone()]);
        // The LP ellipses cross bit for bit, and a polygon without one has none.
        let e = [1.0 / 3.0, -2.5e-7, 4.0 / 7.0, 0.1, -1.2];
        m.set_ellipse(0, Some(e));
        assert_eq!(m.ellipses(), vec![Some(e), None]);
        assert_eq!(m.validate(2), Ok(()));
        m.set_ellipse(0, None);
        assert_eq!(m.ellipses(), vec![None, None]);
        assert_eq!(m.ellipses[0], [0.0; 5]);
        m.set_ellipse(1, Some([0.0, f64::NAN, 1.0, 1.0, 0.0]));
        assert!(m.validate(2).is_err_and(|e| e.contains("ellipse")));
        // `set` clears the ellipses of the previous polygons.
        m.set(&[p]).expect("fits");
        assert_eq!(m.ellipses(), vec![None]);
        assert_eq!(m.validate(1), Ok(()));
    }
}

macro_rules! layout_of {
    ($out:ident, $t:ty, $name:literal, [$($f:ident : $desc:literal),* $(,)?]) => {{
        let v = <$t>::default();
        $out.push(MsgLayout {
            name: $name,
            size: std::mem::size_of::<$t>(),
            align: std::mem::align_of::<$t>(),
            fields: vec![$(FieldLayout {
                name: stringify!($f),
                offset: std::mem::offset_of!($t, $f),
                size: std::mem::size_of_val(&v.$f),
                desc: $desc,
            }),*],
        });
    }};
}

/// The byte layout of one message type (`#[repr(C)]`), from the compiler.
#[derive(Clone, Debug)]
pub struct MsgLayout {
    /// Rust name, `stem::StateMsg`.
    pub name: &'static str,
    /// Bytes.
    pub size: usize,
    /// Alignment, bytes.
    pub align: usize,
    /// Fields in order.
    pub fields: Vec<FieldLayout>,
}

/// One field of a [`MsgLayout`].
#[derive(Clone, Debug)]
pub struct FieldLayout {
    /// Field name.
    pub name: &'static str,
    /// Byte offset.
    pub offset: usize,
    /// Bytes.
    pub size: usize,
    /// Type and meaning: the element type (`u8`, `u32`, `i32`, `u64`, `f64` or `Header`) and
    /// its dimensions (`f64[16][2]`), then words.
    pub desc: &'static str,
}

impl FieldLayout {
    /// The element type and the dimensions of the field, from the start of its description.
    pub fn shape(&self) -> (&'static str, Vec<usize>) {
        let token = self.desc.split([' ', ',']).next().unwrap_or_default();
        let (base, rest) = token.split_once('[').map_or((token, ""), |(b, r)| (b, r));
        let dims = rest
            .split(['[', ']'])
            .filter(|d| !d.is_empty())
            .filter_map(|d| d.parse().ok())
            .collect();
        (base, dims)
    }
}

/// Every message's layout (the contract of a replacement stage in another language).
pub fn layouts() -> Vec<MsgLayout> {
    let mut s = Vec::new();
    layout_of!(s, Header, "stem::Header", [
        tick: "u64", t: "f64", stamp_ns: "u64", compute_ns: "u64", role: "u8[16], UTF-8, zero padded",
    ]);
    layout_of!(s, StateMsg, "stem::StateMsg", [
        header: "Header", nd: "u32", flags: "u32 (bit 0 done, bit 1 aborted, bit 2 previous tick held)",
        positions: "f64[16][2] (estimate)", velocities: "f64[16][2] (estimate)",
        true_positions: "f64[16][2] (simulation truth)",
        true_velocities: "f64[16][2] (simulation truth)",
    ]);
    layout_of!(s, ScanMsg, "stem::ScanMsg", [
        header: "Header", sensor: "u32 (0 GS, i drone i)", rays: "u32", origin: "f64[2]",
        range_max: "f64", ranges: "f64[1440]",
    ]);
    layout_of!(s, PolytopesMsg, "stem::PolytopesMsg", [
        header: "Header", count: "u32", reserved: "u32", vertex_counts: "u32[16]",
        halfspace_counts: "u32[16]", pair_flags: "u32[16] (1 blocked, 2 reduced, 4 reading violation)",
        insets: "f64[16] (m, depth the drones keep inside a reduced pair's polygon)", vertices: "f64[16][64][2]", halfspaces: "f64[16][64][3] (nx, ny, b)",
        has_ellipse: "u32[16] (1 when ellipses[j] holds polygon j's LP ellipse)",
        ellipses: "f64[16][5] (LP ellipse cx, cy, a, b, angle; zero without one)",
    ]);
    layout_of!(s, DirectiveMsg, "stem::DirectiveMsg", [
        header: "Header", nd: "u32", has_targets: "u32", outcome: "i32 (-1 running, 0..4)",
        reserved: "u32", planner_ns: "u64", planner_called: "u32", reserved2: "u32",
        goals: "f64[16][2]", targets: "f64[16][2]", phase: "u8[32]", strategy: "u8[128]",
        n_mapped: "u32", reserved3: "u32", mapped: "f64[48][5]",
    ]);
    layout_of!(s, ReferenceMsg, "stem::ReferenceMsg", [
        header: "Header", nd: "u32", outcome: "u32 (0 solved, 1 last feasible set, 2 tail, 3 hold)",
        steps: "u32", reserved: "u32", stats: "u64[4] (fallback, infeasible, tail, filtered tail ticks)",
        references: "f64[16][2]", inputs: "f64[32][16][2]", states: "f64[33][16][4]",
    ]);
    layout_of!(s, TickMsg, "stem::TickMsg", [header: "Header"]);
    layout_of!(s, PhysicsMsg, "stem::PhysicsMsg", [
        header: "Header", nd: "u32", substeps: "u32", chunk: "u32", last: "u32",
        collisions: "u64", missed: "u32", reserved: "u32", initial: "u32",
        tether_count: "u32", applied: "f64[16][2]", times: "f64[128]",
        states: "f64[128][16][4]", tethers: "f64[128][16][6]", masses: "f64[128][16]",
    ]);
    layout_of!(s, ReportMsg, "stem::ReportMsg", [
        header: "Header", len: "u32", reserved: "u32", json: "u8[65536], UTF-8 JSON",
    ]);
    layout_of!(s, PlanRequestMsg, "stem::PlanRequestMsg", [
        header: "Header", id: "u64", nd: "u32", replan: "u32", target: "f64[2]",
        current: "f64[16][2]", n_mapped: "u32", reserved: "u32", mapped: "f64[48][5]",
    ]);
    layout_of!(s, PlanResponseMsg, "stem::PlanResponseMsg", [
        header: "Header", id: "u64", nd: "u32", solved: "u32", free: "u32", reserved: "u32",
        configuration: "f64[16][2]", message: "u8[128]",
    ]);
    s
}

/// The byte layout of every message, as a Markdown section (the table in `docs/graph.md` is
/// this text; a test keeps the two equal).
pub fn layout() -> String {
    let mut out = String::new();
    for m in layouts() {
        out.push_str(&format!(
            "\n### `{}` ({} bytes, align {})\n\n| offset | bytes | field | type |\n| ---: | ---: | --- | --- |\n",
            m.name, m.size, m.align
        ));
        for f in &m.fields {
            out.push_str(&format!(
                "| {} | {} | `{}` | {} |\n",
                f.offset, f.size, f.name, f.desc
            ));
        }
    }
    out
}

#[cfg(test)]
mod layout_tests {
    #[test]
    fn docs_graph_md_holds_the_current_layout() {
        let doc =
            std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/../../docs/graph.md"))
                .expect("docs/graph.md");
        let table = super::layout();
        assert!(
            doc.contains(&table),
            "docs/graph.md is out of date; its layout section must be:\n{table}"
        );
    }
}
