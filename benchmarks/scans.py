"""Scan benchmark: csgfit on scanner-like clouds (csgfit.synthetic.scanner) of the InverseCSG models and synthetic scenes.

    python benchmarks/scans.py [--settings uniform_xyz,full_clean,full_noisy,top4_noisy] [--models 067,lock]
                               [--scenes 20] [--seed0 2000] [--freeform 0] [--workers 1] [--threads 1] [--timeout 300]
                               [--diag-mm 100] [--name scans] [--data PATH] [--out out/benchmarks/scans]

Parts: the public InverseCSG models (``mesh.off`` is the ground truth, ``meta.json`` says ``score_iou``),
scaled to a ``--diag-mm`` diagonal (mm), and ``--scenes`` synthetic parts ``csgfit.synthetic.scenes.random_scene(seed0 +
i)`` (already in mm; IoU scored where the ground-truth mesh is a valid solid), and ``--freeform`` parts with a
free-form body (part i of benchmarks/supershape_parts.py, seed ``--freeform-seed0`` + i; the kept body's m is
checked against the part's). Every cloud is xyz only (no
normals), in mm, in a random pose; one part gets the same pose (``csgfit.synthetic.scanner.part_pose``, seed: the scene
seed, or crc32 of the model name) in every setting:

- ``uniform_xyz``: the area-uniform scan (the model's ``scan.ply`` points; ``scan_scene`` for the scenes),
  normals dropped;
- ``full_clean``, ``full_noisy``, ``top4_noisy``: ``virtual_scan`` with ``csgfit.synthetic.scanner.SCANNER_PRESETS``
  (6 views with the part flipped once, clean / noise 0.05 % of the diagonal, registration 0.05 % / 0.05 deg,
  0.5 % stray points / 4 views from above only with the same corruption).

Each fit is ``fit_primitives(cloud, seed=0, threads=--threads)`` in its own subprocess with a timeout
(benchmarks/external.py ``run_fit``). The predicted mesh is scored against the posed ground-truth mesh with
csgfit.metrics (cd, cd_surface, fscore, iou where scored, valid, n_prims, seconds per stage; normalised by the
posed ground truth's axis-aligned diagonal), plus the one-sided mean distance from the scan to the fit
(``scan_to_fit``, / diagonal), ``coverage`` of the scan by the fit, and three clues for the diagnosis: the
fraction of the true surface the cloud covers (``seen``), the fit's diagonal over the part's
(``extent_ratio``) and the normals the default preprocessing estimates for the cloud against the true ones
(``normals_flipped``: share pointing inward; ``normal_err_deg``: median angle, orientation ignored); where the
pipeline's guard returned the convex hull instead of its tree, that tree is rebuilt in this process and scored
too (``unguarded``). Beside
each fit, in the same run: the convex hull of the cloud after open3d statistical outlier removal
(``hull_filtered``). Writes benchmarks/results/<name>.json and .md (``--name``, default ``scans``).
"""
from __future__ import annotations

import argparse
import json
import sys
import time
import zlib
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import mark_partial_if_subset, relative_paths, result_path, write_result  # noqa: E402
from external import (DATA, REPO, diagnose, evaluate_row, fit_fields, fmt, run_fit, scad_primitive_count,  # noqa: E402
                      summarize, table)

SETTINGS = ("uniform_xyz", "full_clean", "full_noisy", "top4_noisy")
GROUPS = ("inversecsg", "scenes", "freeform", "all")
METHODS = ("csgfit", "hull_filtered")
STAGES = ("preprocess", "segmentation", "fit", "assemble", "total")
OUTLIER_NEIGHBORS, OUTLIER_STD = 20, 2.0  # the baseline's open3d statistical outlier removal
SEEN_SAMPLES = 20_000


def part_seed(name: str) -> int:
    """A model's pose / scan seed: stable whatever subset of models runs."""
    return zlib.crc32(name.encode()) & 0x7FFFFFFF


def make_cloud(part: dict, setting: str, diag_mm: float | None):
    """The xyz cloud of one part in one setting and the ground-truth mesh in its frame: ``(points, mesh, n_stray)``."""
    import trimesh

    from csgfit.synthetic.scanner import part_pose, scanner_preset, virtual_scan

    if setting == "uniform_xyz":
        pose, scale = part_pose(part["mesh"], part["seed"], diag_mm=diag_mm)
        mesh = part["mesh"]
        posed = trimesh.Trimesh(scale * np.asarray(mesh.vertices) @ pose[:3, :3].T + pose[:3, 3], mesh.faces,
                                process=False)
        pts = scale * part["uniform"]() @ pose[:3, :3].T + pose[:3, 3]
        return pts, posed, 0
    scan = virtual_scan(part["mesh"], scanner_preset(setting, diag_mm=diag_mm), seed=part["seed"])
    return scan.points, scan.mesh, int(scan.stray.sum())


