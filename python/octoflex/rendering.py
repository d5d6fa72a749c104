"""The rendering level N_Rend: the surface evaluated for a camera.

``Simulation.surface_for_camera(camera)`` returns ``(vertices, levels, info)``:

* ``vertices`` -- float64 (n, 3), the deformed surface (same vertices and triangles as
  ``deformed_surface()``);
* ``levels`` -- uint8 (n,), the octree level each vertex was evaluated at (Nmax = full);
* ``info`` -- a dict: ``visible`` bool (n,) (in the view frustum and front-facing at the
  probe level), ``bound`` float64 (n,) (metres, a guaranteed bound of each vertex's
  distance to the full-level surface), ``per_level`` (vertex count per level),
  ``at_full_level``, ``visible_count``, ``coefficient_reads`` / ``coefficient_reads_full``
  (hierarchical coefficient reads: a vertex at level L sums 8 coefficients on each of the
  levels 0..L), ``work_saved`` (1 - their ratio), ``visibility_reads`` and
  ``work_saved_with_visibility`` (the same counting the visibility pass: the probe surface
  and the exact facing evaluations, ``exact_facing_evaluations`` vertices), ``values_read`` / ``values_read_full``
  (distinct vertex values read: (level, vertex) pairs against fine nodes of the surface
  cells), ``pyramid_values``, ``detail_values``, and the seconds ``pyramid_seconds``,
  ``visibility_seconds``, ``evaluation_seconds``, ``total_seconds``, ``setup_seconds``
  (the per-body precomputation, built once per simulation: 0 after its first call).

Visible vertices take the coarsest level whose dropped hierarchical details project below
``tolerance_px`` pixels (default 0.5; a proven bound, not an estimate); off-screen and
back-facing vertices take ``hidden_level`` (default 1). Facing is decided on the full-level
surface (exactly, near the silhouette); occlusion by another part of the body is not tested. The method is described in
``crates/octoflex-core/src/geometry/render_level.rs``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Sequence

import numpy as np

from .errors import InputError

__all__ = ["Camera", "camera_arguments", "project", "visible_vertices"]


@dataclass
class Camera:
    """A pinhole camera. Give ``look_at`` (a point) or ``forward`` (a direction).

    position, look_at, forward, up: 3 floats (metres; ``up`` is made orthogonal to the view).
    fov_y_degrees: vertical field of view in (0, 180). height_px / width_px: image size in
    pixels (width defaults to the height)."""

    position: Sequence[float]
    look_at: Sequence[float] | None = None
    forward: Sequence[float] | None = None
    up: Sequence[float] = (0.0, 0.0, 1.0)
    fov_y_degrees: float = 45.0
    height_px: float = 720.0
    width_px: float | None = None

    def frame(self):
        """``(eye, right, up, forward, focal_px, width, height)`` with unit axes."""
        pos, fwd, up, fov, h, w = camera_arguments(self)
        f = np.asarray(fwd) / np.linalg.norm(fwd)
        r = np.cross(f, up)
        if np.linalg.norm(r) < 1e-6 * max(np.linalg.norm(up), 1e-300):   # as the core does
            r = np.cross(f, [0.0, 0.0, 1.0] if abs(f[2]) < 0.9 else [0.0, 1.0, 0.0])
        r /= np.linalg.norm(r)
        u = np.cross(r, f)
        focal = 0.5 * h / math.tan(math.radians(fov) / 2)
        return np.asarray(pos, float), r, u, f, focal, w, h


def _vec3(v: Any, what: str) -> list[float]:
    try:
        a = np.asarray(v, dtype=float).reshape(-1)
    except (TypeError, ValueError) as e:
        raise InputError(f"camera {what} must be 3 numbers, got {v!r}") from e
    if a.shape != (3,):
        raise InputError(f"camera {what} must be 3 numbers, got {v!r}")
    return [float(x) for x in a]


def camera_arguments(camera: Any) -> tuple[list[float], list[float], list[float], float, float, float]:
    """``(position, forward, up, fov_y_degrees, height_px, width_px)`` from a :class:`Camera`
    or a dict with the same keys. Shapes are checked here; values (NaN, field of view,
    image size) in the core, which raises :class:`InputError` with the reason."""
    if isinstance(camera, dict):
        unknown = set(camera) - {"position", "look_at", "forward", "up", "fov_y_degrees", "height_px", "width_px"}
        if unknown:
            raise InputError(f"unknown camera keys {sorted(unknown)}; use position, look_at or forward, up, fov_y_degrees, height_px, width_px")
        if "position" not in camera:
            raise InputError("the camera needs a position")
        camera = Camera(**camera)
    if not isinstance(camera, Camera):
        raise InputError(f"camera must be an octoflex.rendering.Camera or a dict, got {type(camera).__name__}")
    pos = _vec3(camera.position, "position")
    if (camera.look_at is None) == (camera.forward is None):
        raise InputError("give exactly one of camera look_at (a point) and forward (a direction)")
    if camera.look_at is not None:
        fwd = list(np.subtract(_vec3(camera.look_at, "look_at"), pos))
    else:
        fwd = _vec3(camera.forward, "forward")
    up = _vec3(camera.up, "up")
    try:
        fov, h = float(camera.fov_y_degrees), float(camera.height_px)
        w = h if camera.width_px is None else float(camera.width_px)
    except (TypeError, ValueError) as e:
        raise InputError(f"camera fov_y_degrees, height_px and width_px must be numbers: {e}") from e
    return pos, [float(x) for x in fwd], up, fov, h, w


def project(camera: Camera, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Pixel coordinates (k, 2) (x right, y down) and depths (k,) of points (k, 3)."""
    eye, r, u, f, focal, w, h = camera.frame()
    d = np.asarray(points, float) - eye
    z = d @ f
    with np.errstate(divide="ignore", invalid="ignore"):
        px = np.stack([0.5 * w + focal * (d @ r) / z, 0.5 * h - focal * (d @ u) / z], axis=1)
    return px, z


def visible_vertices(camera: Camera, vertices: np.ndarray, triangles: np.ndarray) -> np.ndarray:
    """Ground truth for checks: vertices (n,) inside the image, in front of the eye and on
    at least one triangle that faces the camera (no occlusion test)."""
    px, z = project(camera, vertices)
    eye = camera.frame()[0]
    v = np.asarray(vertices, float)
    t = np.asarray(triangles, np.int64)
    n = np.cross(v[t[:, 1]] - v[t[:, 0]], v[t[:, 2]] - v[t[:, 0]])
    ray = v[t].mean(axis=1) - eye
    front = np.einsum("ij,ij->i", n, ray) < 0
    facing = np.zeros(len(v), bool)
    facing[t[front].ravel()] = True
    _, _, _, _, _, w, h = camera.frame()
    inside = (z > 0) & (px[:, 0] >= 0) & (px[:, 0] <= w) & (px[:, 1] >= 0) & (px[:, 1] <= h)
    return inside & facing
