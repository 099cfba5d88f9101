"""What a user waits for: ``csgfit SCAN -o tree.json`` end to end on every kind of input, beside an open3d reference
timed on the same file in the same run.

    python benchmarks/speed.py [--settings uniform,six_views,from_above,captures,200k,5M] [--every 3]
                               [--threads 2] [--timeout 180] [--name speed]

Every measurement is a fresh process, timed from its start to its exit (Python start and imports included) with
its peak memory (``ru_maxrss`` of that process, from ``os.wait4``):

- fit: ``csgfit SCAN -o tree.json --threads N -q`` (the default pipeline, its 20 s time budget included);
- reference: ``python -c`` with open3d alone on the same file: read it, voxel down-sample to about the default
  pipeline's 20,000 points, estimate normals (30 neighbours), detect up to 6 planes with RANSAC
  (``segment_plane``: 0.5 % of the diagonal, 1,000 iterations; each plane's inliers removed; stops below 5 % of
  the points) and cluster the rest with DBSCAN (eps 2 % of the diagonal): the open3d work any segmentation
  pipeline starts with, whatever it does next. ``ratio`` = fit seconds / reference seconds of that file.

Settings (the clouds are written as PLY in a temporary folder first):

- ``uniform``: the public InverseCSG models' area-uniform samples with normals (``scan.ply`` of each model in
  ../shared/benchmarks/inversecsg), every ``--every``-th model in name order (14 of 40 by default);
- ``six_views`` / ``from_above``: the same models through the ``full_noisy`` / ``top4_noisy`` scanner presets
  (``csgfit.synthetic.scanner``; 100 mm diagonal, the model's pose and seed as benchmarks/scans.py draws them),
  xyz only;
- ``captures``: the real depth-camera captures in ../shared/captures;
- ``200k`` / ``5M``: the speed scene (``make_scene("flange", 0)``) sampled with 200,000 / 5,000,000 area-uniform
  points with normals.

Writes benchmarks/results/<name>.json and .md: per input the seconds, peak MB, reference seconds, ratio, verdict,
primitive count and whether the time budget ran out; per setting the median and max seconds, the median ratio and
how many inputs took more than 20 s.
"""
from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path


sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import REPO, mark_partial_if_subset, relative_paths, result_path, write_result  # noqa: E402
from external import DATA, child_env, fmt, table  # noqa: E402

SETTINGS = ("uniform", "six_views", "from_above", "captures", "200k", "5M")
PRESETS = {"six_views": "full_noisy", "from_above": "top4_noisy"}
CAPTURES = REPO.parent / "shared" / "captures"
STAGES = ("preprocess", "segmentation", "fit", "assemble")
#: Goals (seconds, median) per setting; every input of at most 50,000 points within MAX_SECONDS.
GOALS = {"uniform": 3.0, "six_views": 5.0, "from_above": 5.0, "captures": 5.0}
MAX_SECONDS = 20.0
MAX_RATIO = {"200k": 3.0}

REFERENCE = r"""
import sys
import numpy as np
import open3d as o3d
path, target = sys.argv[1], int(sys.argv[2])
pc = o3d.io.read_point_cloud(path)
P = np.asarray(pc.points)
diag = float(np.linalg.norm(P.max(0) - P.min(0)))
probe = diag / 100
n0 = len(pc.voxel_down_sample(probe).points)
down = pc.voxel_down_sample(probe * np.sqrt(n0 / target)) if n0 else pc
down.estimate_normals(o3d.geometry.KDTreeSearchParamKNN(30))
o3d.utility.random.seed(0)
rest, n = down, len(down.points)
for _ in range(6):
    if len(rest.points) < max(100, 0.05 * n):
        break
    _, inliers = rest.segment_plane(distance_threshold=0.005 * diag, ransac_n=3, num_iterations=1000)
    if len(inliers) < 0.05 * n:
        break
    rest = rest.select_by_index(inliers, invert=True)
labels = np.asarray(rest.cluster_dbscan(eps=0.02 * diag, min_points=10, print_progress=False))
print(len(down.points), int(labels.max() + 1) if len(labels) else 0)
"""


