"""Design intent (csgfit.assemble.snap): exact axes, equal radii and grid dimensions, each only when the scan allows it."""
from __future__ import annotations

import json

import numpy as np
import pytest
import trimesh
from scipy.spatial.transform import Rotation

import csgfit
from csgfit.cli import main
from csgfit.csg.serialize import loads_tree_json
from csgfit.csg.tree import CSGTree
from csgfit.csg.primitives import Primitive
from csgfit.synthetic.scenes import make_scene, scan_scene
from csgfit.assemble.snap import SnapConfig, design_grid, snap_tree

SIGMA = 0.02  # mm, the test scans' noise


def _scan(tree, sigma=SIGMA, n=20000, seed=1):
    pts, _ = trimesh.sample.sample_surface(tree.to_trimesh(), n, seed=seed)
    return pts + np.random.default_rng(seed).normal(0.0, sigma, pts.shape)


def _plate(rot=None, size=(60.02, 39.98, 6.021), centre=(0.01, -0.02, 3.012), hole_centre=(10.013, 5.02, 3.0),
           axis=(0.002, -0.001, 1.0), radius=4.9987):
    return CSGTree.difference(Primitive.box(centre, size, rot),
                              Primitive.cylinder(hole_centre, axis, radius, 12.03))


TRUE = _plate(None, (60, 40, 6), (0, 0, 3), (10, 5, 3), (0, 0, 1), 5.0)
TILT = Rotation.from_rotvec([0.003, -0.002, 0.001]).as_matrix()  # 0.21 degrees


def _snap(tree, points, **config):
    return snap_tree(tree, points, noise_sigma=SIGMA, spacing=0.3, config=SnapConfig(**{"grid": 0.05, **config}))


def test_small_perturbations_snap_back_exactly():
    res = _snap(_plate(TILT), _scan(TRUE))
    box, hole = res.tree.primitives()
    assert np.array_equal(box.matrix, np.eye(3)) and np.array_equal(hole.matrix, np.eye(3))  # parallel, exactly
    assert box.scale.tolist() == [30.0, 20.0, 3.0] and box.translation.tolist() == [0.0, 0.0, 3.0]
    assert hole.scale[:2].tolist() == [5.0, 5.0] and hole.translation[:2].tolist() == [10.0, 5.0]
    assert res.n_accepted == len(res.snaps) and all(s.cost < res.max_cost for s in res.snaps)


def test_perturbation_beyond_the_angle_is_not_snapped():
    axis = (np.sin(np.radians(3)), 0.0, np.cos(np.radians(3)))  # a hole drilled at 3 degrees on purpose
    truth = _plate(None, (60, 40, 6), (0, 0, 3), (10, 5, 3), axis, 5.0)
    res = _snap(_plate(TILT, axis=axis), _scan(truth), angle_deg=2.0)
    box, hole = res.tree.primitives()
    assert np.array_equal(box.matrix, np.eye(3))
    assert abs(np.degrees(np.arccos(hole.matrix[2, 2])) - 3.0) < 0.1  # still tilted
    assert not any("axis" in s.what for s in res.snaps if s.primitive == 1)
    assert hole.scale[0] == 5.0  # its radius still snaps


def test_a_snap_costing_more_than_the_noise_is_refused():
    truth = _plate(None, (60.4, 40, 6), (0, 0, 3), (10, 5, 3), (0, 0, 1), 5.0)
    res = _snap(truth, _scan(truth), grid=1.0)  # 60.4 -> 60 moves two faces by 0.2 mm = 10 sigma
    refused = [s for s in res.snaps if not s.accepted]
    assert [(s.primitive, s.what.split(" ")[:3], s.why) for s in refused] == [
        (0, ["edge", "x", "60.40"], "cost"), (0, ["face", "at", "x"], "cost")]  # the face would move 0.2 too
    assert min(s.cost for s in refused) > res.max_cost == 0.5 * res.sigma and abs(res.sigma - SIGMA) < 0.003
    assert res.tree.primitives()[0].scale[0] == 30.2 and res.tree.primitives()[0].scale[1] == 20.0


def test_report_lists_every_snap():
    res = _snap(_plate(TILT), _scan(TRUE))
    report = res.report()
    assert report["accepted"] == len(report["snaps"]) == len(res.snaps) and report["rejected"] == 0
    whats = [(s["primitive"], s["what"]) for s in report["snaps"]]
    assert (1, "diameter 9.9974 -> 10.0000") in whats
    assert (0, "edge z 6.0210 -> 6.0000") in whats and any(w.startswith("axes onto the scan's axes") for _, w in whats)
    assert json.loads(json.dumps(report)) == report


