"""Adaptive mechanical level (N_FE) and coarse material: what adaptivity buys, measured.

Three tables:

* **liver** (``data/liver-smooth.obj``, metres; E = 10 kPa,
  nu = 0.45, rho = 1000 kg/m^3, alpha = 0.01 s, beta = 0.1 /s; the first 15 % of its x
  extent fixed; a spring of 20 N/m from the surface vertex of largest x to a target 3 cm
  below it; no gravity): ``--steps`` implicit Euler steps of dt = 10 ms at Nmax
  ``--level``, uniform (every fine cell, the multigrid basis) against adaptive (leaves
  between Nmax - 2 and Nmax, refined and merged by the strain-error indicator every 5
  steps, condensed coarse cells). Both solve each step to the same CG relative residual
  (``--tolerance``). Printed: DOFs (uniform; adaptive mean and at the end), time per step
  (adaptation included), and the largest surface displacement difference over the run
  relative to the largest displacement over the run, with the law of ``--law``
  (corotational by default). Targets: >= 3x fewer DOFs, >= 5x faster per step, difference
  < 3 %.
* **coarse material**: a C-shaped prism (``octoflex.shapes.c_shape``, arms leave coarse
  cells partly empty) fixed at its spine, under gravity: the tip deflection with every leaf
  at Nmax - 1, - 2, - 3 against every leaf at Nmax, for the fill ratio and for
  condensation. Target: condensation within 10 % two levels coarser.
* **N_Rend**: for a camera looking at one side of the pulled liver (the uniform run's
  last state), the camera-chosen surface (``Simulation.surface_for_camera``) against the
  full-level one: the largest error on visible vertices in pixels (target: within one
  pixel) and the evaluation work saved.
* **switching**: the largest jump of any node when leaves change level during the liver
  run (refinement keeps the field exactly; a merge is made only if it moves no node by
  more than the coarsening tolerance), against that tolerance.
"""

from __future__ import annotations

import json
import time

import numpy as np

import octoflex as of
from octoflex.bench.realtime import liver_surface
from octoflex.shapes import c_shape

DT = 0.01


def liver_scene(surface, level: int):
    v, t = surface
    body = of.Body.from_mesh(v, t, max_level=level)
    mat = of.Material(young=1e4, poisson=0.45, density=1000.0, rayleigh_stiffness=0.01, rayleigh_mass=0.1)
    lo, hi = v.min(0), v.max(0)
    box = (lo - 1.0, [lo[0] + 0.15 * (hi[0] - lo[0]), hi[1] + 1.0, hi[2] + 1.0])
    point = v[int(np.argmax(v[:, 0]))]
    return body, mat, box, point, point + np.array([0.0, 0.0, -0.03])


def liver_row(surface, level: int, steps: int, tolerance: float, quiet: bool, law: str = "linear") -> dict:
    body, mat, box, point, target = liver_scene(surface, level)
    uni = of.Simulation(body, mat, basis="multigrid", law=law, tolerance=tolerance, max_iterations=500)
    uni.fix_box(*box)
    uni.add_spring(point, target, 20.0)
    ad = of.Simulation(body, mat, basis="multigrid", law=law, tolerance=tolerance, max_iterations=500, adaptive=of.AdaptiveParams())
    ad.fix_box(*box)
    ad.add_spring(point, target, 20.0)
    rest = body.surface_vertices
    t_uni = t_ad = 0.0
    max_diff = max_disp = 0.0
    dofs, jumps, refined, merged, its_u, its_a = [], [], 0, 0, [], []
    for s in range(steps):
        t0 = time.perf_counter()
        iu = uni.step(DT)
        t_uni += time.perf_counter() - t0
        t0 = time.perf_counter()
        ia = ad.step(DT)
        t_ad += time.perf_counter() - t0
        du = uni.deformed_surface() - rest
        da = ad.deformed_surface() - rest
        max_disp = max(max_disp, float(np.linalg.norm(du, axis=1).max()))
        max_diff = max(max_diff, float(np.linalg.norm(du - da, axis=1).max()))
        dofs.append(ia["dofs"])
        its_u.append(iu["iterations"])
        its_a.append(ia["iterations"])
        if ia["adapt"]:
            jumps.append(ia["adapt"]["jump"])
            refined += ia["adapt"]["refined"]
            merged += ia["adapt"]["merged"]
        if not quiet and (s % 50 == 0 or s == steps - 1):
            print(f"  liver Nmax {level} step {s}: adaptive {ia['dofs']} DOFs, leaves per level {ad.level_histogram()}", flush=True)
    n_uni = 3 * body.node_count
    from octoflex.bench.nrend import check, side_camera

    nrend = check(uni, side_camera(np.asarray(rest)), tolerance_px=0.5)
    return {
        "nrend": nrend,
        "level": level, "steps": steps, "tolerance": tolerance,
        "uniform_dofs": n_uni, "adaptive_dofs_mean": float(np.mean(dofs)), "adaptive_dofs_final": dofs[-1],
        "dof_ratio": n_uni / float(np.mean(dofs)),
        "uniform_ms_per_step": 1e3 * t_uni / steps, "adaptive_ms_per_step": 1e3 * t_ad / steps,
        "speedup": t_uni / t_ad, "max_displacement_m": max_disp, "max_difference_m": max_diff,
        "relative_difference": max_diff / max_disp if max_disp > 0 else 0.0,
        "uniform_iterations_mean": float(np.mean(its_u)), "adaptive_iterations_mean": float(np.mean(its_a)),
        "refined": refined, "merged": merged, "max_jump_m": max(jumps) if jumps else 0.0,
        "coarsen_tolerance_m": 0.02 * body.cell_size(level), "leaves_per_level": ad.level_histogram(),
    }


