"""Kernel benchmark: operator application against this machine's limits, in one run.

The limits are measured first, in the same process and on the same threads: a
STREAM-style triad ``a = b + s c`` (bytes/s, 24 bytes per element) and a dense f64
matrix product (faer, ``2 n^3`` flops). Every kernel then gets two model times,
``bytes / triad_bandwidth`` and ``flops / matmul_rate``; the larger one is the bound
that binds, and the fraction printed is ``bound / measured`` (1.0 = at the limit).
The timings and the sizes they depend on come from ``octoflex._core.kernel_benchmark``;
the byte and flop model is :func:`kernel_model` (every array read once, vectors read and
written once, ideal caches).

Bodies: the cube beam at 16^3, 32^3 and 64^3 cells and the liver at Nmax 5 and 6 (when
``data/liver-smooth.obj``; ``--liver-levels`` with no value leaves them out). A second table lists the bytes per
active fine cell of every data structure (the multigrid and BPX rows: their level
operators, single-precision copies, smoothers and work vectors, without the coarsest
level's Cholesky factor).
"""

from __future__ import annotations

import json
import sys

import octoflex as of
from octoflex import _core

KERNELS = ("bsr_k", "bsr_k_plus_m", "matrix_free_k", "matrix_free_k_plus_m")
TARGET_FRACTION = 0.5


def kernel_model(r: dict) -> dict:
    """Bytes and flops of one application of each kernel, from the sizes in a
    ``_core.kernel_benchmark`` report ``r``: ``{kernel: {"bytes": ..., "flops": ...}}``.

    With ``n`` nodes, ``nnzb`` non-zero 3x3 blocks and ``p = 4 row_ptr_len + 4 nnzb``
    bytes of block-CSR pattern: BSR ``K`` reads ``72 nnzb`` bytes of values ``+ p`` ``+ 24 n``
    (x) ``+ 24 n`` (y) and makes ``18 nnzb`` flops; BSR ``a K + b M`` reads ``144 nnzb`` of
    values and makes ``36 nnzb + 12 n`` flops. Matrix-free (``K`` and ``a K + b M`` alike):
    the operator's bytes (``40`` per cell: 8 u32 DOF offsets and one f64 weight, ``16`` per
    slab, ``8`` per cleared run; the two shared 24x24 matrices excluded, they stay in cache)
    ``+ 24 n`` (x) ``+ 48 n`` (y cleared, then read and written), and ``2·24·24 + 48`` flops
    per cell (the 24x24 product, the gather scaling and the scatter adds).
    """
    n, nnzb = r["nodes"], r["nnz_blocks"]
    vec = 24.0 * n
    pattern = 4.0 * r["row_ptr_len"] + 4.0 * nnzb
    mf_bytes = float(r["matrix_free_bytes"] - 2 * 24 * 24 * 8) + 3.0 * vec
    return {
        "bsr_k": {"bytes": 72.0 * nnzb + pattern + 2.0 * vec, "flops": 18.0 * nnzb},
        "bsr_k_plus_m": {"bytes": 144.0 * nnzb + pattern + 2.0 * vec, "flops": 36.0 * nnzb + 12.0 * n},
        "matrix_free_k": {"bytes": mf_bytes, "flops": r["matrix_free_flops"]},
        "matrix_free_k_plus_m": {"bytes": mf_bytes, "flops": r["matrix_free_flops"]},
    }


def bodies(beam_levels, liver_levels):
    for level in beam_levels:
        yield f"cube {2**level}^3", of.Body.box_([0, 0, 0], [1, 1, 1], max_level=level, root=([0, 0, 0], 1.0))
    from .realtime import liver_surface

    surface = liver_surface() if liver_levels else None
    for level in liver_levels:
        yield f"liver Nmax {level}", of.Body.from_mesh(*surface, max_level=level)


def add_arguments(parser) -> None:
    parser.add_argument("--beam-levels", type=int, nargs="*", default=[4, 5, 6], help="cube depths (default 4 5 6)")
    parser.add_argument("--liver-levels", type=int, nargs="*", default=[5, 6], help="liver depths (default 5 6)")
    parser.add_argument("--repeats", type=int, default=20, help="timed repetitions per kernel (best is reported)")
    parser.add_argument("--triad-mib", type=float, default=64.0, help="MiB per triad array (default 64)")


