//! Grasping: a tool (any obstacle) closes on the surface points in its grasp region and
//! carries them rigidly until it opens.
//!
//! Closing at the tool's pose `P = (c, R)` (reference point `c`, rotation `R`) records each
//! surface point `x_p` with `φ(x_p) ≤ margin` (inside the shape grown by the margin) by its
//! offset in the tool's frame, `o_p = Rᵀ (x_p − c)`. While closed, each grasped point has the
//! bilateral constraint (3 rows, world frame)
//!
//! ```text
//! g_p(x) = e_p(x) − (c_end + R_end o_p) = 0
//! ```
//!
//! at the pose `(c_end, R_end)` of the end of the step, `e_p(x) = base_p + s H_p x` as in the
//! contact solve ([`super::solver`]). Its multiplier `λ_p` (N, the tool's force on the body)
//! is updated in the same augmented-Lagrangian loop as the contact rows, without a cone:
//! `λ ← λ − ρ g(x)`. The force `λ − ρ g(x)` is affine in `x`, so each grasped point adds
//! `ρ s² H_pᵀ H_p` to the operator (symmetric positive semi-definite: the operator stays
//! symmetric positive definite) and `s H_pᵀ (λ − ρ (base_p − target_p))` to the right-hand
//! side. A grasped point is not a unilateral contact candidate of its own tool (it is
//! attached to it); it still touches the other obstacles. The multipliers are warm-started
//! from the last step's, and at closing from the point's contact force on the tool.

use super::motion::Pose;
use super::obstacle::Obstacle;
use std::collections::HashMap;

/// The points a closed tool holds.
#[derive(Debug, Clone, PartialEq)]
pub struct Grasp {
    /// Surface vertex indices.
    pub points: Vec<u32>,
    /// Each point's offset in the tool's frame at closing (m): `Rᵀ (x_p − c)`.
    pub offsets: Vec<[f64; 3]>,
    /// The last solve's multipliers (N, world; the tool's force on each point).
    pub lambda: Vec<[f64; 3]>,
}

impl Grasp {
    /// The surface points (deformed positions `x`) within `margin` of `obstacle` at its
    /// current pose, with their warm multipliers from `warm` (the last contact forces on
    /// this obstacle by point). `None` when no point is inside.
    pub fn close(obstacle: &Obstacle, x: &[[f64; 3]], margin: f64, warm: &HashMap<u32, [f64; 3]>) -> Option<Self> {
        let pose = &obstacle.pose;
        let mut g = Self { points: Vec::new(), offsets: Vec::new(), lambda: Vec::new() };
        for (i, &p) in x.iter().enumerate() {
            if obstacle.distance_at(pose, p).phi <= margin {
                g.points.push(i as u32);
                g.offsets.push(pose.unrotate(std::array::from_fn(|c| p[c] - pose.position[c])));
                g.lambda.push(warm.get(&(i as u32)).copied().unwrap_or([0.0; 3]));
            }
        }
        (!g.points.is_empty()).then_some(g)
    }

    /// The points' targets with the tool at `pose`: `c + R o_p`.
    pub fn targets(&self, pose: &Pose) -> Vec<[f64; 3]> {
        self.offsets
            .iter()
            .map(|o| {
                let r = pose.rotate(*o);
                std::array::from_fn(|c| pose.position[c] + r[c])
            })
            .collect()
    }

    /// The total force of the tool on the body in the last solve (N).
    pub fn force(&self) -> [f64; 3] {
        let mut f = [0.0; 3];
        for l in &self.lambda {
            for c in 0..3 {
                f[c] += l[c];
            }
        }
        f
    }
}

/// One grasped point's rows in a solve.
#[derive(Debug, Clone)]
pub struct Bilateral {
    /// Index into the solve's points.
    pub point: u32,
    /// Index into the solve's obstacles.
    pub obstacle: u32,
    /// Where the point must be at the end of the solve (m).
    pub target: [f64; 3],
    /// Warm-start multiplier (N, world).
    pub lambda: [f64; 3],
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::contact::{Motion, ShapeSpec};

    #[test]
    fn closing_records_offsets_that_follow_the_tool() {
        let mut o = Obstacle::new("jaws", ShapeSpec::Box { lo: [0.0, 0.0, 1.0], hi: [1.0, 1.0, 2.0] }, 0.0, Motion::Fixed, 0.0).unwrap();
        let x = [[0.5, 0.5, 0.95], [0.5, 0.5, 0.5], [1.02, 0.5, 1.5]];
        let warm = HashMap::from([(0u32, [0.0, 0.0, -3.0])]);
        let g = Grasp::close(&o, &x, 0.1, &warm).unwrap();
        assert_eq!(g.points, vec![0, 2]);
        assert_eq!(g.lambda, vec![[0.0, 0.0, -3.0], [0.0; 3]]);
        // At the closing pose the targets are the points themselves.
        let t = g.targets(&o.pose);
        for (k, &i) in g.points.iter().enumerate() {
            assert!((0..3).all(|c| (t[k][c] - x[i as usize][c]).abs() < 1e-15));
        }
        // Turned 90° about z and lifted by 1: the points turn and lift with it.
        o.set_target([0.5, 0.5, 2.5], Some([0.0, -1.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0]), None).unwrap();
        let (end, _) = o.step_pose(0.0, 1.0);
        let t = g.targets(&end);
        assert!((t[1][0] - 0.5).abs() < 1e-12 && (t[1][1] - 1.02).abs() < 1e-12 && (t[1][2] - 2.5).abs() < 1e-12, "{t:?}");
        assert!(Grasp::close(&o, &[[5.0, 5.0, 5.0]], 0.1, &HashMap::new()).is_none());
    }
}
