"""One-sided captures completed by what a primitive implies: half a can is a whole cylinder, two or three faces
of a box are the box.

A depth camera sees one side of an object. The assembly's labelled-sample search builds the tree the samples
support, and the unseen side supports nothing, so a can seen over 40 % of its arc becomes a heap of slabs that
explains the scan worse than its hull. An object of one primitive is better read the other way round: take the
largest cylinder, or the largest pair (or triple) of mutually perpendicular planes, extend it to the whole
primitive those surfaces imply, and ask how much of the cloud its surface explains. A candidate that explains
most of the cloud is the object; what it takes for granted about the unseen side is stated (``assumptions``).

:func:`one_sidedness` says whether a cloud is such a capture at all: the mean of the outward normals of a
closed surface sampled evenly is zero, of the seen side of a convex object it points at the camera.
"""
from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from ..csg.primitives import Primitive
from ..segmentation import Segmentation

__all__ = ["Completion", "one_sidedness", "complete", "object_points", "surface_distance", "main_cluster", "completion_verdict",
           "completion_reasons", "stands_alone",
           "MIN_ONE_SIDED", "MIN_EXPLAINED"]

#: Mean outward normal from which a cloud counts as one-sided (closed surfaces measure ~0, one view 0.45-0.8).
MIN_ONE_SIDED = 0.3
#: Share of the cloud a completed primitive must explain to stand for the object.
MIN_EXPLAINED = 0.6
#: Share explained and mean scan -> surface distance (of the diagonal) up to which a completion is ``partial``
#: (the unseen side is assumed, so never ``good``); below either it is ``poor``.
PARTIAL_EXPLAINED = 0.75
#: Share a completion must explain for the fit and assembly stages to be skipped (:func:`stands_alone`).
ALONE_EXPLAINED = 0.8
#: Share of the object from which a detected surface must lie on the primitive too (a second face, a bore),
#: and from which a smaller one off the primitive (a hole's wall, a boss) is a feature it would leave out.
ALONE_SEGMENT = 0.02
ALONE_FEATURE = 0.003
PARTIAL_SCAN_DISTANCE = 0.01
#: Largest |cos| between two face normals taken as perpendicular (10 degrees off).
_PERPENDICULAR = float(np.sin(np.radians(10.0)))
#: Share of the cloud a surface must hold to seed a candidate.
_MIN_SHARE = 0.1
#: Trimmed share of a candidate's support points at each end of an extent (stray points, remnants).
_TRIM = 0.1
#: Share of a plane's points outside the rest's footprint on it (its trimmed bounding box) from which it is a
#: floor reaching out around the object, not one of its faces: a face of the object lies within that footprint
#: (measured on one-view captures: faces 0-15 % outside, floors cropped to a rim 40-90 %).
MIN_OUTSIDE_FOOTPRINT = 0.3


@dataclass(frozen=True)
class Completion:
    """A primitive read off one surface (or two or three perpendicular planes) and completed to the solid.

    ``explained``: share of the cloud within ``tol`` of its surface; ``distance``: mean distance of the cloud's
    points to its surface (scan units); ``assumptions``: one line each on what the unseen side is taken to be.
    """

    primitive: Primitive
    kind: str
    explained: float
    distance: float
    tol: float
    assumptions: tuple[str, ...]
    bore: Primitive | None = None

    def tree(self):
        """The completion as a CSG tree: the primitive, minus its bore when it has one."""
        from ..csg.tree import CSGTree

        return CSGTree.leaf(self.primitive) if self.bore is None else CSGTree.difference(self.primitive, self.bore)


def one_sidedness(normals: np.ndarray) -> float:
    """Length of the mean unit normal: ~0 for a closed surface sampled evenly, ~0.6-0.9 for the camera-facing
    side of a convex object. Shapes: (N, 3) -> float"""
    n = np.asarray(normals, dtype=np.float64)
    if len(n) == 0:
        return 0.0
    return float(np.linalg.norm(n.mean(axis=0)))


