"""Large deformations: the 45-degree cantilever (linear vs corotational) and implicit steps
per second of the liver with corotational vs linear elasticity.

Cantilever: a 4:1 beam 0.4 x 0.1 x 0.1 m (Nmax 5: 32 x 8 x 8 cells), fixed at x = 0,
E = 1e5 Pa, nu = 0.3, rho = 1000 kg/m^3, under gravity 9.81 m/s^2 along -z. Linear: one
static solve. Corotational: Newton, the gravity applied in 8 increments. Reported: tip
angle (of the last centre-line segment, below the horizontal), change of the centre-line
length and of the volume (sum over cells of fill * integral of det F, 2x2x2 Gauss).

Liver (``data/liver-smooth.obj``, centimetres scaled to metres): the 15 % of its
length at the low-x end fixed, gravity, a 200 N/m spring pulling the high-x tip 5 cm up
and out; E = 3e4 Pa, nu = 0.45, rho = 1070, Rayleigh 0.01 s / 1 /s, dt = 10 ms. Both laws
solve every step to the same relative CG residual (equal accuracy), multigrid basis; for
corotational both ways of following the changing tangent are timed ("corotated", the
default, and "rebuild", the hierarchy rebuilt from the rotated tangent every step).
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np

import octoflex as of


def add_arguments(p) -> None:
    p.add_argument("--plot", help="write the cantilever picture (PNG) here")
    p.add_argument("--levels", type=int, nargs="+", default=[5], help="liver Nmax values (default 5)")
    p.add_argument("--steps", type=int, default=60, help="liver steps per run (default 60)")
    p.add_argument("--tolerance", type=float, default=1e-3, help="per-step relative CG residual (default 1e-3)")
    p.add_argument("--liver", help="liver surface (default: OCTOFLEX_LIVER, else the checkout's data/liver-smooth.obj)")
    p.add_argument("--skip-cantilever", action="store_true")
    p.add_argument("--skip-liver", action="store_true")


# ---------------------------------------------------------------- cantilever


def gauss_gradients(h: float) -> np.ndarray:
    """(8 points, 8 nodes, 3) physical shape gradients of the cube of side h."""
    g = 1.0 / np.sqrt(3.0)
    out = np.zeros((8, 8, 3))
    pts = [(r, s, t) for t in (-g, g) for s in (-g, g) for r in (-g, g)]
    for q, p in enumerate(pts):
        for a in range(8):
            xi = np.array([2 * (a & 1) - 1, 2 * ((a >> 1) & 1) - 1, 2 * ((a >> 2) & 1) - 1], float)
            f = 1 + xi * np.array(p)
            out[q, a] = xi * np.array([f[1] * f[2], f[0] * f[2], f[0] * f[1]]) / 8 * 2 / h
    return out


def deformed_volume(body: of.Body, u: np.ndarray) -> float:
    level = body.max_level
    h = body.cell_size(level)
    cells = body.cell_nodes()
    fill = body.fill(level)
    grads = gauss_gradients(h)
    uc = u[cells]  # (cells, 8, 3)
    vol = 0.0
    for q in range(8):
        f = np.eye(3)[None] + np.einsum("cai,aj->cij", uc, grads[q])
        vol += float(np.sum(fill * np.linalg.det(f))) * h**3 / 8
    return vol


def cantilever(plot: str | None, quiet: bool) -> dict:
    length, a, level = 0.4, 0.1, 5
    body = of.Body.box_([0, 0, 0], [length, a, a], max_level=level, root=([0, 0, 0], length))
    x = body.node_positions()
    line = np.where((np.abs(x[:, 1] - a / 2) < 1e-9) & (np.abs(x[:, 2] - a / 2) < 1e-9))[0]
    line = line[np.argsort(x[line, 0])]
    v0 = deformed_volume(body, np.zeros_like(x))
    out = {}
    shapes = {}
    for law in ("linear", "corotational"):
        sim = of.Simulation(body, of.Material(young=1e5, poisson=0.3, density=1000.0), basis="multigrid", tolerance=1e-6, max_iterations=500, law=law)
        sim.fix_box([-1, -1, -1], [0, 1, 1])
        sim.set_newton(tolerance=1e-4, max_iterations=200)
        t0 = time.perf_counter()
        steps = 1 if law == "linear" else 8
        newton = 0
        for k in range(1, steps + 1):
            sim.gravity = [0, 0, -9.81 * k / steps]
            newton += sim.solve_static()["newton_iterations"]
        wall = time.perf_counter() - t0
        u = sim.displacement
        p = x + u
        seg = np.diff(p[line], axis=0)
        dl = float(np.sum(np.linalg.norm(seg, axis=1)) / length - 1)
        dv = deformed_volume(body, u) / v0 - 1
        tip = seg[-1]
        angle = float(np.degrees(np.arctan2(-tip[2], tip[0])))
        out[law] = {"tip_angle_deg": angle, "length_change": dl, "volume_change": dv, "newton_iterations": newton, "wall_time": wall}
        shapes[law] = p
        if not quiet:
            print(f"  {law}: solved in {wall:.1f} s")
    print("Cantilever 4:1 (0.4 x 0.1 x 0.1 m, E = 1e5 Pa, gravity 9.81), Nmax 5")
    print(f"{'law':<14}{'tip angle':>11}{'length':>10}{'volume':>10}{'Newton':>8}")
    for law, r in out.items():
        print(f"{law:<14}{r['tip_angle_deg']:>10.1f}°{100 * r['length_change']:>+9.2f}%{100 * r['volume_change']:>+9.2f}%{r['newton_iterations']:>8}")
    if plot:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        fig, ax = plt.subplots(figsize=(7, 5.2))
        cells = body.cell_nodes()
        mid = np.where(np.abs(x[:, 1] - a / 2) < 1e-9)[0]
        mask = np.zeros(len(x), bool)
        mask[mid] = True
        # Draw the mid-plane (y = a/2) grid lines of the deformed beams.
        face = [c for c in cells if mask[c[2]] and mask[c[3]] and mask[c[6]] and mask[c[7]]]
        style = {"rest": ("0.75", x), "linear": ("tab:red", shapes["linear"]), "corotational": ("tab:blue", shapes["corotational"])}
        for name, (color, pos) in style.items():
            for c in face:
                nodes = [c[2], c[3], c[6], c[7]]
                for i, j in {(0, 1), (0, 2), (1, 3), (2, 3)}:
                    ax.plot(pos[[nodes[i], nodes[j]], 0], pos[[nodes[i], nodes[j]], 2], color=color, lw=0.5)
            label = name if name == "rest" else f"{name}: tip {out[name]['tip_angle_deg']:.0f}°, length {100 * out[name]['length_change']:+.1f} %, volume {100 * out[name]['volume_change']:+.1f} %"
            ax.plot([], [], color=color, label=label)
        ax.set_aspect("equal")
        ax.set_xlabel("x (m)")
        ax.set_ylabel("z (m)")
        ax.set_title("Soft 4:1 cantilever under gravity (mid-plane, Nmax 5)")
        ax.legend(loc="upper center", bbox_to_anchor=(0.5, -0.14), fontsize=8)
        fig.tight_layout()
        fig.savefig(plot, dpi=130)
        plt.close(fig)
        print(f"wrote {plot}")
    return out


# ---------------------------------------------------------------- liver


def liver_simulation(body: of.Body, law: str, tolerance: float, mode: str = "corotated") -> of.Simulation:
    mat = of.Material(young=3e4, poisson=0.45, density=1070.0, rayleigh_stiffness=0.01, rayleigh_mass=1.0)
    sim = of.Simulation(body, mat, basis="multigrid", tolerance=tolerance, max_iterations=500, law=law)
    sim.tangent_preconditioner = mode
    v = body.surface_vertices
    lo, hi = v.min(axis=0), v.max(axis=0)
    sim.fix_box(lo - 1, [lo[0] + 0.15 * (hi[0] - lo[0]), hi[1] + 1, hi[2] + 1])
    sim.gravity = [0, 0, -9.81]
    far = int(np.argmax(v[:, 0]))
    sim.add_surface_spring(far, (v[far] + [0.05, 0, 0.05]).tolist(), 200.0)
    return sim


def liver(levels, steps: int, tolerance: float, path: str | None, quiet: bool) -> list[dict]:
    from octoflex.io import read_surface

    from . import liver_path

    if path is not None and not Path(path).is_file():
        raise of.InputError(f"--liver {path}: no such file")
    verts, tris = read_surface(path if path is not None else liver_path())
    verts = np.asarray(verts) * 0.01
    rows = []
    for level in levels:
        body = of.Body.from_mesh(verts, tris, max_level=level)
        base = None
        for law, mode in (("linear", "corotated"), ("corotational", "corotated"), ("corotational", "rebuild")):
            sim = liver_simulation(body, law, tolerance, mode)
            sim.step(0.01)  # warm-up (builds the preconditioner)
            its, setup = [], 0.0
            t0 = time.perf_counter()
            for _ in range(steps):
                info = sim.step(0.01)
                its.append(info["iterations"])
                setup += info["preconditioner_setup"]
            wall = (time.perf_counter() - t0) / steps
            if base is None:
                base = wall
            rows.append({"level": level, "cells": int(body.fill(level).size), "dofs": sim.dofs, "law": law, "preconditioner": mode,
                         "ms_per_step": 1e3 * wall, "steps_per_s": 1 / wall, "cg_iterations": float(np.mean(its)),
                         "setup_ms_per_step": 1e3 * setup / steps, "ratio_to_linear": wall / base})
            if not quiet:
                print(f"  Nmax {level} {law}/{mode}: {1e3 * wall:.2f} ms/step")
    print(f"Liver, implicit Euler dt = 10 ms, multigrid, every step to relative residual {tolerance:g} ({steps} steps)")
    print(f"{'Nmax':>4}{'cells':>8}{'law':>14}{'MG':>9}{'ms/step':>9}{'steps/s':>9}{'CG it':>7}{'setup ms':>9}{'x linear':>9}")
    for r in rows:
        print(f"{r['level']:>4}{r['cells']:>8}{r['law']:>14}{r['preconditioner']:>9}{r['ms_per_step']:>9.2f}{r['steps_per_s']:>9.1f}{r['cg_iterations']:>7.1f}{r['setup_ms_per_step']:>9.2f}{r['ratio_to_linear']:>9.2f}")
    return rows


def main(args) -> int:
    if not args.skip_liver and args.liver is not None and not Path(args.liver).is_file():
        raise of.InputError(f"--liver {args.liver!r} does not exist: check the path, or leave --liver out for data/liver-smooth.obj")
    result = {}
    if not args.skip_cantilever:
        result["cantilever"] = cantilever(args.plot, args.quiet)
    if not args.skip_liver:
        result["liver"] = liver(args.levels, args.steps, args.tolerance, args.liver, args.quiet)
    if args.json:
        Path(args.json).write_text(json.dumps(result, indent=2))
    return 0