def coarse_material_rows(level: int) -> list[dict]:
    v, t = c_shape()
    body = of.Body.from_mesh(v, t, max_level=level, root=([0.0, 0.0, 0.0], 1.0))
    mat = of.Material(young=1e5, poisson=0.3, density=1000.0)

    def tip(l: int, mode: str) -> float:
        s = of.Simulation(body, mat, law="linear", tolerance=1e-10, max_iterations=2000,
                          adaptive=of.AdaptiveParams(min_level=l, fixed_level=l, coarse_material=mode, interval=0))
        s.fix_box([-1, -1, -1], [0.05, 2, 2])
        s.gravity = [0, 0, -9.81]
        s.solve_static()
        return float(s.probe(np.array([[0.88, 0.45, 0.85]]))[0, 2])

    fine = tip(level, "condensation")
    rows = []
    for d in (1, 2, 3):
        l = level - d
        if l < 1:
            continue
        c, f = tip(l, "condensation"), tip(l, "fill")
        rows.append({"fine_level": level, "level": l, "levels_coarser": d, "fine_tip_m": fine,
                     "condensation_tip_m": c, "fill_tip_m": f,
                     "condensation_error": abs(c - fine) / abs(fine), "fill_error": abs(f - fine) / abs(fine)})
    return rows


def add_arguments(parser) -> None:
    parser.add_argument("--level", type=int, default=6, help="liver octree depth Nmax (default 6)")
    parser.add_argument("--steps", type=int, default=200, help="implicit steps of 10 ms (default 200)")
    parser.add_argument("--tolerance", type=float, default=1e-4, help="CG relative residual of every step, both runs (default 1e-4)")
    parser.add_argument("--c-level", type=int, default=6, help="fine level of the C-shaped body (default 6)")
    parser.add_argument("--law", default="corotational", choices=list(of.LAWS), help="constitutive law of both runs (default corotational)")


def main(args) -> int:
    out: dict = {"liver": None, "coarse_material": []}
    surface = liver_surface()
    r = liver_row(surface, args.level, args.steps, args.tolerance, args.quiet, law=args.law)
    r["law"] = args.law
    out["liver"] = r
    print(f"\nLiver, Nmax {r['level']}, {args.law}, {r['steps']} steps of 10 ms, spring pull, CG to {r['tolerance']:g} (uniform vs adaptive)")
    print(f"{'':28}{'uniform':>12}{'adaptive':>12}{'ratio':>9}   target")
    print(f"{'DOFs (mean over the run)':28}{r['uniform_dofs']:>12}{r['adaptive_dofs_mean']:>12.0f}{r['dof_ratio']:>8.2f}x   >= 3x: {'met' if r['dof_ratio'] >= 3 else 'NOT met'}")
    print(f"{'time per step (ms)':28}{r['uniform_ms_per_step']:>12.1f}{r['adaptive_ms_per_step']:>12.1f}{r['speedup']:>8.2f}x   >= 5x: {'met' if r['speedup'] >= 5 else 'NOT met'}")
    print(f"{'CG iterations per step':28}{r['uniform_iterations_mean']:>12.1f}{r['adaptive_iterations_mean']:>12.1f}")
    print(f"max surface difference / max displacement: {100 * r['relative_difference']:.2f} % "
          f"({1e3 * r['max_difference_m']:.3f} mm of {1e3 * r['max_displacement_m']:.2f} mm)   < 3 %: {'met' if r['relative_difference'] < 0.03 else 'NOT met'}")
    print(f"switching: {r['refined']} leaves refined, {r['merged']} groups merged; largest jump {r['max_jump_m']:.2e} m "
          f"(coarsening tolerance {r['coarsen_tolerance_m']:.2e} m): {'within' if r['max_jump_m'] <= r['coarsen_tolerance_m'] * (1 + 1e-9) else 'ABOVE'}")
    print(f"adaptive leaves per level at the end: {r['leaves_per_level']}")
    from octoflex.bench.nrend import line

    n = r["nrend"]
    print(line("side camera, the pulled liver at the end of the run", n))
    print(f"N_Rend within one pixel where visible: {'met' if n['max_visible_error_px'] <= 1.0 and n['missed_visible'] == 0 else 'NOT met'} "
          f"({n['truly_visible']} visible vertices, {n['at_full_level']} evaluated at Nmax)")
    rows = coarse_material_rows(args.c_level)
    out["coarse_material"] = rows
    print(f"\nCoarse material: C-shaped prism under gravity, tip deflection against every leaf at level {args.c_level}")
    print(f"{'level':>6}{'coarser':>9}{'fine (m)':>12}{'condensed':>12}{'error':>8}{'fill ratio':>12}{'error':>8}   target")
    for r in rows:
        tgt = ""
        if r["levels_coarser"] == 2:
            tgt = f"condensation < 10 %: {'met' if r['condensation_error'] < 0.10 else 'NOT met'}"
        print(f"{r['level']:>6}{r['levels_coarser']:>9}{r['fine_tip_m']:>12.4e}{r['condensation_tip_m']:>12.4e}{100 * r['condensation_error']:>7.1f}%"
              f"{r['fill_tip_m']:>12.4e}{100 * r['fill_error']:>7.1f}%   {tgt}")
    if args.json:
        with open(args.json, "w") as f:
            json.dump(out, f, indent=1)
    return 0
