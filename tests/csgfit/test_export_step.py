"""STEP export: exact B-rep solids in OpenCASCADE, read back and measured against the mesh and the exact values.

Tolerances (measured on these trees, 128 x 64 meshes):

* STEP volume against the analytic volume: < 1e-6 relative where the tree has one (box, cylinder, sphere, cone, torus,
  ellipsoid, elliptic cylinder and their booleans are exact; OpenCASCADE's adaptive volume integration errs by
  < 5e-7); the B-spline rounded box against the supershape's exact volume: 1.5e-6.
* STEP volume against the manifold mesh of the same tree: 0.04 % to 0.20 % (the faceted cylinders and spheres
  lie inside the circles; the exponent-100 box is 0.05 % short of the cube); asserted < 0.5 %.
* Bounding boxes against the mesh's: up to 0.55 % of the diagonal (a rotated box's corners, rounded by
  3^(-1/100) in the supershape); asserted < 1 %.
"""
from __future__ import annotations

import math
import os
import sys

import numpy as np
import pytest

from csgfit.csg import CSGTree, mesh_of
from csgfit.exceptions import OutputError, ParameterError
from csgfit.csg.primitives import Primitive

if not os.environ.get("CI"):
    pytest.importorskip("OCP", reason="STEP export needs the cad extra (cadquery-ocp-novtk)")

from csgfit.exchange.step import export_step, primitive_solid, read_step, solid_check, tree_solid  # noqa: E402

POSE = ([0.95, 0.2, 0.1, -0.2], [1.0, 2.0, 3.0])  # an arbitrary rotation (normalised) and translation


def _cap(r: float, h: float) -> float:
    """Volume of a spherical cap of height h on a sphere of radius r."""
    return math.pi * h * h * (3 * r - h) / 3


def _plate():
    """4 x 3 x 1 box minus two through holes of radius 0.3."""
    holes = [Primitive.cylinder([x, -0.5, 0], [0, 0, 1], 0.3, 2) for x in (-1.0, 0.5)]
    return CSGTree.difference(Primitive.box([0, 0, 0], [4, 3, 1]), *holes), 12 - 2 * math.pi * 0.09


def _union():
    """Cube of side 2, a cylinder along x half inside it, a sphere whose cap dips into its top face."""
    tree = CSGTree.union(Primitive.box([0, 0, 0], [2, 2, 2]), Primitive.cylinder([1.5, 0, 0], [1, 0, 0], 0.5, 2),
                         Primitive.sphere([0, 0, 1.2], 0.8))
    exact = 8 + math.pi * 0.25 * 1.5 + 4 / 3 * math.pi * 0.8 ** 3 - _cap(0.8, 0.6)
    return tree, exact


def _intersection():
    """Cube of side 2 intersected with a sphere of radius 1.3: the sphere less six caps of height 0.3."""
    tree = CSGTree.intersection(Primitive.box([0, 0, 0], [2, 2, 2]), Primitive.sphere([0, 0, 0], 1.3))
    return tree, 4 / 3 * math.pi * 1.3 ** 3 - 6 * _cap(1.3, 0.3)


def _elliptic():
    """Elliptic cylinder (radii 1, 0.5, height 2) with an ellipsoid half sunk into its top."""
    tree = CSGTree.union(Primitive.from_template("cylinder", [0, 0, 0], [1, 0.5, 1]),
                         Primitive.from_template("sphere", [0, 0, 1], [0.8, 0.5, 0.3]))
    return tree, 2 * math.pi * 0.5 + 0.5 * 4 / 3 * math.pi * 0.8 * 0.5 * 0.3


def _freeform():
    """A rounded box (n = 8 superellipsoid, a free-form supershape) with a hole along z."""
    body = Primitive.from_template("rounded_box", [0, 0, 0], [2, 1.5, 1])
    return CSGTree.difference(body, Primitive.cylinder([0, 0, 0], [0, 0, 1], 0.5, 3)), None


def _countersunk():
    """Disc (radius 2, height 1) minus a cone through it: radius 0.85 at the bottom face, 0.55 at the top."""
    cone = Primitive.cone([0, 0, 0], [0, 0, 1], 1.0, 0.4, 2.0)
    tree = CSGTree.difference(Primitive.cylinder([0, 0, 0], [0, 0, 1], 2.0, 1.0), cone)
    return tree, 4 * math.pi - math.pi / 3 * (0.85 ** 2 + 0.85 * 0.55 + 0.55 ** 2)


