"""Evaluate a :class:`~csgfit.csg.tree.CSGTree` into a solid with manifold3d.

Leaves are meshed by :meth:`Primitive.to_manifold` (regpn's single mesh -> manifold conversion),
inner nodes combined with ``manifold3d.Manifold.batch_boolean``. The result is always a valid
manifold; it may be empty (e.g. a difference that removes everything), which :func:`mesh_of`
turns into an empty ``trimesh.Trimesh`` or, with ``allow_empty=False``, an error.

Booleans leave slivers: edges far shorter than a float32 step where surfaces cross at grazing
angles or meet along coplanar faces. Written to a float32 format (STL, PLY, GLB) and read back by
a loader that merges vertices by position, such a mesh stops being watertight. :func:`clean_solid`
(on by default) therefore welds the vertices that a float32 file would merge anyway (and those
closer than 1e-7 of the diagonal), keeping the weld only if manifold3d still accepts the mesh.
It does not simplify by default: manifold3d's simplification leaves long sliver triangles on flat
faces, on which open3d's float32 point-to-mesh distance (the metric ``cd``) errs by up to 5e-4 of
the diagonal (1.4e-5 on average on a pipe tee, measured); the welded grid mesh errs by < 1e-5.
Exact boxes and cylinders are meshed with a few large triangles (:meth:`Primitive.solid_mesh`), whose
booleans leave the same slivers (a flange's caps: 2.9e-4 of the diagonal); cleaning therefore also
splits every edge longer than :data:`_MAX_EDGE_FRACTION` of the diagonal (manifold3d
``refine_to_length``; a flange: 3.6k -> 66k triangles, the error 8e-6 of the diagonal).
"""
from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from ..exceptions import CsgfitError

if TYPE_CHECKING:  # the tree calls this module (CSGTree.evaluate); evaluating needs only its interface
    from .tree import CSGTree

__all__ = ["evaluate", "mesh_of", "manifold_to_trimesh", "clean_solid", "is_solid", "CLEAN_TOLERANCE"]

#: Default manifold3d simplification tolerance (fraction of the diagonal) of cleaning: none.
CLEAN_TOLERANCE = 0.0
#: Vertices closer than this fraction of the diagonal are welded.
_WELD_FRACTION = 1e-7
#: Cleaning splits the edges longer than this fraction of the diagonal.
_MAX_EDGE_FRACTION = 0.02


def evaluate(tree: "CSGTree", *, n_theta: int = 128, n_phi: int = 64, clean: bool = True):
    """The tree's solid as a ``manifold3d.Manifold``.

    Parameters
    ----------
    tree : CSGTree
    n_theta, n_phi : int
        Mesh grid of every primitive (box-like kinds round up to corner-aligned counts).
    clean : bool
        Apply :func:`clean_solid` to the result (default).

    Returns
    -------
    manifold3d.Manifold
        Status ``NoError``; possibly empty (``is_empty()``).

    Raises
    ------
    CsgfitError
        If manifold3d reports an error status (a bug, never expected for valid primitives).
    """
    import manifold3d

    result = _evaluate_node(tree, tree.root, n_theta, n_phi, manifold3d)
    if clean and result.status() == manifold3d.Error.NoError:
        result = clean_solid(result)
    status = result.status()
    if status != manifold3d.Error.NoError:
        raise CsgfitError(f"CSG evaluation of {tree.expression()} failed in manifold3d: {status.name}")
    return result


def mesh_of(tree: "CSGTree", *, n_theta: int = 128, n_phi: int = 64, allow_empty: bool = True,
            clean: bool = True):
    """The tree's solid as a ``trimesh.Trimesh`` (float64 vertices from manifold3d, no processing).

    Raises
    ------
    CsgfitError
        If the solid is empty and ``allow_empty`` is False.
    """
    solid = evaluate(tree, n_theta=n_theta, n_phi=n_phi, clean=clean)
    if solid.is_empty() and not allow_empty:
        raise CsgfitError(f"CSG tree {tree.expression()} evaluates to an empty solid")
    return manifold_to_trimesh(solid)


def manifold_to_trimesh(solid):
    """Convert a ``manifold3d.Manifold`` to a ``trimesh.Trimesh`` (empty solid -> empty mesh).

    Shapes: -> vertices (V, 3) float64, faces (F, 3) int64.
    """
    import trimesh

    from ..geometry import memo_on_mesh

    mesh = solid.to_mesh64()
    verts = np.asarray(mesh.vert_properties, dtype=np.float64)[:, :3].reshape(-1, 3)
    faces = np.asarray(mesh.tri_verts, dtype=np.int64).reshape(-1, 3)
    out = trimesh.Trimesh(vertices=verts, faces=faces, process=False)
    if len(faces) and solid.volume() > 0:
        # manifold3d's output is a closed, consistently wound 2-manifold; when merging coincident vertices (as
        # readers do) merges none, it is what is_solid accepts: tell is_solid so (it need not test it again)
        merged = out.copy()
        merged.merge_vertices()
        if len(merged.vertices) == len(out.vertices):
            memo_on_mesh(out, ("is_solid",), lambda: True)
    return out


