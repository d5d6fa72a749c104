"""Reproduction of the paper's Table 1 and Figure 5.

The unit cube beam is the root cell (fill 1 everywhere), fixed on the face x = 0,
E = 1e5 Pa, nu = 0.3, rho = 1000 kg/m^3. Load 1: gravity 9.81 m/s^2 along -z. Load 2: a
corner force (0, 0, -10) N at (1, 1, 1). For every size and basis, plain CG from zero runs
until the relative residual is below 1e-10; the iterate after every iteration is compared
with the direct (Cholesky) solution: relative Euclidean error over all nodal
displacements. For the hierarchical basis the coefficients of the fixed face are dropped,
which is exact because that face is closed under parents. BPX and multigrid are CG
preconditioners on the same nodal system (Galerkin coarse operators of the constrained
matrix); the multigrid's coarsest level is capped at 30 DOFs here.
"""

from __future__ import annotations

import json
import sys
import time

import numpy as np

import octoflex as of

# The paper's Table 1 (iterations "until convergence", criterion not stated).
PAPER = {
    ("gravity", "nodal"): {1: 1, 8: 13, 64: 55, 512: 146},
    ("gravity", "hierarchical"): {1: 1, 8: 11, 64: 27, 512: 47},
    ("corner", "nodal"): {1: 8, 8: 50, 64: 87, 512: 198},
    ("corner", "hierarchical"): {1: 6, 8: 24, 64: 37, 512: 52},
}
# DESIGN.md section 5: our reference code, iterations to 1 % error.
REFERENCE_1PCT = {
    ("gravity", "nodal"): {8: 10, 64: 19, 512: 31, 4096: 54},
    ("gravity", "hierarchical"): {8: 9, 64: 18, 512: 23, 4096: 20},
    ("corner", "nodal"): {8: 17, 64: 35, 512: 62, 4096: 116},
    ("corner", "hierarchical"): {8: 15, 64: 27, 512: 42, 4096: 62},
    ("gravity", "bpx"): {8: 5, 64: 7, 512: 8, 4096: 8},
    ("corner", "bpx"): {8: 10, 64: 10, 512: 12, 4096: 14},
}

BASES = ("nodal", "hierarchical", "bpx", "multigrid")
# Levels from which the reference is an iterative solve to 1e-12 instead of Cholesky.
DIRECT_MAX_LEVEL = 6
LOADS = ("gravity", "corner")


def fractional_below(values, threshold):
    """Where the error history crosses `threshold`, interpolating log(error) linearly
    between iterations (so 3.2 means "a fifth of the way from the 3rd to the 4th"): a
    count that shows growth finer than whole iterations."""
    k = first_below(values, threshold)
    if k is None or k == 0:
        return k
    a, b = np.log(values[k - 1]), np.log(max(values[k], 1e-300))
    return float(k - 1 + (a - np.log(threshold)) / (a - b))


def first_below(values, threshold):
    for k, v in enumerate(values):
        if v < threshold:
            return k
    return None


def beam_simulation(level: int, load: str, basis: str) -> of.Simulation:
    body = of.Body.box_([0, 0, 0], [1, 1, 1], max_level=level, root=([0, 0, 0], 1.0))
    sim = of.Simulation(body, of.Material(young=1e5, poisson=0.3, density=1000.0), basis=basis, law="linear")
    if basis == "multigrid":
        # A coarsest level of at most 30 DOFs (level 1): the iteration counts then show the
        # V-cycle itself, not a direct solve of a fine level small enough to factorize.
        sim.set_multigrid(coarse_max_dofs=30)
    sim.fix_box([-1, -1, -1], [0, 2, 2])
    if load == "gravity":
        sim.gravity = [0, 0, -9.81]
    else:
        sim.add_force([1, 1, 1], [0, 0, -10.0])
    return sim


def run_case(level: int, load: str, basis: str) -> dict:
    sim = beam_simulation(level, load, basis)
    if level < DIRECT_MAX_LEVEL:
        t = sim.solve_static_direct()
    else:
        # 64^3 cells (823 875 DOFs) is beyond a quick sparse Cholesky here: the reference is
        # the multigrid-preconditioned CG solution to a relative residual of 1e-12.
        ref_sim = beam_simulation(level, load, "multigrid")
        ref_sim.tolerance, ref_sim.max_iterations = 1e-12, 500
        t0 = time.perf_counter()
        ref_sim.solve_static()
        t = time.perf_counter() - t0
        sim.set_state(ref_sim.displacement, np.zeros_like(ref_sim.displacement), 0.0)
    ref = sim.displacement
    tip_final = sim.probe(np.array([[1.0, 1.0, 1.0]]))[0, 2]
    sim.reset()
    sim.tolerance = 1e-10
    sim.max_iterations = 20000
    t0 = time.perf_counter()
    errs, tips, info = sim.solve_static_traced(ref, [1.0, 1.0, 1.0])
    wall = time.perf_counter() - t0
    res = np.asarray(info["residual_history"])
    tip10 = tips[min(10, len(tips) - 1), 2]
    return {
        "elements": 8**level,
        "level": level,
        "load": load,
        "basis": basis,
        "dofs": sim.dofs,
        "iters_1pct": first_below(errs, 1e-2),
        "iters_01pct": first_below(errs, 1e-3),
        "iters_01pct_fractional": fractional_below(errs, 1e-3),
        "iters_res_1e-6": first_below(res, 1e-6),
        "tip_after_10_pct": 100.0 * tip10 / tip_final,
        "tip_final": tip_final,
        "iterations_total": info["iterations"],
        "cg_seconds": wall,
        "direct_seconds": t,
        "error_history": [float(e) for e in errs[:400]],
        "tip_history_pct": [float(100.0 * x / tip_final) for x in tips[:400, 2]],
    }