def filtered_hull(points):
    """Convex hull of the cloud after open3d statistical outlier removal (trimesh mesh)."""
    import open3d as o3d
    import trimesh

    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.asarray(points, np.float64)))
    _, keep = pcd.remove_statistical_outlier(nb_neighbors=OUTLIER_NEIGHBORS, std_ratio=OUTLIER_STD)
    return trimesh.PointCloud(np.asarray(points)[np.asarray(keep, np.int64)]).convex_hull


def scan_clues(points, gt, diag: float) -> dict:
    """How much of the true surface the cloud covers (``seen``, within 0.01 diag of a scan point)."""
    from scipy.spatial import cKDTree

    from csgfit.metrics import TAU_FRAC, sample_surface

    samples, _ = sample_surface(gt, SEEN_SAMPLES, seed=0)
    d, _ = cKDTree(points).query(samples)
    return {"seen": float(np.mean(d <= TAU_FRAC * diag))}


def normal_clues(points, gt, pipeline: str) -> dict:
    """The pipeline's own preprocessing of the cloud (normals estimated) against the ground-truth normals."""
    import open3d as o3d

    from csgfit.api import load_pipeline
    from csgfit.geometry import raycasting_scene
    from csgfit.stages import ScanInput, build_chain

    chain = build_chain(load_pipeline(pipeline))
    _, _, run, settings = chain.steps[0]
    pre = run(ScanInput(np.asarray(points, np.float64), None), settings, seed=0, output=chain.output).pre
    ans = raycasting_scene(gt).compute_closest_points(o3d.core.Tensor(pre.points.astype(np.float32)))
    true = ans["primitive_normals"].numpy().astype(np.float64)
    length = np.linalg.norm(true, axis=1)
    # nearest triangle within 1 % of the diagonal, and not one of the zero-area faces some models hold
    near = (np.linalg.norm(ans["points"].numpy() - pre.points, axis=1) <= 0.01 * pre.diag) & (length > 0)
    true = true[near]
    dot = np.einsum("ij,ij->i", pre.normals[near], true / np.linalg.norm(true, axis=1, keepdims=True))
    if not len(dot):
        return {"normals_flipped": None, "normal_err_deg": None, "noise_est": float(pre.noise_sigma / pre.diag)}
    return {"normals_flipped": float(np.mean(dot < 0)),
            "normal_err_deg": float(np.degrees(np.median(np.arccos(np.clip(np.abs(dot), 0, 1))))),
            "noise_est": float(pre.noise_sigma / pre.diag)}


def unguarded(points, gt, pipeline: str, *, score_iou: bool) -> dict:
    """The tree the pipeline built before its guard replaced it by the hull (csgfit.assemble.guard): its
    metrics against the ground truth and the guard's check (``reach`` past the scan's box, ``worse_than_hull``).
    Rerun in this process (deterministic, seed 0) for the fallback rows only."""
    from csgfit.api import load_pipeline
    from csgfit.assemble.guard import check_fit
    from csgfit.stages import ScanInput, build_chain

    out = build_chain(load_pipeline(pipeline)).run(ScanInput(np.asarray(points, np.float64), None), seed=0).output
    check = check_fit(out.segmentation.points, out.build.mesh, seed=0, normals=out.segmentation.normals)
    m = evaluate_row(gt, out.build.mesh, score_iou=score_iou, points=None)
    return {"cd": m["cd"], "fscore": m["fscore"], "iou": m["iou"], "n_prims": int(out.build.tree.n_primitives),
            "reach": check.reach, "fit_cd": check.fit_cd, "hull_cd": check.hull_cd,
            "worse_than_hull": bool(check.worse_than_hull)}


