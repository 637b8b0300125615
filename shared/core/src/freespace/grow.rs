//! Polygon growth: the sector candidate lists, the seed's homothety, the vertex expansion and
//! the tent moves that unlock straight runs.

use super::*;

/// `i mod n`, without an integer division for `i < 2 n` (every ring index of the polygon
/// once `n >= 3`; a division costs more than the rest of a sector test).
#[inline(always)]
pub(super) fn wrap(i: usize, n: usize) -> usize {
    if i < n {
        i
    } else if i < 2 * n {
        i - n
    } else {
        i % n
    }
}

/// True if the closed disc `D(p, r)` meets the ray `{t u : t >= 0}`.
#[inline]
pub(super) fn disc_meets_ray(p: Vec2, u: Vec2, r: f64) -> bool {
    let t = u.dot(&p);
    if t > 0.0 {
        cross(u, p).abs() <= r
    } else {
        p.norm_squared() <= r * r
    }
}

/// For every reading, the sector cones its disc meets (sector `j` lies between rays `j` and
/// `j+1`); then the CSR lists per sector.
pub(super) fn build_sectors(rays: &[Vec2], w: &mut Work, r: f64) {
    let np = rays.len();
    // Sectors per radian: a product, not a division, per reading (the walk below corrects the
    // start either way).
    let per_rad = np as f64 / TAU;
    w.span.clear();
    w.sec_start.clear();
    w.sec_start.resize(np + 1, 0);
    // Consecutive readings of a scan mostly fall in one sector: start from the last one's when
    // the reading is in it (the walk's own stop test), else from its angle.
    let mut last = 0usize;
    for &p in &w.pts {
        let mut j = if cross(rays[last], p) >= 0.0 && cross(rays[wrap(last + 1, np)], p) <= 0.0 {
            last
        } else {
            ((approx_angle(p) * per_rad) as usize).min(np - 1)
        };
        for _ in 0..np {
            if cross(rays[j], p) < 0.0 {
                j = wrap(j + np - 1, np);
            } else if cross(rays[wrap(j + 1, np)], p) > 0.0 {
                j = wrap(j + 1, np);
            } else {
                break;
            }
        }
        // Walk down while the disc crosses the lower boundary ray, up likewise.
        let mut lo = 0usize;
        while lo + 1 < np && disc_meets_ray(p, rays[wrap(j + np - lo, np)], r) {
            lo += 1;
        }
        let mut hi = 0usize;
        while lo + hi + 1 < np && disc_meets_ray(p, rays[wrap(j + 1 + hi, np)], r) {
            hi += 1;
        }
        last = j;
        let first = wrap(j + np - lo, np);
        let count = lo + hi + 1;
        w.span.push((first as u32, count as u32));
        for k in 0..count {
            w.sec_start[wrap(first + k, np) + 1] += 1;
        }
    }
    for j in 0..np {
        w.sec_start[j + 1] += w.sec_start[j];
    }
    w.sec_items.clear();
    w.sec_items.resize(w.sec_start[np] as usize, 0);
    w.fill.clear();
    w.fill.extend_from_slice(&w.sec_start[..np]);
    for (idx, &(first, count)) in w.span.iter().enumerate() {
        for k in 0..count as usize {
            let s = wrap(first as usize + k, np);
            w.sec_items[w.fill[s] as usize] = idx as u32;
            w.fill[s] += 1;
        }
    }
}

#[inline]
pub(super) fn sector(w: &Work, j: usize) -> &[u32] {
    &w.sec_items[w.sec_start[j] as usize..w.sec_start[j + 1] as usize]
}

/// Largest `sigma` such that the polygon with radii `sigma * ellipse_radii` keeps every reading
/// at least `r` away (exact: the first contact of a reading's disc with a growing fan triangle
/// is at a scaled vertex or on the scaled outer edge).
pub(super) fn homothety_limit(rays: &[Vec2], w: &Work, r: f64) -> f64 {
    let np = rays.len();
    let mut best = f64::INFINITY;
    for j in 0..np {
        let jn = wrap(j + 1, np);
        let (u1, u2) = (rays[j], rays[jn]);
        let (rho1, rho2) = (w.ellipse_radii[j], w.ellipse_radii[jn]);
        let (v1, v2) = (u1 * rho1, u2 * rho2);
        let e = v2 - v1;
        let el = e.norm();
        if el <= 0.0 {
            continue;
        }
        let n = Vec2::new(e.y, -e.x) / el;
        let bb = n.dot(&v1);
        let e2 = e.norm_squared();
        for &idx in sector(w, j) {
            let p = w.pts[idx as usize];
            let mut s = f64::INFINITY;
            for (u, rho) in [(u1, rho1), (u2, rho2)] {
                let perp = cross(u, p);
                if perp.abs() <= r {
                    let t = u.dot(&p);
                    let h = (r * r - perp * perp).sqrt();
                    if t + h >= 0.0 {
                        s = s.min((t - h).max(0.0) / rho);
                    }
                }
            }
            let dist = n.dot(&p) - r;
            if dist > 0.0 && bb > 0.0 {
                let sig = dist / bb;
                let foot = p - n * r;
                let along = (foot - v1 * sig).dot(&e);
                if along >= 0.0 && along <= sig * e2 {
                    s = s.min(sig);
                }
            }
            best = best.min(s);
        }
    }
    best
}

