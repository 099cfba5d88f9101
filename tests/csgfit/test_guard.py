"""Never a wild result: solids past the scan are dropped, a tree worse than the hull falls back with a warning."""
from __future__ import annotations

import warnings
from dataclasses import replace

import numpy as np
import pytest
import trimesh

from csgfit import stages
from csgfit.api import fit_primitives
from csgfit.assemble.guard import WORSE_THAN_HULL_FLOOR, FitCheck, check_fit, verdict
from csgfit.csg.tree import CSGTree
from csgfit.exceptions import FitWarning
from csgfit.csg.primitives import Primitive
from csgfit.synthetic.scenes import make_scene, scan_scene


def _reach(mesh, points) -> float:
    """How far the mesh's bounding box reaches past the points' bounding box, over their diagonal."""
    lo, hi = points.min(0), points.max(0)
    b = mesh.bounds
    return float(np.max(np.r_[b[1] - hi, lo - b[0]]) / np.linalg.norm(hi - lo))


def test_check_fit_tells_a_box_from_a_wild_cylinder():
    box = trimesh.creation.box((4.0, 2.0, 1.0))
    pts = trimesh.sample.sample_surface(box, 5000, seed=0)[0]
    good = check_fit(pts, box)
    assert good.scan_to_fit < 1e-6 and good.fit_cd < 0.01 and not good.worse_than_hull
    # the scan's top and bottom lie on its caps: scan -> surface alone would miss it; surface -> scan does not
    wild = trimesh.creation.cylinder(radius=40.0, height=1.0)
    bad = check_fit(pts, wild)
    assert bad.fit_cd > 1.0 and bad.worse_than_hull
    assert check_fit(pts, trimesh.Trimesh()).scan_to_fit == float("inf")
    assert verdict(good, 1.0, False) == "good" and verdict(bad, 0.1, False) == "poor"
    assert verdict(good, 1.0, "convex_hull") == "fallback" and WORSE_THAN_HULL_FLOOR == 0.01
    assert good.reach < 1e-3 and not good.wild and bad.reach > 5 and bad.wild
    # a solid reaching past the scan is wild even where it explains the scan well (a ball over a box's top)
    far = trimesh.util.concatenate([box, trimesh.creation.icosphere(radius=0.5).apply_translation((0, 0, 2.0))])
    stray = check_fit(pts, far)
    assert stray.reach > 0.25 and stray.wild


@pytest.mark.slow
@pytest.mark.parametrize("kind", ["box", "l_bracket"])
def test_stray_points_far_away_never_yield_a_primitive_beyond_the_margin(kind):
    pts, nrm = scan_scene(make_scene(kind, 0), 8000, seed=0)
    lo, hi = pts.min(0), pts.max(0)
    d = float(np.linalg.norm(hi - lo))
    stray = np.random.default_rng(1).uniform(lo - d, hi + d, (40, 3))  # 0.5 %, up to a diagonal away
    fit = fit_primitives(np.r_[pts, stray], seed=0, threads=1)
    assert _reach(fit.to_mesh(), pts) <= 0.03  # measured 0.0004 (box), 0.0013 (l_bracket)
    assert fit.metrics["verdict"] == "good" and not fit.metrics["fallback"]


def _wild_assembly(monkeypatch, pts):
    """Make the default assembly return a ball three diagonals wide (what a fit gone wild looks like)."""
    lo, hi = pts.min(0), pts.max(0)
    wild_tree = CSGTree.leaf(Primitive.sphere(0.5 * (lo + hi), 3.0 * float(np.linalg.norm(hi - lo))))
    greedy = stages.STAGES["assemble"]["greedy_labelled"]

    def wild(data, settings, *, seed, output):
        out = greedy.run(data, settings, seed=seed, output=output)
        from dataclasses import replace

        return replace(out, build=replace(out.build, tree=wild_tree, mesh=wild_tree.to_trimesh()))

    monkeypatch.setitem(stages.STAGES["assemble"], "greedy_labelled", stages.Stage(wild, greedy.settings))


