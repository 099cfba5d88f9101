"""STEP export: the CSG tree as one exact B-rep solid, built and combined in OpenCASCADE.

Boxes, cylinders and spheres (:func:`csgfit.csg.primitives.exact_kind`) become OpenCASCADE's analytic
primitives (``BRepPrimAPI_MakeBox`` / ``MakeCylinder`` / ``MakeSphere``) in the primitive's local
frame, moved into the world by its pose ``p = R (s * local) + t``:

* box: the cube [-1, 1]^3 scaled per axis, so the full edge lengths are ``2 * scale``;
* cylinder: radius ``scale[0]``, height ``2 * scale[2]`` along local z; unequal ``scale[0]`` and
  ``scale[1]`` give an elliptic cylinder (an extruded ``gp_Elips``, still analytic);
* sphere: radius ``scale[0]``; unequal scales give an ellipsoid, the sphere put through the affine map
  with ``BRepBuilderAPI_GTransform`` (an exact rational B-spline surface);
* cone: ``BRepPrimAPI_MakeCone`` with radii ``scale[0]`` and ``taper * scale[0]``, height ``2 * scale[2]``;
* torus: ``BRepPrimAPI_MakeTorus`` with radii ``scale[0]`` and ``tube * scale[0]`` (cones and tori with
  unequal scales go through the affine map like ellipsoids).

Every other supershape (rounded boxes, free shapes) is ``freeform="bspline"`` (default): one bicubic
B-spline surface interpolating the supershape on its (θ, φ) grid, periodic in θ and closed at the two
poles (faceted should OpenCASCADE find that surface invalid), or ``freeform="faceted"``: the
primitive's triangle mesh as a solid of planar faces. On the rounded box (n = 8) at 128 x 64 the
B-spline solid's volume is within 1.5e-6 of the supershape's exact volume, the faceted one (the mesh)
1.6e-3 short; with a hole through it the B-spline STEP file is 1 MB, the faceted one 23 MB and many times
slower to build.

The tree's booleans are ``BRepAlgoAPI_Fuse`` / ``Cut`` / ``Common``; faces split by them are merged
again (``ShapeUpgrade_UnifySameDomain``); an invalid result is mended with ``ShapeFix_Shape``, and a result that
disagrees with the mesh is built again with the primitives clipped to the mesh's box, then with fuzzy booleans
(1e-5 of the mesh's size: faces that snapping made coplanar, touching tori). Should all of that fail (seen on two
intersecting tori and on deep trees of exactly coplanar faces), the solid of the tree's own manifold mesh (at most
64 x 32) is written as planar faces, with an :class:`~csgfit.exceptions.ExportWarning` saying so.
:func:`export_step` reads the file back before it replaces the destination and compares it with what was built,
so a file that does not read back as that solid becomes an error, not a file. Lengths are written as they are in the tree (the
scan's units), labelled millimetres, STEP's default unit.

OpenCASCADE comes from the ``cad`` extra (``pip install csgfit[cad]``, the ``cadquery-ocp-novtk``
wheel) and is imported only when a function here is called.
"""
from __future__ import annotations

import contextlib
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .._atomic import atomic_save, check_output_path
from ..csg.tree import CSGTree
from ..exceptions import CsgfitError, OutputError, ParameterError
from ..csg.primitives import Primitive, exact_kind

__all__ = ["export_step", "tree_solid", "primitive_solid", "read_step", "shape_mesh", "solid_check", "SolidCheck",
           "FREEFORM_METHODS", "STEP_EXTENSIONS"]

#: File extensions export_step writes.
STEP_EXTENSIONS: tuple[str, ...] = (".step", ".stp")
#: How free-form supershapes become B-rep solids.
FREEFORM_METHODS: tuple[str, ...] = ("bspline", "faceted")
#: Strip faces narrower than this fraction of the diagonal are removed from a boolean's result.
_SMALL_FACE = 1e-6
#: verify: the volume read back against the built one; against the mesh, relative and as a share of the primitives.
_READ_BACK, _MESH_RELATIVE, _MESH_OF_PRIMITIVES = 1e-5, 0.02, 1e-3
#: The clip box of a second build reaches past the mesh's by this share of the largest primitive half-size.
_CLIP_MARGIN = 0.02
#: Finest grid of the mesh whose faceted solid stands in when the exact booleans fail.
_FACETED_GRID = (64, 32)
#: The last rebuild's fuzzy boolean value, as a share of the mesh's size.
_FUZZY = 1e-5
_FUZZY_NOW = [0.0]
#: Relative accuracy asked of OpenCASCADE's volume integration (:func:`solid_check`).
_VOLUME_EPS = 1e-8
_INSTALL_HINT = "pip install 'csgfit[cad]' (the cadquery-ocp-novtk wheel)"


