//! Geometry: the surface mesh, the integer lattice, the root cube and the octree of active
//! cells, and the fills that give each fine cell its fill ratio (ray casting, winding number,
//! voxels) and its regions (labels of voxels, nested shells of a mesh).
pub mod fill;
pub mod lattice;
pub mod mesh;
pub mod octree;
pub mod shells;
pub mod voxels;
pub mod winding;
