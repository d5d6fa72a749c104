//! Several simulated bodies stepped together, kept from passing through each other.
//!
//! Each step is one implicit Euler step of every body, coupled by contact rows between
//! each body's surface vertices and every other body's deformed surface (see [`pairs`]):
//! a partitioned augmented Lagrangian. The multipliers `λ` of the rows are shared by the
//! two bodies of a pair, so the forces on the two are equal and opposite. Each outer
//! iteration solves the bodies one after the other (block Gauss–Seidel), body `i` with
//! the rows' force affine in its own unknown and the other bodies at their latest
//! iterate,
//!
//! ```text
//! (A_i + ρ h² Σ H_pᵀ n nᵀ H_p) x_i = b_i + h Σ H_pᵀ n (λ − ρ g_rest)
//! ```
//!
//! (`g_rest` the gap without body `i`'s term, the sums over the rows touching `i` whose
//! trial force `λ − ρ g` is positive), each with its own obstacles (a floor) solved inside
//! by its own contact loop and its own multigrid-preconditioned CG. Then
//! `λ ← max(0, λ − ρ g(x))` and the rows are detected again at the new positions (the
//! closest-point and winding trees of each body's end-of-step surface rebuilt), the
//! multipliers carried over by (body, vertex, other body). The loop stops when no vertex
//! penetrates another body by more than the tolerance, no vertex carrying a force is
//! farther than it, no sticking vertex slipped by more than it, and no multiplier changed
//! by more than `force_tolerance` of the largest. `ρ = stiffness_factor × min(E h + ρ_m h³
//! / dt²)` over the pair (the points' own stiffness, as for obstacles); a smaller factor
//! than the obstacles' makes the Gauss–Seidel sweeps contract faster, a larger one the
//! multiplier updates.
//!
//! Friction: Coulomb, with a coefficient `μ` per pair of bodies ([`WorldParams::friction`]
//! for every pair, [`WorldContact::set_pair_friction`] for one). A row then has the two
//! tangential components of [`pairs`] too, and its multiplier `λ = (λ_n, λ_t)` is updated
//! by the same projection onto the Coulomb cone as the obstacles' rows
//! ([`crate::contact::solver`]): separate, stick (`λ = τ`, the row's force
//! `σ R (λ − ρ g_rest) − ρ h² H x_i` on all three components, `σ = ±1` the side) or slide
//! (the normal as for sticking, the tangential force the last update's cone force held
//! about the last iterate, the proximal step of the obstacle solve). With `μ = 0` a row
//! is the normal row alone, as before friction existed.

mod pairs;

use super::error::SimulationError;
use super::loads::Anchor;
use super::simulation::Simulation;
use super::step::{Attempt, StepSystem};
use crate::contact::shape::{norm, scale, sub};
use crate::contact::solver::{affine_force, project_cone, row_matrix, State};
use crate::contact::{ContactOperator, Motion, ShapeSpec};
use crate::discretization::Tie;
use crate::solver::warm_start::SolutionHistory;
use pairs::{Row, Surface};
use std::collections::HashMap;
use std::time::Instant;
use thiserror::Error;

/// What can go wrong with a [`World`].
#[derive(Debug, Error, Clone, PartialEq)]
pub enum WorldError {
    #[error("body {index}: {source}")]
    Body { index: usize, source: SimulationError },
    #[error("bodies {a} and {b} start interpenetrating: a surface vertex of body {a} lies {depth:.3e} m inside body {b} (more than the contact tolerance {tolerance:.3e} m); move the bodies apart (or build them from meshes that do not overlap) before adding them")]
    StartsInside { a: usize, b: usize, depth: f64, tolerance: f64 },
    #[error("body {index} is at t = {time} s but the world's bodies are at t = {world} s: add bodies before stepping, or at the world's time")]
    Time { index: usize, time: f64, world: f64 },
    #[error("no body {index}: the world has {count} bodies (indices 0 to {count} - 1)")]
    NoBody { index: usize, count: usize },
    #[error("the same simulation was added twice (as bodies {first} and {second}): make a second Simulation for a second body")]
    SameBody { first: usize, second: usize },
    #[error("time step must be a finite number > 0 (s), got {0}; 0.01 is a good start")]
    TimeStep(f64),
    #[error("invalid world contact parameter: {0}")]
    Params(String),
    #[error("the world step from t = {time} s failed for body {index}: {reason}; the state of every body was kept: reduce dt, add damping, or stiffen the bodies")]
    StepFailed { time: f64, index: usize, reason: String },
}

