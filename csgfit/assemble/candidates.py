"""Candidate solids for the CSG search, generated from the detected surfaces.

The search can only pick what is proposed here, so the generator is generous and deduplicates:

* boxes from every plane face of every dominant frame: the face's footprint snapped to the frame's
  plane offsets in the two in-plane directions (and variants pushed out to the part's bounding box), and
  its depth to each plane offset behind it (solids) or in front of it (cavities, one-sided included);
* cylinders from cylinder segments, their ends snapped to planes along the axis, extended through the
  part for holes (both ends, either end);
* spheres from sphere segments, and the fitted primitives of free clusters;
* cones (frustums) from cone segments, their ends snapped to planes across the axis like cylinders (a
  countersink is extended through the open side along its slope); tori from torus segments as fitted;
* the part's oriented bounding box in every frame.

Solid vs cavity comes from the normals: scan normals pointing into a primitive make it a cavity.
Cavity bounds that reach the part's bounding box are pushed past it so differences cut cleanly.
"""
from __future__ import annotations

import numpy as np

from regpn import supershape as ss

from ..geometry import frame_from_axis
from ..fit import BOX_SHAPE, CYLINDER_SHAPE, SPHERE_SHAPE, Start
from .cells import cell_boxes
from .solids import Candidate, box_candidate, merge_offsets, open_cavity
from ..csg.primitives import Primitive
from .surfaces import (ALIGN_COS, ConeSurface, CylinderSurface, PlaneSurface, SphereSurface, Surfaces,
                       TorusSurface, dominant_frames, surfaces_from_segments)

__all__ = ["Candidate", "Surfaces", "PlaneSurface", "CylinderSurface", "SphereSurface", "surfaces_from_segments",
           "dominant_frames", "generate_candidates", "inside_matrix", "candidate_from_primitive"]



def generate_candidates(points, surfaces: Surfaces, frames, *, tol: float, free=(), max_depths: int = 3,
                        normals=None, cell_frames: int = 2, vote_points=None):
    """All candidate solids and cavities (deduplicated, in a deterministic order).

    ``tol``: position tolerance for snapping/merging (scan units); ``free``: sequence of
    ``(Primitive, FitStats | None, role)`` for fitted free clusters. With ``normals``, the first
    ``cell_frames`` frames also get cell boxes: the plane offsets cut the bounding box into cells, each
    labelled by a normal vote at its centre, and maximal boxes of solid (and of empty) cells are added;
    ``vote_points`` (default ``points``) are the points of that vote, one per row of ``normals``.

    Shapes: points (N, 3), normals (N, 3) -> list of Candidate
    """

    P = np.asarray(points, float)
    diag = float(np.linalg.norm(P.max(0) - P.min(0)))
    margin = 0.05 * diag
    out: list[Candidate] = []
    for fi, F in enumerate(frames):
        out.extend(_frame_boxes(P, surfaces.planes, F, fi, tol, margin, max_depths))
        if normals is not None and fi < cell_frames:
            V = P if vote_points is None else np.asarray(vote_points, float)
            out.extend(cell_boxes(V, np.asarray(normals, float), surfaces.planes, F, fi, tol, margin))
    for cyl in surfaces.cylinders:
        out.extend(_cylinder_candidates(P, cyl, surfaces.planes, frames, tol, margin))
    for sph in surfaces.spheres:
        out.append(Candidate("sphere", 1 if sph.outward else -1, SPHERE_SHAPE, np.eye(3), sph.centre,
                             np.full(3, sph.radius), "sphere"))
    for cone in surfaces.cones:
        out.extend(_cone_candidates(P, cone, surfaces.planes, tol, margin))
    for tor in surfaces.tori:
        prim = Primitive.torus(tor.centre, tor.axis, tor.major, tor.minor)
        out.append(candidate_from_primitive(prim, 1 if tor.outward else -1, source="torus"))
    for prim, stats, role in free:
        out.append(candidate_from_primitive(prim, role, stats))
    return _dedupe(out, tol)


def candidate_from_primitive(prim, role: int, stats=None, source: str = "free") -> Candidate:
    """Wrap a fitted :class:`~csgfit.csg.primitives.Primitive` as a search candidate."""
    kind = prim.kind if prim.kind in ("box", "cylinder", "sphere", "cone", "torus") else "supershape"
    return Candidate(kind, int(role), np.asarray(prim.shape, float), np.asarray(prim.matrix, float),
                     np.asarray(prim.translation, float), np.asarray(prim.scale, float), source, fit=stats,
                     primitive=prim)


