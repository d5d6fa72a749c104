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

Each obstacle's reference point (what keyframes place) is the plane's ``point``, the sphere's
``center``, the middle of a capsule's ``a``-``b``, the centre of a box, the centre of a mesh's
bounding box. ``motion`` may also be ``"fixed"`` (the default) or ``"driven"`` (posed from
Python with :meth:`Simulation.set_obstacle_pose`). See docs/contact.md.
"""

from __future__ import annotations

from pathlib import Path

from .errors import InputError

SHAPES = {"plane": ("point", "normal"), "sphere": ("center", "radius"), "capsule": ("a", "b", "radius"),
          "box": ("lo", "hi"), "mesh": ("mesh",)}
_COMMON = {"name", "shape", "friction", "motion"}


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
