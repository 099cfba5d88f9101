"""regpn.numpy_model: the numpy regressor csgfit runs gives the torch predictor's outputs on the shipped
weights."""
from __future__ import annotations

import numpy as np
import pytest
import torch

from regpn.checkpoint import read_checkpoint, shipped_weights
from regpn.numpy_model import NumpyRegressor
from regpn.predict import Regressor
from regpn.synth import SynthConfig, generate_split

SHIPPED = ["default", "parts", "industrial"]


@pytest.fixture(scope="module")
def clouds():
    """24 clouds of each shipped preset (the weights' own preset), float32."""
    out = {}
    for name in SHIPPED:
        preset = read_checkpoint(shipped_weights(name))["preset"]
        out[name] = generate_split(SynthConfig(preset=preset), 24, 11, "test", workers=1)["points"].astype(np.float32)
    return out


@pytest.mark.parametrize("name", SHIPPED)
def test_forward_equals_the_torch_model(name, clouds):
    path = shipped_weights(name)
    ours, theirs = NumpyRegressor.from_checkpoint(path), Regressor.from_checkpoint(path)
    assert ours.meta == theirs.meta
    x = clouds[name]
    out = ours.net.forward(x)
    with torch.inference_mode():
        ref = theirs.model(torch.from_numpy(x))
    for k, v in out.items():
        # float32 sums in another order: max |diff| about 1e-5 on the shipped weights
        np.testing.assert_allclose(v, ref[k].numpy(), atol=2e-4, rtol=0, err_msg=k)
    a, b = ours.predict(x), theirs.predict(x)
    np.testing.assert_array_equal(a[:, [0, 4]], b[:, [0, 4]])
    np.testing.assert_allclose(a, b, rtol=1e-3)
    pa, ma, qa = ours.predict_symmetry(x, k=3)
    pb, mb, qb = theirs.predict_symmetry(x, k=3)
    np.testing.assert_array_equal(ma, mb)
    np.testing.assert_allclose(qa, qb, atol=1e-4)


def test_refined_prediction_equals_the_torch_predictor(clouds):
    path = shipped_weights("default")
    ours, theirs = NumpyRegressor.from_checkpoint(path), Regressor.from_checkpoint(path)
    x = clouds["default"]
    a, ra = ours.predict(x, refine=True, return_residual=True)
    b, rb = theirs.predict(x, refine=True, return_residual=True)
    np.testing.assert_array_equal(a[:, [0, 4]], b[:, [0, 4]])
    # the same refinement from starts 1e-5 apart: the same fits (an exponent along a flat valley may drift)
    rel = np.abs(ra - rb) / rb
    assert np.median(rel) < 1e-6 and (rel < 1e-3).mean() >= 0.95


def test_predict_shapes_and_resampling(clouds):
    reg = NumpyRegressor.from_checkpoint(shipped_weights("default"))
    one = clouds["default"][0]
    p = reg.predict(one)
    assert p.shape == (10,) and p[0] == int(p[0])
    few = reg.predict(one[:100][None], seed=3)  # resampled up to 512 points
    assert few.shape == (1, 10)
    np.testing.assert_array_equal(few, reg.predict(one[:100][None], seed=3))
    with pytest.raises(ValueError, match="shape"):
        reg.predict(np.zeros((2, 5)))
