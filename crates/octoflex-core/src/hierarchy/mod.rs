//! The lattice hierarchy: vertices of active cells at every level, the trilinear
//! prolongation between consecutive levels, and the paper's hierarchical basis.
//!
//! `V_l` is the set of corners of active level-`l` cells. A vertex of `V_l` either also
//! lies on the level-`(l−1)` lattice (then it is a corner of the active parent, and its
//! value is copied) or is *new* at level `l` (an edge midpoint, face centre or cell centre
//! of its parent, interpolated from 2, 4 or 8 parent corners with weights 1/2, 1/4, 1/8).
//! This prolongation `P_l : V_{l−1} → V_l` is what a multigrid walks.
//!
//! **Hierarchical basis.** One coefficient `d_v ∈ R³` per vertex new at its level (all 8
//! root corners at level 0). Fine nodal values are `S d`, computed level by level:
//! `u_l = P_l u_{l−1} + d_l` ("positions stored relative to the parents"), O(N), no matrix.
//! Its transpose runs the levels backwards: `g_{l−1} = P_lᵀ g_l`, reading `d_l = g_l` on the
//! new vertices.

mod levels;

pub use levels::{Levels, Prolongation};

use crate::geometry::lattice::{corner_offset, pack, unpack, vertex_level};
use crate::geometry::octree::Octree;

/// Vertices of one level and the prolongation from the level above (coarser).
#[derive(Debug, Clone, Default)]
pub struct LevelVertices {
    /// Fine-lattice keys of the corners of active cells of this level, sorted.
    pub keys: Vec<u64>,
    /// Corner vertex indices of each active cell (same order as the octree level).
    pub cell_corners: Vec<[u32; 8]>,
    /// Prolongation rows (CSR): vertex `v` = Σ w · parent, parents in the coarser level.
    pub parent_ptr: Vec<u32>,
    pub parent_idx: Vec<u32>,
    pub parent_w: Vec<f64>,
    /// Position of each vertex's coefficient among this level's new vertices, or `u32::MAX`.
    pub coef_of: Vec<u32>,
    /// Indices of the vertices new at this level, in coefficient order.
    pub new_vertices: Vec<u32>,
    /// Index of this level's first coefficient in the global coefficient vector.
    pub coef_offset: usize,
}

impl LevelVertices {
    pub fn find(&self, key: u64) -> Option<usize> {
        self.keys.binary_search(&key).ok()
    }
}

/// All levels of the lattice hierarchy.
#[derive(Debug, Clone)]
pub struct Hierarchy {
    pub max_level: u32,
    pub levels: Vec<LevelVertices>,
    /// Number of hierarchical coefficients (3-vectors).
    pub n_coefficients: usize,
}

impl Hierarchy {
    pub fn new(octree: &Octree) -> Self {
        let nmax = octree.max_level;
        let mut levels: Vec<LevelVertices> = Vec::with_capacity(nmax as usize + 1);
        let mut offset = 0;
        for l in 0..=nmax {
            let shift = nmax - l;
            let cells = &octree.levels[l as usize].keys;
            let mut keys: Vec<u64> = Vec::with_capacity(cells.len() * 2 + 8);
            for &ck in cells {
                let c = unpack(ck);
                for a in 0..8 {
                    let o = corner_offset(a);
                    keys.push(pack((c[0] + o[0]) << shift, (c[1] + o[1]) << shift, (c[2] + o[2]) << shift));
                }
            }
            keys.sort_unstable();
            keys.dedup();
            let find = |k: u64| keys.binary_search(&k).expect("cell corner is a level vertex") as u32;
            let cell_corners: Vec<[u32; 8]> = cells
                .iter()
                .map(|&ck| {
                    let c = unpack(ck);
                    let mut out = [0u32; 8];
                    for (a, o) in out.iter_mut().enumerate() {
                        let d = corner_offset(a);
                        *o = find(pack((c[0] + d[0]) << shift, (c[1] + d[1]) << shift, (c[2] + d[2]) << shift));
                    }
                    out
                })
                .collect();
            let mut lv = LevelVertices { cell_corners, coef_offset: offset, ..Default::default() };
            lv.coef_of = vec![u32::MAX; keys.len()];
            for (i, &k) in keys.iter().enumerate() {
                if vertex_level(unpack(k), nmax) == l {
                    lv.coef_of[i] = lv.new_vertices.len() as u32;
                    lv.new_vertices.push(i as u32);
                }
            }
            if l > 0 {
                let coarse = &levels[l as usize - 1];
                let step = 1u32 << shift;
                lv.parent_ptr.push(0);
                for &k in &keys {
                    let c = unpack(k);
                    // Per axis: one parent coordinate (weight 1) or two (weights 1/2).
                    let axis: Vec<Vec<(u32, f64)>> = c
                        .iter()
                        .map(|&x| if (x / step) % 2 == 0 { vec![(x, 1.0)] } else { vec![(x - step, 0.5), (x + step, 0.5)] })
                        .collect();
                    for &(z, wz) in &axis[2] {
                        for &(y, wy) in &axis[1] {
                            for &(x, wx) in &axis[0] {
                                let p = coarse.find(pack(x, y, z)).expect("parent vertex exists in the coarser level");
                                lv.parent_idx.push(p as u32);
                                lv.parent_w.push(wx * wy * wz);
                            }
                        }
                    }
                    lv.parent_ptr.push(lv.parent_idx.len() as u32);
                }
            }
            offset += lv.new_vertices.len();
            lv.keys = keys;
            levels.push(lv);
        }
        Self { max_level: nmax, levels, n_coefficients: offset }
    }

