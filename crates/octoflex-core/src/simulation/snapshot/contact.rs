//! Obstacles, grasps and what contact keeps between steps in a state file (version 8 on).
//!
//! The haptics flag and the contact parameters; then per obstacle: its name, shape (a tag
//! and its parameters as validated; a mesh as its closed triangle mesh), friction, motion
//! (fixed, keyframes, driven), pose, the target set for the next step, the last solve's
//! forces by surface point (the next solve's warm start, sorted by point), its grasp (points,
//! offsets in the tool's frame, multipliers) and its haptic model; then the last solve's
//! outcome (reports, active points, iterations, the last CG's info, the grasp multipliers).
//!
//! A mesh obstacle stores its mesh (24 bytes per vertex, 12 per triangle) and rebuilds
//! the closest-point and winding trees from it on reading: the signed distance is not a
//! sampled field but exact queries on those trees, and their construction is a deterministic
//! function of the mesh, so the rebuilt obstacle answers bit for bit the same.

use super::{Reader, SnapshotError, Writer};
use crate::contact::haptics::HapticParts;
use crate::contact::motion::check_rotation;
use crate::contact::{ActiveContact, ContactOutcome, ContactParams, ContactSet, Grasp, HapticModel, MeshSdf, Method, Motion, Obstacle, ObstacleReport, Pose, Shape, ShapeSpec};
use crate::geometry::mesh::TriMesh;
use crate::simulation::simulation::Simulation;
use crate::solver::cg::CgInfo;
use std::collections::HashMap;
use std::sync::Arc;

fn vec3(w: &mut Writer, v: &[f64; 3]) {
    v.iter().for_each(|&x| w.f64(x));
}

fn read_vec3(r: &mut Reader<'_>) -> Result<[f64; 3], SnapshotError> {
    Ok([r.f64()?, r.f64()?, r.f64()?])
}

fn pose(w: &mut Writer, p: &Pose) {
    vec3(w, &p.position);
    p.rotation.iter().for_each(|&x| w.f64(x));
}

fn read_pose(r: &mut Reader<'_>, name: &str) -> Result<Pose, SnapshotError> {
    let position = read_vec3(r)?;
    let mut rotation = [0.0; 9];
    for x in &mut rotation {
        *x = r.f64()?;
    }
    if !position.iter().all(|x| x.is_finite()) {
        return Err(SnapshotError::Invalid(format!("obstacle {name:?} has a non-finite pose")));
    }
    check_rotation(&rotation).map_err(|e| SnapshotError::Invalid(format!("obstacle {name:?}: {e}")))?;
    Ok(Pose { position, rotation })
}

fn shape(w: &mut Writer, s: &Shape) {
    match s {
        Shape::Plane { point, normal } => {
            w.u8(0);
            vec3(w, point);
            vec3(w, normal);
        }
        Shape::Sphere { center, radius } => {
            w.u8(1);
            vec3(w, center);
            w.f64(*radius);
        }
        Shape::Capsule { a, b, radius } => {
            w.u8(2);
            vec3(w, a);
            vec3(w, b);
            w.f64(*radius);
        }
        Shape::Box { lo, hi } => {
            w.u8(3);
            vec3(w, lo);
            vec3(w, hi);
        }
        Shape::Mesh(m) => {
            w.u8(4);
            let mesh = m.mesh();
            w.u64(mesh.vertices.len() as u64);
            mesh.vertices.iter().for_each(|v| vec3(w, v));
            w.u64(mesh.triangles.len() as u64);
            mesh.triangles.iter().flatten().for_each(|&i| w.u32(i));
        }
    }
}

