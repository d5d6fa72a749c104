"""Scene files (TOML): a body, a material, constraints, loads, a solver and a run.

Example::

    gravity = [0, 0, -9.81]

    [body]
    mesh = "liver.obj"          # or: box = { lo = [0,0,0], hi = [1,1,1] }, or: image = "seg.nii.gz"
    # repair = "auto"           # mesh: auto | winding | none (winding-number fill of meshes that are not clean)
    # labels = [5, 4]           # image: the labels forming the body (default: every non-zero label)
    # regions = "shells"        # mesh of nested closed shells: a region per shell, labels 1, 2, ...
    #                           # by nesting depth, then decreasing volume (organ = 1, tumour = 2)
    max_level = 5
    # root = { origin = [0, 0, 0], size = 1.0 }   # exact root cube (optional)
    # margin = 0.05                                # automatic root enlargement

    [material]
    young = 1e5                 # Pa
    poisson = 0.3
    density = 1000              # kg/m^3
    rayleigh_stiffness = 0.0    # s
    rayleigh_mass = 0.0         # 1/s
    law = "corotational"        # corotational (default) | linear | neo_hookean

    # [[region]]                # image or shells bodies: a label with its own material (the rest: [material])
    # label = 4                 # a label of the body (in body.labels when given; 2, 3, ... for inner shells)
    # young = 5e5               # Pa; young, poisson, density default to [material]'s
    # density = 1100            # kg/m^3 (the damping and the law are the body's: [material])

    [[fixed]]                   # every node inside the closed box
    lo = [-1, -1, -1]
    hi = [0, 2, 2]
    axes = "xyz"                # optional

    [[force]]                   # acts through the trilinear weights of its cell
    point = [1, 1, 1]
    force = [0, 0, -10]         # N

    [[spring]]                  # from a material point to a target
    point = [1, 0.5, 0.5]
    target = [1.2, 0.5, 0.5]
    stiffness = 1000            # N/m

    [solver]
    basis = "multigrid"         # multigrid (default, fastest) | bpx | hierarchical | jacobi | nodal
    # tangent_preconditioner = "corotated" # bpx/multigrid, nonlinear law: corotated | rebuild
    tolerance = 1e-8            # relative residual; 0 = always use max_iterations
    max_iterations = 1000
    smoother_degree = 2         # multigrid: Chebyshev degree of the pre/post smoother
    smoothing_range = 0.1       # multigrid: lower end of the smoothed spectrum (x lambda_max)
    coarse_max_dofs = 1000      # multigrid: coarsest level solved directly (faer)
    first_coarse_cycles = 0     # multigrid: V-cycles on the first coarse level (2 = W-cycle there; 0 = default: 2, 1 on adaptive leaves)
    warm_start_history = 2      # dynamic steps: CG starts from the best mix of the last k velocity changes (0 = the last one)
    # strict = true             # a step that stops at max_iterations raises ConvergenceError (simulate: exit status 1)
    max_substep_depth = 4       # a failed step (NaN, stopped at its cap above retry_residual) is retried in up to 2**4 substeps
    retry_residual = 1e-2       # ... the residual above which a step stopped at max_iterations is retried

    # [adaptive]                # optional: adaptive mechanical leaves (N_FE), any law
    # min_level = 4             # coarsest leaf level (default Nmax - 2)
    # refine_strain = 0.15      # strain-error indicator above which a leaf refines
    # coarsen_strain = 0.04     # ... below which 8 siblings merge (hysteresis)
    # coarse_material = "condensation"   # condensation | fill
    # interval = 5              # adapt every N steps

    [run]
    mode = "static"             # static | dynamic
    dt = 0.01                   # s (dynamic)
    steps = 100                 # (dynamic)
    output_every = 1            # write the surface every N steps (dynamic)

    [[probe]]
    name = "tip"
    point = [1, 1, 1]

    [[obstacle]]                # rigid obstacles and tools (see octoflex.obstacles, docs/contact.md)
    name = "floor"
    shape = "plane"             # plane | sphere | capsule | box | mesh
    point = [0, 0, -0.01]
    normal = [0, 0, 1]
    friction = 0.3

Several bodies stepped together are ``[[body]]`` tables with their own sub-tables
(``[body.material]``, ``[[body.fixed]]``, ...) and a ``[world]`` table: see
:mod:`octoflex.scene_world`.

Unknown keys and bad values raise :class:`octoflex.InputError` naming the key.
"""

from __future__ import annotations

