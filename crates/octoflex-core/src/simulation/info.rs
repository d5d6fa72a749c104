//! Solver settings in, solve and step statistics out.

use super::preconditioners::Basis;
use crate::solver::cg::CgInfo;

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
    /// steps' velocity changes ([`SolutionHistory`](crate::SolutionHistory): up to `k`
    /// applications of the step operator, one of which CG would make anyway; with an
    /// unchanged operator, the linear law at a fixed time step, only one); 0 starts from
    /// the last one as is. At most [`MAX_WARM_START_HISTORY`]. Default 2 (see
    /// `docs/solvers.md` for what it saves).
    pub warm_start_history: usize,
    /// Strict mode: a dynamic step whose CG stops at `max_iterations` above a positive
    /// `tolerance` is rejected ([`SimulationError::StepNoConvergence`](super::SimulationError::StepNoConvergence),
    /// the state kept) instead of being accepted with `converged: false`. Static solves
    /// reject such a solve either way. No effect with `tolerance = 0` (the budget mode
    /// always spends the whole budget). Default false.
    pub strict: bool,
    /// A failed step is retried as up to `2^max_substep_depth` substeps (halving `dt` at
    /// each depth; see [`Simulation::step`](super::Simulation::step)); 0 turns the retry off.
    /// At most [`MAX_SUBSTEP_DEPTH`]. Default 4 (16 substeps).
    pub max_substep_depth: u32,
    /// A dynamic step whose CG stops at `max_iterations` with a relative residual above this
    /// (looser than `tolerance`) is retried in substeps; between `tolerance` and this it is
    /// accepted with `converged: false`. Not used in the budget mode (`tolerance = 0`).
    /// Default 1e-2.
    pub retry_residual: f64,
    /// Neo-Hookean law: a step that leaves more than this fraction of the cells inverted at
    /// a Gauss point (and more than at its start) is retried in substeps. Default 0.01.
    pub max_inverted_fraction: f64,
}

/// Upper bound of [`SolverParams::max_substep_depth`].
pub const MAX_SUBSTEP_DEPTH: u32 = 12;

/// Upper bound of [`SolverParams::warm_start_history`].
pub const MAX_WARM_START_HISTORY: usize = 8;

impl Default for SolverParams {
    fn default() -> Self {
        Self { basis: Basis::Multigrid, tolerance: 1e-8, max_iterations: 1000, warm_start_history: 2, strict: false, max_substep_depth: 4, retry_residual: 1e-2, max_inverted_fraction: 0.01 }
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

/// What [`Simulation::solve_static_traced`](super::Simulation::solve_static_traced)
/// recorded: one entry per iteration and the start (`errors`: relative errors to the
/// reference, `probes`: the probe's displacement).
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
    /// Whether CG reached the tolerance (false where it stopped at `max_iterations`).
    pub converged: bool,
    /// Seconds of wall time for the step (an adaptation before it included).
    pub wall_time: f64,
    /// Simulated time after the step.
    pub time: f64,
    /// Seconds spent building a multilevel preconditioner (0 when reused).
    pub preconditioner_setup: f64,
    /// Inverted cells at the start of the step (nonlinear laws; 0 for linear).
    pub inverted_cells: usize,
    /// DOFs of the step (3 per DOF node; they change with adaptive leaves).
    pub dofs: usize,
    /// Where the step's wall time went.
    pub phases: StepPhases,
    /// Adaptive leaves: what the adaptation before the step changed (`None` where none ran).
    pub adapt: Option<AdaptInfo>,
    /// Substeps the step was made of (1 unless an attempt failed; then a power of 2).
    /// `iterations` sums the CG iterations of every attempt; `relative_residual` is the
    /// worst of the accepted substeps.
    pub substeps: usize,
    /// Attempts rejected before the accepted one (0 for a step taken whole).
    pub rejected: usize,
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

impl StepPhases {
    /// Adds another attempt's phases (substeps).
    pub fn add(&mut self, o: &StepPhases) {
        self.forces += o.forces;
        self.preconditioner_refresh += o.preconditioner_refresh;
        self.start += o.start;
        self.cg += o.cg;
    }
}

/// What one adaptation of the mechanical leaves changed.
#[derive(Debug, Clone, Default)]
pub struct AdaptInfo {
    pub refined: usize,
    pub merged: usize,
    /// Largest change of any node's displacement caused by the switch (m).
    pub jump: f64,
    /// Merges were withdrawn because they would have moved a node by more than the tolerance.
    pub merges_withdrawn: bool,
    pub leaves: usize,
    pub dofs: usize,
    pub wall_time: f64,
}

/// Bytes a simulation holds, by part (see [`Simulation::memory`](super::Simulation::memory)):
/// what a step needs, no assembled fine-level `K` or `M` unless a solve asked for them.
#[derive(Debug, Clone, Copy, Default)]
pub struct MemoryInfo {
    /// The body: octree, hierarchy, embedding (shared between simulations of it).
    pub body: usize,
    /// The mechanical discretization (adaptive leaves, hanging-node ties; small uniform).
    pub discretization: usize,
    /// Node masses and incidence, and the assembled `K`, `M` where built.
    pub operators: usize,
    /// The matrix-free fine operator.
    pub matrix_free: usize,
    /// The multilevel preconditioner (multigrid levels, corotated levels).
    pub preconditioner: usize,
    /// The nonlinear law's linearisation (cell and node rotations, strains, forces).
    pub linearization: usize,
    /// Displacement, velocity, the CG start's history, constraints.
    pub state: usize,
    /// Active fine cells of the body (the denominator of [`MemoryInfo::per_fine_cell`]).
    pub fine_cells: usize,
}

impl MemoryInfo {
    pub fn total(&self) -> usize {
        self.body + self.discretization + self.operators + self.matrix_free + self.preconditioner + self.linearization + self.state
    }
    /// Bytes per active fine cell, the body included.
    pub fn per_fine_cell(&self) -> f64 {
        self.total() as f64 / self.fine_cells.max(1) as f64
    }
}
