"""Supershape parts benchmark: parts whose body is one free-form supershape, fitted with and without the regressor.

    python benchmarks/supershape_parts.py [--n 50] [--variants clean,noisy] [--modes regressor,templates,regressor_alone,none]
                                          [--threads 1] [--workers 2] [--timeout 120] [--seed0 2000]
                                          [--out out/benchmarks/supershape_parts]

Part i is ``make_scene(FREEFORM_KINDS[i % 6], seed0 + i, random_pose=True)`` (csgfit.synthetic.freeform_parts: polygon
prisms m = 3 ... 12, star knobs, gear-like discs, rounded plates, rounded blocks, domes; millimetres), scanned with
``scan_scene(scene, n_points=20000, seed=seed0 + i, ...)`` clean and noisy (noise 0.005 of the diagonal, 1 %
outliers), as benchmarks/scenes.py does. Each scan is fitted once per mode in its own subprocess
(benchmarks/external.py ``run_fit``): ``regressor`` = the default pipeline (the clusters' regressor, the body
regressor ``fit.body_weights`` and the measured symmetry harmonic); ``templates`` = both regressors off (the
regressor start removed from ``fit.multi_start``), the harmonic on; ``regressor_alone`` = the regressors on, the
harmonic off (``symmetry`` removed from ``fit.body_starts``); ``none`` = neither (template starts only: nothing
that knows m). Scored against the ground-truth mesh with csgfit.metrics (METRICS.md); ``prims/gt`` against the
ground-truth tree; ``m exact``: the fitted tree has a free-form primitive (kind supershape / rounded_box) whose
rounded symmetry ``m`` equals the body's, taking the largest-volume one (for a round body, a dome, whose m is no
property of the shape: whose section is round); ``free-form``: the tree has any free-form primitive at all;
``m by regressor`` / ``m by harmonic``: the kept body's m was proposed by the body regressor / the harmonic
(both when they agree); ``regressor m right``: the body regressor's most probable m is the body's (round bodies
not judged). The convex hull of the same scan
points is scored beside it. Writes benchmarks/results/supershape_parts.json and .md.
"""
from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import mark_partial_if_subset, relative_paths, result_path, write_result  # noqa: E402
from external import REPO, baseline_meshes, evaluate_row, fit_fields, fmt, run_fit, summarize, table  # noqa: E402

NAME = "supershape_parts"
VARIANTS = {"clean": {}, "noisy": {"noise": 0.005, "outliers": 0.01}}
MODES = ("regressor", "templates", "regressor_alone", "none")
FREE_KINDS = ("supershape", "rounded_box")


def mode_pipeline(folder: Path, mode: str) -> str:
    """The pipeline of one mode: "default", or a YAML file in ``folder`` (see the module docstring)."""
    import yaml

    import pipelines

    if mode == "regressor":
        return "default"
    cfg = pipelines.load("default").to_dict()
    cfg["name"] = f"default_{mode}"
    if mode in ("templates", "none"):  # both regressors off: the clusters' start and the body's
        cfg["fit"]["multi_start"] = [s for s in cfg["fit"]["multi_start"] if s != "regressor"]
    if mode in ("regressor_alone", "none"):  # no measured symmetry harmonic
        cfg["fit"]["body_starts"] = [s for s in cfg["fit"]["body_starts"] if s != "symmetry"]
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / f"default_{mode}.yaml"
    path.write_text(yaml.safe_dump(cfg, sort_keys=False))
    return str(path)


def body_match(tree_path: Path | None, m_true: int, round_true: bool) -> dict:
    """Free-form primitives of a fitted tree and whether the largest one's symmetry is the body's (for a round
    body, whose m is no property of the shape: whether the fitted section is round too)."""
    if tree_path is None or not Path(tree_path).is_file():
        return {"free_form": False, "m_fit": None, "m_exact": False}
    from csgfit.csg import read_tree_json
    from csgfit.report.describe import section_kind

    prims = read_tree_json(tree_path).tree.primitives()
    free = [p for p in prims if p.kind in FREE_KINDS]
    if not free:
        return {"free_form": False, "m_fit": None, "m_exact": False}
    biggest = max(free, key=lambda p: p.volume())
    m_fit = int(round(float(biggest.shape[0])))
    exact = section_kind(biggest.shape)[0] == "circle" if round_true else m_fit == m_true
    return {"free_form": True, "m_fit": m_fit, "m_exact": bool(exact)}


