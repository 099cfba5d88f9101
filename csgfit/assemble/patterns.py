"""Features repeated in patterns: a row of holes, a hole grid, a bolt circle, radial slots, ridges around a knob.

Designers place a repeated feature once and repeat it with a linear, grid or circular pattern; a fitted tree has
the copies as unrelated primitives with noisy positions. :func:`find_patterns` finds them among the sibling
leaves of one node of the tree (the subtracted children of a ``difference``, the children of a ``union``) that are
congruent: the same exact kind (:func:`~csgfit.csg.primitives.exact_kind`, or the same free shape), equal
dimensions and orientations that the pattern's motion maps onto each other (compared through ``R diag(s^2) R^T``,
which a box's or cylinder's own symmetries leave unchanged).

* **circular**: centres on one circle (in a plane, within ``tol`` of it), at multiples of one angle step; a full
  circle when the members fill at least half of its ``round(360 / step)`` slots, else an arc of as many slots as
  it spans. The axis is that of a cylinder, cone or torus of the tree through the circle's centre when there is
  one (a bolt circle is concentric with its flange), else the fitted plane's normal.
* **linear**: centres on one line at multiples of one pitch; **grid**: centres in a plane at integer
  combinations of two pitches (at least 2 x 2).

A pattern needs at least three members (a grid four; three on a circle only when they make its whole
circle or the circle is concentric with an axis of the tree, since any isosceles triple lies on some circle at
equal steps); positions fit within ``tol`` of the pattern's slots. Each
pattern is fitted by least squares (centre, radius and phase; origin and pitches) and its ideal members are
copies of its reference member (the one with most scan points) moved by the pattern's motions:
:meth:`Pattern.member`. Design-intent snapping (:mod:`csgfit.assemble.snap`) offers every member its ideal copy
under the usual cost check; :func:`group_patterns` then writes each pattern whose members are exactly its ideal
copies as one pattern node (:meth:`csgfit.csg.tree.CSGTree.pattern_group`), and completes a missing slot of a
pattern of holes where the scan shows no material (next to no scan point inside its copy: an unseen hole of a
bolt circle, or one the segmentation missed).
"""
from __future__ import annotations

import itertools
import math
from dataclasses import dataclass, field, replace

import numpy as np

from ..csg.primitives import Primitive, exact_kind

__all__ = ["Pattern", "find_patterns", "group_patterns", "sibling_groups", "MIN_MEMBERS", "MAX_GROUP"]

#: Fewest members of a linear or circular pattern (a grid needs four).
MIN_MEMBERS = 3
#: Most congruent siblings searched for patterns at once (the triples of a circle search grow as its cube).
MAX_GROUP = 48
#: Most slots of a circular pattern (360 / the smallest angle step).
MAX_SLOTS = 120
#: Relative tolerance of congruence: dimensions and the orientation tensor.
_SHAPE_TOL = 0.06
#: Holes (subtracted cylinders and cones) are congruent when their radii agree to this fraction, whatever their
#: lengths: a scan sees a bolt hole's wall over a varying depth (4.19 and 4.47 mm fits of 4.17 mm holes); the
#: copies take the best-seen hole's radius and length, and the snap's cost check decides.
_HOLE_TOL = 0.10
#: A member's centre may lie this fraction of the feature's smallest half-extent from its slot (at least the
#: caller's ``tol``): fitted features carry more error than the scan's noise (a slot fitted as a hole).
_REL_TOL = 0.10
#: Axes within this angle (degrees) of a primitive's or the scan's axis take that axis exactly.
_AXIS_DEG = 2.0


