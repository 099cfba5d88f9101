"""Analytic surface models for shape detection: fitted-parameter records and batched geometry.

Inside the detector a model is a packed float row (cheap to stack, index and evaluate H at once):

=========  ==========================================  =====
kind       packed row                                   width
=========  ==========================================  =====
plane      normal (3), offset                           4
cylinder   axis (3), point on axis (3), radius, sign    8
sphere     centre (3), radius, sign                     5
cone       apex (3), axis (3), half angle (rad), sign   8
torus      centre (3), axis (3), major R, minor r, sign 9
=========  ==========================================  =====

``sign`` is +1 when the scan normals point away from the axis / centre (a shaft, a ball: convex) and -1
when they point toward it (a hole, a cavity). A plane's normal is oriented like the scan normals. The cone
axis points from the apex into the opening; its outward (away from the axis) surface normal is
``cos(a) u - sin(a) axis`` with ``u`` the unit radial direction. A torus is the tube of radius ``r`` around
the circle of radius ``R`` (``R > r``: a ring torus) about ``axis`` through ``centre``; ``sign`` +1 when the
normals point away from that circle (a ring, a bead), -1 toward it (a groove).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from csgfit.geometry import orthonormal_basis

__all__ = ["PlaneFit", "CylinderFit", "SphereFit", "ConeFit", "TorusFit", "FreeFit", "KINDS", "WIDTH",
           "distances_and_alignment", "distances", "flipped", "plane_from_point_normal", "cylinder_from_two",
           "cylinder_from_three", "sphere_from_two", "cone_from_three", "torus_from_lines", "revolution_axis"]

KINDS = ("plane", "cylinder", "sphere", "cone", "torus")
WIDTH = {"plane": 4, "cylinder": 8, "sphere": 5, "cone": 8, "torus": 9}


@dataclass(frozen=True, eq=False)
class PlaneFit:
    """Plane ``normal . x = offset``; ``normal`` (3,) unit, oriented like the scan normals (outward)."""

    normal: np.ndarray
    offset: float


@dataclass(frozen=True, eq=False)
class CylinderFit:
    """Cylinder (or one arc of it).

    ``axis`` (3,) unit; ``point_on_axis`` (3,) the axis point at the middle of the segment's axial extent;
    ``radius``; ``extent`` (2,) ``[tmin, tmax]`` of ``(p - point_on_axis) . axis`` over the segment
    (so about ``[-h/2, h/2]``); ``arc_coverage`` in [0, 1]: the angular span of the segment around the axis
    (1 = full turn), i.e. 360 degrees minus the largest empty sector.
    """

    axis: np.ndarray
    point_on_axis: np.ndarray
    radius: float
    extent: np.ndarray
    arc_coverage: float


@dataclass(frozen=True, eq=False)
class SphereFit:
    """Sphere: ``centre`` (3,), ``radius``."""

    centre: np.ndarray
    radius: float


@dataclass(frozen=True, eq=False)
class ConeFit:
    """Cone: ``apex`` (3,); ``axis`` (3,) unit, from the apex into the opening; ``half_angle`` (radians);
    ``extent`` (2,) ``[tmin, tmax]`` of ``(p - apex) . axis`` over the segment; ``arc_coverage`` as for
    cylinders."""

    apex: np.ndarray
    axis: np.ndarray
    half_angle: float
    extent: np.ndarray
    arc_coverage: float


@dataclass(frozen=True, eq=False)
class TorusFit:
    """Torus: ``centre`` (3,), ``axis`` (3,) unit, ``major_radius`` R (centre to tube centre), ``minor_radius``
    r (the tube), ``arc_coverage`` around the axis as for cylinders."""

    centre: np.ndarray
    axis: np.ndarray
    major_radius: float
    minor_radius: float
    arc_coverage: float


@dataclass(frozen=True, eq=False)
class FreeFit:
    """Points that fit no analytic shape: ``centroid`` (3,), axis-aligned ``bbox_min`` / ``bbox_max`` (3,)."""

    centroid: np.ndarray
    bbox_min: np.ndarray
    bbox_max: np.ndarray


def distances_and_alignment(kind: str, models: np.ndarray, points: np.ndarray, normals: np.ndarray):
    """Distance of every point to every model and the cosine between scan and model normal.

    The model normal is oriented by the model's sign, so ``alignment`` near 1 means "same surface, same
    side"; a point with the opposite orientation gets a negative alignment.

    Shapes:
        models (H, WIDTH[kind]), points (M, 3), normals (M, 3) -> dist (H, M), alignment (H, M)
    """
    return _evaluate(kind, np.atleast_2d(models), points, normals)


def distances(kind: str, models: np.ndarray, points: np.ndarray) -> np.ndarray:
    """The ``dist`` of :func:`distances_and_alignment` alone (same arithmetic, so the same bits) without the
    normal terms: the residual of the least-squares refits. Shapes: models (H, W), points (M, 3) -> (H, M)"""
    return _evaluate(kind, np.atleast_2d(models), points, None)[0]


def _evaluate(kind: str, models: np.ndarray, points: np.ndarray, normals: np.ndarray | None):
    """(dist (H, M), alignment (H, M) or None without normals) of every point against every model of ``kind``
    (see :func:`distances_and_alignment`)."""
    # The (H, M) work is done in place in a few buffers: with H hypotheses x M points per RANSAC round the
    # temporaries, not the arithmetic, are the cost. Every expression keeps the operand order of the
    # textbook form in the comments, so the results are bit-for-bit those of that form.
    if kind == "plane":
        n, off = models[:, :3], models[:, 3]
        dist = n @ points.T  # |n . p - off|
        dist -= off[:, None]
        np.abs(dist, out=dist)
        return dist, (None if normals is None else n @ normals.T)
    if kind == "torus":
        return _evaluate_torus(models, points, normals)
    pp = np.einsum("ij,ij->i", points, points)[None, :]
    if kind == "sphere":
        return _evaluate_sphere(models, points, normals, pp)
    t, vv, rho, na, n_radial = _axial_terms(kind, models, points, normals, pp)
    if kind == "cylinder":
        return _evaluate_cylinder(models, normals, t, rho, na, n_radial)
    return _evaluate_cone(models, normals, t, vv, rho, na, n_radial)


def _evaluate_sphere(models, points, normals, pp):
    """:func:`_evaluate` of spheres (centre, radius, orientation sign); ``pp``: (1, M) squared point norms."""
    c, r, s = models[:, :3], models[:, 3], models[:, 4]
    rho = _squared_distance_to(c, points, pp)  # |p - c|
    np.maximum(rho, 1e-300, out=rho)
    np.sqrt(rho, out=rho)
    align = None
    if normals is not None:  # s (n . p - n . c) / rho
        align = c @ normals.T
        np.subtract(np.einsum("ij,ij->i", normals, points)[None, :], align, out=align)
        align *= s[:, None]
        align /= rho
    rho -= r[:, None]
    return np.abs(rho, out=rho), align


def _axial_terms(kind, models, points, normals, pp):
    """The terms cylinders and cones share, about each model's axis ``a`` through ``b``: the axial coordinate
    ``t``, ``|p - b|^2``, the radial distance ``rho`` and, with normals, ``n . a`` and ``n . p - n . b`` (else
    None), each (H, M)."""
    axis = models[:, :3] if kind == "cylinder" else models[:, 3:6]
    base = models[:, 3:6] if kind == "cylinder" else models[:, :3]
    t = axis @ points.T  # axial coordinate: a . p - a . b
    t -= np.einsum("ij,ij->i", base, axis)[:, None]
    vv = _squared_distance_to(base, points, pp)  # |p - b|^2
    rho = t * t  # radial distance: sqrt(max(|p - b|^2 - t^2, 1e-300))
    np.subtract(vv, rho, out=rho)
    np.maximum(rho, 1e-300, out=rho)
    np.sqrt(rho, out=rho)
    na = n_radial = None
    if normals is not None:  # n . (v - t a) = n . p - n . b - t (n . a)
        na = axis @ normals.T
        n_radial = base @ normals.T
        np.subtract(np.einsum("ij,ij->i", normals, points)[None, :], n_radial, out=n_radial)
    return t, vv, rho, na, n_radial


def _evaluate_cylinder(models, normals, t, rho, na, n_radial):
    """:func:`_evaluate` of cylinders from their :func:`_axial_terms` (radius ``models[:, 6]``, sign ``[:, 7]``)."""
    s, r = models[:, 7], models[:, 6]
    align = None
    if normals is not None:  # s n_radial / rho
        na *= t
        n_radial -= na
        n_radial *= s[:, None]
        n_radial /= rho
        align = n_radial
    rho -= r[:, None]
    return np.abs(rho, out=rho), align


def _evaluate_cone(models, normals, t, vv, rho, na, n_radial):
    """:func:`_evaluate` of cones from their :func:`_axial_terms` (half angle ``models[:, 6]``, sign ``[:, 7]``):
    the distance to the sheet where its nearest point is on it, else to the apex."""
    s = models[:, 7]
    ca, sa = np.cos(models[:, 6])[:, None], np.sin(models[:, 6])[:, None]
    align = None
    if normals is not None:  # s (ca n_radial / rho - sa na)
        n_radial -= t * na
        n_radial *= ca
        n_radial /= rho
        na *= sa
        n_radial -= na
        n_radial *= s[:, None]
        align = n_radial
    on_sheet = t * ca  # t ca + rho sa >= 0: nearest point on the sheet, else the apex
    on_sheet += rho * sa
    on_sheet = on_sheet >= 0.0
    rho *= ca  # |rho ca - t sa| on the sheet, |p - apex| off it
    t *= sa
    rho -= t
    np.abs(rho, out=rho)
    np.maximum(vv, 0.0, out=vv)
    np.sqrt(vv, out=vv)
    return np.where(on_sheet, rho, vv), align


def _evaluate_torus(models: np.ndarray, points: np.ndarray, normals: np.ndarray | None):
    """Distance to the tube ``| |p - q| - r |`` with ``q`` the nearest point of the tube's centre circle, and
    the cosine between the scan normal and ``sign (p - q) / |p - q|``."""
    c, a, big, small, s = models[:, :3], models[:, 3:6], models[:, 6], models[:, 7], models[:, 8]
    v = points[None, :, :] - c[:, None, :]  # (H, M, 3)
    t = np.einsum("hmi,hi->hm", v, a)
    radial = v - t[:, :, None] * a[:, None, :]
    rho = np.sqrt(np.maximum(np.einsum("hmi,hmi->hm", radial, radial), 1e-300))
    dr = rho - big[:, None]
    tube = np.sqrt(np.maximum(dr * dr + t * t, 1e-300))
    align = None
    if normals is not None:  # n . (dr u + t a) / tube, u = radial / rho
        nu = np.einsum("hmi,mi->hm", radial, normals) / rho
        na = normals @ a.T
        align = s[:, None] * (dr * nu + t * na.T) / tube
    return np.abs(tube - small[:, None]), align


def _squared_distance_to(centres: np.ndarray, points: np.ndarray, pp: np.ndarray) -> np.ndarray:
    """|p - c|^2 as p . p - 2 c . p + c . c, a fresh (H, M) buffer. Shapes: (H, 3), (M, 3), (1, M) -> (H, M)"""
    out = centres @ points.T
    out *= 2.0
    np.subtract(pp, out, out=out)
    out += np.einsum("ij,ij->i", centres, centres)[:, None]
    return out


def flipped(kind: str, model: np.ndarray) -> np.ndarray:
    """The same surface seen from the other side (plane normal and offset negated, else sign negated)."""
    out = np.array(model, dtype=np.float64, copy=True)
    if kind == "plane":
        out[:4] *= -1.0
    else:
        out[-1] *= -1.0
    return out


# --------------------------------------------------------------------------------- minimal-set solvers
# Each takes stacked samples p_i, n_i of shape (H, 3) and returns (models (H, width), valid (H,)).

def plane_from_point_normal(p1, n1):
    """Plane through a point with the point's normal (a one-point minimal set)."""
    return np.concatenate([n1, np.einsum("ij,ij->i", n1, p1)[:, None]], axis=1), np.ones(len(p1), bool)


