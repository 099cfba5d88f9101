"""Loss functions of the supershape regressors (the target codec lives in :mod:`regpn.codec`, re-exported
here: the torch-free runtime decodes with it too)."""
from __future__ import annotations

import numpy as np
import torch
import torch.nn.functional as F

from .codec import TargetCodec, symmetry_support
from .params import MAX_SYMMETRY

__all__ = [
    "TargetCodec", "per_param_mse", "masked_mse", "symmetry_classes", "symmetry_support",
    "mask_logits", "symmetry_cross_entropy", "radial_residual_loss",
]


def per_param_mse(pred: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """Batch-mean squared error of each column.

    Shapes: pred (B, P), target (B, P) -> (P,)
    """
    return (pred - target).square().mean(dim=0)


def masked_mse(pred: torch.Tensor, target: torch.Tensor, mask: torch.Tensor | np.ndarray | None = None,
               reduction: str = "mean") -> torch.Tensor:
    """MSE over the columns where ``mask`` is True: "mean" over those columns or "sum" of their MSEs.

    Shapes: pred (B, P), target (B, P), mask (P,) bool -> ()
    """
    mse = per_param_mse(pred, target)
    if mask is not None:
        mse = mse[torch.as_tensor(mask, device=mse.device)]
    if reduction == "mean":
        return mse.mean() if mse.numel() else mse.sum()
    if reduction == "sum":
        return mse.sum()
    raise ValueError(f"reduction must be 'mean' or 'sum', got {reduction!r}")


def symmetry_classes(values: torch.Tensor, n_classes: int = MAX_SYMMETRY) -> torch.Tensor:
    """Symmetry numbers 1..n_classes -> class indices 0..n_classes-1 (rounded, clipped).

    Shapes: (...) -> (...) long
    """
    return (values.round().long() - 1).clamp(0, n_classes - 1)


def mask_logits(logits: torch.Tensor, support: torch.Tensor | None) -> torch.Tensor:
    """Logits with classes outside ``support`` pushed to a large negative value (probability 0).

    Shapes: logits (B, C), support (C,) bool -> (B, C)
    """
    if support is None:
        return logits
    return logits.masked_fill(~support, -1e9)


def symmetry_cross_entropy(logits: torch.Tensor, values: torch.Tensor, support: torch.Tensor | None = None,
                           label_smoothing: float = 0.0) -> torch.Tensor:
    """Cross-entropy of symmetry logits against raw m (or M) values, over the supported classes.

    Label smoothing spreads ``label_smoothing`` uniformly over the supported classes only; a
    preset with a single supported class gives exactly 0.

    Shapes: logits (B, C), values (B,) raw symmetry numbers, support (C,) bool -> ()
    """
    C = logits.shape[-1]
    logp = F.log_softmax(mask_logits(logits, support), dim=-1)
    target = F.one_hot(symmetry_classes(values, C), C).to(logp.dtype)
    if label_smoothing > 0:
        allowed = torch.ones(C, dtype=logp.dtype, device=logp.device) if support is None else support.to(logp.dtype)
        target = (1 - label_smoothing) * target + label_smoothing * allowed / allowed.sum()
    # zero-probability targets never meet the -1e9 log-probabilities
    return -torch.where(target > 0, target * logp, torch.zeros_like(logp)).sum(-1).mean()


def radial_residual_loss(points: torch.Tensor, params: torch.Tensor) -> torch.Tensor:
    """Geometric loss: mean |radial_distance(points, params)| / mean |points| (scale-free).

    Zero when every point lies on the supershape; differentiable in ``params`` (and points).

    Shapes: points (B, N, 3), params (B, 10) raw -> ()
    """
    from .supershape import radial_distance  # the only home of the formulas

    d = radial_distance(points, params.unsqueeze(1))  # (B, N)
    return d.abs().mean() / points.norm(dim=-1).mean().clamp_min(1e-12)
