"""Labelled inside/outside samples from an oriented scan: a cheap objective that tracks IoU.

For each scan point p with outward normal n, ``p + eps n`` is outside and ``p - eps n`` inside. ``eps``
adapts: at least 3x the estimated noise sigma, at most 0.45x the local gap in front of the point (for the
outside sample) or the local wall behind it (for the inside sample), so thin walls and narrow slots keep
correct labels. Uniform samples in the (slightly enlarged) bounding box are labelled by a vote of the 5
nearest points' normals.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from regpn.threads import budget

__all__ = ["LabelledSamples", "labelled_samples", "base_epsilon"]


@dataclass(frozen=True, eq=False)
class LabelledSamples:
    """points (S, 3); inside (S,) bool; weight (S,) float; n_surface: the first n_surface samples are the
    offset pairs (outside block first, then inside block); eps (M,) the offsets used per scan point."""

    points: np.ndarray
    inside: np.ndarray
    weight: np.ndarray
    n_surface: int
    eps: np.ndarray


def base_epsilon(noise_sigma: float, spacing: float, diag: float) -> float:
    """The global offset before the local wall-thickness clip: max(3 sigma, spacing, 0.2 % diag), capped
    at 2 % of the diagonal."""
    return float(min(max(3.0 * noise_sigma, spacing, 2e-3 * diag), 0.02 * diag))


def labelled_samples(points, normals, *, noise_sigma: float, spacing: float | None = None,
                     n_surface: int = 12000, n_volume: int = 16000, volume_weight: float = 1.0,
                     eps: float | None = None, seed: int = 0) -> LabelledSamples:
    """Build the labelled sample set of a scan.

    Parameters
    ----------
    points, normals : scan points and unit outward normals.
    noise_sigma, spacing : estimated noise and point spacing (scan units).
    n_surface : scan points used for offset pairs (random subset when there are more).
    n_volume : uniform samples in the bounding box enlarged by 2 %.
    eps : fixed global offset (scan units) instead of :func:`base_epsilon` (still clipped locally).

    Shapes: points (N, 3), normals (N, 3) -> LabelledSamples with S = 2 min(N, n_surface) + n_volume
    """
    rng = np.random.default_rng(seed)
    P = np.asarray(points, float)
    Nn = np.asarray(normals, float)
    lo, hi = P.min(0), P.max(0)
    diag = float(np.linalg.norm(hi - lo))
    if spacing is None:
        spacing = float(np.median(cKDTree(P).query(P, k=2)[0][:, 1]))
    eps0 = base_epsilon(noise_sigma, spacing, diag) if eps is None else float(eps)
    tree = cKDTree(P)
    sel = np.sort(rng.choice(len(P), n_surface, replace=False)) if len(P) > n_surface else np.arange(len(P))
    front, behind = _local_gaps(P, Nn, sel, tree, 2.5 * eps0, max(noise_sigma, 0.25 * spacing))
    eps_out = np.clip(0.45 * front, 0.2 * eps0, eps0)
    eps_in = np.clip(0.45 * behind, 0.2 * eps0, eps0)
    out_pts = P[sel] + eps_out[:, None] * Nn[sel]
    in_pts = P[sel] - eps_in[:, None] * Nn[sel]
    pad = 0.02 * (hi - lo) + 1e-9
    vol = rng.uniform(lo - pad, hi + pad, size=(n_volume, 3))
    vol_in = _normal_vote(vol, P, Nn, tree, k=5)
    pts = np.concatenate([out_pts, in_pts, vol])
    inside = np.concatenate([np.zeros(len(sel), bool), np.ones(len(sel), bool), vol_in])
    weight = np.concatenate([np.ones(2 * len(sel)), np.full(n_volume, float(volume_weight))])
    return LabelledSamples(points=pts, inside=inside, weight=weight, n_surface=2 * len(sel),
                           eps=np.minimum(eps_out, eps_in))


def _local_gaps(P, Nn, sel, tree, radius, noise):
    """Distance along +n to the nearest facing surface (front) and along -n to the opposite wall (behind),
    from neighbours within ``radius`` whose normals oppose the point's; ``inf`` where none."""
    sub = cKDTree(P[sel])
    pairs = sub.sparse_distance_matrix(tree, radius, output_type="coo_matrix")
    i, j = pairs.row, pairs.col
    n_i = Nn[sel][i]
    opposite = np.einsum("ij,ij->i", n_i, Nn[j]) < -0.3
    along = np.einsum("ij,ij->i", P[j] - P[sel][i], n_i)
    front = np.full(len(sel), np.inf)
    behind = np.full(len(sel), np.inf)
    f = opposite & (along > 2 * noise)
    np.minimum.at(front, i[f], along[f])
    b = opposite & (along < -2 * noise)
    np.minimum.at(behind, i[b], -along[b])
    return front, behind


def _normal_vote(X, P, Nn, tree, k=5):
    """Inside where most of the k nearest scan points see X behind their surface ((q - x) . n > 0)."""
    _, idx = tree.query(X, k=k, workers=budget())
    d = np.einsum("skj,skj->sk", P[idx] - X[:, None, :], Nn[idx])
    return np.sum(np.sign(d), axis=1) > 0
