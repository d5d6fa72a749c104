//! The multigrid levels of an adaptive leaf set.
//!
//! Level `K` is the leaf set itself; level `k − 1` clamps every leaf finer than
//! `cap_k − 1` to its ancestor there, so the spaces are nested and the prolongation
//! `P_k` (evaluate the level-`(k−1)` field at the free nodes of level `k`, hanging
//! constraints included) is exact. The V-cycle is the uniform one
//! ([`crate::solver::multigrid::Multigrid`]): only these transfers differ.

use super::mesh::AdaptiveMesh;
use crate::hierarchy::{Levels, Prolongation};
use rayon::prelude::*;

/// Scalar-weight prolongation rows (fine free node → coarse free nodes), CSR.
#[derive(Debug, Clone, Default)]
struct Rows {
    ptr: Vec<u32>,
    idx: Vec<u32>,
    w: Vec<f64>,
}

impl Rows {
    fn between(fine: &AdaptiveMesh, coarse: &AdaptiveMesh) -> Self {
        let rows: Vec<Vec<(u32, f64)>> = (0..fine.free_count())
            .into_par_iter()
            .map(|i| coarse.expansion_at_lattice_point(fine.free_node_coords(i)).expect("nested leaf sets: every fine node lies in a coarse leaf"))
            .collect();
        let mut out = Rows { ptr: vec![0], ..Default::default() };
        for r in rows {
            for (j, x) in r {
                if x != 0.0 {
                    out.idx.push(j);
                    out.w.push(x);
                }
            }
            out.ptr.push(out.idx.len() as u32);
        }
        out
    }
}

/// The nested free-DOF spaces of successively clamped leaf sets, coarse first.
#[derive(Debug, Clone)]
pub struct AdaptiveLevels {
    nodes: Vec<usize>,
    /// `rows[k]` maps level `k − 1` to level `k` (`rows[0]` is empty).
    rows: Vec<Rows>,
}

impl AdaptiveLevels {
    /// The levels of `mesh`: coarse levels clamp its leaves to successively coarser caps
    /// until a level has at most `coarse_max_dofs` DOFs (or the cap reaches level 1).
    /// Clamping only the finest leaves of an adaptive set removes few DOFs, so a cap is
    /// skipped while a level keeps more than 40 % of the DOFs above it (each level costs
    /// smoothing).
    pub fn build(mesh: &AdaptiveMesh, coarse_max_dofs: usize) -> Self {
        let mut coarse: Vec<AdaptiveMesh> = Vec::new();
        let mut cap = mesh.leaves.finest_level();
        while cap > 1 && 3 * coarse.last().unwrap_or(mesh).free_count() > coarse_max_dofs {
            let above = coarse.last().unwrap_or(mesh).free_count();
            let mut next = AdaptiveMesh::new(mesh.leaves.clamped(cap - 1));
            cap -= 1;
            while cap > 1 && next.free_count() as f64 > 0.4 * above as f64 && 3 * next.free_count() > coarse_max_dofs {
                cap -= 1;
                next = AdaptiveMesh::new(mesh.leaves.clamped(cap));
            }
            coarse.push(next);
        }
        coarse.reverse();
        let mut meshes: Vec<&AdaptiveMesh> = coarse.iter().collect();
        meshes.push(mesh);
        Self::new(&meshes)
    }

    /// `meshes` run coarse to fine; the last is the leaf set solved on.
    pub fn new(meshes: &[&AdaptiveMesh]) -> Self {
        let mut rows = vec![Rows::default()];
        rows.extend((1..meshes.len()).map(|k| Rows::between(meshes[k], meshes[k - 1])));
        Self { nodes: meshes.iter().map(|m| m.free_count()).collect(), rows }
    }

    pub fn bytes(&self) -> usize {
        self.rows.iter().map(|p| 12 * p.idx.len() + 4 * p.ptr.len()).sum()
    }
}

impl Levels for AdaptiveLevels {
    fn count(&self) -> usize {
        self.nodes.len()
    }
    fn nodes(&self, l: usize) -> usize {
        self.nodes[l]
    }
    fn prolongation(&self, l: usize) -> Prolongation<'_> {
        let r = &self.rows[l];
        Prolongation { ptr: &r.ptr, idx: &r.idx, w: &r.w }
    }
    fn cells(&self, _l: usize) -> Option<&[[u32; 8]]> {
        // (Leaf corners may hang: the coupling of free nodes comes from the product.)
        None
    }
}
