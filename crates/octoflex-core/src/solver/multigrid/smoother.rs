//! Chebyshev smoother on `D⁻¹ A` (block Jacobi `D`).
//!
//! For the interval `[a, b]` of `D⁻¹A` eigenvalues to damp (`b = 1.1 λ_max` estimated by
//! power iteration, `a = range · b`), `k` steps of the Chebyshev recurrence
//! `x += d`, `d ← ρ_k ρ_{k−1} d + (2ρ_k/δ) D⁻¹ (b − A x)` with `θ = (a+b)/2`, `δ = (b−a)/2`,
//! `ρ_k = 1 / (2θ/δ − ρ_{k−1})`, `ρ_0 = δ/θ`, apply a fixed polynomial in `D⁻¹A`, which keeps
//! a V-cycle that uses it before and after the coarse correction symmetric.

use super::MultigridParams;
use crate::assembly::BlockSparseMatrix;
use crate::solver::vector::{for_chunks, for_chunks2};

pub fn invert3(d: &[f64; 9]) -> [f64; 9] {
    let m = nalgebra::Matrix3::from_row_slice(d);
    match m.try_inverse() {
        Some(i) => {
            let mut o = [0.0; 9];
            for p in 0..3 {
                for q in 0..3 {
                    o[3 * p + q] = i[(p, q)];
                }
            }
            o
        }
        None => {
            let s = |x: f64| if x.abs() > 0.0 { 1.0 / x } else { 0.0 };
            [s(d[0]), 0.0, 0.0, 0.0, s(d[4]), 0.0, 0.0, 0.0, s(d[8])]
        }
    }
}

/// `z = D⁻¹ r` with 3×3 inverse blocks (parallel over chunks of blocks).
fn apply_blocks(inv: &[[f64; 9]], r: &[f64], z: &mut [f64]) {
    for_chunks(z, |o, zs| {
        for (k, zb) in zs.chunks_mut(3).enumerate() {
            let i = o / 3 + k;
            let b = &inv[i];
            let (x0, x1, x2) = (r[3 * i], r[3 * i + 1], r[3 * i + 2]);
            zb[0] = b[0] * x0 + b[1] * x1 + b[2] * x2;
            zb[1] = b[3] * x0 + b[4] * x1 + b[5] * x2;
            zb[2] = b[6] * x0 + b[7] * x1 + b[8] * x2;
        }
    });
}

pub struct Chebyshev {
    pub inv_diag: Vec<[f64; 9]>,
    /// Work vectors of `smooth` (direction, residual), kept between calls.
    scratch: std::sync::Mutex<(Vec<f64>, Vec<f64>)>,
    pub lambda_max: f64,
    pub lower: f64,
    pub upper: f64,
}

impl Chebyshev {
    pub fn new(a: &BlockSparseMatrix, params: &MultigridParams) -> Self {
        Self::new_with(a, params, None)
    }

    /// As [`new`](Self::new), running the power iteration with `apply` (`q = A p`, the same
    /// operator as `a`, e.g. matrix-free) instead of `a`'s values.
    pub fn new_with(a: &BlockSparseMatrix, params: &MultigridParams, mut apply: Option<&mut dyn FnMut(&[f64], &mut [f64])>) -> Self {
        let inv_diag: Vec<[f64; 9]> = a.diagonal_blocks(&[(1.0, &a.vals)]).iter().map(invert3).collect();
        let n = 3 * a.n;
        // Power iteration on D⁻¹A from a deterministic, non-smooth start.
        let mut x: Vec<f64> = (0..n).map(|i| 1.0 + ((i * 2654435761) % 1000) as f64 / 1000.0).collect();
        let mut y = vec![0.0; n];
        let mut z = vec![0.0; n];
        let mut lambda = 1.0;
        for _ in 0..params.power_iterations.max(1) {
            let nx = x.iter().map(|v| v * v).sum::<f64>().sqrt();
            if nx == 0.0 {
                break;
            }
            x.iter_mut().for_each(|v| *v /= nx);
            match apply.as_deref_mut() {
                Some(f) => f(&x, &mut y),
                None => a.apply(&x, &mut y),
            }
            apply_blocks(&inv_diag, &y, &mut z);
            lambda = x.iter().zip(&z).map(|(a, b)| a * b).sum::<f64>();
            std::mem::swap(&mut x, &mut z);
        }
        let upper = 1.1 * lambda.max(1e-12);
        Self { inv_diag, scratch: Default::default(), lambda_max: lambda, lower: params.smoothing_range * upper, upper }
    }

    /// `degree` Chebyshev steps on `A x = b` from the current `x` (taken as zero when
    /// `x_is_zero`, which saves one application of `A`); `apply(p, q)` computes `q = A p`,
    /// `r` is scratch.
    pub fn smooth(&self, apply: &mut dyn FnMut(&[f64], &mut [f64]), b: &[f64], x: &mut [f64], r: &mut [f64], degree: usize, x_is_zero: bool) {
        let n = b.len();
        let theta = 0.5 * (self.upper + self.lower);
        let delta = 0.5 * (self.upper - self.lower);
        let sigma = theta / delta;
        let mut rho_old = 1.0 / sigma;
        let mut scratch = self.scratch.lock().unwrap_or_else(|e| e.into_inner());
        let (d, res) = &mut *scratch;
        d.resize(n, 0.0);
        res.resize(n, 0.0);
        if x_is_zero {
            res.copy_from_slice(b);
        } else {
            apply(x, r);
            let rr = &*r;
            for_chunks(res, |o, rs| {
                for k in 0..rs.len() {
                    rs[k] = b[o + k] - rr[o + k];
                }
            });
        }
        apply_blocks(&self.inv_diag, res, d);
        let inv_theta = 1.0 / theta;
        for_chunks2(x, d, |_, xs, ds| {
            for k in 0..xs.len() {
                ds[k] *= inv_theta;
                xs[k] += ds[k];
            }
        });
        for _ in 1..degree {
            apply(x, r);
            {
                let rr = &*r;
                for_chunks(res, |o, rs| {
                    for k in 0..rs.len() {
                        rs[k] = b[o + k] - rr[o + k];
                    }
                });
            }
            apply_blocks(&self.inv_diag, res, r);
            let rho = 1.0 / (2.0 * sigma - rho_old);
            let (c1, c2) = (rho * rho_old, 2.0 * rho / delta);
            let rr = &*r;
            for_chunks2(x, d, |o, xs, ds| {
                for k in 0..xs.len() {
                    ds[k] = c1 * ds[k] + c2 * rr[o + k];
                    xs[k] += ds[k];
                }
            });
            rho_old = rho;
        }
    }

    pub fn bytes(&self) -> usize {
        self.inv_diag.len() * 72
    }
}