def run(max_level: int = 4, progress=True) -> list[dict]:
    rows = []
    for load in LOADS:
        for level in range(0, max_level + 1):
            for basis in BASES:
                if progress:
                    print(f"  {load:8s} {8**level:6d} elements  {basis:12s}", end="\r", file=sys.stderr, flush=True)
                rows.append(run_case(level, load, basis))
    if progress:
        print(" " * 60, end="\r", file=sys.stderr)
    return rows


def fmt(v):
    return "-" if v is None else str(v)


TARGETS = {"iters_1pct": 10, "iters_01pct": 15, "growth": 1.1}


def targets(rows: list[dict], basis: str = "multigrid") -> str:
    """How far the best preconditioner is from the issue's targets."""
    out = []
    for load in LOADS:
        sel = sorted((r for r in rows if r["load"] == load and r["basis"] == basis), key=lambda r: r["elements"])
        i1 = [r["iters_1pct"] for r in sel]
        i01 = [r["iters_01pct"] for r in sel]
        big = [r for r in sel if r["elements"] >= 64]
        # Mean growth per level (geometric) of the 0.1 % count, from 64 elements on.
        # On the interpolated counts: whole iterations cannot show a growth below 1.33x from 3.
        frac = [r["iters_01pct_fractional"] for r in big]
        growth = (frac[-1] / frac[0]) ** (1 / max(1, len(big) - 1)) if len(big) > 1 else 1.0
        ok = max(i1) <= TARGETS["iters_1pct"] and max(i01) <= TARGETS["iters_01pct"] and growth <= TARGETS["growth"] + 1e-9
        out.append(f"target {load} ({basis}): max iterations to 1 % = {max(i1)} (target <= 10), to 0.1 % = {max(i01)} "
                   f"(target <= 15), mean growth per level of the 0.1 % count from 64 elements = {growth:.3f}x "
                   f"(target <= 1.1x; counts {i01}, interpolated {[round(f, 2) for f in frac]}) -> {'met' if ok else 'NOT met'}")
    return "\n".join(out)


def table(rows: list[dict]) -> str:
    out = []
    sizes = sorted({r["elements"] for r in rows})
    for load in LOADS:
        out.append(f"\n### {'gravity' if load == 'gravity' else 'corner force (0, 0, -10) N at (1, 1, 1)'}\n")
        out.append("| elements | " + " | ".join(str(s) for s in sizes) + " |")
        out.append("|---" * (len(sizes) + 1) + "|")
        for basis in BASES:
            sel = {r["elements"]: r for r in rows if r["load"] == load and r["basis"] == basis}
            out.append(f"| {basis}: iterations to 1 % | " + " | ".join(fmt(sel[s]["iters_1pct"]) for s in sizes) + " |")
            ref = REFERENCE_1PCT.get((load, basis), {})
            out.append(f"| {basis}: reference code, 1 % | " + " | ".join(fmt(ref.get(s)) for s in sizes) + " |")
            out.append(f"| {basis}: iterations to 0.1 % | " + " | ".join(fmt(sel[s]["iters_01pct"]) for s in sizes) + " |")
            out.append(f"| {basis}: iterations to residual 1e-6 | " + " | ".join(fmt(sel[s]["iters_res_1e-6"]) for s in sizes) + " |")
            out.append(f"| {basis}: tip after 10 iterations, % of final | " + " | ".join(f"{sel[s]['tip_after_10_pct']:.1f}" for s in sizes) + " |")
            if (load, basis) in PAPER:
                paper = PAPER[(load, basis)]
                out.append(f"| {basis}: paper's Table 1 | " + " | ".join(fmt(paper.get(s)) for s in sizes) + " |")
    return "\n".join(out)


def plot(rows: list[dict], path: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(11, 4))
    sizes = sorted({r["elements"] for r in rows if r["elements"] >= 8})
    colors = plt.cm.viridis(np.linspace(0, 0.9, len(sizes)))
    for basis, ls in zip(BASES, ["--", "-"]):
        for s, c in zip(sizes, colors):
            r = next(r for r in rows if r["load"] == "corner" and r["basis"] == basis and r["elements"] == s)
            h = r["tip_history_pct"][:80]
            axes[0].plot(range(len(h)), h, ls, color=c, label=f"{basis}, {s} el.")
            e = r["error_history"][:200]
            axes[1].semilogy(range(len(e)), e, ls, color=c, label=f"{basis}, {s} el.")
    axes[0].set(xlabel="CG iterations", ylabel="tip displacement, % of final", title="Figure 5: corner force, tip convergence")
    axes[0].axvline(10, color="gray", lw=0.5)
    axes[1].set(xlabel="CG iterations", ylabel="relative error of nodal displacement", title="error vs converged solution")
    axes[1].axhline(1e-2, color="gray", lw=0.5)
    axes[0].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)


def add_arguments(parser) -> None:
    parser.add_argument("--plot", help="write the Figure 5 plot (PNG) to this file")
    parser.add_argument("--max-level", type=int, default=4, help="largest beam level (4 = 4096 elements, 5 = 32768, 6 = 262144)")


def main(args) -> int:
    rows = run(args.max_level, progress=not args.quiet)
    print("Paper Table 1 / Figure 5 reproduction: unit cube beam, fixed face x = 0, plain CG from zero")
    print(table(rows))
    print()
    print(targets(rows))
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(rows, fh, indent=1)
        print(f"\nwrote {args.json}")
    if args.plot:
        plot(rows, args.plot)
        print(f"wrote {args.plot}")
    return 0
