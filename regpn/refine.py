"""Geometric refinement of supershape parameters on a cloud: batched Levenberg-Marquardt.

Several (m, M) class pairs per cloud are refined at once (REGRESSION_NOTES.md: top-k x k pairs, keep the
lowest residual). The free parameters are the exponents in log space (clipped to the preset's bounds,
slightly widened) and a, b when the preset varies them; m and M stay fixed per candidate. The residual is the
radial distance d = R(P) - |P| of the cloud's points under the candidate shape (regpn.supershape).

numpy inside (float64), so the torch-free runtime (:mod:`regpn.runtime`) and the torch predictor share it;
tensors in give tensors out.
"""
from __future__ import annotations

import numpy as np

from . import supershape as ss
from .params import EXPONENT_IDX, SCALE_IDX, Preset
from .supershape import _is_torch, _torch


def _np(x) -> np.ndarray:
    """float64 numpy copy of an array or (CPU) tensor."""
    return np.array(x.detach().cpu().numpy() if _is_torch(x) else x, dtype=np.float64)


def _like(x: np.ndarray, ref, dtype=None):
    """``x`` as the kind of ``ref``: a tensor (of ``dtype``, default ref's) for a tensor, else numpy."""
    if _is_torch(ref):
        return _torch().from_numpy(np.ascontiguousarray(x)).to(ref.dtype if dtype is None else dtype)
    return x if dtype is None else x.astype(dtype)


def refine(points, init, preset: Preset, *, iters: int = 12, max_points: int = 256,
           fd_step: float = 1e-4):
    """Refine K candidate parameter vectors per cloud (numpy float64 inside; torch in gives torch out).

    Shapes: points (B, N, 3), init (B, K, 10) -> params (B, K, 10), rms residual (B, K), both of init's kind
    and dtype. Deterministic: the point subset is the first ``max_points`` points (callers pass shuffled clouds).
    """
    pts = _np(points[:, :max_points])
    base = _np(init)
    B, K, _ = base.shape
    bounds = np.asarray(preset.bounds_array(), dtype=np.float64)
    const = np.asarray(preset.constant_mask())
    free = [i for i in EXPONENT_IDX + SCALE_IDX if not bool(const[i])]
    # exponents in log space, a/b linear; box constraints by clipping
    logi = [j for j, i in enumerate(free) if i in EXPONENT_IDX]
    lo, hi = bounds[free, 0].copy(), bounds[free, 1].copy()
    lo[logi], hi[logi] = np.log(lo[logi] * 0.8), np.log(hi[logi] * 1.25)
    x = base[..., free].copy()
    x[..., logi] = np.log(np.maximum(x[..., logi], 1e-3))
    x = np.maximum(np.minimum(x, hi), lo)
    P = pts[:, None]                                          # (B, 1, N, 3)

    def residual(xv: np.ndarray) -> np.ndarray:              # xv (..., B, K, F) -> (..., B, K, N)
        full = np.broadcast_to(base, (*xv.shape[:-1], 10)).copy()
        v = xv.copy()
        v[..., logi] = np.exp(v[..., logi])
        full[..., free] = v
        return ss.radial_distance(P, full[..., None, :])

    lam = np.full((B, K), 1e-2)
    r = residual(x)
    cost = (r ** 2).mean(-1)
    eye = np.eye(len(free))
    for _ in range(iters):
        # forward-difference Jacobian, all F directions in one batched evaluation
        xs = x[None] + (eye * fd_step)[:, None, None, :]      # (F, B, K, F)
        J = (residual(xs) - r[None]) / fd_step                # (F, B, K, N)
        J = J.transpose(1, 2, 3, 0)                           # (B, K, N, F)
        JtJ = J.swapaxes(-1, -2) @ J
        Jtr = (J.swapaxes(-1, -2) @ r[..., None])[..., 0]
        diag = np.maximum(np.diagonal(JtJ, axis1=-2, axis2=-1), 1e-12)
        A = JtJ + lam[..., None, None] * (diag[..., None] * eye)
        delta = np.linalg.solve(A, -Jtr[..., None])[..., 0]
        x_new = np.maximum(np.minimum(x + delta, hi), lo)
        r_new = residual(x_new)
        cost_new = (r_new ** 2).mean(-1)
        better = cost_new < cost
        x = np.where(better[..., None], x_new, x)
        r = np.where(better[..., None], r_new, r)
        cost = np.where(better, cost_new, cost)
        lam = np.clip(np.where(better, lam / 3, lam * 4), 1e-7, 1e7)
    out = base.copy()
    v = x.copy()
    v[..., logi] = np.exp(v[..., logi])
    out[..., free] = v
    kind = init if _is_torch(init) else np.asarray(init)
    return _like(out, kind), _like(np.sqrt(cost), kind)


