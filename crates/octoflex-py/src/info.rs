//! The core's statistics as Python dicts (the keys the `_core.pyi` docstrings list).

use numpy::PyArray1;
use octoflex_core as core;
use pyo3::prelude::*;
use pyo3::types::PyDict;

/// `iterations, residual, converged, wall_time, residual_history` of a CG solve.
pub fn cg<'py>(py: Python<'py>, cg: &core::CgInfo, converged: bool, wall: f64) -> PyResult<Bound<'py, PyDict>> {
    let d = PyDict::new(py);
    d.set_item("iterations", cg.iterations)?;
    d.set_item("residual", cg.relative_residual)?;
    d.set_item("converged", converged)?;
    d.set_item("wall_time", wall)?;
    d.set_item("residual_history", cg.residual_history.clone())?;
    Ok(d)
}

/// A static solve: [`cg`] and `preconditioner_setup, newton_iterations,
/// newton_residuals, inverted_cells`.
pub fn static_solve<'py>(py: Python<'py>, info: &core::StaticInfo) -> PyResult<Bound<'py, PyDict>> {
    let d = cg(py, &info.cg, info.converged, info.wall_time)?;
    d.set_item("preconditioner_setup", info.preconditioner_setup)?;
    d.set_item("newton_iterations", info.newton_iterations)?;
    d.set_item("newton_residuals", info.newton_residuals.clone())?;
    d.set_item("inverted_cells", info.inverted_cells)?;
    Ok(d)
}

/// A dynamic step: `iterations, residual, converged, wall_time, time,
/// preconditioner_setup, inverted_cells, phases` (seconds of `forces,
/// preconditioner_refresh, start, cg`), `dofs`, `substeps` (1, or the substeps a failed
/// attempt was retried in), `rejected` (attempts rejected first), and `adapt` (an [`adapt`]
/// dict where the adaptive leaves adapted before the step, else None).
pub fn step<'py>(py: Python<'py>, info: &core::StepInfo) -> PyResult<Bound<'py, PyDict>> {
    let d = PyDict::new(py);
    d.set_item("iterations", info.iterations)?;
    d.set_item("residual", info.relative_residual)?;
    d.set_item("converged", info.converged)?;
    d.set_item("wall_time", info.wall_time)?;
    d.set_item("time", info.time)?;
    d.set_item("preconditioner_setup", info.preconditioner_setup)?;
    d.set_item("inverted_cells", info.inverted_cells)?;
    let p = PyDict::new(py);
    p.set_item("forces", info.phases.forces)?;
    p.set_item("preconditioner_refresh", info.phases.preconditioner_refresh)?;
    p.set_item("start", info.phases.start)?;
    p.set_item("cg", info.phases.cg)?;
    d.set_item("phases", p)?;
    d.set_item("dofs", info.dofs)?;
    d.set_item("substeps", info.substeps)?;
    d.set_item("rejected", info.rejected)?;
    d.set_item("adapt", info.adapt.as_ref().map(|a| adapt(py, a)).transpose()?)?;
    Ok(d)
}

/// What an adaptation changed: `refined, merged, jump, merges_withdrawn, leaves, dofs, wall_time`.
pub fn adapt<'py>(py: Python<'py>, a: &core::AdaptInfo) -> PyResult<Bound<'py, PyDict>> {
    let d = PyDict::new(py);
    d.set_item("refined", a.refined)?;
    d.set_item("merged", a.merged)?;
    d.set_item("jump", a.jump)?;
    d.set_item("merges_withdrawn", a.merges_withdrawn)?;
    d.set_item("leaves", a.leaves)?;
    d.set_item("dofs", a.dofs)?;
    d.set_item("wall_time", a.wall_time)?;
    Ok(d)
}

/// The statistics of a surface for a camera (keys documented in `octoflex.rendering`).
pub fn camera_surface<'py>(py: Python<'py>, out: &core::CameraSurface, setup: f64, tolerance_px: f64, max_level: u32) -> PyResult<Bound<'py, PyDict>> {
    let s = &out.stats;
    let d = PyDict::new(py);
    d.set_item("vertices", s.vertices)?;
    d.set_item("visible", PyArray1::from_slice(py, &out.visible))?;
    d.set_item("visible_count", s.visible)?;
    d.set_item("bound", PyArray1::from_slice(py, &out.bound))?;
    d.set_item("at_full_level", s.at_full_level)?;
    d.set_item("per_level", s.per_level.clone())?;
    d.set_item("coefficient_reads", s.coefficient_reads)?;
    d.set_item("coefficient_reads_full", s.coefficient_reads_full)?;
    d.set_item("work_saved", s.work_saved())?;
    d.set_item("visibility_reads", s.visibility_reads)?;
    d.set_item("work_saved_with_visibility", s.work_saved_with_visibility())?;
    d.set_item("values_read", s.values_read)?;
    d.set_item("values_read_full", s.values_read_full)?;
    d.set_item("pyramid_values", s.pyramid_values)?;
    d.set_item("detail_values", s.detail_values)?;
    d.set_item("exact_facing_evaluations", s.exact_facing_evaluations)?;
    d.set_item("reused_positions", s.reused_positions)?;
    d.set_item("pyramid_seconds", s.pyramid_seconds)?;
    d.set_item("visibility_seconds", s.visibility_seconds)?;
    d.set_item("evaluation_seconds", s.evaluation_seconds)?;
    d.set_item("total_seconds", s.total_seconds)?;
    d.set_item("setup_seconds", setup)?;
    d.set_item("tolerance_px", tolerance_px)?;
    d.set_item("max_level", max_level)?;
    Ok(d)
}

