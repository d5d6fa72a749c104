"""Pictures (matplotlib, no display needed)."""

from __future__ import annotations

import numpy as np


def rest_and_deformed_png(body, deformed, path, fixed=None, title: str = "") -> None:
    """Side-by-side 3-D views of the rest and deformed surface; fixed nodes in red."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rest = body.surface_vertices
    tri = body.surface_triangles
    allp = np.vstack([rest, deformed])
    lo, hi = allp.min(0), allp.max(0)
    c, r = (lo + hi) / 2, (hi - lo).max() / 2
    fig = plt.figure(figsize=(11, 5))
    for k, (pts, name, col) in enumerate([(rest, "rest", "#9ab"), (deformed, "deformed", "#d98")]):
        ax = fig.add_subplot(1, 2, k + 1, projection="3d")
        ax.plot_trisurf(pts[:, 0], pts[:, 1], pts[:, 2], triangles=tri, color=col, edgecolor="none", linewidth=0, shade=True, alpha=0.95)
        if k == 1:
            ax.plot_trisurf(rest[:, 0], rest[:, 1], rest[:, 2], triangles=tri, color="#888", alpha=0.12, edgecolor="none")
        if fixed is not None and fixed.any():
            npos = body.node_positions()[fixed]
            ax.scatter(npos[:, 0], npos[:, 1], npos[:, 2], s=2, c="red", depthshade=False, label="fixed nodes")
        ax.set_xlim(c[0] - r, c[0] + r)
        ax.set_ylim(c[1] - r, c[1] + r)
        ax.set_zlim(c[2] - r, c[2] + r)
        ax.set_box_aspect((1, 1, 1))
        ax.view_init(elev=22, azim=-60)
        ax.set_title(name)
        ax.set_xlabel("x (m)")
        ax.set_ylabel("y (m)")
        ax.set_zlabel("z (m)")
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
