"""Design-intent benchmark: fitted hole radii and plate thicknesses against ground truth drawn on a designer's
grid, without and with snapping (csgfit.assemble.snap).

    python benchmarks/snap.py [--n 18] [--seed0 2000] [--grid-mm 0.5] [--noise 0.001] [--threads 1]
                              [--n-points 20000] [--name snap]

Scene i is ``make_scene(KINDS[i % 6], seed0 + i, grid=grid_mm)``: a part in millimetres in its own frame whose
diameters, edges, lengths and face / centre positions lie on the grid. It is scanned twice
(``scan_scene``, 20000 points with their normals): clean, and noisy (Gaussian, sigma = noise x diagonal). Each
scan is fitted twice with the default pipeline and the same seed, ``assemble.snap`` false ("before") and true
("after"). Measured, in mm:

* hole radii: every ground-truth cylinder subtracted in a difference against the fitted cylinder with a
  parallel axis (within 5 degrees), its axis within half the radius and its radius within 20 % (the closest);
* plate thicknesses: the thin dimension of every ground-truth box whose smallest edge is at most half the
  middle one, and the height of every disc (a cylinder no higher than its radius): rays from inside the
  ground-truth plate through points sampled on its two exposed faces hit the fitted solid, thickness = median
  top hit - median bottom hit. This measures the fitted solid, whichever primitive makes the face;
* the tree's scan CD (``metrics["cd"]``), and against the part itself ``cd_surface`` and ``iou``
  (csgfit.metrics: surface distance to the ground-truth mesh / its diagonal, no sampling floor; volumetric IoU);
* the snaps kept and refused, and three sigmas: the true noise, the one preprocessing estimated and the one
  csgfit.assemble.snap used (the estimate, or the points' scatter about the tree).

Writes benchmarks/results/<name>.json and <name>.md.
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import RUN_COMMIT, mark_partial_if_subset, relative_paths, result_path, write_result  # noqa: E402
from external import fmt, table  # noqa: E402

KINDS = ("plate_holes", "flange", "l_bracket", "block_pocket", "pipe_tee", "shaft_collar")


def features(scene) -> tuple[list, list]:
    """Ground-truth holes (name, axis, centre, radius) and plates (name, primitive, normal, thickness)."""
    tree = scene.tree
    cut = {c for n in tree.graph if tree.op(n) == "difference" for c in tree.children(n)[1:] if tree.is_leaf(c)}
    holes, plates = [], []
    for n in tree.leaves():
        p = tree.graph.nodes[n]["primitive"]
        R, s = p.matrix, p.scale
        if p.kind == "cylinder" and n in cut:
            holes.append((p.name, R[:, 2], p.translation, float(s[0])))
        elif p.kind == "cylinder" and 2 * s[2] <= s[0]:
            plates.append((p.name, p, R[:, 2], float(2 * s[2])))
        elif p.kind == "box" and n not in cut:
            e = np.sort(2 * s)
            if e[0] <= 0.5 * e[1]:
                k = int(np.argmin(s))
                plates.append((p.name, p, R[:, k], float(2 * s[k])))
    return holes, plates


def hole_radius(hole, prims) -> float | None:
    """Radius of the fitted cylinder matching a ground-truth hole, or None."""
    _, a, c, r = hole
    best = None
    for p in prims:
        if p.kind != "cylinder" or abs(float(p.matrix[:, 2] @ a)) < np.cos(np.radians(5)):
            continue
        v = p.translation - c
        dist = float(np.linalg.norm(v - (v @ a) * a))
        rf = 0.5 * float(p.scale[0] + p.scale[1])
        if dist <= 0.5 * r and abs(rf - r) <= 0.2 * r and (best is None or abs(rf - r) + dist < best[0]):
            best = (abs(rf - r) + dist, rf)
    return None if best is None else best[1]


def plate_faces(scene, plate, n_samples: int = 40000) -> tuple[np.ndarray, np.ndarray]:
    """Ground-truth surface points on a plate's top and bottom faces (inside its footprint)."""
    import trimesh

    _, prim, nrm, t = plate
    pts, fidx = trimesh.sample.sample_surface(scene.mesh, n_samples, seed=0)
    fn = np.asarray(scene.mesh.face_normals)[fidx]
    centre = float(prim.translation @ nrm)
    inside = np.all(np.abs(prim.to_local(pts)) <= 1.0 + 1e-6, axis=1)
    off = pts @ nrm
    top = pts[inside & (np.abs(off - (centre + t / 2)) < 1e-6) & (fn @ nrm > 0.999)]
    bottom = pts[inside & (np.abs(off - (centre - t / 2)) < 1e-6) & (fn @ nrm < -0.999)]
    return top, bottom


