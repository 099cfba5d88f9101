"""The index ops of set abstraction in numpy: farthest point sampling, ball query, k nearest neighbours.

The same picks as the torch ops of :mod:`regpn.ops` (the same float arithmetic in the same order), for the
numpy model (:mod:`regpn.numpy_model`) and for csgfit's resampling of clusters; torch's CPU farthest point
sampling runs this loop too, since each of its picks is a handful of tiny array ops whose start-up cost, not
their arithmetic, dominates.
"""
from __future__ import annotations

import numpy as np

__all__ = ["farthest_point_sample", "ball_query", "knn", "square_distance"]


def farthest_point_sample(xyz: np.ndarray, npoint: int, start=None) -> np.ndarray:
    """Iterative farthest point sampling (:func:`regpn.ops.farthest_point_sample`, the same picks): first
    ``start`` (0 when None; int or (B,)), then the point farthest from the picked set (first on ties);
    squared distances summed x, y, z in that order, in the points' dtype.

    Shapes: xyz (B, N, 3) -> (B, npoint) int64
    """
    xyz = np.asarray(xyz)
    if xyz.ndim != 3 or xyz.shape[-1] != 3:
        raise ValueError(f"farthest_point_sample expects xyz of shape (B, N, 3), got {xyz.shape}")
    B, N, _ = xyz.shape
    if not 1 <= npoint <= N:
        raise ValueError(f"npoint must be in [1, N={N}], got {npoint}")
    far = np.zeros(B, dtype=np.int64) if start is None else np.broadcast_to(
        np.asarray(start, dtype=np.int64), (B,)).copy()
    if (far < 0).any() or (far >= N).any():
        raise ValueError(f"start indices must be in [0, N={N})")
    planes = np.ascontiguousarray(xyz.transpose(2, 0, 1))  # (3, B, N)
    rows = np.arange(B)
    picks = np.empty((npoint, B), dtype=np.int64)
    min_d2 = np.full((B, N), np.inf, dtype=planes.dtype)
    d2 = np.empty_like(min_d2)
    tmp = np.empty_like(min_d2)
    for i in range(npoint):
        picks[i] = far
        centre = planes[:, rows, far]  # (3, B)
        np.subtract(planes[0], centre[0, :, None], out=d2)
        np.square(d2, out=d2)
        for c in (1, 2):
            np.subtract(planes[c], centre[c, :, None], out=tmp)
            np.square(tmp, out=tmp)
            d2 += tmp
        np.minimum(min_d2, d2, out=min_d2)
        far = min_d2.argmax(-1)
    return np.ascontiguousarray(picks.T)


def square_distance(src: np.ndarray, dst: np.ndarray) -> np.ndarray:
    """|a|^2 + |b|^2 - 2 a.b about the cloud's centroid, as :func:`regpn.ops.grouping._gemm_square_distance`.

    Shapes: src (B, S, 3), dst (B, N, 3) -> (B, S, N)
    """
    mid = dst.mean(axis=1, keepdims=True)
    a, b = src - mid, dst - mid
    d2 = (b * b).sum(-1)[:, None, :] + (-2.0 * (a @ b.transpose(0, 2, 1))).astype(a.dtype)
    return d2 + (a * a).sum(-1)[:, :, None]


def ball_query(radius: float, nsample: int, xyz: np.ndarray, new_xyz: np.ndarray) -> np.ndarray:
    """The first ``nsample`` points (index order) with squared distance < radius^2 of each centre, padded
    with the first one found; a centre with none gets its nearest point (:func:`regpn.ops.ball_query`).

    Shapes: xyz (B, N, 3), new_xyz (B, S, 3) -> (B, S, nsample) int64
    """
    d2 = square_distance(new_xyz, xyz)
    inside = d2 < np.asarray(radius * radius, dtype=d2.dtype)
    k = min(nsample, xyz.shape[1])
    idx = np.argsort(~inside, axis=-1, kind="stable")[..., :k]  # inside points first, each group in index order
    count = inside.sum(-1, keepdims=True)
    first = np.where(count > 0, idx[..., :1], d2.argmin(-1)[..., None])
    idx = np.where(np.arange(k) < count, idx, first)
    if k < nsample:
        idx = np.concatenate([idx, np.broadcast_to(first, (*idx.shape[:2], nsample - k))], axis=-1)
    return idx


def knn(k: int, xyz: np.ndarray, new_xyz: np.ndarray) -> np.ndarray:
    """The ``k`` nearest points of each centre, nearest first (index order on ties), as :func:`regpn.ops.knn`.

    Shapes: xyz (B, N, 3), new_xyz (B, S, 3) -> (B, S, k) int64
    """
    a, b = new_xyz[:, :, None, :], xyz[:, None, :, :]
    d2 = (a[..., 0] - b[..., 0]) ** 2 + (a[..., 1] - b[..., 1]) ** 2 + (a[..., 2] - b[..., 2]) ** 2
    return np.argsort(d2, axis=-1, kind="stable")[..., :k]
