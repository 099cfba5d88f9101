"""One free-form body for a part that the segmentation cut into many faces (a hex nut's six flats, a star's
twenty facets): the "one supershape" hypothesis beside the "k boxes and cylinders" one.

The body's points are those of the part's outline: every segment except the holes (concave cylinders, cones
and tori going at least half way round, concave spheres). They are fitted in the part's extrusion frame --
local z along the direction that the most normals are parallel or perpendicular to, as the regressor was
trained -- from the regressor's prediction, the rounded-box template and *symmetry starts*: the dominant
harmonic of the side points' radius around the axis counts the sides, points, lobes or teeth (which least
squares cannot find by itself) and gives their phase. The assembly then decides between this one candidate
and the per-face ones by its objective (label error + size penalty): the body is kept only where it explains
the scan at least as well at fewer primitives. A body that is only a box, a cylinder or a sphere
(:func:`is_template_like`) is not offered: the exact kinds describe those.
"""
from __future__ import annotations

import numpy as np

from regpn.params import TEMPLATES

from ..geometry import frame_from_two
from .normalize import normalize_cluster, pca_frame
from .supershape_fit import FitResult, Start, fit_primitive

__all__ = ["body_indices", "extrusion_frame", "symmetry_count", "fit_body", "is_template_like"]

_ALIGNED = np.cos(np.radians(10.0))  # |n . a| above: a cap normal
_ACROSS = np.sin(np.radians(10.0))  # |n . a| below: a side normal
_MIN_HARMONIC, _MAX_HARMONIC = 3, 24


def body_indices(segments) -> np.ndarray:
    """Point indices of every segment but the holes: concave cylinders, cones and tori that go at least half
    way round their axis (bores, holes, countersinks, grooves) and concave spheres. A concave arc that does not
    (a tooth root, a star's valley, a fillet) is part of the outline; planes and free pieces always count."""
    def hole(s) -> bool:
        if s.convex or s.kind in ("plane", "free"):
            return False
        return s.kind == "sphere" or float(getattr(s.params, "arc_coverage", 1.0)) >= 0.5

    keep = [np.asarray(s.indices) for s in segments if not hole(s)]
    return np.unique(np.concatenate(keep)) if keep else np.zeros(0, dtype=np.int64)


def extrusion_frame(points, normals) -> tuple[np.ndarray, float]:
    """(frame (3, 3) with z the extrusion axis, share of normals parallel or perpendicular to it).

    Candidate axes: the PCA axes and the dominant normal directions; the one most normals are aligned with or
    across wins. x, y: the PCA of the points projected across the axis.
    """
    p, n = np.asarray(points, float), np.asarray(normals, float)
    frame = pca_frame(p)
    _, v = np.linalg.eigh(n.T @ n)
    axes = [frame[:, k] for k in range(3)] + [v[:, k] for k in range(3)]
    scores = []
    for a in axes:
        c = np.abs(n @ a)
        scores.append(float(np.mean((c > _ALIGNED) | (c < _ACROSS))))
    best = int(np.argmax(scores))
    a = axes[best] / np.linalg.norm(axes[best])
    flat = p - np.outer(p @ a, a)
    x = pca_frame(flat)[:, 0]
    x = x - (x @ a) * a
    if np.linalg.norm(x) < 1e-9:
        x = frame_from_two(a, np.eye(3)[int(np.argmin(np.abs(a)))])[:, 1]
    x = x / np.linalg.norm(x)
    return np.stack([x, np.cross(a, x), a], 1), scores[best]


