"""The catalogue of bad inputs (docs/robustness.md): every case is answered by an
octoflex exception whose message names the problem and says how to fix it, or by a
documented repair whose result is checked. One test id per case, and the catalogue lists
exactly these ids (test_catalogue_lists_every_case_and_only_those)."""

from __future__ import annotations

import re
import threading
import time
from pathlib import Path

import numpy as np
import pytest

import octoflex as of
from octoflex import scene
from octoflex.io import read_surface


def cube(scale=1.0, offset=0.0):
    v = np.array([[(a & 1), (a >> 1) & 1, (a >> 2) & 1] for a in range(8)], float) * scale + offset
    f = np.array([[0, 2, 1], [1, 2, 3], [4, 5, 6], [5, 7, 6], [0, 1, 4], [1, 5, 4],
                  [2, 6, 3], [3, 6, 7], [0, 4, 2], [2, 4, 6], [1, 3, 5], [3, 7, 5]], dtype=np.int64)
    return v, f


def body(**kw):
    v, f = cube()
    return of.Body.from_mesh(v, f, max_level=kw.pop("max_level", 2), **kw)


def sim(fixed=True, **kw):
    s = of.Simulation(body(), of.Material(), **kw)
    if fixed:
        s.fix_box([-1, -1, -1], [0.01, 2, 2])
    return s


def from_mesh(v, f, **kw):
    return lambda: of.Body.from_mesh(v, f, **kw)


def strict_capped_step():
    """A strict step that stops at its one CG iteration above the tolerance."""
    s = sim(basis="jacobi", law="linear", tolerance=1e-10, max_iterations=1, gravity=[0, 0, -9.81], strict=True)
    s.step(0.01)


def step_while_another_thread_steps():
    """``step(blocking=False)`` while another thread's step of a few tenths of a second runs
    (a step of -1 s is refused as bad input whenever the simulation is free)."""
    big = of.Body.box_([0, 0, 0], [1, 0.25, 0.25], max_level=5)
    s = of.Simulation(big, of.Material(), basis="jacobi", law="linear", tolerance=0.0, max_iterations=600, gravity=[0, 0, -9.81])
    s.fix_box([-1, -1, -1], [0.01, 1, 1])
    worker = threading.Thread(target=lambda: [s.step(1.0) for _ in range(3)])
    worker.start()
    try:
        deadline = time.monotonic() + 20
        while worker.is_alive() and time.monotonic() < deadline:
            try:
                s.step(-1.0, blocking=False)
            except of.InputError:
                pass
    finally:
        worker.join()


def with_nan(value):
    v, f = cube()
    v = v.copy()
    v[2, 1] = value
    return v, f


def non_manifold():
    # Two cubes sharing the edge x = y = 1: after welding, 4 triangles use that edge.
    v, f = cube()
    return np.concatenate([v, v + [1, 1, 0]]), np.concatenate([f, f + 8])


def overlapping():
    # Two closed cubes overlapping in [0.5, 1]^3: that eighth is enclosed twice.
    v, f = cube()
    return np.concatenate([v, v + 0.5]), np.concatenate([f, f + 8])


def nested():
    # A cube inside another, both outward: the inner one encloses its volume twice.
    v, f = cube()
    return np.concatenate([v, 0.5 * v + 0.25]), np.concatenate([f, f + 8])


def cavity():
    # A cube with an inside-out cube inside: a hollow body (a cavity), not two regions.
    v, f = nested()
    return v, np.concatenate([f[:12], f[12:, ::-1]])


def inconsistent():
    v, f = cube()
    f = f.copy()
    f[0] = f[0][[0, 2, 1]]
    return v, f


def labels(data, affine=None, **kw):
    return lambda: of.Body.from_labels(data, np.diag([0.001, 0.001, 0.001, 1.0]) if affine is None else affine, **kw)


def blob():
    a = np.zeros((8, 8, 8), np.uint8)
    a[2:6, 2:6, 2:6] = 7
    a[2:4, 2:6, 2:6] = 3
    return a


def regions(r):
    return lambda: of.Simulation(of.Body.from_labels(blob(), np.diag([0.001, 0.001, 0.001, 1.0]), max_level=3), of.Material(), regions=r)


def rotated(degrees):
    c, s = np.cos(np.radians(degrees)), np.sin(np.radians(degrees))
    a = np.eye(4)
    a[:2, :2] = 0.001 * np.array([[c, -s], [s, c]])
    return a


def nifti_file(tmp):
    import nibabel as nib

    p = tmp / "seg.nii.gz"
    nib.save(nib.Nifti1Image(np.tile(blob(), (4, 4, 4)), np.diag([1.0, 1.0, 1.0, 1.0])), str(p))
    return p


def nrrd_file(tmp, header=None):
    import nrrd

    p = tmp / "seg.nrrd"
    nrrd.write(str(p), np.tile(blob(), (4, 4, 4)), header or {"encoding": "raw"})
    return p


