//! The `Follow` and `Sequence` tasks: path following towards C* (the gathering, the goals
//! kept clear of each other, the stalls) and the moves of the follow strategies.

use super::*;

impl Supervisor {
    /// The `Follow` task: path following towards C* (the gathering first), the stalls, the
    /// obstacle check, and the phase's end on C*.
    pub(super) fn advance_follow(
        &mut self,
        f: &mut Following,
        obs: &Observation<'_>,
        pos: &[Vec2],
        p: &Params,
    ) -> Option<Vec<Vec2>> {
        let nd = pos.len();
        let cstar = self.config_star.clone().unwrap_or_else(|| pos.to_vec());
        // Gathering: from the leader inward, a drone heads for its goal only once every
        // moving drone ahead of it has reached its own (judged on the previous tick's
        // goals), so that no two drones converge onto the path at once and push each
        // other past their goals: in the plane two tethered drones cannot swap order.
        // A drone holds only while the goal of the drone ahead stays within tether reach
        // of its held position: otherwise the leader could never get there.
        let reach = p.tether_max - GATHER_TETHER_MARGIN;
        let holding: Vec<bool> = match (&f.gather, &f.last_goals) {
            (Some(hold_at), Some(last)) => {
                let mut ahead_settled = true;
                (0..nd)
                    .map(|i| {
                        let within = i == 0 || (last[i - 1] - hold_at[i]).norm() < reach;
                        let hold = f.moving[i] && !ahead_settled && within;
                        if f.moving[i] {
                            ahead_settled &= (pos[i] - last[i]).norm() < p.goal_tolerance;
                        }
                        hold
                    })
                    .collect()
            }
            (Some(_), None) => (0..nd).map(|i| i > 0 && f.moving[i]).collect(),
            (None, _) => vec![false; nd],
        };
        let mut goals = vec![Vec2::zeros(); nd];
        // From the anchor end forward, so each goal can keep clear of the final goal
        // of the drone behind it.
        for i in (0..nd).rev() {
            goals[i] = if !f.moving[i] {
                self.held[i]
            } else if holding[i] {
                f.gather.as_ref().map_or(pos[i], |h| h[i])
            } else if f.t[i] >= f.caps[i] || (pos[i] - cstar[i]).norm() < p.near_target {
                cstar[i]
            } else {
                // Clear of the goal of every drone behind (the MPC keeps every pair
                // d_min apart, not only neighbours), or of the GS for drone Nd.
                let behind: Vec<Vec2> = if i + 1 < nd {
                    goals[i + 1..].to_vec()
                } else {
                    vec![self.cfg.ground_station]
                };
                separate_all(
                    &f.path,
                    &mut f.t[i],
                    f.caps[i],
                    &behind,
                    p.d_min + GOAL_SEPARATION,
                );
                if f.t[i] >= f.caps[i] {
                    cstar[i]
                } else {
                    f.path.at(f.t[i])
                }
            };
        }
        let on_goals = (0..nd).all(|i| (pos[i] - goals[i]).norm() < p.goal_tolerance);
        // A stall: every drone at rest, some drone short of its goal, the goals as they
        // were. A drone that waits at a polygon edge, short of a goal outside the
        // polygon, waits for good: the goals only advance once every drone is on its
        // goal. After `stall_ticks` the goals advance as if reached (or the gathering
        // ends), so the chain moves on along the path, whose later samples may lie in
        // the polygons the new positions give.
        let unchanged = f.last_goals.as_ref().is_some_and(|g| *g == goals);
        let at_caps = (0..nd).all(|i| !f.moving[i] || f.t[i] >= f.caps[i]);
        // With a map, a chain at rest on its final goals but not on C* (within
        // `goal_tolerance`, not `target_tolerance`: a tether held off an obstacle seen
        // near C*) stalls too, so it is replanned around what was seen.
        let short =
            self.map.is_some() && on_goals && at_caps && !reached(pos, &cstar, obs.states, p);
        if unchanged && (!on_goals || short) && at_rest(obs.states, p.rest_speed) {
            f.stall += 1;
        } else {
            f.stall = 0;
        }
        let stalled = p.stall_ticks > 0 && f.stall >= p.stall_ticks;
        if stalled {
            f.stall = 0;
        }
        // With a map, a path following that stalls for good (its goals at their caps, or
        // stalled `STALLS_BEFORE_REPLAN` times) is replanned from where the chain stands,
        // as after a fired obstacle check: the goal it waits for lies where its polygons
        // never reach (behind an obstacle, seen or not).
        if stalled && self.map.is_some() && f.gather.is_none() {
            f.stalls += 1;
            if at_caps || f.stalls >= STALLS_BEFORE_REPLAN {
                return self.hold_blocked(pos, true);
            }
        }
        if f.gather.is_some() && ((!holding.iter().any(|&h| h) && on_goals) || stalled) {
            f.gather = None;
        } else if f.gather.is_none() && stalled {
            for i in 0..nd {
                f.t[i] = (f.t[i] + p.v_follow).min(f.caps[i]);
            }
        }
        f.last_goals = Some(goals.clone());
        if obstacle_check(pos, &goals, self.cfg.ground_station, obs.hits, p) {
            return self.hold_blocked(pos, false);
        }
        if f.gather.is_none() && (0..nd).all(|i| (pos[i] - goals[i]).norm() < p.goal_tolerance) {
            for i in 0..nd {
                f.t[i] = (f.t[i] + p.v_follow).min(f.caps[i]);
            }
        }
        if reached(pos, &cstar, obs.states, p) {
            self.finish_phase(obs.tick);
            return None;
        }
        Some(goals)
    }

