//! The mesh of a leaf set: corner nodes, hanging nodes and the free DOFs.
//!
//! Nodes are the corners of the leaves (fine-lattice keys). A node `v` is *hanging* when
//! it lies in the closure of a coarser leaf `C` without being one of `C`'s corners (on an
//! edge or a face of `C`): conformity requires `u(v) = Σ_A N_A(v) u_A` over `C`'s corners
//! (the coarsest such `C` is used; every other leaf containing `v` agrees, being finer).
//! A parent `A` can itself hang, on a leaf coarser than `C`; processing hanging nodes by
//! the level of their constraining leaf, coarse first, resolves chains of any length,
//! so no 2:1 balance is needed. Each node then has an *expansion* `u(v) = Σ_i w_vi x_i`
//! over the free DOFs `x` (a leaf's element matrix `E` then assembles as
//! `A_ij += Σ_ab w_ai E_ab w_bj`, see [`crate::assembly`]).

use super::leaves::{Leaf, LeafSet};
use crate::geometry::lattice::{pack, unpack};
use rayon::prelude::*;

/// A DOF combination `Σ w x_i` (free node index, weight).
pub type Expansion = Vec<(u32, f64)>;

/// Nodes, hanging constraints and free DOFs of a leaf set.
#[derive(Debug, Clone)]
pub struct AdaptiveMesh {
    pub leaves: LeafSet,
    /// Fine-lattice keys of every leaf corner, sorted.
    pub node_keys: Vec<u64>,
    /// Corner node indices of each leaf.
    pub leaf_corners: Vec<[u32; 8]>,
    /// Free index of each node, or `u32::MAX` for a hanging node.
    pub node_free: Vec<u32>,
    /// Node index of each free DOF (3 components each), in key order.
    pub free_nodes: Vec<u32>,
    /// Expansion of every node over the free DOFs (CSR).
    exp_ptr: Vec<u32>,
    exp_idx: Vec<u32>,
    exp_w: Vec<f64>,
}

impl AdaptiveMesh {
    pub fn new(leaves: LeafSet) -> Self {
        let nmax = leaves.max_level;
        let mut node_keys: Vec<u64> = leaves.leaves.iter().flat_map(|l| leaves.corner_keys(*l)).collect();
        node_keys.par_sort_unstable();
        node_keys.dedup();
        let find = |k: u64| node_keys.binary_search(&k).expect("corner is a node") as u32;
        let leaf_corners: Vec<[u32; 8]> = leaves.leaves.par_iter().map(|l| leaves.corner_keys(*l).map(find)).collect();
        let (lo, hi) = (leaves.coarsest_level(), leaves.finest_level());
        // Hanging constraint of each node: (constraining level, parents, weights).
        let constraints: Vec<Option<(u32, Vec<(u32, f64)>)>> = node_keys
            .par_iter()
            .map(|&k| {
                let n = unpack(k);
                for level in lo..hi {
                    let step = 1u32 << (nmax - level);
                    if n.iter().all(|&x| x % step == 0) {
                        continue; // a lattice point of this level is a corner of its leaves
                    }
                    if let Some((leaf, t)) = containing_leaf(&leaves, level, n) {
                        let corners = leaves.corner_keys(leaves.leaves[leaf]);
                        let w = crate::geometry::lattice::trilinear_weights(t);
                        let parents = (0..8).filter(|&a| w[a] != 0.0).map(|a| (find(corners[a]), w[a])).collect();
                        return Some((level, parents));
                    }
                }
                None
            })
            .collect();
        let mut node_free = vec![u32::MAX; node_keys.len()];
        let mut free_nodes = Vec::new();
        for (v, c) in constraints.iter().enumerate() {
            if c.is_none() {
                node_free[v] = free_nodes.len() as u32;
                free_nodes.push(v as u32);
            }
        }
        // Expansions: free nodes are themselves; hanging ones resolved coarse level first.
        let mut exps: Vec<Expansion> = node_free.iter().map(|&f| if f == u32::MAX { Vec::new() } else { vec![(f, 1.0)] }).collect();
        let mut order: Vec<(u32, u32)> = constraints.iter().enumerate().filter_map(|(v, c)| c.as_ref().map(|c| (c.0, v as u32))).collect();
        order.sort_unstable();
        for &(_, v) in &order {
            let (_, parents) = constraints[v as usize].as_ref().expect("hanging");
            let mut e: Expansion = Vec::new();
            for &(p, w) in parents {
                debug_assert!(!exps[p as usize].is_empty(), "parent resolved first");
                e.extend(exps[p as usize].iter().map(|&(i, wi)| (i, w * wi)));
            }
            exps[v as usize] = merge(e);
        }
        let mut exp_ptr = Vec::with_capacity(exps.len() + 1);
        let (mut exp_idx, mut exp_w) = (Vec::new(), Vec::new());
        exp_ptr.push(0);
        for e in &exps {
            for &(i, w) in e {
                exp_idx.push(i);
                exp_w.push(w);
            }
            exp_ptr.push(exp_idx.len() as u32);
        }
        Self { leaves, node_keys, leaf_corners, node_free, free_nodes, exp_ptr, exp_idx, exp_w }
    }

