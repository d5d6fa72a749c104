"""The static cantilever against peer codes (issue 3, ``peers``).

Problem: the box [0, Lx] x [0, 1] x [0, 1] (Lx = 1: cube, Lx = 4: 4:1 beam) with n trilinear
hexahedra per unit length, fixed on the face x = 0, E = 1e5 Pa, nu in {0.3, 0.45},
rho = 1000 kg/m^3, gravity 9.81 m/s^2 along -z. Every method discretises it identically
(trilinear hexahedra, 2x2x2 Gauss), so all nodal solutions agree to round-off.

Methods, each timed as a whole process (mesh / body construction + assembly +
preconditioner set-up + solve; imports and warp's one-off kernel compilation excluded):

* ``octoflex`` (multigrid-preconditioned CG; optional rows for the other bases),
* ``skfem+spsolve``: scikit-fem assembly, scipy's direct solver (SuperLU),
* ``skfem+pyamg``: scikit-fem assembly, pyamg smoothed aggregation (node blocks of 3,
  the 6 rigid-body modes as near-null space) as the preconditioner of scipy's CG,
* ``warp+pyamg``: NVIDIA warp.fem assembly on the CPU (float64), then the same pyamg CG
  (warp's own CG has only a diagonal preconditioner), where warp installs.

Reference per case: the ``skfem+spsolve`` solution; above ``--skip-direct-above`` DOFs,
where the direct solve is skipped, CG with the pyamg hierarchy to a relative residual of
1e-12 (checked against octoflex's own tight solve). Error = ||u - u_ref|| / ||u_ref|| over
all nodal displacements.

Stopping rule, the same for every iterative method: the loosest relative residual
tolerance of the ladder 1e-2, 10^-2.5, ..., 1e-13 whose stopping iterate has an error
<= 1e-6. It is found from an untimed traced run (the error of every iterate), then the
timed run uses it and its achieved error is what the table reports.
"""

from __future__ import annotations

import gc
import json
import platform
import sys
import time

import numpy as np

import octoflex as of

E = 1e5
RHO = 1000.0
G = 9.81
TARGET_ERROR = 1e-6
TARGET_SPEEDUP = 10.0
LADDER = [10.0 ** (-k / 2) for k in range(4, 27)]  # 1e-2 ... 1e-13
# Traced (untimed) runs go to 1e-10 first, and only where that is not enough to 1e-13.
TRACE_TOLERANCES = (1e-10, LADDER[-1])
SHAPES = {"cube": 1, "beam": 4}
PEERS = ("skfem+spsolve", "skfem+pyamg", "warp+pyamg")


_T0 = time.perf_counter()


def log(msg: str, quiet: bool) -> None:
    if not quiet:
        print(f"{time.perf_counter() - _T0:7.1f} s  {msg}", file=sys.stderr, flush=True)


def lame(nu: float) -> tuple[float, float]:
    return E * nu / ((1 + nu) * (1 - 2 * nu)), E / (2 * (1 + nu))


def pick_tolerance(residuals, errors):
    """The loosest ladder tolerance whose stopping iterate (first k with residual[k] < tol)
    has error <= TARGET_ERROR; None when none has."""
    residuals, errors = np.asarray(residuals), np.asarray(errors)
    m = min(len(residuals), len(errors))
    for tol in LADDER:
        below = np.nonzero(residuals[:m] < tol)[0]
        if len(below) and errors[below[0]] <= TARGET_ERROR:
            return tol
    return None


def lattice_keys(points: np.ndarray, n: int) -> np.ndarray:
    """Integer key of each node of the lattice of spacing 1/n (x fastest is irrelevant)."""
    ijk = np.rint(np.asarray(points) * n).astype(np.int64)
    return (ijk[:, 0] * 100003 + ijk[:, 1]) * 100003 + ijk[:, 2]


def permutation_to(keys_from: np.ndarray, keys_to: np.ndarray) -> np.ndarray:
    """p with keys_from[p] == keys_to."""
    order = np.argsort(keys_from)
    pos = np.searchsorted(keys_from, keys_to, sorter=order)
    p = order[pos]
    if not np.array_equal(keys_from[p], keys_to):
        raise RuntimeError("node sets differ")
    return p


def rel_error(u, ref) -> float:
    return float(np.linalg.norm(np.asarray(u) - ref) / np.linalg.norm(ref))


