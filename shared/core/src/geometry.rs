//! Exact planar geometry: rotated ellipses (2.16, 3.8), distances from points and segments
//! to ellipses, ray casting, triangles and convex polygons.
//!
//! Every function here is exact up to floating-point rounding (no sampling), and allocation-free
//! unless it returns a collection.
//!
//! The point-segment distance and the point-in-triangle test are parry2d's
//! ([`parry2d_f64::shape::Segment`], [`parry2d_f64::utils::point_in_triangle`]); the ellipse
//! code is ours, as parry has no ellipse shape. The convex polygon keeps its own half-planes
//! (parry's `ConvexPolygon` has no per-edge tolerance, and its clipping and area give other
//! bits than the free space's polygons were built with).

use crate::Vec2;
use parry2d_f64::query::PointQuery;
use parry2d_f64::shape::Segment;
use parry2d_f64::utils::point_in_triangle::is_point_in_triangle;

/// `p` as parry2d's point type (a glam vector; the core's points are nalgebra's).
#[inline]
pub fn to_parry(p: Vec2) -> parry2d_f64::math::Vector {
    parry2d_f64::math::Vector::new(p.x, p.y)
}

/// A rotated ellipse `{x : (X/a)^2 + (Y/b)^2 <= 1}` with `X, Y` the coordinates of (3.8):
/// `X = (x-x0) cos(angle) + (y-y0) sin(angle)`, `Y = (y-y0) cos(angle) - (x-x0) sin(angle)`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Ellipse {
    center: Vec2,
    a: f64,
    b: f64,
    angle: f64,
    cos: f64,
    sin: f64,
}

impl Ellipse {
    /// An ellipse with semi-axis `a` along the rotated x axis and `b` along the rotated y axis.
    /// The caller guarantees `a > 0`, `b > 0` and finite values (the scenario loader checks this).
    pub fn new(center: Vec2, a: f64, b: f64, angle: f64) -> Self {
        Self {
            center,
            a,
            b,
            angle,
            cos: angle.cos(),
            sin: angle.sin(),
        }
    }

    /// Centre of the ellipse.
    pub fn center(&self) -> Vec2 {
        self.center
    }

    /// Semi-axes `(a, b)`.
    pub fn semi_axes(&self) -> (f64, f64) {
        (self.a, self.b)
    }

    /// Rotation angle in radians, counter-clockwise from x.
    pub fn angle(&self) -> f64 {
        self.angle
    }

    /// Radius of the smallest circle about the centre that contains the ellipse.
    pub fn bounding_radius(&self) -> f64 {
        self.a.max(self.b)
    }

    /// World point to the ellipse frame (3.8).
    #[inline]
    pub fn to_local(&self, p: Vec2) -> Vec2 {
        let d = p - self.center;
        Vec2::new(
            d.x * self.cos + d.y * self.sin,
            d.y * self.cos - d.x * self.sin,
        )
    }

    /// World direction to the ellipse frame (rotation only).
    #[inline]
    pub fn dir_to_local(&self, d: Vec2) -> Vec2 {
        Vec2::new(
            d.x * self.cos + d.y * self.sin,
            d.y * self.cos - d.x * self.sin,
        )
    }

    /// Ellipse-frame point to world.
    #[inline]
    pub fn to_world(&self, q: Vec2) -> Vec2 {
        self.center
            + Vec2::new(
                q.x * self.cos - q.y * self.sin,
                q.x * self.sin + q.y * self.cos,
            )
    }

    /// The implicit function `(X/a)^2 + (Y/b)^2`: below 1 inside, 1 on the boundary.
    #[inline]
    pub fn implicit(&self, p: Vec2) -> f64 {
        let q = self.to_local(p);
        (q.x / self.a).powi(2) + (q.y / self.b).powi(2)
    }

    /// True if `p` is in the closed ellipse.
    #[inline]
    pub fn contains(&self, p: Vec2) -> bool {
        self.implicit(p) <= 1.0
    }

    /// Boundary point at parameter `theta`: `(a cos theta, b sin theta)` in the ellipse frame.
    pub fn boundary_point(&self, theta: f64) -> Vec2 {
        self.to_world(Vec2::new(self.a * theta.cos(), self.b * theta.sin()))
    }

