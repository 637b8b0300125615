//! The lemma of 3.4.4, tested: over random worlds (known and unknown ellipses), a chain that
//! starts safe stays safe at every physics substep, whatever the mission does (complete, get
//! blocked, time out), with every MPC bound held.

use stem_core::scenario::Scenario;
use stem_core::sim::{NoClock, Stack};
use stem_core::sweep::generate;

#[test]
fn chains_that_start_safe_stay_safe_in_random_worlds() {
    let mut flown = 0;
    for (drones, count) in [(1usize, 4usize), (2, 4), (3, 6), (4, 3)] {
        for index in 0..count {
            let g = generate(2024, index, drones);
            let mut raw = g.raw.clone();
            // Bounded: the lemma is about every tick, not about finishing.
            raw.mission.max_ticks = Some(150);
            let scenario = match Scenario::from_raw(&raw, &raw.name) {
                Ok(s) => s,
                Err(e) => panic!("generated scenario invalid: {e}"),
            };
            let mut stack = Stack::new(&scenario);
            while stack.finished().is_none() {
                stack.tick(&NoClock, &mut |_, _| {});
            }
            let s = stack.summary();
            let p = &scenario.params;
            let name = &scenario.name;
            assert_eq!(s.safety.collisions, 0, "{name}: {:?}", s.safety);
            assert!(
                s.safety.max_abs_velocity <= p.v_max + 1e-6,
                "{name}: {:?}",
                s.safety
            );
            assert!(
                s.safety.max_abs_acceleration <= p.a_max + 1e-6,
                "{name}: {:?}",
                s.safety
            );
            assert!(
                s.safety.max_tether_length <= p.tether_max + 1e-9,
                "{name}: {:?}",
                s.safety
            );
            if let Some(d) = s.safety.min_inter_drone_distance_ticks {
                // Starting closer than d_min is allowed; otherwise d_min holds at the ticks.
                let start = scenario
                    .initial
                    .windows(2)
                    .map(|w| (w[0] - w[1]).norm())
                    .fold(f64::INFINITY, f64::min);
                assert!(d >= p.d_min.min(start) - 1e-6, "{name}: {d}");
            }
            flown += 1;
        }
    }
    assert_eq!(flown, 17);
}
