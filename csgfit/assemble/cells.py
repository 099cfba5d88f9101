"""Cell-decomposition box candidates (InverseCSG-style; exact for parts made of boxes in one frame).

The plane offsets of a frame cut the part's bounding box into a grid of cells. Each cell is labelled
solid or empty by a vote of the normals of the 5 scan points nearest to its centre, and the solid (and
the empty) cells are covered greedily by maximal boxes, which become solid (cavity) candidates.
"""
from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from regpn.threads import budget

from .solids import box_candidate, merge_offsets, open_cavity
from .surfaces import ALIGN_COS

__all__ = ["cell_boxes", "maximal_boxes"]


def cell_boxes(P, Nn, planes, F, fi, tol, margin, max_cells: int = 40000, max_boxes: int = 48):
    """Solid and cavity box candidates of frame ``F`` (index ``fi``) from its plane-offset cell grid.

    Shapes: P (N, 3), Nn (N, 3) -> list of Candidate (empty when the grid has more than ``max_cells``)
    """
    Q = P @ F
    bb_lo, bb_hi = Q.min(0), Q.max(0)
    offs, faces = [], []
    for k in range(3):
        v = [bb_lo[k], bb_hi[k]]
        for pl in planes:
            c = pl.normal @ F
            if abs(c[k]) >= ALIGN_COS:
                v.append(float(np.median(Q[pl.indices, k])))
                faces.append((k, int(np.sign(c[k])), v[-1]))
        offs.append(merge_offsets(np.array(v), tol))
    shape = tuple(len(o) - 1 for o in offs)
    if min(shape) < 1 or int(np.prod(shape)) > max_cells or int(np.prod(shape)) < 2:
        return []
    mids = [0.5 * (o[:-1] + o[1:]) for o in offs]
    grid = np.stack(np.meshgrid(*mids, indexing="ij"), -1).reshape(-1, 3)
    _, idx = cKDTree(P).query(grid @ F.T, k=5, workers=budget())
    d = np.einsum("ckj,ckj->ck", P[idx] - (grid @ F.T)[:, None, :], Nn[idx])
    solid = (np.sum(np.sign(d), axis=1) > 0).reshape(shape)
    out = []
    for role, mask in ((1, solid), (-1, ~solid)):
        if not mask.any() or mask.all():
            continue
        for (i0, i1, j0, j1, k0, k1) in maximal_boxes(mask, max_boxes):
            lo = np.array([offs[0][i0], offs[1][j0], offs[2][k0]])
            hi = np.array([offs[0][i1], offs[1][j1], offs[2][k1]])
            if role < 0:
                lo, hi = open_cavity(lo, hi, bb_lo, bb_hi, faces, tol, margin)
            if np.all(hi - lo > 2 * tol):
                out.append(box_candidate(F, fi, lo, hi, role, "cells"))
    return out


def maximal_boxes(mask, max_boxes):
    """Greedy cover of a 3D boolean grid by maximal boxes (cell index ranges [i0, i1) x [j0, j1) x [k0, k1)),
    each grown from the first uncovered cell in raster order."""
    covered = np.zeros_like(mask)
    boxes = []
    n = mask.shape
    while len(boxes) < max_boxes:
        free = np.argwhere(mask & ~covered)
        if len(free) == 0:
            break
        b = [free[0][0], free[0][0] + 1, free[0][1], free[0][1] + 1, free[0][2], free[0][2] + 1]
        grown = True
        while grown:
            grown = False
            for axis in range(3):
                for side in (1, 0):
                    lo, hi = b[2 * axis], b[2 * axis + 1]
                    if side and hi < n[axis]:
                        sl = [slice(b[0], b[1]), slice(b[2], b[3]), slice(b[4], b[5])]
                        sl[axis] = slice(hi, hi + 1)
                        if mask[tuple(sl)].all():
                            b[2 * axis + 1] += 1
                            grown = True
                    elif not side and lo > 0:
                        sl = [slice(b[0], b[1]), slice(b[2], b[3]), slice(b[4], b[5])]
                        sl[axis] = slice(lo - 1, lo)
                        if mask[tuple(sl)].all():
                            b[2 * axis] -= 1
                            grown = True
        covered[b[0]:b[1], b[2]:b[3], b[4]:b[5]] = True
        boxes.append(tuple(int(v) for v in b))
    return boxes