def posterior_score(rms, log_prior=None, n_points: int | None = None):
    """The score :func:`select_best` minimises (see there), numpy float64.

    Shapes: rms (B, K), log_prior (B, K) -> (B, K)
    """
    if log_prior is None:
        return _np(rms)
    if n_points is None:
        raise ValueError("select_best: n_points is needed with log_prior")
    # n log(rms^2) as 2 n log(rms): squaring a clamped 1e-300 would underflow to log(0)
    return 2.0 * n_points * np.log(np.maximum(_np(rms), 1e-300)) - 2.0 * _np(log_prior)


def refine_and_select(points, init, preset: Preset, log_prior, *, iters: int = 12, keep: int = 3,
                      polish_iters: int = 18, max_points: int = 256):
    """Refine all K candidates ``iters`` steps, continue the ``keep`` best (posterior score) for
    ``polish_iters`` more, and return the best of those.

    Why two stages: with 12 steps for all 9 candidates the right (m, M) pair was among them for every one
    of 300 clean test clouds, yet 4 picked a wrong pair because the right one had not converged; 30 steps
    for all picks right on all 300 but cost 2.5x. The second stage gives the 30 steps only to the three
    front-runners (measured on the same 300 clouds, shipped weights: clean 0.987 -> 1.000, 30 % missing
    0.970 -> 0.990 symmetry accuracy; noise sigma 1 % 0.933 -> 0.923, i.e. within 3 clouds).

    Shapes: points (B, N, 3), init (B, K, 10), log_prior (B, K) -> params (B, 10), rms (B,)
    """
    n = min(max_points, points.shape[1])
    params, rms = refine(points, _np(init), preset, iters=iters, max_points=max_points)
    lp = _np(log_prior)
    if polish_iters:
        if keep and keep < params.shape[1]:  # only the front-runners go on
            idx = np.argsort(posterior_score(rms, lp, n), axis=1, kind="stable")[:, :keep]
            params = np.take_along_axis(params, idx[..., None], axis=1)
            lp = np.take_along_axis(lp, idx, axis=1)
        params, rms = refine(points, params, preset, iters=polish_iters, max_points=max_points)
    return select_best(_like(params, init), rms, log_prior=lp, n_points=n)


def select_best(params, rms, *, log_prior=None, n_points: int | None = None):
    """Best candidate per cloud.

    Without ``log_prior``: the lowest residual. With it: the highest posterior under Gaussian residuals
    whose variance is profiled out, i.e. the lowest ``n_points * log(rms**2) - 2 * log_prior`` (the
    network's class probabilities as the prior). On clean clouds the residual term dominates (right and
    wrong (m, M) pairs differ by orders of magnitude); under noise, where a wrong pair can fit nearly as
    well, the prior breaks near-ties: measured on 150 clouds at noise sigma 1 % of the diagonal, 9
    candidates, the right pair among them in all: lowest residual 0.827, posterior 0.867 symmetry
    accuracy (2 %: 0.61 -> 0.68; clean: 0.98 both).

    Shapes: params (B, K, 10), rms (B, K), log_prior (B, K) -> (B, 10), (B,): numpy float64, or float64
    tensors when ``params`` is a tensor.
    """
    k = np.argmin(posterior_score(rms, log_prior, n_points), axis=1)
    ar = np.arange(len(k))
    best, r = _np(params)[ar, k], _np(rms)[ar, k]
    if _is_torch(params):
        torch = _torch()
        return torch.from_numpy(best), torch.from_numpy(r)
    return best, r


def candidates_from_pairs(base, pairs) -> np.ndarray:
    """Copies of each cloud's predicted parameters with (m, M) replaced by each candidate pair (numpy float64).

    Shapes: base (B, 10), pairs (B, K, 2) -> (B, K, 10).
    """
    base, pairs = _np(base), _np(pairs)
    out = np.repeat(base[:, None, :], pairs.shape[1], axis=1)
    out[..., 0] = pairs[..., 0]
    out[..., 4] = pairs[..., 1]
    return out