    pub fn max_level(&self) -> u32 {
        self.leaves.max_level
    }

    /// Number of free nodes (DOFs / 3).
    pub fn free_count(&self) -> usize {
        self.free_nodes.len()
    }

    /// Bytes held (keys, corners, maps and expansions; the leaf lookup not counted).
    pub fn bytes(&self) -> usize {
        8 * self.node_keys.len() + 32 * self.leaf_corners.len() + 4 * (self.node_free.len() + self.free_nodes.len() + self.exp_ptr.len() + self.exp_idx.len()) + 8 * self.exp_w.len()
    }

    /// Number of hanging nodes.
    pub fn hanging_count(&self) -> usize {
        self.node_keys.len() - self.free_nodes.len()
    }

    /// Expansion of node `v`.
    pub fn expansion(&self, v: usize) -> impl Iterator<Item = (u32, f64)> + '_ {
        let (a, b) = (self.exp_ptr[v] as usize, self.exp_ptr[v + 1] as usize);
        self.exp_idx[a..b].iter().copied().zip(self.exp_w[a..b].iter().copied())
    }

    /// Node index of a fine-lattice key.
    pub fn node_of_key(&self, key: u64) -> Option<usize> {
        self.node_keys.binary_search(&key).ok()
    }

    /// Expansion of the point at fine-lattice coordinates `n` (integers) of a leaf's
    /// closure: searches the leaves containing it.
    pub fn expansion_at_lattice_point(&self, n: [u32; 3]) -> Option<Expansion> {
        for level in self.leaves.coarsest_level()..=self.leaves.finest_level() {
            if let Some((leaf, t)) = containing_leaf(&self.leaves, level, n) {
                return Some(self.expansion_in_leaf(leaf, t));
            }
        }
        None
    }

    /// As [`expansion_at_lattice_point`](Self::expansion_at_lattice_point), extrapolating
    /// from a leaf next to the point when no leaf's closure contains it (a corner of a
    /// merged cell that no active child touches): affine fields stay exact.
    pub fn expansion_at_or_near(&self, n: [u32; 3]) -> Expansion {
        if let Some(e) = self.expansion_at_lattice_point(n) {
            return e;
        }
        let nmax = self.max_level();
        for level in (self.leaves.coarsest_level()..=self.leaves.finest_level()).rev() {
            let step = 1i64 << (nmax - level);
            let base: [i64; 3] = std::array::from_fn(|x| n[x] as i64 / step);
            let mut best: Option<(i64, usize, [i64; 3])> = None;
            for dz in -1..=1i64 {
                for dy in -1..=1i64 {
                    for dx in -1..=1i64 {
                        let c = [base[0] + dx, base[1] + dy, base[2] + dz];
                        if c.iter().any(|&x| x < 0 || x >= 1 << level) {
                            continue;
                        }
                        if let Some(i) = self.leaves.find(level, pack(c[0] as u32, c[1] as u32, c[2] as u32)) {
                            let d = dx.abs() + dy.abs() + dz.abs();
                            if best.map_or(true, |b| d < b.0) {
                                best = Some((d, i, c));
                            }
                        }
                    }
                }
            }
            if let Some((_, i, c)) = best {
                let t: [f64; 3] = std::array::from_fn(|x| (n[x] as f64 - (c[x] * step) as f64) / step as f64);
                let w = extrapolation_weights(t);
                let mut e = Vec::new();
                for a in 0..8 {
                    e.extend(self.expansion(self.leaf_corners[i][a] as usize).map(|(j, wj)| (j, w[a] * wj)));
                }
                return merge(e);
            }
        }
        Vec::new()
    }

    /// Expansion of the point with local coordinates `t ∈ [0,1]³` in leaf `leaf`.
    pub fn expansion_in_leaf(&self, leaf: usize, t: [f64; 3]) -> Expansion {
        let w = crate::geometry::lattice::trilinear_weights(t);
        let mut e = Vec::with_capacity(8);
        for a in 0..8 {
            if w[a] != 0.0 {
                e.extend(self.expansion(self.leaf_corners[leaf][a] as usize).map(|(i, wi)| (i, w[a] * wi)));
            }
        }
        merge(e)
    }

    /// Expansion of a point inside fine cell `fine_key` with fine-cell local coordinates `t`.
    pub fn expansion_in_fine_cell(&self, fine_key: u64, t: [f64; 3]) -> Option<Expansion> {
        let leaf = self.leaves.leaf_of_fine_cell(fine_key)?;
        let l = self.leaves.leaves[leaf];
        let s = self.max_level() - l.level;
        let c = unpack(fine_key);
        let lc = unpack(l.key);
        let scale = (1u64 << s) as f64;
        let local: [f64; 3] = std::array::from_fn(|x| ((c[x] - (lc[x] << s)) as f64 + t[x]) / scale);
        Some(self.expansion_in_leaf(leaf, local))
    }

    /// All-node values `u_v = Σ w x_i` from free values (3 per node).
    pub fn expand(&self, free: &[f64], nodes: &mut [f64]) {
        nodes.par_chunks_mut(3).enumerate().with_min_len(512).for_each(|(v, y)| {
            let mut s = [0.0; 3];
            for (i, w) in self.expansion(v) {
                for c in 0..3 {
                    s[c] += w * free[3 * i as usize + c];
                }
            }
            y.copy_from_slice(&s);
        });
    }

    /// Fine-lattice coordinates of free node `i`.
    pub fn free_node_coords(&self, i: usize) -> [u32; 3] {
        unpack(self.node_keys[self.free_nodes[i] as usize])
    }

    /// Rest position of free node `i` for a root cube.
    pub fn free_node_position(&self, i: usize, origin: [f64; 3], fine_h: f64) -> [f64; 3] {
        let c = self.free_node_coords(i);
        std::array::from_fn(|x| origin[x] + c[x] as f64 * fine_h)
    }

    /// The leaf record of index `i`.
    pub fn leaf(&self, i: usize) -> Leaf {
        self.leaves.leaves[i]
    }
}

