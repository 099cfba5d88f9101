"""Analytic surfaces of a segmentation and the part's dominant frames (inputs of candidate generation).

Surfaces are re-estimated from each segment's points and normals (plane: mean normal and median offset;
cylinder: axis from the segment, centre and radius from a circle fit; sphere: algebraic fit), so the
candidates do not depend on how a detector parametrizes its fits; cones and tori keep the detector's robust
least-squares fit.  Frames come from pairs of orthogonal
dominant directions (plane normals and cylinder axes merged within 6 degrees).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..geometry import axis_from_normals, circle_fit, frame_from_two, orthonormal_basis, sphere_fit

__all__ = ["Surfaces", "PlaneSurface", "CylinderSurface", "SphereSurface", "ConeSurface", "TorusSurface",
           "surfaces_from_segments",
           "dominant_frames", "ALIGN_COS"]

ALIGN_COS = np.cos(np.radians(6.0))
_ORTHO_SIN = np.sin(np.radians(6.0))


@dataclass(frozen=True, eq=False)
class PlaneSurface:
    normal: np.ndarray
    offset: float
    indices: np.ndarray


@dataclass(frozen=True, eq=False)
class CylinderSurface:
    """Axis (unit), centre on the axis, radius, [lo, hi] extent along the axis from the centre; outward
    True for a boss (normals away from the axis), False for a hole."""

    axis: np.ndarray
    centre: np.ndarray
    radius: float
    lo: float
    hi: float
    outward: bool
    indices: np.ndarray


@dataclass(frozen=True, eq=False)
class SphereSurface:
    centre: np.ndarray
    radius: float
    outward: bool
    indices: np.ndarray


@dataclass(frozen=True, eq=False)
class ConeSurface:
    """Apex, axis (unit, from the apex into the opening), half angle (radians), [lo, hi] extent of the
    segment along the axis from the apex (lo > 0); outward as for cylinders (False: a countersink)."""

    apex: np.ndarray
    axis: np.ndarray
    half_angle: float
    lo: float
    hi: float
    outward: bool
    indices: np.ndarray


@dataclass(frozen=True, eq=False)
class TorusSurface:
    """Centre, axis (unit), major radius R, minor radius r; outward False for a groove."""

    centre: np.ndarray
    axis: np.ndarray
    major: float
    minor: float
    outward: bool
    indices: np.ndarray


@dataclass(frozen=True, eq=False)
class Surfaces:
    planes: tuple
    cylinders: tuple
    spheres: tuple
    cones: tuple = ()
    tori: tuple = ()


def surfaces_from_segments(points, normals, segments) -> Surfaces:
    """Plane / cylinder / sphere / cone / torus surfaces of a segmentation (see the module docstring).

    Shapes: points (N, 3), normals (N, 3), segments: sequence of ``Segment`` -> Surfaces
    """
    P, Nn = np.asarray(points, float), np.asarray(normals, float)
    planes, cyls, sphs, cones, tori = [], [], [], [], []
    for seg in segments:
        idx = np.asarray(seg.indices, dtype=np.int64)
        if len(idx) < 3:
            continue
        p, n = P[idx], Nn[idx]
        if seg.kind == "plane":
            nm = n.mean(0)
            if np.linalg.norm(nm) < 1e-6:
                continue
            nm /= np.linalg.norm(nm)
            planes.append(PlaneSurface(nm, float(np.median(p @ nm)), idx))
        elif seg.kind == "cylinder":
            axis = getattr(seg.params, "axis", None)
            if axis is None:
                axis = axis_from_normals(n)
            axis = np.asarray(axis, float) / np.linalg.norm(axis)
            x, y = orthonormal_basis(axis)
            cx, cy, r = circle_fit(p @ x, p @ y, fallback=True)
            t = p @ axis
            mid = 0.5 * (t.min() + t.max())
            centre = cx * x + cy * y + mid * axis
            radial = p - centre - np.outer((p - centre) @ axis, axis)
            outward = float(np.mean(np.einsum("ij,ij->i", radial, n))) > 0
            cyls.append(CylinderSurface(axis, centre, float(r), float(t.min() - mid), float(t.max() - mid),
                                        outward, idx))
        elif seg.kind == "sphere":
            fit = sphere_fit(p)
            if fit is None:
                continue
            c, r = fit
            outward = float(np.mean(np.einsum("ij,ij->i", p - c, n))) > 0
            sphs.append(SphereSurface(c, r, outward, idx))
        elif seg.kind == "cone":
            f = seg.params
            t = (p - f.apex) @ f.axis
            if t.min() > 0:
                cones.append(ConeSurface(np.asarray(f.apex, float), np.asarray(f.axis, float), float(f.half_angle),
                                         float(t.min()), float(t.max()), bool(seg.convex), idx))
        elif seg.kind == "torus":
            f = seg.params
            tori.append(TorusSurface(np.asarray(f.centre, float), np.asarray(f.axis, float), float(f.major_radius),
                                     float(f.minor_radius), bool(seg.convex), idx))
    return Surfaces(tuple(planes), tuple(cyls), tuple(sphs), tuple(cones), tuple(tori))


def dominant_frames(surfaces: Surfaces, points, max_frames: int = 6) -> list[np.ndarray]:
    """Orthonormal frames (columns = axes) from pairs of orthogonal dominant directions.

    Directions: plane normals and cylinder / cone / torus axes weighted by their point counts, merged up to sign within
    6 degrees. A direction without an orthogonal partner gets a frame completed by the PCA of the points
    in its orthogonal plane; no directions at all give the PCA frame.

    Shapes: points (N, 3) -> list of (3, 3)
    """
    from ..fit.normalize import pca_frame

    dirs: list[list] = []  # [direction, weight]
    items = [(pl.normal, len(pl.indices)) for pl in surfaces.planes]
    items += [(c.axis, len(c.indices)) for c in (*surfaces.cylinders, *surfaces.cones, *surfaces.tori)]
    for d, w in sorted(items, key=lambda it: -it[1]):
        for entry in dirs:
            c = float(entry[0] @ d)
            if abs(c) > ALIGN_COS:
                v = entry[0] * entry[1] + np.sign(c) * d * w
                entry[0], entry[1] = v / np.linalg.norm(v), entry[1] + w
                break
        else:
            dirs.append([np.asarray(d, float) / np.linalg.norm(d), w])
    P = np.asarray(points, float)
    frames: list[tuple[float, np.ndarray]] = []
    paired = set()
    for i in range(len(dirs)):
        for j in range(i + 1, len(dirs)):
            if abs(float(dirs[i][0] @ dirs[j][0])) < _ORTHO_SIN:
                paired.update((i, j))
                frames.append((dirs[i][1] + dirs[j][1], frame_from_two(dirs[i][0], dirs[j][0])))
    for i, (d, w) in enumerate(dirs):
        if i not in paired:
            flat = P - np.outer(P @ d, d)
            v2 = pca_frame(flat)[:, 0]
            frames.append((0.5 * w, frame_from_two(d, v2 - (v2 @ d) * d)))
    if not frames:
        frames.append((1.0, pca_frame(P)))
    frames.sort(key=lambda f: -f[0])
    unique: list[np.ndarray] = []
    for _, F in frames:
        if not any(_same_frame(F, G) for G in unique):
            unique.append(F)
    return unique[:max_frames]


def _same_frame(F, G):
    M = np.abs(F.T @ G)
    return bool(np.all(M.max(1) > ALIGN_COS))
