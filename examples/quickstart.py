import numpy as np
import octoflex as of
from octoflex.shapes import icosphere

# A closed surface: a built-in sphere of radius 5 cm (of.load_body reads any mesh file).
vertices, triangles = icosphere(subdivisions=4, radius=0.05)
body = of.Body.from_mesh(vertices, triangles, max_level=4)
material = of.Material(young=3e4, poisson=0.45, density=1000, rayleigh_mass=2.0)
sim = of.Simulation(body, material, basis="multigrid", tolerance=1e-5, gravity=[0, 0, -9.81])

sim.fix_box([-1, -1, -1], [1, 1, -0.04])               # pin the bottom cap
top = int(np.argmax(vertices[:, 2]))
spring = sim.add_surface_spring(top, [0.0, 0.02, 0.06], stiffness=50.0)  # pull the top

for _ in range(50):
    info = sim.step(0.01)                             # implicit Euler, 10 ms
surface = sim.deformed_surface()                      # float64 (n, 3)

print(f"{sim.dofs} DOFs, {info['iterations']} CG iterations in the last step")
print("top vertex moved by", np.round(surface[top] - vertices[top], 4), "m")
