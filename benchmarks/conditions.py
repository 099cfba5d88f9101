"""Scan conditions the other benchmarks hold fixed: units, distance from the origin, point count, views, noise,
stray points — the default pipeline on every scene kind (csgfit.synthetic.scenes: the CSG templates and the free-form
bodies) through the virtual scanner (csgfit.synthetic.scanner) under each condition.

    python benchmarks/conditions.py [--conditions one_view,km_offset,...] [--workers 2] [--name conditions]

Each (condition, kind) is one scene (seed 7000 + the kind's index), scanned with the condition's sensor settings
(seed = the scene's) and fitted in-process with ``fit_primitives(points, seed=0, threads=1)``; ``--workers``
processes share the jobs. Per fit: primitives, verdict, fallback, seconds of the call (imports and the warm-up
are outside it) and, against the posed ground-truth mesh (moved back by the condition's offset), CD_norm
(csgfit.metrics.chamfer: symmetric, over the ground truth's diagonal) and volumetric IoU. A fit that raises is
counted as failed (a csgfit error: its one-line message; anything else: a crash). Means are over all kinds of a
condition; ``wrong_good`` counts fits reported as ``good`` with IoU < 0.5 (a wild result shown as a success).

Writes benchmarks/results/NAME.json and NAME.md.
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import RESULTS, commit_id, mark_partial_if_subset, relative_paths, result_path, write_result  # noqa: E402

_NOISY = dict(noise_frac=0.0005, registration_frac=0.0005, registration_deg=0.05, stray_frac=0.005)
#: name -> scanner settings (csgfit.synthetic.scanner.ScannerConfig fields) + ``offset`` (mm added to every coordinate).
CONDITIONS: dict[str, dict] = {
    "mm_6_views": dict(views=6, diag_mm=100.0, **_NOISY),
    "metres": dict(views=6, diag_mm=0.1, **_NOISY),
    "km_offset": dict(views=6, diag_mm=100.0, offset=1e6, **_NOISY),
    "2k_points": dict(views=6, points=2000, diag_mm=100.0, **_NOISY),
    "200k_points": dict(views=6, points=200000, diag_mm=100.0, **_NOISY),
    "one_view": dict(views=1, flip=False, diag_mm=100.0, **_NOISY),
    "two_views": dict(views=2, flip=False, diag_mm=100.0, **_NOISY),
    "noise_0.3pct": dict(views=6, diag_mm=100.0, noise_frac=0.003, registration_frac=0.001, registration_deg=0.2,
                         stray_frac=0.02),
    "stray_5pct": dict(views=6, diag_mm=100.0, noise_frac=0.0005, stray_frac=0.05),
}
SEED0 = 7000


def kinds() -> list[str]:
    from csgfit.synthetic.freeform_parts import FREEFORM_KINDS
    from csgfit.synthetic.scenes import SCENE_KINDS

    return list(SCENE_KINDS) + list(FREEFORM_KINDS)


def _warm() -> None:
    import torch

    torch.set_num_threads(1)
    import csgfit.api  # noqa: F401  heavy imports before the first timed call


def run_one(condition: str, kind: str) -> dict:
    from csgfit import fit_primitives
    from csgfit.exceptions import CsgfitError
    from csgfit.metrics import chamfer, volumetric_iou
    from csgfit.synthetic.scanner import ScannerConfig, virtual_scan
    from csgfit.synthetic.scenes import make_scene

    settings = dict(CONDITIONS[condition])
    offset = float(settings.pop("offset", 0.0))
    seed = SEED0 + kinds().index(kind)
    scene = make_scene(kind, seed)
    scan = virtual_scan(scene.mesh, ScannerConfig(**settings), seed=seed)
    row = {"condition": condition, "kind": kind, "seed": seed, "n_points": int(len(scan.points))}
    t = time.perf_counter()
    try:
        fit = fit_primitives(scan.points + offset, seed=0, threads=1)
    except CsgfitError as exc:
        return {**row, "seconds": time.perf_counter() - t, "error": f"{type(exc).__name__}: {exc}"}
    except Exception as exc:  # noqa: BLE001  a crash is a result here
        return {**row, "seconds": time.perf_counter() - t, "crash": f"{type(exc).__name__}: {exc}"[:300]}
    row["seconds"] = time.perf_counter() - t
    m = fit.metrics
    mesh = fit.to_mesh()
    mesh.apply_translation([-offset] * 3)
    row.update(n_prims=int(m["n_prims"]), verdict=m["verdict"], fallback=m["fallback"], seen=m.get("seen"),
               cd=float(chamfer(scan.mesh, mesh)["cd_norm"]), iou=float(volumetric_iou(scan.mesh, mesh)))
    return row


def _job(args: tuple[str, str]) -> dict:
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return run_one(*args)


def summarize(rows: list[dict]) -> dict:
    ok = [r for r in rows if "cd" in r]
    mean = (lambda k: float(np.mean([r[k] for r in ok])) if ok else None)
    return {"n": len(rows), "failed": len(rows) - len(ok), "crashes": sum("crash" in r for r in rows),
            "cd": mean("cd"), "iou": mean("iou"), "median_seconds": float(np.median([r["seconds"] for r in rows])),
            **{v: sum(r.get("verdict") == v for r in ok) for v in ("good", "partial", "poor", "fallback")},
            "wrong_good": sum(r.get("verdict") == "good" and r["iou"] < 0.5 for r in ok)}


def _csgfit_commit() -> str:
    """The commit of the csgfit that ran (PYTHONPATH may point at another checkout than this script's)."""
    import csgfit

    return commit_id(Path(csgfit.__file__).resolve().parents[1])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--conditions", default=",".join(CONDITIONS), help="comma-separated names of CONDITIONS")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--name", default="conditions")
    args = ap.parse_args()
    mark_partial_if_subset(args, ap, "conditions")
    conds = [c for c in args.conditions.split(",") if c]
    unknown = sorted(set(conds) - set(CONDITIONS))
    if unknown:
        ap.error(f"unknown conditions {unknown}; known: {', '.join(CONDITIONS)}")
    jobs = [(c, k) for c in conds for k in kinds()]
    t0 = time.perf_counter()
    rows = []
    with ProcessPoolExecutor(max(1, args.workers), initializer=_warm) as pool:
        for i, row in enumerate(pool.map(_job, jobs), 1):
            rows.append(row)
            what = row.get("error") or row.get("crash") or (
                f"{row['verdict']:8s} prims {row['n_prims']:2d} cd {row['cd']:.4f} iou {row['iou']:.3f}")
            print(f"[{i}/{len(jobs)}] {row['condition']:13s} {row['kind']:21s} {row['seconds']:5.1f} s  {what}",
                  flush=True)
    summary = {c: summarize([r for r in rows if r["condition"] == c]) for c in conds}
    payload = {"config": {"conditions": {c: CONDITIONS[c] for c in conds}, "kinds": kinds(), "seed0": SEED0,
                          "fit_seed": 0, "threads": 1, "workers": args.workers, "pipeline": "default",
                          "csgfit_commit": _csgfit_commit()},
               "wall_seconds": time.perf_counter() - t0, "summary": summary, "rows": rows}
    path = write_result(args.name, payload)
    head = ["condition", "n", "failed", "crashes", "CD_norm", "IoU", "good", "partial", "poor", "fallback",
            "good with IoU < 0.5", "median s"]
    body = [[c, s["n"], s["failed"], s["crashes"], f"{s['cd']:.4f}" if s["cd"] is not None else "-",
             f"{s['iou']:.3f}" if s["iou"] is not None else "-", s["good"], s["partial"], s["poor"], s["fallback"],
             s["wrong_good"], f"{s['median_seconds']:.1f}"] for c, s in summary.items()]
    table = "\n".join(["| " + " | ".join(map(str, r)) + " |" for r in
                       [head, ["---"] * len(head), *body]])
    worst = sorted((r for r in rows if "iou" in r), key=lambda r: r["iou"])[:12]
    wt = "\n".join(f"| {r['condition']} | {r['kind']} | {r['verdict']} | {r['n_prims']} | {r['cd']:.4f} | "
                   f"{r['iou']:.3f} |" for r in worst)
    doc = (f"# Scan conditions (default pipeline, {len(kinds())} scene kinds per condition)\n\n"
           f"Config: `{json.dumps(relative_paths(payload['config']))}`\n\n{table}\n\n"
           f"## Lowest IoU\n\n| condition | kind | verdict | prims | CD_norm | IoU |\n|---|---|---|---|---|---|\n{wt}\n")
    result_path(args.name, ".md").write_text(doc)
    print("\n" + table)
    print(f"wrote {path.relative_to(RESULTS.parents[1])}")


if __name__ == "__main__":
    main()