import tomllib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from . import Body, Material, Simulation
from .errors import InputError

_TOP = {"body", "material", "region", "fixed", "force", "spring", "solver", "run", "probe", "gravity", "name", "adaptive", "obstacle"}
_ADAPTIVE = {"min_level", "max_level", "refine_strain", "coarsen_strain", "rate_time", "coarsen_tolerance", "max_changes",
             "min_change_fraction", "interval", "coarse_material", "fixed_level"}
_BODY = {"mesh", "box", "image", "labels", "repair", "regions", "max_level", "root", "margin", "fill_threshold", "samples_per_cell"}
_MATERIAL = {"young", "poisson", "density", "rayleigh_stiffness", "rayleigh_mass", "law"}
_REGION = {"label", "young", "poisson", "density"}
_FIXED = {"lo", "hi", "axes", "displacement"}
_FORCE = {"point", "force"}
_SPRING = {"point", "target", "stiffness"}
_SOLVER = {"basis", "tolerance", "max_iterations", "tangent_preconditioner", "smoother_degree", "smoothing_range", "coarse_max_dofs", "first_coarse_cycles",
           "warm_start_history", "local_smoothing_strain", "strict", "max_substep_depth", "retry_residual"}
_MULTIGRID = ("smoother_degree", "smoothing_range", "coarse_max_dofs", "first_coarse_cycles", "local_smoothing_strain")
_RUN = {"mode", "dt", "steps", "output_every"}
_PROBE = {"name", "point"}


def _check_keys(table: dict, allowed: set[str], where: str) -> None:
    if not isinstance(table, dict):
        raise InputError(f"{where} must be a table, got {type(table).__name__}: write it as a [{where}] section of key = value lines "
                         "(or an inline table { key = value, ... })")
    for k in table:
        if k not in allowed:
            import difflib

            close = difflib.get_close_matches(k, sorted(allowed), n=1)
            hint = f" (did you mean {close[0]!r}?)" if close else ""
            raise InputError(f"unknown key {where}.{k}{hint}; allowed keys: {', '.join(sorted(allowed))}")


def _vec3(v, where: str) -> list[float]:
    try:
        a = [float(x) for x in v]
    except (TypeError, ValueError):
        raise InputError(f"{where} must be a list of 3 numbers, got {v!r}: write it as [x, y, z], e.g. [0.0, 0.0, 1.0]") from None
    if len(a) != 3 or not all(np.isfinite(a)):
        raise InputError(f"{where} must be a list of 3 finite numbers, got {v!r}: write exactly three finite numbers [x, y, z] (no nan or inf)")
    return a


def _number(v, where: str, *, positive=False, integer=False, nonneg=False):
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise InputError(f"{where} must be a number, got {v!r}: write a bare TOML number without quotes, such as 1000 or 2.5e4")
    if integer and not isinstance(v, int):
        raise InputError(f"{where} must be an integer, got {v!r}: write a whole number without a decimal point, such as 5")
    if not np.isfinite(v) or (positive and v <= 0) or (nonneg and v < 0):
        cond, use = ("> 0", "a positive value") if positive else (">= 0", "0 or a positive value") if nonneg else ("finite", "a finite number")
        raise InputError(f"{where} must be {cond}, got {v!r}: write {use} (SI units)")
    return v


