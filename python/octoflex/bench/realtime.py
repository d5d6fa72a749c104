"""Real-time benchmark: implicit Euler steps per second of the liver and the cube beam.

Scenes (dt = 10 ms, implicit Euler, Rayleigh damping):

* **liver**: ``data/liver-smooth.obj`` (centimetres, scaled to
  metres: about 6.4 x 4.9 x 4.4 cm), E = 10 kPa, nu = 0.45, rho = 1000 kg/m^3,
  alpha = 0.01 s, beta = 0.1 /s; every vertex with x in the first 15 % of the extent
  fixed; gravity and a total of 0.5 N along -z spread over the surface vertices within
  ``LOAD_RADIUS`` = 6 mm of the vertex of largest x (the tip), in shares proportional to
  their vertex areas (a third of the adjacent triangles' areas): a 0.5 N pressure on a
  patch of about 1 cm^2 (42 vertices). Octree depth Nmax 4, 5, 6 (skipped with a message
  when the file is absent).

  (Until issue 4's cost work the 0.5 N sat on the tip vertex alone. That vertex lies in a
  fine cell only 0.9 % filled, so the point force acted on an almost empty cell: one
  10 ms step moved the tip by 7.9 cm on a 6.4 cm body, cells rotated by up to 112 deg and
  inverted after two steps. The load was unphysical, it made every corotational
  preconditioner struggle, and the linear law's figures came from that same scene. Both
  laws now see the distributed load; the beam scene is unchanged.)
* **beam**: the paper's unit cube beam (E = 100 kPa, nu = 0.3), fixed on x = 0, gravity
  and (0, 0, -10) N at (1, 1, 1), at 8^3, 16^3, 32^3 cells.

Two ways to solve each step:

* **1 %**: the cheapest CG setting whose steps all come within 1 % of the exact step,
  found on a calibration run: a fixed budget of 1, 2, 3, 4, 6 or 8 iterations, else the
  loosest relative-residual tolerance of 1e-1, 3e-2, 1e-2, ... The timed run's steps are
  all checked again afterwards (the "max err" column); a setting that misses 1 % on a
  step after the calibrated ones is replaced by the next setting that meets it on every
  step of the run. The
  *error of a step* is ``|dv - dv*| / |dv*|``, ``dv*`` the step's velocity change solved
  to 1e-11 from the same state (same displacement, velocity and warm start): the
  unknown CG solves for, not the accumulated trajectory.
* **10 iterations**: a fixed budget of 10 CG iterations (tolerance 0), and the error it
  leaves.

Timed runs contain no reference solves; errors come from a second, untimed run of the
same (deterministic) trajectory. Steps per second = steps / (wall time of the timed run -
the one-time preconditioner set-up, printed in its own column: the system matrix of a
linear material does not change between steps, so it is built once per run).

The cost of a nonlinear law per step against the linear one (issue 4's target, at most
1.5x) comes from timed runs of the two rows' settings alternated once both rows are done
(``--alternated-rounds``, 5 of each by default, the order flipped every round): the
fastest of each. The rows themselves are timed minutes apart, with the calibrations in
between, so one slow stretch of a shared machine during either moves their ratio. With
several cycle or history settings, each pair of the same setting is compared, and also
each law at its cheapest setting (by its row's steps per second) against the linear law
at its own.

A second table gives the static liver solve from zero: CG iterations to 1 % and 0.1 %
error against the direct solution, nu = 0.3 and 0.45, Nmax 4-6 (issue target: flat).
"""

from __future__ import annotations

import json
import os
import sys
import time

import numpy as np

import octoflex as of

BUDGETS = (1, 2, 3, 4, 6, 8)
TOLERANCES = (1e-1, 3e-2, 1e-2, 3e-3, 1e-3, 3e-4, 1e-4, 3e-5, 1e-5, 1e-6)
DT = 0.01
# Liver load: 0.5 N in total over the surface vertices within this distance of the tip (m).
LOAD_RADIUS = 0.006
LOAD_TOTAL = 0.5
# Issue targets (steps per second, liver, solved to 1 %) and SOFA's figures measured on this
# kind of machine (single-threaded corotational HexahedronFEMForceField, CG capped at 25).
TARGETS = {5: 100.0, 6: 15.0}
SOFA = {"liver 5801 hexahedra": 19.7, "liver 18641 hexahedra": 2.7, "cube 16^3": 79.0}


