//! Save and restore with contact (state file version 8): obstacles of every shape and
//! motion, the contact multipliers, a held grasp and the haptic models are part of the
//! state, so a run saved while a tool presses (or holds) the body continues bit for bit;
//! files of version 7 (before contact was saved) still load.

use octoflex_core::contact::{Motion, ShapeSpec};
use octoflex_core::*;
use std::sync::Arc;

const DT: f64 = 0.01;

/// A 10 cm, 1 kg cube on a floor with friction, a sphere tool above its top, a closed mesh
/// (a faceted ball) touching its +x face and a capsule on keyframes coming at its −x face.
fn pressed_cube(adaptive: bool) -> Simulation {
    let side = 0.1;
    let p = BodyParams { max_level: 3, root: Some(RootCube { origin: [0.0; 3], size: side }), ..Default::default() };
    let body = Arc::new(Body::new(FillSource::Box { lo: [0.0; 3], hi: [side; 3] }, &p).unwrap());
    let mat = Material { young: 1e5, poisson: 0.3, density: 1000.0, rayleigh_mass: 0.1, rayleigh_stiffness: 0.01 };
    let mut sim = Simulation::new(body, mat).unwrap();
    if adaptive {
        sim.set_adaptive(Some(AdaptParams { min_level: 2, max_level: 3, ..AdaptParams::for_body(3, side / 8.0) })).unwrap();
    }
    sim.set_gravity([0.0, 0.0, -9.81]).unwrap();
    sim.set_haptics(true);
    sim.add_obstacle("floor", ShapeSpec::Plane { point: [0.0, 0.0, -1e-6], normal: [0.0, 0.0, 1.0] }, 0.3, Motion::Fixed).unwrap();
    sim.add_obstacle("tool", ShapeSpec::Sphere { center: [0.05, 0.05, 0.13], radius: 0.03 }, 0.2, Motion::Driven).unwrap();
    let (v, t) = uv_sphere(0.05, 24, 12, [0.1495, 0.05, 0.05]);
    sim.add_obstacle("ball", ShapeSpec::Mesh { vertices: v, triangles: t }, 0.1, Motion::Fixed).unwrap();
    let frames = Motion::keyframes(vec![[0.0, -0.03, 0.05, 0.05], [0.3, -0.0095, 0.05, 0.05]]).unwrap();
    sim.add_obstacle("rod", ShapeSpec::Capsule { a: [-0.03, 0.02, 0.05], b: [-0.03, 0.08, 0.05], radius: 0.01 }, 0.0, frames).unwrap();
    sim
}

fn same_bits(a: &[f64], b: &[f64]) -> bool {
    a.len() == b.len() && a.iter().zip(b).all(|(x, y)| x.to_bits() == y.to_bits())
}

/// Steps `a` and `b` with the same tool poses and checks they stay equal bit for bit:
/// state vectors, contact reports, tool forces, haptic models.
fn continue_together(a: &mut Simulation, b: &mut Simulation, tool: &str, pose: impl Fn(usize) -> [f64; 3], steps: usize, what: &str) {
    for k in 0..steps {
        for s in [&mut *a, &mut *b] {
            s.set_obstacle_pose(tool, pose(k), None, None).unwrap();
        }
        let ia = a.step(DT).unwrap();
        let ib = b.step(DT).unwrap();
        assert_eq!(ia.iterations, ib.iterations, "{what} step {k}");
        assert!(same_bits(a.displacement(), b.displacement()), "{what} step {k}: u differs");
        assert!(same_bits(a.velocity(), b.velocity()), "{what} step {k}: v differs");
        for name in a.obstacle_names() {
            assert_eq!(a.contact_report(&name).unwrap(), b.contact_report(&name).unwrap(), "{what} step {k}: {name}");
            assert_eq!(a.obstacle(&name).unwrap().pose, b.obstacle(&name).unwrap().pose, "{what} step {k}: {name}");
        }
        assert_eq!(a.haptic_model(tool).unwrap(), b.haptic_model(tool).unwrap(), "{what} step {k}: haptic model");
    }
    assert_eq!(a.to_bytes(), b.to_bytes(), "{what}: the two runs end in the same state");
}

