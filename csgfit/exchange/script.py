"""build123d script export: the CSG tree as a Python program a designer edits and runs to rebuild the solid.

The Python-CAD convention (build123d / CadQuery scripts, what point-cloud-to-CAD models emit): one variable per
dimension and one function per feature, then the tree as build123d's algebra (``+`` union, ``-`` difference,
``&`` intersection). Boxes, cylinders, spheres, cones and tori are build123d's own ``Box`` / ``Cylinder`` /
``Sphere`` / ``Cone`` / ``Torus`` placed by ``Location(Plane(origin, x_dir, z_dir))``; elliptic cylinders are an
extruded ``Ellipse``, ellipsoids (and cones or tori with unequal scales) the round solid under ``scale``. A free
shape is ``supershape(m, n1, n2, n3, M, N1, N2, N3, a, b, scale)``, a helper in the script that builds the solid
bounded by one B-spline surface through the supershape's grid, as the STEP export does; its parameters (the
number of lobes m among them) stay editable.

A pattern node (:mod:`csgfit.assemble.patterns`) is its feature's function called by ``circular`` / ``linear`` /
``grid`` over the pattern's slots, with the count, angle or pitches in variables: change
``pattern_1_count`` or the hole's radius and every copy follows.

``python part.py [out.step|out.stl]`` writes the solid (default: the script's name with ``.step``) and prints
its volume (adaptive integration, as :func:`csgfit.exchange.step.solid_check`), with a warning when that is more
than 1 % off the fitted tree's (``FIT_VOLUME``: OpenCASCADE's booleans can fail on free-form faces; the STEP
export checks and repairs its solid, the script does not). The script needs ``build123d`` (``pip install build123d``); writing it needs nothing.
"""
from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from .._atomic import atomic_write_text
from ..csg.primitives import Primitive, exact_kind
from ..csg.tree import CSGTree
from ..exceptions import ParameterError
from .export import _scad_name, _scad_num as _num, format_length, format_lengths, length_decimals

__all__ = ["export_script", "script_program", "SCRIPT_EXTENSIONS"]

#: File extensions export_script writes.
SCRIPT_EXTENSIONS: tuple[str, ...] = (".py",)

_HEADER = '''\
"""{title}

Rebuild with build123d (pip install build123d): python {stem}.py [out.step | out.stl]
Lengths in the scan's units. Edit a dimension, a pattern's count or pitch, and run again.
"""
import math
import sys

from build123d import (Axis, Box, Cone, Cylinder, Ellipse, Location, Plane, Pos, Solid, Sphere, Torus, Vector,
                       export_step, export_stl, extrude, scale)


def fuse(shapes):
    """The union of a list of solids."""
    out = shapes[0]
    for s in shapes[1:]:
        out = out + s
    return out


def common(shapes):
    """The intersection of a list of solids."""
    out = shapes[0]
    for s in shapes[1:]:
        out = out & s
    return out


def circular(feature, axis, angle, slots, first=0):
    """Copies of ``feature()`` turned about ``axis`` by (i - first) * ``angle`` degrees, i in ``slots``."""
    return [feature().rotate(axis, (i - first) * angle) for i in slots]


def linear(feature, pitch, slots, first=0):
    """Copies of ``feature()`` moved by (i - first) * ``pitch``, i in ``slots``."""
    return [Pos(*(Vector(*pitch) * (i - first))) * feature() for i in slots]


def volume(shape):
    """The solid's volume by adaptive integration (a fixed Gauss rule errs by percents on B-spline faces that
    booleans trimmed)."""
    from OCP.BRepGProp import BRepGProp
    from OCP.GProp import GProp_GProps

    props = GProp_GProps()
    BRepGProp.VolumeProperties_s(shape.wrapped, props, 1e-6)
    return props.Mass()


def grid(feature, pitch_row, pitch_column, cells, first=(0, 0)):
    """Copies of ``feature()`` moved by (r - r0) * ``pitch_row`` + (c - c0) * ``pitch_column``, (r, c) in
    ``cells``."""
    return [Pos(*(Vector(*pitch_row) * (r - first[0]) + Vector(*pitch_column) * (c - first[1]))) * feature()
            for r, c in cells]
'''

