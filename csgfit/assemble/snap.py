"""Design intent: snap a fitted CSG tree to the exact relations and round dimensions a designer drew.

Fitted primitives carry the scan's noise (a 10 mm hole fits as 9.9974 mm). :func:`snap_tree` proposes, in turn:
(1) axes: boxes and free shapes whose frames agree within ``angle_deg`` share one frame (the scan's x, y, z when
that close); a cylinder axis within the angle of a frame axis, of the scan's axes or of an earlier cylinder's
becomes exactly that axis, one within the angle of perpendicular to them exactly so; (2) coaxial: parallel
cylinders whose axes lie within 3 sigma (and a quarter of the smaller radius) share one; (3) equal radii:
cylinder and sphere radii within sigma (and 2 %) of each other take their point-weighted mean; (3b) round
sections: a free shape whose section is round to 3 % becomes an exact circle; (4) grid:
diameters, box edges and cylinder lengths, and along the scan's x, y, z the lower face of a box or cylinder, a
cylinder's centre across its axis and a sphere's centre; (5) patterns: congruent sibling features on a line, a
grid or a circle (:mod:`csgfit.assemble.patterns`, within 3 sigma of their slots) each move onto their exact slot
as a copy of the pattern's best-supported member; :func:`snap_build` then writes every pattern whose members all
ended exact as one pattern node and completes its unseen slots.

Each is kept only when it costs less than the scan's noise: the scan points within ``max(3 sigma, spacing)`` of
the tree belong to the primitive whose surface they lie on (CSG combination of exact signed distances), and a
snap is refused when the RMS distance to the tree of any primitive's points would end more than
``cost_frac * sigma`` above its value before snapping. :func:`snap_build` also requires a valid solid whose
scan CD rose by at most :data:`CD_SLACK`.

``sigma`` is the scan's noise: the larger of the preprocessing estimate and the points' robust scatter about the
unsnapped tree (1.4826 x their median distance to it; what a clean scan shows of the fit), at least 1e-6 x the
diagonal. The "auto" grid is the largest step of the 1-5 series (..., 0.01, 0.05, 0.1, 0.5, 1, ...) not above
sigma / 2, in scan units: 0.05 mm for a mm scan with 0.1-0.2 mm noise, 0.01 mm with 0.02-0.1 mm. The series
leaves out 2 x 10^k so that each grid divides the coarser ones (a 0.2 grid has no 10.5). The per-kind logic
is :data:`_RULES`; kinds without a rule (cones, tori, ...) are left as they are.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, replace
from typing import Callable

import numpy as np

from ..csg.primitives import Primitive, quaternion_from_matrix

__all__ = ["SnapConfig", "Snap", "SnapResult", "CD_SLACK", "MAX_UNDO_TRIALS", "snap_tree", "snap_build", "design_grid"]

#: The snapped tree's scan CD may exceed the unsnapped one's by this fraction (about twice the sampling noise of
#: the CD's mesh-to-scan half, 20000 samples).
CD_SLACK = 0.01
#: Most snapped primitives whose undoing is tried one by one when the snapped tree fails its check; a larger tree
#: goes back to its unsnapped build at once.
MAX_UNDO_TRIALS = 8
_MIN_POINTS = 10  # a primitive with fewer points has no say in the cost
_XYZ = "xyz"


@dataclass(frozen=True)
class SnapConfig:
    """The pipeline's ``assemble.snap_angle_deg``, ``snap_grid`` ("auto" or scan units), ``snap_cost_frac``."""

    angle_deg: float = 2.0
    grid: float | str = "auto"
    cost_frac: float = 0.5


@dataclass(frozen=True)
class Snap:
    """One proposed change of a primitive (pre-order index): what, the rise of the worst primitive's RMS
    distance it caused (scan units; < 0: a better fit), kept or not, and why not ("cost", "not a solid", "cd")."""

    primitive: int
    kind: str
    what: str
    cost: float
    accepted: bool
    why: str = ""

    def to_dict(self) -> dict:
        return {"primitive": self.primitive, "type": self.kind, "what": self.what, "cost": self.cost,
                "accepted": self.accepted, "why": self.why}


