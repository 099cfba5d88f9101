"""The HTML report (csgfit.report.html): page content, determinism, the embedded picture, the CLI's --report."""
from __future__ import annotations

import base64
import io
import re
from html.parser import HTMLParser
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

import csgfit
from csgfit.api import CSGFit
from csgfit.cli import main
from csgfit.csg import CSGTree, mesh_of
from csgfit.csg.serialize import InputSummary
from csgfit.csg.tree import FitStats
from csgfit.exceptions import OutputError
from csgfit.csg.primitives import Primitive
from csgfit.report.render import render_fit, render_fit_png
from csgfit.report.html import dimensions, report_html

EXAMPLES = Path(__file__).resolve().parents[2] / "examples"


class _Page(HTMLParser):
    """Tags, table rows (cells' text) per table and image sources of a page."""

    def __init__(self, text: str):
        super().__init__()
        self.tags: list[str] = []
        self.tables: list[list[list[str]]] = []
        self.images: list[str] = []
        self.classes: list[str] = []
        self._cell: list[str] | None = None
        self.feed(text)
        self.close()

    def handle_starttag(self, tag, attrs):
        a = dict(attrs)
        self.tags.append(tag)
        self.classes += (a.get("class") or "").split()
        if tag == "table":
            self.tables.append([])
        elif tag == "tr":
            self.tables[-1].append([])
        elif tag in ("td", "th"):
            self._cell = []
        elif tag == "img":
            self.images.append(a["src"])

    def handle_endtag(self, tag):
        if tag in ("td", "th"):
            self.tables[-1][-1].append("".join(self._cell))
            self._cell = None

    def handle_data(self, data):
        if self._cell is not None:
            self._cell.append(data)


def _lines(text):
    return [ln for ln in text.splitlines() if ln.strip()]


@pytest.fixture(scope="module")
def scan_file(tmp_path_factory):
    """The demo flange at a fifth of its points: the same six-cylinder tree in well under a second."""
    from csgfit.exchange.io import read_cloud, write_cloud

    c = read_cloud(EXAMPLES / "flange.ply")
    path = tmp_path_factory.mktemp("scan") / "flange_small.ply"
    write_cloud(path, c.points[::5], c.normals[::5])
    return path


@pytest.fixture(scope="module")
def fit(scan_file):
    return csgfit.fit_primitives(str(scan_file), seed=0, threads=1)


@pytest.fixture(scope="module")
def page(fit, tmp_path_factory):
    path = fit.to_report(tmp_path_factory.mktemp("report") / "flange.html")
    return path.read_text(encoding="utf-8")


def test_page_parses_and_shows_the_fit(fit, page):
    p = _Page(page)
    assert p.tags[0] == "html" and "script" not in p.tags and "link" not in p.tags
    assert not re.search(r"(src|href)=\"(?!data:)", page)  # nothing outside the file
    facts = dict(p.tables[0])
    assert facts["input"] == "flange_small.ply" and facts["points"] == str(fit.input.n_points) == "4000"
    assert facts["csgfit"] == csgfit.__version__ and facts["pipeline"] == "default" and facts["seed"] == "0"
    assert fit.metrics["verdict"] == "good" and "good" in p.classes and "verdict: good" in page
    tree_rows = p.tables[1][1:]
    assert len(tree_rows) == len(fit.tree.graph) == 7  # one row per node: difference + six cylinders
    assert tree_rows[0][0] == "difference"
    assert [r[0] for r in tree_rows[1:]] == ["cylinder"] * 6
    assert tree_rows[1][1].startswith("cylinder, diameter 64.8")  # what it is (csgfit.report.describe)
    assert tree_rows[1][2].startswith("⌀ 64.8") and "height 9.6" in tree_rows[1][2]
    assert "axis (0.000, 0.000, 1.000)" in tree_rows[1][3]
    assert [int(r[4]) for r in tree_rows[1:]] == [s.points for s in fit.tree.fit_stats()]
    assert "Design intent" in page and f"{fit.metrics['snaps']} snap(s) kept" in page
    metric_rows = p.tables[-1][1:]
    assert [r[0] for r in metric_rows] == list(fit.metrics)
    assert "preprocess, segmentation, fit, assemble" in page and "seconds" not in page


