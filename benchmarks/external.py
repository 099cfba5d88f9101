"""External benchmark: csgfit on the public InverseCSG example models (shared/benchmarks/README.md).

    python benchmarks/external.py [--models one_cube,torus] [--variants clean,noisy] [--timeout 120]
                                  [--threads 2] [--workers 1] [--data PATH] [--out out/benchmarks/external]

For each model and scan (``scan.ply`` = clean, ``scan_noisy.ply`` = noisy) ``fit_primitives(scan, seed=0,
threads=...)`` runs in its own subprocess with a timeout (a hang or crash is counted as a failure with the
README's convention, not the end of the run); the predicted mesh and tree.json go to ``--out``. The mesh is
scored against ``mesh.off`` with :mod:`csgfit.metrics` (IoU only where ``meta.json`` has ``score_iou``). The
trivial baselines of the README (aabb, obb, convex hull of the clean scan points) are scored in the same run.
Organic models (spot, torus, double_torus) are summarised separately from the primitive-built ones.
Writes benchmarks/results/external.json and external.md (``--name`` for another name; paths relative to the
repository).
"""
from __future__ import annotations

import argparse
import json
import os
import re
import signal
import subprocess
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import mark_partial_if_subset, relative_paths, result_path, write_result  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
DATA = Path(__file__).resolve().parents[2] / "shared" / "benchmarks" / "inversecsg"
ORGANIC = ("spot", "torus", "double_torus")
VARIANTS = {"clean": "scan.ply", "noisy": "scan_noisy.ply"}
BASELINES = ("aabb", "obb", "hull")
#: The README's baseline means on the 40 PUBLIC models (cd_norm, F@1%, IoU over the 33 watertight).
README_BASELINES = {"aabb": (0.0588, 0.294, 0.326), "obb": (0.0498, 0.345, 0.381), "hull": (0.0262, 0.542, 0.517)}
METRIC_KEYS = ("cd", "cd_raw", "cd_surface", "fscore", "precision", "recall", "iou", "iou_method", "iou_missing",
               "nc", "valid", "watertight", "coverage", "n_faces", "failed", "error")

CHILD = r"""
import json, os, resource, sys, time
scan, out_dir, stem, seed, threads, pipeline = sys.argv[1:7]
rss = lambda: resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
t = time.perf_counter()
import numpy as np, open3d, manifold3d, scipy.spatial, torch, trimesh  # heavy imports outside the timed call
import csgfit.api, csgfit.assemble.build, csgfit.stages, regpn
from csgfit import fit_primitives
import_seconds, rss_import = time.perf_counter() - t, rss()
t = time.perf_counter()
fit = fit_primitives(scan, pipeline=pipeline, seed=int(seed), threads=int(threads))
seconds = time.perf_counter() - t
mesh = fit.to_mesh()
out = {"seconds": seconds, "timings": fit.timings, "n_prims": len(fit.primitives),
       "kinds": [p.kind for p in fit.primitives], "fit_metrics": fit.metrics,
       "peak_rss_mb": rss(), "rss_after_import_mb": rss_import, "import_seconds": import_seconds, "mesh": None,
       "max_primitives": fit.pipeline.assemble.to_dict().get("max_primitives")}
if len(mesh.faces):
    out["mesh"] = os.path.join(out_dir, stem + ".ply")
    mesh.export(out["mesh"])
fit.save(os.path.join(out_dir, stem + ".tree.json"))
print("@@RESULT@@" + json.dumps(out, default=lambda v: v.item() if hasattr(v, "item") else str(v)), flush=True)
"""


#: What a benchmark row keeps of :func:`run_fit`'s result (besides its status).
FIT_FIELDS = ("n_prims", "kinds", "seconds", "wall_seconds", "timings", "peak_rss_mb", "fit_metrics", "mesh",
              "max_primitives")


def fit_fields(res: dict) -> dict:
    """The csgfit fields of a benchmark row from :func:`run_fit`'s result: method, status and FIT_FIELDS."""
    return {"method": "csgfit", "status": res["status"], **{k: res.get(k) for k in FIT_FIELDS}}