_SUPERSHAPE = '''

def supershape(m, n1, n2, n3, M, N1, N2, N3, a, b, size, n_theta=128, n_phi=64):
    """The supershape solid r1(theta) r2(phi) (superformula r(t) = (|cos(m t / 4) / a|^n2 +
    |sin(m t / 4) / b|^n3)^(-1 / n1)) with half-extents ``size``, bounded by one B-spline surface through its
    (theta, phi) grid, periodic in theta and closed at the poles."""
    from OCP.Approx import Approx_ParametrizationType
    from OCP.BRepBuilderAPI import BRepBuilderAPI_MakeShell, BRepBuilderAPI_MakeSolid
    from OCP.BRepLib import BRepLib
    from OCP.GeomAPI import GeomAPI_PointsToBSplineSurface
    from OCP.ShapeFix import ShapeFix_Solid
    from OCP.collections import Array2_gp_Pnt
    from OCP.gp import gp_Pnt

    def r(t, m, n1, n2, n3):
        u = m * t / 4.0
        terms = [n * (math.log(max(abs(f(u)), 1e-300)) - math.log(s))
                 for n, f, s in ((n2, math.cos, a), (n3, math.sin, b))]
        top = max(terms)
        return math.exp(-(top + math.log(sum(math.exp(v - top) for v in terms))) / n1)

    grid = Array2_gp_Pnt(1, n_theta, 1, n_phi + 1)
    for i in range(n_theta):
        theta = -math.pi + 2.0 * math.pi * i / n_theta
        r1 = r(theta, m, n1, n2, n3)
        for j in range(n_phi + 1):
            phi = -math.pi / 2 + math.pi * j / n_phi
            r2 = r(phi, M, N1, N2, N3)
            c = 0.0 if j in (0, n_phi) else math.cos(phi)  # each pole one point
            grid.SetValue(i + 1, j + 1, gp_Pnt(size[0] * r1 * math.cos(theta) * r2 * c,
                                               size[1] * r1 * math.sin(theta) * r2 * c, size[2] * r2 * math.sin(phi)))
    api = GeomAPI_PointsToBSplineSurface()
    api.Interpolate(grid, Approx_ParametrizationType.Approx_IsoParametric, True)
    shell = BRepBuilderAPI_MakeShell(api.Surface()).Shell()
    BRepLib.BuildCurves3d_s(shell)
    fix = ShapeFix_Solid(BRepBuilderAPI_MakeSolid(shell).Solid())
    fix.Perform()
    return Solid(fix.Solid())
'''

_FOOTER = '''

part = {expression}
#: the volume of the fitted tree's mesh when this script was written
FIT_VOLUME = {fit_volume}

if __name__ == "__main__":
    out = sys.argv[1] if len(sys.argv) > 1 else __file__.rsplit(".", 1)[0] + ".step"
    (export_stl if out.lower().endswith(".stl") else export_step)(part, out)
    print(f"{{out}}: volume {{volume(part):.9g}}")
    if FIT_VOLUME and abs(volume(part) / FIT_VOLUME - 1) > 0.01:
        print(f"warning: the rebuilt solid's volume is {{100 * (volume(part) / FIT_VOLUME - 1):+.1f}} % off the "
              f"fit's {{FIT_VOLUME:.6g}} (OpenCASCADE's booleans); csgfit's STEP export checks and repairs this")
'''


def export_script(tree: "CSGTree | Primitive", path: str | os.PathLike, *, stem: str | None = None,
                  fit_volume: float | None = None) -> Path:
    """Write the tree as a build123d script (see :func:`script_program`; ``stem``: the name its docstring
    gives it, default the file's); returns the path."""
    if Path(path).suffix.lower() not in SCRIPT_EXTENSIONS:
        raise ParameterError(f"a build123d script is a .py file, got {str(path)!r}")
    return atomic_write_text(path, script_program(tree, stem=stem or Path(path).stem, fit_volume=fit_volume))


