//! The rendering level N_Rend: truncated surfaces, the error bound, and the camera choice.

use octoflex_core::*;
use std::sync::Arc;

fn sphere_body(level: u32) -> Arc<Body> {
    let (v, f) = uv_sphere(0.4, 64, 32, [0.51, 0.49, 0.5]);
    let (m, r) = TriMesh::new(v, &f).unwrap();
    Arc::new(Body::new(FillSource::Mesh(m, r), &BodyParams { max_level: level, ..Default::default() }).unwrap())
}

fn nodal<F: Fn([f64; 3]) -> [f64; 3]>(body: &Body, f: F) -> Vec<f64> {
    (0..body.node_count()).flat_map(|i| f(body.node_position(i))).collect()
}

fn affine(x: [f64; 3]) -> [f64; 3] {
    [0.01 + 0.2 * x[0] - 0.1 * x[1] + 0.05 * x[2], -0.02 + 0.03 * x[0] + 0.15 * x[1], 0.005 - 0.07 * x[0] + 0.02 * x[1] - 0.12 * x[2]]
}

/// A smooth bending field with fine-scale ripples (non-trivial details at every level).
fn wavy(x: [f64; 3]) -> [f64; 3] {
    let b = 0.15 * (x[0] - 0.5) * (x[0] - 0.5);
    let r = 0.004 * (37.0 * x[0] + 11.0 * x[1]).sin() * (23.0 * x[2]).cos();
    [r, 0.5 * r, -b + r]
}

fn dist(a: [f64; 3], b: [f64; 3]) -> f64 {
    ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)).sqrt()
}

#[test]
fn affine_displacement_is_exact_at_every_level() {
    let body = sphere_body(4);
    let levels = SurfaceLevels::new(&body);
    let u = nodal(&body, affine);
    // The pyramid reproduces the affine field on every vertex of every level.
    let pyr = levels.pyramid(&u);
    let h = body.cell_size(body.max_level());
    for (l, vals) in pyr.iter().enumerate() {
        let lv = &body.hierarchy.levels[l];
        for (i, &k) in lv.keys.iter().enumerate() {
            let c = unpack_key(k);
            let x = std::array::from_fn(|a| body.root.origin[a] + c[a] as f64 * h);
            let want = affine(x);
            for a in 0..3 {
                assert!((vals[3 * i + a] - want[a]).abs() < 1e-12, "level {l} vertex {i}: {} vs {}", vals[3 * i + a], want[a]);
            }
        }
    }
    let full = levels.surface_at_level(&body, &u, body.max_level()).unwrap();
    for l in 0..=body.max_level() {
        let s = levels.surface_at_level(&body, &u, l).unwrap();
        let err = s.iter().zip(&full).map(|(a, b)| dist(*a, *b)).fold(0.0, f64::max);
        assert!(err < 1e-12, "level {l}: affine field not reproduced, error {err}");
    }
    // The restricted pyramid agrees with the full one where it is computed (it is what the
    // camera surface reads).
    let (part, computed) = levels.pyramid_for_surface(&u);
    assert!(computed > 0 && computed < pyr.iter().map(|p| p.len() / 3).sum::<usize>());
    for (a, b) in part.iter().zip(&pyr) {
        for (x, y) in a.iter().zip(b) {
            assert!(*x == 0.0 || x == y);
        }
    }
    // And every detail vanishes, so a camera picks the coarsest level everywhere.
    let (bounds, _) = levels.error_bounds(&body, &u, &pyr);
    assert!(bounds.iter().all(|&b| b < 1e-12));
}

#[test]
fn full_level_is_the_deformed_surface_bit_for_bit() {
    let body = sphere_body(4);
    let levels = SurfaceLevels::new(&body);
    let mut sim = Simulation::new(body.clone(), Material { young: 3e4, poisson: 0.4, density: 1000.0, ..Default::default() }).unwrap();
    let u = nodal(&body, wavy);
    sim.set_state(&u, &vec![0.0; u.len()], 0.0).unwrap();
    let full = levels.surface_at_level(&body, &u, body.max_level()).unwrap();
    let same = full.iter().zip(sim.deformed_surface()).all(|(a, b)| *a == b);
    assert!(same, "the level-Nmax surface differs from deformed_surface");
}

#[test]
fn truncation_error_is_within_the_detail_bound() {
    let body = sphere_body(5);
    let levels = SurfaceLevels::new(&body);
    let u = nodal(&body, wavy);
    let pyr = levels.pyramid(&u);
    let (bounds, _) = levels.error_bounds(&body, &u, &pyr);
    let nmax = body.max_level() as usize;
    let full = levels.surface_at_level(&body, &u, nmax as u32).unwrap();
    let mut worst_coarse: f64 = 0.0;
    for l in 0..=nmax {
        let s = levels.surface_at_level(&body, &u, l as u32).unwrap();
        for (i, (a, b)) in s.iter().zip(&full).enumerate() {
            let e = dist(*a, *b);
            let bound = bounds[i * (nmax + 1) + l];
            assert!(e <= bound * (1.0 + 1e-9) + 1e-14, "level {l} vertex {i}: error {e} over the bound {bound}");
            if l == 0 {
                worst_coarse = worst_coarse.max(e);
            }
        }
    }
    // The field is not affine: the coarse surface really differs (the test can fail).
    assert!(worst_coarse > 1e-3, "coarsest error {worst_coarse}");
}