def timed_process(cmd: list[str], env: dict, timeout: float) -> dict:
    """Run ``cmd`` to its exit: wall seconds, peak memory (MB, ``os.wait4``), exit code; ``status`` ok / crash /
    timeout."""
    t0 = time.perf_counter()
    proc = subprocess.Popen(cmd, env=env, cwd=REPO, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    while True:
        pid, status, usage = os.wait4(proc.pid, os.WNOHANG)
        if pid:
            seconds = time.perf_counter() - t0
            break
        if time.perf_counter() - t0 > timeout:
            proc.kill()
            os.wait4(proc.pid, 0)
            return {"status": "timeout", "seconds": timeout, "peak_mb": None, "error": f"timeout after {timeout:g} s"}
        time.sleep(0.01)
    code = os.waitstatus_to_exitcode(status)
    err = proc.stderr.read().decode(errors="replace").strip().splitlines() if proc.stderr else []
    proc.stderr.close()
    return {"status": "ok" if code == 0 else "crash", "seconds": seconds, "peak_mb": usage.ru_maxrss / 1024,
            "exit": code, "stderr": [ln for ln in err if ln.strip()][-3:]}


def benchmark_scan(path, n_points: int, *, kind: str = "flange"):
    """The speed scene: ``make_scene(kind, 0)`` sampled with ``n_points`` area-uniform points
    (``scan_scene(..., seed=0)``), written as PLY at ``path``; returns (scene, path)."""
    from csgfit.exchange.io import write_cloud
    from csgfit.synthetic.scenes import make_scene, scan_scene

    scene = make_scene(kind, 0)
    pts, nrm = scan_scene(scene, n_points=n_points, seed=0)
    return scene, write_cloud(path, pts, nrm)


def inputs(setting: str, folder: Path, every: int) -> list[tuple[str, Path, int]]:
    """(name, PLY path, points) of a setting's clouds, written into ``folder``."""
    from csgfit.exchange.io import read_cloud, write_cloud

    folder.mkdir(parents=True, exist_ok=True)
    if setting == "captures":
        return [(p.stem, p, len(read_cloud(p).points)) for p in sorted(CAPTURES.glob("*.ply"))]
    if setting in ("200k", "5M"):
        n = 200_000 if setting == "200k" else 5_000_000
        _, path = benchmark_scan(folder / f"flange_{setting}.ply", n)
        return [(f"flange_{setting}", Path(path), n)]
    models = sorted(p.parent.name for p in DATA.glob("*/mesh.off"))[::every]
    out = []
    for name in models:
        if setting == "uniform":
            out.append((name, DATA / name / "scan.ply", len(read_cloud(DATA / name / "scan.ply").points)))
            continue
        from csgfit.metrics import load_mesh
        from csgfit.synthetic.scanner import scanner_preset, virtual_scan
        from scans import part_seed

        scan = virtual_scan(load_mesh(DATA / name / "mesh.off"), scanner_preset(PRESETS[setting], diag_mm=100.0),
                            seed=part_seed(name))
        path = write_cloud(folder / f"{name}.ply", scan.points)
        out.append((name, Path(path), len(scan.points)))
    return out


def fit_and_reference(name: str, cloud: Path, out: Path, threads: int, timeout: float) -> dict:
    exe = Path(sys.executable).with_name("csgfit")
    tree = out / f"{name}.tree.json"
    env = child_env(threads)
    fit = timed_process([str(exe), str(cloud), "-o", str(tree), "--threads", str(threads), "-q"], env, timeout)
    ref = timed_process([sys.executable, "-c", REFERENCE, str(cloud), "20000"], env, timeout)
    row = {"fit": fit, "reference": ref,
           "ratio": fit["seconds"] / ref["seconds"] if fit["status"] == ref["status"] == "ok" else None}
    if fit["status"] == "ok" and tree.is_file():
        doc = json.loads(tree.read_text())
        m = doc.get("metrics", {})
        row.update(verdict=m.get("verdict"), n_prims=m.get("n_prims"), fallback=m.get("fallback"),
                   budget_cut=(m.get("time_budget") or {}).get("cut"),
                   retries=len(m.get("attempts") or [None]) - 1)
    return row


def summarize(setting: str, rows: list[dict]) -> dict:
    ok = [r for r in rows if r["fit"]["status"] == "ok"]
    secs = [r["fit"]["seconds"] for r in ok]
    ratios = [r["ratio"] for r in ok if r["ratio"] is not None]
    small = [r for r in rows if r["points"] <= 50_000]
    return {"setting": setting, "n": len(rows), "failed": len(rows) - len(ok),
            "median_s": statistics.median(secs) if secs else None, "max_s": max(secs) if secs else None,
            "median_reference_s": statistics.median([r["reference"]["seconds"] for r in rows]) if rows else None,
            "median_ratio": statistics.median(ratios) if ratios else None,
            "over_20s": sum(r["fit"]["seconds"] > MAX_SECONDS or r["fit"]["status"] != "ok" for r in small),
            "budget_ran_out": sum(bool(r.get("budget_cut")) for r in rows),
            "peak_mb": max((r["fit"]["peak_mb"] or 0) for r in rows) if rows else None,
            "goal_median_s": GOALS.get(setting), "goal_ratio": MAX_RATIO.get(setting)}


def markdown(summary: list[dict], rows: list[dict], config: dict, commit: str) -> str:
    lines = ["# speed: `csgfit SCAN -o tree.json` end to end, beside an open3d reference on the same file", "",
             f"Commit {commit}; {config['threads']} threads; `python benchmarks/speed.py` "
             f"(InverseCSG models number 1, {1 + config['every']}, {1 + 2 * config['every']}, ... in name order). Seconds from the process start to its exit; the "
             "reference is open3d's read + voxel + normals + RANSAC planes + DBSCAN on the same file, in the same run.",
             "",
             "| setting | inputs | median s (goal) | max s | > 20 s | median reference s | median fit / reference "
             "(goal) | budget ran out | peak MB |", "|---|---|---|---|---|---|---|---|---|"]
    for s in summary:
        goal = f" (<= {s['goal_median_s']:g})" if s["goal_median_s"] else ""
        rgoal = f" (<= {s['goal_ratio']:g})" if s["goal_ratio"] else ""
        lines.append(f"| {s['setting']} | {s['n']} | {fmt(s['median_s'], '.2f')}{goal} | {fmt(s['max_s'], '.2f')} | "
                     f"{s['over_20s']} | {fmt(s['median_reference_s'], '.2f')} | {fmt(s['median_ratio'], '.1f')}{rgoal} | "
                     f"{s['budget_ran_out']} | {fmt(s['peak_mb'], '.0f')} |")
    lines += ["", "## inputs", "", "| setting | input | points | s | reference s | ratio | peak MB | verdict | prims | "
              "retries | budget cut |", "|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        cut = ", ".join(r.get("budget_cut") or []) or "-"
        lines.append(f"| {r['setting']} | {r['name']} | {r['points']:,d} | {fmt(r['fit']['seconds'], '.2f')} | "
                     f"{fmt(r['reference']['seconds'], '.2f')} | {fmt(r['ratio'], '.1f')} | "
                     f"{fmt(r['fit']['peak_mb'], '.0f')} | {r.get('verdict', r['fit']['status'])} | "
                     f"{fmt(r.get('n_prims'))} | {fmt(r.get('retries'))} | {cut} |")
    return "\n".join(lines) + "\n"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--settings", default=",".join(SETTINGS))
    ap.add_argument("--every", type=int, default=3, help="every k-th InverseCSG model in name order")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--timeout", type=float, default=180.0, help="seconds per process")
    ap.add_argument("--name", default="speed")
    args = ap.parse_args()
    mark_partial_if_subset(args, ap, "settings", "every")
    settings = [s for s in args.settings.split(",") if s]
    bad = [s for s in settings if s not in SETTINGS]
    if bad:
        ap.error(f"unknown setting(s): {', '.join(bad)}")

    rows: list[dict] = []
    with tempfile.TemporaryDirectory() as tmp:
        for setting in settings:
            clouds = inputs(setting, Path(tmp) / setting, args.every)
            for name, cloud, n in clouds:
                r = {"setting": setting, "name": name, "points": n,
                     **fit_and_reference(name, cloud, Path(tmp) / setting, args.threads, args.timeout)}
                rows.append(r)
                print(f"{setting:>10} {name:<26} {n:>9,d} pts  fit {fmt(r['fit']['seconds'], '.2f')} s "
                      f"({r['fit']['status']}, {r.get('verdict')}, {fmt(r.get('n_prims'))} prims"
                      f"{', budget cut' if r.get('budget_cut') else ''})  reference "
                      f"{fmt(r['reference']['seconds'], '.2f')} s  ratio {fmt(r['ratio'], '.1f')}", flush=True)
    summary = [summarize(s, [r for r in rows if r["setting"] == s]) for s in settings]
    header = ["setting", "n", "median s", "max s", "> 20 s", "ref median s", "median ratio", "budget ran out",
              "peak MB"]
    print("\n" + table(header, [[s["setting"], s["n"], fmt(s["median_s"], ".2f"), fmt(s["max_s"], ".2f"),
                                 s["over_20s"], fmt(s["median_reference_s"], ".2f"), fmt(s["median_ratio"], ".1f"),
                                 s["budget_ran_out"], fmt(s["peak_mb"], ".0f")] for s in summary]))
    config = {**vars(args), "settings": settings, "reference": "open3d read + voxel + normals + RANSAC planes + DBSCAN"}
    path = write_result(args.name, {"config": config, "summary": summary, "rows": rows})
    commit = json.loads(path.read_text())["commit"]
    md = result_path(args.name, ".md")
    md.write_text(relative_paths(markdown(summary, rows, config, commit[:10])))
    print(f"wrote {path} and {md}")


if __name__ == "__main__":
    main()
