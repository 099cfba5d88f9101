"""Point sampling for PointNet++-style set abstraction (batched).

Farthest point sampling loops over the ``npoint`` picks; each pick is a handful of contiguous (B, N) array
ops whose start-up cost, not their arithmetic, dominates. CPU tensors therefore run the loop in numpy
(:func:`regpn.index_ops.farthest_point_sample`: the same indices, the same float arithmetic in the same order);
other devices keep the torch loop, with one intra-op thread (splitting such tiny ops over threads only adds
synchronisation, and much more when another process holds the other cores).
"""
from __future__ import annotations

import torch

from ..index_ops import farthest_point_sample as _numpy_fps
from ..threads import thread_limit

__all__ = ["farthest_point_sample"]


@torch.no_grad()
def farthest_point_sample(
    xyz: torch.Tensor, npoint: int, start: torch.Tensor | int | None = None
) -> torch.Tensor:
    """Iterative farthest point sampling.

    The first pick is ``start`` (index 0 when None); each further pick is the point whose
    squared distance to the already picked set is largest (first index on ties). The result is
    deterministic and has no gradient.

    Parameters
    ----------
    xyz : (B, N, 3) float tensor
    npoint : number of points to pick, 1 <= npoint <= N
    start : int or (B,) long tensor of first indices, optional

    Returns
    -------
    idx : (B, npoint) long tensor of indices into N, in pick order.

    Shapes: xyz (B, N, 3), start () or (B,) -> idx (B, npoint)
    """
    if xyz.ndim != 3 or xyz.shape[-1] != 3:
        raise ValueError(f"farthest_point_sample expects xyz of shape (B, N, 3), got {tuple(xyz.shape)}")
    B, N, _ = xyz.shape
    if not 1 <= npoint <= N:
        raise ValueError(f"npoint must be in [1, N={N}], got {npoint}")
    if xyz.device.type == "cpu" and xyz.dtype in (torch.float32, torch.float64):
        return _fps_numpy(xyz, npoint, start)
    with thread_limit(1, blas=False, openmp=False):
        return _fps(xyz, npoint, start)


def _first_picks(start, B: int, N: int, device) -> torch.Tensor:
    """(B, 1) long tensor of the first indices (0 when ``start`` is None)."""
    if start is None:
        return torch.zeros(B, 1, dtype=torch.long, device=device)
    far = torch.as_tensor(start, dtype=torch.long, device=device).expand(B).reshape(B, 1).clone()
    if bool((far < 0).any()) or bool((far >= N).any()):
        raise ValueError(f"start indices must be in [0, N={N})")
    return far


def _fps_numpy(xyz: torch.Tensor, npoint: int, start) -> torch.Tensor:
    """The loop of :func:`_fps` in numpy (coordinate planes, d2 = x^2 + y^2 + z^2 summed in that order)."""
    B, N, _ = xyz.shape
    first = _first_picks(start, B, N, "cpu")[:, 0].numpy()
    return torch.from_numpy(_numpy_fps(xyz.detach().numpy(), npoint, first))


def _fps(xyz: torch.Tensor, npoint: int, start) -> torch.Tensor:
    B, N, _ = xyz.shape
    device = xyz.device
    # Coordinate planes (3, B, N): every per-pick op is then a contiguous elementwise op.
    planes = xyz.detach().permute(2, 0, 1).contiguous()
    far = _first_picks(start, B, N, device)
    picks = torch.empty(npoint, B, dtype=torch.long, device=device)
    min_d2 = torch.full((B, N), float("inf"), dtype=planes.dtype, device=device)
    gather_idx = far.unsqueeze(0).expand(3, B, 1)
    for i in range(npoint):
        picks[i] = far[:, 0]
        centre = torch.gather(planes, 2, gather_idx)  # (3, B, 1)
        d2 = (planes - centre).square_().sum(0)  # (B, N), summed x, y, z in order
        torch.minimum(min_d2, d2, out=min_d2)
        far = min_d2.argmax(-1, keepdim=True)
        gather_idx = far.unsqueeze(0).expand(3, B, 1)
    return picks.t().contiguous()