def run_fit(scan, out_dir, stem: str, *, threads: int, timeout: float, seed: int = 0,
            pipeline: str = "default") -> dict:
    """Run ``fit_primitives`` on a scan file in a fresh subprocess (own process group, killed on timeout).

    Returns ``status`` ("ok", "timeout", "crash"), ``error``, ``wall_seconds`` (incl. start-up) and, when ok,
    the child's ``seconds`` (the call; the heavy modules are imported before it, ``import_seconds``), ``timings``,
    ``n_prims``, ``kinds``, ``fit_metrics``, ``peak_rss_mb``
    (ru_maxrss of the child), ``mesh`` (path of the exported mesh or None when the solid is empty).
    """
    Path(out_dir).mkdir(parents=True, exist_ok=True)
    env = child_env(threads)
    cmd = [sys.executable, "-c", CHILD, str(scan), str(out_dir), stem, str(seed), str(threads), pipeline]
    t0 = time.perf_counter()
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env, cwd=REPO,
                            start_new_session=True)
    try:
        stdout, stderr = proc.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.communicate()
        return {"status": "timeout", "error": f"timeout after {timeout:g} s", "wall_seconds": time.perf_counter() - t0}
    wall = time.perf_counter() - t0
    found = [line for line in stdout.splitlines() if line.startswith("@@RESULT@@")]
    if proc.returncode != 0 or not found:
        lines = [line for line in stderr.strip().splitlines() if line.strip()]
        if proc.returncode < 0:
            error = f"killed by signal {-proc.returncode}" + (" (out of memory?)" if proc.returncode == -9 else "")
        else:
            error = lines[-1][:300] if lines else f"exit code {proc.returncode}"
        return {"status": "crash", "error": error, "wall_seconds": wall}
    return {"status": "ok", "error": None, "wall_seconds": wall, **json.loads(found[-1][len("@@RESULT@@"):])}


def child_env(threads: int) -> dict:
    """Environment of a measurement subprocess: this repository importable, OpenMP / BLAS pools of ``threads``."""
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(filter(None, [str(REPO), os.environ.get("PYTHONPATH")])))
    for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
        env[var] = str(threads)
    return env


def baseline_meshes(points) -> dict:
    """The trivial baselines of a point set: axis-aligned box, oriented box, convex hull (trimesh meshes)."""
    import trimesh

    cloud = trimesh.PointCloud(np.asarray(points, np.float64)[:, :3])
    return {"aabb": cloud.bounding_box.to_mesh(), "obb": cloud.bounding_box_oriented.to_mesh(),
            "hull": cloud.convex_hull}


def scad_primitive_count(text: str) -> int:
    """Number of cube / cylinder (cones too) / sphere / rotate_extrude (tori) calls of an OpenSCAD program, user
    modules expanded (no loops)."""
    text = re.sub(r"/\*.*?\*/", "", re.sub(r"//[^\n]*", "", text), flags=re.S)
    modules: dict[str, str] = {}
    for m in list(re.finditer(r"\bmodule\s+(\w+)\s*\([^)]*\)\s*\{", text)):
        depth, i = 1, m.end()
        while depth and i < len(text):
            depth += {"{": 1, "}": -1}.get(text[i], 0)
            i += 1
        modules[m.group(1)] = text[m.end():i - 1]
        text = text.replace(text[m.start():i], " ")

    def count(body: str, seen: tuple = ()) -> int:
        n = len(re.findall(r"\b(?:cube|cylinder|sphere|rotate_extrude)\s*\(", body))
        for name, inner in modules.items():
            if name not in seen:
                n += len(re.findall(rf"\b{name}\s*\(", body)) * count(inner, seen + (name,))
        return n

    return count(text)


def evaluate_row(gt_mesh, pr, *, score_iou: bool, points) -> dict:
    """Metrics of one prediction (mesh, path or None) in the benchmark's row form."""
    from csgfit.metrics import evaluate_prediction

    res = evaluate_prediction(gt_mesh, pr, score_iou=score_iou, points=points)
    return {k: res[k] for k in METRIC_KEYS}


