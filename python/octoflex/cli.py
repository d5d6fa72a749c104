"""The ``octoflex`` command line: demo, info, simulate, view, bench."""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

from . import Body, Material, Simulation, cli_support
from .errors import InputError, OctoflexError


def _progress(i: int, n: int, label: str, t0: float) -> None:
    """Progress on stderr: a live line on a terminal, a line per 10 % otherwise."""
    el = time.perf_counter() - t0
    if sys.stderr.isatty():
        print(f"\r{label}: {i}/{n} ({el:.1f} s)", end="" if i < n else "\n", file=sys.stderr, flush=True)
    elif i == n or i % max(1, n // 10) == 0:
        print(f"{label}: {i}/{n} ({el:.1f} s)", file=sys.stderr, flush=True)


# ---------------------------------------------------------------- demo

def demo_simulation(max_level: int = 5) -> tuple[Simulation, int, np.ndarray]:
    """The demo scene: the built-in organ, fixed at one end, under gravity, with a spring
    that pulls the other end up and sideways. Returns (simulation, spring id, target path)."""
    from .shapes import organ

    v, f = organ(4)
    body = Body.from_mesh(v, f, max_level=max_level)
    mat = Material(young=3e4, poisson=0.4, density=1000.0, rayleigh_stiffness=0.005, rayleigh_mass=2.0)
    sim = Simulation(body, mat, basis="multigrid", tolerance=1e-4, max_iterations=200, gravity=[0, 0, -9.81])
    lo, hi = v.min(0), v.max(0)
    sim.fix_box([lo[0] - 1, lo[1] - 1, lo[2] - 1], [lo[0] + 0.18 * (hi[0] - lo[0]), hi[1] + 1, hi[2] + 1])
    tip = int(np.argmax(v[:, 0]))
    spring = sim.add_surface_spring(tip, v[tip].tolist(), 40.0)
    return sim, spring, v[tip]


def cmd_demo(args) -> int:
    from .io import SeriesWriter, write_json_atomic
    from .plots import rest_and_deformed_png

    out = cli_support.output_dir(args.out, "--out")
    if args.steps < 1:
        raise InputError(f"--steps must be at least 1, got {args.steps}")
    sim, spring, anchor = demo_simulation(args.max_level)
    body = sim.body
    print(f"demo body: built-in organ, {body.node_count} nodes, {len(body.fill(body.max_level))} fine cells at level {body.max_level}, "
          f"{sim.dofs} DOFs; fixed at one end, gravity, a spring pulling the free end")
    writer = SeriesWriter(out, "organ")
    writer.write(sim)
    stats = []
    steps, dt = args.steps, 0.01
    t0 = time.perf_counter()
    peak = (0.0, None)
    for k in range(1, steps + 1):
        s = min(1.0, k / (0.5 * steps))
        target = anchor + s * np.array([0.0, 0.02, 0.03])
        sim.set_spring_target(spring, target.tolist())
        info = sim.step(dt)
        stats.append(info)
        if k % 4 == 0 or k == steps:
            writer.write(sim)
        d = np.linalg.norm(sim.deformed_surface() - body.surface_vertices, axis=1).max()
        if d > peak[0]:
            peak = (d, sim.deformed_surface())
        _progress(k, steps, "simulating", t0)
    wall = time.perf_counter() - t0
    png = out / "organ.png"
    rest_and_deformed_png(body, sim.deformed_surface(), png, fixed=sim.fixed_mask().any(axis=1),
                          title=f"octoflex demo: t = {sim.time:.2f} s")
    summary = {
        "steps": steps, "dt": dt, "dofs": sim.dofs, "wall_seconds": wall,
        "steps_per_second": steps / wall,
        "mean_cg_iterations": float(np.mean([s["iterations"] for s in stats])),
        "max_surface_displacement": float(peak[0]),
        "files": {"series": str(out / "organ.pvd"), "picture": str(png)},
    }
    write_json_atomic(out / "summary.json", summary)
    print(f"{steps} implicit Euler steps (dt = {dt} s) in {wall:.2f} s = {steps / wall:.0f} steps/s, "
          f"{summary['mean_cg_iterations']:.1f} CG iterations per step, max displacement {peak[0] * 1000:.1f} mm")
    print(f"wrote {out / 'organ.pvd'} (ParaView series, {len(writer.entries)} frames), {png}, {out / 'summary.json'}")
    return 0


# ---------------------------------------------------------------- info

def _label_list(text: str) -> list[int]:
    """``--labels 5,4`` -> [5, 4]."""
    try:
        out = [int(x) for x in text.replace(" ", "").split(",") if x]
    except ValueError:
        raise argparse.ArgumentTypeError(f"labels must be integers separated by commas, e.g. 5,4; got {text!r}") from None
    if not out:
        raise argparse.ArgumentTypeError("name at least one label, e.g. --labels 5")
    return out


class _Notes:
    """Prints octoflex's warnings (a mesh repaired, labels cut by the image border) as one
    line each on stderr instead of Python's warning format."""

    def __enter__(self):
        import warnings

        self._catch = warnings.catch_warnings(record=True)
        self._caught = self._catch.__enter__()
        warnings.simplefilter("always")
        return self

    def __exit__(self, *exc):
        from .errors import OctoflexWarning

        self._catch.__exit__(*exc)
        for w in self._caught:
            if issubclass(w.category, OctoflexWarning):
                print(f"octoflex: warning: {w.message}", file=sys.stderr)
        return False


def _load_for_cli(path, args, **kw):
    """A body from a label image or a mesh, with the image / mesh options of info and view."""
    from . import load_body
    from .errors import InputError
    from .images import is_image

    level = kw.pop("max_level")
    with _Notes():
        if is_image(path):
            if getattr(args, "repair", None) not in (None, "auto"):
                raise InputError("--repair applies to meshes; a label image is filled exactly from its voxels")
            if getattr(args, "regions", None) is not None:
                raise InputError("--regions shells splits a mesh into a region per nested shell; a label image's labels are its regions already")
            return load_body(path, max_level=level, labels=args.labels, **kw)
        if args.labels is not None:
            raise InputError(f"--labels selects labels of a label image (.nii, .nii.gz, .nrrd, .nhdr), but {str(path)!r} is a mesh: leave it out")
        if getattr(args, "regions", None) is not None:
            kw["regions"] = args.regions
        return load_body(path, max_level=level, repair=args.repair or "auto", **kw)


def cmd_info(args) -> int:
    kw = {}
    if args.root:
        kw["root"] = (args.root[:3], args.root[3])
    t0 = time.perf_counter()
    body = _load_for_cli(args.mesh, args, max_level=args.max_level, margin=args.margin, **kw)
    build = time.perf_counter() - t0
    levels = body.level_stats()
    nmax = body.max_level
    report = body.mesh_report() or {}
    info = {
        "mesh": str(args.mesh),
        "max_level": nmax,
        "root": {"origin": body.root[0], "size": body.root[1]},
        "levels": levels,
        "nodal_dofs": 3 * body.node_count,
        "hierarchical_dofs": 3 * body.coefficient_count,
        "mesh_volume": body.source_volume,
        "fill_volume": body.fill_volume(nmax),
        "volume_error": body.fill_volume(nmax) / body.source_volume - 1.0,
        "mesh_report": report,
        "memory_bytes": body.memory_bytes(),
        "build_seconds": build,
    }
    if not args.body_only:
        info["simulation_memory"] = _simulation_memory(body)
    labels = body.label_stats()
    if labels is not None:
        # An image: mesh_volume is the selected voxels' volume; per label the same three numbers.
        # A mesh's shells: per region its volume and fill volume (no voxels).
        info["labels"] = labels
        if body.touches_border is not None:
            info["touches_border"] = body.touches_border
    if args.json:
        print(json.dumps(info, indent=1))
        return 0
    print(f"{args.mesh}: root cube origin {np.round(body.root[0], 6).tolist()} size {body.root[1]:.6g}, max_level {nmax}")
    print(f"{'level':>5} {'h':>10} {'active':>9} {'full':>9} {'vertices':>9} {'new (coef.)':>11} {'fill volume':>12}")
    for s in levels:
        print(f"{s['level']:5d} {s['cell_size']:10.4g} {s['active_cells']:9d} {s['full_cells']:9d} {s['vertices']:9d} {s['new_vertices']:11d} {s['fill_volume']:12.6g}")
    print(f"nodal basis: {body.node_count} nodes, {3 * body.node_count} DOFs; hierarchical basis: {body.coefficient_count} coefficients, {3 * body.coefficient_count} DOFs")
    what = "voxel volume" if body.touches_border is not None else "mesh volume"
    print(f"{what} {body.source_volume:.6g}, fill-weighted volume {info['fill_volume']:.6g} (error {100 * info['volume_error']:+.4f} %)")
    if labels is not None:
        for name, d in labels.items():
            voxels = f"{d['voxels']} voxels, " if "voxels" in d else ""
            print(f"{'label' if voxels else 'region'} {name}: {voxels}volume {d['volume']:.6g} m^3, fill volume {d['fill_volume']:.6g} m^3")
        if body.touches_border:
            print(f"the labels reach the image border at {', '.join(body.touches_border)}: the body is cut there")
    if report:
        print("mesh repairs: " + ", ".join(f"{k}={v}" for k, v in report.items() if k in ("welded_vertices", "dropped_degenerate", "unreferenced_vertices", "flipped")))
        if "repair" in report:
            print(report["repair"]["summary"])
    print(f"memory (octree, hierarchy, embedding): {body.memory_bytes() / 2**20:.2f} MiB; built in {build:.2f} s")
    m = info.get("simulation_memory")
    if m:
        parts = ", ".join(f"{k.replace('_', ' ')} {m[k] / 2**20:.2f}" for k in ("body", "discretization", "operators", "matrix_free", "preconditioner", "linearization", "state"))
        print(f"a default simulation after one step (corotational, multigrid): {m['total'] / 2**20:.2f} MiB, "
              f"{m['bytes_per_fine_cell']:.0f} B per fine cell ({parts} MiB)")
    return 0


def _simulation_memory(body) -> dict:
    """Bytes a default simulation of ``body`` holds after one step (``Simulation.memory``)."""
    from . import Material, Simulation

    sim = Simulation(body, Material(), max_iterations=50, tolerance=1e-3)
    sim.step(0.01)
    return sim.memory()


# ---------------------------------------------------------------- simulate

def _simulate_outputs(args) -> dict:
    """Checks every output of ``simulate`` before the scene is built (a bad path is refused
    at once, not after the run)."""
    paths = {}
    if args.out:
        paths["out"] = cli_support.output_dir(args.out, "--out")
    if args.json:
        paths["json"] = cli_support.output_file(args.json, "--json")
    if args.render:
        from ._optional import require
        from .render import SUFFIXES

        paths["render"] = cli_support.output_file(args.render, "--render", SUFFIXES)
        require("imageio", "render", f"--render {paths['render'].name}")
        if paths["render"].suffix.lower() == ".mp4":
            require("imageio_ffmpeg", "render", f"--render {paths['render'].name} (MP4 through ffmpeg)", package="imageio-ffmpeg")
    return paths


def cmd_simulate(args) -> int:
    from . import scene as scene_mod
    from .errors import ConvergenceError, DivergenceError
    from .io import SeriesWriter, write_json_atomic

    sc = scene_mod.load(args.scene)
    if sc.bodies:
        from . import cli_world

        if args.render:
            return cli_world.simulate(sc, args, {}, _Notes)
        return cli_world.simulate(sc, args, _simulate_outputs(args), _Notes)
    paths = _simulate_outputs(args)
    with _Notes():
        sim = sc.build()
    run = sc.run
    out = paths.get("out")
    writer = SeriesWriter(out, sc.name) if out else None
    recorder = None
    if args.render:
        from .render import Recorder

        recorder = Recorder(sim, args.render, dt=run["dt"] if run["mode"] == "dynamic" else None, title=sc.name)
    probes = np.array([p for _, p in sc.probes], float).reshape(-1, 3)
    summary = {"scene": str(args.scene), "mode": run["mode"], "dofs": sim.dofs, "basis": sim.basis, "adaptive": sim.adaptive is not None, "steps": []}

    def probe_values():
        if len(probes) == 0:
            return {}
        d = sim.probe(probes)
        return {name: d[i].tolist() for i, (name, _) in enumerate(sc.probes)}

    if writer:
        writer.write(sim)
    failure, static_message = None, None
    requested = 1 if run["mode"] == "static" else run["steps"]
    t0 = time.perf_counter()
    with cli_support.StopOnInterrupt("the current step" if run["mode"] == "dynamic" else "the static solve") as stop:
        try:
            if run["mode"] == "static":
                try:
                    info = sim.solve_static()
                    row = {"iterations": info["iterations"], "residual": info["residual"], "wall_time": info["wall_time"],
                           "converged": info["converged"], "contacts": sim.contacts()}
                except ConvergenceError as e:
                    if getattr(sim, "strict", False):
                        raise
                    # Not strict: the solve keeps the state it reached; report it, warn, write it.
                    row = cli_support.static_failure(sim, e)
                    row["wall_time"] = time.perf_counter() - t0
                    static_message = str(e)
                summary["steps"].append(row)
                summary["probes"] = probe_values()
                res = f"{row['residual']:.2e}" if row["residual"] is not None else "unknown"
                its = "did not converge" if static_message else f"{row['iterations']} CG iterations"
                print(f"static solve: {its} ({sim.basis}), relative residual {res}, {row['wall_time']:.3f} s")
                if writer:
                    writer.write(sim)
                if recorder:
                    recorder.add(sim)
            else:
                dt, steps, every = run["dt"], run["steps"], run["output_every"]
                grasps = sc.grasp_schedule()
                summary["probes"] = {name: [] for name, _ in sc.probes}
                written = 0
                for k in range(1, steps + 1):
                    if stop.requested:
                        break
                    grasps.before_step(sim, dt)
                    info = sim.step(dt)
                    summary["steps"].append({"time": info["time"], "iterations": info["iterations"], "residual": info["residual"],
                                             "wall_time": info["wall_time"], "converged": info["converged"],
                                             "substeps": info["substeps"], "rejected": info["rejected"], "contacts": sim.contacts()})
                    for name, v in probe_values().items():
                        summary["probes"][name].append(v)
                    if writer and k % every == 0:
                        writer.write(sim)
                        written = k
                    if recorder:
                        recorder.add(sim)
                    _progress(k, steps, "simulating", t0)
                if writer and stop.requested and summary["steps"] and written != len(summary["steps"]):
                    writer.write(sim)           # the last step done, when interrupted between two outputs
        except (ConvergenceError, DivergenceError) as e:
            done = len(summary["steps"])
            where = f"step {done + 1} (t = {sim.time:.6g} s)" if run["mode"] == "dynamic" else "the static solve"
            failure = f"{where} failed: {e}"
    wall = time.perf_counter() - t0
    done = len(summary["steps"])
    summary["convergence"] = cli_support.convergence_summary(summary["steps"])
    summary["run"] = {"requested": requested, "done": done, "interrupted": stop.requested, "failed": failure,
                      "wall_seconds": wall}
    if run["mode"] == "dynamic" and done:
        it = [s["iterations"] for s in summary["steps"]]
        print(f"{done} steps of {run['dt']} s in {wall:.2f} s ({done / wall:.1f} steps/s), CG iterations per step: mean {np.mean(it):.1f}, max {max(it)}")
    for name, v in (summary.get("probes") or {}).items():
        last = v if run["mode"] == "static" else (v[-1] if v else None)
        if last is not None:
            print(f"probe {name}: displacement {np.array2string(np.asarray(last), precision=6)}")
    warning = cli_support.convergence_warning(summary["convergence"], sim, static_message)
    if warning:
        print(warning, file=sys.stderr)
    if "json" in paths:
        write_json_atomic(paths["json"], summary)
        print(f"wrote {paths['json']}")
    if writer:
        print(f"wrote {out / (sc.name + '.pvd')} ({len(writer.entries)} frames)")
    if recorder:
        print(f"wrote {recorder.write()} (offscreen render)")
    if failure:
        print(f"octoflex: error: {failure}; the outputs hold the {done} steps done", file=sys.stderr)
        return cli_support.EXIT_FAILED
    if stop.requested:
        print(f"octoflex: interrupted after {done} of {requested} {'steps' if run['mode'] == 'dynamic' else 'solves'}; "
              "the outputs hold the steps done", file=sys.stderr)
        return cli_support.EXIT_INTERRUPTED
    return 0


# ---------------------------------------------------------------- view

def _adaptive_params():
    """The viewer's adaptive leaves: adapting every 5 steps, quick to react."""
    from . import AdaptiveParams

    return AdaptiveParams(interval=5, min_change_fraction=0.0)


def cmd_view(args) -> int:
    from ._optional import require
    from .serve import check_address
    from .viewer import default_simulation, demo_viewer_simulation, view

    require("viser", "viewer", "the browser viewer (octoflex view)")
    check_address(args.host, args.port)
    target = args.target
    dt = args.dt
    obstacles = None
    if target is None:
        sim, title = demo_viewer_simulation(args.max_level or 5), "octoflex: demo organ"
        if args.adaptive:
            sim.adaptive = _adaptive_params()
    elif target.lower().endswith(".toml"):
        from . import scene as scene_mod

        sc = scene_mod.load(target)
        if sc.bodies:
            raise InputError(f"octoflex view shows one body; {target!r} has {len(sc.bodies)} [[body]] tables: run it with "
                             "octoflex simulate (--out writes a ParaView series per body)")
        if args.max_level is not None:
            sc.data["body"]["max_level"] = args.max_level
        sim, title = sc.build(), f"octoflex: {sc.name}"
        dt = dt or sc.run["dt"]
        if "obstacle" in sc.data:
            from .viewer_tool import drawable_obstacles

            obstacles = drawable_obstacles(sc.data["obstacle"], sc.base_dir)
    else:
        from .images import is_image

        if is_image(target) and args.scale != 1.0:
            from .errors import InputError

            raise InputError("--scale applies to meshes; a label image's lengths come from its header")
        if is_image(target):
            body = _load_for_cli(target, args, max_level=args.max_level or 5)
        else:
            from .io import read_surface

            if args.labels is not None:
                from .errors import InputError

                raise InputError(f"--labels selects labels of a label image (.nii, .nii.gz, .nrrd, .nhdr), but {target!r} is a mesh: leave it out")
            v, f = read_surface(target)
            with _Notes():
                body = Body.from_mesh(np.asarray(v, float) * args.scale, f, max_level=args.max_level or 5, repair=args.repair or "auto")
        sim, title = default_simulation(body), f"octoflex: {Path(target).name}"
        if args.adaptive:
            sim.adaptive = _adaptive_params()
    octree = {"off": "off", "leaves": "mechanical leaves", "all": "all levels"}[args.octree]
    view(sim, dt=dt or 0.01, host=args.host, port=args.port, title=title, octree=octree, tool=args.tool,
         tool_radius=args.tool_radius, floor=args.floor, obstacles=obstacles)
    return 0


# ---------------------------------------------------------------- show-levels


def cmd_show_levels(args) -> int:
    """Figures 1 and 4 of the paper as PNGs: octree, mechanical and geometric leaves, density."""
    from .bench.nrend import loaded_simulation
    from .levels_figures import write_level_pictures

    target = args.target
    if target is None:
        from .shapes import organ

        v, f = organ()
        sim, name = loaded_simulation(v, f, args.max_level or 5), "the demo organ"
    elif target.lower().endswith(".toml"):
        from . import scene as scene_mod

        sc = scene_mod.load(target)
        if sc.bodies:
            raise InputError(f"show-levels draws one body; {target!r} has {len(sc.bodies)} [[body]] tables")
        if args.max_level is not None:
            sc.data["body"]["max_level"] = args.max_level
        sim, name = sc.build(), sc.name
        try:
            sim.solve_static()          # the scene's loads, so that N_Rend sees a deformation
        except OctoflexError as e:
            print(f"show-levels: static solve of the scene failed ({e}); levels of the rest shape")
    else:
        from .io import read_surface

        v, f = read_surface(target)
        sim, name = loaded_simulation(np.asarray(v, float) * args.scale, f, args.max_level or 5), Path(target).name
    paths = write_level_pictures(sim, cli_support.output_dir(args.out, "--out"), name=f"{name}, Nmax {sim.body.max_level}")
    for p in paths:
        print(f"wrote {p}")
    return 0


# ---------------------------------------------------------------- bench

# Each benchmark is a module of octoflex.bench with `add_arguments(parser)` and `main(args)`.
BENCHMARKS = {
    "paper": "the paper's Table 1 / Figure 5 on the cube beam, with the multilevel rows",
    "realtime": "implicit steps per second of the liver and the beam at 1 % error and at 10 iterations",
    "peers": "the static cantilever against scikit-fem + scipy / pyamg (and warp.fem where it installs)",
    "kernels": "operator application against this machine's triad bandwidth and FLOP rate; bytes per cell",
    "soak": "a long run of the demo body with random pushes: finite, bounded, memory flat",
    "adaptive": "adaptive N_FE on the liver against uniform Nmax; coarse material (fill vs condensation)",
    "large": "large deformations: the 45° cantilever (linear vs corotational) and liver steps/s, corotational vs linear",
    "nrend": "N_Rend: the surface for a camera against the full-level surface (pixel error, work saved, time)",
    "viewers": "one viewer with 1 and with 20 browser clients: step rates, memory over time, abrupt disconnects (--soak: hours)",
    "contact": "a sphere tool pressing the liver: steps/s with contact, haptic update rate and error, constraint vs penalty",
}


def _bench_module(name: str):
    import importlib

    return importlib.import_module(f"octoflex.bench.{name}")


def cmd_bench(args) -> int:
    # Every bench writes --json (and --plot) at its end: check them before it runs.
    if getattr(args, "json", None):
        cli_support.output_file(args.json, "--json")
    if getattr(args, "plot", None):
        cli_support.output_file(args.plot, "--plot", (".png",))
    return _bench_module(args.which).main(args)


def build_parser() -> argparse.ArgumentParser:
    p = cli_support.Parser(prog="octoflex", description="Real-time soft bodies with octree hierarchical hexahedral FEM.")
    sub = p.add_subparsers(dest="command", required=True)

    d = sub.add_parser("demo", help="simulate the built-in organ; write a ParaView series and a PNG")
    d.add_argument("--out", default="demo-out", help="output directory (default demo-out)")
    d.add_argument("--steps", type=int, default=120, help="time steps of 10 ms (default 120)")
    d.add_argument("--max-level", type=int, default=5, help="octree depth Nmax (default 5)")
    d.set_defaults(func=cmd_demo)

    i = sub.add_parser("info", help="octree statistics of a surface mesh or a label image")
    i.add_argument("mesh", help="a surface mesh (obj, stl, ply, off; other formats meshio reads) or a label image (nii, nii.gz, nrrd, nhdr)")
    i.add_argument("--labels", type=_label_list, help="label image: the labels forming the body, e.g. 5,4 (default: every non-zero label)")
    i.add_argument("--repair", choices=["auto", "winding", "none"], help="mesh: fill a mesh that is not clean and closed by the winding number "
                   "(auto, the default), always (winding), or refuse it (none)")
    i.add_argument("--regions", choices=["shells"], help="mesh: a region per nested closed shell (an organ with a tumour inside: "
                   "regions 1 and 2), reported like an image's labels")
    i.add_argument("--max-level", type=int, default=5)
    i.add_argument("--margin", type=float, default=0.05, help="root cube enlargement (default 0.05)")
    i.add_argument("--root", type=float, nargs=4, metavar=("X", "Y", "Z", "SIZE"), help="exact root cube")
    i.add_argument("--json", action="store_true", help="print JSON instead of a table")
    i.add_argument("--body-only", action="store_true", help="skip the default simulation (one step) that measures the bytes per fine cell")
    i.set_defaults(func=cmd_info)

    s = sub.add_parser("simulate", help="run a scene file (TOML)")
    s.add_argument("scene")
    s.add_argument("--out", help="write the deformed surface series (.vtu + .pvd) here")
    s.add_argument("--json", help="write a summary (per-step statistics, probes) to this file")
    s.add_argument("--render", metavar="FILE", help="render the run offscreen to FILE.gif or FILE.mp4 (no display needed)")
    s.set_defaults(func=cmd_simulate)

    v = sub.add_parser("view", help="interactive browser viewer: watch the body move, drag it with the mouse")
    v.add_argument("target", nargs="?", help="SCENE.toml, a surface mesh or a label image (.nii, .nii.gz, .nrrd, .nhdr) (default: the built-in demo organ)")
    v.add_argument("--labels", type=_label_list, help="label image: the labels forming the body, e.g. 5,4 (default: every non-zero label)")
    v.add_argument("--repair", choices=["auto", "winding", "none"], help="mesh: winding-number fill of meshes that are not clean and closed (auto, the default), always, or never")
    v.add_argument("--max-level", type=int, help="octree depth Nmax (default 5, or the scene's)")
    v.add_argument("--scale", type=cli_support.positive, default=1.0, help="mesh units to metres, e.g. 0.01 for centimetres (default 1)")
    v.add_argument("--dt", type=cli_support.positive, help="time step in seconds (default 0.01, or the scene's run.dt)")
    v.add_argument("--octree", default="off", choices=["off", "leaves", "all"],
                   help="initial octree overlay: the mechanical leaves (live) or every level (default off)")
    v.add_argument("--adaptive", action="store_true",
                   help="adaptive mechanical leaves (N_FE): refined where the mouse pulls, merged after release (a scene's [adaptive] table does the same)")
    v.add_argument("--tool", choices=["sphere", "capsule"], help="tool mode: a rigid sphere or capsule that follows the mouse "
                   "(drag it) and presses the body through the contact solver; the GUI switches between drag and tool")
    v.add_argument("--tool-radius", type=cli_support.positive, metavar="R", help="the tool's radius in metres (default 8 %% of the body's size)")
    v.add_argument("--floor", action=argparse.BooleanOptionalAction, default=None,
                   help="a plane obstacle a quarter of the body's size under it (default: on with --tool unless a scene has a plane)")
    v.add_argument("--host", default="127.0.0.1", help="address to serve on (default 127.0.0.1, loopback only; another address "
                   "lets anyone who reaches the port control the simulation)")
    v.add_argument("--port", type=cli_support.port, default=8080, help="port (default 8080; the next free one if taken)")
    v.set_defaults(func=cmd_view)

    sl = sub.add_parser("show-levels", help="PNGs of the octree, mechanical and geometric (N_Rend) leaves and the leaf density (paper Figs. 1, 4)")
    sl.add_argument("target", nargs="?", help="SCENE.toml or a closed surface mesh (default: the built-in demo organ)")
    sl.add_argument("--out", default="levels-out", help="output directory (default levels-out)")
    sl.add_argument("--max-level", type=int, help="octree depth Nmax (default 5, or the scene's)")
    sl.add_argument("--scale", type=cli_support.positive, default=1.0, help="mesh units to metres, e.g. 0.01 for centimetres (default 1)")
    sl.set_defaults(func=cmd_show_levels)

    b = sub.add_parser("bench", help="benchmarks that print tables (and write --json / --plot)")
    bsub = b.add_subparsers(dest="which", required=True)
    for name, help_text in BENCHMARKS.items():
        import importlib.util

        if importlib.util.find_spec(f"octoflex.bench.{name}") is None:  # not in this version
            continue
        module = _bench_module(name)
        bp = bsub.add_parser(name, help=help_text, description=help_text)
        bp.add_argument("--json", help="write the results as JSON to this file")
        bp.add_argument("--quiet", action="store_true", help="no progress lines")
        module.add_arguments(bp)
        bp.set_defaults(func=cmd_bench)
    return p


def main(argv=None) -> int:
    """The command line. Exit status: 0, 2 for a bad input (one ``octoflex: error: ...``
    line), 1 for a run that failed, 130 when interrupted (Ctrl-C)."""
    try:
        args = build_parser().parse_args(argv)
    except KeyboardInterrupt:
        return cli_support.EXIT_INTERRUPTED
    return cli_support.run_command(args.func, args)


if __name__ == "__main__":
    raise SystemExit(main())
