"""Rigid obstacles and tools in scenes: the ``[[obstacle]]`` tables.

Example::

    [[obstacle]]
    name = "floor"
    shape = "plane"             # plane | sphere | capsule | box | mesh
    point = [0, 0, -0.01]       # plane: point, normal (out of the obstacle, towards the body)
    normal = [0, 0, 1]
    friction = 0.3              # Coulomb coefficient (>= 0; default 0)

    [[obstacle]]
    name = "tool"
    shape = "sphere"            # sphere: center, radius; capsule: a, b, radius; box: lo, hi;
    center = [0, 0, 0.2]        # mesh: mesh = "tool.obj" (a closed surface, path from the scene)
    radius = 0.02
    motion = [[0.0, 0, 0, 0.2], [1.0, 0, 0, 0.15]]   # keyframes [t, x, y, z] of the reference point

    [[obstacle]]
    name = "jaws"
    shape = "box"
    lo = [0.02, 0.02, 0.1005]
    hi = [0.08, 0.08, 0.12]
    motion = [[0.5, 0.05, 0.05, 0.11025], [1.5, 0.05, 0.05, 0.16025]]
    grasp = [[0.5, 1.5]]        # [t_close, t_open] intervals (s): holds the surface points
                                # within one fine cell of it from t_close to t_open

Each obstacle's reference point (what keyframes place) is the plane's ``point``, the sphere's
``center``, the middle of a capsule's ``a``-``b``, the centre of a box, the centre of a mesh's
bounding box. ``motion`` may also be ``"fixed"`` (the default) or ``"driven"`` (posed from
Python with :meth:`Simulation.set_obstacle_pose`). ``grasp`` intervals (dynamic runs only) are
ordered and do not overlap; ``octoflex simulate`` closes the tool at the start of the first
step that starts at or after ``t_close`` and opens it at the first after ``t_open`` (``inf``:
never). See docs/contact.md.
"""

from __future__ import annotations

import math
from pathlib import Path

from .errors import InputError

SHAPES = {"plane": ("point", "normal"), "sphere": ("center", "radius"), "capsule": ("a", "b", "radius"),
          "box": ("lo", "hi"), "mesh": ("mesh",)}
_COMMON = {"name", "shape", "friction", "motion", "grasp"}


def check(tables) -> None:
    """Validates the ``[[obstacle]]`` tables of a parsed scene (keys, shapes, names)."""
    if not isinstance(tables, list):
        raise InputError(f"obstacle must be an array of tables (write each entry as [[obstacle]]), got {type(tables).__name__}")
    names = set()
    for i, t in enumerate(tables):
        where = f"obstacle[{i}]"
        if not isinstance(t, dict):
            raise InputError(f"{where} must be a table of key = value lines under [[obstacle]]")
        for k in ("name", "shape"):
            if k not in t:
                raise InputError(f"{where} is missing the required key {k!r}: every obstacle needs a name and a shape "
                                 f"(one of {list(SHAPES)})")
        if not isinstance(t["name"], str) or not t["name"]:
            raise InputError(f"{where}.name must be a non-empty string, got {t['name']!r}")
        if t["name"] in names:
            raise InputError(f"{where}: there is already an obstacle named {t['name']!r}; give each obstacle its own name")
        names.add(t["name"])
        if t["shape"] not in SHAPES:
            raise InputError(f"{where}.shape must be one of {list(SHAPES)}, got {t['shape']!r}")
        params = SHAPES[t["shape"]]
        for k in t:
            if k not in _COMMON and k not in params:
                raise InputError(f"{where}: a {t['shape']} obstacle takes {list(params)} (and {sorted(_COMMON)}), not {k!r}")
        for k in params:
            if k not in t:
                raise InputError(f"{where} is missing {k!r}: a {t['shape']} obstacle needs {', '.join(params)}")
        if t["shape"] == "mesh" and not isinstance(t["mesh"], str):
            raise InputError(f"{where}.mesh must be a file path (a string), got {t['mesh']!r}")
        f = t.get("friction", 0.0)
        if isinstance(f, bool) or not isinstance(f, (int, float)) or not f >= 0:
            raise InputError(f"{where}.friction must be a number >= 0 (the Coulomb coefficient), got {f!r}")
        m = t.get("motion", "fixed")
        if not (m in ("fixed", "driven") or isinstance(m, list)):
            raise InputError(f"{where}.motion must be \"fixed\", \"driven\" or keyframes [[t, x, y, z], ...], got {m!r}")
        if "grasp" in t:
            _check_intervals(t["grasp"], f"{where}.grasp")