def liver_surface():
    """The liver surface in metres, (vertices (n, 3) float64, triangles (m, 3) int64); an
    ``InputError`` when the file is missing (``octoflex.bench.liver_path``)."""
    from octoflex.io import read_surface

    from . import liver_path

    v, t = read_surface(liver_path())
    return v * 0.01, t


def liver_simulation(surface, level: int, basis: str, poisson: float = 0.45, force: bool = True) -> of.Simulation:
    v, t = surface
    body = of.Body.from_mesh(v, t, max_level=level)
    mat = of.Material(young=1e4, poisson=poisson, density=1000.0, rayleigh_stiffness=0.01, rayleigh_mass=0.1)
    sim = of.Simulation(body, mat, basis=basis)
    lo, hi = v.min(0), v.max(0)
    sim.fix_box(lo - 1.0, [lo[0] + 0.15 * (hi[0] - lo[0]), hi[1] + 1.0, hi[2] + 1.0])
    sim.gravity = [0.0, 0.0, -9.81]
    if force:
        for vertex, share in liver_load_shares(v, t):
            sim.add_surface_force(vertex, [0.0, 0.0, -LOAD_TOTAL * share])
    return sim


def liver_load_shares(v: np.ndarray, t: np.ndarray, radius: float = LOAD_RADIUS) -> list[tuple[int, float]]:
    """(vertex, share) of the liver's tip load: the surface vertices within `radius` of the
    vertex of largest x, shares proportional to the vertex areas (a third of the adjacent
    triangles' areas), summing to 1."""
    tip = v[int(np.argmax(v[:, 0]))]
    tri = np.asarray(t, dtype=np.int64)
    area = 0.5 * np.linalg.norm(np.cross(v[tri[:, 1]] - v[tri[:, 0]], v[tri[:, 2]] - v[tri[:, 0]]), axis=1)
    vertex_area = np.zeros(len(v))
    for k in range(3):
        np.add.at(vertex_area, tri[:, k], area / 3.0)
    near = np.flatnonzero(np.linalg.norm(v - tip, axis=1) <= radius)
    weights = vertex_area[near]
    weights = weights / weights.sum()
    return [(int(i), float(w)) for i, w in zip(near, weights)]


def beam_simulation(level: int, basis: str) -> of.Simulation:
    body = of.Body.box_([0, 0, 0], [1, 1, 1], max_level=level, root=([0, 0, 0], 1.0))
    sim = of.Simulation(body, of.Material(young=1e5, poisson=0.3, density=1000.0, rayleigh_stiffness=0.01, rayleigh_mass=0.1), basis=basis)
    sim.fix_box([-1, -1, -1], [0, 2, 2])
    sim.gravity = [0.0, 0.0, -9.81]
    sim.add_force([1.0, 1.0, 1.0], [0.0, 0.0, -10.0])
    return sim


def timed_run(sim: of.Simulation, steps: int, tolerance: float, max_iterations: int, repeats: int = 1) -> dict:
    """Steps per second of `steps` steps from rest; with `repeats` > 1 the same trajectory
    is run that many times and the fastest kept (the work is the same each time: the
    spread is other load on the machine)."""
    runs = [_timed_once(sim, steps, tolerance, max_iterations) for _ in range(max(1, repeats))]
    best = max(runs, key=lambda r: r["steps_per_second"])
    return {**best, "repeats": len(runs), "steps_per_second_runs": [r["steps_per_second"] for r in runs]}


def _timed_once(sim: of.Simulation, steps: int, tolerance: float, max_iterations: int) -> dict:
    sim.reset()
    sim.invalidate_preconditioner()
    sim.tolerance = tolerance
    sim.max_iterations = max_iterations
    its, setup = [], 0.0
    phases = dict.fromkeys(PHASES, 0.0)
    t0 = time.perf_counter()
    for _ in range(steps):
        s = sim.step(DT)
        its.append(s["iterations"])
        setup += s["preconditioner_setup"]
        for k in PHASES:
            phases[k] += s["phases"][k]
    wall = time.perf_counter() - t0
    # Steady-state rate: the one-time preconditioner set-up is reported on its own.
    return {"steps_per_second": steps / (wall - setup), "wall_seconds": wall, "setup_seconds": setup,
            "mean_iterations": float(np.mean(its)), "max_iterations": int(max(its)),
            "phases_ms": {k: 1e3 * v / steps for k, v in phases.items()}}


