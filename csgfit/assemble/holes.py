"""Holes a scanner barely sees: round gaps in a plane's points become hole walls for the assembly.

A structured-light or ToF scanner sees into a bore or a bolt hole only at steep angles: a few points of its
wall near the rim, often none (a 4 mm bolt hole through a 10 mm flange, six views: no cylinder segment at
all). What every view does see is the face the hole goes through, with a round gap in it. Without wall points
the assembly has no cavity candidate and, worse, labels the hole's volume as material (the normal vote of the
face around it), so the fitted part comes back without its holes.

:func:`plane_holes` finds those gaps: the plane's points on an occupancy grid of 1.5 point spacings, the
empty cells that the face surrounds (components not touching the grid's border), kept when they are round
(the nearest rim point's distance from the gap's centre in 32 directions varies by at most 0.6 cells or 6 %
of the radius, every direction has a rim point, the gap fills about that circle) and when nothing stands on
the face there (a boss, or whatever occludes the face, has points above it). The radius is the median of
those 32 distances less half the face's point spacing (the nearest samples lie past the edge; measured on the
virtual scans of tests/csgfit/test_holes.py: bolt holes of 2.09 mm found at 2.06-2.16 mm). The hole reaches
into the part along the face's inward normal down to the first points in its column (a blind hole's bottom)
or the first layer of the far face around the gap (where the material around a through hole ends; the part's
far side when that face is unseen).

:func:`hole_wall` then writes the wall the scanner did not see: points on the hole's cylinder at the density
of the face, normals towards the axis. The assembly adds them to the labelled samples and gets the hole as
a cylinder surface; the scan distances and the reported metrics use the real points only.

:func:`bore_joins` does the same for bores seen only near their openings: hole cylinders that stop short of each
other (one axis, or one running into the other across it) are joined through the stretch between them when no
scan point lies in it and the material goes on around it, and that stretch gets a wall.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import ndimage
from scipy.spatial import cKDTree

from ..geometry import circle_fit, orthonormal_basis

__all__ = ["PlaneHole", "BoreJoin", "plane_holes", "hole_wall", "bore_joins"]

#: Plane segments with fewer points are not searched for holes.
MIN_PLANE_POINTS = 60
#: Grid cell edge, in the face's own point spacings.
CELL_SPACINGS = 1.5
#: A gap must be at least this wide (radius, in cells): single missing cells are sampling, not holes.
MIN_RADIUS_CELLS = 1.5
#: Directions around a gap's centre for the rim radius.
RIM_DIRECTIONS = 32
#: Points in the column above the face (more than this many) mean something stands there.
MAX_POINTS_ABOVE = 2


@dataclass(frozen=True, eq=False)
class PlaneHole:
    """A round gap in plane ``plane``: ``axis`` is the face's outward normal (the hole goes into the part along
    ``-axis``), ``centre`` on the face, ``radius``, ``depth`` (how far the hole reaches into the material),
    ``through`` (no bottom seen: the column is empty down to where the material ends), ``spacing`` (the face's
    point spacing)."""

    plane: int
    axis: np.ndarray
    centre: np.ndarray
    radius: float
    depth: float
    through: bool
    spacing: float


def plane_holes(points, normals, planes, *, tol: float, cylinders=()) -> list[PlaneHole]:
    """Round gaps in the points of each plane surface (see the module docstring).

    points, normals : the scan (unit outward normals); planes : :class:`~csgfit.assemble.surfaces.PlaneSurface`
    sequence; tol : the assembly's position tolerance (scan units); cylinders : the detected cylinder
    surfaces: a gap that is one of their holes already is left to them.

    Shapes: points (N, 3), normals (N, 3) -> list of PlaneHole
    """
    P, Nn = np.asarray(points, float), np.asarray(normals, float)
    if len(P) == 0:
        return []
    tree = cKDTree(P)
    out: list[PlaneHole] = []
    for k, pl in enumerate(planes):
        idx = np.asarray(pl.indices)
        if len(idx) < MIN_PLANE_POINTS:
            continue
        for hole in _gaps(P, Nn, idx, np.asarray(pl.normal, float), float(pl.offset), tree, tol, k):
            if not any(_same_hole(hole, c) for c in cylinders) and not any(_same_hole(hole, o) for o in out):
                out.append(hole)  # a through hole is seen from both faces: the first one stands for it
    return out


def hole_wall(hole: PlaneHole, spacing: float | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Oriented points of the hole's unseen wall: its cylinder from the face down to ``depth``, at the face's
    point spacing (or ``spacing``), normals pointing to the axis (out of the part, into the hole).

    Shapes: -> points (K, 3), normals (K, 3)
    """
    s = float(spacing or hole.spacing)
    a = hole.axis
    x, y = orthonormal_basis(a)
    n_around = max(12, int(np.ceil(2 * np.pi * hole.radius / s)))
    n_down = max(2, int(np.ceil(hole.depth / s)))
    theta = (np.arange(n_around) + 0.5) * (2 * np.pi / n_around)
    t = -(np.arange(n_down) + 0.5) * (hole.depth / n_down)
    radial = np.cos(theta)[:, None] * x + np.sin(theta)[:, None] * y  # (A, 3)
    pts = hole.centre + hole.radius * radial[:, None, :] + t[None, :, None] * a
    nrm = np.broadcast_to(-radial[:, None, :], pts.shape)
    return pts.reshape(-1, 3), np.ascontiguousarray(nrm.reshape(-1, 3))


