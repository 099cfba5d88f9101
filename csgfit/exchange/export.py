"""Export fitted solids: triangle meshes (STL, PLY, OBJ, GLB, OFF), parametric OpenSCAD programs and
(through :mod:`csgfit.exchange.step`, the optional ``cad`` extra) STEP files of exact B-rep solids.

Every file is written atomically through :mod:`csgfit._atomic`.
"""
from __future__ import annotations

import json
import os
import re
from pathlib import Path
from typing import Any

import numpy as np

from .._atomic import atomic_save, atomic_write_text
from ..csg.evaluate import manifold_to_trimesh, mesh_of
from ..csg.tree import CSGTree
from ..exceptions import CsgfitError, OutputError, ParameterError
from ..csg.primitives import EXACT_EXPONENT, Primitive, exact_kind

__all__ = ["MESH_FORMATS", "export_mesh", "export_scad", "scad_program",
           "format_length", "format_lengths", "length_decimals", "rotation_text"]

#: Mesh file extensions -> trimesh file type.
MESH_FORMATS: dict[str, str] = {".stl": "stl", ".ply": "ply", ".obj": "obj", ".glb": "glb", ".off": "off"}


def export_mesh(mesh_or_tree: Any, path: str | os.PathLike, *, n_theta: int = 128, n_phi: int = 64) -> Path:
    """Write a mesh file; the format follows the extension (:data:`MESH_FORMATS`).

    Parameters
    ----------
    mesh_or_tree : trimesh.Trimesh, CSGTree, Primitive or manifold3d.Manifold
        Trees and primitives are meshed at ``n_theta`` x ``n_phi``.
    path : str or PathLike

    Returns
    -------
    Path

    Raises
    ------
    OutputError
        Unsupported extension, missing or unwritable folder.
    ParameterError
        ``mesh_or_tree`` is of an unsupported type.
    CsgfitError
        The mesh is empty (e.g. a tree whose solid is empty).
    """
    ext = Path(path).suffix.lower()
    if ext not in MESH_FORMATS:
        raise OutputError(f"unsupported mesh extension {ext or '(none)'!r} for {os.fspath(path)!r}; "
                          f"expected one of {', '.join(MESH_FORMATS)}")
    mesh = _as_trimesh(mesh_or_tree, n_theta, n_phi)
    if len(mesh.faces) == 0:
        raise CsgfitError(f"cannot export an empty mesh to {os.fspath(path)!r}: the solid has no faces")
    file_type = MESH_FORMATS[ext]

    def write(tmp: str) -> None:
        mesh.export(tmp, file_type=file_type)

    return atomic_save(path, write)


def export_scad(tree: "CSGTree | Primitive", path: str | os.PathLike, *, parametric: bool = True,
                n_theta: int = 64, n_phi: int = 32) -> Path:
    """Write the tree as an OpenSCAD program (see :func:`scad_program`); returns the path."""
    return atomic_write_text(path, scad_program(tree, parametric=parametric, n_theta=n_theta, n_phi=n_phi))


