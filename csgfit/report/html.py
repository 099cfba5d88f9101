"""A fit as one self-contained HTML page: what was fitted, how far to trust it, the pictures, the tree, the metrics.

:func:`write_report` (``CSGFit.to_report``, ``csgfit fit ... --report part.html``) writes one ``.html`` file that
needs nothing else: the picture of :func:`csgfit.report.render.render_fit` is an embedded base64 PNG, the style is
inline, there is no JavaScript, and every text is escaped. The page shows the input (file, points, units,
csgfit version, pipeline, seed), the verdict with the warnings, the fitted solid above the scan coloured by its
deviation, the CSG tree as an indented table (one row per node in pre-order: dimensions in the scan's units,
pose, fit statistics), the metrics and the stages.

The same input, pipeline and seed give a byte-identical page: no timestamps, PNGs without a software version.
Stage timings are wall-clock seconds that differ on every run, so their values are included only on request
(``timings=True``, ``--report-timings``).
"""
from __future__ import annotations

import base64
import html
import json
import math
import os
from pathlib import Path
from typing import Any, Iterable

import numpy as np

from .._atomic import atomic_write_text
from ..exceptions import OutputError
from .describe import describe
from ..csg.primitives import exact_kind
from ..exchange.export import format_length, format_lengths, length_decimals, rotation_text

__all__ = ["REPORT_EXTENSIONS", "write_report", "report_html", "dimensions"]

#: File extensions of a report.
REPORT_EXTENSIONS: tuple[str, ...] = (".html", ".htm")
#: Kinds whose local z axis is an axis of symmetry, shown in the pose.
_AXIAL = ("cylinder", "cone", "torus")
_METRIC_NOTES = {
    "cd": "symmetric mean distance between the solid and the scan / scan diagonal",
    "coverage": "fraction of scan points near the fitted surface",
    "n_prims": "primitives in the tree",
    "valid": "non-empty watertight manifold solid",
    "fallback": "false, or the stand-in returned instead of a fitted tree",
    "label_error": "weighted fraction of inside/outside samples the tree gets wrong",
    "n_candidates": "candidate primitives the assembly chose from",
    "n_holes": "round gaps in faces given the hole wall the scanner did not see",
    "n_bore_joins": "bores joined through a stretch the scanner could not see into",
    "scan_to_fit": "mean scan-to-surface distance / scan diagonal",
    "cd_seen": "cd over the surface that faces a direction the scan saw (what the guard compares)",
    "cd_hull": "the convex hull's cd_seen",
    "seen": "share of the fitted surface facing a direction the scan saw",
    "surface_to_scan": "mean distance to the scan / scan diagonal of that surface where it looks out into the open "
                       "(material where the scan saw none)",
    "surface_to_scan_limit": "the largest surface_to_scan of a good fit",
    "surface_unsupported": "share of that surface more than 1 % of the diagonal from every scan point",
    "reach": "how far the solid reaches past the scan's bounding box / scan diagonal",
    "retried": "the first assembly was rejected and the tree assembled again",
    "attempts": "a poor first fit's tries with other seeds: seed, cd_seen, verdict (fits_of: segmented as that "
                "seed's try, whose fitted shapes were assembled anew); the returned one is kept",
    "time_budget": "present when the fit's time budget ran out: its seconds and what was cut short",
    "verdict": "good, partial, poor or fallback",
    "completion": "a one-sided capture completed as one primitive: its kind, the share of points it explains, "
                  "its tolerance, what it assumes of the unseen side, the verdict of the tree it replaced",
    "notes": "what a stage went on without, and why",
    "snaps": "design-intent snaps kept",
    "patterns": "features repeated in a linear, grid or circular pattern, each one pattern node of the tree: kind, "
                "slot count, the slots filled, those completed where the scan saw nothing",
    "design_intent": "every design-intent snap with its cost (- when snapping is off)",
}
_STYLE = """body{font-family:sans-serif;margin:2em;color:#222;max-width:80em}
h1{font-size:1.5em}h2{font-size:1.2em;margin-top:1.6em}
table{border-collapse:collapse;font-size:.9em}td,th{border:1px solid #ccc;padding:.2em .6em;text-align:left;
vertical-align:top;overflow-wrap:anywhere}th{background:#f2f2f2}
td.num{text-align:right;font-variant-numeric:tabular-nums}
.verdict{font-size:1.3em;padding:.6em 1em;border-radius:.3em;margin:1em 0}
.good{background:#dff3df;border:2px solid #2ca02c}.poor{background:#fff4d6;border:2px solid #e0a800}
.fallback{background:#fde0e0;border:2px solid #d62728}.partial{background:#def0fb;border:2px solid #1f77b4}.why{font-size:.75em;display:block;margin-top:.3em}
.warnings{background:#fff4d6;border-left:.4em solid #e0a800;padding:.5em 1em .5em 2em}
img{max-width:100%;border:1px solid #ddd}code{font-size:.95em}.op{font-weight:bold}"""


