"""Scan-like corruptions of training batches, drawn on the fly from each object's point pool.

The shipped regressor must cope with what real clusters look like: sensor noise, a side the scanner
did not see, stray points, uneven density (the robustness table of ``benchmarks/regressor.py``).
:func:`augment_batch` draws each training cloud from its object's pool (``points + pool`` surface
points written by ``regpn make-dataset --pool``) with, per object and independently:

* partial: the points beyond a random plane removed (a random fraction up to ``partial``),
* non-uniform density: points kept with weight ``exp(s * 2 * <p, d> / diag)``, s up to ``nonuniform``,
* Gaussian noise: sigma up to ``noise`` times the cloud's bounding-box diagonal,
* outliers: a random fraction up to ``outliers`` replaced by uniform points in the bounding box.

With ``flips`` every object (clean ones too) also gets random signs on y and z: exact symmetries of
a supershape in its canonical frame (r1 is even in theta, r2 in phi; checked: the radial residual of
flipped points under the true parameters stays at 7e-7, an x flip gives 2.7), so the labels stay
right and each object counts four times against over-fitting the section exponent M.

The subset is drawn by weighted sampling without replacement (Efraimidis-Spirakis keys
``log(u) / w``, top n), so every corruption is one vectorised op per batch. A fraction
``clean`` of the objects is left uncorrupted (a plain random subset of the pool).

Shapes: pool (B, P, 3) -> points (B, n, 3) corrupted, clean (B, n, 3) the same subset before
noise / outliers (the geometric loss is evaluated on these).
"""
from __future__ import annotations

from dataclasses import asdict, dataclass

import torch

__all__ = ["AugmentConfig", "augment_batch"]


@dataclass(frozen=True)
class AugmentConfig:
    clean: float = 0.4        # fraction of objects left uncorrupted
    p_each: float = 0.4       # probability of each corruption on a corrupted object (at least one applies)
    noise: float = 0.02       # max Gaussian sigma, fraction of the bbox diagonal
    partial: float = 0.35     # max fraction removed behind a random plane
    outliers: float = 0.05    # max fraction of outlier points
    nonuniform: float = 2.0   # max density-gradient strength
    flips: bool = False       # random y / z sign flips (exact symmetries), on every object

    def __post_init__(self):
        for k, v in asdict(self).items():
            if k == "flips":
                continue
            if not 0.0 <= v or (k in ("clean", "p_each", "partial", "outliers") and v > 1.0):
                raise ValueError(f"augment {k} must be in [0, 1] (noise, nonuniform: >= 0), got {v}")
        if self.partial > 0.7:
            raise ValueError("augment partial must be <= 0.7 (enough survivors to draw from)")

    @classmethod
    def from_dict(cls, d: dict | None) -> "AugmentConfig | None":
        return None if d is None else cls(**d)


def augment_batch(pool: torch.Tensor, n_points: int, cfg: AugmentConfig,
                  gen: torch.Generator) -> tuple[torch.Tensor, torch.Tensor]:
    """Corrupted and clean draws of ``n_points`` from each pool (see the module docstring).

    Shapes: pool (B, P, 3), P >= n_points / (1 - cfg.partial) -> (B, n, 3), (B, n, 3) float32
    """
    pool = pool.float()
    B, P, _ = pool.shape
    if P < n_points:
        raise ValueError(f"pool of {P} points is smaller than the {n_points} points drawn")

    def u(*shape):
        return torch.rand(*shape, generator=gen)

    corrupt = u(B) >= cfg.clean
    picks = (u(B, 4) < cfg.p_each) & corrupt[:, None]
    # a corrupted object gets at least one corruption: force a random one when none was drawn
    none = corrupt & ~picks.any(1)
    forced = torch.randint(0, 4, (B,), generator=gen)
    picks[none, forced[none]] = True
    do_partial, do_density, do_noise, do_outliers = picks.unbind(1)

    lo, hi = pool.amin(1), pool.amax(1)                     # (B, 3)
    diag = (hi - lo).norm(dim=1).clamp_min(1e-12)           # (B,)
    centre = pool.mean(1, keepdim=True)

    # per-point log-weight of the subset draw: 0 (uniform), density gradient, -inf behind the cut
    logw = torch.zeros(B, P)
    d = torch.randn(B, 3, generator=gen)
    d = d / d.norm(dim=1, keepdim=True).clamp_min(1e-12)
    proj = ((pool - centre) * d[:, None]).sum(-1)           # (B, P)
    s = u(B) * cfg.nonuniform * do_density
    logw = logw + s[:, None] * 2.0 * proj / diag[:, None]
    d2 = torch.randn(B, 3, generator=gen)
    d2 = d2 / d2.norm(dim=1, keepdim=True).clamp_min(1e-12)
    proj2 = ((pool - centre) * d2[:, None]).sum(-1)
    q = 1.0 - u(B) * cfg.partial * do_partial               # kept quantile
    thresh = _row_quantile(proj2, q)
    cut = do_partial[:, None] & (proj2 > thresh[:, None])
    # Efraimidis-Spirakis: key = log(u) / w = log(u) * exp(-logw), the largest n keys win
    key = torch.log(u(B, P).clamp_min(1e-12)) * torch.exp(-logw)
    key = key.masked_fill(cut, float("-inf"))
    sel = key.topk(n_points, dim=1).indices
    clean = torch.gather(pool, 1, sel[..., None].expand(-1, -1, 3))

    pts = clean.clone()
    sigma = u(B) * cfg.noise * diag * do_noise
    pts = pts + torch.randn(pts.shape, generator=gen) * sigma[:, None, None]
    frac = u(B) * cfg.outliers * do_outliers
    is_out = u(B, n_points) < frac[:, None]
    box = lo[:, None] + u(B, n_points, 3) * (hi - lo)[:, None]
    pts = torch.where(is_out[..., None], box, pts)
    if cfg.flips:  # drawn last, so configurations without flips keep their exact random stream
        sign = torch.ones(B, 1, 3)
        sign[:, 0, 1:] = torch.where(u(B, 2) < 0.5, -1.0, 1.0)
        pts, clean = pts * sign, clean * sign
    return pts, clean


def _row_quantile(x: torch.Tensor, q: torch.Tensor) -> torch.Tensor:
    """Per-row quantile (lower order statistic). Shapes: x (B, P), q (B,) in [0, 1] -> (B,)"""
    P = x.shape[1]
    k = (q * (P - 1)).round().long().clamp(0, P - 1)
    return x.sort(dim=1).values.gather(1, k[:, None]).squeeze(1)
