//! Several materials in one body (issue 21.3): a material per label of a label image,
//! the fill-weighted mix in the cells shared by labels.

use octoflex_core::*;
use std::sync::Arc;

/// A bar `[0, 1] × [0, 1/4] × [0, 1/4]` in the unit root cube at `Nmax`, as voxels of side
/// `1 / (2 · 2^Nmax)`: label 1 below `x = split` voxels, label 2 above.
fn bar(max_level: u32, split: usize) -> Arc<Body> {
    let n = 2usize << max_level;
    let s = 1.0 / n as f64;
    let dims = [n, n / 4, n / 4];
    let mut index = vec![0u16; dims[0] * dims[1] * dims[2]];
    for i in 0..dims[0] {
        for j in 0..dims[1] {
            for k in 0..dims[2] {
                index[(i * dims[1] + j) * dims[2] + k] = if i < split { 1 } else { 2 };
            }
        }
    }
    let grid = VoxelGrid::new(index, dims, [s / 2.0; 3], [s; 3], vec![1, 2]).unwrap();
    let p = BodyParams { max_level, root: Some(RootCube { origin: [0.0; 3], size: 1.0 }), ..Default::default() };
    Arc::new(Body::new(FillSource::Voxels(grid), &p).unwrap())
}

fn nu0(young: f64) -> Material {
    Material { young, poisson: 0.0, ..Default::default() }
}

/// Fixes `u_x` at `x = 0`, `u_y` at `y = 0`, `u_z` at `z = 0` (no other restraint: with
/// `ν = 0` the uniaxial state is exact), pulls the end `x = 1` by the traction `sigma` as
/// consistent nodal forces, and returns the end displacement.
fn pull(sim: &mut Simulation, sigma: f64) -> f64 {
    let h = sim.body().cell_size(sim.body().max_level());
    sim.fix_box([-1.0; 3], [1e-9, 2.0, 2.0], [true, false, false], [0.0; 3], false).unwrap();
    sim.fix_box([-1.0; 3], [2.0, 1e-9, 2.0], [false, true, false], [0.0; 3], false).unwrap();
    sim.fix_box([-1.0; 3], [2.0, 2.0, 1e-9], [false, false, true], [0.0; 3], false).unwrap();
    // The fine nodes of the end face (on adaptive leaves, points tied to the leaves).
    let per_side = (0.25 / h).round() as usize + 1;
    for j in 0..per_side {
        for k in 0..per_side {
            // Bilinear face cells: a quarter of each adjacent face cell's force per corner.
            let share = |i: usize| if i == 0 || i + 1 == per_side { 0.5 } else { 1.0 };
            let f = sigma * h * h * share(j) * share(k);
            sim.add_force([1.0, j as f64 * h, k as f64 * h], [f, 0.0, 0.0]).unwrap();
        }
    }
    sim.solver.tolerance = 1e-13;
    sim.solve_static().unwrap();
    let u = sim.probe(&[[1.0, 0.125, 0.125]]).unwrap();
    u[0][0]
}

/// With `ν = 0` the bar of two materials (interface on a cell face) is two springs in
/// series: end displacement `σ (L₁/E₁ + L₂/E₂)`, with every law.
#[test]
fn two_material_bar_is_two_springs_in_series() {
    let (e1, e2, sigma) = (1e4, 7e4, 50.0);
    for law in [Law::Linear, Law::Corotational] {
        let mut sim = Simulation::with_materials(bar(3, 6), nu0(e1), &[(2, nu0(e2))]).unwrap();
        sim.set_law(law);
        let got = pull(&mut sim, sigma);
        let want = sigma * (0.375 / e1 + 0.625 / e2);
        // (Corotational: the rotation of a uniaxial stretch is the identity, so the law is
        // the linear one; it solves by Newton to its tolerance.)
        let tol = if law == Law::Linear { 1e-8 } else { 1e-6 };
        eprintln!("{law:?}: series springs relative error {:.2e}", ((got - want) / want).abs());
        assert!(((got - want) / want).abs() < tol, "{law:?}: end displacement {got:e}, series springs {want:e}");
    }
}