# ---------------------------------------------------------------- octoflex

def octoflex_sim(Lx: int, n: int, nu: float, basis: str):
    L = int(round(np.log2(Lx * n)))
    if 2**L != Lx * n:
        raise ValueError(f"n * Lx = {n * Lx} must be a power of two")
    body = of.Body.box_([0, 0, 0], [Lx, 1, 1], max_level=L, root=([0, 0, 0], float(Lx)))
    sim = of.Simulation(body, of.Material(young=E, poisson=nu, density=RHO), basis=basis, law="linear")
    fixed = sim.fix_box([-1, -1, -1], [0, 2, 2])
    if fixed != (n + 1) ** 2:
        raise RuntimeError(f"fix_box fixed {fixed} nodes, expected {(n + 1) ** 2}")
    sim.gravity = [0, 0, -G]
    return body, sim


def run_octoflex(Lx, n, nu, basis, ref_of, max_iterations=5000):
    """ref_of: reference in octoflex node order (n_nodes, 3)."""
    tol = None
    for trace_tol in TRACE_TOLERANCES:
        body, sim = octoflex_sim(Lx, n, nu, basis)
        sim.tolerance = trace_tol
        sim.max_iterations = max_iterations
        errs, _, tinfo = sim.solve_static_traced(ref_of, [float(Lx), 1.0, 1.0])
        tol = pick_tolerance(tinfo.get("residual_history", []), errs)
        del sim, body
        if tol is not None:
            break
    gc.collect()
    if tol is None:
        return {"status": "no tolerance of the ladder reaches 1e-6", "error": float(np.min(errs))}
    t0 = time.perf_counter()
    body, sim = octoflex_sim(Lx, n, nu, basis)
    t1 = time.perf_counter()
    sim.tolerance = tol
    sim.max_iterations = max_iterations
    info = sim.solve_static()
    t2 = time.perf_counter()
    u = sim.displacement
    return {
        "status": "ok", "seconds": t2 - t0, "build_seconds": t1 - t0,
        "setup_seconds": float(info.get("preconditioner_setup", 0.0)),
        "solve_seconds": t2 - t1, "iterations": int(info["iterations"]), "tolerance": tol,
        "residual": float(info["residual"]), "error": rel_error(u, ref_of), "_u": u,
    }


# ---------------------------------------------------------------- scikit-fem

def skfem_system(Lx, n, nu):
    """Mesh, basis, K, f assembled by scikit-fem; condensed system. Times the pieces."""
    from skfem import Basis, ElementHex1, ElementVector, LinearForm, MeshHex, asm
    from skfem.models.elasticity import linear_elasticity

    t0 = time.perf_counter()
    m = MeshHex.init_tensor(np.linspace(0, Lx, Lx * n + 1), np.linspace(0, 1, n + 1), np.linspace(0, 1, n + 1))
    basis = Basis(m, ElementVector(ElementHex1()), intorder=3)  # 2x2x2 Gauss points, as octoflex
    t1 = time.perf_counter()
    K = asm(linear_elasticity(*lame(nu)), basis)

    @LinearForm
    def gravity(v, w):
        return -RHO * G * v[2]

    f = asm(gravity, basis)
    t2 = time.perf_counter()
    D = basis.get_dofs(lambda x: np.isclose(x[0], 0.0)).all()
    free = np.setdiff1d(np.arange(K.shape[0]), D)
    A = K[free][:, free].tocsr()
    b = f[free]
    t3 = time.perf_counter()
    return {
        "points": m.p.T, "nodal_dofs": basis.nodal_dofs, "ndofs": K.shape[0], "free": free, "A": A, "b": b,
        "mesh_seconds": t1 - t0, "assembly_seconds": t2 - t1, "condense_seconds": t3 - t2, "seconds": t3 - t0,
    }


def expand(free, x, ndofs, nodal_dofs) -> np.ndarray:
    u = np.zeros(ndofs)
    u[free] = x
    return u[nodal_dofs].T  # (n_nodes, 3)


def rigid_body_modes(points_free_nodes: np.ndarray) -> np.ndarray:
    """The 6 rigid-body modes at the given nodes, interleaved (x, y, z per node)."""
    x, y, z = points_free_nodes.T
    k = len(x)
    B = np.zeros((3 * k, 6))
    for c in range(3):
        B[c::3, c] = 1.0
    B[1::3, 3], B[2::3, 3] = -z, y
    B[0::3, 4], B[2::3, 4] = z, -x
    B[0::3, 5], B[1::3, 5] = -y, x
    return B