/// The stored shape, validated as [`Obstacle::new`] validates a new one, but kept bit for bit
/// (a plane's normal is not normalised again; a mesh's trees are built from the stored mesh).
fn read_shape(r: &mut Reader<'_>, name: &str) -> Result<Shape, SnapshotError> {
    let bad = |e: crate::contact::ContactError| SnapshotError::Invalid(format!("obstacle {name:?}: {e}"));
    let check = |spec: ShapeSpec| Obstacle::new(name, spec, 0.0, Motion::Fixed, 0.0).map(|_| ()).map_err(bad);
    Ok(match r.u8()? {
        0 => {
            let (point, normal) = (read_vec3(r)?, read_vec3(r)?);
            check(ShapeSpec::Plane { point, normal })?;
            Shape::Plane { point, normal }
        }
        1 => {
            let (center, radius) = (read_vec3(r)?, r.f64()?);
            check(ShapeSpec::Sphere { center, radius })?;
            Shape::Sphere { center, radius }
        }
        2 => {
            let (a, b, radius) = (read_vec3(r)?, read_vec3(r)?, r.f64()?);
            check(ShapeSpec::Capsule { a, b, radius })?;
            Shape::Capsule { a, b, radius }
        }
        3 => {
            let (lo, hi) = (read_vec3(r)?, read_vec3(r)?);
            check(ShapeSpec::Box { lo, hi })?;
            Shape::Box { lo, hi }
        }
        4 => {
            let nv = r.len(24)?;
            let vertices: Vec<[f64; 3]> = (0..nv).map(|_| read_vec3(r)).collect::<Result<_, _>>()?;
            let nt = r.len(12)?;
            let triangles: Vec<[u32; 3]> = (0..nt).map(|_| Ok([r.u32()?, r.u32()?, r.u32()?])).collect::<Result<_, SnapshotError>>()?;
            // The stored mesh passed `TriMesh::new` when the obstacle was made; checking it
            // again keeps a damaged file from building trees over an open or broken mesh.
            let idx: Vec<[i64; 3]> = triangles.iter().map(|t| t.map(|i| i as i64)).collect();
            TriMesh::new(vertices.clone(), &idx).map_err(|source| bad(crate::contact::ContactError::Mesh { name: name.to_string(), source }))?;
            Shape::Mesh(Arc::new(MeshSdf::new(TriMesh { vertices, triangles })))
        }
        t => return Err(SnapshotError::Invalid(format!("obstacle {name:?} has an unknown shape tag {t}"))),
    })
}

fn motion(w: &mut Writer, m: &Motion) {
    match m {
        Motion::Fixed => w.u8(0),
        Motion::Keyframes(k) => {
            w.u8(1);
            w.u64(k.len() as u64);
            k.iter().flatten().for_each(|&x| w.f64(x));
        }
        Motion::Driven => w.u8(2),
    }
}

fn read_motion(r: &mut Reader<'_>, name: &str) -> Result<Motion, SnapshotError> {
    Ok(match r.u8()? {
        0 => Motion::Fixed,
        1 => {
            let n = r.len(32)?;
            let frames = (0..n).map(|_| Ok([r.f64()?, r.f64()?, r.f64()?, r.f64()?])).collect::<Result<Vec<_>, SnapshotError>>()?;
            Motion::keyframes(frames).map_err(|e| SnapshotError::Invalid(format!("obstacle {name:?}: {e}")))?
        }
        2 => Motion::Driven,
        t => return Err(SnapshotError::Invalid(format!("obstacle {name:?} has an unknown motion tag {t}"))),
    })
}

fn vec3s(w: &mut Writer, vs: &[[f64; 3]]) {
    w.u64(vs.len() as u64);
    vs.iter().for_each(|v| vec3(w, v));
}

fn read_vec3s(r: &mut Reader<'_>) -> Result<Vec<[f64; 3]>, SnapshotError> {
    let n = r.len(24)?;
    (0..n).map(|_| read_vec3(r)).collect()
}

fn haptic(w: &mut Writer, m: &HapticModel) {
    let p = m.parts();
    vec3(w, &p.position);
    vec3s(w, &p.normals);
    w.f64s(&p.forces);
    w.f64s(&p.gaps);
    w.f64s(&p.compliance);
    vec3s(w, &p.grasp_forces);
}

fn read_haptic(r: &mut Reader<'_>) -> Result<HapticModel, SnapshotError> {
    let p = HapticParts { position: read_vec3(r)?, normals: read_vec3s(r)?, forces: r.f64s()?, gaps: r.f64s()?, compliance: r.f64s()?, grasp_forces: read_vec3s(r)? };
    let (m, k) = (p.forces.len(), 3 * p.grasp_forces.len());
    if p.normals.len() != m || p.gaps.len() != m || p.compliance.len() != (m + k) * (m + k) {
        return Err(SnapshotError::Invalid("a haptic model's sizes do not match".into()));
    }
    Ok(HapticModel::from_parts(p))
}

