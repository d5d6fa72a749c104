"""``octoflex simulate`` of a scene of several ``[[body]]`` tables: the bodies stepped together
in one :class:`octoflex.World`, the outputs per body.

The JSON (``--json``) holds, per step, the world's ``time``, ``iterations`` (outer contact
iterations), ``residual`` (the worst body's last relative CG residual), ``wall_time``,
``converged`` (every body's CG; the contact's is ``world.converged``), then ``bodies`` =
``{name: {"cg_iterations", "residual", "converged", "contacts", "displacement"}}`` (the body's
obstacles as in a one-body scene; ``displacement`` = ``{"max", "mean"}`` over its surface
vertices, m) and ``world`` = ``{"converged", "detection_time", "tolerance", "pairs": [{"a", "b",
"points", "sticking", "force", "max_penetration"}]}`` (``force``: body b's force on body a, N).
``--out DIR`` writes a ParaView series per body, ``NAME_BODY.pvd``.
"""

from __future__ import annotations

import sys
import time

import numpy as np

from . import cli_support
from .errors import ConvergenceError, DivergenceError, InputError


def _displacement(sim, rest) -> dict:
    d = np.linalg.norm(sim.deformed_surface() - rest, axis=1)
    return {"max": float(d.max()) if len(d) else 0.0, "mean": float(d.mean()) if len(d) else 0.0}


def simulate(sc, args, paths: dict, notes) -> int:
    """Runs the world of scene ``sc`` (see the module docs); returns the exit status."""
    from .io import SeriesWriter, write_json_atomic

    if args.render:
        raise InputError("--render draws one body: a scene of several [[body]] tables writes a ParaView series per body "
                         "with --out DIR (open them together in ParaView), or view one body's scene alone")
    with notes():
        world, sims = sc.build_world()
    names = [n for n, _ in sc.bodies]
    run = sc.run
    out = paths.get("out")
    writers = [SeriesWriter(out, f"{sc.name}_{n}") for n in names] if out else []
    rests = [s.body.surface_vertices for s in sims]
    probes = [(np.array([p for _, p in sub.probes], float).reshape(-1, 3), sub.probes) for _, sub in sc.bodies]
    summary = {"scene": str(args.scene), "mode": "dynamic", "dofs": sum(s.dofs for s in sims),
               "bodies": {n: {"dofs": s.dofs, "basis": s.basis, "adaptive": s.adaptive is not None} for n, s in zip(names, sims)},
               "steps": [], "probes": {n: {p: [] for p, _ in sub.probes} for n, sub in sc.bodies}}
    grasps = [sub.grasp_schedule() for _, sub in sc.bodies]
    for w, s in zip(writers, sims):
        w.write(s)
    dt, steps, every = run["dt"], run["steps"], run["output_every"]
    failure = None
    t0 = time.perf_counter()
    written = 0
    with cli_support.StopOnInterrupt("the current step") as stop:
        try:
            for k in range(1, steps + 1):
                if stop.requested:
                    break
                for g, s in zip(grasps, sims):
                    g.before_step(s, dt)
                info = world.step(dt)
                bodies = {}
                for i, (n, s) in enumerate(zip(names, sims)):
                    bodies[n] = {"cg_iterations": info["cg_iterations"][i], "residual": info["residuals"][i],
                                 "converged": info["cg_converged"][i], "contacts": s.contacts(), "displacement": _displacement(s, rests[i])}
                pairs = [dict(p, a=names[p["a"]], b=names[p["b"]]) for p in info["pairs"]]
                summary["steps"].append({
                    "time": info["time"], "iterations": info["iterations"], "residual": max(info["residuals"], default=0.0),
                    "wall_time": info["wall_time"], "converged": all(info["cg_converged"]),
                    "bodies": bodies,
                    "world": {"converged": info["converged"], "detection_time": info["detection_time"], "tolerance": info["tolerance"],
                              "pairs": pairs}})
                for (pts, named), s, n in zip(probes, sims, names):
                    if len(pts):
                        d = s.probe(pts)
                        for j, (p, _) in enumerate(named):
                            summary["probes"][n][p].append(d[j].tolist())
                if writers and k % every == 0:
                    for w, s in zip(writers, sims):
                        w.write(s)
                    written = k
                _progress(k, steps, t0)
            if writers and stop.requested and summary["steps"] and written != len(summary["steps"]):
                for w, s in zip(writers, sims):
                    w.write(s)
        except (ConvergenceError, DivergenceError) as e:
            failure = f"step {len(summary['steps']) + 1} (t = {sims[0].time:.6g} s) failed: {e}"
    wall = time.perf_counter() - t0
    done = len(summary["steps"])
    summary["convergence"] = cli_support.convergence_summary(summary["steps"])
    summary["run"] = {"requested": steps, "done": done, "interrupted": stop.requested, "failed": failure, "wall_seconds": wall}
    if done:
        it = [s["iterations"] for s in summary["steps"]]
        print(f"{done} steps of {dt} s of {len(sims)} bodies ({', '.join(names)}) in {wall:.2f} s ({done / wall:.1f} steps/s), "
              f"contact iterations per step: mean {np.mean(it):.1f}, max {max(it)}")
        last = summary["steps"][-1]
        for p in last["world"]["pairs"]:
            print(f"contact {p['a']}-{p['b']}: {p['points']} points, force on {p['a']} {np.array2string(np.asarray(p['force']), precision=4)} N, "
                  f"max penetration {p['max_penetration']:.2e} m")
        unsettled = sum(1 for s in summary["steps"] if not s["world"]["converged"])
        if unsettled:
            print(f"octoflex: warning: {unsettled} of {done} steps stopped at world.max_iterations before the contact between the "
                  "bodies converged; raise [world] max_iterations or reduce dt", file=sys.stderr)
    for n, pr in summary["probes"].items():
        for p, v in pr.items():
            if v:
                print(f"probe {n}.{p}: displacement {np.array2string(np.asarray(v[-1]), precision=6)}")
    warning = cli_support.convergence_warning(summary["convergence"], sims[0])
    if warning:
        print(warning, file=sys.stderr)
    if "json" in paths:
        write_json_atomic(paths["json"], summary)
        print(f"wrote {paths['json']}")
    for w in writers:
        print(f"wrote {w.dir / (w.name + '.pvd')} ({len(w.entries)} frames)")
    if failure:
        print(f"octoflex: error: {failure}; the outputs hold the {done} steps done", file=sys.stderr)
        return cli_support.EXIT_FAILED
    if stop.requested:
        print(f"octoflex: interrupted after {done} of {steps} steps; the outputs hold the steps done", file=sys.stderr)
        return cli_support.EXIT_INTERRUPTED
    return 0


def _progress(k: int, n: int, t0: float) -> None:
    from .cli import _progress as progress

    progress(k, n, "simulating", t0)
