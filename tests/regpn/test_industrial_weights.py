"""The second shipped regressor (regpn/weights/industrial.safetensors, `industrial` preset: boxes, cylinders, spheres,
rounded blocks, prisms) on a freshly generated industrial test set (seed never used in training).

Measured on this set with the industrial 1.0.0 weights (commit 8331d2b): network symmetry 1.000 (mean
predictor 0.917: m, M are nearly constant in this preset), acc_strict 0.610 (mean predictor 0.185), median cd
0.00105 (mean predictor 0.0228); refined (first 24) median cd 4.7e-5. Refined symmetry is lower (0.71) and not
asserted: for spheres and cylinders (n = 2) every m draws the same surface, so the residual cannot tell the
pairs apart.
"""
from __future__ import annotations

import json

import numpy as np
import pytest

import regpn
from regpn.evaluate import geometry_metrics, mean_predictor, param_metrics
from regpn.params import get_preset
from regpn.synth import SynthConfig, generate_split

N = 48


@pytest.fixture(scope="module")
def reg():
    return regpn.load_default("industrial")


@pytest.fixture(scope="module")
def fresh():
    data = generate_split(SynthConfig(preset="industrial"), N, 4343, "test")
    train_like = get_preset("industrial").sample(4000, np.random.default_rng(7))[0]
    return data["points"], data["params"], mean_predictor(train_like, N)


def test_industrial_weights_are_described(reg):
    meta = json.loads((regpn.checkpoint.WEIGHTS_DIR / "industrial.json").read_text())
    assert meta["preset"] == "industrial" and meta["model"] == "regpn_plus" and meta["total_train_seconds"] <= 3600
    assert (regpn.checkpoint.WEIGHTS_DIR / "industrial.safetensors").stat().st_size < 8e6
    assert reg.preset.name == "industrial"


@pytest.mark.slow
def test_industrial_network_and_refined(reg, fresh):
    pts, true, mean = fresh
    pred = reg.predict(pts)
    pm, pb = param_metrics(pred, true, reg.preset), param_metrics(mean, true, reg.preset)
    assert pm["symmetry_acc"] >= 0.95 and pm["acc_strict"] >= pb["acc_strict"] + 0.3
    gm, _ = geometry_metrics(pred, true, limit=24, iou_limit=0)
    gb, _ = geometry_metrics(mean, true, limit=24, iou_limit=0)
    assert gm["cd_median"] <= 0.0015 and gb["cd_median"] >= 10 * gm["cd_median"]
    refined = reg.predict(pts[:24], refine=True)
    gr, _ = geometry_metrics(refined, true[:24], limit=24, iou_limit=0)
    assert gr["cd_median"] <= 1e-4