def pyamg_setup(A, points_free_nodes):
    import pyamg
    import scipy.sparse as sps

    t0 = time.perf_counter()
    Ab = sps.bsr_matrix(A, blocksize=(3, 3))
    ml = pyamg.smoothed_aggregation_solver(Ab, B=rigid_body_modes(points_free_nodes), max_coarse=500, coarse_solver="splu")
    M = ml.aspreconditioner(cycle="V")
    # pyamg builds its coarsest-level solver (a pseudo-inverse) at the first application:
    # one application here puts that cost into the set-up column.
    M @ np.ones(A.shape[0])
    return ml, M, time.perf_counter() - t0


def cg(A, b, M, rtol, maxiter=5000, trace=None):
    """scipy CG from zero; trace(x) is called on every iterate (untimed runs only).
    Returns (x, iterations)."""
    from scipy.sparse.linalg import cg as scipy_cg

    it = [0]

    def cb(x):
        it[0] += 1
        if trace is not None:
            trace(x)

    x, status = scipy_cg(A, b, rtol=rtol, atol=0.0, maxiter=maxiter, M=M, callback=cb)
    return x, it[0]


def traced_tolerance(A, b, M, to_nodes, ref_of):
    """Error and relative residual of every CG iterate (untimed); the ladder tolerance."""
    bn = np.linalg.norm(b)
    best = 1.0
    for trace_tol in TRACE_TOLERANCES:
        res, errs = [1.0], [1.0]

        def trace(x):
            res.append(float(np.linalg.norm(b - A @ x) / bn))
            errs.append(rel_error(to_nodes(x), ref_of))

        cg(A, b, M, trace_tol, trace=trace)
        tol = pick_tolerance(res, errs)
        best = min(best, min(errs))
        if tol is not None:
            return tol, best
    return None, best


def run_pyamg_cg(A, b, M, tol, to_nodes, ref_of):
    t0 = time.perf_counter()
    x, its = cg(A, b, M, tol)
    t = time.perf_counter() - t0
    return x, its, t, rel_error(to_nodes(x), ref_of)


# ---------------------------------------------------------------- warp.fem

_WARP = {}


def warp_available() -> str | None:
    """None when warp.fem runs on the CPU here, else the reason."""
    if "reason" in _WARP:
        return _WARP["reason"]
    try:
        import warp as wp

        wp.config.quiet = True
        t0 = time.perf_counter()
        wp.init()
        import warp.fem  # noqa: F401

        _WARP["init_seconds"] = time.perf_counter() - t0
        _WARP["version"] = wp.config.version
        _WARP["reason"] = None
    except Exception as e:  # not installed, or no CPU backend
        _WARP["reason"] = f"warp not usable: {type(e).__name__}: {e}"
    return _WARP["reason"]


def _warp_forms():
    if "forms" in _WARP:
        return _WARP["forms"]
    import warp as wp
    import warp.fem as fem

    # warp resolves the integrands' annotations in this module's globals.
    globals()["wp"], globals()["fem"] = wp, fem

    @fem.integrand
    def elasticity_form(s: fem.Sample, u: fem.Field, v: fem.Field, lam: wp.float64, mu: wp.float64):
        eu = fem.D(u, s)
        ev = fem.D(v, s)
        return wp.float64(2.0) * mu * wp.ddot(eu, ev) + lam * wp.trace(eu) * wp.trace(ev)

    @fem.integrand
    def body_force_form(s: fem.Sample, v: fem.Field, f: wp.vec3d):
        return wp.dot(f, v(s))

    _WARP["forms"] = (elasticity_form, body_force_form)
    return _WARP["forms"]


