//! An obstacle: a named rigid [`Shape`] with a Coulomb friction coefficient and a
//! [`Motion`], validated at creation, and its pose over a step.

use super::error::ContactError;
use super::mesh_sdf::MeshSdf;
use super::motion::{check_rotation, Motion, Pose};
use super::shape::{norm, scale, sub, Distance, Shape};
use crate::geometry::mesh::TriMesh;
use std::sync::Arc;

/// What the user gives for a shape (validated by [`Obstacle::new`]).
#[derive(Debug, Clone)]
pub enum ShapeSpec {
    Plane { point: [f64; 3], normal: [f64; 3] },
    Sphere { center: [f64; 3], radius: f64 },
    Capsule { a: [f64; 3], b: [f64; 3], radius: f64 },
    Box { lo: [f64; 3], hi: [f64; 3] },
    /// Vertices (m) and 0-based triangles of a closed surface.
    Mesh { vertices: Vec<[f64; 3]>, triangles: Vec<[i64; 3]> },
}

/// A named rigid obstacle.
#[derive(Debug, Clone)]
pub struct Obstacle {
    pub name: String,
    pub shape: Shape,
    /// Coulomb coefficient `μ ≥ 0`.
    pub friction: f64,
    pub motion: Motion,
    /// The pose at the current time (the end of the last step).
    pub pose: Pose,
    /// Driven: the pose at the end of the next step and the velocity of the reference
    /// point over it (`None`: from the two poses).
    pub(crate) target: Option<(Pose, Option<[f64; 3]>)>,
}

fn finite(name: &str, what: &'static str, v: &[f64]) -> Result<(), ContactError> {
    if v.iter().all(|x| x.is_finite()) {
        Ok(())
    } else {
        Err(ContactError::NonFinite { name: name.to_string(), what, value: v.to_vec() })
    }
}

fn positive(name: &str, what: &'static str, v: f64) -> Result<(), ContactError> {
    if v.is_finite() && v > 0.0 {
        Ok(())
    } else {
        Err(ContactError::Positive { name: name.to_string(), what, value: v })
    }
}

impl Obstacle {
    /// Validates the shape, friction and motion. The obstacle starts at its given
    /// coordinates (keyframes: at the first keyframe's position at time `time`).
    pub fn new(name: &str, spec: ShapeSpec, friction: f64, motion: Motion, time: f64) -> Result<Self, ContactError> {
        if name.is_empty() {
            return Err(ContactError::EmptyName);
        }
        if !(friction.is_finite() && friction >= 0.0) {
            return Err(ContactError::Friction { name: name.to_string(), value: friction });
        }
        let shape = match spec {
            ShapeSpec::Plane { point, normal } => {
                finite(name, "plane point", &point)?;
                finite(name, "plane normal", &normal)?;
                let l = norm(normal);
                if !(l > 1e-300) {
                    return Err(ContactError::PlaneNormal { name: name.to_string(), length: l });
                }
                Shape::Plane { point, normal: scale(1.0 / l, normal) }
            }
            ShapeSpec::Sphere { center, radius } => {
                finite(name, "sphere center", &center)?;
                positive(name, "sphere radius", radius)?;
                Shape::Sphere { center, radius }
            }
            ShapeSpec::Capsule { a, b, radius } => {
                finite(name, "capsule end a", &a)?;
                finite(name, "capsule end b", &b)?;
                positive(name, "capsule radius", radius)?;
                positive(name, "capsule length |b - a|", norm(sub(b, a)))?;
                Shape::Capsule { a, b, radius }
            }
            ShapeSpec::Box { lo, hi } => {
                finite(name, "box lo", &lo)?;
                finite(name, "box hi", &hi)?;
                if (0..3).any(|c| !(hi[c] > lo[c])) {
                    return Err(ContactError::BoxExtent { name: name.to_string(), lo, hi });
                }
                Shape::Box { lo, hi }
            }
            ShapeSpec::Mesh { vertices, triangles } => {
                let (mesh, _) = TriMesh::new(vertices, &triangles).map_err(|source| ContactError::Mesh { name: name.to_string(), source })?;
                Shape::Mesh(Arc::new(MeshSdf::new(mesh)))
            }
        };
        let mut pose = Pose::at(shape.reference_point());
        if let Some(p) = motion.position_at(time) {
            pose.position = p;
        }
        Ok(Self { name: name.to_string(), shape, friction, motion, pose, target: None })
    }

