//! The constraint rules and the adaptive leaves in a state file (version 5 on).
//!
//! Rules: a count, then per rule a tag (0 box, 1 keys, 2 surface vertices) and its data.
//! Adaptive: a flag; then the parameters, the regions (forced, held, springs', forces'),
//! the step count and the leaves `(level, key)`. The rest of the file (constraints, loads,
//! state vectors) is on those leaves' DOF nodes.

use super::{Reader, SnapshotError, Writer};
use crate::assembly::coarse_material::{CoarseMaterial, CondensationCache};
use crate::discretization::{Discretization, Leaf, LeafSet};
use crate::simulation::adaptivity::{AdaptParams, AdaptiveState, ForcedLevel};
use crate::simulation::constraints::FixRule;
use crate::simulation::simulation::Simulation;

fn axes(w: &mut Writer, a: [bool; 3]) {
    w.u8(a[0] as u8 | (a[1] as u8) << 1 | (a[2] as u8) << 2);
}

fn read_axes(r: &mut Reader<'_>) -> Result<[bool; 3], SnapshotError> {
    let b = r.u8()?;
    Ok([b & 1 != 0, b & 2 != 0, b & 4 != 0])
}

fn vec3(w: &mut Writer, v: [f64; 3]) {
    v.iter().for_each(|&x| w.f64(x));
}

fn read_vec3(r: &mut Reader<'_>) -> Result<[f64; 3], SnapshotError> {
    Ok([r.f64()?, r.f64()?, r.f64()?])
}

fn region(w: &mut Writer, f: &ForcedLevel) {
    vec3(w, f.lo);
    vec3(w, f.hi);
    w.u32(f.level);
    match f.interior {
        None => w.u8(0),
        Some(l) => {
            w.u8(1);
            w.u32(l);
        }
    }
}

fn read_region(r: &mut Reader<'_>) -> Result<ForcedLevel, SnapshotError> {
    let (lo, hi, level) = (read_vec3(r)?, read_vec3(r)?, r.u32()?);
    let interior = if r.u8()? != 0 { Some(r.u32()?) } else { None };
    Ok(ForcedLevel { lo, hi, level, interior })
}

fn regions(w: &mut Writer, fs: &[ForcedLevel]) {
    w.u64(fs.len() as u64);
    fs.iter().for_each(|f| region(w, f));
}

fn read_regions(r: &mut Reader<'_>) -> Result<Vec<ForcedLevel>, SnapshotError> {
    let n = r.len(53)?;
    (0..n).map(|_| read_region(r)).collect()
}

pub(super) fn write(sim: &Simulation, w: &mut Writer) {
    w.u64(sim.fix_rules.len() as u64);
    for rule in &sim.fix_rules {
        match rule {
            FixRule::Box { lo, hi, axes: a, value } => {
                w.u8(0);
                vec3(w, *lo);
                vec3(w, *hi);
                axes(w, *a);
                vec3(w, *value);
            }
            FixRule::Keys { keys, axes: a, value } => {
                w.u8(1);
                w.u64(keys.len() as u64);
                keys.iter().for_each(|&k| w.u64(k));
                axes(w, *a);
                vec3(w, *value);
            }
            FixRule::Surface { vertices, axes: a } => {
                w.u8(2);
                w.u64(vertices.len() as u64);
                vertices.iter().for_each(|&v| w.u64(v as u64));
                axes(w, *a);
            }
        }
    }
    let Some(a) = &sim.adaptive else {
        w.u8(0);
        return;
    };
    w.u8(1);
    let p = &a.params;
    w.u32(p.min_level);
    w.u32(p.max_level);
    for x in [p.refine_strain, p.coarsen_strain, p.rate_time, p.coarsen_tolerance, p.min_change_fraction] {
        w.f64(x);
    }
    w.u64(p.max_changes as u64);
    w.u64(p.interval as u64);
    w.u8((p.coarse_material == CoarseMaterial::Condensation) as u8);
    match p.fixed_level {
        None => w.u8(0),
        Some(l) => {
            w.u8(1);
            w.u32(l);
        }
    }
    regions(w, &a.forced);
    regions(w, &a.held);
    w.u64(a.spring_regions.len() as u64);
    for (id, f) in &a.spring_regions {
        w.u64(*id as u64);
        region(w, f);
    }
    regions(w, &a.force_regions);
    w.u64(a.steps as u64);
    let leaves = sim.disc.leaves().expect("adaptive leaves");
    w.u64(leaves.leaves.len() as u64);
    for l in &leaves.leaves {
        w.u32(l.level);
        w.u64(l.key);
    }
}

