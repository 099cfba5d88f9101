"""Patterns as design intent (csgfit.assemble.patterns): found among fitted siblings, snapped exact, written as one
pattern node (tree.json, OpenSCAD loop, build123d script), an unseen member completed only where nothing was seen."""
from __future__ import annotations

import json
import math
import re
import subprocess
import sys

import numpy as np
import pytest
import trimesh

from csgfit.assemble.patterns import find_patterns, group_patterns
from csgfit.assemble.snap import SnapConfig, snap_build, snap_tree
from csgfit.csg.evaluate import mesh_of
from csgfit.csg.primitives import Primitive
from csgfit.csg.serialize import dumps_tree_json, loads_tree_json
from csgfit.csg.tree import CSGTree
from csgfit.exchange.export import scad_program

SIGMA = 0.02  # mm, the test scans' noise
RNG = np.random.default_rng(7)


def _scan(tree, sigma=SIGMA, n=30000, seed=1):
    pts, _ = trimesh.sample.sample_surface(tree.to_trimesh(), n, seed=seed)
    return pts + np.random.default_rng(seed).normal(0.0, sigma, pts.shape)


def _flange(n=6, r_circle=30.0, missing=(), jitter=0.0, rng=None):
    """A disk with a bore and ``n`` bolt holes on a circle (slot 0 at angle 0.3 rad), some slots left out."""
    rng = rng or np.random.default_rng(0)
    holes = []
    for i in range(n):
        if i in missing:
            continue
        a = 0.3 + 2 * math.pi * i / n
        c = np.array([r_circle * math.cos(a), r_circle * math.sin(a), 4.0]) + [*rng.normal(0, jitter, 2), 0.0]
        holes.append(Primitive.cylinder(c, (0, 0, 1), 3.0 + rng.normal(0, jitter), 10.0))
    return CSGTree.difference(Primitive.cylinder((0, 0, 4), (0, 0, 1), 45.0, 8.0),
                              Primitive.cylinder((0, 0, 4), (0, 0, 1), 10.0, 10.0), *holes)


def _plate_grid(rows=3, cols=4, pitch=(12.0, 9.0), jitter=0.0, rng=None):
    rng = rng or np.random.default_rng(0)
    holes = [Primitive.cylinder((-20 + c * pitch[0] + rng.normal(0, jitter), -10 + r * pitch[1] + rng.normal(0, jitter),
                                 3.0), (0, 0, 1), 2.0, 8.0) for r in range(rows) for c in range(cols)]
    return CSGTree.difference(Primitive.box((0, 0, 3), (70, 50, 6)), *holes)


def test_bolt_circle_is_one_circular_pattern_on_the_bore_axis():
    pats = find_patterns(_flange(jitter=0.01), tol=0.1)
    assert len(pats) == 1
    p = pats[0]
    assert p.kind == "circular" and p.count == 6 and sorted(p.slots) == list(range(6))
    assert abs(math.degrees(p.step) - 60.0) < 1e-9 and abs(p.radius - 30.0) < 0.02
    assert np.allclose(p.origin[:2], 0.0, atol=0) and abs(abs(p.axis[2]) - 1.0) < 1e-12  # the bore's own axis
    for k, s in zip(p.members, p.slots):  # each ideal copy within the jitter of its member
        assert np.linalg.norm(p.member(s).translation - _flange(jitter=0.01).primitives()[k].translation) < 0.05


def test_a_grid_a_row_and_no_pattern():
    g = find_patterns(_plate_grid(jitter=0.01), tol=0.1)
    assert [(p.kind, p.shape) for p in g] == [("grid", (3, 4))]
    assert sorted(np.round([np.linalg.norm(v) for v in g[0].pitch], 1)) == [9.0, 12.0]
    row = find_patterns(_plate_grid(rows=1, cols=5), tol=0.1)
    assert [(p.kind, p.count) for p in row] == [("linear", 5)]
    # three equal holes at the corners of an isosceles triangle lie on some circle at equal steps: no pattern
    holes = [Primitive.cylinder(c, (0, 0, 1), 2.0, 8.0) for c in ((-20, 0, 3), (0, -8, 3), (20, 0, 3), (13, 17, 3))]
    assert find_patterns(CSGTree.difference(Primitive.box((0, 0, 3), (70, 50, 6)), *holes), tol=0.1) == []
    # unequal sizes are no pattern
    mixed = CSGTree.difference(Primitive.box((0, 0, 3), (70, 50, 6)),
                               *[Primitive.cylinder((x, 0, 3), (0, 0, 1), r, 8.0) for x, r in ((-20, 2), (0, 3), (20, 2))])
    assert find_patterns(mixed, tol=0.1) == []