@dataclass(frozen=True, eq=False)
class BoreJoin:
    """Where a bore's seen wall stops short of another bore (see :func:`bore_joins`): ``wall`` the unseen
    stretch between them (as a :class:`PlaneHole` from the first bore's end, ``wall.axis`` pointing back along
    the bore), and the joined bore: ``axis``, ``centre``, ``radius`` and its extent [``lo``, ``hi``] along the
    axis from the centre. ``kind`` "coaxial" (two bores on one axis: a through bore drilled from both ends) or
    "crossing" (a bore running into a bore across it: a tee, a cross-drilled hole)."""

    kind: str
    wall: PlaneHole
    axis: np.ndarray
    centre: np.ndarray
    radius: float
    lo: float
    hi: float


#: Coaxial bores: axes within this angle; crossing bores: at least 90 degrees less this apart.
JOIN_ANGLE_DEG = 5.0
#: Axes (coaxial: the second bore's centre off the first axis; crossing: the skew distance) at most this
#: fraction of the smaller radius apart; coaxial radii within this fraction of each other.
JOIN_AXIS_FRAC = 0.25
JOIN_RADIUS_FRAC = 0.15
#: Scan points inside the unseen stretch (within 0.9 radius of the axis) that still count as empty (stray points).
JOIN_MAX_POINTS = 3
#: Share of the probe ring just outside the stretch's wall that the scan's normals must put in the material.
JOIN_MIN_INSIDE = 0.8