    /// Sets the pose at the end of the next step (and optionally the reference point's
    /// velocity over it); a fixed obstacle becomes driven.
    pub fn set_target(&mut self, position: [f64; 3], rotation: Option<[f64; 9]>, velocity: Option<[f64; 3]>) -> Result<(), ContactError> {
        if matches!(self.motion, Motion::Keyframes(_)) {
            return Err(ContactError::NotDriven { name: self.name.clone() });
        }
        finite(&self.name, "pose position", &position)?;
        if let Some(v) = velocity {
            finite(&self.name, "velocity", &v)?;
        }
        let rotation = rotation.unwrap_or(self.pose.rotation);
        check_rotation(&rotation)?;
        self.motion = Motion::Driven;
        self.target = Some((Pose { position, rotation }, velocity));
        Ok(())
    }

    /// The pose at the end of a step from `t` to `t + dt` and the reference point's velocity.
    pub fn step_pose(&self, t: f64, dt: f64) -> (Pose, [f64; 3]) {
        let (end, v) = match (&self.motion, &self.target) {
            (Motion::Keyframes(_), _) => (Pose { position: self.motion.position_at(t + dt).unwrap_or(self.pose.position), rotation: self.pose.rotation }, None),
            (_, Some((p, v))) => (*p, *v),
            _ => (self.pose, None),
        };
        // (Keyframes: the motion over the step itself, wherever the last pose was.)
        let start = self.motion.position_at(t).unwrap_or(self.pose.position);
        let v = v.unwrap_or_else(|| std::array::from_fn(|c| (end.position[c] - start[c]) / dt));
        (end, v)
    }

    /// Moves to the end of the step.
    pub fn finish_step(&mut self, end: Pose) {
        self.pose = end;
        self.target = None;
    }

    /// Signed distance and normal at world point `x` with the obstacle at `pose`.
    pub fn distance_at(&self, pose: &Pose, x: [f64; 3]) -> Distance {
        let r = self.shape.reference_point();
        let local = pose.unrotate(sub(x, pose.position));
        let d = self.shape.distance([r[0] + local[0], r[1] + local[1], r[2] + local[2]]);
        Distance { phi: d.phi, normal: pose.rotate(d.normal) }
    }