    /// Exact signed Euclidean distance from `p` to the boundary: positive outside, negative
    /// inside, 0 on it. Robust bisection of Eberly's root function; about 100 flops.
    pub fn signed_distance(&self, p: Vec2) -> f64 {
        let (d, _) = self.closest_boundary_point(p);
        if self.implicit(p) < 1.0 { -d } else { d }
    }

    /// Unsigned distance from `p` to the boundary and the closest boundary point (world frame).
    pub fn closest_boundary_point(&self, p: Vec2) -> (f64, Vec2) {
        let q = self.to_local(p);
        // Work with e0 >= e1 and the point in the first quadrant.
        let swap = self.a < self.b;
        let (e0, e1, y0, y1) = if swap {
            (self.b, self.a, q.y.abs(), q.x.abs())
        } else {
            (self.a, self.b, q.x.abs(), q.y.abs())
        };
        let (d, x0, x1) = point_ellipse_first_quadrant(e0, e1, y0, y1);
        let (lx, ly) = if swap { (x1, x0) } else { (x0, x1) };
        let local = Vec2::new(lx.copysign(q.x), ly.copysign(q.y));
        (d, self.to_world(local))
    }

    /// First hit of the ray `origin + t * dir` (`t >= 0`, `dir` need not be unit) on the closed
    /// ellipse, as the parameter `t`. `Some(0.0)` when the origin is inside; `None` on a miss.
    #[inline]
    pub fn ray_hit(&self, origin: Vec2, dir: Vec2) -> Option<f64> {
        let o = self.to_local(origin);
        let d = self.dir_to_local(dir);
        let (ox, oy) = (o.x / self.a, o.y / self.b);
        let (dx, dy) = (d.x / self.a, d.y / self.b);
        let c = ox * ox + oy * oy - 1.0;
        if c <= 0.0 {
            return Some(0.0);
        }
        let bq = ox * dx + oy * dy;
        if bq >= 0.0 {
            return None;
        }
        let aq = dx * dx + dy * dy;
        let disc = bq * bq - aq * c;
        if disc < 0.0 {
            return None;
        }
        // Stable root: t = c / (-b + sqrt(disc)).
        Some(c / (-bq + disc.sqrt()))
    }

    /// True if the closed segment `p0-p1` meets the closed ellipse.
    pub fn segment_intersects(&self, p0: Vec2, p1: Vec2) -> bool {
        // In the frame where the ellipse is the unit disc (an affine map, so it preserves
        // incidence), the question is whether the segment comes within 1 of the origin.
        let q0 = self.to_local(p0);
        let q1 = self.to_local(p1);
        let s0 = Vec2::new(q0.x / self.a, q0.y / self.b);
        let s1 = Vec2::new(q1.x / self.a, q1.y / self.b);
        point_segment_distance(Vec2::zeros(), s0, s1) <= 1.0
    }

    /// Exact distance between the closed segment `p0-p1` and the ellipse: 0 if they meet.
    ///
    /// The minimum is attained either at an endpoint (exact point distance) or at an interior
    /// point whose nearest ellipse point has its tangent parallel to the segment; there are two
    /// such ellipse points, computed in closed form. Cost: two point distances and two atan2.
    pub fn segment_distance(&self, p0: Vec2, p1: Vec2) -> f64 {
        if self.segment_intersects(p0, p1) {
            return 0.0;
        }
        let mut best = self
            .closest_boundary_point(p0)
            .0
            .min(self.closest_boundary_point(p1).0);
        let d = p1 - p0;
        let len2 = d.norm_squared();
        if len2 <= f64::MIN_POSITIVE {
            return best;
        }
        let u = self.dir_to_local(d);
        // Tangent (-a sin t, b cos t) parallel to u  <=>  a uy sin t + b ux cos t = 0.
        let theta = (-self.b * u.x).atan2(self.a * u.y);
        for th in [theta, theta + std::f64::consts::PI] {
            let q = self.boundary_point(th);
            let t = (q - p0).dot(&d) / len2;
            if t > 0.0 && t < 1.0 {
                let perp = cross(d, q - p0).abs() / len2.sqrt();
                best = best.min(perp);
            }
        }
        best
    }
}

