//! Geometry: the surface mesh, the root cube, the octree with fill ratios, and the
//! embedding of surface points in fine cells, and the camera-driven rendering level.
pub mod embedding;
pub mod fill;
pub mod lattice;
pub mod mesh;
pub mod octree;
pub mod render_level;
pub mod voxels;
pub mod winding;
