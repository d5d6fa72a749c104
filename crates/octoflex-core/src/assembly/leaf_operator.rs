//! Matrix-free `y = (a K + b M) x` on the DOF nodes of a [`Discretization`].
//!
//! The cells of one level are cubes of one side `h_l`, so they share the reference
//! matrices `K1` and `ρ h_l² M1` ([`MatrixFreeOperator`], one per level present): a
//! scaled leaf's `K_c = w_c K1`, `M_c = w_c ρ h_l² M1` with `w_c = fill_c h_l`. A leaf with
//! its own condensed matrices (a coarse leaf cut by the surface, see
//! [`coarse_material`](super::coarse_material)) is applied as a dense 24×24 product. The
//! kernels act on the corner nodes; with hanging corners the DOF vector is expanded first
//! (`x_c = E x`) and the result restricted (`y = Eᵀ y_c`), so the operator is
//! `Eᵀ (Σ_c K_c) E`, the assembled one's. The uniform level is one group that covers every
//! node and no hanging node: the fine kernel as it is.
//!
//! The corotational variants rotate every cell's block by its rotation, `R_c K_c R_cᵀ`,
//! `M` commuting with it (see [`MatrixFreeOperator::apply_rotated`]).

use super::coarse_material::{CondensedCell, LeafMatrices};
use super::matrix_free::{CellGroup, CellSubset, MatrixFreeKernel, MatrixFreeOperator, MatrixFreeParams};
use crate::discretization::Discretization;
use crate::fem::corotational::{rot, rot_t};
use crate::fem::Material;
use crate::geometry::lattice::corner_offset;
use std::sync::{Arc, Mutex};

/// A cell with its own (condensed) matrices.
#[derive(Debug, Clone)]
struct OwnCell {
    id: u32,
    corners: [u32; 8],
    matrices: Arc<CondensedCell>,
    cell_size: f64,
}

/// Matrix-free `a K + b M` (and its rotated forms) of a discretization's cells.
#[derive(Debug)]
pub struct LeafOperator {
    disc: Discretization,
    groups: Vec<MatrixFreeOperator>,
    own: Vec<OwnCell>,
    /// Whether the one group covers every node and no node hangs (the fine level).
    direct: bool,
    cells: usize,
    /// Corner-node work vectors (input, output).
    scratch: Mutex<(Vec<f64>, Vec<f64>)>,
    /// The own cells' `a K + b M` for the last coefficient pairs applied (see [`Combined`]).
    combined: Mutex<Vec<Arc<Combined>>>,
}

/// The own cells' `a K + b M`, one column-major 24×24 block per cell after another: a step
/// applies one coefficient pair many times (CG, smoother), and one dense matrix read per
/// cell instead of two halves the traffic of these cells, which dominate the operator's.
#[derive(Debug)]
struct Combined {
    key: (u64, u64),
    vals: Vec<f64>,
}

/// Coefficient pairs kept (the step's system and the elastic force's `(1, 0)`).
const COMBINED_KEPT: usize = 2;

impl Clone for LeafOperator {
    fn clone(&self) -> Self {
        Self { disc: self.disc.clone(), groups: self.groups.clone(), own: self.own.clone(), direct: self.direct, cells: self.cells, scratch: Mutex::new((Vec::new(), Vec::new())), combined: Mutex::new(Vec::new()) }
    }
}

impl LeafOperator {
    /// The operator of `disc` with one matrix pair per cell (`matrices[c]`, in the order of
    /// [`Discretization::cells`]; ignored on the uniform level, whose cells are the fine
    /// ones with their fill ratios). A scaled cell of material `m` uses `materials[m]`
    /// (one kernel per level and material); the uniform level has `materials[0]`.
    pub fn new(disc: &Discretization, materials: &[Material], matrices: &[LeafMatrices], params: &MatrixFreeParams) -> Self {
        let body = disc.body();
        let cells = disc.cells();
        let direct = disc.is_uniform();
        if direct {
            let op = MatrixFreeOperator::with_params(body, &materials[0], params);
            return Self { disc: disc.clone(), groups: vec![op], own: Vec::new(), direct, cells: cells.len(), scratch: Mutex::new((Vec::new(), Vec::new())), combined: Mutex::new(Vec::new()) };
        }
        assert_eq!(matrices.len(), cells.len(), "one matrix pair per cell");
        let groups_of = disc.groups();
        let mut groups = Vec::new();
        let mut own = Vec::new();
        for (level, range) in groups_of {
            let h = body.cell_size(level);
            // Per material: (keys, corners, ids, weights) of its scaled cells.
            type Cells = (Vec<u64>, Vec<[u32; 8]>, Vec<u32>, Vec<f64>);
            let mut per: Vec<Cells> = vec![Default::default(); materials.len()];
            for c in range {
                match &matrices[c] {
                    LeafMatrices::Scaled { k_scale, material, .. } => {
                        let p = &mut per[*material as usize];
                        p.0.push(disc.cell(c).key);
                        p.1.push(cells[c]);
                        p.2.push(c as u32);
                        p.3.push(*k_scale);
                    }
                    LeafMatrices::Own(m) => own.push(OwnCell { id: c as u32, corners: cells[c], matrices: m.clone(), cell_size: h }),
                }
            }
            for (material, (keys, corners, ids, weights)) in materials.iter().zip(&per) {
                if keys.is_empty() {
                    continue;
                }
                let group = CellGroup { level, keys, corners, ids: Some(ids), weights, node_keys: disc.corner_keys(), cell_size: h, covers_all_nodes: false };
                groups.push(MatrixFreeOperator::for_cells(&group, material, params));
            }
        }
        Self { disc: disc.clone(), groups, own, direct, cells: cells.len(), scratch: Mutex::new((Vec::new(), Vec::new())), combined: Mutex::new(Vec::new()) }
    }

