"""Geometric refinement of supershape parameters on a cloud: batched Levenberg-Marquardt in torch.

Several (m, M) class pairs per cloud are refined at once (REGRESSION_NOTES.md: top-k x k pairs, keep the
lowest residual). The free parameters are the exponents in log space (clipped to the preset's bounds,
slightly widened) and a, b when the preset varies them; m and M stay fixed per candidate. The residual is the
radial distance d = R(P) - |P| of the cloud's points under the candidate shape (regpn.supershape).
"""
from __future__ import annotations

import numpy as np
import torch

from . import supershape as ss
from .params import EXPONENT_IDX, SCALE_IDX, Preset


def refine(points: torch.Tensor, init: torch.Tensor, preset: Preset, *, iters: int = 12,
           max_points: int = 256, fd_step: float = 1e-4) -> tuple[torch.Tensor, torch.Tensor]:
    """Refine K candidate parameter vectors per cloud.

    Shapes: points (B, N, 3), init (B, K, 10) -> params (B, K, 10), rms residual (B, K).
    Deterministic: the point subset is the first ``max_points`` points (callers pass shuffled clouds).
    """
    dt = torch.float64
    pts = points[:, :max_points].to(dt)
    B, K, _ = init.shape
    bounds = torch.as_tensor(preset.bounds_array(), dtype=dt)
    const = torch.as_tensor(preset.constant_mask())
    free = [i for i in EXPONENT_IDX + SCALE_IDX if not bool(const[i])]
    # exponents in log space, a/b linear; box constraints by clipping
    logi = [j for j, i in enumerate(free) if i in EXPONENT_IDX]
    lo = bounds[free, 0].clone(); hi = bounds[free, 1].clone()
    lo[logi], hi[logi] = torch.log(lo[logi] * 0.8), torch.log(hi[logi] * 1.25)
    base = init.to(dt).clone()
    x = base[..., free].clone()
    x[..., logi] = torch.log(x[..., logi].clamp_min(1e-3))
    x = torch.maximum(torch.minimum(x, hi), lo)
    P = pts[:, None].expand(B, K, *pts.shape[1:])          # (B, K, N, 3)

    def residual(xv: torch.Tensor) -> torch.Tensor:          # xv (..., B, K, F) -> (..., B, K, N)
        full = base.expand(*xv.shape[:-1], 10).clone()
        v = xv.clone()
        v[..., logi] = torch.exp(v[..., logi])
        full[..., free] = v
        return ss.radial_distance(P, full[..., None, :])

    lam = torch.full((B, K), 1e-2, dtype=dt)
    r = residual(x)
    cost = (r ** 2).mean(-1)
    eye = torch.eye(len(free), dtype=dt)
    for _ in range(iters):
        # forward-difference Jacobian, all F directions in one batched evaluation
        steps = eye * fd_step                                  # (F, F)
        xs = x[None] + steps[:, None, None, :]                 # (F, B, K, F)
        J = (residual(xs) - r[None]) / fd_step                 # (F, B, K, N)
        J = J.permute(1, 2, 3, 0)                              # (B, K, N, F)
        JtJ = J.transpose(-1, -2) @ J
        Jtr = (J.transpose(-1, -2) @ r[..., None])[..., 0]
        A = JtJ + lam[..., None, None] * (torch.diagonal(JtJ, dim1=-2, dim2=-1).clamp_min(1e-12)[..., None] * eye)
        delta = torch.linalg.solve(A, -Jtr[..., None])[..., 0]
        x_new = torch.maximum(torch.minimum(x + delta, hi), lo)
        r_new = residual(x_new)
        cost_new = (r_new ** 2).mean(-1)
        better = cost_new < cost
        x = torch.where(better[..., None], x_new, x)
        r = torch.where(better[..., None], r_new, r)
        cost = torch.where(better, cost_new, cost)
        lam = torch.where(better, lam / 3, lam * 4).clamp(1e-7, 1e7)
    out = base.clone()
    v = x.clone()
    v[..., logi] = torch.exp(v[..., logi])
    out[..., free] = v
    return out.to(init.dtype), torch.sqrt(cost).to(init.dtype)


def posterior_score(rms: torch.Tensor, log_prior: torch.Tensor | None = None,
                    n_points: int | None = None) -> torch.Tensor:
    """The score :func:`select_best` minimises (see there). Shapes: rms (B, K), log_prior (B, K) -> (B, K)."""
    if log_prior is None:
        return rms
    if n_points is None:
        raise ValueError("select_best: n_points is needed with log_prior")
    # n log(rms^2) as 2 n log(rms): squaring a clamped 1e-300 would underflow to log(0)
    return 2.0 * n_points * torch.log(rms.double().clamp_min(1e-300)) - 2.0 * log_prior.double()


def refine_and_select(points: torch.Tensor, init: torch.Tensor, preset: Preset, log_prior: torch.Tensor, *,
                      iters: int = 12, keep: int = 3, polish_iters: int = 18,
                      max_points: int = 256) -> tuple[torch.Tensor, torch.Tensor]:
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
    params, rms = refine(points, init, preset, iters=iters, max_points=max_points)
    lp = log_prior.double()
    if polish_iters:
        if keep and keep < init.shape[1]:  # only the front-runners go on
            idx = posterior_score(rms, lp, n).argsort(dim=1, stable=True)[:, :keep]
            params = torch.gather(params, 1, idx[..., None].expand(-1, -1, params.shape[-1]))
            lp = torch.gather(lp, 1, idx)
        params, rms = refine(points, params, preset, iters=polish_iters, max_points=max_points)
    return select_best(params.double(), rms.double(), log_prior=lp, n_points=n)


def select_best(params: torch.Tensor, rms: torch.Tensor, *, log_prior: torch.Tensor | None = None,
                n_points: int | None = None) -> tuple[torch.Tensor, torch.Tensor]:
    """Best candidate per cloud.

    Without ``log_prior``: the lowest residual. With it: the highest posterior under Gaussian residuals
    whose variance is profiled out, i.e. the lowest ``n_points * log(rms**2) - 2 * log_prior`` (the
    network's class probabilities as the prior). On clean clouds the residual term dominates (right and
    wrong (m, M) pairs differ by orders of magnitude); under noise, where a wrong pair can fit nearly as
    well, the prior breaks near-ties: measured on 150 clouds at noise sigma 1 % of the diagonal, 9
    candidates, the right pair among them in all: lowest residual 0.827, posterior 0.867 symmetry
    accuracy (2 %: 0.61 -> 0.68; clean: 0.98 both).

    Shapes: params (B, K, 10), rms (B, K), log_prior (B, K) -> (B, 10), (B,)
    """
    k = torch.argmin(posterior_score(rms, log_prior, n_points), dim=1)
    ar = torch.arange(len(k))
    return params[ar, k], rms[ar, k]


def candidates_from_pairs(base: np.ndarray | torch.Tensor, pairs: torch.Tensor) -> torch.Tensor:
    """Copies of each cloud's predicted parameters with (m, M) replaced by each candidate pair.

    Shapes: base (B, 10), pairs (B, K, 2) -> (B, K, 10).
    """
    base = torch.as_tensor(base)
    out = base[:, None, :].repeat(1, pairs.shape[1], 1)
    out[..., 0] = pairs[..., 0].to(out.dtype)
    out[..., 4] = pairs[..., 1].to(out.dtype)
    return out
