"""Refitting detected shapes to their inliers, direction snapping, and coverage tests.

``algebraic_fit`` is the cheap closed-form refit used inside RANSAC (planes by PCA, cylinder / cone axes
from the normals, circles and spheres by the Kasa fit); ``least_squares_fit`` is the final robust
geometric fit (scipy ``least_squares``, soft-L1 loss) of an accepted shape. Models are the packed rows
described in :mod:`csgfit.segmentation.shapes`.
"""

from __future__ import annotations

import numpy as np
from scipy.optimize import least_squares

from csgfit.geometry import circle_fit, orthonormal_basis, smallest_eigvec, sphere_fit
from csgfit.segmentation.shapes import distances, revolution_axis

__all__ = ["algebraic_fit", "least_squares_fit", "model_direction", "with_direction", "snap_direction",
           "arc_span", "cap_spread", "cap_spread_threshold"]

_LSQ_POINTS = 2000
_LSQ_NFEV = 60


def algebraic_fit(kind: str, points: np.ndarray, normals: np.ndarray, sign: float,
                  axis: np.ndarray | None = None) -> np.ndarray | None:
    """Closed-form fit of one model to points (with ``axis`` fixed when given); None if degenerate.

    Shapes:
        points (K, 3), normals (K, 3), axis (3,) or None -> model (WIDTH[kind],) or None
    """
    if len(points) < 3:
        return None
    if kind == "plane":
        n = axis if axis is not None else smallest_eigvec(np.cov(points.T))
        n = n * np.sign(normals.mean(0) @ n + 1e-300)
        return np.concatenate([n, [float(np.mean(points @ n))]])
    if kind == "sphere":
        fit = sphere_fit(points)
        return None if fit is None else np.concatenate([fit[0], [fit[1], sign]])
    if kind == "cylinder":
        a = axis if axis is not None else smallest_eigvec(normals.T @ normals)
        e1, e2 = orthonormal_basis(a)
        fit = circle_fit(points @ e1, points @ e2)
        if fit is None:
            return None
        cx, cy, r = fit
        centre = cx * e1 + cy * e2 + np.mean(points @ a) * a
        return np.concatenate([a, centre, [r, sign]])
    if kind == "torus":
        return _torus_fit(points, normals, sign, axis)
    # cone: all normals make the same angle with the axis, so the normal tips lie on a plane
    a = axis if axis is not None else smallest_eigvec(np.cov(normals.T))
    m = normals.T @ normals
    if np.linalg.cond(m) > 1e8:
        return None
    apex = np.linalg.solve(m, np.einsum("ki,kj,kj->i", normals, normals, points))
    a = a * np.sign(np.mean((points - apex) @ a) + 1e-300)
    sin_a = -sign * np.mean(normals @ a)
    if not 0.0 < sin_a < 1.0:
        return None
    return np.concatenate([apex, a, [np.arcsin(sin_a), sign]])


def _torus_fit(points, normals, sign, axis=None):
    """Axis from the normal lines (:func:`revolution_axis`; with ``axis`` given only its position), then the
    tube circle by a Kasa fit in the half-plane (distance to the axis, height along it)."""
    a, q, _ = revolution_axis(points[None], normals[None], axis)
    a, q = a[0], q[0]
    v = points - q
    z = v @ a
    rho = np.linalg.norm(v - np.outer(z, a), axis=1)
    fit = circle_fit(rho, z)
    if fit is None:
        return None
    big, z0, small = fit
    if not (0.0 < small < big):
        return None
    return np.concatenate([q + z0 * a, a, [big, small, sign]])


def least_squares_fit(kind: str, model: np.ndarray, points: np.ndarray, normals: np.ndarray, scale: float,
                      *, fix_direction: bool = False, seed: int = 0) -> np.ndarray:
    """Robust geometric least-squares refit (soft-L1 loss with ``f_scale=scale``) of distances.

    Planes use PCA (the exact least-squares plane). ``fix_direction`` keeps the axis / plane normal.
    At most 2000 points (a seeded subset) enter the fit.

    Shapes:
        model (WIDTH[kind],), points (K, 3), normals (K, 3) -> model (WIDTH[kind],)
    """
    if len(points) > _LSQ_POINTS:
        pick = np.sort(np.random.default_rng(seed).choice(len(points), _LSQ_POINTS, replace=False))
        points, normals = points[pick], normals[pick]
    if kind == "plane":
        out = algebraic_fit("plane", points, normals, 1.0, model[:3] if fix_direction else None)
        return model if out is None else out
    direction = model_direction(kind, model)
    e1, e2 = orthonormal_basis(direction) if direction is not None else (None, None)

    def unpack(x: np.ndarray) -> np.ndarray:
        out = model.copy()
        if kind == "sphere":
            out[:4] = x
            return out
        d = direction if fix_direction else direction + x[-2] * e1 + x[-1] * e2
        d = d / np.linalg.norm(d)
        if kind == "cylinder":
            out[:3], out[3:6], out[6] = d, model[3:6] + x[0] * e1 + x[1] * e2, x[2]
        elif kind == "torus":
            out[:3], out[3:6], out[6], out[7] = model[:3] + x[:3], d, x[3], x[4]
        else:
            out[:3], out[3:6], out[6] = model[:3] + x[:3], d, x[3]
        return out

    def residual(x: np.ndarray) -> np.ndarray:
        return distances(kind, unpack(x)[None], points)[0]

    if kind == "sphere":
        x0 = model[:4].copy()
    elif kind == "torus":
        x0 = np.r_[np.zeros(3), model[6], model[7]]
        x0 = x0 if fix_direction else np.r_[x0, 0.0, 0.0]
    else:
        x0 = np.r_[np.zeros(2 if kind == "cylinder" else 3), model[6]]
        x0 = x0 if fix_direction else np.r_[x0, 0.0, 0.0]
    try:
        sol = least_squares(residual, x0, loss="soft_l1", f_scale=max(scale, 1e-12), max_nfev=_LSQ_NFEV,
                            x_scale="jac", method="trf")
    except (ValueError, np.linalg.LinAlgError):
        return model
    return unpack(sol.x) if np.all(np.isfinite(sol.x)) else model


