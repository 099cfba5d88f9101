"""PointNet multi-task regressor (the paper's Table III baseline 2)."""
from __future__ import annotations

from typing import Sequence

from torch import nn

from ..params import N_PARAMS
from .registry import register
from .layers import HeadBank
from .pointnet_mo import PointNetMultiOutput

#: Default head hidden sizes (width = 1.0).
HEAD = (128, 64)


@register("pointnet_mt")
class PointNetMultiTask(PointNetMultiOutput):
    """PointNet backbone (as ``pointnet_mo``) with one small head per parameter (multi-task).

    The loss is the sum over the non-constant parameters of each task's MSE on min-max
    normalised targets (raw units would let the n's dominate).

    Parameters
    ----------
    preset : parameter bounds for the normalisation
    width : multiplier of the default widths
    mlp : per-point widths (None: 64-128-1024 times width)
    head : hidden sizes of each per-parameter head (None: 128-64 times width), output 1
    dropout : after each hidden layer of the heads

    Output: ``{"params_norm": (B, 10)}`` (head i gives column i).

    Shapes: x (B, N, 3) -> params_norm (B, 10)
    """

    reduction = "sum"
    default_head = HEAD

    @staticmethod
    def make_head(in_dim: int, head: Sequence[int], dropout: float) -> nn.Module:
        """One small MLP per parameter (multi-task)."""
        return HeadBank(in_dim, head, [1] * N_PARAMS, dropout)
