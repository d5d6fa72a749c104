//! The simulation: one [`Simulation`] over a discretization of the octree (every fine
//! cell, or adaptive mechanical leaves), with constraints, loads, springs, static
//! equilibrium and implicit Euler.
//!
//! ```text
//! simulation   (the state, constraints and loads: set-up)
//!   -> operators (the matrix-free system, the multilevel preconditioners, the PCG)
//!   -> solve     (static solves, outputs)
//!   -> step      (implicit Euler steps, substeps when an attempt fails)
//!   -> nonlinear (corotational and Neo-Hookean laws: linearisations, Newton)
//!   -> adaptivity(the refine / merge criterion, the switch of leaves with the state)
//!   -> snapshot  (save and restore, bit for bit)
//! ```
mod adaptivity;
mod constraints;
mod contact_hooks;
mod error;
mod info;
mod loads;
mod materials;
mod nonlinear;
mod operators;
mod preconditioners;
#[allow(clippy::module_inception)]
mod simulation;
mod snapshot;
mod solve;
mod step;
mod view;

pub use adaptivity::{leaf_indicators, AdaptParams, ForcedLevel};
pub use constraints::Constraints;
pub use error::SimulationError;
pub use info::{AdaptInfo, MemoryInfo, SolverParams, StaticInfo, StaticTrace, StepInfo, StepPhases};
pub use loads::{Spring, SpringId};
pub use nonlinear::{Law, NewtonParams, TangentPreconditioner};
pub use preconditioners::Basis;
pub use simulation::Simulation;
pub use snapshot::SnapshotError;
pub use view::StateView;
