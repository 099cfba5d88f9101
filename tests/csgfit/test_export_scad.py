"""Parametric OpenSCAD export: parsed back (a parser of the subset export_scad writes) into the same tree;
rendered by OpenSCAD, where it is installed, to the same volume as the mesh."""
from __future__ import annotations

import json
import re
import shutil
import subprocess

import numpy as np
import pytest

from csgfit.csg import CSGTree, mesh_of
from csgfit.exceptions import OutputError, ParameterError
from csgfit.csg.primitives import exact_kind
from csgfit.exchange.export import export_scad, scad_program
from csgfit.csg.primitives import Primitive

POSE = ([0.95, 0.2, 0.1, -0.2], [1.0, 2.0, 3.0])


@pytest.fixture(scope="module")
def part() -> CSGTree:
    """Box and sphere, minus two named holes, intersected with an elliptic cylinder; a rounded box (free-form),
    an ellipsoid; posed."""
    body = CSGTree.union(Primitive.box([0, 0, 0], [4, 3, 1]), Primitive.sphere([1, 1, 0.5], 0.6),
                         Primitive.from_template("sphere", [-1.5, 1, 0.5], [0.4, 0.3, 0.2]))
    holes = [Primitive.cylinder([x, -0.5, 0], [0, 0, 1], 0.3, 2, name="hole") for x in (-1.0, 0.5)]
    cut = CSGTree.difference(body, *holes, Primitive.from_template("rounded_box", [1.5, -1, 0.5], [0.5, 0.4, 0.3]))
    keep = Primitive.from_template("cylinder", [0, 0, 0], [2.2, 1.6, 1.0])
    return CSGTree.intersection(cut, keep).transformed(*POSE)


# ------------------------------------------------------------------ a parser of the emitted subset
def parse_scad(text: str) -> tuple[CSGTree, dict]:
    """The CSGTree an export_scad program describes, and {module: (kind, dimensions, pose (4, 4))}.

    Grammar: ``$fn = N;``, ``NAME = JSON;``, ``module NAME() multmatrix(VAR) [scale(ARG)] SHAPE(ARGS);``,
    then nested ``union() {`` / ``difference() {`` / ``intersection() {`` ... ``}`` blocks of ``NAME();`` calls.
    """
    lines = [line.strip() for line in text.splitlines() if line.strip() and not line.strip().startswith("//")]
    values: dict = {}
    modules: dict = {}
    body: list[str] = []
    for line in lines:
        if m := re.fullmatch(r"\$fn = (\d+);", line):
            values["$fn"] = int(m.group(1))
        elif m := re.fullmatch(r"(\w+) = (.+);", line):
            values[m.group(1)] = json.loads(m.group(2))
        elif m := re.fullmatch(r"module (\w+)\(\) multmatrix\((\w+)\) (?:scale\((.+?)\) )?(\w+)\((.*)\);", line):
            name, pose, scale, shape, args = m.groups()
            modules[name] = _module(np.array(values[pose], float), scale, shape, args, values)
        else:
            body.append(line)
    tree, rest = _block(body, modules)
    assert not rest, rest
    return tree, modules


def _module(pose, scale, shape, args, values):
    def arg(key):
        raw = re.search(rf"\b{key} = ([^,)]+)", args).group(1).strip()
        return values[raw] if raw in values else json.loads(raw)

    stretch = np.ones(3)
    if scale is not None:  # scale([v[0], v[1], 1]) or scale(v)
        scale = re.sub(r"(\w+)\[(\d)\]", lambda m: json.dumps(values[m.group(1)][int(m.group(2))]), scale)
        stretch = np.array(values[scale] if scale in values else json.loads(scale), float)
    if shape == "cube":
        assert "center = true" in args
        return "box", np.array(arg("size"), float) * stretch, pose
    if shape == "rotate_extrude":  # rotate_extrude() translate([R, 0]) circle(r = r): a torus
        big = re.search(r"translate\(\[(\w+), 0\]\)", args).group(1)
        return "torus", np.array([values[big], arg("r")]), pose
    if shape == "cylinder" and "r1 = " in args:
        assert "center = true" in args
        return "cone", np.array([arg("r1"), arg("r2"), arg("h")]), pose
    if shape == "cylinder":
        assert "center = true" in args
        r = arg("r")
        return "cylinder", np.array([r * stretch[0], r * stretch[1], arg("h") * stretch[2]]), pose
    if shape == "sphere":
        return "sphere", arg("r") * stretch, pose
    assert shape == "polyhedron"
    pts = np.array(json.loads(re.search(r"points = (\[.*?\]\])", args).group(1)))
    faces = np.array(json.loads(re.search(r"faces = (\[.*?\]\])", args).group(1)))
    return "polyhedron", (pts, faces), pose


