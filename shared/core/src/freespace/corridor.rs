//! `[freespace] method = "corridor"`: a simple free-space estimator to compare the thesis's
//! with (ours, not in the thesis).
//!
//! For each pair it builds the largest rectangle along the tether it can grow clear of the
//! merged readings (the same merge and the same clearance rules as the thesis's method: every
//! reading a disc of `drone_radius`, the full clearance when the tether has it, a reduced one
//! when it has less, blocked below `drone_radius`):
//!
//! 1. the rectangle starts as the tether segment (in the tether frame: x along the tether,
//!    origin at its midpoint);
//! 2. its four sides (+y, -y, +x, -x) move outwards in turn by at most `epsilon` each, never
//!    past the exact limit at which a reading would come nearer than the clearance, nor past
//!    `expansion_limit` from the midpoint, in passes until no side moves;
//! 3. with the `d_emergency` shrink asked for, each side moves back in by `d_emergency`, or by
//!    half its room to the pair when that is less (as the thesis's shrink is limited);
//! 4. the exact check measures the result against every merged reading.
//!
//! No LP, so no ellipse. The polygon has four vertices whatever `Np`: the MPC's programs are
//! smaller, and the room along the tether's diagonals is lost.

use super::{
    Estimator, Frame, FreeSpaceParams, MergedReading, PairPolygon, PolygonFlags, REDUCED_ROOM,
    growth_cap, merge_scans, pair_input, polygon_distance,
};
use crate::Vec2;
use crate::geometry::ConvexPolygon;
use crate::lidar::Scan;

/// Margin, m, a side keeps inside its exact limit, for rounding.
const LIMIT_MARGIN: f64 = 1e-9;

/// Half-width, m, of the needle a blocked pair's polygon is (for the plots; never used as safe).
const BLOCKED_WIDTH: f64 = 1e-3;

/// m, the least move of a side that counts (a side this near its limit stays).
const MIN_MOVE: f64 = 1e-6;

/// Passes of the growth at most (a guard: each pass moves some side by `epsilon`, and a side
/// moves at most `2 expansion_limit`).
const MAX_PASSES: usize = 100_000;

/// The corridor estimator: a plain struct with the [`Estimator`] step.
#[derive(Clone, Debug)]
pub struct Corridor {
    params: FreeSpaceParams,
    merged: Vec<MergedReading>,
    local: Vec<Vec2>,
}

/// An axis-aligned rectangle of the tether frame.
#[derive(Clone, Copy, Debug, PartialEq)]
struct Rect {
    x0: f64,
    x1: f64,
    y0: f64,
    y1: f64,
}

impl Rect {
    /// The coordinate of a side: across the tether (`y1` for `dir` > 0, `y0` otherwise) or
    /// along it (`x1`, `x0`).
    fn side(&self, across: bool, dir: f64) -> f64 {
        match (across, dir > 0.0) {
            (true, true) => self.y1,
            (true, false) => self.y0,
            (false, true) => self.x1,
            (false, false) => self.x0,
        }
    }

    /// Moves that side outwards by `by`.
    fn push_side(&mut self, across: bool, dir: f64, by: f64) {
        match (across, dir > 0.0) {
            (true, true) => self.y1 += by,
            (true, false) => self.y0 -= by,
            (false, true) => self.x1 += by,
            (false, false) => self.x0 -= by,
        }
    }

    /// Distance from `p` to the rectangle (0 inside).
    fn distance(&self, p: Vec2) -> f64 {
        let dx = (self.x0 - p.x).max(p.x - self.x1).max(0.0);
        let dy = (self.y0 - p.y).max(p.y - self.y1).max(0.0);
        dx.hypot(dy)
    }
}

/// How far the side at `at` may move outwards (`dir` = +1 or -1 along the side's normal axis)
/// before a reading comes nearer than `r`: the readings given as (coordinate along the normal
/// axis, distance along the side's own axis outside the side's extent).
fn side_limit(at: f64, dir: f64, r: f64, readings: impl Iterator<Item = (f64, f64)>) -> f64 {
    let mut limit = f64::INFINITY;
    for (n, off) in readings {
        // A reading behind the side concerns the opposite side (or, for a valid rectangle,
        // lies at least `r` beside it).
        let ahead = (n - at) * dir;
        if off < r && ahead >= 0.0 {
            limit = limit.min(ahead - (r * r - off * off).sqrt());
        }
    }
    (limit - LIMIT_MARGIN).max(0.0)
}