def model_direction(kind: str, model: np.ndarray) -> np.ndarray | None:
    """Plane normal or cylinder / cone / torus axis of a model; None for spheres. Shapes: (W,) -> (3,)."""
    return {"plane": model[:3], "cylinder": model[:3], "cone": model[3:6], "torus": model[3:6]}.get(kind)


def with_direction(kind: str, model: np.ndarray, direction: np.ndarray) -> np.ndarray:
    """Copy of ``model`` with its normal / axis replaced (sign of the old one kept)."""
    out = model.copy()
    sl = slice(3, 6) if kind in ("cone", "torus") else slice(0, 3)
    out[sl] = direction * np.sign(direction @ model[sl] + 1e-300)
    return out


def snap_direction(u: np.ndarray, dominant: list[np.ndarray], tol_deg: float) -> np.ndarray | None:
    """Snap a unit direction to the dominant directions found so far.

    Parallel (within ``tol_deg``, either sign) to one of them: that direction. Otherwise orthogonal
    (within ``tol_deg``) to one or two of them: projected onto their orthogonal plane / their cross
    product. None when nothing is close.

    Shapes:
        u (3,), dominant [(3,), ...] -> (3,) or None
    """
    if not dominant:
        return None
    d = np.asarray(dominant)
    cos = d @ u
    sin_tol = np.sin(np.radians(tol_deg))
    best = int(np.argmax(np.abs(cos)))
    if np.abs(cos[best]) >= np.cos(np.radians(tol_deg)):
        return d[best] * np.sign(cos[best])
    ortho = d[np.abs(cos) <= sin_tol]
    if len(ortho) == 0:
        return None
    v = u - ortho[0] * (ortho[0] @ u)
    for other in ortho[1:]:
        cr = np.cross(ortho[0], other)
        if np.linalg.norm(cr) > sin_tol:  # two independent constraints fix the direction
            v = cr * np.sign(cr @ u)
            break
    return v / np.linalg.norm(v)


def arc_span(points: np.ndarray, axis: np.ndarray, centre: np.ndarray) -> tuple[float, float]:
    """Angular span of points around an axis and how densely it is filled.

    Angles are binned (bins sized for ~4 points each, 5 to 30 degrees wide); the arc is the circle minus
    its largest run of empty bins. Returns (span as a fraction of a full turn, fraction of the arc's bins
    holding points).

    Shapes:
        points (K, 3), axis (3,), centre (3,) -> (float, float)
    """
    e1, e2 = orthonormal_basis(axis)
    v = points - centre
    phi = np.arctan2(v @ e2, v @ e1)
    n_bins = int(np.clip(len(points) // 4, 12, 72))
    occupied = np.bincount(((phi + np.pi) / (2 * np.pi) * n_bins).astype(int) % n_bins, minlength=n_bins) > 0
    if occupied.all():
        return 1.0, 1.0
    empty = ~np.r_[occupied, occupied]  # doubled to see runs that wrap around
    best = run = 0
    for e in empty.tolist():
        run = run + 1 if e else 0
        best = max(best, run)
    gap = min(best, n_bins)
    span = n_bins - gap
    return span / n_bins, occupied.sum() / max(span, 1)


def cap_spread(normals: np.ndarray) -> float:
    """Smallest eigenvalue of the second moment ``N^T N / K`` of unit normals: ~0 when the normals lie on
    one great circle (a band of a cylinder, even a full ring), ``E[sin^2] / 2`` for a spherical cap, 1/3 for
    a hemisphere or more. Shapes: (K, 3) -> float."""
    if len(normals) < 3:
        return 0.0
    return float(np.linalg.eigvalsh(normals.T @ normals / len(normals))[0])


def cap_spread_threshold(min_cap_deg: float) -> float:
    """``cap_spread`` of an area-uniform spherical cap spanning ``min_cap_deg`` (half-angle half that)."""
    c = np.cos(np.radians(min_cap_deg / 2.0))
    mean_sin2 = ((1 - c) - (1 - c ** 3) / 3) / (1 - c)
    return float(mean_sin2 / 2.0)

