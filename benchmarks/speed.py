"""Speed and peak memory of fit_primitives, end to end and per stage, beside an open3d-only reference.

    python benchmarks/speed.py [--sizes 50000 200000 1000000] [--threads 2] [--kind flange] [--repeat 1]

The scan is a csgfit.synthetic.scenes part (``make_scene(kind, 0)``, default a flange) sampled with N area-uniform points
(``scan_scene(..., seed=0)``), written as PLY. Every measurement runs in a fresh subprocess, so its peak memory
is that process's own ``resource.getrusage(RUSAGE_SELF).ru_maxrss`` (C++ allocations of open3d / manifold3d
included, unlike tracemalloc):

- fit: ``fit_primitives(scan, seed=0, threads=...)``; seconds of the call (reading the file included; torch,
  open3d, manifold3d and csgfit are imported before it, reported as ``import s``), ``fit.timings`` per stage and
  ``other`` = the call minus the stages (reading, checks, metrics against the scan) (benchmarks/external.py
  ``run_fit``);
- reference: the same file read with csgfit.exchange.io, then open3d ``voxel_down_sample`` to about the default pipeline's
  20,000 points (one probe at diag / 100, one rescaled pass) and ``cluster_dbscan`` (eps = 0.02 x diag, the
  default ``cluster_eps_frac``, min_points 10) on the result: the cost of the open3d work every pipeline does.

``ratio`` = fit seconds / reference seconds (both include the read). With ``--repeat k`` each is run k times
and the median seconds / max memory are reported. Writes benchmarks/results/speed.json.
"""
from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import mark_partial_if_subset, write_result  # noqa: E402
from external import REPO, child_env, fmt, run_fit, table  # noqa: E402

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
STAGES = ("preprocess", "segmentation", "fit", "assemble")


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


def benchmark_scan(path, n_points: int, *, kind: str = "flange"):
    """The benchmark scan: ``make_scene(kind, 0)`` sampled with ``n_points`` area-uniform points
    (``scan_scene(..., seed=0)``), written as PLY at ``path``; returns (scene, path)."""
    from csgfit.exchange.io import write_cloud
    from csgfit.synthetic.scenes import make_scene, scan_scene

    scene = make_scene(kind, 0)
    pts, nrm = scan_scene(scene, n_points=n_points, seed=0)
    return scene, write_cloud(path, pts, nrm)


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


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--sizes", type=int, nargs="+", default=[50_000, 200_000, 1_000_000])
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--kind", default="flange")
    ap.add_argument("--repeat", type=int, default=1)
    ap.add_argument("--timeout", type=float, default=600.0, help="seconds per subprocess")
    ap.add_argument("--pipeline", default="default")
    args = ap.parse_args()
    mark_partial_if_subset(args, ap, "sizes")

    scene, rows = measure(args.sizes, threads=args.threads, kind=args.kind, repeat=args.repeat,
                          timeout=args.timeout, pipeline=args.pipeline)

    header = ["points", "call s", *[f"{k} s" for k in STAGES], "other s", "import s", "fit peak MB", "ref s",
              "ref read", "ref voxel", "ref dbscan", "ref points", "ref peak MB", "fit / ref", "n_prims"]
    body = []
    for r in rows:
        f, ref, t = r["fit"], r["reference"], r["fit"].get("timings") or {}
        other = f["seconds"] - sum(t.get(k, 0.0) for k in STAGES) if t else None
        body.append([f"{r['points']:,d}", fmt(f.get("seconds"), ".2f"), *[fmt(t.get(k), ".2f") for k in STAGES],
                     fmt(other, ".2f"), fmt(f.get("import_seconds"), ".2f"), fmt(f.get("peak_rss_mb"), ".0f"),
                     fmt(ref.get("seconds"), ".2f"), fmt(ref.get("read"), ".2f"),
                     fmt(ref.get("voxel"), ".2f"), fmt(ref.get("dbscan"), ".2f"), fmt(ref.get("downsampled")),
                     fmt(ref.get("peak_rss_mb"), ".0f"), fmt(r["ratio"], ".1f"), fmt(f.get("n_prims"))])
    print("\n" + table(header, body))
    print(f"\n{scene.name} ({scene.tree.n_primitives} primitives), {args.threads} threads, "
          f"median of {args.repeat} run(s); peak MB = ru_maxrss of each subprocess")
    path = write_result("speed", {"config": {**vars(args), "scene": scene.name, "scan_seed": 0}, "rows": rows})
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
