//! Chebyshev smoother on `D⁻¹ A` (block Jacobi `D`).
//!
//! For the interval `[a, b]` of `D⁻¹A` eigenvalues to damp (`b = 1.1 λ_max` estimated by
//! power iteration, `a = range · b`), `k` steps of the Chebyshev recurrence
//! `x += d`, `d ← ρ_k ρ_{k−1} d + (2ρ_k/δ) D⁻¹ (b − A x)` with `θ = (a+b)/2`, `δ = (b−a)/2`,
//! `ρ_k = 1 / (2θ/δ − ρ_{k−1})`, `ρ_0 = δ/θ`, apply a fixed polynomial in `D⁻¹A`, which keeps
//! a V-cycle that uses it before and after the coarse correction symmetric.

use super::MultigridParams;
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

/// One Chebyshev update in one pass over the nodes (the residual, its block-Jacobi
/// scaling and the update together, no vector in between): `z = D⁻¹ (b − ax)` (`b` where
/// `ax` is `None`), then `d = c1 d + c2 z` (`d = c2 z` where `c1` is `None`) and `x += d`.
/// The products and sums of the three separate passes it replaced, in their order: the
/// same bits. The separate passes read and wrote ten vectors per step, this one six.
fn chebyshev_step(inv: &[[f64; 9]], b: &[f64], ax: Option<&[f64]>, x: &mut [f64], d: &mut [f64], c1: Option<f64>, c2: f64) {
    for_chunks2(x, d, |o, xs, ds| {
        for (k, (xb, db)) in xs.chunks_mut(3).zip(ds.chunks_mut(3)).enumerate() {
            let i = o / 3 + k;
            let j = 3 * i;
            let res = match ax {
                Some(ax) => [b[j] - ax[j], b[j + 1] - ax[j + 1], b[j + 2] - ax[j + 2]],
                None => [b[j], b[j + 1], b[j + 2]],
            };
            let m = &inv[i];
            let z = [m[0] * res[0] + m[1] * res[1] + m[2] * res[2], m[3] * res[0] + m[4] * res[1] + m[5] * res[2], m[6] * res[0] + m[7] * res[1] + m[8] * res[2]];
            for c in 0..3 {
                db[c] = match c1 {
                    Some(c1) => c1 * db[c] + c2 * z[c],
                    None => z[c] * c2,
                };
                xb[c] += db[c];
            }
        }
    });
}

pub struct Chebyshev {
    pub inv_diag: Vec<[f64; 9]>,
    /// Work vector of `smooth` (the direction), kept between calls.
    scratch: std::sync::Mutex<Vec<f64>>,
    pub lower: f64,
    pub upper: f64,
}

impl Chebyshev {
    /// The smoother of the operator `apply` (`q = A p`) with diagonal blocks `blocks`.
    pub fn from_diagonal(blocks: &[[f64; 9]], params: &MultigridParams, apply: &mut dyn FnMut(&[f64], &mut [f64])) -> Self {
        let inv_diag: Vec<[f64; 9]> = blocks.iter().map(invert3).collect();
        let n = 3 * blocks.len();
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
            apply(&x, &mut y);
            apply_blocks(&inv_diag, &y, &mut z);
            lambda = x.iter().zip(&z).map(|(a, b)| a * b).sum::<f64>();
            std::mem::swap(&mut x, &mut z);
        }
        let upper = 1.1 * lambda.max(1e-12);
        Self { inv_diag, scratch: Default::default(), lower: params.smoothing_range * upper, upper }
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
        let mut d = self.scratch.lock().unwrap_or_else(|e| e.into_inner());
        d.resize(n, 0.0);
        // First step: d = D⁻¹ (b − A x) / θ, x += d.
        let ax = if x_is_zero {
            None
        } else {
            apply(x, r);
            Some(&*r)
        };
        chebyshev_step(&self.inv_diag, b, ax, x, &mut d, None, 1.0 / theta);
        for _ in 1..degree {
            apply(x, r);
            let rho = 1.0 / (2.0 * sigma - rho_old);
            let (c1, c2) = (rho * rho_old, 2.0 * rho / delta);
            chebyshev_step(&self.inv_diag, b, Some(&*r), x, &mut d, Some(c1), c2);
            rho_old = rho;
        }
    }

    /// One step on `nodes` only: `x_i += D_i⁻¹ (b − A x)_i / θ` (the first step of the
    /// Chebyshev recurrence), `apply(p, q)` giving `q = A p` at least on `nodes`, `r`
    /// scratch. With the nodes' own block Jacobi `D_S` it is `I − P_S D_S⁻¹ P_Sᵀ A / θ` on the
    /// error, self-adjoint in the `A` inner product and contracting: the interval's upper
    /// end covers `λ_max(D_S⁻¹ A_SS)` ≤ `λ_max(D⁻¹ A)` (interlacing).
    pub fn local_step(&self, nodes: &[u32], apply: &dyn Fn(&[f64], &mut [f64]), b: &[f64], x: &mut [f64], r: &mut [f64]) {
        if nodes.is_empty() {
            return;
        }
        apply(x, r);
        let c = 2.0 / (self.upper + self.lower);
        for &i in nodes {
            let (i, j) = (i as usize, 3 * i as usize);
            let res = [b[j] - r[j], b[j + 1] - r[j + 1], b[j + 2] - r[j + 2]];
            let m = &self.inv_diag[i];
            for p in 0..3 {
                x[j + p] += c * (m[3 * p] * res[0] + m[3 * p + 1] * res[1] + m[3 * p + 2] * res[2]);
            }
        }
    }

    pub fn bytes(&self) -> usize {
        self.inv_diag.len() * 72
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The fused Chebyshev update gives the bits of the three separate passes it replaced
    /// (residual, block-Jacobi scaling, update), with and without `A x`, on vectors long
    /// enough to run in parallel chunks and short ones.
    #[test]
    fn fused_chebyshev_step_gives_the_bits_of_the_separate_passes() {
        for nodes in [7, 20_000] {
            let n = 3 * nodes;
            let v = |s: usize| -> Vec<f64> { (0..n).map(|i| (((i * 7919 + s * 104729) % 2003) as f64 - 1000.0) * 1e-3).collect() };
            let inv: Vec<[f64; 9]> = (0..nodes).map(|i| std::array::from_fn(|q| 1.0 + 0.1 * ((i + q) % 5) as f64 - if q % 4 == 0 { 0.0 } else { 0.95 })).collect();
            let (b, ax, x0, d0) = (v(1), v(2), v(3), v(4));
            for (with_ax, c1) in [(false, None), (true, None), (true, Some(0.7))] {
                let c2 = 1.3;
                // The separate passes.
                let res: Vec<f64> = (0..n).map(|i| if with_ax { b[i] - ax[i] } else { b[i] }).collect();
                let mut z = vec![0.0; n];
                apply_blocks(&inv, &res, &mut z);
                let (mut x_want, mut d_want) = (x0.clone(), d0.clone());
                for i in 0..n {
                    d_want[i] = match c1 {
                        Some(c1) => c1 * d_want[i] + c2 * z[i],
                        None => z[i] * c2,
                    };
                    x_want[i] += d_want[i];
                }
                let (mut x, mut d) = (x0.clone(), d0.clone());
                chebyshev_step(&inv, &b, with_ax.then_some(&ax[..]), &mut x, &mut d, c1, c2);
                assert!(x.iter().zip(&x_want).chain(d.iter().zip(&d_want)).all(|(a, w)| a.to_bits() == w.to_bits()), "{nodes} nodes, A x {with_ax}, c1 {c1:?}");
            }
        }
    }
}