@dataclass
class Scene:
    """A parsed scene; :meth:`build` makes the :class:`Simulation`."""

    data: dict
    base_dir: Path
    name: str = "scene"
    probes: list[tuple[str, list[float]]] = field(default_factory=list)
    #: Several bodies (``[[body]]`` tables): ``(name, scene of that body alone)`` in order;
    #: empty for a scene of one ``[body]``.
    bodies: list[tuple[str, "Scene"]] = field(default_factory=list)

    @property
    def run(self) -> dict:
        r = {"mode": "static", "dt": 0.01, "steps": 100, "output_every": 1}
        r.update(self.data.get("run", {}))
        return r

    def grasp_schedule(self):
        """The tools' ``grasp`` intervals (see :class:`octoflex.obstacles.GraspSchedule`)."""
        from .obstacles import GraspSchedule

        return GraspSchedule(self.data.get("obstacle", []))

    def build_body(self) -> Body:
        b = self.data["body"]
        level = b.get("max_level", 5)
        kw = {}
        if "root" in b:
            _check_keys(b["root"], {"origin", "size"}, "body.root")
            if "origin" not in b["root"] or "size" not in b["root"]:
                raise InputError("body.root needs both 'origin' (3 numbers) and 'size' (a number)")
            kw["root"] = (_vec3(b["root"]["origin"], "body.root.origin"), float(_number(b["root"]["size"], "body.root.size", positive=True)))
        if "box" in b:
            _check_keys(b["box"], {"lo", "hi"}, "body.box")
            if "lo" not in b["box"] or "hi" not in b["box"]:
                raise InputError("body.box needs 'lo' and 'hi' (3 numbers each)")
            return Body.box_(_vec3(b["box"]["lo"], "body.box.lo"), _vec3(b["box"]["hi"], "body.box.hi"), max_level=level,
                             margin=float(b.get("margin", 0.0)), **kw)
        from .io import read_surface

        path = Path(b["image"] if "image" in b else b["mesh"])
        if not path.is_absolute():
            cand = self.base_dir / path
            path = cand if cand.exists() or not path.exists() else path
        for k in ("margin", "fill_threshold"):
            if k in b:
                kw[k] = float(_number(b[k], f"body.{k}", nonneg=True))
        if "image" in b:
            from .images import load_labels

            return load_labels(path, labels=b.get("labels"), max_level=level, **kw)
        v, f = read_surface(path)
        if "samples_per_cell" in b:
            kw["samples_per_cell"] = int(_number(b["samples_per_cell"], "body.samples_per_cell", integer=True, positive=True))
        if "regions" in b:
            kw["regions"] = b["regions"]
        return Body.from_mesh(v, f, max_level=level, repair=b.get("repair", "auto"), **kw)

    def build_world(self):
        """A scene of several ``[[body]]`` tables: the :class:`octoflex.World` of their
        simulations (in the order of the tables) with the ``[world]`` contact and friction."""
        from .scene_world import build_world

        return build_world(self)

    def build(self, body: Body | None = None) -> Simulation:
        if self.bodies:
            raise InputError(f"the scene has {len(self.bodies)} [[body]] tables: it builds a World (Scene.build_world(), "
                             "octoflex simulate); one body's simulation is Scene.bodies[i][1].build()")
        d = self.data
        body = body or self.build_body()
        material = dict(d.get("material", {}))
        law = material.pop("law", "corotational")
        mat = Material(**material)
        # A region's unset parameters are the default material's; the damping is the body's.
        regions = {int(r["label"]): Material(young=float(r.get("young", mat.young)), poisson=float(r.get("poisson", mat.poisson)),
                                             density=float(r.get("density", mat.density)))
                   for r in d.get("region", [])}
        solver = d.get("solver", {})
        adaptive = None
        if "adaptive" in d:
            from . import AdaptiveParams

            adaptive = AdaptiveParams(**d["adaptive"])
        sim = Simulation(body, mat, basis=solver.get("basis", "multigrid"),
                         tolerance=float(solver.get("tolerance", 1e-8)),
                         max_iterations=int(solver.get("max_iterations", 1000)), law=law, adaptive=adaptive,
                         strict=bool(solver.get("strict", False)), regions=regions or None)
        if "tangent_preconditioner" in solver:
            sim.tangent_preconditioner = solver["tangent_preconditioner"]
        if "warm_start_history" in solver:
            sim.warm_start_history = int(solver["warm_start_history"])
        if "max_substep_depth" in solver:
            sim.max_substep_depth = int(solver["max_substep_depth"])
        if "retry_residual" in solver:
            sim.retry_residual = float(solver["retry_residual"])
        mg = {k: solver[k] for k in _MULTIGRID if k in solver}
        if mg:
            sim.set_multigrid(**{k: (float(v) if k in ("smoothing_range", "local_smoothing_strain") else int(v)) for k, v in mg.items()})
        if "gravity" in d:
            sim.gravity = _vec3(d["gravity"], "gravity")
        for i, fx in enumerate(d.get("fixed", [])):
            kw = {}
            if "displacement" in fx:
                kw["displacement"] = _vec3(fx["displacement"], f"fixed[{i}].displacement")
            try:
                sim.fix_box(_vec3(fx["lo"], f"fixed[{i}].lo"), _vec3(fx["hi"], f"fixed[{i}].hi"), axes=fx.get("axes", "xyz"), **kw)
            except InputError as e:
                raise InputError(f"fixed[{i}]: {e}") from None
        for i, fo in enumerate(d.get("force", [])):
            try:
                sim.add_force(_vec3(fo["point"], f"force[{i}].point"), _vec3(fo["force"], f"force[{i}].force"))
            except InputError as e:
                raise InputError(f"force[{i}]: {e}") from None
        for i, sp in enumerate(d.get("spring", [])):
            try:
                sim.add_spring(_vec3(sp["point"], f"spring[{i}].point"), _vec3(sp["target"], f"spring[{i}].target"),
                               float(_number(sp["stiffness"], f"spring[{i}].stiffness", positive=True)))
            except InputError as e:
                raise InputError(f"spring[{i}]: {e}") from None
        if "obstacle" in d:
            from .obstacles import add_all

            add_all(sim, d["obstacle"], self.base_dir)
        return sim


