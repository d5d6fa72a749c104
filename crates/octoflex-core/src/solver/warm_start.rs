//! Starting CG from earlier solutions of nearby systems (consecutive time steps).
//!
//! Given the free parts `W = [w₁ … w_k]` of earlier solutions (zero on fixed DOFs), the
//! start
//!
//! ```text
//! x₀ = x_D + W c,   (Wᵀ A W) c = Wᵀ Π (b − A x_D)
//! ```
//!
//! minimises the energy-norm error `‖x − x*‖_A` over `x_D + span W` (`x_D` the prescribed
//! values on fixed DOFs): it is no worse than any single earlier solution, any multiple
//! of one, or `x_D` alone. Where the solutions follow a smooth sequence, or one that
//! oscillates from step to step (a light, strongly rotated flap of a corotational body:
//! the last `Δv` alone is then a worse start than zero), CG starts much closer. Directions
//! that are (nearly) dependent are dropped: pseudo-inverse of the k×k Gram matrix. This
//! is the augmented initial guess of Erhel & Guyomarc'h (SIAM J. Matrix Anal. Appl. 21,
//! 2000) without augmenting the later iterations.
//!
//! Cost: one application of `A` per vector whose product is not known for the current
//! operator (the caller keys the operator: with an unchanged one, e.g. the linear law at
//! a fixed time step, only the newest vector is applied), `k(k+3)/2` dot products and
//! one pass over the vectors; [`pcg_from`](super::cg::pcg_from) is handed `A x₀` (and
//! `A x_D` with prescribed motion) and skips those applications.

use super::cg::StartProducts;
use super::vector::{dots, for_chunks2, true_indices};
#[cfg(test)]
use super::cg::dot;

/// Earlier solutions and their products with the operator, the latest first.
#[derive(Debug, Clone, Default)]
pub struct SolutionHistory {
    capacity: usize,
    /// Free parts of the earlier solutions.
    w: Vec<Vec<f64>>,
    /// `A w` for the operator `key` (free rows meaningful), where computed.
    aw: Vec<Option<Vec<f64>>>,
    key: Option<[u64; 4]>,
}

impl SolutionHistory {
    /// Keeps at most `capacity` solutions (0: none, [`start`](Self::start) does nothing).
    pub fn new(capacity: usize) -> Self {
        Self { capacity, ..Default::default() }
    }

    pub fn capacity(&self) -> usize {
        self.capacity
    }

    /// Changes the capacity, dropping the oldest solutions beyond it.
    pub fn set_capacity(&mut self, capacity: usize) {
        self.capacity = capacity;
        self.w.truncate(capacity);
        self.aw.truncate(capacity);
    }

    /// The kept solutions (free parts), the latest first.
    pub fn solutions(&self) -> &[Vec<f64>] {
        &self.w
    }

    pub fn clear(&mut self) {
        self.w.clear();
        self.aw.clear();
        self.key = None;
    }

    /// Adds the free part of `x` as the latest solution (the oldest beyond the capacity is
    /// dropped, its storage reused).
    pub fn push(&mut self, x: &[f64], fixed: &[bool]) {
        if self.capacity == 0 {
            return;
        }
        let mut v = if self.w.len() >= self.capacity {
            self.aw.pop();
            self.w.pop().expect("capacity > 0")
        } else {
            Vec::new()
        };
        v.clear();
        v.extend(x.iter().zip(fixed).map(|(&xi, &f)| if f { 0.0 } else { xi }));
        self.w.insert(0, v);
        self.aw.insert(0, None);
    }