def _grooved():
    """4 x 4 x 1 plate minus a torus (R 1.2, r 0.2) centred on its top face: half the torus removed."""
    ring = Primitive.torus([0, 0, 0.5], [0, 0, 1], 1.2, 0.2)
    return CSGTree.difference(Primitive.box([0, 0, 0], [4, 4, 1]), ring), 16 - math.pi ** 2 * 1.2 * 0.04


TREES = {"plate": _plate, "union": _union, "intersection": _intersection, "elliptic": _elliptic,
         "freeform": _freeform, "countersunk": _countersunk, "grooved": _grooved}


@pytest.fixture(scope="module", params=sorted(TREES))
def case(request, tmp_path_factory):
    tree, exact = TREES[request.param]()
    tree = tree.transformed(*POSE)
    path = export_step(tree, tmp_path_factory.mktemp("step") / f"{request.param}.step")
    return request.param, tree, exact, path, solid_check(read_step(path))


def test_step_reads_back_as_one_valid_solid(case):
    name, tree, exact, path, check = case
    assert check.n_solids == 1 and check.valid and check.closed and check.ok, name
    assert [p.name for p in path.parent.iterdir()] == [path.name]  # written atomically: no temporary left


def test_step_volume_and_box_match_mesh_and_exact(case):
    name, tree, exact, path, check = case
    mesh = mesh_of(tree)
    assert check.volume == pytest.approx(mesh.volume, rel=5e-3), name
    if exact is not None:
        assert check.volume == pytest.approx(exact, rel=1e-6), name
    diag = float(np.linalg.norm(mesh.bounds[1] - mesh.bounds[0]))
    assert np.abs(check.bbox - mesh.bounds).max() < 0.01 * diag, name


@pytest.mark.parametrize("prim", [Primitive.cone([1, 2, 3], [0.3, 0.2, 1.0], 1.5, 0.5, 2.0),
                                  Primitive.cone([0, 0, 0], [1, 0, 0], 1.0, 0.0, 3.0),
                                  Primitive.torus([1, 0, 0], [0.2, 1.0, 0.1], 3.0, 0.7)], ids=str)
def test_cones_and_tori_are_exact_solids(prim):
    """Cones (frustum and sharp) and tori are OpenCASCADE's analytic solids with the exact volume."""
    check = solid_check(primitive_solid(prim))
    assert check.ok and check.volume == pytest.approx(prim.volume(), rel=1e-6)
    mesh = prim.to_trimesh()
    assert np.abs(check.bbox - mesh.bounds).max() < 0.01 * float(np.linalg.norm(np.ptp(mesh.bounds, axis=0)))


def test_step_box_corners_are_exact():
    """The plate's bounding box is that of the exact rotated box (the holes stay inside it)."""
    tree, _ = _plate()
    tree = tree.transformed(*POSE)
    box = tree.primitives()[0]
    corners = box.to_world(np.array(np.meshgrid([-1, 1], [-1, 1], [-1, 1])).reshape(3, -1).T)
    check = solid_check(tree_solid(tree))
    np.testing.assert_allclose(check.bbox, [corners.min(0), corners.max(0)], atol=1e-6)


def test_bspline_rounded_box_is_close_to_exact_volume():
    prim = Primitive.from_template("rounded_box", [0.5, 0, 0], [2, 1.5, 1], POSE[0])
    check = solid_check(primitive_solid(prim))
    assert check.ok
    assert check.volume == pytest.approx(prim.volume(), rel=1e-5)  # measured 1.5e-6; the 128 x 64 mesh: 1.6e-3
    assert prim.to_trimesh().volume == pytest.approx(prim.volume(), rel=3e-3)


def test_faceted_freeform_matches_its_mesh(tmp_path):
    """freeform="faceted": the supershape mesh's triangles as planar faces (a coarse grid, 256 faces, keeps it fast)."""
    tree, _ = _freeform()
    tree = tree.transformed(*POSE)
    path = export_step(tree, tmp_path / "faceted.stp", freeform="faceted", n_theta=16, n_phi=8)
    check = solid_check(read_step(path))
    assert check.ok
    mesh = mesh_of(tree, n_theta=16, n_phi=8)
    # measured 2.2e-3: the 16-gon hole of the mesh against the exact round hole of the STEP solid
    assert check.volume == pytest.approx(mesh.volume, rel=4e-3)