def warp_system(Lx, n, nu):
    """warp.fem assembly on a float64 Grid3D with trilinear vector elements and the 2x2x2
    Gauss rule; conversion to scipy and condensation of the x = 0 nodes."""
    import scipy.sparse as sps
    import warp as wp
    import warp.fem as fem

    elasticity_form, body_force_form = _warp_forms()
    t0 = time.perf_counter()
    geo = fem.Grid3D(res=wp.vec3i(Lx * n, n, n), bounds_lo=wp.vec3d(0.0, 0.0, 0.0),
                     bounds_hi=wp.vec3d(float(Lx), 1.0, 1.0), scalar_type=wp.float64)
    space = fem.make_polynomial_space(geo, degree=1, dtype=wp.vec3d)
    domain = fem.Cells(geometry=geo)
    quad = fem.RegularQuadrature(domain, order=2, family=fem.Polynomial.GAUSS_LEGENDRE)  # 2 points per axis
    u = fem.make_trial(space=space, domain=domain)
    v = fem.make_test(space=space, domain=domain)
    lam, mu = lame(nu)
    K = fem.integrate(elasticity_form, fields={"u": u, "v": v}, values={"lam": lam, "mu": mu},
                      quadrature=quad, output_dtype=wp.float64)
    f = fem.integrate(body_force_form, fields={"v": v}, values={"f": wp.vec3d(0.0, 0.0, -RHO * G)},
                      quadrature=quad, output_dtype=wp.float64)
    t1 = time.perf_counter()
    nb = K.nrow
    offs = K.offsets.numpy()[: nb + 1]
    nnz = int(offs[-1])
    S = sps.bsr_matrix((K.values.numpy()[:nnz], K.columns.numpy()[:nnz], offs), shape=(3 * nb, 3 * nb)).tocsr()
    fv = f.numpy().reshape(-1)
    pos = space.node_positions().numpy()
    free_nodes = np.nonzero(pos[:, 0] > 0.5 / n)[0]
    free = (3 * free_nodes[:, None] + np.arange(3)).reshape(-1)
    A = S[free][:, free].tocsr()
    b = fv[free]
    t2 = time.perf_counter()
    return {"points": pos, "free": free, "free_nodes": free_nodes, "A": A, "b": b, "ndofs": 3 * nb,
            "assembly_seconds": t1 - t0, "convert_seconds": t2 - t1, "seconds": t2 - t0}


def warp_warmup() -> float:
    """Compiles (or loads from warp's kernel cache) every kernel on a tiny grid."""
    if "jit_seconds" not in _WARP:
        t0 = time.perf_counter()
        warp_system(1, 2, 0.3)
        _WARP["jit_seconds"] = time.perf_counter() - t0
    return _WARP["jit_seconds"]


# ---------------------------------------------------------------- one case