def test_embedded_picture_is_render_fit(fit, page, tmp_path):
    from PIL import Image

    (src,) = _Page(page).images
    assert src.startswith("data:image/png;base64,")
    png = base64.b64decode(src.split(",", 1)[1], validate=True)
    img = Image.open(io.BytesIO(png))
    assert img.format == "PNG" and img.size == (1200, 840)
    # one drawing for the file and the page: --png of the same fit has the same bytes
    file = render_fit(fit.details.segmentation.points, fit.to_mesh(), tmp_path / "fit.png",
                      title="flange_small.ply")
    assert file.read_bytes() == png
    assert b"Software" not in png and b"atplotlib" not in png


def test_same_input_and_seed_give_the_same_page(scan_file, fit, page, tmp_path):
    again = csgfit.fit_primitives(str(scan_file), seed=0, threads=1)
    path = again.to_report(tmp_path / "again.html")
    assert path.read_text(encoding="utf-8") == page
    with pytest.raises(OutputError, match="report extension"):
        fit.to_report(tmp_path / "r.txt")
    with pytest.raises(OutputError):
        fit.to_report(tmp_path / "missing" / "r.html")
    assert sorted(q.name for q in tmp_path.iterdir()) == ["again.html"]


def test_nested_tree_fallback_warnings_and_escaping():
    box = Primitive.box([0, 0, 0], [4, 3, 1], name="<b>&plate")
    hole = Primitive.cylinder([1, 0, 0], [0, 0, 1], 0.5, 2)
    ball = Primitive.sphere([0, 0, 2], 0.75)
    free = Primitive([2.0, 1.5, 2.5, 3.5, 6.0, 1.0, 1.0, 1.0, 1.0, 1.0], scale=[1, 2, 3])
    tree = CSGTree.union(CSGTree.difference(box, hole), ball, free)
    tree = tree.with_fit([FitStats(10, 0.01, 0.5), None, FitStats(3, float("nan"), 1.0), None])
    metrics = {"cd": 0.02, "coverage": None, "n_prims": 4, "valid": False, "fallback": "convex_hull",
               "verdict": "fallback", "retried": True, "design_intent": {"grid": 0.5, "kept": [1, 2]}}
    fit = CSGFit(tree, metrics=metrics, timings={"preprocess": 0.1, "total": 0.2}, pipeline=None, seed=3,
                 input=InputSummary(file="a<b>.ply", n_points=12))
    text = report_html(fit, units="mm", warnings=["worse than <the> hull"])
    p = _Page(text)
    assert "<b>" not in text and "&lt;b&gt;&amp;plate" in text and "a&lt;b&gt;.ply" in text
    assert "fallback" in p.classes and "warnings" in p.classes
    assert "warning: worse than <the> hull" in text.replace("&lt;", "<").replace("&gt;", ">")
    assert "not a valid solid" in text and "this tree was assembled again" not in text  # a fallback
    rows = p.tables[1]
    assert rows[0][2] == "dimensions (mm)" and rows[3][1] == "box 4.00 x 3.00 x 1.00 mm"
    assert [r[0] for r in rows[1:]] == ["union", "difference", "box '<b>&plate'", "cylinder", "sphere", "supershape"]
    depth = [float(m) for m in re.findall(r"padding-left:([0-9.]+)em", text)]
    assert depth == sorted(depth[:3]) + depth[3:] and depth[0] < depth[1] < depth[2] == depth[3] > depth[4]
    assert rows[3][2] == "edges 4.00 x 3.00 x 1.00" and rows[4][2] == "⌀ 1.00, height 2.00"
    assert rows[5][2] == "⌀ 1.50" and rows[5][5] == "nan"
    assert rows[6][2].startswith("half-extents 1.00 x 2.00 x 3.00; m 2, n 1.5/2.5/3.5, M 6")
    assert rows[4][4:] == ["-", "-", "-"]
    assert "seconds" not in text and "<img" not in text  # no scan points: no picture
    assert p.tables[-1][-1][:2] == ["design_intent", "see Design intent"]
    assert '{"grid": 0.5, "kept": [1, 2]}' in text.replace("&quot;", '"')  # an incomplete report shown as it is
    stages = _Page(report_html(fit, timings=True)).tables[-1]
    assert stages == [["stage", "seconds"], ["preprocess", "0.10"], ["total", "0.20"]]