/// The interface inside cells: the shared cells mix the stiffnesses by fill; the bar's
/// stiffness stays within 2 % of the series springs'.
#[test]
fn interface_inside_cells_is_within_two_percent() {
    let (e1, e2, sigma) = (1e4, 3e4, 50.0);
    let body = bar(4, 17);
    let lf = body.labels.as_ref().unwrap();
    assert!(!lf.mixed_cells.is_empty(), "the interface cuts cells");
    let mut sim = Simulation::with_materials(body, nu0(e1), &[(2, nu0(e2))]).unwrap();
    assert!(sim.cell_materials().has_mixed_cells());
    let got = pull(&mut sim, sigma);
    let l1 = 17.0 / 32.0;
    let want = sigma * (l1 / e1 + (1.0 - l1) / e2);
    let err = ((got - want) / want).abs();
    eprintln!("interface inside cells: relative error {:.3} %", 100.0 * err);
    assert!(err < 0.02, "end displacement {got:e}, series springs {want:e}: {:.2} %", 100.0 * err);
    assert!(err > 1e-6, "the mix differs from the exact series (the test can fail)");
}

/// Regions whose materials are the default's give the homogeneous body's solution (the
/// leaves at Nmax path against the uniform one).
#[test]
fn equal_regions_match_the_homogeneous_body() {
    let m = Material { poisson: 0.35, ..Default::default() };
    let body = bar(3, 5);
    let mut a = Simulation::new(body.clone(), m).unwrap();
    let mut b = Simulation::with_materials(body, m, &[(2, m)]).unwrap();
    assert!(!b.discretization().is_uniform());
    assert_eq!(a.dofs(), b.dofs());
    for sim in [&mut a, &mut b] {
        sim.fix_box([-1.0; 3], [1e-9, 2.0, 2.0], [true; 3], [0.0; 3], false).unwrap();
        sim.set_gravity([0.0, 0.0, -9.81]).unwrap();
        sim.add_force([1.0, 0.125, 0.125], [0.0, 0.5, -1.0]).unwrap();
        sim.solver.tolerance = 1e-12;
        sim.set_law(Law::Linear);
        sim.solve_static().unwrap();
    }
    let scale = a.displacement().iter().fold(0.0f64, |s, x| s.max(x.abs()));
    let err = a.displacement().iter().zip(b.displacement()).fold(0.0f64, |s, (x, y)| s.max((x - y).abs()));
    assert!(err < 1e-9 * scale, "{err:e} of {scale:e}");
    assert!((a.total_mass() - b.total_mass()).abs() < 1e-12 * a.total_mass());
}

/// A cube with a stiff inclusion: the strain inside the inclusion is lower than in the
/// homogeneous cube, and the total mass counts each label's density.
#[test]
fn stiff_inclusion_lowers_the_strain_inside_it() {
    let n = 32usize;
    let s = 1.0 / n as f64;
    let mut index = vec![0u16; n * n * n];
    for i in 0..n {
        for j in 0..n {
            for k in 0..n {
                let inside = (10..22).contains(&i) && (10..22).contains(&j) && (10..22).contains(&k);
                index[(i * n + j) * n + k] = if inside { 2 } else { 1 };
            }
        }
    }
    let grid = VoxelGrid::new(index, [n, n, n], [s / 2.0; 3], [s; 3], vec![4, 5]).unwrap();
    let p = BodyParams { max_level: 4, root: Some(RootCube { origin: [0.0; 3], size: 1.0 }), ..Default::default() };
    let body = Arc::new(Body::new(FillSource::Voxels(grid), &p).unwrap());
    let soft = Material { young: 1e4, poisson: 0.3, density: 1000.0, ..Default::default() };
    let stiff = Material { young: 1e6, poisson: 0.3, density: 1500.0, ..Default::default() };
    let strain = |regions: &[(i64, Material)]| {
        let mut sim = Simulation::with_materials(body.clone(), soft, regions).unwrap();
        sim.set_law(Law::Linear);
        sim.fix_box([-1.0; 3], [2.0, 2.0, 1e-9], [true; 3], [0.0; 3], false).unwrap();
        let top = sim.nodes_in_box([-1.0, -1.0, 1.0 - 1e-9], [2.0; 3]);
        for &i in &top {
            let p = sim.node_position(i);
            sim.add_force(p, [0.0, 0.0, -1.0]).unwrap();
        }
        sim.solver.tolerance = 1e-10;
        sim.solve_static().unwrap();
        let u = sim.probe(&[[0.5, 0.5, 0.375], [0.5, 0.5, 0.625]]).unwrap();
        ((u[1][2] - u[0][2]) / 0.25, sim.total_mass())
    };
    let (homogeneous, m0) = strain(&[]);
    let (with_inclusion, m1) = strain(&[(5, stiff)]);
    eprintln!("strain inside the inclusion: {with_inclusion:.3e}, homogeneous {homogeneous:.3e}");
    assert!(homogeneous < 0.0);
    assert!(with_inclusion.abs() < 0.2 * homogeneous.abs(), "strain inside: {with_inclusion:e} (homogeneous {homogeneous:e})");
    let inclusion = 0.375f64.powi(3);
    assert!((m1 - (m0 + 500.0 * inclusion)).abs() < 1e-9 * m1, "mass {m1} (homogeneous {m0})");
}

