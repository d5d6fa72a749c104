//! Memory follows the active cells (issue 20.5): a stepping simulation holds no assembled
//! fine-level K or M, and says what it holds per fine cell.

use octoflex_core::*;
use std::sync::Arc;

#[test]
fn a_stepping_simulation_holds_no_assembled_fine_matrices_and_reports_bytes_per_cell() {
    let p = BodyParams { max_level: 5, root: Some(RootCube { origin: [0.0; 3], size: 1.0 }), ..Default::default() };
    let body = Arc::new(Body::new(FillSource::Box { lo: [0.0, 0.2, 0.3], hi: [0.95, 0.7, 0.62] }, &p).unwrap());
    let mut sim = Simulation::new(body.clone(), Material::default()).unwrap();
    let fixed = sim.nodes_in_box([-1.0; 3], [0.02, 1.0, 1.0]);
    sim.fix_nodes(&fixed, [true; 3], [0.0; 3]).unwrap();
    sim.set_gravity([0.0, 0.0, -9.81]).unwrap();
    let before = sim.memory();
    assert_eq!(before.preconditioner, 0, "built at the first solve");
    sim.step(0.01).unwrap();
    let m = sim.memory();
    let cells = body.octree.fine_cells();
    assert_eq!(m.fine_cells, cells);
    assert!(m.preconditioner > 0 && m.matrix_free > 0 && m.linearization > 0, "{m:?}");
    // Node masses and the node -> cell incidence only: about 32 B per cell plus 12 per node.
    assert!(m.operators < 64 * cells, "{m:?}: {} B per cell in the operators", m.operators / cells);
    assert_eq!(m.total(), m.body + m.discretization + m.operators + m.matrix_free + m.preconditioner + m.linearization + m.state);
    // The preconditioner by part: its levels, the corotated levels and the coarsest factor.
    let parts = sim.preconditioner_parts();
    assert_eq!(parts.iter().map(|p| p.1).sum::<usize>(), m.preconditioner);
    assert!(parts.iter().any(|(n, b)| n == "coarsest factor" && *b > 0), "{parts:?}");
    assert!(parts.iter().any(|(n, b)| n.starts_with("corotated") && *b > 0), "{parts:?}");
    assert!(m.per_fine_cell() > 500.0 && m.per_fine_cell() < 4000.0, "{} B per fine cell: {m:?}", m.per_fine_cell());
    // Asking for the assembled K and M (a direct solve does) builds them: then they are
    // held and counted.
    let k = sim.operators().assembled().stiffness.bytes();
    assert!(sim.memory().operators >= m.operators + k, "{:?}", sim.memory());
}
