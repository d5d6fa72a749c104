"""N_Rend: the surface for a camera (Simulation.surface_for_camera, octoflex.rendering)."""

import numpy as np
import pytest

import octoflex as of
from octoflex.bench.nrend import check, far_camera, loaded_simulation, side_camera
from octoflex.rendering import Camera, project, visible_vertices
from octoflex.shapes import organ

from conftest import data_file


@pytest.fixture(scope="module")
def organ_sim():
    v, t = organ(4)
    return loaded_simulation(v, t, 4)


def test_full_level_is_the_deformed_surface(organ_sim):
    sim = organ_sim
    assert np.array_equal(sim.surface_at_level(sim.body.max_level), sim.deformed_surface())
    coarse = sim.surface_at_level(1)
    assert coarse.shape == sim.deformed_surface().shape and coarse.dtype == np.float64
    # The load bends the organ: the coarse field really differs from the full one.
    assert np.abs(coarse - sim.deformed_surface()).max() > 1e-4


def test_affine_displacement_is_reproduced_at_every_level(organ_sim):
    body = organ_sim.body
    sim = of.Simulation(body, of.Material(young=1e4, poisson=0.3, density=1000.0))
    x = body.node_positions()
    a = np.array([[0.1, -0.05, 0.02], [0.03, 0.2, -0.01], [-0.04, 0.01, 0.15]])
    u = x @ a.T + np.array([0.001, -0.002, 0.003])
    sim.set_state(u, np.zeros_like(u), 0.0)
    full = sim.deformed_surface()
    for level in range(body.max_level + 1):
        assert np.abs(sim.surface_at_level(level) - full).max() < 1e-12, level
    cam = side_camera(np.asarray(body.surface_vertices))
    _, levels, info = sim.surface_for_camera(cam)
    # Nothing to lose: every visible vertex takes the coarsest level.
    assert info["at_full_level"] == 0 and levels.max() <= 1


@pytest.mark.parametrize("which", ["close", "far"])
def test_camera_surface_within_one_pixel_on_the_organ(organ_sim, which):
    v = np.asarray(organ_sim.body.surface_vertices)
    cam = side_camera(v) if which == "close" else far_camera(v)
    r = check(organ_sim, cam, tolerance_px=0.5, repeats=1)
    assert r["truly_visible"] > 50
    assert r["missed_visible"] == 0
    assert r["max_visible_error_px"] <= 0.5
    assert r["hidden_coarser"]
    assert r["work_saved"] > 0.2


def test_output_shapes_and_info(organ_sim):
    sim = organ_sim
    cam = Camera(position=[0.0, -0.4, 0.1], look_at=[0.0, 0.0, 0.0], fov_y_degrees=50, height_px=480)
    verts, levels, info = sim.surface_for_camera(cam)
    n = len(sim.body.surface_vertices)
    assert verts.shape == (n, 3) and verts.dtype == np.float64
    assert levels.shape == (n,) and levels.dtype == np.uint8
    assert info["visible"].shape == (n,) and info["visible"].dtype == np.bool_
    assert info["bound"].shape == (n,)
    assert sum(info["per_level"]) == n
    assert 0 < info["coefficient_reads"] < info["coefficient_reads_full"]
    # The guaranteed bound holds against the full surface.
    err = np.linalg.norm(verts - sim.deformed_surface(), axis=1)
    assert np.all(err <= info["bound"] * (1 + 1e-9) + 1e-14)
    # A dict camera gives the same surface.
    d = {"position": [0.0, -0.4, 0.1], "forward": [0.0, 0.4, -0.1], "fov_y_degrees": 50, "height_px": 480}
    v2, l2, _ = sim.surface_for_camera(d)
    assert np.array_equal(v2, verts) and np.array_equal(l2, levels)


@pytest.mark.parametrize(
    "bad",
    [
        {"position": [np.nan, 0, 0], "look_at": [0, 0, 0]},
        {"position": [0, -1, 0], "look_at": [0, 0, 0], "fov_y_degrees": 0},
        {"position": [0, -1, 0], "look_at": [0, 0, 0], "fov_y_degrees": 180},
        {"position": [0, -1, 0], "look_at": [0, 0, 0], "height_px": 0},
        {"position": [0, -1, 0], "look_at": [0, 0, 0], "height_px": -10},
        {"position": [0, -1, 0], "look_at": [0, -1, 0]},
        {"position": [0, -1, 0]},
        {"position": [0, -1], "look_at": [0, 0, 0]},
        {"position": [0, -1, 0], "look_at": [0, 0, 0], "fov": 45},
    ],
)
def test_bad_cameras_raise_input_error(organ_sim, bad):
    with pytest.raises(of.InputError):
        organ_sim.surface_for_camera(bad)


