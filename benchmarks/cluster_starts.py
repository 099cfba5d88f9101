"""What the regressor start contributes to the fit stage, measured on REAL pipeline clusters.

    python benchmarks/cluster_starts.py [--scenes 10] [--scene-variants clean,noisy] [--models all|a,b]
                                        [--limit N] [--external-variants clean,noisy] [--weights default]
                                        [--pipeline default] [--all-segments] [--max-other 2] [--threads 1]

Clusters come from the pipeline's own preprocess + segmentation stages (``csgfit.stages.build_chain`` of the
pipeline config, the first two steps run as the pipeline runs them) on (a) the seeded synthetic scenes of
benchmarks/scenes.py (``random_scene(seed0 + i)``, ``scan_scene(..., n_points=20000, seed=seed0 + i)``, variants
clean / noisy) and (b) the InverseCSG public models of benchmarks/external.py (``scan.ply`` or
``scan_noisy.ply``, ``--external-variants``). A segment is a "stage" cluster when the fit stage fits it
(``csgfit.fit.clusters_to_fit``: free / cone, at least ``FitConfig.min_free_frac`` of the cloud, the
``FitConfig.max_free`` largest);
with ``--all-segments`` the other segments (planes, cylinders, spheres, free pieces below the stage's size
threshold; per kind and cloud the ``--max-other`` largest of at least ``--other-min`` points) are fitted too:
the pipeline never fits those with a supershape, they only show how the starts do on box faces / cylinder
patches (the stage's clusters are few).

Every cluster is fitted with ``csgfit.fit.fit_primitive`` exactly as the stage calls it (the pipeline's
``multi_start`` kinds, ``noise = pre.noise_sigma``, ``max_points = FitConfig.fit_points``, ``max_nfev = refine_steps``,
``exponent_max``), in four modes:

* ``templates``: ``regressor=None`` (the ``regpn_refine`` stage without weights: "regressor" in the kinds
  falls back to the rounded-box template start),
* ``regressor``: the shipped weights (``regpn.load_default(--weights)``) in place of that fallback (what the
  ``regpn_refine`` stage does),
* ``templates+reg``: the kinds plus ``rounded_box``, so the regressor start is ADDED to every template start,
* ``reg_only``: ``kinds=["regressor"]``, the regressor start alone.

rmse is normalised by the cluster's bounding-box diagonal; coverage is ``FitStats.coverage``; ``source`` is the
winning start. Before refinement, every start of ``fit_starts`` (templates and the regressor) is scored with
``radial_residual`` on all cluster points (rmse / diag), and the regressor's raw output (m, M, exponents) is kept.
Writes benchmarks/results/cluster_starts[_<weights>].json and .md.
"""
from __future__ import annotations

import argparse
import hashlib
import json
import sys
import time
from collections import Counter
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import mark_partial, mark_partial_if_subset, relative_paths, result_path, write_result  # noqa: E402
from external import DATA, VARIANTS as EXT_VARIANTS, fmt, table  # noqa: E402

SCENE_VARIANTS = {"clean": {}, "noisy": {"noise": 0.005, "outliers": 0.01}, "partial": {"n_views": 3}}
MODES = ("templates", "regressor", "templates+reg", "reg_only")


# ------------------------------------------------------------------------------------------------
# clusters
# ------------------------------------------------------------------------------------------------
def segment_cloud(chain, points, normals, *, seed: int, threads: int):
    """The pipeline's preprocess + segmentation stages on one scan -> (Segmented, seconds)."""
    from csgfit.stages import Chain, ScanInput
    from csgfit.exchange.validation import check_cloud
    from regpn.threads import thread_limit

    p, n = check_cloud(points, normals)
    steps = tuple(s for s in chain.steps if s[0] in ("preprocess", "segmentation"))
    with thread_limit(threads):
        res = Chain(steps, chain.output).run(ScanInput(p, n), seed=seed)
    return res.output, res.timings["total"]