def _block(lines: list[str], modules: dict):
    """(CSGTree of the statement at lines[0], the remaining lines)."""
    head, rest = lines[0], lines[1:]
    if m := re.fullmatch(r"(\w+)\(\);", head):
        return CSGTree.leaf(_primitive(*modules[m.group(1)])), rest
    op = re.fullmatch(r"(union|difference|intersection)\(\) \{", head).group(1)
    children = []
    while rest[0] != "}":
        child, rest = _block(rest, modules)
        children.append(child)
    return getattr(CSGTree, op)(*children), rest[1:]


def _primitive(kind, dims, pose):
    """The primitive a parsed module stands for (polyhedra: a 'supershape' with the pose's scale, shape unknown)."""
    if kind == "polyhedron":
        linear = pose[:3, :3]
        scale = np.linalg.norm(linear, axis=0)
        return Primitive(np.full(10, 2.0), pose[:3, 3], linear / scale, scale, "supershape")
    rot, t = pose[:3, :3], pose[:3, 3]
    assert np.allclose(pose[3], [0, 0, 0, 1]) and np.allclose(rot @ rot.T, np.eye(3), atol=1e-9)
    if kind == "box":
        return Primitive.from_template("box", t, dims / 2, rot)
    if kind == "cylinder":
        return Primitive.from_template("cylinder", t, [dims[0], dims[1], dims[2] / 2], rot)
    if kind == "cone":
        return Primitive(np.array([dims[1] / dims[0]]), t, rot, [dims[0], dims[0], dims[2] / 2], "cone")
    if kind == "torus":
        return Primitive(np.array([dims[1] / dims[0]]), t, rot, [dims[0]] * 3, "torus")
    return Primitive.from_template("sphere", t, dims, rot)


def _same_pose(a: Primitive, b: Primitive) -> None:
    np.testing.assert_allclose(a.translation, b.translation, atol=1e-8)
    np.testing.assert_allclose(a.matrix, b.matrix, atol=1e-8)
    np.testing.assert_allclose(a.scale, b.scale, rtol=1e-8)


# ------------------------------------------------------------------ parametric output
def test_parses_back_to_the_same_tree(part):
    text = scad_program(part)
    parsed, modules = parse_scad(text)
    assert parsed.expression().replace("supershape", "rounded_box") == part.expression().replace(":hole", "")
    for prim, back in zip(part.primitives(), parsed.primitives()):
        _same_pose(prim, back)
        if exact_kind(prim) is None:
            assert back.kind == "supershape"
        else:
            assert exact_kind(back) == exact_kind(prim) and np.array_equal(back.shape, prim.shape)


def test_cones_and_tori_are_parametric():
    """A countersunk plate with an O-ring groove: the cone is cylinder(r1, r2, h), the torus a rotate_extrude of
    a circle, and both parse back to the same primitives."""
    plate = Primitive.box([0, 0, 0], [6, 6, 1])
    sink = Primitive.cone([0, 0, 0.4], [0, 0, 1], 0.5, 1.1, 0.6, name="countersink")
    groove = Primitive.torus([0, 0, 0.5], [0, 0, 1], 2.2, 0.2, name="groove")
    tree = CSGTree.difference(plate, sink, groove).transformed(*POSE)
    text = scad_program(tree)
    assert "cylinder(r1 = cone_2_countersink_r1, r2 = cone_2_countersink_r2" in text
    assert "rotate_extrude() translate([torus_3_groove_R, 0]) circle(r = torus_3_groove_r)" in text
    assert "polyhedron(" not in text and "3 parametric" in text
    assert re.search(r"// cone 'countersink' r1=1\.10 r2=0\.50 h=0\.60", text)
    assert re.search(r"// torus 'groove' R=2\.20 r=0\.20", text)
    parsed, _ = parse_scad(text)
    for prim, back in zip(tree.primitives(), parsed.primitives()):
        assert back.kind == prim.kind
        _same_pose(prim, back)
        np.testing.assert_allclose(back.shape, prim.shape, rtol=1e-9)


