"""Geometric refinement of supershape parameters on a cloud: batched Levenberg-Marquardt.

Several (m, M) class pairs per cloud are refined at once (the top k x k pairs, keeping the
lowest residual). The free parameters are the exponents in log space (clipped to the preset's bounds,
slightly widened) and a, b when the preset varies them; m and M stay fixed per candidate. The residual is the
radial distance d = R(P) - |P| of the cloud's points under the candidate shape (regpn.supershape).

One algorithm, two backends (float64 both): numpy clouds refine in numpy (the torch-free regressor,
:mod:`regpn.numpy_model`), tensors in torch (the torch predictor's batches, where torch is the faster backend;
``benchmarks/regressor.py --speed-only`` measures both).
"""
from __future__ import annotations

import numpy as np

from . import supershape as ss
from .params import EXPONENT_IDX, SCALE_IDX, Preset
from .supershape import _is_torch, _torch

#: Points per cloud the predictors' refinement uses (the first ones; clouds come in random order).
REFINE_POINTS = 256


def _np(x) -> np.ndarray:
    """float64 numpy copy of an array or (CPU) tensor."""
    return np.array(x.detach().cpu().numpy() if _is_torch(x) else x, dtype=np.float64)


class _Numpy:
    """The array operations :func:`refine` needs, numpy float64."""

    log, exp, sqrt, maximum, minimum, where = np.log, np.exp, np.sqrt, np.maximum, np.minimum, np.where
    solve = staticmethod(np.linalg.solve)

    @staticmethod
    def array(x):
        return _np(x)

    @staticmethod
    def eye(n):
        return np.eye(n)

    @staticmethod
    def full(shape, v):
        return np.full(shape, v)

    @staticmethod
    def tile_as(x, shape):  # a writable copy of x broadcast to shape
        return np.broadcast_to(x, shape).copy()

    @staticmethod
    def move_first_last(J):  # (F, ...) -> (..., F)
        return np.moveaxis(J, 0, -1)

    @staticmethod
    def mT(J):
        return J.swapaxes(-1, -2)

    @staticmethod
    def diag(A):
        return np.diagonal(A, axis1=-2, axis2=-1)

    @staticmethod
    def clip(x, lo, hi):
        return np.clip(x, lo, hi)


class _Torch:
    """The same operations in torch (float64, CPU)."""

    def __init__(self):
        self.t = _torch()

    def array(self, x):
        t = self.t
        return x.detach().to(t.float64).clone() if _is_torch(x) else t.as_tensor(np.asarray(x, np.float64))

    def __getattr__(self, name):  # log, exp, sqrt, maximum, minimum, where
        return getattr(self.t, name)

    def solve(self, A, b):
        return self.t.linalg.solve(A, b)

    def eye(self, n):
        return self.t.eye(n, dtype=self.t.float64)

    def full(self, shape, v):
        return self.t.full(shape, v, dtype=self.t.float64)

    @staticmethod
    def tile_as(x, shape):
        return x.expand(*shape).clone()

    @staticmethod
    def move_first_last(J):
        return J.movedim(0, -1)

    @staticmethod
    def mT(J):
        return J.transpose(-1, -2)

    @staticmethod
    def diag(A):
        return A.diagonal(dim1=-2, dim2=-1)

    @staticmethod
    def clip(x, lo, hi):
        return x.clamp(lo, hi)


def refine(points, init, preset: Preset, *, iters: int = 12, max_points: int = 256,
           fd_step: float = 1e-4):
    """Refine K candidate parameter vectors per cloud, in torch when ``points`` is a tensor, else in numpy.

    Shapes: points (B, N, 3), init (B, K, 10) -> params (B, K, 10), rms residual (B, K), float64 of the
    points' kind. Deterministic: the point subset is the first ``max_points`` points (callers pass shuffled
    clouds).
    """
    xp = _Torch() if _is_torch(points) else _Numpy
    pts = xp.array(points[:, :max_points])
    base = xp.array(init)
    B, K, _ = base.shape
    bounds = np.asarray(preset.bounds_array(), dtype=np.float64)
    const = np.asarray(preset.constant_mask())
    free = [i for i in EXPONENT_IDX + SCALE_IDX if not bool(const[i])]
    # exponents in log space, a/b linear; box constraints by clipping
    logi = [j for j, i in enumerate(free) if i in EXPONENT_IDX]
    lo, hi = bounds[free, 0].copy(), bounds[free, 1].copy()
    lo[logi], hi[logi] = np.log(lo[logi] * 0.8), np.log(hi[logi] * 1.25)
    lo, hi = xp.array(lo), xp.array(hi)
    x = base[..., free]
    x[..., logi] = xp.log(xp.clip(x[..., logi], 1e-3, None))
    x = xp.maximum(xp.minimum(x, hi), lo)
    P = pts[:, None]                                          # (B, 1, N, 3)

    def residual(xv):                                         # xv (..., B, K, F) -> (..., B, K, N)
        full = xp.tile_as(base, (*xv.shape[:-1], 10))
        v = xv * 1.0
        v[..., logi] = xp.exp(v[..., logi])
        full[..., free] = v
        return ss.radial_distance(P, full[..., None, :])

    lam = xp.full((B, K), 1e-2)
    r = residual(x)
    cost = (r ** 2).mean(-1)
    eye = xp.eye(len(free))
    for _ in range(iters):
        # forward-difference Jacobian, all F directions in one batched evaluation
        xs = x[None] + (eye * fd_step)[:, None, None, :]      # (F, B, K, F)
        J = xp.move_first_last((residual(xs) - r[None]) / fd_step)  # (B, K, N, F)
        JtJ = xp.mT(J) @ J
        Jtr = (xp.mT(J) @ r[..., None])[..., 0]
        diag = xp.clip(xp.diag(JtJ), 1e-12, None)
        A = JtJ + lam[..., None, None] * (diag[..., None] * eye)
        delta = xp.solve(A, -Jtr[..., None])[..., 0]
        x_new = xp.maximum(xp.minimum(x + delta, hi), lo)
        r_new = residual(x_new)
        cost_new = (r_new ** 2).mean(-1)
        better = cost_new < cost
        x = xp.where(better[..., None], x_new, x)
        r = xp.where(better[..., None], r_new, r)
        cost = xp.where(better, cost_new, cost)
        lam = xp.clip(xp.where(better, lam / 3, lam * 4), 1e-7, 1e7)
    out = base * 1.0
    v = x * 1.0
    v[..., logi] = xp.exp(v[..., logi])
    out[..., free] = v
    return out, xp.sqrt(cost)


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

    Shapes: points (B, N, 3), init (B, K, 10), log_prior (B, K) -> params (B, 10), rms (B,), float64 of the
    points' kind (:func:`refine`)
    """
    n = min(max_points, points.shape[1])
    params, rms = refine(points, init, preset, iters=iters, max_points=max_points)
    lp = _np(log_prior)
    if polish_iters:
        if keep and keep < params.shape[1]:  # only the front-runners go on
            idx = np.argsort(posterior_score(rms, lp, n), axis=1, kind="stable")[:, :keep]
            params = params[np.arange(len(idx))[:, None], idx]  # numpy index arrays serve tensors too
            lp = np.take_along_axis(lp, idx, axis=1)
        params, rms = refine(points, params, preset, iters=polish_iters, max_points=max_points)
    return select_best(params, rms, log_prior=lp, n_points=n)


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