@dataclass(frozen=True, eq=False)
class Pattern:
    """One pattern: ``kind`` ("linear", "grid", "circular"), its member primitives (pre-order indices of the
    tree) and the slot of each, the slot counts ``shape`` ((n,) or (n1, n2) for a grid), the placement (circular:
    ``origin`` the centre, ``axis``, ``step`` in radians, ``radius``; linear / grid: ``origin`` the centre of slot
    0 and ``pitch`` vectors), the reference member's index and its ideal copy at its own slot, whether the
    feature is subtracted (a hole) or added (a boss), and the slots completed by :func:`group_patterns`."""

    kind: str
    members: tuple
    slots: tuple
    shape: tuple
    origin: np.ndarray
    axis: np.ndarray | None
    step: float
    radius: float
    pitch: tuple
    reference: int
    base: Primitive
    subtracted: bool = False
    completed: tuple = field(default=())
    on_axis: bool = False

    @property
    def count(self) -> int:
        return int(np.prod(self.shape))

    def slot_index(self, slot) -> tuple:
        """A grid slot number as (row, column); other kinds (slot,)."""
        return divmod(int(slot), int(self.shape[1])) if self.kind == "grid" else (int(slot),)

    def motion(self, slot: int):
        """(R, t): the rigid motion taking the reference's slot to ``slot`` (``p -> R p + t``)."""
        ref = self.slots[self.members.index(self.reference)]
        if self.kind == "circular":
            R = _rotation(self.axis, (slot - ref) * self.step)
            return R, self.origin - R @ self.origin
        d = np.subtract(self.slot_index(slot), self.slot_index(ref))
        return np.eye(3), sum(k * np.asarray(p, float) for k, p in zip(d, self.pitch))

    def member(self, slot: int) -> Primitive:
        """The ideal copy of the feature at ``slot`` (named as the reference)."""
        R, t = self.motion(slot)
        return self.base.transformed(R, t)

    def describe(self, decimals: int = 2) -> str:
        """``circular pattern of 4 (step 90.0 deg, radius 24.00)``, ``grid pattern 6 x 6 (pitch 8.00 x 8.00)``."""
        fmt = f"{{:.{decimals}f}}"
        if self.kind == "circular":
            text = f"circular pattern of {self.count} (step {math.degrees(self.step):.1f} deg, radius {fmt.format(self.radius)})"
        elif self.kind == "grid":
            text = (f"grid pattern {self.shape[0]} x {self.shape[1]} (pitch "
                    f"{fmt.format(np.linalg.norm(self.pitch[0]))} x {fmt.format(np.linalg.norm(self.pitch[1]))})")
        else:
            text = f"linear pattern of {self.count} (pitch {fmt.format(np.linalg.norm(self.pitch[0]))})"
        missing = self.count - len(self.members) - len(self.completed)
        if self.completed:
            text += f", {len(self.completed)} completed where the scan shows no material"
        if missing:
            text += f", {missing} slot(s) empty"
        return text

    def to_dict(self) -> dict:
        """The pattern node's entry in tree.json (lengths in scan units; slots of the node's children in order)."""
        out = {"kind": self.kind, "count": self.count, "shape": [int(v) for v in self.shape],
               "slots": [int(s) for s in self.child_slots()], "completed": [int(s) for s in self.completed],
               "origin": [float(v) for v in self.origin], "description": self.describe()}
        if self.kind == "circular":
            out.update(axis=[float(v) for v in self.axis], angle_deg=math.degrees(self.step), radius=self.radius)
        else:
            out["pitch"] = [[float(v) for v in p] for p in self.pitch]
        return out

    def evident(self, slots=None) -> bool:
        """Whether ``slots`` (default: the members') are evidence of the pattern: a grid needs four members over
        two rows and two columns (any three points are three corners of some parallelogram), a circle four, or
        three on a circle of three slots or about an axis of the tree (any isosceles triple lies on some circle
        at equal steps), a line three."""
        slots = list(self.slots if slots is None else slots)
        if self.kind == "grid":
            cells = [self.slot_index(v) for v in slots]
            return len(slots) >= 4 and len({r for r, _ in cells}) >= 2 and len({c for _, c in cells}) >= 2
        if self.kind == "circular":
            return len(slots) >= 4 or (len(slots) == 3 and (self.count == 3 or self.on_axis))
        return len(slots) >= MIN_MEMBERS

    def child_slots(self) -> list:
        """Slots of the pattern node's children: the members' and the completed ones, in slot order."""
        return sorted(set(self.slots) | set(self.completed))


