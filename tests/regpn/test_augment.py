"""regpn.augment: scan-like corruptions drawn from the pools (training augmentation)."""
import numpy as np
import pytest
import torch

from regpn.augment import AugmentConfig, augment_batch
from regpn.synth import SynthConfig, generate_split


@pytest.fixture(scope="module")
def pool():
    d = generate_split(SynthConfig(preset="paper", pool=1024), 24, 3, "train", workers=1)
    return torch.from_numpy(d["pool"])


def _only(**kw):
    base = dict(clean=0.0, p_each=1.0, noise=0.0, partial=0.0, outliers=0.0, nonuniform=0.0)
    return AugmentConfig(**{**base, **kw})


def _in_pool(x, pool):
    return _cdist(x, pool).min(-1).values < 1e-6  # (B, n)


def _cdist(a, b):
    return torch.cdist(a.double(), b.double(), compute_mode="donot_use_mm_for_euclid_dist")


def test_deterministic_for_a_generator_seed(pool):
    a = augment_batch(pool, 256, AugmentConfig(), torch.Generator().manual_seed(7))
    b = augment_batch(pool, 256, AugmentConfig(), torch.Generator().manual_seed(7))
    c = augment_batch(pool, 256, AugmentConfig(), torch.Generator().manual_seed(8))
    assert torch.equal(a[0], b[0]) and torch.equal(a[1], b[1])
    assert not torch.equal(a[0], c[0])


def test_clean_draws_are_distinct_pool_points(pool):
    x, c = augment_batch(pool, 512, AugmentConfig(clean=1.0), torch.Generator().manual_seed(0))
    assert x.shape == (len(pool), 512, 3) and torch.equal(x, c)
    assert bool(_in_pool(x, pool).all())
    idx = _cdist(x, pool).argmin(-1)
    assert all(len(torch.unique(r)) == 512 for r in idx)  # without replacement


def test_noise_is_bounded_by_the_diagonal(pool):
    x, c = augment_batch(pool, 512, _only(noise=0.02), torch.Generator().manual_seed(1))
    diag = (pool.amax(1) - pool.amin(1)).norm(dim=1)
    sd = (x - c).std(dim=(1, 2)) / diag
    assert bool((sd > 0).all()) and float(sd.max()) < 0.02 * 1.2
    assert bool(_in_pool(c, pool).all())


def test_outliers_replace_at_most_the_fraction(pool):
    x, c = augment_batch(pool, 512, _only(outliers=0.05), torch.Generator().manual_seed(2))
    frac = (~_in_pool(x, pool)).float().mean(1)
    assert float(frac.max()) <= 0.05 + 3 * (0.05 / 512) ** 0.5 and float(frac.mean()) > 0.005
    lo, hi = pool.amin(1, keepdim=True), pool.amax(1, keepdim=True)
    assert bool(((x >= lo - 1e-6) & (x <= hi + 1e-6)).all())  # inside the bounding box


def test_partial_removes_one_side(pool):
    x, _ = augment_batch(pool, 256, _only(partial=0.6), torch.Generator().manual_seed(3))
    # the draws come from the kept side only: on average they miss a visible part of each pool
    far = _cdist(pool, x).min(-1).values  # (B, P) distance from every pool point to the draw
    near = _cdist(pool, pool[:, :256]).min(-1).values  # the same for a plain 256-point subset
    scale = 3 * near.median(-1, keepdim=True).values
    gap = (far > scale).float().mean(1)  # share of the pool far from any draw (cut fractions are U(0, 0.6))
    plain = (near > scale).float().mean(1)
    assert float(gap.mean()) > 0.15 and float(plain.mean()) < 0.02


def test_bad_config_is_rejected():
    with pytest.raises(ValueError, match="partial"):
        AugmentConfig(partial=0.9)
    with pytest.raises(ValueError, match="clean"):
        AugmentConfig(clean=-0.1)


def test_flips_are_exact_symmetries_and_keep_the_stream():
    from regpn import supershape as ss

    d = generate_split(SynthConfig(preset="paper", pool=1024), 24, 3, "train", workers=1)
    pool, params = torch.from_numpy(d["pool"]), torch.from_numpy(d["params"]).double()
    plain, _ = augment_batch(pool, 512, AugmentConfig(clean=1.0), torch.Generator().manual_seed(5))
    x, c = augment_batch(pool, 512, AugmentConfig(clean=1.0, flips=True), torch.Generator().manual_seed(5))
    signs = torch.sign(x[:, :1] / plain[:, :1])[:, 0]  # (B, 3): the same points, some axes negated
    assert torch.allclose(x.abs(), plain.abs()) and torch.equal(x, c)
    assert bool((signs[:, 0] == 1).all()) and bool((signs[:, 1:] == -1).any()) and bool((signs[:, 1:] == 1).any())
    # the labels stay right: the flipped points lie on the true supershape (x flips would not)
    assert float(ss.radial_distance(x.double(), params[:, None]).abs().max()) < 1e-4
    xf = plain.double() * torch.tensor([-1.0, 1.0, 1.0], dtype=torch.float64)
    assert float(ss.radial_distance(xf, params[:, None]).abs().max()) > 0.1
