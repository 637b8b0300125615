//! The `LDL'` factorisation of the own interior-point method's quasi-definite KKT matrix
//! ([`super::ipm`]), refactored on a fixed pattern (issue 23).
//!
//! The ordering (AMD) and the factor's pattern come from Clarabel's QDLDL (its logical
//! factorisation); the numeric factorisation is QDLDL's up-looking algorithm without its
//! symbolic part: QDLDL walks the elimination tree again for every row at every refactor,
//! here each row's pattern and the place of each of its entries in `L` are found once per
//! pattern. Indices are `u32`. The same dynamic regularisation as QDLDL's defaults (a pivot
//! of the wrong sign or below `1e-12` becomes `1e-7` of its sign).

use clarabel::algebra::CscMatrix;
use clarabel::qdldl::{QDLDLFactorisation, QDLDLSettingsBuilder};

/// QDLDL's default regularisation: a pivot `d` with `d * sign < EPS` becomes `DELTA * sign`.
const EPS: f64 = 1e-12;
const DELTA: f64 = 1e-7;

/// A factorisation `P K P' = L D L'` of a symmetric matrix given by its upper triangle.
pub(crate) struct Ldl {
    /// Permuted index `i` is the matrix's row `perm[i]`.
    perm: Vec<u32>,
    /// Column `k` of the permuted upper triangle without its diagonal: rows and the index of
    /// each entry in the caller's values.
    a_colptr: Vec<u32>,
    a_row: Vec<u32>,
    a_src: Vec<u32>,
    /// Index of each permuted diagonal entry in the caller's values.
    diag_src: Vec<u32>,
    /// `L` by columns (rows ascending), unit diagonal left out.
    lp: Vec<u32>,
    li: Vec<u32>,
    lx: Vec<f64>,
    /// Row `k` of `L`: its columns (ascending) and the place of each entry in `lx`.
    rp: Vec<u32>,
    rj: Vec<u32>,
    rpos: Vec<u32>,
    /// Expected sign of each permuted pivot.
    signs: Vec<f64>,
    d: Vec<f64>,
    dinv: Vec<f64>,
    y: Vec<f64>,
    x: Vec<f64>,
}

