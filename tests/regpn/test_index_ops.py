"""regpn.index_ops: the numpy index ops pick exactly what the torch ops of regpn.ops pick."""
from __future__ import annotations

import numpy as np
import pytest
import torch

from regpn import index_ops
from regpn.ops import ball_query, farthest_point_sample, knn


@pytest.mark.parametrize("start", [None, 5])
def test_farthest_point_sample_equals_the_torch_op(start):
    xyz = np.random.default_rng(0).normal(size=(4, 300, 3)).astype(np.float32)
    ours = index_ops.farthest_point_sample(xyz, 40, start)
    theirs = farthest_point_sample(torch.from_numpy(xyz), 40, start).numpy()
    np.testing.assert_array_equal(ours, theirs)
    with pytest.raises(ValueError):
        index_ops.farthest_point_sample(xyz, 301)
    with pytest.raises(ValueError, match="start"):
        index_ops.farthest_point_sample(xyz, 4, 300)


@pytest.mark.parametrize("radius, nsample, n", [(0.5, 16, 300), (0.05, 8, 300), (2.0, 40, 30)])
def test_ball_query_equals_the_torch_op(radius, nsample, n):
    rng = np.random.default_rng(1)
    xyz = rng.normal(size=(3, n, 3)).astype(np.float32)
    centres = np.concatenate([xyz[:, :10], rng.normal(size=(3, 6, 3)).astype(np.float32) * 3], axis=1)  # some empty
    ours = index_ops.ball_query(radius, nsample, xyz, centres)
    theirs = ball_query(radius, nsample, torch.from_numpy(xyz), torch.from_numpy(centres)).numpy()
    np.testing.assert_array_equal(ours, theirs)


def test_knn_equals_the_torch_op():
    rng = np.random.default_rng(2)
    xyz = rng.normal(size=(2, 200, 3)).astype(np.float32)
    centres = xyz[:, :12]
    ours = index_ops.knn(8, xyz, centres)
    theirs = knn(8, torch.from_numpy(xyz), torch.from_numpy(centres)).numpy()
    np.testing.assert_array_equal(ours, theirs)
    assert (ours[..., 0] == np.arange(12)).all()  # each centre is its own nearest point