def export_step(tree: "CSGTree | Primitive", path: str | os.PathLike, *, freeform: str = "bspline",
                n_theta: int = 128, n_phi: int = 64, verify: bool = True) -> Path:
    """Write the tree's solid as a STEP file (AP214, exact B-rep); returns the path.

    Parameters
    ----------
    tree : CSGTree or Primitive
    path : str or PathLike
        Destination, ending in one of :data:`STEP_EXTENSIONS`; written atomically.
    freeform : {"bspline", "faceted"}
        How free-form supershapes are represented (module docstring).
    n_theta, n_phi : int
        The (θ, φ) grid of free-form supershapes (box-like counts as in :meth:`Primitive.mesh_resolution`)
        and of the mesh that ``verify`` compares with.
    verify : bool
        Require the solid's volume to be within 2 % of the tree's manifold mesh (plus 0.1 % of the
        primitives' volumes, which bounds the mesh's own error), and read the written file back before it
        replaces ``path``: the same number of valid closed solids and the same volume. OpenCASCADE's
        booleans can fail silently on nearly coincident faces; a solid that disagrees with the mesh is
        built once more with every primitive first clipped to the mesh's bounding box (with a margin, so
        the result is the same), which drops the far faces where that happens, then with fuzzy booleans;
        should it still disagree, the mesh's faceted solid is written with an ExportWarning.

    Returns
    -------
    Path

    Raises
    ------
    OutputError
        The ``cad`` extra is missing, OpenCASCADE could not build a valid solid, the solid is empty, the
        solid or the file read back fails ``verify``, the extension is not a STEP one, or the destination
        is not writable.
    ParameterError
        ``tree`` is not a CSGTree or Primitive, or ``freeform`` is unknown.
    """
    tree = _as_tree(tree)
    check_output_path(path)  # before the build, which takes seconds
    if Path(path).suffix.lower() not in STEP_EXTENSIONS:
        raise OutputError(f"unsupported STEP extension {Path(path).suffix or '(none)'!r} for {os.fspath(path)!r}; "
                          f"expected one of {', '.join(STEP_EXTENSIONS)}")
    if verify:
        shape, built = _verified_solid(tree, freeform, n_theta, n_phi)
    else:
        shape = tree_solid(tree, freeform=freeform, n_theta=n_theta, n_phi=n_phi)
    from OCP.IFSelect import IFSelect_ReturnStatus
    from OCP.STEPControl import STEPControl_StepModelType, STEPControl_Writer

    def write(tmp: str) -> None:
        done = IFSelect_ReturnStatus.IFSelect_RetDone
        with _quiet():
            writer = STEPControl_Writer()
            if writer.Transfer(shape, STEPControl_StepModelType.STEPControl_AsIs) != done:
                raise OutputError(f"writing {os.fspath(path)!r} failed: OpenCASCADE could not translate the solid")
            if writer.Write(tmp) != done:
                raise OutputError(f"writing {os.fspath(path)!r} failed: OpenCASCADE's STEP writer reported failure")
        if verify:
            _check_read_back(tree, solid_check(read_step(tmp)), built)

    return atomic_save(path, write)


