"""Bodies from label images: NIfTI and NRRD in, the affine honoured, every label's volume
exact at every level, the marching-cubes surface, the example CT (issue 21, items 1, 2, 4)."""

from __future__ import annotations

import time
import warnings

import numpy as np
import pytest

import octoflex as of
from octoflex.images import _signed_volume, prepare_labels, read_labels, volume_centroid

from conftest import data_file

nib = pytest.importorskip("nibabel")
nrrd = pytest.importorskip("nrrd")
pytest.importorskip("skimage")


def blob(shape=(17, 13, 9), seed=0):
    """Two labels (7 and 3) in an ellipsoid that does not touch the border, and a third (9)."""
    i, j, k = np.meshgrid(*[np.arange(n) - (n - 1) / 2 for n in shape], indexing="ij")
    r = (i / (shape[0] / 2.4)) ** 2 + (j / (shape[1] / 2.4)) ** 2 + (k / (shape[2] / 2.4)) ** 2
    a = np.zeros(shape, np.int16)
    a[r < 1] = 7
    a[(r < 1) & (i > 2)] = 3
    a[(r < 0.15)] = 9
    return a


def quiet(fn, *args, **kw):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", of.OctoflexWarning)
        return fn(*args, **kw)


def label_volumes_exact(body, labels, counts, voxel_volume, tol=1e-9):
    for level in range(body.max_level + 1):
        h3 = body.cell_size(level) ** 3
        total = np.zeros_like(body.fill(level))
        for lab in labels:
            f = body.label_fill(lab, level)
            total += f
            assert f.sum() * h3 == pytest.approx(counts[lab] * voxel_volume, rel=tol), (lab, level)
        assert np.allclose(total, body.fill(level), rtol=0, atol=1e-12), level


def test_example_ct_liver_and_gallbladder_exact_and_fast():
    path = data_file("example_seg.nii.gz")
    data, affine = read_labels(path)
    assert data.shape == (122, 101, 30) and np.allclose(np.abs(np.diag(affine)[:3]), 0.003)
    counts = {5: int((data == 5).sum()), 4: int((data == 4).sum())}
    assert counts == {5: 38634, 4: 1333}
    quiet(of.load_body, path, labels=[5, 4], max_level=3)  # imports and caches warm
    best = np.inf
    for _ in range(2):
        t0 = time.perf_counter()
        body = quiet(of.load_body, path, labels=[5, 4], max_level=6)
        best = min(best, time.perf_counter() - t0)
    assert best < 1.0, f"the liver + gallbladder body at Nmax 6 took {best:.2f} s (target 1 s)"
    vv = 0.003 ** 3
    label_volumes_exact(body, [5, 4], counts, vv)
    stats = body.label_stats()
    assert stats["5"]["voxels"] == 38634 and stats["5"]["volume"] == pytest.approx(38634 * vv, rel=1e-12)
    assert body.fill_volume(6) == pytest.approx((38634 + 1333) * vv, rel=1e-12)
    assert body.labels == [5, 4]
    # The image's 30 slices cut the liver at both ends.
    assert body.touches_border == ["z-", "z+"]
    # The surface encloses the voxels' volume and sits where they are.
    v, t = body.surface_vertices, body.surface_triangles
    assert _signed_volume(v, t) == pytest.approx(body.source_volume, rel=1e-9)
    idx = np.argwhere((data == 5) | (data == 4))
    centre = affine[:3, :3] @ idx.mean(axis=0) + affine[:3, 3]
    assert np.linalg.norm(volume_centroid(v, t) - centre) < 1e-4


def test_border_warning_says_it_is_cut():
    with pytest.warns(of.OctoflexWarning, match=r"reach the image border \(z-, z\+\): the body is cut flat there"):
        of.load_body(data_file("example_seg.nii.gz"), labels=[5], max_level=3)
    a = blob()
    with warnings.catch_warnings():
        warnings.simplefilter("error", of.OctoflexWarning)  # none inside the image
        b = of.Body.from_labels(a, np.diag([0.002, 0.002, 0.002, 1.0]), max_level=3)
    assert b.touches_border == []


