//! The contact solve around the body's own linear solver: an augmented Lagrangian
//! (method of multipliers) on the contact rows, one preconditioned CG per update.
//!
//! The unknown `x` of the body's linear system `A x = b` (the velocity change `Δv` of an
//! implicit Euler step, or the displacement `u` of a static solve) moves each contact point
//! to `e_p(x) = base_p + s H_p x`, `H_p` the trilinear weights of its fine cell tied to the
//! DOF nodes (a combination of the 8 corner nodes, restricted to the leaves' nodes on
//! adaptive leaves), `s = h` for a step, `1` for a static solve. A contact force `F_p` (N,
//! the obstacle's force on the body) enters as `b += s H_pᵀ F_p`.
//!
//! Per candidate point, linearised at `y_p` (the last iterate's position) in the frame
//! `R = [n, t₁, t₂]` of the obstacle's normal there, the three rows
//!
//! ```text
//! g_n(x) = φ(y) + n·(e_p(x) − y)                  (gap)
//! g_t(x) = [t₁ t₂]ᵀ (e_p(x) − c_p − v_o h)          (slip over the step, relative to the obstacle)
//! ```
//!
//! with `c_p` the start-of-step position and `v_o` the obstacle's velocity. The multipliers
//! `λ = (λ_n, λ_t)` (N, in the frame) are updated by the projection of the trial force
//! `τ = λ − ρ g(x)` onto the Coulomb cone `K_μ = {λ_n ≥ 0, |λ_t| ≤ μ λ_n}`:
//! `τ_n ≤ 0` separates (no force: nothing sticks to a receding tool), `|τ_t| ≤ μ τ_n` sticks
//! (`λ = τ`), else slides (`λ = (τ_n, μ τ_n τ_t/|τ_t|)`). The force as a function of `x` at a
//! fixed state is affine and every point in contact adds `ρ s² H_pᵀ H_p` (3 rows) to the
//! operator: sticking points take `τ(x)`, sliding points `τ_n(x)` normally and, tangentially,
//! the last update's cone force `μ λ_n t̂` at the last iterate `x_k` stiffened about it,
//! `λ_t − ρ (g_t(x) − g_t(x_k))` (a proximal step: without it the tangential update is a
//! plain Uzawa step, which diverges for a `ρ` this large; with it, a fixed point is a Coulomb
//! solution; a frictionless point has the normal row alone). The operator stays symmetric
//! positive definite, and the body's own multigrid-preconditioned CG solves it
//! warm-started from the last iterate; the V-cycle's finest level applies the contact rows
//! too and its block-Jacobi smoother takes their diagonal `Σ_p w_{p,i}² S_p` (without it,
//! each stiff contact point is a mode the smoother leaves and CG resolves on its own), and
//! the coarse levels take their Galerkin products (`solver::multigrid::coarse_rows`:
//! otherwise every coarse correction is the free body's, which the rows undo). The
//! outer loop stops when, at the true positions `e_p(x)`, no point penetrates by more than
//! the tolerance, no point carrying a force is farther than the tolerance, sticking points
//! slipped less than the tolerance, and no nodal contact force `Σ_p H_pᵀ λ_p` changed by
//! more than `force_tolerance` (1e-2) of the largest: where a cell holds more points than
//! its nodes have DOFs, the point forces are not unique, the nodal forces are. `ρ` is a
//! multiple of the points' own stiffness (elastic `E h` plus inertial `m/h²`): a larger
//! factor contracts the multiplier error faster per update but slows each CG (the default
//! 10 is the fastest of 10, 30, 100 on the liver benchmark).
//!
//! The multipliers start from the last step's (warm start: a body at rest converges in one
//! CG). The penalty method, for comparison only, keeps `λ = 0`: the force is `−ρ g`, so a
//! load needs a penetration `F/ρ`.
//!
//! Grasped points ([`super::grasp`]) add equality rows `g_p(x) = e_p(x) − target_p` (world
//! frame) to the same loop: `λ ← λ − ρ g` with no cone, the operator term `ρ s² H_pᵀ H_p`
//! at every iteration, converged when `|g_p| ≤` the tolerance and their multipliers
//! settled like the contact ones. Their force counts in the tool's report.

