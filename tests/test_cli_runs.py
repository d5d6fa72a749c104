"""``octoflex simulate`` in real use: steps that stop at their cap are counted and warned
about, a run interrupted with Ctrl-C stops after the step in flight and leaves valid
outputs (exit status 130), a run that fails leaves the outputs of the steps done (exit
status 1), and outputs are written atomically (a kill never leaves half a file)."""

from __future__ import annotations

import json
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from conftest import ROOT

OCTOFLEX = [sys.executable, "-m", "octoflex.cli"]
BEAM = (ROOT / "examples" / "beam_dynamic.toml").read_text()
STATIC = (ROOT / "examples" / "beam.toml").read_text()


def scene(tmp_path, text, name="s.toml"):
    p = tmp_path / name
    p.write_text(text)
    return p


def capped(text, iterations=3, retry_residual=1.0):
    """The scene with a solver that cannot reach its tolerance in ``iterations`` (and, with
    ``retry_residual = 1``, accepts such steps instead of retrying them in substeps)."""
    return re.sub(r"\[solver\][^\[]*", f'[solver]\nbasis = "jacobi"\ntolerance = 1e-12\nmax_iterations = {iterations}\n'
                  f'retry_residual = {retry_residual}\n\n', text)


def series(out: Path, name: str) -> list[Path]:
    """The frames the .pvd names; every one must exist and read as a mesh."""
    import meshio

    pvd = (out / f"{name}.pvd").read_text()
    assert pvd.rstrip().endswith("</VTKFile>"), pvd[-200:]
    frames = [out / f for f in re.findall(r'file="([^"]+)"', pvd)]
    for f in frames:
        m = meshio.read(f)
        assert len(m.points) > 0 and "displacement" in m.point_data
    return frames


