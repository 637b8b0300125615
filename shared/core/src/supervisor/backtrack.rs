//! The `Backtrack` task (3.65-3.66): the free drones reel in along the tether line and the
//! exits by distance, triangle or stall start the second path following.

use super::*;

impl Supervisor {
    /// The `Backtrack` task (3.65-3.66): the free drones reel in along `path`; it ends by
    /// distance, by triangle or by stall, and the second path following starts.
    #[allow(clippy::too_many_arguments)] // the task's fields, borrowed apart from `self`
    pub(super) fn advance_backtrack(
        &mut self,
        path: &Path,
        t: &mut [usize],
        caps: &[usize],
        free: usize,
        advanced: &mut bool,
        stall: &mut usize,
        obs: &Observation<'_>,
        pos: &[Vec2],
        p: &Params,
    ) -> Option<Vec<Vec2>> {
        let nd = pos.len();
        let cstar = self.config_star.clone().unwrap_or_else(|| pos.to_vec());
        let free = free.min(nd);
        // Goals: drones 1..free walk back along the path; the others hold.
        let mut goals = self.held.clone();
        for i in 0..free {
            if i > 0 {
                separate_all(
                    path,
                    &mut t[i],
                    caps[i],
                    &goals[..i],
                    p.d_min + GOAL_SEPARATION,
                );
            }
            goals[i] = path.at(t[i]);
        }
        // Exit by distance (figure 3.25, generalised from backtrack_1's |P1 - P2| < eps):
        // the chain has reeled in, the leader within eps of the end of its backtrack path
        // (one goal spacing per drone short of the anchor), so the second path following
        // starts, as the first one does, with the chain gathered at the anchor.
        let leader_end = path.at(caps[0]);
        let by_distance = (t[0] >= caps[0]
            && (pos[0] - leader_end).norm() < p.backtrack_exit_distance)
            || ((0..free).all(|i| t[i] >= caps[i]) && at_rest(obs.states, p.rest_speed));
        // Exit by triangle (figure 3.26), once the chain has moved back and the leader is
        // near the point where the second path following resumes.
        let resume = following(&self.cfg, pos, &cstar, free, None);
        let by_triangle = if *advanced && free >= 2 {
            strategy::exit_triangle(pos, &cstar, free, obs.hits).filter(|&j| {
                let f = following(&self.cfg, pos, &cstar, free, Some(j));
                (pos[0] - f.path.at(f.t[0])).norm() < p.backtrack_resume_distance
            })
        } else {
            None
        };
        // Exit by stall (ours): every drone at rest, some free drone short of its goal,
        // for `stall_ticks`. On a folded backtrack path (the chain bent back on itself)
        // goals one arc spacing apart can lie closer than d_min: the MPC holds the two
        // drones d_min apart and neither reaches its goal, so the goals never advance.
        // The chain has then reeled in as far as it can and the second path following
        // starts from where it stands.
        let on_goals = (0..free).all(|i| (pos[i] - goals[i]).norm() < p.goal_tolerance);
        if !on_goals && at_rest(obs.states, p.rest_speed) {
            *stall += 1;
        } else {
            *stall = 0;
        }
        let by_stall = p.stall_ticks > 0 && *stall >= p.stall_ticks;
        if by_triangle.is_some() || by_distance || by_stall {
            let how = if by_triangle.is_some() {
                BacktrackExit::Triangle
            } else if by_distance {
                BacktrackExit::Distance
            } else {
                BacktrackExit::Stall
            };
            if let Some(rec) = self.phases.last_mut() {
                rec.backtrack_exit_tick = Some(obs.tick);
                rec.backtrack_exit = Some(how);
            }
            // Second path following (3.68-3.70) of the free drones from the anchor; the
            // held drones keep their targets (C*_i = P_i).
            self.held = pos.to_vec();
            self.held[free..].copy_from_slice(&cstar[free..]);
            self.task = Task::Follow(match by_triangle {
                Some(j) => following(&self.cfg, pos, &cstar, free, Some(j)),
                None => resume,
            });
            return None;
        }
        if on_goals {
            for i in 0..free {
                t[i] = (t[i] + p.v_backtrack).min(caps[i]);
            }
            *advanced = true;
        }
        Some(goals)
    }
}

/// The backtrack path (3.65): from P1 through the free drones' positions to `anchor` (drone
/// NF+1, or the GS for backtrack_Nd), sampled every `tau`.
pub fn backtrack_path(free_positions: &[Vec2], anchor: Vec2, tau: f64) -> Path {
    let mut vertices: Vec<Vec2> = free_positions.to_vec();
    vertices.push(anchor);
    Path::sample(&vertices, tau)
}