use super::grasp::Bilateral;
use super::obstacle::Obstacle;
use super::motion::Pose;
use super::shape::{dot, norm, scale, sub, tangents};
use crate::discretization::Tie;
use crate::solver::cg::CgInfo;
use std::collections::{HashMap, HashSet};

/// A point that can touch obstacles: its position is `base + s H x` (see the module docs).
#[derive(Debug, Clone)]
pub struct ContactPoint {
    pub tie: Tie,
    /// Position at `x = 0` (m).
    pub base: [f64; 3],
    /// Position at the start of the step (m).
    pub start: [f64; 3],
}

/// How contact is solved.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Method {
    /// Augmented Lagrangian: non-penetration to the tolerance (the default).
    AugmentedLagrangian,
    /// Penalty springs `−ρ g` on penetrating points (the benchmark's comparison).
    Penalty,
}

impl Method {
    pub fn parse(s: &str) -> Option<Self> {
        match s {
            "augmented_lagrangian" => Some(Self::AugmentedLagrangian),
            "penalty" => Some(Self::Penalty),
            _ => None,
        }
    }
    pub fn name(&self) -> &'static str {
        match self {
            Self::AugmentedLagrangian => "augmented_lagrangian",
            Self::Penalty => "penalty",
        }
    }
}

/// Parameters of the contact solve.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ContactParams {
    /// Penetration (and separation under force) tolerance (m); `None`: 1 % of the fine
    /// cell size.
    pub tolerance: Option<f64>,
    /// `ρ` as a multiple of the points' stiffness. Default 10.
    pub stiffness_factor: f64,
    /// Outer (multiplier) iterations at most. Default 30.
    pub max_iterations: usize,
    pub method: Method,
    /// Largest change of a multiplier in the last update, relative to the largest
    /// multiplier, for the loop to stop (it should be above the CG's relative tolerance,
    /// whose error the multipliers inherit). Default 1e-2.
    pub force_tolerance: f64,
}

impl Default for ContactParams {
    fn default() -> Self {
        Self { tolerance: None, stiffness_factor: 10.0, max_iterations: 30, method: Method::AugmentedLagrangian, force_tolerance: 1e-2 }
    }
}

/// The contact rows' contribution `Σ_p H_pᵀ S_p H_p` to the operator (`S_p` symmetric 3×3,
/// row-major; the `ρ s²` factor included).
#[derive(Debug, Clone, Default)]
pub struct ContactOperator {
    pub rows: Vec<(Tie, [f64; 9])>,
}

impl ContactOperator {
    /// `y += Σ_p H_pᵀ S_p H_p x`.
    pub fn apply_add(&self, x: &[f64], y: &mut [f64]) {
        for (tie, s) in &self.rows {
            let hx = tie.eval(x);
            let f: [f64; 3] = std::array::from_fn(|i| s[3 * i] * hx[0] + s[3 * i + 1] * hx[1] + s[3 * i + 2] * hx[2]);
            tie.scatter_add(1.0, f, y);
        }
    }

    pub fn is_empty(&self) -> bool {
        self.rows.is_empty()
    }

    /// The rows' 3×3 diagonal blocks `Σ_p w_{p,i}² S_p` per node `i`, sorted by node.
    pub fn diagonal_blocks(&self) -> Vec<(u32, [f64; 9])> {
        let mut out: Vec<(u32, [f64; 9])> = self.rows.iter().flat_map(|(tie, s)| tie.entries.iter().map(move |&(i, w)| (i, s.map(|v| w * w * v)))).collect();
        out.sort_by_key(|e| e.0);
        let mut merged: Vec<(u32, [f64; 9])> = Vec::with_capacity(out.len());
        for (i, b) in out {
            match merged.last_mut() {
                Some(last) if last.0 == i => (0..9).for_each(|k| last.1[k] += b[k]),
                _ => merged.push((i, b)),
            }
        }
        merged
    }
}