def scad_program(tree: "CSGTree | Primitive", *, parametric: bool = True, n_theta: int = 64, n_phi: int = 32) -> str:
    """OpenSCAD source of the tree: one module per primitive, then the tree as ``union() / difference() /
    intersection()`` blocks calling them.

    With ``parametric`` (default) boxes, cylinders and spheres (:func:`exact_kind`) are ``cube`` /
    ``cylinder`` / ``sphere`` with their dimensions in variables (``box_1_size``, ``cylinder_2_r``,
    ``cylinder_2_h``, ``sphere_3_r``), cones ``cylinder(r1, r2, h)`` and tori ``rotate_extrude()`` of a
    ``circle`` (``torus_4_R``, ``torus_4_r``) inside ``multmatrix(<name>_pose)``, the rigid pose ``[R | t]``; a
    comment above each gives its dimensions and position in the scan's units. Elliptic cylinders and
    ellipsoids are the unit shape under ``scale``. Free-form supershapes (and every primitive when
    ``parametric`` is False) are ``multmatrix(<name>_pose) polyhedron(points, faces)`` with the unit
    (local-frame) supershape mesh at ``n_theta`` x ``n_phi`` and ``<name>_pose`` = ``[R diag(s) | t]``.
    OpenSCAD wants faces listed clockwise when seen from outside, so the outward (counter-clockwise)
    winding of the mesh is reversed. ``$fn = n_theta`` sets the facets OpenSCAD renders circles with.

    A pattern node (:meth:`~csgfit.csg.tree.CSGTree.pattern`) is one module, its first member's, called in a
    ``for`` loop over the pattern's slots: ``pattern_<k>_count`` / ``_angle`` (degrees) / ``_axis`` /
    ``_centre`` for a circular pattern, ``_count`` / ``_pitch`` for a linear one, ``_rows`` / ``_columns`` /
    ``_pitch_row`` / ``_pitch_column`` for a grid; the loop runs over every slot when all are filled, else over
    ``pattern_<k>_slots``. Changing a count, a pitch or the feature's dimensions changes every copy.
    """
    if isinstance(tree, Primitive):
        tree = CSGTree.leaf(tree)
    if not isinstance(tree, CSGTree):
        raise ParameterError(f"export_scad expects a CSGTree or Primitive, got {type(tree).__name__}")
    prims = tree.primitives()
    kinds = [exact_kind(p) if parametric else None for p in prims]
    names = [_scad_name(p, k, i) for i, (p, k) in enumerate(zip(prims, kinds), 1)]
    copies = {c for n, _ in tree.patterns() for c in tree.children(n)[1:]}  # drawn by their pattern's loop
    drawn = [n not in copies for n in tree.leaves()]
    n_exact = sum(k is not None for k in kinds)
    decimals = length_decimals(prims)
    lines = [f"// csgfit CSG tree: {tree.expression()}",
             f"// {len(prims)} primitive(s): {n_exact} parametric (cube / cylinder / sphere / cone / torus), "
             f"{len(prims) - n_exact} polyhedron (supershape meshed at {n_theta} x {n_phi}); "
             "lengths in the scan's units",
             f"$fn = {int(n_theta)};", ""]
    for prim, kind, name, draw in zip(prims, kinds, names, drawn):
        if draw:
            lines += _scad_module(prim, kind, name, decimals, n_theta, n_phi) + [""]
    patterns = {n: k for k, (n, _) in enumerate(tree.patterns(), 1)}
    for n, k in patterns.items():
        lines += _scad_pattern_vars(tree.pattern(n), f"pattern_{k}") + [""]
    _scad_node(tree, tree.root, 0, lines, iter(names), patterns)
    return "\n".join(lines) + "\n"


# ---------------------------------------------------------------------------------------------
# helpers


def _as_trimesh(obj: Any, n_theta: int, n_phi: int):
    import trimesh

    if isinstance(obj, trimesh.Trimesh):
        return obj
    if isinstance(obj, CSGTree):
        return mesh_of(obj, n_theta=n_theta, n_phi=n_phi)
    if isinstance(obj, Primitive):
        return obj.to_trimesh(n_theta, n_phi)
    if type(obj).__name__ == "Manifold":
        return manifold_to_trimesh(obj)
    raise ParameterError(f"export_mesh expects a trimesh.Trimesh, CSGTree, Primitive or Manifold, "
                         f"got {type(obj).__name__}")


def _scad_node(tree: CSGTree, node: int, level: int, out: list[str], names, patterns: dict) -> None:
    pad = "  " * level
    if tree.is_leaf(node):
        out.append(pad + f"{next(names)}();")
        return
    if node in patterns:
        name = next(names)
        for _ in tree.children(node)[1:]:
            next(names)
        out += [pad + line for line in _scad_pattern_loop(tree.pattern(node), f"pattern_{patterns[node]}", name)]
        return
    out.append(pad + f"{tree.op(node)}() {{")
    for child in tree.children(node):
        _scad_node(tree, child, level + 1, out, names, patterns)
    out.append(pad + "}")


def _scad_pattern_vars(pattern: dict, var: str) -> list[str]:
    """Comment and variables of a pattern node (see :func:`scad_program`)."""
    lines = [f"// {pattern['description']}"]
    kind, slots, shape = pattern["kind"], pattern["slots"], pattern["shape"]
    if kind == "circular":
        lines += [f"{var}_count = {int(shape[0])};", f"{var}_angle = {_scad_num(pattern['angle_deg'])};",
                  f"{var}_axis = {_scad_vec(pattern['axis'])};", f"{var}_centre = {_scad_vec(pattern['origin'])};"]
    elif kind == "linear":
        lines += [f"{var}_count = {int(shape[0])};", f"{var}_pitch = {_scad_vec(pattern['pitch'][0])};"]
    else:
        lines += [f"{var}_rows = {int(shape[0])};", f"{var}_columns = {int(shape[1])};",
                  f"{var}_pitch_row = {_scad_vec(pattern['pitch'][0])};",
                  f"{var}_pitch_column = {_scad_vec(pattern['pitch'][1])};"]
    if len(slots) < int(np.prod(shape)):
        cells = slots if kind != "grid" else [list(divmod(int(s), int(shape[1]))) for s in slots]
        lines.append(f"{var}_slots = {json.dumps(cells)};  // the filled slots")
    return lines


