"""Scaling with the scan size: seconds and peak RSS for 1e5, 1e6, 5e6 points, with the log-log slopes.

    python benchmarks/scale.py [--sizes 100000 1000000 5000000] [--threads 2] [--kind flange]

The measurement is benchmarks/speed.py's (each fit and each open3d read + voxel-down-sample + DBSCAN reference
in a fresh subprocess, peak memory = its ru_maxrss); this script adds the slopes of log(seconds) and
log(peak MB) against log(points), for the fit and for the reference measured in the same run.
Writes benchmarks/results/scale.json.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import mark_partial_if_subset, write_result  # noqa: E402
from speed import measure  # noqa: E402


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
