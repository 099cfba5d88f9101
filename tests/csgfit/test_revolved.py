"""Cones and tori end to end: the torus solver, detection, and fits whose trees hold them as exact primitives."""
from __future__ import annotations

import numpy as np
import pytest

from csgfit import fit_primitives
from csgfit.csg import CSGTree, mesh_of
from csgfit.geometry import sample_surface
from csgfit.csg.primitives import Primitive
from csgfit.segmentation import segment
from csgfit.segmentation.shapes import distances_and_alignment, revolution_axis, torus_from_lines

POSE = ([0.9, 0.3, -0.2, 0.25], [10.0, -4.0, 2.0])


def _scan(tree, n=6000, seed=0, noise=0.0):
    """Area-uniform points with their normals on the tree's mesh (+ Gaussian noise along the normal)."""
    pts, nrm, _ = sample_surface(mesh_of(tree), n, seed)
    if noise:
        pts = pts + nrm * np.random.default_rng(seed + 1).normal(0.0, noise, (len(pts), 1))
    return np.hstack([pts, nrm])


def _torus_points(n, big, small, rng):
    th, ph = rng.uniform(0, 2 * np.pi, (2, n))
    nrm = np.stack([np.cos(ph) * np.cos(th), np.cos(ph) * np.sin(th), np.sin(ph)], -1)
    ring = np.stack([np.cos(th), np.sin(th), np.zeros(n)], -1) * big
    return ring + small * nrm, nrm


def test_revolution_axis_and_torus_from_six_normal_lines():
    rng = np.random.default_rng(0)
    p, n = _torus_points(6 * 50, 4.0, 1.0, rng)
    rot = np.linalg.qr(rng.normal(size=(3, 3)))[0]
    p, n = p @ rot.T + [1.0, 2.0, 3.0], n @ rot.T
    axis, point, residual = revolution_axis(p.reshape(50, 6, 3), n.reshape(50, 6, 3))
    assert np.allclose(np.abs(axis @ rot[:, 2]), 1.0, atol=1e-9) and np.all(residual < 1e-9)
    models, valid = torus_from_lines(p.reshape(50, 6, 3), n.reshape(50, 6, 3))
    assert valid.all()
    np.testing.assert_allclose(models[:, :3], np.tile([1.0, 2.0, 3.0], (50, 1)), atol=1e-8)
    np.testing.assert_allclose(models[:, 6:9], np.tile([4.0, 1.0, 1.0], (50, 1)), atol=1e-8)
    dist, align = distances_and_alignment("torus", models[:1], p, n)
    assert dist.max() < 1e-8 and align.min() > 1 - 1e-9
    # normals toward the tube's centre circle: a groove (sign -1)
    assert np.all(torus_from_lines(p.reshape(50, 6, 3), -n.reshape(50, 6, 3))[0][:, 8] == -1)


def test_torus_is_detected_whole_not_as_spheres_and_cylinders():
    """Before tori were a shape kind this cloud became 3 spheres, 15 cylinders, 3 cones and a plane."""
    rng = np.random.default_rng(1)
    p, n = _torus_points(6000, 4.0, 1.0, rng)
    p = p + n * rng.normal(0.0, 0.01, (len(p), 1))
    seg = segment(p, n, seed=0)
    kinds = [s.kind for s in seg.segments]
    assert kinds[0] == "torus" and len(seg.segments[0].indices) >= 0.97 * len(seg.points)
    fit = seg.segments[0].params
    assert fit.major_radius == pytest.approx(4.0, abs=0.01) and fit.minor_radius == pytest.approx(1.0, abs=0.01)


def test_grooved_plate_fits_as_box_minus_torus():
    """A plate with an O-ring groove in its top face: the groove is one cavity torus of the right size."""
    plate = Primitive.box([0, 0, 0], [40.0, 40.0, 8.0])
    groove = Primitive.torus([0, 0, 4.0], [0, 0, 1], 12.0, 2.0)
    truth = CSGTree.difference(plate, groove).transformed(*POSE)
    fit = fit_primitives(_scan(truth), seed=0, threads=2)
    tori = [p for p in fit.tree.primitives() if p.kind == "torus"]
    assert len(tori) == 1 and fit.tree.n_primitives <= 3, fit.tree.expression()
    dims = tori[0].dimensions()
    # measured: R 12.00, r 2.00 (0.1 % of the plate's diagonal on both)
    assert dims["major_radius"] == pytest.approx(12.0, abs=0.06) and dims["minor_radius"] == pytest.approx(2.0, abs=0.06)
    assert fit.metrics["verdict"] == "good"


def test_countersunk_disc_fits_with_an_exact_cone():
    """A disc with a countersunk hole: the countersink is a cone cavity with its taper, not free-form (before
    residual-weighted support a sphere won this narrow band by 389 inliers to the cone's 0.9 x 392)."""
    disc = Primitive.cylinder([0, 0, 0], [0, 0, 1], 20.0, 6.0)
    sink = Primitive.cone([0, 0, 1.0], [0, 0, 1], 4.0, 8.0, 4.0)  # 90 degree countersink to the top face
    hole = Primitive.cylinder([0, 0, 0], [0, 0, 1], 4.0, 10.0)
    truth = CSGTree.difference(disc, sink, hole).transformed(*POSE)
    fit = fit_primitives(_scan(truth, noise=0.01), seed=0, threads=2)
    cones = [p for p in fit.tree.primitives() if p.kind == "cone"]
    assert len(cones) == 1, fit.tree.expression()
    top, bottom = cones[0].dimensions()["radius_top"], cones[0].dimensions()["radius_bottom"]
    half_angle = np.degrees(np.arctan2(bottom - top, cones[0].dimensions()["height"]))
    assert half_angle == pytest.approx(45.0, abs=1.0)
    assert fit.metrics["verdict"] == "good"