def tree_solid(tree: "CSGTree | Primitive", *, freeform: str = "bspline", n_theta: int = 128, n_phi: int = 64,
               clip: np.ndarray | None = None):
    """The tree's solid as an OpenCASCADE shape: a valid ``TopoDS_Solid``, or a compound of the valid
    solids when the tree falls apart into disjoint pieces.

    After the booleans, faces split on one surface are merged (``ShapeUpgrade_UnifySameDomain``) and
    zero-width strip faces that grazing booleans leave are removed (``ShapeFix_FixSmallFace`` at 1e-6 of
    the diagonal; such a face passes the check in memory but no longer once written and read back).
    ``clip`` (2, 3) [min, max]: every primitive is first intersected with this box, which must hold the
    whole solid.

    Raises
    ------
    OutputError
        Missing ``cad`` extra, a failed boolean, an invalid or empty result.
    ParameterError
        Bad ``tree`` or ``freeform``.
    """
    tree = _as_tree(tree)
    if freeform not in FREEFORM_METHODS:
        raise ParameterError(f"freeform must be one of {', '.join(FREEFORM_METHODS)}, got {freeform!r}")
    _require_occ()
    from OCP.BRepCheck import BRepCheck_Analyzer
    from OCP.ShapeFix import ShapeFix_FixSmallFace
    from OCP.ShapeUpgrade import ShapeUpgrade_UnifySameDomain

    clip_solid = None if clip is None else _box_between(*np.asarray(clip, dtype=np.float64))
    shape = _node_shape(tree, tree.root, freeform, n_theta, n_phi, clip_solid)
    if not _solids(shape):
        raise OutputError(f"cannot export {_clipped(tree)} to STEP: the solid is empty")
    unify = ShapeUpgrade_UnifySameDomain(shape, True, True, True)
    unify.Build()
    if BRepCheck_Analyzer(unify.Shape()).IsValid():  # merging faces is cosmetic: keep the unmerged result if it fails
        shape = unify.Shape()
    small = ShapeFix_FixSmallFace()
    small.Init(shape)
    small.SetPrecision(_SMALL_FACE * _diagonal(shape))
    small.Perform()
    if BRepCheck_Analyzer(small.FixShape()).IsValid():
        shape = small.FixShape()
    solids = _solids(shape)
    if not solids:
        raise OutputError(f"cannot export {_clipped(tree)} to STEP: the solid is empty")
    if not all(BRepCheck_Analyzer(s).IsValid() for s in solids):  # ShapeFix_Shape mends tolerances and wires
        from OCP.ShapeFix import ShapeFix_Shape

        fix = ShapeFix_Shape(shape)
        fix.Perform()
        solids = _solids(fix.Shape())
        if not solids or not all(BRepCheck_Analyzer(s).IsValid() for s in solids):
            raise OutputError(f"OpenCASCADE built an invalid solid for {_clipped(tree)}")
    return solids[0] if len(solids) == 1 else _compound(solids)


def primitive_solid(prim: Primitive, *, freeform: str = "bspline", n_theta: int = 128, n_phi: int = 64):
    """One primitive as a ``TopoDS_Solid`` in world coordinates: analytic where :func:`exact_kind` says so,
    else ``freeform`` (a B-spline surface that OpenCASCADE finds invalid falls back to the faceted solid)."""
    _require_occ()
    kind = exact_kind(prim)
    if kind == "sphere" and np.ptp(prim.scale) > 0:
        from OCP.BRepPrimAPI import BRepPrimAPI_MakeSphere

        return _placed(BRepPrimAPI_MakeSphere(1.0).Solid(), prim, affine=True)  # ellipsoid
    if kind in ("cone", "torus"):
        uniform = prim.scale[0] == prim.scale[1] and (kind == "cone" or np.ptp(prim.scale) == 0)
        scale = prim.scale if uniform else np.ones(3)
        return _placed(_ANALYTIC[kind](scale, float(prim.shape[0])), prim, affine=not uniform)
    if kind is not None:
        return _placed(_ANALYTIC[kind](prim.scale), prim)
    if freeform == "bspline":
        try:
            return _bspline_solid(prim, *prim.mesh_resolution(n_theta, n_phi))
        except OutputError:  # an interpolant that folds over itself (a wild free shape): its mesh is still a solid
            pass
    return _faceted_solid(*prim.to_mesh(n_theta, n_phi))


def read_step(path: str | os.PathLike):
    """The shape of a STEP file (all roots transferred, one shape)."""
    _require_occ()
    from OCP.IFSelect import IFSelect_ReturnStatus
    from OCP.STEPControl import STEPControl_Reader

    with _quiet():
        reader = STEPControl_Reader()
        if reader.ReadFile(os.fspath(path)) != IFSelect_ReturnStatus.IFSelect_RetDone:
            raise CsgfitError(f"OpenCASCADE could not read STEP file {os.fspath(path)!r}")
        reader.TransferRoots()
        return reader.OneShape()


