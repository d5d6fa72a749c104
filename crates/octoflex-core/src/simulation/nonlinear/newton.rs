//! Newton's method for the static equilibrium of a nonlinear law (see the module docs of
//! [`super`]).

use super::{Law, TangentPreconditioner};
use crate::simulation::error::SimulationError;
use crate::simulation::info::StaticInfo;
use crate::simulation::preconditioners::Basis;
use crate::simulation::simulation::Simulation;
use crate::solver::cg::CgInfo;
use crate::solver::direct::DirectSolver;
use std::time::Instant;

/// Relative residual below which Newton uses the exact Neo-Hookean Hessian.
const EXACT_TANGENT_BELOW: f64 = 1e-2;

fn norm(v: &[f64]) -> f64 {
    v.iter().map(|x| x * x).sum::<f64>().sqrt()
}

impl Simulation {
    /// Total potential `E(x) + ½ xᵀ K_s x − fᵀ x` (the Newton merit of Neo-Hookean).
    fn potential(&self, energy: f64, x: &[f64], f: &[f64]) -> f64 {
        let mut ks = vec![0.0; x.len()];
        for s in self.springs.iter().flatten() {
            s.apply_add(1.0, x, &mut ks);
        }
        energy + 0.5 * crate::solver::cg::dot(x, &ks) - crate::solver::cg::dot(f, x)
    }

    /// Residual `Π (f − f_int(x) − K_s x)` from a force.
    fn residual_from(&self, f: &[f64], force: &[f64], x: &[f64]) -> Vec<f64> {
        let mut r: Vec<f64> = (0..x.len()).map(|i| f[i] - force[i]).collect();
        for s in self.springs.iter().flatten() {
            s.apply_add(-1.0, x, &mut r);
        }
        for (ri, &fx) in r.iter_mut().zip(&self.constraints.fixed) {
            if fx {
                *ri = 0.0;
            }
        }
        r
    }

    /// Solves `K_T dx = r` (`dx = 0` on fixed DOFs) with the current linearisation.
    fn newton_direction(&mut self, r: &[f64], relative: f64, direct: bool, cg_total: &mut CgInfo, setup: &mut f64) -> Result<Vec<f64>, SimulationError> {
        let mut dx = vec![0.0; r.len()];
        if direct {
            let trip = self.system_triplets(0.0, 1.0, 1.0);
            let solver = DirectSolver::new(r.len(), &trip, &self.constraints.fixed)?;
            let mut apply = |p: &[f64], q: &mut [f64]| self.apply_system(0.0, 1.0, 1.0, p, q);
            solver.solve(&mut apply, r, &mut dx, &self.constraints.fixed);
        } else {
            // Neo-Hookean: inexact Newton, CG to the forcing tolerance
            // η_k = min(0.1, ‖r_k‖/‖r_0‖) (never below the solver tolerance); η_k → 0 like
            // ‖r_k‖ keeps the quadratic convergence. Corotational (a linearly convergent
            // fixed-tangent iteration) solves to the solver tolerance.
            let saved = self.solver.tolerance;
            if self.law == Law::NeoHookean {
                self.solver.tolerance = saved.max(0.1f64.min(relative));
            }
            let (cg, s) = self.run_cg(0.0, 1.0, 1.0, r, &mut dx, None);
            self.solver.tolerance = saved;
            *setup += s;
            cg_total.iterations += cg.iterations;
            cg_total.relative_residual = cg.relative_residual;
            cg_total.converged = cg.converged;
        }
        Ok(dx)
    }

    /// Newton's method for the static equilibrium of a nonlinear law (see the module
    /// docs). `direct` solves each Newton system by sparse Cholesky instead of CG.
    pub(crate) fn solve_static_newton(&mut self, monitor: Option<&mut dyn FnMut(usize, &[f64])>, direct: bool) -> Result<StaticInfo, SimulationError> {
        // The corotated levels would smooth with the exact (possibly indefinite) tangent:
        // Newton uses the linear hierarchy conjugated by the node rotations.
        self.in_newton = true;
        let r = self.solve_static_newton_inner(monitor, direct);
        self.in_newton = false;
        r
    }

