//! The ellipse LP (3.16-3.26): the exact two-variable solver and Clarabel's, for comparison.

use super::*;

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

pub(super) fn lp_exact(
    local: &[Vec2],
    half_length: f64,
    q: f64,
    k_min: f64,
    scratch: &mut LpScratch,
) -> Option<LpSolution> {
    lp_exact_with(local, half_length, q, k_min, scratch, true)
}

/// [`lp_exact`], with the dominance filter ([`walk_undominated`]) or without it (the
/// reference the tests compare it with).
pub(super) fn lp_exact_with(
    local: &[Vec2],
    half_length: f64,
    q: f64,
    k_min: f64,
    scratch: &mut LpScratch,
    dominance: bool,
) -> Option<LpSolution> {
    let (lo, hi) = lp_lines(local, half_length, q, k_min, &mut scratch.lines)?;
    if dominance
        && scratch.lines.len() >= FILTER_LINES
        && let Some(sol) = walk_undominated(local, scratch, lo, hi)
    {
        return Some(sol);
    }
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
pub(super) fn lp_lines(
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

/// [`lp_exact`] without the pruning, the dominance filter or the start near the optimum: the
/// thesis's walk from the smallest feasible `k1` over every line, the reference the tests
/// compare the stage with.
pub(super) fn lp_exact_unpruned(
    local: &[Vec2],
    half_length: f64,
    q: f64,
    k_min: f64,
) -> Option<LpSolution> {
    let mut lines = Vec::new();
    let (lo, hi) = lp_lines(local, half_length, q, k_min, &mut lines)?;
    Some(walk(&lines, lo, hi))
}

/// From this many lines on, [`lp_exact`] first drops the lines that can never be active
/// ([`walk_pruned`]); below it the walk is cheap anyway.
pub(super) const PRUNE_LINES: usize = 1024;

/// From this many lines on, [`lp_exact`] first drops the dominated ones
/// ([`walk_undominated`]).
pub(super) const FILTER_LINES: usize = 128;

/// How much wider the margin at a line's own breakpoints is in [`walk_pruned`].
pub(super) const OWN_MARGIN: f64 = 1e3;

/// Relative margin of the dominance filter of [`walk_undominated`].
pub(super) const DOMINANCE: f64 = 1e-4;

/// From this many undominated lines on, [`walk_undominated`] prunes them before the walk
/// (measured on the seeded set: about 400 lines remain of a 1440-beam pair, 100 of a 360-beam
/// one, and the walk's ~100 breakpoints each pass over all of them).
const PRUNE_UNDOMINATED: usize = 64;

/// Largest terms `|c| + |m| hi` of a line (1/m^2) that [`walk_undominated`] works with: a
/// rounding error of them (2e-8) stays far below the margin of a dominated line (`DOMINANCE
/// c`, at least 1e-6 for readings within 10 m). Lines of larger terms come from readings
/// within about a millimetre of the tether's axis line.
pub(super) const TAME_TERMS: f64 = 1e8;

/// Bins of `|x|` in [`walk_undominated`].
const DOMINANCE_BINS: usize = 256;

/// Reused buffers of [`lp_exact`].
#[derive(Clone, Debug, Default)]
pub(super) struct LpScratch {
    /// Every lower bound `k2 >= c + m k1`, in reading order.
    pub(super) lines: Vec<(f64, f64)>,
    /// The lines no other reading dominates ([`walk_undominated`]), in reading order.
    pub(super) undominated: Vec<(f64, f64)>,
    /// Smallest `y^2` per bin of `|x|`, then its prefix minimum ([`walk_undominated`]).
    bins: Vec<f64>,
    /// `|x|` and `y^2` of the readings of the lines ([`walk_undominated`]).
    xy: Vec<(f64, f64)>,
    /// The buffers of [`prune_walk`].
    pub(super) prune: Prune,
}

/// Reused buffers of [`prune_walk`].
#[derive(Clone, Debug, Default)]
pub(super) struct Prune {
    /// The lines sorted by slope, then reading order: the slope's key of total order
    /// ([`total_key`]), the index in `lines`.
    pub(super) order: Vec<(i64, u32)>,
    /// The upper envelope, by increasing slope.
    pub(super) env: Vec<(f64, f64)>,
    /// The lines [`walk_pruned`] keeps, by slope and of equal slopes in reading order.
    pub(super) kept: Vec<(f64, f64)>,
    /// The envelope's breakpoints: position, value, largest terms.
    pub(super) bps: Vec<(f64, f64, f64)>,
    /// Breakpoint indices by decreasing terms.
    pub(super) by_terms: Vec<u32>,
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
pub(super) fn walk_pruned(s: &mut LpScratch, lo: f64, hi: f64) -> Option<LpSolution> {
    prune_walk(&s.lines, &mut s.prune, lo, hi)
}

/// [`walk_pruned`] on any set of lines: the walk on the lines of `lines` that can matter,
/// checked at both ends against every line of `lines`.
pub(super) fn prune_walk(
    lines: &[(f64, f64)],
    p: &mut Prune,
    lo: f64,
    hi: f64,
) -> Option<LpSolution> {
    let Prune {
        order,
        env,
        kept,
        bps,
        by_terms,
    } = p;
    // The lines sorted by slope, and of equal slopes in reading order (so that the walk on the
    // kept lines in this order breaks its ties as the walk in reading order does:
    // [`walk_sorted`]).
    order.clear();
    order.extend(
        lines
            .iter()
            .zip(0u32..)
            .map(|(&(_, m), i)| (total_key(m), i)),
    );
    order.sort_unstable();
    // Upper envelope (max) of the lines: increasing slope; of equal slopes the highest, the
    // last by slope then intercept in total order (equal lines are interchangeable: the
    // envelope is the same).
    env.clear();
    let cross = |a: (f64, f64), b: (f64, f64)| (a.0 - b.0) / (b.1 - a.1);
    let line = |&(_, i): &(i64, u32)| lines[i as usize];
    let mut n = 0;
    while n < order.len() {
        let mut l = line(&order[n]);
        n += 1;
        while n < order.len() && line(&order[n]).1 == l.1 {
            let o = line(&order[n]);
            if o.1.total_cmp(&l.1).then(o.0.total_cmp(&l.0)).is_gt() {
                l = o;
            }
            n += 1;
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
    // The lines come by increasing slope, so the first envelope line at least as steep only
    // moves forward (unless a slope is NaN: then the search of each line's).
    let any_nan = env.iter().any(|e| e.1.is_nan());
    let mut t_next = 0;
    for o in order.iter() {
        let l = line(o);
        // `envelope - l` is convex: its minimum is at the breakpoint where the envelope's
        // slope passes l's (the first envelope line at least as steep is env[t]).
        let t = if any_nan || l.1.is_nan() {
            env.partition_point(|e| e.1 < l.1)
        } else {
            while t_next < h && env[t_next].1 < l.1 {
                t_next += 1;
            }
            t_next
        };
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
    let k0 = start_near_optimum(kept, env, bps, lo, f64::NEG_INFINITY, hi);
    let sol = if k0 == lo {
        walk_resuming(kept, env, bps, lo, hi)
    } else {
        walk_sorted(kept, k0, hi, |_, _| None)
    };
    checked(sol, lines, kept, lo)
}

/// Whether the envelope's breakpoint `b` (position, value, largest terms) is a cancellation:
/// terms above 1e6 times the value, or not comparable ([`start_near_optimum`]).
fn cancels(b: &(f64, f64, f64)) -> bool {
    b.2.partial_cmp(&(1e6 * b.1.abs()))
        .is_none_or(|o| o == std::cmp::Ordering::Greater)
}

/// A key whose integer order is the total order of `x` ([`f64::total_cmp`]'s).
fn total_key(x: f64) -> i64 {
    let b = x.to_bits() as i64;
    b ^ ((((b >> 63) as u64) >> 1) as i64)
}

/// Where the walk of [`prune_walk`] may start instead of `lo`: inside a segment of the
/// envelope at or just before the one that ends at the optimum (the last line whose slope is
/// below -1), so that the walk takes a step or a few instead of one per breakpoint (issue 23:
/// about 100 at 1440 beams). At a point `k0` where one kept line is above every other by more
/// than 1e-9 of its terms (far beyond rounding) and steeper than -1, the walk from `lo` has
/// that line active (its active line is the maximum up to rounding) and the objective still
/// decreases, so the optimum lies to the right; from there the walk from `k0` takes the same
/// steps (each next breakpoint is the smallest intersection of the active line with a steeper
/// one, whatever point of the segment it starts from): the same bits. Also required: no
/// breakpoint left of `k0` is a cancellation (terms within 1e6 of the value: a reading almost
/// on the tether's axis makes a line of huge terms whose rounding can stop the walk from `lo`
/// early, measured on chain-4's tick 1), and a segment wider than 1e-6 of its ends. Mirror
/// images of the two drones' readings make near-duplicate lines that fail the gap test; then
/// the segments before are tried (up to 8), else `lo`.
///
/// [`walk_resuming`] asks again from a point `lo` the walk has reached on the envelope: then
/// only the breakpoints right of `after` (the walk's point) count for the cancellation.
fn start_near_optimum(
    kept: &[(f64, f64)],
    env: &[(f64, f64)],
    bps: &[(f64, f64, f64)],
    lo: f64,
    after: f64,
    hi: f64,
) -> f64 {
    let h = env.len();
    let t = env.partition_point(|e| 1.0 + e.1 < 0.0);
    if t == 0 || bps.len() + 1 != h || !hi.is_finite() {
        return lo;
    }
    for u in (1..=t).rev().take(8) {
        // The segment of env[u - 1].
        let left = if u >= 2 { bps[u - 2].0 } else { lo };
        let right = if u - 1 < bps.len() { bps[u - 1].0 } else { hi };
        let width = right - left;
        if width.is_nan() || width <= 1e-6 * left.abs().max(right.abs()) {
            continue;
        }
        let k0 = 0.5 * (left + right);
        if !(k0 > lo && k0 < right) || bps.iter().any(|b| b.0 > after && b.0 <= k0 && cancels(b)) {
            continue;
        }
        let (mut best, mut second, mut line) = (f64::NEG_INFINITY, f64::NEG_INFINITY, (0.0, 0.0));
        for &l in kept {
            let v = l.0 + l.1 * k0;
            if v > best {
                second = best;
                best = v;
                line = l;
            } else if v > second {
                second = v;
            }
        }
        let terms = line.0.abs() + (line.1 * k0).abs();
        if best - second > 1e-9 * terms && 1.0 + line.1 < 0.0 {
            return k0;
        }
    }
    lo
}

/// `sol`, the walk on `kept` (a subset of `lines`) from `lo`, if both ends of the walk agree
/// with every line of `lines`: the maximum at the final `k1` is `sol.k2`, and the maximum at
/// `lo` is the kept lines' one.
fn checked(
    sol: LpSolution,
    lines: &[(f64, f64)],
    kept: &[(f64, f64)],
    lo: f64,
) -> Option<LpSolution> {
    let max_at = |ls: &[(f64, f64)], x: f64| {
        ls.iter()
            .map(|&(c, m)| c + m * x)
            .fold(f64::NEG_INFINITY, f64::max)
    };
    // Both maxima over `lines` in one pass (the same folds, so the same values).
    let (at_k1, at_lo) = lines
        .iter()
        .fold((f64::NEG_INFINITY, f64::NEG_INFINITY), |(a, b), &(c, m)| {
            (a.max(c + m * sol.k1), b.max(c + m * lo))
        });
    (at_k1 == sol.k2 && at_lo == max_at(kept, lo)).then_some(sol)
}

/// [`walk_pruned`] on the lines of the readings that no other reading dominates, with bit for
/// bit the same answer, in `O(n)` before the pruning's sort (which then sorts only those).
///
/// Reading `p` dominates reading `q` when `|x_p| <= (1 - DOMINANCE) |x_q|` and
/// `y_p^2 <= (1 - DOMINANCE) y_q^2`: every ellipse `k1 x^2 + k2 y^2 < 1` (`k1, k2 >= 0`) that
/// holds `q` holds `p`, so `q`'s bound is implied by `p`'s. With the margin, `p`'s line lies
/// above `q`'s by at least `DOMINANCE c_p` wherever `q`'s line is positive, and `q`'s line is
/// below the `k_min` bound by at least a quarter of that, relative to its terms, elsewhere
/// (`c = 1/y^2`; the terms of both lines are at most `2 c_p` there): so `q`'s line is never
/// within rounding of the maximum, never the walk's active or next line. The dominating
/// readings are found per bin of `|x|` (the smallest `y^2` of every bin wholly below `q`'s
/// `(1 - DOMINANCE) |x_q|`), which misses some dominated readings but never calls one
/// dominated that is not. Used only when every line is tame ([`TAME_TERMS`]; `None`
/// otherwise, the caller prunes them all). The answer is checked at both ends of the walk
/// against every line (`None` on a mismatch).
pub(super) fn walk_undominated(
    local: &[Vec2],
    s: &mut LpScratch,
    lo: f64,
    hi: f64,
) -> Option<LpSolution> {
    let LpScratch {
        lines,
        undominated,
        bins,
        xy,
        prune,
    } = s;
    // Only where every line is tame: a reading almost on the tether's axis makes a line of
    // huge terms, whose rounding decides the walk's ties (measured: two readings of the same
    // intersection with such a line, to the last bit, and the steeper one taken). A line that
    // is not finite is not tame either: from here on every line is finite.
    let tame = |&(c, m): &(f64, f64)| c.abs() + (m * hi).abs() <= TAME_TERMS;
    if !lines.iter().all(tame) {
        return None;
    }
    // `|x|` and `y^2` of the readings of the lines, in the order of `lp_lines` (those with
    // y^2 > 0).
    xy.clear();
    xy.extend(local.iter().filter_map(|p| {
        let y2 = p.y * p.y;
        (y2 > 0.0).then_some((p.x.abs(), y2))
    }));
    let xmax = xy.iter().fold(0.0_f64, |m, &(ax, _)| m.max(ax));
    let scale = if xmax > 0.0 && xmax.is_finite() {
        DOMINANCE_BINS as f64 / xmax
    } else {
        0.0
    };
    let bin = |ax: f64| ((ax * scale) as usize).min(DOMINANCE_BINS);
    bins.clear();
    bins.resize(DOMINANCE_BINS + 2, f64::INFINITY);
    for &(ax, y2) in xy.iter() {
        let b = bin(ax) + 1;
        bins[b] = bins[b].min(y2);
    }
    // bins[b]: the smallest y^2 of every reading of a bin below b.
    for b in 1..bins.len() {
        bins[b] = bins[b].min(bins[b - 1]);
    }
    undominated.clear();
    let n_lines = lines.len() - 2;
    for (&(ax, y2), l) in xy.iter().zip(lines[..n_lines].iter()) {
        let dominated = bins[bin(ax * (1.0 - DOMINANCE))] <= y2 * (1.0 - DOMINANCE);
        if !dominated {
            undominated.push(*l);
        }
    }
    // The bounds k2 >= k_min and k2 >= q^2 k1.
    undominated.extend_from_slice(&lines[n_lines..]);
    let sol = if undominated.len() >= PRUNE_UNDOMINATED {
        prune_walk(undominated, prune, lo, hi)?
    } else {
        walk(undominated, lo, hi)
    };
    checked(sol, lines, undominated, lo)
}

/// The breakpoint walk of [`lp_exact`] on `lines` over `[lo, hi]`.
pub(super) fn walk(lines: &[(f64, f64)], lo: f64, hi: f64) -> LpSolution {
    walk_from(lines, lo, hi)
}

/// [`walk`] from `k0` in `[lo, hi]` instead of `lo` (see [`start_near_optimum`]) up to `hi`.
fn walk_from(lines: &[(f64, f64)], k0: f64, hi: f64) -> LpSolution {
    walk_steps(lines, k0, hi, |_| 0, |_, _| None)
}

/// [`walk_sorted`] from `lo` on the kept lines of [`prune_walk`] where no start near the optimum
/// was found there ([`start_near_optimum`]: mostly a cancellation left of it, from a reading
/// almost on the tether's axis, which the walk from `lo` must step through). Once the walk is
/// past every cancelling breakpoint, with the envelope's own line active (the same bits), it is
/// where a walk could start from `lo` without them: the start near the optimum is looked for
/// again (once) from there, and the walk goes on from it (measured at 16 drones and 1440 beams:
/// a walk from `lo` of about 60 steps of which one or two before the last cancellation).
fn walk_resuming(
    kept: &[(f64, f64)],
    env: &[(f64, f64)],
    bps: &[(f64, f64, f64)],
    lo: f64,
    hi: f64,
) -> LpSolution {
    if bps.len() + 1 != env.len() {
        return walk_sorted(kept, lo, hi, |_, _| None);
    }
    let last_cancel = bps
        .iter()
        .filter(|&b| cancels(b))
        .fold(f64::NEG_INFINITY, |m, b| m.max(b.0));
    let mut tried = false;
    let resume = |k: f64, active: (f64, f64)| {
        if tried || k.partial_cmp(&last_cancel) != Some(std::cmp::Ordering::Greater) {
            return None;
        }
        tried = true;
        // The envelope's line of the segment that holds k, bit for bit.
        let u = bps.partition_point(|b| b.0 <= k);
        let left = if u >= 1 { bps[u - 1].0 } else { lo };
        let right = bps.get(u).map_or(hi, |b| b.0);
        let e = env[u];
        if !(left <= k && k <= right)
            || e.0.to_bits() != active.0.to_bits()
            || e.1.to_bits() != active.1.to_bits()
        {
            return None;
        }
        let k0 = start_near_optimum(kept, env, bps, k, k, hi);
        (k0 > k).then_some(k0)
    };
    walk_sorted(kept, lo, hi, resume)
}

/// [`walk_from`] on lines sorted by slope (and of equal slopes in reading order): each step
/// looks only at the lines steeper than the active one, where the walk in reading order finds
/// its next line, and breaks its ties the same way (a tie of both the intersection and the
/// slope goes to the line first in reading order, a tie of the value and the slope likewise):
/// the same bits, in about half the passes' length. `resume` as in [`walk_steps`].
fn walk_sorted(
    lines: &[(f64, f64)],
    k0: f64,
    hi: f64,
    resume: impl FnMut(f64, (f64, f64)) -> Option<f64>,
) -> LpSolution {
    // A negative NaN slope sorts first and would break the partition; the general walk (from
    // k0, without restarts: the same bits) then.
    if lines.first().is_some_and(|l| l.1.is_nan()) {
        return walk_from(lines, k0, hi);
    }
    walk_steps(
        lines,
        k0,
        hi,
        |ma| lines.partition_point(|l| l.1 <= ma),
        resume,
    )
}

/// 2^-50: the relative widening of the walk's bound on the next intersection.
const WIDEN: f64 = 1.0 / (1u64 << 50) as f64;

/// `k (1 + 2^-50)` for a normal positive `k` (the walk's bound, [`walk_steps`]); infinite,
/// so that nothing is skipped, for any other `k`.
fn widen(k: f64) -> f64 {
    if k >= f64::MIN_POSITIVE {
        k * (1.0 + WIDEN)
    } else {
        f64::INFINITY
    }
}

/// The walk of [`walk_from`]; `steeper(ma)` is an index before which no line is steeper than
/// `ma` (0 for lines in any order); after each step `resume(k, active)` may move the walk on to
/// a point of the same walk farther right ([`walk_resuming`]).
fn walk_steps(
    lines: &[(f64, f64)],
    k0: f64,
    hi: f64,
    steeper: impl Fn(f64) -> usize,
    mut resume: impl FnMut(f64, (f64, f64)) -> Option<f64>,
) -> LpSolution {
    // The active line at k (ties: the steeper one, which stays active to the right).
    let active_at = |k: f64| {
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
        (ca, ma)
    };
    let mut k = k0;
    let (mut ca, mut ma) = active_at(k);
    // Walk right while the objective's slope 1 + ma is negative. Every step strictly increases
    // the active slope, so at most n steps.
    while 1.0 + ma < 0.0 && k < hi {
        let va = ca + ma * k;
        let mut next_k = f64::INFINITY;
        let mut next = (ca, ma);
        // `next_k` widened by 2^-50 ([`widen`]): an intersection `num / den` (den > 0) with
        // `num` above `fl(widened * den)`, a normal number, is above `next_k (1 + 2^-51)`
        // however the two products round (each by at most 2^-53), so its quotient rounds
        // above `next_k`: neither a smaller nor an equal one, skipped without the division
        // (the same bits).
        let mut widened = widen(next_k);
        for &(c, m) in lines[steeper(ma)..].iter() {
            if m <= ma {
                continue;
            }
            let kj = if c + m * k >= va {
                k
            } else {
                let (num, den) = (ca - c, m - ma);
                let bound = widened * den;
                if num > bound && bound >= f64::MIN_POSITIVE {
                    continue;
                }
                num / den
            };
            if kj < next_k || (kj == next_k && m > next.1) {
                next_k = kj;
                next = (c, m);
                widened = widen(next_k);
            }
        }
        if next_k >= hi {
            k = hi;
            break;
        }
        k = next_k.max(k);
        (ca, ma) = next;
        if 1.0 + ma < 0.0
            && let Some(k1) = resume(k, (ca, ma))
        {
            k = k1;
            (ca, ma) = active_at(k);
        }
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