def sibling_groups(tree) -> list:
    """Congruent sibling leaves: (pre-order primitive indices, subtracted) under one node in one role (the
    subtracted children of a difference, the children of a union), at least :data:`MIN_MEMBERS` of them."""
    index = {n: i for i, n in enumerate(tree.leaves())}
    prims = tree.primitives()
    out = []
    for node in tree.graph.nodes:
        op = tree.op(node)
        if op not in ("union", "difference") or tree.pattern(node) is not None:
            continue
        kids = tree.children(node)[1:] if op == "difference" else tree.children(node)
        leaves = [index[c] for c in kids if tree.is_leaf(c)]
        groups: list = []
        for k in leaves:
            g = next((g for g in groups if _congruent(prims[g[0]], prims[k], op == "difference")), None)
            if g is None:
                groups.append([k])
            else:
                g.append(k)
        out += [(g, op == "difference") for g in groups if len(g) >= MIN_MEMBERS]
    return out


def find_patterns(tree, tol: float, weights=None) -> list:
    """Patterns among the congruent siblings of ``tree`` (see the module docstring); ``tol``: how far (scan units)
    a member's centre may lie from its slot; ``weights``: scan points per primitive (pre-order), for the
    reference member. Within a group of congruent siblings the tolerance is at least 10 % of their smallest
    half-extent. Largest patterns first within each group."""
    prims = tree.primitives()
    w = np.ones(len(prims)) if weights is None else np.asarray(weights, float)
    axes = _axes(prims)
    found = []
    for group, subtracted in sibling_groups(tree):
        left = list(group)[:MAX_GROUP]
        tol_g = max(tol, _REL_TOL * min(float(np.min(prims[k].scale)) for k in left))
        while len(left) >= MIN_MEMBERS:
            best = _best(left, prims, tol_g, axes)
            if best is None:
                break
            kind, members, slots = best
            pattern = _fit(kind, members, slots, prims, w, tol_g, axes, subtracted)
            if pattern is None or not pattern.evident():
                break
            found.append(replace(pattern, subtracted=subtracted))
            left = [k for k in left if k not in members]
    return found


def group_patterns(tree, patterns: list, points=None, tol: float = 0.0):
    """``tree`` with each pattern whose members are exactly its ideal copies as one pattern node in their parent's
    place (the first member's); with ``points`` (the scan) an empty slot of a subtracted feature is completed
    where the scan shows no material inside its copy (:func:`_unseen_slots`, ``tol`` deep). Returns (tree, the
    patterns written)."""
    from ..csg.tree import CSGTree

    prims = tree.primitives()
    leaves = tree.leaves()
    written, node_of = [], {}
    for p in patterns:
        exact = [k for k, s in zip(p.members, p.slots) if _same(prims[k], p.member(s))]
        slots = tuple(s for k, s in zip(p.members, p.slots) if k in exact)
        if not p.evident(slots):  # members whose snap was refused are not copies: too few may be left
            continue
        p = replace(p, members=tuple(exact), slots=slots)
        if points is not None and p.subtracted:
            p = replace(p, completed=tuple(_unseen_slots(p, points, tol)))
        written.append(p)
        for k in exact:
            node_of[leaves[k]] = p
    if not written:
        return tree, []
    fits = dict(zip(leaves, tree.fit_stats()))

    def build(node: int):
        if tree.is_leaf(node) or tree.pattern(node) is not None:
            return tree.subtree(node)
        kids, done = [], set()
        for c in tree.children(node):
            p = node_of.get(c)
            if p is None:
                kids.append(build(c))
            elif id(p) not in done:
                done.add(id(p))
                by_slot = {s: CSGTree.leaf(prims[k], fits[leaves[k]]) for k, s in zip(p.members, p.slots)}
                by_slot.update({s: CSGTree.leaf(p.member(s)) for s in p.completed})
                kids.append(CSGTree.pattern_group([by_slot[s] for s in sorted(by_slot)], p.to_dict()))
        return getattr(CSGTree, tree.op(node))(*kids)

    return build(0), written


# ---------------------------------------------------------------------------------------------
# helpers


def _shape_key(prim: Primitive):
    return exact_kind(prim) or prim.kind


def _tensor(prim: Primitive) -> np.ndarray:
    R = prim.matrix
    return (R * np.asarray(prim.scale, float) ** 2) @ R.T


