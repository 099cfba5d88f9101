"""Where the scan benchmark misses its goals, per model: which models pull each mean past its goal, at which
step of the input ladder each one loses, and what the fit got wrong there.

    python benchmarks/scan_misses.py [--scans scans] [--external external]
                                     [--cli cli_speed] [--notes benchmarks/scan_misses_notes.yaml]
                                     [--replace scans_X_rerun,...] [--pictures 8] [--name scan_misses]

Reads committed result files only (benchmarks/results/<name>.json); ``--pictures N`` also draws, from the
meshes the scan run left in its ``out`` folder, the N models that cost the full_clean and the top4_noisy IoU most
(the true surface coloured by its signed distance to the fit: red where the fit lacks material, blue where it has
material the part has not). Writes benchmarks/results/<name>.{json,md} (and <name>_<setting>.png).

The ladder, one model, one pipeline: ``exact`` = benchmarks/external.py's area-uniform sample with the true
normals in the model's own frame (the pipeline's ceiling on this shape) -> ``uniform_xyz`` (the same points,
normals dropped, random pose) -> ``full_clean`` (6 ray-cast views: occlusion, grazing loss, density falling with
range) -> ``full_noisy`` (+ range noise, registration error, stray points) -> ``top4_noisy`` (4 views from above:
underside unseen). A model's loss is attributed to the step with the largest drop; a model already below the goal
at ``exact`` is a ceiling case (segmentation / assembly of that shape, not the scan). The per-model causes and
fixes in ``--notes`` were written from the pictures and the fit's trees; the script only joins them in.

``--replace``: results files of the same benchmark whose rows take the place of the same (model, setting) rows of
``--scans`` (a fit that timed out on a loaded machine, run again alone with the same command restricted to it).

A mean misses its goal by ``gap``; each model's share of it is ``(goal - value) / n`` (CD: ``value - goal``);
``k_to_goal`` is the smallest number of the worst models that, each brought to the goal value, meet the goal.
"""
from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import REPO, RESULTS, relative_paths, result_path, write_result  # noqa: E402
from external import fmt, table  # noqa: E402

#: the goals per setting (mean over the InverseCSG models; IoU where it is scored)
GOALS = {"uniform_xyz": {"iou": 0.95, "cd": 0.004}, "full_clean": {"iou": 0.95, "cd": 0.004},
         "full_noisy": {"iou": 0.93, "cd": 0.005}, "top4_noisy": {"iou": 0.85, "cd": 0.008}}
LADDER = ("exact", "uniform_xyz", "full_clean", "full_noisy", "top4_noisy")
SPEED_GOAL_S = 5.0
#: drops (IoU / CD_norm) smaller than these are the run-to-run scatter of one fit, not a cause
_IOU_SCATTER, _CD_SCATTER = 0.02, 0.0005


def load(name_or_path: str) -> dict:
    p = Path(name_or_path)
    if not p.suffix:
        p = RESULTS / f"{name_or_path}.json"
    return json.loads(p.read_text())


def ladder(scans: dict, external: dict) -> dict:
    """{model: {step: row}} for the InverseCSG models (csgfit rows; ``exact`` from external's clean variant)."""
    out: dict[str, dict] = {}
    for r in scans["rows"]:
        if r["group"] == "inversecsg" and r["method"] == "csgfit":
            out.setdefault(r["model"], {})[r["setting"]] = r
    for r in external["rows"]:
        if r["variant"] == "clean" and r.get("method", "csgfit") == "csgfit" and r["model"] in out:
            out[r["model"]]["exact"] = r
    return out


def value(row: dict | None, metric: str) -> float | None:
    if row is None:
        return None
    v = row.get(metric)
    if row.get("failed"):
        return 0.0 if metric == "iou" else 1.0
    return None if v is None or (isinstance(v, float) and math.isnan(v)) else float(v)


def loss_step(steps: dict, upto: str, metric: str) -> tuple[str, float]:
    """The ladder step (up to ``upto``) with the largest loss, and that loss (IoU drop / CD rise)."""
    sign = -1.0 if metric == "iou" else 1.0
    best, where = 0.0, "exact"
    names = LADDER[:LADDER.index(upto) + 1]
    for a, b in zip(names, names[1:]):
        va, vb = value(steps.get(a), metric), value(steps.get(b), metric)
        if va is None or vb is None:
            continue
        d = sign * (vb - va)
        if d > best:
            best, where = d, b
    return where, best