def test_bad_parameters_raise_input_error(organ_sim):
    cam = {"position": [0, -1, 0], "look_at": [0, 0, 0]}
    with pytest.raises(of.InputError):
        organ_sim.surface_for_camera(cam, tolerance_px=0.0)
    with pytest.raises(of.InputError):
        organ_sim.surface_for_camera(cam, backface_cos=1.5)
    with pytest.raises(of.InputError):
        organ_sim.surface_at_level(99)
    with pytest.raises(of.InputError):
        organ_sim.surface_for_camera("camera")


def test_coarser_probe_is_still_exact_on_visible_vertices(organ_sim):
    v = np.asarray(organ_sim.body.surface_vertices)
    t = np.asarray(organ_sim.body.surface_triangles)
    cam = side_camera(v)
    verts, levels, info = organ_sim.surface_for_camera(cam, probe_level=1)
    full = organ_sim.deformed_surface()
    truly = visible_vertices(cam, full, t)
    assert not np.any(truly & ~info["visible"])
    err = np.linalg.norm(project(cam, verts)[0] - project(cam, full)[0], axis=1)
    assert err[truly].max() <= 0.5


def test_liver_one_side_within_one_pixel():
    from octoflex.io import read_surface

    v, t = read_surface(data_file("liver-smooth.obj"))
    v = v * 0.01
    sim = loaded_simulation(v, t, 5)
    assert np.linalg.norm(sim.deformed_surface() - v, axis=1).max() > 0.005  # clearly deformed (> 5 mm of 6.4 cm)
    for cam in (side_camera(v), far_camera(v)):
        r = check(sim, cam, tolerance_px=0.5, repeats=1)
        assert r["truly_visible"] > 300
        assert r["missed_visible"] == 0
        assert r["max_visible_error_px"] <= 1.0
        assert r["hidden_coarser"]
        assert r["work_saved"] > 0.25


def test_viewer_shows_the_camera_surface_and_its_statistics():
    from octoflex.viewer import Viewer, demo_viewer_simulation

    viewer = Viewer(demo_viewer_simulation(max_level=4, gravity=True))
    assert viewer.render_level() == 4 and viewer.render_statistics() is None
    viewer._step()
    viewer._step()
    assert viewer._shown is viewer._surface            # no browser camera yet: the full surface
    c = viewer.center
    viewer.camera = {"position": (c + viewer.size * np.array([0.0, -0.5, 0.2])).tolist(), "look_at": c.tolist(),
                     "fov": np.radians(40.0), "aspect": 1.5, "distance": 1.0, "up": [0.0, 0.0, 1.0],
                     "image_height": 600, "image_width": 900}
    viewer._camera_version += 1
    viewer._step()
    st = viewer.render_statistics()
    assert st is not None and st["vertices"] == len(viewer._surface)
    assert st["min_level_used"] < 4 and viewer.render_level() <= 4
    assert 0 < st["work_saved"] < 1
    assert viewer._shown.shape == viewer._surface.shape
    bound = viewer.sim.surface_for_camera(viewer.render_camera())[2]["bound"]
    assert np.all(np.linalg.norm(viewer._shown - viewer._surface, axis=1) <= bound * (1 + 1e-9) + 1e-14)
    md = viewer._stats_markdown()
    assert "N_Rend (camera)" in md and "work saved" in md
    viewer.nrend = False
    viewer._step()
    assert viewer._shown is viewer._surface and "N_Rend: off" in viewer._stats_markdown()


def test_bench_nrend_prints_the_check(capsys):
    from octoflex.cli import main

    assert main(["bench", "nrend", "--demo-body", "--levels", "4", "--repeats", "1"]) == 0
    out = capsys.readouterr().out
    assert "N_Rend organ close camera Nmax 4: max visible error" in out and "work saved" in out
    assert "PASS" in out
