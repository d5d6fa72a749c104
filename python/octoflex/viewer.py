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
body grabs it; left-drag on empty space orbits the camera. In tool mode
(:mod:`octoflex.viewer_tool`) the mouse moves a rigid sphere or capsule instead, which
presses the body through the contact solver.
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

from . import Body, Material, Simulation
from .allocator import release_freed_memory
from .viewer_gui import ViewerScene
from .viewer_tool import ToolControl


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


class Viewer(ViewerScene):
    """A live simulation in the browser. ``Viewer(sim).start()`` returns at once (server
    and threads run in the background); :meth:`serve_forever` blocks; :meth:`close`
    stops everything. :meth:`status` is the machine-readable state (used by the tests)."""

    def __init__(self, sim: Simulation, *, dt: float = 0.01, host: str = "127.0.0.1", port: int = 8080,
                 title: str = "octoflex", drag_stiffness: float | None = None, fps: float = 30.0, verbose: bool = False,
                 tool: str | None = None, tool_radius: float | None = None, floor: bool | None = None,
                 obstacles: list[dict] | None = None):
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
        # When the last client left (0: none since the last trim) and how many times the
        # freed memory was handed back (allocator.release_freed_memory) after clients left.
        self._left_at = 0.0
        self.memory_trims = 0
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
        # Tool mode (a sphere or capsule pressing the body), the floor, drawn obstacles:
        # octoflex.viewer_tool. tool: None (the mouse drags) | "sphere" | "capsule".
        self.tools = ToolControl(self, tool=tool, radius=tool_radius, floor=floor, obstacles=obstacles)
        self.tools.sim_setup()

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
        self.tools.sim_before_step(self.dt, self._surface)
        t0 = time.perf_counter()
        try:
            info = sim.step(self.dt)
        except Exception as e:  # a refused or failed step keeps the state: say so, go on
            self._stats.error = f"step: {type(e).__name__}: {e}"
            self.tools.sim_after_step(False)
            time.sleep(self.dt)
            return
        wall = time.perf_counter() - t0
        if self._stats.error.startswith("step: "):
            self._stats.error = ""          # a later step went through
        self.tools.sim_after_step(True)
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
            "nrend": self.render_statistics(), "grabs": self.grabs, "memory_trims": self.memory_trims, "tool": self.tools.status(),
            "contacts": self.tools.contacts,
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
        lines += self.tools.stats_lines()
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
        self.tools.build_scene(server.scene)
        self._build_gui()
        self.tools.build_gui(server.gui)

        # The per-client callbacks are coroutines: viser runs them inline on its event
        # loop. Plain functions would each be a job for viser's thread pool, which grows a
        # thread (up to 32, each with its own share of glibc's arenas) whenever a wave of
        # clients connects at once; these are a few dictionary updates.
        @server.on_client_connect
        async def _(client) -> None:
            @client.camera.on_update
            async def _(c) -> None:
                pos, at = np.asarray(c.position), np.asarray(c.look_at)
                self.camera = {"position": pos.tolist(), "look_at": at.tolist(), "fov": float(c.fov),
                               "aspect": float(c.aspect), "distance": float(np.linalg.norm(pos - self.center)),
                               "up": [float(x) for x in c.up_direction],
                               "image_height": int(getattr(c, "image_height", 0) or 0),
                               "image_width": int(getattr(c, "image_width", 0) or 0)}
                self._camera_version += 1

        @server.on_client_disconnect
        async def _(client) -> None:
            self._left_at = time.perf_counter()      # the publish loop trims once the burst is over

        for target in (self._sim_loop, self._publish_loop):
            t = threading.Thread(target=target, daemon=True, name=f"octoflex-{target.__name__}")
            t.start()
            self._threads.append(t)
        return self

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
                        self.tools.publish(self.server.scene, self._cache["time"])
                o = self._overlay
                leaves_live = o["mode"] == "mechanical leaves"
                if o["mode"] != "off" and (self._overlay_version == -1 or (leaves_live and t0 - last_octree > 0.1 and self._overlay_version != sent)):
                    self._update_octree()
                    self._overlay_version, last_octree = sent, t0
                if t0 - last_md > 0.25:
                    self.stats_md.content = self._stats_markdown()
                    last_md = t0
                left = self._left_at
                if left and t0 - left > 0.5:         # 0.5 s after the last of a burst of disconnects
                    self._left_at = 0.0
                    if release_freed_memory():
                        self.memory_trims += 1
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
         octree: str = "off", tool: str | None = None, tool_radius: float | None = None, floor: bool | None = None,
         obstacles: list[dict] | None = None) -> None:
    """Starts the viewer, prints its address and serves until Ctrl-C. Serving beyond
    loopback prints that anyone who reaches the port controls the simulation. ``tool``,
    ``tool_radius``, ``floor``, ``obstacles``: see :class:`octoflex.viewer_tool.ToolControl`."""
    import sys

    from .serve import exposure_warning

    v = Viewer(sim, dt=dt, host=host, port=port, title=title, tool=tool, tool_radius=tool_radius, floor=floor,
               obstacles=obstacles).start()
    warning = exposure_warning(host, v.server.get_port() if v.server else port)
    if warning:
        print(warning, file=sys.stderr, flush=True)
    if octree != "off":
        v.set_octree(octree)
    c = v._cache
    g = v.tools.geometry
    mode = f"tool {g.shape} r = {1000 * g.radius:.3g} mm" if v.tools.enabled else "drag"
    print(f"octoflex viewer: {v.url}  ({c['dofs']} DOFs, basis {c['basis']}, dt = {1000 * dt:g} ms, mouse: {mode}; Ctrl-C stops)",
          flush=True)
    v.serve_forever()
