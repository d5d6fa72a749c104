//! Embedding of points (surface vertices, force points, spring anchors) in fine cells.
//!
//! A point's displacement is the trilinear interpolation of its cell's 8 nodal
//! displacements, `u(p) = Σ_a w_a u_a`; a force `F` at the point loads node `a` with
//! `w_a F` (the transpose, `Hᵀ F`).

use super::Body;
use crate::geometry::lattice::{pack, trilinear_weights, unpack};

/// A point tied to a fine cell by trilinear weights.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EmbeddedPoint {
    /// Index of the fine cell (into the fine level of the octree).
    pub cell: u32,
    /// Trilinear weights of the cell's 8 nodes.
    pub weights: [f64; 8],
    /// Distance from the point to the cell (0 when inside it).
    pub distance: f64,
}

/// Embedded surface vertices.
#[derive(Debug, Clone, Default)]
pub struct Embedding {
    pub points: Vec<EmbeddedPoint>,
}

impl Embedding {
    pub fn new(body: &Body, points: &[[f64; 3]]) -> Self {
        Self { points: points.iter().map(|p| embed_point(body, *p)).collect() }
    }
}

/// Finds the active fine cell containing `p`, or the nearest one (searching rings of
/// neighbours up to distance 4 cells, then all cells); weights are clamped to the cell.
pub fn embed_point(body: &Body, p: [f64; 3]) -> EmbeddedPoint {
    let l = body.max_level();
    let n = 1i64 << l;
    let h = body.cell_size(l);
    let o = body.root.origin;
    let t: Vec<f64> = (0..3).map(|c| (p[c] - o[c]) / h).collect();
    let base: Vec<i64> = t.iter().map(|&x| (x.floor() as i64).clamp(0, n - 1)).collect();
    let keys = &body.octree.levels[l as usize].keys;
    let dist_to = |ci: [i64; 3]| -> f64 {
        let mut d2 = 0.0;
        for c in 0..3 {
            let lo = ci[c] as f64;
            let e = if t[c] < lo { lo - t[c] } else if t[c] > lo + 1.0 { t[c] - lo - 1.0 } else { 0.0 };
            d2 += e * e;
        }
        d2.sqrt() * h
    };
    let make = |idx: usize, ci: [i64; 3]| -> EmbeddedPoint {
        let local = [(t[0] - ci[0] as f64).clamp(0.0, 1.0), (t[1] - ci[1] as f64).clamp(0.0, 1.0), (t[2] - ci[2] as f64).clamp(0.0, 1.0)];
        EmbeddedPoint { cell: idx as u32, weights: trilinear_weights(local), distance: dist_to(ci) }
    };
    let mut best: Option<(f64, usize, [i64; 3])> = None;
    for r in 0..=4i64 {
        for dz in -r..=r {
            for dy in -r..=r {
                for dx in -r..=r {
                    if dx.abs().max(dy.abs()).max(dz.abs()) != r {
                        continue;
                    }
                    let ci = [base[0] + dx, base[1] + dy, base[2] + dz];
                    if ci.iter().any(|&x| x < 0 || x >= n) {
                        continue;
                    }
                    if let Ok(idx) = keys.binary_search(&pack(ci[0] as u32, ci[1] as u32, ci[2] as u32)) {
                        let d = dist_to(ci);
                        if best.map_or(true, |b| d < b.0) {
                            best = Some((d, idx, ci));
                        }
                    }
                }
            }
        }
        if let Some(b) = best {
            // A cell found in ring r is at least (r-1) cells away; nothing farther can win.
            if b.0 <= (r as f64 - 1.0).max(0.0) * h || r == 4 {
                return make(b.1, b.2);
            }
        }
    }
    // Far from all material: scan every cell.
    let mut bi = 0;
    let mut bd = f64::INFINITY;
    let mut bc = [0i64; 3];
    for (idx, &k) in keys.iter().enumerate() {
        let c = unpack(k);
        let ci = [c[0] as i64, c[1] as i64, c[2] as i64];
        let d = dist_to(ci);
        if d < bd {
            bd = d;
            bi = idx;
            bc = ci;
        }
    }
    make(bi, bc)
}