    /// Sets `x` (entering with the prescribed values on fixed DOFs; the rest is ignored)
    /// to the energy-optimal start over the kept solutions, and returns `A x` (and `A x_D`
    /// where `x_D` is not zero) for [`pcg_from`](super::cg::pcg_from); `None`, `x`
    /// untouched, when no solution is kept. `key` identifies the operator `apply` applies: products computed for an
    /// equal key are reused; `None` never reuses them.
    pub fn start(&mut self, apply: &mut dyn FnMut(&[f64], &mut [f64]), b: &[f64], x: &mut [f64], fixed: &[bool], key: Option<[u64; 4]>) -> Option<StartProducts> {
        let k = self.w.len();
        if k == 0 {
            return None;
        }
        let n = b.len();
        if key.is_none() || key != self.key {
            self.aw.iter_mut().for_each(|a| *a = None);
        }
        self.key = key;
        let fixed_idx = true_indices(fixed);
        // DOFs fixed since a solution was kept: drop its values there (and its product).
        for (wi, awi) in self.w.iter_mut().zip(self.aw.iter_mut()) {
            let mut changed = false;
            for &i in &fixed_idx {
                let v = &mut wi[i as usize];
                if *v != 0.0 {
                    *v = 0.0;
                    changed = true;
                }
            }
            if changed {
                *awi = None;
            }
        }
        for (wi, awi) in self.w.iter().zip(self.aw.iter_mut()) {
            if awi.is_none() {
                let mut q = vec![0.0; n];
                apply(wi, &mut q);
                *awi = Some(q);
            }
        }
        let aw: Vec<&[f64]> = self.aw.iter().map(|a| a.as_deref().expect("computed above")).collect();
        // A x_D (zero without prescribed motion).
        let mut ax = vec![0.0; n];
        let prescribed = fixed_idx.iter().any(|&i| x[i as usize] != 0.0);
        if prescribed {
            let mut xd = vec![0.0; n];
            for &i in &fixed_idx {
                xd[i as usize] = x[i as usize];
            }
            apply(&xd, &mut ax);
        }
        let a_xd = prescribed.then(|| ax.clone());
        // One pass for the Gram matrix Wᵀ A W (both triangles, symmetrised against
        // round-off) and Wᵀ Π (b − A x_D) = Wᵀ (b − A x_D) (the w vanish on fixed DOFs).
        let w = &self.w;
        let mut pairs: Vec<(&[f64], &[f64])> = Vec::with_capacity(k * k + 2 * k);
        for i in 0..k {
            for j in 0..k {
                pairs.push((&w[i], aw[j]));
            }
        }
        for wi in w {
            pairs.push((wi, b));
            if prescribed {
                pairs.push((wi, &ax));
            }
        }
        let d = dots(&pairs);
        let g = nalgebra::DMatrix::from_fn(k, k, |i, j| 0.5 * (d[k * i + j] + d[k * j + i]));
        let per = if prescribed { 2 } else { 1 };
        let rhs = nalgebra::DVector::from_fn(k, |i, _| d[k * k + per * i] - if prescribed { d[k * k + per * i + 1] } else { 0.0 });
        let eig = g.symmetric_eigen();
        let emax = eig.eigenvalues.iter().cloned().fold(0.0, f64::max);
        let mut c = nalgebra::DVector::<f64>::zeros(k);
        if emax > 0.0 && emax.is_finite() {
            for (e, v) in eig.eigenvalues.iter().zip(eig.eigenvectors.column_iter()) {
                if *e > 1e-10 * emax {
                    c += v * (v.dot(&rhs) / e);
                }
            }
        }
        if !c.iter().all(|v| v.is_finite()) {
            c.fill(0.0);
        }
        // x₀ = x_D + W c (w is zero on fixed DOFs: their prescribed values stay) and
        // A x₀ = A x_D + (A W) c, in one pass.
        for_chunks2(x, &mut ax, |o, xs, qs| {
            let len = xs.len();
            for (m, xi) in xs.iter_mut().enumerate() {
                if !fixed[o + m] {
                    *xi = 0.0;
                }
            }
            for j in 0..k {
                let cj = c[j];
                for (xi, wi) in xs.iter_mut().zip(&w[j][o..o + len]) {
                    *xi += cj * wi;
                }
                for (qi, ai) in qs.iter_mut().zip(&aw[j][o..o + len]) {
                    *qi += cj * ai;
                }
            }
        });
        Some(StartProducts { a_x: ax, a_xd })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn apply(x: &[f64], y: &mut [f64]) {
        crate::test_scenes::tridiagonal(4.0, x, y)
    }

    fn energy_error(x: &[f64], exact: &[f64], fixed: &[bool]) -> f64 {
        let e: Vec<f64> = x.iter().zip(exact).zip(fixed).map(|((a, b), &f)| if f { 0.0 } else { a - b }).collect();
        let mut ae = vec![0.0; e.len()];
        apply(&e, &mut ae);
        dot(&e, &ae).sqrt()
    }

    #[test]
    fn start_is_the_energy_optimal_combination_and_returns_its_product() {
        let n = 50;
        let mut fixed = vec![false; n];
        fixed[0] = true;
        // The exact solution of the "next step": x* with x*[0] = 0.3 prescribed.
        let exact: Vec<f64> = (0..n).map(|i| if i == 0 { 0.3 } else { (i as f64 * 0.2).sin() + 0.1 }).collect();
        let mut b = vec![0.0; n];
        apply(&exact, &mut b);
        // Earlier "solutions": two nearby vectors; x* lies in x_D + span of them plus a bit.
        let w1: Vec<f64> = (0..n).map(|i| (i as f64 * 0.2).sin()).collect();
        let w2: Vec<f64> = (0..n).map(|i| 0.1 + 1e-3 * (i as f64).cos()).collect();
        let mut h = SolutionHistory::new(2);
        h.push(&w2, &fixed);
        h.push(&w1, &fixed);
        assert_eq!(h.solutions().len(), 2);
        let mut x = vec![0.0; n];
        x[0] = 0.3;
        let known = h.start(&mut apply, &b, &mut x, &fixed, None).unwrap();
        let ax = &known.a_x;
        assert_eq!(x[0], 0.3, "the prescribed value is kept");
        let err = energy_error(&x, &exact, &fixed);
        // Better than each earlier solution and than their plain sum.
        for cand in [&w1, &w2, &w1.iter().zip(&w2).map(|(a, b)| a + b).collect::<Vec<_>>()] {
            let mut y = cand.clone();
            y[0] = 0.3;
            assert!(err < energy_error(&y, &exact, &fixed), "{err} vs a candidate");
        }
        assert!(err < 1e-2, "{err}");
        // The returned product is A x₀ on the free rows.
        let mut q = vec![0.0; n];
        apply(&x, &mut q);
        for i in 1..n {
            assert!((q[i] - ax[i]).abs() < 1e-12, "row {i}");
        }
        // And A x_D, x_D = 0.3 on the fixed first DOF.
        let mut xd = vec![0.0; n];
        xd[0] = 0.3;
        let mut qd = vec![0.0; n];
        apply(&xd, &mut qd);
        assert_eq!(known.a_xd.as_deref(), Some(&qd[..]));
        // Optimality: the residual is orthogonal to span W.
        let r: Vec<f64> = (0..n).map(|i| if fixed[i] { 0.0 } else { b[i] - q[i] }).collect();
        for w in h.solutions() {
            assert!(dot(w, &r).abs() < 1e-10);
        }
    }

    #[test]
    fn dependent_solutions_are_dropped_and_products_are_reused_under_one_key() {
        let n = 20;
        let fixed = vec![false; n];
        let b: Vec<f64> = (0..n).map(|i| 1.0 + i as f64).collect();
        let w: Vec<f64> = (0..n).map(|i| (i as f64).sqrt()).collect();
        let mut h = SolutionHistory::new(3);
        h.push(&w, &fixed);
        h.push(&w.iter().map(|v| 2.0 * v).collect::<Vec<_>>(), &fixed);
        let mut calls = 0;
        let mut counted = |x: &[f64], y: &mut [f64]| {
            calls += 1;
            apply(x, y)
        };
        let mut x = vec![0.0; n];
        h.start(&mut counted, &b, &mut x, &fixed, Some([1, 2, 3, 4])).unwrap();
        assert!(x.iter().all(|v| v.is_finite()));
        // One optimal multiple of w: the residual is orthogonal to w.
        let mut q = vec![0.0; n];
        apply(&x, &mut q);
        let r: Vec<f64> = b.iter().zip(&q).map(|(a, c)| a - c).collect();
        assert!(dot(&w, &r).abs() < 1e-9 * dot(&b, &b).sqrt());
        drop(counted);
        assert_eq!(calls, 2);
        // A new solution under the same key: only it is applied; the oldest beyond 3 drops.
        h.push(&b, &fixed);
        h.push(&w, &fixed);
        assert_eq!(h.solutions().len(), 3);
        let mut calls = 0;
        let mut counted = |x: &[f64], y: &mut [f64]| {
            calls += 1;
            apply(x, y)
        };
        h.start(&mut counted, &b, &mut x, &fixed, Some([1, 2, 3, 4])).unwrap();
        drop(counted);
        assert_eq!(calls, 2, "the two new solutions only");
        let mut calls = 0;
        let mut counted = |x: &[f64], y: &mut [f64]| {
            calls += 1;
            apply(x, y)
        };
        h.start(&mut counted, &b, &mut x, &fixed, None).unwrap();
        drop(counted);
        assert_eq!(calls, 3, "no key: every product again");
        let mut x2 = x.clone();
        let mut empty = SolutionHistory::new(0);
        empty.push(&b, &fixed);
        assert!(empty.start(&mut apply, &b, &mut x2, &fixed, None).is_none());
        assert_eq!(x2, x);
    }
}