/// An obstacle over one solve: its end-of-step pose and velocity.
pub struct ObstacleStep<'a> {
    pub obstacle: &'a Obstacle,
    pub pose: Pose,
    pub velocity: [f64; 3],
}

/// A row's place on the Coulomb cone (see the module docs).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum State {
    Free,
    Stick,
    Slide,
}

/// The projection of the trial force `τ = base − ρ g` (local frame `n, t₁, t₂`) onto the
/// Coulomb cone `K_μ`, and the state it falls in: `τ_n ≤ 0` free, `|τ_t| ≤ μ τ_n` sticks,
/// else slides (`μ = 0`: always slides, with no tangential force). Shared by the obstacle
/// rows and the rows between bodies ([`crate::simulation::World`]).
pub(crate) fn project_cone(base: [f64; 3], g: [f64; 3], rho: f64, mu: f64) -> ([f64; 3], State) {
    let tau: [f64; 3] = std::array::from_fn(|i| base[i] - rho * g[i]);
    if tau[0] <= 0.0 {
        return ([0.0; 3], State::Free);
    }
    let tt = (tau[1] * tau[1] + tau[2] * tau[2]).sqrt();
    if mu > 0.0 && tt <= mu * tau[0] {
        (tau, State::Stick)
    } else {
        let k = if tt > 0.0 { mu * tau[0] / tt } else { 0.0 };
        ([tau[0], k * tau[1], k * tau[2]], State::Slide)
    }
}

/// A row's force at its state, affine in the unknown `x` of the solve, as the part `f₀`
/// at `x = 0` (local frame) and whether its stiffness `ρ s² HᵀH` acts on all three
/// components (`true`) or on the normal alone (a frictionless row); `None` when free.
/// `g(x) = gc + s Rᵀ H x`, `base` the multiplier the trial force starts from, `lambda`
/// the last update's (a sliding row holds its tangential force `λ_t` at the last iterate
/// `x_k`, stiffened about it: `own = s Rᵀ H x_k`, see the module docs).
pub(crate) fn affine_force(state: State, mu: f64, base: [f64; 3], lambda: [f64; 3], gc: [f64; 3], own: [f64; 3], rho: f64) -> Option<([f64; 3], bool)> {
    match state {
        State::Free => None,
        State::Stick => Some((std::array::from_fn(|i| base[i] - rho * gc[i]), true)),
        // Frictionless: the normal row alone (the tangents are free).
        State::Slide if mu == 0.0 => Some(([base[0] - rho * gc[0], 0.0, 0.0], false)),
        // Normal row as for sticking; the tangential rows proximal: the force is the last
        // update's cone force μ λ_n t̂ at the last iterate, stiffened by ρ about it
        // (without the stiffness, the tangential update is a plain Uzawa step that
        // diverges for ρ this large; with it, a fixed point is a Coulomb solution).
        State::Slide => Some(([base[0] - rho * gc[0], lambda[1] + rho * own[1], lambda[2] + rho * own[2]], true)),
    }
}

/// The 3×3 stiffness `k I` (all rows) or `k n nᵀ` (the normal alone), row-major.
pub(crate) fn row_matrix(n: [f64; 3], full: bool, k: f64) -> [f64; 9] {
    if full {
        [k, 0.0, 0.0, 0.0, k, 0.0, 0.0, 0.0, k]
    } else {
        std::array::from_fn(|q| k * n[q / 3] * n[q % 3])
    }
}

