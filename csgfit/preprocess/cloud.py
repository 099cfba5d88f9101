"""Scan preprocessing: voxel down-sampling, statistical outlier removal, unit outward normals, noise level.

The output cloud is what shape detection runs on; ``kept_index`` / ``input_map`` tie it back to the input.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from pipelines.schema import defaults
from regpn.threads import budget

from csgfit.exceptions import InvalidCloudError
from csgfit.exchange.validation import check_cloud
from csgfit.preprocess.normals import estimate_normals, local_planes

__all__ = ["PreprocessConfig", "Preprocessed", "preprocess"]

_D = defaults("preprocess", "open3d_voxel")

_MIN_POINTS = 10
_BISECTION_STEPS = 8
_COUNT_TOLERANCE = 0.05
_NOISE_COS = np.cos(np.radians(30.0))
_NOISE_MIN_NEIGHBOURS = 8
_NOISE_RADIUS_SIGMAS = 10.0
_MAX_NOISE_K = 96
_NOISE_PROBES = 5000
_ROUGH_K = 10


@dataclass(frozen=True, eq=False)
class Preprocessed:
    """A cleaned, down-sampled cloud with unit outward normals.

    Attributes
    ----------
    points : ndarray (N, 3) float64
    normals : ndarray (N, 3) float64, unit length, pointing out of the part.
    diag : float
        Bounding-box diagonal of ``points`` (scan units).
    voxel_size : float
        Edge of the down-sampling voxel; 0.0 when the input was not down-sampled.
    noise_sigma : float
        Estimated surface noise (scan units): median RMS distance of a point's same-side neighbours
        (normals within 30 degrees) to their least-squares plane, corrected for the plane's 3 degrees of
        freedom, over neighbourhoods at least ~10 sigma wide (~0 on clean CAD scans; within ~5 % of the
        true sigma on the noisy public benchmark scans).
    normal_noise_deg : float
        Median angle (degrees) between a normal and the mean normal of its same-side neighbours: ~0 for
        exact CAD normals, several degrees for normals estimated on a noisy scan.
    spacing : float
        Median distance between a point and its nearest neighbour (scan units).
    kept_index : ndarray (N,) int64
        For each output point, one input point it stands for (the first input point of its voxel).
    input_map : ndarray (M,) int64
        For each input point, the output point it went into; -1 when it was removed as an outlier.
    normals_estimated : bool
        True when the normals were estimated here (no input normals).
    """

    points: np.ndarray
    normals: np.ndarray
    diag: float
    voxel_size: float
    noise_sigma: float
    normal_noise_deg: float
    spacing: float
    kept_index: np.ndarray
    input_map: np.ndarray
    normals_estimated: bool


@dataclass(frozen=True)
class PreprocessConfig:
    """Settings of :func:`preprocess`: the pipeline's ``preprocess`` keys (stage ``open3d_voxel``), defaults
    from the schema.

    target_points
        About how many points to keep. The voxel size is found by log-log secant steps on the open3d voxel
        count; clouds with at most ``target_points`` points are never re-sampled. ``<= 0`` disables.
    remove_outliers, outlier_neighbors, outlier_std
        open3d statistical outlier removal (on or off, neighbours, std ratio).
    normal_k
        Neighbours for normal estimation and orientation (grown with the noise), and the first noise pass.
    """

    target_points: int = _D["target_points"]
    normal_k: int = _D["normal_k"]
    remove_outliers: bool = _D["remove_outliers"]
    outlier_neighbors: int = _D["outlier_neighbors"]
    outlier_std: float = _D["outlier_std"]


def preprocess(points, normals=None, config: PreprocessConfig | None = None, *, seed: int = 0) -> Preprocessed:
    """Down-sample, remove outliers, and give every point a unit outward normal.

    Parameters
    ----------
    points : array_like
        Scan points.
    normals : array_like, optional
        Scan normals (any length, outward). Kept (averaged per voxel, then normalised) when given;
        otherwise estimated (:func:`csgfit.preprocess.normals.estimate_normals`: k-NN PCA over a
        noise-adapted neighbourhood, crease sharpening, minimum-spanning-tree orientation, each connected
        piece flipped to positive signed volume ``sum((p - c) . n)``).
    config : PreprocessConfig, optional
        Default: the schema's defaults.
    seed : int
        Accepted for the stage signature; every step here is deterministic.

    Returns
    -------
    Preprocessed

    Shapes:
        points (M, 3), normals (M, 3) or None -> Preprocessed with N <= M points
    """
    del seed  # deterministic procedure; kept so every stage has the same signature
    cfg = config or PreprocessConfig()
    pts, nrm = check_cloud(points, normals, min_points=_MIN_POINTS, name="points")
    pts, nrm, kept, input_map, voxel = _downsampled_inliers(pts.copy(), None if nrm is None else nrm.copy(), cfg)
    k = int(min(max(cfg.normal_k, 4), len(pts) - 1))
    tree = cKDTree(pts)
    dist, nbr = tree.query(pts, k=k + 1, workers=budget())
    pca_normals, rms = local_planes(pts, nbr)
    estimated = nrm is None
    spacing = float(np.median(dist[:, 1]))
    if estimated:
        near = nbr[:, :_ROUGH_K + 1]  # a thin wall's far side and a crease stay out of the first estimate
        near_normals, near_rms = local_planes(pts, near)
        rough = _noise_sigma(pts, near_normals, near, near_rms, oriented=False)
        nrm = estimate_normals(pts, tree, pca_normals, nbr, rough, spacing)
    else:
        nrm = _unit_given_normals(pts, nrm, pca_normals)
    # oriented normals keep the two sides of thin walls out of each other's noise neighbourhoods
    noise = _noise_level(pts, nrm, tree, nbr, dist, rms)
    lo, hi = pts.min(0), pts.max(0)
    return Preprocessed(
        points=_frozen(pts), normals=_frozen(nrm), diag=float(np.linalg.norm(hi - lo)),
        voxel_size=float(voxel), noise_sigma=noise, normal_noise_deg=_normal_noise_deg(nrm, nbr),
        spacing=spacing, kept_index=_frozen(kept.astype(np.int64)),
        input_map=_frozen(input_map.astype(np.int64)), normals_estimated=bool(estimated))


def _downsampled_inliers(pts, nrm, cfg: PreprocessConfig):
    """Voxel down-sampling to about ``target_points`` and outlier removal (sparse voxels, then the statistical
    test), as ``cfg`` asks: (points, normals or None, kept index, input map, voxel size (0: not re-sampled)).

    Raises InvalidCloudError when fewer than the minimum points are left."""
    target_points = cfg.target_points
    outlier_nb = cfg.outlier_neighbors if cfg.remove_outliers else 0
    m = len(pts)
    voxel = 0.0
    if 0 < target_points < m:
        voxel = _voxel_size_for(pts, int(target_points))
        pts, nrm, kept, input_map, counts = _voxel_average(pts, nrm, voxel)
        if outlier_nb > 0:
            pts, nrm, kept, input_map = _keep(np.flatnonzero(~_sparse_voxels(counts)), pts, nrm, kept, input_map)
    else:
        kept = np.arange(m, dtype=np.int64)
        input_map = np.arange(m, dtype=np.int64)

    if outlier_nb > 0 and len(pts) > outlier_nb + 1:
        keep = _statistical_inliers(pts, outlier_nb, cfg.outlier_std)
        pts, nrm, kept, input_map = _keep(keep, pts, nrm, kept, input_map)
    if len(pts) < _MIN_POINTS:
        raise InvalidCloudError(f"preprocess: only {len(pts)} points left after outlier removal; "
                                f"expected at least {_MIN_POINTS}")
    return pts, nrm, kept, input_map, voxel


def _unit_given_normals(pts, nrm, pca_normals):
    """The scan's (voxel-averaged) normals at unit length; where opposite normals averaged away (a thin wall
    inside one voxel) the local plane's normal, turned away from the centroid."""
    length = np.linalg.norm(nrm, axis=1)
    bad = length < 1e-9  # opposite normals averaged away (thin wall inside one voxel)
    nrm = np.where(bad[:, None], pca_normals, nrm / np.where(bad, 1.0, length)[:, None])
    if bad.any():
        nrm[bad] *= np.sign(np.einsum("ij,ij->i", nrm[bad], pts[bad] - pts.mean(0)) + 1e-300)[:, None]
    return nrm


