"""CAD export check: STEP and parametric OpenSCAD of csgfit's fits of the 40 public InverseCSG models.

    python benchmarks/cad_export.py [--models 067,068] [--threads 1] [--timeout 300] [--data PATH]
                                    [--out out/benchmarks/cad_export] [--refit]

Each ``scan.ply`` is fitted once with ``fit_primitives(scan, seed=0, threads=...)`` in its own subprocess
(:func:`external.run_fit`; the tree.json is kept in ``--out`` and reused on the next run unless ``--refit``).
Every tree is then written as STEP (:func:`csgfit.exchange.step.export_step`) and OpenSCAD
(:func:`csgfit.exchange.export.export_scad`); each STEP file is read back with OpenCASCADE's STEP reader and checked
(one solid, ``BRepCheck_Analyzer`` valid, closed shell), its volume compared with the manifold mesh of the
same tree (:func:`csgfit.csg.evaluate.mesh_of` at 128 x 64), and the SCAD primitive statements are counted
(parametric ``cube`` / ``cylinder`` (cones too) / ``sphere`` / ``rotate_extrude`` (tori) against ``polyhedron``).
Writes benchmarks/results/cad_export.json and .md.
"""
from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import mark_partial_if_subset, relative_paths, result_path, write_result  # noqa: E402
from external import DATA, REPO, fmt, run_fit, scad_primitive_count, table  # noqa: E402

NAME = "cad_export"
HEADER = ["model", "prims", "parametric", "polyhedron", "STEP ok", "solids", "mesh bodies", "valid", "closed",
          "V step", "V mesh", "rel dV", "rel dV 256", "bbox/diag", "step s", "error"]


def fit_trees(models: list[str], data: Path, out: Path, *, threads: int, timeout: float, refit: bool) -> dict:
    """tree.json of every model (fitted now or reused): model -> {"tree": path or None, "fit": run_fit status}."""
    fits = {}
    for model in models:
        tree = out / f"{model}.tree.json"
        if tree.is_file() and not refit:
            fits[model] = {"tree": tree, "status": "reused", "error": None}
            continue
        t = time.perf_counter()
        res = run_fit(data / model / "scan.ply", out, model, threads=threads, timeout=timeout)
        fits[model] = {"tree": tree if res["status"] == "ok" else None, "status": res["status"],
                       "error": res["error"], "fit_seconds": res.get("seconds")}
        print(f"fit {model}: {res['status']} {time.perf_counter() - t:.1f} s {res['error'] or ''}", flush=True)
    return fits


def check_model(model: str, tree_path: Path, out: Path) -> dict:
    """Export one fitted tree as STEP and SCAD, read the STEP back, compare with the mesh; one result row."""
    import numpy as np

    from csgfit.csg.evaluate import mesh_of
    from csgfit.csg.serialize import read_tree_json
    from csgfit.exceptions import CsgfitError
    from csgfit.csg.primitives import exact_kind
    from csgfit.exchange.export import export_scad
    from csgfit.exchange.step import export_step, read_step, solid_check

    tree = read_tree_json(tree_path).tree
    scad = export_scad(tree, out / f"{model}.scad").read_text()
    code = "\n".join(line for line in scad.splitlines() if not line.lstrip().startswith("//"))
    row = {"model": model, "expression": tree.expression(), "n_prims": tree.n_primitives,
           "kinds": [p.kind for p in tree.primitives()],
           "exact_kinds": [exact_kind(p) for p in tree.primitives()],
           "scad_parametric": scad_primitive_count(scad), "scad_polyhedron": code.count("polyhedron("),
           "step": None, "step_ok": False, "error": None}
    mesh = mesh_of(tree)
    row["mesh_volume"] = float(mesh.volume)
    # bodies: connected parts of positive volume (a negative one is the inner wall of a cavity)
    parts = mesh.split(only_watertight=False) if len(mesh.faces) else []
    row["mesh_components"] = int(sum(part.volume > 0 for part in parts))
    row["mesh_volume_fine"] = float(mesh_of(tree, n_theta=2 * 128, n_phi=2 * 64).volume)
    t = time.perf_counter()
    try:
        step = export_step(tree, out / f"{model}.step")
    except CsgfitError as exc:
        row.update(step_seconds=time.perf_counter() - t, error=str(exc))
        return row
    row["step_seconds"] = time.perf_counter() - t
    t = time.perf_counter()
    check = solid_check(read_step(step))
    diag = float(np.linalg.norm(mesh.bounds[1] - mesh.bounds[0])) if len(mesh.faces) else float("nan")
    row.update(step=step, step_bytes=step.stat().st_size, read_check_seconds=time.perf_counter() - t,
               step_ok=check.ok, n_solids=check.n_solids, valid=check.valid, closed=check.closed,
               step_volume=check.volume, rel_volume_diff=check.volume / row["mesh_volume"] - 1.0,
               rel_volume_diff_fine=check.volume / row["mesh_volume_fine"] - 1.0,
               valid_as_mesh=bool(check.valid and check.closed and check.n_solids == row["mesh_components"]),
               bbox_diff_over_diag=float(np.abs(check.bbox - mesh.bounds).max() / diag))
    return row


