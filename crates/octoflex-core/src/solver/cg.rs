//! Projected preconditioned conjugate gradient (Baraff–Witkin style).
//!
//! Solves `A x = b` with `x_i` prescribed on the DOFs where `fixed[i]`: the residual and
//! the preconditioned residual are filtered by the projection `Π` (zero on fixed DOFs),
//! so any fixed set works with any symmetric preconditioner. `x` enters with its
//! prescribed values on fixed DOFs and a warm start elsewhere.
//!
//! Convergence: `‖Π (b − A x)‖ ≤ tolerance · ‖Π (b − A x_D)‖`, where `x_D` is the
//! prescribed part alone (so warm starts do not change the target). Hitting
//! `max_iterations` is reported in [`CgInfo::converged`], never hidden.

/// Parameters of [`pcg`].
#[derive(Debug, Clone, Copy)]
pub struct CgParams {
    /// Relative residual target. Default 1e-8.
    pub tolerance: f64,
    /// Iteration budget. Default 1000.
    pub max_iterations: usize,
}

impl Default for CgParams {
    fn default() -> Self {
        Self { tolerance: 1e-8, max_iterations: 1000 }
    }
}

/// What a CG run did.
#[derive(Debug, Clone, Default)]
pub struct CgInfo {
    pub iterations: usize,
    /// Final relative residual.
    pub relative_residual: f64,
    pub converged: bool,
    /// Relative residual after each iteration (index 0 = start).
    pub residual_history: Vec<f64>,
}

/// Symmetric positive (semi-)definite preconditioner `z = P r`.
pub trait Preconditioner {
    fn apply(&mut self, r: &[f64], z: &mut [f64]);
}

/// No preconditioning (plain CG).
pub struct Identity;

impl Preconditioner for Identity {
    fn apply(&mut self, r: &[f64], z: &mut [f64]) {
        z.copy_from_slice(r);
    }
}

/// Deterministic dot product (fixed chunking: the same bits with any number of threads).
#[inline]
pub fn dot(a: &[f64], b: &[f64]) -> f64 {
    super::vector::dot(a, b)
}

#[inline]
fn project(v: &mut [f64], fixed_idx: &[u32]) {
    for &i in fixed_idx {
        v[i as usize] = 0.0;
    }
}

/// Projected PCG; `apply(x, y)` computes `y = A x`. `monitor(k, x)` is called after the
/// start (`k = 0`) and every iteration with the current iterate.
pub fn pcg(
    apply: &mut dyn FnMut(&[f64], &mut [f64]),
    pre: &mut dyn Preconditioner,
    b: &[f64],
    x: &mut [f64],
    fixed: &[bool],
    params: &CgParams,
    monitor: Option<&mut dyn FnMut(usize, &[f64])>,
) -> CgInfo {
    pcg_from(apply, pre, b, x, fixed, params, monitor, None)
}

/// Products with `A` that a caller already has for the `x` entering [`pcg_from`] (e.g.
/// [`SolutionHistory::start`](super::warm_start::SolutionHistory::start)); their free rows
/// are used.
#[derive(Debug, Clone)]
pub struct StartProducts {
    /// `A x`.
    pub a_x: Vec<f64>,
    /// `A x_D`, `x_D` the prescribed part of `x` alone; `None` when not computed (PCG then
    /// applies `A` to it where it is not zero).
    pub a_xd: Option<Vec<f64>>,
}