# ----------------------------------------------------------------------------------------------- helpers
def _frozen(a: np.ndarray) -> np.ndarray:
    a = np.ascontiguousarray(a)
    a.setflags(write=False)
    return a


def _noise_level(points, normals, tree, neighbours, dist, rms) -> float:
    """Noise sigma from neighbourhoods wide against the noise: a k-NN ball only a few sigma wide picks
    neighbours at the centre point's own offset and under-reads the noise (by ~10 % at 6 sigma).
    A fixed stride of at most ``_NOISE_PROBES`` points is enough for the median."""
    k = neighbours.shape[1] - 1
    probe = np.arange(0, len(points), max(1, len(points) // _NOISE_PROBES))
    sigma = _noise_sigma(points, normals, neighbours[probe], rms[probe])
    radius = float(np.median(dist[:, -1]))
    kn = int(min(np.ceil(k * (_NOISE_RADIUS_SIGMAS * sigma / max(radius, 1e-300)) ** 2), _MAX_NOISE_K,
                 len(points) - 1))
    if kn <= k:
        return sigma
    nbr = tree.query(points[probe], k=kn + 1)[1]
    return _noise_sigma(points, normals, nbr, local_planes(points, nbr)[1])


def _noise_sigma(points: np.ndarray, normals: np.ndarray, neighbours: np.ndarray, fallback: np.ndarray,
                 oriented: bool = True) -> float:
    """Median RMS distance of same-side neighbours (normals within 30 degrees) to their plane.

    ``neighbours`` rows are k-NN lists whose column 0 is the centre point. The normal filter keeps
    neighbourhoods from straddling creases and thin walls, whose spread is geometry, not noise. The RMS
    is corrected for the 3 degrees of freedom of the plane fit.
    """
    k = neighbours.shape[1]
    cos = np.einsum("nkj,nj->nk", normals[neighbours], normals[neighbours[:, 0]])
    same = (cos if oriented else np.abs(cos)) >= _NOISE_COS
    ok = same.sum(axis=1) >= _NOISE_MIN_NEIGHBOURS
    if ok.sum() < 0.1 * len(neighbours):  # normals too noisy to filter by: plain k-NN planes
        return float(np.median(fallback) * np.sqrt(k / max(k - 3, 1)))
    w = same[ok].astype(np.float64)
    nb = points[neighbours[ok]]
    kw = w.sum(axis=1)
    mean = np.einsum("nk,nki->ni", w, nb) / kw[:, None]
    centred = (nb - mean[:, None, :]) * np.sqrt(w)[:, :, None]
    cov = np.einsum("nki,nkj->nij", centred, centred) / kw[:, None, None]
    lam = np.maximum(np.linalg.eigvalsh(cov)[:, 0], 0.0)
    return float(np.median(np.sqrt(lam * kw / (kw - 3.0))))


def _normal_noise_deg(normals: np.ndarray, neighbours: np.ndarray) -> float:
    nb = normals[neighbours]
    same = np.einsum("nkj,nj->nk", nb, normals) >= _NOISE_COS
    mean = np.einsum("nk,nkj->nj", same.astype(np.float64), nb)
    mean /= np.maximum(np.linalg.norm(mean, axis=1, keepdims=True), 1e-300)
    return float(np.degrees(np.median(np.arccos(np.clip(np.einsum("ij,ij->i", mean, normals), -1, 1)))))


def _voxel_size_for(points: np.ndarray, target: int) -> float:
    """Voxel edge whose open3d down-sample keeps about ``target`` points (never more than 5 % over)."""
    import open3d as o3d  # lazy: keeps `import csgfit` fast

    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points))
    diag = float(np.linalg.norm(points.max(0) - points.min(0)))

    def count(v: float) -> int:
        return len(cloud.voxel_down_sample(v).points)

    v = diag / np.sqrt(target)
    best_v, best_err = None, np.inf
    for _ in range(_BISECTION_STEPS):
        c = count(v)
        err = abs(np.log(c / target))
        if c <= target * (1 + _COUNT_TOLERANCE) and err < best_err:
            best_v, best_err = v, err
        if abs(c - target) <= _COUNT_TOLERANCE * target:
            break
        # a surface sample holds ~ area / v^2 voxels: the exponent 1/2 is the secant step in log-log
        v *= (max(c, 1) / target) ** 0.5
    return float(best_v if best_v is not None else v * 1.05)


