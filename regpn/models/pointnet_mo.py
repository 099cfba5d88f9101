"""PointNet multi-output regressor (the paper's Table III baseline 1)."""
from __future__ import annotations

from typing import Sequence

from torch import nn

from ..params import N_PARAMS
from .registry import register
from .base import NormalizedRegressor
from .layers import POINTNET_MLP, MLPHead, PointNetEncoder, scaled

#: Default head hidden sizes (width = 1.0).
HEAD = (512, 256)


@register("pointnet_mo")
class PointNetMultiOutput(NormalizedRegressor):
    """PointNet shared MLP (Linear + BatchNorm + ReLU per point), max-pool, one head -> all 10 values.

    The loss is the MSE on min-max normalised targets (the paper's raw-unit MSE would be
    dominated by the n's, whose range is ~12x that of m and M), averaged over the non-constant
    parameters.

    Parameters
    ----------
    preset : parameter bounds for the normalisation
    width : multiplier of the default widths (1.0: the paper's)
    mlp : per-point widths (None: 64-128-1024 times width)
    head : hidden sizes of the head (None: 512-256 times width), output 10
    dropout : after each hidden layer of the head

    Output: ``{"params_norm": (B, 10)}``, normalised by ``TargetCodec(preset)``.

    Shapes: x (B, N, 3) -> params_norm (B, 10)
    """

    reduction = "mean"
    default_head = HEAD

    def __init__(self, preset: str = "paper", width: float = 1.0, mlp: Sequence[int] | None = None,
                 head: Sequence[int] | None = None, dropout: float = 0.0):
        mlp = list(scaled(POINTNET_MLP, width) if mlp is None else mlp)
        head = list(scaled(self.default_head, width) if head is None else head)
        super().__init__(preset, width=width, mlp=mlp, head=head, dropout=dropout)
        encoder = PointNetEncoder(mlp)
        self.net = nn.Sequential(encoder, self.make_head(encoder.out_dim, head, dropout))

    @staticmethod
    def make_head(in_dim: int, head: Sequence[int], dropout: float) -> nn.Module:
        """One MLP from the pooled feature to all 10 values."""
        return MLPHead(in_dim, head, N_PARAMS, dropout)