def score(gt, pred, points, *, score_iou: bool) -> dict:
    """csgfit.metrics of one prediction plus ``scan_to_fit`` (mean scan-to-surface distance / diag) and
    ``extent_ratio`` (prediction's diagonal / the ground truth's)."""
    from csgfit.geometry import surface_distance
    from csgfit.metrics import load_mesh

    row = evaluate_row(gt, pred, score_iou=score_iou, points=points)
    diag = float(np.linalg.norm(np.ptp(gt.vertices, axis=0)))
    row["scan_to_fit"] = row["extent_ratio"] = None
    if not row["failed"]:
        mesh = load_mesh(pred)
        d = surface_distance(mesh, points) / diag
        row["scan_to_fit"], row["scan_to_fit_median"] = float(d.mean()), float(np.median(d))
        row["extent_ratio"] = float(np.linalg.norm(mesh.extents)) / diag
    return row


_CLUE_SEEN, _CLUE_EXTENT, _CLUE_FLIPPED, _CLUE_ANGLE = 0.95, 1.15, 0.05, 15.0


def diagnosis(row: dict, hull: dict) -> str:
    """external.py's diagnosis and the scan clues (unseen surface, oversized fit, wrong normals)."""
    base = diagnose(row, hull)
    why = [] if base == "ok" else [base]
    u = row.get("unguarded")
    if u:
        reason = "worse than the scan's hull" if u["worse_than_hull"] else f"reach {u['reach']:.3f} past the scan"
        iou = "" if u["iou"] is None else f", IoU {u['iou']:.3f}"
        why.append(f"guard replaced a tree of CD {u['cd']:.4f}{iou}, {u['n_prims']} prims ({reason})")
    if row.get("seen") is not None and row["seen"] < _CLUE_SEEN:
        why.append(f"cloud covers {row['seen']:.0%} of the surface")
    if row.get("extent_ratio") is not None and row["extent_ratio"] > _CLUE_EXTENT:
        why.append(f"fit x{row['extent_ratio']:.2f} the part's diagonal")
    if row.get("normals_flipped") is not None and row["normals_flipped"] > _CLUE_FLIPPED:
        why.append(f"{row['normals_flipped']:.0%} of the estimated normals inward")
    if row.get("normal_err_deg") is not None and row["normal_err_deg"] > _CLUE_ANGLE:
        why.append(f"normals off by {row['normal_err_deg']:.0f} deg (median)")
    return "; ".join(why) or "ok"


