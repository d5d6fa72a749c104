"""The scene and the GUI panel of the browser viewer (:class:`octoflex.viewer.Viewer`).

:class:`ViewerScene` holds the parts of the viewer that talk to viser's scene and GUI:
the body mesh, the fixed-node overlays, the drag markers and the drag callbacks, the
control panel (statistics, run, material, solver, display) and the octree overlay. The
simulation loop, the command queue and the publishing live in :mod:`octoflex.viewer`;
the GUI callbacks change the simulation only through ``Viewer.submit``.
"""

from __future__ import annotations

import math

import numpy as np

from . import BASES, Material

# Edges of a hexahedron in the local corner order ix + 2 iy + 4 iz.
_EDGES = np.array([(0, 1), (2, 3), (4, 5), (6, 7), (0, 2), (1, 3), (4, 6), (5, 7), (0, 4), (1, 5), (2, 6), (3, 7)])
_CORNERS = np.array([(i & 1, (i >> 1) & 1, (i >> 2) & 1) for i in range(8)], float)
_BODY_COLOR = (222, 140, 120)
_FIXED_COLOR = (40, 90, 230)
_LEVEL_COLORS = np.array([(31, 119, 180), (255, 127, 14), (44, 160, 44), (214, 39, 40), (148, 103, 189),
                          (140, 86, 75), (227, 119, 194), (127, 127, 127), (188, 189, 34), (23, 190, 207)], np.uint8)


def _cube_segments(corners: np.ndarray) -> np.ndarray:
    """(n, 8, 3) cell corners -> (12 n, 2, 3) edge segments."""
    return corners[:, _EDGES].reshape(-1, 2, 3)


def _vertex_normals(v: np.ndarray, f: np.ndarray) -> np.ndarray:
    n = np.zeros_like(v)
    fn = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
    for k in range(3):
        np.add.at(n, f[:, k], fn)
    return n / np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-30)


class ViewerScene:
    """Scene nodes, GUI controls and the octree overlay of a :class:`~octoflex.viewer.Viewer`
    (a mixin: it reads the viewer's state and queues changes with ``submit``)."""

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
            if self.tools.enabled:      # tool mode: the mouse moves the tool (viewer_tool), not the body
                return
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
                    self.tools.sim_home()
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
