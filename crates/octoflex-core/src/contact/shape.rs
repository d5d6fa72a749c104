//! Rigid obstacle shapes and their signed distance `φ(x)` (negative inside), with the
//! outward normal `n = ∇φ` at the query point.
//!
//! * plane through `p` with unit normal `n`: `φ = n·(x − p)`;
//! * sphere `(c, r)`: `φ = |x − c| − r`;
//! * capsule, the points within `r` of the segment `[a, b]`: `φ = |x − q(x)| − r`, `q` the
//!   closest point of the segment;
//! * axis-aligned box `[lo, hi]` (in the shape's frame): with `d = |x − c| − e` (`c` the
//!   centre, `e` the half extents, per axis), `φ = |max(d, 0)| + min(max_i d_i, 0)`;
//! * closed triangle mesh: `φ = ± |x − q(x)|`, `q` the closest surface point (bounding-volume
//!   tree, [`super::mesh_sdf`]), negative where the generalized winding number is ≥ ½.
//!
//! Every shape has a *reference point* (plane: `point`, sphere: `center`, capsule: the
//! middle of `[a, b]`, box: its centre, mesh: the centre of its bounding box): the point that
//! keyframes and poses place (see [`super::motion`]).

use super::mesh_sdf::MeshSdf;
use std::sync::Arc;

/// A rigid shape in its own frame (the coordinates given at creation).
#[derive(Debug, Clone)]
pub enum Shape {
    Plane { point: [f64; 3], normal: [f64; 3] },
    Sphere { center: [f64; 3], radius: f64 },
    Capsule { a: [f64; 3], b: [f64; 3], radius: f64 },
    Box { lo: [f64; 3], hi: [f64; 3] },
    Mesh(Arc<MeshSdf>),
}

/// Signed distance and outward unit normal at a point.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Distance {
    pub phi: f64,
    pub normal: [f64; 3],
}

pub(crate) fn sub(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}
pub(crate) fn add(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [a[0] + b[0], a[1] + b[1], a[2] + b[2]]
}
pub(crate) fn scale(s: f64, a: [f64; 3]) -> [f64; 3] {
    [s * a[0], s * a[1], s * a[2]]
}
pub(crate) fn dot(a: [f64; 3], b: [f64; 3]) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}
pub(crate) fn cross(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]]
}
pub(crate) fn norm(a: [f64; 3]) -> f64 {
    dot(a, a).sqrt()
}

/// Distance from `x` to the sphere `(c, r)`; the normal `+z` at the centre itself.
fn ball(x: [f64; 3], c: [f64; 3], r: f64) -> Distance {
    let d = sub(x, c);
    let l = norm(d);
    let normal = if l > 0.0 { scale(1.0 / l, d) } else { [0.0, 0.0, 1.0] };
    Distance { phi: l - r, normal }
}

impl Shape {
    /// The point that poses and keyframes place (see the module docs).
    pub fn reference_point(&self) -> [f64; 3] {
        match self {
            Shape::Plane { point, .. } => *point,
            Shape::Sphere { center, .. } => *center,
            Shape::Capsule { a, b, .. } => scale(0.5, add(*a, *b)),
            Shape::Box { lo, hi } => scale(0.5, add(*lo, *hi)),
            Shape::Mesh(m) => m.center(),
        }
    }

