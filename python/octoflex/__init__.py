"""octoflex: real-time soft bodies with octree hierarchical hexahedral finite elements.

Three nouns (and the parameters of adaptive leaves):

* :class:`Body` -- the octree of the volume inside a closed surface (or a box), with
  fill ratios, the level hierarchy and the embedded surface.
* :class:`Material` -- isotropic elasticity (E, nu, rho) with Rayleigh damping; the law
  (``"linear"``, ``"corotational"``, ``"neo_hookean"``) is chosen on the simulation.
* :class:`Simulation` -- a body and a material with constraints, loads and springs;
  static solves and implicit Euler steps; numpy in and out (float64 arrays of shape (n, 3)).
  Safe to share between threads: steps and changes take turns (the GIL released while
  they run), and reads of the state (surface, displacement, probes, energies, time) return
  the last completed step without waiting for the one in flight.
  ``Simulation(..., adaptive=AdaptiveParams(...))`` runs it on adaptive mechanical leaves
  (N_FE): fine where the strain varies and where the body is held or pulled, coarse
  elsewhere, with every law.

See ``octoflex.io`` for reading meshes (trimesh for OBJ/STL/PLY/OFF, meshio for the rest)
and writing ParaView series, ``octoflex.images`` for label images (NIfTI, NRRD), ``octoflex.shapes`` for built-in bodies and ``octoflex.scene`` for scene files.
"""

from . import allocator as _allocator

_allocator.fix_mmap_threshold()  # before the first large body (see octoflex.allocator)

from ._core import (  # noqa: E402
    BASES,
    COARSE_MATERIALS,
    AdaptiveParams,
    LAWS,
    Body,
    HapticModel,
    Material,
    Simulation,
    World,
    algorithm1_matrices,
    hierarchical_to_nodal,
    nodal_to_hierarchical,
)
from .errors import (
    BusyError,
    ConvergenceError,
    DivergenceError,
    InputError,
    InternalError,
    MaterialError,
    MemoryLimitError,
    MeshError,
    OctoflexError,
    OctoflexWarning,
    SingularSystemError,
    StateFileError,
)

from .rendering import Camera  # N_Rend: Simulation.surface_for_camera(Camera(...))

__version__ = "0.1.0"

__all__ = [
    "HapticModel",
    "BASES",
    "COARSE_MATERIALS",
    "AdaptiveParams",
    "LAWS",
    "Body",
    "Material",
    "Simulation",
    "World",
    "Camera",
    "algorithm1_matrices",
    "hierarchical_to_nodal",
    "nodal_to_hierarchical",
    "BusyError",
    "ConvergenceError",
    "DivergenceError",
    "InputError",
    "InternalError",
    "MaterialError",
    "MemoryLimitError",
    "MeshError",
    "OctoflexError",
    "OctoflexWarning",
    "SingularSystemError",
    "StateFileError",
    "load_body",
    "save_state",
    "load_state",
]


def load_body(path, max_level: int = 5, labels=None, **kwargs) -> Body:
    """Builds a :class:`Body` from a file: a label image (NIfTI ``.nii``/``.nii.gz``, NRRD
    ``.nrrd``/``.nhdr``; ``labels`` the labels forming the body, default every non-zero one;
    extra keyword arguments go to :meth:`Body.from_labels`) or a surface mesh (OBJ, STL, PLY,
    OFF through trimesh, other formats through meshio; extra keyword arguments go to
    :meth:`Body.from_mesh`, e.g. ``repair``)."""
    from .images import is_image, load_labels

    if is_image(path):
        return load_labels(path, labels=labels, max_level=max_level, **kwargs)
    if labels is not None:
        raise InputError(f"labels=... selects labels of a label image (.nii, .nii.gz, .nrrd, .nhdr), but {str(path)!r} is a mesh: leave labels out")
    from .io import read_surface

    vertices, triangles = read_surface(path)
    return Body.from_mesh(vertices, triangles, max_level=max_level, **kwargs)


def save_state(simulation: Simulation, path) -> None:
    """Saves the full state of ``simulation`` to ``path`` (see :func:`octoflex.io.save_state`)."""
    from .io import save_state as _save

    _save(simulation, path)


def load_state(path) -> Simulation:
    """Restores a :class:`Simulation` saved by :func:`save_state`; continuing it gives
    bit-for-bit the trajectory the original would have followed."""
    from .io import load_state as _load

    return _load(path)