def shape_mesh(shape, deflection_frac: float = 1e-3, angle: float = 0.1):
    """A triangle mesh of an OpenCASCADE shape (e.g. :func:`read_step`'s): ``BRepMesh_IncrementalMesh`` with a
    linear deflection of ``deflection_frac`` x the shape's diagonal and an angular one of ``angle`` radians; each
    face's triangles in the face's orientation, the shared edge vertices merged (a closed solid gives a watertight
    mesh). Returns a ``trimesh.Trimesh`` in the shape's units."""
    _require_occ()
    import trimesh
    from OCP.BRep import BRep_Tool
    from OCP.BRepMesh import BRepMesh_IncrementalMesh
    from OCP.TopAbs import TopAbs_Orientation
    from OCP.TopLoc import TopLoc_Location
    from OCP.TopoDS import TopoDS

    lo, hi = _bbox(shape)
    diag = float(np.linalg.norm(hi - lo))
    if not np.isfinite(diag) or diag <= 0:
        raise CsgfitError("the shape is empty: nothing to mesh")
    BRepMesh_IncrementalMesh(shape, deflection_frac * diag, False, angle, True)
    verts, faces, n = [], [], 0
    for face in _sub_shapes(shape, "FACE"):
        face = TopoDS.Face(face)
        loc = TopLoc_Location()
        tri = BRep_Tool.Triangulation_s(face, loc)
        if tri is None:
            continue
        trsf = loc.Transformation()
        V = np.array([tri.Node(i).Transformed(trsf).Coord() for i in range(1, tri.NbNodes() + 1)])
        F = np.array([tri.Triangle(i).Get() for i in range(1, tri.NbTriangles() + 1)], dtype=np.int64) - 1
        if face.Orientation() == TopAbs_Orientation.TopAbs_REVERSED:
            F = F[:, ::-1]
        verts.append(V)
        faces.append(F + n)
        n += len(V)
    if not faces:
        raise CsgfitError("OpenCASCADE gave no triangles for the shape")
    mesh = trimesh.Trimesh(np.concatenate(verts), np.concatenate(faces), process=False)
    mesh.merge_vertices(digits_vertex=int(np.ceil(-np.log10(1e-6 * diag))))
    mesh.remove_unreferenced_vertices()
    return mesh


@dataclass(frozen=True)
class SolidCheck:
    """What OpenCASCADE says of a shape: solid count, validity, closed shells, volume, bounding box (2, 3)."""

    n_solids: int
    valid: bool
    closed: bool
    volume: float
    bbox: np.ndarray

    @property
    def ok(self) -> bool:
        """One valid solid bounded by closed shells."""
        return self.n_solids == 1 and self.valid and self.closed and self.volume > 0


def solid_check(shape) -> SolidCheck:
    """:class:`SolidCheck` of an OpenCASCADE shape (e.g. :func:`read_step`'s); the box is the optimal one."""
    _require_occ()
    from OCP.BRepCheck import BRepCheck_Analyzer
    from OCP.BRepGProp import BRepGProp
    from OCP.GProp import GProp_GProps

    solids, shells = _solids(shape), _sub_shapes(shape, "SHELL")
    props = GProp_GProps()
    # adaptive integration: the plain Gauss rule errs by 4e-4 on B-spline solids; this by < 1e-6 (measured)
    BRepGProp.VolumeProperties_s(shape, props, _VOLUME_EPS)
    return SolidCheck(n_solids=len(solids), valid=bool(BRepCheck_Analyzer(shape).IsValid()),
                      closed=bool(shells) and all(s.Closed() for s in shells), volume=float(props.Mass()),
                      bbox=_bbox(shape))


def _bbox(shape) -> np.ndarray:
    """The optimal bounding box (2, 3) of a shape; NaN when it is void."""
    from OCP.Bnd import Bnd_Box
    from OCP.BRepBndLib import BRepBndLib

    box = Bnd_Box()
    BRepBndLib.AddOptimal_s(shape, box, False, False)
    return (np.array([box.CornerMin().Coord(), box.CornerMax().Coord()]) if not box.IsVoid()
            else np.full((2, 3), np.nan))


# ---------------------------------------------------------------------------------------------
# helpers


