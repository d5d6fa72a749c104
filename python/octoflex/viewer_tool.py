"""The viewer's tool mode and its obstacles: a rigid sphere or capsule that follows the
mouse and presses the body through the contact solver, a floor, and a scene's own
``[[obstacle]]`` shapes drawn in the browser.

The tool is a ``"driven"`` obstacle of the simulation (see docs/contact.md). Left-press on
the tool and drag: viser reports the pointer on the camera-facing plane through the
pressed point of the tool (``MeshHandle.on_drag``), so the tool's reference point follows
the pointer on the parallel plane through itself, keeping the offset of the press. The
pointer only sets a *target*; before each step the simulation thread moves the tool
towards it by at most what the contact solver accepts in one step (it refuses an obstacle
moving more than one fine cell ``h`` near the body): half a cell near the body, more far
from it, where the step ``m`` keeps every surface vertex at a distance ``>= m + h`` from
the tool's end pose (``m <= 0.45 (d - h)`` with ``d`` the current clearance: the distance
is 1-Lipschitz in the translation). The velocity given with the pose is that step over
``dt`` (it only enters the friction's slip).

The force drawn (an arrow at the tool) and printed (N, in the statistics) is the force the
body exerts on the tool, ``sim.tool_force``: what a haptic device would render, pointing
away from the organ.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

TOOL = "tool"          # the tool's obstacle name ("viewer-tool" when a scene has a "tool")
FLOOR = "floor"        # the floor's obstacle name, likewise
SHAPES = ("sphere", "capsule")
_TOOL_COLOR = (70, 190, 90)
_ARROW_COLOR = (200, 0, 220)   # magenta: apart from the body, the fixed patch, the tool and the drag spring
_OBSTACLE_COLOR = (150, 160, 175)
# The CG cap with obstacles: the contact rows stiffen the step's operator, and with the
# viewer's 10 iterations a deep press stops above the 1e-2 retry residual and the step
# fails even in substeps (the tolerance, 1e-2, still ends the free steps early).
CONTACT_MIN_ITERATIONS = 40


def _unit(v) -> np.ndarray:
    v = np.asarray(v, float)
    n = float(np.linalg.norm(v))
    return v / n if n > 0 else v


def quaternion_z_to(axis) -> tuple[float, float, float, float]:
    """The rotation (w, x, y, z) taking +z onto the unit vector ``axis``."""
    a = _unit(axis)
    c = float(a[2])
    if c < -1 + 1e-12:
        return (0.0, 1.0, 0.0, 0.0)
    w = math.sqrt(0.5 * (1 + c))
    s = 0.5 / w                                   # (z x a) / (2 w) = (-a_y, a_x, 0) / (2 w)
    return (w, -a[1] * s, a[0] * s, 0.0)


def capsule_mesh(radius: float, length: float, subdivisions: int = 3):
    """A capsule along z centred at 0 (segment length ``length``), float32 (n, 3) and
    uint32 (m, 3): an icosphere whose halves are moved apart, the triangles crossing the
    equator stretched into the cylinder."""
    from .shapes import icosphere

    v, f = icosphere(subdivisions, radius)
    v = v.copy()
    v[:, 2] += np.where(v[:, 2] >= 0, 0.5 * length, -0.5 * length)
    return v.astype(np.float32), f.astype(np.uint32)


def drawable_obstacles(tables: list[dict], base_dir: Path) -> list[dict]:
    """A scene's ``[[obstacle]]`` tables for drawing: mesh files read (as
    :func:`octoflex.obstacles.add_all` reads them)."""
    from .io import read_surface

    out = []
    for t in tables:
        t = dict(t)
        if t.get("shape") == "mesh":
            path = Path(t["mesh"])
            if not path.is_absolute() and (base_dir / path).exists():
                path = base_dir / path
            t["vertices"], t["triangles"] = read_surface(path)
        out.append(t)
    return out


def segment_distance(points: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(n,) distances of points (n, 3) to the segment a-b."""
    ab = b - a
    t = np.clip((points - a) @ ab / max(float(ab @ ab), 1e-300), 0.0, 1.0)
    return np.linalg.norm(points - (a + t[:, None] * ab), axis=1)


