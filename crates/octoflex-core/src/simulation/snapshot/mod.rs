//! Save and restore a simulation's full state as bytes (the Python layer writes the file).
//!
//! Everything that determines the future trajectory is stored: the body (root cube, the
//! active fine cells with their fill ratios, the surface), the material, constraints,
//! gravity, point loads, springs (with their ids), solver and multigrid parameters, the
//! constitutive law with its Newton settings, the state `u`, `v`, time and the CG warm
//! start with its history of earlier velocity changes, and contact (obstacles, their
//! motion and multipliers, grasps, haptic models: [`contact`]). Derived data (hierarchy, operators,
//! preconditioners) is rebuilt deterministically, so a restored simulation continues
//! bit for bit like the original.
//!
//! Format (little-endian): `b"OCTOFLEX"`, `u32` format version, `u64` payload length,
//! the payload, and the FNV-1a 64-bit hash of the payload. A short file is *truncated*,
//! a hash mismatch *corrupted*; both are refused before anything is built.

mod adaptive;
mod contact;
mod materials;

use super::constraints::Constraints;
use super::loads::{Anchor, PointLoad, Spring};
use super::nonlinear::{NewtonParams, TangentPreconditioner};
use super::preconditioners::Basis;
use super::error::SimulationError;
use super::info::SolverParams;
use super::simulation::Simulation;
use crate::fem::{Law, Material};
use crate::geometry::mesh::{MeshReport, TriMesh};
use crate::body::{Body, BodyError};
use crate::geometry::octree::RootCube;
use crate::solver::multigrid::MultigridParams;
use std::sync::Arc;
use thiserror::Error;

const MAGIC: &[u8; 8] = b"OCTOFLEX";
/// Version 2 added `MultigridParams::first_coarse_cycles`, version 3
/// `SolverParams::warm_start_history` and the history itself, version 4
/// `MultigridParams::local_smoothing_strain`, version 5 the constraint rules, the
/// adaptive leaves (with their state), loads anchored in fine cells (before: by node)
/// and `SolverParams::strict`, version 6 the substep settings, version 7 the body's label
/// fills and the material regions, version 8 the obstacles, grasps, contact multipliers,
/// haptic models and the last contact solve; older files are still read (with the one
/// cycle, the plain warm start and the uniform extra fine smoothing degree their writers
/// used, and no obstacles: they predate the saving of contact).
const VERSION: u32 = 8;