def plate_thickness(plate, faces, mesh) -> float | None:
    """Thickness of the fitted solid across a ground-truth plate: rays from 0.25 t inside its faces."""
    import open3d as o3d

    from csgfit.geometry import raycasting_scene

    _, _, nrm, t = plate
    if len(mesh.faces) == 0:
        return None
    scene = raycasting_scene(mesh)
    hits = []
    for pts, sign in zip(faces, (1.0, -1.0)):
        if len(pts) < 20:
            return None
        origin = pts - sign * 0.25 * t * nrm
        rays = np.hstack([origin, np.broadcast_to(sign * nrm, origin.shape)]).astype(np.float32)
        th = scene.cast_rays(o3d.core.Tensor(rays))["t_hit"].numpy().astype(np.float64)
        off = origin @ nrm + sign * th
        ok = np.isfinite(th) & (th < 0.75 * t)
        if ok.sum() < 10:
            return None
        hits.append(float(np.median(off[ok])))
    return hits[0] - hits[1]


def fit_scan(cloud, snap: bool, threads: int, pipeline: str):
    from csgfit.api import fit_primitives

    t0 = time.perf_counter()
    fit = fit_primitives(cloud, pipeline=pipeline, seed=0, threads=threads, **{"assemble.snap": snap})
    return fit, time.perf_counter() - t0


