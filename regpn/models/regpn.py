"""Reg-PointNet++ as in the paper: PointNet++ SSG backbone + one regression head per parameter."""
from __future__ import annotations

from typing import Sequence

from torch import nn

from ..params import N_PARAMS
from .registry import register
from .base import NormalizedRegressor
from .layers import PAPER_HEAD_HIDDEN, HeadBank, PointNet2Encoder, resolve_backbone, scaled


@register("regpn")
class RegPointNet(NormalizedRegressor):
    """Reg-PointNet++ (Remmach et al.): SA1, SA2, global SA (FPS, ball query, shared MLPs,
    max-pool), then per-parameter heads (paper: hidden 512-128-64, linear output); MSE on
    min-max normalised targets averaged over the non-constant parameters (raw units, as in the
    paper, would let the n's dominate).

    The default is the half-width network (widths x 0.5, 128/32 centres: ~1.7 M weights) since the
    paper size costs ~2 s per batch-32 step on 2 cores; ``paper_size=True`` gives width 1.0,
    256/64 centres, radii 0.4/0.8, nsample 32/64 (explicit arguments still win).

    Parameters
    ----------
    preset : parameter bounds for the normalisation
    width, npoint1, npoint2, radius1, radius2, nsample1, nsample2 : backbone settings
        (None: :data:`regpn.models.layers.HALF_SIZE` or ``PAPER_SIZE``); radii are in units of
        the cloud's mean point norm (see :class:`~regpn.models.layers.PointNet2Encoder`)
    nsample : shorthand setting both nsample1 and nsample2 (not stored: the config keeps those)
    grouping : "ball" (paper) or "knn"
    normalize : scale-normalise each cloud inside the backbone
    head : hidden sizes of each head (None: 512-128-64 times ``width``)
    dropout : after each hidden layer of the heads
    paper_size : take the paper's backbone settings as defaults

    Output: ``{"params_norm": (B, 10)}`` (head i gives column i, ``TargetCodec(preset)`` units).

    Shapes: x (B, N, 3) -> params_norm (B, 10)
    """

    reduction = "mean"

    def __init__(self, preset: str = "paper", width: float | None = None, npoint1: int | None = None,
                 npoint2: int | None = None, radius1: float | None = None, radius2: float | None = None,
                 nsample1: int | None = None, nsample2: int | None = None, nsample: int | None = None,
                 grouping: str = "ball",
                 normalize: bool = True, head: Sequence[int] | None = None, dropout: float = 0.0,
                 paper_size: bool = False):
        bb = resolve_backbone(paper_size, nsample, width=width, npoint1=npoint1, npoint2=npoint2,
                              radius1=radius1, radius2=radius2, nsample1=nsample1, nsample2=nsample2)
        head = list(scaled(PAPER_HEAD_HIDDEN, bb["width"]) if head is None else head)
        super().__init__(preset, **bb, grouping=grouping, normalize=normalize, head=head, dropout=dropout)
        encoder = PointNet2Encoder(0, **bb, grouping=grouping, normalize=normalize)
        self.net = nn.Sequential(encoder, HeadBank(encoder.out_dim, head, [1] * N_PARAMS, dropout))