def run_case(shape: str, n: int, nu: float, opts) -> dict:
    Lx = SHAPES[shape]
    q = opts.quiet
    case = {"shape": shape, "Lx": Lx, "n": n, "poisson": nu, "elements": Lx * n**3, "methods": {}}
    meth = case["methods"]
    import scipy.sparse.linalg as spla

    # octoflex node order is the common order of every solution.
    body, _ = octoflex_sim(Lx, n, nu, "multigrid")
    of_pos = body.node_positions()
    of_keys = lattice_keys(of_pos, n)
    del body, _

    log(f"[{shape} n={n} nu={nu}] scikit-fem assembly", q)
    sk = skfem_system(Lx, n, nu)
    case["dofs"] = int(len(sk["free"]))
    case["nodes"] = int(len(of_pos))
    case["skfem_assembly_seconds"] = sk["assembly_seconds"]
    p_sk = permutation_to(lattice_keys(sk["points"], n), of_keys)  # skfem node of each octoflex node
    free_nodes_sk = sk["free"][2::3] // 3
    pts_free_sk = sk["points"][free_nodes_sk]

    def sk_to_of(x):
        return expand(sk["free"], x, sk["ndofs"], sk["nodal_dofs"])[p_sk]

    ref = None
    if case["dofs"] <= opts.skip_direct_above:
        log(f"[{shape} n={n} nu={nu}] scipy spsolve", q)
        t0 = time.perf_counter()
        x = spla.spsolve(sk["A"].tocsc(), sk["b"], permc_spec="MMD_AT_PLUS_A")  # symmetric ordering
        t = time.perf_counter() - t0
        ref = sk_to_of(x)
        case["reference"] = "skfem+spsolve (SuperLU)"
        meth["skfem+spsolve"] = {"status": "ok", "seconds": sk["seconds"] + t, "build_seconds": sk["seconds"],
                                 "setup_seconds": 0.0, "solve_seconds": t, "iterations": None, "tolerance": None,
                                 "error": 0.0, "is_reference": True}
    else:
        meth["skfem+spsolve"] = {"status": f"skipped ({case['dofs']} DOFs > --skip-direct-above {opts.skip_direct_above})"}

    try:
        import pyamg  # noqa: F401
        have_pyamg = True
    except ImportError:
        have_pyamg = False

    ml = M = None
    if have_pyamg:
        log(f"[{shape} n={n} nu={nu}] pyamg set-up", q)
        ml, M, t_setup = pyamg_setup(sk["A"], pts_free_sk)
        if ref is None:
            x, its = cg(sk["A"], sk["b"], M, 1e-12, maxiter=20000)
            ref = sk_to_of(x)
            case["reference"] = "skfem+pyamg CG to relative residual 1e-12 (direct solve skipped)"
        log(f"[{shape} n={n} nu={nu}] pyamg CG", q)
        tol, best = traced_tolerance(sk["A"], sk["b"], M, sk_to_of, ref)
        if tol is None:
            meth["skfem+pyamg"] = {"status": "no tolerance of the ladder reaches 1e-6", "error": best}
        else:
            x, its, t, err = run_pyamg_cg(sk["A"], sk["b"], M, tol, sk_to_of, ref)
            meth["skfem+pyamg"] = {"status": "ok", "seconds": sk["seconds"] + t_setup + t, "build_seconds": sk["seconds"],
                                   "setup_seconds": t_setup, "solve_seconds": t, "iterations": its, "tolerance": tol,
                                   "error": err, "levels": len(ml.levels), "operator_complexity": float(ml.operator_complexity())}
    else:
        meth["skfem+pyamg"] = {"status": "skipped (pyamg not importable)"}
    if ref is None:  # neither direct nor pyamg: octoflex's direct solve
        _, s = octoflex_sim(Lx, n, nu, "multigrid")
        s.solve_static_direct()
        ref = s.displacement
        case["reference"] = "octoflex solve_static_direct"
    del M, ml
    del sk
    gc.collect()

    # warp.fem
    reason = warp_available() if opts.warp else "skipped (--no-warp)"
    if reason is None and not have_pyamg:
        reason = "skipped (pyamg not importable: warp's assembly is solved with pyamg)"
    if reason is None:
        try:
            case["warp_jit_seconds"] = warp_warmup()
            log(f"[{shape} n={n} nu={nu}] warp.fem assembly + pyamg", q)
            gc.collect()
            w = warp_system(Lx, n, nu)
            p_w = permutation_to(lattice_keys(w["points"], n), of_keys)

            def w_to_of(x):
                u = np.zeros(w["ndofs"])
                u[w["free"]] = x
                return u.reshape(-1, 3)[p_w]

            ml, M, t_setup = pyamg_setup(w["A"], w["points"][w["free_nodes"]])
            tol, best = traced_tolerance(w["A"], w["b"], M, w_to_of, ref)
            if tol is None:
                meth["warp+pyamg"] = {"status": "no tolerance of the ladder reaches 1e-6", "error": best}
            else:
                # The timed run: assembly again (the first one warmed warp's caches), set-up, CG.
                del ml, M, w
                gc.collect()
                w = warp_system(Lx, n, nu)
                ml, M, t_setup = pyamg_setup(w["A"], w["points"][w["free_nodes"]])
                x, its, t, err = run_pyamg_cg(w["A"], w["b"], M, tol, w_to_of, ref)
                meth["warp+pyamg"] = {"status": "ok", "seconds": w["seconds"] + t_setup + t, "build_seconds": w["seconds"],
                                      "assembly_seconds": w["assembly_seconds"], "setup_seconds": t_setup, "solve_seconds": t,
                                      "iterations": its, "tolerance": tol, "error": err}
            del w
        except Exception as e:  # noqa: BLE001 - an optional peer must not stop the benchmark
            meth["warp+pyamg"] = {"status": f"failed ({type(e).__name__}: {e})"}
    else:
        meth["warp+pyamg"] = {"status": reason if reason.startswith("skipped") else f"skipped ({reason})"}
    gc.collect()

    for basis in ["multigrid"] + list(opts.extra_bases):
        log(f"[{shape} n={n} nu={nu}] octoflex {basis}", q)
        r = run_octoflex(Lx, n, nu, basis, ref)
        u = r.pop("_u", None)
        if basis == "multigrid" and u is not None and case["reference"].startswith("skfem+pyamg"):
            case["reference_check_octoflex"] = rel_error(u, ref)
        meth[f"octoflex {basis}"] = r
    gc.collect()

    peers = [(k, v["seconds"]) for k, v in meth.items() if k in PEERS and v.get("status") == "ok" and v["error"] <= TARGET_ERROR]
    o = meth["octoflex multigrid"]
    if peers and o.get("status") == "ok":
        name, t = min(peers, key=lambda kv: kv[1])
        case["fastest_peer"] = name
        case["fastest_peer_seconds"] = t
        case["speedup"] = t / o["seconds"]
    return case