# The parts of a step `Simulation.step` reports (seconds each), in the order of a step.
PHASES = ("forces", "preconditioner_refresh", "start", "cg")


def step_errors(sim: of.Simulation, steps: int, tolerance: float, max_iterations: int, ref: of.Simulation) -> list[float]:
    """Errors of every step of the trajectory solved with (tolerance, max_iterations).
    `ref` is the same scene with the multigrid: it solves each step exactly (1e-11) from
    the trajectory's current state."""
    sim.reset()
    errs = []
    ref.tolerance, ref.max_iterations = 1e-11, 500
    for _ in range(steps):
        u, v, w, t = sim.displacement.copy(), sim.velocity.copy(), sim.warm_start.copy(), sim.time
        ref.set_state(u, v, t)
        ref.set_warm_start(w)
        ref.step(DT)
        dv_ref = ref.velocity - v
        sim.tolerance, sim.max_iterations = tolerance, max_iterations
        sim.step(DT)
        dv = sim.velocity - v
        errs.append(float(np.linalg.norm(dv - dv_ref) / max(np.linalg.norm(dv_ref), 1e-300)))
    return errs


SETTINGS = [(0.0, k) for k in BUDGETS] + [(tol, 5000) for tol in TOLERANCES]


def calibrate(sim: of.Simulation, steps: int, ref: of.Simulation, start: int = 0) -> tuple[int, list[float]]:
    """The cheapest solver setting, from ``SETTINGS[start]`` on, whose steps all come within
    1 % (on `steps` steps): first fixed budgets of 1, 2, 3, 4, 6 and 8 iterations (what
    real-time codes use), then relative-residual tolerances from the loosest. Returns
    (index in SETTINGS, errors)."""
    for i in range(start, len(SETTINGS)):
        errs = step_errors(sim, steps, *SETTINGS[i], ref)
        if max(errs) <= 1e-2:
            return i, errs
    return len(SETTINGS) - 1, errs


def setting_name(setting) -> str:
    tol, its = setting
    return f"{its} its" if tol == 0.0 else f"tol {tol:.0e}"


def alternated_ratio(linear: tuple, other: tuple, steps: int, rounds: int) -> dict:
    """Cost per step of `other` against `linear`, each a ``(simulation, setting)`` pair timed
    at its 1 % setting: `rounds` timed runs of each, alternated (ABBA: the order flips every
    round, so a slow stretch of the machine falls on both). The ratio is the fastest run of
    one over the fastest of the other; each round's own ratio is kept too."""
    runs: dict[int, list[float]] = {0: [], 1: []}
    for k in range(max(1, rounds)):
        for which in ((0, 1) if k % 2 == 0 else (1, 0)):
            sim, setting = (linear, other)[which]
            runs[which].append(_timed_once(sim, steps, *setting)["steps_per_second"])
    per_round = sorted(a / b for a, b in zip(runs[0], runs[1]))
    return {"ratio": max(runs[0]) / max(runs[1]), "median_round_ratio": float(np.median(per_round)),
            "rounds": len(per_round), "linear_steps_per_second": runs[0], "steps_per_second": runs[1]}


