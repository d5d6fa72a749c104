//! # octoflex-core
//!
//! Octree hierarchical hexahedral finite elements for real-time soft bodies, after
//! Nesme, Faure & Payan, *Hierarchical multi-resolution finite element model for soft
//! body simulation* (2006).
//!
//! The crate follows the pipeline of the method, one folder per stage:
//!
//! ```text
//! geometry        (surface mesh, lattice keys, root cube, octree, fill ratios)
//!   -> hierarchy    (lattice vertices per level, prolongation)
//!   -> body         (a body built from a fill source: octree, hierarchy, embedded surface
//!                    and its levels)
//!   -> discretization (uniform fine cells or adaptive leaves)
//!   -> fem          (materials, the reference hexahedron, corotational and Neo-Hookean cells)
//!   -> assembly     (block-sparse and matrix-free operators, hierarchical map S, Algorithm 1)
//!   -> solver       (projected preconditioned CG, multigrid, sparse direct Cholesky)
//!   -> simulation   (constraints, loads, springs, static and implicit-Euler time stepping)
//!   -> render       (the rendering level N_Rend: the surface for a camera)
//! ```
//!
//! No Python, no IO, no GUI: those live in the `octoflex` Python package.

mod assembly;
mod body;
pub mod contact;
pub mod discretization;
mod fem;
mod geometry;
mod hierarchy;
pub mod limits;
mod render;
mod simulation;
mod solver;
#[cfg(test)]
mod test_scenes;

pub use assembly::{BlockSparseMatrix, LazyOperators, Operators};
pub use assembly::{CellSubset, MatrixFreeKernel, MatrixFreeOperator, MatrixFreeParams};
pub use assembly::rotate_simd;
pub use fem::{corotational, hex8, neo_hookean, Material, MaterialError};
pub use body::{embed_point, label_fill, Body, BodyError, BodyParams, EmbeddedPoint, Embedding, FillSource, LevelStats, SurfaceLevels};
pub use geometry::{
    lattice::{pack as pack_key, unpack as unpack_key, vertex_level},
    mesh::{uv_sphere, MeshError, MeshReport, TriMesh},
    octree::{Octree, RootCube},
    voxels::{LabelFills, VoxelError, VoxelGrid},
    winding::{soup, WindingReport, WindingTree},
};
pub use render::{Camera, CameraFrame, CameraSurface, RenderError, RenderParams, RenderStats};
pub use assembly::algorithm1;
pub use hierarchy::{Hierarchy, LevelVertices};
pub use assembly::cell_materials::CellMaterials;
pub use assembly::coarse_material::CoarseMaterial;
pub use assembly::LeafOperator;
pub use simulation::{
    leaf_indicators, AdaptInfo, AdaptParams, MemoryInfo, Basis, Constraints, ForcedLevel, Law, NewtonParams, Simulation, SimulationError, SnapshotError,
    SolverParams, Spring, SpringId, StateView, StaticInfo, StaticTrace, StepInfo, StepPhases, TangentPreconditioner,
};
pub use solver::multigrid::MultigridParams;
pub use solver::{
    cg::{pcg, pcg_from, CgInfo, CgParams, Preconditioner, StartProducts},
    direct::{DirectError, DirectSolver},
    warm_start::SolutionHistory,
};