def cylinder_from_two(p1, n1, p2, n2, min_sin: float = np.sin(np.radians(2.0))):
    """Cylinder from two oriented points: axis ``n1 x n2``; centre where the normal lines cross in the
    plane orthogonal to the axis; radius the mean distance of the two points to that crossing."""
    cr = np.cross(n1, n2)
    sn = np.linalg.norm(cr, axis=1)
    valid = sn > min_sin
    sn = np.where(valid, sn, 1.0)
    a = cr / sn[:, None]
    w = p2 - p1
    w -= np.einsum("ij,ij->i", w, a)[:, None] * a
    s = np.einsum("ij,ij->i", np.cross(w, n2), a) / sn
    t = np.einsum("ij,ij->i", np.cross(w, n1), a) / sn
    r = 0.5 * (np.abs(s) + np.abs(t))
    valid &= (np.sign(s) == np.sign(t)) & (np.abs(np.abs(s) - np.abs(t)) <= 0.25 * r) & (r > 0)
    centre = p1 + s[:, None] * n1
    return np.concatenate([a, centre, r[:, None], -np.sign(s)[:, None]], axis=1), valid


def cylinder_from_three(p1, n1, p2, n2, p3, n3, max_cos: float = np.sin(np.radians(15.0))):
    """Cylinder from three oriented points: axis orthogonal to all normals (smallest eigenvector of
    ``sum n n^T``), circle through the three points projected on the plane orthogonal to the axis.
    Position-based, so faceted prisms and noisy normals give a good radius."""
    nn = np.stack([n1, n2, n3], axis=1)
    _, vecs = np.linalg.eigh(np.einsum("hki,hkj->hij", nn, nn))
    a = vecs[:, :, 0]
    valid = (np.abs(np.einsum("hki,hi->hk", nn, a)) <= max_cos).all(axis=1)
    e1, e2 = orthonormal_basis(a)
    pts = np.stack([p1, p2, p3], axis=1)
    xy = np.stack([np.einsum("hki,hi->hk", pts, e1), np.einsum("hki,hi->hk", pts, e2)], axis=2)
    centre2, r = _circumcircle(xy)
    valid &= np.isfinite(r)
    centre2 = np.where(np.isfinite(centre2), centre2, 0.0)
    r = np.where(np.isfinite(r), r, 0.0)
    axial = np.einsum("hi,hi->h", p1, a)
    centre = centre2[:, :1] * e1 + centre2[:, 1:] * e2 + axial[:, None] * a
    radial = pts - centre[:, None, :]
    radial -= np.einsum("hki,hi->hk", radial, a)[:, :, None] * a[:, None, :]
    side = np.sign(np.einsum("hki,hki->hk", nn, radial))
    valid &= (side == side[:, :1]).all(axis=1) & (r > 0)
    return np.concatenate([a, centre, r[:, None], side[:, :1]], axis=1), valid


