"""Parts people designed in CAD: the Fusion 360 Gallery parts in ../shared/designs, fitted as scans of them.

    python benchmarks/designs.py [--data ../shared/designs] [--settings uniform,full_noisy,top4_noisy]
                                 [--parts 100155,30419,...] [--threads 2] [--name designs]

Each ``.stp`` is read and meshed with OpenCASCADE (``csgfit.exchange.step.shape_mesh``: deflection 1e-3 of the
diagonal, 0.1 rad) as the ground truth, scaled to a 100 mm diagonal and posed as benchmarks/scans.py poses a model
(``part_pose`` with the part's seed: a random rotation and offset). Settings:

- ``uniform``: 20,000 area-uniform samples of the surface with their normals;
- ``uniform_xyz``: the same points without normals;
- ``full_noisy`` / ``top4_noisy``: the scanner presets (``csgfit.synthetic.scanner``: six noisy views; four
  views from above), xyz only.

Every fit is ``fit_primitives(scan, seed=0)`` in a fresh subprocess (benchmarks/external.py's ``run_fit``), scored
against the true mesh (CD_norm, F@1%, IoU: csgfit.metrics) beside the convex hull of the cloud after outlier
removal; per part a diagnosis (what the tree holds, what the verdict says). Writes benchmarks/results/<name>.json
and .md, and benchmarks/results/<name>.png: each part's true shape beside its uniform and six-view fits.
"""
from __future__ import annotations

import argparse
import statistics
from collections import Counter
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import REPO, mark_partial_if_subset, relative_paths, result_path, write_result  # noqa: E402
from external import evaluate_row, fit_fields, fmt, run_fit, table  # noqa: E402
from scans import filtered_hull, part_seed  # noqa: E402

DATA = REPO.parent / "shared" / "designs"
SETTINGS = ("uniform", "uniform_xyz", "full_noisy", "top4_noisy")
DIAG_MM = 100.0
N_POINTS = 20_000
#: What each part is (from the data's README), for the tables.
WHAT = {"100155": "bracket: plate with slots, two bossed bores", "119129": "roller with a handle",
        "127460": "conical shell", "132907": "handle with grip ridges", "142473": "housing, recessed panel",
        "24013": "shaft with a lever and lugs", "30419": "knurled knob (many ridges)",
        "44323": "stepped sleeve, splined bore, end slots", "47683": "rod with a groove", "85195": "flanged half-shell"}
#: The repeated features of the patterned parts: what, copies. Counted on the B-rep (OpenCASCADE: faces of one type
#: and area repeated around one axis) and checked on cross-sections of the mesh, since a B-rep face is not always
#: a feature: 100155: 8 half-cylinder slot ends = 4 slots; 132907: 12 planar faces on the grip and 12 on its end
#: knob are the two flanks of 6 ridges and of 6 lobes (sections perpendicular to its axis show a 6-lobed cog
#: profile on both, a plain cylinder between them); 30419: 24 ridge cylinders; 44323: 20 x 3 planar tooth faces in
#: the bore, 7 x 3 faces of the end notches (sections: 20 teeth, 7 notches).
PATTERNS = {"100155": [("slots", 4)], "132907": [("grip ridges", 6), ("end-knob lobes", 6)],
            "30419": [("knurl ridges", 24)], "44323": [("bore teeth", 20), ("end notches", 7)]}


def load_part(path: Path) -> dict:
    """The part's true mesh (100 mm diagonal, posed) and its seed."""
    import trimesh

    from csgfit.exchange.step import read_step, shape_mesh
    from csgfit.synthetic.scanner import part_pose

    name = path.stem.split("_")[0]
    raw = shape_mesh(read_step(path))
    seed = part_seed(name)
    pose, scale = part_pose(raw, seed, diag_mm=DIAG_MM)
    mesh = trimesh.Trimesh(scale * np.asarray(raw.vertices) @ pose[:3, :3].T + pose[:3, 3], raw.faces, process=False)
    return {"name": name, "file": path.name, "mesh": mesh, "seed": seed, "what": WHAT.get(name, "")}


def cloud(part: dict, setting: str):
    """(points, normals or None) of a part in a setting."""
    from csgfit.geometry import sample_surface
    from csgfit.synthetic.scanner import scanner_preset, virtual_scan

    if setting in ("uniform", "uniform_xyz"):
        pts, nrm, _ = sample_surface(part["mesh"], N_POINTS, seed=part["seed"])
        return pts, (nrm if setting == "uniform" else None)
    # the mesh is already at its pose and size: the scanner keeps them (no pose, no rescale)
    scan = virtual_scan(part["mesh"], scanner_preset(setting, random_pose=False), seed=part["seed"])
    return scan.points, None


