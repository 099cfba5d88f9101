"""Fit the scanner-like flange (examples/flange_scanned.ply: six views, range noise, registration error, stray
points, xyz only, random pose, mm) and write the README's picture.

    .venv/bin/python examples/scanned_flange.py [out_dir]

Writes ``OUT/flange_scanned.tree.json`` and docs/images/flange_scanned_fit.png (the drawing of ``csgfit --png``)
and prints the tree, the verdict and each cylinder's radius and axis, beside the part's true dimensions
(``csgfit.synthetic.scenes.make_scene("flange", 0)``: disc radius 32.4, bore 9.41, four bolt holes 2.09 mm).
"""
from __future__ import annotations

import sys
from pathlib import Path

import csgfit
from csgfit.report.render import render_fit

HERE = Path(__file__).resolve().parent
IMAGES = HERE.parent / "docs" / "images"


def main() -> None:
    out = Path(sys.argv[1]) if len(sys.argv) > 1 else Path("out")
    out.mkdir(parents=True, exist_ok=True)
    scan = HERE / "flange_scanned.ply"
    fit = csgfit.fit_primitives(scan, pipeline="default", seed=0, threads=2)
    fit.save(out / "flange_scanned.tree.json")
    render_fit(csgfit.exchange.io.read_cloud(scan).points, fit.to_mesh(), IMAGES / "flange_scanned_fit.png",
               title=f"{scan.name} (xyz only, 6 views)", units="mm")
    print(f"{fit.tree.n_primitives} primitives, {fit.tree.expression()}, verdict {fit.metrics['verdict']}, "
          f"cd {fit.metrics['cd']:.4f}")
    for p in fit.primitives:
        dims = ", ".join(f"{k} {v:.2f}" for k, v in p.dimensions().items())
        print(f"  {p.kind}: {dims}")


if __name__ == "__main__":
    main()