/// Eberly's robust point-to-ellipse distance, ellipse axes `e0 >= e1 > 0`, point `(y0, y1)` in
/// the first quadrant. Returns the distance and the closest point `(x0, x1)`.
fn point_ellipse_first_quadrant(e0: f64, e1: f64, y0: f64, y1: f64) -> (f64, f64, f64) {
    if y1 > 0.0 {
        if y0 > 0.0 {
            let z0 = y0 / e0;
            let z1 = y1 / e1;
            let g = z0 * z0 + z1 * z1 - 1.0;
            if g != 0.0 {
                let r0 = (e0 / e1) * (e0 / e1);
                let sbar = get_root(r0, z0, z1, g);
                let x0 = r0 * y0 / (sbar + r0);
                let x1 = y1 / (sbar + 1.0);
                let d = ((x0 - y0).powi(2) + (x1 - y1).powi(2)).sqrt();
                (d, x0, x1)
            } else {
                (0.0, y0, y1)
            }
        } else {
            ((y1 - e1).abs(), 0.0, e1)
        }
    } else {
        let numer0 = e0 * y0;
        let denom0 = e0 * e0 - e1 * e1;
        if numer0 < denom0 {
            let xde0 = numer0 / denom0;
            let x0 = e0 * xde0;
            let x1 = e1 * (1.0 - xde0 * xde0).max(0.0).sqrt();
            let d = ((x0 - y0).powi(2) + x1 * x1).sqrt();
            (d, x0, x1)
        } else {
            ((y0 - e0).abs(), e0, 0.0)
        }
    }
}

fn get_root(r0: f64, z0: f64, z1: f64, g: f64) -> f64 {
    let n0 = r0 * z0;
    let mut s0 = z1 - 1.0;
    let mut s1 = if g < 0.0 { 0.0 } else { n0.hypot(z1) - 1.0 };
    let mut s = 0.0;
    for _ in 0..200 {
        s = 0.5 * (s0 + s1);
        if s == s0 || s == s1 {
            break;
        }
        let ratio0 = n0 / (s + r0);
        let ratio1 = z1 / (s + 1.0);
        let gs = ratio0 * ratio0 + ratio1 * ratio1 - 1.0;
        if gs > 0.0 {
            s0 = s;
        } else if gs < 0.0 {
            s1 = s;
        } else {
            break;
        }
    }
    s
}

/// z-component of the 2-D cross product `a x b`.
#[inline]
pub fn cross(a: Vec2, b: Vec2) -> f64 {
    a.x * b.y - a.y * b.x
}

/// Distance from `p` to the closed segment `a-b` (parry2d's segment projection).
#[inline]
pub fn point_segment_distance(p: Vec2, a: Vec2, b: Vec2) -> f64 {
    if a == b {
        // A point; parry asserts a segment of positive length when `p` is NaN.
        return (a - p).norm();
    }
    Segment::new(to_parry(a), to_parry(b)).distance_to_local_point(to_parry(p), true)
}

/// True if any of `points` lies in the closed triangle `a, b, c` ([`point_in_triangle`]). A
/// point outside the triangle's bounding box is outside the closed triangle, so only the points
/// in the box (and every non-finite one, or all when a vertex is not finite) take the exact test.
pub fn any_in_triangle(points: &[Vec2], a: Vec2, b: Vec2, c: Vec2) -> bool {
    let lo = a.inf(&b).inf(&c);
    let hi = a.sup(&b).sup(&c);
    let boxed = lo.x.is_finite() && lo.y.is_finite() && hi.x.is_finite() && hi.y.is_finite();
    points.iter().any(|&p| {
        // A non-finite point takes the exact test (which counts it in).
        let outside = p.x.is_finite()
            && p.y.is_finite()
            && (p.x < lo.x || p.x > hi.x || p.y < lo.y || p.y > hi.y);
        !(boxed && outside) && point_in_triangle(p, a, b, c)
    })
}