def stands_alone(c: Completion, seg: Segmentation, idx: np.ndarray | None = None) -> bool:
    """Whether the completion is the whole object: it explains :data:`ALONE_EXPLAINED` of the cloud, every
    detected surface holding :data:`ALONE_SEGMENT` of it lies mostly (80 %) on the primitive and no curved one
    from :data:`ALONE_FEATURE` lies mostly off it, so no second face, step, bore or hole is left out."""
    if c.explained < ALONE_EXPLAINED:
        return False
    if idx is None:
        idx, _ = object_points(seg)
    keep = np.zeros(len(seg.points), bool)
    keep[idx] = True
    for s in seg.segments:
        mine = s.indices[keep[s.indices]]
        large = len(mine) >= ALONE_SEGMENT * len(idx)
        curved = s.kind in ("cylinder", "cone", "sphere", "torus")
        if s.kind == "free" or _on_face_plane(c, s) or not (large or (curved and len(mine) >= ALONE_FEATURE * len(idx))):
            continue
        on = np.mean(surface_distance(c.primitive, c.kind, seg.points[mine]) <= c.tol)
        # a large surface mostly on the primitive; a small curved one (a hole's wall, a boss) not mostly off it
        # (small flat pieces off a one-view capture's faces are its smeared edges)
        if on < (0.8 if large else 0.5):
            return False
    return True


def _on_face_plane(c: Completion, s) -> bool:
    """Whether a plane segment lies in the plane of one of a box's faces (a floor level with its bottom)."""
    if c.kind != "box" or s.kind != "plane":
        return False
    R, half = c.primitive.matrix, np.asarray(c.primitive.scale)
    n = np.asarray(s.params.normal, dtype=np.float64)
    k = int(np.argmax(np.abs(R.T @ n)))
    if abs(float(R[:, k] @ n)) < np.cos(np.radians(15.0)):
        return False
    centre = float(R[:, k] @ c.primitive.translation)
    level = float(s.params.offset) * float(np.sign(R[:, k] @ n))
    return min(abs(level - (centre + half[k])), abs(level - (centre - half[k]))) <= 2.0 * c.tol


def completion_verdict(explained: float, scan_to_fit: float) -> str:
    """``partial`` when the completed primitive explains :data:`PARTIAL_EXPLAINED` of the cloud and lies within
    :data:`PARTIAL_SCAN_DISTANCE` of it on average, else ``poor``."""
    return "partial" if explained >= PARTIAL_EXPLAINED and scan_to_fit <= PARTIAL_SCAN_DISTANCE else "poor"


def completion_reasons(info: dict, scan_to_fit: float | None) -> list[str]:
    """Why a completion (``metrics["completion"]``) is ``poor``: one phrase per missed bound ([] when none)."""
    out = []
    if info.get("explained", 1.0) < PARTIAL_EXPLAINED:
        out.append(f"the {info.get('kind')} explains {100 * info['explained']:.0f} % of the points (partial from "
                   f"{100 * PARTIAL_EXPLAINED:.0f} %)")
    if scan_to_fit is not None and scan_to_fit > PARTIAL_SCAN_DISTANCE:
        out.append(f"mean scan-to-fit distance {100 * scan_to_fit:.3g} % of the diagonal (partial up to "
                   f"{100 * PARTIAL_SCAN_DISTANCE:g} %): part of the object is not the {info.get('kind')}")
    return out


def main_cluster(points: np.ndarray, spacing: float, diag: float) -> np.ndarray:
    """Indices of the largest connected piece of the cloud (links up to 6 point spacings, at least 1 % of the
    diagonal): a neighbouring object's remnant or a far background patch stays out. Shapes: (N, 3) -> (K,)"""
    import open3d as o3d

    eps = max(6.0 * spacing, 0.01 * diag)
    pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.array(points, dtype=np.float64)))
    labels = np.asarray(pc.cluster_dbscan(eps=float(eps), min_points=4, print_progress=False))
    if labels.max(initial=-1) < 0:
        return np.arange(len(points))
    counts = np.bincount(labels[labels >= 0])
    return np.flatnonzero(labels == int(np.argmax(counts)))