def test_too_few_exact_members_are_no_pattern_node():
    """A grid whose fourth member's snap was refused: three corners prove nothing (any three points are three
    corners of some parallelogram), so no pattern node; a full grid of four is one."""
    res = _snapped(_plate_grid(rows=2, cols=2, jitter=0.01), _scan(_plate_grid(rows=2, cols=2)))
    (p,) = res.patterns
    assert p.kind == "grid" and p.evident() and not p.evident(p.slots[:3])
    assert group_patterns(res.tree, [p])[0].patterns()
    k = p.members[-1]
    undone = res.undo([k], "cost")  # as if its snap had cost too much
    tree, written = group_patterns(undone.tree, [p])
    assert written == [] and not tree.patterns()


def test_holes_seen_to_unequal_depths_are_one_pattern():
    """Bolt holes whose fits differ in length, axial position and radius (up to 8 %) are one circular pattern; the
    copies take the median radius and the axial span of all of them."""
    rng = np.random.default_rng(3)
    holes = []
    for i in range(5):
        a = 0.3 + 2 * math.pi * i / 5
        length, shift = rng.uniform(6.0, 12.0), rng.uniform(-2.0, 2.0)
        holes.append(Primitive.cylinder((30 * math.cos(a), 30 * math.sin(a), 4.0 + shift), (0, 0, 1),
                                        3.0 * (1 + rng.uniform(-0.04, 0.04)), length))
    tree = CSGTree.difference(Primitive.cylinder((0, 0, 4), (0, 0, 1), 45.0, 8.0),
                              Primitive.cylinder((0, 0, 4), (0, 0, 1), 10.0, 10.0), *holes)
    (p,) = find_patterns(tree, tol=0.05)
    assert p.kind == "circular" and p.count == 5 and p.on_axis
    radii = sorted(h.scale[0] for h in holes)
    assert p.base.scale[0] == radii[2]  # the median
    lo = min(h.translation[2] - h.scale[2] for h in holes)
    hi = max(h.translation[2] + h.scale[2] for h in holes)
    assert abs(p.base.translation[2] - p.base.scale[2] - lo) < 1e-9 and abs(p.base.translation[2] + p.base.scale[2] - hi) < 1e-9


def test_the_scanned_flange_completes_its_unseen_bolt_hole():
    """examples/flange_scanned.ply (six noisy views): three of its four bolt holes are fitted; the pattern finds the
    circle of four about the bore and completes the fourth, which the scan did not show as material."""
    from pathlib import Path

    from csgfit import fit_primitives

    fit = fit_primitives(Path(__file__).resolve().parents[2] / "examples" / "flange_scanned.ply", seed=0, threads=2)
    (pattern,) = fit.metrics["patterns"]
    assert pattern["kind"] == "circular" and pattern["count"] == 4 and len(pattern["completed"]) == 1
    assert fit.metrics["n_prims"] == 7 and fit.metrics["verdict"] == "good"
    ((node, _),) = fit.tree.patterns()
    centres = np.array([fit.tree.subtree(c).primitives()[0].translation for c in fit.tree.children(node)])
    gaps = np.linalg.norm(centres - np.roll(centres, 1, axis=0), axis=1)
    assert np.allclose(gaps, gaps[0], rtol=1e-9)  # four holes at exactly 90 degrees