@pytest.mark.slow
def test_a_tree_worse_than_the_hull_falls_back_with_a_warning(monkeypatch):
    pts, nrm = scan_scene(make_scene("l_bracket", 0), 4000, seed=0)
    _wild_assembly(monkeypatch, pts)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        fit = fit_primitives(np.c_[pts, nrm], seed=0, threads=1)
    msgs = [str(w.message) for w in caught if issubclass(w.category, FitWarning)]
    assert len(msgs) == 1 and "convex hull" in msgs[0] and "\n" not in msgs[0]
    m = fit.metrics
    assert m["fallback"] == "convex_hull" and m["verdict"] == "fallback" and m["valid"]
    assert m["cd"] <= 1.05 * m["cd_hull"]  # the hull (as <= 32 half-spaces) came back
    assert _reach(fit.to_mesh(), pts) <= 0.01


@pytest.mark.slow
@pytest.mark.parametrize("strict", [False, True])
def test_cli_shows_the_verdict_and_strict_makes_a_fallback_exit_9(monkeypatch, tmp_path, capsys, strict):
    from csgfit.cli import main
    from csgfit.exchange.io import write_cloud

    pts, nrm = scan_scene(make_scene("l_bracket", 0), 4000, seed=0)
    scan = tmp_path / "scan.ply"
    write_cloud(scan, pts, nrm)
    _wild_assembly(monkeypatch, pts)
    code = main([str(scan), "-o", str(tmp_path / "tree.json"), "--threads", "1"] + (["--strict"] if strict else []))
    out, err = capsys.readouterr()
    warnings_ = [ln for ln in err.splitlines() if ln.startswith("warning:")]
    assert len(warnings_) == 1 and "convex hull" in warnings_[0]
    assert "fallback" in out and "yes" not in out  # the summary's verdict column, no "valid yes"
    assert (tmp_path / "tree.json").is_file()  # the fallback is written either way
    if strict:
        assert code == 9 and err.strip().splitlines()[-1].startswith("error: the result is a fallback")
    else:
        assert code == 0 and "error" not in err


def test_extra_material_is_the_surface_to_scan_half():
    """A solid twice the scan's size: its surface -> scan half is large while every scan point lies on it."""
    import trimesh

    from csgfit.assemble.guard import MAX_EXTRA_FRAC, check_fit

    box = trimesh.creation.box([10.0, 10.0, 10.0])
    pts, _ = trimesh.sample.sample_surface(box, 20000, seed=0)
    same = check_fit(pts, box, seed=0)  # the sampling floor: measured 0.005 at this density (0.011 at 4,000)
    bigger = trimesh.creation.box([10.0, 10.0, 30.0])  # two faces on the scan, the rest far from it
    more = check_fit(pts[pts[:, 2] > 4.99], bigger.apply_translation([0, 0, -10.0]), seed=0)
    assert same.extra < 0.01 < MAX_EXTRA_FRAC < more.extra
    assert more.extra == pytest.approx(2 * more.fit_cd - more.scan_to_fit)


def test_a_correct_solid_of_a_part_seen_from_above_is_not_worse_than_the_hull():
    # 4 views from above miss the underside: the true solid's closed, rounded bottom counts as material where
    # nothing was scanned, and the hull's flat cap under the lowest points is nearer to the scan. Measured on the
    # benchmark's rounded block: 1.07 x the hull, above the 0.01 floor (benchmarks/scans.py, 08c3997).
    from csgfit.assemble.guard import WORSE_THAN_HULL_RATIO
    from csgfit.synthetic.scanner import SCANNER_PRESETS, virtual_scan

    part = trimesh.creation.icosphere(subdivisions=3, radius=1.0)
    part.apply_scale((30.0, 20.0, 12.0))  # an ellipsoid: convex, rounded underside
    cfg = replace(SCANNER_PRESETS["top4_noisy"], random_pose=False, stray_frac=0.0)
    pts = virtual_scan(part, cfg, seed=0).points
    check = check_fit(pts, part)
    assert check.fit_cd > check.hull_cd  # the unseen underside: the correct solid is "worse" than the hull ...
    assert check.fit_cd < WORSE_THAN_HULL_RATIO * check.hull_cd and not check.worse_than_hull  # ... not wild
    assert check.scan_to_fit < 0.002 and not check.wild
    assert FitCheck(0.0106, 0.0099, 0.0004, 0.03).worse_than_hull is False  # the benchmark's rounded block
    assert FitCheck(0.0154, 0.0021, 0.005, 0.05).worse_than_hull  # the cone's 15-primitive tree


