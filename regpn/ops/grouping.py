"""Neighbourhood queries and gathering for PointNet++-style set abstraction (pure torch, batched).

Index queries (:func:`ball_query`, :func:`knn`) run without gradient and with one intra-op
thread (2-3x faster than two threads when the machine's other core is busy; see
:mod:`regpn.ops.sampling`, :func:`regpn.threads.thread_limit`); :func:`index_points` and :func:`group` are
differentiable in the gathered values.
"""
from __future__ import annotations

import torch

from ..threads import thread_limit

__all__ = ["square_distance", "ball_query", "knn", "index_points", "group"]


def square_distance(src: torch.Tensor, dst: torch.Tensor) -> torch.Tensor:
    """Exact pairwise squared Euclidean distances (no |a|^2 - 2ab + |b|^2 cancellation).

    Shapes: src (B, S, 3), dst (B, N, 3) -> (B, S, N)
    """
    a = src.unsqueeze(2)
    b = dst.unsqueeze(1)
    d2 = (a[..., 0] - b[..., 0]).square_()
    d2 += (a[..., 1] - b[..., 1]).square_()
    d2 += (a[..., 2] - b[..., 2]).square_()
    return d2


@torch.no_grad()
def ball_query(radius: float, nsample: int, xyz: torch.Tensor, new_xyz: torch.Tensor) -> torch.Tensor:
    """PointNet++ ball query: for each centre, the first ``nsample`` points (in index order) with
    squared distance < radius**2, padded by repeating the first one found.

    A centre with no point inside the ball (possible only when ``new_xyz`` is not a subset of
    ``xyz``) gets its nearest point, repeated; the reference CUDA kernel would return index 0.

    Parameters
    ----------
    radius : ball radius, in the units of ``xyz``
    nsample : neighbours per centre (may exceed N: padding fills the rest)
    xyz : (B, N, 3) points searched
    new_xyz : (B, S, 3) centres

    Returns
    -------
    idx : (B, S, nsample) long indices into N, ascending within the found part.

    Shapes: xyz (B, N, 3), new_xyz (B, S, 3) -> idx (B, S, nsample)
    """
    _check_xyz(xyz, new_xyz)
    with thread_limit(1, blas=False, openmp=False):
        N = xyz.shape[1]
        d2 = _gemm_square_distance(new_xyz, xyz)
        k = min(nsample, N)
        # the j-th point inside (in index order) is where the running count of inside points first
        # reaches j: a cumsum and a binary search per row, ~1.6x faster than a top-k over index keys
        # (32 clouds x 128 centres x 512 points, 1 thread); N where a ball holds fewer than j points
        count = (d2 < radius * radius).cumsum(-1, dtype=torch.int32)
        wanted = torch.arange(1, k + 1, dtype=torch.int32, device=xyz.device).expand(*count.shape[:2], k)
        idx = torch.searchsorted(count, wanted.contiguous())
        if k < nsample:
            idx = torch.cat([idx, idx.new_full((*idx.shape[:2], nsample - k), N)], dim=-1)
        first = idx[..., :1]
        empty = first == N
        if bool(empty.any()):
            first = torch.where(empty, d2.argmin(-1, keepdim=True), first)
        return torch.where(idx == N, first, idx)


def _gemm_square_distance(src: torch.Tensor, dst: torch.Tensor) -> torch.Tensor:
    """|a|^2 + |b|^2 - 2 a.b with one batched GEMM, about the cloud's centroid (translation-free rounding).

    One pass over the (B, S, N) output instead of the eight of :func:`square_distance`: ball query on 32 clouds
    x 128 centres x 512 points 16 -> 8.7 ms (one thread). The rounding error, ~1e-7 of the points' squared
    spread, moves only pairs that close to the ball's surface (none in the 1,024-cloud throughput set).

    Shapes: src (B, S, 3), dst (B, N, 3) -> (B, S, N)
    """
    mid = dst.mean(dim=1, keepdim=True)
    a, b = src - mid, dst - mid
    d2 = torch.baddbmm(b.square().sum(-1).unsqueeze(1), a, b.transpose(1, 2), alpha=-2.0)
    return d2.add_(a.square().sum(-1).unsqueeze(2))


@torch.no_grad()
def knn(k: int, xyz: torch.Tensor, new_xyz: torch.Tensor) -> torch.Tensor:
    """The ``k`` nearest points of each centre, nearest first (a centre in ``xyz`` finds itself).

    Scale-free alternative to :func:`ball_query`; requires k <= N.

    Shapes: xyz (B, N, 3), new_xyz (B, S, 3) -> idx (B, S, k)
    """
    _check_xyz(xyz, new_xyz)
    if not 1 <= k <= xyz.shape[1]:
        raise ValueError(f"k must be in [1, N={xyz.shape[1]}], got {k}")
    with thread_limit(1, blas=False, openmp=False):
        return square_distance(new_xyz, xyz).topk(k, dim=-1, largest=False, sorted=True).indices


def index_points(points: torch.Tensor, idx: torch.Tensor) -> torch.Tensor:
    """Gather per-batch rows: ``out[b, ...] = points[b, idx[b, ...]]``.

    Shapes: points (B, N, C), idx (B, *S) long -> (B, *S, C)
    """
    B, N, C = points.shape
    if idx.shape[0] != B:
        raise ValueError(f"index_points: batch of idx {tuple(idx.shape)} != batch of points {B}")
    offset = (torch.arange(B, device=idx.device) * N).view(B, *([1] * (idx.ndim - 1)))
    flat = (idx + offset).reshape(-1)
    return points.reshape(B * N, C).index_select(0, flat).view(*idx.shape, C)


def group(
    xyz: torch.Tensor,
    new_xyz: torch.Tensor,
    idx: torch.Tensor,
    features: torch.Tensor | None = None,
    scale: torch.Tensor | float | None = None,
) -> torch.Tensor:
    """Neighbourhoods as relative coordinates, optionally followed by the neighbours' features.

    ``out[b, s, k] = [(xyz[b, idx[b,s,k]] - new_xyz[b, s]) / scale, features[b, idx[b,s,k]]]``.

    Parameters
    ----------
    xyz : (B, N, 3) points
    new_xyz : (B, S, 3) centres
    idx : (B, S, K) neighbour indices into N (from :func:`ball_query` or :func:`knn`)
    features : (B, N, C) per-point features, optional
    scale : divisor of the relative coordinates: a float or a (B,) tensor (e.g. the ball
        radius, so that the local frame is unit-sized), optional

    Shapes: xyz (B, N, 3), new_xyz (B, S, 3), idx (B, S, K), features (B, N, C)
        -> (B, S, K, 3 + C)   (3 without features)
    """
    rel = index_points(xyz, idx) - new_xyz.unsqueeze(2)
    if scale is not None:
        if torch.is_tensor(scale):
            scale = scale.reshape(-1, 1, 1, 1)
        rel = rel / scale
    if features is None:
        return rel
    return torch.cat([rel, index_points(features, idx)], dim=-1)


def _check_xyz(xyz: torch.Tensor, new_xyz: torch.Tensor) -> None:
    if xyz.ndim != 3 or xyz.shape[-1] != 3:
        raise ValueError(f"xyz must have shape (B, N, 3), got {tuple(xyz.shape)}")
    if new_xyz.ndim != 3 or new_xyz.shape[-1] != 3 or new_xyz.shape[0] != xyz.shape[0]:
        raise ValueError(f"new_xyz must have shape (B={xyz.shape[0]}, S, 3), got {tuple(new_xyz.shape)}")