def _congruent(a: Primitive, b: Primitive, subtracted: bool = False) -> bool:
    """Same kind, the same sorted extents and (free shapes) parameters within :data:`_SHAPE_TOL`; subtracted
    cylinders and cones (holes): radii within :data:`_HOLE_TOL` and parallel axes, any length."""
    if _shape_key(a) != _shape_key(b):
        return False
    if subtracted and _shape_key(a) in ("cylinder", "cone"):
        ra, rb = np.asarray(a.scale[:2], float), np.asarray(b.scale[:2], float)
        same_taper = _shape_key(a) == "cylinder" or abs(float(a.shape[0]) - float(b.shape[0])) <= _SHAPE_TOL
        return bool(np.all(np.abs(ra - rb) <= _HOLE_TOL * np.maximum(ra, rb)) and same_taper)
    sa, sb = np.sort(np.asarray(a.scale, float)), np.sort(np.asarray(b.scale, float))
    if np.any(np.abs(sa - sb) > _SHAPE_TOL * np.maximum(sa, sb)):
        return False
    if exact_kind(a) is None:
        pa, pb = np.asarray(a.shape, float), np.asarray(b.shape, float)
        return bool(np.all(np.abs(pa - pb) <= _SHAPE_TOL * np.maximum(np.abs(pa), np.abs(pb)) + 1e-9))
    return True


def _oriented(prims, members, motions) -> bool:
    """Every member's orientation is the first one's moved by its motion's rotation: the axis of round cylinders
    and cones (whatever their lengths), the orientation tensor of every other kind."""
    first = prims[members[0]]
    if _round_axial(first):
        a0 = first.matrix[:, 2]
        dots = [float(prims[k].matrix[:, 2] @ (R @ a0)) for k, R in zip(members, motions)]
        if _shape_key(first) == "cylinder":  # a cylinder's axis has no direction; a cone's does
            dots = [abs(d) for d in dots]
        return all(d >= math.cos(math.radians(_AXIS_DEG)) for d in dots)
    T0 = _tensor(first)
    scale = float(np.linalg.norm(T0)) or 1.0
    return all(np.linalg.norm(_tensor(prims[k]) - R @ T0 @ R.T) <= _SHAPE_TOL * scale
               for k, R in zip(members, motions))


def _centres(prims, ks) -> np.ndarray:
    """The members' centres; for round cylinders and cones on parallel axes (holes, whose centres along their own
    axis depend on how deep the scan saw them) projected onto the plane across that axis through the first."""
    C = np.array([prims[k].translation for k in ks], float)
    a = prims[ks[0]].matrix[:, 2]
    parallel = all(_round_axial(prims[k]) and abs(float(prims[k].matrix[:, 2] @ a)) >= math.cos(math.radians(_AXIS_DEG))
                   for k in ks)
    return C - np.outer((C - C[0]) @ a, a) if parallel else C


def _round_axial(prim: Primitive) -> bool:
    """A cylinder or cone of round section: its orientation is its axis alone."""
    return _shape_key(prim) in ("cylinder", "cone") and abs(float(prim.scale[0] - prim.scale[1])) <= 1e-9 * float(prim.scale[0])


def _rotation(axis: np.ndarray, angle: float) -> np.ndarray:
    a = np.asarray(axis, float) / np.linalg.norm(axis)
    K = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
    return np.eye(3) + math.sin(angle) * K + (1 - math.cos(angle)) * K @ K


def _axes(prims) -> list:
    """(point, unit axis) of every cylinder, cone and torus, and the scan's x, y, z (point None)."""
    out = [(p.translation, p.matrix[:, 2]) for p in prims if _shape_key(p) in ("cylinder", "cone", "torus")]
    return out + [(None, e) for e in np.eye(3)]


def _snapped_direction(d: np.ndarray, axes: list) -> np.ndarray:
    d = d / np.linalg.norm(d)
    for _, a in axes:
        if abs(float(a @ d)) >= math.cos(math.radians(_AXIS_DEG)):
            return a * np.sign(float(a @ d))
    return d


def _best(left: list, prims, tol: float, axes: list):
    """(kind, members, slots) of the pattern among ``left`` with the most members (grid, then circular, then
    linear on ties; circular first when its centre lies on an axis of the tree), or None."""
    C = _centres(prims, left)
    cands = [c for c in (_grid(C, tol), _circle(C, tol, axes), _line(C, tol)) if c is not None]
    if not cands:
        return None
    kind, idx, placement, _ = max(cands, key=lambda c: (len(c[1]), c[3]))
    return kind, [left[i] for i in idx], placement