def median_abs(values) -> float | None:
    v = [abs(x) for x in values if x is not None]
    return float(np.median(v)) if v else None


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--n", type=int, default=18, help="number of scenes (kinds in turn)")
    ap.add_argument("--seed0", type=int, default=2000, help="scene i uses seed seed0 + i")
    ap.add_argument("--grid-mm", type=float, default=0.5, help="the designer's grid of the ground truth")
    ap.add_argument("--noise", type=float, default=0.001, help="noisy scans: sigma as a fraction of the diagonal")
    ap.add_argument("--n-points", type=int, default=20000)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--pipeline", default="default")
    ap.add_argument("--name", default="snap", help="result name")
    args = ap.parse_args()
    mark_partial_if_subset(args, ap, "n")

    import warnings

    from csgfit.exceptions import FitWarning
    from csgfit.metrics import cd_surface, volumetric_iou
    from csgfit.synthetic.scenes import make_scene, scan_scene

    warnings.simplefilter("ignore", FitWarning)
    variants = {"clean": 0.0, "noisy": args.noise}
    rows = []
    t0 = time.perf_counter()
    for i in range(args.n):
        seed = args.seed0 + i
        scene = make_scene(KINDS[i % len(KINDS)], seed, grid=args.grid_mm)
        holes, plates = features(scene)
        faces = [plate_faces(scene, p) for p in plates]
        for variant, noise in variants.items():
            pts, nrm = scan_scene(scene, args.n_points, seed=seed, noise=noise)
            diag = float(np.linalg.norm(pts.max(0) - pts.min(0)))
            row = {"scene": scene.name, "kind": scene.kind, "seed": seed, "variant": variant,
                   "sigma_true": noise * float(np.linalg.norm(np.subtract(*scene.mesh.bounds[::-1])))}
            for when, snap in (("before", False), ("after", True)):
                fit, sec = fit_scan(np.hstack([pts, nrm]), snap, args.threads, args.pipeline)
                prims, mesh = fit.primitives, fit.to_mesh()
                row[when] = {"cd": fit.metrics["cd"], "fallback": fit.metrics["fallback"], "seconds": sec,
                             "n_prims": fit.metrics["n_prims"], "cd_part": cd_surface(scene.mesh, mesh),
                             "iou": volumetric_iou(scene.mesh, mesh),
                             "holes": [hole_radius(h, prims) for h in holes],
                             "plates": [plate_thickness(p, f, mesh) for p, f in zip(plates, faces)]}
                if snap:
                    di = fit.metrics["design_intent"] or {}
                    row.update(sigma_est=fit.details.pre.noise_sigma, sigma_snap=di.get("sigma"),
                               grid=di.get("grid"), accepted=di.get("accepted", 0), rejected=di.get("rejected", 0),
                               diag=diag)
            row["holes"] = [{"name": h[0], "true": h[3], "before": row["before"]["holes"][k],
                             "after": row["after"]["holes"][k]} for k, h in enumerate(holes)]
            row["plates"] = [{"name": p[0], "true": p[3], "before": row["before"]["plates"][k],
                              "after": row["after"]["plates"][k]} for k, p in enumerate(plates)]
            for when in ("before", "after"):
                row[when].pop("holes"), row[when].pop("plates")
            rows.append(row)
            err = lambda items, w: median_abs(None if x[w] is None else x[w] - x["true"] for x in items)  # noqa: E731
            print(f"  {scene.name:<22} {variant:<6} holes {fmt(err(row['holes'], 'before'))} -> "
                  f"{fmt(err(row['holes'], 'after'))}  plates {fmt(err(row['plates'], 'before'))} -> "
                  f"{fmt(err(row['plates'], 'after'))}  cd {fmt(row['before']['cd'], '.5f')} -> "
                  f"{fmt(row['after']['cd'], '.5f')}  snaps {row['accepted']}/{row['accepted'] + row['rejected']}"
                  f"  grid {row['grid']}  {row['before']['seconds'] + row['after']['seconds']:.0f} s", flush=True)

    summary = {v: summarize([r for r in rows if r["variant"] == v]) for v in variants}
    header = ["variant", "sigma true", "sigma est", "sigma snap", "grid", "holes", "hole err before",
              "after", "plates", "plate err before", "after", "after / sigma", "snaps kept", "refused",
              "CD before", "CD after", "CD worse", "part CD before", "after", "IoU before", "after"]
    body = [[v, fmt(s["sigma_true"]), fmt(s["sigma_est"]), fmt(s["sigma_snap"]), s["grids"],
             f"{s['holes_matched']}/{s['holes']}", fmt(s["hole_err_before"]), fmt(s["hole_err_after"]),
             f"{s['plates_measured']}/{s['plates']}", fmt(s["plate_err_before"]), fmt(s["plate_err_after"]),
             fmt(s["after_over_sigma"], ".3f"), fmt(s["accepted"]), fmt(s["rejected"]), fmt(s["cd_before"], ".5f"),
             fmt(s["cd_after"], ".5f"), f"{s['cd_worse']}/{s['n']}", fmt(s["cd_part_before"], ".5f"),
             fmt(s["cd_part_after"], ".5f"), fmt(s["iou_before"], ".4f"), fmt(s["iou_after"], ".4f")]
            for v, s in summary.items()]
    scene_header = ["scene", "variant", "hole r true / before / after", "plate t true / before / after",
                    "CD before", "CD after", "snaps", "grid"]
    triple = lambda x: f"{x['true']:.3f} / {fmt(x['before'])} / {fmt(x['after'])}"  # noqa: E731
    scene_body = [[r["scene"], r["variant"], "; ".join(triple(h) for h in r["holes"]) or "-",
                   "; ".join(triple(p) for p in r["plates"]) or "-", fmt(r["before"]["cd"], ".5f"),
                   fmt(r["after"]["cd"], ".5f"), f"{r['accepted']}/{r['accepted'] + r['rejected']}",
                   fmt(r["grid"], "g")] for r in rows]
    print("\nsummary (median absolute errors in mm; after / sigma: the larger median error after snapping over "
          "the median true sigma)\n" + table(header, body))
    print(f"\n{time.perf_counter() - t0:.0f} s in all")
    config = {**vars(args), "kinds": list(KINDS), "variants": variants,
              "scenes": [r["scene"] for r in rows if r["variant"] == "clean"]}
    path = write_result(args.name, {"config": config, "summary": summary, "rows": rows})
    md = ["# Design intent (snapping) on synthetic scenes drawn on a grid", "",
          f"Commit `{RUN_COMMIT}`. Config: `{relative_paths(config)}`", "",
          "Median absolute errors in mm against the ground truth; `before`: `assemble.snap: false`, `after`: "
          "true (same scan, same seed). `after / sigma`: the larger of the two medians after snapping over the "
          "median true noise sigma (goal <= 0.5 on the noisy scans). `CD`: the tree's scan CD (mean; `CD worse`: "
          "fits whose scan CD rose with snapping); `part CD` and `IoU` (means) against the ground-truth mesh.", "",
          table(header, body, markdown=True), "", "## Per scene", "",
          table(scene_header, scene_body, markdown=True), ""]
    result_path(args.name, ".md").write_text("\n".join(md))
    print(f"wrote {path} and {result_path(args.name, '.md')}")