def write_report(fit, path: str | os.PathLike, *, units: str | None = None, warnings: Iterable[str] = (),
                 timings: bool = False) -> Path:
    """Write the report of ``fit`` (a :class:`csgfit.api.CSGFit`) to ``path`` (.html) atomically; returns the
    path. See :func:`report_html` for the keywords.

    Raises
    ------
    OutputError
        Not an .html / .htm name, missing or unwritable folder.
    """
    ext = Path(path).suffix.lower()
    if ext not in REPORT_EXTENSIONS:
        raise OutputError(f"unsupported report extension {ext or '(none)'!r} for {os.fspath(path)!r}; "
                          f"expected one of {', '.join(REPORT_EXTENSIONS)}")
    return atomic_write_text(path, report_html(fit, units=units, warnings=warnings, timings=timings))


def report_html(fit, *, units: str | None = None, warnings: Iterable[str] = (), timings: bool = False) -> str:
    """The report page as text.

    units : the scan's unit ("mm"), shown with the lengths; None: unknown (lengths in the scan's units).
    warnings : messages to show beside the verdict (the CLI passes the run's FitWarnings).
    timings : include the seconds per stage (they differ between runs: the page is then not reproducible).
    """
    from ..csg.serialize import csgfit_version

    name = fit.input.file or "(array)"
    parts = [f"<!DOCTYPE html>\n<html lang=\"en\">\n<head>\n<meta charset=\"utf-8\">\n"
             f"<title>csgfit report: {_e(name)}</title>\n<style>\n{_STYLE}\n</style>\n</head>\n<body>\n"
             f"<h1>csgfit report: {_e(name)}</h1>"]
    size = "-" if fit.input.bbox is None else format_lengths(np.subtract(*fit.input.bbox[::-1]), 3, " x ")
    facts = [("input", name), ("points", str(fit.input.n_points)), ("units", units or "unknown (the scan's own)"),
             ("bounding box", size), ("csgfit", csgfit_version()),
             ("pipeline", str(getattr(fit.pipeline, "name", fit.pipeline))), ("seed", str(fit.seed))]
    parts.append(_table([], [[_e(k), _e(v)] for k, v in facts], head=False))
    parts.append(_verdict(fit.metrics, list(warnings)))
    parts.append("<h2>Fit and scan</h2>")
    if fit.details is not None:
        from .render import render_fit_png

        png = render_fit_png(fit.scan_points, fit.to_mesh(), title=name, units=units or "")
        parts.append(f"<p>Top: the fitted solid, shaded. Bottom: the scan coloured by its signed distance to the "
                     f"fit (red outside, blue inside).</p>\n<img alt=\"fitted solid and scan deviation\" "
                     f"src=\"data:image/png;base64,{base64.b64encode(png).decode('ascii')}\">")
    else:
        parts.append("<p>No picture: the fit carries no scan points.</p>")
    parts.append(f"<h2>CSG tree</h2>\n<p><code>{_e(fit.tree.expression())}</code></p>")
    parts.append(_tree_table(fit.tree, units))
    parts.append(_design_intent(fit.metrics.get("design_intent"), units))
    parts.append("<h2>Metrics</h2>")
    parts.append(_table(["metric", "value", "meaning"], [[f"<code>{_e(k)}</code>", _e(_num(v) if k != "design_intent"
                                                          or v is None else "see Design intent"),
                                                          _e(_METRIC_NOTES.get(k, ""))]
                                                         for k, v in fit.metrics.items()], numeric=(1,)))
    parts.append("<h2>Stages</h2>")
    if timings:
        parts.append(_table(["stage", "seconds"], [[_e(k), f"{float(v):.2f}"] for k, v in fit.timings.items()],
                            numeric=(1,)))
    else:
        parts.append(f"<p>{_e(', '.join(k for k in fit.timings if k != 'total'))}. Their timings are left out "
                     f"so that the same input and seed give the same page (<code>to_report(path, timings=True)"
                     f"</code>, <code>--report-timings</code>).</p>")
    parts.append("</body>\n</html>\n")
    return "\n".join(parts)


