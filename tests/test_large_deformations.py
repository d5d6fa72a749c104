"""Large-deformation laws through the Python API and scene files (issue 4)."""

import numpy as np
import pytest

import octoflex as of
from octoflex import scene

from conftest import unit_beam


def rotation(axis, angle):
    axis = np.asarray(axis, float) / np.linalg.norm(axis)
    k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + np.sin(angle) * k + (1 - np.cos(angle)) * k @ k


def test_laws_are_listed_and_selectable():
    assert list(of.LAWS) == ["linear", "corotational", "neo_hookean"]
    body = of.Body.box_([0, 0, 0], [1, 1, 1], max_level=2, root=([0, 0, 0], 1.0))
    sim = of.Simulation(body, of.Material(), law="corotational")
    assert sim.law == "corotational"
    sim.law = "neo_hookean"
    assert sim.law == "neo_hookean"
    assert sim.tangent_preconditioner == "corotated"
    for mode in ("rebuild", "corotated"):
        sim.tangent_preconditioner = mode
        assert sim.tangent_preconditioner == mode


def test_bad_law_and_newton_settings_are_clear_errors():
    body = of.Body.box_([0, 0, 0], [1, 1, 1], max_level=2, root=([0, 0, 0], 1.0))
    with pytest.raises(of.InputError, match='unknown law "hyper".*corotational'):
        of.Simulation(body, of.Material(), law="hyper")
    sim = of.Simulation(body, of.Material())
    with pytest.raises(of.InputError, match="unknown law"):
        sim.law = "Linear"
    for gone in ("sometimes", "reuse", "lagged", "rotated_tangent"):
        with pytest.raises(of.InputError, match="tangent_preconditioner.*corotated"):
            sim.tangent_preconditioner = gone
    with pytest.raises(of.InputError, match="newton tolerance"):
        sim.set_newton(tolerance=-1.0)


def test_rigid_rotation_gives_no_elastic_force_except_linear():
    body = of.Body.box_([0, 0, 0], [1, 0.5, 0.5], max_level=3, root=([0, 0, 0], 1.0))
    x = body.node_positions()
    q = rotation([0.2, -1.0, 0.4], 2.0)
    u = x @ q.T + np.array([0.3, -0.1, 2.0]) - x
    forces = {}
    for law in of.LAWS:
        sim = of.Simulation(body, of.Material(young=1e4), law=law)
        sim.set_state(u, np.zeros_like(u))
        forces[law] = np.abs(sim.elastic_force()).max()
    scale = 1e4 * body.cell_size(3) ** 2
    assert forces["corotational"] < 1e-10 * scale
    assert forces["neo_hookean"] < 1e-10 * scale
    assert forces["linear"] > 0.1 * scale


def test_small_load_static_agrees_and_reports_newton():
    tips = {}
    for law in of.LAWS:
        sim = unit_beam(2, basis="multigrid", tolerance=1e-10, law=law)
        sim.gravity = [0, 0, -0.0981]
        info = sim.solve_static()
        tips[law] = sim.probe(np.array([[1.0, 1.0, 1.0]]))[0, 2]
        if law != "linear":
            assert info["newton_iterations"] >= 1
            assert info["newton_residuals"][-1] <= 1e-6
            assert info["inverted_cells"] == 0
    for law in ("corotational", "neo_hookean"):
        assert abs(tips[law] / tips["linear"] - 1) < 0.01


def test_corotational_steps_are_finite_and_report_inversions():
    sim = unit_beam(2, basis="hierarchical", law="corotational")
    sim.gravity = [0, 0, -9.81]
    for _ in range(5):
        info = sim.step(0.01)
        assert info["inverted_cells"] == 0
    assert np.isfinite(sim.displacement).all()
    assert sim.inverted_cells() == 0


def test_scene_law_key(tmp_path):
    text = """
gravity = [0, 0, -0.0981]
[body]
box = { lo = [0, 0, 0], hi = [1, 1, 1] }
max_level = 2
root = { origin = [0, 0, 0], size = 1.0 }
[material]
young = 1e5
law = "corotational"
[solver]
basis = "multigrid"
tangent_preconditioner = "rebuild"
[[fixed]]
lo = [-1, -1, -1]
hi = [0, 2, 2]
"""
    sim = scene.parse(text).build()
    assert sim.law == "corotational"
    assert sim.tangent_preconditioner == "rebuild"
    sim.solve_static()
    with pytest.raises(of.InputError, match="material.law must be one of"):
        scene.parse(text.replace('"corotational"', '"rubber"'))
    with pytest.raises(of.InputError, match="solver.tangent_preconditioner"):
        scene.parse(text.replace('"rebuild"', '"always"'))
