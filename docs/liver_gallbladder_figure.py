"""Makes docs/liver-gallbladder.png: examples/liver_gallbladder.toml (a liver with its ten
times stiffer gallbladder from the CT segmentation in data/) at rest and hanging from its upper cut under gravity, pressed from below.

    .venv/bin/python docs/liver_gallbladder_figure.py
"""

from pathlib import Path

from octoflex import scene
from octoflex.plots import rest_and_deformed_png

ROOT = Path(__file__).resolve().parents[1]

sc = scene.load(ROOT / "examples" / "liver_gallbladder.toml")
sim = sc.build()
sim.solve_static()
body = sim.body
rest_and_deformed_png(body, sim.deformed_surface(), ROOT / "docs" / "liver-gallbladder.png",
                      title="liver + gallbladder (labels 5 and 4 of a CT segmentation), two materials, hanging under gravity")
print("wrote docs/liver-gallbladder.png")
