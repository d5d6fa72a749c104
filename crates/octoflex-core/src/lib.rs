//! # octoflex-core
//!
//! Octree hierarchical hexahedral finite elements for real-time soft bodies, after
//! Nesme, Faure & Payan, *Hierarchical multi-resolution finite element model for soft
//! body simulation* (2006).
//!
//! The crate follows the pipeline of the method, one folder per stage:
//!
//! ```text
//! geometry  (surface mesh, root cube, octree, fill ratio, embedding)
//!   -> hierarchy (lattice vertices per level, prolongation, hierarchical map S, Algorithm 1)
//!   -> fem       (materials, the reference hexahedron)
//!   -> assembly  (block-sparse global operators, per-cell scatter maps)
//!   -> solver    (projected preconditioned CG, sparse direct Cholesky)
//!   -> simulation(constraints, loads, springs, static and implicit-Euler time stepping)
//! ```
//!
//! No Python, no IO, no GUI: those live in the `octoflex` Python package.

mod assembly;
pub mod contact;
pub mod discretization;
mod fem;
mod geometry;
mod hierarchy;
pub mod limits;
mod simulation;
mod solver;
#[cfg(test)]
mod test_scenes;

pub use assembly::{BlockSparseMatrix, LazyOperators, Operators};
pub use assembly::{CellSubset, MatrixFreeKernel, MatrixFreeOperator, MatrixFreeParams};
pub use assembly::rotate_simd;
pub use fem::{corotational, hex8, neo_hookean, Material, MaterialError};
pub use geometry::{
    embedding::{embed_point, Embedding, EmbeddedPoint},
    lattice::{pack as pack_key, unpack as unpack_key, vertex_level},
    mesh::{uv_sphere, MeshError, MeshReport, TriMesh},
    octree::{Body, BodyError, BodyParams, FillSource, LevelStats, Octree, RootCube},
    voxels::{label_fill, LabelFills, VoxelError, VoxelGrid},
    winding::{soup, WindingReport, WindingTree},
};
pub use geometry::render_level::{Camera, CameraFrame, CameraSurface, RenderError, RenderParams, RenderStats, SurfaceLevels};
pub use hierarchy::{algorithm1, Hierarchy, LevelVertices};
pub use assembly::coarse_material::CoarseMaterial;
pub use assembly::LeafOperator;
pub use simulation::{
    leaf_indicators, AdaptInfo, AdaptParams, Basis, Constraints, ForcedLevel, Law, NewtonParams, Simulation, SimulationError, SnapshotError,
    SolverParams, Spring, SpringId, StateView, StaticInfo, StaticTrace, StepInfo, StepPhases, TangentPreconditioner,
};
pub use solver::multigrid::MultigridParams;
pub use solver::{
    cg::{pcg, pcg_from, CgInfo, CgParams, Preconditioner, StartProducts},
    direct::{DirectError, DirectSolver},
    warm_start::SolutionHistory,
};