impl Ldl {
    /// The symbolic factorisation of the upper triangle `(colptr, rowval)` (every diagonal
    /// entry present) whose first `n_pos` pivots are positive and the rest negative.
    pub(crate) fn new(colptr: &[usize], rowval: &[usize], n_pos: usize) -> Option<Self> {
        let dim = colptr.len() - 1;
        let nnz = rowval.len();
        if u32::try_from(nnz).is_err() {
            return None;
        }
        let ones = CscMatrix::new(dim, dim, colptr.to_vec(), rowval.to_vec(), vec![1.0; nnz]);
        let settings = QDLDLSettingsBuilder::default().logical(true).build().ok()?;
        let sym = QDLDLFactorisation::new(&ones, Some(settings)).ok()?;
        let perm: Vec<u32> = sym.perm.iter().map(|&p| p as u32).collect();
        let mut iperm = vec![0u32; dim];
        for (i, &p) in perm.iter().enumerate() {
            iperm[p as usize] = i as u32;
        }
        // The permuted upper triangle, bucketed by column.
        let mut diag_src = vec![u32::MAX; dim];
        let mut count = vec![0u32; dim + 1];
        let mut at = Vec::with_capacity(nnz);
        for c in 0..dim {
            for k in colptr[c]..colptr[c + 1] {
                let (pr, pc) = (iperm[rowval[k]], iperm[c]);
                if pr == pc {
                    diag_src[pr as usize] = k as u32;
                } else {
                    let (r, col) = (pr.min(pc), pr.max(pc));
                    count[col as usize + 1] += 1;
                    at.push((r, col, k as u32));
                }
            }
        }
        if diag_src.contains(&u32::MAX) {
            return None;
        }
        for c in 0..dim {
            count[c + 1] += count[c];
        }
        let a_colptr = count.clone();
        let mut next = count;
        let (mut a_row, mut a_src) = (vec![0u32; at.len()], vec![0u32; at.len()]);
        for &(r, col, k) in &at {
            let d = &mut next[col as usize];
            a_row[*d as usize] = r;
            a_src[*d as usize] = k;
            *d += 1;
        }
        // L's pattern, and each row's entries in column order.
        let l = &sym.L;
        let lp: Vec<u32> = l.colptr.iter().map(|&p| p as u32).collect();
        let li: Vec<u32> = l.rowval.iter().map(|&r| r as u32).collect();
        let mut rp = vec![0u32; dim + 1];
        for &r in &li {
            rp[r as usize + 1] += 1;
        }
        for k in 0..dim {
            rp[k + 1] += rp[k];
        }
        let mut fill = rp.clone();
        let (mut rj, mut rpos) = (vec![0u32; li.len()], vec![0u32; li.len()]);
        for j in 0..dim {
            for p in lp[j]..lp[j + 1] {
                let r = li[p as usize] as usize;
                let t = &mut fill[r];
                rj[*t as usize] = j as u32;
                rpos[*t as usize] = p;
                *t += 1;
            }
        }
        let signs = perm
            .iter()
            .map(|&p| if (p as usize) < n_pos { 1.0 } else { -1.0 })
            .collect();
        Some(Self {
            perm,
            a_colptr,
            a_row,
            a_src,
            diag_src,
            lx: vec![0.0; li.len()],
            lp,
            li,
            rp,
            rj,
            rpos,
            signs,
            d: vec![0.0; dim],
            dinv: vec![0.0; dim],
            y: vec![0.0; dim],
            x: vec![0.0; dim],
        })
    }

    /// The numeric factorisation of the matrix with values `vals` (in the pattern's order);
    /// false on a zero pivot.
    pub(crate) fn refactor(&mut self, vals: &[f64]) -> bool {
        let dim = self.d.len();
        let y = &mut self.y;
        let (lp, li, lx) = (&self.lp, &self.li, &mut self.lx);
        for k in 0..dim {
            let mut dk = vals[self.diag_src[k] as usize];
            for t in self.a_colptr[k] as usize..self.a_colptr[k + 1] as usize {
                y[self.a_row[t] as usize] = vals[self.a_src[t] as usize];
            }
            for t in self.rp[k] as usize..self.rp[k + 1] as usize {
                let j = self.rj[t] as usize;
                let pos = self.rpos[t] as usize;
                let yj = y[j];
                y[j] = 0.0;
                let start = lp[j] as usize;
                for (&r, &v) in li[start..pos].iter().zip(&lx[start..pos]) {
                    y[r as usize] -= v * yj;
                }
                let lkj = yj * self.dinv[j];
                lx[pos] = lkj;
                dk -= yj * lkj;
            }
            let sign = self.signs[k];
            if dk * sign < EPS {
                dk = DELTA * sign;
            }
            if dk == 0.0 || !dk.is_finite() {
                return false;
            }
            self.d[k] = dk;
            self.dinv[k] = 1.0 / dk;
        }
        true
    }