def pick_segments(seg, *, all_segments: bool, max_other: int, other_min: int = 200) -> list[tuple[int, bool]]:
    """(segment index, fitted by the stage) pairs: the stage's own selection, then (optionally) the others:
    per kind, the ``max_other`` largest segments of at least ``other_min`` points."""
    from csgfit.fit import FitConfig, clusters_to_fit

    stage = set(clusters_to_fit(seg.segments, len(seg.points), FitConfig()))
    out = [(i, True) for i in sorted(stage)]
    if all_segments:
        other = []
        for kind in sorted({s.kind for s in seg.segments}):
            ids = [i for i, s in enumerate(seg.segments)
                   if s.kind == kind and i not in stage and len(s.indices) >= other_min]
            other += sorted(ids, key=lambda i: (-len(seg.segments[i].indices), i))[:max_other]
        out += [(i, False) for i in sorted(other)]
    return out


# ------------------------------------------------------------------------------------------------
# fitting one cluster
# ------------------------------------------------------------------------------------------------
def fit_cluster(P, N, *, model, fit_params: dict, noise: float, seed: int) -> dict:
    from csgfit.fit import FitConfig, fit_primitive, fit_starts, radial_residual
    from csgfit.fit.normalize import normalize_cluster, resample

    cfg = FitConfig(**{k: tuple(v) if isinstance(v, list) else v for k, v in fit_params.items()
                       if k in FitConfig.__dataclass_fields__})
    kinds = list(dict.fromkeys(str(s) for s in cfg.multi_start))
    kw = dict(seed=seed, noise=noise, max_points=cfg.fit_points, max_nfev=cfg.refine_steps,
              exponent_max=cfg.exponent_max, regressor_points=cfg.n_points)
    diag = float(np.linalg.norm(P.max(0) - P.min(0))) or 1.0
    plus = list(dict.fromkeys(kinds + ["rounded_box", "regressor"]))
    calls = {"templates": (kinds, None), "regressor": (kinds, model), "templates+reg": (plus, model),
             "reg_only": (["regressor"], model)}
    row: dict = {"diag": diag, "kinds": kinds}
    for mode in MODES:
        ks, reg = calls[mode]
        t = time.perf_counter()
        try:
            res = fit_primitive(P, N, kinds=ks, regressor=reg, **kw)
        except Exception as exc:  # e.g. a start running off to an infinite scale on a flat face
            row[mode] = {"rmse": None, "error": f"{type(exc).__name__}: {exc}"[:200], "source": None,
                         "seconds": time.perf_counter() - t}
            continue
        row[mode] = {"rmse": res.rmse / diag, "coverage": float(res.stats.coverage), "source": res.source,
                     "seconds": time.perf_counter() - t, "evaluations": int(res.evaluations),
                     "shape": [round(float(v), 4) for v in res.primitive.shape]}
    # starts before refinement: every template start and the regressor's, scored on all points
    starts = fit_starts(P, N, kinds=plus, regressor=model, seed=seed)
    row["starts"] = {}
    for st in starts:
        with np.errstate(over="ignore", divide="ignore", invalid="ignore"):
            r = radial_residual(P, st)
        r = np.where(np.isfinite(r), r, diag)
        row["starts"][st.source] = float(np.sqrt(np.mean(r ** 2))) / diag
    # the regressor's raw output on the cloud _regress feeds it (before rounding / clipping)
    iso = normalize_cluster(P, isotropic=True)
    cloud = resample(iso.points_local, 512, seed)[None].astype(np.float32)
    raw = np.asarray(model.predict(cloud), dtype=np.float64).reshape(-1)[:10]
    row["raw_pred"] = [round(float(v), 4) for v in raw]
    reg_start = [s for s in starts if s.source == "regressor"]
    row["reg_start_shape"] = [round(float(v), 4) for v in reg_start[0].shape] if reg_start else None
    return row


# ------------------------------------------------------------------------------------------------
# summary
# ------------------------------------------------------------------------------------------------
def rel_change(a: float, b: float) -> float:
    return (b - a) / max(a, 1e-12)