def sphere_from_two(p1, n1, p2, n2, min_sin: float = np.sin(np.radians(2.0))):
    """Sphere from two oriented points: centre at the closest approach of the two normal lines."""
    b = np.einsum("ij,ij->i", n1, n2)
    w0 = p1 - p2
    d, e = np.einsum("ij,ij->i", n1, w0), np.einsum("ij,ij->i", n2, w0)
    denom = 1.0 - b * b
    valid = denom > min_sin ** 2
    denom = np.where(valid, denom, 1.0)
    s = (b * e - d) / denom
    t = (e - b * d) / denom
    q1, q2 = p1 + s[:, None] * n1, p2 + t[:, None] * n2
    r = 0.5 * (np.abs(s) + np.abs(t))
    gap = np.linalg.norm(q1 - q2, axis=1)
    valid &= (np.sign(s) == np.sign(t)) & (np.abs(np.abs(s) - np.abs(t)) <= 0.1 * r) & (gap <= 0.1 * r)
    valid &= r > 0
    return np.concatenate([0.5 * (q1 + q2), r[:, None], -np.sign(s)[:, None]], axis=1), valid


def cone_from_three(p1, n1, p2, n2, p3, n3, min_det: float = 1e-3):
    """Cone from three oriented points: apex where the three tangent planes meet; axis normal to the plane
    through the three normal tips (all normals make the same angle with the axis)."""
    nn = np.stack([n1, n2, n3], axis=1)
    pts = np.stack([p1, p2, p3], axis=1)
    det = np.linalg.det(nn)
    valid = np.abs(det) > min_det
    safe = np.where(valid[:, None, None], nn, np.eye(3)[None])
    apex = np.linalg.solve(safe, np.einsum("hki,hki->hk", nn, pts)[:, :, None])[:, :, 0]
    a = np.cross(n2 - n1, n3 - n1)
    length = np.linalg.norm(a, axis=1)
    valid &= length > 1e-6
    a /= np.where(length > 1e-6, length, 1.0)[:, None]
    v = pts - apex[:, None, :]
    a *= np.sign(np.einsum("hki,hi->h", v, a) + 1e-300)[:, None]
    h = np.einsum("hki,hi->hk", v, a)
    radial = v - h[:, :, None] * a[:, None, :]
    side = np.sign(np.einsum("hki,hki->hk", nn, radial))
    sign = side[:, 0]
    sin_a = -sign * np.einsum("hki,hi->hk", nn, a).mean(axis=1)
    valid &= (side == side[:, :1]).all(axis=1) & (h > 0).all(axis=1) & (sin_a > 0) & (sin_a < 1)
    half = np.arcsin(np.clip(sin_a, 0.0, 1.0))
    return np.concatenate([apex, a, half[:, None], sign[:, None]], axis=1), valid


