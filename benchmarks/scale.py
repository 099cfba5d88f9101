"""Scaling with the scan size: seconds and peak RSS for 1e5, 1e6, 5e6 points, with the log-log slopes.

    python benchmarks/scale.py [--sizes 100000 1000000 5000000] [--threads 2] [--kind flange]

Each fit (``fit_primitives`` in a fresh subprocess, heavy imports outside the timed call) and each open3d read +
voxel-down-sample + DBSCAN reference runs in a fresh subprocess, peak memory = its ru_maxrss; this script adds the slopes of log(seconds) and
log(peak MB) against log(points), for the fit and for the reference measured in the same run.
Writes benchmarks/results/scale.json.
"""
from __future__ import annotations

import argparse
import json
import subprocess
import tempfile
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import mark_partial_if_subset, write_result  # noqa: E402
from external import REPO, child_env, fmt, run_fit  # noqa: E402
from speed import STAGES, benchmark_scan  # noqa: E402

# the reference of this script: open3d's read, voxel down-sample and DBSCAN (benchmarks/speed.py adds normals and
# RANSAC for its whole-process reference)
REFERENCE = r"""
import json, resource, sys, time
import numpy as np
import open3d as o3d
from csgfit.exchange.io import read_cloud
path, target = sys.argv[1], int(sys.argv[2])
t0 = time.perf_counter()
points = read_cloud(path).points
t1 = time.perf_counter()
pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points))
diag = float(np.linalg.norm(points.max(0) - points.min(0)))
probe = diag / 100
n0 = len(pc.voxel_down_sample(probe).points)
voxel = probe * np.sqrt(n0 / target)
down = pc.voxel_down_sample(voxel)
t2 = time.perf_counter()
labels = np.asarray(down.cluster_dbscan(eps=0.02 * diag, min_points=10, print_progress=False))
t3 = time.perf_counter()
print("@@RESULT@@" + json.dumps({"seconds": t3 - t0, "read": t1 - t0, "voxel": t2 - t1, "dbscan": t3 - t2,
      "downsampled": len(down.points), "voxel_size": float(voxel), "clusters": int(labels.max() + 1),
      "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024}), flush=True)
"""

def run_reference(scan: Path, threads: int, timeout: float, target: int = 20000) -> dict:
    env = child_env(threads)
    try:
        out = subprocess.run([sys.executable, "-c", REFERENCE, str(scan), str(target)], capture_output=True,
                             text=True, env=env, cwd=REPO, timeout=timeout)
    except subprocess.TimeoutExpired:
        return {"status": "timeout", "error": f"timeout after {timeout:g} s"}
    found = [line for line in out.stdout.splitlines() if line.startswith("@@RESULT@@")]
    if out.returncode != 0 or not found:
        lines = out.stderr.strip().splitlines()
        return {"status": "crash", "error": lines[-1] if lines else f"exit code {out.returncode}"}
    return {"status": "ok", **json.loads(found[-1][len("@@RESULT@@"):])}


def _combine(runs: list[dict]) -> dict:
    """Median seconds (and stage seconds), max peak memory over repeated runs; the first run's other fields."""
    ok = [r for r in runs if r.get("status") == "ok"]
    if not ok:
        return {**runs[0], "runs": runs}
    out = dict(ok[0])
    out["seconds"] = float(np.median([r["seconds"] for r in ok]))
    out["peak_rss_mb"] = float(max(r["peak_rss_mb"] for r in ok))
    if "timings" in out:
        out["timings"] = {k: float(np.median([r["timings"][k] for r in ok])) for k in ok[0]["timings"]}
    out["runs"] = [{k: r.get(k) for k in ("status", "seconds", "peak_rss_mb", "error")} for r in runs]
    return out


def measure(sizes, *, threads: int = 2, kind: str = "flange", repeat: int = 1, timeout: float = 600.0,
            pipeline: str = "default"):
    """Fit and reference runs (fresh subprocesses) for each scan size; returns (scene, rows)."""
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for n in sizes:
            scene, scan = benchmark_scan(Path(tmp) / f"scan_{n}.ply", n, kind=kind)
            ref = _combine([run_reference(scan, threads, timeout) for _ in range(repeat)])
            fit = _combine([run_fit(scan, Path(tmp) / "out", f"fit_{n}", threads=threads, timeout=timeout,
                                    pipeline=pipeline) for _ in range(repeat)])
            for r in (fit, ref):
                r.pop("mesh", None)
            ratio = fit["seconds"] / ref["seconds"] if fit.get("status") == ref.get("status") == "ok" else None
            rows.append({"points": n, "fit": fit, "reference": ref, "ratio": ratio})
            t = fit.get("timings") or {}
            print(f"{n:>9,d} points: fit {fmt(fit.get('seconds'), '.2f')} s ({fit.get('status')}), "
                  + ", ".join(f"{k} {fmt(t.get(k), '.2f')}" for k in STAGES)
                  + f", peak {fmt(fit.get('peak_rss_mb'), '.0f')} MB | reference {fmt(ref.get('seconds'), '.2f')} s, "
                  f"{fmt(ref.get('peak_rss_mb'), '.0f')} MB | ratio {fmt(ratio, '.1f')}", flush=True)
    return scene, rows




def loglog_slope(points, values) -> float:
    return float(np.polyfit(np.log(points), np.log(values), 1)[0])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--sizes", type=int, nargs="+", default=[100_000, 1_000_000, 5_000_000])
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--kind", default="flange")
    ap.add_argument("--timeout", type=float, default=900.0)
    args = ap.parse_args()
    mark_partial_if_subset(args, ap, "sizes")
    scene, rows = measure(args.sizes, threads=args.threads, kind=args.kind, timeout=args.timeout)
    ok = [r for r in rows if r["fit"].get("status") == "ok" and r["reference"].get("status") == "ok"]
    slopes = {}
    if len(ok) >= 2:
        n = [r["points"] for r in ok]
        for who in ("fit", "reference"):
            for key in ("seconds", "peak_rss_mb"):
                slopes[f"{who}_{key}"] = loglog_slope(n, [r[who][key] for r in ok])
    for r in rows:
        f, ref = r["fit"], r["reference"]
        print(f"{r['points']:>10,d} points: fit {f.get('seconds', float('nan')):8.2f} s {f.get('peak_rss_mb', 0):7.0f} MB"
              f" | reference {ref.get('seconds', float('nan')):7.2f} s {ref.get('peak_rss_mb', 0):7.0f} MB")
    print("log-log slopes: " + ", ".join(f"{k} {v:.2f}" for k, v in slopes.items()))
    write_result("scale", {"config": {**vars(args), "scene": scene.name}, "rows": rows, "loglog_slopes": slopes})


if __name__ == "__main__":
    main()