def summarize(all_rows: list[dict]) -> dict:
    """Statistics over the clusters every mode could fit (failures counted per mode in ``failed``)."""
    rows = [x for x in all_rows if all(x[m]["rmse"] is not None for m in MODES)]
    failed = {m: sum(x[m]["rmse"] is None for x in all_rows) for m in MODES}
    if not rows:
        return {"n": 0, "failed": failed}
    s: dict = {"n": len(rows), "failed": failed}
    for m in MODES:
        r = np.array([x[m]["rmse"] for x in rows])
        s[m] = {"median_rmse": float(np.median(r)), "mean_rmse": float(np.mean(r)),
                "median_coverage": float(np.median([x[m]["coverage"] for x in rows])),
                "mean_coverage": float(np.mean([x[m]["coverage"] for x in rows])),
                "seconds": float(np.sum([x[m]["seconds"] for x in rows]))}
    s["reg_won"] = {m: float(np.mean([x[m]["source"] == "regressor" for x in rows]))
                    for m in ("regressor", "templates+reg")}
    for m in ("regressor", "templates+reg"):
        ch = np.array([rel_change(x["templates"]["rmse"], x[m]["rmse"]) for x in rows])
        s[f"{m}_vs_templates"] = {"changed_gt1pct": float(np.mean(np.abs(ch) > 0.01)),
                                  "better_gt1pct": float(np.mean(ch < -0.01)),
                                  "worse_gt1pct": float(np.mean(ch > 0.01)),
                                  "median_change": float(np.median(ch))}
    s["overhead"] = {m: s[m]["seconds"] / max(s["templates"]["seconds"], 1e-9) for m in MODES}
    s["template_sources"] = dict(Counter(x["templates"]["source"] for x in rows).most_common())
    # before refinement: the regressor start against the best template start
    pre_reg = [x["starts"].get("regressor") for x in rows]
    pre_tpl = [min(v for k, v in x["starts"].items() if k != "regressor") for x in rows]
    ok = [(a, b) for a, b in zip(pre_reg, pre_tpl) if a is not None]
    if ok:
        a, b = np.array(ok).T
        s["pre_refine"] = {"median_reg_rmse": float(np.median(a)), "median_best_template_rmse": float(np.median(b)),
                           "reg_start_best_share": float(np.mean(a < b))}
    return s


SUMMARY_HEADER = ["group", "n", "failed", "tpl med", "tpl mean", "reg med", "reg mean", "t+r med", "only med", "only mean",
                  "cov tpl", "cov only", "reg won", "t+r won", "chg>1%", "better", "worse", "t+r chg>1%",
                  "pre reg", "pre tpl", "pre reg best", "overhead"]


def summary_line(name: str, s: dict) -> list[str]:
    fails = "/".join(str(s["failed"][m]) for m in MODES)
    if not s.get("n"):
        return [name, "0", fails] + ["-"] * (len(SUMMARY_HEADER) - 3)
    pre = s.get("pre_refine", {})
    rt, tr = s["regressor_vs_templates"], s["templates+reg_vs_templates"]
    return [name, fmt(s["n"]), fails, fmt(s["templates"]["median_rmse"]), fmt(s["templates"]["mean_rmse"]),
            fmt(s["regressor"]["median_rmse"]), fmt(s["regressor"]["mean_rmse"]),
            fmt(s["templates+reg"]["median_rmse"]), fmt(s["reg_only"]["median_rmse"]),
            fmt(s["reg_only"]["mean_rmse"]), fmt(s["templates"]["mean_coverage"], ".3f"),
            fmt(s["reg_only"]["mean_coverage"], ".3f"), fmt(s["reg_won"]["regressor"], ".2f"),
            fmt(s["reg_won"]["templates+reg"], ".2f"), fmt(rt["changed_gt1pct"], ".2f"),
            fmt(rt["better_gt1pct"], ".2f"), fmt(rt["worse_gt1pct"], ".2f"), fmt(tr["changed_gt1pct"], ".2f"),
            fmt(pre.get("median_reg_rmse")), fmt(pre.get("median_best_template_rmse")),
            fmt(pre.get("reg_start_best_share"), ".2f"),
            "/".join(f"{s['overhead'][m]:.2f}" for m in ("regressor", "templates+reg", "reg_only"))]


