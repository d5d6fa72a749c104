"""Adaptive mechanical leaves: the Python boundary of Simulation(..., adaptive=AdaptiveParams(...)),
level switches that never jump by more than the coarsening tolerance, every law, and
`bench adaptive`."""

import json

import numpy as np
import pytest

import octoflex as of
from octoflex.cli import main
from octoflex.shapes import organ


def adaptive_sim(body, mat, law="linear", tolerance=1e-6, max_iterations=500, **kw):
    """A simulation on adaptive leaves: `kw` are AdaptiveParams."""
    return of.Simulation(body, mat, law=law, tolerance=tolerance, max_iterations=max_iterations, adaptive=of.AdaptiveParams(**kw))


def organ_scene(level=5, **kw):
    v, t = organ(3)
    body = of.Body.from_mesh(v, t, max_level=level)
    mat = of.Material(young=1e4, poisson=0.45, density=1000.0, rayleigh_stiffness=0.01, rayleigh_mass=0.1)
    sim = adaptive_sim(body, mat, **kw)
    lo, hi = v.min(0), v.max(0)
    sim.fix_box(lo - 1.0, [lo[0] + 0.15 * (hi[0] - lo[0]), hi[1] + 1.0, hi[2] + 1.0])
    tip = v[int(np.argmax(v[:, 0]))]
    return body, sim, tip


def test_adaptive_simulation_runs_with_fewer_dofs_and_tiles_the_body():
    body, sim, tip = organ_scene()
    sim.add_spring(tip, tip + [0.0, 0.0, -0.02], 20.0)
    for _ in range(12):
        info = sim.step(0.01)
        assert info["converged"]
    assert sim.dofs < 3 * body.node_count / 2
    levels, lows, sizes = sim.leaves()
    assert levels.dtype == np.uint8 and lows.shape == (len(levels), 3) and sizes.shape == (len(levels),)
    assert set(np.unique(levels)) <= {3, 4, 5} and levels.max() == 5 and levels.min() == 3
    assert sum(sim.level_histogram()) == len(levels)
    # The leaves partition the active fine cells.
    h = body.cell_size(5)
    centres = np.asarray(body.root[0]) + (np.asarray(body.cells(5)) + 0.5) * h
    inside = np.all((centres[:, None, :] >= lows[None]) & (centres[:, None, :] < lows[None] + sizes[None, :, None]), axis=2)
    assert np.all(inside.sum(axis=1) == 1)
    d = sim.deformed_surface() - body.surface_vertices
    assert d.shape == body.surface_vertices.shape and np.isfinite(d).all()
    assert np.linalg.norm(d, axis=1).max() > 1e-3, "the spring pulls the body"
    assert sim.hanging_nodes > 0 and len(sim.multigrid_levels()) >= 2
    assert sim.adaptive.coarse_material == "condensation" and of.COARSE_MATERIALS == ["condensation", "fill"]
    assert sim.adaptive.min_level == 3 and sim.adaptive.max_level == 5, "the body's defaults, resolved"


def test_every_level_switch_moves_the_surface_by_at_most_the_tolerance():
    """Records the surface before and after each change of the leaves (pull, then release)."""
    tol = 5e-5
    body, sim, tip = organ_scene(interval=0, coarsen_tolerance=tol, refine_strain=0.02, coarsen_strain=0.005, min_change_fraction=0.0)
    spring = sim.add_spring(tip, tip + [0.0, 0.0, -0.02], 20.0)
    changes = merges = 0
    for s in range(60):
        if s == 30:
            sim.remove_spring(spring)
        sim.step(0.01)
        if s % 3 == 2:
            before = sim.deformed_surface()
            a = sim.adapt()
            after = sim.deformed_surface()
            jump = np.abs(after - before).max()
            assert jump <= tol * (1 + 1e-9), f"step {s}: the surface jumped by {jump:.3e} m > {tol:.1e} m ({a})"
            assert a["jump"] <= tol * (1 + 1e-9)
            changes += a["refined"] + a["merged"]
            merges += a["merged"]
    assert changes > 0 and merges > 0, (changes, merges)


