//! The implicit Euler step, and its recovery by substeps when an attempt fails.
//!
//! An attempt solves
//!
//! ```text
//! (M (1 + h β) + K (h α + h²) + K_s h²) Δv = h (f − f_int(u) − K_s u − (α K + β M) v)
//! v ← v + Δv,  u ← u + h v
//! ```
//!
//! and fails (nothing of the state changed) when the result is not finite, when CG stops at
//! its cap with a relative residual above [`SolverParams::retry_residual`] (or, in strict
//! mode, above the tolerance), or when a Neo-Hookean step inverts more than
//! [`SolverParams::max_inverted_fraction`] of the cells. A failed step is tried again as
//! 2, 4, … `2^max_substep_depth` substeps of `dt / 2^k`, the prescribed displacements of
//! fixed DOFs followed linearly in between; the end state is at `t + dt` either way.

use super::error::SimulationError;
use super::info::{SolverParams, StepInfo, StepPhases};
use super::nonlinear::Law;
use super::simulation::Simulation;
use crate::solver::cg::CgInfo;
use crate::solver::warm_start::SolutionHistory;
use std::time::Instant;

/// The linear system of one attempt at a step: `(cm M + ck K + cs K_s) Δv = rhs`, `dv` the
/// start (and, once solved, the solution).
pub(super) struct StepSystem {
    pub dt: f64,
    pub cm: f64,
    pub ck: f64,
    pub cs: f64,
    pub rhs: Vec<f64>,
    pub dv: Vec<f64>,
    inverted_before: usize,
    pub phases: StepPhases,
}

/// Why an attempt at a step was rejected.
#[derive(Debug, Clone)]
pub(super) enum Failure {
    NonFinite,
    Residual { residual: f64, iterations: usize },
    Inverted { cells: usize, of: usize },
    /// An input the step refuses whatever its length (contact: a tool too fast): no retry.
    Refused(SimulationError),
}

impl Failure {
    pub(super) fn describe(&self, p: &SolverParams) -> String {
        match self {
            Failure::NonFinite => "the solve produced non-finite values (NaN/inf)".into(),
            Failure::Residual { residual, iterations } => {
                let bound = if p.strict { p.tolerance } else { p.retry_residual.max(p.tolerance) };
                format!("CG stopped at {iterations} iterations with relative residual {residual:.3e} (above {bound:e})")
            }
            Failure::Inverted { cells, of } => format!("{cells} of {of} cells inverted (det F <= 0)"),
            Failure::Refused(e) => e.to_string(),
        }
    }
}

/// An attempt's statistics, accepted or not (they add up over the attempts of a step).
#[derive(Default)]
pub(super) struct Attempt {
    pub iterations: usize,
    pub residual: f64,
    pub converged: bool,
    setup: f64,
    inverted_cells: usize,
    phases: StepPhases,
}

/// What a failed step restores.
struct Saved {
    u: Vec<f64>,
    v: Vec<f64>,
    last_dv: Vec<f64>,
    history: SolutionHistory,
    time: f64,
}

impl Simulation {
    /// One implicit Euler step of length `dt` (s). A failed attempt is retried in
    /// substeps (see the module doc); a step that fails at every depth is an error
    /// ([`SimulationError::StepFailed`], or [`SimulationError::StepNoConvergence`] in
    /// strict mode) and leaves the state as it was.
    pub fn step(&mut self, dt: f64) -> Result<StepInfo, SimulationError> {
        if !(dt.is_finite() && dt > 0.0) {
            return Err(SimulationError::TimeStep(dt));
        }
        // On a rayon worker, as in `solve_static_monitored`.
        rayon::scope(|_| self.step_on_pool(dt))
    }

