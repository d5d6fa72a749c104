//! Stiffness, mass and gravity weights of a mechanical leaf.
//!
//! * **Fill ratio** (the paper): `K_c = fill_c h K_e(1)`, `M_c = fill_c ρ h³ M_e(1)`, the
//!   fill of a coarse cell being the mean of its fine cells'.
//! * **Condensation** (Nesme et al. 2009): `K_c = Pᵀ (Σ_f K_f) P`, `M_c = Pᵀ (Σ_f M_f) P`
//!   over the active fine cells `f` inside `c`, with `P` the trilinear interpolation from
//!   the 8 corners of `c` to the corners of each `f`. Computed level by level,
//!   `K_parent = Σ_children P_childᵀ K_child P_child`, which is the same product because
//!   trilinear interpolation composes. A trilinear field restricted to a fine cell is
//!   trilinear there and the 2×2×2 Gauss rule integrates `Bᵀ C B` exactly, so a full
//!   cell's condensed matrix is exactly `h K_e(1)`: only cells cut by the surface differ,
//!   and they keep the stiffness of thin and hollow parts that the mean fill misjudges.

use crate::fem::hex8::{ElementMatrix, ReferenceElement};
use crate::geometry::lattice::{corner_offset, pack, unpack};
use crate::geometry::octree::Octree;
use std::collections::HashMap;
use std::sync::{Arc, Mutex};

/// How a coarse mechanical leaf gets its material.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum CoarseMaterial {
    /// Mean fill ratio of the fine cells (the paper's weighting).
    FillRatio,
    /// Trilinear condensation of the fine cells' matrices (the default: see the
    /// C-shaped-body benchmark in `octoflex bench adaptive`).
    Condensation,
}

impl CoarseMaterial {
    pub const NAMES: [&'static str; 2] = ["condensation", "fill"];

    pub fn parse(s: &str) -> Option<Self> {
        match s {
            "fill" | "fill_ratio" => Some(Self::FillRatio),
            "condensation" | "condensed" => Some(Self::Condensation),
            _ => None,
        }
    }

    pub fn name(&self) -> &'static str {
        match self {
            Self::FillRatio => "fill",
            Self::Condensation => "condensation",
        }
    }
}

/// Condensed matrices of one cell (stiffness, mass and the mass carried by each corner,
/// `∫ N_a ρ dV`, which weighs gravity).
#[derive(Debug, Clone)]
pub struct CondensedCell {
    pub k: Box<ElementMatrix>,
    pub m: Box<ElementMatrix>,
    pub corner_mass: [f64; 8],
    /// The fill-weighted mean Lamé parameters `(λ, μ)` of the material inside (with the
    /// cell's fill they weigh the Neo-Hookean law, whose energy is linear in them).
    pub lame: (f64, f64),
}

/// A leaf's matrices: the reference element scaled, or its own condensed matrices.
#[derive(Debug, Clone)]
pub enum LeafMatrices {
    /// `K = k_scale K_e(1)`, `M = m_scale M_e(1)`, each corner carrying `m_scale / 8`,
    /// `K_e(1)` that of material `material` (an index into the simulation's materials,
    /// see [`CellMaterials`](super::cell_materials::CellMaterials); 0 the default).
    Scaled { k_scale: f64, m_scale: f64, material: u16 },
    Own(Arc<CondensedCell>),
}

impl LeafMatrices {
    pub fn corner_mass(&self) -> [f64; 8] {
        match self {
            Self::Scaled { m_scale, .. } => [m_scale / 8.0; 8],
            Self::Own(c) => c.corner_mass,
        }
    }
}

/// Memo of condensed cells by `(level, key)`; only cells cut by the surface (or holding
/// several materials) are stored.
#[derive(Debug, Default)]
pub struct CondensationCache {
    cells: Mutex<HashMap<(u32, u64), Arc<CondensedCell>>>,
}

impl CondensationCache {
    pub(crate) fn get(&self, level: u32, key: u64) -> Option<Arc<CondensedCell>> {
        self.cells.lock().ok().and_then(|m| m.get(&(level, key)).cloned())
    }

    pub(crate) fn insert(&self, level: u32, key: u64, cell: Arc<CondensedCell>) {
        if let Ok(mut map) = self.cells.lock() {
            map.insert((level, key), cell);
        }
    }

    pub fn len(&self) -> usize {
        self.cells.lock().map(|c| c.len()).unwrap_or(0)
    }

    pub fn bytes(&self) -> usize {
        self.len() * (2 * 24 * 24 * 8 + 64 + 48)
    }
}