@dataclass(frozen=True, eq=False)
class SnapResult:
    """The snapped tree and the tree it came from, every snap, the grid step, sigma, the cost bound, the angle."""

    tree: object
    original: object
    snaps: tuple
    grid: float
    sigma: float
    max_cost: float
    angle_deg: float
    patterns: tuple = ()

    @property
    def n_accepted(self) -> int:
        return sum(s.accepted for s in self.snaps)

    @property
    def snapped(self) -> list:
        """Pre-order indices of the primitives with kept snaps."""
        return sorted({s.primitive for s in self.snaps if s.accepted})

    def report(self) -> dict:
        """``metrics["design_intent"]``: grid, sigma, angle_deg, max_cost, accepted, rejected and every snap."""
        return {"grid": self.grid, "sigma": self.sigma, "angle_deg": self.angle_deg, "max_cost": self.max_cost,
                "accepted": self.n_accepted, "rejected": len(self.snaps) - self.n_accepted,
                "snaps": [s.to_dict() for s in self.snaps]}

    def undo(self, primitives, why: str) -> "SnapResult":
        """The kept snaps of ``primitives`` (pre-order indices) undone, refused for ``why``."""
        back = set(primitives)
        prims = [o if i in back else p for i, (o, p) in enumerate(zip(self.original.primitives(),
                                                                       self.tree.primitives()))]
        snaps = tuple(replace(s, accepted=False, why=why) if s.accepted and s.primitive in back else s
                      for s in self.snaps)
        return replace(self, tree=_with_primitives(self.tree, prims), snaps=snaps)


def snap_tree(tree, points, *, noise_sigma: float, spacing: float, config: SnapConfig = SnapConfig()) -> SnapResult:
    """Snap ``tree`` (a :class:`~csgfit.csg.tree.CSGTree`) to design intent, each change checked on ``points``.

    Shapes: points (N, 3) -> SnapResult
    """
    st = _State(tree, np.asarray(points, dtype=np.float64).reshape(-1, 3), noise_sigma, spacing)
    sigma = st.sigma
    st.grid = grid = _Grid.auto(0.5 * sigma) if config.grid == "auto" else _Grid.of(float(config.grid))
    st.budget = config.cost_frac * sigma
    tol = math.radians(config.angle_deg)
    dirs = _snap_frames(st, tol)
    _snap_axes(st, dirs, tol)
    _snap_coaxial(st, dirs, sigma)
    _snap_radii(st, sigma)
    _snap_round_sections(st)
    for k in range(len(st.prims)):
        for step in _rule(st.prims[k]).grid:
            out = step(st.prims[k], grid)
            if out is not None:
                st.propose(k, out[1], out[0])
    patterns = _snap_patterns(st, 3.0 * sigma)
    return SnapResult(_with_primitives(tree, st.prims), tree, tuple(st.snaps), grid.step, sigma, st.budget,
                      float(config.angle_deg), tuple(patterns))