    /// The fine kernel (uniform discretizations only: the local smoothing step uses it).
    pub fn fine(&self) -> Option<&MatrixFreeOperator> {
        self.direct.then(|| &self.groups[0])
    }

    /// Entry `(row, col)` of the material's unit-cube stiffness `K1`.
    pub fn unit_stiffness_entry(&self, row: usize, col: usize) -> f64 {
        self.groups.first().map_or(0.0, |g| g.unit_stiffness_entry(row, col))
    }

    /// Number of cells.
    pub fn cells(&self) -> usize {
        self.cells
    }

    /// The kernel the groups run.
    pub fn kernel(&self) -> MatrixFreeKernel {
        self.groups.first().map_or(MatrixFreeKernel::Portable, |g| g.kernel())
    }

    /// Bytes held (the kernels' layouts and the own cells' combined matrices; condensed
    /// matrices are shared with their cache).
    pub fn bytes(&self) -> usize {
        let combined: usize = self.combined.lock().unwrap_or_else(|e| e.into_inner()).iter().map(|c| 8 * c.vals.len()).sum();
        self.groups.iter().map(|g| g.bytes()).sum::<usize>() + self.own.len() * 48 + combined
    }

    /// The own cells' `a K + b M` (built at the first use of a pair, then kept).
    fn combined(&self, a: f64, b: f64) -> Arc<Combined> {
        use rayon::prelude::*;
        let key = (a.to_bits(), b.to_bits());
        let mut kept = self.combined.lock().unwrap_or_else(|e| e.into_inner());
        if let Some(i) = kept.iter().position(|c| c.key == key) {
            let c = kept.remove(i);
            kept.push(c.clone());
            return c;
        }
        let mut vals = vec![0.0; 576 * self.own.len()];
        vals.par_chunks_mut(576).zip(&self.own).with_min_len(64).for_each(|(out, cell)| {
            let (k, m) = (cell.matrices.k.as_slice(), cell.matrices.m.as_slice());
            for ((o, &kv), &mv) in out.iter_mut().zip(k).zip(m) {
                *o = a * kv + b * mv;
            }
        });
        let c = Arc::new(Combined { key, vals });
        if kept.len() >= COMBINED_KEPT {
            kept.remove(0);
        }
        kept.push(c.clone());
        c
    }

    /// Floating-point operations of one application (the kernels' model; dense cells
    /// `2·24·24` each).
    pub fn flops_per_apply(&self) -> f64 {
        self.groups.iter().map(|g| g.flops_per_apply()).sum::<f64>() + self.own.len() as f64 * 2.0 * 24.0 * 24.0
    }

    /// `y = (a K + b M) x` (DOF vectors).
    pub fn apply_combined(&self, a: f64, b: f64, x: &[f64], y: &mut [f64]) {
        self.apply(a, b, None, false, x, y)
    }

    /// `y = (a R K Rᵀ + b M) x` with one rotation per cell (row-major, indexed like
    /// [`Discretization::cells`]).
    pub fn apply_rotated(&self, a: f64, b: f64, rotations: &[[f64; 9]], x: &[f64], y: &mut [f64]) {
        self.apply(a, b, Some(rotations), false, x, y)
    }

