//! The paper's Algorithm 1: explicit assembly of the hierarchical stiffness and mass.
//!
//! A reference path for small grids (dense output). For every fine cell, the functions
//! with support on it are the hats of the cell's own new corners and of every ancestor's
//! new corners. An ancestor's shape function is taken "between the range of the cell in
//! the ancestor" (paper §3.2.2): per axis, the cell's natural coordinate `x ∈ [−1, 1]`
//! maps to `r = ((1 − x) r_min + (1 + x) r_max) / 2` in the ancestor, and
//! `∂h_j/∂x = h_j'(r) (r_max − r_min) / 2`. Algorithm 2 (INTEGRATE) then computes
//! `K_ij = ∫ B_iᵀ C B_j det J`, `M_ij = ∫ ρ H_iᵀ H_j det J` with 2×2×2 Gauss points of the
//! cell, weighted by the cell's fill ratio.
//!
//! This never uses the map `S`; a test checks it equals `Sᵀ K S` and `Sᵀ M S`.

use crate::body::Body;
use crate::fem::hex8::{elasticity_matrix, node_sign, strain_displacement, GAUSS_1D};
use crate::fem::Material;
use crate::geometry::lattice::{corner_offset, pack, unpack, vertex_level};
use crate::hierarchy::Hierarchy;
use nalgebra::DMatrix;

/// Dense `(K_h, M_h)` of size `3 n_coefficients`, coefficient-major (3 per coefficient).
/// Refuses (returns `None`) above `max_coefficients` to protect memory.
pub fn hierarchical_matrices(body: &Body, material: &Material, max_coefficients: usize) -> Option<(DMatrix<f64>, DMatrix<f64>)> {
    let h: &Hierarchy = &body.hierarchy;
    let nc = h.n_coefficients;
    if nc > max_coefficients {
        return None;
    }
    let nmax = body.max_level();
    let (lambda, mu) = material.lame();
    let cmat = elasticity_matrix(lambda, mu);
    let hf = body.cell_size(nmax);
    let det_j = (hf / 2.0).powi(3);
    let mut k = DMatrix::<f64>::zeros(3 * nc, 3 * nc);
    let mut m = DMatrix::<f64>::zeros(3 * nc, 3 * nc);
    let fine = &body.octree.levels[nmax as usize];
    for (cell_key, &fill) in fine.keys.iter().zip(&fine.fill) {
        let cc = unpack(*cell_key);
        // Functions on this cell: (coefficient, ancestor level, corner a, ranges per axis).
        let mut funcs: Vec<(usize, usize, [(f64, f64); 3])> = Vec::new();
        for l in 0..=nmax {
            let shift = nmax - l;
            let anc = [cc[0] >> shift, cc[1] >> shift, cc[2] >> shift];
            let lv = &h.levels[l as usize];
            let span = (1u32 << shift) as f64;
            let mut ranges = [(0.0, 0.0); 3];
            for d in 0..3 {
                let rel = (cc[d] - (anc[d] << shift)) as f64;
                let rmin = -1.0 + 2.0 * rel / span;
                ranges[d] = (rmin, rmin + 2.0 / span);
            }
            for a in 0..8 {
                let o = corner_offset(a);
                let vk = [(anc[0] + o[0]) << shift, (anc[1] + o[1]) << shift, (anc[2] + o[2]) << shift];
                if vertex_level(vk, nmax) != l {
                    continue;
                }
                let vi = lv.find(pack(vk[0], vk[1], vk[2])).expect("ancestor corner is a level vertex");
                let local = lv.coef_of[vi];
                if local == u32::MAX {
                    continue;
                }
                funcs.push((lv.coef_offset + local as usize, a, ranges));
            }
        }
        let nf = funcs.len();
        for &gr in &GAUSS_1D {
            for &gs in &GAUSS_1D {
                for &gt in &GAUSS_1D {
                    let x = [gr, gs, gt];
                    // Value and physical gradient of each restricted function.
                    let mut vals = vec![0.0; nf];
                    let mut grads = vec![[0.0; 3]; nf];
                    for (f, &(_, a, ranges)) in funcs.iter().enumerate() {
                        let mut r = [0.0; 3];
                        let mut f1 = [0.0; 3];
                        let mut df = [0.0; 3];
                        for d in 0..3 {
                            let (r0, r1) = ranges[d];
                            r[d] = ((1.0 - x[d]) * r0 + (1.0 + x[d]) * r1) / 2.0;
                            let s = node_sign(a, d);
                            f1[d] = (1.0 + s * r[d]) / 2.0;
                            // d/dx of (1 + s r)/2 = s/2 · (r1 − r0)/2, then × 2/h for physical.
                            df[d] = s / 2.0 * (r1 - r0) / 2.0 * 2.0 / hf;
                        }
                        vals[f] = f1[0] * f1[1] * f1[2];
                        grads[f] = [df[0] * f1[1] * f1[2], f1[0] * df[1] * f1[2], f1[0] * f1[1] * df[2]];
                    }
                    for i in 0..nf {
                        let bi = column_block(&grads[i]);
                        for j in 0..nf {
                            let bj = column_block(&grads[j]);
                            let kij = bi.transpose() * cmat * bj * (det_j * fill);
                            let mij = vals[i] * vals[j] * det_j * fill * material.density;
                            let (ci, cj) = (3 * funcs[i].0, 3 * funcs[j].0);
                            for p in 0..3 {
                                for q in 0..3 {
                                    k[(ci + p, cj + q)] += kij[(p, q)];
                                }
                                m[(ci + p, cj + p)] += mij;
                            }
                        }
                    }
                }
            }
        }
    }
    Some((k, m))
}

/// The 6×3 strain–displacement block `B_j` of one scalar function with gradient `g`.
fn column_block(g: &[f64; 3]) -> nalgebra::SMatrix<f64, 6, 3> {
    let mut grads = [[0.0; 3]; 8];
    grads[0] = *g;
    let b = strain_displacement(&grads);
    b.fixed_view::<6, 3>(0, 0).into_owned()
}