def test_steps_at_their_cap_are_warned_about_and_counted(tmp_path):
    p = scene(tmp_path, capped(BEAM))
    r = subprocess.run([*OCTOFLEX, "simulate", str(p), "--json", str(tmp_path / "s.json")], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    s = json.loads((tmp_path / "s.json").read_text())
    c = s["convergence"]
    assert c["steps"] == 50 and c["not_converged"] == sum(not st["converged"] for st in s["steps"]) > 40
    worst = max(st["residual"] for st in s["steps"] if not st["converged"])
    assert c["worst_residual"] == worst > 1e-12
    m = re.search(r"octoflex: warning: (\d+) of 50 steps stopped at max_iterations = 3 \(worst relative residual ([0-9.e+-]+)\); "
                  r"raise \[solver\] max_iterations or tolerance, or reduce dt", r.stderr)
    assert m, r.stderr
    assert int(m.group(1)) == c["not_converged"] and float(m.group(2)) == pytest.approx(worst, rel=0.05)


def test_converged_steps_print_no_warning(tmp_path):
    r = subprocess.run([*OCTOFLEX, "simulate", str(ROOT / "examples" / "beam_dynamic.toml"), "--json", str(tmp_path / "s.json")],
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    s = json.loads((tmp_path / "s.json").read_text())
    assert s["convergence"]["not_converged"] == 0 and s["convergence"]["steps"] == 50
    assert "warning" not in r.stderr
    assert s["run"] == {**s["run"], "requested": 50, "done": 50, "interrupted": False, "failed": None}


def test_a_static_solve_at_its_cap_is_warned_about_and_its_state_written(tmp_path):
    p = scene(tmp_path, STATIC.replace("max_iterations = 2000", "max_iterations = 3"))
    r = subprocess.run([*OCTOFLEX, "simulate", str(p), "--json", str(tmp_path / "s.json"), "--out", str(tmp_path / "o")],
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    assert re.search(r"octoflex: warning: the static solve stopped at its cap; the outputs hold the state it reached: "
                     r"CG did not converge: relative residual .* after 3 iterations", r.stderr), r.stderr
    s = json.loads((tmp_path / "s.json").read_text())
    assert s["convergence"]["not_converged"] == 1 and s["convergence"]["worst_residual"] > 1e-3
    assert s["steps"][0]["converged"] is False and s["steps"][0]["iterations"] == 3
    tip = np.array(s["probes"]["tip"])
    assert 0 < -tip[2] < 0.007125884863     # moved, but short of the converged deflection
    assert len(series(tmp_path / "o", "beam")) == 2


def test_ctrl_c_stops_after_the_step_and_leaves_valid_outputs(tmp_path):
    p = scene(tmp_path, BEAM.replace("steps = 50", "steps = 100000").replace("output_every = 5", "output_every = 3"))
    out, js = tmp_path / "o", tmp_path / "s.json"
    proc = subprocess.Popen([*OCTOFLEX, "simulate", str(p), "--out", str(out), "--json", str(js)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        t0 = time.time()
        while len(list(out.glob("*.vtu"))) < 4 and time.time() - t0 < 120:
            time.sleep(0.05)
        proc.send_signal(signal.SIGINT)
        stdout, stderr = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 130, stdout + stderr
    assert "Traceback" not in stderr
    assert re.search(r"octoflex: interrupted after (\d+) of 100000 steps; the outputs hold the steps done", stderr), stderr
    s = json.loads(js.read_text())
    done = s["run"]["done"]
    assert s["run"]["interrupted"] is True and 9 <= done < 100000 and len(s["steps"]) == done == len(s["probes"]["tip"])
    frames = series(out, "beam_dynamic")
    # The initial frame, every third step, and the last step done (written on the way out).
    assert len(frames) == 1 + done // 3 + (1 if done % 3 else 0)
    assert not list(out.glob(".*.tmp")), "a temporary file was left behind"


def test_steps_far_above_their_tolerance_are_retried_in_substeps_and_counted(tmp_path):
    # Jacobi with 5 iterations: too few for the beam's first 0.01 s step, enough for halves.
    p = scene(tmp_path, capped(BEAM, iterations=5, retry_residual=1e-3).replace("tolerance = 1e-12", "tolerance = 1e-6"))
    r = subprocess.run([*OCTOFLEX, "simulate", str(p), "--json", str(tmp_path / "s.json")], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    s = json.loads((tmp_path / "s.json").read_text())
    sub = [st for st in s["steps"] if st["substeps"] > 1]
    assert sub and all(st["rejected"] >= 1 and st["residual"] <= 1e-3 for st in sub), s["steps"][:3]
    c = s["convergence"]
    assert c["substepped"] == len(sub) and c["rejected"] == sum(st["rejected"] for st in s["steps"])
    assert re.search(rf"octoflex: note: {len(sub)} of 50 steps were retried in substeps \({c['rejected']} attempts rejected", r.stderr), r.stderr


def test_a_failed_run_exits_1_with_the_steps_done(tmp_path):
    p = scene(tmp_path, BEAM + "\n[[force]]\npoint = [0.9, 0.5, 0.5]\nforce = [1e300, 0, 0]\n")
    r = subprocess.run([*OCTOFLEX, "simulate", str(p), "--json", str(tmp_path / "s.json"), "--out", str(tmp_path / "o")],
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 1, r.stdout + r.stderr
    errors = [line for line in r.stderr.splitlines() if line.startswith("octoflex: error:")]
    assert len(errors) == 1 and "Traceback" not in r.stderr, r.stderr
    assert re.match(r"octoflex: error: step 1 \(t = 0 s\) failed: the step from t = 0 s \(dt = 0.01 s\) failed even as 16 substeps: "
                    r"the solve produced non-finite values .* reduce dt", errors[0]), errors
    s = json.loads((tmp_path / "s.json").read_text())
    assert s["run"]["failed"].startswith("step 1") and s["run"]["done"] == 0
    assert len(series(tmp_path / "o", "beam_dynamic")) == 1


def test_outputs_are_checked_before_the_scene_is_built(tmp_path):
    (tmp_path / "afile").write_text("x")
    t0 = time.perf_counter()
    r = subprocess.run([*OCTOFLEX, "simulate", str(ROOT / "examples" / "beam_dynamic.toml"), "--out", str(tmp_path / "afile" / "x")],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 2 and r.stdout == "", r.stdout + r.stderr
    assert r.stderr.strip() == (f"octoflex: error: --out '{tmp_path / 'afile' / 'x'}': '{tmp_path / 'afile'}' is a file, not a directory: "
                                "remove it or choose another --out directory")
    assert time.perf_counter() - t0 < 60


def test_a_failed_write_leaves_the_previous_file(tmp_path, monkeypatch):
    import meshio

    from octoflex import io

    path = tmp_path / "f.vtu"
    v = np.eye(3)
    io.write_surface_vtu(path, v, [[0, 1, 2]])
    before = path.read_bytes()

    def half_then_fail(filename, mesh, file_format=None, **kw):
        Path(filename).write_bytes(before[: len(before) // 2])
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(meshio, "write", half_then_fail)
    with pytest.raises(OSError):
        io.write_surface_vtu(path, 2 * v, [[0, 1, 2]])
    assert path.read_bytes() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["f.vtu"]
    io.write_json_atomic(tmp_path / "s.json", {"a": 1})
    monkeypatch.setattr(json, "dumps", lambda *a, **k: (_ for _ in ()).throw(ValueError("not serialisable")))
    with pytest.raises(ValueError):
        io.write_json_atomic(tmp_path / "s.json", {"a": 2})
    assert json.loads((tmp_path / "s.json").read_text()) == {"a": 1}


WRITER = """
import sys, numpy as np
from octoflex.io import SeriesWriter, write_json_atomic
from octoflex.shapes import icosphere
v, f = icosphere(4, radius=0.05)

class Sim:
    time = 0.0
    class body:
        surface_triangles = f
        surface_vertices = v
    def deformed_surface(self):
        return v * (1 + 0.01 * np.sin(self.time))

s, w = Sim(), SeriesWriter(sys.argv[1], "frames")
for k in range(100000):
    s.time = 0.01 * k
    w.write(s)
    write_json_atomic(sys.argv[1] + "/summary.json", {"frames": len(w.entries), "pad": list(range(100000))})
    print(k, flush=True)
"""


@pytest.mark.parametrize("delay", [0.4, 1.1, 1.9])
def test_a_kill_mid_write_leaves_only_whole_files(tmp_path, delay):
    out = tmp_path / "o"
    out.mkdir()
    proc = subprocess.Popen([sys.executable, "-c", WRITER, str(out)], stdout=subprocess.PIPE, text=True)
    try:
        assert proc.stdout.readline().strip() == "0"
        time.sleep(delay)
    finally:
        proc.kill()
        proc.wait()
    frames = series(out, "frames")
    assert len(frames) >= 1
    s = json.loads((out / "summary.json").read_text())
    assert s["frames"] in (len(frames), len(frames) - 1)     # written after its frame's .pvd


def test_a_reader_during_the_writes_sees_only_whole_files(tmp_path):
    """ParaView or a script reading while the run writes (the same as a kill at that
    instant): the .pvd, the JSON and every frame the .pvd names read whole, always."""
    out = tmp_path / "o"
    out.mkdir()
    proc = subprocess.Popen([sys.executable, "-c", WRITER, str(out)], stdout=subprocess.PIPE, text=True)
    reads = 0
    try:
        assert proc.stdout.readline().strip() == "0"
        t0 = time.time()
        while time.time() - t0 < 4.0:
            pvd = (out / "frames.pvd").read_text()
            assert pvd.rstrip().endswith("</VTKFile>"), f"a half-written .pvd: {pvd[-120:]!r}"
            last = re.findall(r'file="([^"]+)"', pvd)[-1]
            text = (out / last).read_text()
            assert text.rstrip().endswith("</VTKFile>"), f"a half-written frame {last}"
            json.loads((out / "summary.json").read_text())
            reads += 1
    finally:
        proc.kill()
        proc.wait()
    assert reads > 20


def test_a_strict_scene_stops_at_the_first_capped_step(tmp_path):
    p = scene(tmp_path, capped(BEAM).replace("[solver]\n", "[solver]\nstrict = true\n"))
    r = subprocess.run([*OCTOFLEX, "simulate", str(p), "--json", str(tmp_path / "s.json")], capture_output=True, text=True, timeout=300)
    assert r.returncode == 1, r.stdout + r.stderr
    errors = [line for line in r.stderr.splitlines() if line.startswith("octoflex: error:")]
    assert len(errors) == 1 and re.match(r"octoflex: error: step 1 \(t = 0 s\) failed: .*did not converge.*raise max_iterations", errors[0]), r.stderr
    s = json.loads((tmp_path / "s.json").read_text())
    assert s["run"]["done"] == 0 and s["run"]["failed"].startswith("step 1")
    bad = scene(tmp_path, BEAM.replace("[solver]\n", '[solver]\nstrict = "yes"\n'), "bad.toml")
    r = subprocess.run([*OCTOFLEX, "simulate", str(bad)], capture_output=True, text=True, timeout=120)
    assert r.returncode == 2 and "solver.strict must be true or false, got 'yes': write strict = true" in r.stderr, r.stderr