def test_kinds_and_counts(part):
    text = scad_program(part)
    code = "\n".join(line for line in text.splitlines() if not line.lstrip().startswith("//"))
    assert [exact_kind(p) for p in part.primitives()] == ["box", "sphere", "sphere", "cylinder", "cylinder", None,
                                                          "cylinder"]
    assert code.count("cube(") == 1 and code.count("sphere(") == 2 and code.count("cylinder(") == 3
    assert code.count("polyhedron(") == 1 and code.count("multmatrix(") == 7
    assert code.count("scale(") == 2  # the ellipsoid and the elliptic cylinder
    assert "// 7 primitive(s): 6 parametric" in text
    for a, b in ("{}", "[]", "()"):
        depth = np.cumsum([1 if c == a else -1 if c == b else 0 for c in text])
        assert depth[-1] == 0 and depth.min() >= 0


def test_readable_names_and_dimension_comments(part):
    text = scad_program(part)
    for name in ("box_1_size", "sphere_2_r", "sphere_3_radii", "cylinder_4_hole_r", "cylinder_4_hole_h",
                 "cylinder_5_hole_pose", "rounded_box_6_pose", "cylinder_7_radii"):
        assert re.search(rf"^{name} = ", text, re.M), name
    centre = ", ".join(f"{v:.2f}" for v in part.primitives()[3].translation)
    assert f"// cylinder 'hole' r=0.30 h=2.00 at ({centre}), rotated " in text
    assert re.search(r"^// box 4\.00 x 3\.00 x 1\.00 at \(1\.00, 2\.00, 3\.00\), rotated [\d.]+ deg about", text, re.M)
    assert "// ellipsoid radii 0.40 x 0.30 x 0.20 at" in text
    assert "// elliptic cylinder rx=2.20 ry=1.60 h=2.00 at (1.00, 2.00, 3.00)" in text
    assert "// rounded_box half-extents 0.50 x 0.40 x 0.30 at" in text


def test_dimension_comments_follow_the_scale_of_the_part():
    small = scad_program(Primitive.cylinder([0, 0, 0.01], [0, 0, 1], 0.0025, 0.012))
    assert "// cylinder r=0.0025 h=0.0120 at (0.0000, 0.0000, 0.0100), axis (0.000, 0.000, 1.000)" in small


def test_polyhedron_geometry_and_clockwise_winding(part):
    """Free-form (and with parametric=False every) primitive: multmatrix * points is the world mesh, faces run
    clockwise seen from outside."""
    for parametric in (True, False):
        _, modules = parse_scad(scad_program(part, parametric=parametric, n_theta=32, n_phi=16))
        polys = [v for v in modules.values() if v[0] == "polyhedron"]
        prims = [p for p in part.primitives() if not parametric or exact_kind(p) is None]
        assert len(polys) == len(prims) == (1 if parametric else part.n_primitives)
        for prim, (_, (pts, faces), mat) in zip(prims, polys):
            world = pts @ mat[:3, :3].T + mat[:3, 3]
            verts, ref_faces = prim.to_mesh(32, 16)
            np.testing.assert_allclose(world, verts, atol=1e-6 * np.abs(verts).max())
            assert np.array_equal(faces[:, [0, 2, 1]], ref_faces)
            tri = world[faces]
            signed = np.einsum("ij,ij->i", tri[:, 0], np.cross(tri[:, 1], tri[:, 2])).sum() / 6
            assert signed == pytest.approx(-prim.to_trimesh(32, 16).volume, rel=1e-6)  # inward by right-hand rule


