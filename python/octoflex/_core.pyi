"""Type stubs of the compiled core (octoflex._core). Arrays are numpy float64 unless noted."""

from os import PathLike
from typing import Any, Mapping, Sequence

import numpy as np
import numpy.typing as npt

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]
BoolArray = npt.NDArray[np.bool_]
Vec3 = Sequence[float]

BASES: list[str]
LAWS: list[str]
COARSE_MATERIALS: list[str]

class Body:
    @staticmethod
    def from_mesh(
        vertices: npt.ArrayLike,
        triangles: npt.ArrayLike,
        max_level: int = 5,
        root: tuple[Vec3, float] | None = None,
        margin: float = 0.05,
        fill_threshold: float = 0.0,
        samples_per_cell: int | None = None,
        memory_limit_gib: float = 8.0,
        repair: str = "auto",
        regions: str | None = None,
    ) -> Body:
        """vertices float64 (n, 3), triangles int64 (m, 3). repair: "auto" (exact fill of a
        clean closed surface, generalized winding number otherwise, with a warning),
        "winding" (always), "none" (refuse meshes that are not clean and closed).
        regions="shells": a region per nested closed shell (labels 1, 2, ... by nesting
        depth, then decreasing volume: an organ 1, a tumour inside it 2)."""
    @staticmethod
    def from_labels(
        labels: npt.ArrayLike,
        affine: npt.ArrayLike,
        select: Sequence[int] | None = None,
        max_level: int = 5,
        root: tuple[Vec3, float] | None = None,
        margin: float = 0.05,
        fill_threshold: float = 0.0,
        memory_limit_gib: float = 8.0,
        surface: str = "union",
        smoothing: int = 10,
        threshold: float | None = None,
    ) -> Body:
        """labels integer (nx, ny, nz), affine float64 (4, 4) voxel indices to metres; exact
        fill per label; marching-cubes surface ("union" or "labels")."""
    @staticmethod
    def box_(
        lo: Vec3,
        hi: Vec3,
        max_level: int = 3,
        root: tuple[Vec3, float] | None = None,
        margin: float = 0.0,
        memory_limit_gib: float = 8.0,
    ) -> Body: ...
    @property
    def max_level(self) -> int: ...
    @property
    def root(self) -> tuple[list[float], float]: ...
    def cell_size(self, level: int) -> float: ...
    @property
    def node_count(self) -> int: ...
    @property
    def coefficient_count(self) -> int: ...
    @property
    def source_volume(self) -> float: ...
    def fill_volume(self, level: int) -> float: ...
    def cells(self, level: int) -> IntArray:
        """Integer lattice coordinates of the active cells of a level, (n, 3)."""
    def fill(self, level: int) -> FloatArray:
        """Fill ratio per active cell of a level, (n,)."""
    def node_positions(self) -> FloatArray:
        """Rest positions of the fine nodes, (n, 3)."""
    def cell_nodes(self) -> IntArray:
        """Node indices of each fine cell, (n, 8), local order ix + 2 iy + 4 iz."""
    @property
    def surface_vertices(self) -> FloatArray: ...
    @property
    def surface_triangles(self) -> IntArray: ...
    def level_stats(self) -> list[dict[str, Any]]: ...
    def mesh_report(self) -> dict[str, Any] | None: ...
    def memory_bytes(self) -> int: ...
    @property
    def labels(self) -> list[int] | None: ...
    def label_stats(self) -> dict[str, dict[str, float]] | None:
        """Per label: voxels (images only), volume and fill volume (m^3) at the finest level."""
    def label_fill(self, label: int, level: int) -> FloatArray:
        """Fill fraction of one label per active cell of a level, (n,)."""
    @property
    def touches_border(self) -> list[str] | None: ...