def mM_distribution(rows: list[dict]) -> dict:
    raw = np.array([r["raw_pred"] for r in rows]) if rows else np.zeros((0, 10))
    pairs = Counter(f"{int(round(a))},{int(round(b))}" for a, b in raw[:, [0, 4]]) if len(raw) else Counter()
    return {"pairs": dict(pairs.most_common()),
            "raw_m_quantiles": np.quantile(raw[:, 0], [0, .25, .5, .75, 1]).round(3).tolist() if len(raw) else None,
            "raw_M_quantiles": np.quantile(raw[:, 4], [0, .25, .5, .75, 1]).round(3).tolist() if len(raw) else None,
            "n_quantiles": np.quantile(raw[:, [1, 2, 3, 5, 6, 7]], [0, .25, .5, .75, 1], axis=0).round(2).tolist()
            if len(raw) else None}


# ------------------------------------------------------------------------------------------------
def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scenes", type=int, default=10, help="synthetic scenes (seeds seed0 .. seed0 + n - 1)")
    ap.add_argument("--seed0", type=int, default=1000)
    ap.add_argument("--scene-variants", default="clean,noisy")
    ap.add_argument("--n-points", type=int, default=20000)
    ap.add_argument("--models", default="all", help="InverseCSG models: 'all', 'none' or a comma list")
    ap.add_argument("--limit", type=int, default=0, help="first N models only (0: all)")
    ap.add_argument("--external-variants", default="clean,noisy", help="scan.ply (clean), scan_noisy.ply (noisy)")
    ap.add_argument("--data", default=str(DATA))
    ap.add_argument("--pipeline", default="default")
    ap.add_argument("--weights", default="default", help="regpn/weights/<NAME>.safetensors via regpn.load_default(NAME)")
    ap.add_argument("--all-segments", action="store_true", help="also fit the segments the stage does not fit")
    ap.add_argument("--max-other", type=int, default=2,
                    help="with --all-segments: most extra segments per kind and cloud (largest first)")
    ap.add_argument("--other-min", type=int, default=200, help="with --all-segments: smallest extra segment")
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--seed", type=int, default=0, help="pipeline seed (segmentation and fit)")
    ap.add_argument("--out-name", default=None, help="result name (default cluster_starts[_<weights>])")
    args = ap.parse_args()
    mark_partial_if_subset(args, ap, "scenes", "scene_variants", "models", "external_variants")
    if args.limit:
        mark_partial(f"--limit {args.limit}")

    import torch

    import regpn
    from regpn.checkpoint import shipped_weights
    from csgfit.api import load_pipeline
    from regpn.threads import thread_limit
    from csgfit.exchange.io import read_cloud
    from csgfit.stages import build_chain

    from regpn.threads import hold_thread_limit
    hold_thread_limit(args.threads, blas=False, openmp=False)  # torch's pool, for the whole run
    cfg = load_pipeline(args.pipeline)
    chain = build_chain(cfg)
    fit_params = dict(cfg.fit.params.to_dict())
    model = regpn.load_default(args.weights)
    model.threads = args.threads
    wpath = shipped_weights(args.weights)
    weights_info = {"name": args.weights, "sha256": hashlib.sha256(wpath.read_bytes()).hexdigest()[:16],
                    "preset": getattr(model.preset, "name", str(model.preset)),
                    **{k: model.meta.get(k) for k in ("model", "data", "epoch", "steps", "preset")}}

    clouds = []  # (source, name, group, points, normals)
    variants = [v for v in args.scene_variants.split(",") if v]
    if args.scenes > 0:
        from csgfit.synthetic.scenes import random_scene, scan_scene

        for i in range(args.scenes):
            sd = args.seed0 + i
            scene = random_scene(sd)
            for v in variants:
                pts, nrm = scan_scene(scene, n_points=args.n_points, seed=sd, **SCENE_VARIANTS[v])
                clouds.append(("scenes", f"{scene.name}/{v}", scene.kind, pts, nrm))
    if args.models != "none":
        data = Path(args.data)
        names = sorted(p.name for p in data.iterdir() if (p / "meta.json").is_file()) if args.models == "all" \
            else [m for m in args.models.split(",") if m]
        if args.limit:
            names = names[:args.limit]
        ext_variants = [v for v in args.external_variants.split(",") if v]
        bad = [v for v in ext_variants if v not in EXT_VARIANTS]
        if bad:
            ap.error(f"unknown external variant(s) {bad}; expected {', '.join(EXT_VARIANTS)}")
        for name in names:
            meta = json.loads((data / name / "meta.json").read_text())
            for v in ext_variants:
                c = read_cloud(data / name / EXT_VARIANTS[v])
                clouds.append(("external", f"{name}/{v}", meta.get("category", "?"), c.points, c.normals))

    t0 = time.perf_counter()
    print(f"{len(clouds)} cloud(s); pipeline {args.pipeline!r} fit kinds {fit_params.get('multi_start')}, "
          f"refine_steps {fit_params.get('refine_steps')}; weights {weights_info}", flush=True)
    rows: list[dict] = []
    seg_seconds = 0.0
    for ci, (source, name, group, pts, nrm) in enumerate(clouds):
        seg_data, secs = segment_cloud(chain, pts, nrm, seed=args.seed, threads=args.threads)
        seg_seconds += secs
        seg = seg_data.segmentation
        picked = pick_segments(seg, all_segments=args.all_segments, max_other=args.max_other,
                               other_min=args.other_min)
        counts = seg.counts()
        for i, staged in picked:
            s = seg.segments[i]
            idx = np.asarray(s.indices)
            with thread_limit(args.threads):
                r = fit_cluster(seg.points[idx], seg.normals[idx], model=model, fit_params=fit_params,
                                noise=seg_data.pre.noise_sigma, seed=args.seed)
            rows.append({"source": source, "cloud": name, "group": group, "segment": i, "kind": s.kind,
                         "stage": staged, "n_points": int(len(idx)), "frac": len(idx) / len(seg.points), **r})
            x = rows[-1]
            f = lambda m: "fail" if x[m]["rmse"] is None else f"{x[m]['rmse']:.4f}"  # noqa: E731
            print(f"  [{ci + 1}/{len(clouds)}] {name:<34} seg {i:>2} {s.kind:<8}{'*' if staged else ' '} "
                  f"{len(idx):>5} pts  tpl {f('templates')} ({x['templates']['source']})  "
                  f"reg {f('regressor')} ({x['regressor']['source']})  "
                  f"t+r {f('templates+reg')}  only {f('reg_only')}  "
                  f"m,M {x['reg_start_shape'][0]:.0f},{x['reg_start_shape'][4]:.0f}", flush=True)
        if not picked:
            print(f"  [{ci + 1}/{len(clouds)}] {name:<34} no cluster to fit (segments {counts})", flush=True)
    total = time.perf_counter() - t0

    groups = {"all": rows, "stage (free/cone fitted by the pipeline)": [r for r in rows if r["stage"]]}
    for src in ("scenes", "external"):
        groups[f"stage, {src}"] = [r for r in rows if r["stage"] and r["source"] == src]
    for k in sorted({r["kind"] for r in rows}):
        groups[f"kind {k}"] = [r for r in rows if r["kind"] == k]
    for g in sorted({r["group"] for r in rows if r["stage"]}):
        groups[f"stage, {g}"] = [r for r in rows if r["stage"] and r["group"] == g]
    summary = {g: summarize(rs) for g, rs in groups.items()}
    dist = {"stage": mM_distribution([r for r in rows if r["stage"]]), "all": mM_distribution(rows)}
    body = [summary_line(g, summary[g]) for g in groups if groups[g]]
    ok_rows = [r for r in rows if all(r[m]["rmse"] is not None for m in MODES)]
    worst = sorted(ok_rows, key=lambda r: -r["templates"]["rmse"])[:12]
    worst_header = ["cloud", "seg", "kind", "stage", "pts", "tpl rmse", "tpl src", "reg rmse", "only rmse", "cov tpl",
                    "reg m,M"]
    worst_body = [[r["cloud"], fmt(r["segment"]), r["kind"], fmt(r["stage"]), fmt(r["n_points"]),
                   fmt(r["templates"]["rmse"]), r["templates"]["source"], fmt(r["regressor"]["rmse"]),
                   fmt(r["reg_only"]["rmse"]), fmt(r["templates"]["coverage"], ".3f"),
                   f"{r['reg_start_shape'][0]:.0f},{r['reg_start_shape'][4]:.0f}"] for r in worst]
    won = [r for r in ok_rows if "regressor" in (r["regressor"]["source"], r["templates+reg"]["source"])]
    won_body = [[r["cloud"], fmt(r["segment"]), r["kind"], fmt(r["stage"]), fmt(r["templates"]["rmse"]),
                 fmt(r["regressor"]["rmse"]), r["regressor"]["source"], fmt(r["templates+reg"]["rmse"]),
                 r["templates+reg"]["source"]] for r in won]
    won_header = ["cloud", "seg", "kind", "stage", "tpl rmse", "reg rmse", "reg src", "t+r rmse", "t+r src"]

    legend = ("rmse = cluster rmse / cluster bbox diagonal (all points, after refinement). tpl = templates only "
              "(regressor=None), reg = regressor in place of the rounded-box fallback (the regpn_refine stage), "
              "t+r = every template + the regressor, only = regressor start alone. 'reg won' / 't+r won' = share "
              "whose winning start is the regressor. chg>1% / better / worse = share where reg's final rmse differs "
              "from tpl's by > 1 % (relative); t+r chg>1% likewise for t+r. pre reg / pre tpl = median rmse of the "
              "regressor start / the best template start BEFORE refinement; pre reg best = share where the "
              "regressor start was the best start before refinement. overhead = fit seconds of reg / t+r / only "
              "over tpl's. failed = fits that raised, per mode (tpl/reg/t+r/only); statistics are over the clusters every mode fitted.")
    print("\nsummary\n" + table(SUMMARY_HEADER, body))
    print("\n" + legend)
    print(f"\nregressor (m, M) pairs on stage clusters: {dist['stage']['pairs']}; raw m quantiles "
          f"{dist['stage']['raw_m_quantiles']}, raw M quantiles {dist['stage']['raw_M_quantiles']}")
    print(f"regressor (m, M) pairs on all clusters: {dist['all']['pairs']}")
    print("\nworst clusters (templates rmse)\n" + table(worst_header, worst_body))
    print(f"\nclusters where the regressor start won: {len(won)}")
    if won_body:
        print(table(won_header, won_body))
    fails = [[r["cloud"], fmt(r["segment"]), r["kind"], fmt(r["stage"]), m, r[m]["error"]]
             for r in rows for m in MODES if r[m]["rmse"] is None]
    if fails:
        print("\nfailed fits\n" + table(["cloud", "seg", "kind", "stage", "mode", "error"], fails))
    print(f"\n{len(rows)} cluster(s) from {len(clouds)} cloud(s); segmentation {seg_seconds:.0f} s; "
          f"{total:.0f} s in all")

    config = {**vars(args), "scene_variants": variants, "n_clouds": len(clouds), "fit_params": fit_params,
              "weights_info": weights_info, "modes": list(MODES), "seconds": total,
              "segmentation_seconds": seg_seconds}
    name = args.out_name or ("cluster_starts" if args.weights == "default" else f"cluster_starts_{args.weights}")
    path = write_result(name, {"config": config, "summary": summary, "mM_distribution": dist, "rows": rows})
    md = ["# Regressor start on real pipeline clusters", "",
          f"Config: `{json.dumps(relative_paths(config), default=str)}`",
          "", "## Summary", "", legend, "", table(SUMMARY_HEADER, body, markdown=True), "",
          "## Regressor (m, M) on the clusters", "",
          f"Stage clusters: pairs {dist['stage']['pairs']}; raw m quantiles (0/25/50/75/100 %) "
          f"{dist['stage']['raw_m_quantiles']}, raw M {dist['stage']['raw_M_quantiles']}.", "",
          f"All clusters: pairs {dist['all']['pairs']}.", "",
          "## Worst clusters (templates rmse)", "", table(worst_header, worst_body, markdown=True), "",
          f"## Clusters where the regressor start won ({len(won)})", ""]
    if won_body:
        md += [table(won_header, won_body, markdown=True), ""]
    if fails:
        md += ["## Failed fits", "", table(["cloud", "seg", "kind", "stage", "mode", "error"], fails, markdown=True), ""]
    md += [f"{len(rows)} cluster(s) from {len(clouds)} cloud(s); {total:.0f} s in all.", ""]
    result_path(name, ".md").write_text("\n".join(md))
    print(f"wrote {path} and {result_path(name, '.md')}")


if __name__ == "__main__":
    main()