def summarize(rows: list) -> dict:
    holes = [h for r in rows for h in r["holes"]]
    plates = [p for r in rows for p in r["plates"]]

    def err(items, when):
        return median_abs(x[when] - x["true"] for x in items if x["before"] is not None and x["after"] is not None)

    out = {"n": len(rows), "sigma_true": float(np.median([r["sigma_true"] for r in rows])),
           "sigma_est": float(np.median([r["sigma_est"] for r in rows])),
           "sigma_snap": float(np.median([r["sigma_snap"] for r in rows if r["sigma_snap"] is not None] or [np.nan])),
           "grids": ", ".join(f"{g:g}" for g in sorted({r["grid"] for r in rows if r["grid"] is not None})),
           "holes": len(holes), "holes_matched": sum(h["before"] is not None and h["after"] is not None for h in holes),
           "hole_err_before": err(holes, "before"), "hole_err_after": err(holes, "after"),
           "holes_exact_after": sum(h["after"] is not None and abs(h["after"] - h["true"]) < 1e-6 for h in holes),
           "plates": len(plates),
           "plates_measured": sum(p["before"] is not None and p["after"] is not None for p in plates),
           "plate_err_before": err(plates, "before"), "plate_err_after": err(plates, "after"),
           "accepted": int(sum(r["accepted"] for r in rows)), "rejected": int(sum(r["rejected"] for r in rows)),
           "cd_before": float(np.mean([r["before"]["cd"] for r in rows])),
           "cd_after": float(np.mean([r["after"]["cd"] for r in rows])),
           "cd_worse": int(sum(r["after"]["cd"] > r["before"]["cd"] for r in rows)),
           "cd_change_pct": [float(100 * (r["after"]["cd"] / r["before"]["cd"] - 1)) for r in rows]}
    for key in ("cd_part", "iou"):
        for when in ("before", "after"):
            out[f"{key}_{when}"] = float(np.mean([r[when][key] for r in rows]))
    after = [e for e in (out["hole_err_after"], out["plate_err_after"]) if e is not None]
    out["after_over_sigma"] = max(after) / out["sigma_true"] if after and out["sigma_true"] > 0 else None
    return out


if __name__ == "__main__":
    main()
