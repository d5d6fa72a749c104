"""Meshes as they come (issue 21, item 5): OBJ files as exporters write them, STL, PLY and
OFF through trimesh; open, non-manifold, inconsistently oriented, overlapping and nested
surfaces filled by the generalized winding number, clean closed ones exactly as before."""

from __future__ import annotations

import time
import warnings
from pathlib import Path

import numpy as np
import pytest

import octoflex as of
from octoflex.io import read_surface
from octoflex.shapes import icosphere

from conftest import data_file

FIXTURES = Path(__file__).resolve().parent / "data" / "meshes"


def quiet(fn, *args, **kw):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", of.OctoflexWarning)
        return fn(*args, **kw)


def sphere_volume():
    v, f = icosphere(2, radius=0.05)
    return of.Body.from_mesh(v, f, max_level=4).source_volume


@pytest.mark.parametrize("name", ["sphere_face_normals.obj", "sphere_uv_groups.obj", "sphere_ascii.stl", "sphere_binary.stl", "sphere.ply", "sphere.off"])
def test_every_format_gives_the_closed_sphere(name):
    # The two OBJ files are the kind meshio refused ("len(points) = 162, but
    # len(point_data["obj:vn"]) = 960"): normals and texture coordinates per face corner.
    v, f = read_surface(FIXTURES / name)
    assert v.dtype == np.float64 and f.dtype == np.int64 and f.shape == (320, 3)
    with warnings.catch_warnings():
        warnings.simplefilter("error", of.OctoflexWarning)  # clean and closed: no repair
        b = of.Body.from_mesh(v, f, max_level=4)
    r = b.mesh_report()
    assert "repair" not in r and r["enclosed_volume"] == pytest.approx(sphere_volume(), rel=1e-6)
    assert b.fill_volume(4) == pytest.approx(r["enclosed_volume"], rel=2e-3)


def test_obj_polygons_objects_and_negative_indices():
    # A cube of quads and an octagonal prism, faces given with negative (relative) indices.
    v, f = read_surface(FIXTURES / "polygons_negative.obj")
    assert len(v) == 24 and len(f) == 12 + 12 + 16
    with warnings.catch_warnings():
        warnings.simplefilter("error", of.OctoflexWarning)
        b = of.Body.from_mesh(v, f, max_level=5)
    prism = 2 * np.sqrt(2) * 0.02**2 * 0.05
    assert b.mesh_report()["enclosed_volume"] == pytest.approx(0.04**3 + prism, rel=1e-7)  # 9 decimals in the file


def test_open_non_manifold_mesh_is_filled_by_winding_with_a_report():
    v, f = read_surface(FIXTURES / "sphere_open_fin.obj")
    with pytest.warns(of.OctoflexWarning, match=r"not a clean closed surface \(8 boundary edges in 3 holes, 1 non-manifold edges; 1 component\): filled by the generalized winding number"):
        b = of.Body.from_mesh(v, f, max_level=4)
    r = b.mesh_report()["repair"]
    assert (r["boundary_edges"], r["holes"], r["non_manifold_edges"], r["components"]) == (8, 3, 1, 1)
    assert r["hole_rays"] > 0 and b.fill_volume(4) == pytest.approx(sphere_volume(), rel=1e-2)
    with pytest.raises(of.MeshError, match="not closed"):
        of.Body.from_mesh(v, f, max_level=4, repair="none")


def test_repair_modes():
    v, f = icosphere(3, radius=0.5)
    exact = of.Body.from_mesh(v, f, max_level=5)
    forced = of.Body.from_mesh(v, f, max_level=5, repair="winding")
    assert "repair" not in exact.mesh_report()
    r = forced.mesh_report()["repair"]
    assert r["boundary_edges"] == r["holes"] == r["non_manifold_edges"] == 0 and r["hole_rays"] == 0
    assert forced.fill_volume(5) == pytest.approx(exact.fill_volume(5), rel=1e-9)
    assert forced.source_volume == pytest.approx(exact.source_volume, rel=1e-12)
    with pytest.raises(of.InputError, match=r'repair must be "auto" .* got "magic"'):
        of.Body.from_mesh(v, f, repair="magic")


def test_inconsistent_orientation_is_turned():
    v, f = icosphere(3, radius=0.5)
    g = f.copy()
    g[::9] = g[::9, ::-1]
    with pytest.warns(of.OctoflexWarning, match=r"\d+ triangles oriented against their neighbours \(turned\)"):
        b = of.Body.from_mesh(v, g, max_level=5)
    assert b.mesh_report()["repair"]["reoriented_triangles"] == len(g[::9])
    ref = of.Body.from_mesh(v, f, max_level=5)
    assert b.fill_volume(5) == pytest.approx(ref.fill_volume(5), rel=1e-9)


def test_overlapping_and_nested_shells_are_united():
    a, fa = icosphere(3, radius=0.5)
    b, fb = icosphere(3, radius=0.5, center=(0.5, 0.0, 0.0))
    single = of.Body.from_mesh(a, fa, max_level=5).source_volume
    body = quiet(of.Body.from_mesh, np.concatenate([a, b]), np.concatenate([fa, fb + len(a)]), max_level=5)
    r = body.mesh_report()["repair"]
    lens = np.pi * (4 * 0.5 + 0.5) * (2 * 0.5 - 0.5) ** 2 / 12 * single / (4 / 3 * np.pi * 0.125)
    assert r["components"] == 2 and r["overlap_volume"] == pytest.approx(lens, rel=0.03)
    assert body.fill_volume(5) == pytest.approx(2 * single - lens, rel=5e-3)
    inner, fi = icosphere(2, radius=0.2)
    nested = quiet(of.Body.from_mesh, np.concatenate([a, inner]), np.concatenate([fa, fi + len(a)]), max_level=5)
    assert nested.fill_volume(5) == pytest.approx(single, rel=5e-3)
    assert nested.mesh_report()["repair"]["overlap_volume"] > 0


def liver():
    v, f = read_surface(data_file("liver-smooth.obj"))
    return v * 0.01, f  # the file's centimetres


def test_winding_fill_on_the_closed_liver_agrees_with_the_exact_fill():
    v, f = liver()
    exact = of.Body.from_mesh(v, f, max_level=6)
    wind = of.Body.from_mesh(v, f, max_level=6, repair="winding")
    assert abs(wind.fill_volume(6) / exact.fill_volume(6) - 1) < 5e-3  # target 0.5 %
    assert np.array_equal(wind.cells(6), exact.cells(6))


def test_liver_with_one_percent_of_its_triangles_removed():
    v, f = liver()
    closed = of.Body.from_mesh(v, f, max_level=7).source_volume
    keep = np.ones(len(f), bool)
    keep[np.random.default_rng(7).choice(len(f), size=len(f) // 100, replace=False)] = False
    t0 = time.perf_counter()
    body = quiet(of.Body.from_mesh, v, f[keep], max_level=7)
    wall = time.perf_counter() - t0
    r = body.mesh_report()["repair"]
    assert r["holes"] >= 30 and r["hole_rays"] > 0
    assert abs(body.fill_volume(7) / closed - 1) < 1e-2  # target 1 %
    assert wall < 10.0, f"the winding fill at Nmax 7 took {wall:.1f} s (target 10 s)"