def _box_view(views: int, seed: int = 3):
    """A 60 x 40 x 30 mm box through the virtual scanner (no noise), with the box's exact outward normals."""
    from csgfit.synthetic.scanner import ScannerConfig, virtual_scan

    box = trimesh.creation.box((60.0, 40.0, 30.0))
    scan = virtual_scan(box, ScannerConfig(views=views, flip=False, points=6000, random_pose=False), seed=seed)
    lo, hi = scan.mesh.bounds
    q = (scan.points - 0.5 * (lo + hi)) / (0.5 * (hi - lo))  # the face a point lies on: its largest |q|
    axis = np.argmax(np.abs(q), axis=1)
    normals = np.zeros_like(q)
    normals[np.arange(len(q)), axis] = np.sign(q[np.arange(len(q)), axis])
    return scan, normals


def test_facing_seen_needs_support_and_ignores_scattered_normals():
    from csgfit.assemble.build import facing_seen

    z = np.tile([0.0, 0.0, 1.0], (2000, 1))
    scattered = np.random.default_rng(0).normal(size=(10, 3))  # stray points' normals: 0.5 %, all directions
    seen = np.r_[z, scattered / np.linalg.norm(scattered, axis=1, keepdims=True)]
    tilt = np.radians([0.0, 20.0, 40.0, 90.0, 180.0])
    probe = np.c_[np.sin(tilt), np.zeros(5), np.cos(tilt)]
    assert facing_seen(probe, seen).tolist() == [True, True, False, False, False]  # within 30 degrees of +z only
    assert facing_seen(probe, seen[:5]).all()  # too few normals to tell: every direction counts


def test_a_closed_box_scanned_in_one_view_is_not_worse_than_the_hull_but_partial():
    """One view sees some faces: the true box's others count as material where nothing was scanned unless
    the check knows which directions the scan saw (the normals); the verdict then says the fit is partial."""
    scan, normals = _box_view(1)
    blind = check_fit(scan.points, scan.mesh)
    assert blind.worse_than_hull  # without normals the correct solid loses to the hull's thin shell
    check = check_fit(scan.points, scan.mesh, normals=normals)
    assert not check.wild and check.fit_cd < 0.004  # measured 0.0020 (hull 0.0020); without normals 0.089 (hull 0.038)
    assert 0.1 < check.seen < 0.5  # measured 0.28: the share of the box's area on the faces this view saw
    assert verdict(check, 1.0, False) == "partial"
    full_scan, full_normals = _box_view(6)
    full = check_fit(full_scan.points, full_scan.mesh, normals=full_normals)
    assert full.seen > 0.99 and verdict(full, 1.0, False) == "good"
    assert full.fit_cd == pytest.approx(check_fit(full_scan.points, full_scan.mesh).fit_cd, rel=0.05)


def _shrunk_at_seed_zero(monkeypatch, factor: float = 0.97):
    """Make the default assembly return its tree shrunk by ``factor`` about its box's centre for seed 0 (a draw
    that went wrong: worse than the hull) and the real tree for every other seed."""
    greedy = stages.STAGES["assemble"]["greedy_labelled"]

    def shrunk(data, settings, *, seed, output):
        out = greedy.run(data, settings, seed=seed, output=output)
        if seed != 0:
            return out
        c = out.build.mesh.bounds.mean(0)
        tree = out.build.tree.map_primitives(
            lambda p: replace(p, translation=c + factor * (p.translation - c), scale=p.scale * factor))
        return replace(out, build=replace(out.build, tree=tree, mesh=tree.to_trimesh()))

    monkeypatch.setitem(stages.STAGES["assemble"], "greedy_labelled", stages.Stage(shrunk, greedy.settings))


def test_retry_seeds_are_stable_distinct_and_32_bit():
    from csgfit.api import retry_seed

    seeds = [retry_seed(0, i) for i in range(1, 4)] + [retry_seed(1, i) for i in range(1, 4)]
    assert len(set(seeds)) == 6 and all(0 <= s < 2 ** 32 for s in seeds)
    assert seeds[:3] == [retry_seed(0, i) for i in range(1, 4)]


