"""Segmentation stage: scan -> preprocessed oriented cloud -> analytic surface segments.

``segment(points, normals)`` preprocesses the scan (voxel down-sample, outlier removal, outward normals,
noise estimate), detects cylinders, cones, tori, spheres and planes by RANSAC (cylinders keep faceted prisms
whole), splits each shape into connected pieces, and groups the left-over points into "free" segments.
Indices and labels refer to ``Segmentation.points`` (the preprocessed cloud); ``input_labels`` maps
them back to the caller's points.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from time import perf_counter
from typing import Union

import numpy as np
from scipy.spatial import cKDTree

from csgfit.segmentation.clustering import dbscan_clusters, default_cluster_eps, knn_spacing
from csgfit.segmentation.config import SegmentationConfig
from csgfit.segmentation.errors import SegmentationError, SegmentationInputError, SegmentationParameterError
from csgfit.preprocess.normals import inward_patches
from csgfit.preprocess.cloud import PreprocessConfig, Preprocessed, preprocess
from csgfit.segmentation.ransac import Detection, absorb_leftovers, detect_shapes
from csgfit.segmentation.shapes import ConeFit, CylinderFit, FreeFit, PlaneFit, SphereFit, TorusFit, \
    distances_and_alignment, flipped

__all__ = ["segment", "Segmentation", "Segment", "SegmentationConfig", "SegmentationError",
           "SegmentationInputError", "SegmentationParameterError", "PlaneFit", "CylinderFit", "SphereFit",
           "ConeFit", "FreeFit", "Preprocessed", "preprocess", "dbscan_clusters", "knn_spacing", "detect_shapes"]

_MAX_ANGLE_DEG = 45.0
#: neighbours of the noise and spacing estimates of a cloud segmented as given (``preprocess=False``)
_AS_GIVEN_NORMAL_K = 20

ShapeFit = Union[PlaneFit, CylinderFit, SphereFit, ConeFit, TorusFit, FreeFit]


@dataclass(frozen=True, eq=False)
class Segment:
    """One connected surface piece of one kind.

    Attributes
    ----------
    kind : str
        "plane", "cylinder", "sphere", "cone" or "free".
    indices : ndarray (K,) int64
        Sorted indices into ``Segmentation.points``.
    params : PlaneFit | CylinderFit | SphereFit | ConeFit | FreeFit
        Fitted surface (shared by all pieces of one detected shape, except the per-piece extents / arc).
    rmse : float
        RMS distance of the piece's points to the surface (scan units); for "free", to their PCA plane.
    convex : bool
        True when the surface bulges outward, i.e. the scan normals point away from the axis / centre
        (a shaft, a ball, a cone tip); False for a hole or cavity. Planes: always True (their normal is
        the outward scan normal). Free: sign of the normals' divergence over the piece.
    """

    kind: str
    indices: np.ndarray
    params: ShapeFit
    rmse: float
    convex: bool

    @property
    def n_points(self) -> int:
        return int(len(self.indices))


@dataclass(frozen=True, eq=False)
class Segmentation:
    """Result of :func:`segment`.

    Attributes
    ----------
    segments : tuple of Segment
        Analytic segments in detection order (largest shapes first), then "free" ones.
    labels : ndarray (N,) int64
        Segment index per point of ``points``; -1 = unassigned (outliers, tiny pieces).
    points, normals : ndarray (N, 3)
        The preprocessed cloud the segments index, unit outward normals (for untrusted, estimated normals:
        after the per-segment ray-parity vote, so they may differ from ``preprocessed.normals``).
    timings : dict
        Seconds per step: "preprocess", "detect" (shapes), "free" (left-overs, orientation vote), "total".
    eps : float
        Inlier distance used (max of eps_sigma x noise and eps_diag x diag, scan units).
    angle_deg : float
        Inlier normal angle used (degrees).
    preprocessed : Preprocessed
        Noise estimate, spacing, diag, voxel size and the maps back to the input points.
    """

    segments: tuple[Segment, ...]
    labels: np.ndarray
    points: np.ndarray
    normals: np.ndarray
    timings: dict = field(default_factory=dict)
    eps: float = 0.0
    angle_deg: float = 0.0
    preprocessed: Preprocessed | None = None

    @property
    def input_labels(self) -> np.ndarray:
        """Segment index per *input* point (-1 where removed or unassigned). Shapes: (M,)."""
        imap = self.preprocessed.input_map
        return np.where(imap >= 0, self.labels[np.maximum(imap, 0)], -1)

    def counts(self) -> dict[str, int]:
        """Number of segments per kind."""
        out: dict[str, int] = {}
        for s in self.segments:
            out[s.kind] = out.get(s.kind, 0) + 1
        return out


def segment(points, normals=None, *, config: SegmentationConfig | None = None, seed: int = 0) -> Segmentation:
    """Segment a scan into plane, cylinder, sphere, cone and free-form pieces.

    Parameters
    ----------
    points : array_like or Preprocessed
        Scan points, or the output of :func:`preprocess` (then used as is, ``normals`` must be None and
        ``config.preprocess`` is ignored).
    normals : array_like, optional
        Outward scan normals; estimated and oriented outward when missing.
    config : SegmentationConfig, optional
    seed : int
        Seeds every random choice; the same seed gives identical labels.

    Returns
    -------
    Segmentation

    Shapes:
        points (M, 3), normals (M, 3) or None -> Segmentation with labels (N,), N <= M
    """
    cfg = config or SegmentationConfig()
    t0 = perf_counter()
    pre = _preprocessed(points, normals, cfg, seed)
    pts, nrm = pre.points, pre.normals
    t1 = perf_counter()
    eps_sigma, eps_diag = cfg.inlier_scale()
    eps = max(eps_sigma * pre.noise_sigma, eps_diag * pre.diag)
    angle = min(max(cfg.normal_angle_deg, cfg.angle_noise_factor * pre.normal_noise_deg), _MAX_ANGLE_DEG)
    trusted = not pre.normals_estimated if cfg.trust_normals is None else cfg.trust_normals
    cfg = replace(cfg, normal_angle_deg=angle, trust_normals=trusted, eps_sigma=eps_sigma, eps_diag=eps_diag,
                  distance_frac="auto")
    cluster_eps = default_cluster_eps(pts, factor=cfg.cluster_eps_factor)
    detections = detect_shapes(pts, nrm, eps=eps, cluster_eps=cluster_eps, config=cfg, seed=seed)
    if not trusted:
        # crease points whose estimated normals blend two faces lie on one of them within the noise
        on_surface = max(cfg.eps_sigma * pre.noise_sigma, cfg.absorb_eps_frac * eps)
        detections = absorb_leftovers(pts, nrm, detections, eps=on_surface, reach=cluster_eps,
                                      max_angle_deg=cfg.absorb_angle_deg)
    t2 = perf_counter()
    labels = np.full(len(pts), -1, dtype=np.int64)
    for i, d in enumerate(detections):
        labels[d.indices] = i
    free_pieces = _free_pieces(pts, labels, cluster_eps, cfg)
    for j, idx in enumerate(free_pieces):
        labels[idx] = len(detections) + j
    if not trusted:  # put every segment outward by ray parity (repairs patches the MST linked wrongly)
        nrm, detections = _outward(pre, nrm, labels, detections, seed)
    segments = [_analytic_segment(d, pts, nrm) for d in detections]
    segments += [_free_segment(idx, pts, nrm) for idx in free_pieces]
    t3 = perf_counter()
    labels.setflags(write=False)
    timings = {"preprocess": t1 - t0, "detect": t2 - t1, "free": t3 - t2, "total": t3 - t0}
    return Segmentation(tuple(segments), labels, pts, nrm, timings, float(eps), float(angle), pre)


def _preprocessed(points, normals, cfg: SegmentationConfig, seed: int) -> Preprocessed:
    """The cloud :func:`segment` works on: a Preprocessed one as it is, else preprocessed with the defaults
    (``cfg.preprocess``) or only given unit outward normals (no down-sampling, no outlier removal)."""
    if isinstance(points, Preprocessed):
        if normals is not None:
            raise SegmentationInputError("normals: expected None when points is a Preprocessed cloud")
        return points
    if cfg.preprocess:
        return preprocess(points, normals, seed=seed)
    return preprocess(points, normals, PreprocessConfig(target_points=0, remove_outliers=False,
                                                        normal_k=_AS_GIVEN_NORMAL_K), seed=seed)


def _outward(pre: Preprocessed, nrm, labels, detections, seed: int):
    """The normals and detections with every segment that faces inward by ray parity flipped (normals of its
    points, the detection's model)."""
    pts = pre.points
    flips = inward_patches(pts, nrm, labels, cKDTree(pts), noise=pre.noise_sigma, spacing=pre.spacing, seed=seed)
    if flips.any():
        nrm = np.where(flips[np.maximum(labels, 0)][:, None] & (labels >= 0)[:, None], -nrm, nrm)
        nrm.setflags(write=False)
        detections = [Detection(d.kind, flipped(d.kind, d.model), d.indices, d.arc) if flips[i] else d
                      for i, d in enumerate(detections)]
    return nrm, detections


def _free_pieces(pts: np.ndarray, labels: np.ndarray, cluster_eps: float, cfg: SegmentationConfig) -> list:
    """DBSCAN pieces (largest first) of the unassigned points with at least ``free_min_points`` points."""
    left = np.flatnonzero(labels < 0)
    if len(left) < cfg.free_min_points:
        return []
    free = dbscan_clusters(pts[left], eps=cluster_eps, min_points=cfg.cluster_min_points)
    pieces = [left[free == lab] for lab in range(free.max() + 1)]
    return [p for p in pieces if len(p) >= cfg.free_min_points]


def _analytic_segment(det: Detection, pts: np.ndarray, nrm: np.ndarray) -> Segment:
    m, idx = det.model, det.indices
    p = pts[idx]
    dist, _ = distances_and_alignment(det.kind, m[None], p, nrm[idx])
    rmse = float(np.sqrt(np.mean(dist[0] ** 2)))
    if det.kind == "plane":
        return Segment("plane", _ro(idx), PlaneFit(_ro(m[:3]), float(m[3])), rmse, True)
    if det.kind == "sphere":
        return Segment("sphere", _ro(idx), SphereFit(_ro(m[:3]), float(m[3])), rmse, bool(m[4] > 0))
    if det.kind == "cylinder":
        axis, base = m[:3], m[3:6]
        t = (p - base) @ axis
        mid = 0.5 * (t.min() + t.max())
        fit = CylinderFit(_ro(axis), _ro(base + mid * axis), float(m[6]), _ro(np.array([t.min(), t.max()]) - mid),
                          float(det.arc))
        return Segment("cylinder", _ro(idx), fit, rmse, bool(m[7] > 0))
    if det.kind == "torus":
        fit = TorusFit(_ro(m[:3]), _ro(m[3:6]), float(m[6]), float(m[7]), float(det.arc))
        return Segment("torus", _ro(idx), fit, rmse, bool(m[8] > 0))
    apex, axis = m[:3], m[3:6]
    t = (p - apex) @ axis
    fit = ConeFit(_ro(apex), _ro(axis), float(m[6]), _ro(np.array([t.min(), t.max()])), float(det.arc))
    return Segment("cone", _ro(idx), fit, rmse, bool(m[7] > 0))


def _free_segment(idx: np.ndarray, pts: np.ndarray, nrm: np.ndarray) -> Segment:
    p, n = pts[idx], nrm[idx]
    c, m = p.mean(0), n.mean(0)
    centred = p - c
    rmse = float(np.sqrt(max(np.linalg.eigvalsh(centred.T @ centred / len(p))[0], 0.0)))
    divergence = float(np.einsum("ij,ij->", centred, n - m))
    fit = FreeFit(_ro(c), _ro(p.min(0)), _ro(p.max(0)))
    return Segment("free", _ro(idx), fit, rmse, divergence >= 0.0)


def _ro(a: np.ndarray) -> np.ndarray:
    a = np.array(a, dtype=np.int64 if np.issubdtype(np.asarray(a).dtype, np.integer) else np.float64)
    a.setflags(write=False)
    return a