def test_refinement_starts_new_details_at_zero():
    body, sim, tip = organ_scene(interval=0)
    sim.add_spring(tip, tip + [0.0, 0.0, -0.02], 20.0)
    sim.gravity = [0.0, 0.0, -9.81]
    sim.solve_static()
    before = sim.deformed_surface()
    info = sim.force_level([-1, -1, -1], [1, 1, 1], 5)
    assert info["refined"] > 0
    np.testing.assert_allclose(sim.deformed_surface(), before, atol=1e-13)


def test_fill_and_condensation_differ_only_on_cut_cells():
    from octoflex.shapes import c_shape

    v, t = c_shape()
    body = of.Body.from_mesh(v, t, max_level=4, root=([0, 0, 0], 1.0))
    tips = {}
    for mode in of.COARSE_MATERIALS:
        s = adaptive_sim(body, of.Material(), min_level=2, fixed_level=2, coarse_material=mode, tolerance=1e-10, interval=0)
        s.fix_box([-1, -1, -1], [0.05, 2, 2])
        s.gravity = [0, 0, -9.81]
        s.solve_static()
        tips[mode] = s.probe(np.array([[0.88, 0.45, 0.85]]))[0, 2]
    assert tips["fill"] < 0 and tips["condensation"] < 0 and tips["fill"] != tips["condensation"]
    # A full box: both ways give the same matrices.
    box = of.Body.box_([0, 0, 0], [1, 0.5, 0.5], max_level=3, root=([0, 0, 0], 1.0))
    tb = []
    for mode in of.COARSE_MATERIALS:
        s = adaptive_sim(box, of.Material(), min_level=2, fixed_level=2, coarse_material=mode, tolerance=1e-12, interval=0)
        s.fix_box([-1, -1, -1], [0.0, 2, 2])
        s.gravity = [0, 0, -9.81]
        s.solve_static()
        tb.append(s.probe(np.array([[1.0, 0.25, 0.25]]))[0, 2])
    assert abs(tb[0] - tb[1]) < 1e-9 * abs(tb[0])


@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(coarse_material="mean"), "coarse_material"),
        (dict(refine_strain=0.01, coarsen_strain=0.02), "hysteresis"),
        (dict(min_level=7), "min_level"),
        (dict(tolerance=float("nan")), "tolerance"),
        (dict(coarsen_tolerance=float("nan")), "coarsen_tolerance"),
    ],
)
def test_bad_parameters_are_refused_with_a_fix(kwargs, match):
    v, t = organ(2)
    body = of.Body.from_mesh(v, t, max_level=4)
    with pytest.raises(of.InputError, match=match):
        adaptive_sim(body, of.Material(), **kwargs)


def test_bad_calls_are_refused():
    body, sim, tip = organ_scene(level=4)
    with pytest.raises(of.InputError, match="time step"):
        sim.step(0.0)
    with pytest.raises(of.InputError, match="finite"):
        sim.add_spring([float("nan"), 0, 0], [0, 0, 0], 1.0)
    with pytest.raises(of.InputError, match="stiffness"):
        sim.add_spring(tip, tip, -1.0)
    with pytest.raises(of.InputError, match="no spring"):
        sim.remove_spring(5)
    with pytest.raises(of.InputError, match="level 9"):
        sim.force_level([0, 0, 0], [1, 1, 1], 9)
    free = adaptive_sim(body, of.Material())
    with pytest.raises(of.SingularSystemError, match="fix_box"):
        free.solve_static()


def test_bench_adaptive_prints_targets(tmp_path, capsys):
    out = tmp_path / "a.json"
    assert main(["bench", "adaptive", "--level", "4", "--steps", "6", "--c-level", "4", "--quiet", "--json", str(out)]) == 0
    text = capsys.readouterr().out
    assert "Coarse material" in text and "condensation < 10 %" in text
    data = json.loads(out.read_text())
    assert len(data["coarse_material"]) == 3
    # The liver table always runs: data/liver-smooth.obj is in the repository.
    r = data["liver"]
    assert ">= 3x" in text and ">= 5x" in text and "< 3 %" in text and "N_Rend within one pixel" in text and "corotational" in text
    assert r["nrend"]["max_visible_error_px"] <= 1.0
    assert r["uniform_dofs"] > r["adaptive_dofs_mean"] > 0 and r["max_jump_m"] <= r["coarsen_tolerance_m"] * (1 + 1e-9)