def found_patterns(tree_json: Path) -> list[list]:
    """What a fitted tree repeats: [kind, copies] per pattern node (kind "circular", "linear", "grid") and
    ["body", m] per free-form supershape of at least 3 lobes (a many-tooth body holds its teeth as m)."""
    import json

    if not tree_json.is_file():
        return []
    out = []

    def visit(node: dict) -> None:
        if "op" in node:
            if node.get("pattern"):
                out.append([node["pattern"]["kind"], int(node["pattern"]["count"])])
            for c in node["children"]:
                visit(c)
        elif node["type"] == "supershape" and round(node["params"]["m"]) >= 3:
            out.append(["body", int(round(node["params"]["m"]))])

    visit(json.loads(tree_json.read_text())["tree"])
    return out


def pattern_hits(part: str, found: list) -> list[bool]:
    """Per true pattern of the part (PATTERNS), whether the fit repeats a feature that many times (each found
    pattern counts for one true one)."""
    left = [n for _, n in found]
    hits = []
    for _, n in PATTERNS.get(part, []):
        hits.append(n in left)
        if n in left:
            left.remove(n)
    return hits


def diagnosis(row: dict, hull: dict) -> str:
    """What the fit is, in a few words: fallback / poor verdict, far from the hull, many primitives, a body."""
    fm = row.get("fit_metrics") or {}
    why = []
    if row["status"] != "ok":
        return f"{row['status']}: {row.get('error')}"
    if fm.get("fallback"):
        why.append("fell back to the hull")
    elif fm.get("verdict") in ("poor",):
        why.append("verdict poor")
    if row.get("iou") is not None and hull.get("iou") is not None and row["iou"] < hull["iou"]:
        why.append("IoU below the hull's")
    kinds = row.get("kinds") or []
    if "body" in kinds:
        why.append("a free-form body in the tree")
    if (fm.get("time_budget") or {}).get("cut"):
        why.append("time budget ran out")
    if row.get("iou") is not None and row["iou"] < 0.9:
        why.append(f"IoU {row['iou']:.2f}")
    return "; ".join(why) or "ok"


def _repeated(row: dict) -> str:
    """``12 flutes: no; 24 ridges: yes (body 24)`` plus what else the fit repeats."""
    true = PATTERNS.get(row["part"], [])
    text = [f"{n} {what}: {'yes' if hit else 'no'}" for (what, n), hit in zip(true, row.get("pattern_hits") or [])]
    other = [f"{k} {n}" for k, n in row.get("patterns") or []]
    return "; ".join(text + ([f"fit: {', '.join(other)}"] if other else [])) or "-"


