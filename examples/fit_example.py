"""Fit a CSG tree to an example scan with the Python API.

    .venv/bin/python examples/fit_example.py [examples/flange.ply] [out_dir]
"""
from __future__ import annotations

import sys
from pathlib import Path

import csgfit
from csgfit.exchange.export import export_mesh

HERE = Path(__file__).resolve().parent


def main() -> None:
    scan = Path(sys.argv[1]) if len(sys.argv) > 1 else HERE / "flange.ply"
    out = Path(sys.argv[2]) if len(sys.argv) > 2 else Path("out")
    out.mkdir(parents=True, exist_ok=True)

    fit = csgfit.fit_primitives(scan, pipeline="default", seed=0, threads=2)
    print(fit)
    print("tree:", fit.tree.expression())
    for prim in fit.primitives:
        print(f"  {prim.kind:10s} centre {prim.translation.round(2)} half-size {prim.scale.round(2)}")
    print("metrics:", {k: v for k, v in fit.metrics.items() if v is not None})
    print("seconds:", {k: round(v, 2) for k, v in fit.timings.items()})

    fit.save(out / "tree.json")                       # tree.json (schema-valid, reproducible)
    export_mesh(fit.to_mesh(), out / f"{scan.stem}.stl")  # the solid as a mesh
    print(f"wrote {out / 'tree.json'} and {out / (scan.stem + '.stl')}")


if __name__ == "__main__":
    main()
