"""The assembly's cost against the number of segments: plates with a k x k grid of through holes.

    python benchmarks/assembly_cost.py [--grids 1 2 3 4 6 8] [--points 20000] [--threads 2]

Each part is a 120 x 120 x 10 plate with k x k holes (radius 0.18 x the pitch), 20,000 area-uniform samples with
normals; ``fit_primitives(cloud, seed=0, threads=N, time_budget=0, output.poor_retries=0)`` (no budget and one
try: the cost of one assembly) in this process after a warm-up fit. Per part: segments, candidates, primitives in the tree, the stage seconds and the
assembly's own split (candidates, labelled samples, search, tree check: ``details.build.timings``; snap: the rest of
the stage, design-intent snapping), the volumetric IoU
of the fit against the true plate (``csgfit.metrics.volumetric_iou``). The log-log slopes of the assembly seconds and of the
candidate count against the segment count say how the cost grows (1: linear, 2: quadratic).
Writes benchmarks/results/assembly_cost.json and .md.
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import mark_partial_if_subset, result_path, write_result  # noqa: E402
from external import fmt, table  # noqa: E402


def plate(k: int):
    """A 120 x 120 x 10 plate with a k x k grid of through holes (CSGTree)."""
    from csgfit.csg.primitives import Primitive
    from csgfit.csg.tree import CSGTree

    pitch = 120.0 / k
    holes = [Primitive.cylinder([-60 + pitch * (i + 0.5), -60 + pitch * (j + 0.5), 0], [0, 0, 1], 0.18 * pitch, 30.0)
             for i in range(k) for j in range(k)]
    return CSGTree.difference(Primitive.box([0, 0, 0], [120, 120, 10]), *holes)


def measure(k: int, n_points: int, threads: int) -> dict:
    from csgfit import fit_primitives
    from csgfit.csg.evaluate import mesh_of
    from csgfit.geometry import sample_surface
    from csgfit.metrics import volumetric_iou

    tree = plate(k)
    mesh = mesh_of(tree)
    pts, nrm, _ = sample_surface(mesh, n_points, seed=0)
    t0 = time.perf_counter()
    fit = fit_primitives(np.c_[pts, nrm], seed=0, threads=threads, time_budget=0, **{"output.poor_retries": 0})
    seconds = time.perf_counter() - t0
    build = fit.details.build
    return {"grid": k, "holes": k * k, "segments": len(fit.details.segmentation.segments),
            "candidates": build.metrics.get("n_candidates"), "n_prims": fit.metrics["n_prims"],
            "seconds": seconds, "timings": {k_: v for k_, v in fit.timings.items()},
            "assembly": {**build.timings, "snap": fit.timings["assemble"] - build.timings.get("total", 0.0)}, "iou": volumetric_iou(mesh, fit.to_mesh()), "verdict": fit.metrics["verdict"]}


def slope(x, y) -> float | None:
    x, y = np.asarray(x, float), np.asarray(y, float)
    ok = (x > 0) & (y > 0)
    return float(np.polyfit(np.log(x[ok]), np.log(y[ok]), 1)[0]) if ok.sum() >= 2 else None


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--grids", type=int, nargs="+", default=[1, 2, 3, 4, 6, 8])
    ap.add_argument("--points", type=int, default=20000)
    ap.add_argument("--threads", type=int, default=2)
    args = ap.parse_args()
    mark_partial_if_subset(args, ap, "grids", "points")

    measure(1, 4000, args.threads)  # warm-up: lazy imports, open3d start-up
    rows = []
    for k in args.grids:
        r = measure(k, args.points, args.threads)
        rows.append(r)
        a = r["assembly"]
        print(f"{k}x{k} holes: {r['segments']} segments, {r['candidates']} candidates, {r['n_prims']} prims, "
              f"assemble {r['timings']['assemble']:.2f} s (candidates {a.get('candidates', 0):.2f}, samples "
              f"{a.get('samples', 0):.2f}, search {a.get('search', 0):.2f}, check {a.get('check', 0):.2f}, snap "
              f"{a.get('snap', 0):.2f}), total "
              f"{r['seconds']:.2f} s, IoU {r['iou']:.3f}", flush=True)
    seg = [r["segments"] for r in rows]
    slopes = {"assemble_s": slope(seg, [r["timings"]["assemble"] for r in rows]),
              "search_s": slope(seg, [r["assembly"].get("search", 0) for r in rows]),
              "snap_s": slope(seg, [r["assembly"].get("snap", 0) for r in rows]),
              "candidates": slope(seg, [r["candidates"] for r in rows]),
              "total_s": slope(seg, [r["seconds"] for r in rows])}
    header = ["holes", "segments", "candidates", "prims", "segmentation s", "assemble s", "cands s", "samples s",
              "search s", "check s", "snap s", "total s", "IoU", "verdict"]
    body = [[str(r["holes"]), str(r["segments"]), str(r["candidates"]), str(r["n_prims"]),
             fmt(r["timings"]["segmentation"], ".2f"), fmt(r["timings"]["assemble"], ".2f"),
             *[fmt(r["assembly"].get(k), ".2f") for k in ("candidates", "samples", "search", "check", "snap")],
             fmt(r["seconds"], ".2f"), fmt(r["iou"], ".3f"), r["verdict"]] for r in rows]
    text = table(header, body)
    print("\n" + text)
    line = ("log-log slope against the segment count: " +
            ", ".join(f"{k} {fmt(v, '.2f')}" for k, v in slopes.items()))
    print(line)
    path = write_result("assembly_cost", {"config": vars(args), "rows": rows, "slopes": slopes})
    md = result_path("assembly_cost", ".md")
    md.write_text("# assembly cost against the segment count (plates with k x k holes)\n\n"
                  f"`python benchmarks/assembly_cost.py`, {args.threads} threads, no time budget.\n\n"
                  + table(header, body, markdown=True) + "\n\n" + line + " (1: linear, 2: quadratic).\n")
    print(f"wrote {path} and {md}")


if __name__ == "__main__":
    main()