/// True if `p` lies in the closed triangle `a, b, c` (either orientation; parry2d's
/// orientation test). A degenerate (collinear) triangle contains exactly the points of its
/// longest side. A non-finite coordinate counts as inside (parry's test panics on the NaN it
/// makes; a reading of unknown position blocks the triangle).
pub fn point_in_triangle(p: Vec2, a: Vec2, b: Vec2, c: Vec2) -> bool {
    if ![p, a, b, c]
        .iter()
        .all(|v| v.x.is_finite() && v.y.is_finite())
    {
        return true;
    }
    // `None` when every orientation is zero; then the triangle is degenerate as well.
    let inside = is_point_in_triangle(to_parry(p), to_parry(a), to_parry(b), to_parry(c));
    if inside == Some(false) {
        return false;
    }
    if cross(b - a, c - a) != 0.0 {
        return true;
    }
    // Degenerate: all three orientations are zero only for points on the supporting line.
    let longest = [(a, b), (b, c), (c, a)]
        .into_iter()
        .max_by(|x, y| {
            (x.1 - x.0)
                .norm_squared()
                .total_cmp(&(y.1 - y.0).norm_squared())
        })
        .unwrap_or((a, b));
    point_segment_distance(p, longest.0, longest.1) == 0.0
}

/// A half-plane `n . x <= b`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Halfspace {
    /// Outward normal (unit length when built by [`ConvexPolygon::from_ccw`]).
    pub n: Vec2,
    /// Offset.
    pub b: f64,
}

impl Halfspace {
    /// Signed slack `n . p - b`: negative strictly inside.
    #[inline]
    pub fn eval(&self, p: Vec2) -> f64 {
        self.n.dot(&p) - self.b
    }
}

/// A convex polygon kept both as counter-clockwise vertices and as half-planes
/// `A x <= b` (one per edge, unit outward normals).
#[derive(Clone, Debug, PartialEq, Default)]
pub struct ConvexPolygon {
    /// Vertices in counter-clockwise order, no repetition of the first.
    pub vertices: Vec<Vec2>,
    /// One half-plane per edge `vertices[i] -> vertices[i+1]`.
    pub halfspaces: Vec<Halfspace>,
}

impl ConvexPolygon {
    /// Builds the half-planes of a counter-clockwise convex vertex list. Edges shorter than
    /// 1e-12 are skipped. The caller guarantees convexity (see [`ConvexPolygon::is_convex`]).
    pub fn from_ccw(vertices: Vec<Vec2>) -> Self {
        let n = vertices.len();
        let mut halfspaces = Vec::with_capacity(n);
        for i in 0..n {
            let a = vertices[i];
            let b = vertices[(i + 1) % n];
            let e = b - a;
            let len = e.norm();
            if len < 1e-12 {
                continue;
            }
            let normal = Vec2::new(e.y, -e.x) / len;
            halfspaces.push(Halfspace {
                n: normal,
                b: normal.dot(&a),
            });
        }
        Self {
            vertices,
            halfspaces,
        }
    }

    /// Builds a polygon from half-planes by clipping a large box; vertices are recomputed.
    /// Returns an empty polygon when the half-planes have an empty intersection.
    pub fn from_halfspaces(halfspaces: Vec<Halfspace>, bound: f64) -> Self {
        let mut poly = vec![
            Vec2::new(-bound, -bound),
            Vec2::new(bound, -bound),
            Vec2::new(bound, bound),
            Vec2::new(-bound, bound),
        ];
        for h in &halfspaces {
            poly = clip_by_halfspace(&poly, h);
            if poly.is_empty() {
                break;
            }
        }
        Self {
            vertices: poly,
            halfspaces,
        }
    }

    /// Max over half-planes of `n . p - b`: <= 0 inside or on the boundary.
    pub fn max_violation(&self, p: Vec2) -> f64 {
        self.halfspaces
            .iter()
            .map(|h| h.eval(p))
            .fold(f64::NEG_INFINITY, f64::max)
    }

    /// True if `p` is inside up to `tol` (a point at distance `tol` outside an edge passes).
    pub fn contains(&self, p: Vec2, tol: f64) -> bool {
        !self.halfspaces.is_empty() && self.max_violation(p) <= tol
    }

    /// Area (shoelace).
    pub fn area(&self) -> f64 {
        polygon_area(&self.vertices)
    }

    /// True if the vertex list is strictly convex counter-clockwise up to `tol` in the
    /// cross products of consecutive edges.
    pub fn is_convex(&self, tol: f64) -> bool {
        let n = self.vertices.len();
        if n < 3 {
            return false;
        }
        (0..n).all(|i| {
            let a = self.vertices[i];
            let b = self.vertices[(i + 1) % n];
            let c = self.vertices[(i + 2) % n];
            cross(b - a, c - b) >= -tol
        })
    }
}