def _as_tree(tree) -> CSGTree:
    if isinstance(tree, Primitive):
        return CSGTree.leaf(tree)
    if not isinstance(tree, CSGTree):
        raise ParameterError(f"export_step expects a CSGTree or Primitive, got {type(tree).__name__}")
    return tree


def _clipped(tree: CSGTree, node: int = 0, width: int = 80) -> str:
    """The expression of the (sub)tree, cut to ``width`` characters for one-line messages."""
    text = tree.expression(node)
    return text if len(text) <= width else text[: width - 3] + "..."


def _verified_solid(tree: CSGTree, freeform: str, n_theta: int, n_phi: int):
    """(shape, SolidCheck) of :func:`tree_solid`, whose volume agrees with the tree's mesh; else built again with
    the primitives clipped to the mesh's box, then also with fuzzy booleans (export_step's ``verify``); else the
    mesh's faceted solid (:func:`_faceted_fallback`)."""
    from ..csg.evaluate import mesh_of

    mesh = mesh_of(tree, n_theta=n_theta, n_phi=n_phi)
    allowed = _MESH_RELATIVE * mesh.volume + _MESH_OF_PRIMITIVES * sum(p.volume() for p in tree.primitives())
    try:
        shape = tree_solid(tree, freeform=freeform, n_theta=n_theta, n_phi=n_phi)
        check = solid_check(shape)
        if abs(check.volume - mesh.volume) <= allowed:
            return shape, check
    except OutputError:
        if len(mesh.faces) == 0:
            raise
    if len(mesh.faces) == 0:
        raise OutputError(f"OpenCASCADE's solid of {_clipped(tree)} is not empty but its mesh is")
    # the exact solid reaches past the mesh by at most the flat-face rounding of the supershapes (1.9 % of a
    # box's half-size at its corners)
    margin = _CLIP_MARGIN * max(float(p.scale.max()) for p in tree.primitives()) + 0.01 * float(mesh.scale)
    clip = mesh.bounds + np.array([[-margin], [margin]])
    check, error = None, None
    # clipped, then clipped with fuzzy booleans (faces closer than the fuzzy value count as one: coincident
    # faces that snapping made exactly coplanar, tangent tori)
    for fuzzy in (0.0, _FUZZY * float(mesh.scale)):
        try:
            with _fuzzy_booleans(fuzzy):
                shape = tree_solid(tree, freeform=freeform, n_theta=n_theta, n_phi=n_phi, clip=clip)
            check = solid_check(shape)
        except OutputError as exc:
            error = exc
            continue
        if abs(check.volume - mesh.volume) <= allowed:
            return shape, check
    why = str(error) if check is None else (f"OpenCASCADE's solid has volume {check.volume:.6g} but the mesh "
                                            f"{mesh.volume:.6g}")
    return _faceted_fallback(tree, min(n_theta, _FACETED_GRID[0]), min(n_phi, _FACETED_GRID[1]), why)


def _faceted_fallback(tree: CSGTree, n_theta: int, n_phi: int, why: str):
    """The last resort: the solid of the tree's own manifold mesh (at most 64 x 32: a faceted STEP of a finer
    mesh takes minutes) as planar faces, with a warning; OutputError if even that is not the mesh's volume."""
    import warnings

    from ..csg.evaluate import mesh_of
    from ..exceptions import ExportWarning

    mesh = mesh_of(tree, n_theta=n_theta, n_phi=n_phi)

    shape = _faceted_solid(np.asarray(mesh.vertices, dtype=np.float64), np.asarray(mesh.faces, dtype=np.int64))
    check = solid_check(shape)
    if abs(check.volume - mesh.volume) > _MESH_RELATIVE * mesh.volume:
        raise OutputError(f"cannot export {_clipped(tree)} to STEP: {why}, and its faceted solid fails too")
    warnings.warn(f"STEP of {_clipped(tree, width=60)}: exact booleans failed ({why[:120]}); written as the "
                  f"faceted solid of its mesh ({len(mesh.faces)} triangles)", ExportWarning, stacklevel=4)
    return shape, check


@contextlib.contextmanager
def _fuzzy_booleans(value: float):
    """Booleans inside run with OpenCASCADE's fuzzy value ``value`` (0: exact)."""
    old = _FUZZY_NOW[0]
    _FUZZY_NOW[0] = float(value)
    try:
        yield
    finally:
        _FUZZY_NOW[0] = old