def _line(C: np.ndarray, tol: float):
    """The most members on one line at multiples of one pitch: (kind, indices, slots, rank) or None."""
    best = None
    n = len(C)
    for i, j in itertools.combinations(range(n), 2):
        d = C[j] - C[i]
        L = float(np.linalg.norm(d))
        if L <= 2 * tol:
            continue
        d /= L
        off = C - C[i]
        t = off @ d
        on = np.flatnonzero(np.linalg.norm(off - np.outer(t, d), axis=1) <= tol)
        slots = _progression(t[on], tol)
        if slots is None:
            continue
        idx, s = slots
        if len(idx) >= MIN_MEMBERS and (best is None or len(idx) > len(best[1])):
            best = ("linear", [int(on[k]) for k in idx], s, 0)
    return best


def _progression(t: np.ndarray, tol: float):
    """Indices and slots of the values of ``t`` at multiples of one step (the smallest gap) from the smallest,
    at most half of the slots empty; None when fewer than three."""
    order = np.argsort(t)
    ts = t[order]
    gaps = np.diff(ts)
    gaps = gaps[gaps > 2 * tol]
    if len(gaps) == 0:
        return None
    step = float(gaps.min())
    k = (ts - ts[0]) / step
    slot = np.rint(k).astype(int)
    ok = np.abs(k - slot) * step <= tol
    ok &= np.concatenate([[True], np.diff(slot) > 0])
    idx, s = order[ok], slot[ok]
    if len(idx) < MIN_MEMBERS or s.max() + 1 > 2 * len(idx):
        return None
    return [int(v) for v in idx], [int(v) - int(s.min()) for v in s]


def _circle(C: np.ndarray, tol: float, axes: list):
    """The most members on one circle at multiples of one angle: (kind, indices, (slots, normal, step), rank)
    or None. Beyond 16 centres only the triples of a centre and two of its 8 nearest neighbours are tried."""
    best = None
    n = len(C)
    if n <= 16:
        triples = itertools.combinations(range(n), 3)
    else:
        near = np.argsort(np.linalg.norm(C[:, None] - C[None], axis=2), axis=1)[:, 1:9]
        triples = ((i, j, k) for i in range(n) for j, k in itertools.combinations(near[i], 2))
    for i, j, k in triples:
        circ = _circumcircle(C[i], C[j], C[k])
        if circ is None:
            continue
        centre, normal, r = circ
        if r <= 2 * tol:
            continue
        off = C - centre
        h = off @ normal
        radial = np.linalg.norm(off - np.outer(h, normal), axis=1)
        on = np.flatnonzero((np.abs(h) <= tol) & (np.abs(radial - r) <= tol))
        if len(on) < MIN_MEMBERS or (best is not None and len(on) <= len(best[1])):
            continue
        got = _angular_slots(off[on], normal, r, tol)
        if got is None:
            continue
        idx, slots, step = got
        if len(idx) >= MIN_MEMBERS and (best is None or len(idx) > len(best[1])):
            on_axis = any(p is not None and abs(float(a @ normal)) >= math.cos(math.radians(_AXIS_DEG))
                          and np.linalg.norm(np.cross(centre - p, a)) <= tol for p, a in axes)
            if len(idx) == 3 and not on_axis and round(2 * np.pi / step) != 3:
                continue  # any isosceles triple lies on some circle at equal steps: no evidence of a pattern
            best = ("circular", [int(on[v]) for v in idx], (slots, normal, step), 2 if on_axis else -1)
    return best


def _circumcircle(a, b, c):
    u, v = b - a, c - a
    w = np.cross(u, v)
    ww = float(w @ w)
    if ww <= 1e-18 * float(u @ u) * float(v @ v):
        return None
    centre = a + (np.cross(w, u) * float(v @ v) + np.cross(v, w) * float(u @ u)) / (2 * ww)
    return centre, w / math.sqrt(ww), float(np.linalg.norm(a - centre))


