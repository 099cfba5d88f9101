"""Regenerate the example scans in this folder from csgfit.synthetic.scenes (seeded, so the files are reproducible).

    .venv/bin/python examples/make_examples.py

Each example is a synthetic part sampled with 20,000 area-uniform points and outward normals, written as a
binary little-endian PLY with float32 x, y, z, nx, ny, nz (the layout of the public benchmark scans; 480 kB);
``flange_scanned.ply`` is the flange as the virtual scanner sees it (``csgfit.synthetic.scanner``, preset ``full_noisy``: six
views with the part flipped once, range noise, registration error, 0.5 % stray points; random pose, mm), xyz only
(float32 x, y, z; 240 kB).
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from csgfit._atomic import atomic_write
from csgfit.synthetic.scanner import SCANNER_PRESETS, virtual_scan
from csgfit.synthetic.scenes import make_scene, scan_scene

HERE = Path(__file__).resolve().parent
#: file name -> (scene template, scene seed)
EXAMPLES = {"flange.ply": ("flange", 0), "bracket.ply": ("l_bracket", 0), "plate_holes.ply": ("plate_holes", 5),
            # parts whose body is one free-form supershape (csgfit.synthetic.freeform_parts): a hex nut and a 5-point knob
            "hex_nut.ply": ("polygon_prism", 2010), "star_knob.ply": ("star_knob", 2001)}
#: file name -> (scene template, scene seed, scanner preset): xyz-only scanner clouds
SCANNED = {"flange_scanned.ply": ("flange", 0, "full_noisy")}
N_POINTS = 20000


def write_ply_float32(path: Path, points: np.ndarray, normals: np.ndarray | None = None) -> None:
    """Binary PLY, float32 points (+ normals), written atomically."""
    names = ("x", "y", "z") if normals is None else ("x", "y", "z", "nx", "ny", "nz")
    header = ("ply\nformat binary_little_endian 1.0\n"
              f"comment csgfit example, {len(points)} points\n"
              f"element vertex {len(points)}\n"
              + "".join(f"property float {c}\n" for c in names)
              + "end_header\n")
    data = points if normals is None else np.hstack([points, normals])
    with atomic_write(path, "wb") as f:
        f.write(header.encode("ascii"))
        f.write(np.ascontiguousarray(data, dtype="<f4").tobytes())


def main() -> None:
    for name, (kind, seed) in EXAMPLES.items():
        scene = make_scene(kind, seed)
        pts, nrm = scan_scene(scene, N_POINTS, seed=0)
        write_ply_float32(HERE / name, pts, nrm)
        print(f"{name}: {scene.name}, {scene.tree.n_primitives} primitives, {scene.tree.expression()}")
    for name, (kind, seed, preset) in SCANNED.items():
        scene = make_scene(kind, seed)
        scan = virtual_scan(scene.mesh, SCANNER_PRESETS[preset], seed=seed)
        write_ply_float32(HERE / name, scan.points)
        print(f"{name}: {scene.name} through the {preset} scanner, {len(scan.points)} points, xyz only, mm")


if __name__ == "__main__":
    main()
