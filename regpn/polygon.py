"""Supershape parameters of regular polygon prisms.

:func:`polygon_params` gives the supershape of a regular m-gon prism: ``n1`` and ``n2 = n3`` are least-squares
fitted (scipy) to the regular m-gon's radius ``1 / cos(θ')`` (flats at radius 1, so the scale is half the
across-flats size), with every exponent at most 100, the bound of csgfit's refinement, so that a fit can
reproduce the body. The radius then errs by at most 0.5 % between the corners, which come out 0.35-0.66 % short
for m = 4 ... 12; a triangle's corners stay rounded (3.9 % short).
"""
from __future__ import annotations

import functools

import numpy as np

from . import supershape as ss

__all__ = ["FLAT", "polygon_params"]

#: flat caps: the profile exponent of prisms
FLAT = 100.0


@functools.lru_cache(maxsize=None)
def _polygon_exponents(m: int) -> tuple[float, float]:
    from scipy.optimize import least_squares

    theta = np.linspace(0.0, 2.0 * np.pi / m, 400)
    flat = (theta + np.pi / m) % (2.0 * np.pi / m) - np.pi / m
    target = -np.log(np.cos(flat))
    # start: n2 = n3 = n, n1 = k n tends to max(cos u, sin u)^(-1/k), the m-gon's corner ratio for this k
    k = np.log(2.0) / (2.0 * np.log(1.0 / np.cos(np.pi / m)))
    n = min(60.0, 100.0 / k)

    def residual(x):
        n1, n2 = np.exp(x)
        return np.log(ss.superformula(theta, m, n1, n2, n2)) - target

    lo, hi = np.log([0.5, 0.5]), np.log([100.0, 100.0])
    x0 = np.clip(np.log([k * n, n]), lo + 1e-6, hi - 1e-6)  # many sides (m > 40): the start leaves the bounds
    sol = least_squares(residual, x0, bounds=(lo, hi))
    n1, n2 = np.exp(sol.x)
    return float(n1), float(n2)


def polygon_params(m: int, profile: float = FLAT) -> np.ndarray:
    """Supershape parameters of a regular ``m``-gon prism (flats at radius 1, caps at z = +-1)."""
    n1, n2 = _polygon_exponents(int(m))
    return np.array([m, n1, n2, n2, 4, profile, profile, profile, 1, 1], dtype=np.float64)