/// A leaf of `level` whose closure contains the fine-lattice point `n`, and the point's
/// local coordinates in it.
fn containing_leaf(leaves: &LeafSet, level: u32, n: [u32; 3]) -> Option<(usize, [f64; 3])> {
    let nmax = leaves.max_level;
    let step = 1u32 << (nmax - level);
    let cells = 1u32 << level;
    let mut cand: [[u32; 2]; 3] = [[0; 2]; 3];
    let mut count = [0usize; 3];
    for x in 0..3 {
        let q = n[x] / step;
        if n[x] % step == 0 {
            if q > 0 {
                cand[x][count[x]] = q - 1;
                count[x] += 1;
            }
            if q < cells {
                cand[x][count[x]] = q;
                count[x] += 1;
            }
        } else {
            cand[x][0] = q;
            count[x] = 1;
        }
    }
    for &cz in &cand[2][..count[2]] {
        for &cy in &cand[1][..count[1]] {
            for &cx in &cand[0][..count[0]] {
                if let Some(i) = leaves.find(level, pack(cx, cy, cz)) {
                    let c = [cx, cy, cz];
                    let t = std::array::from_fn(|x| (n[x] as f64 - (c[x] * step) as f64) / step as f64);
                    return Some((i, t));
                }
            }
        }
    }
    None
}

/// Trilinear weights at local coordinates `t` (any real values: extrapolation outside [0,1]³).
fn extrapolation_weights(t: [f64; 3]) -> [f64; 8] {
    std::array::from_fn(|a| {
        let o = crate::geometry::lattice::corner_offset(a);
        (0..3).map(|x| if o[x] == 1 { t[x] } else { 1.0 - t[x] }).product()
    })
}

/// Sorts by DOF and sums duplicates.
fn merge(mut e: Expansion) -> Expansion {
    e.sort_unstable_by_key(|x| x.0);
    let mut out: Expansion = Vec::with_capacity(e.len());
    for (i, w) in e {
        match out.last_mut() {
            Some(last) if last.0 == i => last.1 += w,
            _ => out.push((i, w)),
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::body::{Body, BodyParams, FillSource};
    use crate::geometry::octree::RootCube;

    fn cube(level: u32) -> Body {
        let p = BodyParams { max_level: level, root: Some(RootCube { origin: [0.0; 3], size: 1.0 }), ..Default::default() };
        Body::new(FillSource::Box { lo: [0.0; 3], hi: [1.0; 3] }, &p).unwrap()
    }

    /// Leaves at level 1 except one corner refined to level 3 (two-level jump): hanging
    /// nodes interpolate an affine field exactly, and the expansion weights sum to 1.
    #[test]
    fn hanging_nodes_reproduce_affine_fields() {
        let body = cube(3);
        let mut leaves: Vec<Leaf> = body.octree.levels[1].keys.iter().skip(1).map(|&key| Leaf { level: 1, key }).collect();
        leaves.extend(body.octree.levels[3].keys.iter().filter(|&&k| unpack(k).iter().all(|&x| x < 4)).map(|&key| Leaf { level: 3, key }));
        let mesh = AdaptiveMesh::new(LeafSet::new(3, leaves));
        assert!(mesh.hanging_count() > 0);
        let f = |c: [u32; 3]| -> [f64; 3] { [0.3 * c[0] as f64 - 0.2 * c[2] as f64 + 1.0, 0.1 * c[1] as f64, 0.7 * c[0] as f64 + 0.5 * c[1] as f64 - 0.4 * c[2] as f64] };
        let free: Vec<f64> = (0..mesh.free_count()).flat_map(|i| f(mesh.free_node_coords(i))).collect();
        let mut all = vec![0.0; 3 * mesh.node_keys.len()];
        mesh.expand(&free, &mut all);
        for (v, &k) in mesh.node_keys.iter().enumerate() {
            let e = f(unpack(k));
            for c in 0..3 {
                assert!((all[3 * v + c] - e[c]).abs() < 1e-12, "node {v}");
            }
            let s: f64 = mesh.expansion(v).map(|e| e.1).sum();
            assert!((s - 1.0).abs() < 1e-14);
        }
    }
}
