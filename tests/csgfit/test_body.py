"""The free-form body hypothesis: extrusion frame, symmetry count, and a hex nut that comes out as one prism."""
from __future__ import annotations

import numpy as np
import pytest

from csgfit import fit_primitives
from csgfit.fit.body import extrusion_frame, fit_body, symmetry_count
from csgfit.freeform_parts import polygon_params
from csgfit.geometry import sample_surface
from csgfit.primitives import Primitive
from csgfit.scenes import make_scene, scan_scene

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


def test_fit_body_finds_m_beyond_the_regressor_classes():
    """m = 12 (the shipped regressor knows 1 ... 9): the symmetry start wins; measured rmse 0.02 % of the diagonal."""
    prim, pts, nrm = _body_points(polygon_params(12), [20.0, 20.0, 6.0])
    res = fit_body(pts, nrm, regressor=None)
    assert res.primitive.shape[0] == 12 and res.source.startswith("symmetry-12")
    assert res.rmse < 1e-3 * float(np.linalg.norm(np.ptp(pts, axis=0)))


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