/// Full cells (every fine descendant full) have the exact scaled reference matrices.
pub(crate) const FULL: f64 = 1.0 - 1e-12;

/// The matrices of leaf `(level, key)` of one material (`re`, `density`; its index
/// `material` goes into the scaled matrices).
#[allow(clippy::too_many_arguments)]
pub fn leaf_matrices(octree: &Octree, re: &ReferenceElement, density: f64, material: u16, root_size: f64, level: u32, key: u64, mode: CoarseMaterial, cache: &CondensationCache) -> LeafMatrices {
    let h = root_size / (1u64 << level) as f64;
    let idx = octree.find(level, key).expect("a leaf is an active cell");
    let fill = octree.levels[level as usize].fill[idx];
    if mode == CoarseMaterial::FillRatio || level == octree.max_level || fill >= FULL {
        let f = if mode == CoarseMaterial::FillRatio || level == octree.max_level { fill } else { 1.0 };
        return LeafMatrices::Scaled { k_scale: f * h, m_scale: f * density * h * h * h, material };
    }
    LeafMatrices::Own(condensed_cell(octree, re, density, root_size, level, key, cache))
}

/// `P_child`: weights of the parent's 8 corners at each corner of child `c`
/// (`p[b][A]`, child corner `b`, parent corner `A`).
pub(crate) fn child_interpolation(c: usize) -> [[f64; 8]; 8] {
    let oc = corner_offset(c);
    std::array::from_fn(|b| {
        let ob = corner_offset(b);
        let t: [f64; 3] = std::array::from_fn(|x| (oc[x] + ob[x]) as f64 / 2.0);
        std::array::from_fn(|a| {
            let oa = corner_offset(a);
            (0..3).map(|x| if oa[x] == 1 { t[x] } else { 1.0 - t[x] }).product()
        })
    })
}

/// `out += Pᵀ E P` for a 24×24 matrix `E` and interpolation `p[b][A]` (⊗ I₃).
pub(crate) fn add_condensed(out: &mut ElementMatrix, e: &ElementMatrix, scale: f64, p: &[[f64; 8]; 8]) {
    // T = E P (24 × 24), then out += Pᵀ T.
    let mut t = ElementMatrix::zeros();
    for i in 0..24 {
        for b in 0..8 {
            for q in 0..3 {
                let v = e[(i, 3 * b + q)];
                if v == 0.0 {
                    continue;
                }
                for bb in 0..8 {
                    let w = p[b][bb];
                    if w != 0.0 {
                        t[(i, 3 * bb + q)] += v * w;
                    }
                }
            }
        }
    }
    for a in 0..8 {
        for aa in 0..8 {
            let w = p[a][aa] * scale;
            if w == 0.0 {
                continue;
            }
            for pp in 0..3 {
                for j in 0..24 {
                    out[(3 * aa + pp, j)] += w * t[(3 * a + pp, j)];
                }
            }
        }
    }
}

/// Condensed matrices of the active cell `(level, key)` of one material (memoised in `cache`).
pub fn condensed_cell(octree: &Octree, re: &ReferenceElement, density: f64, root_size: f64, level: u32, key: u64, cache: &CondensationCache) -> Arc<CondensedCell> {
    let hc = root_size / (1u64 << (level + 1)) as f64;
    let fine = level + 1 == octree.max_level;
    condense(octree, level, key, cache, (re.lambda, re.mu), |ci, ck| {
        let fill = octree.levels[level as usize + 1].fill[ci];
        if fine || fill >= FULL {
            let f = if fine { fill } else { 1.0 };
            Child::Scaled { re, k_scale: f * hc, m_scale: f * density * hc * hc * hc }
        } else {
            Child::Own(condensed_cell(octree, re, density, root_size, level + 1, ck, cache))
        }
    })
}

/// What a child cell brings to its parent's condensation: a scaled reference element
/// (`k_scale K_e(1)`, `m_scale M_e(1)`, each corner carrying `m_scale / 8`) or its own matrices.
pub(crate) enum Child<'a> {
    Scaled { re: &'a ReferenceElement, k_scale: f64, m_scale: f64 },
    Own(Arc<CondensedCell>),
}

