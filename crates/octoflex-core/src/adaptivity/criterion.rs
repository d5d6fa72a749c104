//! The refinement indicator and the adaptation parameters.
//!
//! Per leaf, the strain `ε = sym ∇u` and the strain rate `ε̇ = sym ∇v` at its centre, from
//! its 8 corner values (`∂N_a/∂x_k = s_ak / (4h)` at the centre, `s_ak = ±1`), give the
//! indicator `η = ‖ε‖_F + τ ‖ε̇‖_F` (dimensionless; `τ` in seconds weighs the rate). A leaf
//! is refined where `η > refine_fraction · η_max`, and 8 sibling leaves merge where all
//! are below `coarsen_fraction · η_max` (hysteresis: `coarsen_fraction < refine_fraction`)
//! and the merge moves no node by more than `coarsen_tolerance`.

use super::mesh::AdaptiveMesh;
use super::coarse_material::CoarseMaterial;
use crate::geometry::lattice::corner_offset;
use rayon::prelude::*;

/// Parameters of the adaptive mechanical level.
#[derive(Debug, Clone, Copy)]
pub struct AdaptParams {
    /// Coarsest leaf level allowed (also the starting level). Default: `Nmax − 2`.
    pub min_level: u32,
    /// Finest leaf level allowed. Default: `Nmax`.
    pub max_level: u32,
    /// Refine a leaf whose indicator exceeds this fraction of the largest one. Default 0.2.
    pub refine_fraction: f64,
    /// Merge 8 siblings whose indicators are all below this fraction. Default 0.05.
    pub coarsen_fraction: f64,
    /// Indicators below this (strain, dimensionless) never refine. Default 1e-4.
    pub indicator_floor: f64,
    /// Weight of the strain rate in the indicator (s). Default 0.05.
    pub rate_time: f64,
    /// A merge is made only if it moves no node of the mesh by more than this (m): the
    /// largest jump level switching may cause. Default: 2 % of the finest cell size.
    pub coarsen_tolerance: f64,
    /// At most this many leaves refined plus groups merged per adaptation. Default 2000.
    pub max_changes: usize,
    /// Adapt every this many steps (0: never automatically). Default 5.
    pub interval: usize,
    /// How coarse leaves get their material. Default condensation.
    pub coarse_material: CoarseMaterial,
    /// Level of the leaves meeting a fixed box (they never change after `fix_box`, so the
    /// set of held nodes, and the field, never jumps there). `None`: `max_level`.
    pub fixed_level: Option<u32>,
}

impl AdaptParams {
    /// Defaults for a body of finest level `nmax` and finest cell size `fine_h` (m).
    pub fn for_body(nmax: u32, fine_h: f64) -> Self {
        Self {
            min_level: nmax.saturating_sub(2).max(1).min(nmax),
            max_level: nmax,
            refine_fraction: 0.2,
            coarsen_fraction: 0.05,
            indicator_floor: 1e-4,
            rate_time: 0.05,
            coarsen_tolerance: 0.02 * fine_h,
            max_changes: 2000,
            interval: 5,
            coarse_material: CoarseMaterial::Condensation,
            fixed_level: None,
        }
    }
}

/// Indicator `η` of every leaf from all-node displacements and velocities (3 per node).
pub fn leaf_indicators(mesh: &AdaptiveMesh, root_size: f64, u_nodes: &[f64], v_nodes: &[f64], rate_time: f64) -> Vec<f64> {
    mesh.leaf_corners
        .par_iter()
        .enumerate()
        .map(|(l, corners)| {
            let h = root_size / (1u64 << mesh.leaf(l).level) as f64;
            let strain = |vals: &[f64]| -> f64 {
                let mut g = [[0.0; 3]; 3]; // g[c][k] = ∂u_c/∂x_k
                for a in 0..8 {
                    let o = corner_offset(a);
                    let n = 3 * corners[a] as usize;
                    for k in 0..3 {
                        let s = if o[k] == 1 { 0.25 / h } else { -0.25 / h };
                        for c in 0..3 {
                            g[c][k] += s * vals[n + c];
                        }
                    }
                }
                let mut f2 = 0.0;
                for c in 0..3 {
                    for k in 0..3 {
                        let e = 0.5 * (g[c][k] + g[k][c]);
                        f2 += e * e;
                    }
                }
                f2.sqrt()
            };
            strain(u_nodes) + rate_time * strain(v_nodes)
        })
        .collect()
}