#[test]
fn camera_surface_is_within_tolerance_on_visible_vertices() {
    let body = sphere_body(5);
    let levels = SurfaceLevels::new(&body);
    let u = nodal(&body, wavy);
    let nmax = body.max_level();
    let full = levels.surface_at_level(&body, &u, nmax).unwrap();
    // Close camera looking at one side of the sphere (the -y side), narrow view.
    let cam = Camera { position: [0.5, -0.6, 0.55], forward: [0.0, 1.0, -0.05], up: [0.0, 0.0, 1.0], fov_y_degrees: 40.0, height_px: 800.0, width_px: 800.0 };
    let params = RenderParams::default();
    let out = levels.surface_for_camera(&body, &u, &cam, &params).unwrap();
    let frame = cam.frame().unwrap();
    let mut checked = 0;
    for i in 0..full.len() {
        let e = dist(out.positions[i], full[i]);
        assert!(e <= out.bound[i] * (1.0 + 1e-9) + 1e-14);
        if out.visible[i] {
            let (a, b) = (frame.project(out.positions[i]), frame.project(full[i]));
            let px = ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2)).sqrt();
            assert!(px <= params.tolerance_px, "visible vertex {i} is {px} px off");
            checked += 1;
        } else {
            assert_eq!(out.levels[i] as u32, params.hidden_level);
        }
    }
    let s = &out.stats;
    assert!(checked > 100 && s.visible < s.vertices / 2, "visible {} of {}", s.visible, s.vertices);
    assert!(s.at_full_level < s.vertices, "some vertices must be coarser than Nmax");
    assert!(s.work_saved() > 0.3, "work saved {}", s.work_saved());
    assert!(s.values_read < s.values_read_full);
    assert_eq!(s.per_level.iter().sum::<usize>(), s.vertices);
    // Far away: the whole body is a few pixels, every vertex coarse.
    let far = Camera { position: [0.5, -200.0, 0.5], ..cam };
    let out = levels.surface_for_camera(&body, &u, &far, &params).unwrap();
    assert_eq!(out.stats.at_full_level, 0);
    assert!(out.levels.iter().all(|&l| (l as u32) < nmax));
}

#[test]
fn camera_is_validated() {
    let body = sphere_body(3);
    let levels = SurfaceLevels::new(&body);
    let u = vec![0.0; 3 * body.node_count()];
    let good = Camera::look_at([0.5, -2.0, 0.5], [0.5, 0.5, 0.5], 45.0, 600.0);
    assert!(levels.surface_for_camera(&body, &u, &good, &RenderParams::default()).is_ok());
    let bad = [
        Camera { fov_y_degrees: 0.0, ..good },
        Camera { fov_y_degrees: 180.0, ..good },
        Camera { fov_y_degrees: f64::NAN, ..good },
        Camera { height_px: 0.0, ..good },
        Camera { width_px: -3.0, ..good },
        Camera { position: [f64::NAN, 0.0, 0.0], ..good },
        Camera { forward: [0.0; 3], ..good },
    ];
    for c in bad {
        assert!(matches!(levels.surface_for_camera(&body, &u, &c, &RenderParams::default()), Err(RenderError::Camera(_))), "{c:?}");
    }
    assert!(matches!(levels.surface_for_camera(&body, &u[1..], &good, &RenderParams::default()), Err(RenderError::Body(BodyError::Displacement { .. }))));
    let p = RenderParams { tolerance_px: 0.0, ..Default::default() };
    assert!(matches!(levels.surface_for_camera(&body, &u, &good, &p), Err(RenderError::Params(_))));
    assert!(matches!(levels.surface_at_level(&body, &u, 9), Err(BodyError::SurfaceLevel { .. })));
}

#[test]
fn camera_surface_equals_the_levels_it_reports() {
    // The restricted pyramid must give the same positions as the full one at each
    // vertex's level.
    let body = sphere_body(5);
    let levels = SurfaceLevels::new(&body);
    let u = nodal(&body, wavy);
    let cam = Camera::look_at([0.5, -1.2, 0.6], [0.5, 0.5, 0.5], 45.0, 500.0);
    let out = levels.surface_for_camera(&body, &u, &cam, &RenderParams::default()).unwrap();
    let per: Vec<Vec<[f64; 3]>> = (0..=body.max_level()).map(|l| levels.surface_at_level(&body, &u, l).unwrap()).collect();
    let mut used = std::collections::BTreeSet::new();
    for (i, p) in out.positions.iter().enumerate() {
        let l = out.levels[i] as usize;
        used.insert(l);
        assert_eq!(*p, per[l][i], "vertex {i} at level {l}");
    }
    assert!(used.len() >= 2, "levels used {used:?}");
}
