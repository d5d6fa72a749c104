use super::polar::polar_rotation_reference;
use super::*;
use crate::fem::hex8::unit_stiffness;
use nalgebra::{Rotation3, Unit, Vector3};

/// The lane-batched rotations are the scalar ones bit for bit, on mild, large,
/// nearly inverted, inverted and non-finite cells mixed in one batch.
#[test]
fn cell_rotations_in_lanes_equal_the_scalar_ones_bitwise() {
    let h = 0.01;
    let mut rnd = crate::test_scenes::xorshift(0x9e3779b97f4a7c15);
    let mut cells: Vec<[f64; 24]> = Vec::new();
    for k in 0..400 {
        let q = Rotation3::from_euler_angles(6.0 * rnd(), 6.0 * rnd(), 6.0 * rnd()).into_inner();
        let amp = [0.02, 0.3, 0.9, 2.0][k % 4];
        let mut u = [0.0; 24];
        for a in 0..8 {
            let x = Vector3::new(h * ((a & 1) as f64), h * (((a >> 1) & 1) as f64), h * (((a >> 2) & 1) as f64));
            let y = q * x;
            for d in 0..3 {
                u[3 * a + d] = y[d] - x[d] + amp * h * rnd();
            }
        }
        cells.push(u);
    }
    // Flattened (inverted) and non-finite cells.
    let mut flat = [0.0; 24];
    for a in 0..8 {
        flat[3 * a + 2] = -h * (((a >> 2) & 1) as f64) * 1.5;
    }
    cells.push(flat);
    let mut bad = cells[3];
    bad[7] = f64::NAN;
    cells.push(bad);
    cells.push(cells[1]);
    cells.push(cells[2]);
    for chunk in cells.chunks_exact(4) {
        let group: [[f64; 24]; 4] = std::array::from_fn(|l| chunk[l]);
        let lanes = cell_rotations(&group, h);
        for l in 0..4 {
            let (r, inv) = cell_rotation(&group[l], h);
            assert_eq!(lanes[l].inverted, inv);
            assert!(r.iter().zip(&lanes[l].rotation).all(|(a, b)| a.to_bits() == b.to_bits()), "{r:?} vs {:?}", lanes[l].rotation);
        }
    }
}

/// A cell's strain `‖Rᵀ F − I‖` is zero for a rigid motion (any rotation, up to 180°,
/// and a translation), the stretch for a rotated uniaxial stretch, infinite where `F`
/// is not finite.
#[test]
fn cell_strain_is_zero_for_rigid_motions_and_the_stretch_otherwise() {
    let h = 0.05;
    let corner = |a: usize| [0, 1, 2].map(|d| h * ((a >> d) & 1) as f64);
    let cell = |f: &Matrix3<f64>, t: [f64; 3]| -> [f64; 24] {
        let mut u = [0.0; 24];
        for a in 0..8 {
            let x = nalgebra::Vector3::from(corner(a));
            let y = f * x;
            for d in 0..3 {
                u[3 * a + d] = y[d] - x[d] + t[d];
            }
        }
        u
    };
    let q = |k: usize| Rotation3::from_axis_angle(&nalgebra::Unit::new_normalize(nalgebra::Vector3::new(0.3, -1.0 + 0.4 * k as f64, 0.8)), 0.4 * k as f64 + if k == 7 { 0.19 } else { 0.0 }).into_inner();
    let mut group = [[0.0; 24]; 8];
    for k in 0..8 {
        group[k] = cell(&q(k), [0.1 * k as f64, -2.0, 0.5]);
    }
    for frame in cell_rotations(&group, h) {
        assert!(frame.strain < 1e-12, "rigid: {}", frame.strain);
        assert!(!frame.inverted);
    }
    for k in 0..8 {
        let s = Matrix3::from_diagonal(&nalgebra::Vector3::new(1.0 + 0.02 * k as f64, 1.0, 1.0));
        group[k] = cell(&(q(k) * s), [0.0; 3]);
    }
    group[7][4] = f64::NAN;
    let frames = cell_rotations(&group, h);
    for k in 0..7 {
        assert!((frames[k].strain - 0.02 * k as f64).abs() < 1e-12, "stretch {}: {}", 0.02 * k as f64, frames[k].strain);
    }
    assert_eq!(frames[7].strain, f64::INFINITY);
}

