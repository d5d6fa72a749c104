//! How an obstacle moves: fixed, along keyframes, or driven (a pose set before each step).
//!
//! A pose places the shape's reference point at `position` and turns the shape about it
//! by `rotation` (row-major 3×3): a point `y` of the shape (its given coordinates) is at
//! `x = position + R (y − reference)`. Keyframes `[[t, x, y, z], ...]` give the reference
//! point's position at increasing times, linearly interpolated in between and held
//! constant before the first and after the last.

use super::error::ContactError;

/// The identity rotation.
pub const IDENTITY: [f64; 9] = [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0];

/// Where an obstacle is.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Pose {
    /// Position of the reference point (m).
    pub position: [f64; 3],
    /// Rotation about the reference point (row-major 3×3, orthonormal, det +1).
    pub rotation: [f64; 9],
}

impl Pose {
    pub fn at(position: [f64; 3]) -> Self {
        Self { position, rotation: IDENTITY }
    }

    /// `R v`.
    pub fn rotate(&self, v: [f64; 3]) -> [f64; 3] {
        let r = &self.rotation;
        std::array::from_fn(|i| r[3 * i] * v[0] + r[3 * i + 1] * v[1] + r[3 * i + 2] * v[2])
    }

    /// `Rᵀ v`.
    pub fn unrotate(&self, v: [f64; 3]) -> [f64; 3] {
        let r = &self.rotation;
        std::array::from_fn(|i| r[i] * v[0] + r[3 + i] * v[1] + r[6 + i] * v[2])
    }
}

/// Checks that `r` is a rotation (orthonormal to 1e-6, determinant +1).
pub fn check_rotation(r: &[f64; 9]) -> Result<(), ContactError> {
    let mut worst: f64 = 0.0;
    for i in 0..3 {
        for j in 0..3 {
            let d: f64 = (0..3).map(|k| r[3 * i + k] * r[3 * j + k]).sum();
            worst = worst.max((d - if i == j { 1.0 } else { 0.0 }).abs());
        }
    }
    let det = r[0] * (r[4] * r[8] - r[5] * r[7]) - r[1] * (r[3] * r[8] - r[5] * r[6]) + r[2] * (r[3] * r[7] - r[4] * r[6]);
    if !r.iter().all(|x| x.is_finite()) || worst > 1e-6 || det < 0.0 {
        return Err(ContactError::Rotation { rotation: *r });
    }
    Ok(())
}

/// An obstacle's motion.
#[derive(Debug, Clone, PartialEq)]
pub enum Motion {
    /// At its given coordinates (or the last pose set) for good.
    Fixed,
    /// The reference point follows `[t, x, y, z]` keyframes (times strictly increasing).
    Keyframes(Vec<[f64; 4]>),
    /// Posed before each step from outside (Python, the viewer, a haptic device).
    Driven,
}

impl Motion {
    /// Validated keyframes: at least one, finite, strictly increasing times.
    pub fn keyframes(frames: Vec<[f64; 4]>) -> Result<Self, ContactError> {
        if frames.is_empty() {
            return Err(ContactError::NoKeyframes);
        }
        for (i, f) in frames.iter().enumerate() {
            if !f.iter().all(|x| x.is_finite()) {
                return Err(ContactError::KeyframeNotFinite { index: i, frame: *f });
            }
            if i > 0 && !(f[0] > frames[i - 1][0]) {
                return Err(ContactError::KeyframesOutOfOrder { index: i, time: f[0], previous: frames[i - 1][0] });
            }
        }
        Ok(Motion::Keyframes(frames))
    }

    /// The reference point's position at time `t` for keyframes (`None` otherwise).
    pub fn position_at(&self, t: f64) -> Option<[f64; 3]> {
        let Motion::Keyframes(k) = self else { return None };
        let p = |f: &[f64; 4]| [f[1], f[2], f[3]];
        if t <= k[0][0] {
            return Some(p(&k[0]));
        }
        if t >= k[k.len() - 1][0] {
            return Some(p(&k[k.len() - 1]));
        }
        let i = k.partition_point(|f| f[0] <= t);
        let (a, b) = (&k[i - 1], &k[i]);
        let s = (t - a[0]) / (b[0] - a[0]);
        Some(std::array::from_fn(|c| a[c + 1] + s * (b[c + 1] - a[c + 1])))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn keyframes_interpolate_linearly_and_refuse_disorder() {
        let m = Motion::keyframes(vec![[0.0, 0.0, 0.0, 1.0], [1.0, 2.0, 0.0, 1.0], [3.0, 2.0, 4.0, 1.0]]).unwrap();
        assert_eq!(m.position_at(-1.0), Some([0.0, 0.0, 1.0]));
        assert_eq!(m.position_at(0.5), Some([1.0, 0.0, 1.0]));
        assert_eq!(m.position_at(2.0), Some([2.0, 2.0, 1.0]));
        assert_eq!(m.position_at(9.0), Some([2.0, 4.0, 1.0]));
        let e = Motion::keyframes(vec![[0.0, 0.0, 0.0, 0.0], [2.0, 0.0, 0.0, 0.0], [1.0, 0.0, 0.0, 0.0]]).unwrap_err();
        assert!(matches!(e, ContactError::KeyframesOutOfOrder { index: 2, .. }), "{e}");
        assert!(Motion::keyframes(vec![[0.0, 0.0, 0.0, 0.0], [0.0, 1.0, 0.0, 0.0]]).is_err());
        assert!(Motion::keyframes(vec![]).is_err());
        assert!(Motion::keyframes(vec![[0.0, f64::NAN, 0.0, 0.0]]).is_err());
    }

    #[test]
    fn rotations_are_checked() {
        assert!(check_rotation(&IDENTITY).is_ok());
        let c = 0.6f64;
        let s = 0.8f64;
        let rz = [c, -s, 0.0, s, c, 0.0, 0.0, 0.0, 1.0];
        assert!(check_rotation(&rz).is_ok());
        let p = Pose { position: [0.0; 3], rotation: rz };
        let v = p.unrotate(p.rotate([0.3, -0.2, 0.5]));
        assert!((v[0] - 0.3).abs() < 1e-15 && (v[1] + 0.2).abs() < 1e-15);
        assert!(check_rotation(&[1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, -1.0]).is_err());
        assert!(check_rotation(&[2.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]).is_err());
    }
}