def cause(steps: dict, setting: str, metric: str, goal: float) -> str:
    """A one-word class of the miss from the ladder (see the module docstring)."""
    ex = value(steps.get("exact"), metric)
    scatter = _IOU_SCATTER if metric == "iou" else _CD_SCATTER
    worse = (lambda v: v < goal) if metric == "iou" else (lambda v: v > goal)
    where, d = loss_step(steps, setting, metric)
    if ex is not None and worse(ex) and d < scatter:
        return "ceiling"
    if d < scatter:
        return "scatter"
    return {"uniform_xyz": "normals", "full_clean": "views", "full_noisy": "noise", "top4_noisy": "underside",
            "exact": "ceiling"}[where] + ("+ceiling" if ex is not None and worse(ex) else "")


def wall_thickness(data: Path) -> dict:
    """{model: 2 V / A of its ground-truth mesh over its diagonal}: a plate's thickness, a third of a cube's side.

    A thin part's IoU is fragile: a fit whose surfaces all sit ``d`` outside a wall of thickness ``t`` has IoU
    ``t / (t + 2 d)``; at ``d`` = 0.2 % of the diagonal a wall of 1 % keeps 0.71, one of 10 % keeps 0.96.
    """
    import trimesh

    out = {}
    for f in sorted(Path(data).glob("*/mesh.off")):
        t = trimesh.load(f, process=False)
        if t.is_volume:
            out[f.parent.name] = float(2.0 * abs(t.volume) / t.area / np.linalg.norm(t.bounds[1] - t.bounds[0]))
    return out


def offset_iou(thickness: float | None, cd_surface: float | None) -> float | None:
    """IoU of a wall of ``thickness`` whose both faces sit ``cd_surface`` out (see :func:`wall_thickness`)."""
    if thickness is None or cd_surface is None:
        return None
    return thickness / (thickness + 2.0 * cd_surface)


def goal_table(models: dict, setting: str, metric: str, goal: float, notes: dict, walls: dict) -> dict:
    vals = {m: value(s.get(setting), metric) for m, s in models.items()}
    vals = {m: v for m, v in vals.items() if v is not None}
    n = len(vals)
    mean = float(np.mean(list(vals.values())))
    below = (lambda v: v < goal) if metric == "iou" else (lambda v: v > goal)
    short = {m: ((goal - v) if metric == "iou" else (v - goal)) / n for m, v in vals.items()}
    order = sorted((m for m in vals if below(vals[m])), key=lambda m: -short[m])
    gap = (goal - mean) if metric == "iou" else (mean - goal)
    k, fixed = None, mean
    for i, m in enumerate(order, 1):
        fixed += short[m] if metric == "iou" else -short[m]
        if (fixed >= goal) if metric == "iou" else (fixed <= goal):
            k = i
            break
    rows = []
    for m in order:
        st = models[m]
        r = st.get(setting, {})
        note = notes.get(m, {})
        rows.append({"model": m, "value": vals[m], "share": short[m],
                     "ladder": {s: value(st.get(s), metric) for s in LADDER},
                     "cause": cause(st, setting, metric, goal), "loss_step": loss_step(st, setting, metric)[0],
                     "seen": r.get("seen"), "prims": r.get("n_prims"), "wall": walls.get(m),
                     "offset_iou": offset_iou(walls.get(m), r.get("cd_surface")), "gt_prims": r.get("gt_prims"),
                     "normals_flipped": r.get("normals_flipped"), "auto": r.get("diagnosis"),
                     "why": note.get("why", ""), "fix": note.get("fix", "")})
    return {"setting": setting, "metric": metric, "goal": goal, "n": n, "mean": mean, "met": gap <= 0,
            "gap": max(gap, 0.0), "k_to_goal": k if gap > 0 else 0, "models": rows}


def hull_check(scans: dict) -> list[dict]:
    """full_noisy models whose fit is worse (CD) than the outlier-filtered hull's."""
    hull = {r["model"]: r for r in scans["baselines"] if r["setting"] == "full_noisy" and r["group"] == "inversecsg"
            and r["method"] == "hull_filtered"}
    out = []
    for r in scans["rows"]:
        if r["setting"] == "full_noisy" and r["group"] == "inversecsg" and r["model"] in hull:
            if value(r, "cd") > value(hull[r["model"]], "cd"):
                out.append({"model": r["model"], "cd": r["cd"], "hull_cd": hull[r["model"]]["cd"]})
    return out