def test_disjoint_union_is_a_compound_of_valid_solids(tmp_path):
    tree = CSGTree.union(Primitive.box([0, 0, 0], [1, 1, 1]), Primitive.sphere([3, 0, 0], 0.5))
    check = solid_check(read_step(export_step(tree, tmp_path / "two.step")))
    assert check.n_solids == 2 and check.valid and not check.ok
    assert check.volume == pytest.approx(1 + 4 / 3 * math.pi * 0.125, rel=1e-6)


def test_step_errors(tmp_path, monkeypatch):
    empty = CSGTree.difference(Primitive.box([0, 0, 0], [1, 1, 1]), Primitive.box([0, 0, 0], [2, 2, 2]))
    with pytest.raises(OutputError, match="empty"):
        export_step(empty, tmp_path / "empty.step")
    with pytest.raises(OutputError, match="does not exist"):
        export_step(Primitive.sphere([0, 0, 0], 1), tmp_path / "missing" / "s.step")
    with pytest.raises(OutputError, match="extension"):
        export_step(Primitive.sphere([0, 0, 0], 1), tmp_path / "s.stl")
    with pytest.raises(ParameterError, match="freeform"):
        export_step(Primitive.sphere([0, 0, 0], 1), tmp_path / "s.step", freeform="nurbs")
    with pytest.raises(ParameterError, match="CSGTree or Primitive"):
        export_step("box", tmp_path / "s.step")
    with pytest.raises(OutputError, match="str or PathLike"):
        export_step(Primitive.sphere([0, 0, 0], 1), 5)
    monkeypatch.setitem(sys.modules, "OCP.BRepPrimAPI", None)  # as if the cad extra were not installed
    with pytest.raises(OutputError, match=r"csgfit\[cad\]"):
        export_step(Primitive.sphere([0, 0, 0], 1), tmp_path / "s.step")
    assert list(tmp_path.iterdir()) == []


def test_occ_is_imported_lazily():
    """No module-level OCP import in csgfit.exchange.step or csgfit.exchange.export (``import csgfit`` stays fast)."""
    import ast
    import inspect

    from csgfit.exchange import export, step

    for module in (step, export):
        tree = ast.parse(inspect.getsource(module))
        top = [n for n in tree.body if isinstance(n, (ast.Import, ast.ImportFrom))]
        names = [a.name for n in top for a in n.names] + [n.module or "" for n in top if isinstance(n, ast.ImportFrom)]
        assert not any(name.startswith("OCP") for name in names), module.__name__


def _half_spaces() -> CSGTree:
    """Three half-space boxes of a convex-hull fit (InverseCSG double_torus). The first two have side faces 5e-5
    apart at a 1e-6 rad tilt, on which OpenCASCADE 8.0's Common goes wrong: 1042 for the two (mesh: 2257;
    Monte Carlo: 2315), an empty solid for all three (mesh: 1286)."""
    half = 22.969029634035902
    poses = [([0.000332863223900939, 22.413492143985767, -0.0006599642609539276],
              [0.5000005218122715, 0.4999994781871838, -0.49999886191295906, 0.5000011380844502]),
             ([0.0003812107304588848, -22.413483468383372, -0.0006765369072537093],
              [0.5000007836686735, -0.49999921633009836, 0.499998754066393, 0.5000012459305023]),
             ([0.008347888677309947, 16.95833288028864, -12.550255240121935],
              [0.6314987609532733, 0.31813411466625324, -0.31837318066562886, 0.631378268419852])]
    return CSGTree.intersection(*[Primitive.box(t, [2 * half] * 3, q) for t, q in poses])


def test_boolean_on_nearly_coincident_faces_is_built_again_clipped(tmp_path):
    """The plain build disagrees with the mesh; with every box first clipped to the mesh's box (plus a margin)
    the nearly coincident far faces are gone and the second build is right."""
    tree = _half_spaces()
    mesh = mesh_of(tree)
    check = solid_check(read_step(export_step(tree, tmp_path / "hull.step")))
    # measured +3.7 %: the mesh's exponent-100 boxes lose 1.9 % of their half-size (0.4) at the hull's corners
    assert check.ok and check.volume == pytest.approx(mesh.volume, rel=0.05)


