//! Nested level spaces and the prolongations between them: what a multigrid walks.
//!
//! Level `l` has `nodes(l)` nodes, three DOFs each. The prolongation `P_l` maps level
//! `l − 1` to level `l`: node `v` of level `l` takes `Σ_e w_e x_{p_e}` over its parents
//! `p_e` in level `l − 1` (one parent of weight 1 where the node is also a coarse node).
//! The octree [`Hierarchy`](super::Hierarchy) is one such sequence (level `l` = the
//! corners of the active level-`l` cells); the clamped leaf sets of an adaptive
//! discretization are another.

/// The rows of a prolongation `P_l`, CSR: row `v` (a node of level `l`) holds the parents
/// `idx[ptr[v]..ptr[v + 1]]` (nodes of level `l − 1`) with weights `w[..]`.
#[derive(Debug, Clone, Copy)]
pub struct Prolongation<'a> {
    pub ptr: &'a [u32],
    pub idx: &'a [u32],
    pub w: &'a [f64],
}

impl Prolongation<'_> {
    /// Number of rows (fine nodes).
    pub fn rows(&self) -> usize {
        self.ptr.len() - 1
    }

    /// Parents and weights of fine node `v`.
    #[inline]
    pub fn row(&self, v: usize) -> impl Iterator<Item = (u32, f64)> + '_ {
        let (a, b) = (self.ptr[v] as usize, self.ptr[v + 1] as usize);
        self.idx[a..b].iter().copied().zip(self.w[a..b].iter().copied())
    }
}

/// A sequence of nested spaces, coarsest (index 0) to finest.
pub trait Levels: Sync {
    /// Number of levels.
    fn count(&self) -> usize;
    /// Nodes of level `l`.
    fn nodes(&self, l: usize) -> usize;
    /// `P_l` from level `l − 1` to level `l` (`l ≥ 1`).
    fn prolongation(&self, l: usize) -> Prolongation<'_>;
    /// The cells of level `l` (corner node indices), whose pairs of corners are the block
    /// pattern of its operator; `None` where a level's coupling is not given by cells (the
    /// Galerkin product then finds its pattern).
    fn cells(&self, l: usize) -> Option<&[[u32; 8]]>;
}

impl Levels for super::Hierarchy {
    fn count(&self) -> usize {
        self.levels.len()
    }
    fn nodes(&self, l: usize) -> usize {
        self.levels[l].keys.len()
    }
    fn prolongation(&self, l: usize) -> Prolongation<'_> {
        let lv = &self.levels[l];
        Prolongation { ptr: &lv.parent_ptr, idx: &lv.parent_idx, w: &lv.parent_w }
    }
    fn cells(&self, l: usize) -> Option<&[[u32; 8]]> {
        Some(&self.levels[l].cell_corners)
    }
}
