//! Several materials in one body: a default [`Material`] and regions `(label, Material)`
//! for the labels of a body made from a label image (see
//! [`cell_materials`](crate::assembly::cell_materials) for the cells' mixes).
//!
//! A body with regions runs on the adaptive machinery with every leaf at `Nmax` (unless
//! adaptive parameters are given too): its cells are grouped per level and material (one
//! matrix-free kernel each), the cells of several materials have dense matrices, and the
//! multigrid is the Galerkin one of the assembled leaf operator. The law and the Rayleigh
//! damping are the body's: the default material's.

use super::error::SimulationError;
use super::simulation::Simulation;
use crate::assembly::cell_materials::CellMaterials;
use crate::assembly::coarse_material::{CoarseMaterial, CondensationCache, LeafMatrices};
use crate::discretization::{Discretization, LeafSet};
use crate::fem::Material;
use crate::body::Body;
use rayon::prelude::*;
use std::sync::Arc;

impl Simulation {
    /// A simulation whose body has `default` except in the labels of `regions`, which have
    /// their own material (E, ν, density; the damping is the default's). See
    /// [`set_regions`](Self::set_regions).
    pub fn with_materials(body: Arc<Body>, default: Material, regions: &[(i64, Material)]) -> Result<Self, SimulationError> {
        default.validate()?;
        check_regions(&body, &default, regions)?;
        let mut sim = Self::new(body, default)?;
        if !regions.is_empty() {
            // (Nothing to carry over yet: the leaves at Nmax installed as they are.)
            sim.regions = regions.to_vec();
            sim.cell_materials = Arc::new(CellMaterials::new(&sim.body, default, regions));
            let base = sim.base_discretization();
            sim.install(base);
        }
        Ok(sim)
    }

    /// Gives the labels of `regions` their own material (the body must come from a label
    /// image and hold each label; each label once). An empty list makes the body
    /// homogeneous again. The state is carried over.
    pub fn set_regions(&mut self, regions: &[(i64, Material)]) -> Result<(), SimulationError> {
        check_regions(&self.body, &self.material, regions)?;
        self.regions = regions.to_vec();
        self.cell_materials = Arc::new(CellMaterials::new(&self.body, self.material, &self.regions));
        if let Some(a) = self.adaptive.as_mut() {
            a.cache = CondensationCache::default();
            self.rebuild_operators();
            return Ok(());
        }
        let base = self.base_discretization();
        if base.is_uniform() == self.disc.is_uniform() {
            self.rebuild_operators();
        } else {
            self.switch_to(base);
        }
        Ok(())
    }

    /// The regions' materials, `(label value, material)`, in the order given.
    pub fn regions(&self) -> &[(i64, Material)] {
        &self.regions
    }

    /// The materials of the cells: index 0 the default, then the regions'.
    pub fn cell_materials(&self) -> &CellMaterials {
        &self.cell_materials
    }

    /// Bytes held by the cells' materials and, on leaves at `Nmax`, the dense matrices of
    /// the cells of several materials (adaptive leaves count theirs with the condensed cells).
    pub(super) fn materials_bytes(&self) -> usize {
        let own = if self.adaptive.is_none() { self.cell_matrices.iter().filter(|m| matches!(m, LeafMatrices::Own(_))).count() } else { 0 };
        self.cell_materials.bytes() + own * (2 * 24 * 24 * 8 + 112)
    }

    /// The discretization without adaptive leaves: the uniform level, or (a body of several
    /// materials) every fine cell as a leaf.
    pub(super) fn base_discretization(&self) -> Discretization {
        if self.cell_materials.count() > 1 {
            Discretization::adaptive(self.body.clone(), LeafSet::uniform(&self.body.octree, self.body.max_level()))
        } else {
            Discretization::uniform(self.body.clone())
        }
    }
}

/// The matrices of every leaf of `disc` (fine cells: the mixes need no condensation).
pub(super) fn fine_leaf_matrices(disc: &Discretization, materials: &CellMaterials) -> Vec<LeafMatrices> {
    let body = disc.body();
    let cache = CondensationCache::default();
    (0..disc.cells().len())
        .into_par_iter()
        .map(|c| {
            let l = disc.cell(c);
            materials.leaf_matrices(&body.octree, body.root.size, l.level, l.key, CoarseMaterial::Condensation, &cache)
        })
        .collect()
}

/// Refuses regions that cannot apply to `body`: without label data, a label the body does
/// not hold, a label given twice, an invalid material, or a damping of its own.
pub(super) fn check_regions(body: &Body, default: &Material, regions: &[(i64, Material)]) -> Result<(), SimulationError> {
    if regions.is_empty() {
        return Ok(());
    }
    let bad = |m: String| Err(SimulationError::Regions(m));
    let Some(lf) = body.labels.as_ref() else {
        return bad(format!(
            "material regions need a body made from a label image (Body.from_labels, load_body of a .nii/.nrrd file, or [body] image in a scene) or from a mesh of nested shells (Body.from_mesh(..., regions=\"shells\"), or [body] regions = \"shells\"); this body has no labels, so give it one material (got regions for the labels {:?})",
            regions.iter().map(|r| r.0).collect::<Vec<_>>()
        ));
    };
    for (i, (label, m)) in regions.iter().enumerate() {
        if !lf.labels.contains(label) && lf.from_shells() {
            return bad(format!(
                "the region label {label} is not in the body: its shells give the regions {:?} (1 the outermost shell's solid less the shells inside it, then by nesting depth and decreasing volume; see Body.label_stats()): use one of those or drop the region",
                lf.labels
            ));
        }
        if !lf.labels.contains(label) {
            return bad(format!("the region label {label} is not in the body (its labels are {:?}): select it when building the body (labels=[...]) or drop the region", lf.labels));
        }
        if regions[..i].iter().any(|r| r.0 == *label) {
            return bad(format!("the label {label} has two regions: give each label one material"));
        }
        if let Err(e) = m.validate() {
            return bad(format!("the material of label {label}: {e}"));
        }
        let own = (m.rayleigh_stiffness, m.rayleigh_mass);
        if own != (0.0, 0.0) && own != (default.rayleigh_stiffness, default.rayleigh_mass) {
            return bad(format!(
                "the material of label {label} has its own Rayleigh damping ({}, {}); the damping is the body's: set it on the default material (here {}, {}) and leave it 0 in the regions",
                own.0, own.1, default.rayleigh_stiffness, default.rayleigh_mass
            ));
        }
    }
    Ok(())
}
