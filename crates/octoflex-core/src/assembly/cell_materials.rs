//! Several materials in one body: a material per label of a body made from a label image
//! ([`Body::labels`]), the default material for the other labels.
//!
//! A fine cell `c` of side `h` holding the labels `l` with the fill fractions `f_{c,l}` gets
//! the fill-weighted mix of their elements (the paper's fill ratio, generalised),
//!
//! ```text
//! K_c = Σ_l f_{c,l} h K1(λ_l, μ_l) = h K1(Σ_l f_{c,l} λ_l, Σ_l f_{c,l} μ_l),
//! M_c = Σ_l f_{c,l} ρ_l h³ M1,
//! ```
//!
//! the second form because the isotropic unit stiffness is linear in `(λ, μ)`; the stable
//! Neo-Hookean energy density is linear in them too, so the mix of a nonlinear cell is one
//! element with the fill-weighted Lamé parameters. A cell whose labels all have one
//! material is that material's scaled element (`fill h K1`, a matrix-free kernel per
//! material); a cell of several materials has its own dense matrices. Coarse cells: the
//! mean of their fine cells' fills per material (fill-ratio mode), or the condensation
//! `Pᵀ (Σ_f K_f) P` of their fine cells' own mixes.
//!
//! The Rayleigh damping and the law are the body's (the default material's).

use super::coarse_material::{condense, condensed_cell, leaf_matrices, Child, CoarseMaterial, CondensationCache, CondensedCell, LeafMatrices, FULL};
use crate::fem::hex8::{unit_mass, unit_stiffness, ElementMatrix, ReferenceElement};
use crate::fem::Material;
use crate::geometry::lattice::{corner_offset, pack, unpack};
use crate::body::Body;
use crate::geometry::octree::Octree;
use crate::geometry::voxels::LabelFills;
use std::sync::Arc;

/// A cell holding several materials.
pub const MIXED: u16 = u16::MAX;

/// The materials of a body's cells: the materials (index 0 the default, then the regions
/// in order), their reference elements, and per active cell of every level the one
/// material all its fine cells hold (or [`MIXED`]).
#[derive(Debug, Clone)]
pub struct CellMaterials {
    pub materials: Vec<Material>,
    pub elements: Vec<ReferenceElement>,
    /// Per level, per active cell (octree order): its material or [`MIXED`]; empty when
    /// every cell has the default material.
    cell_material: Vec<Vec<u16>>,
    /// The fine cells of several materials (ascending fine-cell indices) and their parts
    /// `(material, fill fraction of the cell)`, ascending material.
    mixed_cells: Vec<u32>,
    mixed_ptr: Vec<u32>,
    mixed_parts: Vec<(u16, f64)>,
}

impl CellMaterials {
    /// One material for every cell.
    pub fn single(material: Material) -> Self {
        let (lambda, mu) = material.lame();
        Self { materials: vec![material], elements: vec![ReferenceElement::new(lambda, mu)], cell_material: Vec::new(), mixed_cells: Vec::new(), mixed_ptr: vec![0], mixed_parts: Vec::new() }
    }

