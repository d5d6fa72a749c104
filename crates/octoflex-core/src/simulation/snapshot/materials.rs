//! The body's label fills and the material regions in a state file (version 7 on).
//!
//! A kind (0 none, 1 a label image, 2 the regions of a mesh's shells); with label fills:
//! the labels and their voxel counts, the voxel volume and the image sides touched (1), or
//! the labels and their volumes (2); then the label index of every fine cell and the mixed
//! cells' parts.
//! Then the regions: a count, per region its label value and material (E, ν, ρ and the
//! two damping coefficients), bit for bit.

use super::{Reader, SnapshotError, Writer};
use crate::fem::Material;
use crate::body::Body;
use crate::geometry::voxels::LabelFills;
use crate::simulation::simulation::Simulation;

fn material(w: &mut Writer, m: &Material) {
    for x in [m.young, m.poisson, m.density, m.rayleigh_stiffness, m.rayleigh_mass] {
        w.f64(x);
    }
}

pub(super) fn write(sim: &Simulation, w: &mut Writer) {
    match &sim.body.labels {
        None => w.u8(0),
        Some(lf) if lf.from_shells() => {
            w.u8(2);
            w.u64(lf.labels.len() as u64);
            for (&l, &v) in lf.labels.iter().zip(&lf.volumes) {
                w.u64(l as u64);
                w.f64(v);
            }
            cells(lf, w);
        }
        Some(lf) => {
            w.u8(1);
            w.u64(lf.labels.len() as u64);
            for (&l, &n) in lf.labels.iter().zip(&lf.voxels) {
                w.u64(l as u64);
                w.u64(n);
            }
            w.f64(lf.voxel_volume);
            lf.touches_border.iter().for_each(|&t| w.u8(t as u8));
            cells(lf, w);
        }
    }
    w.u64(sim.regions.len() as u64);
    for (label, m) in &sim.regions {
        w.u64(*label as u64);
        material(w, m);
    }
}

/// The label index of every fine cell and the mixed cells' parts.
fn cells(lf: &LabelFills, w: &mut Writer) {
    w.u64(lf.cell_label.len() as u64);
    lf.cell_label.iter().for_each(|&l| w.u32(l as u32));
    w.u64(lf.mixed_cells.len() as u64);
    for (m, &c) in lf.mixed_cells.iter().enumerate() {
        w.u32(c);
        let parts = &lf.mixed_parts[lf.mixed_ptr[m] as usize..lf.mixed_ptr[m + 1] as usize];
        w.u64(parts.len() as u64);
        for &(l, f) in parts {
            w.u32(l as u32);
            w.f64(f);
        }
    }
}

/// Reads the label fills into `body` (checked against its fine cells) and returns the regions.
pub(super) fn read(body: &mut Body, r: &mut Reader<'_>) -> Result<Vec<(i64, Material)>, SnapshotError> {
    let bad = |m: &str| SnapshotError::Invalid(m.to_string());
    let kind = r.u8()?;
    if kind > 2 {
        return Err(bad("unknown kind of label fills"));
    }
    if kind != 0 {
        let nl = r.len(16)?;
        let (mut labels, mut voxels, mut volumes) = (Vec::with_capacity(nl), Vec::with_capacity(nl), Vec::with_capacity(nl));
        for _ in 0..nl {
            labels.push(r.u64()? as i64);
            if kind == 1 {
                voxels.push(r.u64()?);
            } else {
                let v = r.f64()?;
                if !v.is_finite() {
                    return Err(bad("a region's volume is invalid"));
                }
                volumes.push(v);
            }
        }
        let mut touches_border = [false; 6];
        let mut voxel_volume = 0.0;
        if kind == 1 {
            voxel_volume = r.f64()?;
            for t in &mut touches_border {
                *t = r.u8()? != 0;
            }
            volumes = voxels.iter().map(|&n| n as f64 * voxel_volume).collect();
        }
        let nc = r.len(4)?;
        let fine = body.octree.levels[body.max_level() as usize].keys.len();
        if nc != fine || nl == 0 || nl >= LabelFills::MIXED as usize {
            return Err(bad("the label fills do not match the body's fine cells"));
        }
        let mut cell_label = Vec::with_capacity(nc);
        for _ in 0..nc {
            let l = r.u32()?;
            if l as usize >= nl && l != LabelFills::MIXED as u32 {
                return Err(bad("a cell refers to a missing label"));
            }
            cell_label.push(l as u16);
        }
        let nm = r.len(12)?;
        let (mut mixed_cells, mut mixed_ptr, mut mixed_parts) = (Vec::with_capacity(nm), vec![0u32], Vec::new());
        for _ in 0..nm {
            let c = r.u32()?;
            if c as usize >= nc || cell_label[c as usize] != LabelFills::MIXED || mixed_cells.last().is_some_and(|&p| p >= c) {
                return Err(bad("the mixed cells are inconsistent"));
            }
            mixed_cells.push(c);
            let np = r.len(12)?;
            for _ in 0..np {
                let (l, f) = (r.u32()?, r.f64()?);
                if l as usize >= nl || !f.is_finite() {
                    return Err(bad("a mixed cell's part is invalid"));
                }
                mixed_parts.push((l as u16, f));
            }
            mixed_ptr.push(mixed_parts.len() as u32);
        }
        if cell_label.iter().filter(|&&l| l == LabelFills::MIXED).count() != nm {
            return Err(bad("a mixed cell has no parts"));
        }
        body.labels = Some(LabelFills { labels, volumes, voxels, voxel_volume, touches_border, cell_label, mixed_cells, mixed_ptr, mixed_parts });
    }
    let n = r.len(48)?;
    let mut regions = Vec::with_capacity(n);
    for _ in 0..n {
        let label = r.u64()? as i64;
        let m = Material { young: r.f64()?, poisson: r.f64()?, density: r.f64()?, rayleigh_stiffness: r.f64()?, rayleigh_mass: r.f64()? };
        regions.push((label, m));
    }
    Ok(regions)
}
