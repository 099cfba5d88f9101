"""The free-form body hypothesis: extrusion frame, symmetry count, and a hex nut that comes out as one prism."""
from __future__ import annotations

import numpy as np
import pytest

from csgfit import fit_primitives
from csgfit.fit.body import (body_indices, extrusion_frame, fit_body, orthogonal_planes_only, section_centre,
                             symmetry_count, without_bosses)
from regpn.polygon import polygon_params
from csgfit.geometry import sample_surface
from csgfit.csg.primitives import Primitive
from csgfit.synthetic.scenes import make_scene, scan_scene

POSE = np.array([[0.36, 0.48, -0.8], [-0.8, 0.6, 0.0], [0.48, 0.64, 0.6]])  # a rotation


def _body_points(shape, scale, n=3000):
    prim = Primitive(np.asarray(shape, float), [5.0, -2.0, 1.0], POSE, scale, "supershape")
    pts, nrm, _ = sample_surface(prim.to_trimesh(), n, 0)
    return prim, pts, nrm


@pytest.mark.parametrize("m", [3, 5, 6, 8, 12])
def test_polygon_prisms_give_their_axis_and_side_count(m):
    prim, pts, nrm = _body_points(polygon_params(m), [20.0, 20.0, 6.0])
    frame, share = extrusion_frame(pts, nrm)
    assert abs(float(frame[:, 2] @ prim.matrix[:, 2])) > 0.999 and share > 0.9
    assert symmetry_count(pts, nrm, frame)[0] == m


def test_star_and_gear_counts_and_a_round_body_has_none():
    for shape, m in (([5, 2.5, 7, 7, 4, 100, 100, 100, 1, 1], 5), ([16, 20, 8, 8, 4, 100, 100, 100, 1, 1], 16)):
        _, pts, nrm = _body_points(shape, [20.0, 20.0, 5.0])
        assert symmetry_count(pts, nrm, extrusion_frame(pts, nrm)[0])[0] == m
    _, pts, nrm = _body_points([4, 2, 2, 2, 4, 100, 100, 100, 1, 1], [20.0, 20.0, 5.0])  # a cylinder
    assert symmetry_count(pts, nrm, extrusion_frame(pts, nrm)[0])[0] == 0


@pytest.mark.parametrize("m", [30, 40, 64])
def test_many_tooth_bodies_give_their_tooth_count(m):
    """A 30- / 40- / 64-tooth gear: the harmonic reaches past the regressor's classes (m <= 24)."""
    _, pts, nrm = _body_points([m, 20, 8, 8, 4, 100, 100, 100, 1, 1], [20.0, 20.0, 5.0], n=12000)
    assert symmetry_count(pts, nrm, extrusion_frame(pts, nrm)[0])[0] == m
    res, info = fit_body(pts, nrm)  # one body of m teeth (measured rmse 0.3-0.5 % of the radius at m = 30, 40)
    assert res.primitive.shape[0] == m and info["symmetry_m"] == m and res.stats.rmse < 0.01 * 20.0


def test_fit_body_finds_m_from_the_harmonic_alone():
    """m = 12 without any regressor: the symmetry start wins; measured rmse 0.02 % of the diagonal."""
    prim, pts, nrm = _body_points(polygon_params(12), [20.0, 20.0, 6.0])
    res, info = fit_body(pts, nrm)
    assert res.primitive.shape[0] == 12 and res.source.startswith("symmetry-12")
    assert info["symmetry_m"] == 12 and info["m"] == 12 and info["m_from"] == ["symmetry"]
    assert res.rmse < 1e-3 * float(np.linalg.norm(np.ptp(pts, axis=0)))


class _Raising:
    def __init__(self, error):
        self.error = error

    def predict_symmetry(self, clouds, k=3, seed=0):
        raise self.error


def test_a_failing_body_regressor_is_warned_and_the_symmetry_start_still_wins():
    from csgfit.exceptions import FitWarning

    _, pts, nrm = _body_points(polygon_params(12), [20.0, 20.0, 6.0])
    with pytest.warns(FitWarning, match=r"body regressor failed \(ValueError: bad cloud\)"):
        res, info = fit_body(pts, nrm, body_regressor=_Raising(ValueError("bad cloud")))
    assert info["regressor_m"] == [] and info["m"] == 12 and res.source.startswith("symmetry-12")


def test_a_broken_body_regressor_is_not_swallowed():
    _, pts, nrm = _body_points(polygon_params(12), [20.0, 20.0, 6.0])
    with pytest.raises(RuntimeError, match="broken"):
        fit_body(pts, nrm, body_regressor=_Raising(RuntimeError("broken model")))


@pytest.fixture(scope="module")
def body_regressor():
    from csgfit.fit import load_regressor

    return load_regressor("parts")


