"""Thin walls: sheet-metal and shell parts whose walls are 1.5-2.5 mm at a 60-110 mm size, scanned on both faces.

    python benchmarks/thin_walls.py [--settings uniform,full_noisy] [--parts shell,strap,...] [--threads 2]
                                    [--name thin_walls]

Parts (millimetres, each built as a CSG tree of primitives, meshed, and posed by ``part_pose`` with its seed: a
random rotation and offset):

- ``shell``: a 120 degree sector of a tube wall (radii 40 / 38, 60 long): a curved sheet, 2 mm;
- ``strap``: two 2 mm plates joined by a quarter bend (inner radius 4), 20 wide;
- ``tray``: an open box 80 x 60 x 25, 2 mm walls and floor;
- ``tube``: a tube of radius 20, 70 long, 1.5 mm wall, open at both ends;
- ``channel``: a U-channel 90 long, 40 wide, 30 tall, 2.5 mm sheet;
- ``cup``: a closed-bottom cylinder cup, radius 25, 40 tall, 2 mm wall and bottom.

Settings: ``uniform`` (20,000 area-uniform samples with normals), ``full_noisy`` (the six-view noisy scanner
preset, xyz only). Every fit is ``fit_primitives(scan, seed=0)`` in a fresh subprocess (benchmarks/external.py's
``run_fit``), scored against the true mesh (CD_norm, IoU: csgfit.metrics) beside the convex hull of the cloud after
outlier removal, and its walls measured: 2,000 probe points on the true surface, the true thickness at each the
distance along the inward normal to the opposite face (open3d ray casting), kept where it is at most twice the
nominal wall (the wall, not across the hollow); the fit's thickness at the same probe is measured the same way from
the nearest point of the fitted surface (a probe farther than the nominal wall from the fit counts as a lost
wall). ``wall kept``: share of the probes whose fitted thickness is within 25 % of the true one.

Writes benchmarks/results/<name>.json and .md, and benchmarks/results/<name>.png: each part and its uniform and
six-view fits cut in half across their longest extent (the cut face in orange: the wall's thickness).
"""
from __future__ import annotations

import argparse
import statistics
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import REPO, mark_partial_if_subset, relative_paths, result_path, write_result  # noqa: E402
from external import evaluate_row, fit_fields, fmt, run_fit, table  # noqa: E402
from scans import filtered_hull, part_seed  # noqa: E402

SETTINGS = ("uniform", "full_noisy")
N_POINTS = 20_000
N_PROBES = 2_000
#: A probe's wall is kept when the fitted thickness is within this share of the true one.
KEPT_WITHIN = 0.25


def _parts() -> dict:
    """name -> (CSG tree, nominal wall thickness in mm, what)."""
    from csgfit.csg import CSGTree
    from csgfit.csg.primitives import Primitive as P

    shell = CSGTree.intersection(CSGTree.difference(P.cylinder((0, 0, 0), (0, 0, 1), 40.0, 60.0),
                                                    P.cylinder((0, 0, 0), (0, 0, 1), 38.0, 62.0)),
                                 P.box((30, 0, 0), (30, 80, 60)))
    r_in, t = 4.0, 2.0
    bend = CSGTree.intersection(CSGTree.difference(P.cylinder((r_in + t, 0, r_in + t), (0, 1, 0), r_in + t, 20.0),
                                                   P.cylinder((r_in + t, 0, r_in + t), (0, 1, 0), r_in, 22.0)),
                                P.box(((r_in + t) / 2, 0, (r_in + t) / 2), (r_in + t, 20, r_in + t)))
    strap = CSGTree.union(P.box((30 + r_in + t, 0, t / 2), (60, 20, t)), P.box((t / 2, 0, 30 + r_in + t), (t, 20, 60)),
                          bend)
    tray = CSGTree.difference(P.box((0, 0, 0), (80, 60, 25)), P.box((0, 0, 2.0), (76, 56, 25)))
    tube = CSGTree.difference(P.cylinder((0, 0, 0), (0, 0, 1), 20.0, 70.0), P.cylinder((0, 0, 0), (0, 0, 1), 18.5, 72.0))
    channel = CSGTree.difference(P.box((0, 0, 0), (90, 40, 30)), P.box((0, 0, 2.5), (92, 35, 30)))
    cup = CSGTree.difference(P.cylinder((0, 0, 0), (0, 0, 1), 25.0, 40.0), P.cylinder((0, 0, 2.0), (0, 0, 1), 23.0, 40.0))
    return {"shell": (shell, 2.0, "curved sheet, 120 deg of a tube wall"), "strap": (strap, 2.0, "bent strap"),
            "tray": (tray, 2.0, "open box"), "tube": (tube, 1.5, "open tube"), "channel": (channel, 2.5, "U-channel"),
            "cup": (cup, 2.0, "closed-bottom cup")}


