//! [`Simulation`]: a body, a material, constraints and loads, and the state `(u, v, t)`.
//!
//! Static: `K u = f` (springs included). Dynamic: `M ü + D u̇ + K u = f` with
//! `D = α K + β M`, implicit Euler in Baraff–Witkin form
//! `(M + h D + h² K) Δv = h (f − K u − D v)`, `v ← v + Δv`, `u ← u + h v`,
//! CG started from the energy-optimal combination of the last steps' `Δv`
//! ([`SolverParams::warm_start_history`], [`SolutionHistory`]).

use super::constraints::Constraints;
use super::loads::{resolve, PointLoad, Spring, SpringId};
use super::preconditioners::{Basis, BlockJacobi, HierarchicalPreconditioner};
use crate::assembly::{CellSubset, MatrixFreeOperator, Operators};
use crate::fem::{Material, MaterialError};
use crate::geometry::embedding::embed_point;
use crate::geometry::octree::Body;
use crate::solver::cg::{pcg_from, CgInfo, CgParams, Identity, Preconditioner, StartProducts};
use crate::solver::warm_start::SolutionHistory;
use crate::solver::direct::{DirectError, DirectSolver};
use crate::fem::corotational;
use crate::fem::hex8::unit_stiffness;
use crate::solver::multigrid::{Bpx, CellBlocks, CorotatedLevels, LevelOperators, LocalSmoothing, Multigrid, MultigridParams};
use crate::assembly::BlockSparseMatrix;
use crate::geometry::render_level::SurfaceLevels;
use std::sync::{Arc, OnceLock};
use std::time::Instant;
use thiserror::Error;

// Large deformations (corotational, Neo-Hookean): a child module so that it extends
// `Simulation` with the private state it needs.
#[path = "nonlinear.rs"]
mod nonlinear;
pub use nonlinear::{Law, NewtonParams, TangentPreconditioner};
use nonlinear::Linearization;

