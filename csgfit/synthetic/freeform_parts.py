"""Seeded parts whose body is one free-form supershape: the scene kinds of :data:`FREEFORM_KINDS`.

Every template returns a ground-truth :class:`~csgfit.csg.tree.CSGTree` in millimetres whose first leaf is the
body, a ``supershape`` primitive named ``"body"``, combined with cylinders (bores, holes, bosses):

* ``polygon_prism``: a regular m-gon prism, m = 3 ... 12 (a nut: minus a bore);
* ``star_knob``: a star prism of m = 5 ... 8 points with a cylindrical boss on top, minus a bore;
* ``gear_disc``: a disc with m = 10 ... 20 shallow teeth, minus a bore;
* ``rounded_plate``: a rounded-rectangle plate (m = 4, n = 4 ... 8) minus two holes;
* ``superellipsoid_block``: a rounded block (all exponents 3 ... 6) minus a hole;
* ``dome``: a round dome (circle section, profile exponent 2.5 ... 4) on a cylindrical base.

Polygon bodies take their parameters from :func:`regpn.polygon.polygon_params`.
"""
from __future__ import annotations

from typing import Callable

import numpy as np

from regpn.polygon import FLAT as _FLAT, polygon_params

from ..csg.tree import CSGTree
from ..csg.primitives import Primitive

__all__ = ["FREEFORM_TEMPLATES", "FREEFORM_KINDS", "FREEFORM_PRIMITIVES", "body_symmetry"]

_Z = (0.0, 0.0, 1.0)


def _body(params, centre, half_extents) -> Primitive:
    return Primitive(np.asarray(params, float), centre, None, half_extents, "supershape", "body")


def _bore(radius: float, length: float, centre=(0.0, 0.0, 0.0), name: str = "bore") -> Primitive:
    return Primitive.cylinder(centre, _Z, radius, length, name=name)


def _polygon_prism(rng: np.random.Generator) -> CSGTree:
    m = int(rng.integers(3, 13))
    flats = rng.uniform(20.0, 60.0)
    height = rng.uniform(0.2, 0.6) * flats
    body = _body(polygon_params(m), (0, 0, 0), [flats / 2, flats / 2, height / 2])
    inner = flats / 2 * (0.5 if m == 3 else np.cos(np.pi / m))  # keep a wall at the flats
    return CSGTree.difference(body, _bore(rng.uniform(0.3, 0.6) * inner, 2 * height))


def _star_knob(rng: np.random.Generator) -> CSGTree:
    m = int(rng.integers(5, 9))
    n1, n2 = rng.uniform(1.5, 3.0), rng.uniform(5.0, 9.0)
    inner, height = rng.uniform(12.0, 25.0), rng.uniform(8.0, 20.0)
    body = _body([m, n1, n2, n2, 4, _FLAT, _FLAT, _FLAT, 1, 1], (0, 0, 0), [inner, inner, height / 2])
    boss_h = rng.uniform(0.3, 0.8) * height
    boss = Primitive.cylinder((0, 0, height / 2 + boss_h / 2 - 0.5), _Z, rng.uniform(0.4, 0.7) * inner,
                              boss_h + 1.0, name="boss")
    return CSGTree.difference(CSGTree.union(body, boss), _bore(rng.uniform(0.15, 0.3) * inner, 4 * height))


def _gear_disc(rng: np.random.Generator) -> CSGTree:
    m = int(rng.integers(10, 21))
    n1 = rng.uniform(15.0, 30.0)
    n2 = 2.0 + rng.uniform(0.25, 0.45) * n1  # teeth 1.1-1.25 x the root radius: 2^((n2 - 2) / 2 n1)
    root, thick = rng.uniform(20.0, 45.0), rng.uniform(5.0, 14.0)
    body = _body([m, n1, n2, n2, 4, _FLAT, _FLAT, _FLAT, 1, 1], (0, 0, 0), [root, root, thick / 2])
    return CSGTree.difference(body, _bore(rng.uniform(0.15, 0.35) * root, 3 * thick))


def _rounded_plate(rng: np.random.Generator) -> CSGTree:
    n = rng.uniform(4.0, 8.0)
    lx = rng.uniform(30.0, 60.0)
    ly, t = rng.uniform(0.4, 0.8) * lx, rng.uniform(4.0, 10.0)
    body = _body([4, n, n, n, 4, _FLAT, _FLAT, _FLAT, 1, 1], (0, 0, 0), [lx / 2, ly / 2, t / 2])
    r = rng.uniform(0.08, 0.18) * ly
    x = rng.uniform(0.45, 0.65) * lx / 2
    return CSGTree.difference(body, _bore(r, 3 * t, (-x, 0, 0), "hole"), _bore(r, 3 * t, (x, 0, 0), "hole"))


def _superellipsoid_block(rng: np.random.Generator) -> CSGTree:
    n, big_n = rng.uniform(3.0, 6.0), rng.uniform(3.0, 6.0)
    half = rng.uniform(12.0, 35.0, 3)
    body = _body([4, n, n, n, 4, big_n, big_n, big_n, 1, 1], (0, 0, 0), half)
    return CSGTree.difference(body, _bore(rng.uniform(0.15, 0.3) * half[:2].min(), 4 * half[2]))


def _dome(rng: np.random.Generator) -> CSGTree:
    big_n = rng.uniform(2.5, 4.0)
    radius, base_h = rng.uniform(15.0, 35.0), rng.uniform(5.0, 15.0)
    height = rng.uniform(0.5, 1.0) * radius
    body = _body([4, 2, 2, 2, 4, big_n, big_n, big_n, 1, 1], (0, 0, base_h), [radius, radius, height])
    base = Primitive.cylinder((0, 0, base_h / 2), _Z, radius * rng.uniform(1.05, 1.3), base_h, name="base")
    return CSGTree.union(body, base)


FREEFORM_TEMPLATES: dict[str, Callable[[np.random.Generator], CSGTree]] = {
    "polygon_prism": _polygon_prism, "star_knob": _star_knob, "gear_disc": _gear_disc,
    "rounded_plate": _rounded_plate, "superellipsoid_block": _superellipsoid_block, "dome": _dome,
}
#: Scene kinds whose body is a free-form supershape.
FREEFORM_KINDS: tuple[str, ...] = tuple(FREEFORM_TEMPLATES)
#: Primitives in each template's ground-truth tree.
FREEFORM_PRIMITIVES: dict[str, tuple[int, int]] = {
    "polygon_prism": (2, 2), "star_knob": (3, 3), "gear_disc": (2, 2), "rounded_plate": (3, 3),
    "superellipsoid_block": (2, 2), "dome": (2, 2),
}


def body_symmetry(tree: CSGTree) -> int:
    """The symmetry ``m`` (sides, points, lobes, teeth) of a ground-truth tree's body."""
    body = next(p for p in tree.primitives() if p.name == "body")
    return int(round(float(body.shape[0])))