/// Every law runs on a two-material body with cells of both; at a small load they agree
/// with the linear law.
#[test]
fn every_law_runs_on_a_two_material_body() {
    let body = bar(3, 7);
    let soft = Material { young: 2e4, poisson: 0.3, ..Default::default() };
    let stiff = Material { young: 8e4, poisson: 0.4, density: 1200.0, ..Default::default() };
    let mut tips = Vec::new();
    for law in [Law::Linear, Law::Corotational, Law::NeoHookean] {
        let mut sim = Simulation::with_materials(body.clone(), soft, &[(2, stiff)]).unwrap();
        sim.set_law(law);
        sim.fix_box([-1.0; 3], [1e-9, 2.0, 2.0], [true; 3], [0.0; 3], false).unwrap();
        sim.add_force([1.0, 0.125, 0.125], [0.0, 0.0, -1e-3]).unwrap();
        sim.solver.tolerance = 1e-10;
        sim.solve_static().unwrap();
        tips.push(sim.probe(&[[1.0, 0.125, 0.125]]).unwrap()[0][2]);
        // And dynamic steps.
        sim.set_gravity([0.0, 0.0, -9.81]).unwrap();
        for _ in 0..3 {
            sim.step(0.01).unwrap();
        }
        assert!(sim.displacement().iter().all(|x| x.is_finite()), "{law:?}");
    }
    for (law, t) in [Law::Corotational, Law::NeoHookean].iter().zip(&tips[1..]) {
        eprintln!("{law:?}: tip {t:.6e}, linear {:.6e}", tips[0]);
        assert!(((t - tips[0]) / tips[0]).abs() < 1e-3, "{law:?}: tip {t:e}, linear {:e}", tips[0]);
    }
}

/// Adaptive leaves with regions. With every leaf forced to the finest level the solution
/// is the one of the leaves at `Nmax`. Coarse leaves condense their fine cells' mixes: the
/// `ν = 0` bar with the interface on a coarse face keeps the exact series springs on mixed
/// leaves with hanging nodes (the solution lies in the coarse space); cut by the interface, the coarse leaves keep each
/// material's mass and are stiffer than the fine cells (a Galerkin subspace).
#[test]
fn adaptive_leaves_carry_the_materials() {
    let (e1, e2, sigma) = (1e4, 7e4, 50.0);
    let adaptive = |sim: &mut Simulation, min_level: u32| {
        let mut p = AdaptParams::for_body(4, sim.body().cell_size(4));
        p.min_level = min_level;
        p.interval = 0;
        sim.set_adaptive(Some(p)).unwrap();
    };
    let mut sim = Simulation::with_materials(bar(4, 16), nu0(e1), &[(2, nu0(e2))]).unwrap();
    sim.set_law(Law::Linear);
    adaptive(&mut sim, 2);
    let got = pull(&mut sim, sigma);
    let want = sigma * (0.5 / e1 + 0.5 / e2);
    let levels = sim.discretization().leaves().unwrap().histogram();
    eprintln!("adaptive, interface on a coarse face: leaves per level {levels:?}, series springs relative error {:.2e}", ((got - want) / want).abs());
    assert!(levels[3] > 0 && levels[4] > 0 && sim.discretization().has_hanging_nodes(), "mixed levels {levels:?}");
    assert!(((got - want) / want).abs() < 1e-8, "{got:e} vs {want:e}");

    let body = bar(4, 13);
    let soft = Material { young: 2e4, poisson: 0.3, ..Default::default() };
    let stiff = Material { young: 2e5, poisson: 0.3, density: 1700.0, ..Default::default() };
    let run = |min_level: Option<u32>| {
        let mut sim = Simulation::with_materials(body.clone(), soft, &[(2, stiff)]).unwrap();
        sim.set_law(Law::Linear);
        if let Some(l) = min_level {
            adaptive(&mut sim, l);
        }
        sim.fix_box([-1.0; 3], [1e-9, 2.0, 2.0], [true; 3], [0.0; 3], false).unwrap();
        sim.add_force([1.0, 0.125, 0.125], [0.0, 0.0, -1.0]).unwrap();
        sim.solver.tolerance = 1e-12;
        sim.solve_static().unwrap();
        (sim.probe(&[[1.0, 0.125, 0.125]]).unwrap()[0][2], sim.discretization().cells().len(), sim.total_mass())
    };
    let (fine, cells, mass) = run(None);
    let (forced, forced_cells, _) = run(Some(4));
    assert_eq!(forced_cells, cells);
    assert!(((forced - fine) / fine).abs() < 1e-9, "{forced:e} vs {fine:e}");
    let (coarse, coarse_cells, coarse_mass) = run(Some(2));
    eprintln!("adaptive, interface in cells: {coarse_cells} leaves of {cells}, tip {coarse:.4e} vs {fine:.4e}");
    assert!(coarse_cells < cells);
    assert!((coarse_mass - mass).abs() < 1e-12 * mass, "condensation keeps the mass of each material: {coarse_mass} vs {mass}");
    assert!(coarse.abs() < fine.abs() && coarse.abs() > 0.5 * fine.abs(), "coarse {coarse:e} vs fine {fine:e}");
}