def summarize(rows: list[dict]) -> dict:
    """Means with failures counted (README convention), and over the successful rows only."""
    if not rows:
        return {"n": 0}
    ok = [r for r in rows if not r["failed"]]

    def mean(key, rs):
        vals = [r[key] for r in rs if r.get(key) is not None]
        return float(np.mean(vals)) if vals else None

    secs = [r["seconds"] for r in rows if r.get("seconds") is not None]
    ratios = [r["prims_ratio"] for r in ok if r.get("prims_ratio") is not None]
    return {
        "n": len(rows), "n_failed": len(rows) - len(ok), "n_iou": sum(r["iou"] is not None for r in rows),
        "n_iou_missing": sum(bool(r["iou_missing"]) for r in rows),
        **{k: mean(k, rows) for k in ("cd", "cd_surface", "fscore", "iou", "nc", "coverage")},
        "valid_pct": 100.0 * float(np.mean([bool(r["valid"]) for r in rows])),
        "median_seconds": float(np.median(secs)) if secs else None,
        "mean_prims_ratio": float(np.mean(ratios)) if ratios else None,
        "ok_only": {k: mean(k, ok) for k in ("cd", "cd_surface", "fscore", "iou", "nc")},
    }


_CD_NOISE = 0.0005  # CD_norm differences below this are sampling noise at 50k samples


def diagnose(row: dict, hull: dict | None) -> str:
    """Why a model fails, read from its metrics (the hull baseline of the same model as the yardstick)."""
    if row.get("status") not in (None, "ok"):
        return f"{row['status']}: {row.get('error')}"
    if row["failed"]:
        return f"no mesh: {row['error']}"
    why = []
    if (row.get("fit_metrics") or {}).get("fallback"):
        why.append(f"fallback {row['fit_metrics']['fallback']}")
    if not row["valid"]:
        why.append("invalid mesh (not a watertight manifold)" + ("; IoU counted 0" if row["iou_missing"] else ""))
    if row["iou"] is not None and not row["iou_missing"] and row["iou"] < 0.8:
        why.append(f"low IoU {row['iou']:.2f}")
    if hull is not None and row["cd"] > hull["cd"] + _CD_NOISE:
        why.append(f"CD worse than hull ({row['cd']:.4f} > {hull['cd']:.4f})")
    elif hull is not None and not row["iou_missing"] and row["iou"] is not None and hull["iou"] is not None \
            and row["iou"] < hull["iou"] - 0.01:
        why.append(f"IoU below hull ({row['iou']:.3f} < {hull['iou']:.3f})")
    if row["fscore"] < 0.9:
        why.append(f"low F {row['fscore']:.2f}")
    if row.get("n_prims") is not None and row["n_prims"] == row.get("max_primitives"):
        why.append(f"tree capped at max_primitives ({row['n_prims']})")
    ratio = row.get("prims_ratio")
    if ratio is not None and ratio > 2:
        why.append(f"over-segmented (x{ratio:.1f} primitives)")
    elif ratio is not None and ratio <= 0.5:
        why.append(f"under-segmented (x{ratio:.2f} primitives)")
    return "; ".join(why) or "ok"


def fmt(v, spec: str = ".4f") -> str:
    if v is None:
        return "-"
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, (int, np.integer)):
        return str(int(v))
    return format(float(v), spec)


def table(header: list[str], body: list[list[str]], markdown: bool = False) -> str:
    """A plain-text (aligned) or markdown table."""
    if markdown:
        lines = ["| " + " | ".join(header) + " |", "|" + "|".join("---" for _ in header) + "|"]
        return "\n".join(lines + ["| " + " | ".join(r) + " |" for r in body])
    width = [max(len(str(x)) for x in col) for col in zip(header, *body)]
    line = lambda r: "  ".join(str(x).ljust(w) for x, w in zip(r, width)).rstrip()  # noqa: E731
    return "\n".join([line(header), line(["-" * w for w in width])] + [line(r) for r in body])


SUMMARY_HEADER = ["group", "method", "n", "failed", "CD_norm", "cd_surface", "F@1%", "IoU", "n_iou", "iou_missing",
                  "NC", "valid %", "median s", "prims/scad", "CD ok-only", "F ok-only", "IoU ok-only"]