def picture(parts: list[dict], fits: dict, path: Path) -> None:
    """Each part's true shape beside its fits (uniform, six views), shaded from one direction."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import trimesh

    from csgfit.report.render import shaded_image

    cols = ["", "true part", "fit: uniform + normals", "fit: six noisy views"]
    fig, axes = plt.subplots(len(parts), 4, figsize=(8.0, 2.1 * len(parts)), dpi=100, squeeze=False,
                             gridspec_kw={"width_ratios": [0.7, 1, 1, 1]})
    for i, part in enumerate(parts):
        lo, hi = part["mesh"].bounds
        axes[i, 0].set_axis_off()
        axes[i, 0].text(1.0, 0.5, f"{part['name']}\n{part['what']}", transform=axes[i, 0].transAxes, fontsize=7,
                        ha="right", va="center", wrap=True)
        for j, mesh in enumerate([part["mesh"], fits.get((part["name"], "uniform")),
                                  fits.get((part["name"], "full_noisy"))], start=1):
            ax = axes[i, j]
            ax.set_axis_off()
            if mesh is not None:
                m = trimesh.load(mesh, force="mesh") if not isinstance(mesh, trimesh.Trimesh) else mesh
                ax.imshow(shaded_image(m, azim=35.0, elev=25.0, lo=lo, hi=hi, size=240))
            if i == 0:
                ax.set_title(cols[j], fontsize=9)
    fig.subplots_adjust(left=0.01, right=0.99, top=0.97, bottom=0.01, wspace=0.02, hspace=0.05)
    fig.savefig(path)
    plt.close(fig)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data", default=str(DATA))
    ap.add_argument("--settings", default="uniform,full_noisy,top4_noisy")
    ap.add_argument("--parts", default=None, help="comma-separated part numbers (default all)")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--timeout", type=float, default=180.0)
    ap.add_argument("--out", default=str(REPO / "out" / "benchmarks" / "designs"))
    ap.add_argument("--name", default="designs")
    args = ap.parse_args()
    mark_partial_if_subset(args, ap, "parts", "settings")
    from csgfit.exchange.io import write_cloud

    files = sorted(Path(args.data).glob("*.stp"))
    if args.parts:
        want = set(args.parts.split(","))
        files = [f for f in files if f.stem.split("_")[0] in want]
    settings = [s for s in args.settings.split(",") if s]
    bad = [s for s in settings if s not in SETTINGS]
    if bad or not files:
        ap.error(f"unknown setting(s) {bad}" if bad else f"no .stp parts in {args.data}")
    parts, rows, fits = [], [], {}
    for f in files:
        part = load_part(f)
        parts.append(part)
        folder = Path(args.out) / part["name"]
        folder.mkdir(parents=True, exist_ok=True)
        for setting in settings:
            pts, nrm = cloud(part, setting)
            scan = write_cloud(folder / f"{setting}_scan.ply", pts, nrm)
            res = run_fit(scan, folder, setting, threads=args.threads, timeout=args.timeout)
            row = {"part": part["name"], "what": part["what"], "setting": setting, "points": len(pts),
                   **fit_fields(res), **evaluate_row(part["mesh"], res.get("mesh"), score_iou=True, points=pts)}
            row["status"], row["error"] = res["status"], res.get("error")
            row["patterns"] = found_patterns(folder / f"{setting}.tree.json") if res["status"] == "ok" else []
            row["pattern_hits"] = pattern_hits(part["name"], row["patterns"])
            hull = evaluate_row(part["mesh"], filtered_hull(pts), score_iou=True, points=pts)
            row["hull"] = {k: hull[k] for k in ("cd", "fscore", "iou")}
            row["diagnosis"] = diagnosis(row, hull)
            rows.append(row)
            fits[(part["name"], setting)] = res.get("mesh")
            print(f"  {part['name']:<7} {setting:<11} {row['status']:<6} prims {fmt(row.get('n_prims')):>3}  "
                  f"cd {fmt(row['cd'])}  IoU {fmt(row['iou'], '.3f')}  hull cd {fmt(hull['cd'])} IoU "
                  f"{fmt(hull['iou'], '.3f')}  {fmt(row.get('wall_seconds'), '.1f')} s  {row['diagnosis']}", flush=True)
    summary = []
    for setting in settings:
        rs = [r for r in rows if r["setting"] == setting]

        def mean(key, sub=None, rs=rs):
            vals = [(r[sub] if sub else r).get(key) for r in rs]
            vals = [v for v in vals if v is not None]
            return float(np.mean(vals)) if vals else None
        secs = [r["wall_seconds"] for r in rs if r.get("wall_seconds") is not None]
        summary.append({"setting": setting, "n": len(rs), "failed": sum(r["status"] != "ok" for r in rs),
                        "cd": mean("cd"), "fscore": mean("fscore"), "iou": mean("iou"),
                        "hull_cd": mean("cd", "hull"), "hull_iou": mean("iou", "hull"),
                        "median_s": statistics.median(secs) if secs else None,
                        "patterns_true": sum(len(r["pattern_hits"]) for r in rs),
                        "patterns_found": sum(sum(r["pattern_hits"]) for r in rs),
                        "fallbacks": sum(bool((r.get("fit_metrics") or {}).get("fallback")) for r in rs)})
    header = ["setting", "parts", "CD_norm", "F@1%", "IoU", "hull CD", "hull IoU", "fallbacks", "patterns found",
              "median s"]
    body = [[s["setting"], str(s["n"]), fmt(s["cd"]), fmt(s["fscore"], ".3f"), fmt(s["iou"], ".3f"), fmt(s["hull_cd"]),
             fmt(s["hull_iou"], ".3f"), str(s["fallbacks"]), f"{s['patterns_found']} of {s['patterns_true']}",
             fmt(s["median_s"], ".1f")] for s in summary]
    print("\n" + table(header, body))
    png = result_path(args.name, ".png")
    picture(parts, fits, png)
    path = write_result(args.name, {"config": {**vars(args), "settings": settings, "diag_mm": DIAG_MM,
                                               "points": N_POINTS}, "summary": summary,
                                    "rows": [{k: v for k, v in r.items() if k != "mesh"} for r in rows]})
    per = ["part", "what", "setting", "prims", "kinds", "repeated (true: found)", "CD_norm", "IoU", "hull IoU",
           "verdict", "s", "diagnosis"]
    per_body = [[r["part"], r["what"], r["setting"], fmt(r.get("n_prims")),
                 ", ".join(f"{k} {n}" for k, n in Counter(r.get("kinds") or []).most_common()),
                 _repeated(r), fmt(r["cd"]), fmt(r["iou"], ".3f"),
                 fmt(r["hull"]["iou"], ".3f"), (r.get("fit_metrics") or {}).get("verdict", "-"),
                 fmt(r.get("wall_seconds"), ".1f"), r["diagnosis"]] for r in rows]
    truth = "; ".join(f"{p}: " + ", ".join(f"{n} {what}" for what, n in v) for p, v in PATTERNS.items())
    md = result_path(args.name, ".md")
    md.write_text(relative_paths(
        f"# designs: Fusion 360 Gallery parts as scans\n\n`python benchmarks/designs.py`; {len(parts)} parts at a "
        f"{DIAG_MM:g} mm diagonal, {args.threads} threads; seconds are the subprocess's wall clock.\n\n"
        + table(header, body, markdown=True) + f"\n\nRepeated features (counted on the B-rep, checked on cross-sections): {truth}. Found: a "
        "pattern node or a free-form body with that many copies or lobes.\n\n## parts\n\n"
        + table(per, per_body, markdown=True)
        + f"\n\n![true parts and fits]({png.name})\n"))
    print(f"wrote {path}, {md} and {png}")


if __name__ == "__main__":
    main()