#[test]
fn run_saved_while_a_tool_presses_continues_bit_for_bit() {
    for adaptive in [false, true] {
        let what = if adaptive { "adaptive" } else { "uniform" };
        let mut a = pressed_cube(adaptive);
        let press = |k: usize| [0.05, 0.05, 0.1305 - 2e-4 * (k as f64 + 1.0)];
        for k in 0..20 {
            if k >= 10 {
                a.set_obstacle_pose("tool", press(k - 10), None, None).unwrap();
            }
            a.step(DT).unwrap();
        }
        // Mid-press: the tool, the floor, the ball carry forces; a target is set, not stepped.
        for name in ["tool", "floor", "ball"] {
            assert!(a.contact_report(name).unwrap().points > 0, "{what}: {name} not in contact when saved");
        }
        a.set_obstacle_pose("tool", press(10), None, None).unwrap();
        let bytes = a.to_bytes();
        let mut b = Simulation::from_bytes(&bytes).unwrap();
        assert_eq!(b.to_bytes(), bytes, "{what}: a restored state saves to the same bytes");
        assert_eq!(b.obstacle_names(), a.obstacle_names());
        assert_eq!(b.tool_force("tool").unwrap(), a.tool_force("tool").unwrap(), "{what}: the last solve's report, restored");
        assert_eq!(b.haptic_model("tool").unwrap(), a.haptic_model("tool").unwrap());
        assert_eq!(b.obstacle("rod").unwrap().motion, a.obstacle("rod").unwrap().motion);
        assert_eq!(b.contact_params(), a.contact_params());
        // The rod reaches the −x face on its keyframes during the continuation.
        continue_together(&mut a, &mut b, "tool", |k| press(11 + k), 15, what);
        assert!(a.contact_report("rod").unwrap().points > 0, "{what}: the rod never touched");
    }
}

#[test]
fn run_saved_while_a_grasp_holds_continues_bit_for_bit() {
    let side = 0.1;
    let p = BodyParams { max_level: 3, root: Some(RootCube { origin: [0.0; 3], size: side }), ..Default::default() };
    let body = Arc::new(Body::new(FillSource::Box { lo: [0.0; 3], hi: [side; 3] }, &p).unwrap());
    let mat = Material { young: 1e5, poisson: 0.3, density: 1000.0, rayleigh_mass: 0.0, rayleigh_stiffness: 0.01 };
    let mut a = Simulation::new(body, mat).unwrap();
    a.set_gravity([0.0, 0.0, -9.81]).unwrap();
    a.set_haptics(true);
    a.add_obstacle("floor", ShapeSpec::Plane { point: [0.0, 0.0, -1e-6], normal: [0.0, 0.0, 1.0] }, 0.3, Motion::Fixed).unwrap();
    a.add_obstacle("jaws", ShapeSpec::Box { lo: [0.02, 0.02, 0.1005], hi: [0.08, 0.08, 0.12] }, 0.0, Motion::Driven).unwrap();
    for _ in 0..20 {
        a.step(DT).unwrap();
    }
    let n = a.grasp("jaws").unwrap();
    let z0 = a.obstacle("jaws").unwrap().pose.position[2];
    // Lift at 2 cm/s, turning slowly about z (the offsets live in the tool's frame).
    let pose = |k: usize| -> ([f64; 3], [f64; 9]) {
        let (z, th) = (z0 + 2e-4 * (k as f64 + 1.0), 0.01 * (k as f64 + 1.0));
        ([0.05, 0.05, z], [th.cos(), -th.sin(), 0.0, th.sin(), th.cos(), 0.0, 0.0, 0.0, 1.0])
    };
    for k in 0..12 {
        let (x, r) = pose(k);
        a.set_obstacle_pose("jaws", x, Some(r), None).unwrap();
        a.step(DT).unwrap();
    }
    let bytes = a.to_bytes();
    let mut b = Simulation::from_bytes(&bytes).unwrap();
    assert_eq!(b.to_bytes(), bytes, "a restored state saves to the same bytes");
    assert_eq!(b.grasped_points("jaws").unwrap(), n, "the grasp, restored");
    assert!(b.haptic_model("jaws").unwrap().grasped() == n);
    for k in 12..24 {
        let (x, r) = pose(k);
        for s in [&mut a, &mut b] {
            s.set_obstacle_pose("jaws", x, Some(r), None).unwrap();
        }
        let (ia, ib) = (a.step(DT).unwrap(), b.step(DT).unwrap());
        assert_eq!(ia.iterations, ib.iterations, "step {k}");
        assert!(same_bits(a.displacement(), b.displacement()), "step {k}: u differs");
        assert!(same_bits(a.velocity(), b.velocity()), "step {k}: v differs");
        assert_eq!(a.tool_force("jaws").unwrap(), b.tool_force("jaws").unwrap(), "step {k}");
        assert_eq!(a.haptic_model("jaws").unwrap(), b.haptic_model("jaws").unwrap(), "step {k}");
    }
    // Released in both: still the same.
    assert_eq!(a.release("jaws").unwrap(), n);
    assert_eq!(b.release("jaws").unwrap(), n);
    for _ in 0..3 {
        a.step(DT).unwrap();
        b.step(DT).unwrap();
    }
    assert!(same_bits(a.displacement(), b.displacement()));
    assert_eq!(a.to_bytes(), b.to_bytes());
}