def script_program(tree: "CSGTree | Primitive", *, stem: str = "part", fit_volume: float | None = None) -> str:
    """The build123d program of the tree (module docstring); ``stem`` names the script in its docstring;
    ``fit_volume``: the volume of the tree's mesh when the caller has it (else the tree is meshed here)."""
    if isinstance(tree, Primitive):
        tree = CSGTree.leaf(tree)
    if not isinstance(tree, CSGTree):
        raise ParameterError(f"export_script expects a CSGTree or Primitive, got {type(tree).__name__}")
    prims = tree.primitives()
    names = [_scad_name(p, exact_kind(p), i) for i, p in enumerate(prims, 1)]
    copies = {c for n, _ in tree.patterns() for c in tree.children(n)[1:]}
    decimals = length_decimals(prims)
    out = [_HEADER.format(title=f"csgfit CSG tree: {tree.expression()}"[:200], stem=stem)]
    if any(exact_kind(p) is None for p in prims):
        out.append(_SUPERSHAPE)
    out.append("\n# features\n")
    for leaf, prim, name in zip(tree.leaves(), prims, names):
        if leaf not in copies:
            out.append("\n".join(_feature(prim, name, decimals)) + "\n")
    patterns = {n: k for k, (n, _) in enumerate(tree.patterns(), 1)}
    if patterns:
        out.append("\n# patterns\n")
        out += ["\n".join(_pattern_vars(tree.pattern(n), f"pattern_{k}")) + "\n" for n, k in patterns.items()]
    leaf_name = dict(zip(tree.leaves(), names))
    if fit_volume is None:
        from ..csg.evaluate import mesh_of

        fit_volume = float(mesh_of(tree).volume)
    out.append(_FOOTER.format(expression=_expression(tree, 0, leaf_name, patterns, 1), fit_volume=_num(fit_volume)))
    return "".join(out)


# ---------------------------------------------------------------------------------------------
# helpers


def _vec(v) -> str:
    return "(" + ", ".join(_num(x) for x in v) + ")"


def _feature(prim: Primitive, name: str, decimals: int) -> list[str]:
    """Comment, dimension variables, placement and the function of one primitive."""
    R = prim.matrix
    sx, sy, sz = (float(v) for v in prim.scale)
    kind = exact_kind(prim)
    where = f"at ({format_lengths(prim.translation, decimals, ', ')})"
    at = [f"{name}_at = Location(Plane(origin={_vec(prim.translation)}, x_dir={_vec(R[:, 0])}, "
          f"z_dir={_vec(R[:, 2])}))"]

    def body(expr: str) -> list[str]:
        return at + [f"def {name}():", f"    return {name}_at * {expr}", ""]

    if kind == "box":
        return [f"# box {format_lengths(2 * prim.scale, decimals, ' x ')} {where}",
                f"{name}_size = {_vec(2 * prim.scale)}"] + body(f"Box(*{name}_size)")
    if kind == "cylinder":
        head = [f"# cylinder r={format_length(sx, decimals)} h={format_length(2 * sz, decimals)} {where}",
                f"{name}_h = {_num(2 * sz)}"]
        if sx == sy:
            return head + [f"{name}_r = {_num(sx)}"] + body(f"Cylinder({name}_r, {name}_h)")
        return head + [f"{name}_radii = {_vec([sx, sy])}"] + body(
            f"Pos(0, 0, -{name}_h / 2) * extrude(Ellipse(*{name}_radii), amount={name}_h)")
    if kind == "sphere":
        if sx == sy == sz:
            return [f"# sphere r={format_length(sx, decimals)} {where}", f"{name}_r = {_num(sx)}"] + body(
                f"Sphere({name}_r)")
        return [f"# ellipsoid radii {format_lengths(prim.scale, decimals, ' x ')} {where}",
                f"{name}_radii = {_vec(prim.scale)}"] + body(f"scale(Sphere(1), by={name}_radii)")
    if kind == "cone":
        taper = float(prim.shape[0])
        head = [f"# cone r1={format_length(sx, decimals)} r2={format_length(sx * taper, decimals)} "
                f"h={format_length(2 * sz, decimals)} {where}",
                f"{name}_r1 = {_num(sx)}", f"{name}_r2 = {_num(sx * taper)}", f"{name}_h = {_num(2 * sz)}"]
        cone = f"Cone({name}_r1, {name}_r2, {name}_h)"
        return head + body(cone if sx == sy else f"scale({cone}, by=(1, {_num(sy / sx)}, 1))")
    if kind == "torus":
        big = float(np.mean(prim.scale))
        head = [f"# torus R={format_length(big, decimals)} r={format_length(big * float(prim.shape[0]), decimals)} "
                f"{where}", f"{name}_R = {_num(big)}", f"{name}_r = {_num(big * float(prim.shape[0]))}"]
        torus = f"Torus({name}_R, {name}_r)"
        if sx == sy == sz:
            return head + body(torus)
        return head + body(f"scale({torus}, by={_vec(np.asarray(prim.scale) / big)})")
    shape = ", ".join(_num(v) for v in prim.shape)
    return [f"# {prim.kind} half-extents {format_lengths(prim.scale, decimals, ' x ')} {where}",
            f"{name}_shape = ({shape})  # m, n1, n2, n3, M, N1, N2, N3, a, b",
            f"{name}_size = {_vec(prim.scale)}"] + body(f"supershape(*{name}_shape, {name}_size)")