impl WorldError {
    fn body(index: usize) -> impl Fn(SimulationError) -> WorldError {
        move |source| WorldError::Body { index, source }
    }
}

/// Parameters of the contact between bodies.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct WorldParams {
    /// Penetration (and separation under force) tolerance (m); `None`: 1 % of the
    /// smallest fine cell of the bodies.
    pub tolerance: Option<f64>,
    /// `ρ` as a multiple of the points' stiffness. Default 0.2 (see the module docs).
    pub stiffness_factor: f64,
    /// Outer iterations (multiplier updates) at most. Default 50.
    pub max_iterations: usize,
    /// Largest change of a multiplier in the last update, relative to the largest, for
    /// the loop to stop. Default 1e-2.
    pub force_tolerance: f64,
    /// Coulomb coefficient between bodies, for every pair without its own
    /// ([`WorldContact::set_pair_friction`]). Default 0 (frictionless).
    pub friction: f64,
}

impl Default for WorldParams {
    fn default() -> Self {
        Self { tolerance: None, stiffness_factor: 0.2, max_iterations: 50, force_tolerance: 1e-2, friction: 0.0 }
    }
}

fn check_friction(mu: f64) -> Result<(), WorldError> {
    if mu.is_finite() && mu >= 0.0 {
        Ok(())
    } else {
        Err(WorldError::Params(format!("friction must be a finite number >= 0 (the Coulomb coefficient between the bodies; 0 is frictionless), got {mu}")))
    }
}

impl WorldParams {
    pub fn validate(&self) -> Result<(), WorldError> {
        if let Some(t) = self.tolerance {
            if !(t.is_finite() && t > 0.0) {
                return Err(WorldError::Params(format!("tolerance must be finite and > 0 (m; the default is 1 % of the smallest fine cell), got {t}")));
            }
        }
        if !(self.stiffness_factor.is_finite() && self.stiffness_factor > 0.0) {
            return Err(WorldError::Params(format!("stiffness_factor must be finite and > 0 (0.2 is the default), got {}", self.stiffness_factor)));
        }
        if !(self.force_tolerance.is_finite() && self.force_tolerance > 0.0) {
            return Err(WorldError::Params(format!("force_tolerance must be finite and > 0 (1e-2 is the default), got {}", self.force_tolerance)));
        }
        if self.max_iterations == 0 {
            return Err(WorldError::Params("max_iterations must be >= 1 (50 is the default)".into()));
        }
        check_friction(self.friction)
    }
}

/// The contact between two bodies `a < b` over the last step.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct PairReport {
    pub a: usize,
    pub b: usize,
    /// Rows carrying a force (vertices of either body against the other's surface).
    pub points: usize,
    /// Total force of body `b` on body `a` (N; `b` feels the opposite).
    pub force: [f64; 3],
    /// Deepest penetration of a vertex of either body into the other at the end of the
    /// step (m, ≥ 0).
    pub max_penetration: f64,
    /// Of the `points`, those sticking (the others slide; all slide without friction).
    pub sticking: usize,
}

/// What a world step did.
#[derive(Debug, Clone, Default)]
pub struct WorldStepInfo {
    /// Outer iterations (each solves every body once).
    pub iterations: usize,
    /// The contact between bodies was solved to the tolerances.
    pub converged: bool,
    /// CG iterations per body over the step.
    pub cg_iterations: Vec<usize>,
    /// Per body, the relative residual of its last linear solve.
    pub residuals: Vec<f64>,
    /// Per body, whether its last linear solve converged.
    pub cg_converged: Vec<bool>,
    /// Wall-clock time of the step (s).
    pub wall_time: f64,
    /// Time spent rebuilding the surfaces' trees and detecting the rows (s).
    pub detection_time: f64,
    /// Every pair of bodies, `a < b`, in order.
    pub pairs: Vec<PairReport>,
    /// The penetration tolerance used (m).
    pub tolerance: f64,
    /// The time after the step (s).
    pub time: f64,
}

