"""Regions from a surface mesh of nested closed shells (an organ with a tumour inside):
``Body.from_mesh(..., regions="shells")``, ``[body] regions = "shells"``, ``octoflex info
--regions shells``. Region 1 is the outer solid less the inner shells, 2, 3, ... the inner
shells by nesting depth, then by decreasing volume."""

import json
import subprocess
import sys

import numpy as np
import pytest
import trimesh

import octoflex as of
from conftest import ROOT, inclusion_strain

ROOT_CUBE = ([0.0, 0.0, 0.0], 1.0)


def box(lo, hi):
    m = trimesh.creation.box(bounds=[lo, hi])
    return np.asarray(m.vertices, float), np.asarray(m.faces, np.int64)


def sphere(center, radius, subdivisions=3):
    m = trimesh.creation.icosphere(subdivisions=subdivisions, radius=radius)
    return np.asarray(m.vertices, float) + center, np.asarray(m.faces, np.int64)


def join(*parts):
    vs, fs, n = [], [], 0
    for v, f in parts:
        vs.append(v)
        fs.append(f + n)
        n += len(v)
    return np.concatenate(vs), np.concatenate(fs)


# On the rays' grid (512 rays across the root cube at these levels), so the fills are exact.
OUTER = box([0.125, 0.125, 0.125], [0.875, 0.75, 0.625])
INNER = box([0.3125, 0.3125, 0.25], [0.5625, 0.5, 0.4375])
V_OUTER, V_INNER = 0.75 * 0.625 * 0.5, 0.25 * 0.1875 * 0.1875


def region_volumes(body, level):
    h3 = body.cell_size(level) ** 3
    return {label: float(body.label_fill(label, level).sum()) * h3 for label in body.labels}


@pytest.mark.parametrize("max_level", [3, 5])
def test_region_fill_volumes_are_exact_at_every_level(max_level):
    # The inner shell first in the file: the numbering is by nesting, not by file order.
    body = of.Body.from_mesh(*join(INNER, OUTER), max_level=max_level, root=ROOT_CUBE, regions="shells")
    assert body.labels == [1, 2]
    want = {1: V_OUTER - V_INNER, 2: V_INNER}
    for level in range(max_level + 1):
        got = region_volumes(body, level)
        for label in (1, 2):
            assert abs(got[label] / want[label] - 1) < 1e-9, (level, label, got)
        assert abs(body.fill_volume(level) / V_OUTER - 1) < 1e-9
    stats = body.label_stats()
    assert set(stats) == {"1", "2"} and "voxels" not in stats["1"]
    assert abs(stats["2"]["volume"] / V_INNER - 1) < 1e-12 and abs(stats["1"]["volume"] / want[1] - 1) < 1e-12
    assert body.touches_border is None
    # The body's volume is the outer solid's (the divergence sum would count the inner twice).
    assert abs(body.source_volume / V_OUTER - 1) < 1e-12 and abs(body.mesh_report()["enclosed_volume"] / V_OUTER - 1) < 1e-12


def test_a_sphere_inside_gets_its_own_exact_fill():
    """A curved inner shell: its region's fill is, to round-off, the fill of the sphere alone,
    and the outer region's is the outer shell's fill less it (the fills of a clean closed mesh
    are kept); both within the fill's accuracy of the enclosed volumes."""
    s = sphere([0.5, 0.45, 0.4], 0.15)
    for level in (4, 6):
        body = of.Body.from_mesh(*join(OUTER, s), max_level=level, root=ROOT_CUBE, regions="shells")
        alone = of.Body.from_mesh(*s, max_level=level, root=ROOT_CUBE)
        outer = of.Body.from_mesh(*OUTER, max_level=level, root=ROOT_CUBE)
        got = region_volumes(body, level)
        v_sphere = alone.mesh_report()["enclosed_volume"]
        assert abs(got[2] / alone.fill_volume(level) - 1) < 1e-12
        assert abs((got[1] + got[2]) / outer.fill_volume(level) - 1) < 1e-12
        assert abs(got[2] / v_sphere - 1) < 5e-3 and abs(got[1] / (V_OUTER - v_sphere) - 1) < 5e-3
        # Cells cut by the sphere hold both regions; they add up to the cell's fill.
        total = body.label_fill(1, level) + body.label_fill(2, level)
        assert np.allclose(total, body.fill(level), rtol=0, atol=1e-12)
        assert np.count_nonzero((body.label_fill(1, level) > 0) & (body.label_fill(2, level) > 0)) > 10


def test_without_regions_nested_shells_keep_todays_answers():
    mesh = join(OUTER, INNER)
    with pytest.raises(of.MeshError, match="lie inside the largest with the same orientation"):
        of.Body.from_mesh(*mesh, max_level=3, root=ROOT_CUBE, repair="none")
    with pytest.warns(of.OctoflexWarning, match="winding number"):
        body = of.Body.from_mesh(*mesh, max_level=3, root=ROOT_CUBE)
    assert body.labels is None


