//! The BPX preconditioner: `z = Σ_l Q_l D_l⁻¹ Q_lᵀ r` over every level of the hierarchy,
//! `Q_l` the prolongation from level `l` to the finest, `D_l` the (block) diagonal of `A_l`.

use super::{prolongate_add, restrict, smoother, LevelOperators, WithHierarchy};
use crate::hierarchy::Levels;
use crate::solver::cg::Preconditioner;

/// The BPX preconditioner with (block-)diagonal scaling on every level.
pub struct Bpx {
    inv_diag: Vec<Vec<[f64; 9]>>,
    fixed: Vec<Vec<bool>>,
    r: Vec<Vec<f64>>,
    z: Vec<Vec<f64>>,
}

impl Bpx {
    /// `block = true` scales by inverse 3×3 diagonal blocks, otherwise by the scalar diagonal.
    pub fn new(ops: &LevelOperators, block: bool) -> Self {
        let inv_diag = ops
            .levels
            .iter()
            .map(|l| {
                let d = l.a.diagonal_blocks(&[(1.0, &l.a.vals)]);
                d.iter()
                    .map(|b| if block { smoother::invert3(b) } else { [1.0 / b[0], 0.0, 0.0, 0.0, 1.0 / b[4], 0.0, 0.0, 0.0, 1.0 / b[8]] })
                    .collect()
            })
            .collect();
        let fixed = ops.levels.iter().map(|l| l.fixed.clone()).collect();
        let r = ops.levels.iter().map(|l| vec![0.0; 3 * l.a.n]).collect();
        let z = ops.levels.iter().map(|l| vec![0.0; 3 * l.a.n]).collect();
        Self { inv_diag, fixed, r, z }
    }

    pub fn with<'a>(&'a mut self, hierarchy: &'a dyn Levels) -> WithHierarchy<'a, Self> {
        WithHierarchy { inner: self, hierarchy, fine: None, local: None }
    }

    pub fn bytes(&self) -> usize {
        self.inv_diag.iter().map(|d| 72 * d.len()).sum::<usize>() + self.r.iter().chain(&self.z).map(|v| 8 * v.len()).sum::<usize>()
    }

    fn apply_bpx(&mut self, hierarchy: &dyn Levels, r: &[f64], z: &mut [f64]) {
        let nl = self.r.len();
        self.r[nl - 1].copy_from_slice(r);
        for l in (1..nl).rev() {
            let (lo, hi) = self.r.split_at_mut(l);
            restrict(hierarchy, l, &hi[0], &self.fixed[l], &mut lo[l - 1], &self.fixed[l - 1]);
        }
        for l in 0..nl {
            let (rl, zl, d, fx) = (&self.r[l], &mut self.z[l], &self.inv_diag[l], &self.fixed[l]);
            for (i, b) in d.iter().enumerate() {
                let (x0, x1, x2) = (rl[3 * i], rl[3 * i + 1], rl[3 * i + 2]);
                zl[3 * i] = b[0] * x0 + b[1] * x1 + b[2] * x2;
                zl[3 * i + 1] = b[3] * x0 + b[4] * x1 + b[5] * x2;
                zl[3 * i + 2] = b[6] * x0 + b[7] * x1 + b[8] * x2;
            }
            for (x, &f) in zl.iter_mut().zip(fx) {
                if f {
                    *x = 0.0;
                }
            }
            if l > 0 {
                let (lo, hi) = self.z.split_at_mut(l);
                prolongate_add(hierarchy, l, &lo[l - 1], &mut hi[0], &self.fixed[l]);
            }
        }
        z.copy_from_slice(&self.z[nl - 1]);
    }
}

impl Preconditioner for WithHierarchy<'_, Bpx> {
    fn apply(&mut self, r: &[f64], z: &mut [f64]) {
        self.inner.apply_bpx(self.hierarchy, r, z)
    }
}