def bore_joins(points, normals, cylinders, *, tol: float, spacing: float) -> list[BoreJoin]:
    """Bores whose seen walls stop short of each other, joined through the stretch the scanner could not see.

    A scanner sees into a bore only near its opening: a through bore in a long part, drilled from both ends,
    comes out of the segmentation as two hole cylinders on one axis with nothing between them, and the bore of a
    tee's branch stops short of the run's bore. Nothing was seen between them, and the assembly's labels (the
    normal vote of the nearest points, the outer wall's) call that stretch material, so the fitted part keeps a
    plug of it. Two hole cylinders (concave cylinder surfaces) are joined when

    * they are coaxial (axes within 5 degrees, off by < 0.25 of the smaller radius, radii within 15 %) with a gap
      between them, or the axis of one runs into the other across it (axes within 5 degrees of perpendicular,
      skew distance < 0.25 of the smaller radius, the meeting point within the other's extent and past the
      first one's end);
    * the stretch between them (the smaller radius, or the first bore's) holds no scan points within 0.9 of its
      radius (at most 3: stray points) -- a blind hole's bottom, a web between two blind holes or a plug
      would show there;
    * the material goes on around it: of a ring of probes 2 ``tol`` outside the stretch's wall, at least 80 %
      lie behind the nearest scan points' surfaces (the labels' normal vote). Two lugs with coaxial holes and air
      between them (a clevis) fail this: their inner faces look into the gap.

    ``tol``: the assembly's position tolerance; ``spacing``: the scan's point spacing (of the wall points).

    Shapes: points (N, 3), normals (N, 3) -> list of BoreJoin
    """
    P, Nn = np.asarray(points, float), np.asarray(normals, float)
    holes = [c for c in cylinders if not c.outward]
    if len(holes) < 2 or len(P) == 0:
        return []
    tree = cKDTree(P)
    cos_par, sin_perp = np.cos(np.radians(JOIN_ANGLE_DEG)), np.sin(np.radians(JOIN_ANGLE_DEG))
    out: list[BoreJoin] = []

    def add(join):
        if join is not None and not any(_same_join(join, o, tol) for o in out):
            out.append(join)

    for i, A in enumerate(holes):  # bores on one axis first: a crossing bore may run into their join
        for B in holes[i + 1:]:
            if abs(float(np.asarray(A.axis, float) @ np.asarray(B.axis, float))) > cos_par:
                add(_coaxial(A, B, P, Nn, tree, tol, spacing))
    targets = holes + out  # a BoreJoin has the axis / centre / radius / lo / hi of a cylinder
    for X in holes:
        for Y in targets:
            if Y is not X and abs(float(np.asarray(X.axis, float) @ np.asarray(Y.axis, float))) < sin_perp:
                add(_crossing(X, Y, P, Nn, tree, tol, spacing))
    return out


def _same_join(a: BoreJoin, b: BoreJoin, tol: float) -> bool:
    """The same joined bore (one bore seen as two cylinder segments gives each pair)."""
    if a.kind != b.kind or abs(float(a.axis @ b.axis)) < np.cos(np.radians(JOIN_ANGLE_DEG)):
        return False
    ends = lambda j: sorted(float(j.centre @ a.axis) + np.array([j.lo, j.hi]) * float(j.axis @ a.axis))
    d = b.centre - a.centre
    return bool(np.linalg.norm(d - (d @ a.axis) * a.axis) < tol and np.allclose(ends(a), ends(b), atol=2 * tol))


def _coaxial(A, B, P, Nn, tree, tol, spacing):
    a, b = np.asarray(A.axis, float), np.asarray(B.axis, float)
    cA, cB = np.asarray(A.centre, float), np.asarray(B.centre, float)
    r = min(float(A.radius), float(B.radius))
    d = cB - cA
    if np.linalg.norm(d - (d @ a) * a) > JOIN_AXIS_FRAC * r or \
            abs(float(A.radius) - float(B.radius)) > JOIN_RADIUS_FRAC * max(float(A.radius), float(B.radius)):
        return None
    tb = float(d @ a)
    sb = np.sign(float(a @ b))
    ea = (float(A.lo), float(A.hi))
    eb = tuple(sorted((tb + sb * float(B.lo), tb + sb * float(B.hi))))
    first, second = (ea, eb) if ea[0] <= eb[0] else (eb, ea)
    s0, s1 = first[1], second[0]
    if s1 - s0 <= 2 * tol:
        return None  # they meet already
    if not _unseen_in_material(cA, a, r, s0, s1, P, Nn, tree, tol):
        return None
    wall = PlaneHole(-1, -a.copy(), cA + s0 * a, r, s1 - s0, True, float(spacing))
    lo, hi = first[0], second[1]
    return BoreJoin("coaxial", wall, a.copy(), cA + 0.5 * (lo + hi) * a, r, -0.5 * (hi - lo), 0.5 * (hi - lo))


