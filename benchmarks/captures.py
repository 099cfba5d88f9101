"""Depth-camera captures: real ones and simulated ones, each fitted by the ``csgfit`` command beside the filtered hull.

    python benchmarks/captures.py [--real ../shared/captures] [--shapes 9] [--models 067,081,...] [--views 1,2]
                                  [--threads 2] [--timeout 120] [--name captures]

Objects:

- ``real``: every ``.ply`` in ``--real`` (point clouds real depth cameras captured: one view, metres, the camera's
  frame, no normals, colour columns). What a good fit is comes from the object's name: a can or tin is at most 2
  primitives with a cylinder as the largest, a mug at most 4 with a cylinder, a box at most 2 with a box, a carton
  at most 3 with a box.
- ``shapes``: plain cans, boxes and mugs of random size (seeded) through the depth camera of
  ``csgfit.synthetic.depth_camera`` (``depth_camera``: one view; ``depth_camera_2``: front and back), with their
  true dimensions.
- ``models``: the public InverseCSG models (``mesh.off``) scaled to a 0.25 m diagonal, 0.6 m from the camera.

Per object: primitives, the largest primitive's kind (``main``), compact-and-right-kind (``ok``), the relative error
of its dimensions where the truth is known (``dims_err``: cans radius and height, boxes the sorted edges),
``scan_to_fit`` (mean distance of the capture's points to the fitted surface / the capture's diagonal), CD_norm
and IoU against the true solid for simulated objects, the verdict, and the seconds of the ``csgfit`` command (2
threads, start-up included). Beside each: the convex hull of the capture after statistical outlier removal. The
statistics of the real captures and of simulated ones at the same range (noise, spacing, depth layers:
``csgfit.synthetic.depth_camera.capture_statistics``) are printed and stored, so the simulation can be held to the
real thing. Writes benchmarks/results/<name>.json and .md.
"""
from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import mark_partial_if_subset, relative_paths, result_path, write_result  # noqa: E402
from external import DATA, REPO, child_env, evaluate_row, fmt, table  # noqa: E402
from scans import filtered_hull  # noqa: E402

REAL = REPO.parent / "shared" / "captures"
MODELS = ("067", "068", "081", "114", "117", "127", "129", "130", "one_cube", "one_cylinder", "two_cuboids",
          "rotated_cuboid")
#: name keyword -> (the largest primitive's kind, most primitives)
EXPECT = (("mug", ("cylinder", 4)), ("carton", ("box", 3)), ("can", ("cylinder", 2)), ("tin", ("cylinder", 2)),
          ("box", ("box", 2)))


def expectation(name: str):
    """What a good fit of an object called ``name`` is: (kind, most primitives), or None when unknown."""
    low = name.lower()
    return next((e for key, e in EXPECT if key in low), None)


def shapes(n: int, seed0: int = 3000) -> list[dict]:
    """``n`` cans, boxes and mugs in turn (metres), each with its true dimensions."""
    import trimesh

    out = []
    for i in range(n):
        rng = np.random.default_rng(seed0 + i)
        kind = ("can", "box", "mug")[i % 3]
        if kind == "can":
            r, h = rng.uniform(0.025, 0.05), rng.uniform(0.08, 0.18)
            mesh, truth = trimesh.creation.cylinder(radius=r, height=h, sections=96), {"radius": r, "height": h}
        elif kind == "box":
            e = np.sort(rng.uniform(0.05, 0.25, 3))
            mesh, truth = trimesh.creation.box(extents=e), {"sizes": e.tolist()}
        else:
            r, h = rng.uniform(0.035, 0.05), rng.uniform(0.08, 0.12)
            outer = trimesh.creation.cylinder(radius=r, height=h, sections=96)
            inner = trimesh.creation.cylinder(radius=r - 0.005, height=h, sections=96)
            inner.apply_translation([0, 0, 0.006])
            handle = trimesh.creation.torus(major_radius=h * 0.3, minor_radius=0.006)
            handle.apply_transform(trimesh.transformations.rotation_matrix(np.pi / 2, [1, 0, 0]))
            handle.apply_translation([r, 0, 0])
            mesh = trimesh.boolean.union([outer.difference(inner, engine="manifold"), handle], engine="manifold")
            truth = {"radius": r, "height": h}
        out.append({"name": f"{kind}_{seed0 + i}", "kind": kind, "mesh": mesh, "truth": truth,
                    "size": float(np.linalg.norm(mesh.extents)), "seed": seed0 + i})
    return out