@pytest.mark.slow
def test_a_fallback_is_tried_with_other_seeds_and_a_fitted_tree_kept(monkeypatch):
    pts, nrm = scan_scene(make_scene("box", 0), 3000, seed=0)
    _shrunk_at_seed_zero(monkeypatch)
    cloud = np.c_[pts, nrm]
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        fit = fit_primitives(cloud, seed=0, threads=1)
    assert not [w for w in caught if issubclass(w.category, FitWarning)]  # the kept try needed no stand-in
    m = fit.metrics
    tries = m["attempts"]
    assert tries[0]["seed"] == 0 and tries[0]["verdict"] == "fallback"
    assert len(tries) == 2  # the retries stop at the first good one
    kept = [t for t in tries if t.get("kept")]
    assert kept == [tries[1]] and kept[0]["verdict"] == "good" and not m["fallback"] and m["verdict"] == "good"
    assert kept[0]["cd_seen"] == m["cd_seen"]
    assert fit.timings["assemble"] > 0 and fit.to_json() == fit_primitives(cloud, seed=0, threads=1).to_json()
    # without retries the same scan falls back to the hull, with its one warning
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        once = fit_primitives(cloud, seed=0, threads=1, **{"output.poor_retries": 0})
    assert [str(w.message) for w in caught if issubclass(w.category, FitWarning)][0].endswith("convex hull instead")
    assert once.metrics["fallback"] == "convex_hull" and "attempts" not in once.metrics


@pytest.mark.slow
def test_a_poor_fit_keeps_the_try_nearest_the_scan(monkeypatch):
    import csgfit.assemble.guard as guard

    pts, nrm = scan_scene(make_scene("l_bracket", 0), 3000, seed=0)
    monkeypatch.setattr(guard, "GOOD_COVERAGE", 1.01)  # every fit is "poor": the retry path on real fits
    fit = fit_primitives(np.c_[pts, nrm], seed=0, threads=1)
    tries = fit.metrics["attempts"]
    assert len(tries) == 4 and all(t["verdict"] == "poor" for t in tries)
    # a retry that segments as an earlier one reuses that try's fitted shapes
    assert all(t["fits_of"] in [f["seed"] for f in tries[:i]] for i, t in enumerate(tries) if "fits_of" in t)
    kept = [t for t in tries if t.get("kept")]
    assert len(kept) == 1 and kept[0]["cd_seen"] == min(t["cd_seen"] for t in tries) == fit.metrics["cd_seen"]
    good = fit_primitives(np.c_[pts, nrm], seed=0, threads=1, **{"output.poor_retries": 0})
    assert "attempts" not in good.metrics and fit.metrics["cd_seen"] <= good.metrics["cd_seen"]



def _plate_from_above(width, depth, thick, bore_r):
    """A plate with a through bore scanned from four views above (no stray points, no pose), its true outward
    normals at the scan points, the part and the scan-frame transform of its model."""
    import open3d as o3d

    from csgfit.geometry import raycasting_scene
    from csgfit.synthetic.scanner import SCANNER_PRESETS, virtual_scan

    plate = trimesh.creation.box((width, depth, thick))
    bore = trimesh.creation.cylinder(radius=bore_r, height=4.0 * thick, sections=96)
    part = trimesh.boolean.difference([plate, bore], engine="manifold")
    scan = virtual_scan(part, replace(SCANNER_PRESETS["top4_noisy"], random_pose=False, stray_frac=0.0), seed=0)
    near = raycasting_scene(scan.mesh).compute_closest_points(o3d.core.Tensor(scan.points.astype(np.float32)))
    normals = scan.mesh.face_normals[near["primitive_ids"].numpy()]
    return scan.points, normals, scan.mesh, scan.pose @ np.diag([scan.scale] * 3 + [1.0]), (plate, bore)