def test_equal_radii_and_coaxial_cylinders():
    rng = np.random.default_rng(0)
    holes = [Primitive.cylinder((x, 0, 3), (0, 0, 1), 3.0, 8) for x in (-20, 0, 20)]
    truth = CSGTree.difference(Primitive.box((0, 0, 3), (60, 20, 6)), Primitive.cylinder((0, 0, 3), (0, 0, 1), 6.0, 8),
                               *holes)
    noisy = truth.map_primitives(lambda p: p if p.kind == "box" else Primitive.cylinder(
        p.translation + [*rng.normal(0, 0.01, 2), 0], (0, 0, 1), p.scale[0] + rng.normal(0, 0.01), 8.02))
    res = _snap(noisy, _scan(truth), grid=1e-4)  # a fine grid: equal and coaxial without rounding
    _, big, *small = res.tree.primitives()
    assert len({p.scale[0] for p in small}) == 1 and abs(small[0].scale[0] - 3.0) < 0.01
    assert np.array_equal(big.translation[:2], small[1].translation[:2])  # coaxial
    assert any("equal to primitives" in s.what for s in res.snaps)


def test_unknown_kinds_are_left_alone():
    cone = Primitive.cone((0, 0, 8), (0.001, 0, 1), 4.0, 2.0, 4.0)
    tree = CSGTree.union(_plate(TILT), cone)
    res = _snap(tree, _scan(CSGTree.union(TRUE, cone)))
    assert res.tree.primitives()[-1] == cone and all(s.primitive != 2 for s in res.snaps)


def test_design_grid_and_grid_scenes():
    tree = design_grid(_plate(TILT), 0.5)
    box, hole = tree.primitives()
    assert hole.scale[0] == 5.0 and np.allclose(2 * box.scale, [60, 40, 6], atol=0.5)
    scene = make_scene("plate_holes", 3, grid=0.5)
    for p in scene.tree.primitives():
        assert all(abs(v * 4 - round(v * 4)) < 1e-9 for v in (*p.scale, *p.translation)), p
    assert make_scene("plate_holes", 3).tree == make_scene("plate_holes", 3, grid=0.0).tree


# ------------------------------------------------------------------------------------------------ pipeline


@pytest.fixture(scope="module")
def scan():
    scene = make_scene("plate_holes", 3, grid=0.5)
    pts, nrm = scan_scene(scene, 4000, seed=0, noise=0.0005)
    return np.c_[pts, nrm]


@pytest.fixture(scope="module")
def fits(scan):
    return {snap: csgfit.fit_primitives(scan, seed=0, threads=1, **{"assemble.snap": snap}) for snap in (True, False)}


def test_fit_reports_snaps_in_metrics_and_tree_json(fits):
    on, off = fits[True], fits[False]
    di = on.metrics["design_intent"]
    assert on.metrics["snaps"] == di["accepted"] > 0 and di["cd_before"] == pytest.approx(off.metrics["cd"])
    assert on.metrics["cd"] <= off.metrics["cd"] * 1.01 and on.metrics["valid"]
    doc = loads_tree_json(on.to_json())  # schema-valid
    written = doc.metrics["design_intent"]["snaps"]  # costs with the metrics' 9 significant digits
    assert [{**s, "cost": pytest.approx(s["cost"], rel=1e-8)} for s in written] == di["snaps"]
    radii = sorted({p.scale[0] for p in on.primitives if p.kind == "cylinder"})
    assert all(abs(2 * r / di["grid"] - round(2 * r / di["grid"])) < 1e-6 for r in radii), radii  # on the grid
    assert di["grid"] <= 0.5 * di["sigma"] and all(abs(r - 4.5) < 0.02 for r in radii)  # the drawn 9 mm hole
    assert off.metrics["snaps"] == 0 and off.metrics["design_intent"] is None


def test_same_seed_gives_the_same_tree_json(scan, fits):
    again = csgfit.fit_primitives(scan, seed=0, threads=2)
    assert again.to_json() == fits[True].to_json()


def test_cli_no_snap_gives_the_unsnapped_tree(tmp_path, scan, fits):
    np.save(tmp_path / "scan.npy", scan)
    out = tmp_path / "tree.json"
    assert main([str(tmp_path / "scan.npy"), "-o", str(out), "-q", "--threads", "1", "--no-snap"]) == 0
    tree = loads_tree_json(out.read_text()).tree
    assert tree == fits[False].tree and tree != fits[True].tree


