//! LiDAR simulation (thesis 2.4): `rays` beams over 360 degrees, range `R_L`, and `R_L` where
//! nothing is hit. Ray `i` points at angle `2 pi i / rays` from the x axis.
//!
//! Noise is deterministic: the generator of one scan is seeded from `(seed, tick, sensor)`, so
//! the in-process loop and a LiDAR process of the graph produce the same readings. Dropouts
//! (a beam that returns nothing, so it reads `R_L` like a beam that hit nothing) come from a
//! second generator seeded from the same triple, so turning them on leaves the range noise of
//! every other beam as it was.

use crate::Vec2;
use crate::geometry::Ellipse;
use crate::scenario::LidarParams;
use rand::{Rng, SeedableRng};
use rand_distr::{Distribution, Normal};

/// Sensor index of the ground station's LiDAR; drone `i` (1-based) uses index `i`.
pub const GROUND_STATION_SENSOR: usize = 0;

/// One scan: the ranges of every beam from `origin`.
#[derive(Clone, Debug, PartialEq)]
pub struct Scan {
    /// Sensor position when the scan was taken.
    pub origin: Vec2,
    /// Range of beam `i`, in `[0, range_max]`; exactly `range_max` where nothing was hit.
    pub ranges: Vec<f64>,
    /// The maximum range `R_L`.
    pub range_max: f64,
}

impl Scan {
    /// Direction angle of beam `i` of `n`.
    #[inline]
    pub fn angle(i: usize, n: usize) -> f64 {
        std::f64::consts::TAU * i as f64 / n as f64
    }

    /// Number of beams.
    pub fn len(&self) -> usize {
        self.ranges.len()
    }

    /// True for a scan without beams.
    pub fn is_empty(&self) -> bool {
        self.ranges.is_empty()
    }

    /// True if beam `i` hit nothing (its range is `R_L`).
    #[inline]
    pub fn is_max(&self, i: usize) -> bool {
        self.ranges[i] >= self.range_max
    }

    /// The reading of beam `i` as a world point `d_i` (2.4).
    #[inline]
    pub fn point(&self, i: usize) -> Vec2 {
        let a = Self::angle(i, self.ranges.len());
        self.origin + Vec2::new(a.cos(), a.sin()) * self.ranges[i]
    }

    /// Every reading as a world point, beam order.
    pub fn points(&self) -> impl Iterator<Item = Vec2> + '_ {
        (0..self.ranges.len()).map(|i| self.point(i))
    }
}

/// A LiDAR with its beam directions precomputed.
#[derive(Clone, Debug)]
pub struct Lidar {
    dirs: Vec<Vec2>,
    range: f64,
    noise_std: f64,
    dropout: f64,
    seed: u64,
}

impl Lidar {
    /// A sensor as configured by `[lidar]`.
    pub fn new(p: &LidarParams) -> Self {
        let dirs = (0..p.rays)
            .map(|i| {
                let a = Scan::angle(i, p.rays);
                Vec2::new(a.cos(), a.sin())
            })
            .collect();
        Self {
            dirs,
            range: p.range,
            noise_std: p.noise_std,
            dropout: p.dropout,
            seed: p.seed,
        }
    }

    /// Maximum range `R_L`.
    pub fn range(&self) -> f64 {
        self.range
    }