def test_radial_slots_turn_with_the_pattern():
    boxes = [Primitive.box((20 * math.cos(a), 20 * math.sin(a), 3), (8, 2, 8),
                           trimesh.transformations.rotation_matrix(a, (0, 0, 1))[:3, :3]) for a in np.arange(5) * 2 * math.pi / 5]
    tree = CSGTree.difference(Primitive.cylinder((0, 0, 3), (0, 0, 1), 30, 6), *boxes)
    (p,) = find_patterns(tree, tol=0.1)
    assert p.kind == "circular" and p.count == 5
    for k, s in zip(p.members, p.slots):
        assert np.allclose(p.member(s).matrix, tree.primitives()[k].matrix, atol=1e-9)
    # the same boxes all pointing one way are not a circular pattern of them
    parallel = CSGTree.difference(Primitive.cylinder((0, 0, 3), (0, 0, 1), 30, 6),
                                  *[Primitive.box(b.translation, (8, 2, 8)) for b in boxes])
    assert not any(p.kind == "circular" for p in find_patterns(parallel, tol=0.1))


def _snapped(tree, points, **kw):
    return snap_tree(tree, points, noise_sigma=SIGMA, spacing=0.3, config=SnapConfig(grid=0.05, **kw))


def test_snapping_makes_the_members_exact_copies_and_groups_them():
    truth = _flange()
    res = _snapped(_flange(jitter=0.01), _scan(truth))
    assert len(res.patterns) == 1
    tree, written = group_patterns(res.tree, list(res.patterns))
    assert [p.count for p in written] == [6] and tree.n_primitives == truth.n_primitives
    ((node, pattern),) = tree.patterns()
    assert pattern["kind"] == "circular" and pattern["count"] == 6 and pattern["slots"] == list(range(6))
    members = [tree.subtree(c).primitives()[0] for c in tree.children(node)]
    assert len({tuple(np.round(m.scale, 12)) for m in members}) == 1  # one feature, six copies
    # the same solid as the ungrouped tree
    a, b = mesh_of(tree, n_theta=96, n_phi=48), mesh_of(res.tree, n_theta=96, n_phi=48)
    assert abs(a.volume - b.volume) <= 1e-9 * b.volume
    # tree.json: the pattern node round-trips (schema-valid) and equal trees stay equal
    doc = loads_tree_json(dumps_tree_json(tree))
    assert doc.tree == tree and doc.tree.patterns()[0][1] == json.loads(json.dumps(pattern))
    assert doc.tree != res.tree


def test_an_unseen_hole_is_completed_and_a_seen_gap_is_not():
    gap = _flange(missing=(2,))
    seen = _scan(gap)  # the disk seen where hole 2 would be: it is not there
    c = np.array([30 * math.cos(0.3 + 2 * math.pi * 2 / 6), 30 * math.sin(0.3 + 2 * math.pi * 2 / 6)])
    unseen = seen[np.linalg.norm(seen[:, :2] - c, axis=1) > 8.0]  # nothing seen around slot 2
    for points, completed in ((unseen, 1), (seen, 0)):
        res = _snapped(_flange(missing=(2,), jitter=0.01), points)
        tree, (p,) = group_patterns(res.tree, list(res.patterns), points, 3 * SIGMA)
        assert p.count == 6 and len(p.completed) == completed, (p.describe(), completed)
        assert tree.n_primitives == gap.n_primitives + completed
        assert ("completed" in p.describe()) == bool(completed)
        if completed:  # the copy stands where the hole was left out
            assert np.linalg.norm(p.member(p.completed[0]).translation[:2] - c) < 0.05
            assert "1 slot(s) empty" not in p.describe()
        else:
            assert "1 slot(s) empty" in p.describe()


def test_snap_build_writes_patterns_in_metrics_and_remeshes_identically():
    from csgfit.assemble.build import BuildResult, chamfer_to_scan

    truth = _flange()
    pts = _scan(truth)
    noisy = _flange(jitter=0.01)
    mesh = mesh_of(noisy, n_theta=64, n_phi=32)
    diag = float(np.linalg.norm(np.ptp(pts, axis=0)))
    build = BuildResult(noisy, mesh, {"cd_scan": chamfer_to_scan(mesh, pts, 20000, 0) / diag}, {})
    out = snap_build(build, pts, noise_sigma=SIGMA, spacing=0.3, config=SnapConfig(grid=0.05),
                     mesh_resolution=(64, 32))
    assert [p["count"] for p in out.metrics["patterns"]] == [6]
    assert out.tree.patterns() and np.array_equal(mesh_of(out.tree, n_theta=64, n_phi=32).vertices, out.mesh.vertices)
    assert all(0 <= s["primitive"] < out.tree.n_primitives for s in out.metrics["design_intent"]["snaps"])