def revolution_axis(points: np.ndarray, normals: np.ndarray, axis: np.ndarray | None = None):
    """Axis of a surface of revolution from oriented points: the line that the normal lines meet best.

    A normal line ``(n, p x n)`` meets the line ``(a, abar)`` when ``a . (p x n) + abar . n = 0``; the least
    squares solution with ``|a| = 1`` is the smallest eigenvector of a Schur complement (Pottmann & Randrup,
    "Rotational and helical surface approximation"). Batched; returns (axis (H, 3) unit, point on the axis
    nearest the origin (H, 3), residual eigenvalue (H,)). With ``axis`` (3,) given only the line's position
    is fitted (``abar = -C^-1 B^T a``) and the residual is NaN.

    Shapes: points (H, K, 3), normals (H, K, 3) -> (H, 3), (H, 3), (H,)
    """
    rows = np.concatenate([np.cross(points, normals), normals], axis=2)  # (H, K, 6)
    m = np.einsum("hki,hkj->hij", rows, rows)
    a_blk, b_blk, c_blk = m[:, :3, :3], m[:, :3, 3:], m[:, 3:, 3:]
    c_blk = c_blk + 1e-12 * np.trace(c_blk, axis1=1, axis2=2)[:, None, None] * np.eye(3)
    if axis is not None:
        a = np.broadcast_to(np.asarray(axis, float) / np.linalg.norm(axis), (len(m), 3))
        abar = -np.linalg.solve(c_blk, np.einsum("hji,hj->hi", b_blk, a)[:, :, None])[:, :, 0]
        return a, np.cross(a, abar), np.full(len(m), np.nan)
    c_inv_bt = np.linalg.solve(c_blk, np.transpose(b_blk, (0, 2, 1)))  # C^-1 B^T
    schur = a_blk - b_blk @ c_inv_bt
    vals, vecs = np.linalg.eigh(0.5 * (schur + np.transpose(schur, (0, 2, 1))))
    a = vecs[:, :, 0]
    abar = -np.einsum("hij,hj->hi", c_inv_bt, a)
    return a, np.cross(a, abar), vals[:, 0]