def _check_read_back(tree: CSGTree, back: SolidCheck, built: SolidCheck) -> None:
    """OutputError unless the shape read back from the STEP file is the one built."""
    what = _clipped(tree)
    if not (back.valid and back.closed and back.n_solids == built.n_solids):
        raise OutputError(f"the STEP file of {what} does not read back as {built.n_solids} valid closed solid(s) "
                          f"(read: {back.n_solids}, valid {back.valid}, closed {back.closed})")
    if abs(back.volume - built.volume) > _READ_BACK * built.volume:
        raise OutputError(f"the STEP file of {what} reads back with volume {back.volume:.6g}, built {built.volume:.6g}")


def _box_between(lo: np.ndarray, hi: np.ndarray):
    from OCP.BRepPrimAPI import BRepPrimAPI_MakeBox
    from OCP.gp import gp_Pnt

    return BRepPrimAPI_MakeBox(gp_Pnt(*map(float, lo)), gp_Pnt(*map(float, hi))).Solid()


def _diagonal(shape) -> float:
    from OCP.Bnd import Bnd_Box
    from OCP.BRepBndLib import BRepBndLib

    box = Bnd_Box()
    BRepBndLib.Add_s(shape, box)
    return 0.0 if box.IsVoid() else float(box.CornerMin().Distance(box.CornerMax()))


def _require_occ() -> None:
    try:
        import OCP.BRepPrimAPI  # noqa: F401
    except ImportError:
        raise OutputError(f"STEP export needs OpenCASCADE, which is not installed: {_INSTALL_HINT}") from None


@contextlib.contextmanager
def _quiet():
    """OpenCASCADE's messenger prints only failures meanwhile (the STEP translators report to stdout)."""
    from OCP.Message import Message, Message_Gravity

    printers = list(Message.DefaultMessenger_s().Printers())
    levels = [p.GetTraceLevel() for p in printers]
    for p in printers:
        p.SetTraceLevel(Message_Gravity.Message_Fail)
    try:
        yield
    finally:
        for p, level in zip(printers, levels):
            p.SetTraceLevel(level)


def _node_shape(tree: CSGTree, node: int, freeform: str, n_theta: int, n_phi: int, clip):
    if tree.is_leaf(node):
        prim = tree.graph.nodes[node]["primitive"]
        solid = primitive_solid(prim, freeform=freeform, n_theta=n_theta, n_phi=n_phi)
        return solid if clip is None else _boolean("intersection", [solid], [clip], prim.kind)
    parts = [_node_shape(tree, c, freeform, n_theta, n_phi, clip) for c in tree.children(node)]
    op = tree.op(node)
    if len(parts) == 1:
        return parts[0]
    if op == "intersection":  # Common of several tools intersects with their union: one at a time
        shape = parts[0]
        for part in parts[1:]:
            shape = _boolean("intersection", [shape], [part], _clipped(tree, node))
        return shape
    return _boolean(op, parts[:1], parts[1:], _clipped(tree, node))


def _boolean(op: str, objects: list, tools: list, what: str):
    """``objects`` fused with / cut by / in common with ``tools`` (Fuse fuses all; Cut removes their union)."""
    from OCP.BRepAlgoAPI import BRepAlgoAPI_Common, BRepAlgoAPI_Cut, BRepAlgoAPI_Fuse

    algo = {"union": BRepAlgoAPI_Fuse, "difference": BRepAlgoAPI_Cut, "intersection": BRepAlgoAPI_Common}[op]()
    algo.SetArguments(_shape_list(objects))
    algo.SetTools(_shape_list(tools))
    algo.SetRunParallel(False)  # thread counts are the caller's (regpn.threads)
    if _FUZZY_NOW[0] > 0:
        algo.SetFuzzyValue(_FUZZY_NOW[0])
    algo.Build()
    if not algo.IsDone():
        raise OutputError(f"OpenCASCADE's {op} failed on {what}")
    return algo.Shape()


def _shape_list(shapes: list):
    from OCP.collections import List_TopoDS_Shape

    out = List_TopoDS_Shape()
    for s in shapes:
        out.Append(s)
    return out


