//! The simulation's side of contact ([`crate::contact`]): obstacles as part of the
//! scene, the contact points from the embedding, and the contact solve around the step's
//! (or the static solve's) CG.
//!
//! The contact points are the surface vertices, tied to the DOF nodes through their fine
//! cell's trilinear weights ([`Anchor::tie`]: on adaptive leaves the fine cell's corners
//! expand to the leaves' nodes, as for springs). `ρ` of the augmented Lagrangian is
//! `stiffness_factor × (E h + ρ_m h³ / dt²)` (`h` the fine cell size; the inertial part only
//! in time steps), the points' own stiffness in the step's operator.

use super::error::SimulationError;
use super::info::StepPhases;
use super::loads::Anchor;
use super::simulation::Simulation;
use crate::contact::grasp::Bilateral;
use crate::contact::solver::{ContactProblem, ObstacleStep};
use crate::contact::{ContactError, Grasp, ContactOutcome, ContactParams, ContactPoint, HapticModel, Motion, Obstacle, ObstacleReport, Pose, ShapeSpec};
use crate::discretization::Tie;
use crate::fem::Law;
use crate::solver::cg::CgInfo;
use crate::solver::warm_start::SolutionHistory;

impl Simulation {
    // ---------------------------------------------------------------- obstacles

    /// Adds an obstacle (see [`Obstacle::new`]). One that starts deeper than a fine cell
    /// inside the body is refused ([`ContactError::StartsInside`]); a shallower overlap is
    /// pushed out by the first step.
    pub fn add_obstacle(&mut self, name: &str, shape: ShapeSpec, friction: f64, motion: Motion) -> Result<(), SimulationError> {
        let o = Obstacle::new(name, shape, friction, motion, self.time)?;
        let h = self.fine_cell_size();
        let depth = self.deformed_surface().iter().map(|&x| -o.distance_at(&o.pose, x).phi).fold(0.0, f64::max);
        if depth > h {
            return Err(ContactError::StartsInside { name: name.to_string(), depth, limit: h }.into());
        }
        self.contact.push(o)?;
        Ok(())
    }

    pub fn remove_obstacle(&mut self, name: &str) -> Result<(), SimulationError> {
        self.contact.remove(name)?;
        Ok(())
    }

    pub fn obstacle_names(&self) -> Vec<String> {
        self.contact.names()
    }

    pub fn obstacle(&self, name: &str) -> Result<&Obstacle, SimulationError> {
        Ok(&self.contact.obstacles[self.contact.index(name)?])
    }

    /// Poses a fixed or driven obstacle for the end of the next step (`rotation`
    /// row-major, about the reference point; `velocity` of the reference point over the
    /// step, by default from the two poses).
    pub fn set_obstacle_pose(&mut self, name: &str, position: [f64; 3], rotation: Option<[f64; 9]>, velocity: Option<[f64; 3]>) -> Result<(), SimulationError> {
        let i = self.contact.index(name)?;
        self.contact.obstacles[i].set_target(position, rotation, velocity)?;
        Ok(())
    }

    pub fn contact_params(&self) -> ContactParams {
        self.contact.params
    }

    pub fn set_contact_params(&mut self, p: ContactParams) -> Result<(), SimulationError> {
        if let Some(t) = p.tolerance {
            if !(t.is_finite() && t > 0.0) {
                return Err(ContactError::Params(format!("tolerance must be finite and > 0 (m; the default is 1 % of the fine cell), got {t}")).into());
            }
        }
        if !(p.stiffness_factor.is_finite() && p.stiffness_factor > 0.0) {
            return Err(ContactError::Params(format!("stiffness_factor must be finite and > 0 (10 is the default), got {}", p.stiffness_factor)).into());
        }
        if !(p.force_tolerance.is_finite() && p.force_tolerance > 0.0) {
            return Err(ContactError::Params(format!("force_tolerance must be finite and > 0 (1e-2 is the default), got {}", p.force_tolerance)).into());
        }
        if p.max_iterations == 0 {
            return Err(ContactError::Params("max_iterations must be >= 1 (30 is the default)".into()).into());
        }
        self.contact.params = p;
        Ok(())
    }

