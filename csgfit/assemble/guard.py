"""Never a wild result: a fitted tree is compared with the scan's convex hull before it is called a success.

The comparison uses the symmetric scan distance (:func:`csgfit.assemble.build.chamfer_to_scan`: the mean of
scan -> surface and surface samples -> nearest scan point, over the scan's diagonal): missing material raises the
first half, extra material (a primitive far past the part) the second. Given the scan's normals, the second half
only counts the surface (of the fit and of the hull alike) that faces a direction the scan saw: the back of a part
scanned in one view could not have been seen, and closing it is no error (without this a correct box seen in one
view measured 0.089 against its hull's 0.038 and was replaced by the hull). A tree worse than the convex hull on it
— and worse than the coverage tolerance — is rejected, and so is a solid that reaches past the scan's bounding
box by more than :data:`MAX_REACH_FRAC` of the diagonal (a primitive fitted to stray points or to a fillet's
arc; primitives may reach further while an intersection trims them back): the caller retries (the assembly without the free
clusters' fitted supershapes), then falls back to the hull and says so. The verdict uses the one-sided scan ->
surface distance (free of the sampling floor) and the coverage, and a tree whose exposed seen-facing surface (looking
out into the open, not into a bore or a pocket the scanner may not have seen into) lies far from the scan on average
— material where the scan looked and saw none: a bore filled, a wall carried past the scanned edge — is not good.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..geometry import diagonal

__all__ = ["FitCheck", "check_fit", "verdict", "poor_reasons", "WORSE_THAN_HULL_FLOOR", "WORSE_THAN_HULL_RATIO", "MAX_REACH_FRAC", "MAX_EXTRA_FRAC",
           "GOOD_COVERAGE", "GOOD_SCAN_DISTANCE", "GOOD_EXTRA", "UNSUPPORTED_FRAC",
           "PARTIAL_SEEN"]

#: A tree within this fraction of the diagonal (the coverage tolerance) is never rejected for being worse than
#: the hull: on a convex part the hull is itself near-perfect, and a correct box is then a hair "worse".
WORSE_THAN_HULL_FLOOR = 0.01
#: ... nor while it is within this factor of the hull's distance. Where part of the part was not scanned (seen from
#: above only), the symmetric distance counts every correctly closed unseen side as material "where nothing was
#: scanned", and the hull's flat cap just under the lowest points is always nearer to the scan: a correct rounded
#: block from 4 views above measured 1.07 x its hull (0.0106 vs 0.0099, both above the floor) and was replaced by the
#: hull; correct trees of convex parts measured up to 1.21 x (benchmarks/scans.py). Wild trees measured
#: 7-45 x (a cone's 15-primitive tree 0.0154 vs 0.0021; the cylinder of several diagonals, 0.90 vs 0.02).
WORSE_THAN_HULL_RATIO = 1.25
#: The fitted solid may reach this far (fraction of the diagonal) past the scan's bounding box. Generous on
#: purpose: a scan seen from above only ends short of the part's underside (by 4-6 % of the diagonal on the
#: InverseCSG models, benchmarks/scans.py), and a tree that closes it is right; a primitive fitted to something
#: else (stray points, a fillet's arc as a cylinder of several diagonals) reaches much further.
MAX_REACH_FRAC = 0.25
#: A tree with a free-form body whose surface -> scan half of the scan distance exceeds this fraction of the
#: diagonal (material where nothing was scanned) is assembled again without the body, and the better one kept.
#: Measured: InverseCSG 162 noisy, a 16-tooth body over a part of cylinders and spheres, 0.043 (CD 0.024 against
#: 0.0025 without it); correct fits of the supershape parts 0.002-0.008. The half has a floor of about half the
#: point spacing (surface samples between scan points), so the caller takes at least twice the spacing.
MAX_EXTRA_FRAC = 0.02
#: The verdict "good": at least this coverage and at most this mean scan-to-surface distance (of the diagonal).
GOOD_COVERAGE = 0.95
GOOD_SCAN_DISTANCE = 0.005
#: ... and at most this mean surface -> scan distance (:attr:`FitCheck.open_extra`, fraction of the diagonal) over the
#: exposed fitted surface that faces a direction the scan saw (its outward normal ray leaves the solid: not a bore's
#: or a pocket's wall, which the scanner may not have seen for occlusion); :func:`check_fit` raises it to twice the
#: point spacing (the sampling floor). Above it the tree claims material where the scan looked and saw none.
#: Without it, fits seen from above that carried walls far below the scanned edge, or filled a bore, explained
#: every scan point and were called good.
GOOD_EXTRA = 0.012
#: The distance (fraction of the diagonal, the coverage tolerance) past which a piece of that exposed seen-facing
#: surface counts as unsupported by the scan (:attr:`FitCheck.unsupported`, reported, not part of the verdict).
UNSUPPORTED_FRAC = 0.01
#: Below this share of the fitted surface facing a seen direction, a fit that is otherwise good is "partial".
PARTIAL_SEEN = 0.7


@dataclass(frozen=True)
class FitCheck:
    """Scan distances of the fit and of the convex hull, fractions of the scan diagonal: ``fit_cd`` /
    ``hull_cd`` symmetric, ``scan_to_fit`` one-sided (scan -> fitted surface); ``reach``: how far the fitted
    solid's bounding box reaches past the scan's (fraction of the diagonal, <= 0 inside)."""

    fit_cd: float
    hull_cd: float
    scan_to_fit: float
    reach: float
    #: share of the fitted surface that faces a direction the scan saw (1.0 when no normals were given)
    seen: float = 1.0
    #: the largest :attr:`open_extra` of a good fit: :data:`GOOD_EXTRA`, or twice the point spacing when more
    extra_limit: float = GOOD_EXTRA
    #: mean surface -> scan distance (fraction of the diagonal) of the exposed seen-facing fitted surface
    #: (:func:`csgfit.assemble.build.scan_distances` in detail): material where the scan looked and saw none
    open_extra: float = 0.0
    #: share of that exposed seen-facing surface farther than :data:`UNSUPPORTED_FRAC` of the diagonal (or twice
    #: the point spacing, when more) from every scan point
    unsupported: float = 0.0

    @property
    def worse_than_hull(self) -> bool:
        """The fit explains the scan clearly worse than its convex hull (by more than
        :data:`WORSE_THAN_HULL_RATIO`, and worse than the coverage tolerance)."""
        return self.fit_cd > max(WORSE_THAN_HULL_RATIO * self.hull_cd, WORSE_THAN_HULL_FLOOR)

    @property
    def extra(self) -> float:
        """The surface -> scan half of the symmetric distance (fraction of the diagonal)."""
        return 2.0 * self.fit_cd - self.scan_to_fit

    @property
    def wild(self) -> bool:
        """Not to be returned as a fit: worse than the hull, or reaching far past the scan."""
        return self.worse_than_hull or self.reach > MAX_REACH_FRAC


def check_fit(points, mesh, *, seed: int = 0, hull_cd: float | None = None, normals=None,
              spacing: float | None = None) -> FitCheck:
    """Compare a fitted mesh with the convex hull of ``points`` (see the module docstring).

    ``hull_cd``: the hull's distance from an earlier check of the same points, normals and seed (it depends on
    nothing else), so a second fit of one scan does not build and sample the hull again. ``normals``: the scan's
    outward normals; given, the surface -> scan half of both distances skips the fitted (and hull) surface that
    faces away from every direction the scan saw (:func:`csgfit.assemble.build.facing_seen`: the back of a part
    scanned in one view, the underside of one seen from above), where closing the part is no error. An empty
    or missing mesh counts as infinitely far. ``spacing``: the scan's point spacing (its units), which sets the
    floor of :attr:`FitCheck.extra_limit`. Shapes: points (N, 3), normals (N, 3) or None -> FitCheck
    """
    import trimesh

    from .build import chamfer_to_scan, scan_distances

    P = np.asarray(points, dtype=np.float64)
    diag = diagonal(P)
    if hull_cd is None:
        hull_cd = chamfer_to_scan(trimesh.convex.convex_hull(P), P, seed=seed, seen=normals) / diag
    limit = max(GOOD_EXTRA, 2.0 * float(spacing or 0.0) / diag)
    if mesh is None or len(mesh.faces) == 0:
        return FitCheck(float("inf"), hull_cd, float("inf"), float("inf"), extra_limit=limit, open_extra=float("inf"),
                        unsupported=1.0)
    lo, hi = np.asarray(mesh.bounds)
    reach = float(np.max(np.r_[hi - P.max(0), P.min(0) - lo])) / diag
    far = max(UNSUPPORTED_FRAC * diag, 2.0 * float(spacing or 0.0))
    d = scan_distances(mesh, P, seed=seed, seen=normals, detail=True)
    open_extra = float(np.mean(d.exposed)) / diag if len(d.exposed) else 0.0
    unsupported = float(np.mean(d.exposed > far)) if len(d.exposed) else 0.0
    return FitCheck(0.5 * (d.to_scan + d.to_surface) / diag, hull_cd, d.to_scan / diag, reach, d.faced, limit,
                    open_extra, unsupported)


def verdict(check: FitCheck | None, coverage: float | None, fallback) -> str:
    """"fallback" (the hull or another stand-in was returned), "good" (coverage and scan distance within
    :data:`GOOD_COVERAGE` / :data:`GOOD_SCAN_DISTANCE`, and the seen-facing surface near the scan:
    :attr:`FitCheck.open_extra` within :attr:`FitCheck.extra_limit`), "partial" (as good, but less than :data:`PARTIAL_SEEN` of
    the fitted surface faces a direction the scan saw: the rest, e.g. the back of a part scanned in one view, was
    closed without data, and which side of a one-sided scan is solid is a guess) or "poor"."""
    if fallback:
        return "fallback"
    if check is None or coverage is None:
        return "poor"
    if coverage >= GOOD_COVERAGE and check.scan_to_fit <= GOOD_SCAN_DISTANCE and \
            check.open_extra <= check.extra_limit:
        return "good" if check.seen >= PARTIAL_SEEN else "partial"
    return "poor"


def poor_reasons(metrics: dict) -> list[str]:
    """Why a fit's ``metrics`` (:attr:`csgfit.api.FitResult.metrics`) are not good: one phrase per missed bound of
    :func:`verdict` ([] when none is missed or a value was not measured)."""
    out = []
    cov, dist = metrics.get("coverage"), metrics.get("scan_to_fit")
    extra, limit = metrics.get("surface_to_scan"), metrics.get("surface_to_scan_limit")
    if cov is not None and cov < GOOD_COVERAGE:
        out.append(f"coverage {cov:.3f} (good from {GOOD_COVERAGE})")
    if dist is not None and dist > GOOD_SCAN_DISTANCE:
        out.append(f"mean scan-to-fit distance {100 * dist:.3g} % of the diagonal (good up to "
                   f"{100 * GOOD_SCAN_DISTANCE:g} %)")
    if extra is not None and limit is not None and extra > limit:
        out.append(f"the fitted surface that faces a direction the scan saw and looks out into the open lies "
                   f"{100 * extra:.3g} % of the diagonal from the scan on average (good up to {100 * limit:.3g} %): "
                   f"material where the scan saw none, such as a hole filled or a wall carried past the scanned edge")
    return out