def object_points(seg: Segmentation) -> tuple[np.ndarray, object | None]:
    """The capture's object: the largest connected piece of the cloud once the plane it stands on (a plane
    segment with the rest of the piece on one side and reaching out around it) is taken away; that support
    plane as (unit normal towards the object, offset), or None. Shapes: -> (K,) indices into ``seg.points``"""
    pre = seg.preprocessed
    spacing, diag = (pre.spacing, pre.diag) if pre is not None else (0.0, float(np.ptp(seg.points, axis=0).max()))
    idx = main_cluster(seg.points, spacing, diag)
    support = _support(seg, idx)
    if support is None:
        return idx, None
    n, off = support
    rest = idx[np.abs(seg.points[idx] @ n - off) > 2.0 * float(seg.eps)]
    if len(rest) < 0.2 * len(idx):
        return idx, None
    return rest[main_cluster(seg.points[rest], spacing, diag)], support


def _support(seg: Segmentation, idx: np.ndarray):
    """The largest plane segment (3 % of the points or more) with 98 % of the other points on one side and its
    own points mostly outside their footprint on it: (normal towards those points, offset), or None. (Which
    way a lone floor's estimated normal points is a guess; the side the object is on is not.)"""
    from ..geometry import orthonormal_basis

    keep = np.zeros(len(seg.points), bool)
    keep[idx] = True
    for s in seg.segments:
        if s.kind != "plane" or keep[s.indices].sum() < 0.03 * len(idx):
            continue
        n, off = np.asarray(s.params.normal, dtype=np.float64), float(s.params.offset)
        mine = np.zeros(len(seg.points), bool)
        mine[s.indices] = True
        others = seg.points[keep & ~mine]
        if len(others) < 10:
            continue
        h = others @ n - off
        if np.mean(h < 2.0 * float(seg.eps)) >= 0.98:
            n, off, h = -n, -off, -h
        if np.mean(h > -2.0 * float(seg.eps)) < 0.98:
            continue
        u, v = orthonormal_basis(n)
        o2, p2 = others @ np.stack([u, v], 1), seg.points[s.indices] @ np.stack([u, v], 1)
        lo, hi = np.percentile(o2, [_TRIM, 100 - _TRIM], axis=0)
        if np.mean(np.any((p2 < lo) | (p2 > hi), axis=1)) >= MIN_OUTSIDE_FOOTPRINT:
            return n, off
    return None


def complete(seg: Segmentation, obj: tuple | None = None) -> list[Completion]:
    """Cylinder and box completions of the capture's object (:func:`object_points`), best explained first; a
    plane the object stands on closes its bottom.

    The tolerance is the segmentation's inlier distance, widened to 2.5 robust standard deviations of the seed
    surface's own residuals (quantised, wavy depth spreads a face far beyond the noise of a patch).
    """
    idx, support = object_points(seg) if obj is None else obj
    pts = seg.points[idx]
    if len(pts) < 10:
        return []
    keep = np.zeros(len(seg.points), bool)
    keep[idx] = True
    segs = [s for s in seg.segments if keep[s.indices].mean() > 0.5]
    share = {id(s): keep[s.indices].sum() / len(pts) for s in segs}
    nrm = seg.normals[idx]
    out = [c for c in (_cylinder(seg, s, pts, nrm) for s in segs
                       if s.kind == "cylinder" and share[id(s)] >= _MIN_SHARE) if c is not None]
    planes = [s for s in segs if s.kind == "plane" and share[id(s)] >= _MIN_SHARE / 4][:8]
    box = _box(seg, planes, pts, nrm)
    if box is not None:
        out.append(box)
    rest = ~keep
    if support is not None:
        out = [_on_support(c, support, pts) for c in out]
        rest &= np.abs(seg.points @ support[0] - support[1]) > 2.0 * float(seg.eps)
    done = []
    for c in out:  # pieces the connectivity left out but the solid holds (a mug's inner wall past its rim) count
        inner = np.flatnonzero(rest)
        inner = inner[_inside(c, seg.points[inner])]
        P, N = (pts, nrm) if not len(inner) else (np.vstack([pts, seg.points[inner]]),
                                                  np.vstack([nrm, seg.normals[inner]]))
        c = _scored(c.primitive, c.kind, P, c.tol, c.assumptions) if len(inner) else c
        done.append(_with_bore(c, P, N) if c.kind == "cylinder" else c)
    return sorted(done, key=lambda c: (-c.explained, c.distance))