def dimensions(prim, decimals: int = 3) -> str:
    """A primitive's size in the scan's units, by the solid it is (:func:`_solid`): box edge lengths, cylinder
    diameter and height, sphere diameter, cone bottom / top diameter and height, torus major / minor radius;
    any other shape its half-extents and its parameters (the 10 of a free-form supershape)."""
    s = np.asarray(prim.scale, dtype=np.float64)
    kind = _solid(prim)
    if kind == "box":
        return "edges " + format_lengths(2.0 * s, decimals, " x ")
    if kind == "cylinder":
        d = f"⌀ {format_length(2 * s[0], decimals)}" if s[0] == s[1] else f"⌀ {format_lengths(2 * s[:2], decimals, ' x ')}"
        return f"{d}, height {format_length(2 * s[2], decimals)}"
    if kind == "sphere":
        return f"⌀ {format_length(2 * s[0], decimals)}" if s[0] == s[1] == s[2] else "⌀ " + format_lengths(2 * s, decimals, " x ")
    if kind == "cone":
        d = prim.dimensions()
        return (f"⌀ bottom {format_length(2 * d['radius_bottom'], decimals)}, top {format_length(2 * d['radius_top'], decimals)}, "
                f"height {format_length(d['height'], decimals)}")
    if kind == "torus":
        d = prim.dimensions()
        return f"major radius {format_length(d['major_radius'], decimals)}, minor radius {format_length(d['minor_radius'], decimals)}"
    p = [f"{float(v):.3g}" for v in prim.shape]
    params = (f"m {p[0]}, n {'/'.join(p[1:4])}, M {p[4]}, N {'/'.join(p[5:8])}, a {p[8]}, b {p[9]}"
              if len(p) == 10 else "params " + ", ".join(p))
    return f"half-extents {format_lengths(s, decimals, ' x ')}; {params}"


# ---------------------------------------------------------------------------------------------
# helpers


def _solid(prim) -> str | None:
    """The exact solid a primitive is (:func:`csgfit.csg.primitives.exact_kind`): box, cylinder, sphere, cone, torus
    or None (a free or rounded shape)."""
    if prim.kind in ("cone", "torus"):  # one shape parameter, no supershape
        return prim.kind
    return exact_kind(prim) if len(prim.shape) == 10 else None


def _verdict(metrics: dict, warnings: list[str]) -> str:
    from ..assemble.completion import completion_reasons
    from ..assemble.guard import GOOD_COVERAGE, GOOD_SCAN_DISTANCE, poor_reasons

    fallback = metrics.get("fallback")
    verdict = metrics.get("verdict") or ("fallback" if fallback else "poor")
    cov, dist = metrics.get("coverage"), metrics.get("scan_to_fit")
    cov_s = "not measured" if cov is None else f"{cov:.3f}"
    dist_s = "not measured" if dist is None else f"{100 * dist:.3g} %"
    limits = f"coverage {cov_s} (good from {GOOD_COVERAGE}), mean scan-to-fit distance {dist_s} of the diagonal " \
             f"(good up to {100 * GOOD_SCAN_DISTANCE:g} %)"
    why = f"the result is a stand-in ({fallback}), not a fitted tree; {limits}" if verdict == "fallback" else limits
    done = metrics.get("completion")
    reasons = [] if verdict != "poor" else (completion_reasons(done, dist) if done else poor_reasons(metrics))
    if reasons:
        why = "; ".join(reasons)
    if done and verdict == "partial":
        why = (f"a one-sided capture completed as one {done.get('kind')}, which explains "
               f"{100 * done.get('explained', 0.0):.0f} % of the points; assumed: "
               f"{'; '.join(done.get('assumptions') or ()) or 'nothing'}")
    elif verdict == "partial":
        why = (f"only {metrics.get('seen', 0.0):.0%} of the fitted surface faces a direction the scan saw: the rest "
               f"was closed without data (check which side is solid); {limits}")
    notes = list(warnings)
    if done and verdict != "partial":
        notes.append(f"a one-sided capture completed as one {done.get('kind')}; assumed: "
                     f"{'; '.join(done.get('assumptions') or ()) or 'nothing'}")
    if metrics.get("retried") and not fallback:
        notes.append("the first assembly was rejected; this tree was assembled again without the free clusters' "
                     "supershapes")
    tries = metrics.get("attempts") or []
    if tries:
        kept = next((t for t in tries if t.get("kept")), tries[0])
        notes.append(f"the first fit was {tries[0].get('verdict')}; {len(tries)} seed(s) were tried and seed "
                     f"{kept.get('seed')} kept, the nearest to the scan")
    if metrics.get("valid") is False:
        notes.append("the result is not a valid solid (non-empty, watertight, manifold)")
    cls = verdict if verdict in ("good", "partial", "poor", "fallback") else "poor"
    out = (f"<div class=\"verdict {cls}\"><strong>verdict: {_e(verdict)}</strong>"
           f"<span class=\"why\">{_e(why)}</span></div>")
    if notes:
        out += "\n<ul class=\"warnings\">" + "".join(f"<li>warning: {_e(n)}</li>" for n in notes) + "</ul>"
    return out


