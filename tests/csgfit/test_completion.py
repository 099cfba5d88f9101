"""csgfit.assemble.completion and the pipeline on one-sided captures: half a can is a whole cylinder, two or three
faces of a box are the box, the plane it stands on is taken away and closes its bottom."""
from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import trimesh

from csgfit.assemble.completion import complete, object_points, one_sidedness
from csgfit.segmentation import segment
from csgfit.synthetic.depth_camera import depth_camera_preset, depth_capture

CAPTURES = Path(__file__).resolve().parents[3] / "shared" / "captures"
CAN = trimesh.creation.cylinder(radius=0.035, height=0.12, sections=96)
BOX = trimesh.creation.box(extents=[0.16, 0.07, 0.22])


def _capture(mesh, seed=0, **kw):
    cfg = depth_camera_preset("depth_camera", size=float(np.linalg.norm(mesh.extents)), range_m=0.6, **kw)
    return depth_capture(mesh, cfg, seed=seed)


def test_one_sidedness_tells_a_view_from_a_closed_surface():
    pts, faces = trimesh.sample.sample_surface(trimesh.creation.icosphere(4), 20000, seed=0)
    n = trimesh.creation.icosphere(4).face_normals[faces]
    assert one_sidedness(n) < 0.05
    assert 0.4 < one_sidedness(n[pts[:, 2] > 0]) < 0.6  # a hemisphere: mean normal 0.5


@pytest.mark.parametrize("seed", [0, 1])
def test_a_seen_can_is_its_whole_cylinder(seed):
    cap = _capture(CAN, seed=seed, support=False)
    seg = segment(cap.points, None, seed=0)
    assert one_sidedness(seg.normals) > 0.3
    best = complete(seg)[0]
    assert best.kind == "cylinder" and best.explained > 0.85
    dims = best.primitive.dimensions()
    assert dims["radius"] == pytest.approx(0.035 * cap.scale, rel=0.06)
    assert dims["height"] == pytest.approx(0.12 * cap.scale, rel=0.08)
    assert any("seen arc" in a for a in best.assumptions)


def test_two_or_three_faces_are_the_box_and_the_floor_closes_it():
    cap = _capture(BOX, seed=2, support=True)
    seg = segment(cap.points, None, seed=0)
    idx, support = object_points(seg)
    assert support is not None and len(idx) < len(seg.points)  # the floor taken away
    on_floor = np.abs(seg.points[idx] @ support[0] - support[1]) < 0.002
    assert on_floor.mean() < 0.05
    best = complete(seg)[0]
    assert best.kind == "box" and best.explained > 0.85
    d = best.primitive.dimensions()
    got = np.sort([d["size_x"], d["size_y"], d["size_z"]])
    np.testing.assert_allclose(got, np.sort(BOX.extents) * cap.scale, rtol=0.12)


def test_the_pipeline_returns_the_completed_can_as_partial(tmp_path):
    from csgfit import fit_primitives
    from csgfit.csg.serialize import read_tree_json

    cap = _capture(CAN, seed=3)
    fit = fit_primitives(cap.points, seed=0, threads=1)
    m = fit.metrics
    assert m["n_prims"] <= 2 and m["verdict"] == "partial" and not m["fallback"]
    main = max(fit.primitives, key=lambda p: float(np.prod(p.scale)))
    assert main.kind == "cylinder"
    assert m["completion"]["kind"] == "cylinder" and m["completion"]["assumptions"]
    fit.save(tmp_path / "tree.json")  # schema-checked when written and read
    saved = read_tree_json(tmp_path / "tree.json").metrics["completion"]
    assert {k: saved[k] for k in ("kind", "assumptions", "verdict")} == \
        {k: m["completion"][k] for k in ("kind", "assumptions", "verdict")}
    assert saved["scan_to_fit"] == pytest.approx(m["completion"]["scan_to_fit"], rel=1e-8)