    pub(crate) fn step_on_pool(&mut self, dt: f64) -> Result<StepInfo, SimulationError> {
        let t0 = Instant::now();
        self.check_basis()?;
        let adapt = self.adapt_before_step();
        let mut total = Attempt::default();
        let (substeps, rejected) = match self.attempt(dt, &mut total) {
            Ok(()) => (1, 0),
            Err(Failure::Refused(e)) => return Err(e),
            Err(first) => self.recover(dt, first, &mut total)?,
        };
        if let Some(a) = self.adaptive.as_mut() {
            a.steps += 1;
        }
        Ok(StepInfo {
            iterations: total.iterations,
            relative_residual: total.residual,
            converged: total.converged,
            wall_time: t0.elapsed().as_secs_f64(),
            time: self.time,
            preconditioner_setup: total.setup,
            inverted_cells: total.inverted_cells,
            dofs: self.u.len(),
            phases: total.phases,
            adapt,
            substeps,
            rejected,
        })
    }

    /// Retries a failed step as `2^k` substeps, k = 1 ..= `max_substep_depth`; returns
    /// (substeps, rejected attempts).
    fn recover(&mut self, dt: f64, first: Failure, total: &mut Attempt) -> Result<(usize, usize), SimulationError> {
        let saved = Saved { u: self.u.clone(), v: self.v.clone(), last_dv: self.last_dv.clone(), history: self.dv_history.clone(), time: self.time };
        let target = self.constraints.prescribed.clone();
        let mut last = first;
        let mut rejected = 1;
        for k in 1..=self.solver.max_substep_depth {
            let n = 1usize << k;
            match self.substeps(dt, n, &saved, &target, total) {
                Ok(()) => {
                    self.constraints.prescribed = target;
                    self.time = saved.time + dt;
                    return Ok((n, rejected));
                }
                Err(f) => {
                    last = f;
                    rejected += 1;
                    self.u.clone_from(&saved.u);
                    self.v.clone_from(&saved.v);
                    self.last_dv.clone_from(&saved.last_dv);
                    self.dv_history = saved.history.clone();
                    self.time = saved.time;
                }
            }
        }
        self.constraints.prescribed = target;
        let substeps = 1usize << self.solver.max_substep_depth;
        let reason = last.describe(&self.solver);
        if self.solver.strict {
            if let Failure::Residual { residual, iterations } = last {
                return Err(SimulationError::StepNoConvergence { time: saved.time, residual, iterations, tolerance: self.solver.tolerance });
            }
        }
        Err(SimulationError::StepFailed { time: saved.time, dt, substeps, reason })
    }

    /// `n` substeps of `dt / n` from `saved`, the fixed DOFs' prescribed displacements
    /// moving linearly from their start to `target`.
    fn substeps(&mut self, dt: f64, n: usize, saved: &Saved, target: &[f64], total: &mut Attempt) -> Result<(), Failure> {
        let h = dt / n as f64;
        let (mut converged, mut worst) = (true, 0.0f64);
        for i in 1..=n {
            let s = i as f64 / n as f64;
            for (j, p) in self.constraints.prescribed.iter_mut().enumerate() {
                *p = if i == n { target[j] } else { saved.u[j] + s * (target[j] - saved.u[j]) };
            }
            self.attempt(h, total)?;
            converged &= total.converged;
            worst = worst.max(total.residual);
        }
        total.converged = converged;
        total.residual = worst;
        Ok(())
    }

    /// One attempt at a step of `h`: on success the state moves to `t + h`; on failure it
    /// is unchanged. The statistics add to `total` either way.
    fn attempt(&mut self, dt: f64, total: &mut Attempt) -> Result<(), Failure> {
        let mut sys = self.prepare_attempt(dt);
        self.sync_history_capacity();
        let mut history = std::mem::take(&mut self.dv_history);
        let (rhs, mut dv) = (std::mem::take(&mut sys.rhs), std::mem::take(&mut sys.dv));
        let solved = self.solve_step_system(dt, sys.cm, sys.ck, sys.cs, &rhs, &mut dv, &mut history, &mut sys.phases);
        self.dv_history = history;
        sys.dv = dv;
        let (cg, setup) = solved.map_err(Failure::Refused)?;
        let (v, u) = self.check_attempt(&sys, &cg, setup, total)?;
        self.accept_attempt(sys, v, u);
        Ok(())
    }

