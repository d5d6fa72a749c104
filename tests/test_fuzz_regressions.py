"""Inputs found by fuzzing and probing (fuzz/, ``make fuzz``) that once crashed, hung or
raised a non-octoflex exception; each must now get an octoflex error (or a result).

Every case runs in a child interpreter with a timeout: a hang inside Rust (or inside a
C extension) holds the main thread, where neither SIGALRM nor pytest-timeout's signal
method can interrupt it, but a child process can always be killed."""

import json
import subprocess
import sys
from pathlib import Path

import pytest

REGRESSIONS = Path(__file__).resolve().parent.parent / "fuzz" / "regressions"
FORMATS = ["obj", "stl", "off", "ply"]  # as in fuzz/fuzz_mesh.py: format = FORMATS[(byte 0 // 2) % 4]
TIMEOUT_S = 60  # each case takes well under 2 s; a hang is what this catches

# The child: runs one case and prints one JSON line: {"stage", "error", "octoflex", "message"}
# for an exception, {"stage": "body", "finite": bool} for a built body.
CHILD = r"""
import json, sys
import numpy as np
import octoflex as of

def report(**kw):
    print("RESULT " + json.dumps(kw))

kind, arg, extra = sys.argv[1], sys.argv[2], sys.argv[3]
stage = "read"
try:
    if kind == "mesh":
        from octoflex.io import read_surface
        v, f = read_surface(arg)
        stage = "body"
        body = of.Body.from_mesh(v, f, max_level=int(extra))
        report(stage=stage, finite=bool(np.isfinite(body.fill(body.max_level)).all()))
    else:
        from octoflex import scene
        stage = "scene"
        scene.parse(open(arg).read(), base_dir=extra).build()
        report(stage=stage, finite=True)
except BaseException as e:  # SystemExit too: meshio once called sys.exit
    report(stage=stage, error=type(e).__name__, octoflex=isinstance(e, of.OctoflexError), message=str(e))
"""


def run_case(kind: str, arg: str, extra: str) -> dict:
    try:
        r = subprocess.run([sys.executable, "-c", CHILD, kind, arg, extra], capture_output=True, text=True, timeout=TIMEOUT_S)
    except subprocess.TimeoutExpired:
        pytest.fail(f"{kind} case {arg} did not return within {TIMEOUT_S} s (a hang; the child was killed)")
    lines = [ln for ln in r.stdout.splitlines() if ln.startswith("RESULT ")]
    assert r.returncode == 0 and len(lines) == 1, f"the child crashed (exit {r.returncode}):\n{r.stdout}\n{r.stderr}"
    return json.loads(lines[0][len("RESULT "):])


def test_the_child_tells_octoflex_errors_foreign_errors_and_results_apart(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text("[body\n")
    r = run_case("scene", str(bad), str(tmp_path))
    assert (r["stage"], r["error"], r["octoflex"]) == ("scene", "InputError", True), r
    r = run_case("scene", str(tmp_path), str(tmp_path))  # open() of a directory: an OSError
    assert r["octoflex"] is False and r["error"] in ("IsADirectoryError", "PermissionError"), r
    ok = tmp_path / "ok.toml"
    ok.write_text("[body]\nbox = { lo = [0,0,0], hi = [1,1,1] }\nmax_level = 1\n")
    assert run_case("scene", str(ok), str(tmp_path)) == {"stage": "scene", "finite": True}


@pytest.mark.parametrize("name", sorted(p.name for p in REGRESSIONS.glob("mesh-*")))
def test_mesh_file_regression(tmp_path, name):
    data = (REGRESSIONS / name).read_bytes()
    path = tmp_path / f"mesh.{FORMATS[(data[0] // 2) % len(FORMATS)]}"
    path.write_bytes(data[2:])
    r = run_case("mesh", str(path), str(data[1] % 4))
    if "error" not in r:
        assert r["finite"], r
        return
    assert r["octoflex"], f"a non-octoflex exception at the {r['stage']} stage: {r['error']}: {r['message']}"
    if r["stage"] == "read":
        assert any(s in r["message"] for s in ("could not read", "malformed", "no triangles")), r
    else:
        assert r["error"] == "MeshError", r


def test_regressions_are_present():
    # A missing directory would parametrise nothing and pass.
    assert len(list(REGRESSIONS.glob("mesh-*"))) >= 4, f"fuzz regressions missing from {REGRESSIONS}"


def test_meshio_sys_exit_does_not_end_the_program(tmp_path):
    # meshio calls sys.exit(1) when no reader of an extension succeeds (found by fuzzing).
    # (Surface formats now go to trimesh; meshio still reads the volume formats such as VTK.)
    p = tmp_path / "cube.vtk"
    p.write_text("garbage\n")  # meshio's VTK reader raises ReadError, then meshio exits
    r = run_case("mesh", str(p), "2")
    assert r["error"] == "InputError" and "could not read" in r["message"], r
    assert "Illegal VTK header" in r["message"]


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
    import re

    p = tmp_path / "scene.toml"
    p.write_text(text)
    r = run_case("scene", str(p), str(tmp_path))
    assert r.get("error") == "InputError" and re.search(match, r["message"]), r