/// Distance from the origin to the boundary of the convex polygon `v` (counter-clockwise, the
/// origin inside) along the unit ray `u`.
pub(super) fn radial(v: &[Vec2], u: Vec2) -> f64 {
    let n = v.len();
    (0..n)
        .filter_map(|k| {
            let (p, q) = (v[k], v[(k + 1) % n]);
            let e = q - p;
            // Outward normal of a counter-clockwise edge.
            let nrm = Vec2::new(e.y, -e.x);
            let nu = nrm.dot(&u);
            (nu > 0.0).then(|| nrm.dot(&p) / nu)
        })
        .fold(f64::INFINITY, f64::min)
}

/// Replaces a star polygon on the rays by its convex hull, still one vertex per ray (vertices
/// that are not extreme move out onto the hull's edges).
pub(super) fn convexify_star(rays: &[Vec2], radii: &mut [f64], hull: &mut Vec<usize>) {
    let np = rays.len();
    let pt = |radii: &[f64], i: usize| rays[wrap(i, np)] * radii[wrap(i, np)];
    let mut s = 0;
    for i in 1..np {
        if radii[i] > radii[s] {
            s = i;
        }
    }
    hull.clear();
    hull.push(s);
    for k in 1..=np {
        let i = s + k;
        while hull.len() >= 2 {
            let o = pt(radii, hull[hull.len() - 2]);
            let m = pt(radii, hull[hull.len() - 1]);
            if cross(m - o, pt(radii, i) - m) < 0.0 {
                hull.pop();
            } else {
                break;
            }
        }
        hull.push(i);
    }
    // hull runs from s to s + np (the same vertex); fill the rays between hull vertices.
    for h in 0..hull.len() - 1 {
        let (i0, i1) = (hull[h], hull[h + 1]);
        let p0 = pt(radii, i0);
        let p1 = pt(radii, i1);
        let e = p1 - p0;
        for i in i0 + 1..i1 {
            let u = rays[wrap(i, np)];
            let den = cross(u, e);
            if den > 0.0 {
                let rho = cross(p0, e) / den;
                if rho > radii[wrap(i, np)] {
                    radii[wrap(i, np)] = rho;
                }
            }
        }
    }
}

/// True if every reading is at least `r` from the star polygon with `radii` (exact).
pub(super) fn star_valid(rays: &[Vec2], w: &Work, radii: &[f64], r: f64) -> bool {
    let np = rays.len();
    let r2 = r * r;
    (0..np).all(|j| {
        let jn = wrap(j + 1, np);
        let v1 = rays[j] * radii[j];
        let v2 = rays[jn] * radii[jn];
        sector(w, j)
            .iter()
            .all(|&idx| fan_triangle_dist2(w.pts[idx as usize], v1, v2) >= r2)
    })
}

/// First radius `rho >= 0` of the vertex `rho u` at which the triangle `(0, a, rho u)` comes
/// within `r` of `p` (the disc `D(p, r)` first touches it), or infinity. Exact: the first contact
/// of a growing fan triangle is at its moving vertex or tangent to its moving edge `a - rho u`.
#[inline]
pub(super) fn contact_radius(p: Vec2, a: Vec2, u: Vec2, r: f64) -> f64 {
    let mut best = f64::INFINITY;
    let perp = cross(u, p);
    if perp.abs() <= r {
        let t = u.dot(&p);
        let h = (r * r - perp * perp).sqrt();
        if t + h >= 0.0 {
            best = t - h;
        }
    }
    let e = p - a;
    let d2 = e.norm_squared();
    if d2 <= r * r {
        return f64::NEG_INFINITY;
    }
    let l = (d2 - r * r).sqrt();
    let je = Vec2::new(-e.y, e.x);
    for s in [-r, r] {
        let wv = (e * l + je * s) / d2;
        let den = cross(u, wv);
        if den == 0.0 {
            continue;
        }
        let lam = cross(a, u) / den;
        let rho = cross(a, wv) / den;
        if lam >= l && rho >= 0.0 && rho < best {
            best = rho;
        }
    }
    best
}