class Material:
    def __init__(
        self,
        young: float = 1e5,
        poisson: float = 0.3,
        density: float = 1000.0,
        rayleigh_stiffness: float = 0.0,
        rayleigh_mass: float = 0.0,
    ) -> None: ...
    @property
    def young(self) -> float: ...
    @property
    def poisson(self) -> float: ...
    @property
    def density(self) -> float: ...
    @property
    def rayleigh_stiffness(self) -> float: ...
    @property
    def rayleigh_mass(self) -> float: ...

class Simulation:
    """Safe to call from any thread. Steps, solves and changes take turns (a second one
    waits with the GIL released, or with ``blocking=False`` raises ``BusyError``); reads of
    the state (``time``, ``displacement``, ``velocity``, ``deformed_surface``, ``probe``,
    ``energies``, ``surface_at_level``, ``surface_for_camera``, ``dofs``, ``body``) return
    the last completed state at once, never a half-done step."""
    def __init__(
        self,
        body: Body,
        material: Material,
        basis: str = "multigrid",
        tolerance: float = 1e-8,
        max_iterations: int = 1000,
        gravity: Vec3 | None = None,
        law: str = "corotational",
        strict: bool = False,
        adaptive: AdaptiveParams | None = None,
        regions: Mapping[int, Material] | None = None,
    ) -> None:
        """``regions``: a material per label of a body made from a label image,
        ``{label: Material}`` (E, poisson, density; the damping and the law are the body's,
        ``material`` for every other label). A cell shared by labels gets the fill-weighted
        mix of their stiffness and mass."""
    @property
    def body(self) -> Body: ...
    regions: dict[int, Material]
    """The material regions, ``{label: Material}`` in the order given; assign a mapping to
    replace them (``{}``: one material for the whole body; the state is kept)."""
    @property
    def materials(self) -> dict[int, Material]:
        """Every label of the body with its cells' material (its region's or the default);
        empty for a body without labels."""
    adaptive: AdaptiveParams | None
    """The adaptive leaves' parameters (defaults resolved), or None on the uniform level
    (every leaf an active fine cell); set it to switch (the state is carried over)."""
    def adapt(self) -> dict[str, Any]:
        """Refines and merges the adaptive leaves now: refined, merged, jump (m), merges_withdrawn, leaves, dofs, wall_time."""
    def force_level(self, lo: Vec3, hi: Vec3, level: int) -> dict[str, Any]: ...
    def clear_forced_levels(self) -> None: ...
    def leaves(self) -> tuple[npt.NDArray[np.uint8], FloatArray, FloatArray]:
        """The mechanical leaves: (levels uint8 (n,), lower corners float64 (n, 3), sizes float64 (n,))."""
    def level_histogram(self) -> list[int]:
        """Leaf count per level 0..Nmax."""
    def indicators(self) -> FloatArray:
        """Refinement indicator per adaptive leaf, float64 (n,) (empty on the uniform level)."""
    @property
    def hanging_nodes(self) -> int: ...
    def node_positions(self) -> FloatArray:
        """Rest positions of the DOF nodes (the rows of displacement), float64 (n, 3)."""
    def multigrid_levels(self) -> list[int]: ...
    def corner_positions(self, deformed: bool = True) -> FloatArray:
        """Corner nodes of the mechanical leaves, float64 (n, 3), at rest or deformed."""
    def leaf_edges(self) -> IntArray:
        """The leaves' edges once each: int64 (m, 3) of (corner a, corner b, level) over corner_positions()."""
    def fixed_surface_vertices(self) -> npt.NDArray[np.bool_]:
        """Whether each surface vertex is held (all its nodes fully fixed), bool (n,)."""
    material: Material
    law: str
    """Constitutive law: "linear", "corotational" or "neo_hookean"."""
    tangent_preconditioner: str
    """BPX / multigrid with a nonlinear law: "corotated" (default: the linear hierarchy
    follows the rotations, its coarse operators re-rotated cell by cell at every step) or
    "rebuild" (the reference: rebuilt from the assembled tangent at every linearisation)."""
    def set_newton(self, tolerance: float = 1e-6, max_iterations: int = 100, line_search: bool = True) -> None: ...
    def elastic_force(self) -> FloatArray:
        """Elastic nodal forces of the current law, (n, 3)."""
    def inverted_cells(self) -> int: ...
    basis: str
    tolerance: float
    max_iterations: int
    warm_start_history: int
    """Dynamic steps: CG starts from the energy-optimal combination of the last this many
    steps' velocity changes (0: the last one as is; default 2, at most 8)."""
    strict: bool
    """A step whose CG stops at max_iterations above the tolerance raises ConvergenceError
    (the step rejected, the state kept) instead of returning converged=False; no effect
    with tolerance 0 (budget mode). Static solves raise either way. Saved by to_bytes."""
    max_substep_depth: int
    """A failed step is retried as up to 2**max_substep_depth substeps (default 4; 0: off)."""
    retry_residual: float
    """A step stopped at max_iterations above this residual is retried (default 1e-2)."""
    max_inverted_fraction: float
    """Neo-Hookean: fraction of cells a step may invert before it is retried (default 0.01)."""
    gravity: list[float]
    @property
    def dofs(self) -> int: ...
    @property
    def time(self) -> float: ...
    @property
    def displacement(self) -> FloatArray:
        """Nodal displacements (n, 3), a copy."""
    @property
    def velocity(self) -> FloatArray: ...
    def set_state(self, displacement: npt.ArrayLike, velocity: npt.ArrayLike, time: float = 0.0) -> None: ...
    def to_bytes(self) -> bytes:
        """The full state (body, material, constraints, loads, solver, u, v, time)."""
    @staticmethod
    def from_bytes(data: bytes) -> Simulation: ...
    @property
    def warm_start(self) -> FloatArray:
        """The last step's velocity change, (n, 3): the next step's CG initial guess, or with
        ``warm_start_history`` > 0 the latest vector its start combines."""
    def set_warm_start(self, values: npt.ArrayLike) -> None:
        """Sets the next step's start, (n, 3); with ``warm_start_history`` > 0 it replaces
        the history, and the step starts from its energy-optimal multiple."""
    def reset(self) -> None: ...
    def fix_box(self, lo: Vec3, hi: Vec3, axes: str = "xyz", displacement: Vec3 | None = None, allow_empty: bool = False) -> int: ...
    def fix_nodes(self, nodes: npt.ArrayLike, axes: str = "xyz", displacement: Vec3 | None = None) -> None: ...
    def fix_surface_vertices(self, vertices: npt.ArrayLike, axes: str = "xyz") -> int: ...
    def clear_constraints(self) -> None: ...
    def fixed_mask(self) -> BoolArray:
        """Fixed DOFs, bool (n, 3)."""
    def add_force(self, point: Vec3, force: Vec3) -> None: ...
    def add_surface_force(self, vertex: int, force: Vec3) -> None: ...
    def clear_forces(self) -> None: ...
    def add_obstacle(self, name: str, shape: str, friction: float = 0.0, motion: str | Sequence[Sequence[float]] | None = None, **params: Any) -> None:
        """A rigid obstacle: "plane" (point, normal), "sphere" (center, radius), "capsule" (a, b, radius),
        "box" (lo, hi), "mesh" (vertices (n, 3) float64, triangles (m, 3) int64); motion None/"fixed",
        "driven", or keyframes (k, 4) [t, x, y, z] of the reference point."""
    def remove_obstacle(self, name: str) -> None: ...
    def set_obstacle_pose(self, name: str, position: Vec3, rotation: Sequence[Sequence[float]] | None = None, velocity: Vec3 | None = None) -> None: ...
    def contacts(self) -> dict[str, dict[str, Any]]:
        """{name: {"points": n, "force": [fx, fy, fz] (N, on the body, the grasp's included), "max_penetration": m,
        "grasped": g}} of the last step."""
    def contact_info(self) -> dict[str, Any]: ...
    def tool_force(self, name: str) -> list[float]: ...
    def grasp(self, name: str, margin: float | None = None) -> int:
        """Closes obstacle name on the surface points within margin (m; None: one fine cell); returns how many."""
    def release(self, name: str) -> int:
        """Opens obstacle name; returns how many points it held (0 when open)."""
    def grasped_points(self, name: str) -> int: ...
    def set_contact(self, tolerance: float | None = None, stiffness_factor: float = 10.0, max_iterations: int = 30, method: str = "augmented_lagrangian", haptics: bool = False) -> None: ...
    def haptic_model(self, name: str) -> HapticModel: ...
    def add_spring(self, point: Vec3, target: Vec3, stiffness: float) -> int: ...
    def add_surface_spring(self, vertex: int, target: Vec3, stiffness: float) -> int: ...
    def set_spring_target(self, spring: int, target: Vec3) -> None: ...
    def remove_spring(self, spring: int) -> None: ...
    def spring_anchor(self, spring: int) -> list[float]: ...
    def solve_static(self, blocking: bool = True) -> dict[str, Any]:
        """iterations, residual, converged, wall_time, residual_history, preconditioner_setup,
        newton_iterations, newton_residuals, inverted_cells; ConvergenceError at the cap."""
    def solve_static_traced(self, reference: npt.ArrayLike, probe: Vec3) -> tuple[FloatArray, FloatArray, dict[str, Any]]: ...
    def solve_static_direct(self) -> float: ...
    def step(self, dt: float, blocking: bool = True) -> dict[str, Any]:
        """iterations, residual, converged, wall_time, time, preconditioner_setup,
        inverted_cells, phases, dofs, substeps, rejected, adapt. A failed attempt is
        retried in substeps; DivergenceError when every depth fails (ConvergenceError
        with strict), the state kept."""
    def memory(self) -> dict[str, float]:
        """Bytes held: body, discretization, operators, matrix_free, preconditioner,
        linearization, state, total, fine_cells, bytes_per_fine_cell (ask after a step)."""
    def energies(self) -> dict[str, float]:
        """kinetic, elastic, spring, gravity (J) of the last completed state."""
    def total_mass(self) -> float: ...
    def external_force(self) -> FloatArray: ...
    def residual_forces(self) -> FloatArray: ...
    def probe(self, points: npt.ArrayLike) -> FloatArray: ...
    def deformed_surface(self) -> FloatArray: ...
    # N_Rend (see octoflex.rendering): the surface truncated at a level, and for a camera.
    def surface_at_level(self, level: int) -> FloatArray:
        """float64 (n, 3): the surface from the field truncated at ``level`` (Nmax = deformed_surface)."""
    def surface_for_camera(
        self,
        camera: Any,
        tolerance_px: float = 0.5,
        hidden_level: int = 1,
        probe_level: int | None = None,
        backface_cos: float = 0.0,
        frustum_margin_px: float = 2.0,
    ) -> tuple[FloatArray, npt.NDArray[np.uint8], dict[str, Any]]:
        """(vertices float64 (n, 3), levels uint8 (n,), info); camera: octoflex.rendering.Camera or dict."""
    def system_triplets(self, mass: float = 0.0, stiffness: float = 1.0, springs: float = 0.0) -> tuple[IntArray, IntArray, FloatArray]: ...
    def set_multigrid(self, smoother_degree: int = 2, smoothing_range: float = 0.1, coarse_max_dofs: int = 1000, first_coarse_cycles: int = 0, local_smoothing_strain: float = 0.7) -> None: ...
    def invalidate_preconditioner(self) -> None: ...
    def operator_bytes(self) -> int: ...
    def preconditioner_bytes(self) -> int: ...