/// Signed area of a simple polygon (positive when counter-clockwise).
pub fn polygon_area(vertices: &[Vec2]) -> f64 {
    let n = vertices.len();
    if n < 3 {
        return 0.0;
    }
    0.5 * (0..n)
        .map(|i| cross(vertices[i], vertices[(i + 1) % n]))
        .sum::<f64>()
}

/// Sutherland-Hodgman clip of a convex polygon by one half-plane.
pub fn clip_by_halfspace(poly: &[Vec2], h: &Halfspace) -> Vec<Vec2> {
    let n = poly.len();
    let mut out = Vec::with_capacity(n + 1);
    for i in 0..n {
        let p = poly[i];
        let q = poly[(i + 1) % n];
        let fp = h.eval(p);
        let fq = h.eval(q);
        if fp <= 0.0 {
            out.push(p);
        }
        if (fp < 0.0 && fq > 0.0) || (fp > 0.0 && fq < 0.0) {
            let t = fp / (fp - fq);
            out.push(p + (q - p) * t);
        }
    }
    out
}

/// Outward unit normal of `e` at the boundary point `q` (the normalised gradient of
/// [`Ellipse::implicit`]); at a boundary point it is also the gradient of
/// [`Ellipse::signed_distance`] at every point whose closest boundary point is `q`.
/// Falls back to the rotated x axis if `q` is the centre (never the case on the boundary).
pub fn ellipse_outward_normal(e: &Ellipse, q: Vec2) -> Vec2 {
    let l = e.to_local(q);
    let (a, b) = e.semi_axes();
    let g = Vec2::new(l.x / (a * a), l.y / (b * b));
    let n = g.norm();
    let local = if n > 0.0 { g / n } else { Vec2::new(1.0, 0.0) };
    let (c, s) = (e.angle().cos(), e.angle().sin());
    Vec2::new(local.x * c - local.y * s, local.x * s + local.y * c)
}

/// Signed distance from a point to an ellipse with its gradient.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PointEllipseClosest {
    /// Exact signed distance, as [`Ellipse::signed_distance`]: positive outside.
    pub distance: f64,
    /// The closest boundary point.
    pub ellipse_point: Vec2,
    /// Outward unit normal at `ellipse_point`: the gradient of the signed distance.
    pub normal: Vec2,
}

/// Exact signed distance from `p` to `e`, the closest boundary point and the gradient
/// (outward normal there). Cost: one [`Ellipse::closest_boundary_point`].
pub fn point_ellipse_closest(e: &Ellipse, p: Vec2) -> PointEllipseClosest {
    let (d, q) = e.closest_boundary_point(p);
    let distance = if e.implicit(p) < 1.0 { -d } else { d };
    PointEllipseClosest {
        distance,
        ellipse_point: q,
        normal: ellipse_outward_normal(e, q),
    }
}

/// Closest points between a closed segment and an ellipse, with a signed distance.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SegmentEllipseClosest {
    /// When the segment misses the ellipse: the exact segment-ellipse distance (as
    /// [`Ellipse::segment_distance`]). When they meet: a penetration measure `<= 0`,
    /// `-(1 - r) * min(a, b)` with `r` the distance from the centre to the segment in the
    /// ellipse frame scaled to the unit disc (`r = 1` touching, `r = 0` through the centre).
    /// Continuous in `p0, p1`, 1-Lipschitz in each endpoint.
    pub distance: f64,
    /// Parameter `t*` of the minimising segment point.
    pub t: f64,
    /// The minimising segment point `s* = p0 + t* (p1 - p0)`: the segment point nearest the
    /// ellipse when apart, the one of least implicit value (deepest in the scaled frame) when
    /// they meet.
    pub segment_point: Vec2,
    /// The boundary point `q*` closest to `s*` when apart; when they meet, the boundary
    /// point on the ray from the centre through `s*` in the scaled frame.
    pub ellipse_point: Vec2,
    /// `n`, the gradient of `distance` with respect to the segment point: the outward unit
    /// normal at `q*` when apart, `min(a, b)` times the gradient of the scaled radius when they
    /// meet (length <= 1). By the envelope theorem the gradient of `distance` is
    /// `(1 - t*) n` with respect to `p0` and `t* n` with respect to `p1`.
    pub normal: Vec2,
}