def run_cli(cloud: Path, out_dir: Path, threads: int, timeout: float) -> dict:
    """``csgfit CLOUD -o tree.json --mesh fit.ply`` in a subprocess: status, seconds (wall), the tree.json."""
    out_dir.mkdir(parents=True, exist_ok=True)
    exe = Path(sys.executable).with_name("csgfit")
    cmd = [str(exe), str(cloud), "-o", str(out_dir / "tree.json"), "--mesh", str(out_dir / "fit.ply"),
           "--threads", str(threads), "-q"]
    t0 = time.perf_counter()
    try:
        proc = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, env=child_env(threads), cwd=REPO)
    except subprocess.TimeoutExpired:
        return {"status": "timeout", "seconds": time.perf_counter() - t0}
    seconds = time.perf_counter() - t0
    if proc.returncode != 0 or not (out_dir / "tree.json").is_file():
        lines = [ln for ln in proc.stderr.splitlines() if ln.strip()]
        return {"status": "crash", "seconds": seconds, "error": lines[-1][:300] if lines else str(proc.returncode)}
    return {"status": "ok", "seconds": seconds, "tree": out_dir / "tree.json"}


def describe(res: dict) -> dict:
    """What a row says of a fit: primitives, the largest one's kind and dimensions, verdict, completion."""
    from csgfit.csg.serialize import read_tree_json

    if res["status"] != "ok":
        return {"status": res["status"], "error": res.get("error"), "seconds": res["seconds"]}
    doc = read_tree_json(res["tree"])
    prims = list(doc.tree.primitives())
    m = doc.metrics
    main = max(prims, key=lambda p: float(np.prod(p.scale))) if prims else None
    fallback = m.get("fallback")
    return {"status": "ok", "seconds": res["seconds"], "n_prims": len(prims), "fallback": fallback,
            "main": "hull" if fallback else (main.kind if main is not None else None),
            "dims": {} if main is None or fallback else main.dimensions(), "verdict": m.get("verdict"),
            "scan_to_fit": m.get("scan_to_fit"), "completion": m.get("completion")}


def dims_error(row: dict, truth: dict) -> float | None:
    """Largest relative error of the fitted main primitive's dimensions (None when not comparable)."""
    d = row.get("dims") or {}
    if "radius" in truth and "radius" in d:
        return float(max(abs(d["radius"] / truth["radius"] - 1), abs(d["height"] / truth["height"] - 1)))
    if "sizes" in truth and all(k in d for k in ("size_x", "size_y", "size_z")):
        got = np.sort([d["size_x"], d["size_y"], d["size_z"]])
        return float(np.max(np.abs(got / np.asarray(truth["sizes"]) - 1)))
    return None


def scan_distance(points: np.ndarray, mesh_path: Path) -> float | None:
    """Mean distance of the capture's points to a mesh / the capture's diagonal."""
    from csgfit.geometry import surface_distance
    from csgfit.metrics import load_mesh

    if not mesh_path.is_file():
        return None
    diag = float(np.linalg.norm(np.ptp(points, axis=0)))
    return float(surface_distance(load_mesh(mesh_path), points).mean() / diag)


def fit_row(name: str, group: str, points: np.ndarray, out: Path, args, *, expect=None, truth=None, gt=None,
            score_iou: bool = False, cloud: Path | None = None) -> dict:
    """One object (``cloud``: its file as captured, else the points are written as .npy): the csgfit command
    and the filtered hull, scored."""
    out.mkdir(parents=True, exist_ok=True)
    if cloud is None:
        cloud = out / "capture.npy"
        np.save(cloud, np.asarray(points, dtype=np.float64))
    row = {"group": group, "name": name, "points": int(len(points)),
           **describe(run_cli(cloud, out, args.threads, args.timeout))}
    if expect is not None and row["status"] == "ok":
        row["expected"] = f"{expect[0]} <= {expect[1]}"
        row["ok"] = bool(row["main"] == expect[0] and row["n_prims"] <= expect[1])
    if truth is not None and row["status"] == "ok":
        row["dims_err"] = dims_error(row, truth)
    hull = filtered_hull(points)
    hull.export(out / "hull.ply")
    row["hull_scan_to_fit"] = scan_distance(points, out / "hull.ply")
    if gt is not None:
        fit_mesh = out / "fit.ply" if (out / "fit.ply").is_file() else None
        for key, mesh in (("fit", fit_mesh), ("hull", out / "hull.ply")):
            ev = evaluate_row(gt, mesh, score_iou=score_iou, points=points)
            row[f"{key}_cd"], row[f"{key}_iou"] = ev["cd"], ev["iou"]
    return row