@pytest.mark.parametrize("size", ["wide_bore", "narrow_bore"])
def test_material_where_the_scan_saw_none_is_not_good(size):
    # four views from above see a plate's top and its bore's walls. A solid that fills the bore, or carries the
    # walls far below the scanned edge, explains every scan point about as well as the right one; its seen-facing
    # surface away from the scan gives it away
    from csgfit.assemble.guard import GOOD_EXTRA

    w, d, t, r = (60.0, 60.0, 10.0, 20.0) if size == "wide_bore" else (80.0, 60.0, 12.0, 14.0)
    pts, nrm, part, to_scan, (plate, bore) = _plate_from_above(w, d, t, r)
    deep = trimesh.boolean.difference([trimesh.creation.box((w, d, 3 * t)).apply_translation((0, 0, -t)),
                                       bore.copy().apply_scale((1.0, 1.0, 3.0))], engine="manifold")
    right = check_fit(pts, part, normals=nrm)
    filled = check_fit(pts, plate.copy().apply_transform(to_scan), normals=nrm)
    walls = check_fit(pts, deep.apply_transform(to_scan), normals=nrm)
    # the right solid: good, or partial where less than 70 % of its surface faces a seen direction (the underside)
    assert right.open_extra < 0.5 * GOOD_EXTRA and right.unsupported < 0.005 and verdict(right, 1.0, False) != "poor"
    assert walls.open_extra > 3 * GOOD_EXTRA and walls.unsupported > 0.3 and verdict(walls, 1.0, False) == "poor"
    assert filled.scan_to_fit < 0.01 and not filled.wild  # the filled bore: nothing else gives it away
    if size == "wide_bore":  # measured: extra 0.018, 19 % of the seen-facing surface unsupported
        assert filled.open_extra > 1.2 * GOOD_EXTRA and verdict(filled, 1.0, False) == "poor"
    else:  # the mean stays under the bound (measured 0.006); the unsupported share (7 %) shows it
        assert filled.open_extra < GOOD_EXTRA and filled.unsupported > 0.04
    assert right.extra_limit == GOOD_EXTRA
    # a sparse scan's own sampling floor raises the bound: twice the spacing
    sparse = check_fit(pts, deep, normals=nrm, spacing=0.1 * float(np.linalg.norm(np.ptp(pts, 0))))
    assert sparse.extra_limit == pytest.approx(0.2) and verdict(sparse, 1.0, False) != "poor"


def test_an_unseen_bore_wall_is_no_extra_material():
    # a deep narrow bore whose wall the scanner did not see (occlusion): the wall faces a seen direction, so the
    # plain surface -> scan mean counts it (measured 0.024, twice the bound); its outward normals look at the
    # opposite wall, so the verdict's exposed mean leaves it out (0.004) and the right solid stays good
    from csgfit.assemble.guard import GOOD_EXTRA

    pts, nrm, part, to_scan, _ = _plate_from_above(40.0, 40.0, 30.0, 8.0)
    local = (pts - to_scan[:3, 3]) @ np.linalg.inv(to_scan[:3, :3]).T
    seen = np.hypot(local[:, 0], local[:, 1]) > 8.5  # no point on the bore's wall
    check = check_fit(pts[seen], part, normals=nrm[seen])
    assert check.extra > 1.5 * GOOD_EXTRA and check.open_extra < 0.5 * GOOD_EXTRA and check.unsupported < 0.01
    assert verdict(check, 1.0, False) != "poor"


def test_poor_reasons_name_each_missed_bound():
    from csgfit.assemble.guard import poor_reasons
    from csgfit.report.html import _verdict

    good = {"verdict": "good", "coverage": 0.99, "scan_to_fit": 0.001, "surface_to_scan": 0.004,
            "surface_to_scan_limit": 0.012}
    assert poor_reasons(good) == [] and poor_reasons({}) == []
    filled = {**good, "verdict": "poor", "surface_to_scan": 0.018}
    (why,) = poor_reasons(filled)
    assert "1.8 %" in why and "1.2 %" in why and "material where the scan saw none" in why
    both = poor_reasons({**filled, "coverage": 0.9, "scan_to_fit": 0.008})
    assert len(both) == 3 and both[0].startswith("coverage 0.900") and "0.8 %" in both[1]
    assert "material where the scan saw none" in _verdict(filled, [])  # the report's verdict box says why


def test_cli_summary_says_why_a_fit_is_poor(capsys):
    from types import SimpleNamespace

    from csgfit.cli import _summary

    m = {"verdict": "poor", "n_prims": 3, "cd_seen": 0.01, "seen": 0.9, "coverage": 0.99, "scan_to_fit": 0.001,
         "surface_to_scan": 0.018, "surface_to_scan_limit": 0.012}
    _summary(SimpleNamespace(metrics=m, timings={}), 1.0, False)
    out = " ".join(capsys.readouterr().out.split())  # rich wraps long lines at the terminal's width
    assert "poor: the fitted surface" in out and "material where the scan saw none" in out
