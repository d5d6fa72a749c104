"""Coverage-guided fuzzing of scene parsing: bytes -> text -> ``octoflex.scene.parse``
-> ``Scene.build`` (for bodies of max_level <= 3, so an input cannot ask for gigabytes)
-> one static solve or one step when it builds.

    .venv/bin/python fuzz/fuzz_scene.py -max_total_time=150 fuzz/corpus/scene

(see ``make fuzz``). Findings are defined in ``fuzz/common.py``."""

import os
import sys
import tempfile

import atheris

with atheris.instrument_imports(include=["octoflex", "tomllib"]):
    import numpy as np

    import octoflex as of
    from octoflex import scene

sys.path.insert(0, os.path.dirname(__file__))
from common import Finding, call, check_body  # noqa: E402

TMP = tempfile.mkdtemp(prefix="octoflex-fuzz-")


SECTIONS = {
    "body": ["mesh", "box", "max_level", "root", "margin", "fill_threshold", "samples_per_cell"],
    "material": ["young", "poisson", "density", "rayleigh_stiffness", "rayleigh_mass"],
    "fixed": ["lo", "hi", "axes", "displacement"],
    "force": ["point", "force"],
    "spring": ["point", "target", "stiffness"],
    "solver": ["basis", "tolerance", "max_iterations"],
    "run": ["mode", "dt", "steps", "output_every"],
    "probe": ["name", "point"],
}
ARRAYS = {"fixed", "force", "spring", "probe"}
WORDS = ["xyz", "x", "static", "dynamic", "hierarchical", "multigrid", "bpx", "nodal", "jacobi", "mesh.obj", "", "w"]


def _toml(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        return "nan" if v != v else ("inf" if v == float("inf") else "-inf" if v == float("-inf") else repr(v))
    if isinstance(v, int):
        return str(v)
    if isinstance(v, str):
        return '"' + v + '"'
    if isinstance(v, list):
        return "[" + ", ".join(_toml(x) for x in v) + "]"
    return "{ " + ", ".join(f"{k} = {_toml(x)}" for k, x in v.items()) + " }"


def _value(fdp, depth=0):
    kind = fdp.ConsumeIntInRange(0, 7 if depth == 0 else 4)
    if kind == 0:
        return fdp.ConsumeIntInRange(-3, 14) if fdp.ConsumeBool() else fdp.ConsumeInt(8)
    if kind == 1:
        return fdp.ConsumeRegularFloat() if fdp.ConsumeBool() else [0.0, 0.5, 1.0, -1.0, 0.01, 1e5, float("nan"), float("inf")][fdp.ConsumeIntInRange(0, 7)]
    if kind == 2:
        return WORDS[fdp.ConsumeIntInRange(0, len(WORDS) - 1)]
    if kind == 3:
        return fdp.ConsumeBool()
    if kind == 4:
        return [_value(fdp, 1) for _ in range(fdp.ConsumeIntInRange(0, 4))]
    if kind == 5:
        return [fdp.ConsumeIntInRange(-2, 3) * 0.5 for _ in range(3)]
    if kind == 6:
        return {"lo": _value(fdp, 1), "hi": [1, 1, 1]} if fdp.ConsumeBool() else {"origin": [0, 0, 0], "size": _value(fdp, 1)}
    return {"lo": [0, 0, 0], "hi": [fdp.ConsumeIntInRange(1, 4) * 0.25 for _ in range(3)]}


VEC = {"lo", "hi", "displacement", "point", "force", "target", "gravity"}
STR = {"axes", "basis", "mode", "name"}
INT = {"max_iterations", "steps", "output_every"}


def _plausible(fdp, key):
    """Mostly a value of the key's type (so that parsing goes on), sometimes anything."""
    if fdp.ConsumeIntInRange(0, 11) == 0:
        return _value(fdp)
    if key in VEC:
        return [fdp.ConsumeIntInRange(-4, 8) * 0.25 for _ in range(3)]
    if key in STR:
        return WORDS[fdp.ConsumeIntInRange(0, len(WORDS) - 1)]
    if key in INT:
        return fdp.ConsumeIntInRange(-1, 60)
    return [0.0, 0.3, 0.5, 1.0, -1.0, 1e-3, 1e5, 1e300, 1e-300][fdp.ConsumeIntInRange(0, 8)]


def structured_scene(data: bytes) -> str:
    """A scene made of the known sections and keys (and some unknown ones) with values
    of every TOML type: reaches the checks behind the parser that raw bytes rarely do."""
    fdp = atheris.FuzzedDataProvider(data)
    lines = []
    if fdp.ConsumeBool():
        lines.append(f"gravity = {_toml(_plausible(fdp, 'gravity'))}")
    if fdp.ConsumeIntInRange(0, 15) == 0:
        lines.append(f"{['name', 'fixed', 'probe', 'body', 'materal'][fdp.ConsumeIntInRange(0, 4)]} = {_toml(_value(fdp))}")
    for sec, keys in SECTIONS.items():
        for _ in range(fdp.ConsumeIntInRange(0, 2 if sec in ARRAYS else 1) if sec != "body" else 1):
            lines.append(f"[[{sec}]]" if sec in ARRAYS else f"[{sec}]")
            if sec == "body":
                # Mostly a valid box of a small level, so that the later sections are reached.
                choice = fdp.ConsumeIntInRange(0, 7)
                lines.append("box = { lo = [0, 0, 0], hi = [1, 0.5, 0.5] }" if choice < 5 else
                             f"box = {_toml(_value(fdp))}" if choice == 5 else f"mesh = {_toml(_value(fdp))}")
                lines.append(f"max_level = {fdp.ConsumeIntInRange(0, 3)}" if fdp.ConsumeIntInRange(0, 3) else f"max_level = {_toml(_value(fdp))}")
                for k in keys[3:]:
                    if fdp.ConsumeIntInRange(0, 11) == 0:
                        lines.append(f"{k} = {_toml(_value(fdp))}")
            else:
                for k in keys:
                    if fdp.ConsumeIntInRange(0, 3) == 0:
                        continue
                    lines.append(f"{k} = {_toml(_plausible(fdp, k))}")
            if fdp.ConsumeIntInRange(0, 15) == 0:
                lines.append(f"{keys[0]}x = 1")
    return "\n".join(lines) + "\n"


def one_input(data: bytes) -> None:
    if data[:1] == b"S":
        text = structured_scene(data[1:])
    else:
        text = data.decode("utf-8", errors="replace")
    sc = call(scene.parse, text, base_dir=TMP)
    if sc is None:
        return
    level = sc.data["body"].get("max_level", 5)
    if 3 < level <= 12:
        return  # a valid deep body is slow to build, not a bug (parse() refuses > 12)
    sim = call(sc.build)
    if sim is None:
        return
    check_body(sim.body)
    run = sc.run
    if run["mode"] == "static":
        sim.max_iterations = min(sim.max_iterations, 50)
        info = call(sim.solve_static)
    else:
        info = call(sim.step, float(run["dt"]))
    if info is not None and not np.isfinite(sim.displacement).all():
        raise Finding("non-finite displacement after a solve that reported no error")


if __name__ == "__main__":
    atheris.Setup(sys.argv, one_input)
    atheris.Fuzz()