    /// The finest level (its vertices are the nodal DOFs).
    pub fn fine(&self) -> &LevelVertices {
        &self.levels[self.max_level as usize]
    }

    /// Global coefficient index of every fine node (each fine node is new at its own level
    /// and a corner of an active cell there, so it owns exactly one coefficient).
    pub fn fine_node_coefficients(&self) -> Vec<u32> {
        let nmax = self.max_level;
        self.fine()
            .keys
            .iter()
            .map(|&k| {
                let l = vertex_level(unpack(k), nmax) as usize;
                let lv = &self.levels[l];
                let i = lv.find(k).expect("fine node exists at its own level");
                (lv.coef_offset + lv.coef_of[i] as usize) as u32
            })
            .collect()
    }

    /// Fine-lattice key of every coefficient, in coefficient order.
    pub fn coefficient_keys(&self) -> Vec<u64> {
        let mut out = Vec::with_capacity(self.n_coefficients);
        for lv in &self.levels {
            out.extend(lv.new_vertices.iter().map(|&i| lv.keys[i as usize]));
        }
        out
    }

    /// Work buffers for [`apply_s`](Self::apply_s) and [`apply_st`](Self::apply_st).
    pub fn scratch(&self) -> Vec<Vec<f64>> {
        self.levels.iter().map(|lv| vec![0.0; 3 * lv.keys.len()]).collect()
    }

    /// Fine nodal values `u = S d` from coefficients `d` (both 3 per vertex).
    pub fn apply_s(&self, coef: &[f64], fine: &mut [f64], scratch: &mut [Vec<f64>]) {
        for (l, lv) in self.levels.iter().enumerate() {
            let (done, rest) = scratch.split_at_mut(l);
            let cur = &mut rest[0];
            if l == 0 {
                cur.iter_mut().for_each(|x| *x = 0.0);
            } else {
                let prev = &done[l - 1];
                for v in 0..lv.keys.len() {
                    let (a, b) = (lv.parent_ptr[v] as usize, lv.parent_ptr[v + 1] as usize);
                    let mut s = [0.0; 3];
                    for e in a..b {
                        let p = 3 * lv.parent_idx[e] as usize;
                        let w = lv.parent_w[e];
                        s[0] += w * prev[p];
                        s[1] += w * prev[p + 1];
                        s[2] += w * prev[p + 2];
                    }
                    cur[3 * v..3 * v + 3].copy_from_slice(&s);
                }
            }
            for (j, &v) in lv.new_vertices.iter().enumerate() {
                let c = 3 * (lv.coef_offset + j);
                for d in 0..3 {
                    cur[3 * v as usize + d] += coef[c + d];
                }
            }
        }
        fine.copy_from_slice(scratch.last().expect("at least one level"));
    }

    /// Coefficient-space vector `d = Sᵀ g` from fine nodal values `g`.
    pub fn apply_st(&self, fine: &[f64], coef: &mut [f64], scratch: &mut [Vec<f64>]) {
        let nl = self.levels.len();
        scratch[nl - 1].copy_from_slice(fine);
        for l in (0..nl).rev() {
            let lv = &self.levels[l];
            {
                let cur = &scratch[l];
                for (j, &v) in lv.new_vertices.iter().enumerate() {
                    let c = 3 * (lv.coef_offset + j);
                    coef[c..c + 3].copy_from_slice(&cur[3 * v as usize..3 * v as usize + 3]);
                }
            }
            if l > 0 {
                let (done, rest) = scratch.split_at_mut(l);
                let prev = &mut done[l - 1];
                let cur = &rest[0];
                prev.iter_mut().for_each(|x| *x = 0.0);
                for v in 0..lv.keys.len() {
                    let (a, b) = (lv.parent_ptr[v] as usize, lv.parent_ptr[v + 1] as usize);
                    for e in a..b {
                        let p = 3 * lv.parent_idx[e] as usize;
                        let w = lv.parent_w[e];
                        prev[p] += w * cur[3 * v];
                        prev[p + 1] += w * cur[3 * v + 1];
                        prev[p + 2] += w * cur[3 * v + 2];
                    }
                }
            }
        }
    }
}