class World:
    """Several simulations stepped together, kept from passing through each other
    (contact between each body's surface vertices and the others' deformed surfaces)."""
    def __init__(self, bodies: list[Simulation] | None = None, friction: float = 0.0) -> None: ...
    def add(self, sim: Simulation) -> int: ...
    @property
    def bodies(self) -> list[Simulation]: ...
    def step(self, dt: float, blocking: bool = True) -> dict[str, Any]: ...
    def contacts(self) -> list[dict[str, Any]]: ...
    def set_contact(self, tolerance: float | None = None, stiffness_factor: float = 0.2, max_iterations: int = 50, force_tolerance: float = 1e-2) -> None: ...
    def set_friction(self, friction: float, a: int | None = None, b: int | None = None) -> None: ...
    def friction(self, a: int, b: int) -> float: ...
    def add_obstacle(self, name: str, shape: str, friction: float = 0.0, motion: Any = None, **params: Any) -> None: ...
    def __len__(self) -> int: ...

class HapticModel:
    """The last step's contact compliance of one obstacle: force(position) -> (3,) N felt by the tool."""
    def force(self, position: Vec3) -> list[float]: ...
    @property
    def points(self) -> int: ...
    @property
    def position(self) -> list[float]: ...

class AdaptiveParams:
    """Adaptive mechanical leaves (N_FE), passed as Simulation(..., adaptive=...): leaves
    between min_level and max_level refine where the recovered strain error (plus
    rate_time x its rate) exceeds refine_strain and merge below coarsen_strain (a merge
    only where it moves no node by more than coarsen_tolerance, m), every interval steps.
    None takes the body's default: min_level Nmax - 2, max_level Nmax, coarsen_tolerance
    2 % of the finest cell, fixed_level (the leaves crossing a fixed box) max_level - 1."""
    def __init__(
        self,
        min_level: int | None = None,
        max_level: int | None = None,
        refine_strain: float = 0.15,
        coarsen_strain: float = 0.04,
        rate_time: float = 0.05,
        coarsen_tolerance: float | None = None,
        max_changes: int = 2000,
        min_change_fraction: float = 0.02,
        interval: int = 5,
        coarse_material: str = "condensation",
        fixed_level: int | None = None,
    ) -> None: ...
    @property
    def min_level(self) -> int | None: ...
    @property
    def max_level(self) -> int | None: ...
    @property
    def refine_strain(self) -> float: ...
    @property
    def coarsen_strain(self) -> float: ...
    @property
    def rate_time(self) -> float: ...
    @property
    def coarsen_tolerance(self) -> float | None: ...
    @property
    def max_changes(self) -> int: ...
    @property
    def min_change_fraction(self) -> float: ...
    @property
    def interval(self) -> int: ...
    @property
    def coarse_material(self) -> str: ...
    @property
    def fixed_level(self) -> int | None: ...

def algorithm1_matrices(body: Body, material: Material, max_coefficients: int = 2000) -> tuple[FloatArray, FloatArray]: ...
def hierarchical_to_nodal(body: Body, coefficients: npt.ArrayLike) -> FloatArray: ...
def nodal_to_hierarchical(body: Body, values: npt.ArrayLike) -> FloatArray: ...
def _provoke_internal_error() -> None: ...
def machine_limits(triad_mib: float = 32.0, matmul_n: int = 1024, repeats: int = 10) -> dict[str, Any]:
    """STREAM-triad bandwidth (bytes/s) and dense-product FLOP rate of this machine, all threads."""
def kernel_benchmark(body: Body, material: Material, repeats: int = 20) -> dict[str, Any]:
    """Timings of the matrix-free and block-sparse operator applications and the sizes they
    read (octoflex.bench.kernels.kernel_model turns those into bytes and flops)."""
def matrix_free_apply(
    body: Body, material: Material, x: npt.ArrayLike, stiffness: float = 1.0, mass: float = 0.0
) -> tuple[FloatArray, FloatArray]:
    """(a K + b M) x for nodal x (n, 3): (matrix-free, assembled block-sparse)."""