def _inside(c: Completion, points: np.ndarray) -> np.ndarray:
    """Which points lie inside the completed primitive (or within its tolerance of it)."""
    local = (np.asarray(points, dtype=np.float64) - c.primitive.translation) @ c.primitive.matrix
    half = np.asarray(c.primitive.scale) + c.tol
    if c.kind == "box":
        return np.all(np.abs(local) <= half, axis=1)
    return (np.hypot(local[:, 0], local[:, 1]) <= half[0]) & (np.abs(local[:, 2]) <= half[2])


def _on_support(c: Completion, support, pts: np.ndarray) -> Completion:
    """The completion with its bottom on the support plane, when one of its axes stands on it."""
    n, off = support
    R, half, t = c.primitive.matrix, np.array(c.primitive.scale, dtype=np.float64), c.primitive.translation
    k = 2 if c.kind == "cylinder" else int(np.argmax(np.abs(R.T @ n)))
    along = float(R[:, k] @ n)
    if abs(along) < np.cos(np.radians(15.0)):
        return c
    a = R[:, k] * np.sign(along)  # the axis pointing up, away from the support
    centre = float(a @ t)
    top = centre + half[k]
    floor = centre + (off - float(n @ t)) / float(a @ n)  # where the axis through the centre meets the plane
    if not floor < top - c.tol:
        return c
    new_half = half.copy()
    new_half[k] = (top - floor) / 2
    shift = a * ((top + floor) / 2 - centre)
    prim = replace(c.primitive, translation=t + shift, scale=new_half)
    return _scored(prim, c.kind, pts, c.tol, (*c.assumptions, "the bottom closed by the plane it stands on"))


def surface_distance(prim: Primitive, kind: str, points: np.ndarray) -> np.ndarray:
    """Unsigned distance of world points to the surface of a box or cylinder primitive (exact, not the
    supershape's radial approximation). Shapes: (N, 3) -> (N,)"""
    local = (np.asarray(points, dtype=np.float64) - prim.translation) @ prim.matrix  # rotated, in scan units
    half = np.asarray(prim.scale, dtype=np.float64)
    if kind == "box":
        q = np.abs(local) - half
    else:  # cylinder about local z, radius scale[0]
        q = np.stack([np.hypot(local[:, 0], local[:, 1]) - half[0], np.abs(local[:, 2]) - half[2]], axis=1)
    outside = np.linalg.norm(np.maximum(q, 0.0), axis=1)
    return np.abs(outside + np.minimum(q.max(axis=1), 0.0))


# -- candidates -----------------------------------------------------------------------------------------------
def _tolerance(seg: Segmentation, residuals: np.ndarray) -> float:
    r = np.asarray(residuals, dtype=np.float64)
    mad = 1.4826 * float(np.median(np.abs(r - np.median(r)))) if len(r) else 0.0
    return max(float(seg.eps), 2.5 * mad)


def _cylinder(seg: Segmentation, s, pts: np.ndarray, nrm: np.ndarray) -> Completion | None:
    """The whole cylinder of a cylinder segment: axis, centre and radius refined on every point of the cloud
    near its mantle (robust least squares), its length from every point on or inside the mantle (so a seen lid
    counts)."""
    p = s.params
    a = np.asarray(p.axis, dtype=np.float64)
    c = np.asarray(p.point_on_axis, dtype=np.float64)
    r = float(p.radius)
    if not (np.isfinite(r) and r > 0):
        return None
    own = seg.points[s.indices] - c
    tol = _tolerance(seg, np.linalg.norm(own - np.outer(own @ a, a), axis=1) - r)
    a, c, r = _refit_cylinder(pts, nrm, a, c, r, tol)
    d = pts - c
    t = d @ a
    rho = np.linalg.norm(d - np.outer(t, a), axis=1)
    mantle = (np.abs(rho - r) <= 3 * tol) & (np.abs(nrm @ a) < 0.5)
    tol = _tolerance(seg, rho[mantle] - r)
    inside = t[rho <= r + tol]
    if len(inside) < 10:
        return None
    lo, hi = np.percentile(inside, [_TRIM, 100 - _TRIM])
    lo, hi = _cap(inside, lo, hi, tol, -1), _cap(inside, lo, hi, tol, +1)
    if hi - lo <= tol:
        return None
    prim = Primitive.cylinder(c + a * (lo + hi) / 2, a, r, float(hi - lo), name="cylinder")
    arc = _arc(d[mantle] - np.outer(t[mantle], a), a)
    why = (f"the unseen part of the mantle completed from the seen arc ({arc:.0f} of 360 degrees)",) \
        if arc < 340 else ()
    return _scored(prim, "cylinder", pts, tol, why)