fn fnv1a(bytes: &[u8]) -> u64 {
    let mut h = 0xcbf2_9ce4_8422_2325u64;
    for &b in bytes {
        h ^= b as u64;
        h = h.wrapping_mul(0x0000_0100_0000_01b3);
    }
    h
}

/// A version 7 file (the same layout without the contact section at the end) still loads,
/// without obstacles; a future version is refused with its number.
#[test]
fn version_7_files_load_and_the_size_of_contact() {
    let plain = {
        let p = BodyParams { max_level: 3, root: Some(RootCube { origin: [0.0; 3], size: 0.1 }), ..Default::default() };
        let body = Arc::new(Body::new(FillSource::Box { lo: [0.0; 3], hi: [0.1; 3] }, &p).unwrap());
        let mut s = Simulation::new(body, Material::default()).unwrap();
        s.set_gravity([0.0, 0.0, -9.81]).unwrap();
        s.fix_box([-1.0; 3], [1.0, 1.0, 0.01], [true; 3], [0.0; 3], false).unwrap();
        s.step(DT).unwrap();
        s
    };
    let v8 = plain.to_bytes();
    // Without obstacles the contact section is 36 bytes: flags, parameters, 0 obstacles, no outcome.
    let payload = &v8[20..v8.len() - 8 - 36];
    let mut v7 = b"OCTOFLEX".to_vec();
    v7.extend_from_slice(&7u32.to_le_bytes());
    v7.extend_from_slice(&(payload.len() as u64).to_le_bytes());
    v7.extend_from_slice(payload);
    v7.extend_from_slice(&fnv1a(payload).to_le_bytes());
    let old = Simulation::from_bytes(&v7).unwrap();
    assert_eq!(old.to_bytes(), v8, "a version 7 file reads as the same state, saved as version 8");
    let mut future = v8.clone();
    future[8..12].copy_from_slice(&9u32.to_le_bytes());
    let e = Simulation::from_bytes(&future).err().unwrap();
    assert_eq!(e, SnapshotError::Version(9));
    assert!(e.to_string().contains("version 9"), "{e}");

    // What contact adds to a state file (printed for the docs): the same state without
    // its obstacles against with them, before the first step and pressed.
    let mut sim = pressed_cube(false);
    let without = |s: &Simulation| {
        let mut c = Simulation::from_bytes(&s.to_bytes()).unwrap();
        for name in c.obstacle_names() {
            c.remove_obstacle(&name).unwrap();
        }
        c.to_bytes().len()
    };
    let bare = sim.to_bytes().len() - without(&sim);
    for k in 0..15 {
        sim.set_obstacle_pose("tool", [0.05, 0.05, 0.1305 - 2e-4 * k as f64], None, None).unwrap();
        sim.step(DT).unwrap();
    }
    let full = sim.to_bytes().len();
    let pressed = full - without(&sim);
    let (nv, nt) = match &sim.obstacle("ball").unwrap().shape {
        octoflex_core::contact::Shape::Mesh(m) => (m.mesh().vertices.len(), m.mesh().triangles.len()),
        _ => (0, 0),
    };
    let models: usize = sim.obstacle_names().iter().filter_map(|n| sim.haptic_model(n).ok()).map(|m| 8 * m.compliance.len()).sum();
    let warm: usize = sim.obstacle_names().iter().map(|n| sim.contact_report(n).unwrap().points).sum();
    eprintln!(
        "state file of a level 3 cube ({} DOFs): {full} bytes pressed; its 4 obstacles add {bare} bytes before the first step (the mesh ball {} of them: {nv} vertices, {nt} triangles) and {pressed} bytes pressed ({warm} points carrying forces, haptic models' W {models} bytes)",
        sim.dofs(),
        24 * nv + 12 * nt,
    );
    assert!(pressed > bare && bare > 24 * nv + 12 * nt);
}