def test_dimensions_of_other_kinds():
    rounded = Primitive.from_template("rounded_box", scale=[1, 2, 3])
    assert dimensions(rounded, 1).startswith("half-extents 1.0 x 2.0 x 3.0; m 4, n 8/8/8")
    cone = Primitive.cone([0, 0, 0], [0, 0, 1], 1.0, 2.0, 6.0)  # stored wide end first
    assert dimensions(cone, 1) == "⌀ bottom 4.0, top 2.0, height 6.0"
    torus = Primitive.torus([0, 0, 0], [1, 0, 0], 5.0, 1.0)
    assert dimensions(torus, 2) == "major radius 5.00, minor radius 1.00"
    tree = CSGTree.difference(torus, cone)
    rows = _Page(report_html(CSGFit(tree, metrics={}, timings={}, pipeline=None, seed=0,
                                    input=InputSummary()))).tables[1]
    assert [r[0] for r in rows[1:]] == ["difference", "torus", "cone"]
    assert "axis (1.000, 0.000, 0.000)" in rows[2][3] and "axis (0.000, 0.000, -1.000)" in rows[3][3]
    assert rows[2][1].startswith("torus, major radius 5.00") and rows[3][1].startswith("cone, diameters 4.00")
    # a kind without a formatter: its half-extents and parameters
    other = SimpleNamespace(kind="wedge", shape=np.array([0.5, 2.0]), scale=np.array([2.0, 2.0, 3.0]))
    assert dimensions(other, 1) == "half-extents 2.0 x 2.0 x 3.0; params 0.5, 2"


def test_render_fit_png_is_reproducible():
    solid = mesh_of(CSGTree.leaf(Primitive.box([0, 0, 0], [2, 1, 1])), n_theta=32, n_phi=16)
    pts = np.random.default_rng(0).uniform(-1, 1, (300, 3)) * [1.0, 0.5, 0.5]
    a = render_fit_png(pts, solid, views=1, units="mm")
    assert a == render_fit_png(pts, solid, views=1, units="mm") and a[:8] == b"\x89PNG\r\n\x1a\n"


# ------------------------------------------------------------------------------------------------ CLI
def test_cli_writes_the_report_with_the_other_outputs(tmp_path, scan_file, capsys):
    tree, report = tmp_path / "tree.json", tmp_path / "part.html"
    assert main([str(scan_file), "-o", str(tree), "--report", str(report), "-q", "--threads", "1"]) == 0
    assert sorted(q.name for q in tmp_path.iterdir()) == ["part.html", "tree.json"]
    p = _Page(report.read_text(encoding="utf-8"))
    assert dict(p.tables[0])["input"] == "flange_small.ply" and len(p.images) == 1
    assert capsys.readouterr().err == ""


def test_cli_a_failed_report_leaves_no_output(tmp_path, scan_file, capsys, monkeypatch):
    import csgfit.report.html

    def broken(*args, **kwargs):
        raise RuntimeError("broken page")

    monkeypatch.setattr(csgfit.report.html, "report_html", broken)
    code = main([str(scan_file), "-o", str(tmp_path / "tree.json"), "--report", str(tmp_path / "r.html"), "-q"])
    err = capsys.readouterr().err
    assert code == 1 and len(_lines(err)) == 1 and "broken page" in err
    assert list(tmp_path.iterdir()) == []  # all outputs or none, no temporary left


def test_cli_bad_input_writes_no_report(tmp_path, capsys):
    bad = tmp_path / "bad.ply"
    bad.write_text("ply\nformat ascii 1.0\nelement vertex 3\nend_header\n1 2\n")
    for scan, code in ((tmp_path / "missing.ply", 2), (bad, 2)):
        assert main([str(scan), "-o", str(tmp_path / "t.json"), "--report", str(tmp_path / "r.html")]) == code
        err = capsys.readouterr().err
        assert len(_lines(err)) == 1 and err.startswith("error:")
    assert sorted(q.name for q in tmp_path.iterdir()) == ["bad.ply"]


def test_cli_unwritable_report_fails_before_the_fit(tmp_path, scan_file, capsys, monkeypatch):
    import csgfit.api

    def no_fit(*args, **kwargs):
        raise AssertionError("the fit ran")

    monkeypatch.setattr(csgfit.api, "fit_primitives", no_fit)
    out = str(tmp_path / "t.json")
    for report, code in ((tmp_path / "nodir" / "r.html", 5), (tmp_path, 5), (tmp_path / "r.txt", 5),
                         (tmp_path / "t.json", 5)):
        assert main([str(scan_file), "-o", out, "--report", str(report)]) == code
        err = capsys.readouterr().err
        assert len(_lines(err)) == 1 and err.startswith("error:") and "the fit ran" not in err
    assert main([str(scan_file), "-o", out, "--report-timings"]) == 4  # needs --report
    assert "--report-timings needs --report" in capsys.readouterr().err
    assert list(tmp_path.iterdir()) == []