@pytest.mark.parametrize("shape, m", [(None, 12), ([7, 2.2, 8.0, 8.0, 4, 100, 100, 100, 1, 1], 7)])
def test_the_body_regressor_alone_decides_m(body_regressor, shape, m):
    """Harmonic off: the shipped parts regressor's m wins -- for the 7-star its first (measured probability
    0.996), for the nearly round 12-gon one of its three (second, 0.075; the refinement's residual decides); with
    neither (template starts only) the body stays a rounded 4-fold shape: the gap it closes."""
    shape = polygon_params(12) if shape is None else shape
    _, pts, nrm = _body_points(shape, [20.0, 20.0, 6.0])
    res, info = fit_body(pts, nrm, body_regressor=body_regressor, starts=("regressor", "rounded_box"))
    assert m in info["regressor_m"] and (m == 12 or (info["regressor_m"][0] == m and info["regressor_p"][0] > 0.9))
    assert info["m"] == m and info["m_from"] == ["regressor"] and info["symmetry_m"] == 0
    assert res.rmse < 2e-3 * float(np.linalg.norm(np.ptp(pts, axis=0)))
    res0, info0 = fit_body(pts, nrm, body_regressor=body_regressor, starts=("rounded_box",))
    assert info0["m"] == 4 and info0["m_from"] == [] and res0.rmse > 3 * res.rmse


def test_section_centre_of_an_odd_outline_is_its_axis():
    """A pentagon's bounding box is off its centre by a tenth of its radius; the side points' centroid is not."""
    prim, pts, nrm = _body_points(polygon_params(5), [20.0, 20.0, 6.0])
    frame, _ = extrusion_frame(pts, nrm)
    off = (section_centre(pts, nrm, frame) - prim.translation) @ frame
    q = (pts - prim.translation) @ frame
    box_off = 0.5 * (q.min(0) + q.max(0))
    assert np.linalg.norm(off[:2]) < 0.15 and np.linalg.norm(box_off[:2]) > 1.0, (off, box_off)  # mm


def test_without_bosses_drops_the_boss_and_its_cap():
    scene = make_scene("star_knob", 2001, random_pose=True)
    pts, nrm = scan_scene(scene, n_points=12000, seed=1)
    from csgfit.segmentation import segment

    seg = segment(pts, nrm, seed=0)
    segs, pts = seg.segments, seg.points  # segment indices are into the segmentation's (down-sampled) points
    idx = body_indices(segs)
    sub = without_bosses(pts, segs, idx)
    bosses = [s for s in segs if s.kind == "cylinder" and s.convex and s.params.arc_coverage >= 0.75]
    assert len(bosses) == 1 and sub is not None
    boss = bosses[0].params
    assert not np.isin(bosses[0].indices, sub).any()
    dropped = [s for s in segs if s.kind == "plane" and np.isin(s.indices, idx).all() and not np.isin(s.indices, sub).any()]
    assert len(dropped) == 1  # the boss's top cap, within its radius
    d = pts[dropped[0].indices] - boss.point_on_axis
    assert np.all(np.linalg.norm(d - np.outer(d @ boss.axis, boss.axis), axis=1) <= 1.02 * boss.radius)
    assert without_bosses(pts, [s for s in segs if not (s.kind == "cylinder" and s.convex)], idx) is None


def test_orthogonal_planes_only_skips_boxes_not_prisms_or_arcs():
    from csgfit.segmentation import Segment
    from csgfit.segmentation.shapes import PlaneFit

    def plane(normal, i):
        n = np.asarray(normal, float) / np.linalg.norm(normal)
        return Segment("plane", np.arange(10 * i, 10 * i + 10), PlaneFit(n, 0.0), 0.0, True)

    R = POSE  # any pose
    box = [plane(s * R[:, k], 2 * k + (s > 0)) for k in range(3) for s in (-1, 1)]
    everything = np.arange(60)
    assert orthogonal_planes_only(box, everything)
    tilted = [plane(R @ [np.cos(a), np.sin(a), 0.0], i) for i, a in enumerate(np.radians([0, 60, 120, 180]))]
    assert not orthogonal_planes_only(tilted, np.arange(40))  # a hex prism's sides: 60 degrees apart
    assert orthogonal_planes_only(box + [plane(R @ [0.998, 0.0628, 0.0], 6)], np.arange(70))  # 3.6 degrees off
    assert not orthogonal_planes_only(box + [plane(R @ [0.97, 0.24, 0.0], 6)], np.arange(70))  # 14 degrees off
    arc = Segment("free", np.arange(60, 70), None, 0.0, True)
    assert not orthogonal_planes_only(box + [arc], np.arange(70))
    assert orthogonal_planes_only(box + [arc], everything)  # the free piece is not in this outline
    # segmented scans: a block with a pocket skips the body; the hex nut keeps it
    from csgfit.segmentation import segment

    for kind, seed, expected in (("block_pocket", 2004, True), ("polygon_prism", 2010, False)):
        pts, nrm = scan_scene(make_scene(kind, seed, random_pose=True), n_points=12000, seed=1)
        segs = segment(pts, nrm, seed=0).segments
        assert orthogonal_planes_only(segs, body_indices(segs)) is expected, kind