#[derive(Debug, Error, Clone, PartialEq)]
pub enum SnapshotError {
    #[error("not an octoflex state file (it does not start with OCTOFLEX): pass a file written by Simulation.save")]
    NotASnapshot,
    #[error("state file format version {0} is not supported by this octoflex (it reads versions 1 to {VERSION}): save it again with this version")]
    Version(u32),
    #[error("the state file is truncated: it holds {got} bytes where {expected} are needed; the copy is incomplete, save it again")]
    Truncated { expected: u64, got: u64 },
    #[error("the state file is corrupted (checksum mismatch): it was modified or damaged after saving; use another copy")]
    Corrupted,
    #[error("the state file is inconsistent: {0}; it was not written by Simulation.save")]
    Invalid(String),
    #[error("the saved body cannot be rebuilt: {0}")]
    Body(#[from] BodyError),
    #[error("the saved simulation cannot be rebuilt: {0}")]
    Simulation(#[from] SimulationError),
}

fn fnv1a(bytes: &[u8]) -> u64 {
    let mut h = 0xcbf2_9ce4_8422_2325u64;
    for &b in bytes {
        h ^= b as u64;
        h = h.wrapping_mul(0x0000_0100_0000_01b3);
    }
    h
}

#[derive(Default)]
pub(super) struct Writer(Vec<u8>);

impl Writer {
    pub(super) fn u8(&mut self, x: u8) {
        self.0.push(x);
    }
    pub(super) fn u32(&mut self, x: u32) {
        self.0.extend_from_slice(&x.to_le_bytes());
    }
    pub(super) fn u64(&mut self, x: u64) {
        self.0.extend_from_slice(&x.to_le_bytes());
    }
    pub(super) fn f64(&mut self, x: f64) {
        self.0.extend_from_slice(&x.to_le_bytes());
    }
    pub(super) fn f64s(&mut self, xs: &[f64]) {
        self.u64(xs.len() as u64);
        xs.iter().for_each(|&x| self.f64(x));
    }
    pub(super) fn bools(&mut self, xs: &[bool]) {
        self.u64(xs.len() as u64);
        xs.iter().for_each(|&x| self.u8(x as u8));
    }
    pub(super) fn str(&mut self, s: &str) {
        self.u64(s.len() as u64);
        self.0.extend_from_slice(s.as_bytes());
    }
    fn anchor(&mut self, a: &Anchor) {
        self.u32(a.fine_cell);
        a.weights.iter().for_each(|&w| self.f64(w));
    }
}

pub(super) struct Reader<'a> {
    b: &'a [u8],
    at: usize,
}

impl Reader<'_> {
    fn take(&mut self, n: usize) -> Result<&[u8], SnapshotError> {
        let end = self.at.checked_add(n).filter(|&e| e <= self.b.len()).ok_or_else(|| SnapshotError::Invalid("a field runs past the end".into()))?;
        let s = &self.b[self.at..end];
        self.at = end;
        Ok(s)
    }
    pub(super) fn u8(&mut self) -> Result<u8, SnapshotError> {
        Ok(self.take(1)?[0])
    }
    pub(super) fn u32(&mut self) -> Result<u32, SnapshotError> {
        Ok(u32::from_le_bytes(self.take(4)?.try_into().expect("4 bytes")))
    }
    pub(super) fn u64(&mut self) -> Result<u64, SnapshotError> {
        Ok(u64::from_le_bytes(self.take(8)?.try_into().expect("8 bytes")))
    }
    pub(super) fn f64(&mut self) -> Result<f64, SnapshotError> {
        Ok(f64::from_le_bytes(self.take(8)?.try_into().expect("8 bytes")))
    }
    /// A length that must fit in what is left, `unit` bytes per item.
    pub(super) fn len(&mut self, unit: usize) -> Result<usize, SnapshotError> {
        let n = self.u64()? as usize;
        if n.checked_mul(unit).is_none_or(|b| b > self.b.len() - self.at) {
            return Err(SnapshotError::Invalid(format!("a length of {n} items exceeds the file")));
        }
        Ok(n)
    }
    pub(super) fn f64s(&mut self) -> Result<Vec<f64>, SnapshotError> {
        let n = self.len(8)?;
        (0..n).map(|_| self.f64()).collect()
    }
    pub(super) fn bools(&mut self) -> Result<Vec<bool>, SnapshotError> {
        let n = self.len(1)?;
        (0..n).map(|_| Ok(self.u8()? != 0)).collect()
    }
    pub(super) fn string(&mut self) -> Result<String, SnapshotError> {
        let n = self.len(1)?;
        String::from_utf8(self.take(n)?.to_vec()).map_err(|_| SnapshotError::Invalid("a name is not UTF-8".into()))
    }
    /// An anchor: a fine cell and its weights (version 5), or (before) the 8 nodes of
    /// the cell and the weights.
    fn anchor(&mut self, version: u32, body: &Body, cells: &mut Option<std::collections::HashMap<[u32; 8], u32>>) -> Result<Anchor, SnapshotError> {
        if version >= 5 {
            let fine_cell = self.u32()?;
            let mut weights = [0.0; 8];
            for w in &mut weights {
                *w = self.f64()?;
            }
            if fine_cell as usize >= body.cell_nodes().len() || weights.iter().any(|w| !w.is_finite()) {
                return Err(SnapshotError::Invalid("a load refers to a missing cell".into()));
            }
            return Ok(Anchor { fine_cell, weights });
        }
        let (nodes, weights) = self.embedded()?;
        let map = cells.get_or_insert_with(|| body.cell_nodes().iter().enumerate().map(|(c, n)| (*n, c as u32)).collect());
        let fine_cell = *map.get(&nodes).ok_or_else(|| SnapshotError::Invalid("a load refers to missing nodes".into()))?;
        Ok(Anchor { fine_cell, weights })
    }

    fn embedded(&mut self) -> Result<([u32; 8], [f64; 8]), SnapshotError> {
        let mut nodes = [0u32; 8];
        let mut w = [0.0; 8];
        for n in &mut nodes {
            *n = self.u32()?;
        }
        for x in &mut w {
            *x = self.f64()?;
        }
        Ok((nodes, w))
    }
}