def inside_matrix(candidates, samples, frames) -> np.ndarray:
    """Inside test of every candidate at every sample, computed once (boxes by frame projections).

    A frame's boxes test only the samples in the box's range along the frame axis where that range holds the
    fewest (the samples sorted along each frame axis once, the ranges found by binary search): most boxes
    span a small part of the part, and the same closed-interval tests on fewer samples give the same matrix.

    Shapes: samples (S, 3) -> (K, S) bool
    """
    X = np.asarray(samples, float)
    proj = [X @ F for F in frames]
    order = [[np.argsort(q[:, j], kind="stable") for j in range(3)] for q in proj]
    along = [np.stack([q[o[j], j] for j in range(3)]) for q, o in zip(proj, order)]  # (3, S) sorted per axis
    out = np.zeros((len(candidates), len(X)), dtype=bool)
    for k, c in enumerate(candidates):
        if c.kind == "box" and c.frame >= 0:
            f = c.frame
            lo = [int(np.searchsorted(along[f][j], c.lo[j], side="left")) for j in range(3)]
            hi = [int(np.searchsorted(along[f][j], c.hi[j], side="right")) for j in range(3)]
            j = int(np.argmin([h - a for a, h in zip(lo, hi)]))
            if hi[j] <= lo[j]:
                continue
            idx = order[f][j][lo[j]:hi[j]]
            q = proj[f][idx]
            m = np.ones(len(idx), dtype=bool)
            for i in range(3):
                if i != j:
                    m &= (q[:, i] >= c.lo[i]) & (q[:, i] <= c.hi[i])
            out[k, idx[m]] = True
        else:
            out[k] = c.contains(X)
    return out


# ------------------------------------------------------------------------------------------------
# boxes
# ------------------------------------------------------------------------------------------------
def _frame_boxes(P, planes, F, fi, tol, margin, max_depths):
    Q = P @ F
    bb_lo, bb_hi = Q.min(0), Q.max(0)
    offsets = [[bb_lo[k], bb_hi[k]] for k in range(3)]
    faces = []
    for pl in planes:
        c = pl.normal @ F
        k = int(np.argmax(np.abs(c)))
        if abs(c[k]) < ALIGN_COS:
            continue
        q = Q[pl.indices]
        o = float(np.median(q[:, k]))
        offsets[k].append(o)
        faces.append((k, int(np.sign(c[k])), o, q.min(0), q.max(0)))
    offs = [merge_offsets(np.array(v), tol) for v in offsets]
    boxes: list[Candidate] = [box_candidate(F, fi, bb_lo, bb_hi, 1, "obb")]
    for k, sgn, o, qlo, qhi in faces:
        j, l = [a for a in range(3) if a != k]
        for role in (1, -1):
            side = -sgn if role > 0 else sgn  # solids lie behind the face, cavities in front of it
            depths = [d for d in offs[k] if side * (d - o) > tol]
            depths.sort(key=lambda d: abs(d - o))
            far = bb_lo[k] if side < 0 else bb_hi[k]
            depths = depths[:max_depths] + [far]
            for fl, fh in _footprints(qlo, qhi, (j, l), offs, bb_lo, bb_hi, tol):
                for d in dict.fromkeys(np.round(depths, 12)):
                    lo, hi = np.empty(3), np.empty(3)
                    lo[[j, l]], hi[[j, l]] = fl, fh
                    lo[k], hi[k] = min(o, d), max(o, d)
                    if role < 0:
                        lo, hi = open_cavity(lo, hi, bb_lo, bb_hi, faces, tol, margin)
                    if np.all(hi - lo > 2 * tol):
                        boxes.append(box_candidate(F, fi, lo, hi, role, f"face{k}{'+' if sgn > 0 else '-'}"))
    return boxes


def _footprints(qlo, qhi, axes, offs, bb_lo, bb_hi, tol):
    """Footprint variants of a face in its two in-plane axes: snapped; outward-snapped; each side and
    each axis pushed out to the bounding box; everything pushed out."""
    snap_lo = np.array([_snap(qlo[a], offs[a], 3 * tol) for a in axes])
    snap_hi = np.array([_snap(qhi[a], offs[a], 3 * tol) for a in axes])
    out_lo = np.array([_snap_out(qlo[a], offs[a], tol, -1) for a in axes])
    out_hi = np.array([_snap_out(qhi[a], offs[a], tol, +1) for a in axes])
    blo, bhi = bb_lo[list(axes)], bb_hi[list(axes)]
    variants = [(snap_lo, snap_hi), (out_lo, out_hi), (blo, bhi)]
    for a in range(2):
        lo, hi = snap_lo.copy(), snap_hi.copy()
        lo[a] = blo[a]
        variants.append((lo.copy(), hi.copy()))
        hi[a] = bhi[a]
        variants.append((lo.copy(), hi.copy()))
        lo, hi = snap_lo.copy(), snap_hi.copy()
        hi[a] = bhi[a]
        variants.append((lo, hi))
    return variants