def _keep(keep: np.ndarray, pts, nrm, kept, input_map):
    """The down-sampled cloud restricted to the points ``keep`` (sorted indices); removed inputs map to -1."""
    if len(keep) == len(pts):
        return pts, nrm, kept, input_map
    new_id = np.full(len(pts), -1, dtype=np.int64)
    new_id[keep] = np.arange(len(keep))
    input_map = np.where(input_map >= 0, new_id[np.maximum(input_map, 0)], -1)
    return pts[keep], None if nrm is None else nrm[keep], kept[keep], input_map


#: Down-sampling that merges at least this many input points per voxel (median) also drops the voxels holding
#: fewer than :data:`SPARSE_VOXEL_SHARE` of that median, and at most 2 points: a dense scan's stray points
#: (mixed pixels, returns off the part) lie alone in their voxels, so down-sampling the surface 10 x but not
#: them raised their share 10 x (0.5 % stray points of a 200,000-point scan came out as ~5 % of the 20,000
#: points, and survived the statistical outlier removal as clusters).
SPARSE_VOXEL_MEDIAN = 4
SPARSE_VOXEL_SHARE = 0.15


def _sparse_voxels(counts: np.ndarray) -> np.ndarray:
    """Which voxels of a down-sampling hold so few points they are stray (see :data:`SPARSE_VOXEL_MEDIAN`)."""
    median = float(np.median(counts))
    if median < SPARSE_VOXEL_MEDIAN:
        return np.zeros(len(counts), bool)
    return (counts < SPARSE_VOXEL_SHARE * median) & (counts <= 2)


