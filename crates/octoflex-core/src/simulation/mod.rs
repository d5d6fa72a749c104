//! The simulation: constraints, loads, springs, static equilibrium and implicit Euler.
mod constraints;
mod loads;
mod preconditioners;
mod simulation;
mod snapshot;

pub use constraints::Constraints;
pub use loads::{Spring, SpringId};
pub use preconditioners::Basis;
pub use simulation::{Law, NewtonParams, Simulation, SimulationError, SolverParams, StaticInfo, StepInfo, StepPhases, TangentPreconditioner};
pub use snapshot::SnapshotError;
