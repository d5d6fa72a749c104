"""End-to-end runs of the command line, the examples and the README example."""

import json
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from conftest import ROOT, data_file

OCTOFLEX = [sys.executable, "-m", "octoflex.cli"]


def run(*args, cwd=None):
    r = subprocess.run([*OCTOFLEX, *map(str, args)], capture_output=True, text=True, cwd=cwd, timeout=600)
    assert r.returncode == 0, r.stdout + r.stderr
    return r.stdout


def test_demo_writes_series_and_picture(tmp_path):
    out = run("demo", "--out", tmp_path / "d", "--steps", 8, "--max-level", 4)
    d = tmp_path / "d"
    pvd = (d / "organ.pvd").read_text()
    frames = re.findall(r'file="([^"]+)"', pvd)
    assert len(frames) >= 3 and all((d / f).exists() for f in frames)
    import meshio

    m = meshio.read(d / frames[-1])
    assert "displacement" in m.point_data and np.abs(m.point_data["displacement"]).max() > 0
    png = (d / "organ.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 20_000
    s = json.loads((d / "summary.json").read_text())
    assert s["steps"] == 8 and s["max_surface_displacement"] > 0
    assert "steps/s" in out


def test_info_json_on_generated_mesh(tmp_path):
    import meshio
    from octoflex.shapes import organ

    v, f = organ(3)
    p = tmp_path / "organ.stl"
    meshio.write(str(p), meshio.Mesh(v, [("triangle", f)]))
    info = json.loads(run("info", p, "--max-level", 5, "--json"))
    assert info["max_level"] == 5 and len(info["levels"]) == 6
    assert abs(info["volume_error"]) < 5e-3
    assert info["hierarchical_dofs"] >= info["nodal_dofs"]
    m = info["simulation_memory"]
    assert m["total"] == sum(m[k] for k in ("body", "discretization", "operators", "matrix_free", "preconditioner", "linearization", "state"))
    assert m["fine_cells"] == info["levels"][5]["active_cells"] and m["preconditioner"] > 0
    assert m["bytes_per_fine_cell"] == pytest.approx(m["total"] / m["fine_cells"]) and 300 < m["bytes_per_fine_cell"] < 5000, m
    table = run("info", p, "--max-level", 3)
    assert "fill volume" in table and "hierarchical basis" in table
    assert re.search(r"a default simulation after one step \(corotational, multigrid\): [0-9.]+ MiB, \d+ B per fine cell", table), table
    assert "simulation_memory" not in json.loads(run("info", p, "--max-level", 3, "--json", "--body-only"))


def test_info_on_liver():
    info = json.loads(run("info", data_file("liver-smooth.obj"), "--max-level", 6, "--json"))
    assert abs(info["volume_error"]) < 5e-3
    assert info["levels"][6]["active_cells"] > 10_000


def test_simulate_static_beam_scene(tmp_path):
    out = run("simulate", ROOT / "examples" / "beam.toml", "--json", tmp_path / "s.json", "--out", tmp_path / "o")
    s = json.loads((tmp_path / "s.json").read_text())
    assert s["probes"]["tip"][2] == pytest.approx(-0.007125884863, rel=1e-6)
    assert s["steps"][0]["converged"] and "probe tip" in out
    assert (tmp_path / "o" / "beam.pvd").exists()


def test_simulate_dynamic_scene(tmp_path):
    run("simulate", ROOT / "examples" / "beam_dynamic.toml", "--json", tmp_path / "s.json", "--out", tmp_path / "o")
    s = json.loads((tmp_path / "s.json").read_text())
    assert len(s["steps"]) == 50 and all(st["converged"] for st in s["steps"])
    assert len(s["probes"]["tip"]) == 50 and s["probes"]["tip"][-1][2] < 0
    assert len(list((tmp_path / "o").glob("*.vtu"))) == 11


def test_simulate_bad_scene_exits_with_message(tmp_path):
    p = tmp_path / "bad.toml"
    p.write_text('[body]\nbox = { lo = [0,0,0], hi = [1,1,1] }\n[materal]\nyoung = 1\n')
    r = subprocess.run([*OCTOFLEX, "simulate", str(p)], capture_output=True, text=True)
    assert r.returncode == 2 and "unknown key scene.materal" in r.stderr and "did you mean 'material'" in r.stderr


def test_bench_paper_small(tmp_path):
    out = run("bench", "paper", "--max-level", 2, "--json", tmp_path / "p.json", "--plot", tmp_path / "p.png", "--quiet")
    rows = json.loads((tmp_path / "p.json").read_text())
    by = {(r["load"], r["basis"], r["elements"]): r for r in rows}
    # DESIGN.md section 5 reference code: iterations to 1 %.
    assert by[("gravity", "nodal", 64)]["iters_1pct"] == 19
    assert by[("gravity", "hierarchical", 64)]["iters_1pct"] == 18
    assert by[("corner", "nodal", 64)]["iters_1pct"] == 35
    assert by[("corner", "hierarchical", 64)]["iters_1pct"] == 27
    assert (tmp_path / "p.png").stat().st_size > 10_000
    assert "paper's Table 1" in out


def readme_example() -> str:
    text = (ROOT / "README.md").read_text()
    return re.search(r"```python\n(.*?)```", text, re.S).group(1)


def test_readme_example_is_the_quickstart_and_runs():
    code = readme_example()
    assert code.strip() == (ROOT / "examples" / "quickstart.py").read_text().strip()
    assert len(code.strip().splitlines()) <= 25
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    assert "DOFs" in r.stdout and "top vertex moved by" in r.stdout


def test_readme_gives_the_two_setup_commands_first():
    text = (ROOT / "README.md").read_text()
    first_code = re.search(r"```(?:sh|bash)?\n(.*?)```", text, re.S).group(1)
    assert "make demo" in first_code and "make test" in first_code


def test_bench_realtime_small(tmp_path):
    out = run("bench", "realtime", "--levels", "3", "--beam-levels", "2", "--bases", "multigrid", "jacobi",
              "--steps", "6", "--calibration-steps", "3", "--alternated-rounds", "3", "--json", tmp_path / "r.json", "--quiet")
    assert "steps/s at 1 %" in out
    data = json.loads((tmp_path / "r.json").read_text())
    for r in data["runs"]:
        # Every "1 %" run is checked against the exact step: the calibration must hold.
        assert r["one_percent"]["max_error"] <= 1e-2, r
        assert r["one_percent"]["steps_per_second"] > 0
        assert r["ten_iterations"]["max_iterations"] <= 10
    mg = [r for r in data["runs"] if r["basis"] == "multigrid" and r["law"] == "linear"]
    assert mg and all(r["ten_iterations"]["max_error"] < 1e-3 for r in mg)
    # The corotational rows run next to the linear ones (issue 4's comparison), and their
    # cost ratio comes from alternated timed runs of the two settings.
    cor = [r for r in data["runs"] if r["law"] == "corotational"]
    assert cor
    for r in cor:
        alt = r["alternated"]
        assert alt["rounds"] == 3 and len(alt["steps_per_second"]) == len(alt["linear_steps_per_second"]) == 3
        assert alt["ratio"] == max(alt["linear_steps_per_second"]) / max(alt["steps_per_second"])
        assert f"{alt['ratio']:.2f}x linear (fastest of 3 alternated runs each" in out
    assert not any("alternated" in r for r in data["runs"] if r["law"] == "linear")
    # (One setting each: no comparison of cheapest settings, even with two bases.)
    assert data["cheapest_pairs"] == [] and "cheapest setting" not in out
    # Where each step's time goes: every phase within the step's time; only the
    # corotated multigrid refreshes its levels.
    assert "Where a step's time goes" in out
    for r in data["runs"]:
        ph = r["one_percent"]["phases_ms"]
        assert set(ph) == {"forces", "preconditioner_refresh", "start", "cg"}
        assert all(v >= 0 for v in ph.values()) and ph["cg"] > 0
        assert sum(ph.values()) <= 1e3 / r["one_percent"]["steps_per_second"]
        assert (ph["preconditioner_refresh"] > 0) == (r["law"] == "corotational" and r["basis"] == "multigrid"), r


def test_bench_realtime_compares_warm_start_histories(tmp_path):
    # The beam rows and the liver rows (data/liver-smooth.obj, at Nmax 3).
    out = run("bench", "realtime", "--levels", "3", "--beam-levels", "2", "--bases", "multigrid", "--laws", "linear", "corotational",
              "--warm-start-history", "0", "2", "--steps", "6", "--calibration-steps", "3", "--repeats", "1", "--no-static",
              "--alternated-rounds", "2",
              "--json", tmp_path / "r.json", "--quiet")
    assert "history 0" in out and "history 2" in out and "both history 2" in out
    data = json.loads((tmp_path / "r.json").read_text())
    for scene in ("beam", "liver"):
        assert sorted((r["law"], r["warm_start_history"]) for r in data["runs"] if r["scene"] == scene) == [
            ("corotational", 0), ("corotational", 2), ("linear", 0), ("linear", 2)], scene
    # Each law at its cheapest setting, against the linear law at its own: the settings of
    # the fastest rows, alternated.
    pair = next(c for c in data["cheapest_pairs"] if c["scene"] == "beam")
    fastest = {law: max((r for r in data["runs"] if r["scene"] == "beam" and r["law"] == law), key=lambda r: r["one_percent"]["steps_per_second"])
               for law in ("linear", "corotational")}
    assert pair["linear"].startswith(f"history {fastest['linear']['warm_start_history']}")
    assert pair["other"].startswith(f"history {fastest['corotational']['warm_start_history']}")
    assert pair["alternated"]["rounds"] == 2
    assert "each law at its cheapest setting here" in out
    assert all(r["one_percent"]["max_error"] <= 1e-2 for r in data["runs"])


def test_bench_memory_small(tmp_path):
    """The memory bench on a small liver: the structures it lists are what the simulation
    says it holds (the preconditioner's parts included), every phase has a peak no lower
    than its start and end, and the run's peak is the largest."""
    out = run("bench", "memory", "--level", 4, "--steps", 3, "--json", tmp_path / "m.json", "--quiet")
    assert "B per fine cell" in out and "peak of the run" in out
    r = json.loads((tmp_path / "m.json").read_text())
    assert r["fine_cells"] > 0 and len(r["cg_iterations"]) == 3
    s = r["structures"]
    assert sum(s.values()) == r["structures_total"]
    parts = {k: v for k, v in s.items() if k.startswith("preconditioner: ")}
    assert any("level 3 matrix" in k for k in parts) and parts["preconditioner: coarsest factor"] > 0, parts
    assert [p["phase"] for p in r["phases"]][-2:] == ["first step (preconditioner set-up)", "steps 2-3"]
    for p in r["phases"]:
        assert p["peak_mib"] >= max(p["rss_start_mib"], p["rss_end_mib"]) - 0.5, p
    assert r["peak_mib"] == max(p["peak_mib"] for p in r["phases"])


def test_bench_kernels_small(tmp_path):
    out = run("bench", "kernels", "--beam-levels", "3", "--liver-levels", "--repeats", "3", "--triad-mib", "8",
              "--json", tmp_path / "k.json", "--quiet")
    assert "fraction of bound" in out and "Bytes per active fine cell" in out
    data = json.loads((tmp_path / "k.json").read_text())
    body = data["bodies"][0]
    assert body["relative_difference_k_plus_m"] < 1e-12
    assert len(body["matrix_free_slabs"]) == 2 and sum(body["matrix_free_slabs"]) >= 1
    assert data["limits"]["triad_bytes_per_second"] > 0 and data["limits"]["matmul_flops_per_second"] > 0
