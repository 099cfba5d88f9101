"""The meridian profile of a cloud under a predicted section: what the symmetry head of ``regpn_plus`` reads.

A supershape point is ``(r1(θ) cosθ · r2(φ) cosφ, r1(θ) sinθ · r2(φ) cosφ, r2(φ) sinφ)``, so dividing the distance
from the z axis by the section radius ``r1(θ)`` (θ = atan2(y, x)) puts every point on the 2D meridian curve
``r2(φ) (cosφ, sinφ)``. With the network's section (m, n1, n2, n3, a, b; m is right on 99.9 % of fresh clouds)
the whole cloud, not one local neighbourhood, shows the meridian radius against φ, and that curve is what tells
M = 1 from M = 2 (they differ by ~1 % of the radius near the poles; the backbone's M head confuses them).

:func:`meridian_profile` is that curve as ``bins`` mean log radii over |φ| in [0, π/2] (empty bins filled by linear
interpolation between their filled neighbours), centred on its mean: invariant to scale, to y / z sign flips and
to the order of the points. numpy only, float32 (the torch model and the numpy runtime share it).
"""
from __future__ import annotations

import numpy as np

from .params import IDX
from .supershape import log_superformula

__all__ = ["meridian_profile", "PROFILE_BINS"]

#: Bins of the profile the shipped default weights' head reads.
PROFILE_BINS = 32


def meridian_profile(points: np.ndarray, params: np.ndarray, bins: int = PROFILE_BINS, *,
                     azimuth: np.ndarray | None = None, rho: np.ndarray | None = None) -> np.ndarray:
    """Mean log meridian radius per |φ| bin of each cloud, under each cloud's section parameters.

    Evaluated in float32 (the points are rounded to it). ``azimuth`` = atan2(y, x) and ``rho`` = hypot(x, y) of
    those float32 points may be passed when the caller has them (the numpy runtime's meridian features).

    Shapes: points (B, N, 3), params (B, 10), azimuth, rho (B, N) -> (B, bins) float32
    """
    x = np.asarray(points, dtype=np.float32)
    p = np.asarray(params, dtype=np.float32)
    B, N = x.shape[:2]
    theta = np.arctan2(x[..., 1], x[..., 0]) if azimuth is None else np.asarray(azimuth, dtype=np.float32)
    rho = np.hypot(x[..., 0], x[..., 1]) if rho is None else np.asarray(rho, dtype=np.float32)
    col = {k: p[:, IDX[k], None] for k in ("m", "n1", "n2", "n3", "a", "b")}
    with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
        log_r1 = log_superformula(theta, col["m"], col["n1"], col["n2"], col["n3"], col["a"], col["b"],
                                  dtype=np.float32)
        log_r1 = np.clip(np.nan_to_num(log_r1, nan=0.0), -50.0, 50.0)  # float32 holds e^50
        u = rho * np.exp(-log_r1)
        v = np.abs(x[..., 2])
        phi = np.arctan2(v, u)  # [0, pi/2]
        log_r = np.log(np.hypot(u, v))
    log_r = np.where(np.isfinite(log_r), log_r, 0.0)
    b = np.minimum((phi * np.float32(2.0 * bins / np.pi)).astype(np.int64), bins - 1)
    flat = (b + bins * np.arange(B)[:, None]).ravel()
    count = np.bincount(flat, minlength=B * bins).reshape(B, bins)
    total = np.bincount(flat, weights=log_r.ravel(), minlength=B * bins).reshape(B, bins)
    mean = total / np.maximum(count, 1)
    prof = _fill_empty(mean, count > 0)
    return (prof - prof.mean(axis=1, keepdims=True)).astype(np.float32)


def _fill_empty(values: np.ndarray, filled: np.ndarray) -> np.ndarray:
    """Empty bins linearly interpolated between the nearest filled bins of their row (the end ones copied).

    Shapes: values, filled (B, K) -> (B, K)
    """
    B, K = values.shape
    k = np.arange(K)
    if filled.all():
        return values
    any_filled = filled.any(axis=1)
    left = np.maximum.accumulate(np.where(filled, k, -1), axis=1)             # last filled at or before
    right = np.minimum.accumulate(np.where(filled, k, K)[:, ::-1], axis=1)[:, ::-1]  # first filled at/after
    left_ok, right_ok = left >= 0, right < K
    li, ri = np.clip(left, 0, K - 1), np.clip(right, 0, K - 1)
    lv, rv = np.take_along_axis(values, li, 1), np.take_along_axis(values, ri, 1)
    span = np.maximum(ri - li, 1)
    w = np.where(left_ok & right_ok, (k - li) / span, np.where(left_ok, 0.0, 1.0))
    out = (1.0 - w) * lv + w * rv
    out = np.where(filled, values, out)
    return np.where(any_filled[:, None], out, 0.0)