    /// `default` for the cells without label data and the labels without a region,
    /// `regions[i].1` for the label value `regions[i].0` (checked by the caller: the body
    /// has label fills holding every region label, each once).
    pub fn new(body: &Body, default: Material, regions: &[(i64, Material)]) -> Self {
        let mut out = Self::single(default);
        let Some(lf) = body.labels.as_ref().filter(|_| !regions.is_empty()) else { return out };
        for (_, m) in regions {
            let (lambda, mu) = m.lame();
            out.materials.push(*m);
            out.elements.push(ReferenceElement::new(lambda, mu));
        }
        let of_label: Vec<u16> = lf.labels.iter().map(|l| regions.iter().position(|r| r.0 == *l).map_or(0, |i| i as u16 + 1)).collect();
        let nmax = body.max_level() as usize;
        let fine = &body.octree.levels[nmax];
        let mut fine_material = vec![0u16; fine.keys.len()];
        for (c, &l) in lf.cell_label.iter().enumerate() {
            if l != LabelFills::MIXED {
                fine_material[c] = of_label[l as usize];
            }
        }
        for (m, &c) in lf.mixed_cells.iter().enumerate() {
            let mut parts: Vec<(u16, f64)> = Vec::new();
            for &(l, f) in &lf.mixed_parts[lf.mixed_ptr[m] as usize..lf.mixed_ptr[m + 1] as usize] {
                let mat = of_label[l as usize];
                match parts.iter_mut().find(|p| p.0 == mat) {
                    Some(p) => p.1 += f,
                    None => parts.push((mat, f)),
                }
            }
            if parts.len() == 1 {
                fine_material[c as usize] = parts[0].0;
                continue;
            }
            parts.sort_by_key(|p| p.0);
            fine_material[c as usize] = MIXED;
            out.mixed_cells.push(c);
            out.mixed_parts.extend(parts);
            out.mixed_ptr.push(out.mixed_parts.len() as u32);
        }
        let mut levels = vec![Vec::new(); nmax + 1];
        levels[nmax] = fine_material;
        for l in (0..nmax).rev() {
            let coarse = &body.octree.levels[l];
            let mut mat = vec![u16::MAX - 1; coarse.keys.len()];
            let child = &body.octree.levels[l + 1];
            for (ci, &k) in child.keys.iter().enumerate() {
                let c = unpack(k);
                let p = body.octree.find(l as u32, pack(c[0] >> 1, c[1] >> 1, c[2] >> 1)).expect("a parent of an active cell is active");
                let m = levels[l + 1][ci];
                mat[p] = if mat[p] == u16::MAX - 1 || mat[p] == m { m } else { MIXED };
            }
            levels[l] = mat;
        }
        out.cell_material = levels;
        out
    }

    /// Bytes held (per-cell materials and the mixed fine cells' parts).
    pub fn bytes(&self) -> usize {
        self.cell_material.iter().map(|l| 2 * l.len()).sum::<usize>() + 4 * (self.mixed_cells.len() + self.mixed_ptr.len()) + 16 * self.mixed_parts.len()
    }

    /// Number of materials (the default first).
    pub fn count(&self) -> usize {
        self.materials.len()
    }

    /// The material of the active cell `index` of `level`, or [`MIXED`].
    pub fn material_of(&self, level: u32, index: usize) -> u16 {
        self.cell_material.get(level as usize).map_or(0, |m| m[index])
    }

    /// Whether some cell holds several materials.
    pub fn has_mixed_cells(&self) -> bool {
        !self.mixed_cells.is_empty() || self.cell_material.iter().any(|l| l.contains(&MIXED))
    }

    /// `(material, fill fraction)` of the active cell `(level, key)`: the mean over its fine
    /// cells (empty fine cells count 0), ascending material.
    pub fn parts(&self, octree: &Octree, level: u32, key: u64) -> Vec<(u16, f64)> {
        let idx = octree.find(level, key).expect("an active cell");
        let m = self.material_of(level, idx);
        if m != MIXED {
            return vec![(m, octree.levels[level as usize].fill[idx])];
        }
        if level == octree.max_level {
            let at = self.mixed_cells.binary_search(&(idx as u32)).expect("a mixed fine cell is listed");
            return self.mixed_parts[self.mixed_ptr[at] as usize..self.mixed_ptr[at + 1] as usize].to_vec();
        }
        let mut out: Vec<(u16, f64)> = Vec::new();
        let c = unpack(key);
        for child in 0..8 {
            let o = corner_offset(child);
            let ck = pack(2 * c[0] + o[0], 2 * c[1] + o[1], 2 * c[2] + o[2]);
            if octree.find(level + 1, ck).is_none() {
                continue;
            }
            for (m, f) in self.parts(octree, level + 1, ck) {
                match out.iter_mut().find(|p| p.0 == m) {
                    Some(p) => p.1 += f / 8.0,
                    None => out.push((m, f / 8.0)),
                }
            }
        }
        out.sort_by_key(|p| p.0);
        out
    }

