"""regpn.profile: the meridian profile the M head of the default weights reads."""
from __future__ import annotations

import numpy as np
import pytest

from regpn import supershape as ss
from regpn.params import IDX
from regpn.profile import _fill_empty, meridian_profile

# S = [m, n1, n2, n3, M, N1, N2, N3, a, b]
STAR = np.array([5.0, 20.0, 60.0, 60.0, 2.0, 40.0, 30.0, 30.0, 1.0, 1.0])


def _cloud(params, n=4096, seed=0):
    return ss.sample_surface(params, n, seed=seed)[None]


def test_under_the_true_section_it_is_the_meridian_radius():
    """With the true section every point lies on r2(phi) (cos phi, sin phi): each bin's mean log radius is
    log r2 at the bin (to the bin's width and the sampling mesh's chords)."""
    bins = 32
    prof = meridian_profile(_cloud(STAR), STAR[None], bins)[0]
    centres = (np.arange(bins) + 0.5) * (np.pi / 2) / bins
    p = STAR
    expect = ss.log_superformula(centres, p[IDX["M"]], p[IDX["N1"]], p[IDX["N2"]], p[IDX["N3"]], p[IDX["a"]],
                                 p[IDX["b"]])
    expect -= expect.mean()
    assert np.abs(prof - expect).max() < 0.01
    assert prof.dtype == np.float32 and abs(float(prof.mean())) < 1e-6


def test_invariant_to_scale_flips_and_point_order():
    x = _cloud(STAR, 512)
    ref = meridian_profile(x, STAR[None])
    rng = np.random.default_rng(1)
    flipped = x * np.array([1.0, -1.0, -1.0])
    for other in (x * 37.5, flipped, x[:, rng.permutation(512)]):
        np.testing.assert_allclose(meridian_profile(other, STAR[None]), ref, atol=2e-5)


def test_it_tells_M_apart_where_the_clouds_look_alike():
    """M = 1 with N2/N1 = k and M = 2 with k / 4 agree to second order in phi (log r2 ~ k phi^2 / 32 for both),
    ~1 % of the radius apart near the poles: along the direction between the two shapes' mean profiles (from
    4 clouds each), 4 other clouds of each fall on their own side of the midpoint."""
    one = STAR.copy(); one[[IDX["M"], IDX["N1"], IDX["N2"], IDX["N3"]]] = [1, 20, 60, 60]
    two = STAR.copy(); two[[IDX["M"], IDX["N1"], IDX["N2"], IDX["N3"]]] = [2, 80, 60, 60]
    p1 = np.stack([meridian_profile(_cloud(one, 512, s), one[None])[0] for s in range(8)])
    p2 = np.stack([meridian_profile(_cloud(two, 512, s), two[None])[0] for s in range(8)])
    d = p2[:4].mean(0) - p1[:4].mean(0)
    mid = 0.5 * (p1[:4].mean(0) + p2[:4].mean(0)) @ d
    assert np.all(p1[4:] @ d < mid) and np.all(p2[4:] @ d > mid)


def test_float32_section_and_shared_azimuth():
    """The profile's float32 superformula is the float64 one to ~1e-6 (log radius, exponents up to 60), and
    passing the points' own azimuth and rho (the runtime's meridian features) changes nothing."""
    theta = np.linspace(-np.pi, np.pi, 2001)
    ref = ss.log_superformula(theta, 5.0, 20.0, 60.0, 60.0)
    f32 = ss.log_superformula(theta, 5.0, 20.0, 60.0, 60.0, dtype=np.float32)
    assert f32.dtype == np.float32 and np.abs(f32 - ref).max() < 1e-5
    x = _cloud(STAR, 512).astype(np.float32)
    az, rho = np.arctan2(x[..., 1], x[..., 0]), np.hypot(x[..., 0], x[..., 1])
    np.testing.assert_array_equal(meridian_profile(x, STAR[None], azimuth=az, rho=rho),
                                  meridian_profile(x, STAR[None]))


def test_empty_bins_are_interpolated():
    v = np.array([[0.0, 1.0, 0.0, 3.0, 0.0], [0.0] * 5, [2.0, 0.0, 0.0, 0.0, 6.0]])
    filled = np.array([[False, True, False, True, False], [False] * 5, [True, False, False, False, True]])
    np.testing.assert_allclose(_fill_empty(v, filled), [[1, 1, 2, 3, 3], [0] * 5, [2, 3, 4, 5, 6]])


@pytest.mark.parametrize("bad", [np.nan, np.inf])
def test_non_finite_sections_give_finite_profiles(bad):
    p = STAR.copy(); p[IDX["n1"]] = bad
    assert np.all(np.isfinite(meridian_profile(_cloud(STAR, 512), p[None])))


def _small_model(**kw):
    import torch

    from regpn.models import build_model

    torch.manual_seed(0)
    model = build_model("regpn_plus", preset="paper", width=0.25, npoint1=32, npoint2=8, radius1=0.5, radius2=1.0,
                        nsample1=8, nsample2=8, fold="yz", profile_bins=8, profile_hidden=[16], **kw).eval()
    with torch.no_grad():  # a head with non-trivial standardisation, as a trained one has
        model.profile_head.mu.uniform_(-0.1, 0.1)
        model.profile_head.sd.uniform_(0.5, 2.0)
    return model


@pytest.mark.parametrize("backbone", [False, True])
def test_the_head_gives_M_and_the_numpy_runtime_agrees(tmp_path, backbone):
    import torch

    from regpn import runtime
    from regpn.numpy_model import NumpyRegressor
    from regpn.checkpoint import save_checkpoint
    from regpn.synth import SynthConfig, generate_split

    model = _small_model(profile_backbone=backbone)
    x = generate_split(SynthConfig(preset="paper"), 6, 3, "test")["points"].astype(np.float32)
    with torch.inference_mode():
        out = model(torch.from_numpy(x))
        again = model.profile_head(model.profile_input(torch.from_numpy(x), {**out, "M_logits": out["M_logits_backbone"]}))
    assert out["M_logits"].shape == out["M_logits_backbone"].shape == (6, 9)
    torch.testing.assert_close(out["M_logits"], again)
    assert model.profile_input(torch.from_numpy(x), out).shape == (6, 8 + (9 if backbone else 0))
    path = tmp_path / "head.safetensors"
    save_checkpoint({"model": "regpn_plus", "config": model.config, "preset": "paper",
                     "state_dict": model.state_dict()}, path)
    ours = runtime.load(path)
    assert isinstance(ours, NumpyRegressor)
    mine = ours.net.forward(x)
    assert set(mine) == set(out)
    for k in out:
        np.testing.assert_allclose(mine[k], out[k].numpy(), atol=2e-4, rtol=0, err_msg=k)


def test_a_head_that_does_not_fit_its_config_is_refused(tmp_path):
    from regpn.numpy_model import NumpyRegressor
    from regpn.checkpoint import save_checkpoint
    from regpn.errors import CheckpointError

    model = _small_model()
    path = tmp_path / "bad.safetensors"
    save_checkpoint({"model": "regpn_plus", "config": {**model.config, "profile_bins": 12}, "preset": "paper",
                     "state_dict": model.state_dict()}, path)
    with pytest.raises(CheckpointError):
        NumpyRegressor.from_checkpoint(path)