def summary_line(group: str, method: str, s: dict) -> list[str]:
    o = s.get("ok_only", {})
    return [group, method, fmt(s["n"]), fmt(s["n_failed"]), fmt(s["cd"]), fmt(s["cd_surface"]), fmt(s["fscore"], ".3f"),
            fmt(s["iou"], ".3f"), fmt(s["n_iou"]), fmt(s["n_iou_missing"]), fmt(s["nc"], ".3f"),
            fmt(s["valid_pct"], ".0f"), fmt(s["median_seconds"], ".1f"), fmt(s["mean_prims_ratio"], ".2f"),
            fmt(o.get("cd")), fmt(o.get("fscore"), ".3f"), fmt(o.get("iou"), ".3f")]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data", default=str(DATA))
    ap.add_argument("--models", default="", help="comma-separated model names (default: all in --data)")
    ap.add_argument("--variants", default="clean,noisy")
    ap.add_argument("--timeout", type=float, default=120.0, help="seconds per fit (subprocess)")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--workers", type=int, default=1, help="fits run in parallel")
    ap.add_argument("--pipeline", default="default")
    ap.add_argument("--out", default=str(REPO / "out" / "benchmarks" / "external"), help="predicted meshes")
    ap.add_argument("--baselines-only", action="store_true", help="score the baselines only (checks the evaluator)")
    ap.add_argument("--name", default=None, help="results file name (default external / external_baselines)")
    args = ap.parse_args()
    mark_partial_if_subset(args, ap, "models", "variants")

    from csgfit.exchange.io import read_cloud
    from csgfit.metrics import load_mesh

    data = Path(args.data)
    names = [m for m in args.models.split(",") if m] or sorted(p.parent.name for p in data.glob("*/mesh.off"))
    variants = [v for v in args.variants.split(",") if v]
    bad = [v for v in variants if v not in VARIANTS] + [m for m in names if not (data / m / "mesh.off").is_file()]
    if bad:
        ap.error(f"unknown variant(s) / model(s): {', '.join(bad)}")
    info = {}
    for name in names:
        meta = json.loads((data / name / "meta.json").read_text())
        scad = data / name / "csg.scad"
        info[name] = {"score_iou": bool(meta["score_iou"]), "category": meta["category"],
                      "organic": name in ORGANIC,
                      "scad_prims": scad_primitive_count(scad.read_text()) if scad.is_file() else None}

    gts = {}

    def gt(name):
        if name not in gts:
            gts[name] = load_mesh(data / name / "mesh.off")
        return gts[name]

    def job(name: str, variant: str) -> dict:
        scan = data / name / VARIANTS[variant]
        res = run_fit(scan, Path(args.out) / name, variant, threads=args.threads, timeout=args.timeout,
                      pipeline=args.pipeline)
        points = read_cloud(scan).points
        row = {"model": name, "variant": variant, **info[name], **fit_fields(res)}
        row.update(evaluate_row(gt(name), res.get("mesh"), score_iou=info[name]["score_iou"], points=points))
        if res.get("error"):
            row["error"] = res["error"]
        sp = info[name]["scad_prims"]
        row["prims_ratio"] = row["n_prims"] / sp if sp and row["n_prims"] is not None else None
        print(f"  {name:<26} {variant:<6} {row['status']:<8} prims {fmt(row['n_prims']):>3}  cd {fmt(row['cd'])}"
              f"  F {fmt(row['fscore'], '.3f')}  IoU {fmt(row['iou'], '.3f')}  {fmt(row['seconds'], '.1f')} s",
              flush=True)
        return row

    t0 = time.perf_counter()
    rows: list[dict] = []
    if not args.baselines_only:
        print(f"fitting {len(names)} model(s) x {variants} (timeout {args.timeout:g} s, {args.threads} threads, "
              f"{args.workers} worker(s))", flush=True)
        with ThreadPoolExecutor(max(1, args.workers)) as pool:
            rows = list(pool.map(lambda nv: job(*nv), [(n, v) for n in names for v in variants]))
    base_rows = []
    for name in names:
        points = read_cloud(data / name / VARIANTS["clean"]).points
        for method, mesh in baseline_meshes(points).items():
            r = {"model": name, "variant": "clean", "method": method, **info[name], "n_prims": None, "seconds": None,
                 **evaluate_row(gt(name), mesh, score_iou=info[name]["score_iou"], points=points)}
            r["prims_ratio"] = None
            base_rows.append(r)
    hull = {r["model"]: r for r in base_rows if r["method"] == "hull"}
    for r in rows:
        r["diagnosis"] = diagnose(r, hull.get(r["model"]))

    groups = {"primitive": lambda r: not r["organic"], "organic": lambda r: r["organic"], "all": lambda r: True}
    summary = {}
    for g, pick in groups.items():
        summary[g] = {f"csgfit_{v}": summarize([r for r in rows if pick(r) and r["variant"] == v]) for v in variants}
        summary[g].update({m: summarize([r for r in base_rows if pick(r) and r["method"] == m]) for m in BASELINES})
    summary_body = [summary_line(g, m, s) for g in groups for m, s in summary[g].items() if s["n"]]

    model_header = ["model", "variant", "status", "prims", "scad", "ratio", "CD_norm", "cd_surf", "F@1%", "IoU", "NC",
                    "valid", "sec", "hull CD", "hull IoU", "diagnosis"]
    model_body = [[r["model"], r["variant"], r["status"], fmt(r["n_prims"]), fmt(r["scad_prims"]),
                   fmt(r["prims_ratio"], ".2f"), fmt(r["cd"]), fmt(r["cd_surface"]), fmt(r["fscore"], ".3f"),
                   fmt(r["iou"], ".3f"), fmt(r["nc"], ".3f"), fmt(r["valid"]), fmt(r["seconds"], ".1f"),
                   fmt(hull[r["model"]]["cd"]), fmt(hull[r["model"]]["iou"], ".3f"), r["diagnosis"]]
                  for r in sorted(rows, key=lambda r: (r["organic"], r["model"], r["variant"]))]
    base_header = ["model", "method", "CD_norm", "cd_surf", "F@1%", "IoU", "NC"]
    base_body = [[r["model"], r["method"], fmt(r["cd"]), fmt(r["cd_surface"]), fmt(r["fscore"], ".3f"),
                  fmt(r["iou"], ".3f"), fmt(r["nc"], ".3f")] for r in base_rows]
    readme_check = None
    if len(names) == 40:  # the full PUBLIC set: our evaluator's baselines beside the README's
        a = summary["all"]
        readme_check = {m: {"ours": [a[m]["cd"], a[m]["fscore"], a[m]["iou"]], "readme": list(README_BASELINES[m])}
                        for m in BASELINES}
    if rows:
        print("\nper model\n" + table(model_header, model_body))
    else:
        print("\nbaselines per model\n" + table(base_header, base_body))
    print("\nsummary (failures counted: F=0, IoU=0, NC=0, CD_norm=1; IoU over score_iou models; baselines from "
          "the clean scan points)\n" + table(SUMMARY_HEADER, summary_body))
    if readme_check:
        print("\nbaselines vs README (cd, F, IoU): " + "; ".join(
            f"{m} ours {v['ours'][0]:.4f}/{v['ours'][1]:.3f}/{v['ours'][2]:.3f} README "
            f"{v['readme'][0]:.4f}/{v['readme'][1]:.3f}/{v['readme'][2]:.3f}" for m, v in readme_check.items()))
    print(f"\n{time.perf_counter() - t0:.0f} s in all")

    config = {**vars(args), "models": names, "variants": variants, "seed": 0}
    result_name = args.name or ("external_baselines" if args.baselines_only else "external")
    path = write_result(result_name, {"config": config, "rows": rows, "baselines": base_rows, "summary": summary,
                                     "readme_baseline_check": readme_check})
    md = ["# External benchmark (InverseCSG public models)", "",
          f"Config: `{json.dumps(relative_paths(config))}`", "", "## Summary", "",
          "Failures counted (F=0, IoU=0, NC=0, CD_norm=1.0); IoU over the score_iou models; baselines from the "
          "clean scan points.", "", table(SUMMARY_HEADER, summary_body, markdown=True), ""]
    if rows:
        md += ["## Per model", "", table(model_header, model_body, markdown=True), ""]
    md += ["## Baselines per model", "", table(base_header, base_body, markdown=True), ""]
    result_path(result_name, ".md").write_text("\n".join(md))
    print(f"wrote {path} and {result_path(result_name, '.md')}")


if __name__ == "__main__":
    main()