fn report(w: &mut Writer, r: &ObstacleReport) {
    w.u64(r.points as u64);
    vec3(w, &r.force);
    w.f64(r.max_penetration);
    w.u64(r.grasped as u64);
}

fn read_report(r: &mut Reader<'_>) -> Result<ObstacleReport, SnapshotError> {
    Ok(ObstacleReport { points: r.u64()? as usize, force: read_vec3(r)?, max_penetration: r.f64()?, grasped: r.u64()? as usize })
}

fn outcome(w: &mut Writer, o: &ContactOutcome) {
    w.u64(o.reports.len() as u64);
    o.reports.iter().for_each(|r| report(w, r));
    w.u64(o.active.len() as u64);
    for a in &o.active {
        w.u64(a.obstacle as u64);
        w.u64(a.point as u64);
        vec3(w, &a.normal);
        vec3(w, &a.force);
        w.f64(a.gap);
        w.u8(a.sticking as u8);
    }
    w.u64(o.iterations as u64);
    w.u8(o.converged as u8);
    w.u64(o.cg_iterations as u64);
    w.u64(o.last_cg.iterations as u64);
    w.f64(o.last_cg.relative_residual);
    w.u8(o.last_cg.converged as u8);
    w.f64s(&o.last_cg.residual_history);
    w.f64(o.tolerance);
    vec3s(w, &o.bilateral);
}

fn read_outcome(r: &mut Reader<'_>, obstacles: usize, points: usize) -> Result<ContactOutcome, SnapshotError> {
    let bad = |m: &str| SnapshotError::Invalid(m.to_string());
    let n = r.len(40)?;
    if n != obstacles {
        return Err(bad("the last contact solve reports on other obstacles"));
    }
    let reports = (0..n).map(|_| read_report(r)).collect::<Result<_, _>>()?;
    let na = r.len(73)?;
    let mut active = Vec::with_capacity(na);
    for _ in 0..na {
        let (obstacle, point) = (r.u64()? as usize, r.u64()? as usize);
        if obstacle >= obstacles || point >= points {
            return Err(bad("a contact refers to a missing obstacle or surface point"));
        }
        active.push(ActiveContact { obstacle, point, normal: read_vec3(r)?, force: read_vec3(r)?, gap: r.f64()?, sticking: r.u8()? != 0 });
    }
    let (iterations, converged, cg_iterations) = (r.u64()? as usize, r.u8()? != 0, r.u64()? as usize);
    let last_cg = CgInfo { iterations: r.u64()? as usize, relative_residual: r.f64()?, converged: r.u8()? != 0, residual_history: r.f64s()? };
    Ok(ContactOutcome { reports, active, iterations, converged, cg_iterations, last_cg, tolerance: r.f64()?, bilateral: read_vec3s(r)? })
}

pub(super) fn write(sim: &Simulation, w: &mut Writer) {
    let set = &sim.contact;
    w.u8(set.haptics_enabled as u8);
    let p = &set.params;
    match p.tolerance {
        None => w.u8(0),
        Some(t) => {
            w.u8(1);
            w.f64(t);
        }
    }
    w.f64(p.stiffness_factor);
    w.u64(p.max_iterations as u64);
    w.u8(match p.method {
        Method::AugmentedLagrangian => 0,
        Method::Penalty => 1,
    });
    w.f64(p.force_tolerance);
    w.u64(set.obstacles.len() as u64);
    for (i, o) in set.obstacles.iter().enumerate() {
        w.str(&o.name);
        shape(w, &o.shape);
        w.f64(o.friction);
        motion(w, &o.motion);
        pose(w, &o.pose);
        match &o.target {
            None => w.u8(0),
            Some((p, v)) => {
                w.u8(1);
                pose(w, p);
                match v {
                    None => w.u8(0),
                    Some(v) => {
                        w.u8(1);
                        vec3(w, v);
                    }
                }
            }
        }
        // Sorted by point: the map's own order is not reproducible.
        let mut warm: Vec<(&u32, &[f64; 3])> = set.warm.get(i).map(|m| m.iter().collect()).unwrap_or_default();
        warm.sort_unstable_by_key(|e| *e.0);
        w.u64(warm.len() as u64);
        for (&point, f) in warm {
            w.u32(point);
            vec3(w, f);
        }
        match set.grasps.get(i).and_then(|g| g.as_ref()) {
            None => w.u8(0),
            Some(g) => {
                w.u8(1);
                w.u64(g.points.len() as u64);
                for ((&point, o), l) in g.points.iter().zip(&g.offsets).zip(&g.lambda) {
                    w.u32(point);
                    vec3(w, o);
                    vec3(w, l);
                }
            }
        }
        match set.haptics.get(i).and_then(|h| h.as_ref()) {
            None => w.u8(0),
            Some(m) => {
                w.u8(1);
                haptic(w, m);
            }
        }
    }
    match &set.last {
        None => w.u8(0),
        Some(o) => {
            w.u8(1);
            outcome(w, o);
        }
    }
}