    // ---------------------------------------------------------------- grasping

    /// Closes obstacle `name` on the surface points within one fine cell of it (see
    /// [`grasp_within`](Self::grasp_within)).
    pub fn grasp(&mut self, name: &str) -> Result<usize, SimulationError> {
        self.grasp_within(name, self.fine_cell_size())
    }

    /// Closes obstacle `name` on the surface points whose signed distance to it is at most
    /// `margin` (m) now: from the next step on they follow its rigid motion (bilateral
    /// constraints, see [`crate::contact::grasp`]). Returns how many it holds. Refused when
    /// no point is inside ([`ContactError::NothingToGrasp`]) or when it already holds some
    /// ([`ContactError::AlreadyGrasping`]: release first).
    pub fn grasp_within(&mut self, name: &str, margin: f64) -> Result<usize, SimulationError> {
        let i = self.contact.index(name)?;
        if !(margin.is_finite() && margin >= 0.0) {
            return Err(ContactError::GraspMargin { name: name.to_string(), value: margin }.into());
        }
        if let Some(g) = &self.contact.grasps[i] {
            return Err(ContactError::AlreadyGrasping { name: name.to_string(), points: g.points.len() }.into());
        }
        let x = self.deformed_surface();
        let g = Grasp::close(&self.contact.obstacles[i], &x, margin, &self.contact.warm[i]).ok_or_else(|| ContactError::NothingToGrasp { name: name.to_string(), margin })?;
        // Their contact forces on this tool become the grasp's starting multipliers.
        for p in &g.points {
            self.contact.warm[i].remove(p);
        }
        let n = g.points.len();
        self.contact.grasps[i] = Some(g);
        Ok(n)
    }

    /// Opens obstacle `name`: its grasped points are free again (they touch it as any
    /// obstacle from the next step on). Returns how many it held; an open tool releases
    /// nothing (0, not an error).
    pub fn release(&mut self, name: &str) -> Result<usize, SimulationError> {
        let i = self.contact.index(name)?;
        Ok(self.contact.grasps[i].take().map_or(0, |g| g.points.len()))
    }

    /// The points obstacle `name` holds (0 when open).
    pub fn grasped_points(&self, name: &str) -> Result<usize, SimulationError> {
        let i = self.contact.index(name)?;
        Ok(self.contact.grasps[i].as_ref().map_or(0, |g| g.points.len()))
    }

    /// The last solve's report of an obstacle (force of the obstacle on the body, N).
    pub fn contact_report(&self, name: &str) -> Result<ObstacleReport, SimulationError> {
        Ok(self.contact.report(name)?)
    }

    /// The last contact solve (`None` before the first or without obstacles).
    pub fn contact_outcome(&self) -> Option<&ContactOutcome> {
        self.contact.last.as_ref()
    }

    /// The force the body exerts on the obstacle in the last step (N): what a tool held
    /// by a haptic device feels (minus the obstacle's force on the body), the grasp's
    /// included.
    pub fn tool_force(&self, name: &str) -> Result<[f64; 3], SimulationError> {
        let f = self.contact.report(name)?.force;
        Ok([-f[0], -f[1], -f[2]])
    }

    /// Builds a haptic model after every step (see [`HapticModel`]).
    pub fn set_haptics(&mut self, on: bool) {
        self.contact.haptics_enabled = on;
    }

    /// The haptic model of an obstacle from the last step (needs [`set_haptics`](Self::set_haptics)).
    pub fn haptic_model(&self, name: &str) -> Result<HapticModel, SimulationError> {
        let i = self.contact.index(name)?;
        self.contact.haptics.get(i).cloned().flatten().ok_or_else(|| ContactError::NoHaptics { name: name.to_string() }.into())
    }

    fn fine_cell_size(&self) -> f64 {
        self.body.cell_size(self.body.max_level())
    }

