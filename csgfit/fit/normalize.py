"""Normalize a point cluster into the frame the supershape regressor and the fitter work in.

The frame is the cluster's PCA frame (axes sorted by decreasing variance, right-handed, signs fixed
deterministically), centred on the middle of the cluster's bounding box in that frame, with per-axis
half-extents as scale. ``resample`` brings a cluster to a fixed size by farthest point sampling.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["Normalized", "normalize_cluster", "denormalize", "pca_frame", "resample"]

_TINY = 1e-12


@dataclass(frozen=True)
class Normalized:
    """A cluster in its normalized frame: ``points_local = R^T (p - centre) / divisor``.

    Attributes
    ----------
    points_local : (N, 3) points in the normalized frame.
    normals_local : (N, 3) unit normals in that frame, or None.
    centre : (3,) world position of the frame origin (bbox centre in the PCA frame).
    rotation : (3, 3) columns are the PCA axes in world coordinates; det = +1.
    scale : (3,) per-axis half-extents of the cluster along the PCA axes (world units).
    divisor : (3,) what the coordinates were divided by: ``scale`` (per-axis) or ``max(scale)`` x 3
        (isotropic).
    """

    points_local: np.ndarray
    normals_local: np.ndarray | None
    centre: np.ndarray
    rotation: np.ndarray
    scale: np.ndarray
    divisor: np.ndarray

    @property
    def isotropic(self) -> bool:
        return bool(np.all(self.divisor == self.divisor[0]))

    def to_world(self, points_local) -> np.ndarray:
        """Map normalized-frame points back to world coordinates.

        Shapes: (..., 3) -> (..., 3)
        """
        return denormalize(points_local, self)

    def to_local(self, points) -> np.ndarray:
        """Map world points into the normalized frame.

        Shapes: (..., 3) -> (..., 3)
        """
        p = np.asarray(points, dtype=np.float64)
        return ((p - self.centre) @ self.rotation) / self.divisor


def pca_frame(points) -> np.ndarray:
    """Right-handed PCA frame of a point set with deterministic axis signs.

    Columns are the principal axes by decreasing variance. The sign of the first two axes is chosen so
    that the third central moment along the axis is positive (the heavier tail on the + side); when that
    is ~0 (symmetric clusters), so that the axis' largest-magnitude component is positive. The third
    axis is their cross product (det = +1).

    Shapes: points (N, 3) -> (3, 3)
    """
    p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    if len(p) < 2:
        return np.eye(3)
    c = p - p.mean(0)
    cov = c.T @ c / len(p)
    w, v = np.linalg.eigh(cov)
    v = v[:, np.argsort(-w, kind="stable")]
    spread = np.sqrt(max(float(w.max()), _TINY))
    for k in range(2):
        proj = c @ v[:, k]
        skew = float(np.mean(proj ** 3)) / spread ** 3
        if abs(skew) > 1e-6:
            sign = np.sign(skew)
        else:
            sign = np.sign(v[np.argmax(np.abs(v[:, k])), k])
        v[:, k] *= sign if sign != 0 else 1.0
    v[:, 2] = np.cross(v[:, 0], v[:, 1])
    return v


def normalize_cluster(points, normals=None, *, isotropic: bool = False,
                      rotation: np.ndarray | None = None) -> Normalized:
    """Centre, rotate into the PCA frame and scale a cluster.

    Parameters
    ----------
    points : array_like, world coordinates.
    normals : array_like, optional, unit normals of the points.
    isotropic : bool
        Divide every axis by the largest half-extent (keeps the cluster's aspect ratio, as the
        regressor's training data has it) instead of by each axis' own half-extent.
    rotation : (3, 3), optional
        Use this frame instead of the PCA frame (e.g. a frame from detected planes).

    Shapes: points (N, 3), normals (N, 3) -> Normalized with points_local (N, 3)
    """
    p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    R = pca_frame(p) if rotation is None else np.asarray(rotation, dtype=np.float64)
    q = p @ R
    lo, hi = (q.min(0), q.max(0)) if len(q) else (np.zeros(3), np.zeros(3))
    mid = 0.5 * (lo + hi)
    scale = np.maximum(0.5 * (hi - lo), _TINY)
    divisor = np.full(3, scale.max()) if isotropic else scale.copy()
    centre = R @ mid
    local = (q - mid) / divisor
    nl = None
    if normals is not None:
        n = np.asarray(normals, dtype=np.float64).reshape(-1, 3) @ R
        n = n * divisor  # normals transform with the inverse transpose of the (diagonal) scaling
        nl = n / np.maximum(np.linalg.norm(n, axis=1, keepdims=True), _TINY)
    return Normalized(points_local=local, normals_local=nl, centre=centre, rotation=R, scale=scale,
                      divisor=divisor)


def denormalize(points_local, norm: Normalized) -> np.ndarray:
    """Inverse of :func:`normalize_cluster`: ``p = R (divisor * q) + centre``.

    Shapes: (..., 3) -> (..., 3)
    """
    q = np.asarray(points_local, dtype=np.float64)
    return (q * norm.divisor) @ norm.rotation.T + norm.centre


def resample(points, n: int = 512, seed: int = 0, *, return_index: bool = False):
    """Bring a point set to exactly ``n`` points by farthest point sampling.

    The start point is drawn with ``seed``; with fewer than ``n`` points, all are kept and the rest is
    filled by seeded repetition. Deterministic for a given seed.

    Shapes: points (N, 3) -> (n, 3) [, indices (n,) int64 into points]
    """
    p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    if n <= 0:
        raise ValueError(f"resample needs n >= 1, got {n}")
    if len(p) == 0:
        raise ValueError("resample got an empty point set")
    rng = np.random.default_rng(seed)
    if len(p) <= n:
        extra = rng.integers(0, len(p), size=n - len(p))
        idx = np.concatenate([np.arange(len(p)), extra]).astype(np.int64)
    else:
        idx = farthest_point_indices(p, n, start=int(rng.integers(len(p))))
    return (p[idx], idx) if return_index else p[idx]


def farthest_point_indices(points: np.ndarray, n: int, start: int = 0) -> np.ndarray:
    """Indices of ``n`` farthest-point samples of ``points`` starting at ``start`` (numpy, O(N n)).

    Shapes: points (N, 3) -> (n,) int64
    """
    from regpn.index_ops import farthest_point_sample  # the same loop, batched (one cloud here)

    p = np.ascontiguousarray(np.asarray(points, dtype=np.float64).reshape(1, -1, 3))
    return farthest_point_sample(p, int(n), start=int(start))[0]
