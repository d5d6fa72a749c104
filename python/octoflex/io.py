"""Mesh input and ParaView output (.vtu series + .pvd).

Surface formats (OBJ, STL, PLY, OFF) are read by trimesh, the graphics community's reader:
it takes OBJ files as exporters write them (normals and texture coordinates whose counts
differ from the vertex count, groups and objects, polygons, missing material libraries),
ASCII and binary STL, and every PLY encoding. meshio stays for the volume and simulation
formats (VTK, VTU, Gmsh, ...), whose boundary triangles and quads are taken."""

from __future__ import annotations

import os
from pathlib import Path
import re
from xml.sax.saxutils import quoteattr

import numpy as np

from .errors import InputError, MeshError


#: Suffixes read by trimesh; every other one goes to meshio.
SURFACE_FORMATS = (".obj", ".stl", ".ply", ".off")


def read_surface(path: str | os.PathLike):
    """Reads a triangle surface: returns ``(vertices float64 (n, 3), triangles int64 (m, 3))``.

    OBJ, STL, PLY and OFF through trimesh (polygons split into triangles), other formats
    through meshio (triangles and quads). Raises ``InputError`` when the file does not exist
    or cannot be read, ``MeshError`` when it has no triangles."""
    p = Path(path)
    if not p.exists():
        raise InputError(f"mesh file {str(p)!r} does not exist: check the path (relative paths are from the current directory or the scene file)")
    if p.suffix.lower() in SURFACE_FORMATS:
        return _read_trimesh(p)
    return _read_meshio(p)


_NEGATIVE_INDEX = re.compile(rb"^\s*f\s.*-\d", re.MULTILINE)


def _absolute_obj_indices(data: bytes) -> bytes:
    """OBJ's negative indices count back from the last vertex defined *so far*; trimesh counts
    them from the end of the file. Rewrites them as absolute indices (only when present)."""
    counts = {b"v": 0, b"vt": 0, b"vn": 0}
    out = []
    for line in data.splitlines():
        s = line.split()
        if s and s[0] in counts:
            counts[s[0]] += 1
        elif s and s[0] == b"f" and b"-" in line:
            refs = []
            for ref in s[1:]:
                parts = ref.split(b"/")
                for k, key in enumerate((b"v", b"vt", b"vn")):
                    if k < len(parts) and parts[k].startswith(b"-") and parts[k][1:].isdigit():
                        parts[k] = str(counts[key] + 1 + int(parts[k])).encode()
                refs.append(b"/".join(parts))
            line = b"f " + b" ".join(refs)
        out.append(line)
    return b"\n".join(out) + b"\n"


def _read_trimesh(p: Path):
    import contextlib
    import io as _io
    import logging

    import trimesh

    suffix = p.suffix.lower()[1:]
    said = _io.StringIO()
    try:
        data = p.read_bytes()
        if suffix == "obj" and _NEGATIVE_INDEX.search(data):
            data = _absolute_obj_indices(data)
        # trimesh logs what it skips (materials, unknown keywords); keep that inside this call.
        with contextlib.redirect_stdout(said), contextlib.redirect_stderr(said):
            logging.disable(logging.ERROR)
            try:
                kw = {"skip_materials": True} if suffix == "obj" else {}
                m = trimesh.load(_io.BytesIO(data), file_type=suffix, force="mesh", process=False, **kw)
            finally:
                logging.disable(logging.NOTSET)
    except Exception as e:  # trimesh's readers raise many types for broken files
        raise InputError(f"could not read {str(p)!r} as a mesh ({type(e).__name__}: {e}); re-export it as .obj, .stl, .ply or .off "
                         f"(or use a volume format meshio reads: .vtk, .vtu, .msh, ...)") from None
    faces = np.asarray(getattr(m, "faces", np.zeros((0, 3))))
    pts = np.asarray(getattr(m, "vertices", np.zeros((0, 3))), dtype=np.float64)
    if faces.size == 0 and suffix != "obj":
        # STL, PLY and OFF have mandatory headers: trimesh returns nothing for what is not one.
        raise InputError(f"could not read {str(p)!r} as a mesh (no {suffix.upper()} header or faces found: a truncated or broken file); "
                         f"re-export it as .obj, .stl, .ply or .off (or use a volume format meshio reads: .vtk, .vtu, .msh, ...)")
    if faces.size == 0:
        raise MeshError(f"{str(p)!r} contains no triangles or quads: octoflex needs a closed surface mesh; "
                        "export the surface with its faces (triangles or quads), not only its points or lines")
    if faces.ndim != 2 or faces.shape[1] != 3 or faces.dtype.kind not in "iu":
        raise MeshError(f"{str(p)!r} has malformed faces (array of shape {list(faces.shape)}, dtype {faces.dtype}): re-export the mesh")
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise MeshError(f"{str(p)!r} has points of shape {list(pts.shape)}, expected (n, 3): octoflex needs a closed 3-D surface")
    return np.ascontiguousarray(pts), np.ascontiguousarray(faces, dtype=np.int64)


