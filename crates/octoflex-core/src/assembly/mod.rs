//! Global operators: block-sparse (3×3 blocks) matrices assembled from per-cell
//! element matrices through a precomputed scatter map, so that per-cell operators
//! (fill, material, rotation) can change every step and be re-assembled in O(cells).
pub mod algorithm1;
mod bsr;
pub mod cell_materials;
pub mod coarse_material;
mod global;
mod leaf_assembly;
mod leaf_operator;

pub use bsr::{BlockSparseF32, BlockSparseMatrix};
pub use global::{scatter, LazyOperators, Operators};
pub use leaf_assembly::assemble_leaves;
pub use leaf_operator::LeafOperator;
pub mod rotate_simd;
mod matrix_free;
pub use matrix_free::{CellSubset, MatrixFreeKernel, MatrixFreeOperator, MatrixFreeParams};