def _cap(t: np.ndarray, lo: float, hi: float, tol: float, end: int) -> float:
    """The cylinder's end at ``end`` (-1: ``lo``, +1: ``hi``): a seen lid is a dense layer of axial positions
    near that end, and points beyond it (a knob, a smeared silhouette) do not carry the end past the lid."""
    span = hi - lo
    near = t[(t - lo <= 0.25 * span)] if end < 0 else t[(hi - t <= 0.25 * span)]
    if len(near) < 20:
        return lo if end < 0 else hi
    bins = np.arange(near.min(), near.max() + tol, tol)
    if len(bins) < 4:
        return lo if end < 0 else hi
    counts, edges = np.histogram(near, bins=bins)
    peak = int(np.argmax(counts))
    if counts[peak] < max(0.03 * len(t), 3 * np.median(counts)):
        return lo if end < 0 else hi
    layer = near[(near >= edges[peak]) & (near <= edges[peak + 1])]
    return float(np.median(layer))


def _refit_cylinder(pts, nrm, a, c, r, tol):
    """Axis, centre and radius by robust least squares on the points within 3 tolerances of the mantle whose
    normals are across the axis."""
    from scipy.optimize import least_squares

    from ..geometry import orthonormal_basis

    d = pts - c
    t = d @ a
    rho = np.linalg.norm(d - np.outer(t, a), axis=1)
    sel = (np.abs(rho - r) <= 3 * tol) & (np.abs(nrm @ a) < 0.5)
    if sel.sum() < 20:
        return a, c, r
    u, v = orthonormal_basis(a)
    q = pts[sel]

    def axis_of(x):
        ax = a + x[0] * u + x[1] * v
        return ax / np.linalg.norm(ax)

    def resid(x):
        ax = axis_of(x)
        cc = c + x[2] * u + x[3] * v
        dq = q - cc
        return np.linalg.norm(dq - np.outer(dq @ ax, ax), axis=1) - x[4]

    fit = least_squares(resid, np.array([0.0, 0.0, 0.0, 0.0, r]), loss="soft_l1", f_scale=max(tol, 1e-12),
                        x_scale=np.array([0.05, 0.05, r, r, r]), max_nfev=60)
    if not fit.success or not (0 < fit.x[4] < 10 * r):
        return a, c, r
    return axis_of(fit.x), c + fit.x[2] * u + fit.x[3] * v, float(fit.x[4])


def _arc(radial: np.ndarray, a: np.ndarray) -> float:
    """Degrees of the turn about ``a`` that radial vectors cover (360 minus the largest empty sector)."""
    from ..geometry import orthonormal_basis

    if len(radial) < 3:
        return 0.0
    u, v = orthonormal_basis(a)
    ang = np.sort(np.degrees(np.arctan2(radial @ v, radial @ u)))
    gaps = np.diff(np.concatenate([ang, ang[:1] + 360.0]))
    return float(360.0 - gaps.max())