def _crossing(X, Y, P, Nn, tree, tol, spacing):
    """Bore X runs along its axis into bore Y (axes about perpendicular)."""
    x, y = np.asarray(X.axis, float), np.asarray(Y.axis, float)
    cX, cY = np.asarray(X.centre, float), np.asarray(Y.centre, float)
    rX, rY = float(X.radius), float(Y.radius)
    w = cX - cY
    # closest points of the two axis lines (x . y ~ 0): parameters s on X's axis, u on Y's
    bxy = float(x @ y)
    den = 1.0 - bxy * bxy
    s = (bxy * float(w @ y) - float(w @ x)) / den
    u = (float(w @ y) - bxy * float(w @ x)) / den
    if np.linalg.norm((cX + s * x) - (cY + u * y)) > JOIN_AXIS_FRAC * min(rX, rY):
        return None
    if not (float(Y.lo) - tol <= u <= float(Y.hi) + tol):
        return None
    if s > float(X.hi):  # from X's end to where its axis enters Y's bore; the wall runs from X's end
        s0, s1, wall_from, wall_axis, lo, hi = float(X.hi), s - rY, float(X.hi), -x, float(X.lo), s
    elif s < float(X.lo):
        s0, s1, wall_from, wall_axis, lo, hi = s + rY, float(X.lo), float(X.lo), x, s, float(X.hi)
    else:
        return None  # X already reaches Y's axis
    if s1 - s0 <= 2 * tol or not _unseen_in_material(cX, x, rX, s0, s1, P, Nn, tree, tol):
        return None
    wall = PlaneHole(-1, wall_axis.copy(), cX + wall_from * x, rX, s1 - s0, True, float(spacing))
    return BoreJoin("crossing", wall, x.copy(), cX + 0.5 * (lo + hi) * x, rX, -0.5 * (hi - lo), 0.5 * (hi - lo))


def _unseen_in_material(centre, axis, radius, s0, s1, P, Nn, tree, tol) -> bool:
    """No scan points in the stretch [s0, s1] of the cylinder (within 0.9 radius), and the scan's normals put
    a ring of probes 2 tol outside its wall in the material (see :func:`bore_joins`)."""
    from .labels import _normal_vote

    mid = centre + 0.5 * (s0 + s1) * axis
    near = tree.query_ball_point(mid, np.hypot(0.5 * (s1 - s0), radius))
    if near:
        q = P[np.asarray(near)] - centre
        t = q @ axis
        rad = np.linalg.norm(q - t[:, None] * axis, axis=1)
        if np.count_nonzero((t > s0 + tol) & (t < s1 - tol) & (rad < 0.9 * radius)) > JOIN_MAX_POINTS:
            return False
    ex, ey = orthonormal_basis(axis)
    theta = np.arange(16) * (2 * np.pi / 16)
    ring = np.cos(theta)[:, None] * ex + np.sin(theta)[:, None] * ey
    ts = s0 + (np.arange(5) + 0.5) * ((s1 - s0) / 5)
    X = (centre + ts[:, None, None] * axis + (radius + 2 * tol) * ring[None]).reshape(-1, 3)
    return bool(np.mean(_normal_vote(X, P, Nn, tree)) >= JOIN_MIN_INSIDE)


# ----------------------------------------------------------------------------------------------- helpers
def _gaps(P, N, idx, normal, offset, tree, tol, plane_index):
    """The holes of one plane face (see the module docstring): the round gaps in its points ``idx`` (at height
    ``offset`` along its outward ``normal``) with nothing standing on the face over them, each with how far it
    reaches into the part; [] when the face's points give no grid (no spacing, or a face far larger than its
    spacing suggests).

    P, N : (M, 3) all points and normals; tree : their KD-tree; tol : the plane's inlier distance.
    """
    grid = _face_grid(P[idx], normal)
    if grid is None:
        return []
    heights = P @ normal
    span = (float(heights.min()), float(heights.max()))
    out = []
    for c in range(1, grid.n + 1):
        if c in grid.border or grid.sizes[c] < np.pi * MIN_RADIUS_CELLS ** 2:
            continue
        circle = _gap_circle(grid, c)
        if circle is None:
            continue
        cx, cy, radius = circle
        centre = cx * grid.ex + cy * grid.ey + offset * normal
        reach = _hole_reach(P, N, tree, centre, normal, radius, offset, span, grid.h, tol)
        if reach is None:
            continue
        depth, bottom = reach
        out.append(PlaneHole(plane_index, normal.copy(), centre, float(radius), float(depth), bool(depth < bottom),
                             grid.s))
    return out