# ---------------------------------------------------------------- output

def _f(v, spec=".3g"):
    return "-" if v is None else format(v, spec)


def table(cases: list[dict]) -> str:
    out = ["| shape | n | ν | DOFs | method | whole s | build+assembly s | set-up s | solve s | iterations | CG rtol | rel. error | time / octoflex |",
           "|---" * 13 + "|"]
    for c in cases:
        o = c["methods"].get("octoflex multigrid", {})
        for name, r in c["methods"].items():
            head = f"| {c['shape']} | {c['n']} | {c['poisson']} | {c['dofs']} | {name} |"
            if r.get("status") != "ok":
                out.append(head + f" {r.get('status')} |" + " |" * 7)
                continue
            err = "reference" if r.get("is_reference") else f"{r['error']:.1e}"
            ratio = r["seconds"] / o["seconds"] if o.get("status") == "ok" else None
            out.append(head + f" {r['seconds']:.3f} | {r['build_seconds']:.3f} | {r['setup_seconds']:.3f} | {r['solve_seconds']:.3f} | "
                       f"{_f(r['iterations'], 'd')} | {_f(r['tolerance'], '.1e')} | {err} | {_f(ratio, '.1f')} |")
    return "\n".join(out)


def summary(cases: list[dict]) -> str:
    out = ["| shape | n | ν | DOFs | skfem assembly s | octoflex s | fastest peer | peer s | speed ratio peer / octoflex | reference |",
           "|---" * 10 + "|"]
    for c in cases:
        o = c["methods"].get("octoflex multigrid", {})
        out.append(f"| {c['shape']} | {c['n']} | {c['poisson']} | {c['dofs']} | {c['skfem_assembly_seconds']:.2f} | "
                   f"{_f(o.get('seconds'), '.3f')} | {c.get('fastest_peer', '-')} | {_f(c.get('fastest_peer_seconds'), '.2f')} | "
                   f"{_f(c.get('speedup'), '.1f')} | {c['reference']} |")
    return "\n".join(out)


def targets(cases: list[dict], n_target: int = 32) -> str:
    out = []
    for c in cases:
        if c["n"] != n_target:
            continue
        label = f"target {c['shape']} n={c['n']} ν={c['poisson']}"
        if "speedup" not in c:
            out.append(f"{label}: no peer or octoflex result -> NOT evaluated")
            continue
        s = c["speedup"]
        verdict = "met" if s >= TARGET_SPEEDUP else f"NOT met: {TARGET_SPEEDUP / s:.1f}x short"
        out.append(f"{label}: octoflex {c['methods']['octoflex multigrid']['seconds']:.2f} s vs fastest peer "
                   f"{c['fastest_peer']} {c['fastest_peer_seconds']:.2f} s = {s:.1f}x (target >= {TARGET_SPEEDUP:.0f}x) -> {verdict}")
    if not out:
        out.append(f"target: no case at n = {n_target} in this run (the target is stated at n = {n_target})")
    return "\n".join(out)


def plot(cases: list[dict], path: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = sorted({k for c in cases for k in c["methods"]})
    fig, axes = plt.subplots(1, 2, figsize=(11, 4), sharey=True)
    for ax, nu in zip(axes, sorted({c["poisson"] for c in cases})[:2]):
        for name in names:
            for shape, ls in (("cube", "-o"), ("beam", "--s")):
                sel = sorted((c for c in cases if c["poisson"] == nu and c["shape"] == shape
                              and c["methods"].get(name, {}).get("status") == "ok"), key=lambda c: c["dofs"])
                if sel:
                    ax.loglog([c["dofs"] for c in sel], [c["methods"][name]["seconds"] for c in sel], ls, label=f"{name}, {shape}")
        ax.set(xlabel="DOFs", title=f"static cantilever, ν = {nu}: whole-process time to error ≤ 1e-6")
        ax.grid(True, which="both", lw=0.3)
    axes[0].set_ylabel("seconds")
    axes[0].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)


