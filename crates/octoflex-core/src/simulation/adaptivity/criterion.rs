//! The refinement indicator and the adaptation parameters.
//!
//! Per leaf, the strain `ε = sym ∇u` and the strain rate `ε̇ = sym ∇v` at its centre, from
//! its 8 corner values (`∂N_a/∂x_k = s_ak / (4h)` at the centre, `s_ak = ±1`), compared
//! with the strain recovered at its corners, give the indicator `η` (see
//! [`leaf_indicators`]; dimensionless, `τ` in seconds weighs the rate). A leaf
//! is refined where `η > refine_strain`, and 8 sibling leaves merge where all are below
//! `coarsen_strain` (hysteresis: `coarsen_strain < refine_strain`) and the merge moves no
//! node by more than `coarsen_tolerance`. The thresholds are absolute strains, so a body at
//! rest coarsens everywhere and a calm one does not refine.

use crate::assembly::coarse_material::CoarseMaterial;
use crate::discretization::AdaptiveMesh;
use crate::geometry::lattice::corner_offset;
use rayon::prelude::*;

/// Parameters of the adaptive mechanical level.
#[derive(Debug, Clone, Copy)]
pub struct AdaptParams {
    /// Coarsest leaf level allowed (also the starting level). Default: `Nmax − 2`.
    pub min_level: u32,
    /// Finest leaf level allowed. Default: `Nmax`.
    pub max_level: u32,
    /// Refine a leaf whose indicator (a strain error) exceeds this. Default 0.15.
    pub refine_strain: f64,
    /// Merge 8 siblings whose indicators are all below this. Default 0.04.
    pub coarsen_strain: f64,
    /// Weight of the strain rate in the indicator (s). Default 0.05.
    pub rate_time: f64,
    /// A merge is made only if it moves no node of the mesh by more than this (m): the
    /// largest jump level switching may cause. Default: 2 % of the finest cell size.
    pub coarsen_tolerance: f64,
    /// At most this many leaves refined plus groups merged per adaptation. Default 2000.
    pub max_changes: usize,
    /// An adaptation driven by the indicator alone is applied only if it changes at least
    /// this fraction of the leaves (each switch rebuilds the operators and the multigrid,
    /// so small changes are batched); forced regions always apply. Default 0.02.
    pub min_change_fraction: f64,
    /// Adapt every this many steps (0: never automatically). Default 5.
    pub interval: usize,
    /// How coarse leaves get their material. Default condensation.
    pub coarse_material: CoarseMaterial,
    /// Level of the leaves crossing a fixed box's boundary (they never change after
    /// `fix_box`, so the set of held nodes, and the field, never jumps there). `None`:
    /// `max_level − 1` (on the liver bench: fewer DOFs and faster steps than `max_level`,
    /// for about the same surface difference).
    pub fixed_level: Option<u32>,
}

impl AdaptParams {
    /// Defaults for a body of finest level `nmax` and finest cell size `fine_h` (m).
    pub fn for_body(nmax: u32, fine_h: f64) -> Self {
        Self {
            min_level: nmax.saturating_sub(2).max(1).min(nmax),
            max_level: nmax,
            refine_strain: 0.15,
            coarsen_strain: 0.04,
            rate_time: 0.05,
            coarsen_tolerance: 0.02 * fine_h,
            max_changes: 2000,
            min_change_fraction: 0.02,
            interval: 5,
            coarse_material: CoarseMaterial::Condensation,
            fixed_level: None,
        }
    }
}

/// Sym-gradient `ε = sym ∇u` at a leaf's centre, Voigt-like 6 components with the shear
/// terms weighted so that the Euclidean norm is the Frobenius norm.
fn centre_strain(corners: &[u32; 8], h: f64, vals: &[f64]) -> [f64; 6] {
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
    let r2 = std::f64::consts::SQRT_2;
    [g[0][0], g[1][1], g[2][2], r2 * 0.5 * (g[0][1] + g[1][0]), r2 * 0.5 * (g[1][2] + g[2][1]), r2 * 0.5 * (g[0][2] + g[2][0])]
}

/// Indicator `η` of every leaf from all-node displacements and velocities (3 per node).
///
/// A recovery (Zienkiewicz–Zhu-like) estimate: the strain recovered at each node is the
/// mean of the centre strains of the leaves around it, and a leaf's indicator is the
/// largest difference between its own strain and the recovered strain at its corners,
/// `η_c = max_a ‖ε_c − ε*_a‖ + τ max_a ‖ε̇_c − ε̇*_a‖`. It measures `h |∇ε|`, the part of
/// the strain a leaf cannot represent: a uniform strain, however large, needs no
/// refinement, and refining halves it where the field is smooth.
pub fn leaf_indicators(mesh: &AdaptiveMesh, root_size: f64, u_nodes: &[f64], v_nodes: &[f64], rate_time: f64) -> Vec<f64> {
    let per_leaf: Vec<([f64; 6], [f64; 6])> = mesh
        .leaf_corners
        .par_iter()
        .enumerate()
        .map(|(l, corners)| {
            let h = root_size / (1u64 << mesh.leaf(l).level) as f64;
            (centre_strain(corners, h, u_nodes), centre_strain(corners, h, v_nodes))
        })
        .collect();
    let nn = mesh.node_keys.len();
    let mut rec = vec![[0.0f64; 12]; nn];
    let mut count = vec![0u32; nn];
    for (corners, (e, r)) in mesh.leaf_corners.iter().zip(&per_leaf) {
        for &v in corners {
            let acc = &mut rec[v as usize];
            for t in 0..6 {
                acc[t] += e[t];
                acc[6 + t] += r[t];
            }
            count[v as usize] += 1;
        }
    }
    for (acc, &c) in rec.iter_mut().zip(&count) {
        if c > 0 {
            acc.iter_mut().for_each(|x| *x /= c as f64);
        }
    }
    mesh.leaf_corners
        .par_iter()
        .zip(&per_leaf)
        .map(|(corners, (e, r))| {
            let (mut de, mut dr) = (0.0f64, 0.0f64);
            for &v in corners {
                let acc = &rec[v as usize];
                let (mut se, mut sr) = (0.0, 0.0);
                for t in 0..6 {
                    se += (e[t] - acc[t]).powi(2);
                    sr += (r[t] - acc[6 + t]).powi(2);
                }
                de = de.max(se.sqrt());
                dr = dr.max(sr.sqrt());
            }
            de + rate_time * dr
        })
        .collect()
}