@pytest.mark.parametrize("completes", [True, False])
def test_a_wild_tree_of_a_completed_capture_is_not_assembled_again(monkeypatch, completes):
    """A capture that its completed cylinder explains (verdict partial) but does not stand alone: its wild first tree
    goes to the completion at once; the second assembly without the free shapes runs only where no completion
    explains the capture (``completes=False``), and the completion is kept either way."""
    from csgfit import api, fit_primitives, stages
    from csgfit.csg.primitives import Primitive
    from csgfit.csg.tree import CSGTree

    cap = _capture(CAN, seed=3)
    monkeypatch.setattr("csgfit.assemble.completion.stands_alone", lambda *a, **k: False)
    if not completes:
        monkeypatch.setattr(api, "_completes", lambda *a: False)
    greedy, calls = stages.STAGES["assemble"]["greedy_labelled"], []

    def wild(data, settings, *, seed, output):  # a ball three diagonals wide: a fit gone wild
        calls.append(len(data.fits))
        out = greedy.run(data, settings, seed=seed, output=output)
        P = out.segmentation.points
        lo, hi = P.min(0), P.max(0)
        tree = CSGTree.leaf(Primitive.sphere(0.5 * (lo + hi), 3.0 * float(np.linalg.norm(hi - lo))))
        return replace(out, build=replace(out.build, tree=tree, mesh=tree.to_trimesh()))

    monkeypatch.setitem(stages.STAGES["assemble"], "greedy_labelled", stages.Stage(wild, greedy.settings))
    fit = fit_primitives(cap.points, seed=0, threads=1)
    assert len(calls) == (1 if completes else 2) and calls[0] > 0
    m = fit.metrics
    assert m["completion"]["kind"] == "cylinder" and m["verdict"] == "partial" and not m["fallback"]


def test_a_closed_scan_is_never_completed():
    from csgfit import fit_primitives

    fit = fit_primitives(Path(__file__).resolve().parents[2] / "examples" / "hex_nut.ply", seed=0, threads=1)
    assert "completion" not in fit.metrics


@pytest.mark.skipif(not CAPTURES.is_dir(), reason="the real captures are not beside the repository")
@pytest.mark.parametrize("name, kind, most", [("pepper_can", "cylinder", 2), ("cheezit_box", "box", 2),
                                              ("box_corner", "box", 2)])
def test_real_captures(name, kind, most):
    from csgfit import fit_primitives

    fit = fit_primitives(CAPTURES / f"{name}.ply", seed=0, threads=2)
    m = fit.metrics
    main = max(fit.primitives, key=lambda p: float(np.prod(p.scale)))
    assert m["n_prims"] <= most and main.kind == kind and not m["fallback"]
    assert m["verdict"] == "partial"
    # measured: scan -> fit 0.0081 / 0.0035 / 0.0068 of the diagonal (the hull's 0.011 / 0.006 / 0.014)
    assert m["completion"]["scan_to_fit"] < {"pepper_can": 0.0095, "cheezit_box": 0.005, "box_corner": 0.008}[name]


def test_the_object_alone_keeps_its_segments_and_drops_the_floor():
    from csgfit.assemble.completion import without_support

    cap = _capture(BOX, seed=2, support=True)
    seg = segment(cap.points, None, seed=0)
    idx, (n, off) = object_points(seg)
    obj = without_support(seg, idx)
    assert np.array_equal(obj.points, seg.points[np.sort(idx)]) and len(obj.labels) == len(obj.points)
    assert np.mean(np.abs(obj.points @ n - off) <= 2.0 * seg.eps) == 0.0  # no floor point left
    for k, s in enumerate(obj.segments):
        assert np.all(np.diff(s.indices) > 0) and s.indices.max() < len(obj.points)
        assert np.all(obj.labels[s.indices] == k)
    floor_like = [s for s in obj.segments if s.kind == "plane" and abs(float(np.asarray(s.params.normal) @ n)) > 0.99
                  and np.median(np.abs(obj.points[s.indices] @ n - off)) < 3.0 * seg.eps]
    assert not floor_like
    assert len(obj.preprocessed.points) == len(obj.points)


def test_a_tree_below_the_support_plane_is_cut_there():
    from csgfit.assemble.completion import clipped_at_support
    from csgfit.csg.evaluate import mesh_of
    from csgfit.csg.primitives import Primitive
    from csgfit.csg.tree import CSGTree

    tree = CSGTree.leaf(Primitive.box([0, 0, 0], [2, 2, 2]))
    pts = np.random.default_rng(0).uniform([-1, -1, 0], [1, 1, 1], (500, 3))
    cut, done = clipped_at_support(tree, (np.array([0.0, 0.0, 1.0]), 0.0), pts, 1e-3)
    assert done and cut.n_primitives == 2
    m = mesh_of(cut)
    assert m.bounds[0, 2] == pytest.approx(0.0, abs=1e-6) and m.volume == pytest.approx(4.0, rel=1e-3)
    same, done = clipped_at_support(tree, (np.array([0.0, 0.0, 1.0]), -1.5), pts, 1e-3)
    assert not done and same is tree


