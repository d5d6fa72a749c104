//! The body: the octree of a fill source, its lattice hierarchy and its embedded surface.
//!
//! A [`Body`] is built once ([`build`]: fill, octree, hierarchy, embedding) and shared by the
//! stages after it (discretization, assembly, solver, simulation, rendering). It holds the
//! geometry only: materials and loads belong to the simulation.

mod build;
pub mod embedding;
mod labels;
mod surface_levels;

pub use embedding::{embed_point, EmbeddedPoint, Embedding};
pub use labels::label_fill;
pub use surface_levels::SurfaceLevels;

use crate::geometry::lattice::unpack;
use crate::geometry::mesh::{MeshError, MeshReport, TriMesh};
use crate::geometry::octree::{Octree, RootCube};
use crate::geometry::voxels::{LabelFills, VoxelError, VoxelGrid};
use crate::geometry::winding::WindingReport;
use crate::hierarchy::Hierarchy;
use thiserror::Error;

#[derive(Debug, Error, Clone, PartialEq)]
pub enum BodyError {
    #[error(transparent)]
    Mesh(#[from] MeshError),
    #[error("max_level {level} is out of range: use 0..={max}")]
    Level { level: u32, max: u32 },
    #[error("max_level {level} would need about {estimated_cells} fine cells (~{bytes_gib:.1} GiB), over the memory limit of {limit_gib:.1} GiB: lower max_level (each level multiplies the cell count by about 8 inside, 4 on the surface) or raise the limit")]
    TooLarge { level: u32, estimated_cells: u64, bytes_gib: f64, limit_gib: f64 },
    #[error("the root cube is invalid (size {size}): it must have a finite size > 0 and a finite origin")]
    BadRoot { size: f64 },
    #[error("no cell of the octree contains material: the body lies outside the root cube [{lo:?}, {hi:?}] or is thinner than one sampling ray spacing; check the root cube or raise max_level")]
    NoMaterial { lo: [f64; 3], hi: [f64; 3] },
    #[error("the box is empty or inverted: lo = {lo:?}, hi = {hi:?}; every component of hi must exceed lo")]
    BadBox { lo: [f64; 3], hi: [f64; 3] },
    #[error("fill threshold must be in [0, 1), got {0}")]
    BadThreshold(f64),
    #[error("the body [{lo:?}, {hi:?}] sticks out of the given root cube [{root_lo:?}, {root_hi:?}]: the part outside would be cut off; enlarge the root cube or leave it out (automatic root around the body)")]
    OutsideRoot { lo: [f64; 3], hi: [f64; 3], root_lo: [f64; 3], root_hi: [f64; 3] },
    #[error("margin must be finite and >= 0 (a relative enlargement of the root cube), got {0}; 0.05 is the default")]
    BadMargin(f64),
    #[error("samples_per_cell must be >= 1 (sampling rays per fine cell and axis), got 0; leave it out for the default")]
    NoSamples,
    #[error(transparent)]
    Voxels(#[from] VoxelError),
    #[error("the displacement has {got} values, expected {expected} (3 per fine node)")]
    Displacement { got: usize, expected: usize },
    #[error("level {level} is out of range: use 0..={max}")]
    SurfaceLevel { level: u32, max: u32 },
}

/// Where the material comes from.
#[derive(Debug, Clone)]
pub enum FillSource {
    /// A closed triangle surface (fill by ray casting).
    Mesh(TriMesh, MeshReport),
    /// An axis-aligned box `[lo, hi]` (exact fill).
    Box { lo: [f64; 3], hi: [f64; 3] },
    /// Labelled voxels (exact fill per label, see [`crate::geometry::voxels`]). The body starts without a
    /// surface: give it one (e.g. marching cubes of the labels) with [`Body::set_surface`].
    Voxels(VoxelGrid),
    /// Any triangle surface, filled by the generalized winding number (see [`crate::geometry::winding`]).
    Winding(TriMesh, WindingReport),
    /// A closed surface of nested closed shells, a region per shell (each shell's solid less
    /// the shells inside it, exact fills per region, label values numbered as in
    /// [`crate::geometry::shells`]); the regions are the body's [`Body::labels`].
    Shells(TriMesh, MeshReport),
}

/// Parameters of body construction.
#[derive(Debug, Clone, Copy)]
pub struct BodyParams {
    /// Finest level `Nmax` (`2^Nmax` cells per axis). Default 5.
    pub max_level: u32,
    /// The root cube; `None` = centred on the bounding box, enlarged by `margin`.
    pub root: Option<RootCube>,
    /// Relative enlargement of the automatic root cube. Default 0.05.
    pub margin: f64,
    /// A fine cell is active when its fill ratio exceeds this. Default 0 (any material).
    pub fill_threshold: f64,
    /// Rays per fine cell along x and y for the fill; `None` = [`crate::geometry::fill::default_samples`].
    pub samples_per_cell: Option<u32>,
    /// Refuse bodies whose estimated footprint exceeds this (bytes). Default 8 GiB.
    pub memory_limit: u64,
}

impl Default for BodyParams {
    fn default() -> Self {
        Self { max_level: 5, root: None, margin: 0.05, fill_threshold: 0.0, samples_per_cell: None, memory_limit: 8 << 30 }
    }
}

/// A deformable body: geometry, octree, hierarchy and embedded surface.
#[derive(Debug, Clone)]
pub struct Body {
    pub root: RootCube,
    pub octree: Octree,
    pub hierarchy: Hierarchy,
    /// The surface shown and pushed (the input mesh, or a generated box surface).
    pub surface: TriMesh,
    /// Validation report of an input mesh.
    pub mesh_report: Option<MeshReport>,
    /// Volume enclosed by the source (mesh volume by divergence, or box volume).
    pub source_volume: f64,
    pub embedding: Embedding,
    /// Per-label fill fractions of the fine cells (bodies from label images, or the regions
    /// of a mesh's nested shells).
    pub labels: Option<LabelFills>,
    /// What the winding-number fill found (bodies from meshes filled that way).
    pub winding: Option<WindingReport>,
}

impl Body {

    /// Finest level `Nmax`.
    pub fn max_level(&self) -> u32 {
        self.octree.max_level
    }

    /// Cell size at level `l`: `h_l = H / 2^l`.
    pub fn cell_size(&self, level: u32) -> f64 {
        self.root.size / (1u64 << level) as f64
    }

    /// Number of fine nodes (vertices of active fine cells).
    pub fn node_count(&self) -> usize {
        self.hierarchy.fine().keys.len()
    }

    /// Rest position of fine node `i`.
    pub fn node_position(&self, i: usize) -> [f64; 3] {
        let c = unpack(self.hierarchy.fine().keys[i]);
        let h = self.cell_size(self.max_level());
        [self.root.origin[0] + c[0] as f64 * h, self.root.origin[1] + c[1] as f64 * h, self.root.origin[2] + c[2] as f64 * h]
    }

    /// Fine-cell node indices (local order `a = ix + 2 iy + 4 iz`).
    pub fn cell_nodes(&self) -> &[[u32; 8]] {
        &self.hierarchy.fine().cell_corners
    }

    /// Fill-weighted volume `Σ fill_c h³` at level `l`.
    pub fn fill_volume(&self, level: u32) -> f64 {
        let h = self.cell_size(level);
        self.octree.levels[level as usize].fill.iter().sum::<f64>() * h.powi(3)
    }

    /// Cell, vertex and volume counts of every level `0..=Nmax`.
    pub fn level_stats(&self) -> Vec<LevelStats> {
        (0..=self.max_level())
            .map(|l| {
                let cells = &self.octree.levels[l as usize];
                let vertices = &self.hierarchy.levels[l as usize];
                LevelStats {
                    level: l,
                    cell_size: self.cell_size(l),
                    active_cells: cells.keys.len(),
                    full_cells: cells.fill.iter().filter(|&&f| f >= 1.0 - 1e-12).count(),
                    vertices: vertices.keys.len(),
                    new_vertices: vertices.new_vertices.len(),
                    fill_volume: self.fill_volume(l),
                }
            })
            .collect()
    }

    /// Bytes held by the octree keys, the hierarchy's vertex tables and the embedding.
    pub fn memory_bytes(&self) -> usize {
        let octree: usize = self.octree.levels.iter().map(|l| l.keys.len() * 16).sum();
        let hierarchy: usize = self
            .hierarchy
            .levels
            .iter()
            .map(|l| l.keys.len() * 16 + l.cell_corners.len() * 32 + l.parent_idx.len() * 12 + l.parent_ptr.len() * 4 + l.new_vertices.len() * 4)
            .sum();
        let embedding = self.embedding.points.len() * std::mem::size_of::<EmbeddedPoint>();
        octree + hierarchy + embedding
    }
}

/// One level of a body's octree and hierarchy ([`Body::level_stats`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LevelStats {
    pub level: u32,
    /// `h_l` (m).
    pub cell_size: f64,
    pub active_cells: usize,
    /// Active cells with fill ratio 1.
    pub full_cells: usize,
    /// Lattice vertices of the level's cells.
    pub vertices: usize,
    /// Vertices new at this level (the level's hierarchical coefficients).
    pub new_vertices: usize,
    /// `Σ fill h³` (m³).
    pub fill_volume: f64,
}
