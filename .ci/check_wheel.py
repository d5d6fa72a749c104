"""Checks an octoflex installed by `pip install .` with the runtime dependencies only (run by
`make wheel-check` with the scratch venv's python, from a folder outside the checkout).

The package is the installed one (not the checkout's python/ folder), ships its compiled core,
type stub and py.typed, and the features behind extras that are not installed answer with
one `octoflex: error:` line naming what to install, before any work is done.
"""

import importlib.util
import subprocess
import sys
from pathlib import Path

import octoflex
from octoflex import _core

prefix = Path(sys.prefix).resolve()
package = Path(octoflex.__file__).resolve().parent
assert package.is_relative_to(prefix), f"octoflex imported from {package}, not from the venv {prefix}"
assert Path(_core.__file__).resolve().parent == package, _core.__file__
for name in ("py.typed", "_core.pyi"):
    assert (package / name).is_file(), f"the wheel lacks octoflex/{name}"

octoflex_cmd = str(Path(sys.executable).with_name("octoflex"))


def refused(args: list[str], extra: str) -> None:
    r = subprocess.run([octoflex_cmd, *args], capture_output=True, text=True, timeout=300)
    assert r.returncode == 2, (args, r.returncode, r.stdout, r.stderr)
    assert "Traceback" not in r.stderr and f"octoflex[{extra}]" in r.stderr, r.stderr
    print(f"{' '.join(args)}: {r.stderr.strip()}")


if importlib.util.find_spec("viser") is None:
    refused(["view", "--port", "0"], "viewer")
if importlib.util.find_spec("imageio") is None:
    scene = Path("render-scene.toml")
    scene.write_text('name = "cube"\n[body]\nbox = { lo = [0, 0, 0], hi = [1, 1, 1] }\nmax_level = 2\n'
                     '[[fixed]]\nlo = [-1, -1, -1]\nhi = [0, 2, 2]\n[run]\nmode = "static"\n')
    refused(["simulate", str(scene), "--render", "run.gif"], "render")
print(f"installed octoflex {getattr(octoflex, '__version__', '')} at {package}: ok")