    /// The surface vertices' ties on the current leaves.
    fn surface_ties(&self) -> Vec<Tie> {
        match &self.adaptive {
            Some(a) if a.surface_ties.len() == self.body.surface.vertices.len() => a.surface_ties.clone(),
            _ => self.body.embedding.points.iter().map(|p| Anchor::of(p).tie(&self.disc)).collect(),
        }
    }

    /// The contact points with `base` at `x = 0` for a step (`dt`: `start + dt H v`) or a
    /// static solve (`None`: the rest positions).
    fn contact_points(&self, dt: Option<f64>) -> Vec<ContactPoint> {
        let rest = &self.body.surface.vertices;
        self.surface_ties()
            .into_iter()
            .zip(rest)
            .map(|(tie, x)| {
                let u = tie.eval(&self.u);
                let start = [x[0] + u[0], x[1] + u[1], x[2] + u[2]];
                let base = match dt {
                    Some(dt) => {
                        let v = tie.eval(&self.v);
                        [start[0] + dt * v[0], start[1] + dt * v[1], start[2] + dt * v[2]]
                    }
                    None => *x,
                };
                ContactPoint { tie, base, start }
            })
            .collect()
    }

    /// The obstacles' poses at the end of a step from the current time (static: `dt` 0,
    /// a driven obstacle at its target), refusing those that would move more than a fine
    /// cell near the body.
    fn obstacle_steps(&self, dt: f64, points: &[ContactPoint]) -> Result<Vec<(Pose, [f64; 3])>, SimulationError> {
        let h = self.fine_cell_size();
        let mut out = Vec::new();
        for o in &self.contact.obstacles {
            let (end, v) = o.step_pose(self.time, if dt > 0.0 { dt } else { 1.0 });
            let v = if dt > 0.0 { v } else { [0.0; 3] };
            let moved = (0..3).map(|c| (end.position[c] - o.pose.position[c]).powi(2)).sum::<f64>().sqrt();
            if dt > 0.0 && moved > h {
                let near = points.iter().any(|p| o.distance_at(&end, p.start).phi < moved + h);
                if near {
                    return Err(ContactError::TooFast { name: o.name.clone(), distance: moved, dt, limit: h }.into());
                }
            }
            out.push((end, v));
        }
        Ok(out)
    }

    /// `y += Σ H_pᵀ S_p H_p x` of the contact rows in the current contact solve.
    pub(crate) fn apply_contact_rows(&self, x: &[f64], y: &mut [f64]) {
        if let Some(op) = &self.contact_op {
            op.apply_add(x, y);
        }
    }

