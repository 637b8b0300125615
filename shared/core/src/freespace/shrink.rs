//! The `d_emergency` shrink (3.28-3.31).

use super::*;

/// Moves every edge of `poly` inward by `d` (3.28-3.31 with unit normals: `b_i := b_i - d`),
/// but never past the drones `a`, `b`: where the full shrink would cut a drone out, the edge
/// moves by half of the room between it and the farther drone (less [`SHRINK_MARGIN`]), so a
/// pair in a tight spot keeps room to stop and move (and no edge ever moves outward). Returns the polygon (vertices recomputed by clipping `poly` with
/// the moved half-planes, half-planes rebuilt per edge) and whether any edge was limited.
pub fn shrink_polygon(poly: &ConvexPolygon, d: f64, a: Vec2, b: Vec2) -> (ConvexPolygon, bool) {
    let (mut buf, mut tmp) = (Vec::new(), Vec::new());
    shrink_with(poly, d, a, b, &mut buf, &mut tmp)
}

/// [`shrink_polygon`] with reused clipping buffers.
pub(super) fn shrink_with(
    poly: &ConvexPolygon,
    d: f64,
    a: Vec2,
    b: Vec2,
    buf: &mut Vec<Vec2>,
    tmp: &mut Vec<Vec2>,
) -> (ConvexPolygon, bool) {
    let mut limited = false;
    buf.clear();
    buf.extend_from_slice(&poly.vertices);
    for h in &poly.halfspaces {
        // Room between the pair and the edge; a limited shrink takes at most half of it, so
        // the drones keep room to stop and manoeuvre instead of sitting on the boundary.
        let room = h.b - h.n.dot(&a).max(h.n.dot(&b)) - SHRINK_MARGIN;
        let shift = d.min(0.5 * room).max(0.0);
        if shift < d {
            limited = true;
        }
        let nb = h.b - shift;
        // Sutherland-Hodgman step into `tmp`.
        let hs = Halfspace { n: h.n, b: nb };
        tmp.clear();
        let n = buf.len();
        for i in 0..n {
            let p = buf[i];
            let q = buf[(i + 1) % n];
            let (fp, fq) = (hs.eval(p), hs.eval(q));
            if fp <= 0.0 {
                tmp.push(p);
            }
            if (fp < 0.0 && fq > 0.0) || (fp > 0.0 && fq < 0.0) {
                tmp.push(p + (q - p) * (fp / (fp - fq)));
            }
        }
        std::mem::swap(buf, tmp);
    }
    (ConvexPolygon::from_ccw(buf.clone()), limited)
}
