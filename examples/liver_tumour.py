"""A liver with a stiff tumour inside it, from one surface mesh of two nested closed shells.

``regions="shells"`` gives a region per shell: region 1 is the liver less the tumour,
region 2 the tumour (the shells numbered by nesting depth, then by decreasing volume). Each
region's fill comes from the exact fill of its own closed shell, so its fill volume is the
volume its surface encloses (to the fill's accuracy) at every level. The tumour gets its own
material through ``regions={2: ...}``; a press next to it squeezes it far less than the soft
tissue around it would be squeezed.

    python examples/liver_tumour.py
"""

from pathlib import Path

import numpy as np
import trimesh

import octoflex as of
from octoflex.io import read_surface

DATA = Path(__file__).resolve().parent.parent / "data"
liver_v, liver_f = read_surface(DATA / "liver-smooth.obj")
liver_v = 0.01 * liver_v  # centimetres to metres
# A sphere of 7 mm around a point deep inside the liver: the second, inner shell.
centre, radius = np.array([-0.0262, 0.0387, 0.0043]), 0.007
tumour = trimesh.creation.icosphere(subdivisions=3, radius=radius)
vertices = np.concatenate([liver_v, tumour.vertices + centre])
triangles = np.concatenate([liver_f, tumour.faces + len(liver_v)])

body = of.Body.from_mesh(vertices, triangles, max_level=5, regions="shells")
for label, d in body.label_stats().items():
    print(f"region {label}: volume {d['volume'] * 1e6:.3f} cm^3, fill volume {d['fill_volume'] * 1e6:.3f} cm^3")

liver = of.Material(young=4e3, poisson=0.45, density=1060)
inside = np.array([centre - [0, 0, 0.5 * radius], centre + [0, 0, 0.5 * radius]])


def squeeze(regions):
    """Relative shortening of the tumour's vertical diameter (middle half) under a press."""
    sim = of.Simulation(body, liver, law="linear", regions=regions)
    sim.fix_box([0.0, -1, -1], [1, 1, 1])  # the right lobe's end is held
    sim.add_force(centre + [0, 0, 1.5 * radius], [0, 0, -0.02])  # 20 mN pressing down on it
    sim.solve_static()
    u = sim.probe(inside)
    return (u[0, 2] - u[1, 2]) / radius


soft, stiff = squeeze(None), squeeze({2: of.Material(young=4e5, poisson=0.45, density=1100)})
print(f"tumour squeezed by {100 * soft:.2f} % as liver tissue, {100 * stiff:.3f} % when 100 times stiffer")
assert abs(stiff) < 0.2 * abs(soft)
