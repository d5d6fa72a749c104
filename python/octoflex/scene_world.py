"""Scenes of several bodies: ``[[body]]`` tables stepped together in one :class:`octoflex.World`.

Example (examples/two_blocks.toml)::

    name = "two_blocks"
    gravity = [0, 0, -9.81]

    [world]                     # contact between the bodies (all keys optional)
    friction = 0.4              # Coulomb coefficient of every pair (default 0: frictionless)
    # tolerance = 1e-4          # m (default 1 % of the smallest fine cell)
    # stiffness_factor = 0.2
    # max_iterations = 50
    # force_tolerance = 1e-2

    [[world.pair]]              # a pair's own coefficient (overrides world.friction)
    bodies = ["base", "top"]
    friction = 0.6

    [[body]]
    name = "base"               # required, unique: names the outputs (letters, digits, _ . -)
    box = { lo = [0, 0, 0], hi = [0.1, 0.1, 0.1] }   # or mesh, or image and labels: as [body]
    max_level = 3
    [body.material]             # what the scene's [material] is for one body
    young = 2e4
    [[body.fixed]]              # and [[body.force]], [[body.spring]], [[body.region]],
    lo = [-1, -1, -1]           # [[body.probe]], [[body.obstacle]], [body.solver], [body.adaptive]
    hi = [1, 1, 0.001]

    [[body]]
    name = "top"
    box = { lo = [0.02, 0.02, 0.101], hi = [0.08, 0.08, 0.161] }
    max_level = 3
    [body.material]
    young = 2e4

    [[obstacle]]                # top level: shared by every body (each reports its own contact)
    name = "floor"
    shape = "plane"
    point = [0, 0, -0.001]
    normal = [0, 0, 1]

    [run]
    mode = "dynamic"            # a World steps in time: static solves are single-body
    dt = 0.01
    steps = 100

``[body.X]`` and ``[[body.X]]`` belong to the ``[[body]]`` above them (TOML's rule). The top
level keeps ``name``, ``gravity``, ``[run]``, ``[world]``, the shared ``[[obstacle]]`` tables and
``[solver]`` / ``[adaptive]``, the defaults of every body (a body's ``[body.solver]`` keys
override them). See docs/scenes.md, "Several bodies".
"""

from __future__ import annotations

import re
from pathlib import Path

from .errors import InputError

_BODY_TABLES = {"material", "region", "fixed", "force", "spring", "obstacle", "probe", "solver", "adaptive"}
_PER_BODY = ("material", "region", "fixed", "force", "spring", "probe")
_TOP = {"name", "gravity", "body", "solver", "adaptive", "run", "obstacle", "world"}
_WORLD = {"tolerance", "stiffness_factor", "max_iterations", "force_tolerance", "friction", "pair"}
_PAIR = {"bodies", "friction"}
_NAME = re.compile(r"^[A-Za-z0-9_.-]+$")


def refuse_mixed_bodies(text: str) -> None:
    """A ``[body]`` table and ``[[body]]`` tables in one file (TOML refuses it too, with a
    message about redefining a table): say which to keep."""
    single = re.search(r"^\s*\[\s*body\s*\]", text, re.M)
    several = re.search(r"^\s*\[\[\s*body\s*\]\]", text, re.M)
    if single and several:
        raise InputError("the scene has both a [body] table and [[body]] tables: one body is a [body] table; several bodies are "
                         "[[body]] tables only, each with a name (write the [body] as a [[body]] with name = \"...\")")


def _number(v, where: str, *, nonneg=False, positive=False, integer=False):
    from .scene import _number as number

    return number(v, where, nonneg=nonneg, positive=positive, integer=integer)


def _friction(v, where: str) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not v >= 0 or v == float("inf"):
        raise InputError(f"{where} must be a finite number >= 0 (the Coulomb coefficient between bodies; 0 is frictionless), got {v!r}")
    return float(v)


def composite(d: dict, b: dict) -> dict:
    """The scene of body ``b`` of the ``[[body]]`` tables alone: its body keys as ``[body]``,
    its tables, the shared obstacles before its own, the top level's gravity and run, and
    ``[solver]`` / ``[adaptive]`` with the body's keys over the top level's."""
    sd = {"body": {k: v for k, v in b.items() if k not in _BODY_TABLES and k != "name"}}
    for k in _PER_BODY:
        if k in b:
            sd[k] = b[k]
    for k in ("solver", "adaptive"):
        merged = {}
        for src in (d.get(k), b.get(k)):
            if src is not None:
                if not isinstance(src, dict):
                    raise InputError(f"{k} must be a table of key = value lines ([{k}] or [body.{k}])")
                merged.update(src)
        if k in d or k in b:
            sd[k] = merged
    obstacles = []
    for src, where in ((d.get("obstacle", []), "obstacle"), (b.get("obstacle", []), "body.obstacle")):
        if not isinstance(src, list):
            raise InputError(f"{where} must be an array of tables (write each entry as [[{where}]])")
        obstacles += src
    if obstacles:
        sd["obstacle"] = obstacles
    for k in ("gravity", "run"):
        if k in d:
            sd[k] = d[k]
    return sd