def add_arguments(parser) -> None:
    parser.add_argument("--sizes", type=int, nargs="+", default=[8, 16, 32], help="elements per unit length (powers of two)")
    parser.add_argument("--poisson", type=float, nargs="+", default=[0.3, 0.45], help="Poisson ratios")
    parser.add_argument("--shapes", nargs="+", choices=list(SHAPES), default=["cube", "beam"])
    # SuperLU on the 32^3 cube (104 544 DOFs) had not finished after 10 min (3.8 GB) on the
    # 2-core development machine: the default keeps the run near 15 min.
    parser.add_argument("--skip-direct-above", type=int, default=60_000, metavar="DOFS",
                        help="skip scipy's spsolve above this many free DOFs (default 60000)")
    parser.add_argument("--extra-bases", nargs="*", default=[], choices=["bpx", "hierarchical", "jacobi", "nodal"],
                        help="also time octoflex with these bases")
    parser.add_argument("--no-warp", dest="warp", action="store_false", help="leave warp.fem out even where it installs")
    parser.add_argument("--plot", help="write a time-vs-DOFs plot (PNG) to this file")


def environment() -> dict:
    import os

    env = {"python": platform.python_version(), "machine": platform.machine(), "cpus": os.cpu_count(),
           "load_average_at_start": os.getloadavg()}
    for mod in ("numpy", "scipy", "skfem", "pyamg", "warp"):
        try:
            m = __import__(mod)
            env[mod] = getattr(m, "__version__", None) or getattr(getattr(m, "config", None), "version", None)
        except Exception:  # noqa: BLE001
            env[mod] = None
    return env


def main(args) -> int:
    bad = [n for n in args.sizes if n < 1 or n & (n - 1)]
    if bad:
        raise of.InputError(f"--sizes are elements per unit length, powers of two such as 8 16 32; got {bad}")
    env = environment()
    cases = []
    t0 = time.perf_counter()
    def dump(total):
        if args.json:
            with open(args.json, "w") as fh:
                json.dump({"environment": env, "warp": {k: v for k, v in _WARP.items() if k != "forms"},
                           "ladder": LADDER, "target_error": TARGET_ERROR, "target_speedup": TARGET_SPEEDUP,
                           "total_seconds": total, "cases": cases}, fh, indent=1)

    for shape in args.shapes:
        for n in args.sizes:
            for nu in args.poisson:
                cases.append(run_case(shape, n, nu, args))
                dump(None)  # partial results survive an interrupted run
                log(f"done {shape} n={n} nu={nu}: " + ", ".join(
                    f"{k} {v['seconds']:.2f} s" for k, v in cases[-1]["methods"].items() if v.get("status") == "ok"), args.quiet)
    total = time.perf_counter() - t0
    env["load_average_at_end"] = __import__("os").getloadavg()
    print("Static cantilever against peers: [0, Lx] x [0, 1]^2, fixed at x = 0, gravity, E = 1e5 Pa, rho = 1000 kg/m^3; "
          "trilinear hexahedra, 2x2x2 Gauss in every code. Whole-process seconds (mesh/body + assembly + set-up + solve) "
          f"to a relative error <= {TARGET_ERROR:g} against the case's reference.")
    print(f"machine: {env['cpus']} CPUs, load average {env['load_average_at_start'][0]:.1f} at start, "
          f"{env['load_average_at_end'][0]:.1f} at end (other jobs may have been running)")
    if _WARP.get("reason") is None and "jit_seconds" in _WARP:
        print(f"warp {_WARP.get('version')}: init {_WARP['init_seconds']:.2f} s + kernel compilation/cache load "
              f"{_WARP['jit_seconds']:.2f} s once per process, not counted")
    print()
    print(table(cases))
    print()
    print(summary(cases))
    print()
    print(targets(cases))
    print(f"\ntotal benchmark time {total:.0f} s")
    if args.json:
        dump(total)
        print(f"wrote {args.json}")
    if args.plot:
        plot(cases, args.plot)
        print(f"wrote {args.plot}")
    return 0
