"""Offscreen animations of a run (``octoflex simulate ... --render FILE.gif|.mp4``).

No display and no GPU: each frame is drawn by matplotlib's Agg backend (the surface as
Lambert-shaded triangles, fixed nodes in blue, a fixed camera and fixed axes for the
whole run) and the frames are encoded by imageio (Pillow for GIF, ffmpeg from
imageio-ffmpeg for MP4).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from .errors import InputError

SUFFIXES = (".gif", ".mp4")


def check_path(path: str | Path) -> Path:
    p = Path(path)
    if p.suffix.lower() not in SUFFIXES:
        raise InputError(f"--render writes {' or '.join(SUFFIXES)} files, got {str(p)!r}")
    return p


class Recorder:
    """Collects deformed surfaces during a run (:meth:`add`, cheap) and renders them at
    the end (:meth:`write`). ``dt`` is the simulated time between two :meth:`add` calls;
    frames are subsampled to at most ``max_fps`` frames per simulated second, so the
    animation plays in real time."""

    def __init__(self, sim, path: str | Path, dt: float | None = None, max_fps: float = 30.0, title: str = ""):
        self.path = check_path(path)
        # Before the run, not after it: the encoders are the 'render' extra.
        from ._optional import require

        require("imageio", "render", f"--render {self.path.name}")
        if self.path.suffix.lower() == ".mp4":
            require("imageio_ffmpeg", "render", f"--render {self.path.name} (MP4 through ffmpeg)", package="imageio-ffmpeg")
        body = sim.body
        self.rest = np.asarray(body.surface_vertices, float)
        self.triangles = np.asarray(body.surface_triangles, np.int64)
        fixed = sim.fixed_mask().any(axis=1)
        self.fixed_nodes = body.node_positions()[fixed]
        self.dt, self.max_fps, self.title = dt, max_fps, title
        self.frames: list[tuple[float, np.ndarray]] = []
        self.add(sim)

    def add(self, sim) -> None:
        self.frames.append((sim.time, sim.deformed_surface()))

    def _selected(self) -> tuple[list[tuple[float, np.ndarray]], float]:
        if self.dt is None or len(self.frames) < 3:
            return self.frames, 2.0
        stride = max(1, int(round(1.0 / (self.max_fps * self.dt))))
        sel = self.frames[::stride]
        if sel[-1] is not self.frames[-1]:
            sel.append(self.frames[-1])
        return sel, 1.0 / (stride * self.dt)

    def write(self, width: int = 640, height: int = 480) -> Path:
        import imageio.v3 as iio
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
        from mpl_toolkits.mplot3d.art3d import Poly3DCollection

        frames, fps = self._selected()
        allp = np.vstack([self.rest] + [s for _, s in frames])
        lo, hi = allp.min(0), allp.max(0)
        c, r = (lo + hi) / 2, 0.55 * (hi - lo).max()
        base = np.array([222, 140, 120]) / 255.0
        light = np.array([0.3, -0.6, 0.75])
        light /= np.linalg.norm(light)
        fig = plt.figure(figsize=(width / 100, height / 100), dpi=100)
        ax = fig.add_axes((0, 0, 1, 0.93), projection="3d")
        images = []
        for t, surf in frames:
            ax.cla()
            tri = surf[self.triangles]
            n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
            n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-30)
            shade = 0.35 + 0.65 * np.abs(n @ light)
            rgb = base[None] * shade[:, None]
            ax.add_collection3d(Poly3DCollection(tri, facecolors=rgb, edgecolors=rgb, linewidths=0.3))
            if len(self.fixed_nodes):
                f = self.fixed_nodes
                ax.scatter(f[:, 0], f[:, 1], f[:, 2], s=1.5, c="#2850e6", depthshade=False)
            ax.set_xlim(c[0] - r, c[0] + r)
            ax.set_ylim(c[1] - r, c[1] + r)
            ax.set_zlim(c[2] - r, c[2] + r)
            ax.set_box_aspect((1, 1, 1))
            ax.view_init(elev=22, azim=-60)
            ax.set_axis_off()
            fig.suptitle(f"{self.title}  t = {t:.2f} s".strip(), fontsize=11)
            fig.canvas.draw()
            images.append(np.asarray(fig.canvas.buffer_rgba())[..., :3].copy())
        plt.close(fig)
        from .io import atomic_write

        self.path.parent.mkdir(parents=True, exist_ok=True)
        if self.path.suffix.lower() == ".gif":
            atomic_write(self.path, lambda tmp: iio.imwrite(tmp, np.stack(images), extension=".gif", duration=int(round(1000 / fps)), loop=0),
                         keep_suffix=True)
        else:
            import imageio.v2 as iio2

            atomic_write(self.path, lambda tmp: iio2.mimwrite(tmp, images, format="FFMPEG", fps=fps, codec="libx264", quality=7,
                                                              macro_block_size=16), keep_suffix=True)
        return self.path
