"""Target normalisation of the supershape regressors (torch-free: the numpy runtime decodes with it too).

:class:`TargetCodec` maps raw parameters S = [m, n1, n2, n3, M, N1, N2, N3, a, b] to [0, 1]
per the preset's sampling bounds (min-max; optionally log-space for the six exponents, where
n = 15 vs 20 matters and n = 100 vs 105 does not), and back. Parameters that are constant in
the preset map to 0, decode to their constant and are excluded from the losses.
"""
from __future__ import annotations

import numpy as np

from .params import EXPONENT_IDX, MAX_SYMMETRY, N_PARAMS, Preset, get_preset
from .supershape import _is_torch, _torch

__all__ = ["TargetCodec", "symmetry_support"]


class TargetCodec:
    """Normalise raw supershape parameters to [0, 1] per a preset's bounds, and back.

    ``u = (v - lo) / (hi - lo)``, or for the exponents when ``log_exponents``
    ``u = (log v - log lo) / (log hi - log lo)``. Constant parameters (lo == hi) give u = 0 and
    decode to lo. Works on numpy arrays and torch tensors (differentiable), returning the same kind.

    Parameters
    ----------
    preset : name or :class:`regpn.params.Preset`
    log_exponents : log-space coding of n1, n2, n3, N1, N2, N3

    Attributes
    ----------
    lo, hi : (10,) float64 bounds
    mask : (10,) bool, True for the parameters that vary (the ones the losses use)
    log_mask : (10,) bool, True where the log coding applies
    """

    def __init__(self, preset: str | Preset = "paper", log_exponents: bool = False):
        self.preset = preset if isinstance(preset, Preset) else get_preset(preset)
        b = self.preset.bounds_array()
        self.lo, self.hi = b[:, 0].copy(), b[:, 1].copy()
        self.mask = self.hi > self.lo
        self.log_mask = np.zeros(N_PARAMS, dtype=bool)
        if log_exponents:
            self.log_mask[list(EXPONENT_IDX)] = True
            self.log_mask &= self.mask  # a constant decodes to lo itself, never through exp
        self.log_exponents = log_exponents
        # coded bounds and span (span 1 for constants: u = (v - lo) * 0 handled via mask)
        self._clo = np.where(self.log_mask, np.log(self.lo), self.lo)
        chi = np.where(self.log_mask, np.log(self.hi), self.hi)
        self._span = np.where(self.mask, chi - self._clo, 1.0)

    def __repr__(self) -> str:
        return f"TargetCodec({self.preset.name!r}, log_exponents={self.log_exponents})"

    def encode(self, raw):
        """Raw parameters -> normalised values.

        Shapes: (..., 10) -> (..., 10); constant parameters -> 0.
        """
        clo, span, mask, log_mask = self._consts(raw)
        if _is_torch(raw):
            torch = _torch()
            v = torch.where(log_mask, torch.log(raw.clamp_min(1e-12)), raw)
            return torch.where(mask, (v - clo) / span, torch.zeros_like(v))
        raw = np.asarray(raw, dtype=np.float64)
        v = np.where(log_mask, np.log(np.maximum(raw, 1e-12)), raw)
        return np.where(mask, (v - clo) / span, 0.0)

    def decode(self, norm, clamp: bool = True):
        """Normalised values -> raw parameters; ``clamp`` first clips u to [0, 1] (the preset's support).

        Shapes: (..., 10) -> (..., 10); constant parameters -> their constant.
        """
        clo, span, mask, log_mask = self._consts(norm)
        if _is_torch(norm):
            u = norm.clamp(0.0, 1.0) if clamp else norm
            v = clo + u * span
            torch = _torch()
            v = torch.where(log_mask, torch.exp(v), v)
            return torch.where(mask, v, clo.expand_as(v))
        u = np.asarray(norm, dtype=np.float64)
        u = np.clip(u, 0.0, 1.0) if clamp else u
        v = clo + u * span
        v = np.where(log_mask, np.exp(v), v)
        return np.where(mask, v, np.broadcast_to(self.lo, v.shape))

    def mask_tensor(self, like):
        """:attr:`mask` as a bool tensor on the tensor ``like``'s device. Shapes: -> (10,)"""
        return _torch().as_tensor(self.mask, device=like.device)

    def _consts(self, x):
        if _is_torch(x):
            kw = dict(dtype=x.dtype, device=x.device)
            torch = _torch()
            return (torch.as_tensor(self._clo, **kw), torch.as_tensor(self._span, **kw),
                    torch.as_tensor(self.mask, device=x.device), torch.as_tensor(self.log_mask, device=x.device))
        return self._clo, self._span, self.mask, self.log_mask


def symmetry_support(lo: float, hi: float, n_classes: int = MAX_SYMMETRY) -> np.ndarray:
    """Classes whose value (class + 1) lies in the preset's [lo, hi].

    Shapes: -> (n_classes,) bool
    """
    values = np.arange(1, n_classes + 1)
    support = (values >= np.ceil(lo - 1e-9)) & (values <= np.floor(hi + 1e-9))
    if not support.any():
        raise ValueError(f"no symmetry class in [{lo}, {hi}] (classes are 1..{n_classes})")
    return support