def statistics(real: list[Path]) -> list[dict]:
    """capture_statistics of each real capture and of a simulated can / box of its size at its range."""
    import trimesh

    from csgfit.exchange.io import read_cloud
    from csgfit.synthetic.depth_camera import capture_statistics, depth_camera_preset, depth_capture

    rows = []
    for f in real:
        p = np.asarray(read_cloud(str(f)).points)
        st = capture_statistics(p)
        rows.append({"capture": f.stem, "source": "real", **st})
        exp = expectation(f.stem)
        ext = np.sort(np.ptp(p, axis=0))
        mesh = trimesh.creation.cylinder(radius=ext[1] / 2, height=ext[2], sections=96) if exp and \
            exp[0] == "cylinder" else trimesh.creation.box(extents=ext * 1.2)
        rng_m = abs(st["range"])
        cap = depth_capture(mesh, depth_camera_preset("depth_camera", size=float(np.linalg.norm(mesh.extents)),
                                                      range_m=max(rng_m, 1.2 * float(np.linalg.norm(mesh.extents))),
                                                      support=False), seed=0)
        rows.append({"capture": f.stem, "source": "simulated", **capture_statistics(cap.points)})
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--real", default=str(REAL))
    ap.add_argument("--shapes", type=int, default=9, help="simulated cans, boxes and mugs")
    ap.add_argument("--models", default=",".join(MODELS), help="InverseCSG models ('' for none)")
    ap.add_argument("--data", default=str(DATA))
    ap.add_argument("--views", default="1,2", help="simulated captures: 1 (depth_camera), 2 (depth_camera_2)")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--timeout", type=float, default=120.0)
    ap.add_argument("--out", default=str(REPO / "out" / "benchmarks" / "captures"))
    ap.add_argument("--name", default="captures")
    args = ap.parse_args()
    mark_partial_if_subset(args, ap, "real", "shapes", "models", "views")
    import trimesh

    from csgfit.exchange.io import read_cloud
    from csgfit.synthetic.depth_camera import depth_camera_preset, depth_capture

    out = Path(args.out)
    rows: list[dict] = []
    t_all = time.perf_counter()
    real = sorted(Path(args.real).glob("*.ply")) if Path(args.real).is_dir() else []
    for f in real:
        pts = np.asarray(read_cloud(str(f)).points)
        rows.append(fit_row(f.stem, "real", pts, out / "real" / f.stem, args, expect=expectation(f.stem), cloud=f))
        _print(rows[-1])
    views = [int(v) for v in args.views.split(",") if v]
    for s in shapes(args.shapes):
        for v in views:
            preset = "depth_camera" if v == 1 else "depth_camera_2"
            cap = depth_capture(s["mesh"], depth_camera_preset(preset, size=s["size"],
                                                               range_m=float(np.clip(4 * s["size"], 0.45, 1.2))),
                                seed=s["seed"])
            gt = trimesh.Trimesh(cap.part_mesh.vertices, cap.part_mesh.faces, process=False)
            truth = {k: (v_ * cap.scale if not isinstance(v_, list) else [x * cap.scale for x in v_])
                     for k, v_ in s["truth"].items()}
            rows.append(fit_row(s["name"], f"shapes_{v}view", cap.points, out / "shapes" / f"{s['name']}_{v}", args,
                                expect=expectation(s["kind"]), truth=truth, gt=gt, score_iou=True))
            _print(rows[-1])
    for model in [m for m in args.models.split(",") if m]:
        folder = Path(args.data) / model
        if not (folder / "mesh.off").is_file():
            continue
        meta = json.loads((folder / "meta.json").read_text()) if (folder / "meta.json").is_file() else {}
        mesh = trimesh.load(folder / "mesh.off", force="mesh")
        for v in views:
            preset = "depth_camera" if v == 1 else "depth_camera_2"
            cap = depth_capture(mesh, depth_camera_preset(preset, size=0.25, range_m=0.6), seed=0)
            gt = trimesh.Trimesh(cap.part_mesh.vertices, cap.part_mesh.faces, process=False)
            rows.append(fit_row(model, f"models_{v}view", cap.points, out / "models" / f"{model}_{v}", args, gt=gt,
                                score_iou=bool(meta.get("score_iou", True))))
            _print(rows[-1])
    stats_rows = statistics(real)
    summary = _summary(rows)
    md = _markdown(rows, summary, stats_rows)
    print(md)
    config = {k: v for k, v in vars(args).items() if k not in ("out",)}
    path = write_result(args.name, {"config": relative_paths(config), "summary": summary, "rows": rows,
                                    "statistics": stats_rows, "seconds": time.perf_counter() - t_all})
    result_path(args.name, ".md").write_text(md + "\n")
    print(f"wrote {path}")