# ------------------------------------------------------------------------------------------------
# cylinders
# ------------------------------------------------------------------------------------------------
def _cylinder_candidates(P, cyl, planes, frames, tol, margin):
    axis = cyl.axis
    for F in frames:  # snap the axis to a frame axis: CAD axes follow the part's dominant directions
        c = F.T @ axis
        k = int(np.argmax(np.abs(c)))
        if abs(c[k]) > ALIGN_COS:
            axis = F[:, k] * np.sign(c[k])
            break
    bb, caps, lo_s, hi_s = _axial_ends(P, cyl.centre, axis, planes, cyl.lo, cyl.hi, tol)
    role = 1 if cyl.outward else -1
    ends = {(cyl.lo, cyl.hi), (lo_s, hi_s), (bb[0], hi_s), (lo_s, bb[1]), (bb[0], bb[1])}
    out = []
    for lo, hi in sorted(ends):
        if role < 0:  # open ends (bounding box, or a plane facing away from the hole) are pushed out
            lo = bb[0] - margin if lo <= bb[0] + tol else \
                (lo - 2 * tol if any(sg < 0 and abs(o - lo) <= tol for o, sg in caps) else lo)
            hi = bb[1] + margin if hi >= bb[1] - tol else \
                (hi + 2 * tol if any(sg > 0 and abs(o - hi) <= tol for o, sg in caps) else hi)
        if hi - lo <= 2 * tol:
            continue
        R = frame_from_axis(axis)
        centre = cyl.centre + axis * 0.5 * (lo + hi)
        out.append(Candidate("cylinder", role, CYLINDER_SHAPE, R, centre,
                             np.array([cyl.radius, cyl.radius, 0.5 * (hi - lo)]), "cylinder"))
    return out


# ------------------------------------------------------------------------------------------------
# cones
# ------------------------------------------------------------------------------------------------
def _cone_candidates(P, cone, planes, tol, margin):
    """Frustums of a cone segment: its own extent, ends snapped to planes across the axis, and ends at the
    part's extent; cavities (countersinks) open past the part along their slope. ``lo``/``hi``: distances
    from the apex along the axis (the radius there is ``t tan(half_angle)``)."""
    axis, slope = cone.axis, float(np.tan(cone.half_angle))
    bb, _, lo_s, hi_s = _axial_ends(P, cone.apex, axis, planes, cone.lo, cone.hi, tol, lowest=0.0)
    if lo_s <= tol / max(slope, 1e-9):  # within tol of the apex: a sharp tip
        lo_s = 0.0
    role = 1 if cone.outward else -1
    out = []
    for lo, hi in sorted({(cone.lo, cone.hi), (lo_s, hi_s), (bb[0], hi_s), (lo_s, bb[1]), (bb[0], bb[1])}):
        if role < 0:
            lo = max(0.0, bb[0] - margin) if lo <= bb[0] + tol else lo
            hi = bb[1] + margin if hi >= bb[1] - tol else hi
        if hi - lo <= 2 * tol or hi * slope <= tol:
            continue
        centre = cone.apex + axis * 0.5 * (lo + hi)
        prim = Primitive.cone(centre, axis, lo * slope, hi * slope, hi - lo)
        out.append(candidate_from_primitive(prim, role, source="cone"))
    return out


# ------------------------------------------------------------------------------------------------
# helpers
# ------------------------------------------------------------------------------------------------
def _axial_ends(P, origin, axis, planes, lo, hi, tol, lowest=-np.inf):
    """Along ``axis`` from ``origin``: the part's extent ``bb`` (its low end at least ``lowest``), the planes
    across the axis as ``(offset, facing sign)``, and a segment's ends ``lo``, ``hi`` snapped within ``3 tol`` to
    those offsets or the extent (cylinders and cones)."""
    t_all = (P - origin) @ axis
    bb = (max(float(t_all.min()), lowest), float(t_all.max()))
    caps = [(float(np.median((P[pl.indices] - origin) @ axis)), float(np.sign(pl.normal @ axis)))
            for pl in planes if abs(float(pl.normal @ axis)) > ALIGN_COS]
    offs = merge_offsets(np.array([c[0] for c in caps] + list(bb)), tol)
    return bb, caps, _snap(lo, offs, 3 * tol), _snap(hi, offs, 3 * tol)


def _snap(x, offs, tol):
    if len(offs) == 0:
        return float(x)
    i = int(np.argmin(np.abs(offs - x)))
    return float(offs[i]) if abs(offs[i] - x) <= tol else float(x)


def _snap_out(x, offs, tol, direction):
    cand = offs[(offs - x) * direction >= -tol]
    if len(cand) == 0:
        return float(x)
    return float(cand[np.argmin(np.abs(cand - x))])


def _dedupe(cands, tol):
    seen, out = set(), []
    q = max(tol, 1e-9)
    for c in cands:
        if c.kind == "box" and c.lo is not None:
            key = ("box", c.role, c.frame, tuple(np.round(c.lo / q).astype(int)), tuple(np.round(c.hi / q).astype(int)))
        else:
            key = (c.kind, c.role, tuple(np.round(c.translation / q).astype(int)),
                   tuple(np.round(c.scale / q).astype(int)), tuple(np.round(c.rotation[:, 2] * 1e3).astype(int)),
                   tuple(np.round(c.shape, 3)))
        if key not in seen:
            seen.add(key)
            out.append(c)
    return out