def load_part(name: str, tree, wall: float, what: str) -> dict:
    import trimesh

    from csgfit.synthetic.scanner import part_pose

    raw = tree.to_trimesh()
    seed = part_seed(f"thin_{name}")
    pose, _ = part_pose(raw, seed)
    mesh = trimesh.Trimesh(np.asarray(raw.vertices) @ pose[:3, :3].T + pose[:3, 3], raw.faces, process=False)
    return {"name": name, "mesh": mesh, "seed": seed, "wall": wall, "what": what}


def cloud(part: dict, setting: str):
    from csgfit.geometry import sample_surface
    from csgfit.synthetic.scanner import scanner_preset, virtual_scan

    if setting == "uniform":
        pts, nrm, _ = sample_surface(part["mesh"], N_POINTS, seed=part["seed"])
        return pts, nrm
    scan = virtual_scan(part["mesh"], scanner_preset(setting, random_pose=False), seed=part["seed"])
    return scan.points, None


def _inward_hits(scene, origins, directions, skip: float) -> np.ndarray:
    """Distance from each origin along its direction to the first surface past ``skip`` (inf: none)."""
    import open3d as o3d

    rays = np.hstack([origins + skip * directions, directions]).astype(np.float32)
    t = scene.cast_rays(o3d.core.Tensor(rays))["t_hit"].numpy().astype(np.float64)
    return t + skip


def wall_probes(part: dict) -> dict:
    """The probe points on the true walls: points, inward directions, true thickness."""
    from csgfit.geometry import raycasting_scene, sample_surface

    pts, nrm, _ = sample_surface(part["mesh"], N_PROBES, seed=part["seed"] + 1)
    skip = 1e-3 * part["wall"]
    t_true = _inward_hits(raycasting_scene(part["mesh"]), pts, -nrm, skip)
    keep = t_true <= 2.0 * part["wall"]
    return {"points": pts[keep], "t_true": t_true[keep]}


def fitted_walls(probes: dict, mesh, wall: float) -> dict:
    """The fit's thickness at each probe (from the nearest point of the fitted surface, along its inward normal)."""
    import open3d as o3d

    from csgfit.geometry import raycasting_scene

    if mesh is None or len(mesh.faces) == 0:
        return {"median_fit": None, "median_error": None, "lost": 1.0, "kept": 0.0}
    scene = raycasting_scene(mesh)
    q = scene.compute_closest_points(o3d.core.Tensor(probes["points"].astype(np.float32)))
    near = q["points"].numpy().astype(np.float64)
    n = q["primitive_normals"].numpy().astype(np.float64)
    n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)
    t_fit = _inward_hits(scene, near, -n, 1e-3 * wall)
    lost = np.linalg.norm(near - probes["points"], axis=1) > wall
    t_fit[lost] = np.inf
    err = np.abs(t_fit - probes["t_true"])
    finite = np.isfinite(t_fit)
    return {"median_fit": float(np.median(t_fit[finite])) if finite.any() else None,
            "median_error": float(np.median(err)), "lost": float(np.mean(lost)),
            "kept": float(np.mean(err <= KEPT_WITHIN * probes["t_true"]))}


#: Colours of a section picture: the surface and the cut face.
_SURFACE_RGB = np.array([0.25, 0.62, 0.25])
_CUT_RGB = np.array([0.95, 0.55, 0.15])


def _solid(mesh):
    """The closed mesh as a ``manifold3d.Manifold``, or None when it is not a closed 2-manifold."""
    from regpn.supershape import to_manifold

    try:
        return to_manifold(np.asarray(mesh.vertices), np.asarray(mesh.faces))
    except ValueError:
        return None


def _section(solid, normal: np.ndarray, origin: np.ndarray, size: float):
    """The half of ``solid`` (:func:`_solid`) on the ``normal`` side of the plane through ``origin`` (manifold3d's
    cut, capped) and which of its faces are the cap (``size``: the part's diagonal, for the on-plane test); None
    when nothing is left."""
    import trimesh

    from csgfit.csg.evaluate import manifold_to_trimesh

    half = manifold_to_trimesh(solid.trim_by_plane(tuple(float(v) for v in normal), float(normal @ origin)))
    if not isinstance(half, trimesh.Trimesh) or len(half.faces) == 0:
        return None
    return half, np.abs(half.triangles_center @ normal - normal @ origin) < 1e-6 * size


