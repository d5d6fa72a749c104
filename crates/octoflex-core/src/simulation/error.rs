//! The one error type of the simulation.

use super::loads::SpringId;
use crate::fem::MaterialError;
use crate::solver::direct::DirectError;
use thiserror::Error;

#[derive(Debug, Error, Clone, PartialEq)]
pub enum SimulationError {
    #[error(transparent)]
    Material(#[from] MaterialError),
    #[error(transparent)]
    Direct(#[from] DirectError),
    #[error(transparent)]
    Contact(#[from] crate::contact::ContactError),
    #[error("CG did not converge: relative residual {residual:.3e} after {iterations} iterations (target {tolerance:e}); raise max_iterations, use basis=\"multigrid\", or check that the body is fixed")]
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
    #[error("the step from t = {time} s (dt = {dt} s) failed even as {substeps} substeps: {reason}; the step was rejected and the state kept: reduce dt, soften the load or the springs (stiffness), add damping, or fix more of the body")]
    StepFailed { time: f64, dt: f64, substeps: usize, reason: String },
    #[error("substep recovery: max_substep_depth must be at most {max} (got {depth}) and retry_residual and max_inverted_fraction finite and > 0 (got {retry_residual}, {max_inverted_fraction}); the defaults are 4, 1e-2 and 0.01")]
    SubstepParams { depth: u32, max: u32, retry_residual: f64, max_inverted_fraction: f64 },
    #[error("{0}")]
    MultigridParams(String),
    #[error("invalid adaptive parameter: {0}")]
    AdaptiveParams(String),
    #[error("level {level} is outside [{min}, {max}]: choose a level between the adaptive min_level and the body's Nmax")]
    Level { level: u32, min: u32, max: u32 },
    #[error("basis {basis:?} needs every leaf at the finest level (its preconditioner lives on the octree hierarchy); with adaptive leaves use basis \"multigrid\", \"jacobi\" or \"nodal\"")]
    BasisNeedsUniformLeaves { basis: &'static str },
    #[error("{0}")]
    Regions(String),
    #[error("the simulation is not adaptive: pass adaptive parameters (Simulation(..., adaptive=AdaptiveParams(...)) or an [adaptive] table) to use {what}")]
    NotAdaptive { what: &'static str },
}