    /// The dense matrices of a cell of side `h` holding `parts` (see the module docs),
    /// its Lamé parameters the mean for its `fill`.
    pub fn mix(&self, parts: &[(u16, f64)], h: f64, fill: f64) -> CondensedCell {
        let (lambda, mu, rho) = self.sums(parts);
        let mass = rho * h * h * h;
        let k: ElementMatrix = unit_stiffness(lambda, mu) * h;
        let m: ElementMatrix = unit_mass() * mass;
        CondensedCell { k: Box::new(k), m: Box::new(m), corner_mass: [mass / 8.0; 8], lame: mean_lame(lambda, mu, fill) }
    }

    /// `(Σ f λ, Σ f μ, Σ f ρ)` over `parts`.
    fn sums(&self, parts: &[(u16, f64)]) -> (f64, f64, f64) {
        let (mut lambda, mut mu, mut rho) = (0.0, 0.0, 0.0);
        for &(m, f) in parts {
            let e = &self.elements[m as usize];
            lambda += f * e.lambda;
            mu += f * e.mu;
            rho += f * self.materials[m as usize].density;
        }
        (lambda, mu, rho)
    }

    /// The matrices of leaf `(level, key)` (see the module docs and
    /// [`leaf_matrices`](super::coarse_material::leaf_matrices)).
    pub fn leaf_matrices(&self, octree: &Octree, root_size: f64, level: u32, key: u64, mode: CoarseMaterial, cache: &CondensationCache) -> LeafMatrices {
        let idx = octree.find(level, key).expect("a leaf is an active cell");
        let m = self.material_of(level, idx);
        if m != MIXED {
            let e = &self.elements[m as usize];
            return leaf_matrices(octree, e, self.materials[m as usize].density, m, root_size, level, key, mode, cache);
        }
        let h = root_size / (1u64 << level) as f64;
        let fill = octree.levels[level as usize].fill[idx];
        if mode == CoarseMaterial::FillRatio || level == octree.max_level {
            return LeafMatrices::Own(Arc::new(self.mix(&self.parts(octree, level, key), h, fill)));
        }
        LeafMatrices::Own(self.condensed(octree, root_size, level, key, cache))
    }

    /// The condensation of the fine cells' mixes in the coarse cell `(level, key)` of
    /// several materials (memoised in `cache`).
    fn condensed(&self, octree: &Octree, root_size: f64, level: u32, key: u64, cache: &CondensationCache) -> Arc<CondensedCell> {
        if let Some(c) = cache.get(level, key) {
            return c;
        }
        let fill = octree.levels[level as usize].fill[octree.find(level, key).expect("an active cell")];
        let (lambda, mu, _) = self.sums(&self.parts(octree, level, key));
        let hc = root_size / (1u64 << (level + 1)) as f64;
        let fine = level + 1 == octree.max_level;
        condense(octree, level, key, cache, mean_lame(lambda, mu, fill), |ci, ck| {
            let fill = octree.levels[level as usize + 1].fill[ci];
            let cm = self.material_of(level + 1, ci);
            if cm != MIXED && (fine || fill >= FULL) {
                let (re, rho) = (&self.elements[cm as usize], self.materials[cm as usize].density);
                let f = if fine { fill } else { 1.0 };
                Child::Scaled { re, k_scale: f * hc, m_scale: f * rho * hc * hc * hc }
            } else if cm != MIXED {
                Child::Own(condensed_cell(octree, &self.elements[cm as usize], self.materials[cm as usize].density, root_size, level + 1, ck, cache))
            } else if fine {
                Child::Own(Arc::new(self.mix(&self.parts(octree, level + 1, ck), hc, fill)))
            } else {
                Child::Own(self.condensed(octree, root_size, level + 1, ck, cache))
            }
        })
    }
}

/// The Lamé parameters whose law weighted by `fill` is the sums `(Σ f λ, Σ f μ)`.
fn mean_lame(lambda: f64, mu: f64, fill: f64) -> (f64, f64) {
    let fill = if fill > 0.0 { fill } else { 1.0 };
    (lambda / fill, mu / fill)
}


#[cfg(test)]
mod tests {
    use super::*;
    use crate::body::{BodyParams, FillSource};
    use crate::geometry::octree::RootCube;
    use crate::geometry::voxels::VoxelGrid;

