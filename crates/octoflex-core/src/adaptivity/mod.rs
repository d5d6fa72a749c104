//! Adaptive mechanical level (`N_FE`): mechanical leaves at different octree levels in
//! different regions, and coarse cells that keep the fine cells' elasticity.
//!
//! ```text
//! leaves   (the mechanical leaves: one octree cell per region, any level ≥ min_level)
//!   -> coarse_material (each leaf's K, M and gravity: fill ratio or condensation)
//!   -> mesh      (leaf corners, hanging nodes tied to coarser neighbours, free DOFs, assembly)
//!   -> multigrid (the level spaces of successively clamped leaf sets, for the V-cycle)
//!   -> criterion (strain and strain-rate indicator, refine / merge with hysteresis)
//!   -> simulation(implicit Euler and static solves on the adaptive set, state transfer)
//! ```
//!
//! The displacement field is continuous: a corner of a leaf that lies on an edge or a
//! face of a coarser leaf ("hanging") is not a DOF, its value is the trilinear
//! interpolation of that coarser leaf's corners. The spaces of a leaf set and of any
//! refinement of it are nested, so refining a leaf keeps the shape exactly (the new
//! hierarchical details start at zero) and merging drops only the details of the merged
//! region.

mod criterion;
mod simulation;

pub use crate::assembly::coarse_material::{condensed_cell, CoarseMaterial, LeafMatrices};
pub use crate::discretization::{AdaptiveLevels, AdaptiveMesh, Leaf, LeafSet};
pub use criterion::{leaf_indicators, AdaptParams};
pub use simulation::{AdaptInfo, AdaptiveError, AdaptiveSimulation, AdaptiveStepInfo, ForcedLevel};