    pub fn kind(&self) -> &'static str {
        match self {
            Shape::Plane { .. } => "plane",
            Shape::Sphere { .. } => "sphere",
            Shape::Capsule { .. } => "capsule",
            Shape::Box { .. } => "box",
            Shape::Mesh(_) => "mesh",
        }
    }

    /// Signed distance and normal at `x` (in the shape's frame).
    pub fn distance(&self, x: [f64; 3]) -> Distance {
        match self {
            Shape::Plane { point, normal } => Distance { phi: dot(*normal, sub(x, *point)), normal: *normal },
            Shape::Sphere { center, radius } => ball(x, *center, *radius),
            Shape::Capsule { a, b, radius } => {
                let ab = sub(*b, *a);
                let t = (dot(sub(x, *a), ab) / dot(ab, ab)).clamp(0.0, 1.0);
                ball(x, add(*a, scale(t, ab)), *radius)
            }
            Shape::Box { lo, hi } => {
                let d: [f64; 3] = std::array::from_fn(|c| (x[c] - 0.5 * (lo[c] + hi[c])).abs() - 0.5 * (hi[c] - lo[c]));
                let sign: [f64; 3] = std::array::from_fn(|c| if x[c] >= 0.5 * (lo[c] + hi[c]) { 1.0 } else { -1.0 });
                let out: [f64; 3] = std::array::from_fn(|c| d[c].max(0.0));
                let lo_out = norm(out);
                if lo_out > 0.0 {
                    Distance { phi: lo_out, normal: std::array::from_fn(|c| sign[c] * out[c] / lo_out) }
                } else {
                    // Inside: the nearest face.
                    let a = (0..3).max_by(|&i, &j| d[i].total_cmp(&d[j])).unwrap_or(0);
                    let mut normal = [0.0; 3];
                    normal[a] = sign[a];
                    Distance { phi: d[a], normal }
                }
            }
            Shape::Mesh(m) => m.distance(x),
        }
    }

    /// An axis-aligned box around the shape (in its frame); `None` for the unbounded plane.
    pub fn bounds(&self) -> Option<([f64; 3], [f64; 3])> {
        match self {
            Shape::Plane { .. } => None,
            Shape::Sphere { center, radius } => Some((sub(*center, [*radius; 3]), add(*center, [*radius; 3]))),
            Shape::Capsule { a, b, radius } => {
                Some((std::array::from_fn(|c| a[c].min(b[c]) - radius), std::array::from_fn(|c| a[c].max(b[c]) + radius)))
            }
            Shape::Box { lo, hi } => Some((*lo, *hi)),
            Shape::Mesh(m) => Some(m.bounds()),
        }
    }
}

/// Two unit tangents completing the unit normal `n` to a right-handed frame.
pub fn tangents(n: [f64; 3]) -> ([f64; 3], [f64; 3]) {
    // The axis least aligned with n gives a well-conditioned first tangent.
    let a = if n[0].abs() < 0.6 { [1.0, 0.0, 0.0] } else if n[1].abs() < 0.6 { [0.0, 1.0, 0.0] } else { [0.0, 0.0, 1.0] };
    let t1 = cross(n, a);
    let t1 = scale(1.0 / norm(t1), t1);
    (t1, cross(n, t1))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn fd_normal(s: &Shape, x: [f64; 3]) -> [f64; 3] {
        let h = 1e-6;
        std::array::from_fn(|c| {
            let mut p = x;
            let mut m = x;
            p[c] += h;
            m[c] -= h;
            (s.distance(p).phi - s.distance(m).phi) / (2.0 * h)
        })
    }

    #[test]
    fn analytic_distances_and_normals() {
        let shapes = [
            Shape::Plane { point: [0.0, 0.0, 0.1], normal: [0.0, 0.6, 0.8] },
            Shape::Sphere { center: [0.1, 0.2, 0.3], radius: 0.25 },
            Shape::Capsule { a: [0.0, 0.0, 0.0], b: [0.5, 0.1, 0.0], radius: 0.1 },
            Shape::Box { lo: [-0.2, -0.1, 0.0], hi: [0.3, 0.4, 0.2] },
        ];
        let pts = [[0.41, -0.3, 0.27], [0.05, 0.02, 0.11], [0.7, 0.5, -0.2], [0.2, 0.15, 0.05]];
        for s in &shapes {
            for &x in &pts {
                let d = s.distance(x);
                let g = fd_normal(s, x);
                for c in 0..3 {
                    assert!((g[c] - d.normal[c]).abs() < 1e-5, "{} at {x:?}: {:?} vs {g:?}", s.kind(), d.normal);
                }
            }
        }
        // Exact values.
        assert!((shapes[1].distance([0.1, 0.2, 0.0]).phi - 0.05).abs() < 1e-14);
        assert!((shapes[2].distance([0.25, 0.05, 0.3]).phi - 0.2).abs() < 1e-14);
        assert!((shapes[3].distance([0.05, 0.15, 0.15]).phi + 0.05).abs() < 1e-14);
        assert!((shapes[3].distance([0.4, 0.5, 0.1]).phi - 0.02f64.sqrt()).abs() < 1e-14);
    }

    #[test]
    fn tangent_frames_are_orthonormal() {
        for n in [[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.577, 0.577, 0.578], [0.0, -1.0, 0.0]] {
            let l = norm(n);
            let n = scale(1.0 / l, n);
            let (a, b) = tangents(n);
            for (u, v) in [(n, a), (n, b), (a, b)] {
                assert!(dot(u, v).abs() < 1e-12);
            }
            assert!((norm(a) - 1.0).abs() < 1e-12 && (norm(b) - 1.0).abs() < 1e-12);
            assert!(dot(cross(a, b), n) > 0.999);
        }
    }
}