    /// A box around the obstacle at `pose` in world coordinates (`None`: unbounded).
    pub fn world_bounds(&self, pose: &Pose) -> Option<([f64; 3], [f64; 3])> {
        let (lo, hi) = self.shape.bounds()?;
        let r = self.shape.reference_point();
        let mut wlo = [f64::INFINITY; 3];
        let mut whi = [f64::NEG_INFINITY; 3];
        for k in 0..8 {
            let y = [if k & 1 == 0 { lo[0] } else { hi[0] }, if k & 2 == 0 { lo[1] } else { hi[1] }, if k & 4 == 0 { lo[2] } else { hi[2] }];
            let x = pose.rotate(sub(y, r));
            for c in 0..3 {
                wlo[c] = wlo[c].min(pose.position[c] + x[c]);
                whi[c] = whi[c].max(pose.position[c] + x[c]);
            }
        }
        Some((wlo, whi))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bad_obstacles_are_refused_with_the_fix() {
        let s = ShapeSpec::Sphere { center: [0.0; 3], radius: 0.1 };
        assert!(matches!(Obstacle::new("t", s.clone(), -0.1, Motion::Fixed, 0.0), Err(ContactError::Friction { .. })));
        assert!(matches!(Obstacle::new("t", s.clone(), f64::NAN, Motion::Fixed, 0.0), Err(ContactError::Friction { .. })));
        assert!(matches!(Obstacle::new("", s, 0.0, Motion::Fixed, 0.0), Err(ContactError::EmptyName)));
        assert!(Obstacle::new("t", ShapeSpec::Sphere { center: [0.0; 3], radius: 0.0 }, 0.0, Motion::Fixed, 0.0).is_err());
        assert!(Obstacle::new("t", ShapeSpec::Plane { point: [0.0; 3], normal: [0.0; 3] }, 0.0, Motion::Fixed, 0.0).is_err());
        assert!(Obstacle::new("t", ShapeSpec::Box { lo: [0.0; 3], hi: [1.0, 0.0, 1.0] }, 0.0, Motion::Fixed, 0.0).is_err());
        assert!(Obstacle::new("t", ShapeSpec::Capsule { a: [0.0; 3], b: [0.0; 3], radius: 0.1 }, 0.0, Motion::Fixed, 0.0).is_err());
        // An open mesh (a cube without its top face) and a flat one.
        let v: Vec<[f64; 3]> = (0..8).map(|a| [(a & 1) as f64, ((a >> 1) & 1) as f64, ((a >> 2) & 1) as f64]).collect();
        let t: Vec<[i64; 3]> = vec![[0, 2, 1], [1, 2, 3], [4, 5, 6], [5, 7, 6], [0, 1, 4], [1, 5, 4], [2, 6, 3], [3, 6, 7], [0, 4, 2], [2, 4, 6], [1, 3, 5], [3, 7, 5]];
        let open: Vec<[i64; 3]> = t.iter().copied().filter(|tri| !tri.iter().all(|&i| v[i as usize][2] > 0.5)).collect();
        let e = Obstacle::new("lid", ShapeSpec::Mesh { vertices: v.clone(), triangles: open }, 0.0, Motion::Fixed, 0.0).unwrap_err();
        assert!(e.to_string().contains("not closed"), "{e}");
        let flat: Vec<[f64; 3]> = v.iter().map(|p| [p[0], p[1], 0.0]).collect();
        assert!(Obstacle::new("flat", ShapeSpec::Mesh { vertices: flat, triangles: t.clone() }, 0.0, Motion::Fixed, 0.0).is_err());
        assert!(Obstacle::new("cube", ShapeSpec::Mesh { vertices: v, triangles: t }, 0.0, Motion::Fixed, 0.0).is_ok());
    }

    #[test]
    fn posed_distance_moves_and_turns_the_shape() {
        let mut o = Obstacle::new("c", ShapeSpec::Capsule { a: [-0.5, 0.0, 0.0], b: [0.5, 0.0, 0.0], radius: 0.1 }, 0.0, Motion::Fixed, 0.0).unwrap();
        // Turned 90° about z and moved to (1, 2, 3): the axis is now along y.
        o.set_target([1.0, 2.0, 3.0], Some([0.0, -1.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0]), None).unwrap();
        let (end, v) = o.step_pose(0.0, 0.5);
        assert_eq!(v, [2.0, 4.0, 6.0]);
        let d = o.distance_at(&end, [1.3, 2.4, 3.0]);
        assert!((d.phi - 0.2).abs() < 1e-12 && (d.normal[0] - 1.0).abs() < 1e-12, "{d:?}");
        let k = Obstacle::new("k", ShapeSpec::Sphere { center: [0.0; 3], radius: 0.1 }, 0.0, Motion::keyframes(vec![[0.0, 0.0, 0.0, 1.0], [1.0, 0.0, 0.0, 0.0]]).unwrap(), 0.0).unwrap();
        assert_eq!(k.pose.position, [0.0, 0.0, 1.0]);
        let (end, v) = k.step_pose(0.5, 0.25);
        assert!((end.position[2] - 0.25).abs() < 1e-15 && (v[2] + 1.0).abs() < 1e-12);
        let mut k = k;
        assert!(matches!(k.set_target([0.0; 3], None, None), Err(ContactError::NotDriven { .. })));
    }
}