def snap_build(build, points, *, noise_sigma: float, spacing: float, config: SnapConfig, mesh_resolution,
               cd_samples: int = 20000, seed: int = 0):
    """:func:`snap_tree` on an assembled :class:`~csgfit.assemble.BuildResult`: the snapped tree and mesh, its
    ``metrics["cd_scan"]``, ``metrics["snaps"]`` (kept) and ``metrics["design_intent"]``
    (:meth:`SnapResult.report` plus ``cd_before``). A fallback is left alone.

    The snapped tree must be a valid solid whose scan CD is at most :data:`CD_SLACK` above the unsnapped one's;
    otherwise the primitives through coincident vertices, then those whose undoing lowers the CD most, are undone
    (faces that end up exactly touching can leave a slit inside a union)."""
    from .build import chamfer_to_scan
    from ..csg.evaluate import is_solid, mesh_of

    t0 = time.perf_counter()
    if build.metrics.get("fallback"):
        return replace(build, metrics={**build.metrics, "snaps": 0, "patterns": [], "design_intent": None})
    P = np.asarray(points, dtype=np.float64)
    diag = float(np.linalg.norm(np.ptp(P, axis=0))) or 1.0
    cd0 = build.metrics["cd_scan"]
    limit = cd0 * (1 + CD_SLACK)

    def evaluate(r):
        """(mesh, scan CD / diagonal, None when not a solid); the build's own when nothing is kept."""
        if not r.n_accepted:
            return build.mesh, cd0
        m = mesh_of(r.tree, n_theta=int(mesh_resolution[0]), n_phi=int(mesh_resolution[1]))
        return m, (chamfer_to_scan(m, P, cd_samples, seed) / diag if is_solid(m) else None)

    res = snap_tree(build.tree, P, noise_sigma=noise_sigma, spacing=spacing, config=config)
    mesh, cd = evaluate(res)
    if cd is None:
        res = res.undo(_coincident(res.tree, mesh), "not a solid")
        mesh, cd = evaluate(res)
    if (cd is None or cd > limit) and len(res.snapped) > MAX_UNDO_TRIALS:
        # each trial is a whole evaluation of the tree (slow for a large one): a large tree whose snaps fail the
        # check goes back to the unsnapped build at once
        res = res.undo(list(res.snapped), "cd")
        mesh, cd = evaluate(res)
    if cd is None or cd > limit:
        trials = [k for _, k in sorted((c, k) for k in res.snapped
                                       for c in [evaluate(res.undo([k], "cd"))[1]] if c is not None)]
        for k in trials + [k for k in res.snapped if k not in trials]:  # the most helpful undo first, then all
            res = res.undo([k], "cd")
            mesh, cd = evaluate(res)
            if cd is not None and cd <= limit:
                break
    tree, mesh, cd, patterns = _grouped(res, mesh, cd, P, limit, evaluate)
    report = res.report()
    if tree is not res.tree:  # primitive indices of the grouped tree (its pattern members side by side)
        new = {id(p): i for i, p in enumerate(tree.primitives())}
        where = [new[id(p)] for p in res.tree.primitives()]
        report["snaps"] = [{**s, "primitive": where[s["primitive"]]} for s in report["snaps"]]
    metrics = {**build.metrics, "cd_scan": cd, "snaps": res.n_accepted, "patterns": patterns,
               "design_intent": {**report, "cd_before": cd0}}
    return replace(build, tree=tree, mesh=mesh, metrics=metrics,
                   timings={**build.timings, "snap": time.perf_counter() - t0})


def _grouped(res: SnapResult, mesh, cd, points, limit, evaluate):
    """(tree, mesh, cd, pattern dicts): the snapped tree with its exact patterns as pattern nodes and its own mesh,
    their unseen slots completed when the completed tree is a solid whose CD stays within ``limit`` (else
    without); the ungrouped tree should the grouped one not mesh to a solid."""
    from .patterns import group_patterns

    if not res.patterns:
        return res.tree, mesh, cd, []
    tree, written = group_patterns(res.tree, list(res.patterns), points, 3.0 * res.sigma)
    if not written:
        return res.tree, mesh, cd, []
    # the grouped tree's own mesh (the same solid, its booleans in another order): what re-meshing tree.json gives
    m, c = evaluate(replace(res, tree=tree))
    if any(p.completed for p in written) and (c is None or c > limit):
        tree, written = group_patterns(res.tree, list(res.patterns))
        m, c = evaluate(replace(res, tree=tree))
    if c is None:
        return res.tree, mesh, cd, []
    return tree, m, c, [p.to_dict() for p in written]


def design_grid(tree, grid: float):
    """``tree`` with every primitive's dimensions and positions on ``grid`` (the grid pass, no cost checks):
    ground truth drawn on a designer's grid."""
    g = _Grid.of(grid)

    def on_grid(prim):
        for step in _rule(prim).grid:
            prim = (step(prim, g) or (None, prim))[1]
        return prim

    return tree.map_primitives(on_grid)


# ---------------------------------------------------------------------------------------------
# the passes; ``dirs`` holds (unit direction, frame or None, frame column, label) for the cylinders