def test_a_stiff_inclusion_lowers_the_strain_inside_it():
    body = of.Body.from_mesh(*join(box([0, 0, 0], [1, 1, 1]), sphere([0.5, 0.5, 0.5], 0.2)), max_level=4, root=ROOT_CUBE, regions="shells")
    plain, stiff = inclusion_strain(body, None), inclusion_strain(body, {2: of.Material(young=1e6, poisson=0.3)})
    assert plain < 0 and abs(stiff) < 0.2 * abs(plain), (stiff, plain)


def test_bad_shells_and_regions_are_refused():
    with pytest.raises(of.MeshError, match=r"shells of triangles 0 and 12 intersect .*neither 0 nor all of it"):
        of.Body.from_mesh(*join(box([0.1] * 3, [0.6] * 3), box([0.4] * 3, [0.8] * 3)), max_level=4, root=ROOT_CUBE, regions="shells")
    v, f = INNER
    with pytest.raises(of.MeshError, match=r"inside out .*a cavity, which is no region"):
        of.Body.from_mesh(*join(OUTER, (v, f[:, ::-1].copy())), max_level=3, root=ROOT_CUBE, regions="shells")
    with pytest.raises(of.InputError, match=r'regions must be "shells"'):
        of.Body.from_mesh(*OUTER, max_level=3, regions="labels")
    with pytest.raises(of.InputError, match=r'repair="winding"'):
        of.Body.from_mesh(*OUTER, max_level=3, regions="shells", repair="winding")
    body = of.Body.from_mesh(*join(OUTER, INNER), max_level=3, root=ROOT_CUBE, regions="shells")
    with pytest.raises(of.InputError, match=r"region label 3 is not in the body: its shells give the regions \[1, 2\]"):
        of.Simulation(body, of.Material(), regions={3: of.Material()})


SCENE = """
[body]
mesh = "organ.obj"
regions = "shells"
max_level = 4
root = {{ origin = [0, 0, 0], size = 1.0 }}

[material]
young = 1e4
poisson = 0.3

[[region]]
label = 2
young = {young}

[[fixed]]
lo = [-1, -1, -1]
hi = [2, 2, 0.13]

[[force]]
point = [0.5, 0.45, 0.62]
force = [0, 0, -1]

[run]
mode = "static"
"""


def test_scene_state_and_info_round_trip(tmp_path):
    from octoflex.scene import load

    trimesh.Trimesh(*join(OUTER, sphere([0.5, 0.45, 0.4], 0.15)), process=False).export(tmp_path / "organ.obj")
    (tmp_path / "organ.toml").write_text(SCENE.format(young=1e6))
    scene = load(tmp_path / "organ.toml")
    body = scene.build_body()
    assert body.labels == [1, 2]
    sim = scene.build(body)
    assert sim.regions[2].young == 1e6 and sim.material.young == 1e4
    sim.solve_static()
    sim.step(0.01)
    of.save_state(sim, tmp_path / "s.octoflex")
    back = of.load_state(tmp_path / "s.octoflex")
    assert back.body.labels == [1, 2] and back.body.label_stats() == body.label_stats()
    sim.step(0.01)
    back.step(0.01)
    assert np.array_equal(sim.displacement, back.displacement)

    r = subprocess.run([sys.executable, "-m", "octoflex.cli", "info", str(tmp_path / "organ.obj"), "--regions", "shells", "--max-level", "4",
                        "--json", "--body-only"], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    info = json.loads(r.stdout)
    assert set(info["labels"]) == {"1", "2"} and "voxels" not in info["labels"]["2"] and "touches_border" not in info
    assert abs(sum(d["fill_volume"] for d in info["labels"].values()) / info["fill_volume"] - 1) < 1e-12
    assert abs(info["labels"]["2"]["fill_volume"] / info["labels"]["2"]["volume"] - 1) < 5e-3

    (tmp_path / "bad.toml").write_text(SCENE.format(young=1e6).replace("label = 2", "label = 5"))
    with pytest.raises(of.InputError, match="region label 5 is not in the body"):
        load(tmp_path / "bad.toml").build()
    (tmp_path / "img.toml").write_text(SCENE.format(young=1e6).replace('mesh = "organ.obj"', 'box = { lo = [0, 0, 0], hi = [1, 1, 1] }'))
    with pytest.raises(of.InputError, match="body.regions .* give body.mesh"):
        load(tmp_path / "img.toml")


def test_liver_tumour_example_runs():
    r = subprocess.run([sys.executable, str(ROOT / "examples" / "liver_tumour.py")], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    assert "region 2: volume 1.424 cm^3, fill volume 1.424 cm^3" in r.stdout and "when 100 times stiffer" in r.stdout