    /// The step's linear solve: the plain CG without obstacles, else the contact loop
    /// around it (see [`crate::contact::solver`]). `dv` enters as the warm start.
    #[allow(clippy::too_many_arguments)]
    pub(super) fn solve_step_system(&mut self, dt: f64, cm: f64, ck: f64, cs: f64, rhs: &[f64], dv: &mut [f64], history: &mut SolutionHistory, phases: &mut StepPhases) -> Result<(CgInfo, f64), SimulationError> {
        if self.contact.obstacles.is_empty() {
            return Ok(self.run_cg_from(cm, ck, cs, rhs, dv, None, Some(history), Some(phases)));
        }
        let points = self.contact_points(Some(dt));
        let poses = self.obstacle_steps(dt, &points)?;
        let h = self.fine_cell_size();
        let k_point = self.material.young * h + self.material.density * h * h * h / (dt * dt);
        let mut setup_total = 0.0;
        let mut first = true;
        let outcome = {
            let mut hist = Some(history);
            let mut phases = Some(phases);
            let mut solve = |sim: &mut Simulation, op: &crate::contact::ContactOperator, extra: &[f64], forces: &[f64], x: &mut [f64]| {
                sim.contact_op = Some(op.clone());
                let b: Vec<f64> = rhs.iter().zip(extra).map(|(a, e)| a + e).collect();
                // The CG tolerance relative to the step's right-hand side with the contact
                // forces at the current multipliers, `‖rhs + s Hᵀλ‖`, not to `b`, which also
                // holds the augmented terms `ρ s Hᵀ g_c` (large and cancelled by the rows):
                // relative to `‖b‖`, a late multiplier update moves the residual less than
                // the tolerance, CG stops at 0 iterations, and the multipliers drift without
                // the positions following (no convergence in 30 updates on the liver bench
                // once the coarse levels see the rows).
                let saved_tol = sim.solver.tolerance;
                let physical: f64 = rhs.iter().zip(forces).map(|(a, e)| (a + e) * (a + e)).sum::<f64>().sqrt();
                let nb: f64 = b.iter().map(|v| v * v).sum::<f64>().sqrt();
                if nb > 0.0 && physical < nb {
                    sim.solver.tolerance *= physical / nb;
                }
                let (cg, setup) = if first { sim.run_cg_from(cm, ck, cs, &b, x, None, hist.take(), phases.take()) } else { sim.run_cg_from(cm, ck, cs, &b, x, None, None, None) };
                first = false;
                sim.solver.tolerance = saved_tol;
                setup_total += setup;
                sim.contact_op = None;
                cg
            };
            self.contact_loop(&points, dt, dt, &poses, k_point, dv, &mut solve)
        };
        let cg = CgInfo { iterations: outcome.cg_iterations, ..outcome.last_cg.clone() };
        if self.contact.haptics_enabled {
            self.build_haptics(&points, &outcome, dt, cm, ck, cs, &poses);
        }
        self.contact.pending = Some(poses.iter().map(|p| p.0).collect());
        self.contact.last = Some(outcome);
        Ok((cg, setup_total))
    }

    /// The contact loop over `points` with the obstacles at `poses`; `solve` runs the body's CG.
    #[allow(clippy::too_many_arguments)]
    fn contact_loop(&mut self, points: &[ContactPoint], scale: f64, dt: f64, poses: &[(Pose, [f64; 3])], k_point: f64, x: &mut [f64], solve: &mut dyn FnMut(&mut Simulation, &crate::contact::ContactOperator, &[f64], &[f64], &mut [f64]) -> CgInfo) -> ContactOutcome {
        let h = self.fine_cell_size();
        let set = std::mem::take(&mut self.contact);
        let p = set.params;
        let mut warm = set.warm.clone();
        let mut bilateral = Vec::new();
        for (oi, g) in set.grasps.iter().enumerate() {
            if let Some(g) = g {
                for ((&point, target), &lambda) in g.points.iter().zip(g.targets(&poses[oi].0)).zip(&g.lambda) {
                    bilateral.push(Bilateral { point, obstacle: oi as u32, target, lambda });
                }
            }
        }
        let outcome = {
            let steps: Vec<ObstacleStep> = set.obstacles.iter().zip(poses).map(|(o, (pose, v))| ObstacleStep { obstacle: o, pose: *pose, velocity: *v }).collect();
            let problem = ContactProblem {
                points,
                scale,
                dt,
                obstacles: &steps,
                rho: p.stiffness_factor * k_point,
                tolerance: p.tolerance.unwrap_or(0.01 * h),
                margin: h,
                max_iterations: p.max_iterations,
                method: p.method,
                force_tolerance: p.force_tolerance,
                bilateral: &bilateral,
            };
            let this = &mut *self;
            problem.solve(x, &mut warm, &mut |op, extra, forces, x| solve(this, op, extra, forces, x))
        };
        self.contact = set;
        self.contact.warm = warm;
        let mut forces = outcome.bilateral.iter();
        for g in self.contact.grasps.iter_mut().flatten() {
            for l in g.lambda.iter_mut() {
                *l = *forces.next().expect("one multiplier per grasped point");
            }
        }
        outcome
    }

    /// Moves the obstacles to the end of the step that just succeeded.
    pub(super) fn finish_contact_step(&mut self) {
        if let Some(poses) = self.contact.pending.take() {
            for (o, p) in self.contact.obstacles.iter_mut().zip(poses) {
                o.finish_step(p);
            }
        }
    }