def validate(d: dict, base_dir: Path) -> list:
    """Validates a scene of ``[[body]]`` tables; returns ``[(name, Scene of that body)]``."""
    from .scene import _BODY, _RUN, _SOLVER, Scene, _check_keys, validate_single

    for k in _PER_BODY:
        if k in d:
            table = f"[[body.{k}]]" if k in ("region", "fixed", "force", "spring", "probe") else f"[body.{k}]"
            raise InputError(f"{k}: in a scene of several [[body]] tables each body has its own: write it as {table} under "
                             f"that body's [[body]] (the top level keeps name, gravity, run, world, solver, adaptive and the "
                             f"shared [[obstacle]] tables)")
    _check_keys(d, _TOP, "scene")
    tables = d["body"]
    if not tables:
        raise InputError("the scene's [[body]] list is empty: add a [[body]] table with a name and a mesh, image or box")
    run = d.get("run", {})
    _check_keys(run, _RUN, "run")
    if run.get("mode", "static") != "dynamic":
        raise InputError(f"a scene of several [[body]] tables steps them together in time: set run.mode = \"dynamic\" "
                         f"(with dt and steps), got mode = {run.get('mode', 'static')!r}")
    if "solver" in d:
        _check_keys(d["solver"], _SOLVER, "solver")
    names: list[str] = []
    for i, b in enumerate(tables):
        if not isinstance(b, dict):
            raise InputError(f"body[{i}] must be a table under [[body]]")
        _check_keys(b, _BODY | _BODY_TABLES | {"name"}, f"body[{i}]")
        if "name" not in b:
            raise InputError(f"body[{i}] has no name: give each [[body]] a name = \"...\" (it names the body's outputs)")
        n = b["name"]
        if not isinstance(n, str) or not _NAME.match(n):
            raise InputError(f"body[{i}].name must be a non-empty string of letters, digits, '_', '.' or '-' (it names files), got {n!r}")
        if n in names:
            raise InputError(f"body[{i}]: there is already a body named {n!r} (body[{names.index(n)}]); give each [[body]] its own name")
        names.append(n)
    world = d.get("world", {})
    _check_keys(world, _WORLD, "world")
    for k in ("tolerance", "stiffness_factor", "force_tolerance"):
        if k in world:
            _number(world[k], f"world.{k}", positive=True)
    if "max_iterations" in world:
        _number(world["max_iterations"], "world.max_iterations", integer=True, positive=True)
    if "friction" in world:
        _friction(world["friction"], "world.friction")
    pairs = world.get("pair", [])
    if not isinstance(pairs, list):
        raise InputError("world.pair must be an array of tables (write each entry as [[world.pair]] with bodies and friction)")
    seen = {}
    for k, p in enumerate(pairs):
        where = f"world.pair[{k}]"
        _check_keys(p, _PAIR, where)
        for key in ("bodies", "friction"):
            if key not in p:
                raise InputError(f"{where} is missing {key!r}: a pair is bodies = [\"a\", \"b\"] (two body names) and friction = mu")
        pb = p["bodies"]
        if not isinstance(pb, list) or len(pb) != 2 or not all(isinstance(x, str) for x in pb):
            raise InputError(f"{where}.bodies must be two body names, e.g. [\"{names[0]}\", \"{names[-1]}\"], got {pb!r}")
        for x in pb:
            if x not in names:
                import difflib

                close = difflib.get_close_matches(x, names, n=1)
                hint = f" (did you mean {close[0]!r}?)" if close else ""
                raise InputError(f"{where}.bodies names {x!r}, which is no [[body]]{hint}; the bodies are {names}")
        if pb[0] == pb[1]:
            raise InputError(f"{where}.bodies names {pb[0]!r} twice: a pair is two different bodies")
        key = frozenset(pb)
        if key in seen:
            raise InputError(f"{where}: the pair {pb} has a [[world.pair]] already ({seen[key]}); give each pair one")
        seen[key] = where
        _friction(p["friction"], f"{where}.friction")
    out = []
    for i, (n, b) in enumerate(zip(names, tables)):
        sd = composite(d, b)
        try:
            probes = validate_single(sd)
        except InputError as e:
            raise InputError(f"body[{i}] ({n!r}): {e}") from None
        out.append((n, Scene(data=sd, base_dir=base_dir, name=n, probes=probes)))
    return out


def build_world(scene):
    """The :class:`octoflex.World` of a scene of ``[[body]]`` tables; returns ``(world, sims)``."""
    from . import World

    sims = []
    for i, (n, sub) in enumerate(scene.bodies):
        try:
            sims.append(sub.build())
        except InputError as e:
            raise InputError(f"body[{i}] ({n!r}): {e}") from None
    names = [n for n, _ in scene.bodies]
    w = scene.data.get("world", {})
    world = World(friction=float(w.get("friction", 0.0)))
    world.set_contact(tolerance=float(w["tolerance"]) if "tolerance" in w else None,
                      stiffness_factor=float(w.get("stiffness_factor", 0.2)), max_iterations=int(w.get("max_iterations", 50)),
                      force_tolerance=float(w.get("force_tolerance", 1e-2)))
    for i, sim in enumerate(sims):
        try:
            world.add(sim)
        except InputError as e:
            # The core names bodies by index: name them.
            legend = ", ".join(f"body {k} is {names[k]!r}" for k in range(i + 1))
            raise InputError(f"{e} ({legend})") from None
    for p in w.get("pair", []):
        a, b = (names.index(x) for x in p["bodies"])
        world.set_friction(float(p["friction"]), a, b)
    return world, sims