def main(args) -> int:
    quiet = getattr(args, "quiet", False)
    limits = _core.machine_limits(triad_mib=args.triad_mib, matmul_n=1024, repeats=max(3, args.repeats // 2))
    bw, fl = limits["triad_bytes_per_second"], limits["matmul_flops_per_second"]
    material = of.Material(young=1e5, poisson=0.3, density=1000.0)
    rows = []
    for name, body in bodies(args.beam_levels, args.liver_levels):
        if not quiet:
            print(f"  {name}", file=sys.stderr, flush=True)
        r = _core.kernel_benchmark(body, material, repeats=args.repeats)
        r["name"] = name
        for k, model in kernel_model(r).items():
            r["kernels"][k].update(model)
        r["bytes_per_cell"] = {name: b / r["cells"] for name, b in r["bytes"].items()}
        # The multilevel preconditioners' data (built for a static solve fixed on x = min).
        for basis in ("multigrid", "bpx"):
            sim = of.Simulation(body, material, basis=basis, tolerance=0.0, max_iterations=1, law="linear")
            pos = body.node_positions()
            lo, hi = pos.min(0), pos.max(0)
            sim.fix_box(lo - 1.0, [lo[0] + 0.1 * (hi[0] - lo[0]), 1e9, 1e9])
            sim.gravity = [0.0, 0.0, -9.81]
            sim.solve_static()
            b = sim.preconditioner_bytes()
            r["bytes"][f"{basis}_levels"] = b
            r["bytes_per_cell"][f"{basis}_levels"] = b / r["cells"]
        rows.append(r)
    print(f"Machine, measured in this run on {limits['threads']} threads: triad {bw / 1e9:.1f} GB/s, "
          f"dense f64 product {fl / 1e9:.1f} GFLOP/s (n = {limits['matmul_n']}); "
          f"matrix-free kernel: {limits['matrix_free_kernel']}")
    print()
    print("| body | cells | DOFs | kernel | time ms | GB/s (model) | GFLOP/s (model) | bound | fraction of bound |")
    print("|---|---|---|---|---|---|---|---|---|")
    summary = []
    for r in rows:
        for k in KERNELS:
            t = r["kernels"][k]
            s = t["seconds"]
            tb, tf = t["bytes"] / bw, t["flops"] / fl
            bound = "bandwidth" if tb >= tf else "FLOPs"
            frac = max(tb, tf) / s
            summary.append({"body": r["name"], "kernel": k, "fraction": frac, "bound": bound})
            print(f"| {r['name']} | {r['cells']} | {r['dofs']} | {k} | {s * 1e3:.3f} | {t['bytes'] / s / 1e9:.1f} | "
                  f"{t['flops'] / s / 1e9:.1f} | {bound} | {frac:.2f} |")
    print()
    for r in rows:
        mf, bsr = r["kernels"]["matrix_free_k_plus_m"]["seconds"], r["kernels"]["bsr_k_plus_m"]["seconds"]
        print(f"{r['name']}: matrix-free K+M is {bsr / mf:.1f}x faster than block-sparse K+M; "
              f"agreement {r['relative_difference_k_plus_m']:.1e}; {'+'.join(map(str, r['matrix_free_slabs']))} slabs, tile 2^{r['matrix_free_tile_log2']}; "
              f"assembly {r['assemble_seconds'] * 1e3:.0f} ms vs matrix-free set-up {r['matrix_free_setup_seconds'] * 1e3:.1f} ms")
    mf_rows = [s for s in summary if s["kernel"].startswith("matrix_free")]
    if mf_rows:
        worst = min(mf_rows, key=lambda s: s["fraction"])
        print(f"\ntarget: operator application at >= {TARGET_FRACTION:.0%} of the binding limit -> matrix-free worst "
              f"{worst['fraction']:.0%} ({worst['body']}, {worst['kernel']}, {worst['bound']}-bound): "
              f"{'met' if worst['fraction'] >= TARGET_FRACTION else 'NOT met'}")
    print()
    names = list(rows[0]["bytes_per_cell"]) if rows else []
    print("Bytes per active fine cell")
    print()
    print("| structure | " + " | ".join(r["name"] for r in rows) + " |")
    print("|---|" + "---|" * len(rows))
    for n in names:
        print(f"| {n} | " + " | ".join(f"{r['bytes_per_cell'][n]:.1f}" for r in rows) + " |")
    print("| total | " + " | ".join(f"{sum(r['bytes_per_cell'].values()):.0f}" for r in rows) + " |")
    if args.json:
        with open(args.json, "w") as fh:
            json.dump({"limits": limits, "bodies": rows, "summary": summary}, fh, indent=1)
        print(f"\nwrote {args.json}")
    return 0