def _pattern_tree():
    res = _snapped(_flange(jitter=0.01), _scan(_flange()))
    return group_patterns(res.tree, list(res.patterns))[0]


def test_scad_draws_a_pattern_as_one_module_in_a_loop():
    tree = _pattern_tree()
    text = scad_program(tree)
    assert text.count("module cylinder_") == 3  # disk, bore, one bolt hole
    assert "pattern_1_count = 6;" in text and "pattern_1_angle = 60;" in text
    assert re.search(r"for \(i = \[0 : pattern_1_count - 1\]\)\n\s+translate\(pattern_1_centre\) "
                     r"rotate\(a = i \* pattern_1_angle, v = pattern_1_axis\) translate\(-pattern_1_centre\) "
                     r"cylinder_3\(\);", text)
    # the loop's rotations reproduce every member (OpenSCAD's rotate(a, v) turns counter-clockwise about v)
    axis = np.array(json.loads(re.search(r"pattern_1_axis = (\[.*\]);", text).group(1)))
    centre = np.array(json.loads(re.search(r"pattern_1_centre = (\[.*\]);", text).group(1)))
    (node, _), = tree.patterns()
    members = [tree.subtree(c).primitives()[0].translation for c in tree.children(node)]
    for i, t in enumerate(members):
        R = trimesh.transformations.rotation_matrix(math.radians(60 * i), axis)[:3, :3]
        assert np.allclose(centre + R @ (members[0] - centre), t, atol=1e-9)


def test_build123d_script_rebuilds_the_solid_and_its_pattern_count_is_editable(tmp_path):
    pytest.importorskip("build123d")
    from csgfit.exchange.script import export_script

    tree = _pattern_tree()
    script = export_script(tree, tmp_path / "flange.py")
    text = script.read_text()
    assert "pattern_1_count = 6" in text and "circular(cylinder_3, pattern_1_axis" in text
    stl = tmp_path / "flange.stl"
    run = subprocess.run([sys.executable, str(script), str(stl)], capture_output=True, text=True, timeout=300,
                         cwd=tmp_path)
    assert run.returncode == 0, run.stderr[-2000:]
    exact = float(run.stdout.splitlines()[0].split("volume")[-1])
    built = trimesh.load(stl)
    truth = mesh_of(tree, n_theta=256, n_phi=128)
    assert abs(built.volume - truth.volume) <= 0.01 * truth.volume
    # the same solid, not only the same volume: the symmetric difference is under 1 % of it
    import manifold3d

    def man(m):
        return manifold3d.Manifold(manifold3d.Mesh(np.asarray(m.vertices, np.float32), np.asarray(m.faces, np.uint32)))

    a, b = man(built), man(truth)
    xor = (a - b).volume() + (b - a).volume()
    assert xor <= 0.01 * truth.volume
    # a designer's edit: five of the six holes
    edited = tmp_path / "five.py"
    edited.write_text(text.replace("pattern_1_count = 6", "pattern_1_count = 5"))
    run = subprocess.run([sys.executable, str(edited)], capture_output=True, text=True, timeout=300, cwd=tmp_path)
    assert run.returncode == 0, run.stderr[-2000:]
    hole = math.pi * 3.0 ** 2 * 8.0  # one bolt hole through the 8 mm disk (exact volumes, as the scripts print)
    assert abs(float(run.stdout.splitlines()[0].split("volume")[-1]) - exact - hole) <= 0.01 * hole


def test_pattern_nodes_must_be_unions_with_members():
    from csgfit.exceptions import ParameterError

    a, b = Primitive.sphere((0, 0, 0), 1.0), Primitive.sphere((3, 0, 0), 1.0)
    with pytest.raises(ParameterError):
        CSGTree.pattern_group([a], {"kind": "linear", "count": 2})
    with pytest.raises(ParameterError):
        CSGTree.from_dict({"op": "difference", "pattern": {"kind": "linear", "count": 2},
                           "children": [a.to_dict(), b.to_dict()]})
    node = CSGTree.pattern_group([a, b], {"kind": "linear", "count": 2})
    assert node.pattern(0) == {"kind": "linear", "count": 2} and CSGTree.from_dict(node.to_dict()) == node
