//! Element-level kernels: materials, the reference trilinear hexahedron, and the
//! large-deformation laws (corotational frame, stable Neo-Hookean).
pub mod corotational;
pub mod hex8;
mod material;
pub mod neo_hookean;

pub use material::{Law, Material, MaterialError};