def test_boolean_that_stays_wrong_is_written_faceted_with_a_warning(tmp_path):
    """Two of the boxes alone: their thin slab's far faces are part of the result, so neither clipping nor fuzzy
    booleans get it right; the solid of the tree's mesh is written instead, with a warning (or, should a later
    OpenCASCADE get it right, the exact solid)."""
    import warnings

    from csgfit.exceptions import ExportWarning

    tree = CSGTree.intersection(*_half_spaces().primitives()[:2])
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        path = export_step(tree, tmp_path / "slab.step", n_theta=32, n_phi=16)  # a coarse mesh: a quick fallback
    check = solid_check(read_step(path))
    faceted = [w for w in caught if issubclass(w.category, ExportWarning)]
    # exact (the fuzzy rebuild, measured +3.9 % against the mesh of the exponent-100 half-space boxes, whose
    # rounded corners the mesh has) or faceted (the mesh itself)
    mesh = mesh_of(tree, n_theta=32, n_phi=16) if faceted else mesh_of(tree)
    assert check.ok and check.volume == pytest.approx(mesh.volume, rel=1e-4 if faceted else 0.05)
    assert not faceted or "written as the faceted solid of its mesh" in str(faceted[0].message)


@pytest.mark.slow
def test_solid_that_disagrees_with_its_mesh_is_replaced_by_the_mesh_solid(tmp_path, monkeypatch):
    """An exact solid that disagrees with the tree's mesh is not written: the mesh's faceted solid is, with an
    ExportWarning (here the mesh is made 10 % larger, so every exact rebuild disagrees)."""
    from csgfit.exceptions import ExportWarning

    evaluate = sys.modules["csgfit.csg.evaluate"]
    true_mesh_of = evaluate.mesh_of
    monkeypatch.setattr(evaluate, "mesh_of", lambda tree, **kw: true_mesh_of(tree, **kw).apply_scale(1.1))
    with pytest.warns(ExportWarning, match="exact booleans failed .* written as the faceted solid"):
        path = export_step(_plate()[0], tmp_path / "plate.step", n_theta=32, n_phi=16)
    mesh = evaluate.mesh_of(_plate()[0], n_theta=32, n_phi=16)
    assert solid_check(read_step(path)).volume == pytest.approx(mesh.volume, rel=1e-6)
    assert export_step(_plate()[0], tmp_path / "exact.step", verify=False).is_file()


def test_invalid_bspline_falls_back_to_faceted(monkeypatch):
    from csgfit.exchange import step

    def fail(prim, n_theta, n_phi):
        raise OutputError("OpenCASCADE built an invalid solid")

    monkeypatch.setattr(step, "_bspline_solid", fail)
    prim = Primitive.from_template("rounded_box", [0, 0, 0], [1, 1, 1])
    check = solid_check(primitive_solid(prim, n_theta=16, n_phi=8))
    assert check.ok and check.volume == pytest.approx(prim.to_trimesh(16, 8).volume, rel=1e-9)


def test_cli_step_output_of_a_fit_is_one_valid_solid(tmp_path):
    from pathlib import Path

    from csgfit.cli import main

    example = Path(__file__).resolve().parents[2] / "examples" / "plate_holes.ply"
    out = tmp_path / "part.step"
    assert main([str(example), "-o", str(tmp_path / "tree.json"), "--step", str(out), "--threads", "1", "-q"]) == 0
    check = solid_check(read_step(out))
    assert check.ok and check.n_solids == 1
    assert main([str(example), "-o", str(tmp_path / "t2.json"), "--step", str(tmp_path / "part.stl"), "-q"]) == 5
    assert not (tmp_path / "t2.json").exists()


def test_shape_mesh_of_a_step_file_is_watertight_with_the_solid_volume(tmp_path):
    from csgfit.exchange.step import shape_mesh

    tree = CSGTree.difference(Primitive.box([0, 0, 0], [40, 30, 10]),
                              Primitive.cylinder([5, 0, 0], [0, 0, 1], 6.0, 30.0))
    path = export_step(tree, tmp_path / "plate.step")
    shape = read_step(path)
    mesh = shape_mesh(shape)
    exact = 40 * 30 * 10 - math.pi * 36 * 10
    assert mesh.is_watertight and mesh.volume == pytest.approx(solid_check(shape).volume, rel=2e-3)
    assert mesh.volume == pytest.approx(exact, rel=2e-3)
    assert np.allclose(mesh.bounds, [[-20, -15, -5], [20, 15, 5]], atol=1e-6)