def _sub_shapes(shape, kind: str) -> list:
    """The sub-shapes of one type ("SOLID", "SHELL", "FACE") of ``shape``."""
    from OCP.TopAbs import TopAbs_ShapeEnum
    from OCP.TopExp import TopExp_Explorer

    out = []
    explorer = TopExp_Explorer(shape, getattr(TopAbs_ShapeEnum, f"TopAbs_{kind}"))
    while explorer.More():
        out.append(explorer.Current())
        explorer.Next()
    return out


def _solids(shape) -> list:
    from OCP.TopoDS import TopoDS

    return [TopoDS.Solid(s) for s in _sub_shapes(shape, "SOLID")]


def _compound(shapes: list):
    from OCP.BRep import BRep_Builder
    from OCP.TopoDS import TopoDS_Compound

    compound = TopoDS_Compound()
    builder = BRep_Builder()
    builder.MakeCompound(compound)
    for s in shapes:
        builder.Add(compound, s)
    return compound


def _placed(local_shape, prim: Primitive, *, affine: bool = False):
    """``local_shape`` moved by the primitive's rotation and translation (``affine``: the scale too, which
    turns analytic surfaces into B-splines: only for shapes built in the unit frame)."""
    from OCP.BRepBuilderAPI import BRepBuilderAPI_GTransform, BRepBuilderAPI_Transform
    from OCP.gp import gp_GTrsf, gp_Mat, gp_Trsf, gp_XYZ

    m = np.hstack([prim.matrix * prim.scale if affine else prim.matrix, prim.translation[:, None]])  # (3, 4)
    if affine:
        gtrsf = gp_GTrsf()
        gtrsf.SetVectorialPart(gp_Mat(*map(float, m[:, :3].reshape(-1))))
        gtrsf.SetTranslationPart(gp_XYZ(*map(float, m[:, 3])))
        return BRepBuilderAPI_GTransform(local_shape, gtrsf, True).Shape()
    trsf = gp_Trsf()
    trsf.SetValues(*map(float, m.reshape(-1)))
    return BRepBuilderAPI_Transform(local_shape, trsf, True).Shape()


def _box(scale: np.ndarray):
    return _box_between(-scale, scale)


def _cylinder(scale: np.ndarray):
    from OCP.BRepBuilderAPI import BRepBuilderAPI_MakeEdge, BRepBuilderAPI_MakeFace, BRepBuilderAPI_MakeWire
    from OCP.BRepPrimAPI import BRepPrimAPI_MakeCylinder, BRepPrimAPI_MakePrism
    from OCP.gp import gp_Ax2, gp_Dir, gp_Elips, gp_Pnt, gp_Vec

    rx, ry, hz = map(float, scale)
    if rx == ry:
        return BRepPrimAPI_MakeCylinder(gp_Ax2(gp_Pnt(0, 0, -hz), gp_Dir(0, 0, 1)), rx, 2 * hz).Solid()
    # gp_Elips wants the major radius along its x direction
    x_dir = gp_Dir(1, 0, 0) if rx >= ry else gp_Dir(0, 1, 0)
    ellipse = gp_Elips(gp_Ax2(gp_Pnt(0, 0, -hz), gp_Dir(0, 0, 1), x_dir), max(rx, ry), min(rx, ry))
    wire = BRepBuilderAPI_MakeWire(BRepBuilderAPI_MakeEdge(ellipse).Edge()).Wire()
    return BRepPrimAPI_MakePrism(BRepBuilderAPI_MakeFace(wire).Face(), gp_Vec(0, 0, 2 * hz)).Shape()


def _sphere(scale: np.ndarray):
    from OCP.BRepPrimAPI import BRepPrimAPI_MakeSphere

    return BRepPrimAPI_MakeSphere(float(scale[0])).Solid()


def _cone(scale: np.ndarray, taper: float):
    from OCP.BRepPrimAPI import BRepPrimAPI_MakeCone
    from OCP.gp import gp_Ax2, gp_Dir, gp_Pnt

    r, hz = float(scale[0]), float(scale[2])
    return BRepPrimAPI_MakeCone(gp_Ax2(gp_Pnt(0, 0, -hz), gp_Dir(0, 0, 1)), r, taper * r, 2 * hz).Solid()


def _torus(scale: np.ndarray, tube: float):
    from OCP.BRepPrimAPI import BRepPrimAPI_MakeTorus

    big = float(scale[0])
    return BRepPrimAPI_MakeTorus(big, tube * big).Solid()