def _voxel_average(points: np.ndarray, normals: np.ndarray | None, voxel: float):
    """Average points (and normals) per voxel; output ordered by voxel key (deterministic). Also returns the
    number of points in each voxel."""
    cell = np.floor((points - points.min(0)) / voxel).astype(np.int64)
    dims = cell.max(0) + 1
    key = cell[:, 0] + dims[0] * (cell[:, 1] + dims[1] * cell[:, 2])
    _, first, inverse, counts = np.unique(key, return_index=True, return_inverse=True, return_counts=True)
    inverse = inverse.reshape(-1)

    def mean(values: np.ndarray) -> np.ndarray:
        return np.stack([np.bincount(inverse, values[:, j], len(counts)) for j in range(3)], 1) \
            / counts[:, None]

    avg_normals = None if normals is None else mean(normals / np.maximum(
        np.linalg.norm(normals, axis=1, keepdims=True), 1e-300))
    return mean(points), avg_normals, first.astype(np.int64), inverse.astype(np.int64), counts


def _statistical_inliers(points: np.ndarray, nb: int, std_ratio: float) -> np.ndarray:
    import open3d as o3d

    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points))
    _, keep = cloud.remove_statistical_outlier(nb_neighbors=int(nb), std_ratio=float(std_ratio))
    return np.sort(np.asarray(keep, dtype=np.int64))
