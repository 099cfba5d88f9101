"""A patterned part from scan to editable CAD: the flange's four bolt holes come back as one circular pattern.

    .venv/bin/python examples/patterns.py [out_dir]

Fits examples/flange.ply, writes ``OUT/flange.tree.json``, ``OUT/flange.scad`` and ``OUT/flange.py`` (a build123d
script), runs the script as written and once more with its pattern edited to six holes at 60 degrees (needs
build123d, a dev dependency), prints the pattern node of tree.json, the script's pattern lines and the volumes,
and draws docs/images/flange_pattern.png: the fit with the pattern's copies in orange, the solid the script
rebuilds, and the edited one.
"""
from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np

import csgfit
from csgfit.exchange.export import export_scad
from csgfit.exchange.script import export_script

HERE = Path(__file__).resolve().parent
IMAGES = HERE.parent / "docs" / "images"
ORANGE, GREEN = np.array([0.95, 0.55, 0.1]), np.array([0.25, 0.62, 0.25])


def main() -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import trimesh

    from csgfit.report.render import shaded_image

    out = Path(sys.argv[1]) if len(sys.argv) > 1 else Path("out")
    out.mkdir(parents=True, exist_ok=True)
    fit = csgfit.fit_primitives(HERE / "flange.ply", seed=0, threads=2)
    fit.save(out / "flange.tree.json")
    export_scad(fit.tree, out / "flange.scad")
    script = export_script(fit.tree, out / "flange.py")
    tree = fit.tree
    for node, pattern in tree.patterns():
        print(json.dumps({k: pattern[k] for k in ("kind", "count", "angle_deg", "radius", "description")}))
    text = script.read_text()
    print("\n".join(line for line in text.splitlines() if line.startswith("pattern_") or "circular(" in line))
    # the script as written, then edited: six holes at 60 degrees
    edited = out / "flange_six_holes.py"
    edited.write_text(text.replace("pattern_1_count = 4", "pattern_1_count = 6")
                      .replace("pattern_1_angle = 90", "pattern_1_angle = 60"))
    meshes = []
    for path in (script, edited):
        stl = path.with_suffix(".stl")
        run = subprocess.run([sys.executable, str(path), str(stl)], capture_output=True, text=True, check=True)
        print(run.stdout.strip())
        meshes.append(trimesh.load(stl))
    print(f"tree volume {fit.to_mesh().volume:.1f}")
    # the fit's faces on a pattern member's surface in orange
    mesh = fit.to_mesh()
    members = [tree.subtree(c).primitives()[0] for n, _ in tree.patterns() for c in tree.children(n)]
    centres = mesh.triangles_center
    near = np.zeros(len(centres), bool)
    for prim in members:
        near |= np.abs(prim.surface_distance_approx(centres)) < 1e-3 * float(np.linalg.norm(mesh.extents))
    colours = np.where(near[:, None], ORANGE, GREEN)
    lo, hi = mesh.bounds
    panels = [("fit: one circular pattern of 4 holes", shaded_image(mesh, 35, 50, lo, hi, 420, colours)),
              ("flange.py run by build123d", shaded_image(meshes[0], 35, 50, lo, hi, 420)),
              ("flange.py, pattern_1_count = 6, angle 60", shaded_image(meshes[1], 35, 50, lo, hi, 420))]
    fig, axes = plt.subplots(1, 3, figsize=(10.5, 3.8), dpi=100)
    for ax, (title, image) in zip(axes, panels):
        ax.imshow(image)
        ax.set_title(title, fontsize=9)
        ax.set_axis_off()
    fig.tight_layout()
    fig.savefig(IMAGES / "flange_pattern.png")
    print(f"wrote {IMAGES / 'flange_pattern.png'}")


if __name__ == "__main__":
    main()