_ANALYTIC = {"box": _box, "cylinder": _cylinder, "sphere": _sphere, "cone": _cone, "torus": _torus}


def _bspline_solid(prim: Primitive, n_theta: int, n_phi: int):
    """Solid bounded by one bicubic B-spline surface through the supershape's world grid: ``n_theta``
    columns (periodic), ``n_phi + 1`` rows from pole to pole (the pole rows are one point each)."""
    from regpn import supershape as ss

    from OCP.Approx import Approx_ParametrizationType
    from OCP.BRepBuilderAPI import BRepBuilderAPI_MakeShell, BRepBuilderAPI_MakeSolid
    from OCP.BRepLib import BRepLib
    from OCP.GeomAPI import GeomAPI_PointsToBSplineSurface
    from OCP.collections import Array2_gp_Pnt
    from OCP.gp import gp_Pnt

    theta = -np.pi + 2.0 * np.pi * np.arange(n_theta) / n_theta
    phi = -np.pi / 2 + np.pi * np.arange(n_phi + 1) / n_phi
    local = ss.surface_points(theta[:, None], phi[None, :], prim.shape)
    local[:, 0, :2] = local[:, -1, :2] = 0.0  # cos(±π/2) is 6e-17, not 0: make each pole one point
    grid = prim.to_world(local)
    points = Array2_gp_Pnt(1, n_theta, 1, n_phi + 1)
    for i in range(n_theta):
        for j in range(n_phi + 1):
            points.SetValue(i + 1, j + 1, gp_Pnt(*map(float, grid[i, j])))
    api = GeomAPI_PointsToBSplineSurface()
    # uniform parameters (θ and φ are uniform on the grid); periodic in θ
    api.Interpolate(points, Approx_ParametrizationType.Approx_IsoParametric, True)
    if not api.IsDone():
        raise OutputError(f"OpenCASCADE could not fit a B-spline surface to {prim!r}")
    shell = BRepBuilderAPI_MakeShell(api.Surface()).Shell()
    BRepLib.BuildCurves3d_s(shell)
    return _fixed_solid(BRepBuilderAPI_MakeSolid(shell).Solid(), repr(prim))


def _faceted_solid(verts: np.ndarray, faces: np.ndarray):
    """Solid of planar triangles from a closed mesh (edges shared through BRepBuilderAPI_MakeShapeOnMesh)."""
    from OCP.BRep import BRep_Builder
    from OCP.BRepBuilderAPI import BRepBuilderAPI_MakeShapeOnMesh, BRepBuilderAPI_MakeSolid
    from OCP.Poly import Poly_Triangle, Poly_Triangulation
    from OCP.TopoDS import TopoDS_Shell
    from OCP.gp import gp_Pnt

    tri = Poly_Triangulation(len(verts), len(faces), False)
    for i, v in enumerate(verts):
        tri.SetNode(i + 1, gp_Pnt(*map(float, v)))
    for i, f in enumerate(faces):
        tri.SetTriangle(i + 1, Poly_Triangle(int(f[0]) + 1, int(f[1]) + 1, int(f[2]) + 1))
    maker = BRepBuilderAPI_MakeShapeOnMesh(tri)
    maker.Build()
    shell = TopoDS_Shell()
    builder = BRep_Builder()
    builder.MakeShell(shell)
    for face in _sub_shapes(maker.Shape(), "FACE"):
        builder.Add(shell, face)
    shell.Closed(True)
    # the mesh is closed and wound outward, so the solid needs no orientation fix (ShapeFix_Solid is slow on
    # meshes of many faces); tree_solid checks the final solid
    return BRepBuilderAPI_MakeSolid(shell).Solid()


def _fixed_solid(solid, what: str):
    """``solid`` with its shell oriented outward (ShapeFix_Solid); OutputError unless valid."""
    from OCP.BRepCheck import BRepCheck_Analyzer
    from OCP.ShapeFix import ShapeFix_Solid

    fix = ShapeFix_Solid(solid)
    fix.Perform()
    fixed = fix.Solid()
    if not BRepCheck_Analyzer(fixed).IsValid():
        raise OutputError(f"OpenCASCADE built an invalid solid for {what}")
    return fixed