/// Save and restore: the label fills and the regions round-trip, and the run continues bit
/// for bit.
#[test]
fn two_material_state_restores_bit_for_bit() {
    let body = bar(3, 7);
    let soft = Material { young: 2e4, poisson: 0.3, rayleigh_stiffness: 0.01, rayleigh_mass: 0.2, ..Default::default() };
    let stiff = Material { young: 8e4, poisson: 0.4, density: 1200.0, ..Default::default() };
    for law in [Law::Corotational, Law::NeoHookean] {
        let mut a = Simulation::with_materials(body.clone(), soft, &[(2, stiff)]).unwrap();
        a.set_law(law);
        a.fix_box([-1.0; 3], [1e-9, 2.0, 2.0], [true; 3], [0.0; 3], false).unwrap();
        a.set_gravity([0.0, 0.0, -9.81]).unwrap();
        for _ in 0..4 {
            a.step(0.01).unwrap();
        }
        let bytes = a.to_bytes();
        let mut b = Simulation::from_bytes(&bytes).unwrap();
        assert_eq!(b.to_bytes(), bytes);
        assert_eq!(b.regions().len(), 1);
        assert_eq!(b.regions()[0].0, 2);
        assert_eq!(b.regions()[0].1, stiff);
        assert_eq!(b.body().labels, a.body().labels);
        for k in 0..4 {
            a.step(0.01).unwrap();
            b.step(0.01).unwrap();
            assert!(a.displacement().iter().zip(b.displacement()).all(|(x, y)| x.to_bits() == y.to_bits()), "{law:?} step {k}");
        }
    }
}

/// Regions that cannot apply are refused with the reason.
#[test]
fn bad_regions_are_refused() {
    let body = bar(3, 7);
    let m = Material::default();
    let err = |r: &[(i64, Material)], b: &Arc<Body>| Simulation::with_materials(b.clone(), m, r).err().expect("refused").to_string();
    assert!(err(&[(9, m)], &body).contains("not in the body"));
    assert!(err(&[(0, m)], &body).contains("not in the body"));
    assert!(err(&[(2, m), (2, m)], &body).contains("two regions"));
    assert!(err(&[(2, Material { young: -1.0, ..m })], &body).contains("young"));
    assert!(err(&[(2, Material { poisson: 0.5, ..m })], &body).contains("poisson"));
    assert!(err(&[(2, Material { rayleigh_mass: 1.0, ..m })], &body).contains("damping"));
    let p = BodyParams { max_level: 3, root: Some(RootCube { origin: [0.0; 3], size: 1.0 }), ..Default::default() };
    let plain = Arc::new(Body::new(FillSource::Box { lo: [0.0; 3], hi: [0.5; 3] }, &p).unwrap());
    assert!(err(&[(1, m)], &plain).contains("label image"));
}