def _tree_table(tree, units: str | None) -> str:
    decimals = length_decimals(tree.primitives())
    rows: list[list[str]] = []

    def visit(node: int, depth: int) -> None:
        pad = f"padding-left:{0.6 + 1.5 * depth:g}em"
        attrs = tree.graph.nodes[node]
        if not tree.is_leaf(node):
            kids = tree.children(node)
            what = f"the first minus the other {len(kids) - 1}" if tree.op(node) == "difference" else \
                f"{len(kids)} operands"
            pattern = tree.pattern(node)
            op = tree.op(node) if pattern is None else "pattern"
            if pattern is not None:  # one feature repeated (csgfit.assemble.patterns)
                what = f"{pattern['description']}: {len(kids)} copies of one feature"
            rows.append([f"<span class=\"op\" style=\"{pad}\">{_e(op)}</span>", _e(what), "", "", "", "", ""])
            for child in kids:
                visit(child, depth + 1)
            return
        prim, stats = attrs["primitive"], attrs.get("fit")
        kind = _solid(prim) or prim.kind
        label = kind if kind == prim.kind else f"{kind} ({prim.kind})"
        label += f" {prim.name!r}" if prim.name else ""
        pose = f"centre ({format_lengths(prim.translation, decimals, ', ')})"
        if kind in _AXIAL:
            pose += f", axis ({format_lengths(prim.matrix[:, 2], 3, ', ')})"
        elif kind != "sphere":
            pose += rotation_text(prim.rotation)
        fit = ["-"] * 3 if stats is None else [str(stats.points), _num(stats.rmse), _num(stats.coverage)]
        rows.append([f"<span style=\"{pad}\">{_e(label)}</span>", _e(describe(prim, units or "")),
                     _e(dimensions(prim, decimals)), _e(pose), *map(_e, fit)])

    visit(tree.root, 0)
    unit = units or "scan units"
    return _table(["node", "what it is", f"dimensions ({unit})", "pose", "points", f"rmse ({unit})", "coverage"],
                  rows, numeric=(4, 5, 6), cls="tree")


def _design_intent(report: dict | None, units: str | None) -> str:
    """The design-intent section: the grid, the noise and every snap, kept or refused, with its cost."""
    if not report:
        return "<h2>Design intent</h2>\n<p>Snapping was off (<code>--no-snap</code>).</p>"
    if not all(k in report for k in ("accepted", "rejected", "grid", "sigma", "max_cost", "angle_deg", "snaps")):
        return f"<h2>Design intent</h2>\n<p><code>{_e(_num(report))}</code></p>"
    unit = f" {units}" if units else ""
    head = (f"<h2>Design intent</h2>\n<p>{report['accepted']} snap(s) kept, {report['rejected']} refused; grid "
            f"{_num(report['grid'])}{_e(unit)}, noise σ {_num(report['sigma'])}{_e(unit)}, a snap may cost at most "
            f"{_num(report['max_cost'])}{_e(unit)} (RMS distance of its primitive's points), axes within "
            f"{_num(report['angle_deg'])}°.</p>")
    rows = [[_e(s["primitive"]), _e(s["type"]), _e(s["what"]), _e(_num(s["cost"])),
             "kept" if s["accepted"] else _e(f"refused: {s['why']}" if s.get("why") else "refused")]
            for s in report["snaps"]]
    return head + "\n" + _table(["primitive", "kind", "snap", f"cost ({units or 'scan units'})", ""], rows,
                                 numeric=(0, 3))


def _table(header: list[str], rows: list[list[str]], *, head: bool = True, numeric: tuple[int, ...] = (),
           cls: str = "") -> str:
    """A table of already escaped cells; ``numeric``: the right-aligned columns; without ``head`` the first
    column is the header cells."""
    out = [f"<table class=\"{cls}\">" if cls else "<table>"]
    if head:
        out.append("<tr>" + "".join(f"<th>{_e(h)}</th>" for h in header) + "</tr>")
    for row in rows:
        cells = [f"<td class=\"num\">{c}</td>" if i in numeric else f"<td>{c}</td>" for i, c in enumerate(row)]
        if not head:
            cells[0] = f"<th>{row[0]}</th>"
        out.append("<tr>" + "".join(cells) + "</tr>")
    return "\n".join(out + ["</table>"])


def _num(v: Any) -> str:
    if v is None:
        return "-"
    if isinstance(v, (bool, np.bool_)):
        return "true" if v else "false"
    if isinstance(v, (int, np.integer)):
        return str(int(v))
    if isinstance(v, (float, np.floating)):
        return "nan" if math.isnan(v) else f"{float(v):.4g}"
    if isinstance(v, (dict, list, tuple)):
        return json.dumps(v, sort_keys=True, default=str)
    return str(v)


def _e(text: Any) -> str:
    return html.escape(str(text))