def _angular_slots(off: np.ndarray, normal: np.ndarray, r: float, tol: float):
    """(indices, slots, step) of points around ``normal`` at multiples of one angle step (the smallest gap, or
    360 / n when that close), numbered counter-clockwise from the member after the largest empty arc."""
    e1 = off[0] - (off[0] @ normal) * normal
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(normal, e1)
    ang = np.mod(np.arctan2(off @ e2, off @ e1), 2 * np.pi)
    ts = np.sort(ang)
    gaps = np.diff(np.concatenate([ts, [ts[0] + 2 * np.pi]]))
    atol = tol / r
    small = gaps[gaps > 2 * atol]
    if len(small) == 0:
        return None
    step = float(small.min())
    n_full = int(round(2 * np.pi / step))
    if n_full > MAX_SLOTS:
        return None
    if abs(2 * np.pi / n_full - step) * n_full <= 2 * atol * n_full:
        step = 2 * np.pi / n_full
    start = ts[(int(np.argmax(gaps)) + 1) % len(ts)]
    k = np.mod(ang - start, 2 * np.pi) / step
    slot = np.rint(k).astype(int)
    # residuals about the members' mean phase, not the first member's (whose own error would count twice)
    phase = np.angle(np.mean(np.exp(1j * (k - slot) * step)))
    ok = np.abs(np.angle(np.exp(1j * ((k - slot) * step - phase)))) <= atol
    if n_full * step - 2 * np.pi <= atol:  # a whole circle: the last slot is the first
        slot = np.mod(slot, n_full)
    idx = np.flatnonzero(ok)
    if len(set(slot[idx])) != len(idx) or len(idx) < MIN_MEMBERS:
        return None
    span = int(slot[idx].max()) + 1
    if span > 2 * len(idx) and not len(idx) * 2 >= n_full:
        return None
    return [int(v) for v in idx], [int(slot[v]) for v in idx], step


def _grid(C: np.ndarray, tol: float):
    """Members at integer combinations of two pitches in one plane (at least 2 x 2): (kind, indices, (slots,
    (rows, columns)), rank) with slot = row * columns + column, or None."""
    n = len(C)
    if n < 4:
        return None
    D = np.linalg.norm(C[:, None] - C[None], axis=2)
    np.fill_diagonal(D, np.inf)
    nearest = C[np.argmin(D, 1)] - C  # each centre's nearest neighbour
    p1 = nearest[int(np.argmin(np.linalg.norm(nearest, axis=1)))]
    u = p1 / np.linalg.norm(p1)
    across = [C[j] - C[i] for i in range(n) for j in range(n) if i != j]
    across = [v for v in across if np.linalg.norm(np.cross(v, u)) > 0.5 * np.linalg.norm(v)]
    if not across:
        return None
    perp = np.array([np.linalg.norm(v - (v @ u) * u) for v in across])
    p2 = min((v for v, h in zip(across, perp) if h <= perp.min() + tol), key=lambda v: float(np.linalg.norm(v)))
    B = np.stack([p1, p2], 1)  # (3, 2)
    coef, *_ = np.linalg.lstsq(B, (C - C[0]).T, rcond=None)
    ij = np.rint(coef).astype(int)
    resid = np.linalg.norm((C - C[0]).T - B @ ij, axis=0)
    ok = resid <= tol
    if ok.sum() < 4:
        return None
    ij = ij[:, ok] - ij[:, ok].min(1, keepdims=True)
    rows, cols = (int(v) + 1 for v in ij.max(1))
    if rows < 2 or cols < 2 or rows * cols > 2 * ok.sum():
        return None
    slots = [int(a) * cols + int(b) for a, b in ij.T]
    if len(set(slots)) != len(slots):
        return None
    return "grid", [int(v) for v in np.flatnonzero(ok)], (slots, (rows, cols)), 1


