//! Static solves and what a simulation reports (the implicit Euler step is in `step.rs`).

use super::error::SimulationError;
use super::info::{StaticInfo, StaticTrace};
use super::simulation::Simulation;
use crate::solver::direct::DirectSolver;
use std::time::Instant;

impl Simulation {
    // ---------------------------------------------------------------- solves

    /// Static equilibrium `K u = f` by CG from the current displacement (warm start).
    /// Non-convergence to a positive tolerance is an error (the state keeps the last iterate).
    pub fn solve_static(&mut self) -> Result<StaticInfo, SimulationError> {
        self.solve_static_monitored(None)
    }

    /// As [`solve_static`](Self::solve_static), calling `monitor(k, u_k)` every iteration.
    pub fn solve_static_monitored(&mut self, monitor: Option<&mut (dyn FnMut(usize, &[f64]) + Send)>) -> Result<StaticInfo, SimulationError> {
        // The whole solve runs on a rayon worker: its many short parallel loops then fork
        // within the pool instead of each being injected from (and waited on by) an
        // outside thread, which costs more than the loops themselves on small bodies.
        rayon::scope(|_| self.solve_static_on_pool(monitor.map(|m| m as &mut dyn FnMut(usize, &[f64]))))
    }

    pub(crate) fn solve_static_on_pool(&mut self, monitor: Option<&mut dyn FnMut(usize, &[f64])>) -> Result<StaticInfo, SimulationError> {
        self.check_constrained()?;
        self.check_basis()?;
        if self.nonlinear() {
            if !self.contact.obstacles.is_empty() {
                return Err(crate::contact::ContactError::NonlinearStatic.into());
            }
            return self.solve_static_newton(monitor, false);
        }
        let t0 = Instant::now();
        let f = self.external_force();
        let mut x = self.u.clone();
        self.apply_prescribed(&mut x);
        let (cg, setup) = if self.contact.obstacles.is_empty() { self.run_cg(0.0, 1.0, 1.0, &f, &mut x, monitor) } else { self.solve_static_contact(&f, &mut x)? };
        if x.iter().any(|v| !v.is_finite()) {
            return Err(SimulationError::Diverged { iterations: cg.iterations });
        }
        self.finish_contact_step();
        self.u = x;
        self.v.iter_mut().for_each(|v| *v = 0.0);
        let info = StaticInfo { converged: cg.converged, wall_time: t0.elapsed().as_secs_f64(), cg, preconditioner_setup: setup, ..Default::default() };
        if !info.cg.converged && self.solver.tolerance > 0.0 {
            return Err(SimulationError::NoConvergence {
                residual: info.cg.relative_residual,
                iterations: info.cg.iterations,
                tolerance: self.solver.tolerance,
            });
        }
        Ok(info)
    }

    /// A static solve that records, after every CG (or Newton) iteration, the relative
    /// error `‖u_k − reference‖ / ‖reference‖` (`reference`: `3 n` values) and the
    /// displacement at the point `probe`: the convergence histories of the benchmarks.
    /// Stopping at the iteration cap is no error here (`converged: false` in the info).
    pub fn solve_static_traced(&mut self, reference: &[f64], probe: [f64; 3]) -> Result<StaticTrace, SimulationError> {
        if reference.len() != self.u.len() {
            return Err(SimulationError::StateLength { what: "reference", expected: self.u.len(), got: reference.len() });
        }
        super::simulation::check_finite("reference", reference)?;
        let tie = self.tie_point(probe)?;
        let norm = reference.iter().map(|x| x * x).sum::<f64>().sqrt().max(f64::MIN_POSITIVE);
        let mut errors = Vec::new();
        let mut probes = Vec::new();
        let mut monitor = |_k: usize, x: &[f64]| {
            let d: f64 = x.iter().zip(reference).map(|(a, b)| (a - b) * (a - b)).sum::<f64>().sqrt();
            errors.push(d / norm);
            probes.push(tie.eval(x));
        };
        let info = match self.solve_static_monitored(Some(&mut monitor)) {
            Ok(info) => info,
            Err(SimulationError::NoConvergence { residual, iterations, .. }) => StaticInfo {
                cg: crate::solver::cg::CgInfo { iterations, relative_residual: residual, converged: false, residual_history: Vec::new() },
                ..Default::default()
            },
            Err(SimulationError::NewtonNoConvergence { residual, iterations, .. }) => StaticInfo {
                cg: crate::solver::cg::CgInfo { relative_residual: residual, ..Default::default() },
                newton_iterations: iterations,
                ..Default::default()
            },
            Err(e) => return Err(e),
        };
        Ok(StaticTrace { errors, probes, info })
    }

