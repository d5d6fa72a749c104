"""Octree from surfaces: fill-ratio accuracy, formats, memory, embedding."""

import numpy as np
import pytest

import octoflex as of
from octoflex.io import read_surface
from octoflex.shapes import icosphere, organ
from conftest import data_file


@pytest.mark.parametrize("level", [5, 6, 7])
def test_liver_fill_volume_within_half_percent(level):
    v, f = read_surface(data_file("liver-smooth.obj"))
    body = of.Body.from_mesh(v, f, max_level=level)
    mesh_volume = body.mesh_report()["enclosed_volume"]
    for l in range(level + 1):
        assert abs(body.fill_volume(l) / mesh_volume - 1) < 5e-3


@pytest.mark.parametrize("level", [5, 6, 7])
def test_sphere_fill_volume_matches_analytic(level):
    v, f = icosphere(5, radius=0.3, center=(0.1, -0.2, 0.05))
    body = of.Body.from_mesh(v, f, max_level=level)
    assert abs(body.fill_volume(level) / (4 / 3 * np.pi * 0.3**3) - 1) < 5e-3


def test_level_8_is_supported_and_memory_follows_active_cells():
    v, f = icosphere(3, radius=1.0)
    b7 = of.Body.from_mesh(v, f, max_level=7)
    b8 = of.Body.from_mesh(v, f, max_level=8)
    n7, n8 = len(b7.fill(7)), len(b8.fill(8))
    assert n8 < 0.55 * 8**8  # sphere volume fraction of its cube is ~0.47 (with margin less)
    # Bytes per active cell stay flat when the level grows: storage ~ active cells, not 8^N.
    assert b8.memory_bytes() / n8 < 1.3 * b7.memory_bytes() / n7


def test_coarse_levels_and_cell_counts_are_consistent():
    v, f = organ(3)
    body = of.Body.from_mesh(v, f, max_level=5)
    stats = body.level_stats()
    assert [s["level"] for s in stats] == list(range(6))
    assert stats[0]["active_cells"] == 1 and stats[0]["vertices"] == 8
    for a, b in zip(stats, stats[1:]):
        assert a["active_cells"] <= b["active_cells"] <= 8 * a["active_cells"]
    assert sum(s["new_vertices"] for s in stats) == body.coefficient_count
    fills = body.fill(5)
    assert ((fills > 0) & (fills <= 1)).all()
    assert stats[5]["full_cells"] == int((fills >= 1 - 1e-12).sum())


def test_exact_root_and_default_root():
    v, f = icosphere(3, radius=0.5)
    b = of.Body.from_mesh(v, f, max_level=3, root=([-1, -1, -1], 2.0))
    assert b.root == ([-1.0, -1.0, -1.0], 2.0)
    b = of.Body.from_mesh(v, f, max_level=3)
    origin, size = b.root
    assert size == pytest.approx(1.05 * (v.max(0) - v.min(0)).max())


@pytest.mark.parametrize("fmt", ["obj", "stl", "ply", "off"])
def test_formats_read_by_meshio(tmp_path, fmt):
    import meshio

    v, f = organ(3)
    p = tmp_path / f"organ.{fmt}"
    meshio.write(str(p), meshio.Mesh(v, [("triangle", f)]))
    body = of.load_body(p, max_level=4)
    ref = of.Body.from_mesh(v, f, max_level=4)
    assert body.fill_volume(4) == pytest.approx(ref.fill_volume(4), rel=1e-6)


def test_surface_embedding_reproduces_rest_shape_and_moves_with_field():
    v, f = organ(3)
    body = of.Body.from_mesh(v, f, max_level=4)
    sim = of.Simulation(body, of.Material())
    assert np.allclose(sim.deformed_surface(), v)
    X = body.node_positions()
    G = np.array([[0.01, 0, 0], [0, -0.02, 0.003], [0, 0, 0.01]])
    sim.set_state(X @ G.T, np.zeros_like(X))
    # Trilinear interpolation reproduces linear fields exactly (vertices inside their cells).
    assert np.allclose(sim.deformed_surface(), v + v @ G.T, atol=1e-12)