def _fit(kind, members, placement, prims, w, tol, axes, subtracted=False):
    """The pattern's placement by least squares and its reference member's ideal copy; None when the members do
    not turn into each other under its motions or the reference lies more than ``tol`` from its slot. Holes
    (subtracted round cylinders on parallel axes) are copied with the members' median radius over the axial span
    of all of them (as deep as the deepest seen)."""
    C = _centres(prims, members)
    ref = members[int(np.argmax([w[k] for k in members]))]
    if kind == "grid":
        slots, shape = placement
        rc = np.array([divmod(v, shape[1]) for v in slots], float)
        A = np.column_stack([np.ones(len(C)), rc])
        sol, *_ = np.linalg.lstsq(A, C, rcond=None)
        origin, p1, p2 = sol
        p1 = _snapped_direction(p1, axes) * np.linalg.norm(p1)
        p2 = _snapped_direction(p2, axes) * np.linalg.norm(p2)
        origin = np.mean(C - np.outer(rc[:, 0], p1) - np.outer(rc[:, 1], p2), axis=0)
        pat = Pattern("grid", tuple(members), tuple(slots), tuple(shape), origin, None, 0.0, 0.0, (p1, p2), ref,
                      prims[ref])
        motions = [np.eye(3)] * len(members)
    elif kind == "linear":
        slots = placement
        s = np.asarray(slots, float)
        A = np.column_stack([np.ones(len(C)), s])
        (origin, p), *_ = np.linalg.lstsq(A, C, rcond=None)
        p = _snapped_direction(p, axes) * float(np.linalg.norm(p))
        origin = np.mean(C - np.outer(s, p), axis=0)
        pat = Pattern("linear", tuple(members), tuple(slots), (int(s.max()) + 1,), origin, None, 0.0, 0.0, (p,),
                      ref, prims[ref])
        motions = [np.eye(3)] * len(members)
    else:
        slots, normal, step = placement
        pat = _fit_circle(members, slots, normal, step, C, prims, ref, tol, axes)
        if pat is None:
            return None
        motions = [_rotation(pat.axis, (sl - pat.slots[0]) * pat.step) for sl in pat.slots]
    if not _oriented(prims, list(members), motions):
        return None
    anchor = _anchor(members, prims) if kind != "circular" else None
    if anchor is not None:  # a member already coaxial with another feature keeps its place
        k = members[anchor]
        pat = replace(pat, origin=pat.origin + prims[k].translation - _slot_centre(pat, pat.slots[anchor]))
    ideal = _slot_centre(pat, pat.slots[pat.members.index(ref)])
    if np.linalg.norm(ideal - C[list(members).index(ref)]) > tol:
        return None
    base = replace(prims[ref], translation=ideal)
    if subtracted and _shape_key(prims[ref]) == "cylinder":
        r = float(np.median([prims[k].scale[0] for k in members]))
        translation, half = ideal, float(prims[ref].scale[2])
        if not np.allclose(C, [prims[k].translation for k in members]):  # centres projected (_centres): their span
            a = prims[ref].matrix[:, 2]
            t = np.array([(prims[k].translation - prims[ref].translation) @ a for k in members])
            sizes = np.array([float(prims[k].scale[2]) for k in members])
            lo, hi = float(np.min(t - sizes)), float(np.max(t + sizes))
            translation, half = ideal + a * 0.5 * (lo + hi), 0.5 * (hi - lo)
        base = replace(base, translation=translation, scale=np.array([r, r, half]))
    return replace(pat, base=base)


def _anchor(members, prims) -> int | None:
    """The position in ``members`` of the first member on the axis of a cylinder, cone or torus outside the
    pattern (exactly: snapping made them coaxial), else None."""
    others = [p for i, p in enumerate(prims) if i not in members and _shape_key(p) in ("cylinder", "cone", "torus")]
    for pos, k in enumerate(members):
        c, size = prims[k].translation, float(np.max(prims[k].scale))
        for o in others:
            a = o.matrix[:, 2]
            if abs(float(a @ prims[k].matrix[:, 2])) >= 1 - 1e-12 and \
                    np.linalg.norm(np.cross(c - o.translation, a)) <= 1e-9 * size:
                return pos
    return None


def _slot_centre(p: Pattern, slot: int) -> np.ndarray:
    if p.kind == "circular":
        e1 = p.pitch[0]
        R = _rotation(p.axis, slot * p.step)
        return p.origin + p.radius * (R @ e1)
    a = p.slot_index(slot)
    return p.origin + a[0] * p.pitch[0] + (a[1] * p.pitch[1] if p.kind == "grid" else 0.0)