@pytest.mark.parametrize("level,margin,root", [(2, 0.05, None), (4, 0.31, None), (5, 0.0, None), (3, 0.0, ([-0.0517, -0.0291, -0.0233], 0.123))])
def test_every_label_exact_at_every_level_for_any_alignment(level, margin, root):
    a = blob()
    affine = np.diag([0.0031, 0.0027, 0.0043, 1.0])
    affine[:3, 3] = [-0.0233, -0.0149, -0.0171]
    kw = {"root": root} if root else {}
    b = of.Body.from_labels(a, affine, max_level=level, margin=margin, **kw)
    counts = {lab: int((a == lab).sum()) for lab in (3, 7, 9)}
    assert sorted(b.labels) == [3, 7, 9]
    label_volumes_exact(b, [3, 7, 9], counts, float(np.prod(np.diag(affine)[:3])))


def test_flips_and_permutations_of_the_affine_are_honoured():
    a = blob()
    affine = np.diag([0.002, 0.003, 0.004, 1.0])
    affine[:3, 3] = [0.01, -0.02, 0.03]
    ref = of.Body.from_labels(a, affine, max_level=4)
    # The same voxels stored with axis 0 reversed and axes 1, 2 swapped, the affine saying so.
    b = np.flip(a, axis=0).transpose(0, 2, 1)
    m = np.zeros((4, 4))
    m[3, 3] = 1
    m[0, 0] = -0.002
    m[1, 2] = 0.003
    m[2, 1] = 0.004
    m[:3, 3] = [0.01 + 0.002 * (a.shape[0] - 1), -0.02, 0.03]
    other = of.Body.from_labels(b, m, max_level=4)
    assert np.allclose(other.root[0], ref.root[0], rtol=0, atol=1e-15) and other.root[1] == pytest.approx(ref.root[1], rel=1e-15)
    assert np.array_equal(other.cells(4), ref.cells(4))
    assert np.allclose(other.fill(4), ref.fill(4), atol=1e-14)
    assert np.allclose(other.surface_vertices.mean(0), ref.surface_vertices.mean(0), atol=1e-12)


def test_prepare_maps_labels_to_indices_along_world_axes():
    a = np.zeros((3, 4, 5), np.int32)
    a[0, 1, 2] = 40
    a[2, 3, 4] = -2
    affine = np.diag([-1.0, 2.0, 3.0, 1.0])
    index, origin, spacing, values = prepare_labels(a, affine, select=[-2, 40])
    assert values == [-2, 40] and spacing == [1.0, 2.0, 3.0] and origin == [-2.0, 0.0, 0.0]
    assert index.dtype == np.uint16 and index.shape == (3, 4, 5)
    assert index[2, 1, 2] == 2 and index[0, 3, 4] == 1 and index.sum() == 3


def nifti(tmp_path, data, affine, unit=None, name="seg.nii.gz"):
    img = nib.Nifti1Image(data, affine)
    if unit:
        img.header.set_xyzt_units(unit)
    p = tmp_path / name
    nib.save(img, str(p))
    return p


@pytest.mark.parametrize("unit,scale", [(None, 1e-3), ("mm", 1e-3), ("meter", 1.0), ("micron", 1e-6)])
def test_nifti_length_units(tmp_path, unit, scale):
    a = blob()
    p = nifti(tmp_path, a, np.diag([2.0, 2.0, 3.0, 1.0]), unit)
    data, affine = read_labels(p)
    assert np.allclose(np.diag(affine)[:3], np.array([2.0, 2.0, 3.0]) * scale)
    if scale >= 1e-3:
        b = of.load_body(p, max_level=3)
        assert b.source_volume == pytest.approx((a > 0).sum() * 12 * scale**3, rel=1e-12)


