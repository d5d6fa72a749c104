//! Contact between two simulated bodies: the rows of a surface vertex of one body against
//! the deformed surface of the other, and their forces on both.
//!
//! Body `a`'s vertex `p` at `e_p(x_a) = base_p + h H_p x_a` and the closest point
//! `q = Σ_k w_k e_{v_k}(x_b)` of a triangle `(v_1, v_2, v_3)` of body `b`'s surface (both
//! at the end of the step), linearised at the iterate `(x_a, x_b)` where `b`'s outward
//! normal at `q` is `n` and the signed distance `φ`:
//!
//! ```text
//! g(x_a, x_b) = φ + n·(e_p(x_a) − e_p(x_a⁰)) − n·(e_q(x_b) − e_q(x_b⁰))
//! ```
//!
//! A multiplier `λ ≥ 0` (N) pushes `a` at `p` by `+λ n` and `b` by `−λ n`, shared by the
//! triangle's corners with the weights `w_k`: the two forces are equal and opposite by
//! construction.

use crate::contact::shape::{dot, sub, Distance};
use crate::contact::MeshSdf;
use crate::discretization::Tie;
use crate::geometry::mesh::TriMesh;

/// One body's surface over a world step: the vertices' ties and their positions at
/// `x = 0` (`start + h v`), and the triangles.
pub(super) struct Surface {
    pub ties: Vec<Tie>,
    pub base: Vec<[f64; 3]>,
    pub triangles: Vec<[u32; 3]>,
    pub dt: f64,
}

impl Surface {
    /// The vertices at the end of the step for the velocity change `x`.
    pub fn positions(&self, x: &[f64]) -> Vec<[f64; 3]> {
        self.ties.iter().zip(&self.base).map(|(t, b)| self.position_of(t, *b, x)).collect()
    }

    fn position_of(&self, t: &Tie, b: [f64; 3], x: &[f64]) -> [f64; 3] {
        let d = t.eval(x);
        std::array::from_fn(|c| b[c] + self.dt * d[c])
    }

    /// The closest-point and winding trees of the surface at `positions`.
    pub fn sdf(&self, positions: Vec<[f64; 3]>) -> MeshSdf {
        MeshSdf::new(TriMesh { vertices: positions, triangles: self.triangles.clone() })
    }

    /// The tie of the point with barycentric weights `w` on triangle `t`.
    pub fn point_tie(&self, t: u32, w: [f64; 3]) -> Tie {
        let mut entries = Vec::new();
        for (k, &v) in self.triangles[t as usize].iter().enumerate() {
            entries.extend(self.ties[v as usize].entries.iter().map(|&(i, c)| (i, c * w[k])));
        }
        Tie { entries }
    }

    /// `Σ w_k base_{v_k}` of triangle `t`.
    pub fn point_base(&self, t: u32, w: [f64; 3]) -> [f64; 3] {
        let tri = self.triangles[t as usize];
        std::array::from_fn(|c| (0..3).map(|k| w[k] * self.base[tri[k] as usize][c]).sum())
    }
}

/// Barycentric weights of `q` (a point of the triangle's plane) in triangle `(a, b, c)`.
pub(super) fn barycentric(q: [f64; 3], a: [f64; 3], b: [f64; 3], c: [f64; 3]) -> [f64; 3] {
    let (v0, v1, v2) = (sub(b, a), sub(c, a), sub(q, a));
    let (d00, d01, d11, d20, d21) = (dot(v0, v0), dot(v0, v1), dot(v1, v1), dot(v2, v0), dot(v2, v1));
    let den = d00 * d11 - d01 * d01;
    if !(den.abs() > 0.0) {
        return [1.0, 0.0, 0.0];
    }
    let v = ((d11 * d20 - d01 * d21) / den).clamp(0.0, 1.0);
    let w = ((d00 * d21 - d01 * d20) / den).clamp(0.0, 1.0 - v);
    [1.0 - v - w, v, w]
}

/// A vertex of body `a` against the surface of body `b`.
#[derive(Debug, Clone)]
pub(super) struct Row {
    pub a: usize,
    pub b: usize,
    pub point: u32,
    pub tie_p: Tie,
    pub tie_q: Tie,
    pub normal: [f64; 3],
    /// `g = gc + n·(e_p(x_a) − base_p) − n·(e_q(x_b) − base_q)`.
    pub gc: f64,
    /// The signed distance where the row was linearised (m).
    pub phi: f64,
    pub lambda: f64,
    pub active: bool,
}

impl Row {
    /// Linearises at the iterate where `p` (of `a`, at `yp`) is `d` from `b`'s surface,
    /// closest at `q` on triangle `t`.
    #[allow(clippy::too_many_arguments)]
    pub fn new(a: usize, b: usize, point: u32, sa: &Surface, sb: &Surface, yp: [f64; 3], pb: &[[f64; 3]], d: Distance, q: [f64; 3], t: u32) -> Self {
        let tri = sb.triangles[t as usize];
        let w = barycentric(q, pb[tri[0] as usize], pb[tri[1] as usize], pb[tri[2] as usize]);
        let base_p = sa.base[point as usize];
        let base_q = sb.point_base(t, w);
        let qw: [f64; 3] = std::array::from_fn(|c| (0..3).map(|k| w[k] * pb[tri[k] as usize][c]).sum());
        let n = d.normal;
        let gc = d.phi - dot(n, sub(yp, base_p)) + dot(n, sub(qw, base_q));
        Row { a, b, point, tie_p: sa.ties[point as usize].clone(), tie_q: sb.point_tie(t, w), normal: n, gc, phi: d.phi, lambda: 0.0, active: false }
    }

    /// `n·(e_p(x_a) − base_p)`.
    pub fn term_a(&self, dt: f64, xa: &[f64]) -> f64 {
        dt * dot(self.normal, self.tie_p.eval(xa))
    }

    /// `n·(e_q(x_b) − base_q)`.
    pub fn term_b(&self, dt: f64, xb: &[f64]) -> f64 {
        dt * dot(self.normal, self.tie_q.eval(xb))
    }

    pub fn gap(&self, dt: f64, xa: &[f64], xb: &[f64]) -> f64 {
        self.gc + self.term_a(dt, xa) - self.term_b(dt, xb)
    }
}
