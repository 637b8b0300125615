//! Paths for path following (thesis 3.34-3.36, 3.65, 3.68): a polyline sampled every `tau`
//! metres, with the segment each sample belongs to (the vector iota of 3.68).

use crate::Vec2;
use serde::{Deserialize, Serialize};

/// A sampled path `Gamma` (3.34).
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Path {
    /// The samples `s_0 .. s_MP`: every `tau` metres along the polyline, the first at its first
    /// vertex and the last at its last vertex (the last spacing may be shorter, Remark 2).
    pub points: Vec<Vec2>,
    /// `segment[k]`: index of the polyline segment sample `k` lies on (iota of 3.68).
    pub segment: Vec<usize>,
    /// `vertex_index[v]`: sample index of polyline vertex `v`.
    pub vertex_index: Vec<usize>,
}

impl Path {
    /// Samples the polyline through `vertices` every `tau` metres of arc length: the samples
    /// keep the spacing `tau` across corners (the mu coefficients of 3.35 place the first
    /// sample after a corner exactly `tau` from the previous one, measured along the path), and
    /// every vertex is itself a sample so targets are hit exactly. Repeated vertices are kept
    /// as zero-length segments.
    pub fn sample(vertices: &[Vec2], tau: f64) -> Path {
        let mut points = Vec::new();
        let mut segment = Vec::new();
        let mut vertex_index = Vec::new();
        let Some(&first) = vertices.first() else {
            return Path::default();
        };
        let tau = if tau > 0.0 { tau } else { 0.5 };
        points.push(first);
        segment.push(0);
        vertex_index.push(0);
        for (k, w) in vertices.windows(2).enumerate() {
            let (a, b) = (w[0], w[1]);
            let len = (b - a).norm();
            if len > 1e-12 {
                let dir = (b - a) / len;
                let count = (len / tau).ceil() as usize;
                for m in 1..count {
                    points.push(a + dir * (tau * m as f64));
                    segment.push(k);
                }
                points.push(b);
                segment.push(k);
            }
            vertex_index.push(points.len() - 1);
        }
        Path {
            points,
            segment,
            vertex_index,
        }
    }

    /// Number of samples.
    pub fn len(&self) -> usize {
        self.points.len()
    }

    /// True when there are no samples.
    pub fn is_empty(&self) -> bool {
        self.points.is_empty()
    }

    /// Index of the last sample.
    pub fn last_index(&self) -> usize {
        self.points.len().saturating_sub(1)
    }

    /// Sample `k`, clamped to the last one.
    pub fn at(&self, k: usize) -> Vec2 {
        self.points[k.min(self.last_index())]
    }

    /// Index of the sample nearest to `p`.
    pub fn nearest(&self, p: Vec2) -> usize {
        let mut best = 0;
        let mut dist = f64::INFINITY;
        for (k, q) in self.points.iter().enumerate() {
            let d = (q - p).norm_squared();
            if d < dist {
                dist = d;
                best = k;
            }
        }
        best
    }
}

/// The goal index vector `t` of 3.36 / 3.70 for a chain of `nd` drones on a path from the
/// ground station: drone `i` (leader = 0) gets `t_bar + spacing (nd - 1 - i)`, each index
/// clamped to `caps[i]` (the sample of the drone's own target, so no drone is sent past it).
/// `t_bar` is chosen so that the goals best match the current positions (least squares over
/// the drones), which reproduces the thesis's "well spaced in the first iteration".
pub fn initial_indices(
    path: &Path,
    positions: &[Vec2],
    caps: &[usize],
    spacing: usize,
) -> Vec<usize> {
    let nd = positions.len();
    let mut best = (f64::INFINITY, 0usize);
    for t_bar in 0..=path.last_index() {
        let cost: f64 = (0..nd)
            .map(|i| {
                let k = (t_bar + spacing * (nd - 1 - i)).min(caps[i]);
                (path.at(k) - positions[i]).norm_squared()
            })
            .sum();
        if cost < best.0 {
            best = (cost, t_bar);
        }
    }
    (0..nd)
        .map(|i| (best.1 + spacing * (nd - 1 - i)).min(caps[i]))
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn samples_are_tau_apart_and_hit_vertices() {
        let v = [
            Vec2::new(0.0, 0.0),
            Vec2::new(2.2, 0.0),
            Vec2::new(2.2, 1.0),
        ];
        let p = Path::sample(&v, 0.5);
        assert_eq!(p.points[0], v[0]);
        assert_eq!(p.points[p.vertex_index[1]], v[1]);
        assert_eq!(*p.points.last().unwrap_or(&Vec2::zeros()), v[2]);
        for w in p.points.windows(2) {
            let d = (w[1] - w[0]).norm();
            assert!(d <= 0.5 + 1e-12 && d > 1e-9, "{d}");
        }
        // 2.2 m -> samples at 0.5, 1.0, 1.5, 2.0, 2.2; then 0.5, 1.0.
        assert_eq!(p.len(), 1 + 5 + 2);
        assert_eq!(p.segment, vec![0, 0, 0, 0, 0, 0, 1, 1]);
    }

    #[test]
    fn initial_indices_match_the_chain() {
        let v = [Vec2::new(0.0, 0.0), Vec2::new(10.0, 0.0)];
        let p = Path::sample(&v, 0.5);
        let pos = [
            Vec2::new(4.0, 0.0),
            Vec2::new(2.0, 0.0),
            Vec2::new(0.0, 0.0),
        ];
        let caps = [p.last_index(); 3];
        assert_eq!(initial_indices(&p, &pos, &caps, 4), vec![8, 4, 0]);
    }
}