def torus_from_lines(points: np.ndarray, normals: np.ndarray):
    """Torus from K >= 6 oriented points: the axis that their normal lines meet (:func:`revolution_axis`); in
    the half-plane through the axis the projected normal lines meet at the tube's centre (R, z0), least
    squares; r is the mean distance of the points to it.

    Shapes: points (H, K, 3), normals (H, K, 3) -> models (H, 9), valid (H,)
    """
    a, q, _ = revolution_axis(points, normals)
    v = points - q[:, None, :]
    z = np.einsum("hki,hi->hk", v, a)
    radial = v - z[:, :, None] * a[:, None, :]
    rho = np.linalg.norm(radial, axis=2)
    u = radial / np.maximum(rho, 1e-300)[:, :, None]
    nr, nz = np.einsum("hki,hki->hk", normals, u), np.einsum("hki,hi->hk", normals, a)
    # line through (rho, z) with direction (nr, nz): its normal (nz, -nr) . (X - (rho, z)) = 0
    g = np.stack([nz, -nr], axis=2)  # (H, K, 2)
    rhs = nz * rho - nr * z
    gtg = np.einsum("hki,hkj->hij", g, g) + 1e-12 * np.eye(2)
    sol = np.linalg.solve(gtg, np.einsum("hki,hk->hi", g, rhs)[:, :, None])[:, :, 0]
    big, z0 = sol[:, 0], sol[:, 1]
    dr, dz = rho - big[:, None], z - z0[:, None]
    dist = np.sqrt(dr * dr + dz * dz)
    small = dist.mean(axis=1)
    side = np.sign(dr * nr + dz * nz)
    sign = side[:, 0]
    valid = (side == side[:, :1]).all(axis=1) & np.all(np.isfinite(sol), axis=1)
    valid &= (small > 0) & (big > small) & (np.abs(dist - small[:, None]).max(axis=1) <= 0.25 * small)
    centre = q + z0[:, None] * a
    return np.concatenate([centre, a, big[:, None], small[:, None], sign[:, None]], axis=1), valid


def _circumcircle(xy: np.ndarray):
    """Circle through three 2-D points per row. Shapes: (H, 3, 2) -> centre (H, 2), radius (H,)."""
    a, b, c = xy[:, 0], xy[:, 1], xy[:, 2]
    d = 2.0 * (a[:, 0] * (b[:, 1] - c[:, 1]) + b[:, 0] * (c[:, 1] - a[:, 1]) + c[:, 0] * (a[:, 1] - b[:, 1]))
    aa, bb, cc = (a * a).sum(1), (b * b).sum(1), (c * c).sum(1)
    with np.errstate(divide="ignore", invalid="ignore"):
        ux = (aa * (b[:, 1] - c[:, 1]) + bb * (c[:, 1] - a[:, 1]) + cc * (a[:, 1] - b[:, 1])) / d
        uy = (aa * (c[:, 0] - b[:, 0]) + bb * (a[:, 0] - c[:, 0]) + cc * (b[:, 0] - a[:, 0])) / d
    centre = np.stack([ux, uy], axis=1)
    r = np.linalg.norm(a - centre, axis=1)
    return centre, np.where(np.abs(d) > 1e-12, r, np.inf)