def is_solid(mesh) -> bool:
    """A non-empty closed, consistently wound 2-manifold with positive volume, also after merging coincident
    vertices (as every mesh reader and evaluator does), that manifold3d accepts. The one test of "valid solid"."""
    from ..geometry import memo_on_mesh

    if mesh is None or len(mesh.faces) == 0:
        return False
    return bool(memo_on_mesh(mesh, ("is_solid",), lambda: _is_solid(mesh)))  # a fit asks twice of its final mesh


def _is_solid(mesh) -> bool:
    from regpn.supershape import to_manifold

    merged = mesh.copy()
    merged.merge_vertices()
    if not (merged.is_watertight and merged.is_winding_consistent and merged.volume > 0):
        return False
    try:
        to_manifold(merged.vertices, merged.faces, double=True)
    except ValueError:
        return False
    return True


def clean_solid(solid, tolerance: float = CLEAN_TOLERANCE):
    """Split edges longer than 2 % of the diagonal, weld vertices equal in float32 or closer than 1e-7 x
    diagonal and drop the faces this collapses; the weld is kept only if manifold3d accepts the result.

    ``tolerance > 0`` first simplifies (manifold3d) within ``tolerance`` x diagonal: far fewer
    triangles, but long slivers on flat faces. An empty solid is returned as is.
    """
    from regpn.supershape import to_manifold

    if solid.is_empty():
        return solid
    box = np.asarray(solid.bounding_box(), dtype=np.float64)
    diag = float(np.linalg.norm(box[3:] - box[:3]))
    simple = solid.as_original().simplify(tolerance * diag) if tolerance > 0 else solid
    simple = simple.refine_to_length(_MAX_EDGE_FRACTION * diag)
    mesh = simple.to_mesh64()
    verts = np.asarray(mesh.vert_properties, dtype=np.float64)[:, :3]
    faces = np.asarray(mesh.tri_verts, dtype=np.int64).reshape(-1, 3)
    welded = _weld(verts, faces, _WELD_FRACTION * diag)
    if welded is None:
        return simple
    try:
        return to_manifold(*welded)
    except ValueError:  # the weld pinched the surface somewhere: keep the unwelded solid
        return simple


def _weld(verts: np.ndarray, faces: np.ndarray, radius: float):
    """Merge float32-equal vertices and clusters within ``radius``; None if nothing merges."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components
    from scipy.spatial import cKDTree

    v32 = verts.astype(np.float32).astype(np.float64)
    pairs = cKDTree(v32).query_pairs(radius, output_type="ndarray")
    if len(pairs) == 0:
        return None
    n = len(v32)
    graph = coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(n, n))
    _, label = connected_components(graph, directed=False)
    # representative of each cluster: its lowest vertex index (deterministic)
    rep = np.full(label.max() + 1, n, dtype=np.int64)
    np.minimum.at(rep, label, np.arange(n))
    keep_vert = np.zeros(n, bool)
    keep_vert[rep] = True
    new_index = np.cumsum(keep_vert) - 1
    f = new_index[rep[label]][faces]
    f = f[(f[:, 0] != f[:, 1]) & (f[:, 1] != f[:, 2]) & (f[:, 0] != f[:, 2])]
    return v32[keep_vert], f


def _evaluate_node(tree: "CSGTree", node: int, n_theta: int, n_phi: int, manifold3d):
    if tree.is_leaf(node):
        prim = tree.graph.nodes[node]["primitive"]
        return prim.to_manifold(n_theta, n_phi)
    parts = [_evaluate_node(tree, c, n_theta, n_phi, manifold3d) for c in tree.children(node)]
    op = tree.op(node)
    if op == "union":
        return _batch(parts, manifold3d.OpType.Add, manifold3d)
    if op == "intersection":
        return _batch(parts, manifold3d.OpType.Intersect, manifold3d)
    if len(parts) == 1:
        return parts[0]
    return parts[0] - _batch(parts[1:], manifold3d.OpType.Add, manifold3d)


def _batch(parts, op_type, manifold3d):
    return parts[0] if len(parts) == 1 else manifold3d.Manifold.batch_boolean(parts, op_type)