def _array_of_tables(d: dict, key: str) -> list:
    v = d.get(key, [])
    if not isinstance(v, list):
        raise InputError(f"{key} must be an array of tables (write each entry as [[{key}]]), got {type(v).__name__} {v!r}")
    return v


def _require(table: dict, keys: list[str], where: str) -> None:
    for k in keys:
        if k not in table:
            raise InputError(f"{where} is missing the required key {k!r}: add `{k} = ...` to that entry (it needs {', '.join(keys)})")


def parse(text: str, base_dir: str | Path = ".", name: str = "scene") -> Scene:
    """Parses and validates scene text (TOML): one ``[body]``, or several ``[[body]]``
    tables stepped together in a :class:`octoflex.World` (see :mod:`octoflex.scene_world`)."""
    from . import scene_world

    scene_world.refuse_mixed_bodies(text)
    try:
        d = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise InputError(f"the scene is not valid TOML: {e}; correct the TOML syntax at that line (a table is [name] or [[name]] "
                         "on its own line, an entry is key = value, a string is in quotes)") from None
    if isinstance(d.get("body"), list):
        bodies = scene_world.validate(d, Path(base_dir))
        return Scene(data=d, base_dir=Path(base_dir), name=str(d.get("name", name)), bodies=bodies)
    probes = validate_single(d)
    return Scene(data=d, base_dir=Path(base_dir), name=str(d.get("name", name)), probes=probes)