@pytest.mark.slow
def test_a_capture_on_a_floor_is_fitted_without_the_floor():
    from csgfit import fit_primitives

    bracket = trimesh.boolean.union([trimesh.creation.box(extents=[0.16, 0.08, 0.02]),
                                     trimesh.creation.box(extents=[0.02, 0.08, 0.10],
                                                          transform=trimesh.transformations.translation_matrix(
                                                              [0.07, 0, 0.06]))], engine="manifold")
    cap = _capture(bracket, seed=1, support=True)
    fit = fit_primitives(cap.points, seed=0, threads=1)
    sp = fit.metrics.get("support_plane")
    # no single primitive completes an L: the general pipeline ran, on the object alone, the floor left out
    assert fit.metrics.get("completion") is None and not fit.metrics["fallback"]
    assert sp is not None and sp["points_removed"] > 0.2 * len(cap.points)
    n, off = np.asarray(sp["normal"]), sp["offset"]
    assert float(np.min(fit.to_mesh().vertices @ n - off)) > -0.01 * float(np.linalg.norm(np.ptp(cap.points, 0)))
    assert float(np.min(fit.scan_points @ n - off)) > 0.0  # the fit was checked against the object's points


def test_a_lying_can_on_a_cropped_floor_is_its_cylinder_judged_without_the_floor():
    """A floor cropped to a narrow rim around the object (here 40 % of its points outside the object's footprint)
    is still the support plane; the completed cylinder is measured against the object's points alone."""
    from csgfit import fit_primitives

    lying = CAN.copy()
    lying.apply_transform(trimesh.transformations.rotation_matrix(np.pi / 2, [0, 1, 0]))
    cap = _capture(lying, seed=0, support=True)
    fit = fit_primitives(cap.points, seed=0, threads=1)
    m = fit.metrics
    assert m["completion"] is not None and m["completion"]["kind"] == "cylinder" and m["n_prims"] == 1
    assert m["support_plane"]["points_removed"] > 0.2 * len(cap.points)
    (cyl,) = fit.primitives
    assert abs(cyl.dimensions()["radius"] / 0.035 - 1) < 0.05 and abs(cyl.dimensions()["height"] / 0.12 - 1) < 0.05
    assert m["scan_to_fit"] < 0.005  # the floor's points, far from the can, are not counted


def test_a_floor_is_a_camera_frame_floor_only_with_the_camera_above_it():
    from types import SimpleNamespace as NS

    from csgfit.api import _from_camera, _seen_from_origin

    rng = np.random.default_rng(0)
    P = np.c_[rng.uniform(-0.1, 0.1, (400, 2)), np.full(400, 0.6)]  # a face 0.6 m in front of the camera
    N = -P / np.linalg.norm(P, axis=1, keepdims=True)  # every normal facing the camera
    seg = NS(points=P, normals=N)
    idx = np.arange(400)
    floor = (np.array([0.0, 0.0, -1.0]), -0.7)  # a floor behind the object, the object towards the camera
    assert _from_camera(seg, (idx, floor)) and not _seen_from_origin(seg, (idx, floor))
    assert not _from_camera(seg, (idx, (-floor[0], 0.7)))  # the camera on the far side of that plane
    assert not _from_camera(NS(points=P - P.mean(0), normals=N), (idx, floor))  # the origin inside the cloud
    flipped = NS(points=P, normals=np.where(np.arange(400)[:, None] % 2 == 0, -N, N))
    assert _seen_from_origin(flipped, (idx, floor))  # half the normals face away from the camera
    # a second view from behind: its points lie behind the first view's along the rays from the origin
    both = np.vstack([P, P + [0.0, 0.0, 0.05]])
    two = NS(points=both, normals=np.vstack([flipped.normals, -flipped.normals]))
    assert not _seen_from_origin(two, (np.arange(800), floor))


def test_occluded_share_tells_one_view_from_two():
    from csgfit.assemble.completion import MAX_OCCLUDED, occluded_share

    one = _capture(BOX, seed=2, support=False)
    two = depth_capture(BOX, depth_camera_preset("depth_camera_2", size=float(np.linalg.norm(BOX.extents)),
                                                 range_m=0.6), seed=2)
    assert occluded_share(one.points) < MAX_OCCLUDED < occluded_share(two.points)