def truncated(p):
    data = p.read_bytes()
    p.write_bytes(data[: len(data) * 2 // 3])
    return p


CUBE_OBJ = "".join(f"v {a & 1} {(a >> 1) & 1} {(a >> 2) & 1}\n" for a in range(8)) + "f 1 3 2\nf 2 3 4\n"


def write(tmp_path, name, text):
    p = tmp_path / name
    p.write_text(text)
    return p


BOX = '[body]\nbox = { lo = [0,0,0], hi = [1,1,1] }\nmax_level = 2\n'


def scene_case(text):
    return lambda tmp: scene.parse(text, base_dir=tmp)


def scene_build(text):
    return lambda tmp: scene.parse(text, base_dir=tmp).build()


def bad_dt(dt):
    return lambda: sim().step(dt)


def obstacle_too_fast():
    """A driven sphere just above the body moved half a metre in one step."""
    s = sim()
    s.add_obstacle("t", "sphere", center=[0.5, 0.5, 1.2], radius=0.1, motion="driven")
    s.set_obstacle_pose("t", [0.5, 0.5, 0.7])
    s.step(0.01)


def duplicate_obstacle():
    s = sim()
    s.add_obstacle("t", "sphere", center=[2, 2, 2], radius=0.1)
    s.add_obstacle("t", "plane", point=[0, 0, -1], normal=[0, 0, 1])


def keyframed_posed():
    s = sim()
    s.add_obstacle("t", "sphere", center=[2, 2, 2], radius=0.1, motion=[[0, 2, 2, 2], [1, 2, 2, 3]])
    s.set_obstacle_pose("t", [2, 2, 2])


def material(**kw):
    return lambda: of.Material(**kw)


# (id, callable (with or without tmp_path), exception class, problem regex, fix regex)
ERRORS = [
    # ---- meshes
    ("empty-mesh", from_mesh(np.zeros((0, 3)), np.zeros((0, 3), np.int64)), of.MeshError, r"mesh is empty \(0 vertices", r"pass a closed triangle surface"),
    ("single-triangle", from_mesh(np.eye(3), [[0, 1, 2]]), of.MeshError, r"too few elements .*1 non-degenerate triangles", r"at least 4 .*pass a closed triangle surface"),
    ("open-mesh", from_mesh(cube()[0], cube()[1][:-1], repair="none"), of.MeshError, r"not closed: 3 edges belong to a single triangle", r"close the holes"),
    ("non-manifold-edge", from_mesh(*non_manifold(), repair="none"), of.MeshError, r"not manifold: 1 edges are shared by more than two", r"split it into separate closed surfaces"),
    ("inconsistent-orientation", from_mesh(*inconsistent(), repair="none"), of.MeshError, r"orientation is inconsistent", r"orient all triangles consistently"),
    ("self-intersecting", from_mesh(*overlapping(), max_level=4, repair="none"), of.MeshError, r"intersects itself or has overlapping shells: .*enclosed twice .*\(6\.2\d*% of the volume", r"remove the self-intersections .*merge overlapping parts into one closed surface"),
    ("nested-shells", from_mesh(*nested(), max_level=4, repair="none"), of.MeshError, r"2 closed shells, and the smaller ones \(1\.25e-1 m\^3 together\) lie inside the largest with the same orientation", r"reverse its triangles' vertex order so its normals point into the cavity; if it is a separate part, remove it"),
    ("shells-intersect", from_mesh(*overlapping(), max_level=4, regions="shells"), of.MeshError, r"regions from shells: the shells of triangles 0 and 12 intersect \(12\.\d+% of the smaller",
     r"wholly inside another or wholly outside it: separate them or merge them into one surface"),
    ("shells-inside-out", from_mesh(*cavity(), max_level=4, regions="shells"), of.MeshError, r"the shell of triangle 12 is inside out .*a cavity, which is no region",
     r"build the body without regions=\"shells\" to keep it hollow, or reverse its triangles' vertex order if it is an inclusion"),
    ("regions-unknown", from_mesh(*cube(), regions="labels"), of.InputError, r'regions must be "shells" .*got "labels"', r"or left out \(one material\)"),
    ("nan-coordinate", from_mesh(*with_nan(np.nan)), of.MeshError, r"vertex 2 has a non-finite coordinate \(NaN\)", r"remove NaN/inf values"),
    ("inf-coordinate", from_mesh(*with_nan(np.inf)), of.MeshError, r"vertex 2 has a non-finite coordinate \(inf\)", r"remove NaN/inf values"),
    ("huge-extent-1e12", from_mesh(*cube(1e12)), of.MeshError, r"span 1e12, outside the supported range", r"rescale the mesh"),
    ("tiny-extent-1e-12", from_mesh(*cube(1e-12)), of.MeshError, r"span 1e-12, outside the supported range", r"rescale the mesh"),
    ("far-from-origin-1e12", from_mesh(*cube(1.0, 1e12)), of.MeshError, r"lies 1.0+\d*e12 from the origin", r"translate the mesh near the origin"),
    ("flat-mesh", from_mesh(cube()[0] * [1, 1, 1e-13], cube()[1]), of.MeshError, r"encloses no volume", r"closed surface around a solid"),
    ("index-out-of-range", from_mesh(cube()[0], np.where(cube()[1] == 3, 99, cube()[1])), of.MeshError, r"refers to vertex 99, but there are only 8", r"0-based"),
    ("negative-index", from_mesh(cube()[0], np.where(cube()[1] == 3, -1, cube()[1])), of.MeshError, r"refers to vertex -1", r"0-based"),
    ("float-indices", from_mesh(cube()[0], cube()[1] + 0.5), of.InputError, r"integer vertex indices, got non-integer", r"pass an integer array"),
    ("vertices-wrong-shape", from_mesh(cube()[0][:, :2], cube()[1]), of.InputError, r"vertices must have shape \(n, 3\), got \[8, 2\]", r"one row of x, y, z"),
    ("quads-as-triangles", from_mesh(cube()[0], np.zeros((6, 4), np.int64)), of.InputError, r"triangles must have shape \(m, 3\), got \[6, 4\]", r"split quads"),
    ("string-vertices", from_mesh([["a", "b", "c"]] * 4, cube()[1]), of.InputError, r"vertices must be numbers, got dtype <U1", r"pass a float array"),
    ("repair-unknown", from_mesh(*cube(), repair="magic"), of.InputError, r'repair must be "auto" .*got "magic"', r'"none" \(refuse meshes'),
    # ---- label images (Body.from_labels; files below)
    ("image-2d", labels(np.ones((4, 4), np.uint8)), of.InputError, r"the label image is 2-D \(one slice\), shape \[4, 4\]", r"stack the slices into a volume"),
    ("image-4d", labels(np.ones((4, 4, 4, 2), np.uint8)), of.InputError, r"the label image is 4-D, shape \[4, 4, 4, 2\]", r"pick one volume"),
    ("image-float", labels(np.full((4, 4, 4), 0.37)), of.InputError, r"non-integer values \(e\.g\. 0\.37\).*intensity image", r"pass threshold=\.\.\. to segment it"),
    ("image-label-absent", labels(blob(), select=[7, 42]), of.InputError, r"label 42 is not in the image: it holds the labels 3, 7 \(2 non-zero\)", r"select labels that are present"),
    ("image-no-label", labels(np.zeros((4, 4, 4), np.uint8)), of.InputError, r"no non-zero label", r"pass an image with labelled voxels"),
    ("image-spacing-zero", labels(blob(), affine=np.diag([0.001, 0.0, 0.001, 1.0])), of.InputError, r"spacing along image axis 1 is zero", r"fix the image header"),
    ("image-spacing-nan", labels(blob(), affine=np.diag([0.001, np.nan, 0.001, 1.0])), of.InputError, r"non-finite entries \(NaN or inf spacing or origin\)", r"fix the image header"),
    ("image-oblique", labels(blob(), affine=rotated(10.0)), of.InputError, r"the image is oblique: its axes are turned 10\.00 degrees", r"resample it onto an axis-aligned grid"),
    ("image-over-memory", labels(blob(), max_level=12, memory_limit_gib=0.01), of.MemoryLimitError, r"max_level 12 would need about \d+ fine cells", r"lower max_level"),
    # ---- material regions (a material per label)
    ("region-without-labels", lambda: of.Simulation(body(), of.Material(), regions={1: of.Material()}), of.InputError,
     r"material regions need a body made from a label image .*this body has no labels", r"give it one material"),
    ("region-label-absent", regions({9: of.Material()}), of.InputError, r"the region label 9 is not in the body \(its labels are \[3, 7\]\)",
     r"select it when building the body \(labels=\[\.\.\.\]\) or drop the region"),
    ("shells-region-label-absent", lambda: of.Simulation(of.Body.from_mesh(*nested(), max_level=3, regions="shells"), of.Material(), regions={3: of.Material()}),
     of.InputError, r"the region label 3 is not in the body: its shells give the regions \[1, 2\]", r"use one of those or drop the region"),
    ("region-label-not-int", regions({"3": of.Material()}), of.InputError, r"regions must map label values \(int\) to Material.*got '3' -> Material",
     r"e\.g\. \{4: Material\(young=5e4\)\}"),
    ("region-value-not-material", regions({3: 5e4}), of.InputError, r"regions must map label values \(int\) to Material.*got 3 -> float", r"e\.g\. \{4: Material\(young=5e4\)\}"),
    ("region-own-damping", regions({3: of.Material(rayleigh_mass=0.5)}), of.InputError, r"the material of label 3 has its own Rayleigh damping \(0, 0\.5\)",
     r"set it on the default material .*leave it 0 in the regions"),
    # ---- body parameters and the root cube
    ("mesh-outside-root", from_mesh(*cube(1.0, 5.0), max_level=3, root=([0, 0, 0], 1.0)), of.InputError, r"no cell of the octree contains material", r"check the root cube"),
    ("mesh-partly-outside-root", from_mesh(*cube(1.0, 0.5), max_level=3, root=([0, 0, 0], 1.0)), of.InputError, r"sticks out of the given root cube", r"enlarge the root cube or leave it out"),
    ("bad-root-size", from_mesh(*cube(), root=([0, 0, 0], -1.0)), of.InputError, r"root cube is invalid \(size -1\)", r"finite size > 0"),
    ("negative-margin", from_mesh(*cube(), margin=-0.5), of.InputError, r"margin must be finite and >= 0.*got -0.5", r"0.05 is the default"),
    ("max-level-out-of-range", from_mesh(*cube(), max_level=40), of.InputError, r"max_level 40 is out of range", r"use 0..=12"),
    ("max-level-over-memory", from_mesh(*cube(), max_level=12, memory_limit_gib=1.0), of.MemoryLimitError, r"max_level 12 would need about \d+ fine cells \(~\d+\.\d GiB\), over the memory limit of 1\.0 GiB", r"lower max_level"),
    ("box-inverted", lambda: of.Body.box_([1, 1, 1], [0, 2, 2]), of.InputError, r"box is empty or inverted", r"every component of hi must exceed lo"),
    # ---- materials
    ("young-zero", material(young=0.0), of.MaterialError, r"young's modulus must be a finite number > 0 \(Pa\), got 0", r"1e3..1e5 Pa"),
    ("young-negative", material(young=-5.0), of.MaterialError, r"young's modulus .* got -5", r"1e3..1e5 Pa"),
    ("poisson-0.5", material(poisson=0.5), of.MaterialError, r"poisson ratio must satisfy -1 < nu < 0.5, got 0.5", r"0.45 for nearly incompressible"),
    ("poisson-above-0.5", material(poisson=0.7), of.MaterialError, r"poisson ratio .* got 0.7", r"0.45"),
    ("poisson-minus-1", material(poisson=-1.0), of.MaterialError, r"poisson ratio .* got -1", r"0.45"),
    ("density-zero", material(density=0.0), of.MaterialError, r"density must be a finite number > 0 \(kg/m\^3\), got 0", r"water is 1000"),
    ("density-negative", material(density=-1.0), of.MaterialError, r"density .* got -1", r"water is 1000"),
    ("damping-negative", material(rayleigh_mass=-1.0), of.MaterialError, r"rayleigh damping coefficients must be finite and >= 0", r"use 0 for no damping"),
    # ---- simulation inputs
    ("dt-zero", bad_dt(0.0), of.InputError, r"time step must be a finite number > 0 \(s\), got 0", r"0.01 is a good start"),
    ("dt-negative", bad_dt(-0.01), of.InputError, r"time step .* got -0.01", r"0.01 is a good start"),
    ("dt-nan", bad_dt(float("nan")), of.InputError, r"time step .* got NaN", r"0.01 is a good start"),
    ("dt-inf", bad_dt(float("inf")), of.InputError, r"time step .* got inf", r"0.01 is a good start"),
    ("static-no-fixed-point", lambda: sim(fixed=False, gravity=[0, 0, -9.81]).solve_static(), of.SingularSystemError, r"no fixed point and no spring is singular", r"fix part of it"),
    ("static-direct-no-fixed-point", lambda: sim(fixed=False).solve_static_direct(), of.SingularSystemError, r"no fixed point and no spring is singular", r"attach springs"),
    ("fixed-box-selects-nothing", lambda: sim().fix_box([5, 5, 5], [6, 6, 6]), of.InputError, r"fixed box .* contains no node of the body", r"enlarge it \(node spacing"),
    ("fixed-box-bad-axes", lambda: sim().fix_box([0, 0, 0], [1, 1, 1], axes="w"), of.InputError, r"axes must be letters among 'xyz', got \"w\"", r"pass the axes to hold as one string, such as \"xyz\" \(all three, the default\), \"z\" or \"xy\""),
    ("fixed-box-no-axes", lambda: sim().fix_box([0, 0, 0], [1, 1, 1], axes=""), of.InputError, r"axes must name at least one of 'x', 'y', 'z', got an empty string", r"pass \"xyz\" to hold all three"),
    ("node-index-out-of-range", lambda: sim().fix_nodes(np.array([10**6])), of.InputError, r"node index 1000000 is out of range: the body has 125 nodes", r"use an index below 125 \(a row of body\.node_positions\(\)\)"),
    ("node-index-negative", lambda: sim().fix_nodes(np.array([-1])), of.InputError, r"node index -1 is negative", r"0-based rows of body\.node_positions\(\)"),
    ("surface-vertex-negative", lambda: sim().fix_surface_vertices(np.array([-1])), of.InputError, r"surface vertex indices must be >= 0", r"0-based rows of body\.surface_vertices"),
    ("force-outside-body", lambda: sim().add_force([10, 10, 10], [1, 0, 0]), of.InputError, r"from the nearest active cell", r"put forces and springs on or inside the body"),
    ("spring-outside-body", lambda: sim().add_spring([10, 10, 10], [0, 0, 0], 10.0), of.InputError, r"from the nearest active cell", r"on or inside the body"),
    ("force-nan", lambda: sim().add_force([0.5, 0.5, 0.5], [np.nan, 0, 0]), of.InputError, r"force must be finite, got \[NaN", r"replace the NaN/inf components with finite numbers"),
    ("spring-target-nan", lambda: sim().add_spring([0.5, 0.5, 0.5], [0.5, np.inf, 0.6], 10.0), of.InputError, r"spring target must be finite, got \[0\.5, inf", r"replace the NaN/inf components with finite numbers"),
    ("spring-stiffness-zero", lambda: sim().add_spring([0.5, 0.5, 0.5], [0.5, 0.5, 0.6], 0.0), of.InputError, r"spring stiffness must be finite and > 0 \(N/m\), got 0", r"about 0\.05 x young's modulus x the body's size .* let go with remove_spring, not with stiffness 0"),
    ("spring-id-unknown", lambda: sim().remove_spring(12345), of.InputError, r"no spring with id 12345", r"use an id returned by add_spring or add_surface_spring that has not been removed yet"),
    ("surface-vertex-out-of-range", lambda: sim().add_surface_force(10**6, [0, 0, 1]), of.InputError, r"surface vertex 1000000 is out of range: the surface has 8 vertices", r"use an index below 8 \(a row of body\.surface_vertices\)"),
    ("state-wrong-shape", lambda: sim().set_state(np.zeros((3, 3)), np.zeros((3, 3))), of.InputError, r"displacement and velocity must have shape \(125, 3\), one row per node", r"pass arrays shaped like sim\.displacement"),
    ("state-nan", lambda: sim().set_state(np.full((125, 3), np.nan), np.zeros((125, 3))), of.InputError, r"displacement must be finite, got \[NaN", r"replace the NaN/inf components with finite numbers"),
    ("solver-tolerance-negative", lambda: setattr(sim(), "tolerance", -1.0), of.InputError, r"solver tolerance must be finite and >= 0 .*got tolerance=-1", r"the defaults are tolerance=1e-8 and max_iterations=1000"),
    ("newton-tolerance-zero", lambda: sim().set_newton(tolerance=0.0), of.InputError, r"newton tolerance must be finite and > 0 .*got tolerance=0", r"the defaults are tolerance=1e-6 and max_iterations=100"),
    ("unknown-basis", lambda: sim(basis="magic"), of.InputError, r"unknown basis \"magic\"", r"use one of"),
    ("strict-step-at-cap", strict_capped_step, of.ConvergenceError, r"the step from t = 0 s did not converge: relative residual .* after 1 CG iterations",
     r"rejected and the state kept \(strict mode\): raise max_iterations, reduce dt, or turn strict off"),
    ("step-while-another-thread-steps", step_while_another_thread_steps, of.BusyError, r"another thread is using this simulation",
     r"leave blocking=True \(the default\) to wait for it"),
    # ---- obstacles and contact
    ("obstacle-negative-friction", lambda: sim().add_obstacle("t", "sphere", center=[2, 2, 2], radius=0.1, friction=-0.1), of.InputError,
     r"friction of obstacle \"t\" must be a finite number >= 0 .*got -0\.1", r"0 frictionless"),
    ("obstacle-open-mesh", lambda: sim().add_obstacle("m", "mesh", vertices=cube(offset=3.0)[0], triangles=cube()[1][:-1]), of.MeshError,
     r"mesh obstacle \"m\": the mesh is not closed", r"must be a closed, non-degenerate triangle surface"),
    ("obstacle-flat-mesh", lambda: sim().add_obstacle("m", "mesh", vertices=np.array([[3, 3, 3], [4, 3, 3], [3, 4, 3], [4, 4, 3]], float),
                                                      triangles=[[0, 2, 1], [0, 1, 3], [1, 2, 3], [0, 3, 2]]), of.MeshError,
     r"mesh obstacle \"m\": the mesh encloses no volume", r"pass a closed surface around a solid"),
    ("obstacle-keyframes-out-of-order", lambda: sim().add_obstacle("t", "sphere", center=[2, 2, 2], radius=0.1, motion=[[0, 2, 2, 2], [1, 2, 2, 3], [0.5, 2, 2, 4]]),
     of.InputError, r"keyframe 2 is at t = 0\.5 s, not after the previous one at 1 s", r"sort them by time"),
    ("obstacle-starts-inside", lambda: sim().add_obstacle("t", "sphere", center=[0.5, 0.5, 0.5], radius=1.2), of.InputError,
     r"obstacle \"t\" starts .* m deep inside the body", r"move the obstacle out of the body before adding it"),
    ("obstacle-too-fast", obstacle_too_fast, of.InputError, r"obstacle \"t\" would move 5\.000e-1 m in one step of 0\.01 s, more than one fine cell",
     r"use a smaller dt, move it in smaller increments"),
    ("obstacle-unknown-shape", lambda: sim().add_obstacle("t", "cone", center=[2, 2, 2]), of.InputError, r"unknown obstacle shape \"cone\"", r"use one of"),
    ("obstacle-duplicate-name", duplicate_obstacle, of.InputError, r"already an obstacle named \"t\"", r"give each obstacle its own name"),
    ("obstacle-pose-keyframed", keyframed_posed, of.InputError, r"obstacle \"t\" follows keyframes", r"create it without motion \(or motion = \"driven\"\)"),
]

SCENE_ERRORS = [
    ("scene-obstacle-missing-parameter", scene_case(BOX + '[[obstacle]]\nname = "tool"\nshape = "sphere"\ncenter = [0, 0, 2]\n'), of.InputError,
     r"obstacle\[0\] is missing 'radius'", r"a sphere obstacle needs center, radius"),
    ("scene-mistyped-key", scene_case(BOX + "[material]\nyoungs = 3\n"), of.InputError, r"unknown key material\.youngs", r"did you mean 'young'"),
    ("scene-unknown-table", scene_case(BOX + "[materal]\nyoung = 3\n"), of.InputError, r"unknown key scene\.materal", r"did you mean 'material'"),
    ("scene-value-wrong-type", scene_case(BOX + '[material]\nyoung = "soft"\n'), of.InputError, r"material\.young must be a number, got 'soft'", r"write a bare TOML number without quotes"),
    ("scene-integer-expected", scene_case(BOX.replace("max_level = 2", "max_level = 2.5")), of.InputError, r"body\.max_level must be an integer, got 2\.5", r"write a whole number without a decimal point"),
    ("scene-value-not-positive", scene_build(BOX + "[[spring]]\npoint = [0.5,0.5,0.5]\ntarget = [0.5,0.5,0.6]\nstiffness = -1\n"), of.InputError, r"spring\[0\]\.stiffness must be > 0, got -1", r"write a positive value"),
    ("scene-vector-wrong-length", scene_build(BOX + "[[force]]\npoint = [0.5,0.5]\nforce = [0,0,1]\n"), of.InputError, r"force\[0\]\.point must be a list of 3 finite numbers, got \[0\.5, 0\.5\]", r"write exactly three finite numbers \[x, y, z\]"),
    ("scene-table-not-table", scene_case("material = 3\n" + BOX), of.InputError, r"material must be a table, got int", r"write it as a \[material\] section of key = value lines"),
    ("scene-missing-key", scene_case(BOX + "[[fixed]]\nlo = [0,0,0]\n"), of.InputError, r"fixed\[0\] is missing the required key 'hi'", r"add `hi = \.\.\.` to that entry \(it needs lo, hi\)"),
    ("scene-not-toml", scene_case("[body\n"), of.InputError, r"not valid TOML: .*line 1, column", r"correct the TOML syntax at that line"),
    ("scene-fixed-selects-nothing", scene_build(BOX + "[[fixed]]\nlo = [5,5,5]\nhi = [6,6,6]\n"), of.InputError, r"fixed\[0\]: the fixed box .* contains no node", r"enlarge it"),
    ("scene-force-outside", scene_build(BOX + "[[force]]\npoint = [9,9,9]\nforce = [0,0,1]\n"), of.InputError, r"force\[0\]: the point .* from the nearest active cell", r"on or inside the body"),
    ("scene-file-missing", lambda tmp: scene.load(tmp / "missing.toml"), of.InputError, r"scene file .*missing\.toml' does not exist", r"check the path"),
    ("mesh-file-missing", lambda tmp: read_surface(tmp / "nowhere.obj"), of.InputError, r"mesh file .*nowhere\.obj' does not exist", r"check the path"),
    ("file-not-a-mesh", lambda tmp: read_surface(write(tmp, "bad.stl", "garbage")), of.InputError, r"could not read .*bad\.stl' as a mesh", r"re-export it as \.obj, \.stl, \.ply or \.off"),
    ("file-without-triangles", lambda tmp: read_surface(write(tmp, "text.obj", "this is not a mesh\n")), of.MeshError, r"contains no triangles or quads", r"export the surface with its faces \(triangles or quads\)"),
    ("file-unknown-format", lambda tmp: read_surface(write(tmp, "points.xyz", "1 2 3\n")), of.InputError, r"could not read .*points\.xyz' as a mesh", r"\.obj, \.stl, \.ply, \.off"),
    ("image-file-missing", lambda tmp: of.load_body(tmp / "none.nii.gz"), of.InputError, r"image file .*none\.nii\.gz' does not exist", r"check the path"),
    ("image-unreadable", lambda tmp: of.load_body(write(tmp, "seg.nii.gz", "garbage")), of.InputError, r"could not read .*seg\.nii\.gz' as a NIfTI image", r"re-export it"),
    ("image-truncated", lambda tmp: of.load_body(truncated(nifti_file(tmp))), of.InputError, r"could not read .*seg\.nii\.gz' as a NIfTI image .*truncated", r"re-export it"),
    ("image-nrrd-truncated", lambda tmp: of.load_body(truncated(nrrd_file(tmp))), of.InputError, r"could not read .*seg\.nrrd' as a NRRD image", r"re-export it"),
    ("image-spacing-negative", lambda tmp: of.load_body(nrrd_file(tmp, {"spacings": [1.0, -1.0, 1.0]})), of.InputError, r"spacings \[1\.0, -1\.0, 1\.0\]: every spacing must be finite and > 0", r"fix the header"),
    ("image-labels-on-a-mesh", lambda tmp: of.load_body(write(tmp, "cube.obj", CUBE_OBJ), labels=[5]), of.InputError, r"labels=\.\.\. selects labels of a label image", r"leave labels out"),
    ("scene-image-and-mesh", scene_case('[body]\nmesh = "a.obj"\nimage = "seg.nii.gz"\n'), of.InputError, r"body needs exactly one of 'mesh'.*'image'", r"\.nii, \.nii\.gz, \.nrrd, \.nhdr"),
    ("scene-labels-without-image", scene_case('[body]\nmesh = "a.obj"\nlabels = [5]\n'), of.InputError, r"body\.labels selects labels of a label image", r"give body\.image"),
    ("scene-region-without-image", scene_case(BOX + "[[region]]\nlabel = 1\nyoung = 5e4\n"), of.InputError,
     r"region\[0\] gives a label its own material: the body must be a label image \(body\.image\)", r"a mesh or box body has one material, \[material\]"),
    ("scene-regions-without-mesh", scene_case(BOX + 'regions = "shells"\n'), of.InputError, r'body\.regions = "shells" splits a mesh into a region per nested shell',
     r"give body\.mesh, or leave regions out"),
    ("scene-region-label-not-selected", scene_case('[body]\nimage = "seg.nii.gz"\nlabels = [5, 4]\n[[region]]\nlabel = 3\n'), of.InputError,
     r"region\[0\]\.label = 3 is not among body\.labels = \[5, 4\]", r"add it there or drop the region"),
    ("scene-region-twice", scene_case('[body]\nimage = "seg.nii.gz"\n[[region]]\nlabel = 4\n[[region]]\nlabel = 4\n'), of.InputError,
     r"region\[1\]\.label = 4 has another \[\[region\]\] already", r"give each label one region"),
    ("scene-region-damping", scene_case('[body]\nimage = "seg.nii.gz"\n[[region]]\nlabel = 4\nrayleigh_mass = 1\n'), of.InputError,
     r"region\[0\]\.rayleigh_mass: the damping is the body's, shared by every region", r"set it in \[material\] and drop it from the region"),
    ("scene-region-young-negative", lambda tmp: (nifti_file(tmp), scene.parse('[body]\nimage = "seg.nii.gz"\nmax_level = 3\n[[region]]\nlabel = 3\nyoung = -1\n', base_dir=tmp).build()),
     of.MaterialError, r"young's modulus must be a finite number > 0 \(Pa\), got -1", r"soft tissue is typically 1e3\.\.1e5 Pa"),
]


# The command line: (id, argv with {tmp} = a scratch directory holding the file `afile` and
# the non-text `binary.toml`, {example} = examples/beam.toml, problem regex, fix regex).
# Each answers with one `octoflex: error: ...` line and exit status 2, before any work.
CLI_ERRORS = [
    ("cli-output-dir-blocked", ["simulate", "{example}", "--out", "{tmp}/afile/x"], r"--out '.*afile/x': '.*afile' is a file, not a directory", r"remove it or choose another --out directory"),
    ("cli-output-dir-not-creatable", ["demo", "--out", "/proc/octoflex-out"], r"cannot create the directory '/proc/octoflex-out'", r"choose another --out directory in a place you can write"),
    ("cli-json-is-a-directory", ["simulate", "{example}", "--json", "{tmp}"], r"--json '.*' is a directory", r"give a file name, such as '.*out\.json'"),
    ("cli-render-wrong-suffix", ["simulate", "{example}", "--render", "{tmp}/run.txt"], r"--render writes \.gif or \.mp4 files, got '.*run\.txt'", r"end the name with \.gif"),
    ("cli-bench-output-blocked", ["bench", "paper", "--json", "{tmp}/afile/p.json"], r"--json '.*p\.json': '.*afile' is a file, not a directory", r"choose another --json path"),
    ("cli-negative-count", ["demo", "--steps", "-1"], r"demo: argument --steps: expected a whole number >= 0, got '-1'", r"see 'octoflex demo --help'"),
    ("cli-level-out-of-range", ["bench", "paper", "--max-level", "40"], r"bench paper: argument --max-level: an octree level is 0\.\.12, got '40'", r"see 'octoflex bench paper --help'"),
    ("cli-not-finite", ["view", "--dt", "nan"], r"view: argument --dt: expected a finite number, got 'nan'", r"see 'octoflex view --help'"),
    ("cli-unknown-command", ["simulat"], r"invalid choice: 'simulat'", r"see 'octoflex --help'"),
    ("cli-scene-is-a-directory", ["simulate", "{tmp}"], r"scene file '.*' is a directory", r"pass a scene file \(TOML\)"),
    ("cli-scene-not-text", ["simulate", "{tmp}/binary.toml"], r"scene file '.*binary\.toml' is not text \(byte 0 is not UTF-8\)", r"pass a scene file \(TOML, UTF-8\)"),
    ("viewer-host-not-local", ["view", "--host", "10.255.255.1"], r"--host '10\.255\.255\.1': cannot serve on it", r"give an address of this machine, 127\.0\.0\.1 \(this machine only\) or 0\.0\.0\.0"),
    ("viewer-host-unknown", ["view", "--host", "nonexistent.invalid"], r"--host 'nonexistent\.invalid' is not an address of this machine", r"use 127\.0\.0\.1 \(this machine only\) or 0\.0\.0\.0"),
    ("viewer-port-out-of-range", ["view", "--port", "70000"], r"view: argument --port: a port is 0\.\.65535, got '70000'", r"see 'octoflex view --help'"),
    ("bench-liver-missing", ["bench", "large", "--liver", "{tmp}/liver.obj"], r"--liver '.*liver\.obj' does not exist", r"check the path"),
    ("bench-sizes-not-powers-of-two", ["bench", "peers", "--sizes", "12"], r"--sizes are elements per unit length, powers of two", r"such as 8 16 32; got \[12\]"),
]

# Cases checked by tests in other files (the catalogue test checks that they exist there):
# catalogue id -> (file in tests/, test function).
ELSEWHERE = {
    "cli-steps-at-their-cap": ("test_cli_runs.py", "test_steps_at_their_cap_are_warned_about_and_counted"),
    "cli-static-solve-at-its-cap": ("test_cli_runs.py", "test_a_static_solve_at_its_cap_is_warned_about_and_its_state_written"),
    "cli-ctrl-c": ("test_cli_runs.py", "test_ctrl_c_stops_after_the_step_and_leaves_valid_outputs"),
    "cli-run-failed": ("test_cli_runs.py", "test_a_failed_run_exits_1_with_the_steps_done"),
    "cli-strict-scene": ("test_cli_runs.py", "test_a_strict_scene_stops_at_the_first_capped_step"),
    "cli-killed-mid-write": ("test_cli_runs.py", "test_a_kill_mid_write_leaves_only_whole_files"),
    "cli-read-during-write": ("test_cli_runs.py", "test_a_reader_during_the_writes_sees_only_whole_files"),
    "cli-every-command-walked": ("test_cli_errors.py", "test_bad_input_is_one_error_line_and_status_2"),
    "viewer-beyond-loopback": ("test_viewer_clients.py", "test_view_on_all_interfaces_prints_the_warning"),
    "viewer-twenty-clients": ("test_viewer_clients.py", "test_twenty_clients_keep_the_rate_and_cost_little_to_serve"),
    "viewer-clients-killed-or-stalled": ("test_viewer_clients.py", "test_clients_killed_or_stalled_mid_drag_leave_nothing_behind"),
    "viewer-clients-come-and-go": ("test_viewer_clients.py", "test_departed_clients_leave_no_thread_object_or_memory_behind"),
}


@pytest.mark.parametrize("argv,problem,fix", [c[1:] for c in CLI_ERRORS], ids=[c[0] for c in CLI_ERRORS])
def test_bad_command_line_is_one_error_line_with_a_fix(tmp_path, capsys, argv, problem, fix):
    from octoflex.cli import main

    (tmp_path / "afile").write_text("a file where a directory is expected\n")
    (tmp_path / "binary.toml").write_bytes(b"\xff\x00")
    example = Path(__file__).resolve().parent.parent / "examples" / "beam.toml"
    argv = [a.format(tmp=tmp_path, example=example) for a in argv]
    try:
        status = main(argv)
    except SystemExit as e:
        status = e.code
    out, err = capsys.readouterr()
    assert status == 2 and out == "", f"exit status {status}: {out}{err}"
    assert len(err.strip().splitlines()) == 1 and err.startswith("octoflex: error: "), err
    assert re.search(problem, err), f"the message does not name the problem ({problem!r}): {err}"
    assert re.search(fix, err), f"the message does not say how to fix it ({fix!r}): {err}"


def _check(exc_info, problem, fix):
    msg = str(exc_info.value)
    assert re.search(problem, msg), f"the message does not name the problem ({problem!r}): {msg}"
    assert re.search(fix, msg), f"the message does not say how to fix it ({fix!r}): {msg}"


@pytest.mark.parametrize("fn,exc,problem,fix", [c[1:] for c in ERRORS], ids=[c[0] for c in ERRORS])
def test_bad_input_is_refused_with_a_fix(fn, exc, problem, fix):
    with pytest.raises(exc) as e:
        fn()
    _check(e, problem, fix)


@pytest.mark.parametrize("fn,exc,problem,fix", [c[1:] for c in SCENE_ERRORS], ids=[c[0] for c in SCENE_ERRORS])
def test_bad_scene_or_file_is_refused_with_a_fix(tmp_path, fn, exc, problem, fix):
    with pytest.raises(exc) as e:
        fn(tmp_path)
    _check(e, problem, fix)


def test_cases_checked_elsewhere_are_tests_there():
    here = Path(__file__).resolve().parent
    for case, (file, test) in ELSEWHERE.items():
        assert re.search(rf"^def {test}\(", (here / file).read_text(), flags=re.M), f"{case}: no test {test} in {file}"


def test_catalogue_ids_are_unique_and_all_exceptions_are_octoflex_errors():
    ids = [c[0] for c in ERRORS + SCENE_ERRORS + CLI_ERRORS]
    assert len(ids) == len(set(ids))
    assert all(issubclass(c[2], of.OctoflexError) for c in ERRORS + SCENE_ERRORS)


def test_memory_estimate_comes_before_allocation():
    # Level 12 of a cube is ~7e10 cells; the refusal must come before any of it is built:
    # in a fresh interpreter the peak resident set (VmHWM) does not grow (not a wall-time
    # bound, which a loaded machine can break).
    import subprocess
    import sys

    if not Path("/proc/self/status").exists():
        pytest.skip("needs /proc/self/status (Linux) to read the peak resident set")
    child = """
import numpy as np, octoflex as of
def hwm():
    return next(int(l.split()[1]) for l in open("/proc/self/status") if l.startswith("VmHWM:"))
v = np.array([[(a & 1), (a >> 1) & 1, (a >> 2) & 1] for a in range(8)], float)
f = np.array([[0, 2, 1], [1, 2, 3], [4, 5, 6], [5, 7, 6], [0, 1, 4], [1, 5, 4],
              [2, 6, 3], [3, 6, 7], [0, 4, 2], [2, 4, 6], [1, 3, 5], [3, 7, 5]])
of.Body.from_mesh(v, f, max_level=2)
before = hwm()
try:
    of.Body.from_mesh(v, f, max_level=12)
except of.MemoryLimitError as e:
    print("REFUSED", hwm() - before, str(e))
"""
    r = subprocess.run([sys.executable, "-c", child], capture_output=True, text=True, timeout=120)
    assert r.stdout.startswith("REFUSED "), r.stdout + r.stderr
    _, grew_kib, msg = r.stdout.split(" ", 2)
    assert re.search(r"~\d+\.\d GiB", msg), msg
    assert int(grew_kib) < 16 * 1024, f"the peak resident set grew by {grew_kib} KiB before the refusal"


# ---------------------------------------------------------------- documented repairs

REPAIRS: dict[str, str] = {}  # catalogue id -> the test that checks the repair or guard


def repair(case_id):
    """Registers the decorated test as the check of catalogue case ``case_id``."""
    def register(fn):
        assert case_id not in REPAIRS, case_id
        REPAIRS[case_id] = fn.__name__
        return fn
    return register


@repair("inverted-orientation")
def test_repair_inverted_orientation_is_flipped():
    v, f = cube()
    b = of.Body.from_mesh(v, f[:, [0, 2, 1]], max_level=2)
    assert b.mesh_report()["flipped"] is True
    assert b.mesh_report()["enclosed_volume"] == pytest.approx(1.0, rel=1e-12)
    assert b.fill_volume(2) == pytest.approx(1.0, rel=5e-3)


@repair("duplicate-vertices")
def test_repair_duplicate_vertices_are_welded():
    # A triangle soup (as in STL): 36 vertices, 3 per triangle.
    v, f = cube()
    soup_v = v[f.ravel()]
    soup_f = np.arange(len(soup_v)).reshape(-1, 3)
    b = of.Body.from_mesh(soup_v, soup_f, max_level=3)
    r = b.mesh_report()
    assert r["welded_vertices"] == 36 - 8
    assert r["enclosed_volume"] == pytest.approx(1.0, rel=1e-12)
    assert b.fill_volume(3) == pytest.approx(1.0, rel=5e-3)


@repair("unreferenced-vertices")
def test_repair_unreferenced_vertices_are_ignored():
    v, f = cube()
    v2 = np.concatenate([v, [[7.0, 7.0, 7.0], [-3.0, 0.0, 0.0]]])
    b = of.Body.from_mesh(v2, f, max_level=3)
    ref = of.Body.from_mesh(v, f, max_level=3)
    assert b.mesh_report()["unreferenced_vertices"] == 2
    assert b.root == ref.root  # the root cube surrounds the referenced vertices only
    assert np.array_equal(b.fill(3), ref.fill(3))


@repair("degenerate-triangles")
def test_repair_triangles_repeating_a_vertex_are_dropped():
    v, f = cube()
    f2 = np.concatenate([f, [[0, 0, 5], [3, 3, 3]]])
    b = of.Body.from_mesh(v, f2, max_level=3)
    assert b.mesh_report()["dropped_degenerate"] == 2
    assert b.fill_volume(3) == pytest.approx(1.0, rel=5e-3)


@repair("zero-area-triangle")
def test_zero_area_collinear_triangle_is_accepted_and_adds_no_volume():
    # Edge 0-1 of the cube split at its midpoint m = 8 on the face y = 0, and the sliver
    # (m, 0, 1) of zero area closes the surface against the unsplit face z = 0.
    v, f = cube()
    v2 = np.concatenate([v, [[0.5, 0.0, 0.0]]])
    f2 = [t for t in f.tolist() if t != [0, 1, 4]] + [[0, 8, 4], [8, 1, 4], [8, 0, 1]]
    b = of.Body.from_mesh(v2, np.array(f2), max_level=3)
    ref = of.Body.from_mesh(v, f, max_level=3)
    assert b.mesh_report()["enclosed_volume"] == pytest.approx(1.0, rel=1e-12)
    assert np.array_equal(b.fill(3), ref.fill(3))


@repair("other-dtypes")
def test_lists_and_other_dtypes_are_converted():
    v, f = cube()
    a = of.Body.from_mesh(v.tolist(), f.tolist(), max_level=2)
    b = of.Body.from_mesh(v.astype(np.float32), f.astype(np.int32), max_level=2)
    c = of.Body.from_mesh(v, f.astype(float), max_level=2)  # integral floats are exact indices
    ref = of.Body.from_mesh(v, f, max_level=2)
    for x in (a, b, c):
        assert np.array_equal(x.fill(2), ref.fill(2))


@repair("mesh-inside-one-cell")
def test_mesh_inside_one_cell_gets_an_accurate_fill():
    # A 1 cm cube inside one 12.5 cm cell: the rays are refined so the fill stays exact.
    v, f = cube(0.01, 0.3)
    b = of.Body.from_mesh(v, f, max_level=3, root=([0, 0, 0], 1.0))
    assert len(b.fill(3)) == 1
    assert b.fill_volume(3) == pytest.approx(1e-6, rel=1e-3)
    s = of.Simulation(b, of.Material(), gravity=[0, 0, -9.81])
    s.fix_box([0, 0, 0], [1, 1, 0.25])
    s.solve_static()
    assert np.isfinite(s.displacement).all()


@repair("vertices-on-root-faces")
def test_vertices_on_the_root_cube_faces():
    v, f = cube()
    b = of.Body.from_mesh(v, f, max_level=3, root=([0, 0, 0], 1.0))
    assert np.allclose(b.fill(3), 1.0) and len(b.fill(3)) == 512
    assert b.fill_volume(3) == pytest.approx(1.0, rel=1e-12)
    s = of.Simulation(b, of.Material())
    X = b.node_positions()
    G = np.array([[0.01, 0.002, 0], [0, -0.02, 0.003], [0.001, 0, 0.01]])
    s.set_state(X @ G.T, np.zeros_like(X))
    # The surface vertices on the root's upper faces are embedded in the last cells.
    assert np.allclose(s.deformed_surface(), v + v @ G.T, atol=1e-12)


@repair("vertices-on-cell-boundaries")
def test_vertices_on_cell_boundaries():
    v, f = cube(0.5, 0.25)
    b = of.Body.from_mesh(v, f, max_level=3, root=([0, 0, 0], 1.0))
    assert len(b.fill(3)) == 64 and np.allclose(b.fill(3), 1.0)
    assert b.fill_volume(3) == pytest.approx(0.125, rel=1e-12)


@repair("small-fold")
def test_small_fold_is_filled_as_the_union():
    # A pleat below 0.1 % of the volume (as in real scanned meshes) is accepted: the fill
    # volume stays within the fill's accuracy of the enclosed volume.
    from octoflex.shapes import icosphere

    v, f = icosphere(3, radius=0.5)
    v = v.copy()
    # Push one vertex through the opposite side of its neighbours: a local fold.
    i = int(np.argmax(v[:, 2]))
    v[i, 2] -= 0.08
    b = of.Body.from_mesh(v, f, max_level=5)
    assert abs(b.fill_volume(5) / b.mesh_report()["enclosed_volume"] - 1) < 5e-3


# ---------------------------------------------------------------- numerical guards

def winding_repaired(v, f, level=4):
    """A body from a mesh that is not clean, built with the default repair: the warning and
    the report."""
    with pytest.warns(of.OctoflexWarning, match=r"not a clean closed surface .*filled by the generalized winding number") as w:
        b = of.Body.from_mesh(v, f, max_level=level)
    return b, b.mesh_report()["repair"], str(w[0].message)


@repair("winding-open-mesh")
def test_repair_open_mesh_is_filled_by_the_winding_number():
    v, f = cube()
    b, r, msg = winding_repaired(v, f[:-1])
    assert (r["boundary_edges"], r["holes"]) == (3, 1) and "3 boundary edges in 1 holes" in msg
    assert b.fill_volume(4) == pytest.approx(1.0, rel=1e-2)


@repair("winding-non-manifold")
def test_repair_non_manifold_edge_is_filled_by_the_winding_number():
    b, r, msg = winding_repaired(*non_manifold())
    assert r["non_manifold_edges"] == 1 and r["components"] == 1 and "1 non-manifold edges" in msg
    assert b.fill_volume(4) == pytest.approx(2.0, rel=1e-2)


@repair("winding-inconsistent-orientation")
def test_repair_inconsistent_orientation_is_turned():
    b, r, msg = winding_repaired(*inconsistent())
    assert r["reoriented_triangles"] == 1 and "1 triangles oriented against their neighbours (turned)" in msg
    assert b.fill_volume(4) == pytest.approx(1.0, rel=5e-3)  # the fill's ray resolution


@repair("winding-overlapping-shells")
def test_repair_overlapping_shells_are_united():
    b, r, msg = winding_repaired(*overlapping())
    assert r["components"] == 2 and r["overlap_volume"] == pytest.approx(0.125, rel=2e-2) and "enclosed twice" in msg
    assert b.fill_volume(4) == pytest.approx(2.0 - 0.125, rel=5e-3)


@repair("winding-nested-shells")
def test_repair_nested_shells_fill_the_outer_one():
    b, r, _ = winding_repaired(*nested())
    assert r["overlap_volume"] == pytest.approx(0.125, rel=2e-2)
    assert b.fill_volume(4) == pytest.approx(1.0, rel=5e-3)


@repair("obj-corner-normals")
def test_repair_obj_with_normals_per_corner_is_read(tmp_path):
    # The files meshio refused: more normals (one per face corner) than vertices.
    v, f = cube()
    lines = [f"v {x} {y} {z}" for x, y, z in v] + ["vn 0 0 1"] * (3 * len(f))
    lines += [f"f {a + 1}//{3 * k + 1} {b + 1}//{3 * k + 2} {c + 1}//{3 * k + 3}" for k, (a, b, c) in enumerate(f)]
    p = write(tmp_path, "cube.obj", "\n".join(lines) + "\n")
    b = of.load_body(p, max_level=3)
    assert b.mesh_report()["enclosed_volume"] == pytest.approx(1.0, rel=1e-12) and "repair" not in b.mesh_report()


@repair("image-at-border")
def test_repair_labels_at_the_image_border_are_cut_there():
    a = blob()
    a[2:6, 2:6, 0:2] = 7
    with pytest.warns(of.OctoflexWarning, match=r"reach the image border \(z-\): the body is cut flat there"):
        b = of.Body.from_labels(a, np.diag([0.001, 0.001, 0.001, 1.0]), max_level=3)
    assert b.touches_border == ["z-"] and b.source_volume == pytest.approx((a > 0).sum() * 1e-9, rel=1e-12)


@repair("image-float-labels")
def test_repair_float_image_of_integers_and_a_threshold():
    a = blob()
    b = of.Body.from_labels(a.astype(np.float64), np.diag([0.001, 0.001, 0.001, 1.0]), max_level=3)
    assert sorted(b.labels) == [3, 7]
    t = of.Body.from_labels(a * 0.5 + 0.1, np.diag([0.001, 0.001, 0.001, 1.0]), max_level=3, threshold=3.0)
    assert t.labels == [1] and t.source_volume == pytest.approx((a == 7).sum() * 1e-9, rel=1e-12)


@repair("divergent-step")
@repair("obstacle-shallow-overlap")
def test_repair_obstacle_overlapping_less_than_a_cell_is_pushed_out():
    s = sim(law="linear")
    h = s.body.cell_size(2)
    # The top corner (a surface vertex) half a cell inside the sphere.
    d = (0.2 - 0.5 * h) / np.sqrt(3)
    s.add_obstacle("t", "sphere", center=[1 + d, 1 + d, 1 + d], radius=0.2)
    s.step(0.01)
    c = s.contacts()["t"]
    assert c["points"] > 0 and c["force"][2] < 0
    assert c["max_penetration"] <= s.contact_info()["tolerance"]
    assert np.linalg.norm(s.deformed_surface()[7] - [1 + d] * 3) >= 0.2 - s.contact_info()["tolerance"]


def test_divergent_step_is_rejected_and_state_kept():
    s = sim()
    s.add_force([0.9, 0.5, 0.5], [1.0, 0, 0])
    for _ in range(3):
        s.step(0.01)
    u, w, t, warm = s.displacement, s.velocity, s.time, s.warm_start
    s.add_force([0.9, 0.5, 0.5], [1e300, 0, 0])  # finite, but overflows in the solve
    with pytest.raises(of.DivergenceError) as e:
        s.step(0.01)
    _check(e, r"failed even as 16 substeps: the solve produced non-finite values \(NaN/inf\).*the step was rejected and the state kept", r"reduce dt")
    assert np.array_equal(s.displacement, u) and np.array_equal(s.velocity, w) and s.time == t
    assert np.array_equal(s.warm_start, warm)  # the next step's initial guess is not poisoned
    s.clear_forces()
    s.add_force([0.9, 0.5, 0.5], [1.0, 0, 0])
    s.step(0.01)  # the simulation goes on from the kept state
    assert np.isfinite(s.displacement).all() and s.time == pytest.approx(t + 0.01)


@repair("step-at-its-cap")
def test_step_stopped_far_from_its_tolerance_is_retried_in_substeps():
    # Jacobi CG with 40 iterations: enough for short steps (the mass dominates), not for
    # a long step of a stiff body.
    s = of.Simulation(body(max_level=3), of.Material(young=1e7, poisson=0.3, density=1000.0), basis="jacobi",
                      tolerance=1e-6, max_iterations=40, law="linear", gravity=[0, 0, -9.81])
    s.fix_box([-1, -1, -1], [0.01, 2, 2])
    s.retry_residual = 1e-5
    info = s.step(0.05)
    assert info["substeps"] > 1 and info["rejected"] >= 1 and info["residual"] <= 1e-5, info
    assert s.time == 0.05
    s.max_substep_depth = 0
    with pytest.raises(of.DivergenceError) as e:
        s.step(0.05)
    _check(e, r"failed even as 1 substeps: CG stopped at 40 iterations", r"reduce dt")
    assert s.time == 0.05
    with pytest.raises(of.InputError) as e:
        s.max_substep_depth = 13
    _check(e, r"max_substep_depth must be at most 12", r"defaults are 4, 1e-2 and 0.01")


@repair("divergent-static-solve")
def test_divergent_static_solve_keeps_state():
    s = sim()
    u = s.displacement
    s.add_force([0.9, 0.5, 0.5], [1e300, 0, 0])
    with pytest.raises((of.DivergenceError, of.ConvergenceError)):
        s.solve_static()
    assert np.isfinite(s.displacement).all()
    assert np.array_equal(s.displacement, u)


@repair("threads-share-a-simulation")
def test_threads_stepping_and_reading_one_simulation_take_turns():
    s = sim(law="linear", gravity=[0, 0, -9.81])
    rest = body().surface_vertices
    errors = []

    def run(f):
        try:
            f()
        except BaseException as e:  # noqa: BLE001 - reported below
            errors.append(e)

    steps = [threading.Thread(target=run, args=(lambda: [s.step(0.01) for _ in range(50)],)) for _ in range(2)]
    reads = [threading.Thread(target=run, args=(lambda: [s.deformed_surface() for _ in range(500)],)) for _ in range(2)]
    for t in steps + reads:
        t.start()
    for t in steps + reads:
        t.join()
    assert not errors, errors[:3]
    assert s.time == pytest.approx(1.0) and not np.array_equal(s.deformed_surface(), rest)


@repair("rust-panic")
def test_panic_in_rust_becomes_a_python_exception():
    with pytest.raises(of.InternalError, match="deliberate panic") as e:
        of._core._provoke_internal_error()
    assert "please report" in str(e.value)
    # The interpreter and the library keep working after it.
    assert body().node_count > 0


# ---------------------------------------------------------------- regressions

def test_regression_organ_surface_does_not_fold():
    """The demo organ used sign(y - 0.02) for its waist, which folded the surface through
    itself (found by the self-intersection check). Along vertical rays the winding
    number of a closed, embedded surface is 0 or 1 only."""
    from octoflex.shapes import organ

    v, f = organ(4)
    P = v[f]
    a, b, c = P[:, 0], P[:, 1], P[:, 2]
    area = (b[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1]) - (b[:, 1] - a[:, 1]) * (c[:, 0] - a[:, 0])
    rng = np.random.default_rng(1)
    lo, hi = v.min(0), v.max(0)
    for px, py in rng.uniform(lo[:2], hi[:2], size=(400, 2)):
        def ef(u, w):
            return (w[:, 0] - u[:, 0]) * (py - u[:, 1]) - (w[:, 1] - u[:, 1]) * (px - u[:, 0])
        w0, w1, w2 = ef(b, c), ef(c, a), ef(a, b)
        hit = (((w0 > 0) & (w1 > 0) & (w2 > 0)) | ((w0 < 0) & (w1 < 0) & (w2 < 0))) & (area != 0)
        s = (w0 + w1 + w2)[hit]
        z = (w0[hit] * a[hit, 2] + w1[hit] * b[hit, 2] + w2[hit] * c[hit, 2]) / s
        d = np.where(area[hit] > 0, -1, 1)[np.argsort(z)]
        winding = np.cumsum(d)
        assert set(winding.tolist()) <= {0, 1}, (px, py, winding)


CATALOGUE = Path(__file__).resolve().parent.parent / "docs" / "robustness.md"


def test_catalogue_lists_every_case_and_only_those():
    """docs/robustness.md lists each case once with its id in brackets, (`id`), says how
    many there are, and lists exactly the cases tested here: a case added to either side
    alone fails."""
    text = CATALOGUE.read_text()
    listed = re.findall(r"^- .*\(`([a-z0-9][a-z0-9.-]*)`\)", text, flags=re.M)
    dup = sorted({c for c in listed if listed.count(c) > 1})
    assert not dup, f"{CATALOGUE} lists these cases more than once: {dup}"
    tested = [c[0] for c in ERRORS + SCENE_ERRORS + CLI_ERRORS] + list(REPAIRS) + list(ELSEWHERE)
    assert len(tested) == len(set(tested))
    missing, untested = sorted(set(tested) - set(listed)), sorted(set(listed) - set(tested))
    assert not missing, f"{CATALOGUE} lacks the tested cases {missing}"
    assert not untested, f"{CATALOGUE} lists cases that no test checks: {untested}"
    claimed = [int(n) for n in re.findall(r"\b(\d+) cases\b", text)]
    assert claimed == [len(tested)], f"{CATALOGUE} claims {claimed} cases, the tests check {len(tested)}"


def test_nested_and_overlapping_shells_get_different_answers():
    msgs = {}
    for name, mesh in (("nested", nested()), ("overlapping", overlapping())):
        with pytest.raises(of.MeshError) as e:
            of.Body.from_mesh(*mesh, max_level=4, repair="none")
        msgs[name] = str(e.value)
    assert "inside the largest" in msgs["nested"] and "intersects itself" not in msgs["nested"]
    assert "intersects itself" in msgs["overlapping"] and "inside the largest" not in msgs["overlapping"]