    /// Casts every beam from `origin` against `obstacles` (the true world: known and unknown).
    /// `tick` and `sensor` only select the noise stream.
    ///
    /// Per ellipse, the ray origin is taken to the ellipse frame once per scan, and only the
    /// beams inside the cone of its bounding circle (plus a 1e-9 rad margin) are cast; a beam
    /// whose reading is already nearer than the bounding circle skips it. The readings are those
    /// of [`Ellipse::ray_hit`] on every beam and ellipse (same arithmetic, bit for bit).
    pub fn scan(&self, origin: Vec2, obstacles: &[Ellipse], tick: u64, sensor: usize) -> Scan {
        let n = self.dirs.len();
        let mut ranges = vec![self.range; n];
        for e in obstacles {
            let to_center = e.center() - origin;
            let dist = to_center.norm();
            let radius = e.bounding_radius();
            let near = dist - radius;
            // Only ellipses whose bounding circle comes within range can be hit (a NaN
            // distance is never within range).
            let in_range = near < self.range;
            if !in_range || n == 0 {
                continue;
            }
            let caster = RayCaster::new(e, origin);
            if caster.c <= 0.0 {
                // The sensor is inside this obstacle: every beam reads 0 (as `ray_hit`).
                ranges.fill(0.0);
                continue;
            }
            let (first, count) = if dist > radius {
                let phi = to_center.y.atan2(to_center.x);
                let half = (radius / dist).asin() + 1e-9;
                let per_rad = n as f64 / std::f64::consts::TAU;
                let lo = ((phi - half) * per_rad).floor();
                let hi = ((phi + half) * per_rad).ceil();
                let count = (hi - lo) as usize + 1;
                if count >= n {
                    (0, n)
                } else {
                    ((lo as i64).rem_euclid(n as i64) as usize, count)
                }
            } else {
                (0, n)
            };
            for k in first..first + count {
                let i = if k >= n { k - n } else { k };
                let r = &mut ranges[i];
                if near >= *r {
                    continue;
                }
                if let Some(t) = caster.cast(e, self.dirs[i])
                    && t < *r
                {
                    *r = t;
                }
            }
        }
        if self.noise_std > 0.0 {
            self.add_noise(&mut ranges, tick, sensor);
        }
        if self.dropout > 0.0 {
            self.drop_beams(&mut ranges, tick, sensor);
        }
        Scan {
            origin,
            ranges,
            range_max: self.range,
        }
    }

    /// The generator key of one scan: `(seed, tick, sensor)` mixed.
    fn key(&self, tick: u64, sensor: usize) -> u64 {
        self.seed
            .wrapping_mul(0x9E37_79B9_7F4A_7C15)
            .wrapping_add(tick.wrapping_mul(0xBF58_476D_1CE4_E5B9))
            .wrapping_add((sensor as u64).wrapping_mul(0x94D0_49BB_1331_11EB))
    }

    /// Each beam independently returns nothing with probability `dropout`: it reads `R_L`.
    fn drop_beams(&self, ranges: &mut [f64], tick: u64, sensor: usize) {
        // A separate stream (the key xor a constant), so the noise draws are unchanged.
        let mut rng =
            rand_chacha::ChaCha8Rng::seed_from_u64(self.key(tick, sensor) ^ 0xD1B5_4A32_D192_ED03);
        let p = self.dropout.clamp(0.0, 1.0);
        for r in ranges.iter_mut() {
            if rng.random_bool(p) {
                *r = self.range;
            }
        }
    }

    fn add_noise(&self, ranges: &mut [f64], tick: u64, sensor: usize) {
        let key = self.key(tick, sensor);
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(key);
        let Ok(normal) = Normal::new(0.0, self.noise_std) else {
            return;
        };
        for r in ranges.iter_mut() {
            let n: f64 = normal.sample(&mut rng);
            if *r < self.range {
                *r = (*r + n).clamp(0.0, self.range);
                // A noisy hit never turns into a "nothing seen" reading.
                if *r >= self.range {
                    *r = self.range * (1.0 - f64::EPSILON);
                }
            }
        }
    }
}

/// [`Ellipse::ray_hit`] with the origin-dependent part hoisted out of the beam loop: the
/// origin in the ellipse frame, scaled to the unit disc, and its implicit value `c`.
struct RayCaster {
    a: f64,
    b: f64,
    ox: f64,
    oy: f64,
    c: f64,
}

impl RayCaster {
    #[inline]
    fn new(e: &Ellipse, origin: Vec2) -> Self {
        let (a, b) = e.semi_axes();
        let o = e.to_local(origin);
        let (ox, oy) = (o.x / a, o.y / b);
        Self {
            a,
            b,
            ox,
            oy,
            c: ox * ox + oy * oy - 1.0,
        }
    }