pub(super) fn read(sim: &mut Simulation, r: &mut Reader<'_>) -> Result<(), SnapshotError> {
    let bad = |m: &str| SnapshotError::Invalid(m.to_string());
    let n = r.len(1)?;
    for _ in 0..n {
        let rule = match r.u8()? {
            0 => FixRule::Box { lo: read_vec3(r)?, hi: read_vec3(r)?, axes: read_axes(r)?, value: read_vec3(r)? },
            1 => {
                let k = r.len(8)?;
                let keys = (0..k).map(|_| r.u64()).collect::<Result<_, _>>()?;
                FixRule::Keys { keys, axes: read_axes(r)?, value: read_vec3(r)? }
            }
            2 => {
                let k = r.len(8)?;
                let vertices = (0..k).map(|_| r.u64().map(|v| v as usize)).collect::<Result<_, _>>()?;
                FixRule::Surface { vertices, axes: read_axes(r)? }
            }
            _ => return Err(bad("an unknown constraint rule")),
        };
        sim.fix_rules.push(rule);
    }
    if r.u8()? == 0 {
        return Ok(());
    }
    let nmax = sim.body.max_level();
    let mut p = AdaptParams::for_body(nmax, sim.body.cell_size(nmax));
    p.min_level = r.u32()?;
    p.max_level = r.u32()?;
    p.refine_strain = r.f64()?;
    p.coarsen_strain = r.f64()?;
    p.rate_time = r.f64()?;
    p.coarsen_tolerance = r.f64()?;
    p.min_change_fraction = r.f64()?;
    p.max_changes = r.u64()? as usize;
    p.interval = r.u64()? as usize;
    p.coarse_material = if r.u8()? != 0 { CoarseMaterial::Condensation } else { CoarseMaterial::FillRatio };
    p.fixed_level = if r.u8()? != 0 { Some(r.u32()?) } else { None };
    if p.min_level > p.max_level || p.max_level > nmax {
        return Err(bad("adaptive levels outside the body's"));
    }
    let forced = read_regions(r)?;
    let held = read_regions(r)?;
    let ns = r.len(61)?;
    let spring_regions = (0..ns).map(|_| Ok((r.u64()? as usize, read_region(r)?))).collect::<Result<_, SnapshotError>>()?;
    let force_regions = read_regions(r)?;
    let steps = r.u64()? as usize;
    let nl = r.len(12)?;
    let mut leaves = Vec::with_capacity(nl);
    for _ in 0..nl {
        let (level, key) = (r.u32()?, r.u64()?);
        if level > nmax || sim.body.octree.find(level, key).is_none() {
            return Err(bad("a leaf is not an active cell of the body"));
        }
        leaves.push(Leaf { level, key });
    }
    let set = LeafSet::new(nmax, leaves);
    if !set.covers_exactly_once(&sim.body.octree) {
        return Err(bad("the leaves do not cover the body's fine cells once"));
    }
    sim.adaptive = Some(AdaptiveState { params: p, cache: CondensationCache::default(), forced, held, spring_regions, force_regions, steps, surface_ties: Vec::new() });
    sim.install(Discretization::adaptive(sim.body.clone(), set));
    Ok(())
}