    fn solve_static_newton_inner(&mut self, mut monitor: Option<&mut dyn FnMut(usize, &[f64])>, direct: bool) -> Result<StaticInfo, SimulationError> {
        let t0 = Instant::now();
        let f = self.external_force();
        let mut x = self.u.clone();
        self.apply_prescribed(&mut x);
        let free_norm = |v: &[f64], fixed: &[bool]| v.iter().zip(fixed).filter(|p| !*p.1).map(|p| p.0 * p.0).sum::<f64>().sqrt();
        let fnorm = free_norm(&f, &self.constraints.fixed);
        let params = self.newton;
        let mut history = Vec::new();
        let mut cg_total = CgInfo::default();
        let mut setup = 0.0;
        let mut converged = false;
        let mut reference = fnorm;
        let mut rn = 0.0;
        let mut newton_iterations = 0;
        // Neo-Hookean: projected tangent far from the solution, the exact Hessian once the
        // residual is small (quadratic convergence). Corotational: the symmetrised
        // consistent tangent from the start (`R K Rᵀ` alone converges linearly and stalls at
        // large rotations). Both fall back to the default tangent for good when the exact
        // step is not a descent direction. Not with a multilevel hierarchy rebuilt from the
        // tangent (its coarse Cholesky needs a definite matrix).
        let exact_allowed = !(matches!(self.solver.basis, Basis::Bpx | Basis::Multigrid)
            && self.tangent_preconditioner == TangentPreconditioner::Rebuild);
        let mut exact = false;
        let mut exact_failed = false;
        for it in 0..=params.max_iterations {
            self.linearize_with(&x, !exact);
            let lin = self.lin.as_ref().expect("just linearised");
            if !lin.energy.is_finite() || lin.force.iter().any(|v| !v.is_finite()) {
                return Err(SimulationError::Diverged { iterations: cg_total.iterations });
            }
            let r = self.residual_from(&f, &lin.force, &x);
            let energy = lin.energy;
            rn = norm(&r);
            // (A norm that overflows, e.g. of a 1e300 N load, cannot be made small.)
            if !(rn.is_finite() && fnorm.is_finite()) {
                return Err(SimulationError::Diverged { iterations: cg_total.iterations });
            }
            if it == 0 {
                reference = fnorm.max(rn).max(f64::MIN_POSITIVE);
            }
            history.push(rn / reference);
            if let Some(m) = monitor.as_mut() {
                m(it, &x);
            }
            if rn <= params.tolerance * reference {
                converged = true;
                break;
            }
            if it == params.max_iterations {
                break;
            }
            newton_iterations = it + 1;
            let switch_below = if self.law == Law::NeoHookean { EXACT_TANGENT_BELOW } else { f64::INFINITY };
            if exact_allowed && !exact && !exact_failed && rn <= switch_below * reference {
                exact = true;
                self.linearize_with(&x, false);
            }
            // Solve K_T dx = r, dx = 0 on fixed DOFs.
            let mut dx = self.newton_direction(&r, rn / reference, direct, &mut cg_total, &mut setup)?;
            if exact && !(crate::solver::cg::dot(&r, &dx) > 0.0) {
                // Not a descent direction: back to the projected tangent for good.
                exact = false;
                exact_failed = true;
                self.linearize_with(&x, true);
                dx = self.newton_direction(&r, rn / reference, direct, &mut cg_total, &mut setup)?;
            }
            if dx.iter().any(|v| !v.is_finite()) {
                return Err(SimulationError::Diverged { iterations: cg_total.iterations });
            }
            // Line search. Neo-Hookean: backtracking (Armijo) on the total potential
            // `E(x) + ½ xᵀK_s x − fᵀx`. Corotational: backtracking until ‖r‖ decreases.
            // (Measured on the 45° cantilever: full steps without a safeguard converge
            // faster at small loads but diverge near the full load; a merit on the
            // corotational potential, whose gradient f_int is only up to O(strain²), fails
            // too; the monotone residual is slow but the only robust choice found.)
            let mut alpha = 1.0;
            let slope = -crate::solver::cg::dot(&r, &dx);
            let merit0 = if self.law == Law::NeoHookean { self.potential(energy, &x, &f) } else { rn };
            let mut xt = x.clone();
            loop {
                for i in 0..x.len() {
                    xt[i] = x[i] + alpha * dx[i];
                }
                if !params.line_search || alpha <= 1.0 / 1024.0 {
                    break;
                }
                let e = self.evaluate(self.law, &xt, false);
                let ok = if self.law == Law::NeoHookean {
                    let m = self.potential(e.energy, &xt, &f);
                    m.is_finite() && m <= merit0 + 1e-4 * alpha * slope.min(0.0)
                } else {
                    let m = norm(&self.residual_from(&f, &e.force, &xt));
                    m.is_finite() && m <= (1.0 - 1e-4 * alpha) * merit0
                };
                if ok {
                    break;
                }
                alpha *= 0.5;
            }
            x = xt;
        }
        let inverted = self.lin.as_ref().map_or(0, |l| l.inverted);
        if x.iter().any(|v| !v.is_finite()) {
            return Err(SimulationError::Diverged { iterations: cg_total.iterations });
        }
        self.u = x;
        self.v.iter_mut().for_each(|v| *v = 0.0);
        if !converged {
            return Err(SimulationError::NewtonNoConvergence {
                law: self.law.name(),
                residual: rn / reference,
                iterations: newton_iterations,
                tolerance: params.tolerance,
                inverted,
            });
        }
        Ok(StaticInfo {
            converged: true,
            cg: cg_total,
            wall_time: t0.elapsed().as_secs_f64(),
            preconditioner_setup: setup,
            newton_iterations,
            newton_residuals: history,
            inverted_cells: inverted,
        })
    }
}
