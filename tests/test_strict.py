"""Non-convergence is never silent: `converged` in every step and solve info, and
`strict=True` turns a step stopped at its iteration cap into ConvergenceError."""

import numpy as np
import pytest

import octoflex as of

DT = 0.01


def beam(young=1e5, **kw):
    """A cantilever under gravity; the linear law and the hierarchical basis unless told
    (the multigrid solves so small a body directly: no step of it stops at a cap)."""
    body = of.Body.box_([0, 0, 0], [1, 0.25, 0.25], max_level=3)
    kw = {"law": "linear", "basis": "hierarchical", **kw}
    sim = of.Simulation(body, of.Material(young=young), gravity=[0, 0, -9.81], **kw)
    sim.fix_box([-1, -1, -1], [0.01, 1, 1])
    return sim


def state(sim):
    return sim.time, sim.displacement.tobytes(), sim.velocity.tobytes(), sim.warm_start.tobytes()


def test_strict_is_off_by_default_and_a_property():
    sim = beam()
    assert sim.strict is False
    sim.strict = True
    assert sim.strict is True
    assert beam(strict=True).strict is True


def test_a_capped_step_is_returned_unconverged_without_strict():
    sim = beam(tolerance=1e-10, max_iterations=1)
    sim.retry_residual = 1.0   # (else a step this far from its tolerance is retried in substeps)
    info = sim.step(DT)
    assert info["converged"] is False and info["iterations"] == 1
    assert sim.time == DT


def test_strict_rejects_a_capped_step_and_keeps_the_state():
    sim = beam(tolerance=1e-10, max_iterations=1, strict=True)
    before = state(sim)
    with pytest.raises(of.ConvergenceError, match=r"did not converge.*rejected and the state kept \(strict mode\).*raise max_iterations"):
        sim.step(DT)
    assert state(sim) == before
    # The rejected step left nothing behind: with room to converge, the next step is the
    # one a simulation that never tried gives, bit for bit.
    sim.max_iterations = 1000
    info = sim.step(DT)
    assert info["converged"]
    fresh = beam(tolerance=1e-10, max_iterations=1000)
    fresh.step(DT)
    assert np.array_equal(sim.displacement, fresh.displacement)
    assert np.array_equal(sim.velocity, fresh.velocity)


def test_strict_steps_that_converge_run_as_before():
    strict, plain = beam(tolerance=1e-8, strict=True), beam(tolerance=1e-8)
    for _ in range(5):
        a, b = strict.step(DT), plain.step(DT)
        assert a["converged"] and b["converged"]
    assert np.array_equal(strict.deformed_surface(), plain.deformed_surface())


def test_strict_has_no_effect_in_budget_mode():
    sim = beam(tolerance=0.0, max_iterations=2, strict=True)
    info = sim.step(DT)
    assert info["converged"] is False and info["iterations"] == 2 and sim.time == DT


def test_strict_is_saved_with_the_state():
    sim = beam(tolerance=1e-10, max_iterations=1, strict=True)
    restored = of.Simulation.from_bytes(sim.to_bytes())
    assert restored.strict is True
    with pytest.raises(of.ConvergenceError):
        restored.step(DT)
    assert of.Simulation.from_bytes(beam().to_bytes()).strict is False


def test_static_solves_report_converged():
    sim = beam(tolerance=1e-10)
    assert sim.solve_static()["converged"] is True
    sim = beam(tolerance=1e-10, max_iterations=1)
    with pytest.raises(of.ConvergenceError):
        sim.solve_static()
    sim = beam(tolerance=0.0, max_iterations=2)
    assert sim.solve_static()["converged"] is False
    errors, tips, info = beam(tolerance=1e-10, max_iterations=3).solve_static_traced(np.zeros((beam().dofs // 3, 3)), [1.0, 0.125, 0.125])
    assert info["converged"] is False and len(errors) == len(tips) == 4
    # Newton (a nonlinear law): converged once its residual reaches the Newton tolerance.
    sim = beam(young=1e6, tolerance=1e-10, law="corotational", basis="multigrid")
    info = sim.solve_static()
    assert info["converged"] is True and info["newton_iterations"] >= 1


def test_adaptive_infos_report_converged():
    body = of.Body.box_([0, 0, 0], [1, 0.25, 0.25], max_level=3)
    sim = of.Simulation(body, of.Material(), tolerance=1e-6, adaptive=of.AdaptiveParams())
    sim.fix_box([-1, -1, -1], [0.01, 1, 1])
    sim.gravity = [0, 0, -9.81]
    assert sim.step(DT)["converged"] is True
    assert sim.solve_static()["converged"] is True