#[derive(Debug, Error, Clone, PartialEq)]
pub enum SimulationError {
    #[error(transparent)]
    Material(#[from] MaterialError),
    #[error(transparent)]
    Direct(#[from] DirectError),
    #[error("CG did not converge: relative residual {residual:.3e} after {iterations} iterations (target {tolerance:e}); raise max_iterations, use basis=\"hierarchical\", or check that the body is fixed")]
    NoConvergence { residual: f64, iterations: usize, tolerance: f64 },
    #[error("time step must be a finite number > 0 (s), got {0}; 0.01 is a good start")]
    TimeStep(f64),
    #[error("{what} must have {expected} values (3 per node), got {got}: pass an (n, 3) array with one row per node, shaped like sim.displacement")]
    StateLength { what: &'static str, expected: usize, got: usize },
    #[error("{what} must be finite, got {value:?}: replace the NaN/inf components with finite numbers (SI units; a NaN usually comes from an earlier division by zero or overflow)")]
    NonFinite { what: &'static str, value: Vec<f64> },
    #[error("node index {index} is out of range: the body has {nodes} nodes; use an index below {nodes} (a row of body.node_positions())")]
    NodeIndex { index: usize, nodes: usize },
    #[error("surface vertex {index} is out of range: the surface has {count} vertices; use an index below {count} (a row of body.surface_vertices)")]
    SurfaceIndex { index: usize, count: usize },
    #[error("no spring with id {0}: use an id returned by add_spring or add_surface_spring that has not been removed yet")]
    NoSpring(SpringId),
    #[error("spring stiffness must be finite and > 0 (N/m), got {0}; a spring that holds a point firmly is about 0.05 x young's modulus x the body's size (the viewer's drag spring), and a spring is let go with remove_spring, not with stiffness 0")]
    SpringStiffness(f64),
    #[error("solver tolerance must be finite and >= 0 and max_iterations >= 1 (got tolerance={tolerance}, max_iterations={max_iterations}); the defaults are tolerance=1e-8 and max_iterations=1000")]
    SolverParams { tolerance: f64, max_iterations: usize },
    #[error("warm_start_history must be at most {max} (earlier velocity changes kept), got {got}; 2 is the default, 0 starts from the last one as is")]
    WarmStartHistory { got: usize, max: usize },
    #[error("the step produced non-finite values (NaN/inf) after {iterations} CG iterations; the step was rejected and the state kept: reduce dt, add damping or fix the body")]
    Diverged { iterations: usize },
    #[error("the point {point:?} is {distance:.3e} m from the nearest active cell (more than {limit:.3e} m): put forces and springs on or inside the body")]
    OutsideBody { point: [f64; 3], distance: f64, limit: f64 },
    #[error("a static solve of a body with no fixed point and no spring is singular (its 6 rigid motions are free): fix part of it (fix_box, or [[fixed]] in a scene), attach springs, or run dynamic steps")]
    Unconstrained,
    #[error("Newton ({law}) did not converge: relative residual {residual:.3e} after {iterations} iterations (target {tolerance:e}), {inverted} inverted cells; apply the load in smaller increments, raise newton max_iterations, or stiffen/fix the body")]
    NewtonNoConvergence { law: &'static str, residual: f64, iterations: usize, tolerance: f64, inverted: usize },
    #[error("newton tolerance must be finite and > 0 and max_iterations >= 1 (got tolerance={tolerance}, max_iterations={max_iterations}); the defaults are tolerance=1e-6 and max_iterations=100")]
    NewtonParams { tolerance: f64, max_iterations: usize },
    #[error("the fixed box [{lo:?}, {hi:?}] contains no node of the body: enlarge it (node spacing is {spacing:.4e} m), or allow an empty selection")]
    EmptyFixedBox { lo: [f64; 3], hi: [f64; 3], spacing: f64 },
    #[error("the step from t = {time} s did not converge: relative residual {residual:.3e} after {iterations} CG iterations (target {tolerance:e}); the step was rejected and the state kept (strict mode): raise max_iterations, reduce dt, or turn strict off to accept such steps")]
    StepNoConvergence { time: f64, residual: f64, iterations: usize, tolerance: f64 },
    #[error("{0}")]
    MultigridParams(String),
}

/// Solver settings.
#[derive(Debug, Clone, Copy)]
pub struct SolverParams {
    /// Basis / preconditioner. Default multigrid.
    pub basis: Basis,
    /// Relative residual target; 0 means "always use the whole budget". Default 1e-8.
    pub tolerance: f64,
    /// Iteration budget per solve. Default 1000.
    pub max_iterations: usize,
    /// Dynamic steps: CG starts from the energy-optimal combination of the last this many
    /// steps' velocity changes ([`SolutionHistory`]: up to `k` applications of the step
    /// operator, one of which CG would make anyway; with an unchanged operator, the linear
    /// law at a fixed time step, only one); 0 starts from the last one as is. At most
    /// [`MAX_WARM_START_HISTORY`]. Default 2. On the realtime liver (Nmax 5) the max step
    /// error after 2 CG iterations falls from 2.05 % to 0.88 % (corotational, W-cycle: 1 %
    /// in 2 iterations instead of 3) and from 0.66 % to 0.37 % (linear; it meets 1 % with 2
    /// iterations either way, and there the start costs about 6 % of the step); to a
    /// residual tolerance of 1e-2 the linear step needs 2.67 iterations instead of 4.13
    /// (1e-4: 5.67 instead of 7.07). More than 2 vectors gave nothing more.
    pub warm_start_history: usize,
    /// Strict mode: a dynamic step whose CG stops at `max_iterations` above a positive
    /// `tolerance` is rejected ([`SimulationError::StepNoConvergence`], the state kept)
    /// instead of being accepted with `converged: false`. Static solves reject such a solve
    /// either way. No effect with `tolerance = 0` (the budget mode always spends the whole
    /// budget). Default false.
    pub strict: bool,
}

/// Upper bound of [`SolverParams::warm_start_history`].
pub const MAX_WARM_START_HISTORY: usize = 8;

impl Default for SolverParams {
    fn default() -> Self {
        Self { basis: Basis::Multigrid, tolerance: 1e-8, max_iterations: 1000, warm_start_history: 2, strict: false }
    }
}

/// Statistics of a static solve.
#[derive(Debug, Clone, Default)]
pub struct StaticInfo {
    /// Whether the solve reached its tolerance (CG's, or Newton's with a nonlinear law;
    /// false only in the budget mode `tolerance = 0`: any other miss is an error).
    pub converged: bool,
    pub cg: CgInfo,
    pub wall_time: f64,
    /// Seconds spent building a multilevel preconditioner (0 when reused).
    pub preconditioner_setup: f64,
    /// Newton iterations (nonlinear laws; 0 for the linear law). `cg` then sums the CG
    /// iterations of all Newton systems.
    pub newton_iterations: usize,
    /// Relative Newton residual before each iteration and at the end (nonlinear laws).
    pub newton_residuals: Vec<f64>,
    /// Inverted cells at the solution (nonlinear laws).
    pub inverted_cells: usize,
}

/// What [`Simulation::solve_static_traced`] recorded: one entry per iteration and the
/// start (`errors`: relative errors to the reference, `probes`: the probe's displacement).
#[derive(Debug, Clone, Default)]
pub struct StaticTrace {
    pub errors: Vec<f64>,
    pub probes: Vec<[f64; 3]>,
    pub info: StaticInfo,
}

/// Statistics of one time step.
#[derive(Debug, Clone, Default)]
pub struct StepInfo {
    pub iterations: usize,
    pub relative_residual: f64,
    pub converged: bool,
    /// Seconds of wall time for the step.
    pub wall_time: f64,
    /// Simulated time after the step.
    pub time: f64,
    /// Seconds spent building a multilevel preconditioner (0 when reused).
    pub preconditioner_setup: f64,
    /// Inverted cells at the start of the step (nonlinear laws; 0 for linear).
    pub inverted_cells: usize,
    /// Where the step's wall time went.
    pub phases: StepPhases,
}

/// The parts of a step's wall time, in seconds (what the rest of `wall_time` is: the
/// constraints, the state update and the history).
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct StepPhases {
    /// The right-hand side: external, elastic and damping forces (a nonlinear law's
    /// evaluation and linearisation included).
    pub forces: f64,
    /// Refreshing the preconditioner for the step's operator: the corotated coarse levels
    /// on the calling thread (their coarsest factorisation overlaps the next phases; 0
    /// where nothing is refreshed). A set-up from scratch is `preconditioner_setup`, not
    /// counted here.
    pub preconditioner_refresh: f64,
    /// The CG start from the last solutions ([`SolverParams::warm_start_history`]).
    pub start: f64,
    /// The preconditioned CG iterations.
    pub cg: f64,
}

/// A deformable body in a scene.
pub struct Simulation {
    pub(super) body: Arc<Body>,
    pub(super) material: Material,
    pub(super) ops: Operators,
    /// Matrix-free `a K + b M` of the fine cells (the fast path of every CG iteration).
    pub(super) matrix_free: MatrixFreeOperator,
    pub(super) constraints: Constraints,
    pub(super) gravity: [f64; 3],
    pub(super) gravity_unit: Vec<f64>,
    pub(super) point_loads: Vec<PointLoad>,
    pub(super) springs: Vec<Option<Spring>>,
    pub solver: SolverParams,
    pub(super) u: Vec<f64>,
    pub(super) v: Vec<f64>,
    pub(super) time: f64,
    pub(super) last_dv: Vec<f64>,
    /// Earlier steps' velocity changes (free parts), the latest first, at most
    /// `solver.warm_start_history`.
    pub(super) dv_history: SolutionHistory,
    pub(super) node_coef: Vec<u32>,
    /// Bumped whenever the system matrix changes (constraints, springs, material).
    pub(super) system_version: u64,
    pub(super) multilevel: Option<MultilevelCache>,
    /// Parameters of the multilevel preconditioners.
    pub multigrid: MultigridParams,
    /// Constitutive law and its current linearisation (see `nonlinear.rs`).
    law: Law,
    lin: Option<Linearization>,
    lin_version: u64,
    tangent_preconditioner: TangentPreconditioner,
    newton: NewtonParams,
    /// Inside a Newton solve (see [`TangentPreconditioner::Corotated`]).
    in_newton: bool,
    /// The rendering level's per-body precomputation (N_Rend), built at the first
    /// surface-for-a-camera and shared with the [`StateView`](super::StateView)s.
    pub(super) surface_levels: Arc<OnceLock<SurfaceLevels>>,
}

/// A multilevel preconditioner built for one system matrix.
pub(super) struct MultilevelCache {
    key: (u64, u64, u64, u64, Basis),
    pre: MultilevelPre,
    /// `TangentPreconditioner::Corotated`: the condensed coarse cells, and the
    /// linearisation the levels are rotated to (0: none yet, the linear hierarchy).
    corotated: Option<(CorotatedLevels, u64)>,
    /// The finest level's locally smoothed nodes at that linearisation
    /// ([`MultigridParams::local_smoothing_strain`]; `None`: the extra degree everywhere).
    local: Option<LocalSet>,
}

/// Nodes of strained cells and the cells their rows of the operator need.
pub(super) struct LocalSet {
    nodes: Vec<u32>,
    cells: CellSubset,
}

/// Waits for (and puts back) a corotated coarsest-level refresh still in flight.
fn finish_coarsest_refresh(cache: &mut Option<MultilevelCache>) {
    if let Some(MultilevelCache { pre: MultilevelPre::Mg(mg), .. }) = cache.as_mut() {
        mg.finish_coarsest_refresh();
    }
}

enum MultilevelPre {
    Mg(Multigrid),
    Bpx(Bpx),
}

impl Simulation {
    pub fn new(body: Arc<Body>, material: Material) -> Result<Self, SimulationError> {
        material.validate()?;
        let ops = Operators::assemble(&body, &material);
        let matrix_free = MatrixFreeOperator::new(&body, &material);
        let n = body.node_count();
        let gravity_unit = gravity_per_unit(&body, material.density);
        let node_coef = body.hierarchy.fine_node_coefficients();
        Ok(Self {
            material,
            ops,
            matrix_free,
            constraints: Constraints::new(n),
            gravity: [0.0; 3],
            gravity_unit,
            point_loads: Vec::new(),
            springs: Vec::new(),
            solver: SolverParams::default(),
            u: vec![0.0; 3 * n],
            v: vec![0.0; 3 * n],
            time: 0.0,
            last_dv: vec![0.0; 3 * n],
            dv_history: SolutionHistory::new(SolverParams::default().warm_start_history),
            node_coef,
            system_version: 0,
            multilevel: None,
            multigrid: MultigridParams::default(),
            law: Law::Corotational,
            lin: None,
            lin_version: 0,
            // The fastest at equal accuracy on the liver (see README "Large deformations").
            tangent_preconditioner: TangentPreconditioner::Corotated,
            newton: NewtonParams::default(),
            in_newton: false,
            surface_levels: Arc::new(OnceLock::new()),
            body,
        })
    }

    pub fn body(&self) -> &Arc<Body> {
        &self.body
    }
    pub fn material(&self) -> &Material {
        &self.material
    }
    pub fn operators(&self) -> &Operators {
        &self.ops
    }
    pub fn constraints(&self) -> &Constraints {
        &self.constraints
    }
    pub fn displacement(&self) -> &[f64] {
        &self.u
    }
    pub fn velocity(&self) -> &[f64] {
        &self.v
    }
    pub fn time(&self) -> f64 {
        self.time
    }
    pub fn dofs(&self) -> usize {
        self.u.len()
    }

    /// Replaces the material (re-assembles the operators).
    pub fn set_material(&mut self, material: Material) -> Result<(), SimulationError> {
        material.validate()?;
        self.ops = Operators::assemble(&self.body, &material);
        self.matrix_free = MatrixFreeOperator::new(&self.body, &material);
        self.gravity_unit = gravity_per_unit(&self.body, material.density);
        self.material = material;
        self.system_version += 1;
        self.lin = None;
        Ok(())
    }

    pub fn set_solver(&mut self, params: SolverParams) -> Result<(), SimulationError> {
        if !(params.tolerance.is_finite() && params.tolerance >= 0.0) || params.max_iterations == 0 {
            return Err(SimulationError::SolverParams { tolerance: params.tolerance, max_iterations: params.max_iterations });
        }
        if params.warm_start_history > MAX_WARM_START_HISTORY {
            return Err(SimulationError::WarmStartHistory { got: params.warm_start_history, max: MAX_WARM_START_HISTORY });
        }
        self.solver = params;
        self.sync_history_capacity();
        Ok(())
    }

    /// Sets the state (both `3 n` long).
    pub fn set_state(&mut self, u: &[f64], v: &[f64], time: f64) -> Result<(), SimulationError> {
        check_finite("displacement", u)?;
        check_finite("velocity", v)?;
        check_finite("time", &[time])?;
        self.u.copy_from_slice(u);
        self.v.copy_from_slice(v);
        self.time = time;
        self.last_dv.iter_mut().for_each(|x| *x = 0.0);
        self.dv_history.clear();
        self.lin = None;
        Ok(())
    }

    /// The initial guess of the next step's CG (the last step's velocity change; with
    /// a history ([`SolverParams::warm_start_history`]) the first of
    /// [`warm_start_history`](Self::warm_start_history)). Part of the state with the
    /// history: restoring both makes a resumed run bit-for-bit identical.
    pub fn warm_start(&self) -> &[f64] {
        &self.last_dv
    }

    /// The earlier steps' velocity changes the next step's CG start combines, the latest
    /// first (empty after [`set_state`](Self::set_state) or with a history of 0).
    pub fn warm_start_history(&self) -> &[Vec<f64>] {
        self.dv_history.solutions()
    }

    /// Sizes the history for [`SolverParams::warm_start_history`] (`solver` is a public
    /// field, so this also runs at every step).
    pub(super) fn sync_history_capacity(&mut self) {
        let k = self.solver.warm_start_history;
        if k != self.dv_history.capacity() {
            self.dv_history.set_capacity(k);
        }
    }

    /// Sets the next step's CG initial guess (`3 n` values; [`set_state`](Self::set_state)
    /// zeroes it). With a history ([`SolverParams::warm_start_history`]) it becomes the
    /// whole history: the step starts from its energy-optimal multiple.
    pub fn set_warm_start(&mut self, w: &[f64]) -> Result<(), SimulationError> {
        check_finite("warm start", w)?;
        if w.len() != self.last_dv.len() {
            return Err(SimulationError::StateLength { what: "warm start", expected: self.last_dv.len(), got: w.len() });
        }
        self.last_dv.copy_from_slice(w);
        self.sync_history_capacity();
        self.dv_history.clear();
        self.dv_history.push(w, &self.constraints.fixed);
        Ok(())
    }

    /// Zero displacement and velocity, time 0.
    pub fn reset(&mut self) {
        self.u.iter_mut().for_each(|x| *x = 0.0);
        self.v.iter_mut().for_each(|x| *x = 0.0);
        self.last_dv.iter_mut().for_each(|x| *x = 0.0);
        self.dv_history.clear();
        self.time = 0.0;
        self.lin = None;
    }

    // ---------------------------------------------------------------- constraints

    /// Fixes selected axes of nodes at zero (or `value`) displacement.
    pub fn fix_nodes(&mut self, nodes: &[usize], axes: [bool; 3], value: [f64; 3]) -> Result<(), SimulationError> {
        let n = self.body.node_count();
        check_finite("prescribed displacement", &value)?;
        for &i in nodes {
            if i >= n {
                return Err(SimulationError::NodeIndex { index: i, nodes: n });
            }
        }
        self.system_version += 1;
        for &i in nodes {
            self.constraints.fix(i, axes, value);
            for c in 0..3 {
                if axes[c] {
                    self.u[3 * i + c] = value[c];
                    self.v[3 * i + c] = 0.0;
                }
            }
        }
        Ok(())
    }

    /// Nodes whose rest position lies in the closed box `[lo, hi]` (with a relative
    /// tolerance of 1e-9 of the fine cell size).
    pub fn nodes_in_box(&self, lo: [f64; 3], hi: [f64; 3]) -> Vec<usize> {
        let tol = 1e-9 * self.body.cell_size(self.body.max_level());
        (0..self.body.node_count())
            .filter(|&i| {
                let p = self.body.node_position(i);
                (0..3).all(|c| p[c] >= lo[c] - tol && p[c] <= hi[c] + tol)
            })
            .collect()
    }

    /// Fixes the `axes` of every node in the closed box `[lo, hi]` at `value`; returns how
    /// many nodes that is. A box holding no node is [`SimulationError::EmptyFixedBox`]
    /// unless `allow_empty`.
    pub fn fix_box(&mut self, lo: [f64; 3], hi: [f64; 3], axes: [bool; 3], value: [f64; 3], allow_empty: bool) -> Result<usize, SimulationError> {
        check_finite("fixed box corner", &lo)?;
        check_finite("fixed box corner", &hi)?;
        let nodes = self.nodes_in_box(lo, hi);
        if nodes.is_empty() && !allow_empty {
            return Err(SimulationError::EmptyFixedBox { lo, hi, spacing: self.body.cell_size(self.body.max_level()) });
        }
        self.fix_nodes(&nodes, axes, value)?;
        Ok(nodes.len())
    }

    /// The nodes of the cells containing the given surface vertices.
    pub fn nodes_of_surface_vertices(&self, vertices: &[usize]) -> Result<Vec<usize>, SimulationError> {
        let pts = &self.body.embedding.points;
        let mut out = Vec::new();
        for &s in vertices {
            let p = pts.get(s).ok_or(SimulationError::SurfaceIndex { index: s, count: pts.len() })?;
            let (nodes, w) = resolve(self.body.cell_nodes(), p);
            for a in 0..8 {
                if w[a] > 1e-12 {
                    out.push(nodes[a] as usize);
                }
            }
        }
        out.sort_unstable();
        out.dedup();
        Ok(out)
    }

    pub fn clear_constraints(&mut self) {
        self.system_version += 1;
        self.constraints.clear();
    }

    // ---------------------------------------------------------------- loads

    pub fn set_gravity(&mut self, g: [f64; 3]) -> Result<(), SimulationError> {
        check_finite("gravity", &g)?;
        self.gravity = g;
        Ok(())
    }

    pub fn gravity(&self) -> [f64; 3] {
        self.gravity
    }

    fn embed_checked(&self, p: [f64; 3]) -> Result<([u32; 8], [f64; 8]), SimulationError> {
        embed_checked(&self.body, p)
    }

    /// Adds a constant force (N) at a point of the body.
    pub fn add_force(&mut self, point: [f64; 3], force: [f64; 3]) -> Result<(), SimulationError> {
        check_finite("force", &force)?;
        let (nodes, weights) = self.embed_checked(point)?;
        self.point_loads.push(PointLoad { nodes, weights, force });
        Ok(())
    }

    /// Adds a force (N) at a surface vertex.
    pub fn add_surface_force(&mut self, vertex: usize, force: [f64; 3]) -> Result<(), SimulationError> {
        check_finite("force", &force)?;
        let pts = &self.body.embedding.points;
        let p = pts.get(vertex).ok_or(SimulationError::SurfaceIndex { index: vertex, count: pts.len() })?;
        let (nodes, weights) = resolve(self.body.cell_nodes(), p);
        self.point_loads.push(PointLoad { nodes, weights, force });
        Ok(())
    }

    pub fn clear_forces(&mut self) {
        self.point_loads.clear();
    }

    /// Adds a spring from a material point (rest position) to a target.
    pub fn add_spring(&mut self, point: [f64; 3], target: [f64; 3], stiffness: f64) -> Result<SpringId, SimulationError> {
        if !(stiffness.is_finite() && stiffness > 0.0) {
            return Err(SimulationError::SpringStiffness(stiffness));
        }
        check_finite("spring target", &target)?;
        let (nodes, weights) = self.embed_checked(point)?;
        self.springs.push(Some(Spring { nodes, weights, rest: point, target, stiffness }));
        self.system_version += 1;
        Ok(self.springs.len() - 1)
    }

    /// Adds a spring from a surface vertex to a target.
    pub fn add_surface_spring(&mut self, vertex: usize, target: [f64; 3], stiffness: f64) -> Result<SpringId, SimulationError> {
        let count = self.body.surface.vertices.len();
        if vertex >= count {
            return Err(SimulationError::SurfaceIndex { index: vertex, count });
        }
        if !(stiffness.is_finite() && stiffness > 0.0) {
            return Err(SimulationError::SpringStiffness(stiffness));
        }
        check_finite("spring target", &target)?;
        let (nodes, weights) = resolve(self.body.cell_nodes(), &self.body.embedding.points[vertex]);
        let rest = self.body.surface.vertices[vertex];
        self.springs.push(Some(Spring { nodes, weights, rest, target, stiffness }));
        self.system_version += 1;
        Ok(self.springs.len() - 1)
    }

    pub fn set_spring_target(&mut self, id: SpringId, target: [f64; 3]) -> Result<(), SimulationError> {
        check_finite("spring target", &target)?;
        match self.springs.get_mut(id) {
            Some(Some(s)) => {
                s.target = target;
                Ok(())
            }
            _ => Err(SimulationError::NoSpring(id)),
        }
    }

    pub fn remove_spring(&mut self, id: SpringId) -> Result<(), SimulationError> {
        match self.springs.get_mut(id) {
            Some(s @ Some(_)) => {
                *s = None;
                self.system_version += 1;
                Ok(())
            }
            _ => Err(SimulationError::NoSpring(id)),
        }
    }

    /// Current anchor position of a spring.
    pub fn spring_anchor(&self, id: SpringId) -> Result<[f64; 3], SimulationError> {
        match self.springs.get(id) {
            Some(Some(s)) => Ok(s.anchor(&self.u)),
            _ => Err(SimulationError::NoSpring(id)),
        }
    }

    /// Total external force vector (gravity, point loads, constant spring parts).
    pub fn external_force(&self) -> Vec<f64> {
        let mut f = vec![0.0; self.u.len()];
        for (i, &m) in self.gravity_unit.iter().enumerate() {
            for c in 0..3 {
                f[3 * i + c] = m * self.gravity[c];
            }
        }
        for pl in &self.point_loads {
            for a in 0..8 {
                let n = 3 * pl.nodes[a] as usize;
                for c in 0..3 {
                    f[n + c] += pl.weights[a] * pl.force[c];
                }
            }
        }
        for s in self.springs.iter().flatten() {
            s.add_constant_force(&mut f);
        }
        f
    }

    /// Total mass `Σ fill ρ h³` (kg).
    pub fn total_mass(&self) -> f64 {
        self.gravity_unit.iter().sum()
    }

    // ---------------------------------------------------------------- operators

    /// `y = c_m M x + c_k K x + c_s K_springs x`.
    fn apply_system(&self, cm: f64, ck: f64, cs: f64, x: &[f64], y: &mut [f64]) {
        match self.current_lin() {
            Some(lin) => self.apply_tangent_combined(lin, cm, ck, x, y),
            None => self.matrix_free.apply_combined(ck, cm, x, y),
        }
        if cs != 0.0 {
            for s in self.springs.iter().flatten() {
                s.apply_add(cs, x, y);
            }
        }
    }

    /// `y = K x` (elastic stiffness only).
    pub fn apply_stiffness(&self, x: &[f64], y: &mut [f64]) {
        self.apply_system(0.0, 1.0, 0.0, x, y);
    }

    /// `y = M x`.
    pub fn apply_mass(&self, x: &[f64], y: &mut [f64]) {
        self.apply_system(1.0, 0.0, 0.0, x, y);
    }

    /// Mask of hierarchical coefficients dropped because their vertex is fixed.
    fn dropped_coefficients(&self) -> Vec<bool> {
        let mut d = vec![false; 3 * self.body.hierarchy.n_coefficients];
        for (node, &c) in self.node_coef.iter().enumerate() {
            for a in 0..3 {
                if self.constraints.fixed[3 * node + a] {
                    d[3 * c as usize + a] = true;
                }
            }
        }
        d
    }

    /// Bytes held by the cached multilevel preconditioner (0 when none is built), without
    /// the coarsest level's Cholesky factor.
    pub fn preconditioner_bytes(&self) -> usize {
        let corotated = self.multilevel.as_ref().and_then(|c| c.corotated.as_ref()).map_or(0, |(c, _)| c.bytes());
        corotated
            + match self.multilevel.as_ref().map(|c| &c.pre) {
                Some(MultilevelPre::Mg(m)) => m.bytes(),
                Some(MultilevelPre::Bpx(b)) => b.bytes(),
                None => 0,
            }
    }

    /// Drops the cached multilevel preconditioner (rebuilt at the next solve).
    pub fn invalidate_preconditioner(&mut self) {
        self.multilevel = None;
    }

    /// Sets the multilevel preconditioners' parameters (checked; the cached one is
    /// dropped). `multigrid` is a public field too, for the parameters not checked here.
    pub fn set_multigrid(&mut self, params: MultigridParams) -> Result<(), SimulationError> {
        let p = &params;
        if p.smoother_degree == 0 || !(p.smoothing_range > 0.0 && p.smoothing_range < 1.0) {
            return Err(SimulationError::MultigridParams(format!("smoother_degree must be >= 1 and 0 < smoothing_range < 1 (got {}, {})", p.smoother_degree, p.smoothing_range)));
        }
        if p.first_coarse_cycles > 2 {
            return Err(SimulationError::MultigridParams(format!(
                "first_coarse_cycles must be 1 (V-cycle), 2 (W-cycle on the first coarse level) or 0 (the default, 2), got {}",
                p.first_coarse_cycles
            )));
        }
        if !(p.local_smoothing_strain >= 0.0) {
            return Err(SimulationError::MultigridParams(format!(
                "local_smoothing_strain must be >= 0 (a strain such as 0.7, the default; inf for none), got {}",
                p.local_smoothing_strain
            )));
        }
        self.multigrid = params;
        self.invalidate_preconditioner();
        Ok(())
    }

    /// The assembled system matrix `c_m M + c_k K + c_s K_s` (springs included).
    /// With a nonlinear law, `K` is the tangent of the last linearisation.
    pub fn system_matrix(&self, cm: f64, ck: f64, cs: f64) -> BlockSparseMatrix {
        self.system_matrix_of(&self.stiffness_values(), cm, ck, cs)
    }

    fn system_matrix_of(&self, kvals: &[[f64; 9]], cm: f64, ck: f64, cs: f64) -> BlockSparseMatrix {
        let k = &self.ops.stiffness;
        let vals: Vec<[f64; 9]> = kvals
            .iter()
            .zip(&self.ops.mass)
            .map(|(kb, mb)| {
                let mut o = [0.0; 9];
                for q in 0..9 {
                    o[q] = ck * kb[q] + cm * mb[q];
                }
                o
            })
            .collect();
        let mut a = BlockSparseMatrix { n: k.n, row_ptr: k.row_ptr.clone(), cols: k.cols.clone(), vals };
        if cs != 0.0 {
            for s in self.springs.iter().flatten() {
                for p in 0..8 {
                    for q in 0..8 {
                        let v = cs * s.stiffness * s.weights[p] * s.weights[q];
                        if v != 0.0 {
                            let e = a.block_index(s.nodes[p] as usize, s.nodes[q] as usize).expect("spring nodes share a cell") as usize;
                            a.vals[e][0] += v;
                            a.vals[e][4] += v;
                            a.vals[e][8] += v;
                        }
                    }
                }
            }
        }
        a
    }

    /// Identifies the operator `c_m M + c_k K + c_s K_s` while it does not change (the
    /// linear law between edits of the system); `None` for a nonlinear law's tangent,
    /// which changes at every linearisation.
    fn operator_key(&self, cm: f64, ck: f64, cs: f64) -> Option<[u64; 4]> {
        (!self.nonlinear()).then(|| [cm.to_bits(), ck.to_bits(), cs.to_bits(), self.system_version])
    }

    /// Builds (or reuses) the multilevel preconditioner for `(c_m, c_k, c_s)`.
    /// Returns the seconds spent building (0 when reused).
    fn prepare_multilevel(&mut self, cm: f64, ck: f64, cs: f64) -> f64 {
        let basis = self.solver.basis;
        if !matches!(basis, Basis::Bpx | Basis::Multigrid) {
            return 0.0;
        }
        // A nonlinear law's tangent changes at every linearisation: rebuild (keyed on the
        // linearisation) or reuse the hierarchy of the linear system.
        let mode = self.tangent_preconditioner;
        let rebuild = self.nonlinear() && mode == TangentPreconditioner::Rebuild;
        let version = if rebuild { self.lin.as_ref().map_or(0, |l| l.version) } else { 0 };
        let key = (cm.to_bits(), ck.to_bits(), cs.to_bits(), self.system_version ^ (version << 32), basis);
        if self.multilevel.as_ref().is_some_and(|c| c.key == key) {
            return 0.0;
        }
        let t0 = Instant::now();
        let a = if rebuild { self.system_matrix(cm, ck, cs) } else { self.system_matrix_of(&self.ops.stiffness.vals, cm, ck, cs) };
        // The finest level's power iteration runs matrix-free on the operator `a` holds:
        // the current tangent when rebuilding, else the linear system.
        let linear_fine = !rebuild && self.nonlinear();
        let fine = |p: &[f64], q: &mut [f64]| {
            if linear_fine {
                self.matrix_free.apply_combined(ck, cm, p, q);
                if cs != 0.0 {
                    for s in self.springs.iter().flatten() {
                        s.apply_add(cs, p, q);
                    }
                }
            } else {
                self.apply_system(cm, ck, cs, p, q)
            }
        };
        let ops = LevelOperators::new_with(&self.body.hierarchy, a, &self.constraints.fixed, &self.multigrid, Some(&fine));
        let mut corotated = None;
        let pre = match basis {
            Basis::Multigrid => {
                let mut mg = Multigrid::new(ops, self.multigrid);
                if self.corotates_levels() {
                    let l = self.body.max_level();
                    let h = self.body.cell_size(l);
                    let fill = &self.body.octree.levels[l as usize].fill;
                    let (lambda, mu) = self.material.lame();
                    let k1 = unit_stiffness(lambda, mu);
                    let blocks: CellBlocks = std::array::from_fn(|e| std::array::from_fn(|m| k1[(3 * (e / 8) + m / 3, 3 * (e % 8) + m % 3)]));
                    let weights: Vec<f64> = fill.iter().map(|f| f * h).collect();
                    corotated = Some((CorotatedLevels::new(&mg, &self.body.hierarchy, &self.body.octree, &blocks, &weights, fill, ck), 0));
                }
                // CG always applies the finest level matrix-free (`with_fine`).
                mg.drop_finest_matrix();
                MultilevelPre::Mg(mg)
            }
            _ => MultilevelPre::Bpx(Bpx::new(&ops, true)),
        };
        self.multilevel = Some(MultilevelCache { key, pre, corotated, local: None });
        t0.elapsed().as_secs_f64()
    }

    /// `Corotated`: rotates the multigrid's levels to the current linearisation (part of
    /// the step's cost, not of the one-time set-up).
    #[cfg(test)]
    fn corotate_levels(&mut self) {
        let mut cache = self.multilevel.take();
        rayon::in_place_scope(|scope| {
            self.corotate_levels_in(scope, &mut cache);
        });
        finish_coarsest_refresh(&mut cache);
        self.multilevel = cache;
    }

    /// As [`corotate_levels`](Self::corotate_levels), the coarsest level refactorised by a
    /// task of `scope` that the next V-cycle waits for at the coarsest level.
    /// Returns whether there was anything to refresh.
    fn corotate_levels_in(&self, scope: &rayon::Scope<'_>, cache: &mut Option<MultilevelCache>) -> bool {
        if !self.corotates_levels() {
            return false;
        }
        let (Some(lin), Some(cache)) = (self.lin.as_ref(), cache.as_mut()) else { return false };
        if let (Some((levels, version)), MultilevelPre::Mg(mg)) = (cache.corotated.as_mut(), &mut cache.pre) {
            if *version != lin.version {
                let change = self.rotated_diagonal_change_at(&lin.rotations);
                let polar = |ms: &mut [[f64; 9]]| corotational::polar_rotations(ms);
                levels.corotate_in(scope, mg, &lin.rotations, &change, &polar);
                *version = lin.version;
                // (While the coarsest level is refactorised.)
                cache.local = self.local_set(&lin.strain);
                // Without the local step (an infinite threshold, or no cell strained that
                // much), one more Chebyshev degree on the whole finest level, where the
                // cells' own rotations and strains differ from their neighbours' (the
                // coarse levels see them only averaged): on mildly strained bodies it saves
                // a CG iteration (the bench's beam: 1 instead of 2 for 1 %).
                mg.set_fine_smoother_degree(self.multigrid.smoother_degree + cache.local.as_ref().is_none_or(|l| l.nodes.is_empty()) as usize);
                return true;
            }
        }
        false
    }

    /// The nodes of the finest cells whose strain is not below
    /// [`MultigridParams::local_smoothing_strain`] (`strain` per body cell), without the
    /// nodes that have a fixed DOF, and the cells those nodes' rows need; `None` where the
    /// threshold is infinite (or no strains were evaluated).
    fn local_set(&self, strain: &[f64]) -> Option<LocalSet> {
        let tau = self.multigrid.local_smoothing_strain;
        let cell_nodes = self.body.cell_nodes();
        if tau == f64::INFINITY || strain.len() != cell_nodes.len() {
            return None;
        }
        // (Serial: it runs while the other thread refactorises the coarsest level; split
        // into parallel passes it took 2.5x as long at Nmax 5 and 6.)
        let n = self.u.len() / 3;
        let mut mark = vec![false; n];
        for (nodes, &e) in cell_nodes.iter().zip(strain) {
            if !(e < tau) {
                for &v in nodes {
                    mark[v as usize] = true;
                }
            }
        }
        let fixed = &self.constraints.fixed;
        for (i, m) in mark.iter_mut().enumerate() {
            *m &= !(fixed[3 * i] || fixed[3 * i + 1] || fixed[3 * i + 2]);
        }
        let nodes: Vec<u32> = (0..n as u32).filter(|&i| mark[i as usize]).collect();
        let cells = if nodes.is_empty() { CellSubset::default() } else { self.matrix_free.subset_touching(&mark) };
        Some(LocalSet { nodes, cells })
    }

    /// `q = (c_m M + c_k R K Rᵀ + c_s K_s) p` on the rows of `set`'s nodes (the rest of `q`
    /// is scratch): the corotational system of `lin` over the cells of those nodes only.
    #[allow(clippy::too_many_arguments)]
    fn apply_system_local(&self, set: &LocalSet, lin: &Linearization, cm: f64, ck: f64, cs: f64, p: &[f64], q: &mut [f64]) {
        self.matrix_free.apply_rotated_subset(&set.cells, ck, cm, &lin.rotations, p, q);
        if cs != 0.0 {
            for s in self.springs.iter().flatten() {
                s.apply_add(cs, p, q);
            }
        }
    }

    /// Runs projected PCG on `(c_m M + c_k K + c_s K_s) x = b` with the configured basis.
    /// Returns the CG info and the preconditioner set-up time.
    fn run_cg(&mut self, cm: f64, ck: f64, cs: f64, b: &[f64], x: &mut [f64], monitor: Option<&mut dyn FnMut(usize, &[f64])>) -> (CgInfo, f64) {
        self.run_cg_from(cm, ck, cs, b, x, monitor, None, None)
    }

    /// [`run_cg`](Self::run_cg) started by [`SolutionHistory::start`] when `history` holds
    /// solutions (`x` then only gives the prescribed values of fixed DOFs). `phases`
    /// receives the times of the refresh, the start and the PCG iterations.
    #[allow(clippy::too_many_arguments)]
    fn run_cg_from(&mut self, cm: f64, ck: f64, cs: f64, b: &[f64], x: &mut [f64], monitor: Option<&mut dyn FnMut(usize, &[f64])>, history: Option<&mut SolutionHistory>, phases: Option<&mut StepPhases>) -> (CgInfo, f64) {
        let setup = self.prepare_multilevel(cm, ck, cs);
        let mut cache = self.multilevel.take();
        // The corotated coarsest level is refactorised by a task of this scope while the
        // other levels are refreshed, the start is computed and the first V-cycle descends
        // to it.
        let info = rayon::in_place_scope(|scope| {
            let t0 = Instant::now();
            let refreshed = self.corotate_levels_in(scope, &mut cache);
            let t1 = Instant::now();
            let this = &*self;
            let started = history.as_ref().is_some_and(|h| !h.solutions().is_empty());
            let known = history.and_then(|h| h.start(&mut |p, q| this.apply_system(cm, ck, cs, p, q), b, x, &this.constraints.fixed, this.operator_key(cm, ck, cs)));
            let t2 = Instant::now();
            let info = self.run_pcg(cm, ck, cs, b, x, monitor, &mut cache, known);
            if let Some(p) = phases {
                // (0 exactly where the phase had nothing to do.)
                p.preconditioner_refresh = if refreshed { (t1 - t0).as_secs_f64() } else { 0.0 };
                p.start = if started { (t2 - t1).as_secs_f64() } else { 0.0 };
                p.cg = t2.elapsed().as_secs_f64();
            }
            info
        });
        self.multilevel = cache;
        (info, setup)
    }

    /// The PCG solve of [`run_cg`](Self::run_cg) with the prepared preconditioner `cache`.
    #[allow(clippy::too_many_arguments)]
    fn run_pcg(&self, cm: f64, ck: f64, cs: f64, b: &[f64], x: &mut [f64], monitor: Option<&mut dyn FnMut(usize, &[f64])>, cache: &mut Option<MultilevelCache>, known: Option<StartProducts>) -> CgInfo {
        let params = CgParams { tolerance: self.solver.tolerance, max_iterations: self.solver.max_iterations };
        let this = &*self;
        let fixed = &this.constraints.fixed;
        let mut apply = |p: &[f64], q: &mut [f64]| this.apply_system(cm, ck, cs, p, q);
        let info = match this.solver.basis {
            Basis::Nodal => pcg_from(&mut apply, &mut Identity, b, x, fixed, &params, monitor, known),
            Basis::Jacobi => {
                let k = &this.ops.stiffness;
                let kvals = this.stiffness_values();
                let mut terms = vec![(ck, &*kvals)];
                if cm != 0.0 {
                    terms.push((cm, &this.ops.mass));
                }
                let mut diag = k.diagonal_blocks(&terms);
                if cs != 0.0 {
                    for s in this.springs.iter().flatten() {
                        for a in 0..8 {
                            let w2 = cs * s.stiffness * s.weights[a] * s.weights[a];
                            let d = &mut diag[s.nodes[a] as usize];
                            d[0] += w2;
                            d[4] += w2;
                            d[8] += w2;
                        }
                    }
                }
                let mut pre = BlockJacobi::new(&diag);
                pcg_from(&mut apply, &mut pre, b, x, fixed, &params, monitor, known)
            }
            Basis::Hierarchical => {
                let dropped = this.dropped_coefficients();
                let mut pre = HierarchicalPreconditioner::new(&this.body.hierarchy, &dropped);
                pcg_from(&mut apply, &mut pre as &mut dyn Preconditioner, b, x, fixed, &params, monitor, known)
            }
            Basis::Bpx | Basis::Multigrid => {
                let h = &this.body.hierarchy;
                let (pre, local_set) = match cache.as_mut() {
                    Some(c) => (Some(&mut c.pre), c.local.as_ref()),
                    None => (None, None),
                };
                match pre {
                    Some(MultilevelPre::Mg(mg)) => {
                        // The fine level of the V-cycle applies the current operator, or
                        // the linear one the hierarchy was built from (Newton iterations).
                        let linear_fine = this.linear_fine_level();
                        let fine = |p: &[f64], q: &mut [f64]| {
                            if linear_fine {
                                this.matrix_free.apply_combined(ck, cm, p, q);
                                if cs != 0.0 {
                                    for s in this.springs.iter().flatten() {
                                        s.apply_add(cs, p, q);
                                    }
                                }
                            } else {
                                this.apply_system(cm, ck, cs, p, q)
                            }
                        };
                        // The corotated levels' local smoothing step: the rotated kernel on
                        // the cells of the strained nodes only.
                        // (Only with the corotated levels of the current corotational
                        // linearisation: the set was made for them.)
                        let lin = this.current_lin().filter(|l| this.corotates_levels() && !l.matrix_tangent && l.rotations.len() == this.body.cell_nodes().len());
                        let local_apply = |p: &[f64], q: &mut [f64]| {
                            if let (Some(set), Some(lin)) = (local_set, lin) {
                                this.apply_system_local(set, lin, cm, ck, cs, p, q);
                            }
                        };
                        let local = local_set.filter(|set| !set.nodes.is_empty() && lin.is_some()).map(|set| LocalSmoothing { nodes: &set.nodes, apply: &local_apply });
                        match this.rotated_nodes() {
                            Some(rot) => {
                                let mut pre = nonlinear::RotatedPreconditioner { inner: mg.with_fine(h, &fine), rotations: rot, tmp: vec![0.0; b.len()], tmp2: vec![0.0; b.len()] };
                                pcg_from(&mut apply, &mut pre, b, x, fixed, &params, monitor, known)
                            }
                            None => pcg_from(&mut apply, &mut mg.with_fine_local(h, &fine, local), b, x, fixed, &params, monitor, known),
                        }
                    }
                    Some(MultilevelPre::Bpx(bpx)) => match this.rotated_nodes() {
                        Some(rot) => {
                            let mut pre = nonlinear::RotatedPreconditioner { inner: bpx.with(h), rotations: rot, tmp: vec![0.0; b.len()], tmp2: vec![0.0; b.len()] };
                            pcg_from(&mut apply, &mut pre, b, x, fixed, &params, monitor, known)
                        }
                        None => pcg_from(&mut apply, &mut bpx.with(h), b, x, fixed, &params, monitor, known),
                    },
                    None => unreachable!("prepared above"),
                }
            }
        };
        finish_coarsest_refresh(cache);
        info
    }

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

    /// A static solve that records, after every CG (or Newton) iteration, the relative
    /// error `‖u_k − reference‖ / ‖reference‖` (`reference`: `3 n` values) and the
    /// displacement at the point `probe`: the convergence histories of the benchmarks.
    /// Stopping at the iteration cap is no error here (`converged: false` in the info).
    pub fn solve_static_traced(&mut self, reference: &[f64], probe: [f64; 3]) -> Result<StaticTrace, SimulationError> {
        if reference.len() != self.u.len() {
            return Err(SimulationError::StateLength { what: "reference", expected: self.u.len(), got: reference.len() });
        }
        check_finite("reference", reference)?;
        let (nodes, weights) = self.embed_checked(probe)?;
        let norm = reference.iter().map(|x| x * x).sum::<f64>().sqrt().max(f64::MIN_POSITIVE);
        let mut errors = Vec::new();
        let mut probes = Vec::new();
        let mut monitor = |_k: usize, x: &[f64]| {
            let d: f64 = x.iter().zip(reference).map(|(a, b)| (a - b) * (a - b)).sum::<f64>().sqrt();
            errors.push(d / norm);
            let mut t = [0.0; 3];
            for a in 0..8 {
                for c in 0..3 {
                    t[c] += weights[a] * x[3 * nodes[a] as usize + c];
                }
            }
            probes.push(t);
        };
        let info = match self.solve_static_monitored(Some(&mut monitor)) {
            Ok(info) => info,
            Err(SimulationError::NoConvergence { residual, iterations, .. }) => StaticInfo {
                cg: CgInfo { iterations, relative_residual: residual, converged: false, residual_history: Vec::new() },
                ..Default::default()
            },
            Err(SimulationError::NewtonNoConvergence { residual, iterations, .. }) => StaticInfo {
                cg: CgInfo { relative_residual: residual, ..Default::default() },
                newton_iterations: iterations,
                ..Default::default()
            },
            Err(e) => return Err(e),
        };
        Ok(StaticTrace { errors, probes, info })
    }

    fn solve_static_on_pool(&mut self, monitor: Option<&mut dyn FnMut(usize, &[f64])>) -> Result<StaticInfo, SimulationError> {
        self.check_constrained()?;
        if self.nonlinear() {
            return self.solve_static_newton(monitor, false);
        }
        let t0 = Instant::now();
        let f = self.external_force();
        let mut x = self.u.clone();
        self.apply_prescribed(&mut x);
        let (cg, setup) = self.run_cg(0.0, 1.0, 1.0, &f, &mut x, monitor);
        if x.iter().any(|v| !v.is_finite()) {
            return Err(SimulationError::Diverged { iterations: cg.iterations });
        }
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
    fn check_constrained(&self) -> Result<(), SimulationError> {
        if self.constraints.fixed.iter().any(|&f| f) || self.springs.iter().any(|s| s.is_some()) {
            Ok(())
        } else {
            Err(SimulationError::Unconstrained)
        }
    }

    fn apply_prescribed(&self, x: &mut [f64]) {
        for i in 0..x.len() {
            if self.constraints.fixed[i] {
                x[i] = self.constraints.prescribed[i];
            }
        }
    }

    /// One implicit Euler step of length `dt` (s).
    pub fn step(&mut self, dt: f64) -> Result<StepInfo, SimulationError> {
        if !(dt.is_finite() && dt > 0.0) {
            return Err(SimulationError::TimeStep(dt));
        }
        // On a rayon worker, as in `solve_static_monitored`.
        rayon::scope(|_| self.step_on_pool(dt))
    }

    fn step_on_pool(&mut self, dt: f64) -> Result<StepInfo, SimulationError> {
        let t0 = Instant::now();
        let (alpha, beta) = (self.material.rayleigh_stiffness, self.material.rayleigh_mass);
        let n = self.u.len();
        // rhs = h (f − (K + K_s) u − (α K + β M) v)
        let f = self.external_force();
        // Nonlinear laws: one linearisation per step, at the start-of-step displacement;
        // f_int(u) replaces K u.
        let mut inverted_cells = 0;
        let ku = if self.nonlinear() {
            let u = std::mem::take(&mut self.u);
            self.linearize_for_step(&u);
            self.u = u;
            let lin = self.lin.as_ref().expect("just linearised");
            inverted_cells = lin.inverted;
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
        let mut phases = StepPhases { forces: t0.elapsed().as_secs_f64(), ..Default::default() };
        // Fixed DOFs: reach the prescribed displacement at the end of the step.
        let mut dv = self.last_dv.clone();
        for i in 0..n {
            if self.constraints.fixed[i] {
                let v_new = (self.constraints.prescribed[i] - self.u[i]) / dt;
                dv[i] = v_new - self.v[i];
            }
        }
        let cm = 1.0 + dt * beta;
        let ck = dt * alpha + dt * dt;
        let cs = dt * dt;
        self.sync_history_capacity();
        let mut history = std::mem::take(&mut self.dv_history);
        let (cg, setup) = self.run_cg_from(cm, ck, cs, &rhs, &mut dv, None, Some(&mut history), Some(&mut phases));
        self.dv_history = history;
        if dv.iter().any(|x| !x.is_finite()) || !cg.relative_residual.is_finite() {
            return Err(SimulationError::Diverged { iterations: cg.iterations });
        }
        if self.solver.strict && self.solver.tolerance > 0.0 && !cg.converged {
            return Err(SimulationError::StepNoConvergence { time: self.time, residual: cg.relative_residual, iterations: cg.iterations, tolerance: self.solver.tolerance });
        }
        for i in 0..n {
            self.v[i] += dv[i];
            self.u[i] += dt * self.v[i];
        }
        self.dv_history.push(&dv, &self.constraints.fixed);
        self.last_dv = dv;
        self.time += dt;
        Ok(StepInfo {
            iterations: cg.iterations,
            relative_residual: cg.relative_residual,
            converged: cg.converged,
            wall_time: t0.elapsed().as_secs_f64(),
            time: self.time,
            preconditioner_setup: setup,
            inverted_cells,
            phases,
        })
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
            let p = s.anchor(&self.u);
            let d2: f64 = (0..3).map(|c| (p[c] - s.target[c]).powi(2)).sum();
            spr += 0.5 * s.stiffness * d2;
        }
        let mut grav = 0.0;
        for (i, &m) in self.gravity_unit.iter().enumerate() {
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

    /// Displacement at points (m), by trilinear interpolation in their cells.
    pub fn probe(&self, points: &[[f64; 3]]) -> Result<Vec<[f64; 3]>, SimulationError> {
        probe(&self.body, &self.u, points)
    }

    /// Deformed surface vertex positions.
    pub fn deformed_surface(&self) -> Vec<[f64; 3]> {
        deformed_surface(&self.body, &self.u)
    }

    /// Scalar triplets of `c_m M + c_k K + c_s K_s`.
    pub fn system_triplets(&self, cm: f64, ck: f64, cs: f64) -> Vec<(usize, usize, f64)> {
        let k = &self.ops.stiffness;
        let kvals = self.stiffness_values();
        let mut terms = vec![(ck, &*kvals)];
        if cm != 0.0 {
            terms.push((cm, &self.ops.mass));
        }
        let mut t = k.triplets(&terms);
        if cs != 0.0 {
            for s in self.springs.iter().flatten() {
                for a in 0..8 {
                    for b in 0..8 {
                        let v = cs * s.stiffness * s.weights[a] * s.weights[b];
                        if v != 0.0 {
                            for c in 0..3 {
                                t.push((3 * s.nodes[a] as usize + c, 3 * s.nodes[b] as usize + c, v));
                            }
                        }
                    }
                }
            }
        }
        t
    }
}

/// The cell nodes and trilinear weights of a point on or inside the body (at most two
/// fine cells away from an active cell).
pub(super) fn embed_checked(body: &Body, p: [f64; 3]) -> Result<([u32; 8], [f64; 8]), SimulationError> {
    check_finite("point", &p)?;
    let e = embed_point(body, p);
    let limit = 2.0 * body.cell_size(body.max_level());
    if e.distance > limit {
        return Err(SimulationError::OutsideBody { point: p, distance: e.distance, limit });
    }
    Ok(resolve(body.cell_nodes(), &e))
}

/// Displacement at points of the fine nodal field `u` (`3 n`), trilinear in their cells.
pub(super) fn probe(body: &Body, u: &[f64], points: &[[f64; 3]]) -> Result<Vec<[f64; 3]>, SimulationError> {
    points
        .iter()
        .map(|&p| {
            let (nodes, w) = embed_checked(body, p)?;
            let mut d = [0.0; 3];
            for a in 0..8 {
                for c in 0..3 {
                    d[c] += w[a] * u[3 * nodes[a] as usize + c];
                }
            }
            Ok(d)
        })
        .collect()
}

/// The surface vertices displaced by the fine nodal field `u` (`3 n`).
pub(super) fn deformed_surface(body: &Body, u: &[f64]) -> Vec<[f64; 3]> {
    let mut out = Vec::new();
    deformed_surface_into(body, u, &mut out);
    out
}

/// [`deformed_surface`] into `out` (its allocation reused).
pub(super) fn deformed_surface_into(body: &Body, u: &[f64], out: &mut Vec<[f64; 3]>) {
    let cells = body.cell_nodes();
    out.clear();
    out.extend(body.embedding.points.iter().zip(&body.surface.vertices).map(|(e, x)| {
        let nodes = cells[e.cell as usize];
        let mut p = *x;
        for a in 0..8 {
            for c in 0..3 {
                p[c] += e.weights[a] * u[3 * nodes[a] as usize + c];
            }
        }
        p
    }));
}

fn check_finite(what: &'static str, v: &[f64]) -> Result<(), SimulationError> {
    if v.iter().all(|x| x.is_finite()) {
        Ok(())
    } else {
        Err(SimulationError::NonFinite { what, value: v.iter().copied().take(6).collect() })
    }
}

/// `m_a = Σ_c fill_c ρ h³ / 8` over the cells of node `a`: gravity per unit `g`.
fn gravity_per_unit(body: &Body, density: f64) -> Vec<f64> {
    let l = body.max_level();
    let h = body.cell_size(l);
    let fill = &body.octree.levels[l as usize].fill;
    let mut m = vec![0.0; body.node_count()];
    for (c, nodes) in body.cell_nodes().iter().enumerate() {
        let w = fill[c] * density * h * h * h / 8.0;
        for &a in nodes {
            m[a as usize] += w;
        }
    }
    m
}