    /// The `Sequence` task: each move of a sequence strategy in order (or every free drone at
    /// once for a direct follow).
    pub(super) fn advance_sequence(
        &mut self,
        order: &[usize],
        current: &mut usize,
        stall: &mut usize,
        obs: &Observation<'_>,
        pos: &[Vec2],
        p: &Params,
    ) -> Option<Vec<Vec2>> {
        let cstar = self.config_star.clone().unwrap_or_else(|| pos.to_vec());
        let mut goals = self.held.clone();
        // With a map, a move that stands at rest short of its targets for
        // `STALLS_BEFORE_REPLAN` stalls is replanned from where the chain stands.
        if at_rest(obs.states, p.rest_speed) && !reached(pos, &cstar, obs.states, p) {
            *stall += 1;
        } else {
            *stall = 0;
        }
        if self.map.is_some() && p.stall_ticks > 0 && *stall >= p.stall_ticks * STALLS_BEFORE_REPLAN
        {
            return self.hold_blocked(pos, true);
        }
        // Direct follow (`current == usize::MAX`): every free drone at once. A sequence: the
        // drones earlier in the order hold their targets; the current one moves.
        let direct = *current == usize::MAX;
        let moving = if direct { order.len() } else { *current + 1 };
        for &d in order.iter().take(moving) {
            goals[d] = cstar[d];
        }
        if obstacle_check(pos, &goals, self.cfg.ground_station, obs.hits, p) {
            return self.hold_blocked(pos, false);
        }
        if direct {
            if reached(pos, &cstar, obs.states, p) {
                self.finish_phase(obs.tick);
                return None;
            }
            return Some(goals);
        }
        let d = order[*current];
        if (pos[d] - cstar[d]).norm() < p.target_tolerance && obs.states[d].v.amax() < p.rest_speed
        {
            self.held[d] = cstar[d];
            *current += 1;
            if *current >= order.len() {
                self.finish_phase(obs.tick);
                return None;
            }
        }
        Some(goals)
    }
}

/// Path following of the first `free` drones (3.36 / 3.68) along the path from `start` (the
/// GS, or the held drone `free + 1` after a `backtrack_free`) through C*_free .. C*_1; the
/// other drones hold. With `reachable = Some(j)` (a backtrack ended because the leader can
/// reach C*_j, 3.69) the leader's goal starts at the sample before C*_j and the others behind
/// it; otherwise the indices best match the current positions (3.36, 3.70).
pub(super) fn following(
    cfg: &SupervisorConfig,
    pos: &[Vec2],
    cstar: &[Vec2],
    free: usize,
    reachable: Option<usize>,
) -> Following {
    let nd = pos.len();
    let free = free.clamp(1, nd);
    let start = if free < nd {
        cstar[free]
    } else {
        cfg.ground_station
    };
    let mut vertices = vec![start];
    vertices.extend(cstar[..free].iter().rev());
    let path = Path::sample(&vertices, cfg.params.tau);
    // Drone i's target C*_i is vertex free - i; held drones are capped at their own target.
    let caps: Vec<usize> = (0..nd)
        .map(|i| {
            if i < free {
                path.vertex_index[free - i]
            } else {
                0
            }
        })
        .collect();
    let spacing = cfg.params.goal_spacing;
    let mut t = match reachable {
        Some(j) if j < free => {
            let before = caps[j].saturating_sub(1);
            (0..nd)
                .map(|i| before.saturating_sub(spacing * i).min(caps[i]))
                .collect()
        }
        _ => {
            let mut t = initial_indices(&path, &pos[..free], &caps[..free], spacing);
            t.resize(nd, 0);
            t
        }
    };
    t.truncate(nd);
    Following {
        path,
        t,
        caps,
        moving: (0..nd).map(|i| i < free).collect(),
        gather: Some(pos.to_vec()),
        last_goals: None,
        stall: 0,
        stalls: 0,
    }
}

/// Margin, m, below `tether_max` within which a gathering drone may hold while the drone ahead
/// goes to its goal.
pub const GATHER_TETHER_MARGIN: f64 = 0.5;

/// Extra distance, m, beyond `d_min` kept between the goals of consecutive drones.
pub const GOAL_SEPARATION: f64 = 0.2;

/// Advances the goal index `t` (up to `cap`) until its sample is at least `min_dist` from
/// `other`: goals of consecutive drones closer than `d_min` could never both be reached (the
/// MPC keeps the drones `d_min` apart) and would stall the path following.
pub(super) fn separate(path: &Path, t: &mut usize, cap: usize, other: Vec2, min_dist: f64) {
    while *t < cap && (path.at(*t) - other).norm() < min_dist {
        *t += 1;
    }
}

/// [`separate`] from every point of `others`: advances `t` (up to `cap`) until its sample is
/// at least `min_dist` from each of them.
pub(super) fn separate_all(path: &Path, t: &mut usize, cap: usize, others: &[Vec2], min_dist: f64) {
    loop {
        let before = *t;
        for &o in others {
            separate(path, t, cap, o, min_dist);
        }
        if *t == before {
            return;
        }
    }
}