/// The contact between bodies: parameters and what is kept between steps. Steps bodies
/// held elsewhere ([`step_bodies`](Self::step_bodies)); [`World`] owns its bodies.
#[derive(Debug, Clone, Default)]
pub struct WorldContact {
    pub params: WorldParams,
    /// Coulomb coefficients of pairs `(a, b)`, `a < b`, other than `params.friction`.
    pair_friction: HashMap<(usize, usize), f64>,
    /// The last step's forces on body `a` (world) by (body a, vertex, other body).
    warm: Carry,
    pub last: Option<WorldStepInfo>,
}

type Carry = HashMap<(u32, u32, u32), [f64; 3]>;

fn fine_cell(sim: &Simulation) -> f64 {
    sim.body.cell_size(sim.body.max_level())
}

/// The surface vertices' ties on the current leaves.
fn surface_ties(sim: &Simulation) -> Vec<Tie> {
    match &sim.adaptive {
        Some(a) if a.surface_ties.len() == sim.body.surface.vertices.len() => a.surface_ties.clone(),
        _ => sim.body.embedding.points.iter().map(|p| Anchor::of(p).tie(&sim.disc)).collect(),
    }
}

/// A body's surface over a step of `dt` (`dt` 0: the current positions).
fn surface(sim: &Simulation, dt: f64) -> Surface {
    let ties = surface_ties(sim);
    let base = ties
        .iter()
        .zip(&sim.body.surface.vertices)
        .map(|(t, x)| {
            let (u, v) = (t.eval(&sim.u), t.eval(&sim.v));
            std::array::from_fn(|c| x[c] + u[c] + dt * v[c])
        })
        .collect();
    let start = ties
        .iter()
        .zip(&sim.body.surface.vertices)
        .map(|(t, x)| {
            let u = t.eval(&sim.u);
            std::array::from_fn(|c| x[c] + u[c])
        })
        .collect();
    Surface { ties, start, base, triangles: sim.body.surface.triangles.clone(), dt }
}

impl WorldContact {
    /// Sets the Coulomb coefficient between bodies `a` and `b` (either order).
    pub fn set_pair_friction(&mut self, a: usize, b: usize, mu: f64) -> Result<(), WorldError> {
        check_friction(mu)?;
        if a == b {
            return Err(WorldError::Params(format!("a friction pair needs two different bodies, got {a} and {b}")));
        }
        self.pair_friction.insert((a.min(b), a.max(b)), mu);
        Ok(())
    }

    /// The Coulomb coefficient between bodies `a` and `b`.
    pub fn friction(&self, a: usize, b: usize) -> f64 {
        self.pair_friction.get(&(a.min(b), a.max(b))).copied().unwrap_or(self.params.friction)
    }

    pub fn tolerance(&self, bodies: &[&Simulation]) -> f64 {
        self.params.tolerance.unwrap_or_else(|| 0.01 * bodies.iter().map(|s| fine_cell(s)).fold(f64::INFINITY, f64::min))
    }

    /// Refuses bodies that overlap by more than the tolerance (body `a`'s vertices inside
    /// body `b`'s current surface).
    pub fn check_separate(&self, bodies: &[&Simulation]) -> Result<(), WorldError> {
        let tol = self.tolerance(bodies);
        let surfaces: Vec<Surface> = bodies.iter().map(|s| surface(s, 0.0)).collect();
        for (b, sb) in surfaces.iter().enumerate() {
            let sdf = sb.sdf(sb.base.clone());
            let (lo, hi) = sdf.bounds();
            for (a, sa) in surfaces.iter().enumerate() {
                if a == b {
                    continue;
                }
                let depth = sa.base.iter().filter(|y| (0..3).all(|c| y[c] >= lo[c] && y[c] <= hi[c])).map(|&y| -sdf.distance(y).phi).fold(0.0, f64::max);
                if depth > tol {
                    return Err(WorldError::StartsInside { a, b, depth, tolerance: tol });
                }
            }
        }
        Ok(())
    }