/// Signed segment-ellipse distance with its minimising points (see [`SegmentEllipseClosest`]).
///
/// When the segment misses the ellipse the minimum is attained at an endpoint or at the
/// projection of one of the two boundary points whose tangent is parallel to the segment; every
/// candidate is an attained distance `|s - q|`, so the smallest is exact (closed form, as
/// [`Ellipse::segment_distance`]). When they meet, the largest Euclidean depth along the
/// segment is not used: its maximiser sits on the ellipse's medial axis, where the nearest
/// boundary point, hence the gradient, jumps from one side to the other. The scaled-frame
/// measure is smooth there and its gradient pushes the segment out on the side of the
/// shorter chord. Cost: at most three point distances.
pub fn segment_ellipse_closest(e: &Ellipse, p0: Vec2, p1: Vec2) -> SegmentEllipseClosest {
    let d = p1 - p0;
    let len2 = d.norm_squared();
    let at = |t: f64| {
        let s = p0 + d * t;
        let pc = point_ellipse_closest(e, s);
        SegmentEllipseClosest {
            distance: pc.distance,
            t,
            segment_point: s,
            ellipse_point: pc.ellipse_point,
            normal: pc.normal,
        }
    };
    if len2 <= f64::MIN_POSITIVE {
        return at(0.0);
    }
    if !e.segment_intersects(p0, p1) {
        let c0 = at(0.0);
        let c1 = at(1.0);
        let mut best = if c1.distance < c0.distance { c1 } else { c0 };
        let u = e.dir_to_local(d);
        let (a, b) = e.semi_axes();
        let theta = (-b * u.x).atan2(a * u.y);
        for th in [theta, theta + std::f64::consts::PI] {
            let q = e.boundary_point(th);
            let t = (q - p0).dot(&d) / len2;
            if t > 0.0 && t < 1.0 {
                let s = p0 + d * t;
                let dist = (s - q).norm();
                if dist < best.distance {
                    best = SegmentEllipseClosest {
                        distance: dist,
                        t,
                        segment_point: s,
                        ellipse_point: q,
                        normal: ellipse_outward_normal(e, q),
                    };
                }
            }
        }
        return best;
    }
    // They meet: distance from the centre to the segment in the frame where the ellipse is
    // the unit disc.
    let (a, b) = e.semi_axes();
    let l0 = e.to_local(p0);
    let l1 = e.to_local(p1);
    let s0 = Vec2::new(l0.x / a, l0.y / b);
    let s1 = Vec2::new(l1.x / a, l1.y / b);
    let sd = s1 - s0;
    let sl2 = sd.norm_squared();
    let t = if sl2 > 0.0 {
        (-s0.dot(&sd) / sl2).clamp(0.0, 1.0)
    } else {
        0.0
    };
    let c = s0 + sd * t;
    let r = c.norm();
    // Unit direction from the centre in the scaled frame; through the centre, the left normal.
    let u = if r > 1e-12 {
        c / r
    } else if sl2 > 0.0 {
        Vec2::new(-sd.y, sd.x) / sl2.sqrt()
    } else {
        Vec2::new(1.0, 0.0)
    };
    let m = a.min(b);
    let (cs, sn) = (e.angle().cos(), e.angle().sin());
    let rot = |v: Vec2| Vec2::new(v.x * cs - v.y * sn, v.x * sn + v.y * cs);
    SegmentEllipseClosest {
        distance: -(1.0 - r) * m,
        t,
        segment_point: p0 + d * t,
        ellipse_point: e.center() + rot(Vec2::new(u.x * a, u.y * b)),
        normal: rot(Vec2::new(u.x / a, u.y / b)) * m,
    }
}

