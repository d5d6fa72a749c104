//! The mechanical discretization (`N_FE`): the cells the finite elements integrate on
//! (the *mechanical leaves*), their corner nodes, and the DOF nodes.
//!
//! ```text
//! leaves  (one active octree cell per region, any level; uniform: every fine cell)
//!   -> mesh   (leaf corners, hanging nodes tied to coarser neighbours, free DOFs)
//!   -> levels (the nested spaces of successively clamped leaf sets, for the multigrid)
//! ```
//!
//! The uniform level is the case where every leaf is an active fine cell: its corner
//! nodes are the fine nodes of the [`Hierarchy`](crate::Hierarchy), none hangs, and the
//! DOF nodes are the corner nodes (nothing is copied: the body's fine level is used). An
//! adaptive set has leaves of several levels; a corner of a leaf that lies on an edge or a
//! face of a coarser leaf *hangs*: it is not a DOF, its value is the trilinear
//! interpolation of that coarser leaf's corners ([`AdaptiveMesh`]), so the field stays
//! continuous. A vector on the DOF nodes `x` gives the corner values `E x`
//! ([`Discretization::expand`]); a force on the corners `f` gives the DOF force `Eᵀ f`
//! ([`Discretization::restrict`]). The spaces of a leaf set and of any refinement of it are
//! nested, so refining keeps the field exactly (the new details start at zero) and merging
//! drops only the details of the merged region.

mod leaves;
mod levels;
mod mesh;

pub use leaves::{active_children, parent_key, Leaf, LeafSet};
pub use levels::AdaptiveLevels;
pub use mesh::{AdaptiveMesh, Expansion};

use crate::geometry::lattice::{corner_offset, unpack};
use crate::body::Body;
use crate::hierarchy::Levels;
use rayon::prelude::*;
use std::ops::Range;
use std::sync::Arc;

/// A point tied to the DOF nodes: its displacement is `Σ w_k x_{i_k}` over the entries.
#[derive(Debug, Clone, PartialEq)]
pub struct Tie {
    pub entries: Vec<(u32, f64)>,
}

impl Tie {
    /// `Σ w x_i` (3 components).
    #[inline]
    pub fn eval(&self, x: &[f64]) -> [f64; 3] {
        let mut s = [0.0; 3];
        for &(i, w) in &self.entries {
            let n = 3 * i as usize;
            for c in 0..3 {
                s[c] += w * x[n + c];
            }
        }
        s
    }

    /// `y_i += s w_i v` for every entry.
    #[inline]
    pub fn scatter_add(&self, s: f64, v: [f64; 3], y: &mut [f64]) {
        for &(i, w) in &self.entries {
            let n = 3 * i as usize;
            for c in 0..3 {
                y[n + c] += s * w * v[c];
            }
        }
    }
}

/// The adaptive part of a discretization: the leaf mesh and the transpose of its hanging
/// expansions.
#[derive(Debug)]
struct Adaptive {
    mesh: AdaptiveMesh,
    /// Per free node, the hanging corners that take a share of it: `(corner, weight)`, CSR.
    incoming_ptr: Vec<u32>,
    incoming: Vec<(u32, f64)>,
    /// Cells (leaves) of each level present, as ranges of the leaf order.
    groups: Vec<(u32, Range<usize>)>,
    /// The ties of the body's fine nodes (built on first use).
    fine_ties: std::sync::OnceLock<Vec<Expansion>>,
}

/// The mechanical discretization of a body: uniform (every active fine cell) or adaptive
/// (mechanical leaves at mixed levels). See the module docs.
#[derive(Debug, Clone)]
pub struct Discretization {
    body: Arc<Body>,
    adaptive: Option<Arc<Adaptive>>,
}

impl Discretization {
    /// Every active fine cell: the body's fine level.
    pub fn uniform(body: Arc<Body>) -> Self {
        Self { body, adaptive: None }
    }

    /// The mechanical leaves `leaves` (they must cover the active fine cells once).
    pub fn adaptive(body: Arc<Body>, leaves: LeafSet) -> Self {
        Self::from_mesh(body, AdaptiveMesh::new(leaves))
    }

