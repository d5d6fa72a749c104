"""Two bodies in one World: a 6 cm cube dropped onto a 10 cm cube on a floor (see
docs/contact.md, "Two bodies"). Prints the rest forces against the weights, the deepest
overlap, and the steps/s.

    python examples/two_bodies.py [max_level]
"""

import sys
import time

import numpy as np

import octoflex as of


def cube(lo, side, level):
    body = of.Body.box_(lo, [c + side for c in lo], max_level=level, root=(lo, side))
    mat = of.Material(young=2e4, poisson=0.3, density=1000.0, rayleigh_mass=2.0, rayleigh_stiffness=0.01)
    return of.Simulation(body, mat, law="corotational", gravity=[0, 0, -9.81])


level = int(sys.argv[1]) if len(sys.argv) > 1 else 3
lower, upper = cube([0, 0, 0], 0.1, level), cube([0.025, 0.015, 0.101], 0.06, level)
world = of.World([lower, upper])
world.add_obstacle("floor", "plane", point=[0, 0, -0.001], normal=[0, 0, 1], friction=0.3)
rows = []
t0 = time.perf_counter()
for _ in range(150):
    info = world.step(0.01)
    rows.append((info["wall_time"], info["detection_time"], info["iterations"], info["pairs"][0]["max_penetration"]))
wall = time.perf_counter() - t0
r = np.array(rows)
g = 9.81
both = (lower.total_mass() + upper.total_mass()) * g
print(f"Nmax {level}: {lower.dofs} + {upper.dofs} DOFs, {len(lower.body.surface_triangles) + len(upper.body.surface_triangles)} surface triangles")
print(f"floor force / both weights: {lower.contacts()['floor']['force'][2] / both:.4f}")
print(f"contact force on the upper cube / its weight: {-world.contacts()[0]['force'][2] / (upper.total_mass() * g):.4f}")
print(f"deepest overlap {r[:, 3].max():.2e} m (tolerance {info['tolerance']:.2e} m)")
print(f"{len(r) / wall:.2f} steps/s; outer iterations per step {r[:, 2].mean():.1f} (at most {r[:, 2].max():.0f}); "
      f"trees and detection {1e3 * (r[:, 1] / (r[:, 2] + 1)).mean():.1f} ms per outer iteration")
