"""Contact: a sphere tool pressing 1 cm into the liver (the SOFA liver scene's surface,
``data/liver-smooth.obj`` in centimetres scaled to metres), Nmax 5, corotational, implicit
Euler dt = 10 ms, multigrid, CG to relative residual 1e-3 per linear solve.

The liver is fixed on the 15 % of its length at the low-x end, under gravity; a sphere of
radius 2 cm starts touching the top of the liver above its centre, moves 1 cm down in 1 mm
steps (one per time step) and is held there. Reported, over the held steps: steps per
second with every step's contact solved to the tolerance, contact (outer) and CG iterations
per step, the deepest penetration, the tool force; the time of a step that also builds the
haptic model (one CG per contact point); the haptic update rate (the compliance
model of the last step, ``HapticModel.force``, called in a loop from Python) and its error
against the next full step's tool force for a 0.5 mm tool move; and the same pressing with
the penalty method (the comparison: penetration and time at the same stiffness).
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np

import octoflex as of
from octoflex import cli_support


def add_arguments(p) -> None:
    p.add_argument("--level", type=int, default=5, help="Nmax (default 5)")
    p.add_argument("--hold", type=cli_support.at_least_one, default=40, help="steps timed with the tool held (default 40)")
    p.add_argument("--radius", type=cli_support.positive, default=0.02, help="tool radius (m, default 0.02)")
    p.add_argument("--liver", help="liver surface (default: OCTOFLEX_LIVER, else the checkout's data/liver-smooth.obj)")


def setup(body: of.Body, method: str, radius: float, haptics: bool) -> tuple[of.Simulation, np.ndarray]:
    mat = of.Material(young=3e4, poisson=0.45, density=1070.0, rayleigh_stiffness=0.01, rayleigh_mass=1.0)
    sim = of.Simulation(body, mat, basis="multigrid", tolerance=1e-3, max_iterations=500, law="corotational")
    v = body.surface_vertices
    lo, hi = v.min(axis=0), v.max(axis=0)
    sim.fix_box(lo - 1, [lo[0] + 0.15 * (hi[0] - lo[0]), hi[1] + 1, hi[2] + 1])
    sim.gravity = [0, 0, -9.81]
    c = 0.5 * (lo + hi)
    near = np.linalg.norm(v[:, :2] - c[:2], axis=1) < 0.1 * (hi[0] - lo[0])
    top = v[near][np.argmax(v[near][:, 2])]
    center = top + [0, 0, radius + 1e-4]
    sim.add_obstacle("tool", "sphere", center=center.tolist(), radius=radius, motion="driven")
    sim.set_contact(method=method, haptics=haptics)
    return sim, center


def press(sim: of.Simulation, center: np.ndarray, hold: int) -> dict:
    pos = center.copy()
    for _ in range(10):
        pos[2] -= 1e-3
        sim.set_obstacle_pose("tool", pos.tolist())
        sim.step(0.01)
    walls, its, cgs, pens = [], [], [], []
    for _ in range(hold):
        sim.set_obstacle_pose("tool", pos.tolist())
        t0 = time.perf_counter()
        info = sim.step(0.01)
        walls.append(time.perf_counter() - t0)
        ci = sim.contact_info()
        its.append(ci["iterations"])
        cgs.append(info["iterations"])
        pens.append(sim.contacts()["tool"]["max_penetration"])
    c = sim.contacts()["tool"]
    return {"steps_per_s": 1 / float(np.mean(walls)), "ms_per_step": 1e3 * float(np.mean(walls)), "contact_iterations": float(np.mean(its)),
            "cg_iterations": float(np.mean(cgs)), "max_penetration": float(max(pens)), "tolerance": sim.contact_info()["tolerance"],
            "points": c["points"], "tool_force": sim.tool_force("tool"), "converged": sim.contact_info()["converged"], "position": pos}


def haptic_rate(sim: of.Simulation, pos: np.ndarray) -> dict:
    sim.set_contact(haptics=True)
    sim.set_obstacle_pose("tool", pos.tolist())
    t0 = time.perf_counter()
    sim.step(0.01)
    with_model = time.perf_counter() - t0
    model = sim.haptic_model("tool")
    target = pos + [0, 0, -5e-4]
    n = 2000
    t0 = time.perf_counter()
    for k in range(n):
        model.force((pos + (k % 10) * (target - pos) / 10).tolist())
    rate = n / (time.perf_counter() - t0)
    predicted = np.array(model.force(target.tolist()))
    sim.set_obstacle_pose("tool", target.tolist())
    sim.step(0.01)
    full = np.array(sim.tool_force("tool"))
    return {"haptic_hz": rate, "model_points": model.points, "step_with_model_ms": 1e3 * with_model, "predicted": predicted.tolist(), "next_step": full.tolist(),
            "relative_error": float(np.linalg.norm(predicted - full) / max(np.linalg.norm(full), 1e-12))}


def main(args) -> int:
    from octoflex.io import read_surface

    from . import liver_path

    path = args.liver
    if path is not None and not Path(path).is_file():
        raise of.InputError(f"--liver {path}: no such file")
    verts, tris = read_surface(path if path is not None else liver_path())
    body = of.Body.from_mesh(np.asarray(verts) * 0.01, tris, max_level=args.level)
    rows = {}
    for method in ("augmented_lagrangian", "penalty"):
        sim, center = setup(body, method, args.radius, haptics=False)
        sim.step(0.01)
        r = press(sim, center, args.hold)
        if method == "augmented_lagrangian":
            r.update(haptic_rate(sim, r["position"]))
        r.pop("position")
        rows[method] = r
        if not args.quiet:
            print(f"  {method}: {r['ms_per_step']:.1f} ms/step")
    al, pen = rows["augmented_lagrangian"], rows["penalty"]
    print(f"Liver Nmax {args.level}, corotational, dt = 10 ms, sphere r = {args.radius * 100:g} cm pressed 1 cm, {args.hold} held steps")
    print(f"{'method':>22}{'steps/s':>9}{'ms/step':>9}{'outer it':>9}{'CG it':>7}{'points':>7}{'max pen (m)':>13}{'|F| (N)':>9}")
    for m, r in rows.items():
        print(f"{m:>22}{r['steps_per_s']:>9.1f}{r['ms_per_step']:>9.1f}{r['contact_iterations']:>9.1f}{r['cg_iterations']:>7.1f}{r['points']:>7}"
              f"{r['max_penetration']:>13.2e}{np.linalg.norm(r['tool_force']):>9.3f}")
    print(f"tolerance {al['tolerance']:.2e} m; a step that also builds the haptic model: {al['step_with_model_ms']:.0f} ms; "
          f"haptic update {al['haptic_hz']:.0f} Hz over {al['model_points']} points; "
          f"its force for a 0.5 mm move against the next full step: {100 * al['relative_error']:.1f} % "
          f"(predicted {np.round(al['predicted'], 4).tolist()} N, step {np.round(al['next_step'], 4).tolist()} N)")
    print(f"penalty: penetration {pen['max_penetration'] / max(al['max_penetration'], 1e-12):.0f}x the augmented Lagrangian's, "
          f"time {pen['ms_per_step'] / al['ms_per_step']:.2f}x")
    if args.json:
        Path(args.json).write_text(json.dumps(rows, indent=1))
    return 0
