"""Spatial clustering of point sets: k-NN spacing and DBSCAN connected pieces.

Used to split a detected shape's inliers into connected surface pieces (two coplanar but separate faces
become two segments) and to group left-over points into "free" segments.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from regpn.threads import budget

__all__ = ["dbscan_clusters", "knn_spacing", "default_cluster_eps"]

# A point's 8th neighbour sits about 1.6 sample spacings away on a uniformly sampled surface; 3x that links
# a sampled face robustly (no random holes) while keeping pieces a few spacings apart separate.
_EPS_K = 8
_EPS_FACTOR = 3.0


def dbscan_clusters(points, eps: float | None = None, min_points: int = 10) -> np.ndarray:
    """Label connected pieces of a point set with DBSCAN (open3d ``cluster_dbscan``).

    Parameters
    ----------
    points : array_like
        Point coordinates.
    eps : float, optional
        Neighbourhood radius (same units as the points). Default: ``default_cluster_eps(points)``,
        3x the median distance to the 8th nearest neighbour.
    min_points : int
        Minimum neighbours (including the point itself) for a core point.

    Returns
    -------
    labels : ndarray of int64
        Cluster id per point, ``-1`` for noise. Ids are canonical: ordered by cluster size (largest first),
        ties by the smallest point index, so they do not depend on open3d's internal order.

    Shapes:
        points (N, 3) -> labels (N,)
    """
    import open3d as o3d  # lazy: keeps `import csgfit` fast

    pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    n = len(pts)
    if n == 0:
        return np.zeros(0, dtype=np.int64)
    if eps is None:
        eps = default_cluster_eps(pts)
    if n < min_points or not np.isfinite(eps) or eps <= 0:
        return np.full(n, -1, dtype=np.int64)
    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pts))
    raw = np.asarray(cloud.cluster_dbscan(eps=float(eps), min_points=int(min_points), print_progress=False),
                     dtype=np.int64)
    return canonical_labels(raw)


def knn_spacing(points, k: int = 8) -> np.ndarray:
    """Distance from each point to its k-th nearest neighbour (the point itself excluded).

    Shapes:
        points (N, 3) -> distances (N,)   (``inf`` where fewer than k other points exist)
    """
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    if len(pts) == 0:
        return np.zeros(0)
    dist, _ = cKDTree(pts).query(pts, k=k + 1, workers=budget())
    return np.asarray(dist)[:, -1] if k >= 1 else np.zeros(len(pts))


def default_cluster_eps(points, k: int = _EPS_K, factor: float = _EPS_FACTOR) -> float:
    """DBSCAN radius from the sampling density: ``factor`` x the median k-NN distance.

    Shapes:
        points (N, 3) -> float
    """
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    if len(pts) <= k:
        return float("inf")
    return float(factor * np.median(knn_spacing(pts, k)))


def canonical_labels(labels: np.ndarray) -> np.ndarray:
    """Renumber cluster ids: largest cluster 0, ties by first occurrence; ``-1`` stays noise.

    Shapes:
        labels (N,) -> (N,)
    """
    labels = np.asarray(labels, dtype=np.int64)
    out = np.full(len(labels), -1, dtype=np.int64)
    valid = labels >= 0
    if not valid.any():
        return out
    ids, first, counts = np.unique(labels[valid], return_index=True, return_counts=True)
    order = np.lexsort((first, -counts))
    remap = np.empty(ids.max() + 1, dtype=np.int64)
    remap[ids[order]] = np.arange(len(ids))
    out[valid] = remap[labels[valid]]
    return out