def symmetry_count(points, normals, frame) -> tuple[int, float, float]:
    """(m, phase, strength): the dominant harmonic k in [3, 24] of the side points' radius r(θ) about the frame's
    z axis through the points' centre, the angle of its first maximum, and its amplitude over the mean radius.
    m = 0 when no harmonic stands out (a round body)."""
    p, n = np.asarray(points, float), np.asarray(normals, float)
    side = np.abs(n @ frame[:, 2]) < 0.5
    if side.sum() < 30:
        return 0, 0.0, 0.0
    q = (p[side] - p.mean(0)) @ frame
    q[:, :2] -= 0.5 * (q[:, :2].max(0) + q[:, :2].min(0))
    theta, r = np.arctan2(q[:, 1], q[:, 0]), np.hypot(q[:, 0], q[:, 1])
    bins = 360
    idx = ((theta + np.pi) / (2 * np.pi) * bins).astype(int) % bins
    count = np.bincount(idx, minlength=bins)
    prof = np.bincount(idx, weights=r, minlength=bins) / np.maximum(count, 1)
    if (count == 0).mean() > 0.2:
        return 0, 0.0, 0.0
    filled = np.where(count > 0, prof, np.interp(np.arange(bins), np.flatnonzero(count), prof[count > 0]))
    spectrum = np.fft.rfft(filled - filled.mean()) / bins
    mags = np.abs(spectrum[_MIN_HARMONIC:_MAX_HARMONIC + 1])
    k = int(np.argmax(mags)) + _MIN_HARMONIC
    strength = 2.0 * float(mags[k - _MIN_HARMONIC]) / max(float(filled.mean()), 1e-12)
    rest = np.delete(mags, k - _MIN_HARMONIC)
    if strength < 0.005 or mags.max() < 3.0 * np.median(rest):
        return 0, 0.0, strength
    phase = -float(np.angle(spectrum[k])) / k - np.pi  # first maximum of cos(k (θ - phase)), θ from -π
    return k, phase % (2 * np.pi / k), strength


def is_template_like(prim) -> bool:
    """True when a fitted body is what an exact candidate already is: a box (a sharp square section on a prism
    profile), a cylinder (a circle on a prism profile) or a sphere / ellipsoid (a circle on a dome profile). The
    exact kind is then the better answer (parametric, analytic in CAD), so the body is not offered."""
    from ..describe import profile_kind, section_kind
    from ..export import exact_kind

    if exact_kind(prim) is not None:
        return True
    kind, count, _, _ = section_kind(prim.shape)
    profile = profile_kind(prim.shape)
    return (kind == "polygon" and count == 4 and profile == "prism") or (kind == "circle" and profile != "rounded")


def fit_body(points, normals, *, regressor=None, seed: int = 0, noise: float | None = None, max_points: int = 256,
             max_nfev: int = 60, exponent_max: float = 100.0, regressor_points: int = 512) -> FitResult | None:
    """The best single free-form supershape for a part's outward points (see the module docstring); None when
    there are too few points.

    Shapes: points (N, 3), normals (N, 3) -> FitResult
    """
    p, n = np.asarray(points, float), np.asarray(normals, float)
    if len(p) < 50:
        return None
    R, _ = extrusion_frame(p, n)
    m, phase, _ = symmetry_count(p, n, R)
    norm = normalize_cluster(p, n, rotation=R)
    extra = []
    if m >= 3:
        extra = _symmetry_starts(m, phase, R, norm.centre, norm.scale)
    return fit_primitive(p, n, kinds=["regressor", "rounded_box"], regressor=regressor, seed=seed, noise=noise,
                         max_points=max_points, max_nfev=max_nfev, exponent_max=exponent_max,
                         regressor_points=regressor_points, frame=R, extra_starts=extra, name="body")


def _symmetry_starts(m: int, phase: float, R, centre, scale) -> list:
    """The m-gon and an m-pointed star, turned so that their corners / points meet the measured ones."""
    from ..freeform_parts import polygon_params

    # symmetry starts: the m-gon and an m-pointed star, turned so their corners / points meet the measured ones
    turn = phase - np.pi / m
    c, s = np.cos(turn), np.sin(turn)
    Rm = R @ np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    profile = TEMPLATES["box"][5]
    star = np.array([m, 2.5, 7.0, 7.0, 4, profile, profile, profile, 1, 1], float)
    return [Start("supershape", polygon_params(m), Rm, centre, scale, f"symmetry-{m}-polygon"),
            Start("supershape", star, Rm, centre, scale, f"symmetry-{m}-star")]
