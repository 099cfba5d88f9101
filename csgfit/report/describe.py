"""Plain-language descriptions of primitives ("hexagonal prism, 6 sides, across-flats 34.0, height 12.0").

A supershape is the spherical product of two superformula curves: the section r1(θ) (symmetry ``m``, exponents
``n1..n3``) and the profile r2(φ) (``M``, ``N1..N3``). The description reads both from the curves themselves,
sampled with :func:`regpn.supershape.superformula`, not from fixed parameter values:

* the section: a circle (r1 constant), a polygon (convex, ``m`` sides; "rounded" when its corners fall short of
  the regular polygon's), a star or lobed outline (not convex:
  ``m`` points or lobes; many small lobes read as teeth), with its across-flats (twice the smallest radius) and
  across-corners (twice the largest) sizes in the scan's units;
* the profile: a prism (the square's corners: flat caps and side), a dome / ellipsoidal body (r2 constant), or
  rounded (anything between).

Lengths are in the scan's units (``units`` appends a unit name).
"""
from __future__ import annotations

import numpy as np

from regpn import supershape as ss

__all__ = ["describe", "section_kind", "profile_kind"]

_POLYGON_NAMES = {3: "triangular", 4: "square", 5: "pentagonal", 6: "hexagonal", 7: "heptagonal", 8: "octagonal",
                  9: "nonagonal", 10: "decagonal", 11: "hendecagonal", 12: "dodecagonal"}
_SAMPLES = 1440


def section_kind(shape) -> tuple[str, int, float, float]:
    """``(kind, count, r_min, r_max)`` of the unit section r1(θ): kind "circle", "polygon", "star", "lobed" or
    "teeth"; ``count`` the sides / points / lobes (the symmetry ``m`` rounded); radii of the unit section."""
    p = np.asarray(shape, dtype=np.float64)
    theta = np.linspace(-np.pi, np.pi, _SAMPLES, endpoint=False)
    r = np.asarray(ss.superformula(theta, *p[:4], p[8], p[9]), dtype=np.float64)
    r_min, r_max = float(r.min()), float(r.max())
    count = int(round(float(p[0])))
    if r_max - r_min <= 1e-3 * r_max or count == 0:
        return "circle", 0, r_min, r_max
    xy = np.c_[r * np.cos(theta), r * np.sin(theta)]
    area = 0.5 * abs(float(np.sum(xy[:, 0] * np.roll(xy[:, 1], -1) - np.roll(xy[:, 0], -1) * xy[:, 1])))
    from scipy.spatial import ConvexHull

    convexity = area / float(ConvexHull(xy).volume)
    if convexity > 0.995:
        sharp = count >= 3 and r_max / r_min >= 0.97 / np.cos(np.pi / count)  # the regular polygon's corners
        return ("polygon" if sharp else "rounded polygon"), count, r_min, r_max
    if count >= 10 and (r_max - r_min) < 0.25 * r_max:
        return "teeth", count, r_min, r_max
    return ("star" if convexity < 0.85 else "lobed"), count, r_min, r_max


def profile_kind(shape) -> str:
    """"prism" when the profile has the square's corners (r2 max / min >= 97 % of sqrt 2: flat caps and
    side), "dome" when r2 is constant, else "rounded"."""
    p = np.asarray(shape, dtype=np.float64)
    phi = np.linspace(-np.pi / 2, np.pi / 2, 721)
    r2 = np.asarray(ss.superformula(phi, *p[4:8], p[8], p[9]), dtype=np.float64)
    ratio = float(r2.max() / r2.min())
    if ratio <= 1.001:
        return "dome"
    return "prism" if ratio >= 0.97 * np.sqrt(2.0) else "rounded"


def describe(prim, units: str = "") -> str:
    """One line saying what ``prim`` (a :class:`csgfit.csg.primitives.Primitive`) is, with its main dimensions."""
    u = f" {units}" if units else ""

    def num(x: float) -> str:  # three significant digits below 0.1 (a part measured in metres), else 0.01 / 0.1
        return f"{x:.3g}" if 0 < abs(x) < 0.1 else (f"{x:.2f}" if abs(x) < 10 else f"{x:.1f}")

    dims = prim.dimensions()
    if prim.kind == "box":
        return f"box {num(dims['size_x'])} x {num(dims['size_y'])} x {num(dims['size_z'])}{u}"
    if prim.kind == "cylinder":
        return f"cylinder, diameter {num(2 * dims['radius'])}{u}, height {num(dims['height'])}{u}"
    if prim.kind == "sphere":
        return f"sphere, diameter {num(2 * dims['radius'])}{u}"
    if prim.kind == "cone":
        angle = np.degrees(np.arctan2(dims["radius_bottom"] - dims["radius_top"], dims["height"]))
        return (f"cone, diameters {num(2 * dims['radius_bottom'])} and {num(2 * dims['radius_top'])}{u}, height "
                f"{num(dims['height'])}{u}, half angle {angle:.1f} deg")
    if prim.kind == "torus":
        return f"torus, major radius {num(dims['major_radius'])}{u}, tube radius {num(dims['minor_radius'])}{u}"
    kind, count, r_min, r_max = section_kind(prim.shape)
    sx, sy, sz = (float(v) for v in prim.scale)
    scale = 0.5 * (sx + sy)
    height = f"height {num(2 * sz)}{u}"
    profile = profile_kind(prim.shape)
    body = {"prism": "prism", "dome": "dome", "rounded": "block with rounded edges"}[profile]
    if kind == "circle":
        if profile == "dome":
            return f"ellipsoid, diameters {num(2 * sx)} x {num(2 * sy)} x {num(2 * sz)}{u}"
        return f"round {body}, diameter {num(2 * scale * r_max)}{u}, {height}"
    flats, corners = num(2 * scale * r_min), num(2 * scale * r_max)
    if abs(sx - sy) > 1e-3 * max(sx, sy):  # stretched: the two sizes across the flats / corners
        flats = f"{num(2 * sx * r_min)} x {num(2 * sy * r_min)}"
        corners = f"{num(2 * sx * r_max)} x {num(2 * sy * r_max)}"
    if kind in ("polygon", "rounded polygon"):
        name = _POLYGON_NAMES.get(count, f"{count}-sided")
        if count == 4 and abs(sx - sy) > 1e-3 * max(sx, sy):
            name = "rectangular"
        name = name if kind == "polygon" else f"rounded {name}"
        return f"{name} {body}, {count} sides, across-flats {flats}{u}, across-corners {corners}{u}, {height}"
    word = {"star": "star", "lobed": "lobed", "teeth": "gear-like"}[kind]
    what = {"star": "points", "lobed": "lobes", "teeth": "teeth"}[kind]
    return f"{word} {body}, {count} {what}, outer diameter {corners}{u}, inner {flats}{u}, {height}"