#[cfg(test)]
mod parry_check;

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;
    use std::f64::consts::PI;

    fn sampled_distance(e: &Ellipse, p: Vec2, n: usize) -> f64 {
        (0..n)
            .map(|i| (e.boundary_point(2.0 * PI * i as f64 / n as f64) - p).norm())
            .fold(f64::INFINITY, f64::min)
    }

    #[test]
    fn circle_distance_is_radial() {
        let e = Ellipse::new(Vec2::new(1.0, 2.0), 2.0, 2.0, 0.3);
        assert!((e.signed_distance(Vec2::new(5.0, 2.0)) - 2.0).abs() < 1e-12);
        assert!((e.signed_distance(Vec2::new(1.5, 2.0)) + 1.5).abs() < 1e-12);
        assert!((e.signed_distance(Vec2::new(1.0, 2.0)) + 2.0).abs() < 1e-12);
    }

    #[test]
    fn ray_hits_axis_aligned() {
        let e = Ellipse::new(Vec2::new(5.0, 0.0), 1.0, 2.0, 0.0);
        let t = e.ray_hit(Vec2::zeros(), Vec2::new(1.0, 0.0));
        assert!((t.unwrap_or(f64::NAN) - 4.0).abs() < 1e-12);
        assert!(e.ray_hit(Vec2::zeros(), Vec2::new(-1.0, 0.0)).is_none());
        assert!(e.ray_hit(Vec2::zeros(), Vec2::new(0.0, 1.0)).is_none());
    }

    /// The bounding-box prefilter never changes the answer: random, degenerate and non-finite
    /// triangles and points, points on the edges' lines and at the vertices.
    #[test]
    fn any_in_triangle_is_the_exact_test_on_every_point() {
        use rand::{Rng, SeedableRng};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(23);
        let pick = |rng: &mut rand_chacha::ChaCha8Rng| {
            Vec2::new(
                f64::from(rng.random_range(-4i32..=4)) * 0.5,
                f64::from(rng.random_range(-4i32..=4)) * 0.5,
            )
        };
        let mut inside = 0;
        for k in 0..4000 {
            let (a, b) = (pick(&mut rng), pick(&mut rng));
            let c = match k % 4 {
                0 => a + (b - a) * 2.0,
                1 => Vec2::new(f64::NAN, 1.0),
                _ => pick(&mut rng),
            };
            let mut points: Vec<Vec2> = (0..6).map(|_| pick(&mut rng)).collect();
            points.extend([a, b, (a + b) * 0.5, a + (b - a) * 1.5]);
            if k % 7 == 0 {
                points.push(Vec2::new(f64::NAN, 0.0));
            }
            for p in &points {
                let one = std::slice::from_ref(p);
                assert_eq!(
                    any_in_triangle(one, a, b, c),
                    point_in_triangle(*p, a, b, c),
                    "{p:?} in {a:?} {b:?} {c:?}"
                );
                inside += usize::from(point_in_triangle(*p, a, b, c));
            }
            let exact = points.iter().any(|&p| point_in_triangle(p, a, b, c));
            assert_eq!(any_in_triangle(&points, a, b, c), exact);
        }
        assert!(inside > 1000, "{inside}");
    }

    #[test]
    fn degenerate_triangle() {
        let a = Vec2::new(0.0, 0.0);
        let b = Vec2::new(1.0, 1.0);
        let c = Vec2::new(2.0, 2.0);
        assert!(point_in_triangle(Vec2::new(1.5, 1.5), a, b, c));
        assert!(!point_in_triangle(Vec2::new(1.5, 1.4), a, b, c));
    }

    #[test]
    fn triangle_is_closed_in_either_orientation() {
        let (a, b, c) = (
            Vec2::new(0.0, 0.0),
            Vec2::new(2.0, 0.0),
            Vec2::new(0.0, 2.0),
        );
        for (a, b, c) in [(a, b, c), (a, c, b)] {
            for p in [a, b, c, (a + b) / 2.0, (b + c) / 2.0, Vec2::new(0.5, 0.5)] {
                assert!(point_in_triangle(p, a, b, c), "{p:?}");
            }
            for p in [
                Vec2::new(1.0, -1e-12),
                Vec2::new(1.0 + 1e-12, 1.0),
                Vec2::new(3.0, 3.0),
            ] {
                assert!(!point_in_triangle(p, a, b, c), "{p:?}");
            }
        }
        // A point triangle contains its point only; a non-finite point counts as inside.
        assert!(point_in_triangle(a, a, a, a));
        assert!(!point_in_triangle(b, a, a, a));
        assert!(point_in_triangle(Vec2::new(f64::NAN, 0.0), a, b, c));
    }

    #[test]
    fn segment_distance_by_region() {
        let (a, b) = (Vec2::new(1.0, 1.0), Vec2::new(4.0, 1.0));
        assert_eq!(point_segment_distance(Vec2::new(0.0, 1.0), a, b), 1.0);
        assert_eq!(point_segment_distance(Vec2::new(6.0, 1.0), a, b), 2.0);
        assert_eq!(point_segment_distance(Vec2::new(2.5, -2.0), a, b), 3.0);
        assert_eq!(point_segment_distance(Vec2::new(2.5, 1.0), a, b), 0.0);
        assert_eq!(point_segment_distance(Vec2::new(1.0, 4.0), a, a), 3.0);
        // A NaN point on a point segment is NaN, not a panic.
        assert!(point_segment_distance(Vec2::new(f64::NAN, 0.0), a, a).is_nan());
        assert!(point_segment_distance(Vec2::new(f64::NAN, 0.0), a, b).is_nan());
    }

    fn arb_ellipse() -> impl Strategy<Value = Ellipse> {
        (
            -5.0..5.0f64,
            -5.0..5.0f64,
            0.05..4.0f64,
            0.05..4.0f64,
            -PI..PI,
        )
            .prop_map(|(x, y, a, b, t)| Ellipse::new(Vec2::new(x, y), a, b, t))
    }

    fn arb_point() -> impl Strategy<Value = Vec2> {
        (-10.0..10.0f64, -10.0..10.0f64).prop_map(|(x, y)| Vec2::new(x, y))
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(500))]

        #[test]
        fn point_distance_matches_dense_sampling(e in arb_ellipse(), p in arb_point()) {
            let d = e.signed_distance(p);
            let s = sampled_distance(&e, p, 20_000);
            // The nearest sample is within half a sample spacing of the true closest point.
            let (a, b) = e.semi_axes();
            let h = 2.0 * PI * a.max(b) / 20_000.0;
            prop_assert!(d.abs() <= s + 1e-9);
            prop_assert!(s - d.abs() <= 0.5 * h + 1e-9, "exact {} sampled {}", d, s);
            prop_assert_eq!(d < 0.0, e.implicit(p) < 1.0);
            let (_, q) = e.closest_boundary_point(p);
            prop_assert!((e.implicit(q) - 1.0).abs() < 1e-9);
        }

        #[test]
        fn segment_distance_matches_dense_sampling(e in arb_ellipse(), p0 in arb_point(), p1 in arb_point()) {
            let d = e.segment_distance(p0, p1);
            let n = 2000;
            let mut best = f64::INFINITY;
            let mut meets = false;
            for i in 0..=n {
                let p = p0 + (p1 - p0) * (i as f64 / n as f64);
                let sd = e.signed_distance(p);
                meets |= sd <= 0.0;
                best = best.min(sd.max(0.0));
            }
            prop_assert!(d <= best + 1e-9, "exact {} sampled {}", d, best);
            let step = (p1 - p0).norm() / n as f64;
            prop_assert!(best - d <= step + 1e-9);
            if meets { prop_assert_eq!(d, 0.0); }
            prop_assert_eq!(d == 0.0, e.segment_intersects(p0, p1));
        }

        #[test]
        fn ray_hit_lies_on_boundary(e in arb_ellipse(), o in arb_point(), th in -PI..PI) {
            let dir = Vec2::new(th.cos(), th.sin());
            match e.ray_hit(o, dir) {
                Some(t) if t > 0.0 => {
                    prop_assert!((e.implicit(o + dir * t) - 1.0).abs() < 1e-7);
                    // Nothing before it: sample the ray up to t.
                    for i in 0..200 {
                        let s = t * i as f64 / 200.0;
                        prop_assert!(e.implicit(o + dir * s) >= 1.0 - 1e-9);
                    }
                }
                Some(_) => prop_assert!(e.contains(o)),
                None => {
                    for i in 0..400 {
                        let s = 30.0 * i as f64 / 400.0;
                        prop_assert!(e.implicit(o + dir * s) > 1.0 - 1e-9);
                    }
                }
            }
        }
    }
}
