"""The guard's scan distances of finished benchmark fits, beside the ground truth's verdict on them.

    python benchmarks/guard_calibration.py --result benchmarks/results/scans.json
                                           [--out out/benchmarks/scans] [--workers 2] [--name NAME]

For every csgfit row of a ``benchmarks/scans.py`` result, the fit's saved mesh (``<out>/<model>/<setting>.ply``)
is checked again against its saved scan (``<setting>_scan.ply``) the way the pipeline's guard checks it
(:func:`csgfit.assemble.guard.check_fit` on the default pipeline's preprocessed points, normals and spacing,
seed 0), with the code of this checkout. Each row gets the surface -> scan means over every seen-facing
surface sample (``extra``) and over the exposed ones only (``open_extra``, what the verdict bounds by
``GOOD_EXTRA``), and the unsupported share; the summary gives their percentiles on the fits close to the ground
truth (CD <= 0.008 and, where scored, IoU >= 0.9) and on the others, and which fits a bound would flag.
Writes benchmarks/results/<name>.json (default ``guard_calibration``).
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import write_result  # noqa: E402

CLOSE_CD, CLOSE_IOU = 0.008, 0.9


def _check(job: tuple[str, str]) -> dict | None:
    """The guard's numbers for one saved fit (None when its mesh is missing or empty)."""
    folder, setting = job
    import pipelines
    import trimesh

    from csgfit.assemble.guard import check_fit
    from csgfit.exchange.io import read_cloud
    from csgfit.stages import ScanInput, build_chain
    from regpn.threads import hold_thread_limit

    hold_thread_limit(1)
    mesh_path = Path(folder) / f"{setting}.ply"
    if not mesh_path.is_file():
        return None
    mesh = trimesh.load(mesh_path, force="mesh", process=False)
    if len(mesh.faces) == 0:
        return None
    chain = build_chain(pipelines.load("default"))
    _, _, preprocess, settings = chain.steps[0]
    pts = read_cloud(Path(folder) / f"{setting}_scan.ply").points
    pre = preprocess(ScanInput(pts, None), settings, seed=0, output=chain.output).pre
    c = check_fit(pre.points, mesh, seed=0, normals=pre.normals, spacing=pre.spacing)
    return {"extra": c.extra, "open_extra": c.open_extra, "unsupported": c.unsupported,
            "extra_limit": c.extra_limit, "seen": c.seen, "scan_to_fit": c.scan_to_fit}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--result", required=True, help="a benchmarks/scans.py result (.json)")
    ap.add_argument("--out", default=None, help="its output folder (default: the result's config.out)")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--name", default=None)
    args = ap.parse_args()

    from multiprocessing import Pool

    import numpy as np

    result = json.loads(Path(args.result).read_text())
    out = Path(args.out or result["config"]["out"])
    rows = [r for r in result["rows"] if r["method"] == "csgfit"]
    with Pool(args.workers) as pool:
        got = pool.map(_check, [(str(out / r["model"]), r["setting"]) for r in rows], chunksize=1)
    fits = []
    for r, g in zip(rows, got):
        if g is None:
            continue
        close = r["cd"] is not None and r["cd"] <= CLOSE_CD and (r.get("iou") is None or r["iou"] >= CLOSE_IOU)
        fits.append({"model": r["model"], "setting": r["setting"], "cd": r["cd"], "iou": r.get("iou"),
                     "verdict": (r.get("fit_metrics") or {}).get("verdict"), "close": close, **g})

    def pct(values):
        return {f"p{q}": float(np.percentile(values, q)) for q in (50, 90, 99, 100)} if values else None

    summary = {}
    for key in ("extra", "open_extra", "unsupported"):
        summary[key] = {"close": pct([f[key] for f in fits if f["close"]]),
                        "far": pct([f[key] for f in fits if not f["close"]])}
    flagged = {}
    for bound in (0.010, 0.012, 0.015):
        for key in ("extra", "open_extra"):
            hit = [f for f in fits if f[key] > max(bound, f["extra_limit"] - 0.012 + bound)]
            flagged[f"{key}>{bound}"] = {"far": sum(not f["close"] for f in hit), "close": [
                f"{f['model']} {f['setting']}" for f in hit if f["close"]]}
    n_close = sum(f["close"] for f in fits)
    print(f"{len(fits)} fits ({n_close} close to the ground truth, {len(fits) - n_close} not)")
    for key, v in summary.items():
        c, f = v["close"], v["far"]
        print(f"  {key:<12} close: median {c['p50']:.4f}, 99th pct {c['p99']:.4f}, max {c['p100']:.4f}"
              + (f"; far: median {f['p50']:.4f}" if f else ""))
    for k, v in flagged.items():
        print(f"  {k:<18} flags {v['far']} far fits and {len(v['close'])} close ones {v['close']}")
    name = args.name or "guard_calibration"
    write_result(name, {"config": {**vars(args), "close_cd": CLOSE_CD, "close_iou": CLOSE_IOU},
                        "summary": summary, "flagged": flagged, "fits": fits})


if __name__ == "__main__":
    main()