def _read_meshio(p: Path):
    import contextlib
    import io as _io
    import logging

    import meshio

    said = _io.StringIO()
    try:
        # meshio prints its readers' errors, logs, and calls sys.exit(1) when no reader
        # of the extension succeeds: keep all three inside this call.
        with contextlib.redirect_stdout(said), contextlib.redirect_stderr(said):
            logging.disable(logging.ERROR)
            try:
                m = meshio.read(p)
            finally:
                logging.disable(logging.NOTSET)
    except (Exception, SystemExit) as e:  # meshio raises many types (and exits)
        why = said.getvalue().strip().splitlines()
        detail = f"{type(e).__name__}: {e}" if not isinstance(e, SystemExit) else (why[0] if why else "no reader accepted it")
        raise InputError(f"could not read {str(p)!r} as a mesh ({detail}); use a surface format (.obj, .stl, .ply, .off) "
                         f"or a volume format meshio reads (.vtk, .vtu, .msh, ...)") from None
    tris = []
    for block in m.cells:
        if block.type not in ("triangle", "quad"):
            continue
        data = np.asarray(block.data)
        if data.size == 0:
            continue
        k = 3 if block.type == "triangle" else 4
        if data.ndim != 2 or data.shape[1] != k or data.dtype.kind not in "iu":
            raise MeshError(f"{str(p)!r} has malformed {block.type} cells (array of shape {list(data.shape)}, dtype {data.dtype}; "
                            f"expected {k} integer vertex indices per cell): re-export the mesh")
        data = data.astype(np.int64)
        tris.append(data if k == 3 else np.concatenate([data[:, [0, 1, 2]], data[:, [0, 2, 3]]]))
    if not tris:
        raise MeshError(f"{str(p)!r} contains no triangles or quads: octoflex needs a closed surface mesh; "
                        "export the surface with its faces (triangles or quads), not only its points or lines")
    pts = np.asarray(m.points, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] not in (2, 3):
        raise MeshError(f"{str(p)!r} has points of shape {pts.shape}, expected (n, 3)")
    if pts.shape[1] == 2:
        raise MeshError(f"{str(p)!r} is two-dimensional: octoflex needs a closed 3-D surface")
    return np.ascontiguousarray(pts), np.ascontiguousarray(np.concatenate(tris))


def atomic_write(path, write, keep_suffix: bool = False) -> Path:
    """Writes ``path`` through a temporary file beside it, renamed over ``path`` when
    ``write(temporary_path)`` has returned: a reader (ParaView, a script) or a run killed
    in the middle sees the old file or the new one, never half of one. The temporary
    ``.NAME.tmp`` is removed when ``write`` raises (``keep_suffix``: ``.STEM.tmp.SUFFIX``,
    for writers that choose the format by the file's suffix). Atomic against a killed
    process; a power loss may still lose the last files, which are not fsynced."""
    path = Path(path)
    tmp = path.with_name(f".{path.stem}.tmp{path.suffix}" if keep_suffix else f".{path.name}.tmp")
    try:
        write(tmp)
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    return path


