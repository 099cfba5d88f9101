"""How much the seed moves a fit, and whether the guard's scan distance picks the best seed.

    python benchmarks/seed_spread.py --cases full_clean:127,top4_noisy:114 [--seeds 0,1,2,3] [--workers 2]
                                     [--scans out/benchmarks/scans] [--name seed_spread]

Each case is ``setting:model`` of the scan benchmark's clouds (``benchmarks/scans.py`` writes them to
``--scans``: ``<model>/<setting>_scan.ply`` and ``_gt.ply``). Every seed is one ``fit_primitives(cloud, seed=s,
threads=1, output.poor_retries=0)`` (the pipeline's own retries off), scored against the ground truth (CD_norm,
IoU) beside the run-time distance the pipeline ranks its retries by (``metrics.cd_seen``; a fitted tree before the
hull). Per case: the first seed's CD, the CD of the seed with the least ``cd_seen`` and the best CD of all seeds.
Writes benchmarks/results/<name>.{json,md}.
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import REPO, relative_paths, result_path, write_result  # noqa: E402
from external import DATA, evaluate_row, fmt, table  # noqa: E402


def fit_case(case: tuple[str, str, int, str]) -> dict:
    import warnings

    from csgfit.api import fit_primitives
    from csgfit.exchange.io import read_cloud
    from csgfit.metrics import load_mesh

    setting, model, seed, scans = case
    folder = Path(scans) / model
    pts = read_cloud(folder / f"{setting}_scan.ply").points
    gt = load_mesh(folder / f"{setting}_gt.ply")
    meta = DATA / model / "meta.json"
    score_iou = json.loads(meta.read_text()).get("score_iou", True) if meta.is_file() else True
    t0 = time.perf_counter()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        fit = fit_primitives(pts, seed=seed, threads=1, **{"output.poor_retries": 0})
    row = evaluate_row(gt, fit.to_mesh(), score_iou=score_iou, points=pts)
    m = fit.metrics
    return {"setting": setting, "model": model, "seed": seed, "cd": row["cd"], "iou": row["iou"],
            "n_prims": m["n_prims"], "cd_seen": m["cd_seen"], "verdict": m["verdict"],
            "fallback": m["fallback"], "seconds": time.perf_counter() - t0}


def summarize(rows: list[dict]) -> list[dict]:
    cases: dict[tuple, list] = {}
    for r in rows:
        cases.setdefault((r["setting"], r["model"]), []).append(r)
    out = []
    for (setting, model), rs in cases.items():
        rs = sorted(rs, key=lambda r: r["seed"])
        picked = min(rs, key=lambda r: (bool(r["fallback"]), r["cd_seen"]))
        best = min(rs, key=lambda r: r["cd"])
        out.append({"setting": setting, "model": model, "seeds": [r["seed"] for r in rs],
                    "first_cd": rs[0]["cd"], "first_iou": rs[0]["iou"], "first_verdict": rs[0]["verdict"],
                    "picked_seed": picked["seed"], "picked_cd": picked["cd"], "picked_iou": picked["iou"],
                    "best_cd": best["cd"], "picked_is_best": picked["cd"] <= best["cd"]})
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--cases", required=True, help="comma-separated setting:model")
    ap.add_argument("--seeds", default="0,1,2,3")
    ap.add_argument("--scans", default=str(REPO / "out" / "benchmarks" / "scans"))
    ap.add_argument("--workers", type=int, default=1)
    ap.add_argument("--name", default="seed_spread")
    args = ap.parse_args()
    seeds = [int(s) for s in args.seeds.split(",")]
    jobs = [(c.split(":")[0], c.split(":")[1], s, args.scans) for c in args.cases.split(",") for s in seeds]
    rows = []
    with ProcessPoolExecutor(args.workers) as pool:
        for r in pool.map(fit_case, jobs):
            rows.append(r)
            print(f"{r['setting']:12} {r['model']:12} seed {r['seed']}  cd {r['cd']:.4f}  IoU {fmt(r['iou'], '.3f')}  "
                  f"cd_seen {r['cd_seen']:.5f}  {r['verdict']:8} {r['seconds']:.1f} s", flush=True)
    cases = summarize(rows)
    n_best = sum(c["picked_is_best"] for c in cases)
    write_result(args.name, {"config": relative_paths(vars(args)), "rows": rows, "cases": cases,
                             "picked_is_best": n_best, "n_cases": len(cases)})
    body = [[c["setting"], c["model"], c["first_verdict"], f"{c['first_cd']:.4f}", fmt(c["first_iou"], ".3f"),
             str(c["picked_seed"]), f"{c['picked_cd']:.4f}", fmt(c["picked_iou"], ".3f"), f"{c['best_cd']:.4f}",
             "yes" if c["picked_is_best"] else "no"] for c in cases]
    text = "\n".join([f"# Seed spread ({args.name})", "",
                      f"Seeds {args.seeds}; the least cd_seen picks the best CD in {n_best} of {len(cases)} cases.", "",
                      table(["setting", "model", "first verdict", "first CD", "first IoU", "picked seed", "picked CD",
                             "picked IoU", "best CD", "picked = best"], body, markdown=True), ""])
    result_path(args.name, ".md").write_text(relative_paths(text) + "\n")
    print(text)


if __name__ == "__main__":
    main()