def run_case(scene: str, level: int, basis: str, make, steps: int, calibration_steps: int, law: str = "linear",
             tangent_preconditioner: str | None = None, first_coarse_cycles: int | None = None, repeats: int = 1,
             warm_start_history: int | None = None, keep: list | None = None) -> dict:
    """One row of the table; `keep` receives the row's ``(simulation, setting)`` (for
    `alternated_ratio`)."""
    sim = make(level, basis)
    ref = make(level, "multigrid")
    sim.law = law
    ref.law = law
    if first_coarse_cycles is not None:
        sim.set_multigrid(first_coarse_cycles=first_coarse_cycles)
    if warm_start_history is not None:
        sim.warm_start_history = warm_start_history
    if tangent_preconditioner is not None and law != "linear":
        # The reference solves to 1e-11 whatever its preconditioner; both use the same one.
        sim.tangent_preconditioner = tangent_preconditioner
        ref.tangent_preconditioner = tangent_preconditioner
    # Calibrate on the first `calibration_steps` steps, then check every step of the full
    # run; a setting that misses 1 % on a later step is replaced by the next one that
    # meets it on the whole run (so the chosen row always meets 1 % on every step).
    index, _ = calibrate(sim, min(steps, calibration_steps), ref)
    retries = 0
    while True:
        setting = SETTINGS[index]
        one_errs = step_errors(sim, steps, *setting, ref)
        if max(one_errs) <= 1e-2 or index == len(SETTINGS) - 1:
            break
        retries += 1
        index, _ = calibrate(sim, steps, ref, index + 1)
    one = timed_run(sim, steps, *setting, repeats=repeats)
    ten = timed_run(sim, steps, 0.0, 10, repeats=repeats)
    ten_errs = step_errors(sim, steps, 0.0, 10, ref)
    if keep is not None:
        keep.append((sim, setting))
    body = sim.body
    return {
        "scene": scene, "level": level, "basis": basis, "law": law, "cells": int(body.cells(level).shape[0]), "dofs": sim.dofs,
        "bytes_per_fine_cell": sim.memory()["bytes_per_fine_cell"], "steps": steps, "calibration_retries": retries, "tangent_preconditioner": sim.tangent_preconditioner if law != "linear" else None,
        "first_coarse_cycles": first_coarse_cycles, "warm_start_history": warm_start_history,
        "setting_1pct": setting_name(setting), "tolerance_1pct": setting[0], "budget_1pct": setting[1],
        "one_percent": {**one, "max_error": max(one_errs), "mean_error": float(np.mean(one_errs))},
        "ten_iterations": {**ten, "max_error": max(ten_errs), "mean_error": float(np.mean(ten_errs))},
    }


def static_flatness(surface, levels, bases, poissons) -> list[dict]:
    """Static liver from zero: CG iterations to 1 % and 0.1 % error vs the direct solve."""
    rows = []
    probe = surface[0][int(np.argmax(surface[0][:, 0]))].tolist()
    for nu in poissons:
        for level in levels:
            for basis in bases:
                sim = liver_simulation(surface, level, basis, poisson=nu)
                sim.solve_static_direct()
                ref = sim.displacement.copy()
                sim.reset()
                sim.tolerance, sim.max_iterations = 1e-9, 5000
                errs, _, info = sim.solve_static_traced(ref, probe)
                first = lambda th: next((k for k, e in enumerate(errs) if e < th), None)
                rows.append({"level": level, "basis": basis, "poisson": nu, "dofs": sim.dofs,
                             "iters_1pct": first(1e-2), "iters_01pct": first(1e-3)})
    return rows


def add_arguments(parser) -> None:
    parser.add_argument("--levels", type=int, nargs="*", default=[4, 5, 6], help="liver octree depths (default 4 5 6; none: no liver rows)")
    parser.add_argument("--beam-levels", type=int, nargs="*", default=[3, 4, 5], help="beam depths (default 3 4 5: 8^3..32^3 cells)")
    parser.add_argument("--bases", nargs="+", default=["multigrid", "bpx", "hierarchical", "jacobi"], help="bases / preconditioners to compare")
    parser.add_argument("--laws", nargs="+", default=["linear", "corotational"],
                        help="constitutive laws (default linear corotational; nonlinear laws run with the first basis only)")
    parser.add_argument("--tangent-preconditioners", nargs="+", default=None,
                        help="nonlinear laws: tangent preconditioners to compare (default: the simulation's default)")
    parser.add_argument("--steps", type=int, default=60, help="time steps per run (default 60)")
    parser.add_argument("--calibration-steps", type=int, default=30, help="steps of the tolerance calibration (default 30)")
    parser.add_argument("--no-static", action="store_true", help="skip the static iteration-count table")
    parser.add_argument("--repeats", type=int, default=3,
                        help="timed runs of each trajectory, the fastest kept (default 3; the machine's other load only slows runs down)")
    parser.add_argument("--alternated-rounds", type=int, default=5,
                        help="cost ratio of each nonlinear law against the linear one from this many timed runs of each, "
                             "alternated (default 5; 0: from the rows' own fastest runs, timed minutes apart)")
    parser.add_argument("--first-coarse-cycles", type=int, nargs="+", default=None, choices=[1, 2],
                        help="multigrid: V-cycles on the first coarse level to compare (1 = V-cycle, 2 = W-cycle there; "
                             "default: the simulation's default, 2)")
    parser.add_argument("--warm-start-history", type=int, nargs="+", default=None, choices=range(0, 9), metavar="K",
                        help="earlier velocity changes the CG start combines, settings to compare (0 = the last one as is; "
                             "default: the simulation's default, 2)")