pub(super) fn read(sim: &mut Simulation, r: &mut Reader<'_>) -> Result<(), SnapshotError> {
    let points = sim.body.surface.vertices.len();
    let mut set = ContactSet { haptics_enabled: r.u8()? != 0, ..Default::default() };
    let tolerance = if r.u8()? != 0 { Some(r.f64()?) } else { None };
    let (stiffness_factor, max_iterations) = (r.f64()?, r.u64()? as usize);
    let method = match r.u8()? {
        0 => Method::AugmentedLagrangian,
        1 => Method::Penalty,
        t => return Err(SnapshotError::Invalid(format!("unknown contact method {t}"))),
    };
    let params = ContactParams { tolerance, stiffness_factor, max_iterations, method, force_tolerance: r.f64()? };
    sim.set_contact_params(params).map_err(|e| SnapshotError::Invalid(e.to_string()))?;
    set.params = params;
    let n = r.len(1)?;
    for _ in 0..n {
        let name = r.string()?;
        let shape = read_shape(r, &name)?;
        let friction = r.f64()?;
        if !(friction.is_finite() && friction >= 0.0) {
            return Err(SnapshotError::Invalid(format!("obstacle {name:?} has friction {friction}")));
        }
        let motion = read_motion(r, &name)?;
        let pose = read_pose(r, &name)?;
        let target = if r.u8()? != 0 {
            let p = read_pose(r, &name)?;
            let v = if r.u8()? != 0 { Some(read_vec3(r)?) } else { None };
            Some((p, v))
        } else {
            None
        };
        let mut o = Obstacle::new(&name, ShapeSpec::Sphere { center: [0.0; 3], radius: 1.0 }, friction, Motion::Fixed, 0.0).map_err(|e| SnapshotError::Invalid(e.to_string()))?;
        o.shape = shape;
        o.motion = motion;
        o.pose = pose;
        o.target = target;
        set.push(o).map_err(|e| SnapshotError::Invalid(e.to_string()))?;
        let nw = r.len(28)?;
        let mut warm = HashMap::with_capacity(nw);
        for _ in 0..nw {
            let p = r.u32()?;
            if p as usize >= points {
                return Err(SnapshotError::Invalid(format!("obstacle {name:?}: a warm-start force on a missing surface point")));
            }
            warm.insert(p, read_vec3(r)?);
        }
        *set.warm.last_mut().expect("pushed") = warm;
        if r.u8()? != 0 {
            let k = r.len(52)?;
            let mut g = Grasp { points: Vec::with_capacity(k), offsets: Vec::with_capacity(k), lambda: Vec::with_capacity(k) };
            for _ in 0..k {
                let p = r.u32()?;
                if p as usize >= points {
                    return Err(SnapshotError::Invalid(format!("obstacle {name:?} grasps a missing surface point")));
                }
                g.points.push(p);
                g.offsets.push(read_vec3(r)?);
                g.lambda.push(read_vec3(r)?);
            }
            *set.grasps.last_mut().expect("pushed") = Some(g);
        }
        if r.u8()? != 0 {
            *set.haptics.last_mut().expect("pushed") = Some(read_haptic(r)?);
        }
    }
    if r.u8()? != 0 {
        set.last = Some(read_outcome(r, n, points)?);
    }
    sim.contact = set;
    Ok(())
}
