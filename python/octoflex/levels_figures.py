"""Pictures of the octree levels, after Figures 1 and 4 of Nesme, Faure & Payan (2006):

* ``octree_leaves.png`` -- (a) the leaves of the octree, the active cells of the finest
  level Nmax ("the finest level of details");
* ``mechanical_leaves.png`` -- (b) the mechanical leaves (the cells where the elasticity is
  integrated), coloured by level;
* ``geometric_leaves.png`` -- (c) the geometric leaves: the cells the N_Rend surface is
  evaluated from for a camera (``Simulation.surface_for_camera``), and the surface coloured
  by the level each vertex was evaluated at;
* ``mechanical_density.png`` -- (d) the density of mechanical leaves: two mid-plane
  slices with every leaf cut by the plane coloured by its level (a leaf of level ``l``
  stands for ``8^l`` leaves per root volume).

Cells are passed around as ``(levels uint8 (n,), lower corners float64 (n, 3) in metres,
sizes float64 (n,) in metres)``. :func:`mechanical_leaves_for` chooses the mechanical
leaves by running the adaptive N_FE model (``Simulation(..., adaptive=...)``) under a
reference load; pass ``mechanical=`` to draw others (e.g. ``Simulation.leaves()``
of your own run).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

Cells = tuple[np.ndarray, np.ndarray, np.ndarray]

#: Labels the pictures made with the reference load of :func:`mechanical_leaves_for`.
PLACEHOLDER_LABEL = "adaptive N_FE after 30 steps of a reference pull (held at x < 15 %, spring at the far tip)"

_BOX_EDGES = np.array([[0, 1], [2, 3], [4, 5], [6, 7], [0, 2], [1, 3], [4, 6], [5, 7], [0, 4], [1, 5], [2, 6], [3, 7]])
_CORNERS = np.array([[a & 1, (a >> 1) & 1, (a >> 2) & 1] for a in range(8)], float)


def _cells_of_level(body, level: int) -> Cells:
    c = np.asarray(body.cells(level), np.int64)
    origin, h = np.asarray(body.root[0], float), body.cell_size(level)
    return np.full(len(c), level, np.uint8), origin + c * h, np.full(len(c), h)


def octree_leaves(body) -> Cells:
    """(a) The active cells of the finest level."""
    return _cells_of_level(body, body.max_level)


def mechanical_leaves_for(body, steps: int = 30, dt: float = 0.01) -> Cells:
    """The mechanical leaves of an adaptive :class:`octoflex.Simulation` on ``body`` after
    ``steps`` implicit steps of a reference load (the first 15 % of the surface's x extent
    held, gravity, and a spring pulling the surface vertex of largest x 15 % of the body
    size downwards; E = 10 kPa, nu = 0.45): fine where the strain varies and at the
    support and the pull, merged to Nmax - 2 elsewhere. Deterministic; returns
    ``(levels uint8 (n,), lower corners float64 (n, 3), sizes (n,))``."""
    from . import AdaptiveParams, Material, Simulation

    v = np.asarray(body.surface_vertices, float)
    lo, hi = v.min(0), v.max(0)
    size = float((hi - lo).max())
    mat = Material(young=1e4, poisson=0.45, density=1000.0, rayleigh_stiffness=0.01, rayleigh_mass=0.1)
    sim = Simulation(body, mat, law="linear", tolerance=1e-4, max_iterations=500, adaptive=AdaptiveParams())
    sim.fix_box(lo - size, [lo[0] + 0.15 * (hi[0] - lo[0]), hi[1] + size, hi[2] + size])
    sim.gravity = [0.0, 0.0, -9.81]
    tip = v[int(np.argmax(v[:, 0]))]
    sim.add_spring(tip, tip + np.array([0.0, 0.0, -0.15 * size]), 20.0 * size / 0.064)
    for _ in range(steps):
        sim.step(dt)
    levels, lows, sizes = sim.leaves()
    return np.asarray(levels, np.uint8), np.asarray(lows, float), np.asarray(sizes, float)


def geometric_leaves(sim, camera, **kwargs) -> tuple[Cells, np.ndarray, np.ndarray]:
    """(c) The distinct cells the camera surface is evaluated from: every vertex's level-L
    cell (from its rest position, clamped to the active cells). Returns the cells, the
    per-vertex levels uint8 (n,) and the camera surface float64 (n, 3)."""
    body = sim.body
    verts, vlev, _ = sim.surface_for_camera(camera, **kwargs)
    rest = np.asarray(body.surface_vertices, float)
    origin = np.asarray(body.root[0], float)
    levels, lows, sizes = [], [], []
    for lev in np.unique(vlev):
        lev = int(lev)
        h = body.cell_size(lev)
        active = {tuple(c) for c in np.asarray(body.cells(lev), np.int64).tolist()}
        ijk = np.clip(np.floor((rest[vlev == lev] - origin) / h).astype(np.int64), 0, (1 << lev) - 1)
        cs = sorted({tuple(c) for c in ijk.tolist()} & active)
        if not cs:
            continue
        cs = np.array(cs, np.int64)
        levels.append(np.full(len(cs), lev, np.uint8))
        lows.append(origin + cs * h)
        sizes.append(np.full(len(cs), h))
    cells = (np.concatenate(levels), np.concatenate(lows), np.concatenate(sizes))
    return cells, vlev, verts


def _box_segments(lows: np.ndarray, sizes: np.ndarray) -> np.ndarray:
    corners = lows[:, None, :] + _CORNERS[None] * sizes[:, None, None]           # (n, 8, 3)
    return np.stack([corners[:, _BOX_EDGES[:, 0]], corners[:, _BOX_EDGES[:, 1]]], axis=2).reshape(-1, 2, 3)


def _unique_edges(lows: np.ndarray, sizes: np.ndarray) -> np.ndarray:
    """Edges shared by neighbouring equal cells drawn once (for the many fine cells)."""
    seg = _box_segments(lows, sizes)
    key = np.round(np.sort(seg.reshape(len(seg), 6), axis=1) / sizes.min() * 2).astype(np.int64)
    _, first = np.unique(key, axis=0, return_index=True)
    return seg[np.sort(first)]


def _level_colors(levels: np.ndarray, nmax: int):
    import matplotlib

    cmap = matplotlib.colormaps["viridis"].resampled(nmax + 1)
    return cmap(levels.astype(float) / max(1, nmax)), cmap


def _axes3d(fig, pos, points: np.ndarray, title: str):
    ax = fig.add_subplot(*pos, projection="3d")
    lo, hi = points.min(0), points.max(0)
    c, r = (lo + hi) / 2, (hi - lo).max() / 2 * 1.02
    ax.set_xlim(c[0] - r, c[0] + r)
    ax.set_ylim(c[1] - r, c[1] + r)
    ax.set_zlim(c[2] - r, c[2] + r)
    ax.set_box_aspect((1, 1, 1))
    ax.view_init(elev=20, azim=-75)
    ax.set_title(title, fontsize=10)
    ax.set_xlabel("x (m)", fontsize=8)
    ax.set_ylabel("y (m)", fontsize=8)
    ax.set_zlabel("z (m)", fontsize=8)
    ax.tick_params(labelsize=6)
    return ax


def _surface(ax, verts, tri, color="#c9a27e", alpha=0.25):
    ax.plot_trisurf(verts[:, 0], verts[:, 1], verts[:, 2], triangles=tri, color=color, edgecolor="none",
                    linewidth=0, alpha=alpha, shade=True)


def _level_legend(fig, ax, cmap, levels, nmax):
    import matplotlib

    sm = matplotlib.cm.ScalarMappable(cmap=cmap, norm=matplotlib.colors.Normalize(-0.5, nmax + 0.5))
    cb = fig.colorbar(sm, ax=ax, shrink=0.6, ticks=range(nmax + 1))
    cb.set_label("octree level", fontsize=8)
    counts = ", ".join(f"L{lv}: {int((levels == lv).sum())}" for lv in np.unique(levels))
    return counts


def write_level_pictures(sim, out_dir, camera=None, mechanical: Cells | None = None, name: str = "body",
                         dpi: int = 110) -> list[Path]:
    """Writes the four PNGs (see the module docstring) into ``out_dir``; returns their paths.
    ``camera``: an :class:`octoflex.rendering.Camera` (default: looking at one side, as in
    ``octoflex bench nrend``); ``mechanical``: the mechanical leaves as cells (default:
    :func:`mechanical_leaves_for`, the adaptive model under a reference load)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Rectangle
    from mpl_toolkits.mplot3d.art3d import Line3DCollection, Poly3DCollection

    from .bench.nrend import side_camera

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    body = sim.body
    nmax = body.max_level
    rest = np.asarray(body.surface_vertices, float)
    tri = np.asarray(body.surface_triangles, np.int64)
    placeholder = mechanical is None
    mech = mechanical_leaves_for(body) if placeholder else tuple(np.asarray(a) for a in mechanical)
    cam = camera if camera is not None else side_camera(rest)
    paths = []

    # (a) octree leaves
    lev, lows, sizes = octree_leaves(body)
    fig = plt.figure(figsize=(7, 6.5))
    ax = _axes3d(fig, (1, 1, 1), rest, f"(a) octree leaves: {len(lev)} active cells of level Nmax = {nmax}")
    ax.add_collection3d(Line3DCollection(_unique_edges(lows, sizes), colors="#2a5d8f", linewidths=0.25, alpha=0.55))
    _surface(ax, rest, tri, alpha=0.2)
    fig.suptitle(f"{name}", fontsize=9)
    fig.tight_layout()
    paths.append(out / "octree_leaves.png")
    fig.savefig(paths[-1], dpi=dpi)
    plt.close(fig)

    # (b) mechanical leaves
    lev, lows, sizes = mech
    colors, cmap = _level_colors(lev, nmax)
    fig = plt.figure(figsize=(7.6, 6.5))
    # The leaves cut by the mid-plane y (the inside shows), the surface faint around them.
    ymid = 0.5 * (rest[:, 1].min() + rest[:, 1].max())
    cut = (lows[:, 1] <= ymid) & (ymid < lows[:, 1] + sizes)
    ax = _axes3d(fig, (1, 1, 1), rest, f"(b) mechanical leaves: {len(lev)} cells; the {int(cut.sum())} cut by y = {ymid:.3f} m")
    for fine in (True, False):          # the many fine leaves light and thin, coarser ones bold
        sel = cut & ((lev == nmax) if fine else (lev < nmax))
        if sel.any():
            col = colors[sel].copy()
            col[:, 3] = 0.45 if fine else 0.95
            ax.add_collection3d(Line3DCollection(_box_segments(lows[sel], sizes[sel]), colors=np.repeat(col, 12, axis=0),
                                                 linewidths=0.25 if fine else 0.9))
    _surface(ax, rest, tri, alpha=0.08)
    counts = _level_legend(fig, ax, cmap, lev, nmax)
    fig.suptitle(f"{name}; {counts}" + (f"\n{PLACEHOLDER_LABEL}" if placeholder else ""), fontsize=8)
    fig.tight_layout()
    paths.append(out / "mechanical_leaves.png")
    fig.savefig(paths[-1], dpi=dpi)
    plt.close(fig)

    # (c) geometric leaves for the camera
    (glev, glows, gsizes), vlev, verts = geometric_leaves(sim, cam)
    colors, cmap = _level_colors(glev, nmax)
    fig = plt.figure(figsize=(13, 6.2))
    pts = np.vstack([rest, verts])
    ax = _axes3d(fig, (1, 2, 1), pts, f"(c) geometric leaves (N_Rend): {len(glev)} cells")
    ax.add_collection3d(Line3DCollection(_box_segments(glows, gsizes), colors=np.repeat(colors, 12, axis=0),
                                         linewidths=0.4, alpha=0.8))
    eye, _, _, fwd, *_ = cam.frame()
    size = float((rest.max(0) - rest.min(0)).max())
    tip = eye + 0.25 * size * fwd
    ax.plot(*np.stack([eye, tip]).T, color="red", lw=2)
    ax.scatter(*eye, color="red", s=30, depthshade=False, label="camera")
    ax.legend(fontsize=7, loc="upper left")
    lo, hi = np.minimum(pts.min(0), eye), np.maximum(pts.max(0), eye)
    c, r = (lo + hi) / 2, (hi - lo).max() / 2
    ax.set_xlim(c[0] - r, c[0] + r)
    ax.set_ylim(c[1] - r, c[1] + r)
    ax.set_zlim(c[2] - r, c[2] + r)
    counts = _level_legend(fig, ax, cmap, glev, nmax)
    ax2 = _axes3d(fig, (1, 2, 2), verts, "camera surface seen from the camera, triangles coloured by their finest level")
    fc, _ = _level_colors(vlev[tri].max(axis=1), nmax)
    ax2.add_collection3d(Poly3DCollection(verts[tri], facecolors=fc, edgecolors="none", linewidths=0))
    ax2.view_init(elev=float(np.degrees(np.arcsin(np.clip(-fwd[2], -1, 1)))), azim=float(np.degrees(np.arctan2(-fwd[1], -fwd[0]))))
    fig.suptitle(f"{name}: cells per level {counts}; vertices at Nmax: {int((vlev == nmax).sum())} of {len(vlev)}",
                 fontsize=8)
    fig.tight_layout()
    paths.append(out / "geometric_leaves.png")
    fig.savefig(paths[-1], dpi=dpi)
    plt.close(fig)

    # (d) density of mechanical leaves: mid-plane slices
    lev, lows, sizes = mech
    colors, cmap = _level_colors(lev, nmax)
    mid = 0.5 * (rest.min(0) + rest.max(0))
    fig, axes = plt.subplots(1, 2, figsize=(12, 5.2))
    for ax, (axis, (i, j)) in zip(axes, [(2, (0, 1)), (1, (0, 2))]):
        cut = (lows[:, axis] <= mid[axis]) & (mid[axis] < lows[:, axis] + sizes)
        for k in np.where(cut)[0]:
            ax.add_patch(Rectangle((lows[k, i], lows[k, j]), sizes[k], sizes[k], facecolor=colors[k], edgecolor="k", lw=0.2))
        ax.set_xlim(rest[:, i].min(), rest[:, i].max())
        ax.set_ylim(rest[:, j].min(), rest[:, j].max())
        ax.set_aspect("equal")
        names = "xyz"
        ax.set_xlabel(f"{names[i]} (m)")
        ax.set_ylabel(f"{names[j]} (m)")
        ax.set_title(f"slice {names[axis]} = {mid[axis]:.3f} m: {int(cut.sum())} leaves", fontsize=9)
    sm = matplotlib.cm.ScalarMappable(cmap=cmap, norm=matplotlib.colors.Normalize(-0.5, nmax + 0.5))
    cb = fig.colorbar(sm, ax=axes, shrink=0.8, ticks=range(nmax + 1))
    cb.set_label("leaf level (a level-l leaf: 8^l leaves per root volume)", fontsize=8)
    fig.suptitle(f"(d) density of mechanical leaves, {name}" + (f" ({PLACEHOLDER_LABEL})" if placeholder else ""), fontsize=9)
    paths.append(out / "mechanical_density.png")
    fig.savefig(paths[-1], dpi=dpi)
    plt.close(fig)
    return paths