@dataclass(frozen=True, eq=False)
class _FaceGrid:
    """A face's points in its plane (``uv`` along ``ex``, ``ey``; spacing ``s``) on an occupancy grid of cell
    ``h`` from ``lo``: the empty cells' components ``lab`` (1..n), their ``sizes`` and those touching the border."""

    uv: np.ndarray
    uv_tree: cKDTree
    ex: np.ndarray
    ey: np.ndarray
    s: float
    h: float
    lo: np.ndarray
    lab: np.ndarray
    n: int
    border: np.ndarray
    sizes: np.ndarray


def _face_grid(q, normal) -> _FaceGrid | None:
    """The :class:`_FaceGrid` of a face's points ``q`` (M, 3); None when it has no spacing, is too large a grid
    for its spacing (not a sampled face) or has no empty cell."""
    ex, ey = orthonormal_basis(normal)
    uv = np.c_[q @ ex, q @ ey]
    uv_tree = cKDTree(uv)
    d2, _ = uv_tree.query(uv, k=2)
    s = float(np.median(d2[:, 1]))
    if s <= 0:
        return None
    h = CELL_SPACINGS * s
    lo = uv.min(0) - h
    cell = np.floor((uv - lo) / h).astype(np.int64)
    dims = cell.max(0) + 2
    if dims[0] * dims[1] > 4_000_000:  # a face far larger than its spacing suggests: not a sampled face
        return None
    occ = np.zeros(dims, bool)
    occ[cell[:, 0], cell[:, 1]] = True
    lab, n = ndimage.label(~occ)
    if n == 0:
        return None
    border = np.unique(np.r_[lab[0], lab[-1], lab[:, 0], lab[:, -1]])
    sizes = np.bincount(lab.ravel(), minlength=n + 1)
    return _FaceGrid(uv, uv_tree, ex, ey, s, h, lo, lab, n, border, sizes)


def _gap_circle(grid: _FaceGrid, c: int):
    """(cx, cy, radius) in the plane of empty component ``c`` when it is round (see the module docstring),
    else None."""
    uv, h, s = grid.uv, grid.h, grid.s
    cells = np.argwhere(grid.lab == c)
    r_eq = h * np.sqrt(grid.sizes[c] / np.pi)
    # the rim: face points next to the gap (within two cells of one of its cells)
    near = grid.uv_tree.query_ball_point(grid.lo + (cells + 0.5) * h, r=2.0 * h)
    rim = np.unique(np.concatenate([np.asarray(v, dtype=np.int64) for v in near])) if len(near) else []
    if len(rim) < 12:
        return None
    centred = _rim_centre(uv[rim], s)
    if centred is None:
        return None
    cx, cy, ang, dist = centred
    inner = np.full(RIM_DIRECTIONS, np.inf)
    np.minimum.at(inner, ang, dist)
    if np.isinf(inner).sum() > RIM_DIRECTIONS // 8:  # the rim does not go round
        return None
    inner = inner[np.isfinite(inner)]
    r_rim = float(np.median(inner))
    spread = float(np.sqrt(np.mean((inner - r_rim) ** 2)))
    if spread > max(0.6 * h, 0.06 * r_rim) or not 0.5 < (r_eq / max(r_rim, 1e-12)) ** 2 < 1.5:
        return None
    radius = r_rim - 0.5 * s
    if radius < MIN_RADIUS_CELLS * h * 0.5:
        return None
    return cx, cy, radius