    /// The linear system of an attempt at a step of `dt` (the state unchanged).
    pub(super) fn prepare_attempt(&mut self, dt: f64) -> StepSystem {
        let t0 = Instant::now();
        let (alpha, beta) = (self.material.rayleigh_stiffness, self.material.rayleigh_mass);
        let n = self.u.len();
        // rhs = h (f − (K + K_s) u − (α K + β M) v)
        let f = self.external_force();
        // Nonlinear laws: one linearisation per step, at the start-of-step displacement;
        // f_int(u) replaces K u.
        let mut inverted_before = 0;
        let ku = if self.nonlinear() {
            let u = std::mem::take(&mut self.u);
            self.linearize_for_step(&u);
            self.u = u;
            let lin = self.lin.as_ref().expect("just linearised");
            inverted_before = lin.inverted;
            let mut ku = lin.force.clone();
            for s in self.springs.iter().flatten() {
                s.apply_add(1.0, &self.u, &mut ku);
            }
            ku
        } else {
            let mut ku = vec![0.0; n];
            self.apply_system(0.0, 1.0, 1.0, &self.u, &mut ku);
            ku
        };
        let mut dv_term = vec![0.0; n];
        if alpha != 0.0 || beta != 0.0 {
            self.apply_system(beta, alpha, 0.0, &self.v, &mut dv_term);
        }
        let rhs: Vec<f64> = (0..n).map(|i| dt * (f[i] - ku[i] - dv_term[i])).collect();
        let phases = StepPhases { forces: t0.elapsed().as_secs_f64(), ..Default::default() };
        // Fixed DOFs: reach the prescribed displacement at the end of the step.
        let mut dv = self.last_dv.clone();
        for i in 0..n {
            if self.constraints.fixed[i] {
                let v_new = (self.constraints.prescribed[i] - self.u[i]) / dt;
                dv[i] = v_new - self.v[i];
            }
        }
        StepSystem { dt, cm: 1.0 + dt * beta, ck: dt * alpha + dt * dt, cs: dt * dt, rhs, dv, inverted_before, phases }
    }

    /// Checks the solved attempt `sys` (its `dv`): the end-of-step `(v, u)` if accepted.
    pub(super) fn check_attempt(&self, sys: &StepSystem, cg: &CgInfo, setup: f64, total: &mut Attempt) -> Result<(Vec<f64>, Vec<f64>), Failure> {
        let (dt, dv, n) = (sys.dt, &sys.dv, self.u.len());
        total.iterations += cg.iterations;
        total.residual = cg.relative_residual;
        total.converged = cg.converged;
        total.setup += setup;
        total.inverted_cells = sys.inverted_before;
        total.phases.add(&sys.phases);
        if dv.iter().any(|x| !x.is_finite()) || !cg.relative_residual.is_finite() {
            return Err(Failure::NonFinite);
        }
        let p = &self.solver;
        let bound = if p.strict { p.tolerance } else { p.retry_residual.max(p.tolerance) };
        if p.tolerance > 0.0 && !cg.converged && cg.relative_residual > bound {
            return Err(Failure::Residual { residual: cg.relative_residual, iterations: cg.iterations });
        }
        let v: Vec<f64> = (0..n).map(|i| self.v[i] + dv[i]).collect();
        let u: Vec<f64> = (0..n).map(|i| self.u[i] + dt * v[i]).collect();
        if self.law() == Law::NeoHookean {
            // Inversions of the candidate state (only this law's energy is undefined there).
            let inverted = self.inverted_cells_at(&u);
            let cells = self.disc.cells().len();
            if inverted > sys.inverted_before && inverted as f64 > self.solver.max_inverted_fraction * cells as f64 {
                return Err(Failure::Inverted { cells: inverted, of: cells });
            }
        }
        Ok((v, u))
    }

    /// Moves the state to the end of the checked attempt `sys`.
    pub(super) fn accept_attempt(&mut self, sys: StepSystem, v: Vec<f64>, u: Vec<f64>) {
        self.v = v;
        self.u = u;
        self.dv_history.push(&sys.dv, &self.constraints.fixed);
        self.last_dv = sys.dv;
        self.time += sys.dt;
        self.finish_contact_step();
    }
}