    /// First hit parameter along `dir` from an origin outside the ellipse (`c > 0`).
    #[inline]
    fn cast(&self, e: &Ellipse, dir: Vec2) -> Option<f64> {
        let d = e.dir_to_local(dir);
        let (dx, dy) = (d.x / self.a, d.y / self.b);
        let bq = self.ox * dx + self.oy * dy;
        if bq >= 0.0 {
            return None;
        }
        let aq = dx * dx + dy * dy;
        let disc = bq * bq - aq * self.c;
        if disc < 0.0 {
            return None;
        }
        // Stable root: t = c / (-b + sqrt(disc)).
        Some(self.c / (-bq + disc.sqrt()))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::scenario::Obstacle;
    use std::f64::consts::FRAC_PI_2;

    fn lidar(rays: usize, range: f64, noise_std: f64, seed: u64) -> Lidar {
        Lidar::new(&LidarParams {
            rays,
            range,
            noise_std,
            seed,
            ..LidarParams::default()
        })
    }

    /// The noiseless reading of one beam by brute force over every ellipse.
    fn reference_range(origin: Vec2, dir: Vec2, world: &[Ellipse], range: f64) -> f64 {
        world
            .iter()
            .filter_map(|e| e.ray_hit(origin, dir))
            .fold(range, f64::min)
    }

    /// Thesis table 4.1.
    fn thesis_world() -> Vec<Ellipse> {
        crate::scenario::thesis_table_4_1()
    }

    #[test]
    fn empty_world_reads_max_range_everywhere() {
        let l = lidar(360, 8.0, 0.0, 0);
        let s = l.scan(Vec2::new(1.0, -2.0), &[], 3, 1);
        assert_eq!(s.len(), 360);
        assert!(s.ranges.iter().all(|r| *r == 8.0));
        assert!((0..s.len()).all(|i| s.is_max(i)));
        // Noise never applies to "nothing seen".
        let noisy = lidar(360, 8.0, 0.2, 5).scan(Vec2::new(1.0, -2.0), &[], 3, 1);
        assert!(noisy.ranges.iter().all(|r| *r == 8.0));
    }

    #[test]
    fn beams_measure_exact_distances() {
        let world = [
            // Beam 0 (+x) meets the left vertex at x = 4.
            Ellipse::new(Vec2::new(5.0, 0.0), 1.0, 2.0, 0.0),
            // Beam 90 (+y): rotated by pi/2 the 2 m semi-axis is vertical, bottom vertex y = 4.
            Ellipse::new(Vec2::new(0.0, 6.0), 2.0, 1.0, FRAC_PI_2),
            // Beam 225: a circle of radius 1 centred 5 m away on the diagonal.
            Ellipse::new(Vec2::new(-5.0, -5.0) / 2f64.sqrt(), 1.0, 1.0, 0.3),
        ];
        let s = lidar(360, 8.0, 0.0, 0).scan(Vec2::zeros(), &world, 0, 1);
        assert!((s.ranges[0] - 4.0).abs() < 1e-12, "{}", s.ranges[0]);
        assert!((s.ranges[90] - 4.0).abs() < 1e-12, "{}", s.ranges[90]);
        assert!((s.ranges[225] - 4.0).abs() < 1e-12, "{}", s.ranges[225]);
        assert!((s.point(0) - Vec2::new(4.0, 0.0)).norm() < 1e-12);
        // Directly away from everything: nothing.
        assert_eq!(s.ranges[315], 8.0);
        assert!(s.is_max(315));
        // Every beam equals the brute-force first hit.
        for i in 0..s.len() {
            let a = Scan::angle(i, s.len());
            let r = reference_range(Vec2::zeros(), Vec2::new(a.cos(), a.sin()), &world, 8.0);
            assert_eq!(s.ranges[i], r, "beam {i}");
        }
    }

    #[test]
    fn out_of_range_and_enclosing_obstacles() {
        let l = lidar(72, 8.0, 0.0, 0);
        // Nearest boundary point 8.5 m away: out of range.
        let far = [Ellipse::new(Vec2::new(10.0, 0.0), 1.5, 1.0, 0.0)];
        assert!(
            l.scan(Vec2::zeros(), &far, 0, 1)
                .ranges
                .iter()
                .all(|r| *r == 8.0)
        );
        // Inside an obstacle every beam reads 0.
        let around = [Ellipse::new(Vec2::new(0.5, 0.0), 2.0, 1.0, 0.2)];
        assert!(
            l.scan(Vec2::zeros(), &around, 0, 1)
                .ranges
                .iter()
                .all(|r| *r == 0.0)
        );
    }

    #[test]
    fn unknown_obstacles_are_seen() {
        // The caller passes the true world (known and unknown obstacles, as
        // `Scenario::all_obstacles` returns them); the sensor does not care which is which.
        let obstacles = [
            Obstacle {
                ellipse: Ellipse::new(Vec2::new(3.0, 0.0), 1.0, 1.0, 0.0),
                known: true,
            },
            Obstacle {
                ellipse: Ellipse::new(Vec2::new(-3.0, 0.0), 1.0, 1.0, 0.0),
                known: false,
            },
        ];
        let world: Vec<Ellipse> = obstacles.iter().map(|o| o.ellipse).collect();
        let s = lidar(4, 8.0, 0.0, 0).scan(Vec2::zeros(), &world, 0, 1);
        assert!((s.ranges[0] - 2.0).abs() < 1e-12);
        assert!(
            (s.ranges[2] - 2.0).abs() < 1e-12,
            "the unknown obstacle is hit: {:?}",
            s.ranges
        );
        assert_eq!(s.ranges[1], 8.0);
        assert_eq!(s.ranges[3], 8.0);
    }

    #[test]
    fn thesis_world_matches_brute_force() {
        let world = thesis_world();
        let l = lidar(360, 8.0, 0.0, 0);
        for origin in [
            Vec2::new(3.0, 0.0),
            Vec2::new(7.0, 7.0),
            Vec2::new(11.5, 8.5),
            Vec2::zeros(),
        ] {
            let s = l.scan(origin, &world, 0, 1);
            for i in 0..s.len() {
                let a = Scan::angle(i, s.len());
                let r = reference_range(origin, Vec2::new(a.cos(), a.sin()), &world, 8.0);
                assert_eq!(s.ranges[i], r, "origin {origin:?} beam {i}");
            }
            assert!(s.ranges.iter().any(|r| *r < 8.0));
        }
    }

    #[test]
    fn noise_is_reproducible_per_seed_tick_and_sensor() {
        let world = thesis_world();
        let o = Vec2::new(3.0, 0.0);
        let l = lidar(360, 8.0, 0.05, 42);
        let a = l.scan(o, &world, 7, 2);
        assert_eq!(a, l.scan(o, &world, 7, 2));
        assert_eq!(a, lidar(360, 8.0, 0.05, 42).scan(o, &world, 7, 2));
        assert_ne!(
            a.ranges,
            l.scan(o, &world, 8, 2).ranges,
            "differs across ticks"
        );
        assert_ne!(
            a.ranges,
            l.scan(o, &world, 7, 3).ranges,
            "differs across sensors"
        );
        assert_ne!(
            a.ranges,
            lidar(360, 8.0, 0.05, 43).scan(o, &world, 7, 2).ranges,
            "and seeds"
        );
        // Only hits are perturbed.
        let clean = lidar(360, 8.0, 0.0, 42).scan(o, &world, 7, 2);
        for (n, c) in a.ranges.iter().zip(&clean.ranges) {
            assert_eq!(*n == 8.0, *c == 8.0);
        }
    }

    #[test]
    fn dropouts_read_the_maximum_range_and_leave_the_noise_alone() {
        let world = thesis_world();
        let o = Vec2::new(3.0, 0.0);
        let with = |noise: f64, dropout: f64, seed: u64| {
            Lidar::new(&LidarParams {
                rays: 360,
                range: 8.0,
                noise_std: noise,
                seed,
                dropout,
                ..LidarParams::default()
            })
        };
        let noisy = with(0.05, 0.0, 42).scan(o, &world, 7, 2);
        let hits = noisy.ranges.iter().filter(|r| **r < 8.0).count();
        assert!(hits > 50, "{hits}");
        // Dropout 0.3 over 200 scans: about 30 % of the hits read R_L; every other beam reads
        // exactly its noisy value.
        let l = with(0.05, 0.3, 42);
        let (mut dropped, mut total) = (0usize, 0usize);
        for tick in 0..200 {
            let a = l.scan(o, &world, tick, 2);
            assert_eq!(a, l.scan(o, &world, tick, 2), "reproducible");
            let n = with(0.05, 0.0, 42).scan(o, &world, tick, 2);
            for (d, c) in a.ranges.iter().zip(&n.ranges) {
                if *c < 8.0 {
                    total += 1;
                    if *d == 8.0 {
                        dropped += 1;
                    } else {
                        assert_eq!(d, c);
                    }
                } else {
                    assert_eq!(*d, 8.0);
                }
            }
        }
        let f = dropped as f64 / total as f64;
        // Binomial standard error sqrt(0.21 / n) < 0.003 here: 5 sigma.
        assert!((f - 0.3).abs() < 0.015, "dropped fraction {f} of {total}");
        // Dropout 1: nothing seen; another sensor drops other beams.
        assert!(
            with(0.0, 1.0, 1)
                .scan(o, &world, 3, 1)
                .ranges
                .iter()
                .all(|r| *r == 8.0)
        );
        let l = with(0.0, 0.5, 1);
        assert_ne!(
            l.scan(o, &world, 3, 1).ranges,
            l.scan(o, &world, 3, 2).ranges
        );
    }

    #[test]
    fn noise_never_reads_beyond_the_range() {
        // A wall of hits 7.95 m away with 0.1 m noise: many noisy readings would exceed R_L.
        let world = [Ellipse::new(Vec2::new(8.95, 0.0), 1.0, 30.0, 0.0)];
        let l = lidar(360, 8.0, 0.1, 1);
        let mut clamped = 0;
        for tick in 0..50 {
            let s = l.scan(Vec2::zeros(), &world, tick, 1);
            assert!((s.ranges[0] - 7.95).abs() < 1.0);
            for (i, r) in s.ranges.iter().enumerate() {
                assert!((0.0..=8.0).contains(r), "beam {i}: {r}");
                let dir = Vec2::new(Scan::angle(i, 360).cos(), Scan::angle(i, 360).sin());
                if reference_range(Vec2::zeros(), dir, &world, 8.0) < 8.0 {
                    assert!(*r < 8.0, "a hit never reads as nothing seen");
                    clamped += usize::from(*r > 8.0 - 1e-9);
                }
            }
        }
        assert!(clamped > 0, "the test should exercise the clamp");
    }

    #[test]
    fn noise_std_matches_the_parameter() {
        let world = [Ellipse::new(Vec2::new(0.0, 0.0), 4.0, 3.0, 0.4)];
        let o = Vec2::new(0.5, -6.0);
        let std = 0.05;
        let clean = lidar(360, 8.0, 0.0, 0).scan(o, &world, 0, 1);
        let l = lidar(360, 8.0, std, 9);
        let mut res = Vec::new();
        for tick in 0..100 {
            let s = l.scan(o, &world, tick, 1);
            for (n, c) in s.ranges.iter().zip(&clean.ranges) {
                // Far from the range limit and from 0, so no reading is clamped.
                if *c < 7.0 {
                    res.push(n - c);
                }
            }
        }
        assert!(res.len() > 2000, "{}", res.len());
        let n = res.len() as f64;
        let mean = res.iter().sum::<f64>() / n;
        let sd = (res.iter().map(|r| (r - mean).powi(2)).sum::<f64>() / (n - 1.0)).sqrt();
        // Standard error of the mean std/sqrt(n), of the std about std/sqrt(2n): 5 sigma.
        assert!(mean.abs() < 5.0 * std / n.sqrt(), "mean {mean}");
        assert!((sd - std).abs() < 5.0 * std / (2.0 * n).sqrt(), "std {sd}");
    }

    #[test]
    fn culled_scan_equals_brute_force_bit_for_bit() {
        // Random worlds and sensors, including sensors inside bounding circles and inside
        // ellipses, and odd beam counts: the cone and range culls never change a reading.
        use rand::Rng;
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        for rays in [1, 2, 3, 5, 7, 360, 1024] {
            let l = lidar(rays, 8.0, 0.0, 0);
            for _ in 0..40 {
                let world: Vec<Ellipse> = (0..rng.random_range(0..12))
                    .map(|_| {
                        let c =
                            Vec2::new(rng.random_range(-12.0..12.0), rng.random_range(-12.0..12.0));
                        let a = rng.random_range(0.05..4.0);
                        let b = rng.random_range(0.05..4.0);
                        Ellipse::new(c, a, b, rng.random_range(-4.0..4.0))
                    })
                    .collect();
                let o = Vec2::new(rng.random_range(-6.0..6.0), rng.random_range(-6.0..6.0));
                let s = l.scan(o, &world, 0, 1);
                for i in 0..rays {
                    let a = Scan::angle(i, rays);
                    let r = reference_range(o, Vec2::new(a.cos(), a.sin()), &world, 8.0);
                    assert_eq!(s.ranges[i].to_bits(), r.to_bits(), "rays {rays} beam {i}");
                }
            }
        }
    }
}