def _box(seg: Segmentation, planes: list, pts: np.ndarray, nrm: np.ndarray) -> Completion | None:
    """The box of the largest pair of perpendicular planes: their normals' frame, refined on every point whose
    normal is near one of its axes; each seen face fixes its side at the median of its points, the unseen sides
    are placed by the extent of the seen faces' points."""
    best = None
    for i in range(len(planes)):
        for j in range(i + 1, len(planes)):
            ni, nj = planes[i].params.normal, planes[j].params.normal
            if abs(float(ni @ nj)) <= _PERPENDICULAR:
                size = planes[i].n_points + planes[j].n_points
                if best is None or size > best[0]:
                    best = (size, i, j)
    if best is None:
        return None
    frame = _frame_of(planes[best[1]].params.normal, planes[best[2]].params.normal)
    for _ in range(3):
        frame, axis, sign = _align_frame(frame, nrm)
    proj = pts @ frame
    faces, resid, supports = [], [], 0
    lo, hi = np.full(3, np.nan), np.full(3, np.nan)
    min_pts = max(10, int(_MIN_SHARE / 4 * len(pts)))
    gap = 4.0 * float(seg.eps)
    for k in range(3):
        on = np.flatnonzero(axis == k)
        if len(on) < min_pts:
            continue
        sgn = _outward(proj, axis, sign, on, k)
        layers = [lay for lay in _layers(proj[on, k] * sgn, gap) if len(lay) >= min_pts]
        if not layers:
            continue
        face = on[layers[-1]]  # the outermost layer along the outward normal is the face
        off = float(np.median(proj[face, k]))
        faces.append(face)
        resid.append(proj[face, k] - off)
        (hi if sgn > 0 else lo)[k] = off
        if len(layers) > 1 and _surrounds(proj[on[layers[0]]], proj[face], k):
            floor = float(np.median(proj[on[layers[0]], k]))
            rest = proj[(axis >= 0) & (axis != k), k] * sgn
            if np.mean(rest < floor * sgn - gap) < 0.02:
                # a surface below the face, facing the same way, reaching out around it and with nothing of the
                # object beyond it: what the object stands on
                (lo if sgn > 0 else hi)[k] = floor
                supports += 1
    if len(faces) < 2:
        return None
    tol = _tolerance(seg, np.concatenate(resid))
    face_pts = proj[np.concatenate(faces)]
    plo, phi = np.percentile(face_pts, [_TRIM, 100 - _TRIM], axis=0)
    lo, hi = np.where(np.isnan(lo), plo, lo), np.where(np.isnan(hi), phi, hi)
    size = hi - lo
    if np.any(size <= tol):
        return None
    prim = Primitive.box(frame @ ((lo + hi) / 2), size, frame, name="box")
    why = [f"{6 - len(faces) - supports} unseen faces placed by the extent of the {len(faces)} seen ones"]
    if supports:
        why.append("the bottom closed by the surface the object stands on")
    return _scored(prim, "box", pts, tol, tuple(why))


def _outward(proj: np.ndarray, axis: np.ndarray, sign: np.ndarray, on: np.ndarray, k: int) -> float:
    """Which way the face of axis ``k`` looks out of the box: away from the points of the other faces, which
    lie behind it (an estimated normal's sign on a one-sided capture is a guess; where the rest of the object
    lies is not); by its normals' majority when no other face is seen."""
    others = proj[(axis >= 0) & (axis != k), k]
    if len(others) >= 10:
        return 1.0 if float(np.median(proj[on, k])) >= float(np.median(others)) else -1.0
    return 1.0 if sign[on].sum() >= 0 else -1.0


def _surrounds(below: np.ndarray, face: np.ndarray, k: int) -> bool:
    """Whether most of the points ``below`` (box-frame coordinates) lie outside the face's footprint across
    axis ``k``: a floor reaches out around what stands on it, a recessed step of the object does not."""
    other = [j for j in range(3) if j != k]
    lo, hi = np.percentile(face[:, other], [_TRIM, 100 - _TRIM], axis=0)
    outside = np.any((below[:, other] < lo) | (below[:, other] > hi), axis=1)
    return bool(outside.mean() >= 0.5)


def _layers(x: np.ndarray, gap: float) -> list[np.ndarray]:
    """Indices of ``x`` split where sorted values jump by more than ``gap``, lowest layer first."""
    order = np.argsort(x, kind="stable")
    cuts = np.flatnonzero(np.diff(x[order]) > gap) + 1
    return np.split(order, cuts)