def write_text_atomic(path, text: str) -> Path:
    """``Path(path).write_text(text)``, atomically (see :func:`atomic_write`)."""
    return atomic_write(path, lambda tmp: Path(tmp).write_text(text))


def write_json_atomic(path, data, **kw) -> Path:
    """``data`` as JSON (``indent=1`` unless told), atomically (see :func:`atomic_write`)."""
    import json

    kw.setdefault("indent", 1)
    return write_text_atomic(path, json.dumps(data, **kw))


def write_surface_vtu(path, vertices, triangles, point_data: dict | None = None) -> None:
    """Writes a triangle surface as a VTK XML unstructured grid (.vtu), atomically."""
    import meshio

    mesh = meshio.Mesh(np.asarray(vertices, float), [("triangle", np.asarray(triangles, np.int64))],
                       point_data={k: np.asarray(v, float) for k, v in (point_data or {}).items()})
    atomic_write(path, lambda tmp: meshio.write(str(tmp), mesh, file_format="vtu"))


def write_pvd(path, entries) -> None:
    """Writes a ParaView collection, atomically: ``entries`` is a list of ``(time, relative_file)``."""
    lines = ['<?xml version="1.0"?>',
             '<VTKFile type="Collection" version="0.1" byte_order="LittleEndian">',
             "  <Collection>"]
    for t, f in entries:
        lines.append(f'    <DataSet timestep="{t:.9g}" group="" part="0" file={quoteattr(str(f))}/>')
    lines += ["  </Collection>", "</VTKFile>", ""]
    write_text_atomic(path, "\n".join(lines))


class SeriesWriter:
    """Writes the deformed surface of a simulation over time: ``DIR/NAME_0000.vtu`` ...
    and ``DIR/NAME.pvd`` (rewritten after every frame, so a run cut short is readable).
    Each file is written atomically and the collection after its frame, so the ``.pvd``
    names only complete frames, whenever the run stops."""

    def __init__(self, directory, name: str = "surface"):
        self.dir = Path(directory)
        self.dir.mkdir(parents=True, exist_ok=True)
        self.name = name
        self.entries: list[tuple[float, str]] = []

    def write(self, sim, triangles=None) -> Path:
        body = sim.body
        tri = body.surface_triangles if triangles is None else triangles
        rest = body.surface_vertices
        x = sim.deformed_surface()
        f = f"{self.name}_{len(self.entries):04d}.vtu"
        write_surface_vtu(self.dir / f, x, tri, {"displacement": x - rest})
        self.entries.append((sim.time, f))
        write_pvd(self.dir / f"{self.name}.pvd", self.entries)
        return self.dir / f


def save_state(simulation, path: str | os.PathLike) -> None:
    """Saves a simulation's full state (see ``Simulation.to_bytes``) to ``path``.

    The file is written to a temporary name and renamed, so an interrupted save never
    leaves a half-written file under ``path``."""
    path = os.fspath(path)
    data = simulation.to_bytes()
    tmp = path + ".tmp"
    with open(tmp, "wb") as fh:
        fh.write(data)
        fh.flush()
        os.fsync(fh.fileno())
    os.replace(tmp, path)


def load_state(path: str | os.PathLike):
    """Restores a simulation saved by :func:`save_state`. Raises ``StateFileError`` for a
    truncated, corrupted or foreign file and ``InputError`` when the file does not exist."""
    from . import Simulation
    from .errors import InputError

    path = os.fspath(path)
    if not os.path.isfile(path):
        raise InputError(f"state file {path!r} does not exist: pass the path given to save_state")
    with open(path, "rb") as fh:
        return Simulation.from_bytes(fh.read())
