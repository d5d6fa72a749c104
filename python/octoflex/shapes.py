"""Built-in bodies, so that demos and tests need no external file.

All functions return ``(vertices, triangles)``: float64 (n, 3) in metres and int64 (m, 3),
closed and outward-oriented.
"""

from __future__ import annotations

import numpy as np


def icosphere(subdivisions: int = 3, radius: float = 1.0, center=(0.0, 0.0, 0.0)):
    """Geodesic sphere: an icosahedron subdivided ``subdivisions`` times."""
    t = (1.0 + 5.0**0.5) / 2.0
    v = [[-1, t, 0], [1, t, 0], [-1, -t, 0], [1, -t, 0], [0, -1, t], [0, 1, t],
         [0, -1, -t], [0, 1, -t], [t, 0, -1], [t, 0, 1], [-t, 0, -1], [-t, 0, 1]]
    f = [[0, 11, 5], [0, 5, 1], [0, 1, 7], [0, 7, 10], [0, 10, 11], [1, 5, 9], [5, 11, 4],
         [11, 10, 2], [10, 7, 6], [7, 1, 8], [3, 9, 4], [3, 4, 2], [3, 2, 6], [3, 6, 8],
         [3, 8, 9], [4, 9, 5], [2, 4, 11], [6, 2, 10], [8, 6, 7], [9, 8, 1]]
    verts = [np.array(p, float) / np.linalg.norm(p) for p in v]
    faces = f
    for _ in range(subdivisions):
        cache: dict[tuple[int, int], int] = {}

        def mid(a: int, b: int) -> int:
            key = (min(a, b), max(a, b))
            if key not in cache:
                m = verts[a] + verts[b]
                verts.append(m / np.linalg.norm(m))
                cache[key] = len(verts) - 1
            return cache[key]

        new = []
        for a, b, c in faces:
            ab, bc, ca = mid(a, b), mid(b, c), mid(c, a)
            new += [[a, ab, ca], [b, bc, ab], [c, ca, bc], [ab, bc, ca]]
        faces = new
    vv = np.array(verts) * radius + np.asarray(center, float)
    return vv, np.array(faces, dtype=np.int64)


def organ(subdivisions: int = 4):
    """The demo body: a bean-shaped organ about 16 x 10 x 7 cm, curved and lobed, made
    from a deformed icosphere (no external data)."""
    v, f = icosphere(subdivisions)
    x, y, z = v[:, 0], v[:, 1], v[:, 2]
    # Ellipsoid, then a bend in the xy plane and a lobe on one side.
    x = 0.08 * x
    y = 0.05 * y * (1.0 + 0.25 * np.cos(np.pi * x / 0.08))
    z = 0.035 * z * (1.0 - 0.3 * (x / 0.08) ** 2)
    y = y + 0.03 * (1.0 - (x / 0.08) ** 2)  # banana bend
    lobe = np.exp(-(((x - 0.045) / 0.03) ** 2 + ((z - 0.01) / 0.03) ** 2))
    # A waist pulling y towards 0.02 near the lobe. Smooth and monotone in y (the slope of
    # the shift, 0.012 / 0.02, is below 1), so the surface cannot fold through itself (a
    # sign() here did: the points just above and below y = 0.02 swapped sides).
    y = y - 0.012 * lobe * np.tanh((y - 0.02) / 0.02)
    return np.stack([x, y, z], axis=1), f


def c_shape(scale: float = 0.9, y0: float = 0.3, y1: float = 0.6):
    """A C-shaped prism: the polygon (x, z) = (0,0) (1,0) (1,0.3) (0.3,0.3) (0.3,0.7) (1,0.7)
    (1,1) (0,1), times ``scale``, extruded along y from ``y0`` to ``y1`` (metres). Its thin
    arms leave coarse octree cells partly empty (the coarse-material benchmark)."""
    poly = np.array([[0, 0], [1, 0], [1, 0.3], [0.3, 0.3], [0.3, 0.7], [1, 0.7], [1, 1], [0, 1]], float) * scale
    cap = [[0, 1, 2], [0, 2, 3], [0, 3, 4], [0, 4, 7], [7, 4, 5], [7, 5, 6]]
    v = np.array([[x, y, z] for y in (y0, y1) for x, z in poly])
    f = []
    for a, b, c in cap:
        f.append([a, c, b])
        f.append([8 + a, 8 + b, 8 + c])
    for i in range(8):
        j = (i + 1) % 8
        f += [[i, j, 8 + j], [i, 8 + j, 8 + i]]
    f = np.array(f, dtype=np.int64)
    # Orient outward: positive signed volume.
    a, b, c = v[f[:, 0]], v[f[:, 1]], v[f[:, 2]]
    if np.einsum("ij,ij->i", a, np.cross(b, c)).sum() < 0:
        f = f[:, [0, 2, 1]]
    return v, f