    /// Solves `K x = b` in place.
    pub(crate) fn solve(&mut self, b: &mut [f64]) {
        let x = &mut self.x;
        for (xi, &p) in x.iter_mut().zip(&self.perm) {
            *xi = b[p as usize];
        }
        let (lp, li, lx) = (&self.lp, &self.li, &self.lx);
        let dim = x.len();
        for i in 0..dim {
            let xi = x[i];
            let (a, z) = (lp[i] as usize, lp[i + 1] as usize);
            for (&r, &v) in li[a..z].iter().zip(&lx[a..z]) {
                x[r as usize] -= v * xi;
            }
        }
        // `D^-1` and `L'` in one pass.
        for i in (0..dim).rev() {
            let (a, z) = (lp[i] as usize, lp[i + 1] as usize);
            let mut s = 0.0;
            for (&r, &v) in li[a..z].iter().zip(&lx[a..z]) {
                s += v * x[r as usize];
            }
            x[i] = x[i] * self.dinv[i] - s;
        }
        for (xi, &p) in x.iter().zip(&self.perm) {
            b[p as usize] = *xi;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A random sparse quasi-definite matrix (`n_pos` positive definite block, the rest
    /// `-δI`, coupled), its upper triangle by columns.
    fn quasi_definite(dim: usize, n_pos: usize, seed: u64) -> (Vec<usize>, Vec<usize>, Vec<f64>) {
        let mut state = seed;
        let mut rnd = || {
            state = state
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            (state >> 11) as f64 / (1u64 << 53) as f64
        };
        let mut dense = vec![vec![0.0; dim]; dim];
        for c in 0..dim {
            for r in 0..c {
                if rnd() < 0.08 {
                    let v = rnd() - 0.5;
                    dense[r][c] = v;
                }
            }
            dense[c][c] = if c < n_pos { 3.0 + rnd() } else { -1e-3 };
        }
        let (mut colptr, mut rowval, mut vals) = (vec![0], Vec::new(), Vec::new());
        for c in 0..dim {
            for r in 0..=c {
                // Couplings only within the positive block or between the blocks.
                let keep = r == c || r < n_pos;
                if keep && dense[r][c] != 0.0 {
                    rowval.push(r);
                    vals.push(dense[r][c]);
                }
            }
            colptr.push(rowval.len());
        }
        (colptr, rowval, vals)
    }

    #[test]
    fn the_refactored_ldl_solves_as_qdldl_does() {
        for seed in 0..20 {
            let (dim, n_pos) = (60 + 7 * seed as usize, 40 + 5 * seed as usize);
            let (colptr, rowval, vals) = quasi_definite(dim, n_pos, seed);
            let mut ldl = Ldl::new(&colptr, &rowval, n_pos).expect("symbolic");
            let mut q = {
                let mat = CscMatrix::new(dim, dim, colptr.clone(), rowval.clone(), vals.clone());
                let signs: Vec<i8> = (0..dim).map(|i| if i < n_pos { 1 } else { -1 }).collect();
                let s = QDLDLSettingsBuilder::default()
                    .Dsigns(signs)
                    .build()
                    .expect("settings");
                QDLDLFactorisation::new(&mat, Some(s)).expect("QDLDL")
            };
            // Twice, with other values the second time (the refactor on the same pattern).
            for round in 0..2 {
                let v: Vec<f64> = vals
                    .iter()
                    .map(|x| x * (1.0 + 0.3 * round as f64))
                    .collect();
                assert!(ldl.refactor(&v));
                let all: Vec<usize> = (0..v.len()).collect();
                q.update_values(&all, &v);
                q.refactor().expect("refactor");
                let b: Vec<f64> = (0..dim).map(|i| (i as f64 * 0.37).sin()).collect();
                let (mut ours, mut theirs) = (b.clone(), b.clone());
                ldl.solve(&mut ours);
                q.solve(&mut theirs);
                for (a, t) in ours.iter().zip(&theirs) {
                    assert!((a - t).abs() <= 1e-9 * (1.0 + t.abs()), "{a} vs {t}");
                }
                // And the residual of K x = b itself.
                let mut kx = vec![0.0; dim];
                for c in 0..dim {
                    for k in colptr[c]..colptr[c + 1] {
                        let r = rowval[k];
                        kx[r] += v[k] * ours[c];
                        if r != c {
                            kx[c] += v[k] * ours[r];
                        }
                    }
                }
                for (a, t) in kx.iter().zip(&b) {
                    assert!((a - t).abs() <= 1e-9, "residual {a} vs {t}");
                }
            }
        }
    }
}
