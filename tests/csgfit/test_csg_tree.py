"""CSGTree structure, manifold evaluation against closed forms, inside tests, tree.json round trips."""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from csgfit.csg import (CSGTree, FitStats, InputSummary, dumps_tree_json, evaluate, load_schema, mesh_of,
                        read_tree_json, write_tree_json)
from csgfit.exceptions import CsgfitError, InputFileError, ParameterError, TreeFormatError
from csgfit.csg.primitives import Primitive


def _box(c, size, **kw):
    return Primitive.box(c, size, **kw)


@pytest.fixture(scope="module")
def bracket() -> CSGTree:
    """A nested tree using all three operations, rotated off the axes."""
    base = CSGTree.union(_box([0, 0, 0], [4, 2, 1], name="base"), _box([-1.5, 0, 1], [1, 2, 3], name="wall"))
    holes = CSGTree.union(Primitive.cylinder([1, 0, 0], [0, 0, 1], 0.4, 2, name="h1"),
                          Primitive.cylinder([-1.5, 0, 1.5], [1, 0, 0], 0.3, 2, name="h2"))
    rounded = CSGTree.intersection(base, Primitive.sphere([0, 0, 0.5], 2.6))
    tree = CSGTree.difference(rounded, holes)
    return tree.with_fit([FitStats(100 + i, 0.01 * i, 0.9) for i in range(tree.n_primitives)]).transformed(
        [0.9, 0.1, -0.3, 0.2], [5.0, -2.0, 1.0])


# ------------------------------------------------------------------ structure
def test_structure_preorder_and_order_attrs(bracket):
    g = bracket.graph
    assert bracket.root == 0 and bracket.op(0) == "difference"
    assert bracket.n_primitives == 5 and bracket.depth == 3 and len(bracket) == 9
    assert [p.name for p in bracket.primitives()] == ["base", "wall", "", "h1", "h2"]
    assert bracket.leaves() == [3, 4, 5, 7, 8]
    assert sorted(g.nodes) == list(range(len(bracket)))
    for n in g:
        orders = [g.edges[n, c]["order"] for c in bracket.children(n)]
        assert orders == list(range(len(orders)))
    assert bracket.expression() == ("difference(intersection(union(box:base, box:wall), sphere), "
                                    "union(cylinder:h1, cylinder:h2))")
    assert [s.points for s in bracket.fit_stats()] == [100, 101, 102, 103, 104]


def test_builders_single_and_empty_operands():
    b = _box([0, 0, 0], [1, 1, 1])
    assert CSGTree.union(b) == CSGTree.leaf(b)
    assert CSGTree.difference(CSGTree.leaf(b)) == CSGTree.leaf(b)
    with pytest.raises(ParameterError):
        CSGTree.union()
    with pytest.raises(ParameterError):
        CSGTree.leaf("box")
    assert CSGTree.from_dict(CSGTree.union(b, b).to_dict()) == CSGTree.union(b, b)
    assert CSGTree.union(b, b) != CSGTree.intersection(b, b)


# ------------------------------------------------------------------ volumes against closed forms
def test_box_minus_through_hole_volume():
    a, b, c, r = 4.0, 3.0, 2.0, 0.6
    tree = CSGTree.difference(_box([0, 0, 0], [a, b, c]), Primitive.cylinder([0.3, -0.2, 0], [0, 0, 1], r, 3 * c))
    exact = a * b * c - np.pi * r * r * c
    assert evaluate(tree).volume() == pytest.approx(exact, rel=0.005)
    assert mesh_of(tree).is_watertight


def test_union_and_intersection_volumes():
    b1, b2 = _box([0, 0, 0], [2, 2, 2]), _box([1, 0.5, 0], [2, 2, 2])  # overlap 1 x 1.5 x 2
    assert evaluate(CSGTree.union(b1, b2)).volume() == pytest.approx(16 - 3, rel=0.005)
    assert evaluate(CSGTree.intersection(b1, b2)).volume() == pytest.approx(3, rel=0.005)
    far = _box([10, 0, 0], [1, 2, 3])
    assert evaluate(CSGTree.union(b1, far)).volume() == pytest.approx(8 + 6, rel=0.005)
    s = Primitive.sphere([0.2, 0, 0], 0.7)  # inside b1
    assert evaluate(CSGTree.intersection(b1, s)).volume() == pytest.approx(4 / 3 * np.pi * 0.343, rel=0.005)
    # a half sphere: sphere cut by a box through its centre
    half = CSGTree.intersection(Primitive.sphere([0, 0, 0], 1.0), _box([0, 0, 1], [3, 3, 2]))
    assert evaluate(half).volume() == pytest.approx(2 / 3 * np.pi, rel=0.005)