def test_cylinders_parallel_to_an_oblique_cylinder_share_its_frame():
    """Two holes along one oblique axis (no box or scan axis near it): the second snaps onto the first's axis
    (the first one's axis had no frame to lend: the snap failed with a TypeError on the spot model)."""
    axis = np.array([1.0, 0.35, 0.2]) / np.linalg.norm([1.0, 0.35, 0.2])
    tilt = Rotation.from_rotvec([0.0, 0.004, 0.0]).apply(axis)
    body = Primitive.sphere((0, 0, 0), 30.0)
    truth = CSGTree.difference(body, Primitive.cylinder((0, 0, 0), axis, 5.0, 80),
                               Primitive.cylinder((0, 12, 0), axis, 3.0, 80))
    noisy = CSGTree.difference(body, Primitive.cylinder((0, 0, 0), axis, 5.0, 80),
                               Primitive.cylinder((0, 12, 0), tilt, 3.0, 80))
    res = _snap(noisy, _scan(truth))
    _, first, second = res.tree.primitives()
    assert abs(float(first.matrix[:, 2] @ second.matrix[:, 2])) == pytest.approx(1.0, abs=1e-12)


def test_a_nearly_round_section_becomes_a_circle_and_a_gear_stays_a_gear():
    """A dome scanned round but fitted with a 1 % ripple of m = 7 snaps to an exact circle (the scan says round);
    a 13-tooth gear (ripple ~25 %) is never offered."""
    dome = Primitive(np.array([4, 2, 2, 2, 4, 3.0, 3.0, 3.0, 1, 1]), [0, 0, 0], None, [20.0, 20.0, 12.0],
                     "supershape", "body")
    pts = _scan(CSGTree.leaf(dome))
    rippled = Primitive(np.array([7, 10.0, 2.2, 2.2, 4, 3.0, 3.0, 3.0, 1, 1]), [0, 0, 0], None, [19.93, 19.93, 12.0],
                        "supershape", "body")  # r1 varies by 0.7 % around a mean of 1.0035
    res = snap_tree(CSGTree.leaf(rippled), pts, noise_sigma=SIGMA, spacing=0.3, config=SnapConfig(grid=0.05))
    snapped = res.tree.primitives()[0]
    assert snapped.shape[:4].tolist() == [4, 2, 2, 2] and any("section round" in s.what and s.accepted
                                                             for s in res.snaps)
    assert abs(snapped.scale[0] - 20.0) < 0.3
    gear = Primitive(np.array([13, 15.6, 8.7, 8.7, 4, 100, 100, 100, 1, 1]), [0, 0, 0], None, [28.0, 28.0, 5.0],
                     "supershape", "body")
    res = snap_tree(CSGTree.leaf(gear), _scan(CSGTree.leaf(gear)), noise_sigma=SIGMA, spacing=0.3,
                    config=SnapConfig(grid=0.05))
    assert not any("section round" in s.what for s in res.snaps)


def test_a_large_tree_failing_its_snap_check_goes_back_at_once(monkeypatch):
    """More than MAX_UNDO_TRIALS snapped primitives and a failed check: one evaluation, every snap undone (the
    one-by-one trials cost a whole evaluation each: 32 s on the scanned cow)."""
    import csgfit.assemble.build as build_mod
    from csgfit.assemble.build import BuildResult
    from csgfit.assemble.snap import MAX_UNDO_TRIALS, snap_build

    rng = np.random.default_rng(0)
    boxes = [Primitive.box((12.0 * i + 0.013, 0.011, 3.009), (10.02, 9.98, 6.013), TILT) for i in range(10)]
    tree = CSGTree.union(*boxes)
    truth = CSGTree.union(*[Primitive.box((12.0 * i, 0.0, 3.0), (10, 10, 6)) for i in range(10)])
    points = _scan(truth) + rng.normal(0, 1e-6, (20000, 3))
    calls = []

    def failing_cd(mesh, pts, n, seed):  # every snapped tree "fails": 10 % above the unsnapped one's CD
        calls.append(1)
        return 1.1 * 0.01 * float(np.linalg.norm(np.ptp(pts, axis=0)))

    monkeypatch.setattr(build_mod, "chamfer_to_scan", failing_cd)
    build = BuildResult(tree=tree, mesh=tree.to_trimesh(), metrics={"cd_scan": 0.01})
    out = snap_build(build, points, noise_sigma=SIGMA, spacing=0.3, config=SnapConfig(grid=0.05),
                     mesh_resolution=(64, 32))
    assert len({s["primitive"] for s in out.metrics["design_intent"]["snaps"]}) > MAX_UNDO_TRIALS
    assert out.metrics["snaps"] == 0 and out.tree is not None and out.metrics["cd_scan"] == 0.01
    assert len(calls) == 1  # the snapped tree once; none for ten one-by-one trials