#[derive(Debug, Clone)]
struct Candidate {
    point: u32,
    obstacle: u32,
    /// Columns `n, t₁, t₂`.
    frame: [[f64; 3]; 3],
    /// `g(x) = gc + s Rᵀ H x`.
    gc: [f64; 3],
    lambda: [f64; 3],
    state: State,
    /// Sliding: the tangential force held in the solve (world).
    slide_force: [f64; 3],
}

/// A contact point carrying a force at the end of the solve.
#[derive(Debug, Clone)]
pub struct ActiveContact {
    pub obstacle: usize,
    pub point: usize,
    pub normal: [f64; 3],
    /// Force of the obstacle on the body (N, world).
    pub force: [f64; 3],
    /// Signed distance at the end position (m).
    pub gap: f64,
    pub sticking: bool,
}

/// What one obstacle did over the solve.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct ObstacleReport {
    /// Points carrying a force.
    pub points: usize,
    /// Total force of the obstacle on the body (N).
    pub force: [f64; 3],
    /// Deepest penetration of a contact point at the end of the solve (m, ≥ 0).
    pub max_penetration: f64,
    /// Points the obstacle holds in its grasp (their force is in `force`).
    pub grasped: usize,
}

/// The outcome of a contact solve.
#[derive(Debug, Clone, Default)]
pub struct ContactOutcome {
    pub reports: Vec<ObstacleReport>,
    pub active: Vec<ActiveContact>,
    /// Outer iterations (linear solves).
    pub iterations: usize,
    pub converged: bool,
    /// CG iterations over all linear solves.
    pub cg_iterations: usize,
    /// The last linear solve's info.
    pub last_cg: CgInfo,
    /// The tolerance used (m).
    pub tolerance: f64,
    /// The grasped points' multipliers at the end, in the order of
    /// [`ContactProblem::bilateral`] (N, world).
    pub bilateral: Vec<[f64; 3]>,
}

/// The inputs of one contact solve.
pub struct ContactProblem<'a> {
    pub points: &'a [ContactPoint],
    /// `s` of `e_p(x) = base + s H x`.
    pub scale: f64,
    /// Time over which the obstacles move (the step; 0 for a static solve).
    pub dt: f64,
    pub obstacles: &'a [ObstacleStep<'a>],
    /// `ρ` (N/m).
    pub rho: f64,
    pub tolerance: f64,
    /// Candidates are the points within this distance of an obstacle (m).
    pub margin: f64,
    pub max_iterations: usize,
    pub method: Method,
    /// The loop also waits until no multiplier changes by more than this fraction of the
    /// largest (the gap and slip tolerance alone would accept force errors of `ρ × tolerance`).
    pub force_tolerance: f64,
    /// Grasped points' equality rows (see [`super::grasp`]).
    pub bilateral: &'a [Bilateral],
}

fn position(p: &ContactPoint, s: f64, x: &[f64]) -> [f64; 3] {
    let d = p.tie.eval(x);
    std::array::from_fn(|c| p.base[c] + s * d[c])
}

fn to_local(frame: &[[f64; 3]; 3], v: [f64; 3]) -> [f64; 3] {
    [dot(frame[0], v), dot(frame[1], v), dot(frame[2], v)]
}

fn to_world(frame: &[[f64; 3]; 3], l: [f64; 3]) -> [f64; 3] {
    std::array::from_fn(|c| frame[0][c] * l[0] + frame[1][c] * l[1] + frame[2][c] * l[2])
}