def _check_intervals(v, where: str) -> None:
    """``[[t_close, t_open], ...]``: numbers, t_close finite, each t_close < t_open <= the next t_close."""
    shape = "a list of [t_close, t_open] pairs (s), e.g. [[0.5, 1.5]]"
    if not isinstance(v, list) or not v:
        raise InputError(f"{where} must be {shape}, got {v!r}")
    previous = None
    for k, iv in enumerate(v):
        if (not isinstance(iv, list) or len(iv) != 2
                or any(isinstance(x, bool) or not isinstance(x, (int, float)) or math.isnan(x) for x in iv)):
            raise InputError(f"{where}[{k}] must be a pair [t_close, t_open] of numbers (s), got {iv!r}; {where} is {shape}")
        close, open_ = float(iv[0]), float(iv[1])
        if not math.isfinite(close) or not close < open_:
            raise InputError(f"{where}[{k}] = {iv!r}: t_close must be finite and before t_open (t_open may be inf: never released)")
        if previous is not None and close < previous:
            raise InputError(f"{where}[{k}] = {iv!r} closes at {close} s, before the previous interval opens at {previous} s: "
                             "sort the intervals by time and do not let them overlap")
        previous = open_


class GraspSchedule:
    """Closes and opens the tools of the ``grasp`` intervals of ``[[obstacle]]`` tables as time passes.

    Call :meth:`before_step` before each ``sim.step(dt)``: a tool closes (``sim.grasp``) at the first
    step starting at or after ``t_close`` and opens (``sim.release``) at the first starting at or
    after ``t_open`` (times compared to within a thousandth of the step).
    """

    def __init__(self, tables):
        self.events = []   # (time, name, "grasp" | "release"), in time order per obstacle
        for t in tables or []:
            for close, open_ in t.get("grasp", []):
                self.events.append((float(close), t["name"], "grasp"))
                if math.isfinite(float(open_)):
                    self.events.append((float(open_), t["name"], "release"))
        self.events.sort(key=lambda e: e[0])
        self.next = 0

    def before_step(self, sim, dt: float) -> None:
        while self.next < len(self.events) and self.events[self.next][0] <= sim.time + 1e-3 * dt:
            at, name, what = self.events[self.next]
            self.next += 1
            if what == "grasp":
                try:
                    sim.grasp(name)
                except InputError as e:
                    raise InputError(f"obstacle {name!r}: grasp at t = {at} s (the step at {sim.time:.6g} s): {e}") from None
            else:
                sim.release(name)


def add_all(sim, tables, base_dir: Path) -> None:
    """Adds the obstacles of validated ``[[obstacle]]`` tables to ``sim``."""
    for i, t in enumerate(tables):
        params = {k: t[k] for k in SHAPES[t["shape"]]}
        if t["shape"] == "mesh":
            from .io import read_surface

            path = Path(params.pop("mesh"))
            if not path.is_absolute() and (base_dir / path).exists():
                path = base_dir / path
            params["vertices"], params["triangles"] = read_surface(path)
        try:
            sim.add_obstacle(t["name"], t["shape"], friction=float(t.get("friction", 0.0)), motion=t.get("motion"), **params)
        except InputError as e:
            raise InputError(f"obstacle[{i}] ({t['name']!r}): {e}") from None
