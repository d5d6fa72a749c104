"""Mesh input (any format meshio reads) and ParaView output (.vtu series + .pvd)."""

from __future__ import annotations

import os
from pathlib import Path
from xml.sax.saxutils import quoteattr

import numpy as np

from .errors import InputError, MeshError


def read_surface(path: str | os.PathLike):
    """Reads a triangle surface: returns ``(vertices float64 (n, 3), triangles int64 (m, 3))``.

    Quads are split into triangles; other cell types are ignored. Raises ``InputError``
    when the file does not exist or is not a mesh, ``MeshError`` when it has no triangles.
    """
    import meshio

    p = Path(path)
    if not p.exists():
        raise InputError(f"mesh file {str(p)!r} does not exist: check the path (relative paths are from the current directory or the scene file)")
    import contextlib
    import io as _io
    import logging

    # meshio's PLY and OFF readers skip blank and comment lines in a loop that never ends
    # at the end of the file: refuse such truncated headers before calling them.
    suffix = p.suffix.lower()
    if suffix in (".ply", ".off"):
        with open(p, "rb") as fh:
            head = fh.read(1 << 20).splitlines()
        if suffix == ".ply":
            ok = any(line.strip() == b"end_header" for line in head)
            why = "a PLY header without an 'end_header' line in its first MiB"
        else:
            ok = any(line.strip() and not line.strip().startswith(b"#") for line in head[1:])
            why = "an OFF file with nothing after its first line but blank lines and comments"
        if not ok:
            raise InputError(f"could not read {str(p)!r} as a mesh ({why}: a truncated or broken file); re-export it, or use a surface format meshio reads (.obj, .stl, .ply, .off, .vtk, ...)")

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
        raise InputError(f"could not read {str(p)!r} as a mesh ({detail}); use a surface format meshio reads (.obj, .stl, .ply, .off, .vtk, ...)") from None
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


def write_surface_vtu(path, vertices, triangles, point_data: dict | None = None) -> None:
    """Writes a triangle surface as a VTK XML unstructured grid (.vtu)."""
    import meshio

    mesh = meshio.Mesh(np.asarray(vertices, float), [("triangle", np.asarray(triangles, np.int64))],
                       point_data={k: np.asarray(v, float) for k, v in (point_data or {}).items()})
    meshio.write(str(path), mesh, file_format="vtu")


def write_pvd(path, entries) -> None:
    """Writes a ParaView collection: ``entries`` is a list of ``(time, relative_file)``."""
    lines = ['<?xml version="1.0"?>',
             '<VTKFile type="Collection" version="0.1" byte_order="LittleEndian">',
             "  <Collection>"]
    for t, f in entries:
        lines.append(f'    <DataSet timestep="{t:.9g}" group="" part="0" file={quoteattr(str(f))}/>')
    lines += ["  </Collection>", "</VTKFile>", ""]
    Path(path).write_text("\n".join(lines))


class SeriesWriter:
    """Writes the deformed surface of a simulation over time: ``DIR/NAME_0000.vtu`` ...
    and ``DIR/NAME.pvd`` (rewritten after every frame, so a run cut short is readable)."""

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