def summarize(rows: list[dict]) -> dict:
    """Counts and the median / max |relative volume difference| over the STEP files that read back."""
    diffs = [abs(r["rel_volume_diff"]) for r in rows if r.get("rel_volume_diff") is not None]
    ok_diffs = [abs(r["rel_volume_diff"]) for r in rows if r["step_ok"]]
    fine_diffs = [abs(r["rel_volume_diff_fine"]) for r in rows if r["step_ok"]]
    boxes = [r["bbox_diff_over_diag"] for r in rows if r["step_ok"]]
    n_prims = sum(r["n_prims"] for r in rows)
    return {"n_models": len(rows), "n_step_written": sum(r["step"] is not None for r in rows),
            "n_step_single_valid_solid": sum(r["step_ok"] for r in rows),
            "n_step_failed": sum(r["error"] is not None for r in rows),
            "n_step_valid_as_mesh": sum(bool(r.get("valid_as_mesh")) for r in rows),
            "median_abs_rel_volume_diff": statistics.median(ok_diffs) if ok_diffs else None,
            "max_abs_rel_volume_diff": max(ok_diffs) if ok_diffs else None,
            "max_abs_rel_volume_diff_all_read": max(diffs) if diffs else None,
            "median_abs_rel_volume_diff_fine_mesh": statistics.median(fine_diffs) if fine_diffs else None,
            "max_abs_rel_volume_diff_fine_mesh": max(fine_diffs) if fine_diffs else None,
            "max_bbox_diff_over_diag": max(boxes) if boxes else None,
            "n_primitives": n_prims, "n_scad_parametric": sum(r["scad_parametric"] for r in rows),
            "n_scad_polyhedron": sum(r["scad_polyhedron"] for r in rows),
            "median_step_seconds": statistics.median(r["step_seconds"] for r in rows),
            "max_step_seconds": max(r["step_seconds"] for r in rows)}


def markdown(rows: list[dict], summary: dict) -> str:
    body = [[r["model"], fmt(r["n_prims"]), fmt(r["scad_parametric"]), fmt(r["scad_polyhedron"]), fmt(r["step_ok"]),
             fmt(r.get("n_solids")), fmt(r["mesh_components"]), fmt(r.get("valid")), fmt(r.get("closed")),
             fmt(r.get("step_volume"), ".4g"), fmt(r["mesh_volume"], ".4g"), fmt(r.get("rel_volume_diff"), "+.2e"),
             fmt(r.get("rel_volume_diff_fine"), "+.2e"),
             fmt(r.get("bbox_diff_over_diag"), ".1e"), fmt(r["step_seconds"], ".2f"), r["error"] or ""]
            for r in rows]
    s = summary
    lines = [f"# {NAME}: STEP and parametric OpenSCAD of the fits of the public InverseCSG models", "",
             f"- STEP files that read back as one valid closed solid: {s['n_step_single_valid_solid']} / "
             f"{s['n_models']} (written: {s['n_step_written']}, export failed: {s['n_step_failed']}); valid closed "
             f"solids as many as the mesh has bodies: {s['n_step_valid_as_mesh']}",
             f"- STEP volume against the 128 x 64 manifold mesh of the same tree, |relative difference| over those: "
             f"median {fmt(s['median_abs_rel_volume_diff'], '.2e')}, max {fmt(s['max_abs_rel_volume_diff'], '.2e')}; "
             f"against the 256 x 128 mesh: median {fmt(s['median_abs_rel_volume_diff_fine_mesh'], '.2e')}, max "
             f"{fmt(s['max_abs_rel_volume_diff_fine_mesh'], '.2e')}; bounding boxes differ by at most "
             f"{fmt(s['max_bbox_diff_over_diag'], '.1e')} of the diagonal",
             f"- SCAD primitives: {s['n_scad_parametric']} parametric (cube / cylinder / sphere / cone / torus) and "
             f"{s['n_scad_polyhedron']} polyhedron of {s['n_primitives']}",
             f"- STEP export seconds: median {fmt(s['median_step_seconds'], '.2f')}, "
             f"max {fmt(s['max_step_seconds'], '.2f')}", "", table(HEADER, body, markdown=True), ""]
    return "\n".join(lines)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--models", default="", help="comma-separated model names (default: every public model)")
    ap.add_argument("--data", type=Path, default=DATA)
    ap.add_argument("--out", type=Path, default=REPO / "out" / "benchmarks" / NAME)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--timeout", type=float, default=300.0)
    ap.add_argument("--refit", action="store_true", help="fit again even where a tree.json is kept")
    ap.add_argument("--fit-only", action="store_true", help="only fit (and keep) the trees")
    args = ap.parse_args()
    mark_partial_if_subset(args, ap, "models")
    models = args.models.split(",") if args.models else sorted(p.name for p in args.data.iterdir()
                                                               if (p / "scan.ply").is_file())
    args.out.mkdir(parents=True, exist_ok=True)
    fits = fit_trees(models, args.data, args.out, threads=args.threads, timeout=args.timeout, refit=args.refit)
    if args.fit_only:
        return
    rows = []
    for model in models:
        if fits[model]["tree"] is None:
            print(f"{model}: no tree ({fits[model]['error']})", flush=True)
            continue
        row = check_model(model, fits[model]["tree"], args.out)
        row["fit"] = fits[model]
        rows.append(row)
        print(f"{model}: prims {row['n_prims']} parametric {row['scad_parametric']} step ok {row['step_ok']} "
              f"dV {fmt(row.get('rel_volume_diff'), '+.2e')} {row['step_seconds']:.2f} s {row['error'] or ''}",
              flush=True)
    summary = summarize(rows)
    config = {k: str(v) if isinstance(v, Path) else v for k, v in vars(args).items()}
    path = write_result(NAME, {"config": config, "summary": summary, "rows": rows})
    result_path(NAME, ".md").write_text(relative_paths(markdown(rows, summary)))
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
