"""Writes the mesh fixtures of tests/test_meshes.py: OBJ files as exporters write them
(normals and texture coordinates whose counts differ from the vertex count, groups and
objects, polygons, negative indices, a missing material library) and the other surface
formats (ASCII and binary STL, PLY, OFF). Run it to regenerate them:

    .venv/bin/python tests/data/make_mesh_fixtures.py
"""

from pathlib import Path
import struct

import numpy as np

from octoflex.shapes import icosphere

HERE = Path(__file__).resolve().parent


def corner_normals(v, f):
    n = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
    return n / np.linalg.norm(n, axis=1, keepdims=True)


def obj_normals(path):
    # One normal per face corner (flat shading): 3 x 320 normals for 162 vertices.
    v, f = icosphere(2, radius=0.05)
    n = corner_normals(v, f)
    lines = ["# flat-shaded sphere: one normal per face corner", "mtllib missing.mtl", "o sphere"]
    lines += [f"v {x:.9f} {y:.9f} {z:.9f}" for x, y, z in v]
    for k, (x, y, z) in enumerate(n):
        lines += [f"vn {x:.6f} {y:.6f} {z:.6f}"] * 3
    lines += ["usemtl skin", "s off"]
    lines += [f"f {a + 1}//{3 * k + 1} {b + 1}//{3 * k + 2} {c + 1}//{3 * k + 3}" for k, (a, b, c) in enumerate(f)]
    path.write_text("\n".join(lines) + "\n")


def obj_uv_groups(path):
    # Texture coordinates per corner, normals per vertex, two groups (upper and lower half).
    v, f = icosphere(2, radius=0.05, center=(0.1, 0.0, 0.0))
    vn = v - [0.1, 0.0, 0.0]
    vn /= np.linalg.norm(vn, axis=1, keepdims=True)
    lines = ["# textured sphere in two groups", "mtllib missing.mtl"]
    lines += [f"v {x:.9f} {y:.9f} {z:.9f}" for x, y, z in v]
    lines += [f"vn {x:.6f} {y:.6f} {z:.6f}" for x, y, z in vn]
    top = v[f].mean(axis=1)[:, 2] >= 0
    uv = []
    for k in range(len(f)):
        uv += [(0.1 * (k % 10), 0.1 * (k // 10 % 10)), (0.5, 0.5), (0.9, 0.1)]
    lines += [f"vt {a:.4f} {b:.4f}" for a, b in uv]
    for name, sel in (("upper", top), ("lower", ~top)):
        lines += [f"g {name}", "usemtl skin", "s 1"]
        for k in np.nonzero(sel)[0]:
            a, b, c = f[k] + 1
            t = 3 * k + 1
            lines.append(f"f {a}/{t}/{a} {b}/{t + 1}/{b} {c}/{t + 2}/{c}")
    path.write_text("\n".join(lines) + "\n")


def obj_polygons_negative(path):
    # A cube of quads and an octagonal prism of two octagons and eight quads, each face given
    # with negative (relative) indices right after its vertices, as some exporters write.
    lines = ["# polygons with negative indices"]
    cube = [(x, y, z) for z in (0, 0.04) for y in (0, 0.04) for x in (0, 0.04)]
    faces = [(0, 2, 3, 1), (4, 5, 7, 6), (0, 1, 5, 4), (2, 6, 7, 3), (0, 4, 6, 2), (1, 3, 7, 5)]
    lines.append("o cube")
    lines += [f"v {x + 0.2} {y} {z}" for x, y, z in cube]
    lines += ["f " + " ".join(str(i - 8) for i in face) for face in faces]
    lines.append("o prism")
    ang = np.arange(8) * np.pi / 4
    ring = [(0.02 * np.cos(a), 0.02 * np.sin(a)) for a in ang]
    verts = [(x, y, 0.0) for x, y in ring] + [(x, y, 0.05) for x, y in ring]
    lines += [f"v {x:.9f} {y:.9f} {z:.9f}" for x, y, z in verts]
    lines.append("f " + " ".join(str(i - 16) for i in reversed(range(8))))
    lines.append("f " + " ".join(str(i - 16) for i in range(8, 16)))
    for i in range(8):
        j = (i + 1) % 8
        lines.append("f " + " ".join(str(k - 16) for k in (i, j, j + 8, i + 8)))
    path.write_text("\n".join(lines) + "\n")


def obj_open_nonmanifold(path):
    # A sphere with two triangles missing and an extra fin on one edge (three triangles there).
    v, f = icosphere(2, radius=0.05)
    f = np.delete(f, [10, 200], axis=0)
    a, b = f[0][:2]
    v = np.concatenate([v, [(v[a] + v[b]) / 2 * 1.6]])
    f = np.concatenate([f, [[a, b, len(v) - 1]]])
    lines = [f"v {x:.9f} {y:.9f} {z:.9f}" for x, y, z in v] + [f"f {a + 1} {b + 1} {c + 1}" for a, b, c in f]
    path.write_text("\n".join(lines) + "\n")


def stl_ascii(path, v, f):
    n = corner_normals(v, f)
    lines = ["solid sphere"]
    for k, (a, b, c) in enumerate(f):
        lines += [f"  facet normal {n[k][0]:.6e} {n[k][1]:.6e} {n[k][2]:.6e}", "    outer loop"]
        lines += [f"      vertex {p[0]:.9e} {p[1]:.9e} {p[2]:.9e}" for p in (v[a], v[b], v[c])]
        lines += ["    endloop", "  endfacet"]
    lines.append("endsolid sphere")
    path.write_text("\n".join(lines) + "\n")


def stl_binary(path, v, f):
    n = corner_normals(v, f)
    out = bytearray(b"binary sphere".ljust(80, b" ") + struct.pack("<I", len(f)))
    for k, t in enumerate(f):
        out += struct.pack("<12fH", *n[k], *v[t[0]], *v[t[1]], *v[t[2]], 0)
    path.write_bytes(bytes(out))


def ply_ascii(path, v, f):
    lines = ["ply", "format ascii 1.0", "comment sphere", f"element vertex {len(v)}", "property float x", "property float y",
             "property float z", f"element face {len(f)}", "property list uchar int vertex_indices", "end_header"]
    lines += [f"{x:.9f} {y:.9f} {z:.9f}" for x, y, z in v] + [f"3 {a} {b} {c}" for a, b, c in f]
    path.write_text("\n".join(lines) + "\n")


def off(path, v, f):
    lines = ["OFF", "# sphere", f"{len(v)} {len(f)} 0"] + [f"{x:.9f} {y:.9f} {z:.9f}" for x, y, z in v]
    lines += [f"3 {a} {b} {c}" for a, b, c in f]
    path.write_text("\n".join(lines) + "\n")


def main():
    d = HERE / "meshes"
    d.mkdir(exist_ok=True)
    obj_normals(d / "sphere_face_normals.obj")
    obj_uv_groups(d / "sphere_uv_groups.obj")
    obj_polygons_negative(d / "polygons_negative.obj")
    obj_open_nonmanifold(d / "sphere_open_fin.obj")
    v, f = icosphere(2, radius=0.05)
    stl_ascii(d / "sphere_ascii.stl", v, f)
    stl_binary(d / "sphere_binary.stl", v, f)
    ply_ascii(d / "sphere.ply", v, f)
    off(d / "sphere.off", v, f)


if __name__ == "__main__":
    main()
