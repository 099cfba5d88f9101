"""Cones and tori: the two primitive kinds that are not supershapes, as unit shapes in a local frame.

Both are solids of revolution about the local z axis; a primitive's pose and per-axis scale place them
(:class:`csgfit.csg.primitives.Primitive`). Each has one shape parameter:

* ``cone`` -- a frustum ``|z| <= 1``, radius 1 at ``z = -1`` and ``taper`` (in [0, 1]) at ``z = +1``
  (taper 0: a sharp cone, 1: a cylinder). Scale ``(r_bottom, r_bottom, height / 2)``.
* ``torus`` -- the tube of radius ``tube`` (in (0, 1)) around the unit circle in the z = 0 plane: major
  radius 1, minor radius ``tube``. Scale ``(R, R, R)``.

Meshes come from manifold3d (``Manifold.cylinder``, ``Manifold.revolve``), so they are closed and
consistently oriented.
"""
from __future__ import annotations

import math

import numpy as np

__all__ = ["REVOLVED_KINDS", "PARAM", "check_param", "inside_outside", "local_mesh", "unit_volume",
           "local_extent"]

#: Kind -> name of its one shape parameter.
PARAM: dict[str, str] = {"cone": "taper", "torus": "tube"}
REVOLVED_KINDS: tuple[str, ...] = tuple(PARAM)


def check_param(kind: str, value: float) -> str | None:
    """None when ``value`` is a valid shape parameter of ``kind``, else the reason (one line)."""
    v = float(value)
    if not math.isfinite(v):
        return f"{kind} {PARAM[kind]} must be finite, got {value!r}"
    if kind == "cone" and not 0.0 <= v <= 1.0:
        return f"cone taper (top radius / bottom radius) must lie in [0, 1], got {v}"
    if kind == "torus" and not 0.0 < v < 1.0:
        return f"torus tube (minor radius / major radius) must lie in (0, 1), got {v}"
    return None


def inside_outside(kind: str, param: float, q: np.ndarray) -> np.ndarray:
    """A function of local points that is > 0 inside, 0 on the surface and < 0 outside (a distance in the
    local frame for tori; for cones the smaller of the cap and the slanted-side distances).

    Shapes: q (..., 3) -> (...)
    """
    q = np.asarray(q, dtype=np.float64)
    rho = np.hypot(q[..., 0], q[..., 1])
    z = q[..., 2]
    if kind == "torus":
        return float(param) - np.hypot(rho - 1.0, z)
    k = float(param)
    radius = 1.0 + 0.5 * (k - 1.0) * (z + 1.0)  # 1 at z = -1, k at z = +1
    side = (radius - rho) / math.hypot(1.0, 0.5 * (1.0 - k))
    return np.minimum(1.0 - np.abs(z), side)


def local_mesh(kind: str, param: float, n_theta: int, n_phi: int) -> tuple[np.ndarray, np.ndarray]:
    """Closed outward triangle mesh of the unit shape: ``n_theta`` segments around the axis, ``n_phi``
    around a torus's tube.

    Shapes: -> vertices (V, 3) float64, faces (F, 3) int64
    """
    import manifold3d as m3d

    if kind == "torus":
        circle = m3d.CrossSection.circle(float(param), int(n_phi)).translate((1.0, 0.0))
        solid = m3d.Manifold.revolve(circle, int(n_theta))
    else:
        solid = m3d.Manifold.cylinder(2.0, 1.0, float(param), int(n_theta), True)
    mesh = solid.to_mesh()
    return np.asarray(mesh.vert_properties, dtype=np.float64)[:, :3], np.asarray(mesh.tri_verts, dtype=np.int64)


def unit_volume(kind: str, param: float) -> float:
    """Exact volume of the unit shape (frustum ``2 pi / 3 (1 + k + k^2)``, torus ``2 pi^2 tube^2``)."""
    k = float(param)
    if kind == "torus":
        return 2.0 * math.pi ** 2 * k * k
    return 2.0 * math.pi / 3.0 * (1.0 + k + k * k)


def local_extent(kind: str, param: float) -> np.ndarray:
    """Half-extents of the unit shape's bounding box. Shapes: -> (3,)"""
    if kind == "torus":
        return np.array([1.0 + param, 1.0 + param, float(param)])
    return np.ones(3)