def _scad_pattern_loop(pattern: dict, var: str, module: str) -> list[str]:
    """The ``for`` loop calling the pattern's first member ``module`` at every slot."""
    kind, slots, shape = pattern["kind"], pattern["slots"], pattern["shape"]
    full = len(slots) == int(np.prod(shape))
    first = int(slots[0])
    if kind == "grid":
        r0, c0 = divmod(first, int(shape[1]))
        head = (f"for (r = [0 : {var}_rows - 1], c = [0 : {var}_columns - 1])" if full
                else f"for (rc = {var}_slots) let (r = rc[0], c = rc[1])")
        return [head, f"  translate((r - {r0}) * {var}_pitch_row + (c - {c0}) * {var}_pitch_column) {module}();"]
    head = f"for (i = [0 : {var}_count - 1])" if full else f"for (i = {var}_slots)"
    k = f"(i - {first})" if first else "i"
    if kind == "linear":
        return [head, f"  translate({k} * {var}_pitch) {module}();"]
    return [head, f"  translate({var}_centre) rotate(a = {k} * {var}_angle, v = {var}_axis) "
                  f"translate(-{var}_centre) {module}();"]


def _scad_name(prim: Primitive, kind: str | None, index: int) -> str:
    """Module / variable stem: the exact kind (else the label) and the pre-order index, then the name."""
    label = re.sub(r"\W+", "_", prim.name).strip("_")
    return f"{kind or prim.kind}_{index}" + (f"_{label}" if label else "")


def _scad_module(prim: Primitive, kind: str | None, name: str, decimals: int, n_theta: int,
                 n_phi: int) -> list[str]:
    """Comment, variables and the one-line module of a primitive."""
    sx, sy, sz = (float(v) for v in prim.scale)
    where = f"at ({format_lengths(prim.translation, decimals, ', ')}){rotation_text(prim.rotation)}"
    label = f" {prim.name!r}" if prim.name else ""
    if kind is None:
        verts, faces = prim.to_mesh(n_theta, n_phi, local=True)
        points = ", ".join(_scad_vec(v) for v in verts)
        tris = ", ".join("[%d, %d, %d]" % (f[0], f[2], f[1]) for f in faces)  # reversed: clockwise from outside
        shape = ", ".join(_scad_num(v) for v in prim.shape)
        return [f"// {prim.kind}{label} half-extents {format_lengths(prim.scale, decimals, ' x ')} {where}",
                f"// supershape [m, n1, n2, n3, M, N1, N2, N3, a, b] = [{shape}]",
                f"{name}_pose = {_scad_matrix(prim, scaled=True)};",
                f"module {name}() multmatrix({name}_pose) polyhedron(points = [{points}], "
                f"faces = [{tris}], convexity = 4);"]
    head = [f"{name}_pose = {_scad_matrix(prim, scaled=False)};"]
    if kind == "box":
        size = 2.0 * prim.scale
        return [f"// box{label} {format_lengths(size, decimals, ' x ')} {where}",
                f"{name}_size = {_scad_vec(size)};", *head,
                f"module {name}() multmatrix({name}_pose) cube(size = {name}_size, center = true);"]
    if kind == "cylinder":
        axis = format_lengths(prim.matrix[:, 2], 3, ", ")
        h = f"{name}_h = {_scad_num(2.0 * sz)};"
        if sx == sy:
            return [f"// cylinder{label} r={format_length(sx, decimals)} h={format_length(2 * sz, decimals)} {where}, "
                    f"axis ({axis})", f"{name}_r = {_scad_num(sx)};", h, *head,
                    f"module {name}() multmatrix({name}_pose) cylinder(r = {name}_r, h = {name}_h, center = true);"]
        return [f"// elliptic cylinder{label} rx={format_length(sx, decimals)} ry={format_length(sy, decimals)} "
                f"h={format_length(2 * sz, decimals)} {where}, axis ({axis})",
                f"{name}_radii = {_scad_vec([sx, sy])};", h, *head,
                f"module {name}() multmatrix({name}_pose) scale([{name}_radii[0], {name}_radii[1], 1]) "
                f"cylinder(r = 1, h = {name}_h, center = true);"]
    if kind == "cone":
        axis = format_lengths(prim.matrix[:, 2], 3, ", ")
        r1, r2, h = sx, sx * float(prim.shape[0]), 2.0 * sz
        radii = [f"{name}_r1 = {_scad_num(r1)};", f"{name}_r2 = {_scad_num(r2)};", f"{name}_h = {_scad_num(h)};"]
        fix = "" if sx == sy else f"scale([1, {_scad_num(sy / sx)}, 1]) "
        return [f"// cone{label} r1={format_length(r1, decimals)} r2={format_length(r2, decimals)} h={format_length(h, decimals)} {where}, "
                f"axis ({axis}) toward r2", *radii, *head,
                f"module {name}() multmatrix({name}_pose) {fix}cylinder(r1 = {name}_r1, r2 = {name}_r2, "
                f"h = {name}_h, center = true);"]
    if kind == "torus":
        axis = format_lengths(prim.matrix[:, 2], 3, ", ")
        big, small = float(np.mean(prim.scale)), float(np.mean(prim.scale)) * float(prim.shape[0])
        return [f"// torus{label} R={format_length(big, decimals)} r={format_length(small, decimals)} {where}, axis ({axis})",
                f"{name}_R = {_scad_num(big)};", f"{name}_r = {_scad_num(small)};", *head,
                f"module {name}() multmatrix({name}_pose) rotate_extrude() translate([{name}_R, 0]) "
                f"circle(r = {name}_r);"]
    if sx == sy == sz:
        return [f"// sphere{label} r={format_length(sx, decimals)} {where}", f"{name}_r = {_scad_num(sx)};", *head,
                f"module {name}() multmatrix({name}_pose) sphere(r = {name}_r);"]
    return [f"// ellipsoid{label} radii {format_lengths(prim.scale, decimals, ' x ')} {where}",
            f"{name}_radii = {_scad_vec(prim.scale)};", *head,
            f"module {name}() multmatrix({name}_pose) scale({name}_radii) sphere(r = 1);"]