def _cut_plane(mesh):
    """The plane to cut a part across: through its oriented box's centre, normal to the box axis along which the
    part is most nearly a prism (its cross-sections at a quarter, half and three quarters of that extent alike:
    the arc of a shell, the ring of a tube, the L of a bent strap)."""
    box = mesh.bounding_box_oriented.primitive
    centre, axes, ext = box.transform[:3, 3], box.transform[:3, :3], np.asarray(box.extents)
    solid, size = _solid(mesh), float(np.linalg.norm(mesh.extents))
    best = None
    for k in range(3):
        n = axes[:, k]
        areas = []
        for f in (-0.25, 0.0, 0.25):
            cut = None if solid is None else _section(solid, n, centre + f * ext[k] * n, size)
            areas.append(0.0 if cut is None else float(cut[0].area_faces[cut[1]].sum()))
        spread = float(np.std(areas) / max(np.mean(areas), 1e-12))
        if best is None or spread < best[0] - 1e-3:
            best = (spread, n)
    return best[1], centre


def section_picture(parts: list[dict], fits: dict, settings: list[str], path: Path) -> None:
    """Each part and its fits cut across their longest extent, seen obliquely from the cut side."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import trimesh

    from csgfit.report.render import shaded_image

    titles = {"uniform": "fit: uniform + normals", "full_noisy": "fit: six noisy views"}
    cols = ["", "true part (cut)"] + [titles[s] for s in settings]
    fig, axes = plt.subplots(len(parts), len(cols), figsize=(2.4 * len(cols), 2.2 * len(parts)), dpi=100,
                             squeeze=False, gridspec_kw={"width_ratios": [0.7] + [1] * (len(cols) - 1)})
    for i, part in enumerate(parts):
        true = part["mesh"]
        normal, centre = _cut_plane(true)
        # look at the cut face from 30 degrees off its normal (camera on the kept half's cut side)
        side = np.cross(normal, [0.0, 0.0, 1.0] if abs(normal[2]) < 0.9 else [1.0, 0.0, 0.0])
        view = -normal * np.cos(np.radians(30)) + side / np.linalg.norm(side) * np.sin(np.radians(30))
        azim, elev = np.degrees(np.arctan2(view[1], view[0])), np.degrees(np.arcsin(np.clip(view[2], -1, 1)))
        axes[i, 0].set_axis_off()
        axes[i, 0].text(1.0, 0.5, f"{part['name']}\n{part['what']}\nwall {part['wall']:g} mm",
                        transform=axes[i, 0].transAxes, fontsize=7, ha="right", va="center")
        lo, hi = true.bounds
        meshes = [true] + [fits.get((part["name"], s)) for s in settings]
        for j, mesh in enumerate(meshes, start=1):
            ax = axes[i, j]
            ax.set_axis_off()
            if i == 0:
                ax.set_title(cols[j], fontsize=9)
            if mesh is None:
                continue
            m = mesh if isinstance(mesh, trimesh.Trimesh) else trimesh.load(mesh, force="mesh")
            solid = _solid(m)
            cut = None if solid is None else _section(solid, normal, centre, float(np.linalg.norm(m.extents)))
            if cut is not None:
                rgb = np.where(cut[1][:, None], _CUT_RGB, _SURFACE_RGB)
                ax.imshow(shaded_image(cut[0], azim=azim, elev=elev, lo=lo, hi=hi, size=240, face_rgb=rgb))
    fig.subplots_adjust(left=0.01, right=0.99, top=0.96, bottom=0.01, wspace=0.02, hspace=0.05)
    fig.savefig(path)
    plt.close(fig)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--settings", default=",".join(SETTINGS))
    ap.add_argument("--parts", default=None, help="comma-separated part names (default all)")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--timeout", type=float, default=180.0)
    ap.add_argument("--out", default=str(REPO / "out" / "benchmarks" / "thin_walls"))
    ap.add_argument("--name", default="thin_walls")
    args = ap.parse_args()
    mark_partial_if_subset(args, ap, "parts", "settings")
    import trimesh

    from csgfit.exchange.io import write_cloud

    defs = _parts()
    names = [p for p in (args.parts.split(",") if args.parts else defs) if p]
    settings = [s for s in args.settings.split(",") if s]
    bad = [s for s in settings if s not in SETTINGS] + [p for p in names if p not in defs]
    if bad:
        ap.error(f"unknown setting(s) or part(s): {bad}")
    rows, parts, fits = [], [], {}
    for name in names:
        part = load_part(name, *defs[name])
        parts.append(part)
        probes = wall_probes(part)
        folder = Path(args.out) / name
        folder.mkdir(parents=True, exist_ok=True)
        for setting in settings:
            pts, nrm = cloud(part, setting)
            scan = write_cloud(folder / f"{setting}_scan.ply", pts, nrm)
            res = run_fit(scan, folder, setting, threads=args.threads, timeout=args.timeout)
            mesh = trimesh.load(res["mesh"], force="mesh") if res.get("mesh") else None
            row = {"part": name, "what": part["what"], "setting": setting, "points": len(pts), "wall": part["wall"],
                   "probes": int(len(probes["t_true"])), "true_median": float(np.median(probes["t_true"])),
                   **fit_fields(res), **evaluate_row(part["mesh"], res.get("mesh"), score_iou=True, points=pts)}
            row["status"], row["error"] = res["status"], res.get("error")
            row["walls"] = fitted_walls(probes, mesh, part["wall"])
            hull = evaluate_row(part["mesh"], filtered_hull(pts), score_iou=True, points=pts)
            row["hull"] = {k: hull[k] for k in ("cd", "iou")}
            rows.append(row)
            fits[(name, setting)] = res.get("mesh")
            w = row["walls"]
            print(f"  {name:<8} {setting:<11} {row['status']:<6} prims {fmt(row.get('n_prims')):>3}  cd {fmt(row['cd'])}"
                  f"  IoU {fmt(row['iou'], '.3f')} (hull {fmt(hull['iou'], '.3f')})  wall {part['wall']:g} -> "
                  f"{fmt(w['median_fit'], '.2f')} mm, kept {w['kept']:.2f}  "
                  f"{(row.get('fit_metrics') or {}).get('verdict', '-')}  {fmt(row.get('wall_seconds'), '.1f')} s",
                  flush=True)
    summary = []
    for setting in settings:
        rs = [r for r in rows if r["setting"] == setting]
        vals = lambda key, sub=None: [v for v in ((r[sub] if sub else r).get(key) for r in rs) if v is not None]  # noqa: E731
        summary.append({"setting": setting, "n": len(rs), "failed": sum(r["status"] != "ok" for r in rs),
                        "cd": float(np.mean(vals("cd"))) if vals("cd") else None,
                        "iou": float(np.mean(vals("iou"))) if vals("iou") else None,
                        "hull_iou": float(np.mean(vals("iou", "hull"))) if vals("iou", "hull") else None,
                        "wall_kept": float(np.mean(vals("kept", "walls"))),
                        "walls_kept_90": sum(v >= 0.9 for v in vals("kept", "walls")),
                        "median_wall_error": float(np.median(vals("median_error", "walls"))),
                        "fallbacks": sum(bool((r.get("fit_metrics") or {}).get("fallback")) for r in rs),
                        "median_s": statistics.median(vals("wall_seconds")) if vals("wall_seconds") else None})
    header = ["setting", "parts", "CD_norm", "IoU", "hull IoU", "wall kept (mean)", "parts with >= 90 % kept",
              "median wall error mm", "fallbacks", "median s"]
    body = [[s["setting"], str(s["n"]), fmt(s["cd"]), fmt(s["iou"], ".3f"), fmt(s["hull_iou"], ".3f"),
             fmt(s["wall_kept"], ".2f"), f"{s['walls_kept_90']} of {s['n']}", fmt(s["median_wall_error"], ".2f"),
             str(s["fallbacks"]), fmt(s["median_s"], ".1f")] for s in summary]
    print("\n" + table(header, body))
    section_picture(parts, fits, settings, result_path(args.name, ".png"))
    path = write_result(args.name, {"config": {**vars(args), "settings": settings, "parts": names,
                                               "points": N_POINTS, "probes": N_PROBES, "kept_within": KEPT_WITHIN},
                                    "summary": summary, "rows": rows})
    per = ["part", "what", "setting", "prims", "wall mm", "fitted wall mm (median)", "wall kept", "CD_norm", "IoU",
           "hull IoU", "verdict", "s"]
    per_body = [[r["part"], r["what"], r["setting"], fmt(r.get("n_prims")), f"{r['wall']:g}",
                 fmt(r["walls"]["median_fit"], ".2f"), fmt(r["walls"]["kept"], ".2f"), fmt(r["cd"]),
                 fmt(r["iou"], ".3f"), fmt(r["hull"]["iou"], ".3f"), (r.get("fit_metrics") or {}).get("verdict", "-"),
                 fmt(r.get("wall_seconds"), ".1f")] for r in rows]
    result_path(args.name, ".md").write_text(relative_paths(
        f"# thin_walls: sheet-metal and shell parts\n\n`python benchmarks/thin_walls.py`; {len(names)} parts, "
        f"{args.threads} threads; wall kept: share of {N_PROBES} probes on the true walls whose fitted thickness is "
        f"within {KEPT_WITHIN:.0%} of the true one.\n\n" + table(header, body, markdown=True) + "\n\n## parts\n\n"
        + table(per, per_body, markdown=True) + f"\n\n![true parts and fits, cut in half]({args.name}.png)\n"))
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
