"""Synthetic scenes benchmark: csgfit on seeded csgfit.synthetic.scenes parts, scored against their ground-truth meshes.

    python benchmarks/scenes.py [--n 50] [--variants clean,noisy,partial] [--threads 2] [--timeout 120]
                                [--workers 1] [--seed0 1000] [--out out/benchmarks/scenes]

Scene i is ``random_scene(seed0 + i)`` (seeds from 1000: disjoint from the small seeds the tests and examples
use), scanned with ``scan_scene(scene, n_points=20000, seed=seed0 + i, ...)`` in three variants: clean,
noisy (noise 0.005 of the diagonal, 1 % outliers) and partial (3 random views). Each fit runs in its own
subprocess with a timeout (benchmarks/external.py ``run_fit``); the METRICS.md scan-to-CSG metrics are computed
against the ground-truth mesh with csgfit.metrics, ``n_prims`` against the ground-truth tree's primitive
count. Baselines in the same table: axis-aligned box, oriented box and convex hull of the SAME scan points
the fit gets (so noisy / partial baselines see the noise / the missing side too).
Writes benchmarks/results/scenes.json and scenes.md.
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import mark_partial_if_subset, relative_paths, result_path, write_result  # noqa: E402
from external import (BASELINES, REPO, baseline_meshes, diagnose, evaluate_row, fit_fields, fmt, run_fit,  # noqa: E402
                      summarize, table)

VARIANTS = {"clean": {}, "noisy": {"noise": 0.005, "outliers": 0.01}, "partial": {"n_views": 3}}

SUMMARY_HEADER = ["variant", "method", "n", "failed", "CD_norm", "cd_surface", "F@1%", "IoU", "iou_missing", "NC",
                  "coverage", "valid %", "median s", "prims/gt", "prims exact", "|prims-gt|"]


def prims_stats(rows: list[dict]) -> dict:
    """Primitive-count agreement of the successful rows with the ground-truth trees."""
    ok = [r for r in rows if r.get("n_prims") is not None]
    if not ok:
        return {"prims_exact": None, "prims_abs_err": None}
    return {"prims_exact": float(np.mean([r["n_prims"] == r["gt_prims"] for r in ok])),
            "prims_abs_err": float(np.mean([abs(r["n_prims"] - r["gt_prims"]) for r in ok]))}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--n", type=int, default=50, help="number of scenes")
    ap.add_argument("--variants", default="clean,noisy,partial")
    ap.add_argument("--seed0", type=int, default=1000, help="scene i uses seed seed0 + i")
    ap.add_argument("--n-points", type=int, default=20000)
    ap.add_argument("--timeout", type=float, default=120.0, help="seconds per fit (subprocess)")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--workers", type=int, default=1, help="fits run in parallel")
    ap.add_argument("--pipeline", default="default")
    ap.add_argument("--out", default=str(REPO / "out" / "benchmarks" / "scenes"), help="scans and predicted meshes")
    args = ap.parse_args()
    mark_partial_if_subset(args, ap, "n", "variants")

    from csgfit.exchange.io import write_cloud
    from csgfit.metrics import valid
    from csgfit.synthetic.scenes import random_scene, scan_scene

    variants = [v for v in args.variants.split(",") if v]
    bad = [v for v in variants if v not in VARIANTS]
    if bad:
        ap.error(f"unknown variant(s): {', '.join(bad)}; expected {', '.join(VARIANTS)}")
    seeds = [args.seed0 + i for i in range(args.n)]
    scenes = {s: random_scene(s) for s in seeds}

    def job(seed: int, variant: str) -> list[dict]:
        scene = scenes[seed]
        folder = Path(args.out) / scene.name
        folder.mkdir(parents=True, exist_ok=True)
        pts, nrm = scan_scene(scene, n_points=args.n_points, seed=seed, **VARIANTS[variant])
        scan = write_cloud(folder / f"{variant}_scan.ply", pts, nrm)
        res = run_fit(scan, folder, variant, threads=args.threads, timeout=args.timeout, pipeline=args.pipeline)
        score_iou = valid(scene.mesh)
        common = {"scene": scene.name, "kind": scene.kind, "seed": seed, "variant": variant,
                  "gt_prims": scene.tree.n_primitives, "score_iou": score_iou, "n_points": len(pts)}
        row = {**common, **fit_fields(res),
               **evaluate_row(scene.mesh, res.get("mesh"), score_iou=score_iou, points=pts)}
        if res.get("error"):
            row["error"] = res["error"]
        row["prims_ratio"] = row["n_prims"] / row["gt_prims"] if row["n_prims"] is not None else None
        out = [row]
        for method, mesh in baseline_meshes(pts).items():
            out.append({**common, "method": method, "n_prims": None, "seconds": None, "prims_ratio": None,
                        **evaluate_row(scene.mesh, mesh, score_iou=score_iou, points=pts)})
        out[0]["diagnosis"] = diagnose(row, out[-1])
        print(f"  {scene.name:<24} {variant:<8} {row['status']:<8} prims {fmt(row['n_prims']):>3}/{row['gt_prims']}"
              f"  cd {fmt(row['cd'])}  F {fmt(row['fscore'], '.3f')}  IoU {fmt(row['iou'], '.3f')}"
              f"  {fmt(row['seconds'], '.1f')} s", flush=True)
        return out

    t0 = time.perf_counter()
    print(f"fitting {len(seeds)} scene(s) x {variants} (timeout {args.timeout:g} s, {args.threads} threads, "
          f"{args.workers} worker(s))", flush=True)
    with ThreadPoolExecutor(max(1, args.workers)) as pool:
        all_rows = [r for rs in pool.map(lambda sv: job(*sv), [(s, v) for s in seeds for v in variants]) for r in rs]
    rows = [r for r in all_rows if r["method"] == "csgfit"]
    base_rows = [r for r in all_rows if r["method"] != "csgfit"]

    summary, body = {}, []
    for v in variants:
        summary[v] = {}
        for method in ("csgfit", *BASELINES):
            rs = [r for r in all_rows if r["variant"] == v and r["method"] == method]
            s = summarize(rs)
            if method == "csgfit":
                s.update(prims_stats(rs))
            summary[v][method] = s
            body.append([v, method, fmt(s["n"]), fmt(s["n_failed"]), fmt(s["cd"]), fmt(s["cd_surface"]),
                         fmt(s["fscore"], ".3f"), fmt(s["iou"], ".3f"), fmt(s["n_iou_missing"]), fmt(s["nc"], ".3f"),
                         fmt(s["coverage"], ".3f"), fmt(s["valid_pct"], ".0f"), fmt(s["median_seconds"], ".1f"),
                         fmt(s["mean_prims_ratio"], ".2f"), fmt(s.get("prims_exact"), ".2f"),
                         fmt(s.get("prims_abs_err"), ".2f")])
    by_kind = {}
    kind_body = []
    for v in variants:
        for kind in sorted({r["kind"] for r in rows}):
            s = summarize([r for r in rows if r["variant"] == v and r["kind"] == kind])
            by_kind[f"{v}/{kind}"] = s
            kind_body.append([v, kind, fmt(s["n"]), fmt(s["n_failed"]), fmt(s["cd"]), fmt(s["fscore"], ".3f"),
                              fmt(s["iou"], ".3f"), fmt(s["valid_pct"], ".0f"), fmt(s["mean_prims_ratio"], ".2f")])
    hull = {(r["scene"], r["variant"]): r for r in base_rows if r["method"] == "hull"}
    scene_header = ["scene", "variant", "status", "prims", "gt", "CD_norm", "cd_surf", "F@1%", "IoU", "NC", "cover",
                    "valid", "sec", "hull CD", "hull IoU", "diagnosis"]
    scene_body = [[r["scene"], r["variant"], r["status"], fmt(r["n_prims"]), fmt(r["gt_prims"]), fmt(r["cd"]),
                   fmt(r["cd_surface"]), fmt(r["fscore"], ".3f"), fmt(r["iou"], ".3f"), fmt(r["nc"], ".3f"),
                   fmt(r["coverage"], ".3f"), fmt(r["valid"]), fmt(r["seconds"], ".1f"),
                   fmt(hull[(r["scene"], r["variant"])]["cd"]), fmt(hull[(r["scene"], r["variant"])]["iou"], ".3f"),
                   r["diagnosis"]] for r in rows]
    kind_header = ["variant", "kind", "n", "failed", "CD_norm", "F@1%", "IoU", "valid %", "prims/gt"]
    print("\nper scene\n" + table(scene_header, scene_body))
    print("\nper kind (csgfit)\n" + table(kind_header, kind_body))
    print("\nsummary (failures counted: F=0, IoU=0, NC=0, CD_norm=1; baselines from the same scan points)\n"
          + table(SUMMARY_HEADER, body))
    print(f"\n{time.perf_counter() - t0:.0f} s in all")

    config = {**vars(args), "variants": variants, "variant_kwargs": {v: VARIANTS[v] for v in variants},
              "scene_seeds": seeds}
    path = write_result("scenes", {"config": config, "rows": rows, "baselines": base_rows, "summary": summary,
                                   "by_kind": by_kind})
    md = ["# Synthetic scenes benchmark", "", f"Config: `{json.dumps(relative_paths(config))}`", "", "## Summary", "",
          "Failures counted (F=0, IoU=0, NC=0, CD_norm=1.0); baselines from the same scan points as the fit.", "",
          table(SUMMARY_HEADER, body, markdown=True), "", "## Per kind (csgfit)", "",
          table(kind_header, kind_body, markdown=True), "", "## Per scene", "",
          table(scene_header, scene_body, markdown=True), ""]
    result_path("scenes", ".md").write_text("\n".join(md))
    print(f"wrote {path} and {result_path('scenes', '.md')}")


if __name__ == "__main__":
    main()