def test_single_primitive_and_errors(tmp_path):
    text = scad_program(Primitive.sphere([0, 0, 0], 1))
    assert text.count("sphere(r = sphere_1_r)") == 1 and "union" not in text
    assert parse_scad(text)[0].expression() == "sphere"
    with pytest.raises(ParameterError):
        scad_program("box")
    with pytest.raises(OutputError):
        export_scad(Primitive.sphere([0, 0, 0], 1), tmp_path / "missing" / "s.scad")
    path = export_scad(Primitive.sphere([0, 0, 0], 1), tmp_path / "s.scad")
    assert path.read_text() == text and [p.name for p in tmp_path.iterdir()] == ["s.scad"]


def test_exact_kind_needs_flat_exponents():
    assert exact_kind(Primitive.box([0, 0, 0], [1, 1, 1])) == "box"
    assert exact_kind(Primitive.box([0, 0, 0], [1, 1, 1], exponent=50)) == "box"
    assert exact_kind(Primitive.box([0, 0, 0], [1, 1, 1], exponent=20)) is None  # 1.1 % short of the cube
    assert exact_kind(Primitive.from_template("rounded_box")) is None
    box_params = Primitive.box([0, 0, 0], [1, 1, 1]).shape
    assert exact_kind(Primitive(box_params, kind="supershape")) == "box"  # the parameters decide, not the label


# ------------------------------------------------------------------ OpenSCAD itself
@pytest.mark.skipif(shutil.which("openscad") is None, reason="openscad is not installed")
def test_openscad_renders_the_mesh_volume(tmp_path):
    """OpenSCAD's render of the parametric program ($fn = 32) has the manifold mesh's volume."""
    import trimesh

    holes = [Primitive.cylinder([x, -0.5, 0], [0, 0, 1], 0.3, 2) for x in (-1.0, 0.5)]
    body = CSGTree.union(Primitive.box([0, 0, 0], [4, 3, 1]), Primitive.from_template("rounded_box", [1, 1, 0.5],
                                                                                        [0.6, 0.5, 0.4]))
    tree = CSGTree.difference(body, *holes).transformed(*POSE)
    scad = export_scad(tree, tmp_path / "plate.scad", n_theta=32, n_phi=16)
    stl = tmp_path / "plate.stl"
    subprocess.run(["openscad", "-o", str(stl), str(scad)], check=True, capture_output=True, timeout=120)
    rendered = trimesh.load(stl, force="mesh")
    # measured +0.13 % against the 128 x 64 mesh (whose exponent-100 box is 0.19 % short of the cube; the 32 x 16
    # mesh is 0.66 % short); OpenSCAD 2021.01, 1.2 s
    assert rendered.is_watertight
    assert rendered.volume == pytest.approx(mesh_of(tree).volume, rel=5e-3)


@pytest.mark.skipif(shutil.which("openscad") is None, reason="openscad is not installed")
def test_openscad_renders_cones_and_tori(tmp_path):
    """OpenSCAD's render of a plate minus a countersink and a groove has the manifold mesh's volume."""
    import trimesh

    plate = Primitive.box([0, 0, 0], [6, 6, 1])
    tree = CSGTree.difference(plate, Primitive.cone([0, 0, 0.4], [0, 0, 1], 0.5, 1.1, 0.6),
                              Primitive.torus([0, 0, 0.5], [0, 0, 1], 2.2, 0.2)).transformed(*POSE)
    scad = export_scad(tree, tmp_path / "sink.scad", n_theta=64, n_phi=32)
    stl = tmp_path / "sink.stl"
    subprocess.run(["openscad", "-o", str(stl), str(scad)], check=True, capture_output=True, timeout=120)
    rendered = trimesh.load(stl, force="mesh")
    # the volume is the check: OpenSCAD's own export of the posed groove leaves a few open edges after trimesh
    # merges its float32 vertices (unposed it is closed). Measured 34.503 against 34.432 for the 128 x 64 manifold
    # mesh (+0.21 %; 34.476 at 512 x 256, OpenSCAD at $fn = 128 34.500: the two facetings converge)
    assert rendered.volume == pytest.approx(mesh_of(tree).volume, rel=5e-3)