def _scad_matrix(prim: Primitive, *, scaled: bool) -> str:
    """multmatrix of the pose: ``[R | t]`` or ``[R diag(s) | t]`` with the row [0, 0, 0, 1]."""
    linear = prim.matrix * prim.scale if scaled else prim.matrix
    affine = np.vstack([np.hstack([linear, prim.translation[:, None]]), [0.0, 0.0, 0.0, 1.0]])
    return "[" + ", ".join(_scad_vec(r) for r in affine) + "]"


def rotation_text(q: np.ndarray) -> str:
    """``, rotated 30.0 deg about (0.000, 0.000, 1.000)`` of a unit quaternion (w, x, y, z); "" for none."""
    w, xyz = float(q[0]), np.asarray(q[1:], dtype=np.float64)
    sin_half = float(np.linalg.norm(xyz))
    angle = float(np.degrees(2.0 * np.arctan2(sin_half, w)))
    if sin_half < 1e-12 or abs(angle) < 0.05:
        return ""
    return f", rotated {angle:.1f} deg about ({format_lengths(xyz / sin_half, 3, ', ')})"


def length_decimals(prims: list[Primitive]) -> int:
    """Decimals of the dimensions in comments: three significant digits of the tree's size, at least two."""
    size = max(float(np.max(p.scale)) for p in prims) * 2.0
    return int(np.clip(2 - np.floor(np.log10(size)), 2, 8)) if size > 0 else 2


def format_length(x: float, decimals: int) -> str:
    """``x`` with ``decimals`` decimals, never "-0.00" (the dimension texts of the SCAD comments and the report)."""
    text = f"{float(x):.{decimals}f}"
    return text.lstrip("-") if float(text) == 0.0 else text


def format_lengths(v, decimals: int, sep: str) -> str:
    """:func:`format_length` of every value, joined by ``sep``."""
    return sep.join(format_length(x, decimals) for x in v)


def _scad_vec(v) -> str:
    return "[" + ", ".join(_scad_num(x) for x in v) + "]"


def _scad_num(x: float) -> str:
    s = f"{float(x):.10g}"
    return "0" if s == "-0" else s
