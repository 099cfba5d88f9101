"""Clouds for a predictor: float32 batches of the model's point count (seeded subsets or repeats)."""
from __future__ import annotations

import numpy as np

__all__ = ["resample_clouds", "prepare_clouds"]


def resample_clouds(clouds: np.ndarray, n_points: int, seed: int) -> np.ndarray:
    """Clouds of another point count as ``n_points``: a seeded random subset, or all points and random repeats.

    Shapes: (B, N, 3) -> (B, n_points, 3)
    """
    B, N, _ = clouds.shape
    if N == n_points:
        return clouds
    rng = np.random.default_rng(seed)
    idx = np.stack([rng.permutation(N)[:n_points] if N >= n_points
                    else np.concatenate([rng.permutation(N), rng.integers(0, N, n_points - N)])
                    for _ in range(B)])
    return np.take_along_axis(clouds, idx[..., None], axis=1)


def prepare_clouds(clouds, n_points: int, seed: int, *, allow_single: bool = True) -> tuple[np.ndarray, bool]:
    """float32 clouds (B, n_points, 3) for a predictor, and whether one cloud (N, 3) came in.

    Raises ValueError for any other shape (and for one cloud without ``allow_single``).
    """
    arr = np.asarray(clouds, dtype=np.float32)
    single = arr.ndim == 2 and allow_single
    if single:
        arr = arr[None]
    if arr.ndim != 3 or arr.shape[-1] != 3:
        raise ValueError(f"clouds must have shape (B, N, 3), got {arr.shape}")
    return resample_clouds(arr, n_points, seed), single