def _snap_frames(st: "_State", tol: float) -> list:
    """Boxes and free shapes into shared frames; returns their directions and the scan's axes."""
    frames: list = []  # [frame, [(k, signed permutation)], on the scan's axes]
    for k in st.order("frame"):
        R = st.prims[k].matrix
        f = next((f for f in frames if _signed_permutation(f[0], R, tol) is not None), None)
        if f is not None:
            f[1].append((k, _signed_permutation(f[0], R, tol)))
        else:
            Q = _signed_permutation(np.eye(3), R, tol)
            frames.append([np.eye(3), [(k, Q)], True] if Q is not None else [R, [(k, np.eye(3))], False])
    dirs = []
    for F, members, world in frames:
        if not world and len(members) > 1:  # the point-weighted mean frame
            U, _, Vt = np.linalg.svd(sum(st.weight[k] * st.prims[k].matrix @ Q.T for k, Q in members))
            F = U @ np.diag([1.0, 1.0, np.linalg.det(U @ Vt)]) @ Vt
        label = "the scan's axes" if world else f"the frame of primitives {_names(k for k, _ in members)}"
        for k, Q in members if world or len(members) > 1 else ():
            st.propose(k, replace(st.prims[k], rotation=quaternion_from_matrix(F @ Q)),
                       f"axes onto {label} ({_angle(st.prims[k].matrix, F @ Q):.4f} deg)")
        dirs += [(F[:, c], F, c, f"the scan's {_XYZ[c]}" if world else f"an axis of {label}") for c in range(3)]
    return dirs + [(np.eye(3)[:, c], np.eye(3), c, f"the scan's {_XYZ[c]}") for c in range(3)]


def _snap_axes(st: "_State", dirs: list, tol: float) -> None:
    """Cylinder axes parallel to a direction, or exactly perpendicular to one; other axes join ``dirs``."""
    for k in st.order("axis"):
        prim = st.prims[k]
        R = prim.matrix
        a = R[:, 2]
        dots = [abs(float(a @ d[0])) for d in dirs]
        j = int(np.argmax(dots))
        if dots[j] >= math.cos(tol):
            d, F, c, label = dirs[j]
            s = 1.0 if a @ d > 0 else -1.0
            if abs(prim.scale[0] - prim.scale[1]) <= 1e-12 * prim.scale[0]:  # circular: the frame's own axes
                new = np.stack([F[:, (c + 1) % 3], F[:, (c + 2) % 3], F[:, c]], 1) @ np.diag([s, 1.0, s])
            else:
                new = _turn(a, s * d) @ R
            if st.propose(k, replace(prim, rotation=quaternion_from_matrix(new)),
                          f"axis parallel to {label} ({math.degrees(math.acos(min(dots[j], 1.0))):.4f} deg)"):
                st.axis_of[k] = j
                continue
        else:
            j = next((i for i, x in enumerate(dots) if x <= math.sin(tol)), None)
            if j is not None:
                b = a - (a @ dirs[j][0]) * dirs[j][0]
                st.propose(k, replace(prim, rotation=quaternion_from_matrix(_turn(a, b / np.linalg.norm(b)) @ R)),
                           f"axis perpendicular to {dirs[j][3]} ({math.degrees(math.asin(dots[j])):.4f} deg)")
        dirs.append((st.prims[k].matrix[:, 2], st.prims[k].matrix, 2, f"primitive {k}'s axis"))  # its own frame
        st.axis_of[k] = len(dirs) - 1


def _snap_coaxial(st: "_State", dirs: list, sigma: float) -> None:
    """Cylinders on one direction whose axes lie within 3 sigma (a quarter of the smaller radius) share one."""
    for j in sorted(set(st.axis_of.values())):
        d = dirs[j][0]
        clusters: list = []
        for k in (k for k in st.order("axis") if st.axis_of.get(k) == j):
            c = st.prims[k].translation - (st.prims[k].translation @ d) * d
            near = min(3 * sigma, 0.25 * _radius(st.prims[k]))
            cl = next((cl for cl in clusters if np.linalg.norm(c - cl[0][1]) <= min(near, cl[0][2])), None)
            if cl is not None:
                cl.append((k, c, 0.0))
            else:
                clusters.append([(k, c, 0.25 * _radius(st.prims[k]))])
        for cl in (cl for cl in clusters if len(cl) > 1):
            w = np.array([st.weight[k] for k, _, _ in cl], float)
            mean = np.einsum("i,ij->j", w, np.array([c for _, c, _ in cl])) / w.sum()
            for k, c, _ in cl:
                st.propose(k, replace(st.prims[k], translation=mean + (st.prims[k].translation @ d) * d),
                           f"coaxial with primitives {_names(i for i, _, _ in cl if i != k)} "
                           f"(moved {st.grid.text(np.linalg.norm(mean - c))})")