def test_readme_adaptive_example_is_examples_adaptive_and_runs():
    import re
    import subprocess
    import sys
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    blocks = re.findall(r"```python\n(.*?)```", (root / "README.md").read_text(), re.S)
    code = next(b for b in blocks if "AdaptiveParams" in b)
    assert code.strip() == (root / "examples" / "adaptive.py").read_text().strip()
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    dofs, uniform = map(int, r.stdout.split()[:2])
    assert 0 < dofs < uniform / 2, r.stdout


def test_scene_with_an_adaptive_table_runs_from_the_command_line(tmp_path, capsys):
    from pathlib import Path

    scene = Path(__file__).resolve().parents[1] / "examples" / "beam_adaptive.toml"
    out = tmp_path / "s.json"
    assert main(["simulate", str(scene), "--json", str(out), "--out", str(tmp_path / "o")]) == 0
    data = json.loads(out.read_text())
    assert data["adaptive"] and data["basis"] == "multigrid" and len(data["steps"]) == 40
    tip = np.asarray(data["probes"]["tip"][-1])
    assert tip[2] < -0.01, "the spring pulls the tip down"
    assert (tmp_path / "o" / "beam_adaptive.pvd").exists()


@pytest.mark.parametrize(
    "extra, match",
    [
        ("[adaptive]\nmin_levl = 3\n", "unknown key adaptive.min_levl"),
        ("[adaptive]\ncoarse_material = 'mean'\n", "coarse_material"),
        ("[adaptive]\n[solver]\nbasis = 'hierarchical'\n", "uniform octree hierarchy"),
    ],
)
def test_bad_adaptive_scenes_are_refused(extra, match):
    from octoflex import scene

    text = "[body]\nbox = { lo = [0,0,0], hi = [1,1,1] }\nmax_level = 3\n" + extra
    with pytest.raises(of.InputError, match=match):
        scene.parse(text)


@pytest.mark.parametrize("law", ["linear", "corotational", "neo_hookean"])
def test_every_law_runs_on_adaptive_leaves_near_the_uniform_level(law):
    """A pulled organ on adaptive leaves (a tenth of the DOFs, 20 steps from rest: the
    leaves are still adapting) follows the uniform finest level within 15 % of its motion
    with every law, the Neo-Hookean law included (fill ratio on every leaf); a wrong
    hanging-node tie or leaf matrix is off by far more or does not converge. A saved run
    restores to the same surface."""
    v, t = organ(3)
    body = of.Body.from_mesh(v, t, max_level=5)
    mat = of.Material(young=1e4, poisson=0.45, density=1000.0, rayleigh_stiffness=0.01, rayleigh_mass=0.1)
    lo, hi = v.min(0), v.max(0)
    tip = v[int(np.argmax(v[:, 0]))]
    sims = []
    for adaptive in (None, of.AdaptiveParams(min_level=3)):
        s = of.Simulation(body, mat, law=law, tolerance=1e-6, max_iterations=500, adaptive=adaptive)
        s.fix_box(lo - 1.0, [lo[0] + 0.15 * (hi[0] - lo[0]), hi[1] + 1.0, hi[2] + 1.0])
        s.add_spring(tip, tip + [0.0, 0.0, -0.02], 20.0)
        # Every step taken whole on both sides (a coarse Neo-Hookean leaf that inverts
        # would send one run, not the other, into substeps of another time step).
        s.max_inverted_fraction = 1.0
        sims.append(s)
    uni, ad = sims
    worst = motion = 0.0
    for k in range(20):
        iu, ia = uni.step(0.01), ad.step(0.01)
        assert iu["converged"] and ia["converged"] and ia["dofs"] == ad.dofs
        du = uni.deformed_surface() - body.surface_vertices
        motion = max(motion, float(np.linalg.norm(du, axis=1).max()))
        worst = max(worst, float(np.linalg.norm(ad.deformed_surface() - uni.deformed_surface(), axis=1).max()))
        if k == 9:
            restored = of.Simulation.from_bytes(ad.to_bytes())
    assert ad.dofs < uni.dofs / 2
    assert motion > 5e-3 and worst < 0.15 * motion, f"{law}: {worst:.2e} m off a motion of {motion:.2e} m"
    for _ in range(3):
        restored.step(0.01)
    # (The restored run is three steps behind: compare it with a replay from the same save.)
    replay = of.Simulation.from_bytes(restored.to_bytes())
    assert np.array_equal(replay.deformed_surface(), restored.deformed_surface())