def fmt_case(r: dict) -> str:
    o, t = r["one_percent"], r["ten_iterations"]
    law = r["law"] + (f" ({r['tangent_preconditioner']})" if r.get("tangent_preconditioner") else "")
    if r.get("first_coarse_cycles"):
        law += f", {'W' if r['first_coarse_cycles'] == 2 else 'V'}-cycle"
    if r.get("warm_start_history") is not None:
        law += f", history {r['warm_start_history']}"
    return (f"| {r['scene']} | {r['level']} | {r['cells']} | {r['dofs']} | {r['basis']} | {law} | {r['setting_1pct']} | "
            f"{o['mean_iterations']:.1f} | **{o['steps_per_second']:.1f}** | {o['max_error'] * 100:.2f} | "
            f"{t['steps_per_second']:.1f} | {t['max_error'] * 100:.3f} | {o['setup_seconds'] * 1e3:.0f} | {r.get('bytes_per_fine_cell', 0):.0f} |")


def fmt_phases(rows: list[dict]) -> str:
    """Where a step's time goes at the 1 % setting (the fastest timed run): ms per step
    of each phase `Simulation.step` reports, and the rest (state update, constraints,
    the Python call)."""
    lines = ["Where a step's time goes at the 1 % setting, ms per step (fastest run): forces (right-hand side, "
             "a nonlinear law's evaluation), refresh (of the preconditioner for the step's operator), start (CG start), "
             "CG, rest", "",
             "| scene | Nmax | law | setting | step | forces | refresh | start | CG | rest |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        o = r["one_percent"]
        step = 1e3 / o["steps_per_second"]
        ph = o["phases_ms"]
        rest = step - sum(ph.values())
        lines.append(f"| {r['scene']} | {r['level']} | {r['law']} | {r['setting_1pct']} | {step:.2f} | "
                     + " | ".join(f"{ph[k]:.2f}" for k in PHASES) + f" | {rest:.2f} |")
    return "\n".join(lines)


def setting_label(r: dict) -> str:
    """A row's solver setting: cycles, history and its 1 % setting."""
    parts = []
    if r.get("first_coarse_cycles"):
        parts.append(f"{'W' if r['first_coarse_cycles'] == 2 else 'V'}-cycle")
    if r.get("warm_start_history") is not None:
        parts.append(f"history {r['warm_start_history']}")
    return ", ".join(parts + [r["setting_1pct"]])


def linear_row(rows: list[dict], r: dict) -> dict | None:
    """The linear row `r` compares with: same scene, depth, basis, cycles and history."""
    return next((x for x in rows if x["scene"] == r["scene"] and x["level"] == r["level"] and x["basis"] == r["basis"] and x["law"] == "linear"
                 and x.get("first_coarse_cycles") == r.get("first_coarse_cycles")
                 and x.get("warm_start_history") == r.get("warm_start_history")), None)


def main(args) -> int:
    quiet = getattr(args, "quiet", False)
    rows: list[dict] = []
    kept: list[tuple] = []
    cheapest_pairs: list[dict] = []
    # `--levels` with no value: the beam rows alone.
    surface = liver_surface() if args.levels else None
    jobs = []
    for level in args.levels:
        jobs.append(("liver", level, lambda l, b: liver_simulation(surface, l, b)))
    for level in args.beam_levels:
        jobs.append(("beam", level, beam_simulation))
    t0 = time.perf_counter()
    for scene, level, make in jobs:
        cycles = getattr(args, "first_coarse_cycles", None) or [None]
        histories = getattr(args, "warm_start_history", None) or [None]
        runs = [(b, "linear", None, c, h) for b in args.bases if "linear" in args.laws for c in (cycles if b == "multigrid" else [None])
                for h in histories]
        modes = getattr(args, "tangent_preconditioners", None) or [None]
        runs += [(args.bases[0], law, m, c, h) for law in args.laws if law != "linear" for m in modes
                 for c in (cycles if args.bases[0] == "multigrid" else [None]) for h in histories]
        for basis, law, mode, c, h in runs:
            if not quiet:
                print(f"  {scene} Nmax {level} {basis} {law} {mode or ''} {'' if c is None else f'cycles {c}'} "
                      f"{'' if h is None else f'history {h}'} ({time.perf_counter() - t0:.0f} s)", file=sys.stderr, flush=True)
            rows.append(run_case(scene, level, basis, make, args.steps, args.calibration_steps, law, mode, c,
                                 getattr(args, "repeats", 1), h, kept))
        # The cost ratios: each nonlinear row against its linear row, timed alternately now
        # (the rows themselves were timed minutes apart, and one slow stretch of a shared
        # machine during either moves their ratio).
        first = len(rows) - len(runs)
        for i in range(first, len(rows)):
            lin = linear_row(rows, rows[i])
            if rows[i]["law"] != "linear" and lin is not None and getattr(args, "alternated_rounds", 0) > 0:
                if not quiet:
                    print(f"  {scene} Nmax {level} {rows[i]['law']} / linear, alternated runs ({time.perf_counter() - t0:.0f} s)",
                          file=sys.stderr, flush=True)
                rows[i]["alternated"] = alternated_ratio(kept[next(j for j, x in enumerate(rows) if x is lin)], kept[i], args.steps, args.alternated_rounds)
        # With several cycle or history settings: each law at its cheapest setting against
        # the linear law at its own (the rows' steps per second choose them), alternated too.
        if (len(cycles) > 1 or len(histories) > 1) and getattr(args, "alternated_rounds", 0) > 0:
            scene_rows = [(i, r) for i, r in enumerate(rows[first:], first) if r["basis"] == args.bases[0]]
            cheapest = {}
            for i, r in scene_rows:
                if r["law"] not in cheapest or r["one_percent"]["steps_per_second"] > rows[cheapest[r["law"]]]["one_percent"]["steps_per_second"]:
                    cheapest[r["law"]] = i
            if "linear" in cheapest:
                lin = cheapest.pop("linear")
                for law, i in cheapest.items():
                    if not quiet:
                        print(f"  {scene} Nmax {level} {law} / linear, each at its cheapest setting, alternated runs "
                              f"({time.perf_counter() - t0:.0f} s)", file=sys.stderr, flush=True)
                    cheapest_pairs.append({"scene": scene, "level": level, "law": law, "linear": setting_label(rows[lin]),
                                           "other": setting_label(rows[i]), "alternated": alternated_ratio(kept[lin], kept[i], args.steps, args.alternated_rounds)})
        kept[first:] = [None] * (len(kept) - first)  # (the simulations are not needed any more)
    print(f"Real-time benchmark: implicit Euler, dt = {DT * 1e3:.0f} ms, {args.steps} steps per run "
          f"(fastest of {max(1, getattr(args, 'repeats', 1))} timed runs), {os.cpu_count()} CPU threads")
    print()
    print("| scene | Nmax | cells | DOFs | basis | law | setting for 1 % | its/step | steps/s at 1 % | max err % | "
          "steps/s at 10 its | err % at 10 its | precond. set-up ms | B per fine cell |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        print(fmt_case(r))
    print()
    print(fmt_phases(rows))
    print()
    for level, target in TARGETS.items():
        sel = [r for r in rows if r["scene"] == "liver" and r["level"] == level and r["law"] == "linear"]
        if not sel:
            continue
        best = max(sel, key=lambda r: r["one_percent"]["steps_per_second"])
        sps = best["one_percent"]["steps_per_second"]
        print(f"target liver Nmax {level}: {sps:.1f} steps/s at 1 % ({best['basis']}), target >= {target:.0f} "
              f"-> {'met' if sps >= target else 'NOT met'} ({sps / target:.2f}x the target)")
    for r in rows:
        if r["law"] == "linear":
            continue
        lin = linear_row(rows, r)
        if lin:
            rows_ratio = lin["one_percent"]["steps_per_second"] / r["one_percent"]["steps_per_second"]
            cyc = "" if not r.get("first_coarse_cycles") else f", both {'W' if r['first_coarse_cycles'] == 2 else 'V'}-cycle"
            if r.get("warm_start_history") is not None:
                cyc += f", both history {r['warm_start_history']}"
            alt = r.get("alternated")
            if alt:
                ratio = alt["ratio"]
                how = (f"fastest of {alt['rounds']} alternated runs each; median round {alt['median_round_ratio']:.2f}x, "
                       f"the rows' own runs {rows_ratio:.2f}x")
            else:
                ratio, how = rows_ratio, "the rows' own fastest runs"
            print(f"target {r['law']} cost per step at 1 %, {r['scene']} Nmax {r['level']} ({r['basis']}, {r['tangent_preconditioner']}{cyc}): {ratio:.2f}x linear "
                  f"({how}) (target <= 1.5x) -> {'met' if ratio <= 1.5 else 'NOT met'}")
    for c in cheapest_pairs:
        alt = c["alternated"]
        print(f"target {c['law']} cost per step at 1 %, {c['scene']} Nmax {c['level']}, each law at its cheapest setting here "
              f"(linear: {c['linear']}; {c['law']}: {c['other']}): {alt['ratio']:.2f}x linear (fastest of {alt['rounds']} alternated "
              f"runs each; median round {alt['median_round_ratio']:.2f}x) (target <= 1.5x) -> {'met' if alt['ratio'] <= 1.5 else 'NOT met'}")
    print("SOFA on this kind of machine (single thread, corotational, CG capped at 25): "
          + ", ".join(f"{k}: {v} steps/s" for k, v in SOFA.items()))
    static = []
    if surface is not None and not args.no_static:
        if not quiet:
            print("  static liver iteration counts", file=sys.stderr, flush=True)
        static = static_flatness(surface, args.levels, [b for b in ("multigrid", "bpx", "hierarchical") if b in args.bases], (0.3, 0.45))
        print()
        print(f"Static liver from zero (gravity + 0.5 N over {LOAD_RADIUS * 1e3:.0f} mm around the tip): CG iterations to 1 % / 0.1 % error against the direct solve")
        print()
        print("| basis | nu | " + " | ".join(f"Nmax {l}" for l in args.levels) + " |")
        print("|---|---|" + "---|" * len(args.levels))
        for basis in sorted({r["basis"] for r in static}, key=["multigrid", "bpx", "hierarchical"].index):
            for nu in (0.3, 0.45):
                sel = {r["level"]: r for r in static if r["basis"] == basis and r["poisson"] == nu}
                print(f"| {basis} | {nu} | " + " | ".join(f"{sel[l]['iters_1pct']} / {sel[l]['iters_01pct']}" for l in args.levels) + " |")
        mg = [r for r in static if r["basis"] == "multigrid"]
        if mg:
            worst1 = max(r["iters_1pct"] or 10**9 for r in mg)
            worst01 = max(r["iters_01pct"] or 10**9 for r in mg)
            ok = worst1 <= 10 and worst01 <= 15
            print(f"\ntarget liver flatness (multigrid, nu 0.3 and 0.45, Nmax {min(args.levels)}-{max(args.levels)}): "
                  f"max iterations to 1 % = {worst1} (<= 10), to 0.1 % = {worst01} (<= 15) -> {'met' if ok else 'NOT met'}")
    if args.json:
        with open(args.json, "w") as fh:
            json.dump({"dt": DT, "steps": args.steps, "threads": os.cpu_count(), "runs": rows, "cheapest_pairs": cheapest_pairs,
                       "static": static}, fh, indent=1)
        print(f"\nwrote {args.json}")
    return 0
