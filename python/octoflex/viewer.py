"""Interactive browser viewer: the body moves live and is dragged with the mouse.

``octoflex view`` starts a `viser <https://viser.studio>`_ server (a maintained Python
3-D web viewer that ships its own three.js client, so there is no hand-written WebGL
here) and prints its address. Three threads share one :class:`Viewer`:

* the **simulation thread** owns the :class:`~octoflex.Simulation`: every change (drag,
  controls, reset, one step) is a command queued to it and run between two steps, so the
  GIL-free ``sim.step`` never races with a mutation. Steps are paced so that simulated
  time follows wall time; when a step takes longer than ``dt`` the statistics say the
  run is slower than real time (and by how much) instead of accumulating a backlog.
* the **publish thread** sends the deformed surface (and the live overlays) to the
  browsers at up to 30 frames per second, whatever the step rate.
* viser's own server thread runs the websocket and the GUI callbacks.

Dragging uses viser's scene-node drag events (``MeshHandle.on_drag``): the browser
ray-casts the press onto the surface mesh (``start_position``, a world point on the
surface), then reports the pointer on the camera-aligned plane through that point
(``end_position``) about 20 times a second until release. On ``start`` the nearest
surface vertex of the *deformed* surface is grabbed with a spring
(``add_surface_spring``, one preconditioner rebuild); ``update`` only moves the spring's
target (``set_spring_target``, no rebuild); ``end`` removes the spring. Left-drag on the
body grabs it; left-drag on empty space orbits the camera.
"""

from __future__ import annotations

import math
import queue
import threading
import time
from collections import deque
from dataclasses import dataclass, field
from typing import Any, Callable

import numpy as np

from . import BASES, Body, Material, Simulation

# Edges of a hexahedron in the local corner order ix + 2 iy + 4 iz.
_EDGES = np.array([(0, 1), (2, 3), (4, 5), (6, 7), (0, 2), (1, 3), (4, 6), (5, 7), (0, 4), (1, 5), (2, 6), (3, 7)])
_CORNERS = np.array([(i & 1, (i >> 1) & 1, (i >> 2) & 1) for i in range(8)], float)
_BODY_COLOR = (222, 140, 120)
_FIXED_COLOR = (40, 90, 230)
_LEVEL_COLORS = np.array([(31, 119, 180), (255, 127, 14), (44, 160, 44), (214, 39, 40), (148, 103, 189),
                          (140, 86, 75), (227, 119, 194), (127, 127, 127), (188, 189, 34), (23, 190, 207)], np.uint8)


def demo_viewer_simulation(max_level: int = 5, gravity: bool = True) -> Simulation:
    """The built-in organ of ``octoflex demo``, fixed at one end (no scripted spring: the
    mouse pulls it), with the fast interactive solver (multigrid, 1e-2, 10 iterations)."""
    from .shapes import organ

    v, f = organ(4)
    return default_simulation(Body.from_mesh(v, f, max_level=max_level), gravity=gravity)


def default_simulation(body: Body, gravity: bool = True, young: float = 3e4) -> Simulation:
    """Sensible defaults for a bare mesh: soft tissue (E = 30 kPa, nu = 0.4, 1000 kg/m^3,
    damped), fixed over the first 18 % of its longest axis, gravity along -z."""
    mat = Material(young=young, poisson=0.4, density=1000.0, rayleigh_stiffness=0.005, rayleigh_mass=2.0)
    sim = Simulation(body, mat, basis="multigrid", tolerance=1e-2, max_iterations=10,
                     gravity=[0.0, 0.0, -9.81] if gravity else [0.0, 0.0, 0.0])
    v = body.surface_vertices
    lo, hi = v.min(0), v.max(0)
    ax = int(np.argmax(hi - lo))
    blo, bhi = lo - 1.0, hi + 1.0
    bhi[ax] = lo[ax] + 0.18 * (hi[ax] - lo[ax])
    sim.fix_box(blo.tolist(), bhi.tolist())
    return sim


def _cube_segments(corners: np.ndarray) -> np.ndarray:
    """(n, 8, 3) cell corners -> (12 n, 2, 3) edge segments."""
    return corners[:, _EDGES].reshape(-1, 2, 3)


def _vertex_normals(v: np.ndarray, f: np.ndarray) -> np.ndarray:
    n = np.zeros_like(v)
    fn = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
    for k in range(3):
        np.add.at(n, f[:, k], fn)
    return n / np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-30)


@dataclass
class _Grab:
    vertex: int
    spring: int
    start: np.ndarray          # the vertex position when grabbed
    target: np.ndarray
    peak: float = 0.0          # largest movement while held