/// The condensation `Σ_children P_childᵀ X_child P_child` of the active cell `(level, key)`
/// (stiffness, mass and corner masses; see the module docs), `child(index, key)` giving each
/// active child's matrices, `lame` the cell's mean Lamé parameters. Memoised in `cache`.
pub(crate) fn condense<'a>(
    octree: &Octree,
    level: u32,
    key: u64,
    cache: &CondensationCache,
    lame: (f64, f64),
    mut child: impl FnMut(usize, u64) -> Child<'a>,
) -> Arc<CondensedCell> {
    if let Some(c) = cache.get(level, key) {
        return c;
    }
    let mut k = Box::new(ElementMatrix::zeros());
    let mut m = Box::new(ElementMatrix::zeros());
    let mut corner_mass = [0.0; 8];
    let c = unpack(key);
    for ch in 0..8 {
        let o = corner_offset(ch);
        let ck = pack(2 * c[0] + o[0], 2 * c[1] + o[1], 2 * c[2] + o[2]);
        let Some(ci) = octree.find(level + 1, ck) else { continue };
        let p = child_interpolation(ch);
        let child_mass = match child(ci, ck) {
            Child::Scaled { re, k_scale, m_scale } => {
                add_condensed(&mut k, &re.k1, k_scale, &p);
                add_condensed(&mut m, &re.m1, m_scale, &p);
                [m_scale / 8.0; 8]
            }
            Child::Own(cc) => {
                add_condensed(&mut k, &cc.k, 1.0, &p);
                add_condensed(&mut m, &cc.m, 1.0, &p);
                cc.corner_mass
            }
        };
        for b in 0..8 {
            for a in 0..8 {
                corner_mass[a] += p[b][a] * child_mass[b];
            }
        }
    }
    let cell = Arc::new(CondensedCell { k, m, corner_mass, lame });
    cache.insert(level, key, cell.clone());
    cell
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::body::{Body, BodyParams, FillSource};
    use crate::geometry::octree::RootCube;

    /// A full coarse cell condensed from its fine cells is exactly `h K_e(1)` and `ρ h³ M_e(1)`.
    #[test]
    fn full_cells_condense_to_the_scaled_reference() {
        let p = BodyParams { max_level: 3, root: Some(RootCube { origin: [0.0; 3], size: 1.0 }), ..Default::default() };
        let body = Body::new(FillSource::Box { lo: [0.0; 3], hi: [1.0; 3] }, &p).unwrap();
        let re = ReferenceElement::new(1.3, 0.7);
        let cache = CondensationCache::default();
        for level in [1u32, 2] {
            let key = body.octree.levels[level as usize].keys[0];
            let c = condensed_cell(&body.octree, &re, 2.0, 1.0, level, key, &cache);
            let h = 1.0 / (1u64 << level) as f64;
            assert!((&*c.k - re.k1 * h).norm() < 1e-12 * re.k1.norm(), "level {level} stiffness");
            assert!((&*c.m - re.m1 * (2.0 * h * h * h)).norm() < 1e-12 * re.m1.norm(), "level {level} mass");
            let total: f64 = c.corner_mass.iter().sum();
            assert!((total - 2.0 * h * h * h).abs() < 1e-14);
        }
    }

    /// A half-empty cell: condensation keeps the rigid modes in the null space, the total
    /// mass of the material inside, and differs from the fill-ratio matrix.
    #[test]
    fn partial_cells_keep_mass_and_rigid_modes() {
        let p = BodyParams { max_level: 3, root: Some(RootCube { origin: [0.0; 3], size: 1.0 }), ..Default::default() };
        let body = Body::new(FillSource::Box { lo: [0.0; 3], hi: [0.25, 1.0, 1.0] }, &p).unwrap();
        let re = ReferenceElement::new(1.0, 1.0);
        let cache = CondensationCache::default();
        let key = pack(0, 0, 0);
        let c = condensed_cell(&body.octree, &re, 1.0, 1.0, 1, key, &cache);
        let total: f64 = c.corner_mass.iter().sum();
        // Mass of the material in the cell [0,0.5]^3 ∩ body = 0.25 × 0.5 × 0.5.
        assert!((total - 0.25 * 0.5 * 0.5).abs() < 1e-14, "{total}");
        // Rigid translation and rotation about z: K r = 0.
        for mode in 0..2 {
            let r = nalgebra::SVector::<f64, 24>::from_fn(|i, _| {
                let (a, comp) = (i / 3, i % 3);
                let o = corner_offset(a);
                if mode == 0 {
                    (comp == 0) as u8 as f64
                } else {
                    match comp {
                        0 => -(o[1] as f64),
                        1 => o[0] as f64,
                        _ => 0.0,
                    }
                }
            });
            assert!((&*c.k * r).norm() < 1e-12 * c.k.norm());
        }
        let fill = body.octree.levels[1].fill[0];
        assert!((&*c.k - re.k1 * (fill * 0.5)).norm() > 0.05 * c.k.norm(), "condensation differs from the fill ratio");
    }
}
