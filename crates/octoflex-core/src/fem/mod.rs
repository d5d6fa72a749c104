//! Element-level kernels: materials and the reference trilinear hexahedron.
pub mod hex8;
mod material;

pub use material::{Material, MaterialError};
