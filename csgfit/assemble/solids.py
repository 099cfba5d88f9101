"""The candidate solid type of the CSG search and the box helpers shared by the candidate generators
(:mod:`.candidates` from plane faces, :mod:`.cells` from cell decompositions)."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from regpn import supershape as ss

from ..csg import revolved
from ..fit import BOX_SHAPE, Start

__all__ = ["Candidate", "box_candidate", "merge_offsets", "open_cavity"]

_CUBE = np.array(np.meshgrid([-1, 1], [-1, 1], [-1, 1])).reshape(3, -1).T.astype(float)


@dataclass(frozen=True, eq=False)
class Candidate:
    """A posed primitive the search may use: ``role`` +1 solid (union), -1 cavity (difference).

    ``frame``/``lo``/``hi``: for boxes, the frame index and bounds in frame coordinates (fast inside tests).
    """

    kind: str
    role: int
    shape: np.ndarray
    rotation: np.ndarray
    translation: np.ndarray
    scale: np.ndarray
    source: str
    frame: int = -1
    lo: np.ndarray | None = None
    hi: np.ndarray | None = None
    fit: object = None
    primitive: object = None

    def aabb(self) -> np.ndarray:
        """World bounding box (2, 3) of the local [-1, 1]^3 cube (free shapes: of their mesh)."""
        if self.kind in ("box", "cylinder", "sphere"):
            corners = _CUBE
        elif self.kind in revolved.REVOLVED_KINDS:
            corners = _CUBE * revolved.local_extent(self.kind, self.shape[0])
        else:
            corners, _ = ss.mesh(self.shape, 32, 16)
        w = (corners * self.scale) @ self.rotation.T + self.translation
        return np.stack([w.min(0), w.max(0)])

    def as_start(self) -> Start:
        """The candidate as a refinement start."""
        return Start(self.kind, self.shape, self.rotation, self.translation, self.scale, self.source)

    def contains(self, points) -> np.ndarray:
        """Exact inside test of the box/cylinder/sphere limit, cones and tori (supershape F > 0 for free shapes).

        Shapes: (S, 3) -> (S,) bool
        """
        q = ((np.asarray(points, dtype=np.float64) - self.translation) @ self.rotation) / self.scale
        if self.kind == "box":
            return np.all(np.abs(q) <= 1.0, axis=1)
        if self.kind == "cylinder":
            return (q[:, 0] ** 2 + q[:, 1] ** 2 <= 1.0) & (np.abs(q[:, 2]) <= 1.0)
        if self.kind == "sphere":
            return np.einsum("ij,ij->i", q, q) <= 1.0
        if self.kind in revolved.REVOLVED_KINDS:
            return revolved.inside_outside(self.kind, self.shape[0], q) >= 0
        return ss.inside_outside(q, self.shape) > 0


def box_candidate(F, fi, lo, hi, role, source) -> Candidate:
    """Box of frame ``F`` (index ``fi``) spanning [lo, hi] in frame coordinates."""
    centre = F @ (0.5 * (lo + hi))
    return Candidate("box", role, BOX_SHAPE, F, centre, 0.5 * (hi - lo), source, frame=fi,
                     lo=np.asarray(lo, float).copy(), hi=np.asarray(hi, float).copy())


def open_cavity(lo, hi, bb_lo, bb_hi, faces, tol, margin):
    """Push a cavity box's bounds past the part where it opens: at the bounding box (by ``margin``) and
    where the bound lies on a plane facing away from the cavity (by ``2 tol``), so that no cavity face is
    coplanar with a face of the solid it cuts (coincident faces leave non-manifold slivers)."""
    lo, hi = lo.copy(), hi.copy()
    for k in range(3):
        if lo[k] <= bb_lo[k] + tol:
            lo[k] = bb_lo[k] - margin
        elif any(f[0] == k and f[1] < 0 and abs(f[2] - lo[k]) <= tol for f in faces):
            lo[k] -= 2 * tol
        if hi[k] >= bb_hi[k] - tol:
            hi[k] = bb_hi[k] + margin
        elif any(f[0] == k and f[1] > 0 and abs(f[2] - hi[k]) <= tol for f in faces):
            hi[k] += 2 * tol
    return lo, hi


def merge_offsets(v, tol):
    """Sorted offsets with runs closer than ``tol`` merged (the outermost kept at the ends, else the median)."""
    v = np.sort(np.asarray(v, float))
    if len(v) == 0:
        return v
    groups, cur = [], [v[0]]
    for x in v[1:]:
        if x - cur[-1] <= tol:
            cur.append(x)
        else:
            groups.append(cur)
            cur = [x]
    groups.append(cur)
    return np.array([g[0] if len(g) == 1 else (min(g) if g[0] == v[0] else (max(g) if g[-1] == v[-1] else float(np.median(g))))
                     for g in groups])
