"""One error surface: every sub-command of ``octoflex`` (as ``octoflex --help`` lists them,
the benches included) given bad paths and bad arguments answers with one
``octoflex: error: ...`` line and exit status 2, before doing any work, and no traceback.
The cases are walked in this process (``main(argv)``: an exception that escapes fails the
test with its traceback) and a sample again as real processes (the printed stderr)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

import octoflex.bench
from octoflex.cli import build_parser, main

OCTOFLEX = [sys.executable, "-m", "octoflex.cli"]


def _subcommands(parser):
    action = next(a for a in parser._actions if a.__class__.__name__ == "_SubParsersAction")
    return action.choices


COMMANDS = _subcommands(build_parser())
BENCHES = _subcommands(COMMANDS["bench"])


@pytest.fixture
def paths(tmp_path):
    """A file where a directory is expected, a directory where a file is, a missing file,
    a file that is not a mesh, a scene that is not TOML and one that is not text."""
    (tmp_path / "afile").write_text("not a directory\n")
    (tmp_path / "adir").mkdir()
    (tmp_path / "garbage.stl").write_text("garbage")
    (tmp_path / "bad.toml").write_text("[body\n")
    (tmp_path / "binary.toml").write_bytes(b"\xff\xfe\x00")
    (tmp_path / "nomesh.toml").write_text('[body]\nmesh = "nowhere.obj"\n')
    return {k: str(tmp_path / v) for k, v in {"file": "afile", "dir": "adir", "missing": "missing.obj", "garbage": "garbage.stl",
                                               "bad_toml": "bad.toml", "binary_toml": "binary.toml", "nomesh": "nomesh.toml"}.items()}


# {command: [argv after the command, with {file}, {dir}, ... from the fixture]}
CASES = {
    "demo": [["--steps", "-1"], ["--steps", "0"], ["--steps", "x"], ["--max-level", "40"], ["--out", "{file}/x"], ["--out", "{file}"],
             ["--bogus"]],
    "info": [[], ["{missing}"], ["{dir}"], ["{garbage}"], ["{file}"], ["{missing}", "--max-level", "13"],
             ["{garbage}", "--margin", "nan"], ["{garbage}", "--root", "0", "0", "0"], ["{garbage}", "--bogus"]],
    "simulate": [[], ["{missing}"], ["{dir}"], ["{bad_toml}"], ["{binary_toml}"], ["{nomesh}"],
                 ["EXAMPLE", "--out", "{file}/x"], ["EXAMPLE", "--out", "{file}"], ["EXAMPLE", "--json", "{dir}"],
                 ["EXAMPLE", "--json", "{file}/s.json"], ["EXAMPLE", "--render", "x.txt"], ["EXAMPLE", "--render", "{file}/x.gif"],
                 ["EXAMPLE", "--bogus"]],
    "view": [["{missing}"], ["{garbage}"], ["{bad_toml}"], ["{dir}"], ["--port", "70000"], ["--port", "-1"],
             ["--host", "nonexistent.invalid"], ["--host", "10.255.255.1"], ["--dt", "0"], ["--dt", "inf"], ["--scale", "-1"],
             ["--octree", "bogus"], ["--max-level", "13"]],
    "show-levels": [["{missing}"], ["{garbage}"], ["{bad_toml}"], ["--max-level", "40"], ["--out", "{file}/x"], ["--scale", "0"],
                    ["--bogus"]],
    "bench": [[], ["bogus"]],
}
BENCH_CASES = {name: [["--json", "{file}/x.json"], ["--json", "{dir}"], ["--bogus"]] for name in BENCHES}
BENCH_CASES["large"] += [["--liver", "{missing}", "--skip-cantilever"], ["--plot", "x.jpg"], ["--levels", "13"]]
BENCH_CASES["peers"] += [["--sizes", "3"], ["--sizes", "0"], ["--plot", "{file}/x.png"]]
BENCH_CASES["paper"] += [["--max-level", "40"], ["--plot", "x.svg"]]
BENCH_CASES["realtime"] += [["--levels", "40"], ["--steps", "0"], ["--calibration-steps", "0"], ["--repeats", "0"]]
BENCH_CASES["soak"] += [["--steps", "0"], ["--push-every", "0"], ["--dt", "nan"], ["--seed", "-1"]]
BENCH_CASES["kernels"] += [["--repeats", "0"], ["--triad-mib", "0", "--beam-levels", "--liver-levels"]]
BENCH_CASES["nrend"] += [["--levels", "40"], ["--repeats", "0"]]
BENCH_CASES["adaptive"] += [["--level", "40"], ["--steps", "0"]]
BENCH_CASES["contact"] += [["--level", "40"], ["--hold", "0"], ["--radius", "-1"], ["--liver", "{missing}"]]
if "viewers" in BENCH_CASES:
    BENCH_CASES["viewers"] += [["--clients", "0"], ["--seconds", "0"], ["--rounds", "0"], ["--pacing", "sometimes"]]


def _argv(command, args, paths, root):
    example = str(root / "examples" / "beam.toml")
    cmd = command.split()
    return cmd + [a.replace("EXAMPLE", example).format(**paths) for a in args]


WALK = [(c, a) for c, lists in CASES.items() for a in lists] + [(f"bench {b}", a) for b, lists in BENCH_CASES.items() for a in lists]


def test_the_walk_covers_every_command_and_bench():
    assert set(CASES) == set(COMMANDS), f"add cases for {sorted(set(COMMANDS) - set(CASES))}"
    assert set(BENCH_CASES) == set(BENCHES)
    # Every bench module is a command (a module left out of the table is unreachable).
    modules = {p.stem for p in Path(octoflex.bench.__file__).parent.glob("*.py")} - {"__init__", "viewer_clients"}
    assert modules == set(BENCHES), f"bench modules without a command: {sorted(modules - set(BENCHES))}"


@pytest.mark.parametrize("command,args", WALK, ids=[f"{c}:{' '.join(a) or '-'}" for c, a in WALK])
def test_bad_input_is_one_error_line_and_status_2(command, args, paths, capsys):
    from conftest import ROOT

    argv = _argv(command, args, paths, ROOT)
    try:
        rc = main(argv)
    except SystemExit as e:
        rc = e.code
    out, err = capsys.readouterr()
    lines = [line for line in err.splitlines() if line.strip()]
    assert rc == 2, f"octoflex {' '.join(argv)}: exit status {rc}\n{out}\n{err}"
    assert lines and lines[-1].startswith("octoflex: error: "), err
    assert sum(line.startswith("octoflex: error:") for line in lines) == 1, err
    assert "Traceback" not in err + out
    # Refused before any work: nothing printed but the error (no progress, tables, 'wrote').
    assert out == "", out


@pytest.mark.parametrize("args", [["simulate", "{missing}"], ["view", "--port", "70000"], ["bench", "soak", "--steps", "-2"],
                                  ["simulate", "EXAMPLE", "--out", "{file}/x"], ["info", "{binary_toml}"]])
def test_bad_input_in_a_real_process(args, paths):
    from conftest import ROOT

    argv = _argv(args[0], args[1:], paths, ROOT)
    r = subprocess.run([*OCTOFLEX, *argv], capture_output=True, text=True, timeout=120)
    assert r.returncode == 2, r.stdout + r.stderr
    assert r.stderr.count("octoflex: error: ") == 1 and "Traceback" not in r.stderr, r.stderr
    assert len(r.stderr.strip().splitlines()) == 1, r.stderr


def test_interrupt_before_a_run_is_status_130(monkeypatch, capsys):
    import octoflex.cli as cli

    def interrupted(args):
        raise KeyboardInterrupt

    monkeypatch.setattr(cli, "cmd_info", interrupted)
    assert main(["info", "x.obj"]) == 130
    assert "octoflex: interrupted" in capsys.readouterr().err
