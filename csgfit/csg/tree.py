"""CSG trees of posed supershape primitives, stored in a ``networkx.DiGraph``.

Nodes are integers. A leaf node carries ``primitive`` (:class:`~csgfit.csg.primitives.Primitive`) and
``fit`` (:class:`FitStats` or None); an inner node carries ``op`` in :data:`OPS`. Edges point from a
parent to its children and carry ``order`` (0, 1, ...): for ``difference`` the first child is the
solid and the others are subtracted from it.

A ``union`` node may also carry ``pattern``: its children are copies of one feature placed by a linear,
grid or circular pattern (:mod:`csgfit.assemble.patterns`); the node is still the union of its children, the
pattern is what exporters write as a loop and tree.json as the node's ``pattern`` entry.

Trees are immutable values: the builders (:meth:`CSGTree.union`, ...) copy their operands into a new
graph. Node ids are assigned in pre-order (root = 0), so equal trees have equal graphs.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Iterator, Mapping, Sequence

import networkx as nx
import numpy as np

from ..exceptions import ParameterError
from .primitives import Primitive

__all__ = ["CSGTree", "FitStats", "OPS"]

#: Boolean operations of inner nodes.
OPS: tuple[str, ...] = ("union", "difference", "intersection")


@dataclass(frozen=True, eq=False)
class FitStats:
    """How well a leaf fits the scan: points assigned, RMS distance (world units), coverage in [0, 1].

    NaN marks an undefined value (written as null in tree.json); two NaNs compare equal.
    """

    points: int
    rmse: float
    coverage: float

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, FitStats):
            return NotImplemented
        return self.points == other.points and all(
            x == y or (math.isnan(x) and math.isnan(y))
            for x, y in ((self.rmse, other.rmse), (self.coverage, other.coverage)))

    def __hash__(self) -> int:
        return hash((self.points, repr(self.rmse), repr(self.coverage)))

    def to_dict(self) -> dict[str, Any]:
        return {"points": int(self.points), "rmse": float(self.rmse), "coverage": float(self.coverage)}

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> "FitStats":
        """Inverse of :meth:`to_dict`; null (non-finite when written) reads back as NaN."""
        def num(v):
            return math.nan if v is None else float(v)

        return cls(int(d["points"]), num(d["rmse"]), num(d["coverage"]))


class CSGTree:
    """A CSG expression over :class:`Primitive` leaves (see the module docstring for the graph layout)."""

    __slots__ = ("_graph",)

    def __init__(self, graph: nx.DiGraph) -> None:
        """Wrap a graph already in canonical form (use the builders, not this, in normal code)."""
        self._graph = graph

    # ------------------------------------------------------------------ builders
    @classmethod
    def leaf(cls, prim: Primitive, fit: FitStats | None = None) -> "CSGTree":
        """A one-primitive tree."""
        if not isinstance(prim, Primitive):
            raise ParameterError(f"CSGTree.leaf expects a Primitive, got {type(prim).__name__}")
        if fit is not None and not isinstance(fit, FitStats):
            raise ParameterError(f"CSGTree.leaf fit must be FitStats or None, got {type(fit).__name__}")
        g = nx.DiGraph()
        g.add_node(0, primitive=prim, fit=fit)
        return cls(g)

    @classmethod
    def union(cls, *trees: "CSGTree | Primitive") -> "CSGTree":
        """Union of one or more trees (or primitives); one operand is returned as is."""
        return cls._combine("union", trees)

    @classmethod
    def pattern_group(cls, members: Sequence["CSGTree | Primitive"], pattern: Mapping[str, Any]) -> "CSGTree":
        """The union of a pattern's ``members`` (in pattern order) carrying ``pattern`` (a JSON-able dict: kind,
        count, placement; see :mod:`csgfit.assemble.patterns`)."""
        trees = [t if isinstance(t, CSGTree) else cls.leaf(t) for t in members]
        if len(trees) < 2:
            raise ParameterError(f"a pattern needs at least two members, got {len(trees)}")
        if not isinstance(pattern, Mapping) or "kind" not in pattern:
            raise ParameterError("a pattern must be a mapping with a 'kind'")
        return cls._node("union", trees, dict(pattern))

    @classmethod
    def difference(cls, a: "CSGTree | Primitive", *b: "CSGTree | Primitive") -> "CSGTree":
        """``a`` minus every tree in ``b``; no ``b`` returns ``a``."""
        return cls._combine("difference", (a, *b))

    @classmethod
    def intersection(cls, *trees: "CSGTree | Primitive") -> "CSGTree":
        """Intersection of one or more trees (or primitives); one operand is returned as is."""
        return cls._combine("intersection", trees)

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> "CSGTree":
        """Inverse of :meth:`to_dict`: ``{"op", "children"}`` inner nodes, primitive dicts (+ "fit") as leaves."""
        if "op" in d:
            op = d["op"]
            if op not in OPS:
                raise ParameterError(f"unknown CSG operation {op!r}; expected one of {', '.join(OPS)}")
            children = [cls.from_dict(c) for c in d["children"]]
            if not children:
                raise ParameterError(f"CSG {op} node has no children")
            if d.get("pattern") is not None:
                if op != "union":
                    raise ParameterError(f"a pattern node must be a union, got {op!r}")
                return cls.pattern_group(children, d["pattern"])
            return cls._node(op, children)
        fit = d.get("fit")
        return cls.leaf(Primitive.from_dict(d), FitStats.from_dict(fit) if fit is not None else None)

    @classmethod
    def _combine(cls, op: str, operands: Sequence["CSGTree | Primitive"]) -> "CSGTree":
        trees = [t if isinstance(t, CSGTree) else cls.leaf(t) for t in operands]
        if not trees:
            raise ParameterError(f"CSGTree.{op} needs at least one operand")
        return trees[0] if len(trees) == 1 else cls._node(op, trees)

    @classmethod
    def _node(cls, op: str, children: Sequence["CSGTree"], pattern: Mapping[str, Any] | None = None) -> "CSGTree":
        g = nx.DiGraph()
        g.add_node(0, op=op, **({"pattern": pattern} if pattern is not None else {}))
        for order, child in enumerate(children):
            offset = g.number_of_nodes()
            g = nx.union(g, nx.relabel_nodes(child._graph, {n: n + offset for n in child._graph}))
            g.add_edge(0, offset, order=order)
        return cls(g)

    # ------------------------------------------------------------------ structure
    @property
    def graph(self) -> nx.DiGraph:
        """The underlying graph (treat as read-only)."""
        return self._graph

    @property
    def root(self) -> int:
        """Id of the root node (always 0)."""
        return 0

    def is_leaf(self, node: int) -> bool:
        return "primitive" in self._graph.nodes[node]

    def op(self, node: int) -> str | None:
        """The operation of an inner node; None for a leaf."""
        return self._graph.nodes[node].get("op")

    def pattern(self, node: int) -> dict[str, Any] | None:
        """The pattern a union node stands for (see :meth:`pattern_group`); None for every other node."""
        return self._graph.nodes[node].get("pattern")

    def patterns(self) -> list[tuple[int, dict[str, Any]]]:
        """(node, pattern) of every pattern node, in pre-order."""
        return [(n, self.pattern(n)) for n in self._preorder() if self.pattern(n) is not None]

    def children(self, node: int) -> list[int]:
        """Child ids of ``node`` in their ``order``."""
        g = self._graph
        return sorted(g.successors(node), key=lambda c: g.edges[node, c]["order"])

    def subtree(self, node: int) -> "CSGTree":
        """The tree rooted at ``node``."""
        if self.is_leaf(node):
            attrs = self._graph.nodes[node]
            return CSGTree.leaf(attrs["primitive"], attrs["fit"])
        return CSGTree._node(self.op(node), [self.subtree(c) for c in self.children(node)], self.pattern(node))

    def leaves(self) -> list[int]:
        """Leaf ids in pre-order (left to right)."""
        return [n for n in self._preorder() if self.is_leaf(n)]

    def primitives(self) -> list[Primitive]:
        """Primitives in pre-order."""
        return [self._graph.nodes[n]["primitive"] for n in self.leaves()]

    def fit_stats(self) -> list[FitStats | None]:
        """Fit statistics of the leaves, in the order of :meth:`primitives`."""
        return [self._graph.nodes[n]["fit"] for n in self.leaves()]

    @property
    def n_primitives(self) -> int:
        return sum(1 for n in self._graph if self.is_leaf(n))

    @property
    def depth(self) -> int:
        """Number of edges on the longest root-to-leaf path."""
        return max(nx.single_source_shortest_path_length(self._graph, 0).values())

    def with_fit(self, stats: Sequence[FitStats | None]) -> "CSGTree":
        """A copy whose leaves (pre-order) carry ``stats``."""
        leaves = self.leaves()
        if len(stats) != len(leaves):
            raise ParameterError(f"with_fit got {len(stats)} FitStats for {len(leaves)} leaves")
        g = self._graph.copy()
        for n, s in zip(leaves, stats):
            g.nodes[n]["fit"] = s
        return CSGTree(g)

    def map_primitives(self, fn) -> "CSGTree":
        """A copy with every primitive replaced by ``fn(primitive)``; structure and fit kept."""
        g = self._graph.copy()
        for n in self.leaves():
            g.nodes[n]["primitive"] = fn(g.nodes[n]["primitive"])
        return CSGTree(g)

    def transformed(self, rotation: Any = None, translation: Sequence[float] = (0.0, 0.0, 0.0)) -> "CSGTree":
        """The whole tree after the rigid motion ``p -> Rg p + tg`` (Rg: quaternion or 3x3 matrix)."""
        return self.map_primitives(lambda p: p.transformed(rotation, translation))

    def _preorder(self, node: int = 0) -> Iterator[int]:
        yield node
        for c in self.children(node):
            yield from self._preorder(c)

    # ------------------------------------------------------------------ geometry
    def inside_outside(self, points) -> np.ndarray:
        """Min/max combination of the leaves' F (> 0 inside): union max, intersection min, a - b min(a, -b).

        Its sign is the exact CSG inside test; its value is not a distance.

        Shapes: points (..., 3) -> (...).
        """
        return self._eval(0, np.asarray(points, dtype=np.float64), "inside_outside")

    def contains(self, points) -> np.ndarray:
        """Exact CSG inside test from the primitives' inside tests (vectorised over points).

        Shapes: points (..., 3) -> (...) bool.
        """
        return self._eval(0, np.asarray(points, dtype=np.float64), "contains")

    def _eval(self, node: int, points: np.ndarray, how: str) -> np.ndarray:
        attrs = self._graph.nodes[node]
        if "primitive" in attrs:
            return getattr(attrs["primitive"], how)(points)
        vals = [self._eval(c, points, how) for c in self.children(node)]
        boolean = how == "contains"
        op = attrs["op"]
        if op == "union":
            return np.logical_or.reduce(vals) if boolean else np.maximum.reduce(vals)
        if op == "intersection":
            return np.logical_and.reduce(vals) if boolean else np.minimum.reduce(vals)
        rest = vals[1:]
        if boolean:
            return vals[0] & ~np.logical_or.reduce(rest)
        return np.minimum(vals[0], -np.maximum.reduce(rest))

    def evaluate(self, n_theta: int = 128, n_phi: int = 64):
        """The solid as a ``manifold3d.Manifold`` (see :func:`csgfit.csg.evaluate.evaluate`)."""
        from .evaluate import evaluate

        return evaluate(self, n_theta=n_theta, n_phi=n_phi)

    def to_trimesh(self, n_theta: int = 128, n_phi: int = 64):
        """The solid as a ``trimesh.Trimesh`` (see :func:`csgfit.csg.evaluate.mesh_of`)."""
        from .evaluate import mesh_of

        return mesh_of(self, n_theta=n_theta, n_phi=n_phi)

    def aabb(self) -> np.ndarray:
        """Union of the leaves' boxes (an over-estimate for differences and intersections).

        Shapes: -> (2, 3) [min, max].
        """
        boxes = np.stack([p.aabb() for p in self.primitives()])
        return np.stack([boxes[:, 0].min(0), boxes[:, 1].max(0)])

    # ------------------------------------------------------------------ serialisation
    def to_dict(self, node: int = 0) -> dict[str, Any]:
        """Nested dict: inner ``{"op", "children": [...]}``, leaf = primitive dict (+ ``"fit"``)."""
        attrs = self._graph.nodes[node]
        if "primitive" in attrs:
            d = attrs["primitive"].to_dict()
            if attrs["fit"] is not None:
                d["fit"] = attrs["fit"].to_dict()
            return d
        out = {"op": attrs["op"], "children": [self.to_dict(c) for c in self.children(node)]}
        if attrs.get("pattern") is not None:
            out["pattern"] = attrs["pattern"]
        return out

    def expression(self, node: int = 0) -> str:
        """Compact text form, e.g. ``difference(box, union(cylinder, cylinder))``."""
        attrs = self._graph.nodes[node]
        if "primitive" in attrs:
            p = attrs["primitive"]
            return f"{p.kind}:{p.name}" if p.name else p.kind
        return f"{attrs['op']}({', '.join(self.expression(c) for c in self.children(node))})"

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, CSGTree):
            return NotImplemented
        return self._same(other, 0, 0)

    def _same(self, other: "CSGTree", a: int, b: int) -> bool:
        x, y = self._graph.nodes[a], other._graph.nodes[b]
        if ("primitive" in x) != ("primitive" in y):
            return False
        if "primitive" in x:
            return x["primitive"] == y["primitive"] and x["fit"] == y["fit"]
        ca, cb = self.children(a), other.children(b)
        return x["op"] == y["op"] and x.get("pattern") == y.get("pattern") and len(ca) == len(cb) and all(self._same(other, i, j) for i, j in zip(ca, cb))

    __hash__ = None  # mutable-looking container semantics; compare with ==

    def __len__(self) -> int:
        return self._graph.number_of_nodes()

    def __repr__(self) -> str:
        return f"CSGTree({self.expression()})"
