//! The `Plan` task: the next target's query (with the mapped obstacles), its answer, the
//! strategy by the triangle method, and the task it starts.

use super::*;

impl Supervisor {
    /// The `Plan` task: the next target planned (asynchronously in real time), and the
    /// strategy chosen; `None` when the task changed.
    pub(super) fn advance_plan(
        &mut self,
        obs: &Observation<'_>,
        pos: &[Vec2],
        planner: &mut dyn FnMut(&PlanRequest) -> Option<PlanResponse>,
        p: &Params,
    ) -> Option<Vec<Vec2>> {
        let nd = pos.len();
        let Some(&target) = self.cfg.targets.get(self.mission_index) else {
            self.outcome = Some(self.given_up.unwrap_or(Outcome::Completed));
            self.task = Task::Done;
            return Some(pos.to_vec());
        };
        let around = self.replanning;
        // Beyond the thesis, with a map, the first target is planned as every later
        // one (3.53: the fewest free drones from where the chain stands, the strategy
        // by the triangle method) rather than by the first problem (every drone free,
        // path following along Γ from the GS): a chain that starts anywhere moves only
        // the drones it must (issue 18's first approach).
        let first = self.mission_index == 0 && !around;
        let replan = !first || self.map.is_some();
        // The answer solved before tick 0 stands in for the first plan (made from the
        // initial chain, with no map yet).
        let offline = if first { self.offline.take() } else { None };
        // The query is made once; while its answer is not in, it is asked again as it
        // was, and the chain holds where it stood.
        let mut pending = match self.pending.take() {
            Some(w) => w,
            None => self.query(pos, target, replan, offline),
        };
        let Some(answer) = pending.answer.clone().or_else(|| planner(&pending.query)) else {
            return Some(self.wait_for(pending));
        };
        pending.answer = Some(answer.clone());
        let failed = |a: &PlanResponse| !a.solved || a.configuration.len() != nd;
        // Not admissible around what has been seen: is it without the map (the known
        // obstacles only)? Asked as a second query, answered asynchronously too.
        let without_map = if failed(&answer) && !pending.query.mapped.is_empty() {
            let q = PlanRequest {
                mapped: Vec::new(),
                ..pending.query.clone()
            };
            match planner(&q) {
                Some(a) => Some(a),
                None => return Some(self.wait_for(pending)),
            }
        } else {
            None
        };
        self.replanning = false;
        let mapped = pending.query.mapped;
        let pos = pending.hold.as_slice();
        if !mapped.is_empty() {
            self.tick_mapped = mapped.clone();
        }
        if failed(&answer) {
            // Not admissible around what has been seen but admissible without it (the
            // known map only): the seen obstacles block the target, the run ends
            // `blocked` with the planner's statement. Not even then: beyond reach.
            let in_map = without_map.as_ref().is_some_and(|a| !failed(a));
            let (outcome, note) = if in_map {
                let note = format!(
                    "blocked: no admissible configuration in the map ({} mapped obstacles; {})",
                    mapped.len(),
                    answer.message
                );
                (Outcome::Blocked, note)
            } else {
                (Outcome::Infeasible, answer.message)
            };
            self.phases.push(PhaseRecord {
                target: [target.x, target.y],
                free_drones: answer.free,
                strategy: None,
                reached: false,
                end_tick: obs.tick,
                configuration: answer.configuration.iter().map(|c| [c.x, c.y]).collect(),
                start_tick: obs.tick,
                backtrack_exit_tick: None,
                backtrack_exit: None,
                note,
                mapped,
                target_index: self.mission_index,
                outcome: None,
            });
            self.give_up(outcome, pos);
            return self.outcome.is_some().then(|| pos.to_vec());
        }
        let cstar = answer.configuration.clone();
        let free = answer.free.clamp(1, nd);
        self.held = pos.to_vec();
        self.config_star = Some(cstar.clone());
        // The triangle method against the map too: a triangle with a reading seen on
        // an earlier tick is not free either.
        let seen: Vec<Vec2> = match &self.map {
            Some(map) => obs.hits.iter().chain(map.points()).copied().collect(),
            None => obs.hits.to_vec(),
        };
        self.strategy = if replan {
            strategy::choose(&strategy::ChoiceInput {
                positions: pos,
                targets: &cstar,
                ground_station: self.cfg.ground_station,
                free,
                hits: &seen,
                tether_max: p.tether_max,
            })
        } else {
            Strategy::PathFollow
        };
        self.phases.push(PhaseRecord {
            target: [target.x, target.y],
            free_drones: free,
            strategy: Some(self.strategy.clone()),
            reached: false,
            end_tick: obs.tick,
            configuration: cstar.iter().map(|c| [c.x, c.y]).collect(),
            start_tick: obs.tick,
            backtrack_exit_tick: None,
            backtrack_exit: None,
            note: String::new(),
            mapped,
            target_index: self.mission_index,
            outcome: None,
        });
        self.task = self.task_of(pos, &cstar, free, p);
        None
    }

    /// A new query for `target` from `pos` (`replan`: the fewest free drones, 3.53), with the
    /// mapped obstacles near the chain and the target unless the offline answer stands in.
    pub(super) fn query(
        &self,
        pos: &[Vec2],
        target: Vec2,
        replan: bool,
        offline: Option<PlanResponse>,
    ) -> Pending {
        let mapped: Vec<[f64; 5]> = match (&self.map, replan) {
            (Some(map), true) if offline.is_none() => map
                .obstacles_near(
                    &Chain {
                        drones: pos,
                        ground_station: self.cfg.ground_station,
                    },
                    &[pos[0], target],
                    MAX_MAPPED,
                )
                .iter()
                .map(ellipse_row)
                .collect(),
            _ => Vec::new(),
        };
        Pending {
            query: PlanRequest {
                current: pos.to_vec(),
                target,
                replan,
                mapped,
            },
            hold: pos.to_vec(),
            answer: offline,
        }
    }

    /// The first task of the strategy just chosen (`self.strategy`) from `pos` towards
    /// `cstar` with `free` free drones.
    pub(super) fn task_of(&self, pos: &[Vec2], cstar: &[Vec2], free: usize, p: &Params) -> Task {
        let nd = pos.len();
        match self.strategy.clone() {
            Strategy::PathFollow => Task::Follow(following(&self.cfg, pos, cstar, free, None)),
            Strategy::DirectFollow(_) => Task::Sequence {
                order: (0..free).collect(),
                current: usize::MAX,
                stall: 0,
            },
            Strategy::Sequence(moves) => Task::Sequence {
                order: moves.iter().map(|Move(d)| *d).collect(),
                current: 0,
                stall: 0,
            },
            Strategy::Backtrack(nf) => {
                let nf = nf.clamp(1, nd);
                let path = backtrack_path(
                    &pos[..nf],
                    if nf < nd {
                        pos[nf]
                    } else {
                        self.cfg.ground_station
                    },
                    p.tau,
                );
                // Each free drone starts at its own vertex of the path and the chain reels
                // in along itself: arc spacing is kept, so no tether lengthens, and the
                // path is the current tether line, inside the current polygons. Caps keep
                // one goal spacing between drones at the anchor end.
                let t: Vec<usize> = (0..nf).map(|i| path.vertex_index[i]).collect();
                let mut caps = vec![0; nf];
                let mut cap = path.last_index();
                for i in (0..nf).rev() {
                    cap = cap.saturating_sub(p.goal_spacing).max(t[i]);
                    caps[i] = cap;
                }
                Task::Backtrack {
                    path,
                    t,
                    caps,
                    free: nf,
                    advanced: false,
                    stall: 0,
                }
            }
        }
    }
}
