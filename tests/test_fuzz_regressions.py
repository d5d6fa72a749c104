"""Inputs found by fuzzing and probing (fuzz/, ``make fuzz``) that once crashed, hung or
raised a non-octoflex exception; each must now get an octoflex error (or a result)."""

import signal
from pathlib import Path

import numpy as np
import pytest

import octoflex as of
from octoflex import scene
from octoflex.io import read_surface

REGRESSIONS = Path(__file__).resolve().parent.parent / "fuzz" / "regressions"
FORMATS = ["obj", "stl", "off", "ply"]  # as in fuzz/fuzz_mesh.py: format = FORMATS[(byte 0 // 2) % 4]


class Hang(Exception):
    pass


def _alarm(signum, frame):
    raise Hang("did not return within 20 s")


@pytest.mark.parametrize("name", sorted(p.name for p in REGRESSIONS.glob("mesh-*")))
def test_mesh_file_regression(tmp_path, name):
    data = (REGRESSIONS / name).read_bytes()
    path = tmp_path / f"mesh.{FORMATS[(data[0] // 2) % len(FORMATS)]}"
    path.write_bytes(data[2:])
    old = signal.signal(signal.SIGALRM, _alarm)
    signal.alarm(20)
    try:
        try:
            v, f = read_surface(path)
        except of.OctoflexError as e:
            assert "could not read" in str(e) or "malformed" in str(e) or "no triangles" in str(e), str(e)
            return
        body = of.Body.from_mesh(v, f, max_level=data[1] % 4)
        assert np.isfinite(body.fill(body.max_level)).all()
    except of.MeshError:
        pass
    finally:
        signal.alarm(0)
        signal.signal(signal.SIGALRM, old)


def test_meshio_sys_exit_does_not_end_the_program(tmp_path):
    # meshio calls sys.exit(1) when no reader of an extension succeeds (found by fuzzing).
    # (Surface formats now go to trimesh; meshio still reads the volume formats such as VTK.)
    p = tmp_path / "cube.vtk"
    p.write_text("garbage\n")  # meshio's VTK reader raises ReadError, then meshio exits
    with pytest.raises(of.InputError, match="could not read .* as a mesh") as e:
        read_surface(p)
    assert "Illegal VTK header" in str(e.value)


BOX = "[body]\nbox = { lo = [0,0,0], hi = [1,1,1] }\n"


@pytest.mark.parametrize("text,match", [
    (BOX + 'margin = "x"\n', r"body\.margin must be a number"),
    (BOX + "max_level = 99999999999\n", r"body\.max_level must be in 0\.\.12"),
    ("fixed = 3\n" + BOX, r"fixed must be an array of tables \(write each entry as \[\[fixed\]\]\)"),
    ("probe = 1\n" + BOX, r"probe must be an array of tables"),
    (BOX + "[[fixed]]\nlo = [-1,-1,-1]\nhi = [0,2,2]\naxes = 5\n", r"fixed\[0\]\.axes must be a string"),
    ("[body]\nmesh = 5\n", r"body\.mesh must be a file path"),
    ("[body]\nmesh = 'a.obj'\nsamples_per_cell = 0\n", r"body\.samples_per_cell must be > 0"),
], ids=["margin-string", "max-level-overflow", "fixed-not-array", "probe-not-array", "axes-not-string", "mesh-not-string", "samples-zero"])
def test_scene_regression(tmp_path, text, match):
    # Each raised TypeError, ValueError or OverflowError before.
    with pytest.raises(of.InputError, match=match):
        scene.parse(text, base_dir=tmp_path).build()