def _fit_circle(members, slots, normal, step, C, prims, ref, tol, axes):
    """Centre, axis, radius and phase of a circular pattern whose slots count counter-clockwise about ``normal``
    at ``step`` radians (the axis and centre of a coaxial cylinder, cone or torus when one passes within ``tol``
    of the fitted centre; else an axis of the scan within 2 degrees)."""
    _, _, Vt = np.linalg.svd(C - C.mean(0))
    normal = Vt[2] * np.sign(float(Vt[2] @ normal))
    # least-squares circle in the plane
    centre0 = C.mean(0)
    e1 = np.cross(normal, [1.0, 0, 0] if abs(normal[0]) < 0.9 else [0, 1.0, 0])
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(normal, e1)
    xy = np.column_stack([(C - centre0) @ e1, (C - centre0) @ e2])
    A = np.column_stack([2 * xy, np.ones(len(xy))])
    sol, *_ = np.linalg.lstsq(A, (xy ** 2).sum(1), rcond=None)
    centre = centre0 + sol[0] * e1 + sol[1] * e2
    for p, a in axes:
        if p is not None and abs(float(a @ normal)) >= math.cos(math.radians(_AXIS_DEG)) \
                and np.linalg.norm(np.cross(centre - p, a)) <= tol:
            axis = a * np.sign(float(a @ normal))
            centre = p + float((centre - p) @ a) * a
            on_axis = True
            break
    else:
        axis, on_axis = _snapped_direction(normal, axes), False
    centre = centre + float((C - centre).mean(0) @ axis) * axis  # in the plane of the members' mean height
    n_full = int(round(2 * np.pi / step))
    whole = abs(n_full * step - 2 * np.pi) <= 2 * tol / max(float(np.linalg.norm(C[0] - centre)), 1e-12) * n_full
    if axis[int(np.argmax(np.abs(axis)))] < 0:  # the axis its largest component positive: slots run the other way
        axis = -axis
        span = n_full if whole else max(slots) + 1
        slots = [(span - s) % span if whole else span - 1 - s for s in slots]
    off = C - centre
    off -= np.outer(off @ axis, axis)
    radius = float(np.linalg.norm(off, axis=1).mean())
    u = np.cross(axis, [1.0, 0, 0] if abs(axis[0]) < 0.9 else [0, 1.0, 0])
    u /= np.linalg.norm(u)
    v = np.cross(axis, u)
    ang = np.arctan2(off @ v, off @ u)
    s = np.asarray(slots, float)
    if whole:
        step = 2 * np.pi / n_full
    else:  # an arc: its step by least squares of the angles (unwrapped about the first member's) on the slots
        rel = np.mod(ang - ang[0] - (s - s[0]) * step + np.pi, 2 * np.pi) - np.pi + (s - s[0]) * step
        ds = s - s[0]
        step = float(ds @ rel / (ds @ ds)) if ds @ ds > 0 else step
    phase = math.atan2(float(np.mean(np.sin(ang - s * step))), float(np.mean(np.cos(ang - s * step))))
    e = math.cos(phase) * u + math.sin(phase) * v  # slot 0's direction
    shape = (n_full,) if whole and 2 * len(members) >= n_full else (int(s.max()) + 1,)
    if shape[0] > MAX_SLOTS or step <= 0:
        return None
    return Pattern("circular", tuple(members), tuple(int(x) for x in slots), shape, centre, axis, float(step),
                   radius, (e,), ref, prims[ref], on_axis=on_axis)


def _same(a: Primitive, b: Primitive) -> bool:
    size = float(np.max(a.scale)) or 1.0
    return (np.allclose(a.translation, b.translation, atol=1e-7 * size, rtol=0)
            and np.allclose(a.scale, b.scale, rtol=1e-9, atol=0) and np.allclose(a.shape, b.shape, rtol=1e-9, atol=0)
            and np.allclose(_tensor(a), _tensor(b), atol=1e-9 * size ** 2, rtol=0))


def _unseen_slots(p: Pattern, points, tol: float) -> list:
    """The empty slots of ``p`` with (next to) no scan point more than ``tol`` inside their copy: where a
    subtracted feature stands unseen (had the material been there, the scanner would have seen its surface inside:
    most of the points in the copy's box). A few noisy points of a barely seen wall (at most 5 % of those in the
    box, at least 2) do not count."""
    P = np.asarray(points, float)
    out = []
    for slot in sorted(set(range(p.count)) - set(p.slots)):
        copy = p.member(slot)
        shrunk = replace(copy, scale=np.maximum(np.asarray(copy.scale, float) - tol, 1e-9 * float(np.max(copy.scale))))
        lo, hi = copy.aabb()
        near = P[np.all((P >= lo) & (P <= hi), axis=1)]
        inside = int(np.count_nonzero(shrunk.contains(near))) if len(near) else 0
        if inside <= max(2, int(0.05 * len(near))):
            out.append(slot)
    return out
