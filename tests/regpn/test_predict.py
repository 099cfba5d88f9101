"""regpn.predict: the inference copy (BatchNorm folded) and chunked, thread-parallel prediction."""
import numpy as np
import pytest
import torch

from regpn.models import build_model, list_models
from regpn.models.layers import fold_batchnorm
from regpn.predict import Regressor
from regpn.synth import SynthConfig, generate_split

TINY = {"width": 0.25, "npoint1": 32, "npoint2": 8, "nsample": 8}


def _randomize_bn(model, seed=0):
    g = torch.Generator().manual_seed(seed)
    for mod in model.modules():
        if isinstance(mod, torch.nn.BatchNorm1d):
            n = mod.num_features
            mod.running_mean.copy_(torch.randn(n, generator=g) * 0.3)
            mod.running_var.copy_(torch.rand(n, generator=g) + 0.5)
            mod.weight.data.copy_(torch.rand(n, generator=g) + 0.5)
            mod.bias.data.copy_(torch.randn(n, generator=g) * 0.2)
    return model.eval()


@pytest.mark.parametrize("name", sorted(list_models()))
def test_fold_batchnorm_keeps_outputs(name):
    torch.manual_seed(0)
    kw = {"width": 0.125} if name.startswith("pointnet") else TINY
    model = _randomize_bn(build_model(name, preset="paper", **kw))
    folded = fold_batchnorm(model)
    assert not any(isinstance(m, torch.nn.BatchNorm1d) for m in folded.modules())
    assert any(isinstance(m, torch.nn.BatchNorm1d) for m in model.modules())  # the original is untouched
    x = torch.randn(6, 128, 3)
    with torch.no_grad():
        a, b = model(x), folded(x)
    for k in a:
        torch.testing.assert_close(b[k], a[k], rtol=1e-4, atol=1e-5)


@pytest.fixture(scope="module")
def clouds():
    return generate_split(SynthConfig(preset="paper", points=128), 20, 11, "test", workers=1)["points"]


def test_chunking_and_threads_do_not_change_predictions(clouds):
    torch.manual_seed(1)
    model = _randomize_bn(build_model("regpn_plus", preset="paper", **TINY))
    ref = Regressor(model, "paper", n_points=128, threads=1, chunk=64).predict(clouds)
    for threads, chunk in ((2, 4), (2, 7), (1, 3)):
        got = Regressor(model, "paper", n_points=128, threads=threads, chunk=chunk).predict(clouds)
        assert np.array_equal(got[:, [0, 4]], ref[:, [0, 4]])
        np.testing.assert_allclose(got, ref, rtol=1e-4, atol=1e-4)
    reg = Regressor(model, "paper", n_points=128, threads=2, chunk=4)
    n0 = torch.get_num_threads()
    p1, r1 = reg.predict(clouds[:6], refine=True, return_residual=True)
    p2, r2 = reg.predict(clouds[:6], refine=True, return_residual=True)
    assert np.array_equal(p1, p2) and np.array_equal(r1, r2) and np.all(r1 >= 0)
    assert torch.get_num_threads() == n0  # the intra-op setting is restored


def test_single_cloud_result_does_not_depend_on_torch_threads(clouds):
    torch.manual_seed(2)
    model = _randomize_bn(build_model("regpn_plus", preset="paper", **TINY))
    reg = Regressor(model, "paper", n_points=128)
    n0 = torch.get_num_threads()
    try:
        torch.set_num_threads(1)
        a = reg.predict(clouds[:1], refine=True)
        torch.set_num_threads(2)
        b = reg.predict(clouds[:1], refine=True)
    finally:
        torch.set_num_threads(n0)
    assert np.array_equal(a, b)


def test_predict_symmetry_gives_the_top_classes_with_probabilities():
    torch.manual_seed(0)
    model = build_model("regpn_plus", preset="parts", **TINY).eval()
    reg = Regressor(model, "parts")
    clouds = np.random.default_rng(0).normal(size=(3, 700, 3)).astype(np.float32)
    pred, ms, probs = reg.predict_symmetry(clouds, k=3)
    assert pred.shape == (3, 10) and ms.shape == probs.shape == (3, 3)
    assert np.all((ms >= 3) & (ms <= 24)) and np.all(np.diff(probs, axis=1) <= 0) and np.all(probs.sum(1) <= 1 + 1e-9)
    again = reg.predict_symmetry(clouds, k=3)
    np.testing.assert_array_equal(again[1], ms)  # seeded resample, eval mode
    regressing = Regressor(build_model("regpn", preset="paper", **TINY).eval(), "paper")
    with pytest.raises(TypeError):
        regressing.predict_symmetry(clouds)
