"""The shipped regressor (regpn/weights/default.safetensors) on a freshly generated test set (a seed never
used in training).

Thresholds sit just under the values measured on this set (the comment below; larger sets:
RESULTS.md), so a regression in the weights or the predictor shows up.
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
# Measured on this set with the default 1.3.0 weights: network symmetry 0.958 (the backbone's M head: 0.917),
# acc_strict 0.456 (mean predictor 0.086), median cd 0.00308 (first 24; mean predictor 0.033); refined (first 24,
# two-stage refinement) symmetry 0.958 (one cloud, true M = 1, refined to M = 3), median cd 8.6e-5. (1.2.0 on the
# same set: 0.917 / 0.451 / 0.00308, refined 1.000 / 8.1e-5; 1.1.0: 0.896 / 0.438 / 0.00265; 1.0.0: 0.875 / 0.417
# / 0.0033; 0.2.0: 0.771 / 0.401 / 0.0055.)
SYM_NET, STRICT_MARGIN, CD_NET = 0.90, 0.33, 0.0032
SYM_REF, CD_REF = 0.95, 1.1e-4


@pytest.fixture(scope="module")
def fresh():
    data = generate_split(SynthConfig(preset="paper"), N, 4242, "test")
    train_like = get_preset("paper").sample(4000, np.random.default_rng(7))[0]
    return data["points"], data["params"], mean_predictor(train_like, N)


@pytest.fixture(scope="module")
def reg():
    return regpn.load_default()


def test_weights_are_small_and_described(reg):
    w = regpn.checkpoint.WEIGHTS_DIR
    assert (w / "default.safetensors").stat().st_size < 8e6
    meta = json.loads((w / "default.json").read_text())
    assert meta["model"] == "regpn_plus" and meta["preset"] == "paper" and meta["total_train_seconds"] <= 3600
    assert reg.model.name == "regpn_plus"


@pytest.mark.slow
def test_network_beats_mean_predictor(reg, fresh):
    pts, true, mean = fresh
    pred = reg.predict(pts)
    assert pred.shape == (N, 10)
    assert np.all(np.isin(pred[:, [0, 4]], np.arange(1, 10)))
    pm, pb = param_metrics(pred, true, reg.preset), param_metrics(mean, true, reg.preset)
    assert pm["symmetry_acc"] >= SYM_NET and pb["symmetry_acc"] <= 0.05
    assert pm["acc_strict"] >= pb["acc_strict"] + STRICT_MARGIN
    gm, _ = geometry_metrics(pred, true, limit=24, iou_limit=0)
    gb, _ = geometry_metrics(mean, true, limit=24, iou_limit=0)
    assert gm["cd_median"] <= CD_NET and gb["cd_median"] >= 0.02
    assert gm["cd_median"] < gb["cd_median"] / 3


def test_refined_prediction(reg, fresh):
    pts, true, _ = fresh
    pred, rms = reg.predict(pts[:24], refine=True, return_residual=True)
    pm = param_metrics(pred, true[:24], reg.preset)
    assert pm["symmetry_acc"] >= SYM_REF
    gm, _ = geometry_metrics(pred, true[:24], limit=24, iou_limit=0)
    assert gm["cd_median"] <= CD_REF
    assert np.all(np.isfinite(rms))


def test_predict_is_deterministic(reg, fresh):
    pts = fresh[0][:8]
    assert np.array_equal(reg.predict(pts), reg.predict(pts))



def test_profile_head_beats_the_backbone_M_head(reg, fresh):
    """The shipped M comes from the meridian-profile head; on these clouds it is right where the backbone's own M
    head is, and more often (measured: 46 against 44 of 48)."""
    import torch

    from regpn.losses import mask_logits

    pts, true, _ = fresh
    with torch.inference_mode():
        out = reg.model(torch.from_numpy(pts.astype(np.float32)))
    head, own = (mask_logits(out[k], reg.model.support_M).argmax(-1).numpy() + 1
                 for k in ("M_logits", "M_logits_backbone"))
    assert (head == true[:, 4]).sum() >= (own == true[:, 4]).sum() + 1