def _print(row: dict) -> None:
    print(f"  {row['group']:<14} {row['name']:<22} {row.get('status'):<7} prims {fmt(row.get('n_prims'), 'd'):>3} "
          f"{str(row.get('main')):<9} ok {str(row.get('ok', '-')):<5} scan->fit {fmt(row.get('scan_to_fit'))} "
          f"hull {fmt(row.get('hull_scan_to_fit'))} cd {fmt(row.get('fit_cd'))} iou {fmt(row.get('fit_iou'), '.3f')} "
          f"{row.get('verdict')} {row.get('seconds', 0):.1f} s", flush=True)


def _summary(rows: list[dict]) -> dict:
    out = {}
    for group in sorted({r["group"] for r in rows}):
        rs = [r for r in rows if r["group"] == group]
        ok = [r for r in rs if "ok" in r]
        secs = [r["seconds"] for r in rs]
        s2f = [r["scan_to_fit"] for r in rs if r.get("scan_to_fit") is not None]
        entry = {"n": len(rs), "seconds_median": float(np.median(secs)), "seconds_max": float(np.max(secs)),
                 "scan_to_fit_median": float(np.median(s2f)) if s2f else None,
                 "hull_scan_to_fit_median": float(np.median([r["hull_scan_to_fit"] for r in rs])),
                 "fallbacks": sum(1 for r in rs if r.get("fallback"))}
        if ok:
            entry["compact_right_kind"] = sum(r["ok"] for r in ok)
            entry["with_expectation"] = len(ok)
        for key in ("fit_cd", "fit_iou", "hull_cd", "hull_iou", "dims_err"):
            vals = [r[key] for r in rs if r.get(key) is not None]
            if vals:
                entry[f"{key}_mean"] = float(np.mean(vals))
        out[group] = entry
    return out


def _markdown(rows, summary, stats_rows) -> str:
    head = ["group", "objects", "compact & right kind", "median scan->fit (hull)", "CD_norm (hull)", "IoU (hull)",
            "dims error", "fallbacks", "seconds median / max"]
    body = []
    for g, s in summary.items():
        body.append([g, str(s["n"]),
                     f"{s['compact_right_kind']} of {s['with_expectation']}" if "with_expectation" in s else "-",
                     f"{fmt(s['scan_to_fit_median'])} ({fmt(s['hull_scan_to_fit_median'])})",
                     f"{fmt(s.get('fit_cd_mean'))} ({fmt(s.get('hull_cd_mean'))})",
                     f"{fmt(s.get('fit_iou_mean'), '.3f')} ({fmt(s.get('hull_iou_mean'), '.3f')})",
                     fmt(s.get("dims_err_mean"), ".3f"), str(s["fallbacks"]),
                     f"{s['seconds_median']:.1f} / {s['seconds_max']:.1f}"])
    lines = ["# captures", "", table(head, body, markdown=True), "", "## objects", ""]
    ohead = ["group", "object", "prims", "main", "expected", "ok", "scan->fit", "hull", "CD", "IoU", "dims err",
             "verdict", "s"]
    obody = [[r["group"], r["name"], fmt(r.get("n_prims"), "d"), str(r.get("main")), r.get("expected", "-"),
              str(r.get("ok", "-")), fmt(r.get("scan_to_fit")), fmt(r.get("hull_scan_to_fit")), fmt(r.get("fit_cd")),
              fmt(r.get("fit_iou"), ".3f"), fmt(r.get("dims_err"), ".3f"), str(r.get("verdict")),
              f"{r.get('seconds', 0):.1f}"] for r in rows]
    lines += [table(ohead, obody, markdown=True), "", "## real captures against the simulation", ""]
    shead = ["capture", "source", "points", "spacing mm", "noise mm", "layer step mm", "layered", "range m"]
    sbody = [[s["capture"], s["source"], str(s["points"]), f"{1000 * s['spacing']:.2f}", f"{1000 * s['noise']:.3f}",
              f"{1000 * s['layer_step']:.2f}", f"{s['layered']:.2f}", f"{abs(s['range']):.2f}"] for s in stats_rows]
    lines += [table(shead, sbody, markdown=True)]
    return "\n".join(lines)


if __name__ == "__main__":
    main()