    /// The corotational elastic force `Σ_c R_c K_c (R_cᵀ (X_c + u_c) − X_c)` at the DOF
    /// displacement `u` (see [`MatrixFreeOperator::corotational_force`]).
    pub fn corotational_force(&self, rotations: &[[f64; 9]], u: &[f64], f: &mut [f64]) {
        self.apply(1.0, 0.0, Some(rotations), true, u, f)
    }

    /// The cells touching flagged nodes (uniform discretizations only).
    pub fn subset_touching(&self, nodes: &[bool]) -> CellSubset {
        self.fine().expect("local smoothing runs on the uniform level").subset_touching(nodes)
    }

    /// [`MatrixFreeOperator::apply_rotated_subset`] (uniform discretizations only).
    pub fn apply_rotated_subset(&self, cells: &CellSubset, a: f64, b: f64, rotations: &[[f64; 9]], x: &[f64], y: &mut [f64]) {
        self.fine().expect("local smoothing runs on the uniform level").apply_rotated_subset(cells, a, b, rotations, x, y)
    }

    fn apply(&self, a: f64, b: f64, rotations: Option<&[[f64; 9]]>, rest: bool, x: &[f64], y: &mut [f64]) {
        if let Some(r) = rotations {
            assert_eq!(r.len(), self.cells, "one rotation per cell");
        }
        if self.direct {
            let g = &self.groups[0];
            return match (rotations, rest) {
                (None, _) => g.apply_combined(a, b, x, y),
                (Some(r), false) => g.apply_rotated(a, b, r, x, y),
                (Some(r), true) => g.corotational_force(r, x, y),
            };
        }
        let nc = 3 * self.disc.corner_nodes();
        let mut guard = self.scratch.lock().unwrap_or_else(|e| e.into_inner());
        let (xc, yc) = &mut *guard;
        xc.resize(nc, 0.0);
        yc.resize(nc, 0.0);
        self.disc.expand(x, xc);
        yc.iter_mut().for_each(|v| *v = 0.0);
        for g in &self.groups {
            match (rotations, rest) {
                (None, _) => g.apply_combined(a, b, xc, yc),
                (Some(r), false) => g.apply_rotated(a, b, r, xc, yc),
                (Some(r), true) => g.corotational_force(r, xc, yc),
            }
        }
        if !self.own.is_empty() {
            // Each dense cell's 24 results in parallel, then added in cell order (the same
            // sums with any number of threads).
            use rayon::prelude::*;
            let xs: &[f64] = xc;
            let combined = self.combined(a, b);
            let local: Vec<[f64; 24]> = self.own.par_iter().zip(combined.vals.par_chunks(576)).with_min_len(64).map(|(cell, c)| apply_own(cell, c, rotations.map(|r| &r[cell.id as usize]), rest, xs)).collect();
            for (cell, l) in self.own.iter().zip(&local) {
                for k in 0..8 {
                    let n = 3 * cell.corners[k] as usize;
                    for c in 0..3 {
                        yc[n + c] += l[3 * k + c];
                    }
                }
            }
        }
        self.disc.restrict(yc, y);
    }
}

/// `R C (Rᵀ x_c [+ (Rᵀ − I) X])` of one dense cell (its 24 corner values), `C = a K + b M`
/// its combined matrix (column-major).
fn apply_own(cell: &OwnCell, c: &[f64], rotation: Option<&[f64; 9]>, rest: bool, x: &[f64]) -> [f64; 24] {
    let mut xl = [0.0; 24];
    for k in 0..8 {
        let n = 3 * cell.corners[k] as usize;
        let mut v = [x[n], x[n + 1], x[n + 2]];
        if let Some(r) = rotation {
            v = rot_t(r, v);
            if rest {
                let o = corner_offset(k);
                let xk = [o[0] as f64 * cell.cell_size, o[1] as f64 * cell.cell_size, o[2] as f64 * cell.cell_size];
                let rx = rot_t(r, xk);
                for c in 0..3 {
                    v[c] += rx[c] - xk[c];
                }
            }
        }
        xl[3 * k..3 * k + 3].copy_from_slice(&v);
    }
    let mut y = dense24(c, &xl);
    if let Some(r) = rotation {
        for k in 0..8 {
            let v = rot(r, [y[3 * k], y[3 * k + 1], y[3 * k + 2]]);
            y[3 * k..3 * k + 3].copy_from_slice(&v);
        }
    }
    y
}

/// `C x` for a column-major 24×24 `C`, with AVX2 and FMA where the CPU has them (the
/// dense cells are most of an adaptive discretization's operator cost).
#[inline]
fn dense24(c: &[f64], x: &[f64; 24]) -> [f64; 24] {
    #[cfg(target_arch = "x86_64")]
    {
        if std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma") {
            // SAFETY: the features were just detected.
            return unsafe { dense24_avx2(c, x) };
        }
    }
    dense24_columns::<false>(c, x)
}