    /// Rows of every vertex within `margin` of another body's surface at the velocity
    /// changes `xs`, the multipliers from `carry`.
    fn detect(&self, surfaces: &[Surface], xs: &[&[f64]], margin: f64, carry: &Carry) -> Vec<Row> {
        let positions: Vec<Vec<[f64; 3]>> = surfaces.iter().zip(xs).map(|(s, x)| s.positions(x)).collect();
        let mut rows = Vec::new();
        for (b, sb) in surfaces.iter().enumerate() {
            let sdf = sb.sdf(positions[b].clone());
            let (lo, hi) = sdf.bounds();
            for (a, sa) in surfaces.iter().enumerate() {
                if a == b {
                    continue;
                }
                for (p, &y) in positions[a].iter().enumerate() {
                    if (0..3).any(|c| y[c] < lo[c] - margin || y[c] > hi[c] + margin) {
                        continue;
                    }
                    let (d, q, t) = sdf.query(y);
                    if d.phi >= margin {
                        continue;
                    }
                    let mut r = Row::new(a, b, p as u32, sa, sb, y, &positions[b], d, q, t, self.friction(a, b));
                    if let Some(&f) = carry.get(&(a as u32, p as u32, b as u32)) {
                        r.carry(f);
                    }
                    rows.push(r);
                }
            }
        }
        rows
    }

    /// One coupled step of `dt` of `bodies` (see the module docs). On failure no body's
    /// state changed.
    pub fn step_bodies(&mut self, bodies: &mut [&mut Simulation], dt: f64) -> Result<WorldStepInfo, WorldError> {
        if !(dt.is_finite() && dt > 0.0) {
            return Err(WorldError::TimeStep(dt));
        }
        self.params.validate()?;
        rayon::scope(|_| self.step_on_pool(bodies, dt))
    }