/// Distance outside `[lo, hi]` of `v` (0 inside).
fn outside(v: f64, lo: f64, hi: f64) -> f64 {
    (lo - v).max(v - hi).max(0.0)
}

impl Corridor {
    /// The estimator for a scenario (the thesis's parameters: [`FreeSpaceParams::for_scenario`]).
    pub fn for_scenario(s: &crate::scenario::Scenario) -> Self {
        Self::with_params(FreeSpaceParams::for_scenario(s))
    }

    /// The estimator for explicit parameters.
    pub fn with_params(params: FreeSpaceParams) -> Self {
        Self {
            params,
            merged: Vec::new(),
            local: Vec::new(),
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
        let params = &self.params;
        let mut flags = PolygonFlags::default();
        let (frame, half, degenerate) = Frame::of_pair(a, b);
        flags.degenerate_pair = degenerate;
        let (la, lb) = (frame.to_local(a), frame.to_local(b));
        let pair = Rect {
            x0: la.x.min(lb.x),
            x1: la.x.max(lb.x),
            y0: la.y.min(lb.y),
            y1: la.y.max(lb.y),
        };
        merge_scans(scan_a, scan_b, &mut self.merged);
        flags.all_max_range = !self.merged.iter().any(|m| m.hit);
        self.local.clear();
        self.local
            .extend(self.merged.iter().map(|m| frame.to_local(m.point)));

        // The clearance, as the thesis's method decides it.
        let full = params.clearance();
        let physical = params.physical_clearance();
        let have = self
            .local
            .iter()
            .fold(f64::INFINITY, |m, &p| m.min(pair.distance(p)));
        let r = if have >= full {
            full
        } else if have > physical {
            flags.reduced = true;
            (have - REDUCED_ROOM).max(physical)
        } else {
            flags.blocked = true;
            physical
        };

        let rect = if flags.blocked {
            Rect {
                x0: pair.x0 - BLOCKED_WIDTH,
                x1: pair.x1 + BLOCKED_WIDTH,
                y0: pair.y0 - BLOCKED_WIDTH,
                y1: pair.y1 + BLOCKED_WIDTH,
            }
        } else {
            let cap = growth_cap(params, half, 0.0);
            // A reading beyond `cap + r` of the midpoint along either axis is farther than `r`
            // from every rectangle the growth tries.
            let reach = cap + r;
            self.local
                .retain(|p| p.x.abs() < reach && p.y.abs() < reach);
            let mut rect = grow(pair, &self.local, r, params.epsilon, cap);
            if shrink && params.d_emergency.is_finite() && params.d_emergency > 0.0 {
                flags.shrunk = true;
                flags.shrink_limited = shrink_rect(&mut rect, &pair, params.d_emergency);
            }
            rect
        };

        let corners = [
            Vec2::new(rect.x0, rect.y0),
            Vec2::new(rect.x1, rect.y0),
            Vec2::new(rect.x1, rect.y1),
            Vec2::new(rect.x0, rect.y1),
        ];
        let polygon = ConvexPolygon::from_ccw(corners.iter().map(|&q| frame.to_world(q)).collect());
        if !(polygon.contains(a, 1e-9) && polygon.contains(b, 1e-9)) {
            flags.blocked = true;
        }
        // The exact check against every merged reading.
        let reading_clearance = self.merged.iter().fold(f64::INFINITY, |m, q| {
            m.min(polygon_distance(&polygon, q.point, r))
        });
        if reading_clearance < r * (1.0 - 1e-6) - 1e-9 && !flags.blocked {
            flags.reading_violation = true;
        }
        let area = polygon.area();
        PairPolygon {
            polygon,
            ellipse: None,
            flags,
            area,
            clearance: r,
            reading_clearance,
        }
    }
}

/// Step 2: the sides move out in turn by at most `eps` (at once to their limits when `eps` is
/// not positive), within `cap` of the midpoint, until none moves.
fn grow(start: Rect, pts: &[Vec2], r: f64, eps: f64, cap: f64) -> Rect {
    let mut rect = start;
    let step = if eps.is_finite() && eps > 0.0 {
        eps
    } else {
        f64::INFINITY
    };
    for _ in 0..MAX_PASSES {
        let mut moved = false;
        // +y, -y (the readings beside the x extent), then +x, -x (beside the y extent).
        for (across, dir) in [(true, 1.0), (true, -1.0), (false, 1.0), (false, -1.0)] {
            let at = rect.side(across, dir);
            let room = (cap - at * dir).max(0.0);
            let lim = side_limit(
                at,
                dir,
                r,
                pts.iter().map(|p| {
                    if across {
                        (p.y, outside(p.x, rect.x0, rect.x1))
                    } else {
                        (p.x, outside(p.y, rect.y0, rect.y1))
                    }
                }),
            );
            let mv = lim.min(room).min(step);
            if mv >= MIN_MOVE {
                moved = true;
                rect.push_side(across, dir, mv);
            }
        }
        if !moved {
            break;
        }
    }
    rect
}

/// Step 3: every side back in by `d`, or by half its room to the pair when that is less. True
/// when some side moved less than `d`.
fn shrink_rect(rect: &mut Rect, pair: &Rect, d: f64) -> bool {
    let mut limited = false;
    let mut back = |room: f64| {
        let m = d.min(0.5 * room.max(0.0));
        limited |= m < d;
        m
    };
    rect.y1 -= back(rect.y1 - pair.y1);
    rect.y0 += back(pair.y0 - rect.y0);
    rect.x1 -= back(rect.x1 - pair.x1);
    rect.x0 += back(pair.x0 - rect.x0);
    limited
}

impl Estimator for Corridor {
    fn params(&self) -> &FreeSpaceParams {
        &self.params
    }