#[test]
fn polar_rotations_of_a_slice_equal_polar_rotation_bitwise() {
    let mut ms: Vec<[f64; 9]> = (0..23)
        .map(|k| {
            let q = Rotation3::from_euler_angles(0.7 * k as f64, -0.3 * k as f64, 1.1).into_inner();
            let s = Matrix3::new(1.0 + 0.1 * k as f64, 0.2, 0.0, 0.2, 0.9, 0.05, 0.0, 0.05, if k == 5 { -0.3 } else { 1.1 });
            to_rows(&(q * s))
        })
        .collect();
    ms[7] = [0.0; 9];
    ms[9][4] = f64::INFINITY;
    let want: Vec<[f64; 9]> = ms.iter().map(|m| to_rows(&polar_rotation(&Matrix3::from_row_slice(m)))).collect();
    polar_rotations(&mut ms);
    for (g, w) in ms.iter().zip(&want) {
        assert!(g.iter().zip(w).all(|(a, b)| a.to_bits() == b.to_bits()), "{g:?} vs {w:?}");
    }
}

/// The lane paths (8 lanes: AVX-512 where the CPU has it; 4 lanes: the portable loop)
/// give the scalar Newton's bits and its verdicts (None where it gives up) on strongly
/// stretched, nearly inverted, inverted, zero and non-finite matrices.
#[test]
fn newton_lanes_give_the_bits_of_the_scalar_newton() {
    let mut ms: Vec<[f64; 9]> = (0..48)
        .map(|k| {
            let q = Rotation3::from_euler_angles(0.37 * k as f64, -0.21 * k as f64, 0.9 + 0.05 * k as f64).into_inner();
            let t = k as f64 / 48.0;
            let s = Matrix3::new(0.2 + 3.0 * t, 0.3 * t, -0.1, 0.3 * t, 1.0 - 0.5 * t, 0.05, -0.1, 0.05, 0.01 + 2.0 * (1.0 - t));
            to_rows(&(q * s))
        })
        .collect();
    ms[5][8] = -ms[5][8];
    ms[11] = [0.0; 9];
    ms[17][4] = f64::NAN;
    ms[23][0] = f64::INFINITY;
    ms[29] = [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1e-9];
    let want: Vec<Option<[f64; 9]>> = ms.iter().map(polar_rotation_newton).collect();
    assert!(want.iter().filter(|w| w.is_none()).count() >= 4 && want.iter().filter(|w| w.is_some()).count() >= 30);
    let same = |g: &Option<[f64; 9]>, w: &Option<[f64; 9]>| match (g, w) {
        (Some(g), Some(w)) => g.iter().zip(w).all(|(a, b)| a.to_bits() == b.to_bits()),
        (None, None) => true,
        _ => false,
    };
    for (k, group) in ms.chunks_exact(8).enumerate() {
        let got = polar_rotation_newton_lanes::<8>(&std::array::from_fn(|l| group[l]));
        for l in 0..8 {
            assert!(same(&got[l], &want[8 * k + l]), "8 lanes, matrix {}", 8 * k + l);
        }
    }
    for (k, group) in ms.chunks_exact(4).enumerate() {
        let got = polar_rotation_newton_lanes::<4>(&std::array::from_fn(|l| group[l]));
        for l in 0..4 {
            assert!(same(&got[l], &want[4 * k + l]), "4 lanes, matrix {}", 4 * k + l);
        }
    }
}

#[test]
fn polar_of_a_rotation_is_itself_and_inversion_gives_a_rotation() {
    for (axis, angle) in [([1.0, 2.0, 3.0], 0.3), ([0.0, 0.0, 1.0], std::f64::consts::PI), ([1.0, -1.0, 0.5], 3.1)] {
        let q = Rotation3::from_axis_angle(&Unit::new_normalize(Vector3::from(axis)), angle).into_inner();
        assert!((polar_rotation(&q) - q).norm() < 1e-13);
        let s = Matrix3::new(2.0, 0.1, 0.0, 0.1, 0.5, 0.0, 0.0, 0.0, 1.3);
        assert!((polar_rotation(&(q * s)) - q).norm() < 1e-12);
        // Inverted: F = Q diag(1, 1, -0.2) has det < 0; R must still be a rotation.
        let r = polar_rotation(&(q * Matrix3::from_diagonal(&Vector3::new(1.0, 1.0, -0.2))));
        assert!((r.transpose() * r - Matrix3::identity()).norm() < 1e-12);
        assert!((r.determinant() - 1.0).abs() < 1e-12);
    }
    let r = polar_rotation(&Matrix3::zeros());
    assert!(r.iter().all(|v| v.is_finite()));
}