def _frame_of(n1, n2) -> np.ndarray:
    """A rotation whose first two columns are ``n1`` and ``n2`` made perpendicular to it."""
    e1 = np.asarray(n1, dtype=np.float64) / np.linalg.norm(n1)
    e2 = np.asarray(n2, dtype=np.float64) - (np.asarray(n2) @ e1) * e1
    e2 /= np.linalg.norm(e2)
    return np.stack([e1, e2, np.cross(e1, e2)], axis=1)


def _align_frame(frame: np.ndarray, nrm: np.ndarray, max_deg: float = 25.0):
    """One step of fitting a box frame to normals: each normal within ``max_deg`` of an axis (either sign) is
    assigned to it, and the rotation that best maps the axes onto their normals (Kabsch) is the new frame.
    Returns the frame, each normal's axis (-1: none) and sign."""
    c = nrm @ frame
    k = np.argmax(np.abs(c), axis=1)
    val = c[np.arange(len(c)), k]
    axis = np.where(np.abs(val) >= np.cos(np.radians(max_deg)), k, -1)
    sign = np.sign(val).astype(int)
    on = axis >= 0
    if on.sum() < 3:
        return frame, axis, sign
    target = np.zeros((int(on.sum()), 3))
    target[np.arange(len(target)), axis[on]] = sign[on]
    h = target.T @ nrm[on]  # 3x3: sum of e_k n^T
    u_, _, vt = np.linalg.svd(h)
    fix = np.diag([1.0, 1.0, np.sign(np.linalg.det(u_ @ vt))])
    rot = (u_ @ fix @ vt).T  # columns: the world directions of the box axes
    return rot, axis, sign


def _scored(prim: Primitive, kind: str, pts: np.ndarray, tol: float, assumptions: tuple,
            bore: Primitive | None = None) -> Completion:
    d = surface_distance(prim, kind, pts)
    if bore is not None:  # the surface of the cylinder minus its bore: the nearer of the two walls
        d = np.minimum(d, surface_distance(bore, "cylinder", pts))
    return Completion(prim, kind, float(np.mean(d <= tol)), float(np.mean(d)), float(tol), tuple(assumptions), bore)


def _with_bore(c: Completion, pts: np.ndarray, nrm: np.ndarray) -> Completion:
    """A cylinder with a coaxial bore open at one end (a mug, a cup, a tube) when enough of the points lie on an
    inner wall: well inside the mantle, their normals radial. The bore's radius is their median distance from
    the axis; it is open at the end the wall reaches nearer to, and its bottom is taken as thick as the wall (the
    depth of a bore is hidden by its rim from any one view)."""
    prim, tol = c.primitive, c.tol
    a, centre = prim.matrix[:, 2], prim.translation
    r, h = float(prim.scale[0]), float(prim.scale[2])
    d = pts - centre
    t = d @ a
    radial = d - np.outer(t, a)
    rho = np.linalg.norm(radial, axis=1)
    facing = np.einsum("ij,ij->i", nrm, radial) / np.maximum(rho, 1e-12)
    # radial normals, either way: which way an inner wall's estimated normal points is a guess
    wall = (rho < r - 3 * tol) & (rho > 0.2 * r) & (np.abs(t) <= h + tol) & (np.abs(facing) > 0.5)
    if wall.sum() < 0.05 * len(pts):
        return c
    r_in = float(np.median(rho[wall]))
    lo, hi = np.percentile(t[wall], [_TRIM, 100 - _TRIM])
    if not (0.3 * r < r_in < r - 2 * tol) or hi - lo < 2 * tol:
        return c
    top = h - hi < lo + h  # open at the end the inner wall reaches nearer to
    # how deep the bore is cannot be seen past its rim: it is taken to reach a bottom as thick as the wall
    floor = -h + (r - r_in) if top else h - (r - r_in)
    start, end = (floor, h + 2 * tol) if top else (-h - 2 * tol, floor)
    if end - start <= 2 * tol:
        return c
    bore = Primitive.cylinder(centre + a * (start + end) / 2, a, r_in, float(end - start), name="bore")
    why = (f"a bore of radius {r_in:.4g} completed from its seen wall, its bottom taken as thick as the wall "
           f"({r - r_in:.3g}; its depth is not seen past the rim)")
    done = _scored(prim, c.kind, pts, tol, (*c.assumptions, why), bore)
    return done if done.explained > c.explained else c