def stats(rows: list[dict]) -> dict:
    """external.summarize plus medians, the scan clues and mean seconds per stage."""
    s = summarize(rows)
    if not rows:
        return s

    def agg(fn, key, rs=rows):
        vals = [r[key] for r in rs if r.get(key) is not None and np.isfinite(r[key])]
        return float(fn(vals)) if vals else None

    s.update({f"median_{k}": agg(np.median, k) for k in ("cd", "cd_surface", "fscore", "iou")})
    s.update({k: agg(np.mean, k) for k in ("scan_to_fit", "seen", "normals_flipped", "normal_err_deg", "n_prims",
                                            "wall_seconds", "extent_ratio", "n_points")})
    s["mean_seconds"] = agg(np.mean, "seconds")
    # what the guard's fallbacks did: the same means with the unguarded tree where the hull was returned
    s["n_fallback"] = sum(bool((r.get("fit_metrics") or {}).get("fallback")) for r in rows)
    swap = [{**r, **{k: r["unguarded"][k] for k in ("cd", "iou")}} if r.get("unguarded") else r for r in rows]
    s["cd_unguarded"], s["iou_unguarded"] = agg(np.mean, "cd", swap), agg(np.mean, "iou", swap)
    s["stage_seconds"] = {k: agg(np.mean, k, [r.get("timings") or {} for r in rows]) for k in STAGES}
    return s


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data", default=str(DATA))
    ap.add_argument("--settings", default=",".join(SETTINGS))
    ap.add_argument("--models", default=None, help="comma-separated InverseCSG models (default all; '' none)")
    ap.add_argument("--scenes", type=int, default=20, help="number of synthetic scenes")
    ap.add_argument("--seed0", type=int, default=2000, help="scene i is random_scene(seed0 + i)")
    ap.add_argument("--freeform", type=int, default=0,
                    help="number of parts with a free-form body (benchmarks/supershape_parts.py's parts)")
    ap.add_argument("--freeform-seed0", type=int, default=2000, help="free-form part i uses seed freeform-seed0 + i")
    ap.add_argument("--diag-mm", type=float, default=100.0, help="InverseCSG models scaled to this diagonal (mm)")
    ap.add_argument("--timeout", type=float, default=300.0, help="seconds per fit (subprocess)")
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--workers", type=int, default=1, help="parts run in parallel")
    ap.add_argument("--pipeline", default="default")
    ap.add_argument("--out", default=str(REPO / "out" / "benchmarks" / "scans"), help="clouds and predicted meshes")
    ap.add_argument("--name", default="scans", help="results file name")
    args = ap.parse_args()
    mark_partial_if_subset(args, ap, "settings", "models", "scenes")

    from regpn.threads import thread_limit

    from csgfit.exchange.io import read_cloud, write_cloud
    from csgfit.metrics import load_mesh, valid
    from csgfit.synthetic.freeform_parts import FREEFORM_KINDS, body_symmetry
    from csgfit.synthetic.scenes import make_scene, random_scene, scan_scene

    data = Path(args.data)
    settings = [s for s in args.settings.split(",") if s]
    models = sorted(p.parent.name for p in data.glob("*/mesh.off")) if args.models is None else \
        [m for m in args.models.split(",") if m]
    bad = [s for s in settings if s not in SETTINGS] + [m for m in models if not (data / m / "mesh.off").is_file()]
    if bad:
        ap.error(f"unknown setting(s) / model(s): {', '.join(bad)}")

    def inversecsg(name: str) -> dict:
        meta = json.loads((data / name / "meta.json").read_text())
        scad = data / name / "csg.scad"
        return {"name": name, "group": "inversecsg", "seed": part_seed(name),
                "mesh": load_mesh(data / name / "mesh.off"), "score_iou": bool(meta["score_iou"]),
                "diag_mm": args.diag_mm,
                "gt_prims": scad_primitive_count(scad.read_text()) if scad.is_file() else None,
                "uniform": lambda: read_cloud(data / name / "scan.ply").points}

    def synthetic(seed: int) -> dict:
        scene = random_scene(seed)
        return {"name": scene.name, "group": "scenes", "seed": seed, "mesh": scene.mesh, "kind": scene.kind,
                "score_iou": valid(scene.mesh), "diag_mm": None, "gt_prims": scene.tree.n_primitives,
                "uniform": lambda: scan_scene(scene, n_points=20000, seed=seed)[0]}

    def freeform(i: int) -> dict:  # part i of benchmarks/supershape_parts.py (the same kind, seed and pose)
        seed = args.freeform_seed0 + i
        scene = make_scene(FREEFORM_KINDS[i % len(FREEFORM_KINDS)], seed, random_pose=True)
        return {"name": scene.name, "group": "freeform", "seed": seed, "mesh": scene.mesh, "kind": scene.kind,
                "score_iou": valid(scene.mesh), "diag_mm": None, "gt_prims": scene.tree.n_primitives,
                "m_true": body_symmetry(scene.tree), "uniform": lambda: scan_scene(scene, n_points=20000, seed=seed)[0]}

    def job(part: dict, setting: str) -> list[dict]:
        with thread_limit(args.threads):
            pts, gt, n_stray = make_cloud(part, setting, part["diag_mm"])
            folder = Path(args.out) / part["name"]
            folder.mkdir(parents=True, exist_ok=True)
            scan = write_cloud(folder / f"{setting}_scan.ply", pts)
            gt.export(folder / f"{setting}_gt.ply")
        res = run_fit(scan, folder, setting, threads=args.threads, timeout=args.timeout, pipeline=args.pipeline)
        with thread_limit(args.threads):
            diag = float(np.linalg.norm(gt.extents))
            common = {"model": part["name"], "group": part["group"], "kind": part.get("kind"), "setting": setting,
                      "seed": part["seed"], "score_iou": part["score_iou"], "gt_prims": part["gt_prims"],
                      "n_points": len(pts), "n_stray": n_stray, "diag": diag, **scan_clues(pts, gt, diag)}
            row = {**common, **fit_fields(res),
                   **score(gt, res.get("mesh"), pts, score_iou=part["score_iou"]),
                   **normal_clues(pts, gt, args.pipeline)}
            if res.get("error"):
                row["error"] = res["error"]
            if (row.get("fit_metrics") or {}).get("fallback"):
                row["unguarded"] = unguarded(pts, gt, args.pipeline, score_iou=part["score_iou"])
            if "m_true" in part:  # the body's symmetry against the kept body's m (fit_metrics.body)
                row["m_true"] = part["m_true"]
                body = (row.get("fit_metrics") or {}).get("body") or {}
                row["m_fit"] = body.get("m") if body.get("in_tree") else None
                row["m_exact"] = row["m_fit"] is not None and round(row["m_fit"]) == row["m_true"]
            gp = part["gt_prims"]
            row["prims_ratio"] = row["n_prims"] / gp if gp and row["n_prims"] is not None else None
            hull = {**common, "method": "hull_filtered", "n_prims": None, "seconds": None, "prims_ratio": None,
                    **score(gt, filtered_hull(pts), pts, score_iou=part["score_iou"])}
            row["diagnosis"] = diagnosis(row, hull)
        print(f"  {part['name']:<26} {setting:<12} {row['status']:<8} prims {fmt(row['n_prims']):>3}"
              f"  cd {fmt(row['cd'])}  F {fmt(row['fscore'], '.3f')}  IoU {fmt(row['iou'], '.3f')}"
              f"  hull cd {fmt(hull['cd'])}  {fmt(row['seconds'], '.1f')} s  {row['diagnosis']}"
              + (f"  m {row['m_fit']}/{row['m_true']}" if "m_true" in row else ""), flush=True)
        return [row, hull]

    def part_jobs(part: dict) -> list[dict]:
        return [r for s in settings for r in job(part, s)]

    t0 = time.perf_counter()
    sources = [lambda m=m: inversecsg(m) for m in models] + \
              [lambda s=s: synthetic(s) for s in range(args.seed0, args.seed0 + args.scenes)] + \
              [lambda i=i: freeform(i) for i in range(args.freeform)]
    print(f"{len(models)} model(s) + {args.scenes} scene(s) + {args.freeform} free-form part(s) x {settings} "
          f"(timeout {args.timeout:g} s, "
          f"{args.threads} thread(s), {args.workers} worker(s))", flush=True)
    with ThreadPoolExecutor(max(1, args.workers)) as pool:
        all_rows = [r for rs in pool.map(lambda src: part_jobs(src()), sources) for r in rs]
    rows = [r for r in all_rows if r["method"] == "csgfit"]
    hulls = {(r["model"], r["setting"]): r for r in all_rows if r["method"] == "hull_filtered"}

    summary, body = {}, []
    for setting in settings:
        summary[setting] = {}
        for group in GROUPS:
            for method in METHODS:
                rs = [r for r in all_rows if r["setting"] == setting and r["method"] == method
                      and group in ("all", r["group"])]
                if not rs:
                    continue
                s = summary[setting].setdefault(group, {})[method] = stats(rs)
                body.append([setting, group, method, fmt(s["n"]), fmt(s["n_failed"]), fmt(s["cd"]),
                             fmt(s["median_cd"]), fmt(s["cd_surface"]), fmt(s["fscore"], ".3f"),
                             fmt(s["median_fscore"], ".3f"), fmt(s["iou"], ".3f"), fmt(s["median_iou"], ".3f"),
                             fmt(s["n_iou_missing"]), fmt(s["valid_pct"], ".0f"), fmt(s["coverage"], ".3f"),
                             fmt(s["scan_to_fit"]), fmt(s["seen"], ".3f"), fmt(s["n_prims"], ".1f"),
                             fmt(s["mean_seconds"], ".1f"), fmt(s["median_seconds"], ".1f"),
                             fmt(s["n_fallback"]) if method == "csgfit" else "-",
                             fmt(s["cd_unguarded"]) if method == "csgfit" else "-",
                             fmt(s["iou_unguarded"], ".3f") if method == "csgfit" else "-"])
    summary_header = ["setting", "group", "method", "n", "failed", "CD_norm", "med CD", "cd_surface", "F@1%",
                      "med F", "IoU", "med IoU", "iou_missing", "valid %", "coverage", "scan->fit", "seen",
                      "prims", "mean s", "median s", "fallbacks", "CD unguarded", "IoU unguarded"]
    stage_header = ["setting", "group", "n", *[f"{k} s" for k in STAGES], "wall s", "points", "flipped",
                    "normal err deg"]
    stage_body = []
    for setting in settings:
        for group, by_method in summary[setting].items():
            s = by_method["csgfit"]
            stage_body.append([setting, group, fmt(s["n"]), *[fmt(s["stage_seconds"][k], ".2f") for k in STAGES],
                               fmt(s["wall_seconds"], ".1f"), fmt(s["n_points"], ".0f"),
                               fmt(s["normals_flipped"], ".3f"), fmt(s["normal_err_deg"], ".1f")])
    model_header = ["model", "setting", "status", "prims", "gt", "CD_norm", "cd_surf", "F@1%", "IoU", "valid",
                    "cover", "scan->fit", "seen", "extent", "flipped", "sec", "hull CD", "hull IoU", "diagnosis"]

    def model_line(r: dict) -> list[str]:
        h = hulls[(r["model"], r["setting"])]
        return [r["model"], r["setting"], r["status"], fmt(r["n_prims"]), fmt(r["gt_prims"]), fmt(r["cd"]),
                fmt(r["cd_surface"]), fmt(r["fscore"], ".3f"), fmt(r["iou"], ".3f"), fmt(r["valid"]),
                fmt(r["coverage"], ".3f"), fmt(r["scan_to_fit"]), fmt(r["seen"], ".3f"), fmt(r["extent_ratio"], ".2f"),
                fmt(r["normals_flipped"], ".3f"), fmt(r["seconds"], ".1f"), fmt(h["cd"]), fmt(h["iou"], ".3f"),
                r["diagnosis"]]

    order = sorted(rows, key=lambda r: (r["group"], r["model"], SETTINGS.index(r["setting"])))
    model_body = [model_line(r) for r in order]
    worst = {s: sorted([r for r in rows if r["setting"] == s], key=lambda r: -r["cd"])[:5] for s in settings}
    worst_body = [model_line(r) for s in settings for r in worst[s]]
    print("\nper model\n" + table(model_header, model_body))
    print("\nworst 5 per setting (by CD_norm)\n" + table(model_header, worst_body))
    print("\nseconds per stage (csgfit, means)\n" + table(stage_header, stage_body))
    print("\nsummary (failures counted: F=0, IoU=0, CD_norm=1; hull_filtered from the same cloud)\n"
          + table(summary_header, body))
    ff_header = ["setting", "free-form parts", "body's m exact %", "median prims / true"]
    ff_body = []
    for setting in settings:
        rs = [r for r in rows if r["setting"] == setting and "m_true" in r]
        if rs:
            ratios = [r["prims_ratio"] for r in rs if r.get("prims_ratio") is not None]
            exact = float(np.mean([r["m_exact"] for r in rs]))
            ff_body.append([setting, str(len(rs)), fmt(100 * exact, ".0f"),
                            fmt(float(np.median(ratios)) if ratios else None, ".2f")])
            summary[setting].setdefault("freeform", {})["m_exact_frac"] = exact
    if ff_body:
        print("\nfree-form bodies (the kept body's m against the part's)\n" + table(ff_header, ff_body))
    print(f"\n{time.perf_counter() - t0:.0f} s in all")

    config = {**vars(args), "models": models, "settings": settings,
              "scene_seeds": list(range(args.seed0, args.seed0 + args.scenes)),
              "freeform_seeds": list(range(args.freeform_seed0, args.freeform_seed0 + args.freeform)), "fit_seed": 0,
              "scanner_presets": {s: _preset_dict(s) for s in settings if s != "uniform_xyz"},
              "hull_filter": {"nb_neighbors": OUTLIER_NEIGHBORS, "std_ratio": OUTLIER_STD}}
    path = write_result(args.name, {"config": config, "rows": rows,
                                    "baselines": [r for r in all_rows if r["method"] != "csgfit"], "summary": summary,
                                    "worst": {s: [r["model"] for r in w] for s, w in worst.items()}})
    md = ["# Scan benchmark (scanner-like clouds: InverseCSG public models and synthetic scenes)", "",
          f"Config: `{json.dumps(relative_paths(config))}`", "", "## Summary", "",
          "Failures counted (F=0, IoU=0, CD_norm=1.0); IoU over the score_iou parts; every metric against the "
          "posed ground-truth mesh, normalised by its axis-aligned diagonal; hull_filtered = convex hull of the "
          "same cloud after statistical outlier removal.", "", table(summary_header, body, markdown=True), "",
          *(["## Free-form bodies (the kept body's m against the part's)", "", table(ff_header, ff_body, markdown=True),
             ""] if ff_body else []),
          "## Seconds per stage (csgfit, means)", "", table(stage_header, stage_body, markdown=True), "",
          "## Worst 5 per setting (by CD_norm)", "", table(model_header, worst_body, markdown=True), "",
          "## Per model", "", table(model_header, model_body, markdown=True), ""]
    result_path(args.name, ".md").write_text(relative_paths("\n".join(md)))
    print(f"wrote {path} and {result_path(args.name, '.md')}")


def _preset_dict(name: str) -> dict:
    from csgfit.synthetic.scanner import SCANNER_PRESETS

    return SCANNER_PRESETS[name].to_dict()


if __name__ == "__main__":
    main()