    /// The static solve `(K + K_s) u = f` with contact (the linear law).
    pub(super) fn solve_static_contact(&mut self, f: &[f64], x: &mut [f64]) -> Result<(CgInfo, f64), SimulationError> {
        if self.law != Law::Linear {
            return Err(ContactError::NonlinearStatic.into());
        }
        let points = self.contact_points(None);
        let poses = self.obstacle_steps(0.0, &points)?;
        let k_point = self.material.young * self.fine_cell_size();
        let mut setup_total = 0.0;
        let mut solve = |sim: &mut Simulation, op: &crate::contact::ContactOperator, extra: &[f64], _forces: &[f64], x: &mut [f64]| {
            sim.contact_op = Some(op.clone());
            let b: Vec<f64> = f.iter().zip(extra).map(|(a, e)| a + e).collect();
            let (cg, setup) = sim.run_cg(0.0, 1.0, 1.0, &b, x, None);
            setup_total += setup;
            sim.contact_op = None;
            cg
        };
        let outcome = self.contact_loop(&points, 1.0, 0.0, &poses, k_point, x, &mut solve);
        let cg = CgInfo { iterations: outcome.cg_iterations, ..outcome.last_cg.clone() };
        self.contact.pending = Some(poses.iter().map(|p| p.0).collect());
        self.contact.last = Some(outcome);
        Ok((cg, setup_total))
    }

    /// The haptic models of the obstacles touching or holding the body (see [`HapticModel`]):
    /// one column of `W` per contact point (its normal) and three per grasped point (the
    /// world axes).
    #[allow(clippy::too_many_arguments)]
    fn build_haptics(&mut self, points: &[ContactPoint], outcome: &ContactOutcome, dt: f64, cm: f64, ck: f64, cs: f64, poses: &[(Pose, [f64; 3])]) {
        let n = self.u.len();
        let saved = self.solver.tolerance;
        // The compliance's columns to a relative residual of 0.1, symmetrised: on the liver
        // benchmark the device's force for a 0.5 mm move then differs from the next full
        // step's by 1.2 % against 1.3 % with columns to 1e-3, for a twentieth of the CG
        // iterations (the error is the model's linearisation, not the columns').
        self.solver.tolerance = 0.1;
        let axes = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]];
        let mut models = vec![None; self.contact.obstacles.len()];
        for (oi, model) in models.iter_mut().enumerate() {
            let act: Vec<_> = outcome.active.iter().filter(|a| a.obstacle == oi).collect();
            let grasp = self.contact.grasps[oi].clone();
            if act.is_empty() && grasp.is_none() {
                continue;
            }
            // The rows: (surface point, direction), contact normals first.
            let mut rows: Vec<(usize, [f64; 3])> = act.iter().map(|a| (a.point, a.normal)).collect();
            if let Some(g) = &grasp {
                rows.extend(g.points.iter().flat_map(|&p| axes.iter().map(move |&e| (p as usize, e))));
            }
            let m = rows.len();
            let mut w = vec![0.0; m * m];
            for (j, &(pj, dj)) in rows.iter().enumerate() {
                let mut b = vec![0.0; n];
                points[pj].tie.scatter_add(1.0, dj, &mut b);
                let mut col = vec![0.0; n];
                self.run_cg(cm, ck, cs, &b, &mut col, None);
                for (i, &(pi, di)) in rows.iter().enumerate() {
                    let hx = points[pi].tie.eval(&col);
                    w[i * m + j] = dt * dt * crate::contact::shape::dot(di, hx);
                }
            }
            *model = Some(HapticModel::from_parts(crate::contact::haptics::HapticParts {
                position: poses[oi].0.position,
                normals: act.iter().map(|a| a.normal).collect(),
                forces: act.iter().map(|a| crate::contact::shape::dot(a.normal, a.force)).collect(),
                gaps: act.iter().map(|a| a.gap).collect(),
                compliance: w,
                grasp_forces: grasp.map(|g| g.lambda).unwrap_or_default(),
            }));
        }
        self.solver.tolerance = saved;
        self.contact.haptics = models;
    }
}
