import numpy as np, octoflex as of
from octoflex.shapes import organ
v, t = organ()
body = of.Body.from_mesh(v, t, max_level=6)
sim = of.Simulation(body, of.Material(young=1e4, poisson=0.45, rayleigh_mass=0.1),
                    tolerance=1e-3, adaptive=of.AdaptiveParams())  # corotational, multigrid
sim.fix_box(v.min(0) - 1, [v[:, 0].min() + 0.02, 1, 1])      # leaves across its boundary: Nmax - 1
tip = v[np.argmax(v[:, 0])]
sim.add_spring(tip, tip + [0, 0, -0.02], 20.0)               # leaves around the pull go to Nmax
for _ in range(100):
    info = sim.step(0.01)          # adapts every 5 steps: info["adapt"] says what changed
print(sim.dofs, 3 * body.node_count, sim.level_histogram())  # far fewer DOFs than uniform
levels, lower_corners, sizes = sim.leaves()                  # draw them: octoflex show-levels