    /// Static equilibrium by sparse Cholesky (faer) on the free DOFs: the reference.
    /// With a nonlinear law: Newton, each system solved directly.
    pub fn solve_static_direct(&mut self) -> Result<f64, SimulationError> {
        self.check_constrained()?;
        if self.nonlinear() {
            return rayon::scope(|_| self.solve_static_newton(None, true)).map(|i| i.wall_time);
        }
        let t0 = Instant::now();
        let f = self.external_force();
        let trip = self.system_triplets(0.0, 1.0, 1.0);
        let solver = DirectSolver::new(self.u.len(), &trip, &self.constraints.fixed)?;
        let mut x = vec![0.0; self.u.len()];
        self.apply_prescribed(&mut x);
        let mut apply = |p: &[f64], q: &mut [f64]| self.apply_system(0.0, 1.0, 1.0, p, q);
        solver.solve(&mut apply, &f, &mut x, &self.constraints.fixed);
        if x.iter().any(|v| !v.is_finite()) {
            return Err(SimulationError::Diverged { iterations: 0 });
        }
        self.u = x;
        self.v.iter_mut().for_each(|v| *v = 0.0);
        Ok(t0.elapsed().as_secs_f64())
    }

    /// A static solve needs a fixed DOF or a spring (else `K` is singular).
    pub(super) fn check_constrained(&self) -> Result<(), SimulationError> {
        if self.constraints.fixed.iter().any(|&f| f) || self.springs.iter().any(|s| s.is_some()) {
            Ok(())
        } else {
            Err(SimulationError::Unconstrained)
        }
    }

    pub(super) fn apply_prescribed(&self, x: &mut [f64]) {
        for i in 0..x.len() {
            if self.constraints.fixed[i] {
                x[i] = self.constraints.prescribed[i];
            }
        }
    }

    // ---------------------------------------------------------------- outputs

    /// Kinetic `½ vᵀ M v`, elastic `½ uᵀ K u`, spring and gravity potential energies.
    pub fn energies(&self) -> [f64; 4] {
        let n = self.u.len();
        let mut y = vec![0.0; n];
        self.apply_mass(&self.v, &mut y);
        let kin = 0.5 * crate::solver::cg::dot(&self.v, &y);
        let ela = self.elastic_energy();
        let mut spr = 0.0;
        for s in self.springs.iter().flatten() {
            let p = s.anchor_position(&self.u);
            let d2: f64 = (0..3).map(|c| (p[c] - s.target[c]).powi(2)).sum();
            spr += 0.5 * s.stiffness * d2;
        }
        let mut grav = 0.0;
        for (i, &m) in self.ops.node_mass.iter().enumerate() {
            for c in 0..3 {
                grav -= m * self.gravity[c] * self.u[3 * i + c];
            }
        }
        [kin, ela, spr, grav]
    }

    /// Nodal reaction forces `K u + K_s u − f` (non-zero on fixed DOFs at equilibrium).
    pub fn residual_forces(&self) -> Vec<f64> {
        let n = self.u.len();
        let y = self.internal_force(&self.u);
        let f = self.external_force();
        (0..n).map(|i| y[i] - f[i]).collect()
    }

    /// Displacement at points (m), by interpolation in their leaves.
    pub fn probe(&self, points: &[[f64; 3]]) -> Result<Vec<[f64; 3]>, SimulationError> {
        points.iter().map(|&p| Ok(self.tie_point(p)?.eval(&self.u))).collect()
    }

    /// Deformed surface vertex positions.
    pub fn deformed_surface(&self) -> Vec<[f64; 3]> {
        let mut out = Vec::new();
        self.deformed_surface_into(&mut out);
        out
    }

