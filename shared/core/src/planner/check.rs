//! The planner's request checks: what rejects a request before any solve, and the choice among
//! the starts' end points.

use super::*;

/// True when no configuration of `req` with the leader within `target_tolerance` of the
/// target can pass the exact check, by a test on the target alone. With one free drone the
/// leader's tether runs from the leader to the held drone 2; the distance of that segment to
/// an obstacle moves by at most as much as its free end (1-Lipschitz), so if the segment from
/// the target is nearer an obstacle than `sigma - target_tolerance - check_tolerance`, every
/// segment from the disc around the target is nearer than `sigma - check_tolerance`.
pub fn leader_cannot_reach(cfg: &PlannerConfig, req: &SolveRequest) -> bool {
    if req.free != 1 || req.current.len() < 2 {
        return false;
    }
    let anchor = req.current[1];
    let need = cfg.sigma - cfg.target_tolerance - cfg.check_tolerance;
    cfg.obstacles
        .iter()
        .any(|e| e.segment_distance(req.target, anchor) < need)
}

/// Reasons that make the request unsolvable before any solve: malformed input, a target no
/// admissible leader position within `target_tolerance` can reach, held constraints violated.
pub(super) fn reject(cfg: &PlannerConfig, req: &SolveRequest) -> Option<Vec<Violation>> {
    let nd = req.current.len();
    if nd == 0 || nd > MAX_DRONES {
        return Some(vec![Violation::Drones {
            nd,
            max: MAX_DRONES,
        }]);
    }
    if req.free == 0 || req.free > nd {
        return Some(vec![Violation::Free { free: req.free, nd }]);
    }
    let finite = |p: &Vec2| p.x.is_finite() && p.y.is_finite();
    if !req.current.iter().all(finite) || !finite(&req.target) || !finite(&cfg.ground_station) {
        return Some(vec![Violation::NonFiniteRequest]);
    }
    let mut out = Vec::new();
    let target = req.target;
    let tt = cfg.target_tolerance;
    let (anchor_at, anchor) = if req.free < nd {
        (req.current[req.free], Anchor::Drone(req.free + 1))
    } else {
        (cfg.ground_station, Anchor::GroundStation)
    };
    let distance = (target - anchor_at).norm();
    if distance > req.free as f64 * cfg.tether_max + tt {
        out.push(Violation::TargetBeyond {
            target,
            distance,
            anchor,
            free: req.free,
            tether_max: cfg.tether_max,
        });
    }
    if req.free == 1 && distance < cfg.tether_min - tt {
        out.push(Violation::TargetWithinMinimum {
            target,
            distance,
            anchor,
            tether_min: cfg.tether_min,
        });
    }
    for (k, e) in cfg.obstacles.iter().enumerate() {
        let sd = e.signed_distance(target);
        let obstacle = cfg.id(k);
        if sd < cfg.delta - tt {
            out.push(if sd < 0.0 {
                Violation::TargetInside { target, obstacle }
            } else {
                Violation::TargetNear {
                    target,
                    distance: sd,
                    obstacle,
                    need: cfg.delta,
                }
            });
        }
    }
    // Constraints among held drones only: the solve cannot change them.
    if req.free < nd {
        out.extend(
            violations(cfg, &req.current, req.free)
                .into_iter()
                .filter(Violation::held),
        );
    }
    if out.is_empty() { None } else { Some(out) }
}

pub(super) fn rejected(
    cfg: &PlannerConfig,
    req: &SolveRequest,
    reasons: Vec<Violation>,
) -> SolveResult {
    let leader_error = req
        .current
        .first()
        .map_or(f64::INFINITY, |p| (p - req.target).norm());
    SolveResult {
        status: PlanStatus::Infeasible { violated: reasons },
        configuration: req.current.clone(),
        cost: configuration_cost(cfg, &req.current, req.target),
        free: req.free,
        iterations: 0,
        starts_tried: 0,
        leader_error,
        reached: false,
    }
}

pub(super) fn select(
    cfg: &PlannerConfig,
    req: &SolveRequest,
    reports: &[StartReport],
) -> SolveResult {
    let mut best: Option<&StartReport> = None;
    let on = |r: &StartReport| r.leader_error <= cfg.target_tolerance;
    for r in reports.iter().filter(|r| r.feasible) {
        // Leader on the target first (3.1), then the lowest cost; a finished solve wins over
        // an unfinished one of the same cost (within 1e-9 relative); the first on ties.
        let better = match best {
            None => true,
            Some(b) if on(r) != on(b) => on(r),
            Some(b) => {
                let same = (r.cost - b.cost).abs() <= 1e-9 * b.cost.abs().max(1.0);
                let rc = r.status != LocalStatus::IterationLimit;
                let bc = b.status != LocalStatus::IterationLimit;
                if same { rc && !bc } else { r.cost < b.cost }
            }
        };
        if better {
            best = Some(r);
        }
    }
    if let Some(b) = best {
        // A stall at a point that passes the exact check (violation between 1e-9 and the
        // check tolerance) is as final as convergence: no step improves the merit there.
        let status = if b.status == LocalStatus::IterationLimit {
            PlanStatus::IterationLimit
        } else {
            PlanStatus::Solved
        };
        return SolveResult {
            status,
            configuration: b.configuration.clone(),
            cost: b.cost,
            free: req.free,
            iterations: b.iterations,
            starts_tried: reports.len(),
            leader_error: b.leader_error,
            reached: b.leader_error <= cfg.target_tolerance,
        };
    }
    // Nothing feasible: report the least-violating end point.
    let mut least: Option<(usize, &StartReport)> = None;
    for r in reports {
        let v = violations(cfg, &r.configuration, req.free).len();
        if least.is_none_or(|(lv, _)| v < lv) {
            least = Some((v, r));
        }
    }
    match least {
        Some((_, r)) => SolveResult {
            status: PlanStatus::Infeasible {
                violated: violations(cfg, &r.configuration, req.free),
            },
            configuration: r.configuration.clone(),
            cost: r.cost,
            free: req.free,
            iterations: r.iterations,
            starts_tried: reports.len(),
            leader_error: r.leader_error,
            reached: false,
        },
        None => rejected(cfg, req, vec![Violation::NoStart]),
    }
}