impl Simulation {
    /// The full state as bytes (see the module docs for the format).
    pub fn to_bytes(&self) -> Vec<u8> {
        let mut w = Writer::default();
        let body = &self.body;
        // Body.
        w.f64(body.root.origin[0]);
        w.f64(body.root.origin[1]);
        w.f64(body.root.origin[2]);
        w.f64(body.root.size);
        w.u32(body.max_level());
        let fine = &body.octree.levels[body.max_level() as usize];
        w.u64(fine.keys.len() as u64);
        fine.keys.iter().for_each(|&k| w.u64(k));
        fine.fill.iter().for_each(|&f| w.f64(f));
        w.u64(body.surface.vertices.len() as u64);
        body.surface.vertices.iter().flatten().for_each(|&x| w.f64(x));
        w.u64(body.surface.triangles.len() as u64);
        body.surface.triangles.iter().flatten().for_each(|&i| w.u32(i));
        match &body.mesh_report {
            None => w.u8(0),
            Some(r) => {
                w.u8(1);
                w.u64(r.welded_vertices as u64);
                w.u64(r.dropped_degenerate as u64);
                w.u64(r.unreferenced_vertices as u64);
                w.u8(r.flipped as u8);
                w.f64(r.enclosed_volume);
                w.f64(r.area);
            }
        }
        w.f64(body.source_volume);
        // Material.
        let m = &self.material;
        for x in [m.young, m.poisson, m.density, m.rayleigh_stiffness, m.rayleigh_mass] {
            w.f64(x);
        }
        // The label fills and the regions' materials.
        materials::write(self, &mut w);
        // The constraint rules and the adaptive leaves (the DOF nodes of what follows).
        adaptive::write(self, &mut w);
        // Constraints, loads, springs.
        w.bools(&self.constraints.fixed);
        w.f64s(&self.constraints.prescribed);
        self.gravity.iter().for_each(|&g| w.f64(g));
        w.u64(self.point_loads.len() as u64);
        for p in &self.point_loads {
            w.anchor(&p.anchor);
            p.force.iter().for_each(|&f| w.f64(f));
        }
        w.u64(self.springs.len() as u64);
        for s in &self.springs {
            match s {
                None => w.u8(0),
                Some(s) => {
                    w.u8(1);
                    w.anchor(&s.anchor);
                    s.rest.iter().chain(&s.target).for_each(|&x| w.f64(x));
                    w.f64(s.stiffness);
                }
            }
        }
        // Solver.
        w.u8(Basis::NAMES.iter().position(|n| *n == self.solver.basis.name()).expect("named basis") as u8);
        w.f64(self.solver.tolerance);
        w.u64(self.solver.max_iterations as u64);
        let mg = &self.multigrid;
        w.u64(mg.smoother_degree as u64);
        w.f64(mg.smoothing_range);
        w.u64(mg.coarse_max_dofs as u64);
        w.u64(mg.power_iterations as u64);
        w.u8(mg.single_precision_coarse as u8);
        w.u64(mg.first_coarse_cycles as u64);
        w.u64(self.solver.warm_start_history as u64);
        // Constitutive law and its nonlinear solver settings.
        w.str(self.law().name());
        w.str(self.tangent_preconditioner().name());
        let nw = self.newton_params();
        w.f64(nw.tolerance);
        w.u64(nw.max_iterations as u64);
        w.u8(nw.line_search as u8);
        // State.
        w.f64s(&self.u);
        w.f64s(&self.v);
        w.f64s(&self.last_dv);
        w.f64(self.time);
        let history = self.dv_history.solutions();
        w.u64(history.len() as u64);
        history.iter().for_each(|h| w.f64s(h));
        w.f64(self.multigrid.local_smoothing_strain);
        w.u8(self.solver.strict as u8);
        w.u64(self.solver.max_substep_depth as u64);
        w.f64(self.solver.retry_residual);
        w.f64(self.solver.max_inverted_fraction);
        // The rotations the adaptive corotational hierarchy was built from (see
        // `Simulation::lags_tangent`): a restored run builds the same preconditioner.
        match &self.tangent_epoch {
            None => w.u8(0),
            Some((epoch, rotations)) => {
                w.u8(1);
                w.u64(*epoch);
                w.u64(rotations.len() as u64);
                rotations.iter().flatten().for_each(|&x| w.f64(x));
            }
        }
        // Obstacles, grasps and the contact state.
        contact::write(self, &mut w);

        let payload = w.0;
        let mut out = Vec::with_capacity(payload.len() + 28);
        out.extend_from_slice(MAGIC);
        out.extend_from_slice(&VERSION.to_le_bytes());
        out.extend_from_slice(&(payload.len() as u64).to_le_bytes());
        out.extend_from_slice(&payload);
        out.extend_from_slice(&fnv1a(&payload).to_le_bytes());
        out
    }