/// Smallest contact radius of the readings of sector `j` for the vertex on ray `u` with fixed
/// neighbour `a`, looking no farther than `bound`.
pub(super) fn sector_contact(w: &Work, j: usize, a: Vec2, u: Vec2, bound: f64, r: f64) -> f64 {
    let far = a.norm().max(bound) + r;
    let far2 = far * far;
    // Outward normal of the edge a -> bound u: readings at least r beyond it never touch.
    let vb = u * bound;
    let e = vb - a;
    let mut n = Vec2::new(e.y, -e.x);
    let nl = n.norm();
    let (n, off) = if nl > 0.0 {
        n /= nl;
        if n.dot(&a) < 0.0 {
            n = -n;
        }
        (n, n.dot(&a))
    } else {
        (Vec2::zeros(), f64::NEG_INFINITY)
    };
    let mut best = f64::INFINITY;
    for &idx in sector(w, j) {
        let i = idx as usize;
        if w.n2[i] >= far2 {
            continue;
        }
        let p = w.pts[i];
        if n.dot(&p) - off >= r {
            continue;
        }
        best = best.min(contact_radius(p, a, u, r));
    }
    best
}

/// Vertex-by-vertex expansion by steps of `eps` (thesis 3.3, figure 3.6).
///
/// Passes over the vertices in order until a pass moves none. Each visit advances one vertex
/// along its ray by the largest whole number of `eps` steps that keeps the polygon convex (the
/// angles at both neighbours: a linear bound), within `cap` of the centre, and at least `r` from
/// every reading (the exact contact radius of every candidate reading of the two fan triangles
/// that move). That is exactly what moving the vertex `eps` at a time and checking the whole
/// polygon after each step would do (the checks are monotone in the radius); the test
/// `fast_expansion_equals_literal_stepping` compares the two step by step. A vertex stopped by a
/// reading or by `cap` is frozen (neighbours only grow, so it stays stopped); one stopped by
/// convexity is retried in the next pass. Cost per visit: `O(readings of two sectors)`.
pub(super) fn expand(rays: &[Vec2], w: &mut Work, eps: f64, cap: f64, r: f64) {
    let np = rays.len();
    loop {
        let mut moved = false;
        for i in 0..np {
            if w.frozen[i] {
                continue;
            }
            let rho = w.base[i] + w.steps[i] as f64 * eps;
            let ip = wrap(i + np - 1, np);
            let ipp = wrap(i + np - 2, np);
            let inx = wrap(i + 1, np);
            let inn = wrap(i + 2, np);
            let v = |k: usize| rays[k] * w.rad[k];
            let u = rays[i];
            // Convexity at the neighbours (the angle at this vertex only grows).
            let mut bound = cap;
            let e1 = v(ip) - v(ipp);
            let c1 = cross(e1, u);
            if c1 < 0.0 {
                bound = bound.min(cross(e1, v(ip)) / c1);
            }
            let e2 = v(inn) - v(inx);
            let c2 = cross(u, e2);
            if c2 > 0.0 {
                bound = bound.min(cross(v(inx), e2) / c2);
            }
            let cap_bound = bound >= cap;
            if bound < rho + eps {
                if cap_bound {
                    w.frozen[i] = true;
                }
                continue;
            }
            let tau = sector_contact(w, ip, v(ip), u, bound, r).min(sector_contact(
                w,
                i,
                v(inx),
                u,
                bound,
                r,
            ));
            let lim = bound.min(tau);
            let k = ((lim - rho) / eps).floor();
            if k >= 1.0 {
                w.steps[i] += k as u32;
                w.rad[i] = w.base[i] + w.steps[i] as f64 * eps;
                moved = true;
            }
            let now = w.rad[i];
            if tau < now + eps || (cap_bound && cap < now + eps) {
                w.frozen[i] = true;
            }
        }
        if !moved {
            break;
        }
    }
}