def _pattern_vars(pattern: dict, var: str) -> list[str]:
    kind, slots, shape = pattern["kind"], pattern["slots"], pattern["shape"]
    full = len(slots) == int(np.prod(shape))
    lines = [f"# {pattern['description']}"]
    if kind == "circular":
        lines += [f"{var}_count = {int(shape[0])}", f"{var}_angle = {_num(pattern['angle_deg'])}  # degrees",
                  f"{var}_axis = Axis({_vec(pattern['origin'])}, {_vec(pattern['axis'])})"]
    elif kind == "linear":
        lines += [f"{var}_count = {int(shape[0])}", f"{var}_pitch = {_vec(pattern['pitch'][0])}"]
    else:
        lines += [f"{var}_rows = {int(shape[0])}", f"{var}_columns = {int(shape[1])}",
                  f"{var}_pitch_row = {_vec(pattern['pitch'][0])}", f"{var}_pitch_column = {_vec(pattern['pitch'][1])}"]
    if kind == "grid":
        cells = (f"[(r, c) for r in range({var}_rows) for c in range({var}_columns)]" if full else
                 repr([tuple(divmod(int(s), int(shape[1]))) for s in slots]) + "  # the filled cells")
        lines.append(f"{var}_cells = {cells}")
    else:
        lines.append(f"{var}_slots = " + (f"range({var}_count)" if full else f"{list(map(int, slots))}  # the filled slots"))
    return lines


def _pattern_call(pattern: dict, var: str, feature: str) -> str:
    kind, first = pattern["kind"], int(pattern["slots"][0])
    if kind == "circular":
        return f"circular({feature}, {var}_axis, {var}_angle, {var}_slots, first={first})"
    if kind == "linear":
        return f"linear({feature}, {var}_pitch, {var}_slots, first={first})"
    cell = divmod(first, int(pattern["shape"][1]))
    return f"grid({feature}, {var}_pitch_row, {var}_pitch_column, {var}_cells, first={cell})"


def _expression(tree: CSGTree, node: int, leaf_name: dict, patterns: dict, level: int) -> str:
    """build123d algebra of ``node``: a feature call, ``fuse`` / ``common`` of a list, ``a - b``."""
    shape, _ = _term(tree, node, leaf_name, patterns, level)
    return shape


def _term(tree: CSGTree, node: int, leaf_name: dict, patterns: dict, level: int) -> tuple[str, bool]:
    """(text, is a list): a pattern is the list its helper returns, every other node one solid."""
    if tree.is_leaf(node):
        return f"{leaf_name[node]}()", False
    if node in patterns:
        first = tree.children(node)[0]
        return _pattern_call(tree.pattern(node), f"pattern_{patterns[node]}", leaf_name[first]), True
    items = [_term(tree, c, leaf_name, patterns, level + 1) for c in tree.children(node)]
    pad = "\n" + "    " * (level + 1)

    def joined(parts, fn: str) -> str:
        if len(parts) == 1:
            text, many = parts[0]
            return f"{fn}({text})" if many else text
        texts = [("*" if many else "") + text for text, many in parts]
        inline = f"{fn}([{', '.join(texts)}])"
        if len(inline) <= 100 and "\n" not in inline:
            return inline
        inner = pad + "    "
        return f"{fn}([{inner}" + f",{inner}".join(texts) + "])"

    op = tree.op(node)
    if op == "difference":
        solid, tools = joined(items[:1], "fuse"), joined(items[1:], "fuse")
        inline = f"({solid} - {tools})"
        return (inline if len(inline) <= 100 and "\n" not in inline else f"({solid}{pad}- {tools})"), False
    return joined(items, "fuse" if op == "union" else "common"), False