#[test]
fn consistent_tangent_matches_finite_differences_where_symmetric() {
    // Compare the symmetrised exact Jacobian with finite differences of the force: the
    // symmetric part of the FD Jacobian must match (before projection, so use a state
    // where the tangent is definite apart from the rigid modes).
    let k1 = unit_stiffness(1.0, 1.0);
    let h = 1.0;
    let q = Rotation3::from_axis_angle(&Unit::new_normalize(Vector3::new(0.3, -0.5, 0.8)), 0.9).into_inner();
    let mut u = [0.0; 24];
    for a in 0..8 {
        let x = Vector3::new((a & 1) as f64, ((a >> 1) & 1) as f64, ((a >> 2) & 1) as f64);
        let y = q * (x + 0.05 * Vector3::new((a as f64 * 1.7).sin(), (a as f64 * 2.3).cos(), (a as f64 * 0.7).sin()));
        for c in 0..3 {
            u[3 * a + c] = y[c] - x[c];
        }
    }
    let kt = consistent_tangent(&k1, &u, h, 1.0, false);
    let eps = 1e-6;
    let mut fd = ElementMatrix::zeros();
    for j in 0..24 {
        let (mut up, mut um) = (u, u);
        up[j] += eps;
        um[j] -= eps;
        let (_, fp, _) = element(&k1, &up, h, 1.0);
        let (_, fm, _) = element(&k1, &um, h, 1.0);
        for i in 0..24 {
            fd[(i, j)] = (fp[i] - fm[i]) / (2.0 * eps);
        }
    }
    let (kl, r) = consistent_tangent_local(&k1, &u, h, 1.0);
    let full = to_global(&kl, &r);
    let err_full = (full - fd).norm() / fd.norm();
    assert!(err_full < 1e-6, "exact Jacobian vs FD: {err_full}");
    let fd_sym = 0.5 * (fd + fd.transpose());
    let err = (kt - fd_sym).norm() / fd_sym.norm();
    let plain = (rotated_matrix(&k1, &to_rows(&polar_rotation(&centre_gradient(&u, h))), 1.0) - fd_sym).norm() / fd_sym.norm();
    assert!(err < 1e-6, "consistent tangent vs FD: {err} (R K R^T alone: {plain})");
    assert!(plain > 10.0 * err);
}

#[test]
fn fast_polar_equals_the_reference_newton_and_the_svd() {
    let mut rnd = crate::test_scenes::xorshift(0x2545_f491_4f6c_dd1d);
    let mut fast = 0;
    for _ in 0..2000 {
        let q = Rotation3::from_axis_angle(&Unit::new_normalize(Vector3::new(rnd(), rnd(), rnd())), 6.0 * rnd()).into_inner();
        let a = 0.6 * Matrix3::from_fn(|_, _| rnd());
        let s = Matrix3::identity() + 0.5 * (a + a.transpose());
        let f = q * s;
        let r = polar_rotation(&f);
        let want = polar_rotation_svd(&f);
        assert!((r - want).norm() < 1e-10, "{f}: {r} vs {want}");
        assert!((r - polar_rotation_reference(&f)).norm() < 1e-12);
        assert!((r.transpose() * r - Matrix3::identity()).norm() < 1e-12);
        fast += polar_rotation_newton(&to_rows(&f)).is_some() as usize;
    }
    assert!(fast > 1000, "the Newton path served {fast} of 2000");
}

#[test]
fn rigid_motion_gives_zero_force() {
    let k1 = unit_stiffness(1e4, 2e4);
    let h = 0.1;
    let q = Rotation3::from_axis_angle(&Unit::new_normalize(Vector3::new(0.3, -0.5, 0.8)), 2.5).into_inner();
    let mut u = [0.0; 24];
    for a in 0..8 {
        let x = Vector3::new(h * ((a & 1) as f64), h * (((a >> 1) & 1) as f64), h * (((a >> 2) & 1) as f64)) + Vector3::new(1.0, 2.0, 3.0);
        let y = q * x + Vector3::new(0.4, -0.2, 7.0);
        for c in 0..3 {
            u[3 * a + c] = y[c] - x[c];
        }
    }
    let (_, f, e) = element(&k1, &u, h, h);
    let fmax = f.iter().fold(0.0f64, |m, v| m.max(v.abs()));
    assert!(fmax < 1e-9 * 2e4 * h * h, "force {fmax}");
    assert!(e.abs() < 1e-20);
}