def _rim_centre(rim_uv, s: float):
    """The centre of a gap from its rim points (K, 2): a circle fit, moved three times to the circle through the
    nearest rim point in each of :data:`RIM_DIRECTIONS` directions. Returns (cx, cy, each rim point's direction
    index, its distance from the centre) or None when the rim gives no circle."""
    fit = circle_fit(rim_uv[:, 0], rim_uv[:, 1])
    if fit is None:
        return None
    cx, cy, _ = fit
    for _ in range(3):  # the edge: the nearest rim point in each direction; the centre: a circle through them
        rel = rim_uv - (cx, cy)
        dist = np.hypot(rel[:, 0], rel[:, 1])
        ang = np.floor((np.arctan2(rel[:, 1], rel[:, 0]) + np.pi) / (2 * np.pi) * RIM_DIRECTIONS).astype(int)
        ang = np.minimum(ang, RIM_DIRECTIONS - 1)
        order = np.lexsort((dist, ang))
        first = order[np.r_[True, ang[order][1:] != ang[order][:-1]]]
        edge = circle_fit(rim_uv[first, 0], rim_uv[first, 1]) if len(first) >= 8 else None
        if edge is None:
            break
        # directions whose nearest point stands back from the edge (a sparse spot) do not move the centre
        keep = first[np.hypot(*(rim_uv[first] - edge[:2]).T) <= edge[2] + 0.5 * s]
        edge = circle_fit(rim_uv[keep, 0], rim_uv[keep, 1]) if len(keep) >= 8 else edge
        cx, cy, _ = edge
    return cx, cy, ang, dist


def _hole_reach(P, N, tree, centre, normal, radius: float, offset: float, span, h: float, tol: float):
    """(depth, bottom) of a gap at ``centre`` as a hole into the part, or None when it is no hole: points stand
    on the face over it, or a wall facing away from its axis surrounds it (a shaft through a collar leaves the
    same gap), or it reaches no deeper than ``2 tol``. ``bottom``: the first points in the column below the face
    (inf: none, a through hole); ``depth``: the nearest of that, the far face around it and the part's far side.
    ``span``: (lowest, highest) height of all points along ``normal``."""
    lo_all, hi_all = span
    # nothing may stand on the face over the gap; the first points in the column below it are the hole's
    # bottom, the first layer of the far face around it (normals opposite) where the material ends
    extent = offset - lo_all
    mid = 0.5 * (lo_all + hi_all)
    col = np.asarray(tree.query_ball_point(centre + (mid - offset) * normal,
                                           r=0.5 * (hi_all - lo_all) + 3 * radius + 4 * h), dtype=np.int64)
    rel = P[col] - centre
    t = rel @ normal
    out_dir = rel - np.outer(t, normal)
    radial = np.linalg.norm(out_dir, axis=1)
    inside = radial < 0.8 * radius
    if (inside & (t > tol)).sum() > MAX_POINTS_ABOVE:
        return None
    # a shaft through a collar leaves the same gap in the collar's face: its wall faces away from the axis
    band = (radial > 0.8 * radius) & (radial < 1.2 * radius + h) & (np.abs(t) > tol)
    facing = np.einsum("ij,ij->i", N[col][band], out_dir[band]) / np.maximum(radial[band], 1e-12)
    if (facing > 0.5).sum() > max(MAX_POINTS_ABOVE, (facing < -0.5).sum()):
        return None
    bottom = _third_nearest(-t[inside & (t < -tol)])
    far_face = (radial > 1.1 * radius) & (radial < radius + 4 * h) & (t < -tol) & \
        (N[col] @ normal < -0.9)
    depth = min(bottom, _third_nearest(-t[far_face]), extent)
    if depth <= 2 * tol:
        return None
    return depth, bottom


def _third_nearest(depths: np.ndarray) -> float:
    """The third smallest depth (one or two stray points do not end a hole); inf when there are fewer."""
    return float(np.partition(depths, 2)[2]) if len(depths) >= 3 else float("inf")


def _same_hole(hole: PlaneHole, cyl) -> bool:
    """A hole cylinder (a detected one, not a boss, or another gap's) on the gap's axis and about its radius."""
    if getattr(cyl, "outward", False) or abs(float(np.asarray(cyl.axis) @ hole.axis)) < 0.99:
        return False
    d = hole.centre - np.asarray(cyl.centre, float)
    off = np.linalg.norm(d - (d @ hole.axis) * hole.axis)
    return bool(off < 0.5 * hole.radius and abs(float(cyl.radius) - hole.radius) < 0.25 * hole.radius)