    /// From a built leaf mesh.
    pub fn from_mesh(body: Arc<Body>, mesh: AdaptiveMesh) -> Self {
        let nf = mesh.free_count();
        let mut count = vec![0u32; nf + 1];
        for (v, &f) in mesh.node_free.iter().enumerate() {
            if f == u32::MAX {
                for (i, _) in mesh.expansion(v) {
                    count[i as usize + 1] += 1;
                }
            }
        }
        for i in 0..nf {
            count[i + 1] += count[i];
        }
        let mut fill = count.clone();
        let mut incoming = vec![(0u32, 0.0); count[nf] as usize];
        for (v, &f) in mesh.node_free.iter().enumerate() {
            if f == u32::MAX {
                for (i, w) in mesh.expansion(v) {
                    incoming[fill[i as usize] as usize] = (v as u32, w);
                    fill[i as usize] += 1;
                }
            }
        }
        let mut groups: Vec<(u32, Range<usize>)> = Vec::new();
        for (c, leaf) in mesh.leaves.leaves.iter().enumerate() {
            match groups.last_mut() {
                Some((l, r)) if *l == leaf.level => r.end = c + 1,
                _ => groups.push((leaf.level, c..c + 1)),
            }
        }
        Self { body, adaptive: Some(Arc::new(Adaptive { mesh, incoming_ptr: count, incoming, groups, fine_ties: std::sync::OnceLock::new() })) }
    }

    pub fn body(&self) -> &Arc<Body> {
        &self.body
    }

    /// Whether every leaf is an active fine cell.
    pub fn is_uniform(&self) -> bool {
        self.adaptive.is_none()
    }

    /// The leaf mesh of an adaptive discretization.
    pub fn mesh(&self) -> Option<&AdaptiveMesh> {
        self.adaptive.as_deref().map(|a| &a.mesh)
    }

    /// The mechanical leaves (`None`: every active fine cell).
    pub fn leaves(&self) -> Option<&LeafSet> {
        self.mesh().map(|m| &m.leaves)
    }

    /// DOF nodes (CG vectors have 3 entries per DOF node).
    pub fn dof_nodes(&self) -> usize {
        match &self.adaptive {
            None => self.body.node_count(),
            Some(a) => a.mesh.free_count(),
        }
    }

    /// Corner nodes of the cells (the DOF nodes and the hanging ones).
    pub fn corner_nodes(&self) -> usize {
        match &self.adaptive {
            None => self.body.node_count(),
            Some(a) => a.mesh.node_keys.len(),
        }
    }

    /// Whether some corner nodes hang (the corner and DOF vectors then differ).
    pub fn has_hanging_nodes(&self) -> bool {
        self.adaptive.as_ref().is_some_and(|a| a.mesh.hanging_count() > 0)
    }

    /// Corner node indices of every cell (local order `a = ix + 2 iy + 4 iz`).
    pub fn cells(&self) -> &[[u32; 8]] {
        match &self.adaptive {
            None => self.body.cell_nodes(),
            Some(a) => &a.mesh.leaf_corners,
        }
    }

    /// The cells of each level present, as contiguous ranges of [`cells`](Self::cells),
    /// coarse first (uniform: one range at `Nmax`).
    pub fn groups(&self) -> Vec<(u32, Range<usize>)> {
        match &self.adaptive {
            None => vec![(self.body.max_level(), 0..self.body.cell_nodes().len())],
            Some(a) => a.groups.clone(),
        }
    }

    /// Level and level-local key of cell `c`.
    pub fn cell(&self, c: usize) -> Leaf {
        match &self.adaptive {
            None => Leaf { level: self.body.max_level(), key: self.body.octree.levels[self.body.max_level() as usize].keys[c] },
            Some(a) => a.mesh.leaves.leaves[c],
        }
    }

    /// Fill ratio of cell `c` (the volume fraction inside the body).
    pub fn cell_fill(&self, c: usize) -> f64 {
        let leaf = self.cell(c);
        let level = &self.body.octree.levels[leaf.level as usize];
        match &self.adaptive {
            None => level.fill[c],
            Some(_) => level.fill[self.body.octree.find(leaf.level, leaf.key).expect("a leaf is an active cell")],
        }
    }

    /// Fine-lattice keys of the corner nodes, sorted.
    pub fn corner_keys(&self) -> &[u64] {
        match &self.adaptive {
            None => &self.body.hierarchy.fine().keys,
            Some(a) => &a.mesh.node_keys,
        }
    }

    /// Corner node of each DOF node.
    pub fn dof_corner(&self, i: usize) -> usize {
        match &self.adaptive {
            None => i,
            Some(a) => a.mesh.free_nodes[i] as usize,
        }
    }

    /// Fine-lattice coordinates of DOF node `i`.
    pub fn dof_coords(&self, i: usize) -> [u32; 3] {
        unpack(self.corner_keys()[self.dof_corner(i)])
    }

    /// Rest position of DOF node `i` (m).
    pub fn dof_position(&self, i: usize) -> [f64; 3] {
        let c = self.dof_coords(i);
        let h = self.body.cell_size(self.body.max_level());
        std::array::from_fn(|x| self.body.root.origin[x] + c[x] as f64 * h)
    }