def body_decision(metrics: dict | None, m_true: int, round_true: bool) -> dict:
    """From the fit's ``metrics["body"]``: whether the kept body's m came from the regressor (``m_by_regressor``)
    or the harmonic (``m_by_symmetry``), and whether the regressor's most probable m is the body's
    (``regressor_m_right``; None for round bodies and when the regressor did not run). The body read is the
    last one offered (the outline without bosses where the part has one)."""
    body = (metrics or {}).get("body") or {}
    offered = body.get("offered") or []
    if not offered:
        return {"m_by_regressor": False, "m_by_symmetry": False, "regressor_m_right": None, "regressor_m": None}
    kept = [o for o in offered if o.get("m") == body.get("m")] if body.get("in_tree") else []
    src = kept[-1].get("m_from", []) if kept else []
    top = offered[-1].get("regressor_m") or []
    right = None if round_true or not top else bool(top[0] == m_true)
    return {"m_by_regressor": "regressor" in src, "m_by_symmetry": "symmetry" in src, "regressor_m_right": right,
            "regressor_m": top[0] if top else None}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--n", type=int, default=50, help="number of parts")
    ap.add_argument("--variants", default="clean,noisy")
    ap.add_argument("--modes", default=",".join(MODES))
    ap.add_argument("--seed0", type=int, default=2000, help="part i uses seed seed0 + i")
    ap.add_argument("--n-points", type=int, default=20000)
    ap.add_argument("--timeout", type=float, default=120.0, help="seconds per fit (subprocess)")
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--workers", type=int, default=2, help="fits run in parallel")
    ap.add_argument("--out", default=str(REPO / "out" / "benchmarks" / NAME), help="scans and predicted meshes")
    ap.add_argument("--name", default=NAME, help="result file stem in benchmarks/results/")
    args = ap.parse_args()
    mark_partial_if_subset(args, ap, "n", "variants")

    from csgfit.report.describe import section_kind
    from csgfit.synthetic.freeform_parts import FREEFORM_KINDS, body_symmetry
    from csgfit.exchange.io import write_cloud
    from csgfit.metrics import valid
    from csgfit.synthetic.scenes import make_scene, scan_scene

    variants = [v for v in args.variants.split(",") if v]
    modes = [m for m in args.modes.split(",") if m]
    if set(variants) - set(VARIANTS) or set(modes) - set(MODES):
        ap.error(f"variants from {', '.join(VARIANTS)}, modes from {', '.join(MODES)}")
    out = Path(args.out)
    pipelines_by_mode = {m: mode_pipeline(out, m) for m in modes}
    seeds = [args.seed0 + i for i in range(args.n)]
    scenes = {s: make_scene(FREEFORM_KINDS[i % len(FREEFORM_KINDS)], s, random_pose=True) for i, s in enumerate(seeds)}

    def job(seed: int, variant: str) -> list[dict]:
        scene = scenes[seed]
        folder = out / scene.name
        folder.mkdir(parents=True, exist_ok=True)
        pts, nrm = scan_scene(scene, n_points=args.n_points, seed=seed, **VARIANTS[variant])
        scan = write_cloud(folder / f"{variant}_scan.ply", pts, nrm)
        score_iou = valid(scene.mesh)
        m_true = body_symmetry(scene.tree)
        round_true = section_kind(next(p for p in scene.tree.primitives() if p.name == "body").shape)[0] == "circle"
        common = {"scene": scene.name, "kind": scene.kind, "seed": seed, "variant": variant, "m_true": m_true,
                  "gt_prims": scene.tree.n_primitives, "score_iou": score_iou, "n_points": len(pts)}
        rows = []
        for mode in modes:
            stem = f"{variant}_{mode}"
            res = run_fit(scan, folder, stem, threads=args.threads, timeout=args.timeout,
                          pipeline=pipelines_by_mode[mode])
            row = {**common, "mode": mode, **fit_fields(res),
                   **evaluate_row(scene.mesh, res.get("mesh"), score_iou=score_iou, points=pts),
                   **body_match(folder / f"{stem}.tree.json" if res.get("status") == "ok" else None, m_true,
                                round_true),
                   **body_decision(res.get("fit_metrics"), m_true, round_true)}
            row["method"] = f"csgfit_{mode}"
            row["prims_ratio"] = row["n_prims"] / row["gt_prims"] if row.get("n_prims") is not None else None
            if res.get("error"):
                row["error"] = res["error"]
            rows.append(row)
            print(f"  {scene.name:<30} {variant:<6} {mode:<9} prims {fmt(row['n_prims']):>3}/{row['gt_prims']}"
                  f"  m {row['m_fit']}/{m_true}  cd {fmt(row['cd'])}  IoU {fmt(row['iou'], '.3f')}"
                  f"  {fmt(row['seconds'], '.1f')} s  {row.get('kinds')}", flush=True)
        hull = baseline_meshes(pts)["hull"]
        rows.append({**common, "mode": "hull", "method": "hull", "n_prims": None, "seconds": None,
                     "prims_ratio": None, **evaluate_row(scene.mesh, hull, score_iou=score_iou, points=pts)})
        return rows

    t0 = time.perf_counter()
    print(f"fitting {len(seeds)} part(s) x {variants} x {modes} (timeout {args.timeout:g} s, {args.threads} "
          f"thread(s), {args.workers} worker(s))", flush=True)
    with ThreadPoolExecutor(max(1, args.workers)) as pool:
        rows = [r for rs in pool.map(lambda sv: job(*sv), [(s, v) for s in seeds for v in variants]) for r in rs]

    header = ["variant", "method", "n", "failed", "CD_norm", "F@1%", "IoU", "valid %", "median s", "median prims/gt",
              "free-form %", "m exact %", "m by regressor %", "m by harmonic %", "regressor m right %"]
    body, summary = [], {}
    for v in variants:
        for method in [f"csgfit_{m}" for m in modes] + ["hull"]:
            rs = [r for r in rows if r["variant"] == v and r["method"] == method]
            s = summarize(rs)
            fitted = [r for r in rs if r.get("prims_ratio") is not None]
            s["median_prims_ratio"] = statistics.median(r["prims_ratio"] for r in fitted) if fitted else None
            s["free_form_frac"] = float(np.mean([r.get("free_form", False) for r in rs])) if method != "hull" else None
            s["m_exact_frac"] = float(np.mean([r.get("m_exact", False) for r in rs])) if method != "hull" else None
            for key in ("m_by_regressor", "m_by_symmetry"):
                s[f"{key}_frac"] = float(np.mean([r.get(key, False) for r in rs])) if method != "hull" else None
            judged = [r["regressor_m_right"] for r in rs if r.get("regressor_m_right") is not None]
            s["regressor_m_right_frac"] = float(np.mean(judged)) if judged else None
            s["regressor_m_judged"] = len(judged)
            summary[f"{v}/{method}"] = s
            body.append([v, method, fmt(s["n"]), fmt(s["n_failed"]), fmt(s["cd"]), fmt(s["fscore"], ".3f"),
                         fmt(s["iou"], ".3f"), fmt(s["valid_pct"], ".0f"), fmt(s["median_seconds"], ".1f"),
                         fmt(s["median_prims_ratio"], ".2f"),
                         fmt(None if s["free_form_frac"] is None else 100 * s["free_form_frac"], ".0f"),
                         *[fmt(None if s[k] is None else 100 * s[k], ".0f")
                           for k in ("m_exact_frac", "m_by_regressor_frac", "m_by_symmetry_frac",
                                     "regressor_m_right_frac")]])
    kind_header = ["variant", "kind", "method", "n", "CD_norm", "IoU", "median prims/gt", "m exact %"]
    kind_body = []
    for v in variants:
        for kind in FREEFORM_KINDS:
            for method in [f"csgfit_{m}" for m in modes]:
                rs = [r for r in rows if r["variant"] == v and r["kind"] == kind and r["method"] == method]
                if not rs:
                    continue
                s = summarize(rs)
                ratios = [r["prims_ratio"] for r in rs if r.get("prims_ratio") is not None]
                kind_body.append([v, kind, method, fmt(s["n"]), fmt(s["cd"]), fmt(s["iou"], ".3f"),
                                  fmt(statistics.median(ratios) if ratios else None, ".2f"),
                                  fmt(100 * float(np.mean([r["m_exact"] for r in rs])), ".0f")])
    part_header = ["part", "variant", "method", "prims", "gt", "m fit", "m", "regressor m", "CD_norm", "IoU", "sec",
                   "kinds"]
    part_body = [[r["scene"], r["variant"], r["method"], fmt(r["n_prims"]), fmt(r["gt_prims"]), fmt(r.get("m_fit")),
                  fmt(r["m_true"]), fmt(r.get("regressor_m")), fmt(r["cd"]), fmt(r["iou"], ".3f"), fmt(r["seconds"], ".1f"),
                  " ".join(r.get("kinds") or [])] for r in rows if r["method"] != "hull"]
    print("\nsummary (failures counted: F=0, IoU=0, CD_norm=1)\n" + table(header, body))
    print("\nper kind\n" + table(kind_header, kind_body))
    print(f"\n{time.perf_counter() - t0:.0f} s in all")
    config = {**vars(args), "variants": variants, "modes": modes, "variant_kwargs": VARIANTS, "part_seeds": seeds}
    path = write_result(args.name, {"config": config, "rows": rows, "summary": summary})
    md = [f"# Supershape parts benchmark", "", f"Config: `{json.dumps(relative_paths(config))}`", "", "## Summary", "",
          "Failures counted (F=0, IoU=0, CD_norm=1.0); the hull is that of the same scan points.", "",
          table(header, body, markdown=True), "", "## Per kind", "", table(kind_header, kind_body, markdown=True), "",
          "## Per part", "", table(part_header, part_body, markdown=True), ""]
    result_path(args.name, ".md").write_text("\n".join(md))
    print(f"wrote {path} and {result_path(args.name, '.md')}")


if __name__ == "__main__":
    main()
