//! Exact overlap area of a convex polygon and an ellipse (the audit's polygon check).

use super::*;

/// Signed area of `triangle(0, p, q) ∩ unit disc`.
pub(super) fn edge_disc_area(p: Vec2, q: Vec2) -> f64 {
    let d = q - p;
    let a = d.norm_squared();
    // The line p + t d is inside the disc for t in [t1, t2] (empty when it misses or touches).
    let (mut t1, mut t2) = (f64::INFINITY, f64::NEG_INFINITY);
    if a > 0.0 {
        let bq = p.dot(&d);
        let c = p.norm_squared() - 1.0;
        let disc = bq * bq - a * c;
        if disc > 0.0 {
            let sq = disc.sqrt();
            t1 = (-bq - sq) / a;
            t2 = (-bq + sq) / a;
        }
    } else {
        return 0.0;
    }
    let mut ts = [0.0; 4];
    let mut n = 1;
    for t in [t1, t2] {
        if t > 0.0 && t < 1.0 {
            ts[n] = t;
            n += 1;
        }
    }
    ts[n] = 1.0;
    let mut area = 0.0;
    for k in 0..n {
        let x = p + d * ts[k];
        let y = p + d * ts[k + 1];
        let mid = 0.5 * (ts[k] + ts[k + 1]);
        if mid >= t1 && mid <= t2 {
            area += 0.5 * cross(x, y);
        } else {
            area += 0.5 * cross(x, y).atan2(x.dot(&y));
        }
    }
    area
}

/// Exact area of the intersection of the unit disc at the origin with the polygon of
/// counter-clockwise `vertices` (any simple polygon; clockwise gives the negative). Sum over
/// edges of the signed area of `triangle(0, edge) ∩ disc`: a triangle piece where the edge is
/// inside the disc, a circular sector where it is outside. `O(n)`, no allocation.
pub fn convex_polygon_unit_disc_area(vertices: &[Vec2]) -> f64 {
    let n = vertices.len();
    if n < 3 {
        return 0.0;
    }
    (0..n)
        .map(|i| edge_disc_area(vertices[i], vertices[(i + 1) % n]))
        .sum()
}

/// Exact area of `polygon ∩ e`: the affine map to the ellipse's unit-disc frame scales areas by
/// `1/(a b)`, so the overlap is `a b` times [`convex_polygon_unit_disc_area`] of the mapped
/// vertices. Allocation-free.
pub fn polygon_ellipse_overlap_area(vertices: &[Vec2], e: &Ellipse) -> f64 {
    let (ea, eb) = e.semi_axes();
    let n = vertices.len();
    if n < 3 {
        return 0.0;
    }
    let map = |p: Vec2| {
        let q = e.to_local(p);
        Vec2::new(q.x / ea, q.y / eb)
    };
    let area: f64 = (0..n)
        .map(|i| edge_disc_area(map(vertices[i]), map(vertices[(i + 1) % n])))
        .sum();
    area * ea * eb
}