    fn compute(
        &mut self,
        positions: &[Vec2],
        ground_station: Vec2,
        drone_scans: &[Scan],
        gs_scan: Option<&Scan>,
        shrink: &[bool],
    ) -> Vec<PairPolygon> {
        (0..positions.len())
            .map(|j| {
                let p = pair_input(j, positions, ground_station, drone_scans, gs_scan);
                let s = shrink.get(j).copied().unwrap_or(true);
                self.compute_pair(p.a, p.b, p.scan_a, p.scan_b, s)
            })
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::scenario::{LidarParams, Params};

    fn params() -> FreeSpaceParams {
        FreeSpaceParams::new(&Params::default(), &LidarParams::default())
    }

    /// Between two walls the rectangle reaches each wall up to the clearance, and along the
    /// corridor it stops at the expansion limit.
    #[test]
    fn a_corridor_between_two_walls_fills_it_to_the_clearance() {
        let p = params();
        let r = p.clearance();
        // Readings on y = 2 and y = -1.5, x from -20 to 20.
        let mut pts = Vec::new();
        for i in -200..=200 {
            let x = i as f64 * 0.1;
            pts.push(Vec2::new(x, 2.0));
            pts.push(Vec2::new(x, -1.5));
        }
        let pair = Rect {
            x0: -1.0,
            x1: 1.0,
            y0: 0.0,
            y1: 0.0,
        };
        let rect = grow(pair, &pts, r, p.epsilon, 8.0);
        assert!((rect.y1 - (2.0 - r)).abs() < 1e-6, "{rect:?}");
        assert!((rect.y0 - (-1.5 + r)).abs() < 1e-6, "{rect:?}");
        assert!((rect.x1 - 8.0).abs() < 1e-9 && (rect.x0 + 8.0).abs() < 1e-9);
        assert!(pts.iter().all(|&q| rect.distance(q) >= r - 1e-9));
    }

    /// The shrink keeps the pair inside and moves each side by `d_emergency` or half its room.
    #[test]
    fn the_shrink_keeps_half_the_room_when_it_is_short() {
        let pair = Rect {
            x0: -1.0,
            x1: 1.0,
            y0: 0.0,
            y1: 0.0,
        };
        let mut rect = Rect {
            x0: -3.0,
            x1: 1.4,
            y0: -2.0,
            y1: 0.6,
        };
        assert!(shrink_rect(&mut rect, &pair, 0.5));
        assert_eq!(
            rect,
            Rect {
                x0: -2.5,
                x1: 1.2,
                y0: -1.5,
                y1: 0.3
            }
        );
        let mut wide = Rect {
            x0: -3.0,
            x1: 3.0,
            y0: -2.0,
            y1: 2.0,
        };
        assert!(!shrink_rect(&mut wide, &pair, 0.5));
    }
}