def test_nrrd_in_lps_gives_the_nifti_body(tmp_path):
    a = blob()
    aff = np.diag([2.0, 2.5, 3.0, 1.0])
    aff[:3, 3] = [10.0, -20.0, 30.0]
    ref = of.load_body(nifti(tmp_path, a, aff), max_level=4, labels=[3, 7])
    # The same image as NRRD in LPS (x and y negated), millimetres, and as a detached header.
    header = {"space": "left-posterior-superior", "space directions": np.diag([-2.0, -2.5, 3.0]),
              "space origin": np.array([-10.0, 20.0, 30.0]), "space units": ["mm", "mm", "mm"]}
    for name in ("seg.nrrd", "seg.nhdr"):
        p = tmp_path / name
        nrrd.write(str(p), a, header, detached_header=name.endswith(".nhdr"))
        b = of.load_body(p, max_level=4, labels=[3, 7])
        assert np.allclose(b.root[0], ref.root[0], rtol=0, atol=1e-15) and b.root[1] == pytest.approx(ref.root[1], rel=1e-15)
        assert np.array_equal(b.cells(4), ref.cells(4)) and np.allclose(b.fill(4), ref.fill(4), atol=1e-14)
    # Spacings only (no space directions), in centimetres.
    p = tmp_path / "cm.nrrd"
    nrrd.write(str(p), a, {"spacings": [0.2, 0.25, 0.3]})
    _, affine = read_labels(p)
    assert np.allclose(np.diag(affine)[:3], [0.2e-3, 0.25e-3, 0.3e-3])  # no units: millimetres
    nrrd.write(str(p), a, {"space directions": np.diag([0.2, 0.25, 0.3]), "space units": ["cm"] * 3, "space": "RAS"})
    _, affine = read_labels(p)
    assert np.allclose(np.diag(affine)[:3], [0.002, 0.0025, 0.003])


def test_union_and_per_label_surfaces_keep_each_volume():
    a = blob()
    affine = np.diag([0.002, 0.002, 0.002, 1.0])
    for smoothing in (0, 10):
        b = of.Body.from_labels(a, affine, max_level=4, smoothing=smoothing)
        assert _signed_volume(b.surface_vertices, b.surface_triangles) == pytest.approx(b.source_volume, rel=1e-9)
    per = of.Body.from_labels(a, affine, max_level=4, surface="labels")
    assert len(per.surface_vertices) > len(b.surface_vertices)
    assert _signed_volume(per.surface_vertices, per.surface_triangles) == pytest.approx(per.source_volume, rel=1e-9)
    with pytest.raises(of.InputError, match='surface must be "union"'):
        of.Body.from_labels(a, affine, surface="each")


def test_image_body_simulates_and_writes_paraview(tmp_path):
    import meshio

    from octoflex.io import SeriesWriter

    a = blob()
    b = of.Body.from_labels(a, np.diag([0.004, 0.004, 0.004, 1.0]), max_level=4)
    sim = of.Simulation(b, of.Material(young=3e4, poisson=0.4), gravity=[0, 0, -9.81])
    lo = b.surface_vertices.min(0)
    sim.fix_box((lo - 1).tolist(), [lo[0] + 0.012, 1, 1])
    w = SeriesWriter(tmp_path, "blob")
    w.write(sim)
    sim.step(0.01)
    w.write(sim)
    x = sim.deformed_surface()
    assert x.shape == b.surface_vertices.shape and np.abs(x - b.surface_vertices).max() > 0
    m = meshio.read(tmp_path / "blob_0001.vtu")
    assert np.allclose(m.points, x) and "displacement" in m.point_data