impl ContactProblem<'_> {
    /// Points whose position `y` lies within the margin of an obstacle, linearised there.
    /// Grasped points (`held`: obstacle, point) are no candidates of their own tool.
    fn detect(&self, y: &[[f64; 3]], warm: &[HashMap<u32, [f64; 3]>], held: &HashSet<(u32, u32)>) -> Vec<Candidate> {
        let mut out = Vec::new();
        for (oi, o) in self.obstacles.iter().enumerate() {
            let bounds = o.obstacle.world_bounds(&o.pose);
            for (pi, &yp) in y.iter().enumerate() {
                if held.contains(&(oi as u32, pi as u32)) {
                    continue;
                }
                if let Some((lo, hi)) = bounds {
                    if (0..3).any(|c| yp[c] < lo[c] - self.margin || yp[c] > hi[c] + self.margin) {
                        continue;
                    }
                }
                let d = o.obstacle.distance_at(&o.pose, yp);
                if d.phi >= self.margin {
                    continue;
                }
                let n = d.normal;
                let (t1, t2) = tangents(n);
                let frame = [n, t1, t2];
                let p = &self.points[pi];
                // g_n = φ(y) + n·(e − y) with e = base + s H x: constant part φ(y) − n·(y − base) etc.
                let gn = d.phi - dot(n, sub(yp, p.base));
                let slip0 = sub(p.base, p.start);
                let slip0 = sub(slip0, scale(self.dt, o.velocity));
                let gc = [gn, dot(t1, slip0), dot(t2, slip0)];
                let lambda = match (self.method, warm.get(oi).and_then(|w| w.get(&(pi as u32)))) {
                    (Method::AugmentedLagrangian, Some(f)) => {
                        let l = to_local(&frame, *f);
                        if l[0] > 0.0 { l } else { [0.0; 3] }
                    }
                    _ => [0.0; 3],
                };
                out.push(Candidate { point: pi as u32, obstacle: oi as u32, frame, gc, lambda, state: State::Free, slide_force: [0.0; 3] });
            }
        }
        out
    }

    /// `g(x)` of a candidate.
    fn rows(&self, c: &Candidate, x: &[f64]) -> [f64; 3] {
        let hx = self.points[c.point as usize].tie.eval(x);
        let l = to_local(&c.frame, hx);
        std::array::from_fn(|i| c.gc[i] + self.scale * l[i])
    }

    /// The projection of the trial force onto the cone, and the state it falls in.
    fn project(&self, c: &Candidate, g: [f64; 3]) -> ([f64; 3], State) {
        let mu = self.obstacles[c.obstacle as usize].obstacle.friction;
        let base = if self.method == Method::Penalty { [0.0; 3] } else { c.lambda };
        project_cone(base, g, self.rho, mu)
    }

    /// Runs the solve. `solve(op, b_extra, forces, x)` solves `(A + op) x = b + b_extra` in
    /// place (warm-started from `x`) and returns its CG info; `forces` is `s Σ_p H_pᵀ λ_p`,
    /// the contact forces at the current multipliers (without the augmented terms of
    /// `b_extra`: a scale for the CG's tolerance); `x` enters as the linearisation guess.
    pub fn solve(&self, x: &mut [f64], warm: &mut Vec<HashMap<u32, [f64; 3]>>, solve: &mut dyn FnMut(&ContactOperator, &[f64], &[f64], &mut [f64]) -> CgInfo) -> ContactOutcome {
        let s = self.scale;
        let mut out = ContactOutcome { tolerance: self.tolerance, ..Default::default() };
        warm.resize_with(self.obstacles.len(), HashMap::new);
        let positions = |x: &[f64]| -> Vec<[f64; 3]> { self.points.iter().map(|p| position(p, s, x)).collect() };
        let mut y = positions(x);
        let held: HashSet<(u32, u32)> = self.bilateral.iter().map(|b| (b.obstacle, b.point)).collect();
        let mut bl: Vec<[f64; 3]> = self.bilateral.iter().map(|b| if self.method == Method::Penalty { [0.0; 3] } else { b.lambda }).collect();
        let mut cands = self.detect(&y, warm, &held);
        for c in cands.iter_mut() {
            let g = self.rows(c, x);
            c.state = self.project(c, g).1;
        }
        for it in 0..self.max_iterations.max(1) {
            // The affine force of each candidate at its state.
            let mut op = ContactOperator::default();
            let mut extra = vec![0.0; x.len()];
            let mut forces = vec![0.0; x.len()];
            for c in cands.iter_mut() {
                let tie = &self.points[c.point as usize].tie;
                let base = if self.method == Method::Penalty { [0.0; 3] } else { c.lambda };
                let n = c.frame[0];
                let k = self.rho * s * s;
                let mu = self.obstacles[c.obstacle as usize].obstacle.friction;
                let sliding = c.state == State::Slide && mu > 0.0;
                let own = if sliding { scale(s, to_local(&c.frame, tie.eval(x))) } else { [0.0; 3] };
                if let Some((f0, full)) = affine_force(c.state, mu, base, c.lambda, c.gc, own, self.rho) {
                    // The force at the current multipliers, without the augmented terms.
                    let held = match c.state {
                        State::Slide if mu == 0.0 => [base[0], 0.0, 0.0],
                        State::Slide => [base[0], c.lambda[1], c.lambda[2]],
                        _ => base,
                    };
                    tie.scatter_add(s, to_world(&c.frame, held), &mut forces);
                    if sliding {
                        c.slide_force = to_world(&c.frame, [0.0, c.lambda[1], c.lambda[2]]);
                    }
                    tie.scatter_add(s, to_world(&c.frame, f0), &mut extra);
                    op.rows.push((tie.clone(), row_matrix(n, full, k)));
                }
            }
            // Grasped points: the affine force λ − ρ g(x), ρ s² HᵀH in the operator.
            let k = self.rho * s * s;
            for (b, l) in self.bilateral.iter().zip(&bl) {
                let p = &self.points[b.point as usize];
                let f0: [f64; 3] = std::array::from_fn(|c| l[c] - self.rho * (p.base[c] - b.target[c]));
                p.tie.scatter_add(s, f0, &mut extra);
                p.tie.scatter_add(s, *l, &mut forces);
                op.rows.push((p.tie.clone(), [k, 0.0, 0.0, 0.0, k, 0.0, 0.0, 0.0, k]));
            }
            let cg = solve(&op, &extra, &forces, x);
            out.cg_iterations += cg.iterations;
            out.last_cg = cg;
            out.iterations = it + 1;
            // Multiplier update and the checks at the true positions.
            y = positions(x);
            let mut ok = true;
            // The update and the force as the nodes see them (`Σ_p H_pᵀ λ_p`): where a cell
            // holds more points than its nodes have DOFs, some point forces are not unique
            // (a combination summing to zero on every node changes nothing), and only the
            // nodal forces have to settle.
            let mut nodal: HashMap<u32, ([f64; 3], [f64; 3])> = HashMap::new();
            for c in cands.iter_mut() {
                let g = self.rows(c, x);
                let (l, state) = self.project(c, g);
                let o = &self.obstacles[c.obstacle as usize];
                let phi = o.obstacle.distance_at(&o.pose, y[c.point as usize]).phi;
                let slip = (g[1] * g[1] + g[2] * g[2]).sqrt();
                if self.method == Method::AugmentedLagrangian {
                    if phi < -self.tolerance || (l[0] > 0.0 && phi > self.tolerance) || (state == State::Stick && slip > self.tolerance) {
                        ok = false;
                    }
                }
                if (state == State::Free) != (c.state == State::Free) && phi.abs() > self.tolerance {
                    ok = false;
                }
                let (dl, lw) = (to_world(&c.frame, sub(l, c.lambda)), to_world(&c.frame, l));
                for &(i, w) in &self.points[c.point as usize].tie.entries {
                    let e = nodal.entry(i).or_insert(([0.0; 3], [0.0; 3]));
                    (0..3).for_each(|k| {
                        e.0[k] += w * dl[k];
                        e.1[k] += w * lw[k];
                    });
                }
                c.lambda = l;
                c.state = state;
            }
            // Grasped points: λ ← λ − ρ g (penalty: λ stays 0, the force is −ρ g).
            if self.method == Method::AugmentedLagrangian {
                for (b, l) in self.bilateral.iter().zip(bl.iter_mut()) {
                    let g = sub(y[b.point as usize], b.target);
                    let new: [f64; 3] = std::array::from_fn(|c| l[c] - self.rho * g[c]);
                    if norm(g) > self.tolerance {
                        ok = false;
                    }
                    let dl = sub(new, *l);
                    for &(i, w) in &self.points[b.point as usize].tie.entries {
                        let e = nodal.entry(i).or_insert(([0.0; 3], [0.0; 3]));
                        (0..3).for_each(|k| {
                            e.0[k] += w * dl[k];
                            e.1[k] += w * new[k];
                        });
                    }
                    *l = new;
                }
            }
            // The multipliers settled: their last update is small against the largest.
            let change = nodal.values().map(|e| norm(e.0)).fold(0.0, f64::max);
            let largest = nodal.values().map(|e| norm(e.1)).fold(0.0, f64::max);
            if self.method == Method::AugmentedLagrangian && change > self.force_tolerance * largest {
                ok = false;
            }
            // Points that were not candidates and now touch an obstacle.
            let fresh = self.detect(&y, &[], &held);
            let known: std::collections::HashSet<(u32, u32)> = cands.iter().map(|c| (c.obstacle, c.point)).collect();
            let mut added = false;
            for c in fresh {
                let o = &self.obstacles[c.obstacle as usize];
                if !known.contains(&(c.obstacle, c.point)) && o.obstacle.distance_at(&o.pose, y[c.point as usize]).phi < -self.tolerance {
                    added = true;
                    let mut c = c;
                    c.state = State::Stick;
                    cands.push(c);
                }
            }
            if ok && !added {
                out.converged = true;
                break;
            }
            if it + 1 == self.max_iterations.max(1) {
                break;
            }
            // Linearise again at the new positions (the forces kept in world coordinates).
            let forces: HashMap<(u32, u32), ([f64; 3], State)> = cands.iter().map(|c| ((c.obstacle, c.point), (to_world(&c.frame, c.lambda), c.state))).collect();
            let mut relin = self.detect(&y, &[], &held);
            for c in relin.iter_mut() {
                if let Some((f, st)) = forces.get(&(c.obstacle, c.point)) {
                    let l = to_local(&c.frame, *f);
                    c.lambda = if l[0] > 0.0 { l } else { [0.0; 3] };
                    c.state = *st;
                } else {
                    c.state = self.project(c, self.rows(c, x)).1;
                }
            }
            cands = relin;
        }
        // Report.
        out.reports = vec![ObstacleReport::default(); self.obstacles.len()];
        for (b, l) in self.bilateral.iter().zip(&bl) {
            // Penalty: the spring force at the end positions.
            let f = if self.method == Method::Penalty { scale(-self.rho, sub(y[b.point as usize], b.target)) } else { *l };
            let r = &mut out.reports[b.obstacle as usize];
            r.grasped += 1;
            for c in 0..3 {
                r.force[c] += f[c];
            }
            out.bilateral.push(f);
        }
        for w in warm.iter_mut() {
            w.clear();
        }
        for c in &cands {
            let o = &self.obstacles[c.obstacle as usize];
            let yp = y[c.point as usize];
            let d = o.obstacle.distance_at(&o.pose, yp);
            let r = &mut out.reports[c.obstacle as usize];
            r.max_penetration = r.max_penetration.max(-d.phi);
            if c.lambda[0] > 0.0 {
                let f = to_world(&c.frame, c.lambda);
                r.points += 1;
                for k in 0..3 {
                    r.force[k] += f[k];
                }
                warm[c.obstacle as usize].insert(c.point, f);
                out.active.push(ActiveContact { obstacle: c.obstacle as usize, point: c.point as usize, normal: c.frame[0], force: f, gap: d.phi, sticking: c.state == State::Stick });
            }
        }
        out
    }
}