    /// [`deformed_surface`](Self::deformed_surface) into `out` (its allocation reused).
    pub fn deformed_surface_into(&self, out: &mut Vec<[f64; 3]>) {
        let vertices = &self.body.surface.vertices;
        out.clear();
        if let Some(a) = &self.adaptive {
            out.extend(a.surface_ties.iter().zip(vertices).map(|(t, x)| {
                let d = t.eval(&self.u);
                [x[0] + d[0], x[1] + d[1], x[2] + d[2]]
            }));
            return;
        }
        let cells = self.body.cell_nodes();
        out.extend(self.body.embedding.points.iter().zip(vertices).map(|(e, x)| {
            let nodes = cells[e.cell as usize];
            let mut p = *x;
            for a in 0..8 {
                for c in 0..3 {
                    p[c] += e.weights[a] * self.u[3 * nodes[a] as usize + c];
                }
            }
            p
        }));
    }

    /// Displacement of every fine node of the body (3 per node, m): the state itself on
    /// the uniform level, the leaves' field at the fine nodes on adaptive leaves (what
    /// rendering levels and comparisons with a uniform run read).
    pub fn fine_displacement(&self) -> std::borrow::Cow<'_, [f64]> {
        self.disc.fine_field(&self.u)
    }

    /// Scalar triplets of `c_m M + c_k K + c_s K_s`.
    pub fn system_triplets(&self, cm: f64, ck: f64, cs: f64) -> Vec<(usize, usize, f64)> {
        let k = &self.ops.assembled().stiffness;
        let kvals = self.stiffness_values();
        let mut terms = vec![(ck, &*kvals)];
        if cm != 0.0 {
            terms.push((cm, &self.ops.assembled().mass));
        }
        let mut t = k.triplets(&terms);
        if cs != 0.0 {
            for s in self.springs.iter().flatten() {
                for &(na, wa) in &s.tie.entries {
                    for &(nb, wb) in &s.tie.entries {
                        let v = cs * s.stiffness * wa * wb;
                        if v != 0.0 {
                            for c in 0..3 {
                                t.push((3 * na as usize + c, 3 * nb as usize + c, v));
                            }
                        }
                    }
                }
            }
        }
        t
    }
}

impl Simulation {
    /// Positions of the cells' corner nodes (m): at rest, or `deformed` by the current
    /// displacement (a hanging corner takes the coarser leaf's interpolated value).
    pub fn corner_positions(&self, deformed: bool) -> Vec<[f64; 3]> {
        let keys = self.disc.corner_keys();
        let h = self.body.cell_size(self.body.max_level());
        let o = self.body.root.origin;
        let mut u = vec![0.0; 3 * keys.len()];
        if deformed {
            self.disc.expand(&self.u, &mut u);
        }
        keys.iter()
            .enumerate()
            .map(|(i, &k)| {
                let c = crate::geometry::lattice::unpack(k);
                std::array::from_fn(|x| o[x] + c[x] as f64 * h + u[3 * i + x])
            })
            .collect()
    }

    /// The edges of the mechanical leaves, each once: `[corner a, corner b, level]` over
    /// the nodes of [`corner_positions`](Self::corner_positions) (an edge shared by leaves of
    /// two levels counts for the finer).
    pub fn leaf_edges(&self) -> Vec<[u32; 3]> {
        const EDGES: [(usize, usize); 12] = [(0, 1), (2, 3), (4, 5), (6, 7), (0, 2), (1, 3), (4, 6), (5, 7), (0, 4), (1, 5), (2, 6), (3, 7)];
        let mut out: Vec<[u32; 3]> = Vec::with_capacity(3 * self.disc.cells().len());
        for (c, corners) in self.disc.cells().iter().enumerate() {
            let level = self.disc.cell(c).level;
            for &(a, b) in &EDGES {
                let (p, q) = (corners[a].min(corners[b]), corners[a].max(corners[b]));
                out.push([p, q, level]);
            }
        }
        out.sort_unstable_by(|x, y| (x[0], x[1], std::cmp::Reverse(x[2])).cmp(&(y[0], y[1], std::cmp::Reverse(y[2]))));
        out.dedup_by(|x, y| x[0] == y[0] && x[1] == y[1]);
        out
    }

    /// Whether each surface vertex is held: every DOF node it is tied to (with a non-zero
    /// weight) has all three axes fixed, so the vertex cannot move.
    pub fn fixed_surface_vertices(&self) -> Vec<bool> {
        let fixed = &self.constraints.fixed;
        let held = |i: u32| (0..3).all(|c| fixed[3 * i as usize + c]);
        self.body
            .embedding
            .points
            .iter()
            .map(|p| super::loads::Anchor::of(p).tie(&self.disc).entries.iter().filter(|e| e.1 > 1e-12).all(|e| held(e.0)))
            .collect()
    }
}