def validate_single(d: dict) -> list[tuple[str, list[float]]]:
    """Validates the tables of a scene of one body (a ``[body]`` table); returns the probes."""
    _check_keys(d, _TOP, "scene")
    if "body" not in d:
        raise InputError("the scene needs a [body] table with 'mesh' (a file), 'image' (a label image) or 'box' (lo, hi); "
                         "several bodies are [[body]] tables, each with a name")
    _check_keys(d["body"], _BODY, "body")
    if sum(k in d["body"] for k in ("mesh", "box", "image")) != 1:
        raise InputError("body needs exactly one of 'mesh' (a file path), 'image' (a label image: .nii, .nii.gz, .nrrd, .nhdr) "
                         "or 'box' ({ lo = [...], hi = [...] })")
    for k in ("mesh", "image"):
        if k in d["body"] and not isinstance(d["body"][k], str):
            raise InputError(f"body.{k} must be a file path (a string), got {d['body'][k]!r}")
    if "labels" in d["body"]:
        lab = d["body"]["labels"]
        if "image" not in d["body"]:
            raise InputError("body.labels selects labels of a label image: give body.image, or leave labels out")
        if not isinstance(lab, list) or not lab or not all(isinstance(x, int) and not isinstance(x, bool) for x in lab):
            raise InputError(f"body.labels must be a non-empty list of integer labels, e.g. [5, 4], got {lab!r}")
    if "repair" in d["body"]:
        if "mesh" not in d["body"]:
            raise InputError("body.repair applies to meshes: give body.mesh, or leave repair out")
        if d["body"]["repair"] not in ("auto", "winding", "none"):
            raise InputError(f"body.repair must be 'auto', 'winding' or 'none', got {d['body']['repair']!r}")
    if "regions" in d["body"]:
        if "mesh" not in d["body"]:
            raise InputError("body.regions = \"shells\" splits a mesh into a region per nested shell: give body.mesh, or leave regions out "
                             "(an image's labels are its regions already)")
        if d["body"]["regions"] != "shells":
            raise InputError(f"body.regions must be \"shells\" (a region per nested closed shell of the mesh), got {d['body']['regions']!r}")
        if d["body"].get("repair", "auto") == "winding":
            raise InputError("body.regions = \"shells\" needs the exact fill of a clean closed mesh; drop body.repair = \"winding\"")
    if "samples_per_cell" in d["body"] and "image" in d["body"]:
        raise InputError("body.samples_per_cell applies to meshes: an image is filled exactly from its voxels")
    if "max_level" in d["body"]:
        _number(d["body"]["max_level"], "body.max_level", integer=True, nonneg=True)
        if d["body"]["max_level"] > 12:
            raise InputError(f"body.max_level must be in 0..12, got {d['body']['max_level']}; 5 to 7 is typical")
    for k in ("margin", "fill_threshold"):
        if k in d["body"]:
            _number(d["body"][k], f"body.{k}", nonneg=True)
    if "samples_per_cell" in d["body"]:
        _number(d["body"]["samples_per_cell"], "body.samples_per_cell", integer=True, positive=True)
    _check_keys(d.get("material", {}), _MATERIAL, "material")
    from . import LAWS

    for k, v in d.get("material", {}).items():
        if k == "law":
            if v not in LAWS:
                raise InputError(f"material.law must be one of {list(LAWS)}, got {v!r}")
            continue
        _number(v, f"material.{k}")
    seen: set[int] = set()
    for i, t in enumerate(_array_of_tables(d, "region")):
        for k in ("rayleigh_stiffness", "rayleigh_mass", "law"):
            if isinstance(t, dict) and k in t:
                raise InputError(f"region[{i}].{k}: the {'law' if k == 'law' else 'damping'} is the body's, shared by every region: "
                                 f"set it in [material] and drop it from the region")
        _check_keys(t, _REGION, f"region[{i}]")
        _require(t, ["label"], f"region[{i}]")
        if "image" not in d["body"] and d["body"].get("regions") != "shells":
            raise InputError(f"region[{i}] gives a label its own material: the body must be a label image (body.image) or a mesh "
                             "of nested shells (body.mesh with body.regions = \"shells\"); a mesh or box body has one material, [material]")
        lab = t["label"]
        if not isinstance(lab, int) or isinstance(lab, bool):
            raise InputError(f"region[{i}].label must be an integer label of the body, e.g. 4, got {lab!r}")
        if "labels" in d["body"] and lab not in d["body"]["labels"]:
            raise InputError(f"region[{i}].label = {lab} is not among body.labels = {d['body']['labels']}: add it there or drop the region")
        if lab in seen:
            raise InputError(f"region[{i}].label = {lab} has another [[region]] already: give each label one region")
        seen.add(lab)
        for k in ("young", "poisson", "density"):
            if k in t:
                _number(t[k], f"region[{i}].{k}")
    for i, t in enumerate(_array_of_tables(d, "fixed")):
        _check_keys(t, _FIXED, f"fixed[{i}]")
        _require(t, ["lo", "hi"], f"fixed[{i}]")
        if not isinstance(t.get("axes", "xyz"), str):
            raise InputError(f"fixed[{i}].axes must be a string of letters among 'xyz', got {t['axes']!r}")
    for i, t in enumerate(_array_of_tables(d, "force")):
        _check_keys(t, _FORCE, f"force[{i}]")
        _require(t, ["point", "force"], f"force[{i}]")
    for i, t in enumerate(_array_of_tables(d, "spring")):
        _check_keys(t, _SPRING, f"spring[{i}]")
        _require(t, ["point", "target", "stiffness"], f"spring[{i}]")
    solver = d.get("solver", {})
    _check_keys(solver, _SOLVER, "solver")
    from . import BASES

    if "basis" in solver and solver["basis"] not in BASES:
        raise InputError(f"solver.basis must be one of {list(BASES)}, got {solver['basis']!r}")
    modes = ("corotated", "rebuild")
    if "tangent_preconditioner" in solver and solver["tangent_preconditioner"] not in modes:
        raise InputError(f"solver.tangent_preconditioner must be one of {list(modes)}, got {solver['tangent_preconditioner']!r}")
    if "tolerance" in solver:
        _number(solver["tolerance"], "solver.tolerance", nonneg=True)
    if "max_iterations" in solver:
        _number(solver["max_iterations"], "solver.max_iterations", integer=True, positive=True)
    if "strict" in solver:
        if not isinstance(solver["strict"], bool):
            raise InputError(f"solver.strict must be true or false, got {solver['strict']!r}: write strict = true (a TOML boolean, without quotes)")
    if "max_substep_depth" in solver:
        k = _number(solver["max_substep_depth"], "solver.max_substep_depth", integer=True, nonneg=True)
        if k > 12:
            raise InputError(f"solver.max_substep_depth must be 0 to 12 (a failed step is retried in up to 2**depth substeps), got {k}; 4 is the default, 0 turns the retry off")
    if "retry_residual" in solver:
        _number(solver["retry_residual"], "solver.retry_residual", positive=True)
    for k in ("smoother_degree", "coarse_max_dofs"):
        if k in solver:
            _number(solver[k], f"solver.{k}", integer=True, positive=True)
    if "first_coarse_cycles" in solver:
        c = _number(solver["first_coarse_cycles"], "solver.first_coarse_cycles", integer=True, nonneg=True)
        if c not in (0, 1, 2):
            raise InputError(f"solver.first_coarse_cycles must be 1 (V-cycle), 2 (W-cycle on the first coarse level) "
                             f"or 0 (the default, 2), got {c}")
    if "warm_start_history" in solver:
        k = _number(solver["warm_start_history"], "solver.warm_start_history", integer=True, nonneg=True)
        if k > 8:
            raise InputError(f"solver.warm_start_history must be 0 to 8 (earlier velocity changes CG starts from), got {k}; 2 is the default")
    if "local_smoothing_strain" in solver:
        t = solver["local_smoothing_strain"]
        if isinstance(t, bool) or not isinstance(t, (int, float)) or not t >= 0:
            raise InputError(f"solver.local_smoothing_strain must be a number >= 0 (0.7 is the default; inf for none), got {t!r}")
    if "smoothing_range" in solver:
        r = _number(solver["smoothing_range"], "solver.smoothing_range", nonneg=True)
        if not 0 < r < 1:
            raise InputError(f"solver.smoothing_range must be in (0, 1), got {r}; 0.1 is the default")
    if "adaptive" in d:
        a = d["adaptive"]
        if not isinstance(a, dict):
            raise InputError("adaptive must be a table: write [adaptive] with keys such as min_level, refine_strain")
        _check_keys(a, _ADAPTIVE, "adaptive")
        for k, v in a.items():
            if k == "coarse_material":
                from . import COARSE_MATERIALS

                if v not in COARSE_MATERIALS:
                    raise InputError(f"adaptive.coarse_material must be one of {COARSE_MATERIALS}, got {v!r}")
            elif k in ("min_level", "max_level", "max_changes", "interval", "fixed_level"):
                _number(v, f"adaptive.{k}", integer=True, nonneg=True)
            else:
                _number(v, f"adaptive.{k}", nonneg=True)
        if d.get("solver", {}).get("basis") not in (None, "multigrid", "jacobi", "nodal"):
            raise InputError("[adaptive] leaves are solved with basis 'multigrid' (the default), 'jacobi' or 'nodal': "
                             "'hierarchical' and 'bpx' live on the uniform octree hierarchy; drop solver.basis")
    run = d.get("run", {})
    _check_keys(run, _RUN, "run")
    if run.get("mode", "static") not in ("static", "dynamic"):
        raise InputError(f"run.mode must be 'static' or 'dynamic', got {run.get('mode')!r}")
    if "dt" in run:
        _number(run["dt"], "run.dt", positive=True)
    for k in ("steps", "output_every"):
        if k in run:
            _number(run[k], f"run.{k}", integer=True, positive=True)
    probes = []
    for i, p in enumerate(_array_of_tables(d, "probe")):
        _check_keys(p, _PROBE, f"probe[{i}]")
        _require(p, ["point"], f"probe[{i}]")
        probes.append((str(p.get("name", f"probe{i}")), _vec3(p["point"], f"probe[{i}].point")))
    if "gravity" in d:
        _vec3(d["gravity"], "gravity")
    if "obstacle" in d:
        from .obstacles import check

        check(d["obstacle"])
        if run.get("mode", "static") == "static" and any(isinstance(t, dict) and "grasp" in t for t in d["obstacle"]):
            raise InputError("obstacle grasp intervals act over time steps: set run.mode = \"dynamic\" (or drop grasp)")
    return probes


def load(path: str | Path) -> Scene:
    """Reads and validates a scene file."""
    p = Path(path)
    if not p.exists():
        raise InputError(f"scene file {str(p)!r} does not exist: check the path (relative paths are from the current directory)")
    if p.is_dir():
        raise InputError(f"scene file {str(p)!r} is a directory: pass a scene file (TOML), such as examples/beam.toml")
    try:
        text = p.read_text(encoding="utf-8")
    except UnicodeDecodeError as e:
        raise InputError(f"scene file {str(p)!r} is not text (byte {e.start} is not UTF-8): pass a scene file (TOML, UTF-8), "
                         "such as examples/beam.toml") from None
    return parse(text, base_dir=p.parent, name=p.stem)