    fn step_on_pool(&mut self, bodies: &mut [&mut Simulation], dt: f64) -> Result<WorldStepInfo, WorldError> {
        let t0 = Instant::now();
        let nb = bodies.len();
        for (i, sim) in bodies.iter_mut().enumerate() {
            sim.check_basis().map_err(WorldError::body(i))?;
            sim.adapt_before_step();
            sim.sync_history_capacity();
        }
        let mut systems: Vec<StepSystem> = bodies.iter_mut().map(|s| s.prepare_attempt(dt)).collect();
        let surfaces: Vec<Surface> = bodies.iter().map(|s| surface(s, dt)).collect();
        let refs: Vec<&Simulation> = bodies.iter().map(|s| &**s).collect();
        let tol = self.tolerance(&refs);
        let margin = refs.iter().map(|s| fine_cell(s)).fold(0.0, f64::max);
        let k_point: Vec<f64> = refs
            .iter()
            .map(|s| {
                let h = fine_cell(s);
                s.material.young * h + s.material.density * h * h * h / (dt * dt)
            })
            .collect();
        let rho = |r: &Row| self.params.stiffness_factor * k_point[r.a].min(k_point[r.b]);
        let mut info = WorldStepInfo { cg_iterations: vec![0; nb], residuals: vec![0.0; nb], cg_converged: vec![true; nb], tolerance: tol, ..Default::default() };
        let mut cgs = vec![(crate::solver::cg::CgInfo::default(), 0.0); nb];
        let mut td = Instant::now();
        let mut rows = {
            let xs: Vec<&[f64]> = systems.iter().map(|s| &s.dv[..]).collect();
            self.detect(&surfaces, &xs, margin, &self.warm)
        };
        info.detection_time += td.elapsed().as_secs_f64();
        for it in 0..self.params.max_iterations {
            info.iterations = it + 1;
            for r in rows.iter_mut() {
                let g = r.gap(dt, &systems[r.a].dv, &systems[r.b].dv);
                r.state = project_cone(r.lambda, g, rho(r), r.mu).1;
            }
            for i in 0..nb {
                let mut op = ContactOperator::default();
                let mut extra = vec![0.0; systems[i].dv.len()];
                for r in rows.iter().filter(|r| r.state != State::Free && (r.a == i || r.b == i)) {
                    let k = rho(r);
                    // The row as the obstacle solve sees it from body i (side σ):
                    // g = g_rest + σ h Rᵀ H x_i, the force on i σ R λ.
                    let (ta, tb) = (r.term_a(dt, &systems[r.a].dv), r.term_b(dt, &systems[r.b].dv));
                    let (sigma, tie, rest, own) = if r.a == i {
                        (1.0, &r.tie_p, sub(r.gc, tb), ta)
                    } else {
                        (-1.0, &r.tie_q, std::array::from_fn(|c| r.gc[c] + ta[c]), scale(-1.0, tb))
                    };
                    if let Some((f0, full)) = affine_force(r.state, r.mu, r.lambda, r.lambda, rest, own, k) {
                        tie.scatter_add(dt, scale(sigma, pairs::to_world(&r.frame, f0)), &mut extra);
                        op.rows.push((tie.clone(), row_matrix(r.normal(), full, k * dt * dt)));
                    }
                }
                let sim = &mut *bodies[i];
                let sys = &mut systems[i];
                let b: Vec<f64> = sys.rhs.iter().zip(&extra).map(|(a, e)| a + e).collect();
                sim.coupling_op = if op.is_empty() { None } else { Some(op) };
                // The warm-start history only for the first solve (later ones start from
                // the last iterate).
                let mut history = if it == 0 { std::mem::take(&mut sim.dv_history) } else { SolutionHistory::new(0) };
                let solved = sim.solve_step_system(dt, sys.cm, sys.ck, sys.cs, &b, &mut sys.dv, &mut history, &mut sys.phases);
                if it == 0 {
                    sim.dv_history = history;
                }
                sim.coupling_op = None;
                let (cg, setup) = solved.map_err(WorldError::body(i))?;
                info.cg_iterations[i] += cg.iterations;
                info.residuals[i] = cg.relative_residual;
                info.cg_converged[i] = cg.converged;
                cgs[i] = (cg, cgs[i].1 + setup);
            }
            // Multiplier update (the cone projection); sticking rows must not slip.
            let (mut change, mut largest, mut slip_ok) = (0.0f64, 0.0f64, true);
            for r in rows.iter_mut() {
                let g = r.gap(dt, &systems[r.a].dv, &systems[r.b].dv);
                let (l, state) = project_cone(r.lambda, g, rho(r), r.mu);
                if state == State::Stick && g[1].hypot(g[2]) > tol {
                    slip_ok = false;
                }
                change = change.max(norm(sub(l, r.lambda)));
                largest = largest.max(norm(l));
                r.lambda = l;
                r.state = state;
            }
            // Linearise again at the new positions; check there.
            let carry: Carry = rows.iter().filter(|r| r.lambda[0] > 0.0).map(|r| ((r.a as u32, r.point, r.b as u32), r.force())).collect();
            td = Instant::now();
            rows = {
                let xs: Vec<&[f64]> = systems.iter().map(|s| &s.dv[..]).collect();
                self.detect(&surfaces, &xs, margin, &carry)
            };
            info.detection_time += td.elapsed().as_secs_f64();
            let gaps_ok = rows.iter().all(|r| r.phi >= -tol && !(r.lambda[0] > 0.0 && r.phi > tol));
            if gaps_ok && slip_ok && change <= self.params.force_tolerance * largest {
                info.converged = true;
                break;
            }
        }
        let sticking: Vec<bool> = rows.iter().map(|r| project_cone(r.lambda, r.gap(dt, &systems[r.a].dv, &systems[r.b].dv), rho(r), r.mu).1 == State::Stick).collect();
        // Accept every body or none.
        let mut candidates = Vec::with_capacity(nb);
        for (i, sim) in bodies.iter().enumerate() {
            let mut total = Attempt::default();
            let (cg, setup) = &cgs[i];
            let cg = crate::solver::cg::CgInfo { iterations: info.cg_iterations[i], ..cg.clone() };
            match sim.check_attempt(&systems[i], &cg, *setup, &mut total) {
                Ok(vu) => candidates.push(vu),
                Err(f) => return Err(WorldError::StepFailed { time: sim.time, index: i, reason: f.describe(&sim.solver) }),
            }
        }
        for ((sim, sys), (v, u)) in bodies.iter_mut().zip(systems).zip(candidates) {
            sim.accept_attempt(sys, v, u);
        }
        self.warm = rows.iter().filter(|r| r.lambda[0] > 0.0).map(|r| ((r.a as u32, r.point, r.b as u32), r.force())).collect();
        for a in 0..nb {
            for b in a + 1..nb {
                let mut rep = PairReport { a, b, ..Default::default() };
                for (r, &stuck) in rows.iter().zip(&sticking).filter(|(r, _)| (r.a == a && r.b == b) || (r.a == b && r.b == a)) {
                    rep.max_penetration = rep.max_penetration.max(-r.phi);
                    if r.lambda[0] > 0.0 {
                        rep.points += 1;
                        rep.sticking += usize::from(stuck);
                        let sign = if r.a == a { 1.0 } else { -1.0 };
                        let f = r.force();
                        for c in 0..3 {
                            rep.force[c] += sign * f[c];
                        }
                    }
                }
                info.pairs.push(rep);
            }
        }
        info.time = bodies.first().map(|s| s.time).unwrap_or(0.0);
        info.wall_time = t0.elapsed().as_secs_f64();
        self.last = Some(info.clone());
        Ok(info)
    }
}