@dataclass
class _Stats:
    steps: int = 0
    window: deque = field(default_factory=lambda: deque(maxlen=400))   # (wall, sim time, step seconds)
    last: dict = field(default_factory=dict)
    error: str = ""


class Viewer:
    """A live simulation in the browser. ``Viewer(sim).start()`` returns at once (server
    and threads run in the background); :meth:`serve_forever` blocks; :meth:`close`
    stops everything. :meth:`status` is the machine-readable state (used by the tests)."""

    def __init__(self, sim: Simulation, *, dt: float = 0.01, host: str = "127.0.0.1", port: int = 8080,
                 title: str = "octoflex", drag_stiffness: float | None = None, fps: float = 30.0, verbose: bool = False):
        self.sim = sim
        self.body = sim.body
        self.dt = float(dt)
        self.host, self.port, self.title, self.verbose = host, port, title, verbose
        self.fps = float(fps)          # surface updates sent to the browsers per second (at most)
        self.paused = False
        self.realtime = True
        self._rest = np.asarray(self.body.surface_vertices, float)
        self._tri = np.asarray(self.body.surface_triangles, np.int64)
        lo, hi = self._rest.min(0), self._rest.max(0)
        self.center, self.size = (lo + hi) / 2, float((hi - lo).max())
        self.drag_stiffness = float(drag_stiffness or 0.05 * sim.material.young * self.size)
        g = list(sim.gravity)
        self._gravity_on = bool(np.any(g))
        self._gravity = g if self._gravity_on else [0.0, 0.0, -9.81]
        self._cmds: queue.SimpleQueue[Callable[[], Any]] = queue.SimpleQueue()
        self._stop = threading.Event()
        self._surface = sim.deformed_surface()
        self._displacement = sim.displacement
        self._version = 0
        self._grab: _Grab | None = None
        self._drag_target: np.ndarray | None = None
        self._last_grab: dict | None = None
        self._stats = _Stats()
        # Read by other threads: sim attributes are only touched on the simulation thread
        # (a step holds the simulation mutably, so reading it elsewhere would raise).
        self._cache = {"time": sim.time, "dofs": sim.dofs, "basis": sim.basis}
        self._fine_cells = len(self.body.cells(self.body.max_level))
        # The mechanical leaves as the core gives them: their edges over their corner nodes
        # (refreshed on the simulation thread after each step when the overlay is on).
        self._leaf_edges = sim.leaf_edges()
        self._corners = sim.corner_positions()
        self._leaves = len(sim.leaves()[0])
        self._adaptive = sim.adaptive is not None
        self._single_steps = 0
        self.grabs = 0                   # drags started (a browser's, or grab())
        # Passes of the simulation loop that saw `paused` and did not step: a test waits on
        # this count (the loop went round N times paused) instead of sleeping a wall time.
        self.paused_passes = 0
        self.slow = False            # True while steps cannot keep up with wall time
        self.camera: dict | None = None
        # N_Rend: the surface shown is evaluated for the (last reporting) browser camera.
        self.nrend = True                # toggle ("Camera N_Rend" in Overlays)
        self.nrend_tolerance_px = 0.5    # on-screen tolerance of the level choice
        self._nrend: dict | None = None  # statistics of the last camera surface
        self._shown = self._surface      # what the browsers get (camera surface or full)
        self._camera_version = 0
        self._shown_camera = -1
        self.server = None
        self._threads: list[threading.Thread] = []
        self._fixed_nodes = sim.fixed_mask().any(axis=1)
        self._fixed_node_positions = sim.node_positions()[self._fixed_nodes]
        self._fixed_vertices = sim.fixed_surface_vertices()

    # ------------------------------------------------------------ geometry helpers

    def render_camera(self):
        """The browser camera as an :class:`octoflex.rendering.Camera` (None before a
        browser reports one). viser's fov is vertical, in radians."""
        c = self.camera
        if not c:
            return None
        from .rendering import Camera

        h = float(c.get("image_height") or 0) or 720.0
        w = float(c.get("image_width") or 0) or h * float(c.get("aspect") or 1.0)
        return Camera(position=c["position"], look_at=c["look_at"], up=c.get("up", (0.0, 0.0, 1.0)),
                      fov_y_degrees=math.degrees(float(c["fov"])), height_px=h, width_px=w)

    def render_level(self) -> int:
        """The finest octree level the shown surface uses (N_Rend): the camera-chosen
        levels when "Camera N_Rend" is on and a browser reported its camera, else Nmax.
        Per-vertex levels and the work saved are in :meth:`render_statistics`."""
        if self.nrend and self._nrend is not None:
            return int(self._nrend["max_level_used"])
        return self.body.max_level

    def render_statistics(self) -> dict | None:
        """The last camera surface: levels used, vertices at Nmax, visible vertices, work
        saved (hierarchical coefficient reads) and its time; None when N_Rend is off."""
        return self._nrend if self.nrend else None

    def _update_shown(self) -> None:
        """On the simulation thread: the surface the browsers get, for the current camera."""
        cam = self.render_camera() if self.nrend else None
        self._shown_camera = self._camera_version
        if cam is None:
            self._shown = self._surface
            self._nrend = None
            return
        try:
            verts, levels, info = self.sim.surface_for_camera(cam, tolerance_px=self.nrend_tolerance_px)
        except Exception as e:  # a degenerate browser camera must not stop the run
            self._stats.error = f"N_Rend: {type(e).__name__}: {e}"
            self._shown, self._nrend = self._surface, None
            return
        self._shown = verts
        self._nrend = {"min_level_used": int(levels.min()), "max_level_used": int(levels.max()),
                       "at_full_level": int(info["at_full_level"]), "vertices": int(info["vertices"]),
                       "visible": int(info["visible_count"]), "work_saved": float(info["work_saved"]),
                       "seconds": float(info["total_seconds"]), "per_level": list(info["per_level"])}

    def _edges(self, lev: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Unique edges of the active cells of a level: (cell, corner a, corner b), each
        edge shared by neighbouring cells drawn once."""
        cache = self.__dict__.setdefault("_edge_cache", {})
        if lev not in cache:
            c = self.body.cells(lev).astype(np.int64)
            m = (1 << lev) + 2
            ids = ((c[:, None, 0] + _CORNERS[None, :, 0].astype(np.int64)) * m
                   + c[:, None, 1] + _CORNERS[None, :, 1].astype(np.int64)) * m + c[:, None, 2] + _CORNERS[None, :, 2].astype(np.int64)
            a, b = ids[:, _EDGES[:, 0]], ids[:, _EDGES[:, 1]]          # (n, 12)
            key = np.minimum(a, b) * (m ** 3) + np.maximum(a, b)
            _, first = np.unique(key.ravel(), return_index=True)
            cell, e = np.divmod(first, 12)
            cache[lev] = (cell, _EDGES[e, 0], _EDGES[e, 1])
        return cache[lev]

    def _octree_segments(self, mode: str, level: int, color_by: str):
        body = self.body
        L = body.max_level
        origin = np.asarray(body.root[0])
        levels = range(L + 1) if mode == "all levels" else [L if mode.startswith("mechanical") else level]
        segs, cols = [], []
        for lev in levels:
            c = body.cells(lev)
            if len(c) == 0:
                continue
            if lev == L and mode != "all levels":      # the mechanical leaves, deformed
                e = self._leaf_edges
                s = np.stack([self._corners[e[:, 0]], self._corners[e[:, 1]]], axis=1)
                col = np.asarray(_LEVEL_COLORS[e[:, 2] % len(_LEVEL_COLORS)])
                segs.append(s)
                cols.append(np.repeat(col[:, None, :], 2, axis=1))
                continue
            corners = origin + (c[:, None, :] + _CORNERS[None]) * body.cell_size(lev)
            cell, ea, eb = self._edges(lev)
            s = np.stack([corners[cell, ea], corners[cell, eb]], axis=1)
            if color_by == "fill ratio":
                import matplotlib

                rgb = (np.asarray(matplotlib.colormaps["viridis"](np.clip(body.fill(lev), 0, 1)))[:, :3] * 255).astype(np.uint8)
                col = rgb[cell]
            else:
                col = np.broadcast_to(_LEVEL_COLORS[lev % len(_LEVEL_COLORS)], (len(s), 3))
            segs.append(s)
            cols.append(np.repeat(col[:, None, :], 2, axis=1))
        if not segs:
            return np.zeros((0, 2, 3), np.float32), np.zeros((0, 2, 3), np.uint8)
        return np.concatenate(segs).astype(np.float32), np.concatenate(cols).astype(np.uint8)

    # ------------------------------------------------------------ simulation thread

    def submit(self, fn: Callable[[], Any]) -> None:
        """Runs ``fn()`` on the simulation thread between two steps."""
        self._cmds.put(fn)

    def _drain(self) -> None:
        while True:
            try:
                fn = self._cmds.get_nowait()
            except queue.Empty:
                return
            try:
                fn()
                self._stats.error = ""
            except Exception as e:  # a bad control value must not kill the thread
                self._stats.error = f"{type(e).__name__}: {e}"
            self._cache = {"time": self.sim.time, "dofs": self.sim.dofs, "basis": self.sim.basis}

    def _step(self) -> None:
        sim = self.sim
        if self._grab is not None and self._drag_target is not None:
            self._grab.target = self._drag_target
            sim.set_spring_target(self._grab.spring, self._grab.target.tolist())
        t0 = time.perf_counter()
        info = sim.step(self.dt)
        wall = time.perf_counter() - t0
        surf = sim.deformed_surface()
        self._displacement = sim.displacement
        if info.get("adapt") or info.get("dofs", self._cache["dofs"]) != self._cache["dofs"]:
            self._refresh_leaves()
        if getattr(self, "_octree_key", None) is not None and self._octree_key[0] == "mechanical leaves":
            self._corners = sim.corner_positions()
        self._surface = surf
        self._update_shown()
        self._version += 1
        st = self._stats
        st.steps += 1
        st.last = info
        self._cache = dict(self._cache, time=sim.time, dofs=info.get("dofs", sim.dofs))
        st.window.append((time.perf_counter(), sim.time, wall, info["iterations"], info["residual"]))
        if self._grab is not None:
            self._grab.peak = max(self._grab.peak, float(np.linalg.norm(surf[self._grab.vertex] - self._grab.start)))

    def _sim_loop(self) -> None:
        anchor_wall, anchor_sim = time.perf_counter(), self.sim.time
        while not self._stop.is_set():
            self._drain()
            if self._single_steps > 0:
                self._single_steps -= 1
                self._step()
                anchor_wall, anchor_sim = time.perf_counter(), self.sim.time
                continue
            if self.paused:
                if self.nrend and self._shown_camera != self._camera_version:
                    self._update_shown()        # the camera moved: new levels, same state
                    self._version += 1
                time.sleep(0.01)
                anchor_wall, anchor_sim = time.perf_counter(), self.sim.time
                self.slow = False
                self.paused_passes += 1
                continue
            now = time.perf_counter()
            ahead = (self.sim.time - anchor_sim) - (now - anchor_wall)
            if self.realtime and ahead > 0:
                time.sleep(min(ahead, 0.005))
                continue
            if ahead < -0.2:          # more than 200 ms behind: drop the backlog, say so
                self.slow = True
                anchor_wall, anchor_sim = now, self.sim.time
            elif ahead > -0.5 * self.dt:
                self.slow = False
            self._step()

    # ------------------------------------------------------------ drag (commands)

    def _grab_start(self, point: np.ndarray, target: np.ndarray) -> None:
        if self._grab is not None:
            self._grab_end()
        surf = self._surface
        v = int(np.argmin(np.linalg.norm(surf - point, axis=1)))
        spring = self.sim.add_surface_spring(v, target.tolist(), self.drag_stiffness)
        self._grab = _Grab(vertex=v, spring=spring, start=surf[v].copy(), target=target.copy())
        self._drag_target = target.copy()
        self.grabs += 1
        self._refresh_leaves()      # (adaptive leaves refine around a new spring at once)

    def _refresh_leaves(self) -> None:
        """After the leaves changed: their edges and corners, the held surface and the DOF
        count (simulation thread)."""
        sim = self.sim
        self._leaf_edges = sim.leaf_edges()
        self._corners = sim.corner_positions()
        self._leaves = len(sim.leaves()[0])
        self._fixed_vertices = sim.fixed_surface_vertices()
        self._cache = dict(self._cache, dofs=sim.dofs)

    def _grab_end(self) -> None:
        g = self._grab
        if g is None:
            return
        self.sim.remove_spring(g.spring)
        self._last_grab = {"vertex": g.vertex, "start": g.start.tolist(), "target": g.target.tolist(),
                           "peak_displacement": g.peak, "released_at": self.sim.time}
        self._grab = None
        self._drag_target = None

    def grab(self, point, target) -> None:
        """Programmatic drag start (the browser path is :meth:`_on_drag`)."""
        self.submit(lambda: self._grab_start(np.asarray(point, float), np.asarray(target, float)))

    def move(self, target) -> None:
        self._drag_target = np.asarray(target, float)

    def release(self) -> None:
        self.submit(self._grab_end)

    # ------------------------------------------------------------ status

    def status(self) -> dict:
        """Machine-readable state: time, steps, rates, the grab, the last released grab."""
        w = list(self._stats.window)
        now = time.perf_counter()
        recent = [x for x in w if now - x[0] <= 1.0]
        sps = len(recent) / min(1.0, max(1e-9, now - recent[0][0])) if len(recent) > 1 else 0.0
        mean_step = float(np.mean([x[2] for x in w[-50:]])) if w else 0.0
        if len(recent) > 1 and recent[-1][0] > recent[0][0]:
            rt = (recent[-1][1] - recent[0][1]) / (recent[-1][0] - recent[0][0])
        else:
            rt = 0.0
        surf = self._surface
        g = self._grab
        grab = None
        if g is not None:
            grab = {"vertex": g.vertex, "start": g.start.tolist(), "target": g.target.tolist(),
                    "position": surf[g.vertex].tolist(), "peak_displacement": g.peak}
        last = self._last_grab
        if last is not None:
            last = dict(last, position=surf[last["vertex"]].tolist())
        return {
            "time": self._cache["time"], "steps": self._stats.steps, "paused": self.paused, "dt": self.dt,
            "steps_per_second": sps, "step_seconds": mean_step, "realtime_factor": rt, "slower_than_realtime": self.slow,
            "iterations": self._stats.last.get("iterations"), "residual": self._stats.last.get("residual"),
            "dofs": self._cache["dofs"], "basis": self._cache["basis"], "grab": grab, "last_grab": last,
            "adaptive": self._adaptive, "leaves": self._leaves, "leaf_levels": self._leaf_levels(),
            "clients": len(self.server.get_clients()) if self.server else 0, "camera": self.camera,
            "error": self._stats.error, "max_displacement": float(np.linalg.norm(surf - self._rest, axis=1).max()),
            "nrend": self.render_statistics(), "grabs": self.grabs,
        }

    def _leaf_levels(self) -> str:
        """The levels of the leaves shown ("4-6"), from their edges."""
        lv = self._leaf_edges[:, 2] if len(self._leaf_edges) else np.zeros(1, np.int64)
        lo, hi = int(lv.min()), int(lv.max())
        return f"{lo}" if lo == hi else f"{lo}-{hi}"

    def _stats_markdown(self) -> str:
        s = self.status()
        L = self.body.max_level
        fine = self._fine_cells
        if s["paused"]:
            pace = "paused"
        elif s["slower_than_realtime"]:
            pace = f"**slower than real time**: {s['realtime_factor']:.2f}x (a step takes {1000 * s['step_seconds']:.1f} ms, dt = {1000 * self.dt:.1f} ms)"
        else:
            pace = f"real time ({s['realtime_factor']:.2f}x)"
        res = s["residual"]
        lines = [
            f"**{s['steps_per_second']:.0f} steps/s** &nbsp; step {1000 * s['step_seconds']:.1f} ms",
            f"{pace}",
            f"CG iterations {s['iterations'] if s['iterations'] is not None else '-'}, residual {res:.1e}" if res is not None else "CG: -",
            (f"DOFs {s['dofs']} &nbsp; {s['leaves']} adaptive leaves (levels {s['leaf_levels']}) &nbsp; basis {s['basis']}"
             if s["adaptive"] else f"DOFs {s['dofs']} &nbsp; {fine} leaves at level {L} &nbsp; basis {s['basis']}"),
            f"t = {s['time']:.2f} s, N_Rend = {self.render_level()}",
        ]
        nr = s["nrend"]
        if nr is not None:
            lines.append(f"N_Rend (camera): levels {nr['min_level_used']}–{nr['max_level_used']}, {nr['at_full_level']} of "
                         f"{nr['vertices']} vertices at Nmax, {nr['visible']} visible; work saved {100 * nr['work_saved']:.0f} %, "
                         f"{1000 * nr['seconds']:.2f} ms")
        elif not self.nrend:
            lines.append("N_Rend: off (full level everywhere)")
        if s["grab"]:
            lines.append(f"dragging vertex {s['grab']['vertex']} (spring {self.drag_stiffness:.3g} N/m)")
        if s["error"]:
            lines.append(f"<span style='color:#c00'>{s['error']}</span>")
        return "  \n".join(lines)

    # ------------------------------------------------------------ server, scene, GUI

    @property
    def home_camera(self) -> np.ndarray:
        """The initial camera position (looking at the body's centre, +z up)."""
        return self.center + self.size * np.array([0.25, -0.95, 0.5])

    def reset_camera(self) -> None:
        """Puts every connected browser's camera back to the initial view."""
        for client in self.server.get_clients().values():
            with client.atomic():
                client.camera.up_direction = (0.0, 0.0, 1.0)
                client.camera.look_at = tuple(self.center)
                client.camera.position = tuple(self.home_camera)

    @property
    def url(self) -> str:
        host = self.host if self.host not in ("0.0.0.0", "::") else "127.0.0.1"
        return f"http://{host}:{self.server.get_port() if self.server else self.port}"

    def start(self) -> "Viewer":
        from ._optional import require

        viser = require("viser", "viewer", "the browser viewer (octoflex view)")

        self.server = server = viser.ViserServer(host=self.host, port=self.port, label=self.title, verbose=self.verbose)
        server.scene.set_up_direction("+z")
        cam = server.initial_camera
        cam.look_at = tuple(self.center)
        cam.position = tuple(self.home_camera)
        cam.near = self.size * 0.01
        cam.far = self.size * 100
        self._build_scene()
        self._build_gui()

        @server.on_client_connect
        def _(client) -> None:
            @client.camera.on_update
            def _(c) -> None:
                pos, at = np.asarray(c.position), np.asarray(c.look_at)
                self.camera = {"position": pos.tolist(), "look_at": at.tolist(), "fov": float(c.fov),
                               "aspect": float(c.aspect), "distance": float(np.linalg.norm(pos - self.center)),
                               "up": [float(x) for x in c.up_direction],
                               "image_height": int(getattr(c, "image_height", 0) or 0),
                               "image_width": int(getattr(c, "image_width", 0) or 0)}
                self._camera_version += 1

        for target in (self._sim_loop, self._publish_loop):
            t = threading.Thread(target=target, daemon=True, name=f"octoflex-{target.__name__}")
            t.start()
            self._threads.append(t)
        return self

    def _build_scene(self) -> None:
        sc = self.server.scene
        f32 = np.float32
        self.mesh = sc.add_mesh_simple("/body", self._surface.astype(f32), self._tri.astype(np.uint32),
                                       color=_BODY_COLOR, flat_shading=False, side="double",
                                       cast_shadow=False, receive_shadow=False)
        self.wire = sc.add_mesh_simple("/wireframe", self._surface.astype(f32), self._tri.astype(np.uint32),
                                       color=(30, 30, 30), wireframe=True, visible=False,
                                       cast_shadow=False, receive_shadow=False)
        h = self._h = self.body.cell_size(self.body.max_level)
        fv = self._fixed_vertices
        # The fixed patch holds only its own vertices (they hardly move): it is sent again
        # only when they moved by a visible amount, not with every frame to every browser.
        fixed_tri = self._tri[fv[self._tri].all(axis=1)]
        self._fixed_idx, inverse = np.unique(fixed_tri, return_inverse=True)
        self._fixed_tri = inverse.reshape(fixed_tri.shape)
        self._fixed_normals = (_vertex_normals(self._rest, self._tri) * (0.15 * h))[self._fixed_idx]
        self._fixed_sent = self._surface[self._fixed_idx]
        self.fixed_patch = None
        if len(self._fixed_tri):
            self.fixed_patch = sc.add_mesh_simple("/fixed/surface", (self._fixed_sent + self._fixed_normals).astype(f32),
                                                  self._fixed_tri.astype(np.uint32), color=_FIXED_COLOR, side="double",
                                                  cast_shadow=False, receive_shadow=False)
        npos = self._fixed_node_positions
        self.fixed_points = sc.add_point_cloud("/fixed/nodes", npos.astype(f32), _FIXED_COLOR, point_size=0.25 * h,
                                               point_shape="circle", visible=False)
        self.spring_line = sc.add_line_segments("/drag/spring", np.zeros((1, 2, 3), f32), (250, 190, 0),
                                                thickness=4.0, thickness_units="screen", visible=False)
        self.target_marker = sc.add_icosphere("/drag/target", radius=0.02 * self.size, color=(250, 190, 0), visible=False,
                                              cast_shadow=False, receive_shadow=False)
        self.octree = None
        self._octree_key = None

        @self.mesh.on_drag("left")
        async def _on_drag(ev) -> None:
            # async: run on viser's event loop in order (start, update..., end).
            if ev.phase == "start":
                p, q = np.asarray(ev.start_position, float), np.asarray(ev.end_position, float)
                self._drag_target = q
                self.submit(lambda: self._grab_start(p, q))
            elif ev.phase == "update":
                self._drag_target = np.asarray(ev.end_position, float)
            else:
                self.submit(self._grab_end)

    def _build_gui(self) -> None:
        gui = self.server.gui
        sim = self.sim
        with gui.add_folder("Statistics"):
            self.stats_md = gui.add_markdown("starting...")
        with gui.add_folder("Run"):
            pause = gui.add_button("Pause", icon=None)
            step = gui.add_button("One step")
            reset = gui.add_button("Reset")
            home = gui.add_button("Reset view")
            realtime = gui.add_checkbox("Real-time pacing", True, hint="off: step as fast as the machine can")

            @pause.on_click
            def _(_) -> None:
                self.paused = not self.paused
                pause.label = "Resume" if self.paused else "Pause"

            @step.on_click
            def _(_) -> None:
                self.paused = True
                pause.label = "Resume"
                self._single_steps += 1

            @reset.on_click
            def _(_) -> None:
                def do() -> None:
                    self._grab_end()
                    sim.reset()
                    self._surface = sim.deformed_surface()
                    self._displacement = sim.displacement
                    self._update_shown()
                    self._version += 1
                self.submit(do)

            @home.on_click
            def _(_) -> None:
                self.reset_camera()

            @realtime.on_update
            def _(_) -> None:
                self.realtime = bool(realtime.value)

        m = sim.material
        with gui.add_folder("Material"):
            young = gui.add_number("Young's modulus (Pa)", float(m.young), min=1.0, step=1000.0)
            poisson = gui.add_slider("Poisson ratio", min=0.0, max=0.49, step=0.01, initial_value=float(m.poisson))
            damp_m = gui.add_slider("Damping (mass, 1/s)", min=0.0, max=20.0, step=0.1, initial_value=float(m.rayleigh_mass))
            damp_k = gui.add_slider("Damping (stiffness, s)", min=0.0, max=0.05, step=0.0005, initial_value=float(m.rayleigh_stiffness))
            density = gui.add_number("Density (kg/m^3)", float(m.density), min=1.0, step=50.0)
            gravity = gui.add_checkbox("Gravity", self._gravity_on)
            drag_k = gui.add_number("Drag spring (N/m)", round(self.drag_stiffness, 4), min=1e-6, step=self.drag_stiffness / 10)

            def set_material(_=None) -> None:
                mat = Material(young=float(young.value), poisson=float(poisson.value), density=float(density.value),
                               rayleigh_stiffness=float(damp_k.value), rayleigh_mass=float(damp_m.value))
                self.submit(lambda: setattr(sim, "material", mat))

            for h in (young, poisson, damp_m, damp_k, density):
                h.on_update(set_material)

            @gravity.on_update
            def _(_) -> None:
                g = self._gravity if gravity.value else [0.0, 0.0, 0.0]
                self.submit(lambda: setattr(sim, "gravity", g))

            @drag_k.on_update
            def _(_) -> None:
                self.drag_stiffness = float(drag_k.value)

        with gui.add_folder("Solver"):
            basis = gui.add_dropdown("Basis / solver", list(BASES), initial_value=sim.basis)
            iters = gui.add_slider("Iterations per step (max)", min=1, max=200, step=1, initial_value=int(min(200, sim.max_iterations)))
            tols = ["1e-1", "1e-2", "1e-3", "1e-4", "1e-6", "1e-8"]
            cur = f"1e-{int(round(-math.log10(sim.tolerance)))}" if 0 < sim.tolerance < 1 else "1e-2"
            tol = gui.add_dropdown("CG tolerance (relative)", tols, initial_value=cur if cur in tols else "1e-2")
            dt = gui.add_slider("Time step (ms)", min=1.0, max=50.0, step=1.0, initial_value=round(1000 * self.dt))

            @basis.on_update
            def _(_) -> None:
                b = basis.value
                self.submit(lambda: setattr(sim, "basis", b))

            @iters.on_update
            def _(_) -> None:
                n = int(iters.value)
                self.submit(lambda: setattr(sim, "max_iterations", n))

            @tol.on_update
            def _(_) -> None:
                t = float(tol.value)
                self.submit(lambda: setattr(sim, "tolerance", t))

            @dt.on_update
            def _(_) -> None:
                self.dt = float(dt.value) / 1000.0

        with gui.add_folder("Overlays"):
            octree = gui.add_dropdown("Octree cells", ["off", "mechanical leaves", "active cells of level", "all levels"],
                                      initial_value="off")
            level = gui.add_slider("Level", min=0, max=self.body.max_level, step=1, initial_value=self.body.max_level)
            color = gui.add_dropdown("Colour cells by", ["level", "fill ratio"], initial_value="level")
            wire = gui.add_checkbox("Surface wireframe", False)
            fixed = gui.add_checkbox("Fixed region", True, hint="fixed surface patch (blue); the fixed nodes as points")
            nodes = gui.add_checkbox("Fixed nodes", False)
            nrend = gui.add_checkbox("Camera N_Rend", self.nrend,
                                     hint="evaluate the surface per vertex at the level the camera needs (within the tolerance)")
            nrend_tol = gui.add_slider("N_Rend tolerance (px)", min=0.1, max=5.0, step=0.1, initial_value=self.nrend_tolerance_px)

            def set_nrend(_=None) -> None:
                self.nrend = bool(nrend.value)
                self.nrend_tolerance_px = float(nrend_tol.value)
                self._camera_version += 1       # recompute the shown surface (also when paused)

            for h in (nrend, nrend_tol):
                h.on_update(set_nrend)
            self._overlay = {"mode": "off", "level": self.body.max_level, "color": "level"}

            def set_octree(_=None) -> None:
                self.set_octree(octree.value, int(level.value), color.value)

            for h in (octree, level, color):
                h.on_update(set_octree)

            @wire.on_update
            def _(_) -> None:
                self.wire.visible = bool(wire.value)

            @fixed.on_update
            def _(_) -> None:
                if self.fixed_patch is not None:
                    self.fixed_patch.visible = bool(fixed.value)

            @nodes.on_update
            def _(_) -> None:
                self.fixed_points.visible = bool(nodes.value)
        self._gui = {"octree": octree, "level": level, "color": color, "wire": wire}

    def set_octree(self, mode: str = "mechanical leaves", level: int | None = None, color_by: str = "level") -> None:
        """Shows the octree overlay: "off", "mechanical leaves" (the active cells at the
        finest level, drawn deformed), "active cells of level" (at rest), "all levels"."""
        self._overlay = {"mode": mode, "level": self.body.max_level if level is None else int(level), "color": color_by}
        self._overlay_version = -1
        if mode == "off" and self.octree is not None:
            self.octree.visible = False

    def _update_octree(self) -> None:
        o = self._overlay
        key = (o["mode"], o["level"], o["color"])
        segs, cols = self._octree_segments(*key)
        if self.octree is not None and key == self._octree_key and len(segs) == len(self.octree.points):
            self.octree.points = segs          # same cells, moved corners: no colour resend
            self.octree.visible = True
            return
        if self.octree is not None:
            self.octree.remove()
            self.octree = None
        if len(segs):
            self.octree = self.server.scene.add_line_segments("/octree", segs, cols, thickness=1.0, thickness_units="screen")
            self._octree_key = key

    def _publish_loop(self) -> None:
        sent, last_md, last_octree = -1, 0.0, 0.0
        self._overlay_version = -1
        while not self._stop.is_set():
            t0 = time.perf_counter()
            try:
                if self._version != sent:
                    sent = self._version
                    surf = self._shown
                    s32 = surf.astype(np.float32)
                    with self.server.atomic():
                        self.mesh.vertices = s32
                        if self.wire.visible:
                            self.wire.vertices = s32
                        if self.fixed_patch is not None and self.fixed_patch.visible:
                            fixed = surf[self._fixed_idx]
                            if np.abs(fixed - self._fixed_sent).max() > 1e-3 * self._h:
                                self.fixed_patch.vertices = (fixed + self._fixed_normals).astype(np.float32)
                                self._fixed_sent = fixed
                        g = self._grab
                        if g is not None:
                            self.spring_line.points = np.array([[surf[g.vertex], g.target]], np.float32)
                            self.target_marker.position = tuple(float(x) for x in g.target)
                            self.spring_line.visible = self.target_marker.visible = True
                        elif self.spring_line.visible:
                            self.spring_line.visible = self.target_marker.visible = False
                o = self._overlay
                leaves_live = o["mode"] == "mechanical leaves"
                if o["mode"] != "off" and (self._overlay_version == -1 or (leaves_live and t0 - last_octree > 0.1 and self._overlay_version != sent)):
                    self._update_octree()
                    self._overlay_version, last_octree = sent, t0
                if t0 - last_md > 0.25:
                    self.stats_md.content = self._stats_markdown()
                    last_md = t0
            except Exception as e:  # keep publishing; show the error
                self._stats.error = f"viewer: {type(e).__name__}: {e}"
            time.sleep(max(0.0, 1.0 / self.fps - (time.perf_counter() - t0)))

    # ------------------------------------------------------------ lifetime

    def serve_forever(self) -> None:
        try:
            while not self._stop.is_set():
                time.sleep(0.5)
        except KeyboardInterrupt:
            pass
        finally:
            self.close()

    def close(self) -> None:
        self._stop.set()
        for t in self._threads:
            t.join(timeout=5)
        if self.server is not None:
            self.server.stop()
            self.server = None

    def __enter__(self) -> "Viewer":
        return self.start() if self.server is None else self

    def __exit__(self, *exc) -> None:
        self.close()


def view(sim: Simulation, *, dt: float = 0.01, host: str = "127.0.0.1", port: int = 8080, title: str = "octoflex",
         octree: str = "off") -> None:
    """Starts the viewer, prints its address and serves until Ctrl-C. Serving beyond
    loopback prints that anyone who reaches the port controls the simulation."""
    import sys

    from .serve import exposure_warning

    v = Viewer(sim, dt=dt, host=host, port=port, title=title).start()
    warning = exposure_warning(host, v.server.get_port() if v.server else port)
    if warning:
        print(warning, file=sys.stderr, flush=True)
    if octree != "off":
        v.set_octree(octree)
    c = v._cache
    print(f"octoflex viewer: {v.url}  ({c['dofs']} DOFs, basis {c['basis']}, dt = {1000 * dt:g} ms; Ctrl-C stops)", flush=True)
    v.serve_forever()