    /// A unit cube at Nmax 3 of voxels of side 1/20 (not aligned with any cell): label 1
    /// below the plane x + y/2 = 0.45 (in voxels), label 2 above.
    fn two_labels() -> Body {
        let n = 20usize;
        let s = 1.0 / n as f64;
        let mut index = vec![0u16; n * n * n];
        let mut volumes = [0.0; 2];
        for i in 0..n {
            for j in 0..n {
                for k in 0..n {
                    let l = if (i as f64 + 0.5 * j as f64) < 9.0 { 1 } else { 2 };
                    index[(i * n + j) * n + k] = l;
                    volumes[l as usize - 1] += s * s * s;
                }
            }
        }
        let grid = VoxelGrid::new(index, [n; 3], [s / 2.0; 3], [s; 3], vec![1, 2]).unwrap();
        let p = BodyParams { max_level: 3, root: Some(RootCube { origin: [0.0; 3], size: 1.0 }), ..Default::default() };
        Body::new(FillSource::Voxels(grid), &p).unwrap()
    }

    /// Every cell of several materials, at every level and in both coarse modes: the energy
    /// of a uniform strain is `Σ_l V_l ψ_l(ε)` over the labels' volumes in the cell (the
    /// 2×2×2 rule integrates a constant strain exactly), and its mass `Σ_l V_l ρ_l`.
    #[test]
    fn mixed_cells_hold_each_material_by_its_volume() {
        let body = two_labels();
        let m1 = Material { young: 1e4, poisson: 0.3, density: 900.0, ..Default::default() };
        let m2 = Material { young: 7e4, poisson: 0.45, density: 1300.0, ..Default::default() };
        let cm = CellMaterials::new(&body, m1, &[(2, m2)]);
        let eps = [[1e-3, 2e-4, -3e-4], [2e-4, -5e-4, 1e-4], [-3e-4, 1e-4, 7e-4]];
        let psi = |m: &Material| {
            let (l, mu) = m.lame();
            let tr = eps[0][0] + eps[1][1] + eps[2][2];
            let dd: f64 = (0..3).flat_map(|i| (0..3).map(move |j| eps[i][j] * eps[i][j])).sum();
            0.5 * l * tr * tr + mu * dd
        };
        let cache = CondensationCache::default();
        let mut mixed = 0;
        for level in 1..=3u32 {
            let h = body.cell_size(level);
            for (idx, &key) in body.octree.levels[level as usize].keys.iter().enumerate() {
                if cm.material_of(level, idx) != MIXED {
                    continue;
                }
                mixed += 1;
                let c = unpack(key);
                let u = nalgebra::SVector::<f64, 24>::from_fn(|r, _| {
                    let o = corner_offset(r / 3);
                    let x: [f64; 3] = std::array::from_fn(|a| (c[a] + o[a]) as f64 * h);
                    (0..3).map(|a| eps[r % 3][a] * x[a]).sum()
                });
                let parts = cm.parts(&body.octree, level, key);
                let volume = |m: u16| parts.iter().filter(|p| p.0 == m).map(|p| p.1).sum::<f64>() * h * h * h;
                let want = volume(0) * psi(&m1) + volume(1) * psi(&m2);
                let mass = volume(0) * m1.density + volume(1) * m2.density;
                for mode in [CoarseMaterial::Condensation, CoarseMaterial::FillRatio] {
                    let LeafMatrices::Own(cell) = cm.leaf_matrices(&body.octree, 1.0, level, key, mode, &cache) else { panic!("a mixed cell has its own matrices") };
                    let energy = 0.5 * (u.transpose() * &*cell.k * u)[0];
                    assert!((energy - want).abs() < 1e-10 * want, "level {level} {mode:?}: energy {energy:e}, want {want:e}");
                    let total: f64 = cell.corner_mass.iter().sum();
                    assert!((total - mass).abs() < 1e-12 * mass, "level {level} {mode:?}: mass {total}, want {mass}");
                }
            }
        }
        assert!(mixed > 10, "{mixed} mixed cells");
    }
}