/// Unlocks straight runs, which the vertex-by-vertex expansion cannot leave.
///
/// Three or more vertices on one straight edge (every hull seed has them: [`convexify_star`]
/// puts the vertices between two extreme ones on the hull's edge) lock each other: moving one
/// out makes its neighbours reflex, so [`expand`] stops them all, however much free space lies
/// beyond. Measured: a pair beside an obstacle kept the thin hull around its two drones, both
/// drones on the boundary, `d_min` apart, and the chain stood still for 1500 ticks.
///
/// For every vertex not frozen by a reading or the cap, a *tent move*: the vertex goes out by
/// the largest whole number of `eps` steps such that the convex hull of the star (its
/// neighbours pushed out onto the new edges, [`convexify_star`]) still clears every reading
/// by `r` (checked exactly on the sectors that changed) and stays within `cap`. The hull only
/// grows with the vertex's radius, so the largest count is found by doubling and bisection.
/// Returns whether any vertex moved; the caller then runs the expansion again.
pub(super) fn unlock(rays: &[Vec2], w: &mut Work, eps: f64, cap: f64, r: f64) -> bool {
    let np = rays.len();
    let mut cand = std::mem::take(&mut w.cand);
    let mut ok = std::mem::take(&mut w.cand_ok);
    let mut hull = std::mem::take(&mut w.hull);
    let mut moved = false;
    // The reading that last failed a tent, and its sector: a tent of the same vertex a little
    // larger or smaller mostly fails on it again, so it is checked first (the answer is the
    // same: every changed sector is checked in full unless one reading already fails).
    let mut last_fail: Option<(usize, u32)> = None;
    // The hull of the star with vertex `i` at `rad[i] + k eps`, if it is valid.
    let mut tent = |w: &Work, cand: &mut Vec<f64>, i: usize, k: u32| -> bool {
        let rho = w.base[i] + (w.steps[i] + k) as f64 * eps;
        if rho > cap {
            return false;
        }
        cand.clear();
        cand.extend_from_slice(&w.rad);
        cand[i] = rho;
        convexify_star(rays, cand, &mut hull);
        let r2 = r * r;
        // Sector j's fan triangle, if it changed: its vertices, the disc of its longer side
        // and its outer edge (readings farther than r from either are clear without the exact
        // distance).
        let fan = |j: usize| {
            let jn = wrap(j + 1, np);
            if cand[j] == w.rad[j] && cand[jn] == w.rad[jn] {
                return None;
            }
            let (v1, v2) = (rays[j] * cand[j], rays[jn] * cand[jn]);
            let far = cand[j].max(cand[jn]) + r;
            let e = v2 - v1;
            let n = Vec2::new(e.y, -e.x);
            let nl = n.norm();
            let (n, off) = if nl > 0.0 {
                (n / nl, (n / nl).dot(&v1))
            } else {
                (Vec2::zeros(), f64::NEG_INFINITY)
            };
            Some((v1, v2, far * far, n, off))
        };
        let clear = |idx: u32, (v1, v2, far2, n, off): (Vec2, Vec2, f64, Vec2, f64)| {
            let i = idx as usize;
            let p = w.pts[i];
            w.n2[i] >= far2 || n.dot(&p) - off >= r || fan_triangle_dist2(p, v1, v2) >= r2
        };
        if let Some((j, idx)) = last_fail
            && let Some(f) = fan(j)
            && !clear(idx, f)
        {
            return false;
        }
        for j in 0..np {
            let Some(f) = fan(j) else { continue };
            if let Some(&idx) = sector(w, j).iter().find(|&&idx| !clear(idx, f)) {
                last_fail = Some((j, idx));
                return false;
            }
        }
        true
    };
    for i in 0..np {
        if w.frozen[i] || w.tent_frozen[i] {
            continue;
        }
        if !tent(w, &mut cand, i, 1) {
            // The hull only grows: a tent that meets a reading now always will.
            w.tent_frozen[i] = true;
            continue;
        }
        // Largest valid count: double, then bisect between the last valid and the first not.
        // The hull of the last valid count is kept (the tent is deterministic, so it is the
        // one a new solve of that count would give).
        ok.clear();
        ok.extend_from_slice(&cand);
        let (mut lo, mut hi) = (1u32, 2u32);
        while hi < 1 << 20 && tent(w, &mut cand, i, hi) {
            lo = hi;
            hi *= 2;
            ok.clear();
            ok.extend_from_slice(&cand);
        }
        while hi - lo > 1 {
            let mid = lo + (hi - lo) / 2;
            if tent(w, &mut cand, i, mid) {
                lo = mid;
                ok.clear();
                ok.extend_from_slice(&cand);
            } else {
                hi = mid;
            }
        }
        for k in 0..np {
            if k == i {
                w.steps[k] += lo;
                w.rad[k] = ok[k];
            } else if ok[k] != w.rad[k] {
                w.base[k] = ok[k];
                w.steps[k] = 0;
                w.rad[k] = ok[k];
            }
        }
        moved = true;
    }
    w.cand = cand;
    w.cand_ok = ok;
    w.hull = hull;
    moved
}