/// [`pcg`], given the start's products with `A` when known: it then skips those
/// applications.
#[allow(clippy::too_many_arguments)]
pub fn pcg_from(
    apply: &mut dyn FnMut(&[f64], &mut [f64]),
    pre: &mut dyn Preconditioner,
    b: &[f64],
    x: &mut [f64],
    fixed: &[bool],
    params: &CgParams,
    mut monitor: Option<&mut dyn FnMut(usize, &[f64])>,
    known: Option<StartProducts>,
) -> CgInfo {
    use super::vector::{for_chunks, for_chunks2, true_indices};
    let n = b.len();
    let fixed_idx = true_indices(fixed);
    let mut r = vec![0.0; n];
    let mut q = vec![0.0; n];
    // Reference norm: Π (b − A x_D).
    let mut xd = vec![0.0; n];
    for i in 0..n {
        if fixed[i] {
            xd[i] = x[i];
        }
    }
    let (a_x, a_xd) = known.map_or((None, None), |k| (Some(k.a_x), k.a_xd));
    if let Some(a_xd) = a_xd {
        q.copy_from_slice(&a_xd);
    } else if xd.iter().any(|&v| v != 0.0) {
        apply(&xd, &mut q);
    } else {
        // x_D = 0 (no prescribed motion): A x_D = 0 without an application.
        q.iter_mut().for_each(|v| *v = 0.0);
    }
    for i in 0..n {
        r[i] = if fixed[i] { 0.0 } else { b[i] - q[i] };
    }
    let ref_norm = dot(&r, &r).sqrt();
    match a_x {
        Some(a_x) => q.copy_from_slice(&a_x),
        None => apply(x, &mut q),
    }
    for i in 0..n {
        r[i] = if fixed[i] { 0.0 } else { b[i] - q[i] };
    }
    let mut info = CgInfo::default();
    if let Some(m) = monitor.as_deref_mut() {
        m(0, x);
    }
    if ref_norm == 0.0 || !ref_norm.is_finite() {
        // Nothing drives the free DOFs: x = x_D is the solution.
        for i in 0..n {
            if !fixed[i] {
                x[i] = 0.0;
            }
        }
        info.converged = ref_norm == 0.0;
        info.relative_residual = if ref_norm == 0.0 { 0.0 } else { f64::NAN };
        info.residual_history.push(info.relative_residual);
        return info;
    }
    let mut rel = dot(&r, &r).sqrt() / ref_norm;
    info.residual_history.push(rel);
    if rel <= params.tolerance {
        info.relative_residual = rel;
        info.converged = true;
        return info;
    }
    let mut z = vec![0.0; n];
    pre.apply(&r, &mut z);
    project(&mut z, &fixed_idx);
    let mut p = z.clone();
    let mut rz = dot(&r, &z);
    for k in 1..=params.max_iterations {
        apply(&p, &mut q);
        project(&mut q, &fixed_idx);
        let pq = dot(&p, &q);
        if !(pq > 0.0) {
            // Breakdown: semi-definite direction or NaN; stop and report.
            info.iterations = k - 1;
            info.relative_residual = rel;
            info.converged = false;
            return info;
        }
        let alpha = rz / pq;
        {
            let (p, q) = (&p, &q);
            for_chunks2(x, &mut r, |o, xs, rs| {
                for k in 0..xs.len() {
                    xs[k] += alpha * p[o + k];
                    rs[k] -= alpha * q[o + k];
                }
            });
        }
        rel = dot(&r, &r).sqrt() / ref_norm;
        info.residual_history.push(rel);
        info.iterations = k;
        if let Some(m) = monitor.as_deref_mut() {
            m(k, x);
        }
        if !rel.is_finite() {
            break;
        }
        if rel <= params.tolerance {
            info.converged = true;
            break;
        }
        if k == params.max_iterations {
            // The budget is spent: the next direction would never be used, so skip its
            // preconditioner application (a whole V-cycle with the multigrid).
            break;
        }
        pre.apply(&r, &mut z);
        project(&mut z, &fixed_idx);
        let rz_new = dot(&r, &z);
        let beta = rz_new / rz;
        rz = rz_new;
        let zr = &z;
        for_chunks(&mut p, |o, ps| {
            for k in 0..ps.len() {
                ps[k] = zr[o + k] + beta * ps[k];
            }
        });
    }
    info.relative_residual = rel;
    info
}

#[cfg(test)]
mod tests {
    use super::*;

    fn apply(x: &[f64], y: &mut [f64]) {
        crate::test_scenes::tridiagonal(2.5, x, y)
    }

    /// Handing `pcg_from` the start's products `A x` and `A x_D` skips two applications
    /// and changes nothing else: the same iterates, bit for bit (first and last DOFs
    /// prescribed, non-zero).
    #[test]
    fn a_given_start_product_gives_the_bits_of_computing_it() {
        let n = 40;
        let mut fixed = vec![false; n];
        fixed[0] = true;
        fixed[n - 1] = true;
        let b: Vec<f64> = (0..n).map(|i| (i as f64 * 0.3).sin()).collect();
        let mut x0: Vec<f64> = (0..n).map(|i| 0.1 * (i as f64).cos()).collect();
        x0[0] = 0.2;
        x0[n - 1] = -0.1;
        let params = CgParams { tolerance: 1e-12, max_iterations: 100 };
        let mut calls = 0;
        let mut x1 = x0.clone();
        let info1 = pcg(&mut |p, q| { calls += 1; apply(p, q) }, &mut Identity, &b, &mut x1, &fixed, &params, None);
        let mut a_x = vec![0.0; n];
        apply(&x0, &mut a_x);
        let xd: Vec<f64> = (0..n).map(|i| if fixed[i] { x0[i] } else { 0.0 }).collect();
        let mut a_xd = vec![0.0; n];
        apply(&xd, &mut a_xd);
        let mut calls2 = 0;
        let mut x2 = x0.clone();
        let known = StartProducts { a_x, a_xd: Some(a_xd) };
        let info2 = pcg_from(&mut |p, q| { calls2 += 1; apply(p, q) }, &mut Identity, &b, &mut x2, &fixed, &params, None, Some(known));
        assert!(info1.converged && info2.converged);
        assert_eq!(info1.iterations, info2.iterations);
        assert!(x1.iter().zip(&x2).all(|(a, c)| a.to_bits() == c.to_bits()));
        assert_eq!(calls2 + 2, calls, "two applications saved");
        assert_eq!((x2[0], x2[n - 1]), (0.2, -0.1), "prescribed values kept");
    }
}