def test_empty_result_is_valid_and_handled():
    import manifold3d

    tree = CSGTree.difference(_box([0, 0, 0], [1, 1, 1]), _box([0, 0, 0], [2, 2, 2]))
    solid = evaluate(tree)
    assert solid.status() == manifold3d.Error.NoError and solid.is_empty()
    mesh = mesh_of(tree)
    assert mesh.vertices.shape == (0, 3) and mesh.faces.shape == (0, 3)
    with pytest.raises(CsgfitError, match="empty"):
        mesh_of(tree, allow_empty=False)
    disjoint = CSGTree.intersection(_box([0, 0, 0], [1, 1, 1]), _box([5, 0, 0], [1, 1, 1]))
    assert evaluate(disjoint).is_empty()


# ------------------------------------------------------------------ inside tests
def test_evaluated_mesh_is_solid_by_the_full_test_too(bracket, tmp_path):
    """mesh_of tells is_solid that manifold3d's output is a solid when merging its vertices merges none: the full
    test agrees, on the bracket, on two boxes touching along a face (coincident vertices, the case a reader's merge
    breaks) and after the mesh changed in place (the shortcut is dropped)."""
    from csgfit.csg.evaluate import _is_solid, is_solid

    touching = CSGTree.union(_box([0, 0, 0], [2, 2, 2]), _box([2.0, 0, 0], [2, 2, 2]))
    for tree in (bracket, touching):
        m = mesh_of(tree)
        assert is_solid(m) == _is_solid(m)
    m = mesh_of(bracket)
    assert is_solid(m)
    f = np.array(m.faces)
    f[0] = f[0, ::-1]
    m.faces = f  # one face turned over: no longer consistently wound
    assert is_solid(m) == _is_solid(m) is False


def test_contains_agrees_with_manifold_mesh(bracket):
    import open3d as o3d

    mesh = mesh_of(bracket)
    assert mesh.is_watertight
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.core.Tensor(mesh.vertices.astype(np.float32)),
                        o3d.core.Tensor(mesh.faces.astype(np.uint32)))
    lo, hi = mesh.bounds
    pts = np.random.default_rng(0).uniform(lo - 0.2, hi + 0.2, (30_000, 3))
    occ = scene.compute_occupancy(o3d.core.Tensor(pts.astype(np.float32))).numpy() > 0.5
    inside = bracket.contains(pts)
    assert 0.1 < inside.mean() < 0.9  # the test points are informative
    assert np.mean(inside == occ) >= 0.995
    assert np.array_equal(bracket.inside_outside(pts) >= 0, inside)
    assert bracket.contains(pts.reshape(100, 300, 3)).shape == (100, 300)


# ------------------------------------------------------------------ tree.json
def _write(bracket, path: Path, **extra) -> Path:
    pts = np.random.default_rng(1).normal(size=(50, 3))
    return write_tree_json(path, bracket, input=InputSummary.from_points(pts, "/data/scan.ply"),
                           metrics={"cd": 0.00123456789123, "iou": float("nan"), "seconds": {"fit": 1.5}},
                           pipeline={"name": "default", "config": {"fit": {"refine_steps": 60}}}, seed=7, **extra)


def test_shipped_schema_is_a_valid_draft_2020_12_schema():
    """Writers and readers build their validator without this check (a cost of every process): it is here."""
    import jsonschema

    jsonschema.Draft202012Validator.check_schema(load_schema())


def test_tree_json_round_trip(bracket, tmp_path):
    import jsonschema

    path = _write(bracket, tmp_path / "tree.json")
    doc = json.loads(path.read_text())
    jsonschema.Draft202012Validator(load_schema()).validate(doc)
    assert doc["format"] == "csgfit.tree" and doc["version"] == 2 and doc["seed"] == 7
    assert doc["input"]["file"] == "scan.ply" and doc["input"]["n_points"] == 50
    assert doc["metrics"] == {"cd": 0.00123456789, "iou": None, "seconds": {"fit": 1.5}}
    loaded = read_tree_json(path)
    assert loaded.tree == bracket and loaded.seed == 7 and loaded.pipeline_name == "default"
    # byte-identical when re-written, and identical to a fresh write of the same inputs
    write_tree_json(tmp_path / "again.json", loaded)
    assert (tmp_path / "again.json").read_bytes() == path.read_bytes()
    assert _write(bracket, tmp_path / "fresh.json").read_bytes() == path.read_bytes()
    # re-meshing the loaded tree gives exactly the mesh of the tree that was written
    m0, m1 = mesh_of(bracket), mesh_of(loaded.tree)
    assert np.array_equal(m0.vertices, m1.vertices) and np.array_equal(m0.faces, m1.faces)
    assert not list(tmp_path.glob(".*tmp*"))


