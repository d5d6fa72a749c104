//! The simulation: constraints, loads, springs, static equilibrium and implicit Euler.
mod constraints;
mod loads;
mod preconditioners;
mod simulation;
mod snapshot;
mod view;

pub use constraints::Constraints;
pub use loads::{Spring, SpringId};
pub use preconditioners::Basis;
pub use simulation::{Law, NewtonParams, Simulation, SimulationError, SolverParams, StaticInfo, StaticTrace, StepInfo, StepPhases, TangentPreconditioner};
pub use snapshot::SnapshotError;
pub use view::StateView;