pub fn level_stats<'py>(py: Python<'py>, s: &core::LevelStats) -> PyResult<Bound<'py, PyDict>> {
    let d = PyDict::new(py);
    d.set_item("level", s.level)?;
    d.set_item("cell_size", s.cell_size)?;
    d.set_item("active_cells", s.active_cells)?;
    d.set_item("full_cells", s.full_cells)?;
    d.set_item("vertices", s.vertices)?;
    d.set_item("new_vertices", s.new_vertices)?;
    d.set_item("fill_volume", s.fill_volume)?;
    Ok(d)
}

pub fn mesh_report<'py>(py: Python<'py>, r: &core::MeshReport) -> PyResult<Bound<'py, PyDict>> {
    let d = PyDict::new(py);
    d.set_item("welded_vertices", r.welded_vertices)?;
    d.set_item("dropped_degenerate", r.dropped_degenerate)?;
    d.set_item("unreferenced_vertices", r.unreferenced_vertices)?;
    d.set_item("flipped", r.flipped)?;
    d.set_item("enclosed_volume", r.enclosed_volume)?;
    d.set_item("area", r.area)?;
    Ok(d)
}


/// [`core::limits::operator_kernels`]'s report (keys in `_core.pyi`).
pub fn kernel_report<'py>(py: Python<'py>, r: &core::limits::KernelReport) -> PyResult<Bound<'py, PyDict>> {
    let d = PyDict::new(py);
    d.set_item("cells", r.cells)?;
    d.set_item("nodes", r.nodes)?;
    d.set_item("dofs", 3 * r.nodes)?;
    d.set_item("nnz_blocks", r.nnz_blocks)?;
    d.set_item("row_ptr_len", r.row_ptr_len)?;
    d.set_item("threads", core::limits::threads())?;
    d.set_item("matrix_free_kernel", r.matrix_free_kernel)?;
    d.set_item("matrix_free_tile_log2", r.matrix_free_tile_log2)?;
    d.set_item("matrix_free_slabs", r.matrix_free_slabs.to_vec())?;
    d.set_item("matrix_free_bytes", r.matrix_free_bytes)?;
    d.set_item("matrix_free_flops", r.matrix_free_flops)?;
    d.set_item("combined", core::limits::COMBINED)?;
    d.set_item("assemble_seconds", r.assemble_seconds)?;
    d.set_item("matrix_free_setup_seconds", r.matrix_free_setup_seconds)?;
    d.set_item("relative_difference_k", r.difference_k)?;
    d.set_item("relative_difference_k_plus_m", r.difference_combined)?;
    let kernels = PyDict::new(py);
    for t in &r.timings {
        let e = PyDict::new(py);
        e.set_item("seconds", t.best)?;
        e.set_item("median_seconds", t.median)?;
        kernels.set_item(t.name, e)?;
    }
    d.set_item("kernels", kernels)?;
    let bytes = PyDict::new(py);
    for (name, b) in &r.structures {
        bytes.set_item(name, *b)?;
    }
    d.set_item("bytes", bytes)?;
    Ok(d)
}

/// Bytes held by part (see `core::MemoryInfo`), their total and the total per fine cell.
pub fn memory<'py>(py: Python<'py>, m: &core::MemoryInfo) -> PyResult<Bound<'py, PyDict>> {
    let d = PyDict::new(py);
    d.set_item("body", m.body)?;
    d.set_item("discretization", m.discretization)?;
    d.set_item("operators", m.operators)?;
    d.set_item("matrix_free", m.matrix_free)?;
    d.set_item("preconditioner", m.preconditioner)?;
    d.set_item("linearization", m.linearization)?;
    d.set_item("state", m.state)?;
    d.set_item("total", m.total())?;
    d.set_item("fine_cells", m.fine_cells)?;
    d.set_item("bytes_per_fine_cell", m.per_fine_cell())?;
    Ok(d)
}