def _snap_radii(st: "_State", sigma: float) -> None:
    """Radii within sigma (and 2 %) of the smallest of their run take the run's point-weighted mean."""
    runs: list = []
    for k in sorted((k for k in range(len(st.prims)) if _rule(st.prims[k]).radius),
                    key=lambda k: (_radius(st.prims[k]), k)):
        r = _radius(st.prims[k])
        if runs and r - _radius(st.prims[runs[-1][0]]) <= min(sigma, 0.02 * r):
            runs[-1].append(k)
        else:
            runs.append([k])
    for run in (r for r in runs if len(r) > 1):
        w = np.array([st.weight[k] for k in run], float)
        mean = float(w @ [_radius(st.prims[k]) for k in run] / w.sum())
        for k in run:
            st.propose(k, _with_radius(st.prims[k], mean), f"radius {st.grid.text(_radius(st.prims[k]))} -> "
                       f"{st.grid.text(mean)} (equal to primitives {_names(i for i in run if i != k)})")


#: A free shape's section whose radius varies by at most this fraction is offered as a circle.
_ROUND_RIPPLE = 0.03


def _snap_patterns(st: "_State", tol: float) -> list:
    """Members of the patterns among the current primitives onto their exact slots; returns the patterns."""
    from .patterns import find_patterns

    found = find_patterns(_with_primitives(st.tree, st.prims), tol, st.weight)
    for p in found:
        for k, slot in zip(p.members, p.slots):
            ideal = replace(p.member(slot), name=st.prims[k].name)
            moved = float(np.linalg.norm(ideal.translation - st.prims[k].translation))
            if moved <= 1e-9 * float(np.max(ideal.scale)) and np.allclose(ideal.matrix, st.prims[k].matrix,
                                                                           rtol=0, atol=1e-12):
                ideal = replace(ideal, translation=st.prims[k].translation, rotation=st.prims[k].rotation)
            st.propose(k, ideal, f"{p.kind} pattern slot {slot} of {p.count} (moved {st.grid.text(moved)})")
    return found


def _snap_round_sections(st: "_State") -> None:
    """A free shape whose section r1(θ) is round to 3 % (a dome fitted on a noisy scan keeps a 1-2 % ripple of
    some m) is offered with an exact circle of the section's mean radius (m = 4, n1 = n2 = n3 = 2, a = b = 1)."""
    from regpn import supershape as ss

    theta = np.linspace(-np.pi, np.pi, 720, endpoint=False)
    for k in range(len(st.prims)):
        prim = st.prims[k]
        if prim.kind != "supershape":
            continue
        sh = np.asarray(prim.shape, float)
        r = np.asarray(ss.superformula(theta, *sh[:4], sh[8], sh[9]), float)
        if not np.all(np.isfinite(r)) or r.max() - r.min() <= 1e-9 * r.max() or r.max() > (1 + _ROUND_RIPPLE) * r.min():
            continue
        shape = sh.copy()
        shape[[0, 1, 2, 3, 8, 9]] = [4.0, 2.0, 2.0, 2.0, 1.0, 1.0]
        scale = np.array(prim.scale, float)
        scale[:2] *= float(r.mean())
        st.propose(k, replace(prim, shape=shape, scale=scale),
                   f"section round (ripple {100 * (r.max() / r.min() - 1):.1f} % of m = {int(round(sh[0]))})")


