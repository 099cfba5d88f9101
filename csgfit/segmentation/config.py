"""Settings of the segmentation stage: the pipeline's ``segmentation`` keys (defaults: the schema's) and the
detector's constants (tuned on synthetic parts)."""

from __future__ import annotations

from dataclasses import dataclass, fields

from pipelines.schema import defaults

from csgfit.segmentation.errors import SegmentationParameterError
from csgfit.segmentation.shapes import KINDS

__all__ = ["SegmentationConfig"]

_D = defaults("segmentation", "ransac_dbscan")


@dataclass(frozen=True)
class SegmentationConfig:
    """Parameters of :func:`csgfit.segmentation.segment`. Lengths are relative (to the bbox diagonal, the
    estimated noise or the sample spacing), so one config serves every scan scale.

    Preprocessing
        ``preprocess`` (False: use the points and normals as given; normals are then required; True: the
        preprocess stage with its schema defaults, :func:`csgfit.preprocess.preprocess`).
    Inlier test
        ``eps = max(eps_sigma * noise_sigma, eps_diag * diag)`` (``distance_frac: auto``; else
        ``distance_frac * diag``) and normal angle <= ``max(normal_angle_deg, angle_noise_factor *
        normal_noise_deg)`` (at most 45 degrees; oriented: a point seen from the wrong side is no inlier).
    Support
        a shape needs ``max(min_points, min_support_frac * N)`` inliers; each connected piece
        of it (DBSCAN, radius ``cluster_eps_factor`` x median 8-NN distance, ``cluster_min_points``)
        becomes a segment when it holds ``min_piece_frac`` x that support.
    Validity
        cylinders / cones: inlier arc >= ``min_arc_deg`` and >= ``min_arc_fill`` of its angular bins filled;
        spheres: normals cover a cap of ``min_cap_deg``; radii <= ``max_radius_diag`` x diag and >= eps;
        cone half angle within [``cone_min_deg``, ``cone_max_deg``]; tori: the arc as cylinders, the normals
        a cap as spheres, R >= ``torus_min_ratio`` r (ring tori only), R + r <= ``max_radius_diag`` x diag.
    Search
        ``shapes`` detected (order = preference on equal support), ``hypotheses`` per kind per round,
        scored on ``score_points`` remaining points; the ``refine_top`` best per kind are locally refitted;
        ``cone_prior`` / ``torus_prior`` (< 1) make a cone / torus beat a simpler shape only by a margin; ``snap_axes_deg`` snaps axes and
        plane normals to earlier ones (parallel or orthogonal); stop after ``max_failures`` rounds in a
        row without a new shape or at ``max_shapes``.
    Left-overs
        DBSCAN pieces of the unassigned points with >= ``free_min_points`` points become "free" segments.
    Untrusted normals
        ``trust_normals`` (None: trust input normals, not estimated ones). When untrusted, unassigned
        points within ``max(eps_sigma * noise_sigma, absorb_eps_frac * eps)`` of an adjacent segment's
        surface (normals within ``absorb_angle_deg``) join it (crease points whose estimated normals blend
        two faces), shapes lying mostly on earlier adjacent surfaces are rejected as crease bands, and every
        segment is turned outward by a ray-parity vote.
    """

    # pipeline settings (``segmentation`` section, stage ``ransac_dbscan``): names and defaults from the schema
    shapes: tuple[str, ...] = _D["shapes"]
    distance_frac: float | str = _D["distance_frac"]
    min_points: int = _D["min_points"]
    max_shapes: int = _D["max_shapes"]
    hypotheses: int = _D["hypotheses"]
    normal_angle_deg: float = _D["normal_angle_deg"]
    cluster_eps_factor: float = _D["cluster_eps_factor"]
    min_arc_deg: float = _D["min_arc_deg"]
    min_arc_fill: float = _D["min_arc_fill"]
    snap_axes_deg: float = _D["snap_axes_deg"]
    # algorithm constants (not pipeline settings)
    preprocess: bool = True
    eps_sigma: float = 3.0
    eps_diag: float = 0.005
    angle_noise_factor: float = 2.5
    min_support_frac: float = 0.0025
    min_piece_frac: float = 0.25
    cluster_min_points: int = 6
    min_cap_deg: float = 72.0
    max_radius_diag: float = 1.0
    cone_min_deg: float = 5.0
    cone_max_deg: float = 80.0
    score_points: int = 2000
    refine_top: int = 4
    cone_prior: float = 0.9
    torus_prior: float = 0.85
    torus_min_ratio: float = 1.05
    max_failures: int = 3
    trust_normals: bool | None = None
    absorb_angle_deg: float = 60.0
    absorb_eps_frac: float = 0.2
    free_min_points: int = 20

    def inlier_scale(self) -> tuple[float, float]:
        """``(eps_sigma, eps_diag)`` of the inlier band: the constants under ``distance_frac: auto``, else
        ``(0, distance_frac)`` (a fixed fraction of the diagonal)."""
        if self.distance_frac == "auto":
            return self.eps_sigma, self.eps_diag
        return 0.0, float(self.distance_frac)

    def __post_init__(self) -> None:
        unknown = [k for k in self.shapes if k not in KINDS]
        if unknown or not self.shapes:
            raise SegmentationParameterError(f"shapes: expected a non-empty subset of {KINDS}, got {self.shapes}")
        if self.distance_frac != "auto" and not (isinstance(self.distance_frac, (int, float))
                                                 and 0 < self.distance_frac < 1):
            raise SegmentationParameterError(f"distance_frac: expected 'auto' or a fraction in (0, 1), got "
                                             f"{self.distance_frac!r}")
        for f in fields(self):
            value = getattr(self, f.name)
            if isinstance(value, (int, float)) and not isinstance(value, bool) and value < 0:
                raise SegmentationParameterError(f"{f.name}: expected a value >= 0, got {value}")
        if not 0.0 < self.normal_angle_deg < 90.0:
            raise SegmentationParameterError(f"normal_angle_deg: expected 0 < normal_angle_deg < 90, got "
                                             f"{self.normal_angle_deg}")