def without_support(seg: Segmentation, idx: np.ndarray) -> Segmentation:
    """The segmentation of the capture's object alone (``idx``: :func:`object_points`'s, the support plane and
    the remnants left out): its points, normals, the segments with at least half of their points on it (their
    indices into the new points), the labels to match. The fit and the assembly of a one-sided capture that
    stands on a plane run on this, so the floor never becomes a slab of the tree."""
    idx = np.sort(np.asarray(idx, dtype=np.int64))
    new = np.full(len(seg.points), -1, dtype=np.int64)
    new[idx] = np.arange(len(idx))
    segs, labels = [], np.full(len(idx), -1, dtype=np.int64)
    for s in seg.segments:
        j = new[s.indices]
        j = j[j >= 0]
        if len(j) >= 10 and len(j) >= 0.5 * len(s.indices):
            labels[j] = len(segs)
            segs.append(replace(s, indices=j))
    pre = seg.preprocessed
    if pre is not None:
        imap = np.asarray(pre.input_map)
        pre = replace(pre, points=pre.points[idx], normals=pre.normals[idx], kept_index=pre.kept_index[idx],
                      input_map=np.where(imap >= 0, new[np.maximum(imap, 0)], -1))
    return replace(seg, segments=tuple(segs), labels=labels, points=seg.points[idx], normals=seg.normals[idx],
                   preprocessed=pre)


def clipped_at_support(tree, support, points: np.ndarray, tol: float):
    """``tree`` cut at the plane the capture stands on (``support``: (unit normal towards the object, offset)):
    intersected with a box whose bottom face is that plane, when the tree reaches more than ``tol`` below it;
    else ``tree`` itself. Returns (tree, whether it was cut)."""
    from ..csg.evaluate import mesh_of
    from ..csg.tree import CSGTree
    from ..geometry import frame_from_axis

    n, off = np.asarray(support[0], dtype=np.float64), float(support[1])
    mesh = mesh_of(tree, n_theta=32, n_phi=16)
    if len(mesh.vertices) == 0 or float(np.min(np.asarray(mesh.vertices) @ n - off)) >= -tol:
        return tree, False
    P = np.asarray(points, dtype=np.float64)
    size = 4.0 * float(np.linalg.norm(np.ptp(np.vstack([P, mesh.vertices]), axis=0)))
    foot = P.mean(0) - (float(P.mean(0) @ n) - off) * n  # the object's centre dropped onto the plane
    floor = Primitive.box(foot + 0.5 * size * n, [size, size, size], frame_from_axis(n))
    return CSGTree.intersection(tree, floor), True


#: A cloud is one view from the origin when fewer than this share of its points lie behind another point of it
#: along their ray from the origin (one view: 0.6-8 % on depth-camera captures, from their silhouettes' smear;
#: two views: 18-41 %).
MAX_OCCLUDED = 0.12


def occluded_share(points: np.ndarray, spacing: float | None = None) -> float:
    """The share of ``points`` that lie behind another of them seen from the origin: a neighbour within two
    spacings' angle of their ray from the origin is nearer to it by more than five spacings (``spacing``: the
    points' median nearest-neighbour distance when None). ~0 for one view of a camera at the origin, large for
    views from elsewhere (the back of a part seen from the front)."""
    from scipy.spatial import cKDTree

    P = np.asarray(points, dtype=np.float64)
    r = np.linalg.norm(P, axis=1)
    if len(P) < 10 or not np.all(r > 0):
        return 1.0
    if spacing is None:
        spacing = float(np.median(cKDTree(P).query(P, k=2)[0][:, 1]))
    ang = float(spacing) / float(np.median(r))
    dist, j = cKDTree(P / r[:, None]).query(P / r[:, None], k=8, distance_upper_bound=2.0 * ang)
    rj = np.where(np.isfinite(dist), r[np.minimum(j, len(r) - 1)], np.inf)
    return float(np.mean(np.any(rj < r[:, None] - 5.0 * float(spacing), axis=1)))