/// Bodies stepped together: each a [`Simulation`] with its own obstacles, the obstacles
/// shared by all ([`add_obstacle`](Self::add_obstacle)) and the contact between them.
#[derive(Default)]
pub struct World {
    bodies: Vec<Simulation>,
    pub contact: WorldContact,
}

impl World {
    pub fn new() -> Self {
        Self::default()
    }

    /// Adds a body at the world's time; one that overlaps another body is refused
    /// ([`WorldError::StartsInside`]). Returns its index.
    pub fn add_body(&mut self, sim: Simulation) -> Result<usize, WorldError> {
        let index = self.bodies.len();
        if let Some(first) = self.bodies.first() {
            if sim.time != first.time {
                return Err(WorldError::Time { index, time: sim.time, world: first.time });
            }
        }
        let mut all: Vec<&Simulation> = self.bodies.iter().collect();
        all.push(&sim);
        self.contact.check_separate(&all)?;
        self.bodies.push(sim);
        Ok(index)
    }

    pub fn bodies(&self) -> &[Simulation] {
        &self.bodies
    }

    pub fn body(&self, index: usize) -> Result<&Simulation, WorldError> {
        let count = self.bodies.len();
        self.bodies.get(index).ok_or(WorldError::NoBody { index, count })
    }

    pub fn body_mut(&mut self, index: usize) -> Result<&mut Simulation, WorldError> {
        let count = self.bodies.len();
        self.bodies.get_mut(index).ok_or(WorldError::NoBody { index, count })
    }

    /// Adds the same obstacle to every body (each body reports its own contact with it).
    pub fn add_obstacle(&mut self, name: &str, shape: ShapeSpec, friction: f64, motion: Motion) -> Result<(), WorldError> {
        for (i, b) in self.bodies.iter_mut().enumerate() {
            b.add_obstacle(name, shape.clone(), friction, motion.clone()).map_err(WorldError::body(i))?;
        }
        Ok(())
    }

    pub fn step(&mut self, dt: f64) -> Result<WorldStepInfo, WorldError> {
        let mut refs: Vec<&mut Simulation> = self.bodies.iter_mut().collect();
        self.contact.step_bodies(&mut refs, dt)
    }

    /// The last step's contact between bodies `a` and `b` (force of `b` on `a`).
    pub fn pair_report(&self, a: usize, b: usize) -> Result<PairReport, WorldError> {
        let count = self.bodies.len();
        for i in [a, b] {
            if i >= count {
                return Err(WorldError::NoBody { index: i, count });
            }
        }
        let (lo, hi) = (a.min(b), a.max(b));
        let r = self.contact.last.as_ref().and_then(|l| l.pairs.iter().find(|p| p.a == lo && p.b == hi).cloned()).unwrap_or(PairReport { a: lo, b: hi, ..Default::default() });
        Ok(if a <= b { r } else { PairReport { a, b, force: scale(-1.0, r.force), ..r } })
    }

    /// The total energy of the bodies (kinetic, elastic, springs, gravity; J).
    pub fn energy(&self) -> f64 {
        self.bodies.iter().map(|b| b.energies().iter().sum::<f64>()).sum()
    }
}