/// Column by column (contiguous columns): `y += x_j C[:, j]`, fused where `FMA`.
#[inline(always)]
fn dense24_columns<const FMA: bool>(c: &[f64], x: &[f64; 24]) -> [f64; 24] {
    let c = &c[..576];
    let mut y = [0.0; 24];
    for (j, &xj) in x.iter().enumerate() {
        let col = &c[24 * j..24 * j + 24];
        for i in 0..24 {
            y[i] = if FMA { xj.mul_add(col[i], y[i]) } else { y[i] + xj * col[i] };
        }
    }
    y
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn dense24_avx2(c: &[f64], x: &[f64; 24]) -> [f64; 24] {
    dense24_columns::<true>(c, x)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::assembly::coarse_material::{leaf_matrices, CoarseMaterial, CondensationCache};
    use crate::assembly::assemble_leaves;
    use crate::discretization::{Leaf, LeafSet};
    use crate::fem::hex8::ReferenceElement;
    use crate::geometry::lattice::unpack;
    use crate::body::{Body, BodyParams, FillSource};
    use crate::geometry::octree::RootCube;

    /// A partially filled box at Nmax 4 with leaves at levels 2, 3 and 4 (hanging nodes
    /// across two-level jumps, coarse leaves cut by the surface).
    fn mixed() -> Discretization {
        let p = BodyParams { max_level: 4, root: Some(RootCube { origin: [0.0; 3], size: 1.0 }), ..Default::default() };
        let body = Arc::new(Body::new(FillSource::Box { lo: [0.0, 0.03, 0.0], hi: [0.97, 0.6, 0.47] }, &p).unwrap());
        let mut leaves = Vec::new();
        for &key in &body.octree.levels[2].keys {
            let c = unpack(key);
            if c[0] >= 2 {
                leaves.push(Leaf { level: 2, key });
            } else if c[0] == 1 {
                for &k3 in &body.octree.levels[3].keys {
                    let d = unpack(k3);
                    if [d[0] / 2, d[1] / 2, d[2] / 2] == c {
                        leaves.push(Leaf { level: 3, key: k3 });
                    }
                }
            } else {
                for &k4 in &body.octree.levels[4].keys {
                    let d = unpack(k4);
                    if [d[0] / 4, d[1] / 4, d[2] / 4] == c {
                        leaves.push(Leaf { level: 4, key: k4 });
                    }
                }
            }
        }
        Discretization::adaptive(body, LeafSet::new(4, leaves))
    }

    /// The own cells' combined matrices are kept per coefficient pair: applying pairs in
    /// turn (more than are kept) gives the bits of a fresh operator for each.
    #[test]
    fn kept_combined_matrices_follow_the_coefficients() {
        let disc = mixed();
        let material = Material { poisson: 0.41, density: 1100.0, ..Default::default() };
        let m = matrices(&disc, &material, CoarseMaterial::Condensation);
        assert!(m.iter().any(|x| matches!(x, LeafMatrices::Own(_))));
        let params = MatrixFreeParams { sequential_below_cells: 8, ..Default::default() };
        let op = LeafOperator::new(&disc, std::slice::from_ref(&material), &m, &params);
        let n = 3 * disc.dof_nodes();
        let x: Vec<f64> = (0..n).map(|i| ((i as f64) * 0.91).cos()).collect();
        for &(a, b) in &[(0.7, 3.0), (1.0, 0.0), (0.2, 9.0), (0.7, 3.0), (1.0, 0.0), (0.7, 3.0)] {
            let fresh = LeafOperator::new(&disc, std::slice::from_ref(&material), &m, &params);
            let (mut y, mut want) = (vec![0.0; n], vec![0.0; n]);
            op.apply_combined(a, b, &x, &mut y);
            fresh.apply_combined(a, b, &x, &mut want);
            assert!(y.iter().zip(&want).all(|(p, q)| p.to_bits() == q.to_bits()), "({a}, {b})");
        }
        assert!(op.bytes() > fresh_bytes(&disc, &material, &m, &params), "the kept matrices are counted");
    }

    fn fresh_bytes(disc: &Discretization, material: &Material, m: &[LeafMatrices], params: &MatrixFreeParams) -> usize {
        LeafOperator::new(disc, std::slice::from_ref(material), m, params).bytes()
    }

    fn matrices(disc: &Discretization, material: &Material, mode: CoarseMaterial) -> Vec<LeafMatrices> {
        let body = disc.body();
        let (lambda, mu) = material.lame();
        let re = ReferenceElement::new(lambda, mu);
        let cache = CondensationCache::default();
        (0..disc.cells().len())
            .map(|c| {
                let l = disc.cell(c);
                leaf_matrices(&body.octree, &re, material.density, 0, body.root.size, l.level, l.key, mode, &cache)
            })
            .collect()
    }

    /// The matrix-free operator on mixed leaves equals the assembled `Eᵀ (Σ K_c) E` and
    /// `Eᵀ (Σ M_c) E`, with scaled and condensed coarse leaves, with every kernel.
    #[test]
    fn equals_the_assembled_leaf_operator() {
        let disc = mixed();
        assert!(disc.has_hanging_nodes());
        assert!(disc.groups().len() == 3);
        let material = Material { poisson: 0.41, density: 1100.0, ..Default::default() };
        let (lambda, mu) = material.lame();
        let re = ReferenceElement::new(lambda, mu);
        for mode in [CoarseMaterial::FillRatio, CoarseMaterial::Condensation] {
            let m = matrices(&disc, &material, mode);
            let own = m.iter().filter(|x| matches!(x, LeafMatrices::Own(_))).count();
            assert_eq!(own > 0, mode == CoarseMaterial::Condensation);
            let (k, mm, _) = assemble_leaves(disc.mesh().unwrap(), &m, std::slice::from_ref(&re));
            let n = 3 * disc.dof_nodes();
            let x: Vec<f64> = (0..n).map(|i| ((i as f64) * 0.37).sin()).collect();
            let (a, b) = (0.7, 3.0);
            let mut want = vec![0.0; n];
            k.apply_combined(&[(a, &k.vals), (b, &mm)], &x, &mut want);
            for kernel in [MatrixFreeKernel::Portable, MatrixFreeKernel::Avx2, MatrixFreeKernel::Avx512].into_iter().filter(|k| k.is_supported()) {
                let op = LeafOperator::new(&disc, std::slice::from_ref(&material), &m, &MatrixFreeParams { kernel: Some(kernel), sequential_below_cells: 8, ..Default::default() });
                let mut y = vec![f64::NAN; n];
                op.apply_combined(a, b, &x, &mut y);
                let scale = want.iter().fold(0.0f64, |s, v| s.max(v.abs()));
                let err = y.iter().zip(&want).fold(0.0f64, |s, (p, q)| s.max((p - q).abs()));
                assert!(err <= 1e-12 * scale, "{mode:?} {kernel:?}: {err:e} of {scale:e}");
                // Identity rotations give the unrotated operator; a rigid rotation of the
                // whole field rotates the force (`R K Rᵀ (R x) = R K x`).
                let eye = vec![[1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]; disc.cells().len()];
                let mut yr = vec![f64::NAN; n];
                op.apply_rotated(a, b, &eye, &x, &mut yr);
                let err = yr.iter().zip(&want).fold(0.0f64, |s, (p, q)| s.max((p - q).abs()));
                assert!(err <= 1e-12 * scale, "{mode:?} {kernel:?} rotated: {err:e}");
                let q = crate::fem::corotational::to_rows(&nalgebra::Rotation3::from_euler_angles(0.3, -0.7, 1.1).into_inner());
                let qs = vec![q; disc.cells().len()];
                let xq: Vec<f64> = x.chunks(3).flat_map(|v| rot(&q, [v[0], v[1], v[2]])).collect();
                op.apply_rotated(a, b, &qs, &xq, &mut yr);
                let wq: Vec<f64> = want.chunks(3).flat_map(|v| rot(&q, [v[0], v[1], v[2]])).collect();
                let err = yr.iter().zip(&wq).fold(0.0f64, |s, (p, q)| s.max((p - q).abs()));
                assert!(err <= 1e-12 * scale, "{mode:?} {kernel:?} rigidly rotated: {err:e}");
                // The corotational force of a rigid rotation of the rest shape is zero.
                let u: Vec<f64> = (0..disc.dof_nodes())
                    .flat_map(|i| {
                        let p = disc.dof_position(i);
                        let r = rot(&q, p);
                        [r[0] - p[0], r[1] - p[1], r[2] - p[2]]
                    })
                    .collect();
                let mut f = vec![f64::NAN; n];
                op.corotational_force(&qs, &u, &mut f);
                let fmax = f.iter().fold(0.0f64, |s, v| s.max(v.abs()));
                assert!(fmax <= 1e-9 * scale, "{mode:?} {kernel:?}: rigid rotation force {fmax:e}");
            }
        }
    }
}
