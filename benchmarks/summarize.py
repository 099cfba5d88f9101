"""The README's results table, read from the current result files in benchmarks/results/.

    python benchmarks/summarize.py            # print the table (markdown)
    python benchmarks/summarize.py --write    # replace README.md's block between the results markers with it
    python benchmarks/summarize.py --check    # exit 1 when README.md's block differs from it

One row per headline figure: what is measured, csgfit's figure, the trivial baseline the same result file holds
beside it (the convex hull of the cloud for the fit benchmarks, the mean predictor for the regressor), and a link
to the result file with the commit recorded in it. A result file that is missing is left out of the table (with
a note on stderr); nothing here runs a benchmark.
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
RESULTS = REPO / "benchmarks" / "results"
README = REPO / "README.md"
BEGIN, END = "<!-- results:begin -->", "<!-- results:end -->"
HEADER = ["benchmark", "csgfit", "baseline", "result (commit)"]


def cd(x: float) -> str:
    return f"{x:.4f}"


def f3(x: float) -> str:
    return f"{x:.3f}"


def pct(x: float) -> str:
    return f"{100 * x:.0f} %"


def cfi(s: dict) -> str:
    """CD_norm / F@1% / IoU of one summary entry."""
    return f"{cd(s['cd'])} / {f3(s['fscore'])} / {f3(s['iou'])}"


def ci(s: dict) -> str:
    """CD_norm / IoU of one summary entry."""
    return f"{cd(s['cd'])} / {f3(s['iou'])}"


def _external(d: dict) -> list[list[str]]:
    s = d["summary"]["all"]
    n = s["csgfit_clean"]["n"]
    return [[f"{n} InverseCSG models, clean / noisy scans: mean CD_norm / F@1% / IoU",
             f"{cfi(s['csgfit_clean'])}, {cfi(s['csgfit_noisy'])}", f"convex hull {cfi(s['hull'])}"]]


SCAN_SETTINGS = {"uniform_xyz": "area-uniform, normals removed", "full_clean": "6 views, clean",
                 "full_noisy": "6 views, noisy", "top4_noisy": "4 views from above, noisy"}


def _scans(d: dict) -> list[list[str]]:
    rows = []
    for setting, label in SCAN_SETTINGS.items():
        if setting not in d["summary"]:
            continue
        g = d["summary"][setting]["inversecsg"]
        rows.append([f"{g['csgfit']['n']} InverseCSG models as scanner clouds (xyz only), "
                     f"{label}: CD_norm / F@1% / IoU", cfi(g["csgfit"]),
                     f"filtered convex hull {cfi(g['hull_filtered'])}"])
    free = {k: v["freeform"] for k, v in d["summary"].items() if "freeform" in v and k in ("full_noisy", "top4_noisy")}
    if len(free) == 2:
        a, b = free["full_noisy"], free["top4_noisy"]
        rows.append([f"scanner-like clouds of {a['csgfit']['n']} free-form parts, 6 views noisy / 4 views from above: "
                     "CD_norm / IoU / body's m exact",
                     f"{ci(a['csgfit'])} / {pct(a['m_exact_frac'])}, {ci(b['csgfit'])} / {pct(b['m_exact_frac'])}",
                     f"filtered convex hull {ci(a['hull_filtered'])}, {ci(b['hull_filtered'])}"])
    return rows


def _scenes(d: dict) -> list[list[str]]:
    s = d["summary"]
    variants = [v for v in ("clean", "noisy", "partial") if v in s]
    n = s[variants[0]]["csgfit"]["n"]
    return [[f"{n} seeded synthetic parts with ground-truth trees, {' / '.join(variants)}: CD_norm / IoU",
             ", ".join(ci(s[v]["csgfit"]) for v in variants),
             "convex hull " + ", ".join(ci(s[v]["hull"]) for v in variants)]]


def _supershape_parts(d: dict) -> list[list[str]]:
    s = d["summary"]
    c, n = s["clean/csgfit_regressor"], s["noisy/csgfit_regressor"]

    def fig(x: dict) -> str:
        return f"{ci(x)} / {x['median_prims_ratio']:.2f} / {pct(x['m_exact_frac'])}"

    return [[f"{c['n']} parts with a free-form supershape body, clean / noisy: CD_norm / IoU / median primitives "
             "per true primitive / body's m exact", f"{fig(c)}, {fig(n)}",
             f"convex hull {ci(s['clean/hull'])}, {ci(s['noisy/hull'])}"]]


def _conditions(d: dict) -> list[list[str]]:
    s = d["summary"]
    picks = [(k, label) for k, label in (("mm_6_views", "six views"), ("km_offset", "1 km from the origin"),
                                          ("200k_points", "200,000 points"), ("one_view", "one view")) if k in s]
    n = s[picks[0][0]]["n"]
    return [[f"scan conditions ({n} scene kinds): {' / '.join(label for _, label in picks)}: "
             "CD_norm / IoU / fallbacks to the hull",
             ", ".join(f"{ci(s[k])} / {s[k]['fallback']}" for k, _ in picks), "–"]]


def _cad_export(d: dict) -> list[list[str]]:
    s = d["summary"]
    return [[f"STEP export of the {s['n_models']} InverseCSG fits: read back as one valid solid / valid as a faceted "
             "solid; median volume difference to the mesh; parametric OpenSCAD primitives",
             f"{s['n_step_single_valid_solid']} / {s['n_step_valid_as_mesh']} of {s['n_models']}; "
             f"{s['median_abs_rel_volume_diff']:.1e}; {s['n_scad_parametric']} of {s['n_primitives']}", "–"]]


def _cli_speed(d: dict) -> list[list[str]]:
    s = d["summary"]
    base = s.get("baseline_median_s")
    return [[f"end-to-end `csgfit` run on {s['n']} scanner clouds ({d['config']['setting']}, "
             f"{d['config']['threads']} threads, start-up included): median seconds",
             f"{s['median_s']:.2f} s",
             f"code at {s['baseline_commit'][:7]} in the same run {base:.2f} s" if base else "–"]]


def _table3_shipped(d: dict) -> list[list[str]]:
    r = d["reports"]
    net, mean = r["network"], r["mean predictor"]
    return [[f"shipped `default` regressor on the Table III test split (paper preset, network alone, "
             f"cd on {net['n_geometry']} objects): symmetry accuracy / median cd",
             f"{f3(net['symmetry_acc'])} / {net['cd_median']:.5f}",
             f"mean predictor {f3(mean['symmetry_acc'])} / {mean['cd_median']:.5f}"]]


def _table3(d: dict) -> list[list[str]]:
    r = d["reports"]
    paper = max((m for m in ("pointnet_mo", "pointnet_mt", "regpn") if m in r), key=lambda m: r[m]["symmetry_acc"])
    budget = d["config"].get("budget")
    return [[f"Table III models trained with equal {budget:.0f} s budgets: symmetry accuracy / median cd",
             f"regpn_plus {f3(r['regpn_plus']['symmetry_acc'])} / {r['regpn_plus']['cd_median']:.5f}",
             f"best paper model ({paper}) {f3(r[paper]['symmetry_acc'])} / {r[paper]['cd_median']:.5f}; "
             f"mean predictor {f3(r['mean predictor']['symmetry_acc'])} / {r['mean predictor']['cd_median']:.5f}"]]


def _regressor(d: dict) -> list[list[str]]:
    res = d["results"]
    conds = list(res)
    net = ", ".join(f3(res[c]["network"]["symmetry_acc"]) for c in conds)
    ref = ", ".join(f3(res[c]["refined"]["symmetry_acc"]) for c in conds)
    base = [f3(res[c]["baseline_network"]["symmetry_acc"]) for c in conds if "baseline_network" in res[c]]
    baseline = (f"previous weights ({Path(d['config']['baseline']).stem}), network: {', '.join(base)}"
                if len(base) == len(conds) else "–")
    return [[f"shipped regressor under corruptions ({' / '.join(conds)}; {d['config']['n']} clouds each): "
             "symmetry accuracy, network / refined", f"{net}; refined {ref}", baseline]]


def _regressor_speed(d: dict) -> list[list[str]]:
    s = d["speed"]
    base = s.get("baseline_clouds_per_s")
    return [[f"regressor throughput, {s['threads']} threads: clouds/s, network / refined",
             f"{s['network_clouds_per_s']:,.0f} / {s['refined_clouds_per_s']:,.0f}",
             f"previous weights {base:,.0f} (same rounds)" if base else "–"]]


def _captures(d: dict) -> list[list[str]]:
    s = d["summary"]
    rows = []
    real = s.get("real")
    if real:
        rows.append([f"{real['n']} real depth-camera captures (cans, boxes, a mug, a carton; one view, metres): "
                     "compact and of the right kind / median scan-to-fit distance / median and max seconds",
                     f"{real['compact_right_kind']} of {real['with_expectation']} / "
                     f"{100 * real['scan_to_fit_median']:.2f} % / {real['seconds_median']:.1f}, "
                     f"{real['seconds_max']:.1f} s",
                     f"filtered hull scan-to-fit {100 * real['hull_scan_to_fit_median']:.2f} %"])
    for g, label in (("shapes_1view", "simulated one-view captures of cans, boxes, mugs"),
                     ("models_1view", "simulated one-view captures of InverseCSG models"),
                     ("models_2view", "simulated two-view captures of InverseCSG models")):
        x = s.get(g)
        if x and "fit_cd_mean" in x:
            rows.append([f"{x['n']} {label}: CD_norm / IoU", f"{cd(x['fit_cd_mean'])} / {f3(x['fit_iou_mean'])}",
                         f"filtered hull {cd(x['hull_cd_mean'])} / {f3(x['hull_iou_mean'])}"])
    return rows


def _speed(d: dict) -> list[list[str]]:
    by = {x["setting"]: x for x in d["summary"]}
    labels = {"uniform": "uniform", "six_views": "six views", "from_above": "from above", "captures": "real captures"}
    shown = [k for k in labels if k in by]
    rows = []
    if shown:
        what = " / ".join(f"{labels[k]} ({by[k]['n']})" for k in shown if k != "captures")
        if "captures" in by:
            what += f"{', ' if what else ''}real depth-camera captures ({by['captures']['n']})"
        rows.append([f"`csgfit SCAN -o tree.json` end to end ({d['config']['threads']} threads, start-up included) "
                     f"on InverseCSG models {what}: median / max seconds",
                     ", ".join(f"{by[k]['median_s']:.2f} / {by[k]['max_s']:.1f}" for k in shown),
                     "open3d read + voxel + normals + RANSAC + DBSCAN on the same files, median: " +
                     ", ".join(f"{by[k]['median_reference_s']:.2f}" for k in shown) + " s"])
    big = [k for k in ("200k", "5M") if k in by]
    if big:
        rows.append(["the same on a flange part of " + " / ".join(
                        "200,000" if k == "200k" else "5,000,000" for k in big) + " points: seconds, fit / reference",
                     ", ".join(f"{by[k]['median_s']:.2f} s, {by[k]['median_ratio']:.1f} x" for k in big),
                     "open3d reference " + ", ".join(f"{by[k]['median_reference_s']:.2f} s" for k in big)])
    return rows


def _designs(d: dict) -> list[list[str]]:
    by = {x["setting"]: x for x in d["summary"]}
    labels = {"uniform": "area-uniform + normals", "full_noisy": "six noisy views", "top4_noisy": "from above"}
    shown = [k for k in labels if k in by]
    if not shown:
        return []
    n = by[shown[0]]["n"]
    return [[f"{n} Fusion 360 Gallery parts (scanner clouds at a 100 mm diagonal), "
             + " / ".join(labels[k] for k in shown) + ": CD_norm / IoU",
             ", ".join(f"{cd(by[k]['cd'])} / {f3(by[k]['iou'])}" for k in shown),
             "filtered convex hull " + ", ".join(f"{cd(by[k]['hull_cd'])} / {f3(by[k]['hull_iou'])}" for k in shown)]] + (
        [[f"the same parts: repeated features (counted on their B-rep, checked on cross-sections) found as a pattern or body of that count, "
          + " / ".join(labels[k] for k in shown),
          ", ".join(f"{by[k]['patterns_found']} of {by[k]['patterns_true']}" for k in shown), "-"]]
        if all("patterns_true" in by[k] for k in shown) else [])


def _thin_walls(d: dict) -> list[list[str]]:
    by = {x["setting"]: x for x in d["summary"]}
    labels = {"uniform": "area-uniform + normals", "full_noisy": "six noisy views"}
    shown = [k for k in labels if k in by]
    if not shown:
        return []
    return [[f"{by[shown[0]]['n']} thin-walled parts (1.5-2.5 mm shells, straps, trays, tubes), "
             + " / ".join(labels[k] for k in shown) + ": CD_norm / IoU / wall thickness kept (share of probes within "
             "25 %)", ", ".join(f"{cd(by[k]['cd'])} / {f3(by[k]['iou'])} / {by[k]['wall_kept']:.2f}" for k in shown),
             "filtered convex hull IoU " + ", ".join(f3(by[k]["hull_iou"]) for k in shown)]]


def _cad_scripts(d: dict) -> list[list[str]]:
    s = d["summary"]
    return [[f"build123d scripts (`--py`) of the {s['n']} design fits, run in a fresh interpreter: ran / rebuild the "
             "tree's volume within 1 %; median volume difference", f"{s['ran']} / {s['within_1pct']} of {s['n']}; "
             f"{s['median_abs_rel_volume_diff']:.1e}", "-"]]


# result name -> its rows, in the table's order
ROWS = {"external": _external, "scans": _scans, "scenes": _scenes, "supershape_parts": _supershape_parts,
        "captures": _captures, "designs": _designs, "thin_walls": _thin_walls, "cad_scripts": _cad_scripts, "conditions": _conditions, "cad_export": _cad_export, "speed": _speed,
        "cli_speed": _cli_speed,
        "table3_shipped": _table3_shipped, "table3": _table3, "regressor": _regressor,
        "regressor_speed": _regressor_speed}


def link(name: str, results: Path = RESULTS) -> str:
    """``[name](benchmarks/results/name.md)`` (the .json where the benchmark writes no .md)."""
    target = results / f"{name}.md"
    if not target.is_file():
        target = results / f"{name}.json"
    return f"[{name}]({target.relative_to(REPO).as_posix()})"


def table(results: Path = RESULTS) -> str:
    """The markdown table of the headline figures of the result files in ``results``."""
    lines = ["| " + " | ".join(HEADER) + " |", "|" + "---|" * len(HEADER)]
    for name, rows in ROWS.items():
        path = results / f"{name}.json"
        if not path.is_file():
            print(f"summarize: {path.relative_to(REPO)} missing, its rows left out", file=sys.stderr)
            continue
        doc = json.loads(path.read_text())
        commit = str(doc.get("commit") or "unknown")
        short = commit[:7] + ("+dirty" if commit.endswith("+dirty") else "")
        for row in rows(doc):
            lines.append("| " + " | ".join([*row, f"{link(name, results)} ({short})"]) + " |")
    return "\n".join(lines) + "\n"


def readme_block(text: str) -> str:
    """The text between README's results markers (without them)."""
    try:
        start = text.index(BEGIN) + len(BEGIN)
        end = text.index(END, start)
    except ValueError:
        raise SystemExit(f"summarize: README.md has no {BEGIN} ... {END} block") from None
    return text[start:end]


def replace_block(text: str, block: str) -> str:
    start = text.index(BEGIN) + len(BEGIN)
    end = text.index(END, start)
    return text[:start] + "\n" + block + text[end:]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    mode = ap.add_mutually_exclusive_group()
    mode.add_argument("--write", action="store_true", help="replace README.md's results block")
    mode.add_argument("--check", action="store_true", help="exit 1 when README.md's results block differs")
    args = ap.parse_args(argv)
    block = table()
    if args.write:
        text = README.read_text()
        readme_block(text)
        README.write_text(replace_block(text, block))
        print(f"wrote the results block of {README.relative_to(REPO)}")
    elif args.check:
        if readme_block(README.read_text()) != "\n" + block:
            print("README.md's results block differs from benchmarks/summarize.py (run it with --write)",
                  file=sys.stderr)
            return 1
    else:
        print(block, end="")
    return 0


if __name__ == "__main__":
    sys.exit(main())