def test_hex_nut_is_one_prism_minus_a_bore():
    """Before the body hypothesis a hex nut became a box minus seven cylinders."""
    scene = make_scene("polygon_prism", 2010, random_pose=True)  # m = 6 for this seed
    assert int(round(scene.tree.primitives()[0].shape[0])) == 6
    pts, nrm = scan_scene(scene, n_points=12000, seed=1)
    fit = fit_primitives(np.hstack([pts, nrm]), seed=0, threads=2)
    kinds = [p.kind for p in fit.tree.primitives()]
    assert kinds[0] == "supershape" and fit.tree.n_primitives == 2, fit.tree.expression()
    assert int(round(fit.tree.primitives()[0].shape[0])) == 6
    assert fit.metrics["verdict"] == "good"
    body = fit.metrics["body"]
    assert body["in_tree"] and body["m"] == 6 and body["offered"][0]["regressor_m"][0] == 6


@pytest.mark.slow
def test_star_knob_is_a_star_plus_a_boss_minus_a_bore():
    """Before the boss-free body (and a start sized to the star's points) this knob came out as 16 primitives."""
    scene = make_scene("star_knob", 2001, random_pose=True)  # m = 5
    pts, nrm = scan_scene(scene, n_points=12000, seed=1)
    fit = fit_primitives(np.hstack([pts, nrm]), seed=0, threads=2)
    kinds = sorted(p.kind for p in fit.tree.primitives())
    assert kinds == ["cylinder", "cylinder", "supershape"], fit.tree.expression()
    assert fit.metrics["body"]["m"] == 5 and fit.metrics["verdict"] == "good"


def test_a_dome_takes_its_revolution_axis():
    """A round dome's normals are neither along nor across its axis (share < 0.8): the axis comes from the line
    its normal lines meet. Before, the frame's z lay across the dome (a scale of 31 along the 18 mm height)."""
    prim, pts, nrm = _body_points([4, 2, 2, 2, 4, 3.0, 3.0, 3.0, 1, 1], [30.0, 30.0, 18.0])
    frame, share = extrusion_frame(pts, nrm)
    assert share < 0.8 and abs(float(frame[:, 2] @ prim.matrix[:, 2])) > np.cos(np.radians(1.0))


def test_polish_spends_more_on_the_best_starts_and_never_loses():
    from csgfit.fit import fit_primitive

    _, pts, nrm = _body_points([5, 2.3, 7.9, 7.9, 4, 100, 100, 100, 1, 1], [20.0, 20.0, 5.0])
    plain = fit_primitive(pts, nrm, kinds=["rounded_box", "box"], regressor=None, max_nfev=20, max_points=256)
    polished = fit_primitive(pts, nrm, kinds=["rounded_box", "box"], regressor=None, max_nfev=20, max_points=256,
                             polish=1, polish_nfev=120)
    assert polished.evaluations > plain.evaluations and polished.rmse <= plain.rmse


def test_flat_capped_gives_a_prism_profile_at_the_cap_planes():
    """A thin 8-gon plate fitted with rounded caps (as range noise makes them): the variant has the prism
    profile (100) and the planes' height; a dome (no cap planes) has none."""
    from csgfit.fit.body import flat_capped
    from csgfit.fit.supershape_fit import Start, primitive_fit

    prim, pts, nrm = _body_points(polygon_params(8), [20.0, 20.0, 3.0])
    rounded = np.array(prim.shape, float)
    rounded[5:8] = 12.0
    fitted = primitive_fit(pts, Start("supershape", rounded, prim.matrix, prim.translation, [20.0, 20.0, 3.3], "t"))
    flat = flat_capped(fitted, pts, nrm, noise=0.01)
    assert flat is not None and np.all(flat.primitive.shape[5:8] == 100.0) and flat.primitive.shape[4] == 4
    assert flat.primitive.scale[2] == pytest.approx(3.0, abs=0.01) and flat.rmse < 0.5 * fitted.rmse
    assert flat.source == "t+flat"
    _, dpts, dnrm = _body_points([4, 2, 2, 2, 4, 3.0, 3.0, 3.0, 1, 1], [30.0, 30.0, 18.0])
    dome = primitive_fit(dpts, Start("supershape", np.array([4, 2, 2, 2, 4, 3.0, 3.0, 3.0, 1, 1.0]), prim.matrix,
                                     prim.translation, [30.0, 30.0, 18.0], "d"))
    assert flat_capped(dome, dpts, dnrm, noise=0.01) is None
