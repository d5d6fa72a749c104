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
//! and, in the tangent directions `t₁, t₂` of the frame `R = [n, t₁, t₂]`, the slip of `p`
//! relative to the material point `q` over the step (`c` the start-of-step positions),
//!
//! ```text
//! g_t(x_a, x_b) = [t₁ t₂]ᵀ ((e_p(x_a) − c_p) − (e_q(x_b) − c_q))
//! ```
//!
//! A multiplier `λ = (λ_n, λ_t)` (N, in the frame; `λ_n ≥ 0`, `|λ_t| ≤ μ λ_n`) pushes `a`
//! at `p` by `+R λ` and `b` by `−R λ`, shared by the triangle's corners with the weights
//! `w_k`: the two forces are equal and opposite by construction.

use crate::contact::shape::{dot, norm, sub, tangents, Distance};
use crate::contact::solver::State;
use crate::contact::MeshSdf;
use crate::discretization::Tie;
use crate::geometry::mesh::TriMesh;

/// One body's surface over a world step: the vertices' ties, their positions at the start
/// of the step and at `x = 0` (`start + h v`), and the triangles.
pub(super) struct Surface {
    pub ties: Vec<Tie>,
    pub start: Vec<[f64; 3]>,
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
        blend(&self.base, self.triangles[t as usize], w)
    }

    /// `Σ w_k start_{v_k}` of triangle `t`.
    pub fn point_start(&self, t: u32, w: [f64; 3]) -> [f64; 3] {
        blend(&self.start, self.triangles[t as usize], w)
    }
}

fn blend(x: &[[f64; 3]], tri: [u32; 3], w: [f64; 3]) -> [f64; 3] {
    std::array::from_fn(|c| (0..3).map(|k| w[k] * x[tri[k] as usize][c]).sum())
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

fn to_local(frame: &[[f64; 3]; 3], v: [f64; 3]) -> [f64; 3] {
    [dot(frame[0], v), dot(frame[1], v), dot(frame[2], v)]
}

pub(super) fn to_world(frame: &[[f64; 3]; 3], l: [f64; 3]) -> [f64; 3] {
    std::array::from_fn(|c| frame[0][c] * l[0] + frame[1][c] * l[1] + frame[2][c] * l[2])
}

/// A vertex of body `a` against the surface of body `b`.
#[derive(Debug, Clone)]
pub(super) struct Row {
    pub a: usize,
    pub b: usize,
    pub point: u32,
    pub tie_p: Tie,
    pub tie_q: Tie,
    /// Columns `n, t₁, t₂` (`n` body `b`'s outward normal).
    pub frame: [[f64; 3]; 3],
    /// `g = gc + Rᵀ(e_p(x_a) − base_p) − Rᵀ(e_q(x_b) − base_q)`.
    pub gc: [f64; 3],
    /// The signed distance where the row was linearised (m).
    pub phi: f64,
    /// `(λ_n, λ_t)` (N, local frame).
    pub lambda: [f64; 3],
    pub state: State,
    /// The pair's Coulomb coefficient.
    pub mu: f64,
}

impl Row {
    /// Linearises at the iterate where `p` (of `a`, at `yp`) is `d` from `b`'s surface,
    /// closest at `q` on triangle `t`.
    #[allow(clippy::too_many_arguments)]
    pub fn new(a: usize, b: usize, point: u32, sa: &Surface, sb: &Surface, yp: [f64; 3], pb: &[[f64; 3]], d: Distance, q: [f64; 3], t: u32, mu: f64) -> Self {
        let tri = sb.triangles[t as usize];
        let w = barycentric(q, pb[tri[0] as usize], pb[tri[1] as usize], pb[tri[2] as usize]);
        let (base_p, start_p) = (sa.base[point as usize], sa.start[point as usize]);
        let (base_q, start_q) = (sb.point_base(t, w), sb.point_start(t, w));
        let qw = blend(pb, tri, w);
        let n = d.normal;
        let (t1, t2) = tangents(n);
        let gn = d.phi - dot(n, sub(yp, base_p)) + dot(n, sub(qw, base_q));
        // The slip at x = 0: the predicted motions' difference over the step.
        let slip0 = sub(sub(base_p, start_p), sub(base_q, start_q));
        let gc = [gn, dot(t1, slip0), dot(t2, slip0)];
        Row { a, b, point, tie_p: sa.ties[point as usize].clone(), tie_q: sb.point_tie(t, w), frame: [n, t1, t2], gc, phi: d.phi, lambda: [0.0; 3], state: State::Free, mu }
    }

    pub fn normal(&self) -> [f64; 3] {
        self.frame[0]
    }

    /// `Rᵀ(e_p(x_a) − base_p)`.
    pub fn term_a(&self, dt: f64, xa: &[f64]) -> [f64; 3] {
        to_local(&self.frame, self.tie_p.eval(xa)).map(|v| dt * v)
    }

    /// `Rᵀ(e_q(x_b) − base_q)`.
    pub fn term_b(&self, dt: f64, xb: &[f64]) -> [f64; 3] {
        to_local(&self.frame, self.tie_q.eval(xb)).map(|v| dt * v)
    }

    /// `g(x_a, x_b)`: gap and slip (local frame).
    pub fn gap(&self, dt: f64, xa: &[f64], xb: &[f64]) -> [f64; 3] {
        let (ta, tb) = (self.term_a(dt, xa), self.term_b(dt, xb));
        std::array::from_fn(|i| self.gc[i] + ta[i] - tb[i])
    }

    /// The multiplier in world coordinates (the force on `a`).
    pub fn force(&self) -> [f64; 3] {
        to_world(&self.frame, self.lambda)
    }

    /// Carries a world force over to this row's frame (a pushing force only). A
    /// frictionless row keeps the force's magnitude along its new normal (the rows
    /// linearised again after a step turn their normals: the force's tangential part in the
    /// new frame is no force such a row can hold).
    pub fn carry(&mut self, f: [f64; 3]) {
        if self.mu == 0.0 {
            self.lambda = [norm(f), 0.0, 0.0];
            return;
        }
        let l = to_local(&self.frame, f);
        self.lambda = if l[0] > 0.0 { l } else { [0.0; 3] };
    }
}