    /// Corner values `E x` from DOF values `x` (3 per node). Uniform: a copy.
    pub fn expand(&self, dof: &[f64], corner: &mut [f64]) {
        match &self.adaptive {
            None => corner.copy_from_slice(dof),
            Some(a) => a.mesh.expand(dof, corner),
        }
    }

    /// DOF values `Eᵀ f` from corner values `f` (3 per node). Uniform: a copy.
    pub fn restrict(&self, corner: &[f64], dof: &mut [f64]) {
        match &self.adaptive {
            None => dof.copy_from_slice(corner),
            Some(a) => {
                let (mesh, ptr, inc) = (&a.mesh, &a.incoming_ptr, &a.incoming);
                dof.par_chunks_mut(3).enumerate().with_min_len(512).for_each(|(i, y)| {
                    let v = 3 * mesh.free_nodes[i] as usize;
                    let mut s = [corner[v], corner[v + 1], corner[v + 2]];
                    for &(h, w) in &inc[ptr[i] as usize..ptr[i + 1] as usize] {
                        let h = 3 * h as usize;
                        for c in 0..3 {
                            s[c] += w * corner[h + c];
                        }
                    }
                    y.copy_from_slice(&s);
                });
            }
        }
    }

    /// The tie of a point inside the active fine cell `fine_cell` (index into the fine
    /// level) with trilinear weights `weights` of that cell's corners. Uniform: the cell's
    /// 8 nodes in corner order (zero weights kept); adaptive: the point's expansion in its
    /// leaf, hanging nodes resolved.
    pub fn tie_in_fine_cell(&self, fine_cell: u32, weights: [f64; 8]) -> Tie {
        match &self.adaptive {
            None => {
                let nodes = self.body.cell_nodes()[fine_cell as usize];
                Tie { entries: (0..8).map(|a| (nodes[a], weights[a])).collect() }
            }
            Some(a) => {
                let key = self.body.octree.levels[self.body.max_level() as usize].keys[fine_cell as usize];
                let mut t = [0.0; 3];
                for (k, w) in weights.iter().enumerate() {
                    let o = corner_offset(k);
                    for x in 0..3 {
                        t[x] += w * o[x] as f64;
                    }
                }
                Tie { entries: a.mesh.expansion_in_fine_cell(key, t).expect("an active fine cell lies in a leaf") }
            }
        }
    }

    /// Per fine node of the body, its value as a tie over the DOF nodes (`None` for the
    /// uniform level, where fine nodes are the DOF nodes): the field at the octree's finest
    /// level, for rendering and for comparing with a uniform run.
    pub fn fine_node_ties(&self) -> Option<&[Expansion]> {
        let a = self.adaptive.as_ref()?;
        let keys = &self.body.hierarchy.fine().keys;
        Some(a.fine_ties.get_or_init(|| keys.par_iter().map(|&k| a.mesh.expansion_at_or_near(unpack(k))).collect()))
    }

    /// The field `u` (DOF values) at the body's fine nodes (borrowed on the uniform level).
    pub fn fine_field<'a>(&self, u: &'a [f64]) -> std::borrow::Cow<'a, [f64]> {
        match self.fine_node_ties() {
            None => std::borrow::Cow::Borrowed(u),
            Some(ties) => std::borrow::Cow::Owned(
                ties.iter()
                    .flat_map(|e| {
                        let mut s = [0.0; 3];
                        for &(i, w) in e {
                            for c in 0..3 {
                                s[c] += w * u[3 * i as usize + c];
                            }
                        }
                        s
                    })
                    .collect(),
            ),
        }
    }

    /// Multigrid levels: the octree hierarchy (uniform) or the clamped leaf sets.
    /// `coarse_max_dofs` bounds the coarsest adaptive level (see [`AdaptiveLevels::build`]).
    pub fn multigrid_levels(&self, coarse_max_dofs: usize) -> LevelSpaces {
        match &self.adaptive {
            None => LevelSpaces::Hierarchy(self.body.clone()),
            Some(a) => LevelSpaces::Adaptive(Arc::new(AdaptiveLevels::build(&a.mesh, coarse_max_dofs))),
        }
    }

    /// Bytes held by the discretization beyond the body (the leaf mesh and its maps).
    pub fn bytes(&self) -> usize {
        match &self.adaptive {
            None => 0,
            Some(a) => a.mesh.bytes() + 4 * a.incoming_ptr.len() + 12 * a.incoming.len(),
        }
    }
}

/// The multigrid's level spaces of a discretization.
#[derive(Clone)]
pub enum LevelSpaces {
    Hierarchy(Arc<Body>),
    Adaptive(Arc<AdaptiveLevels>),
}

impl LevelSpaces {
    pub fn levels(&self) -> &dyn Levels {
        match self {
            Self::Hierarchy(b) => &b.hierarchy,
            Self::Adaptive(a) => &**a,
        }
    }
}