    /// Rebuilds a simulation from [`to_bytes`](Self::to_bytes). Truncated, corrupted or
    /// foreign data is refused with an error that says which.
    pub fn from_bytes(bytes: &[u8]) -> Result<Self, SnapshotError> {
        if bytes.len() < 8 || &bytes[..8] != MAGIC {
            return Err(SnapshotError::NotASnapshot);
        }
        if bytes.len() < 20 {
            return Err(SnapshotError::Truncated { expected: 28, got: bytes.len() as u64 });
        }
        let version = u32::from_le_bytes(bytes[8..12].try_into().expect("4 bytes"));
        if !(1..=VERSION).contains(&version) {
            return Err(SnapshotError::Version(version));
        }
        let len = u64::from_le_bytes(bytes[12..20].try_into().expect("8 bytes"));
        let expected = len.checked_add(28).ok_or(SnapshotError::Corrupted)?;
        if (bytes.len() as u64) < expected {
            return Err(SnapshotError::Truncated { expected, got: bytes.len() as u64 });
        }
        if (bytes.len() as u64) > expected {
            return Err(SnapshotError::Invalid(format!("{} bytes follow the end of the state", bytes.len() as u64 - expected)));
        }
        let payload = &bytes[20..20 + len as usize];
        let hash = u64::from_le_bytes(bytes[20 + len as usize..].try_into().expect("8 bytes"));
        if fnv1a(payload) != hash {
            return Err(SnapshotError::Corrupted);
        }
        let mut r = Reader { b: payload, at: 0 };
        let root = RootCube { origin: [r.f64()?, r.f64()?, r.f64()?], size: r.f64()? };
        let max_level = r.u32()?;
        let nc = r.len(16)?;
        let keys: Vec<u64> = (0..nc).map(|_| r.u64()).collect::<Result<_, _>>()?;
        let fill: Vec<f64> = (0..nc).map(|_| r.f64()).collect::<Result<_, _>>()?;
        let nv = r.len(24)?;
        let vertices: Vec<[f64; 3]> = (0..nv).map(|_| Ok([r.f64()?, r.f64()?, r.f64()?])).collect::<Result<_, SnapshotError>>()?;
        let nt = r.len(12)?;
        let triangles: Vec<[u32; 3]> = (0..nt).map(|_| Ok([r.u32()?, r.u32()?, r.u32()?])).collect::<Result<_, SnapshotError>>()?;
        if triangles.iter().flatten().any(|&i| i as usize >= nv) {
            return Err(SnapshotError::Invalid("a surface triangle refers to a missing vertex".into()));
        }
        let mesh_report = match r.u8()? {
            0 => None,
            _ => Some(MeshReport {
                welded_vertices: r.u64()? as usize,
                dropped_degenerate: r.u64()? as usize,
                unreferenced_vertices: r.u64()? as usize,
                flipped: r.u8()? != 0,
                enclosed_volume: r.f64()?,
                area: r.f64()?,
            }),
        };
        let source_volume = r.f64()?;
        let surface = TriMesh { vertices, triangles };
        let mut body = Body::from_parts(root, max_level, keys.into_iter().zip(fill).collect(), surface, mesh_report, source_volume)?;
        let material = Material { young: r.f64()?, poisson: r.f64()?, density: r.f64()?, rayleigh_stiffness: r.f64()?, rayleigh_mass: r.f64()? };
        let regions = if version >= 7 { materials::read(&mut body, &mut r)? } else { Vec::new() };
        let body = Arc::new(body);
        let mut sim = Simulation::with_materials(body.clone(), material, &regions)?;
        if version >= 5 {
            adaptive::read(&mut sim, &mut r)?;
        }
        let dofs = sim.dofs();
        let fixed = r.bools()?;
        let prescribed = r.f64s()?;
        if fixed.len() != dofs || prescribed.len() != dofs {
            return Err(SnapshotError::Invalid(format!("constraints for {} DOFs on a body of {dofs}", fixed.len())));
        }
        sim.constraints = Constraints { fixed, prescribed };
        sim.gravity = [r.f64()?, r.f64()?, r.f64()?];
        let mut cells = None;
        let np = r.len(4 + 8 * 8 + 24)?;
        for _ in 0..np {
            let anchor = r.anchor(version, &body, &mut cells)?;
            let tie = anchor.tie(&sim.disc);
            sim.point_loads.push(PointLoad { anchor, tie, force: [r.f64()?, r.f64()?, r.f64()?] });
        }
        let ns = r.len(1)?;
        for _ in 0..ns {
            if r.u8()? == 0 {
                sim.springs.push(None);
                continue;
            }
            let anchor = r.anchor(version, &body, &mut cells)?;
            let tie = anchor.tie(&sim.disc);
            let rest = [r.f64()?, r.f64()?, r.f64()?];
            let target = [r.f64()?, r.f64()?, r.f64()?];
            sim.springs.push(Some(Spring { anchor, tie, rest, target, stiffness: r.f64()? }));
        }
        let basis_index = r.u8()? as usize;
        let basis = Basis::NAMES.get(basis_index).and_then(|n| Basis::parse(n)).ok_or_else(|| SnapshotError::Invalid(format!("unknown basis {basis_index}")))?;
        sim.solver = SolverParams { basis, tolerance: r.f64()?, max_iterations: r.u64()? as usize, ..Default::default() };
        sim.multigrid = MultigridParams {
            smoother_degree: r.u64()? as usize,
            smoothing_range: r.f64()?,
            coarse_max_dofs: r.u64()? as usize,
            power_iterations: r.u64()? as usize,
            single_precision_coarse: r.u8()? != 0,
            // Version 1 predates the setting: its writer used one V-cycle.
            first_coarse_cycles: if version >= 2 { r.u64()? as usize } else { 1 },
            // (Read at the end of the payload.)
            local_smoothing_strain: f64::INFINITY,
        };
        // Older writers started CG from the last velocity change as is.
        let history = if version >= 3 { r.u64()? as usize } else { 0 };
        sim.set_solver(SolverParams { warm_start_history: history, ..sim.solver })?;
        let law = r.string()?;
        sim.set_law(Law::parse(&law).ok_or_else(|| SnapshotError::Invalid(format!("unknown law {law:?}")))?);
        let mode = r.string()?;
        sim.set_tangent_preconditioner(TangentPreconditioner::parse(&mode).ok_or_else(|| SnapshotError::Invalid(format!("unknown tangent preconditioner {mode:?}")))?);
        sim.set_newton_params(NewtonParams { tolerance: r.f64()?, max_iterations: r.u64()? as usize, line_search: r.u8()? != 0 })?;
        // Version 2's default (0) meant one V-cycle for the corotated tangent.
        let corotated = sim.law() == Law::Corotational && sim.solver.basis == Basis::Multigrid && sim.tangent_preconditioner() == TangentPreconditioner::Corotated;
        if version == 2 && sim.multigrid.first_coarse_cycles == 0 && corotated {
            sim.multigrid.first_coarse_cycles = 1;
        }
        let (u, v, w) = (r.f64s()?, r.f64s()?, r.f64s()?);
        if u.len() != dofs || v.len() != dofs || w.len() != dofs {
            return Err(SnapshotError::Invalid(format!("state vectors of {} values on a body of {dofs} DOFs", u.len())));
        }
        sim.u = u;
        sim.v = v;
        sim.last_dv = w;
        sim.time = r.f64()?;
        if version >= 3 {
            let k = r.u64()? as usize;
            sim.sync_history_capacity();
            if k > sim.solver.warm_start_history {
                return Err(SnapshotError::Invalid(format!("{k} history vectors for a history of {}", sim.solver.warm_start_history)));
            }
            let mut history = Vec::with_capacity(k);
            for _ in 0..k {
                let h = r.f64s()?;
                if h.len() != dofs {
                    return Err(SnapshotError::Invalid(format!("a history vector of {} values on a body of {dofs} DOFs", h.len())));
                }
                history.push(h);
            }
            // Stored latest first; each push becomes the latest.
            for h in history.iter().rev() {
                sim.dv_history.push(h, &sim.constraints.fixed);
            }
        }
        if version >= 4 {
            sim.multigrid.local_smoothing_strain = r.f64()?;
        }
        if version >= 5 {
            sim.solver.strict = r.u8()? != 0;
        }
        if version >= 6 {
            sim.solver.max_substep_depth = r.u64()? as u32;
            sim.solver.retry_residual = r.f64()?;
            sim.solver.max_inverted_fraction = r.f64()?;
            if r.u8()? != 0 {
                let epoch = r.u64()?;
                let n = r.len(72)?;
                let mut rotations = Vec::with_capacity(n);
                for _ in 0..n {
                    let mut q = [0.0; 9];
                    for x in &mut q {
                        *x = r.f64()?;
                    }
                    rotations.push(q);
                }
                if n != sim.disc.cells().len() {
                    return Err(SnapshotError::Invalid(format!("{n} hierarchy rotations for {} cells", sim.disc.cells().len())));
                }
                sim.tangent_epoch = Some((epoch, rotations));
            }
        }
        if version >= 8 {
            contact::read(&mut sim, &mut r)?;
        }
        if r.at != payload.len() {
            return Err(SnapshotError::Invalid(format!("{} unread bytes", payload.len() - r.at)));
        }
        sim.system_version += 1;
        Ok(sim)
    }
}