class _State:
    """The primitives being snapped, the scan points each one owns, their RMS distances and the snaps so far."""

    def __init__(self, tree, points: np.ndarray, noise_sigma: float, spacing: float) -> None:
        self.tree, self.P, self.budget, self.grid = tree, points, 0.0, _Grid(1, 1)
        self.prims = list(tree.primitives())
        self.leaf = {n: i for i, n in enumerate(tree.leaves())}
        self.sdf = [_rule(p).sdf(p, points) for p in self.prims]
        self.parent = {c: n for n in tree.graph.nodes for c in tree.children(n)}
        self.values = self._combine(self.sdf)
        d, owner = self.values[0]
        d0 = np.abs(d[np.abs(d) <= max(3.0 * noise_sigma, spacing)])
        diag = float(np.linalg.norm(np.ptp(points, axis=0))) if len(points) else 1.0
        self.sigma = max(float(noise_sigma), 1.4826 * float(np.median(d0)) if len(d0) else 0.0, 1e-6 * diag, 1e-12)
        near = np.abs(d) <= max(3.0 * self.sigma, spacing)
        self.groups = [np.nonzero(near & (owner == k))[0] for k in range(len(self.prims))]
        self.counted = [k for k, g in enumerate(self.groups) if len(g) >= _MIN_POINTS]
        self.base = self.now = self._rms(d)
        self.weight = [max(len(g), 1) for g in self.groups]
        self.snaps: list = []
        self.axis_of: dict = {}

    def order(self, what: str) -> list:
        """Indices of the primitives whose rule has ``what``, most points first."""
        return sorted((k for k, p in enumerate(self.prims) if getattr(_rule(p), what)),
                      key=lambda k: (-self.weight[k], k))

    def propose(self, k: int, prim: Primitive, what: str) -> bool:
        """Keep ``prim`` for primitive ``k`` unless some primitive's points end more than the budget above
        their RMS before snapping; records the snap. True when kept or when nothing changes."""
        if prim == self.prims[k]:
            return True
        sdf = self.sdf[:k] + [_rule(prim).sdf(prim, self.P)] + self.sdf[k + 1:]
        # only the nodes above primitive k change, and each only at the points where it can: the others keep
        # their values
        values = dict(self.values)
        node = next(n for n, i in self.leaf.items() if i == k)
        values[node] = (sdf[k], values[node][1])
        at = None
        while node in self.parent:
            child, node = node, self.parent[node]
            if at is None:
                at = self._may_change(node, child, values[child][0], k)
            values[node] = self._node_value(node, values, at)
        rms = self._rms(values[0][0])
        ok = all(rms[i] - self.base[i] <= self.budget for i in self.counted)
        cost = max((rms[i] - self.now[i] for i in self.counted), default=0.0)
        self.snaps.append(Snap(k, prim.kind, what, float(cost), bool(ok), "" if ok else "cost"))
        if ok:
            self.prims[k], self.sdf, self.now, self.values = prim, sdf, rms, values
        return ok

    def _rms(self, d: np.ndarray) -> list:
        return [float(np.sqrt(np.mean(d[g] ** 2))) if len(g) else 0.0 for g in self.groups]

    def _combine(self, sdf: list) -> dict:
        """Every node's signed distance (negative inside) and, per point, the primitive it comes from:
        {node: (d (N,), owner (N,))}; the root is node 0."""
        values: dict = {}

        def visit(node: int) -> None:
            if self.tree.is_leaf(node):
                values[node] = (sdf[self.leaf[node]], np.full(len(self.P), self.leaf[node]))
                return
            for c in self.tree.children(node):
                visit(c)
            values[node] = self._node_value(node, values)

        visit(0)
        return values

    def _node_value(self, node: int, values: dict, at: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """An inner node's (signed distance, owner) from its children's in ``values``; with ``at`` (point indices)
        only there, the node's current values elsewhere."""
        t = self.tree
        parts = [values[c] for c in t.children(node)]
        if at is not None:
            parts = [(p[0][at], p[1][at]) for p in parts]
        d, own = np.stack([p[0] for p in parts]), np.stack([p[1] for p in parts])
        if t.op(node) == "difference":
            d[1:] = -d[1:]
        pick = np.argmin(d, 0) if t.op(node) == "union" else np.argmax(d, 0)
        cols = np.arange(d.shape[1])
        if at is None:
            return d[pick, cols], own[pick, cols]
        out_d, out_own = self.values[node][0].copy(), self.values[node][1].copy()
        out_d[at], out_own[at] = d[pick, cols], own[pick, cols]
        return out_d, out_own

    def _may_change(self, node: int, child: int, new: np.ndarray, k: int) -> np.ndarray:
        """The points where ``node``'s value can change when its leaf ``child`` (primitive ``k``) takes the signed
        distances ``new``: where the node's value came from ``k``, or where the new distance is at least as good
        as the node's (ties included, so that the owner an argmin / argmax picks is the same as a full
        recomputation's). Everywhere else the node, and so every node above it, keeps its value."""
        t = self.tree
        d, own = self.values[node]
        op = t.op(node)
        v = -new if op == "difference" and t.children(node)[0] != child else new
        better = v <= d if op == "union" else v >= d
        return np.flatnonzero((own == k) | better)


# ---------------------------------------------------------------------------------------------
# per-kind rules: signed distance (negative inside), the roles a kind plays, its grid steps


def _local(prim: Primitive, pts: np.ndarray) -> np.ndarray:
    return np.einsum("nj,jk->nk", pts - prim.translation, prim.matrix)


def _extent_sdf(q: np.ndarray) -> np.ndarray:
    """Signed distance from per-axis excesses ``|local| - half extent`` (boxes, cylinders)."""
    return np.linalg.norm(np.maximum(q, 0.0), axis=1) + np.minimum(q.max(1), 0.0)


def _cylinder_sdf(prim, pts):
    q = _local(prim, pts)
    return _extent_sdf(np.stack([np.hypot(q[:, 0], q[:, 1]) - _radius(prim), np.abs(q[:, 2]) - prim.scale[2]], 1))


def _radius(prim: Primitive) -> float:
    return float(np.mean(prim.scale)) if prim.kind == "sphere" else 0.5 * float(prim.scale[0] + prim.scale[1])


def _with_radius(prim: Primitive, r: float) -> Primitive:
    return replace(prim, scale=[r, r, r] if prim.kind == "sphere" else [r, r, prim.scale[2]])


def _edge(k: int, name: str = "edge") -> Callable:
    """The extent along local axis ``k`` onto the grid (named after the scan's axis it lies on, if any)."""
    def step(prim, g):
        e = 2.0 * prim.scale[k]
        if g.on(e):
            return None
        s = prim.scale.copy()
        s[k] = max(g.round(e), g.step) / 2.0
        j = _world_axis(prim.matrix[:, k])
        return (f"{name} {_XYZ[j] if j is not None else 'local ' + _XYZ[k]} {g.text(e)} -> {g.text(2 * s[k])}",
                replace(prim, scale=s))
    return step


def _lower_face(k: int) -> Callable:
    """The lower face along the scan's axis that local axis ``k`` lies on, onto the grid."""
    def step(prim, g):
        j = _world_axis(prim.matrix[:, k])
        lo = None if j is None else prim.translation[j] - prim.scale[k]
        if lo is None or g.on(lo):
            return None
        t = prim.translation.copy()
        t[j] = g.round(lo) + prim.scale[k]
        return f"face at {_XYZ[j]} {g.text(lo)} -> {g.text(g.round(lo))}", replace(prim, translation=t)
    return step


def _diameter(prim, g):
    d = 2.0 * _radius(prim)
    new = max(g.round(d), g.step)
    return None if g.on(d) else (f"diameter {g.text(d)} -> {g.text(new)}", _with_radius(prim, new / 2.0))


def _centre(prim, g):
    """A sphere's centre, a cylinder's across its axis (on one of the scan's), onto the grid."""
    axis = None if prim.kind == "sphere" else _world_axis(prim.matrix[:, 2])
    idx = [j for j in range(3) if j != axis]
    t = prim.translation.copy()
    if (axis is None and prim.kind != "sphere") or all(g.on(t[j]) for j in idx):
        return None
    t[idx] = [g.round(t[j]) for j in idx]
    old, new = (", ".join(g.text(v[j]) for j in idx) for v in (prim.translation, t))
    return f"centre {''.join(_XYZ[j] for j in idx)} ({old}) -> ({new})", replace(prim, translation=t)


@dataclass(frozen=True)
class _Rule:
    sdf: Callable
    frame: bool = False  # its local axes are a frame to share (boxes, free shapes: pose only, never the shape)
    axis: bool = False  # symmetric about its local z
    radius: bool = False
    grid: tuple = ()


_RULES: dict[str, _Rule] = {
    "box": _Rule(lambda p, x: _extent_sdf(np.abs(_local(p, x)) - p.scale), frame=True,
                 grid=tuple(f(k) for f in (_edge, _lower_face) for k in range(3))),
    "cylinder": _Rule(_cylinder_sdf, axis=True, radius=True,
                      grid=(_diameter, _edge(2, "length"), _lower_face(2), _centre)),
    "sphere": _Rule(lambda p, x: np.linalg.norm(_local(p, x), axis=1) - _radius(p), radius=True,
                    grid=(_diameter, _centre)),
    "rounded_box": _Rule(lambda p, x: -p.surface_distance_approx(x), frame=True),
    "supershape": _Rule(lambda p, x: -p.surface_distance_approx(x), frame=True),
}
_OTHER = _Rule(lambda p, x: -p.surface_distance_approx(x))  # kinds without a rule: in the cost, never snapped


def _rule(prim: Primitive) -> _Rule:
    return _RULES.get(prim.kind, _OTHER)


# ---------------------------------------------------------------------------------------------
# helpers


@dataclass(frozen=True)
class _Grid:
    """The step ``mant / den`` (integers, ``den`` a power of ten): grid values are the floats nearest the
    decimals (6.05, not 6.050000000000001)."""

    mant: int
    den: int

    @classmethod
    def auto(cls, sigma: float) -> "_Grid":
        k = math.floor(math.log10(sigma))
        return cls((5 if 5 * 10.0 ** k <= sigma else 1) * 10 ** max(k, 0), 10 ** max(-k, 0))

    @classmethod
    def of(cls, step: float) -> "_Grid":
        p = next((p for p in range(13) if abs(step * 10 ** p - round(step * 10 ** p)) <= 1e-9 * step * 10 ** p), 12)
        return cls(max(int(round(step * 10 ** p)), 1), 10 ** p)

    @property
    def step(self) -> float:
        return self.mant / self.den

    def round(self, v: float) -> float:
        return round(float(v) * self.den / self.mant) * self.mant / self.den

    def on(self, v: float) -> bool:
        return abs(self.round(v) - v) <= 1e-9 * self.step

    def text(self, v: float) -> str:
        """``v`` with two decimals more than the grid."""
        return f"{v:.{len(str(self.den)) + 1}f}"


def _signed_permutation(F: np.ndarray, R: np.ndarray, tol: float):
    """The signed permutation Q (det +1) with F Q closest to R when within ``tol`` radians of R, else None."""
    M = F.T @ R
    rows = np.argmax(np.abs(M), axis=0)
    if len(set(rows.tolist())) < 3:
        return None
    Q = np.zeros((3, 3))
    Q[rows, np.arange(3)] = np.sign(M[rows, np.arange(3)])
    return Q if np.linalg.det(Q) > 0 and _angle(F @ Q, R) <= math.degrees(tol) else None


def _angle(A: np.ndarray, B: np.ndarray) -> float:
    """Rotation angle between two frames, degrees."""
    return math.degrees(math.acos(float(np.clip((np.trace(A.T @ B) - 1.0) / 2.0, -1.0, 1.0))))


def _turn(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """The smallest rotation taking unit ``a`` to unit ``b``."""
    from scipy.spatial.transform import Rotation

    return Rotation.align_vectors(b[None], a[None])[0].as_matrix()


def _world_axis(v: np.ndarray):
    """j when ``v`` is the scan's axis j (either sign), else None."""
    j = int(np.argmax(np.abs(v)))
    return j if abs(v[j]) >= 1.0 - 1e-12 else None


def _names(ks) -> str:
    return ", ".join(str(k) for k in ks)


def _with_primitives(tree, prims: list):
    it = iter(prims)
    return tree.map_primitives(lambda _: next(it))


def _coincident(tree, mesh) -> list:
    """Primitives whose surface passes through vertices that coincide after merging (all when none does)."""
    v = np.round(np.asarray(mesh.vertices), 8)
    uniq, counts = np.unique(v, axis=0, return_counts=True)
    dup = uniq[counts > 1]
    scale = float(np.linalg.norm(np.ptp(v, axis=0))) if len(v) else 1.0
    hit = [k for k, p in enumerate(tree.primitives())
           if len(dup) and np.any(np.abs(_rule(p).sdf(p, dup)) < 1e-6 * scale)]
    return hit or list(range(tree.n_primitives))