def test_version_1_tree_json_still_reads(bracket, tmp_path):
    """A version-1 file (no cone / torus, no "dims") reads back to the same tree."""
    doc = json.loads(_write(bracket, tmp_path / "v2.json").read_text())
    doc["version"] = 1

    def strip(node):
        node.pop("dims", None)
        for child in node.get("children", []):
            strip(child)

    strip(doc["tree"])
    (tmp_path / "v1.json").write_text(json.dumps(doc))
    assert read_tree_json(tmp_path / "v1.json").tree == bracket


def test_cone_and_torus_round_trip(tmp_path):
    """Cone and torus leaves (version 2) write their parameter and dimensions and read back bit-exact."""
    cone = Primitive.cone([1.0, 2.0, 3.0], [0.0, 1.0, 0.2], 2.0, 0.5, 4.0, name="countersink")
    ring = Primitive.torus([0.0, 0.0, 1.0], [0.0, 0.0, 1.0], 4.0, 1.0)
    tree = CSGTree.difference(CSGTree.union(cone, ring), Primitive.cylinder([1, 2, 3], [0, 1, 0.2], 0.3, 9.0))
    path = tmp_path / "t.json"
    write_tree_json(path, tree)
    doc = json.loads(path.read_text())
    leaves = doc["tree"]["children"][0]["children"]
    assert leaves[0]["params"] == {"taper": 0.25} and leaves[1]["params"] == {"tube": 0.25}
    assert leaves[0]["dims"] == pytest.approx({"radius_bottom": 2.0, "radius_top": 0.5, "height": 4.0})
    assert leaves[1]["dims"] == pytest.approx({"major_radius": 4.0, "minor_radius": 1.0})
    assert read_tree_json(path).tree == tree


def test_tree_json_is_sorted_and_deterministic(bracket):
    text = dumps_tree_json(bracket)
    doc = json.loads(text)
    assert list(doc) == sorted(doc)
    assert text == dumps_tree_json(bracket) and text.endswith("}\n")



@pytest.mark.parametrize("mutate, word", [
    (lambda s: s[: len(s) // 2], "not valid JSON"),
    (lambda s: "[1, 2]", "top level"),
    (lambda s: s.replace('"csgfit.tree"', '"other"'), "format"),
    (lambda s: s.replace('"version": 2', '"version": 3'), "version 3"),
    (lambda s: s.replace('"op": "difference"', '"op": "xor"'), "tree/op"),
    (lambda s: s.replace('"n1": 100.0', '"n1": -3', 1), "n1"),
    (lambda s: s.replace('"scale"', '"scales"', 1), "scale"),
    (lambda s: s.replace('"type": "box"', '"type": "pyramid"', 1), "type"),
    (lambda s: s.replace('"type": "box"', '"type": "torus"', 1), "params"),
    (lambda s: s.replace('"quaternion": [', '"quaternion": [0.0, ', 1), "quaternion"),
    (lambda s: s.replace('"seed": 7', '"seed": "seven"'), "seed"),
    (lambda s: s.replace('"cd": 0.00123456789', '"cd": NaN'), "NaN"),
])
def test_malformed_tree_json_raises_one_line(bracket, tmp_path, mutate, word):
    good = _write(bracket, tmp_path / "good.json").read_text()
    bad = tmp_path / "bad.json"
    bad.write_text(mutate(good))
    with pytest.raises(TreeFormatError) as info:
        read_tree_json(bad)
    msg = str(info.value)
    assert "\n" not in msg and word in msg and "bad.json" in msg and len(msg) <= 240


def test_zero_quaternion_and_missing_file(bracket, tmp_path):
    good = _write(bracket, tmp_path / "good.json").read_text()
    doc = json.loads(good)
    doc["tree"]["children"][1]["children"][0]["pose"]["quaternion"] = [0, 0, 0, 0]
    (tmp_path / "q.json").write_text(json.dumps(doc))
    with pytest.raises(TreeFormatError, match="quaternion"):
        read_tree_json(tmp_path / "q.json")
    with pytest.raises(InputFileError):
        read_tree_json(tmp_path / "missing.json")
    (tmp_path / "bin.json").write_bytes(b"\xff\xfe\x00")
    with pytest.raises(TreeFormatError, match="UTF-8"):
        read_tree_json(tmp_path / "bin.json")