def test_float_image_with_integer_values_is_a_label_map_and_threshold_segments():
    a = blob().astype(np.float32)
    affine = np.diag([0.002, 0.002, 0.002, 1.0])
    b = of.Body.from_labels(a, affine, max_level=3)
    assert sorted(b.labels) == [3, 7, 9]
    intensity = a * 10.0 + 0.5
    t = of.Body.from_labels(intensity, affine, max_level=3, threshold=35.0)
    assert t.labels == [1]
    assert t.source_volume == pytest.approx(((a == 7) | (a == 9)).sum() * 8e-9, rel=1e-12)


# ---------------------------------------------------------------- command line

def octoflex(*args):
    import subprocess
    import sys

    r = subprocess.run([sys.executable, "-m", "octoflex.cli", *map(str, args)], capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stdout + r.stderr
    return r


def test_info_reports_each_label():
    import json

    r = octoflex("info", data_file("example_seg.nii.gz"), "--max-level", 5, "--labels", "5,4", "--json")
    info = json.loads(r.stdout)
    vv = 0.003**3
    assert set(info["labels"]) == {"5", "4"}
    for lab, n in (("5", 38634), ("4", 1333)):
        d = info["labels"][lab]
        assert d["voxels"] == n and d["volume"] == pytest.approx(n * vv, rel=1e-12) and d["fill_volume"] == pytest.approx(n * vv, rel=1e-9)
    assert info["fill_volume"] == pytest.approx((38634 + 1333) * vv, rel=1e-9)
    assert info["levels"][-1]["fill_volume"] == pytest.approx(info["fill_volume"], rel=1e-12)
    assert info["touches_border"] == ["z-", "z+"] and "cut flat there" in r.stderr
    # Without --labels: every non-zero label.
    every = json.loads(octoflex("info", data_file("example_seg.nii.gz"), "--max-level", 3, "--json").stdout)
    data, _ = read_labels(data_file("example_seg.nii.gz"))
    assert len(every["labels"]) == 41 and every["fill_volume"] == pytest.approx((data > 0).sum() * vv, rel=1e-9)
    table = octoflex("info", data_file("example_seg.nii.gz"), "--max-level", 3, "--labels", "4").stdout
    assert "label 4: 1333 voxels" in table and "voxel volume" in table


def test_simulate_an_image_scene(tmp_path):
    import json

    scene = tmp_path / "liver.toml"
    scene.write_text(f"""
gravity = [0, 0, -9.81]
[body]
image = "{data_file('example_seg.nii.gz')}"
labels = [5, 4]
max_level = 4
[material]
young = 3e4
poisson = 0.4
[[fixed]]
lo = [-1, -1, -1]
hi = [1, 1, 0.105]  # the lowest slices (the image starts at z = 94 mm)
[solver]
basis = "multigrid"
tolerance = 1e-6
[run]
mode = "dynamic"
dt = 0.01
steps = 3
""")
    octoflex("simulate", scene, "--json", tmp_path / "s.json", "--out", tmp_path / "out")
    s = json.loads((tmp_path / "s.json").read_text())
    assert len(s["steps"]) == 3 and all(st["converged"] for st in s["steps"])
    assert (tmp_path / "out" / "liver.pvd").exists()


def test_view_serves_an_image(tmp_path):
    pytest.importorskip("viser")
    import signal
    import socket
    import subprocess
    import sys
    import urllib.request

    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        port = sock.getsockname()[1]
    proc = subprocess.Popen([sys.executable, "-m", "octoflex.cli", "view", str(data_file("example_seg.nii.gz")), "--labels", "5,4", "--max-level", "3", "--port", str(port)],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        lines = []
        t0 = time.time()
        while time.time() - t0 < 120:
            line = proc.stdout.readline()
            if not line:
                break
            lines.append(line)
            if line.startswith("octoflex viewer: http://"):
                break
        assert lines and lines[-1].startswith(f"octoflex viewer: http://127.0.0.1:{port}"), "".join(lines)
        assert "<html" in urllib.request.urlopen(f"http://127.0.0.1:{port}", timeout=30).read().decode().lower()
    finally:
        proc.send_signal(signal.SIGINT)
        try:
            proc.wait(timeout=20)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
