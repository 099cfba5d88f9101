"""Scanner-like regression parts: the default pipeline on virtual scans (xyz only, mm, random pose), thresholds
measured; and the segmentation stage repairs the orientation of estimated normals."""
from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from csgfit import fit_primitives
from csgfit.csg.evaluate import mesh_of
from csgfit.metrics import evaluate_prediction
from csgfit.synthetic.scanner import SCANNER_PRESETS, virtual_scan
from csgfit.synthetic.scenes import make_scene, posed_tree, scan_scene

# (kind, scene seed, scanner preset, primitives, max CD_norm, min IoU, verdict); measured at 20,000 points, seed 0:
CASES = [
    ("l_bracket", 0, "full_noisy", 4, 0.0022, 0.975, "good"),    # 0.0018 / 0.9818: both holes (the base's from its gap)
    # 0.0019 / 0.9745: seen from above only, so the plate's underside (about half its surface) faces no direction
    # the scan saw: "partial"
    ("plate_holes", 5, "top4_noisy", 5, 0.0023, 0.970, "partial"),
    ("shaft_collar", 0, "full_noisy", 2, 0.0025, 0.990, "good"),  # 0.0021 / 0.9934: the shaft's gap is no hole
]


@pytest.mark.slow
@pytest.mark.parametrize("kind, seed, preset, prims, max_cd, min_iou, verdict", CASES)
def test_scanner_like_part(kind, seed, preset, prims, max_cd, min_iou, verdict):
    scene = make_scene(kind, seed)
    scan = virtual_scan(scene.mesh, replace(SCANNER_PRESETS[preset], points=20000), seed=seed)
    fit = fit_primitives(scan.points, seed=0, threads=1)
    ev = evaluate_prediction(mesh_of(posed_tree(scene.tree, scan)), fit.to_mesh(), score_iou=True)
    assert fit.metrics["n_prims"] == prims and fit.metrics["verdict"] == verdict and not fit.metrics["fallback"]
    assert (fit.metrics["seen"] < 0.7) == (verdict == "partial")
    assert ev["cd"] <= max_cd and ev["iou"] >= min_iou


def test_the_segmentation_stage_repairs_estimated_normals_only(monkeypatch):
    import csgfit.segmentation as seg

    calls = []
    original = seg.inward_patches
    monkeypatch.setattr(seg, "inward_patches", lambda *a, **k: calls.append(1) or original(*a, **k))
    pts, nrm = scan_scene(make_scene("l_bracket", 0), 3000, seed=0)
    fit = fit_primitives(pts, seed=0, threads=1)
    assert calls == [1]  # estimated normals: each patch voted outward by ray parity
    assert fit.details.segmentation.preprocessed is fit.details.pre  # the cloud preprocessed once
    fit_primitives(np.c_[pts, nrm], seed=0, threads=1)
    assert calls == [1]  # the scanner's own normals are trusted


def test_a_thin_plate_is_not_noise():
    # the two faces of a 1.5 mm plate, 4.5 point spacings apart: a 30-point neighbourhood reaches the far face,
    # whose offset the first noise estimate took for noise (0.74 mm on this clean sample), which then spoiled
    # the orientation (and the RANSAC tolerance merged both faces into one plane)
    import trimesh

    from csgfit.preprocess.cloud import preprocess

    plate = trimesh.creation.box((80.0, 60.0, 1.5))
    pts, faces = trimesh.sample.sample_surface(plate, 20000, seed=0)
    pre = preprocess(pts)
    assert pre.noise_sigma < 0.05 * pre.spacing  # measured 0.0 (0.736 before)
    true = plate.face_normals[faces]
    out = np.einsum("ij,ij->i", pre.normals, true[pre.kept_index])
    assert np.mean(out > 0) > 0.99