def speed(cli: dict, scans: dict) -> dict:
    rows = sorted(cli["rows"], key=lambda r: r["a_s"])
    stages = ("preprocess", "segmentation", "fit", "assemble")
    per = {r["model"]: r["timings"] for r in scans["rows"]
           if r["setting"] == cli["config"]["setting"] and r["group"] == "inversecsg" and r["method"] == "csgfit"}
    med = {s: float(np.median([per[m][s] for m in per])) for s in stages}
    return {"median_s": cli["summary"]["median_s"], "imports_s": cli["summary"]["imports_median_s"],
            "at_most": sum(r["a_s"] <= SPEED_GOAL_S for r in rows), "n": len(rows),
            "slowest": [{"model": r["model"], "s": r["a_s"], **{k: per.get(r["model"], {}).get(k) for k in stages}}
                        for r in rows[::-1][:8]],
            "stage_median_s_1thread": med}


def pictures(models: dict, table_rows: list[dict], out_root: Path, path: Path, n: int,
             setting: str = "full_clean") -> list[str]:
    """The true surface of the ``n`` costliest models, coloured by signed distance to the fit (``setting``)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import open3d as o3d
    import trimesh

    from csgfit.geometry import raycasting_scene

    drawn = []
    picks = [r["model"] for r in table_rows][:n]
    if not picks:
        return drawn
    cols = 4
    nrows = math.ceil(len(picks) / cols)
    fig = plt.figure(figsize=(4.2 * cols, 4.0 * nrows))
    for i, m in enumerate(picks):
        gt_p, fit_p = out_root / m / f"{setting}_gt.ply", out_root / m / f"{setting}.ply"
        if not (gt_p.is_file() and fit_p.is_file()):
            continue
        gt, fit = trimesh.load(gt_p, process=False), trimesh.load(fit_p, process=False)
        pts, _ = trimesh.sample.sample_surface_even(gt, 6000, seed=0)
        sd = raycasting_scene(fit).compute_signed_distance(o3d.core.Tensor(pts.astype(np.float32))).numpy()
        diag = float(np.linalg.norm(gt.bounds[1] - gt.bounds[0]))
        ax = fig.add_subplot(nrows, cols, i + 1, projection="3d")
        lim = 0.03 * diag
        ax.scatter(*pts.T, c=np.clip(sd, -lim, lim), cmap="coolwarm", vmin=-lim, vmax=lim, s=1.5, linewidths=0)
        c, h = pts.mean(0), 0.5 * (pts.max(0) - pts.min(0)).max()
        ax.set(xlim=(c[0] - h, c[0] + h), ylim=(c[1] - h, c[1] + h), zlim=(c[2] - h, c[2] + h))
        ax.set_axis_off()
        r = models[m][setting]
        ax.set_title(f"{m}: IoU {fmt(r.get('iou'), '.2f')}, CD {fmt(r.get('cd'))}, {r.get('n_prims')} prims",
                     fontsize=9)
        drawn.append(m)
    fig.suptitle(f"{setting}: the true surface, red = outside the fit (material missing), blue = inside the fit "
                 "(material added); colour saturates at 3 % of the diagonal", fontsize=10)
    fig.tight_layout()
    tmp = path.with_suffix(".tmp.png")
    fig.savefig(tmp, dpi=90)
    plt.close(fig)
    tmp.replace(path)
    return drawn


def markdown(doc: dict) -> str:
    reruns = f", timed-out fits from {', '.join(doc['replaced_by'])}" if doc.get("replaced_by") else ""
    lines = [f"# Scan benchmark: the goals missed, per model ({doc['scans']}{reruns} / {doc['external']})", "",
             "Ladder per model (one pipeline): `exact` = uniform sample + true normals in the model's frame "
             "(external.py clean, the ceiling) -> `uniform_xyz` -> `full_clean` -> `full_noisy` -> `top4_noisy`. "
             "`cause`: the step with the largest loss (`normals`, `views`, `noise`, `underside`), `ceiling` where "
             "`exact` itself misses the goal and the steps lose less than the scatter "
             f"({_IOU_SCATTER} IoU / {_CD_SCATTER} CD); `share`: the model's part of the mean's gap; `k to goal`: the "
             "fewest of the worst models that, each brought to the goal, meet it.", "",
             "| setting | metric | goal | mean | met | gap | k to goal | models below |",
             "|---|---|---|---|---|---|---|---|"]
    for g in doc["goals"]:
        lines.append(f"| {g['setting']} | {g['metric']} | {g['goal']} | {g['mean']:.4f} | "
                     f"{'yes' if g['met'] else 'no'} | {g['gap']:.4f} | {g['k_to_goal']} | {len(g['models'])} |")
    h = doc["hull"]
    lines += ["", f"full_noisy models worse than their filtered hull: {len(h)}"
              + ("" if not h else " (" + ", ".join(f"{x['model']} {x['cd']:.4f} > {x['hull_cd']:.4f}" for x in h)
                 + ")"), ""]
    for g in doc["goals"]:
        if g["met"]:
            continue
        lines += [f"## {g['setting']} {g['metric']}: {g['mean']:.4f} against {g['goal']} "
                  f"({g['k_to_goal'] or 'no'} model(s) to fix)", ""]
        body = []
        for r in g["models"]:
            lad = " / ".join(fmt(r["ladder"][s], ".3f" if g["metric"] == "iou" else ".4f") for s in LADDER)
            body.append([r["model"], fmt(r["value"], ".3f" if g["metric"] == "iou" else ".4f"), f"{r['share']:.4f}",
                         lad, r["cause"], fmt(r["seen"], ".2f"), fmt(r["wall"], ".3f"), fmt(r["offset_iou"], ".2f"),
                         str(r["prims"]), r["why"] or r["auto"] or "-",
                         r["fix"] or "-"])
        lines.append(table(["model", g["metric"], "share", "ladder " + " / ".join(LADDER), "cause", "seen",
                            "wall", "offset IoU", "prims", "why", "what would fix it"], body, markdown=True))
        lines.append("")
    s = doc["speed"]
    lines += [f"## Speed: median {s['median_s']:.2f} s per model end to end against {SPEED_GOAL_S} s "
              f"({s['at_most']} / {s['n']} at most {SPEED_GOAL_S} s; imports {s['imports_s']:.2f} s)", "",
              "Median stage seconds of the scan run (1 thread, 2 workers): " + ", ".join(
                  f"{k} {v:.2f}" for k, v in s["stage_median_s_1thread"].items()) + ".", "",
              table(["model", "CLI s", "preprocess", "segmentation", "fit", "assemble"],
                    [[r["model"], f"{r['s']:.2f}"] + [fmt(r[k], ".2f") for k in
                                                       ("preprocess", "segmentation", "fit", "assemble")]
                     for r in s["slowest"]], markdown=True), ""]
    if doc.get("speed_note"):
        lines += [doc["speed_note"], ""]
    for png, drawn in (doc.get("pictures") or {}).items():
        if drawn:
            lines += [f"![{png[:-4]}]({png})", ""]
    return "\n".join(lines)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--scans", default="scans")
    ap.add_argument("--external", default="external")
    ap.add_argument("--cli", default="cli_speed")
    ap.add_argument("--notes", default=str(REPO / "benchmarks" / "scan_misses_notes.yaml"))
    ap.add_argument("--replace", default="", help="comma-separated results files whose rows replace --scans' rows")
    ap.add_argument("--pictures", type=int, default=0)
    ap.add_argument("--name", default=None)
    args = ap.parse_args()
    import yaml

    scans, external, cli = load(args.scans), load(args.external), load(args.cli)
    replaced = [load(r) for r in args.replace.split(",") if r]
    if replaced:
        new = {(r["model"], r["setting"], r["method"]): r for doc in replaced for r in doc["rows"]}
        scans["rows"] = [new.get((r["model"], r["setting"], r["method"]), r) for r in scans["rows"]]
        hulls = {(r["model"], r["setting"], r["method"]): r for doc in replaced for r in doc["baselines"]}
        scans["baselines"] = [hulls.get((r["model"], r["setting"], r["method"]), r) for r in scans["baselines"]]
    notes_doc = yaml.safe_load(Path(args.notes).read_text()) if Path(args.notes).is_file() else {}
    notes = {str(k): v for k, v in (notes_doc.get("models") or {}).items()}
    models = ladder(scans, external)
    walls = wall_thickness(REPO / scans["config"]["data"])
    goals = [goal_table(models, s, m, GOALS[s][m], notes, walls) for s in GOALS for m in ("iou", "cd")]
    name = args.name or "scan_misses"
    doc = {"scans": scans["benchmark"], "replaced_by": [d["benchmark"] for d in replaced],
           "external": external["benchmark"], "cli": cli["benchmark"],
           "scans_commit": scans["commit"], "goals": goals, "hull": hull_check(scans), "speed": speed(cli, scans),
           "speed_note": notes_doc.get("speed", "")}
    if args.pictures:
        doc["pictures"] = {}
        for setting in ("full_clean", "top4_noisy"):
            g = next(g for g in goals if g["setting"] == setting and g["metric"] == "iou")
            png = RESULTS / f"{name}_{setting}.png"
            drawn = pictures(models, g["models"], REPO / scans["config"]["out"], png, args.pictures, setting)
            doc["pictures"][png.name] = drawn
    write_result(name, doc)
    text = markdown(doc)
    result_path(name, ".md").write_text(relative_paths(text) + "\n")
    print(text)


if __name__ == "__main__":
    main()