@dataclass
class ToolGeometry:
    shape: str          # "sphere" | "capsule"
    radius: float       # m
    axis: np.ndarray    # capsule: unit axis (the segment is position +- half_length axis)
    half_length: float  # capsule: half the segment's length (m); 0 for a sphere

    def params(self, p: np.ndarray) -> dict:
        """The obstacle's parameters with its reference point at ``p``."""
        if self.shape == "sphere":
            return {"center": p.tolist(), "radius": self.radius}
        d = self.half_length * self.axis
        return {"a": (p - d).tolist(), "b": (p + d).tolist(), "radius": self.radius}

    def distance(self, points: np.ndarray, p: np.ndarray) -> np.ndarray:
        """(n,) signed distances (negative inside) of points (n, 3) to the tool at ``p``."""
        if self.shape == "sphere":
            return np.linalg.norm(points - p, axis=1) - self.radius
        d = self.half_length * self.axis
        return segment_distance(points, p - d, p + d) - self.radius


class ToolControl:
    """The tool, the floor and the drawn obstacles of one :class:`~octoflex.viewer.Viewer`.

    Methods named ``sim_*`` run on the simulation thread (they change the simulation);
    the drag callbacks only set :attr:`target`; :meth:`publish` runs on the publish thread.
    """

    def __init__(self, viewer, *, tool: str | None = None, radius: float | None = None,
                 floor: bool | None = None, obstacles: list[dict] | None = None, friction: float = 0.0):
        if tool is not None and tool not in SHAPES:
            from .errors import InputError

            raise InputError(f"tool must be one of {list(SHAPES)}, got {tool!r}")
        if radius is not None and not (math.isfinite(radius) and radius > 0):
            from .errors import InputError

            raise InputError(f"the tool radius must be a positive length in metres, got {radius!r}")
        self.viewer = viewer
        sim = viewer.sim
        self.h = float(viewer.body.cell_size(viewer.body.max_level))
        rest, tri = viewer._rest, viewer._tri
        edges = np.linalg.norm(rest[tri[:, [1, 2, 0]]] - rest[tri], axis=2)
        self.spacing = float(np.median(edges))
        g = np.asarray(sim.gravity, float)
        self.up = -_unit(g) if np.any(g) else np.array([0.0, 0.0, 1.0])
        self.obstacles = list(obstacles or [])        # the scene's tables, drawn
        taken = {t.get("name") for t in self.obstacles}
        self.tool_name = TOOL if TOOL not in taken else f"viewer-{TOOL}"
        self.floor_name = FLOOR if FLOOR not in taken else f"viewer-{FLOOR}"
        self.friction = float(friction)
        self.young = float(sim.material.young)        # for the arrow's scale (read here, not from the publish thread)
        self.default_radius = max(0.08 * viewer.size, 1.5 * self.spacing)
        self.geometry = self._geometry(tool or "sphere", radius or self.default_radius)
        self.enabled = tool is not None                # tool mode (else the mouse drags)
        has_plane = any(t.get("shape") == "plane" for t in self.obstacles)
        self.floor = bool(self.enabled and not has_plane) if floor is None else bool(floor)
        self.floor_point = self._floor_point()
        self.position = self.home_position()
        self.target = self.position.copy()
        self.installed = False                        # the tool obstacle is in the simulation
        self.floor_installed = False
        self.force = np.zeros(3)                      # on the tool (N), last step
        self.points = 0
        self.penetration = 0.0
        self.max_move = 0.0                           # largest single-step move so far (m)
        self.contacts: dict = {}                      # sim.contacts() of the last step
        self.dragging = False
        self._offset = np.zeros(3)
        self.handles: dict = {}

    # ------------------------------------------------------------ geometry

    def _geometry(self, shape: str, radius: float) -> ToolGeometry:
        """A sphere, or a capsule lying across the body's longest horizontal extent (a
        blunt bar pressing a line), half-length twice its radius."""
        if shape == "sphere":
            return ToolGeometry("sphere", float(radius), np.array([0.0, 0.0, 1.0]), 0.0)
        ext = self.viewer._rest.max(0) - self.viewer._rest.min(0)
        k = int(np.argmax(ext - 1e9 * (np.abs(np.eye(3) @ self.up) > 0.9)))   # longest axis not along up
        axis = np.cross(self.up, np.eye(3)[k])
        return ToolGeometry("capsule", float(radius), _unit(axis), 2.0 * float(radius))

    def _floor_point(self) -> np.ndarray:
        """A point of the floor: a quarter of the body's size below its lowest rest point.
        The demo organ hanging under gravity settles 0.15 of its size lower (it touches
        on its first swing only), so a press of the free end squeezes it against the
        floor while resting contact, which costs CG iterations every step, is avoided."""
        v = self.viewer._rest
        low = v[int(np.argmin(v @ self.up))]
        return self.viewer.center + ((low - self.viewer.center) @ self.up - 0.25 * self.viewer.size) * self.up

    def home_position(self) -> np.ndarray:
        """Above the body (against gravity), over 70 % of its longest horizontal extent
        (the defaults fix the first 18 % of the longest axis), a tenth of the body's size
        plus the radius above its highest point."""
        v = self.viewer._surface
        lo, hi = v.min(0), v.max(0)
        p = (lo + hi) / 2
        horiz = np.abs(self.up) < 0.9
        ext = np.where(horiz, hi - lo, -1.0)
        k = int(np.argmax(ext))
        p[k] = lo[k] + 0.7 * (hi[k] - lo[k])
        top = float((v @ self.up).max())
        return p + (top - p @ self.up + self.geometry.radius + 0.1 * self.viewer.size) * self.up

    # ------------------------------------------------------------ simulation thread

    def sim_setup(self) -> None:
        """Adds the floor and (in tool mode) the tool to the simulation."""
        self.sim_set_floor(self.floor)
        if self.enabled:
            self.sim_install()

    def _raise_cg_cap(self) -> None:
        sim = self.viewer.sim
        if sim.max_iterations < CONTACT_MIN_ITERATIONS:
            sim.max_iterations = CONTACT_MIN_ITERATIONS

    def sim_set_floor(self, on: bool) -> None:
        sim = self.viewer.sim
        if on and not self.floor_installed:
            self._raise_cg_cap()
            sim.add_obstacle(self.floor_name, "plane", friction=0.3, point=self.floor_point.tolist(), normal=self.up.tolist())
            self.floor_installed = True
        elif not on and self.floor_installed:
            sim.remove_obstacle(self.floor_name)
            self.floor_installed = False
        self.floor = on
        self.viewer._version += 1            # redrawn also while paused

    def sim_install(self) -> None:
        """Puts the tool into the simulation at its position, or home when it would start
        inside the body (the simulation refuses an obstacle deeper than a cell)."""
        from .errors import InputError

        sim = self.viewer.sim
        self._raise_cg_cap()
        if self.installed:
            sim.remove_obstacle(self.tool_name)
            self.installed = False
        try:
            sim.add_obstacle(self.tool_name, self.geometry.shape, friction=self.friction, motion="driven",
                             **self.geometry.params(self.position))
        except InputError:
            self.position = self.home_position()
            sim.add_obstacle(self.tool_name, self.geometry.shape, friction=self.friction, motion="driven",
                             **self.geometry.params(self.position))
        self.target = self.position.copy()
        self.installed = True

    def sim_uninstall(self) -> None:
        if self.installed:
            self.viewer.sim.remove_obstacle(self.tool_name)
            self.installed = False
        self.force, self.points, self.penetration = np.zeros(3), 0, 0.0

    def sim_set_mode(self, tool: bool) -> None:
        self.enabled = bool(tool)
        if tool:
            self.viewer._grab_end()        # a spring held from drag mode would stay
            self.sim_install()
        else:
            self.sim_uninstall()
        self.viewer._version += 1

    def sim_set_shape(self, shape: str, radius: float) -> None:
        self.geometry = self._geometry(shape, radius)
        if self.enabled:
            self.sim_install()
        self.viewer._tool_mesh_stale = True
        self.viewer._version += 1

    def sim_home(self) -> None:
        self.position = self.home_position()
        if self.enabled:
            self.sim_install()
        self.viewer._version += 1

    def step_limit(self, surface: np.ndarray) -> float:
        """The largest move of the tool in one step that the contact solver accepts, with
        a margin (see the module docstring)."""
        d = float(self.geometry.distance(surface, self.position).min())
        return max(0.5 * self.h, 0.45 * (d - self.h))

    def sim_before_step(self, dt: float, surface: np.ndarray) -> None:
        """Poses the tool for the end of the coming step: towards the target, clamped."""
        if not self.installed:
            return
        delta = np.asarray(self.target, float) - self.position
        n = float(np.linalg.norm(delta))
        limit = self.step_limit(surface)
        if n > limit:
            delta *= limit / n
        self.max_move = max(self.max_move, min(n, limit))
        self._next = self.position + delta
        self.viewer.sim.set_obstacle_pose(self.tool_name, self._next.tolist(), velocity=(delta / dt).tolist())

    def sim_after_step(self, stepped: bool) -> None:
        """Reads the contact reports of the step (or drops the pose of a refused one)."""
        sim = self.viewer.sim
        nxt = getattr(self, "_next", None)
        if self.installed and nxt is not None:
            if stepped:
                self.position = nxt
            else:           # the state was kept: so was the tool
                sim.set_obstacle_pose(self.tool_name, self.position.tolist(), velocity=[0.0, 0.0, 0.0])
        self._next = None
        if not stepped:
            return
        self.contacts = sim.contacts() if (self.installed or self.floor_installed or self.obstacles) else {}
        rep = self.contacts.get(self.tool_name) if self.installed else None
        if rep is None:
            self.force, self.points, self.penetration = np.zeros(3), 0, 0.0
        else:
            self.force = -np.asarray(rep["force"], float)       # on the tool = sim.tool_force(TOOL)
            self.points, self.penetration = int(rep["points"]), float(rep["max_penetration"])

    # ------------------------------------------------------------ mouse (viser's event loop)

    def drag(self, phase: str, start, end) -> None:
        """A drag of the tool's mesh: keeps the offset between the press and the tool's
        reference point, both on planes facing the camera."""
        if phase == "start":
            self._offset = self.position - np.asarray(start, float)
            self.dragging = True
        if phase in ("start", "update"):
            self.target = np.asarray(end, float) + self._offset
        else:
            self.dragging = False

    def move(self, target) -> None:
        """Programmatic target of the tool's reference point (m)."""
        self.target = np.asarray(target, float)

    # ------------------------------------------------------------ status and statistics

    def status(self) -> dict:
        f = self.force
        return {"enabled": self.enabled, "installed": self.installed, "shape": self.geometry.shape,
                "radius": self.geometry.radius, "position": self.position.tolist(), "target": np.asarray(self.target).tolist(),
                "force": f.tolist(), "force_norm": float(np.linalg.norm(f)), "points": self.points,
                "max_penetration": self.penetration, "max_move": self.max_move, "step_limit_near": 0.5 * self.h,
                "dragging": self.dragging, "floor": self.floor_installed}

    def stats_lines(self) -> list[str]:
        lines = []
        if self.enabled:
            g = self.geometry
            lines.append(f"**tool force {np.linalg.norm(self.force):.3g} N** ({g.shape}, r = {1000 * g.radius:.1f} mm; "
                         f"{self.points} points, penetration {1000 * self.penetration:.2f} mm)")
        others = [f"{n} {np.linalg.norm(r['force']):.3g} N" for n, r in self.contacts.items() if n != self.tool_name and r["points"]]
        if others:
            lines.append("contact: " + ", ".join(others))
        return lines

    # ------------------------------------------------------------ drawing (publish thread)

    def build_scene(self, scene) -> None:
        """The tool mesh, the force arrow, the floor grid and the scene's obstacles."""
        size = self.viewer.size
        self.handles["arrow"] = scene.add_arrows("/tool/force", np.zeros((1, 2, 3), np.float32), _ARROW_COLOR,
                                                  shaft_radius=0.008 * size, head_radius=0.02 * size,
                                                  head_length=0.04 * size, visible=False)
        self._make_tool_mesh(scene)
        self.handles["floor"] = self._plane(scene, "/obstacles/floor", self.floor_point, self.up, visible=self.floor)
        self._keyframed = []
        for t in self.obstacles:
            h = self._draw_table(scene, t)
            if h is not None and isinstance(t.get("motion"), list):
                self._keyframed.append((h, np.asarray(t["motion"], float)))

    def _make_tool_mesh(self, scene) -> None:
        old = self.handles.pop("tool", None)
        if old is not None:
            old.remove()
        g = self.geometry
        if g.shape == "sphere":
            from .shapes import icosphere

            v, f = icosphere(3, g.radius)
            v, f, wxyz = v.astype(np.float32), f.astype(np.uint32), (1.0, 0.0, 0.0, 0.0)
        else:
            v, f = capsule_mesh(g.radius, 2 * g.half_length)
            wxyz = quaternion_z_to(g.axis)
        h = scene.add_mesh_simple("/tool/shape", v, f, color=_TOOL_COLOR, wxyz=wxyz, position=tuple(self.position),
                                  visible=self.enabled, cast_shadow=False, receive_shadow=False)

        @h.on_drag("left")
        async def _(ev) -> None:
            self.drag(ev.phase, ev.start_position, ev.end_position)

        self.handles["tool"] = h
        self.viewer._tool_mesh_stale = False

    def _plane(self, scene, name, point, normal, visible=True):
        s = 2.0 * self.viewer.size
        return scene.add_grid(name, width=s, height=s, cell_size=s / 20, section_size=s / 4, plane_color=(200, 205, 215),
                              plane_opacity=0.35, wxyz=quaternion_z_to(normal), position=tuple(float(x) for x in point),
                              visible=visible)

    def _draw_table(self, scene, t: dict):
        """One scene obstacle, drawn at its initial pose (None for an unknown shape)."""
        name, shape = f"/obstacles/{t['name']}", t["shape"]
        kw = {"color": _OBSTACLE_COLOR, "cast_shadow": False, "receive_shadow": False}
        if shape == "plane":
            return self._plane(scene, name, t["point"], _unit(t["normal"]))
        if shape == "sphere":
            from .shapes import icosphere

            v, f = icosphere(3, float(t["radius"]))
            return scene.add_mesh_simple(name, v.astype(np.float32), f.astype(np.uint32), position=tuple(map(float, t["center"])), **kw)
        if shape == "capsule":
            a, b = np.asarray(t["a"], float), np.asarray(t["b"], float)
            v, f = capsule_mesh(float(t["radius"]), float(np.linalg.norm(b - a)))
            return scene.add_mesh_simple(name, v, f, wxyz=quaternion_z_to(b - a), position=tuple((a + b) / 2), **kw)
        if shape == "box":
            lo, hi = np.asarray(t["lo"], float), np.asarray(t["hi"], float)
            return scene.add_box(name, dimensions=tuple(hi - lo), position=tuple((lo + hi) / 2), color=_OBSTACLE_COLOR)
        if shape == "mesh" and "vertices" in t:
            v = np.asarray(t["vertices"], float)
            c = (v.min(0) + v.max(0)) / 2
            return scene.add_mesh_simple(name, (v - c).astype(np.float32), np.asarray(t["triangles"]).astype(np.uint32),
                                         position=tuple(c), side="double", **kw)
        return None

    def arrow_length(self, force: float) -> float:
        """Saturating: up to 0.2 of the body's size, half of that at ``F_ref = 0.1 E r²``
        (Hertz, ν = 0.4, gives that force for an indentation of about r / 6)."""
        f_ref = 0.1 * self.young * self.geometry.radius ** 2
        return 0.2 * self.viewer.size * force / (force + f_ref)

    def publish(self, scene, sim_time: float) -> None:
        """Moves the drawn tool, its arrow, the floor and keyframed obstacles."""
        if getattr(self.viewer, "_tool_mesh_stale", False):
            self._make_tool_mesh(scene)
        # Only what changed is set: every assignment is a message to every browser.
        h = self.handles["tool"]
        if h.visible != self.enabled:
            h.visible = self.enabled
        p = self.position
        if self.enabled and not np.array_equal(np.asarray(h.position, float), p.astype(np.float32)):
            h.position = tuple(float(x) for x in p)
        fn = float(np.linalg.norm(self.force))
        arrow = self.handles["arrow"]
        if self.enabled and fn > 0:
            d = _unit(self.force)          # from the tool's surface outwards
            pts = np.array([[p + d * self.geometry.radius, p + d * (self.geometry.radius + self.arrow_length(fn))]], np.float32)
            if not np.array_equal(pts, np.asarray(arrow.points)):
                arrow.points = pts
            if not arrow.visible:
                arrow.visible = True
        elif arrow.visible:
            arrow.visible = False
        floor = self.handles["floor"]
        if floor.visible != self.floor_installed:
            floor.visible = self.floor_installed
        for handle, k in self._keyframed:      # keyframes place the reference point (the drawn origin)
            q = tuple(float(np.interp(sim_time, k[:, 0], k[:, c])) for c in (1, 2, 3))
            if not np.allclose(np.asarray(handle.position, float), q, rtol=0, atol=1e-7):
                handle.position = q

    # ------------------------------------------------------------ GUI (viser's threads)

    def build_gui(self, gui) -> None:
        """The "Tool" folder: the mouse mode, the tool's shape and radius, the floor, home."""
        v = self.viewer
        with gui.add_folder("Tool"):
            mode = gui.add_dropdown("Mouse", ["drag", "tool"], initial_value="tool" if self.enabled else "drag",
                                    hint="drag: a spring pulls the pressed point; tool: drag the green tool to press the body")
            shape = gui.add_dropdown("Tool shape", list(SHAPES), initial_value=self.geometry.shape)
            radius = gui.add_number("Tool radius (m)", round(self.geometry.radius, 6), min=1e-6,
                                    step=round(self.geometry.radius / 10, 6))
            floor = gui.add_checkbox("Floor", self.floor, hint="a plane under the body (friction 0.3)")
            home = gui.add_button("Tool home", hint="put the tool back above the body")

            @mode.on_update
            def _(_) -> None:
                on = mode.value == "tool"
                v.submit(lambda: self.sim_set_mode(on))

            def set_shape(_=None) -> None:
                s, r = shape.value, float(radius.value)
                v.submit(lambda: self.sim_set_shape(s, r))

            shape.on_update(set_shape)
            radius.on_update(set_shape)

            @floor.on_update
            def _(_) -> None:
                on = bool(floor.value)
                v.submit(lambda: self.sim_set_floor(on))

            @home.on_click
            def _(_) -> None:
                v.submit(self.sim_home)
        self.gui = {"mode": mode, "shape": shape, "radius": radius, "floor": floor, "home": home}
