"""Segmentation stage: preprocessing, RANSAC shape detection, DBSCAN pieces (seeded synthetic scans)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import trimesh

from scipy.spatial import cKDTree

from csgfit.exceptions import InvalidCloudError, ParameterError
from csgfit.segmentation import (SegmentationConfig, SegmentationError, dbscan_clusters, knn_spacing,
                                 preprocess, segment)
from csgfit.preprocess import PreprocessConfig
from csgfit.preprocess.normals import inward_patches

BENCH = Path(__file__).resolve().parents[3] / "shared" / "benchmarks" / "inversecsg"  # ../shared beside the repo
N_POINTS = 10000


def _scan(mesh: trimesh.Trimesh, n: int = N_POINTS, seed: int = 0, noise: float = 0.0):
    """Area-uniform seeded samples with their face normals; Gaussian noise ``noise`` x bbox diagonal."""
    points, faces = trimesh.sample.sample_surface(mesh, n, seed=seed)
    normals = mesh.face_normals[faces]
    if noise:
        diag = float(np.linalg.norm(mesh.extents))
        points = points + np.random.default_rng(seed + 1).normal(0.0, noise * diag, points.shape)
    return np.asarray(points), np.asarray(normals)


def _angle_deg(u, v) -> float:
    return float(np.degrees(np.arccos(np.clip(abs(np.dot(u, v)), -1.0, 1.0))))


def _rotation(seed: int) -> np.ndarray:
    return trimesh.transformations.random_rotation_matrix(np.random.default_rng(seed).random(3))


def _box(rotate: bool = False) -> trimesh.Trimesh:
    mesh = trimesh.creation.box((10.0, 6.0, 3.0))
    if rotate:
        mesh.apply_transform(_rotation(3))
    return mesh


def _cylinder(sections: int = 128) -> trimesh.Trimesh:
    return trimesh.creation.cylinder(radius=3.0, height=8.0, sections=sections)


def _plate_with_hole() -> trimesh.Trimesh:
    plate = trimesh.creation.box((10.0, 10.0, 2.0))
    hole = trimesh.creation.cylinder(radius=1.5, height=4.0, sections=128)
    return trimesh.boolean.difference([plate, hole], engine="manifold")


def _only(seg, kind):
    found = [s for s in seg.segments if s.kind == kind]
    assert len(found) == 1, seg.counts()
    return found[0]


# ------------------------------------------------------------------------------------------ shapes
@pytest.mark.parametrize("rotate", [False, True])
def test_box_gives_six_planes_along_the_box_axes(rotate):
    mesh = _box(rotate)
    seg = segment(*_scan(mesh))
    assert seg.counts() == {"plane": 6}
    axes = mesh.principal_inertia_vectors if rotate else np.eye(3)
    for s in seg.segments:
        assert min(_angle_deg(s.params.normal, a) for a in axes) < 1.0
        assert s.convex and s.rmse < 1e-3
    # the six normals are three opposite pairs
    normals = np.array([s.params.normal for s in seg.segments])
    assert np.allclose(np.sort(np.abs(normals @ normals.T).sum(1)), 2.0, atol=0.05)
    assert (seg.labels >= 0).mean() > 0.99


def test_cylinder_gives_one_convex_cylinder_and_two_caps():
    seg = segment(*_scan(_cylinder()))
    assert seg.counts() == {"cylinder": 1, "plane": 2}
    cyl = _only(seg, "cylinder")
    assert cyl.convex
    assert cyl.params.radius == pytest.approx(3.0, rel=0.01)
    assert _angle_deg(cyl.params.axis, [0, 0, 1]) < 1.0
    assert np.allclose(cyl.params.extent, [-4.0, 4.0], atol=0.1)
    assert cyl.params.arc_coverage == pytest.approx(1.0)
    assert np.linalg.norm(cyl.params.point_on_axis) < 0.05


def test_faceted_prism_is_one_cylinder_not_strips():
    seg = segment(*_scan(trimesh.creation.cylinder(radius=4.0, height=6.0, sections=36)))
    assert seg.counts() == {"cylinder": 1, "plane": 2}
    cyl = _only(seg, "cylinder")
    inradius = 4.0 * np.cos(np.pi / 36)
    assert inradius - 0.01 <= cyl.params.radius <= 4.0 + 0.01


def test_plate_hole_is_a_non_convex_cylinder():
    seg = segment(*_scan(_plate_with_hole()))
    assert seg.counts() == {"plane": 6, "cylinder": 1}
    hole = _only(seg, "cylinder")
    assert not hole.convex
    assert hole.params.radius == pytest.approx(1.5, rel=0.01)
    assert _angle_deg(hole.params.axis, [0, 0, 1]) < 1.0
    assert hole.params.extent[1] - hole.params.extent[0] == pytest.approx(2.0, abs=0.1)


def test_sphere_gives_one_sphere():
    seg = segment(*_scan(trimesh.creation.icosphere(subdivisions=4, radius=4.0)))
    assert seg.counts() == {"sphere": 1}
    sph = _only(seg, "sphere")
    assert sph.convex
    assert sph.params.radius == pytest.approx(4.0, rel=0.01)
    assert np.linalg.norm(sph.params.centre) < 0.05


def test_cone_gives_one_cone_and_its_base():
    seg = segment(*_scan(trimesh.creation.cone(radius=3.0, height=6.0, sections=128)))
    assert seg.counts() == {"cone": 1, "plane": 1}
    cone = _only(seg, "cone")
    assert np.degrees(cone.params.half_angle) == pytest.approx(np.degrees(np.arctan(0.5)), abs=1.0)
    assert np.linalg.norm(cone.params.apex - [0, 0, 6.0]) < 0.1
    assert _angle_deg(cone.params.axis, [0, 0, 1]) < 1.0 and cone.params.axis[2] < 0
    assert cone.convex


@pytest.mark.parametrize("make, counts", [
    (_box, {"plane": 6}),
    (_cylinder, {"cylinder": 1, "plane": 2}),
    (_plate_with_hole, {"plane": 6, "cylinder": 1}),
])
def test_noisy_scans_give_the_same_segments(make, counts):
    mesh = make()
    seg = segment(*_scan(mesh, noise=0.005))
    assert seg.counts() == counts
    sigma = 0.005 * np.linalg.norm(mesh.extents)
    assert 0.7 * sigma < seg.preprocessed.noise_sigma < 1.2 * sigma
    assert seg.eps >= 3 * seg.preprocessed.noise_sigma - 1e-12
    for s in seg.segments:
        assert s.rmse < 1.5 * sigma


def test_box_without_normals_keeps_sharp_edges():
    points, normals = _scan(_box(rotate=True))
    seg = segment(points)
    assert seg.preprocessed.normals_estimated
    assert seg.counts() == {"plane": 6}
    assert (seg.labels >= 0).mean() > 0.98
    # outward: each plane's normal agrees with the true face normals of its points
    true = normals[seg.preprocessed.kept_index]
    for s in seg.segments:
        assert np.mean(true[s.indices] @ s.params.normal > 0.99) > 0.95


# ---------------------------------------------------------------------------------- determinism, API
def test_same_seed_gives_identical_labels():
    points, normals = _scan(_plate_with_hole(), noise=0.003)
    a = segment(points, normals, seed=7)
    b = segment(points, normals, seed=7)
    assert np.array_equal(a.labels, b.labels)
    assert [s.kind for s in a.segments] == [s.kind for s in b.segments]
    assert segment(points, normals, seed=8).counts() == a.counts()


def test_segmentation_indices_labels_and_input_map_agree():
    points, normals = _scan(_cylinder())
    seg = segment(points, normals)
    n = len(seg.points)
    assert seg.labels.shape == (n,) and seg.normals.shape == (n, 3)
    for i, s in enumerate(seg.segments):
        assert np.all(seg.labels[s.indices] == i)
        assert np.all(np.diff(s.indices) > 0)
    assert seg.input_labels.shape == (len(points),)
    kept = seg.preprocessed.input_map >= 0
    assert np.array_equal(seg.input_labels[kept], seg.labels[seg.preprocessed.input_map[kept]])
    assert set(seg.timings) == {"preprocess", "detect", "free", "total"}
    with pytest.raises(ValueError):
        seg.labels[0] = 5  # results are read-only


def test_without_preprocessing_indices_are_input_indices():
    points, normals = _scan(_box())
    seg = segment(points, normals, config=SegmentationConfig(preprocess=False))
    assert len(seg.points) == len(points)
    assert np.allclose(seg.points, points)


def test_left_over_points_become_free_segments():
    # a box plus a ball, with only planes to detect: the ball must come out as one free segment
    blob = trimesh.creation.icosphere(subdivisions=3, radius=1.0)
    blob.apply_translation([9.0, 0.0, 0.0])
    p1, n1 = _scan(_box(), n=9000)
    p2, n2 = _scan(blob, n=1000, seed=1)
    seg = segment(np.r_[p1, p2], np.r_[n1, n2], config=SegmentationConfig(shapes=("plane",)))
    free = [s for s in seg.segments if s.kind == "free"]
    assert seg.counts() == {"plane": 6, "free": 1}
    assert all(s.params.bbox_min[0] > 7.5 for s in free)
    assert sum(s.n_points for s in free) > 0.8 * 1000


def test_invalid_input_raises_typed_errors():
    # the one cloud validator (csgfit.exchange.validation.check_cloud) guards the preprocessing too
    cloud = np.random.default_rng(0).normal(size=(100, 3))
    with pytest.raises(InvalidCloudError, match="points") as err:
        segment(np.zeros((100, 2)))
    assert err.value.exit_code == 3
    with pytest.raises(InvalidCloudError, match="normals"):
        segment(cloud, np.zeros((99, 3)))
    with pytest.raises(InvalidCloudError, match="NaN|Inf|finite"):
        segment(np.r_[cloud, np.full((1, 3), np.nan)])
    with pytest.raises(SegmentationError, match="shapes") as err:
        SegmentationConfig(shapes=("pyramid",))
    assert isinstance(err.value, ParameterError) and err.value.exit_code == 4
    with pytest.raises(ParameterError, match="normal_angle_deg"):
        SegmentationConfig(normal_angle_deg=95.0)


# ------------------------------------------------------------------------------------ preprocessing
def test_preprocess_million_points_comes_near_the_target():
    # its speed is measured by benchmarks/speed.py, not asserted here
    points, normals = _scan(_box(), n=1_000_000)
    pre = preprocess(points, normals, PreprocessConfig(target_points=20000))
    assert 0.85 * 20000 <= len(pre.points) <= 1.05 * 20000
    assert pre.voxel_size > 0
    assert np.allclose(np.linalg.norm(pre.normals, axis=1), 1.0)
    assert pre.kept_index.shape == (len(pre.points),) and pre.input_map.shape == (len(points),)
    # each output point is the mean of its voxel: close to its representative input point
    assert np.max(np.linalg.norm(pre.points - points[pre.kept_index], axis=1)) <= np.sqrt(3) * pre.voxel_size


def test_preprocess_never_upsamples_and_removes_outliers():
    points, normals = _scan(_box(), n=5000)
    far = np.random.default_rng(0).uniform(-40, 40, (50, 3))
    pre = preprocess(np.r_[points, far], np.r_[normals, normals[:50]], PreprocessConfig(target_points=20000))
    assert pre.voxel_size == 0.0
    assert len(pre.points) <= 5050 and np.all(pre.input_map[5000:] == -1)
    assert pre.noise_sigma < 1e-3 and pre.normal_noise_deg < 1.0


def test_dense_scan_down_sampling_drops_lone_stray_points():
    """0.5 % stray points of a 200,000-point scan, each alone in its voxel, would be ~5 % of the 20,000 points
    the down-sampling keeps (the surface merges ~10 points a voxel); the voxels holding one or two points go."""
    points, _ = _scan(_box(), n=200_000)
    stray = np.random.default_rng(3).uniform(points.min(0) - 2.0, points.max(0) + 2.0, (1000, 3))
    pre = preprocess(np.r_[points, stray], None, PreprocessConfig(target_points=20000))
    assert np.mean(pre.input_map[len(points):] >= 0) < 0.06  # measured 0.023 (0.32 without dropping sparse voxels)
    assert np.mean(pre.input_map[:len(points)] >= 0) > 0.99  # measured 0.9997: the surface stays
    sparse = preprocess(np.r_[points[:20000], stray[:100]], None, PreprocessConfig(target_points=20000))
    assert sparse.voxel_size > 0 and np.mean(sparse.input_map[:20000] >= 0) > 0.99  # ~1 point a voxel: no cut


def test_normals_of_a_sphere_without_normals_point_outward():
    points, _ = _scan(trimesh.creation.icosphere(subdivisions=4, radius=4.0))
    pre = preprocess(points)
    assert pre.normals_estimated
    radial = pre.points / np.linalg.norm(pre.points, axis=1, keepdims=True)
    assert np.mean(np.einsum("ij,ij->i", pre.normals, radial) > 0.95) > 0.99


def test_ray_parity_vote_finds_the_flipped_faces():
    mesh = trimesh.boolean.difference([_box(), trimesh.creation.box((4.0, 4.0, 1.0))], engine="manifold")
    points, normals = _scan(mesh, n=8000)  # a box with an internal void: 12 faces, 6 of them inward-facing
    face = np.unique(np.round(normals, 3), axis=0, return_inverse=True)[1].reshape(-1)
    offset = np.round(np.einsum("ij,ij->i", points, normals), 2)
    labels = np.unique(np.c_[face, offset], axis=0, return_inverse=True)[1].reshape(-1)
    wrong = np.isin(labels, [0, 5, 7])
    flips = inward_patches(points, np.where(wrong[:, None], -normals, normals), labels, cKDTree(points),
                           noise=0.0, spacing=float(np.median(knn_spacing(points, 1))), seed=0)
    assert labels.max() == 11 and sorted(np.flatnonzero(flips).tolist()) == [0, 5, 7]


def test_segment_accepts_a_preprocessed_cloud():
    pre = preprocess(*_scan(_cylinder()))
    seg = segment(pre)
    assert seg.preprocessed is pre and seg.counts() == {"cylinder": 1, "plane": 2}
    with pytest.raises(SegmentationError, match="normals"):
        segment(pre, pre.normals)


# --------------------------------------------------------------------------------------- clustering
def test_dbscan_splits_separate_patches_in_size_order():
    rng = np.random.default_rng(0)
    a = np.c_[rng.random((600, 2)) * 3, np.zeros(600)]
    b = np.c_[rng.random((300, 2)) * 2 + [6, 0], np.zeros(300)]
    labels = dbscan_clusters(np.r_[b, a])
    assert set(labels.tolist()) == {0, 1}
    assert np.all(labels[300:] == 0) and np.all(labels[:300] == 1)
    spacing = knn_spacing(a, k=8)
    assert spacing.shape == (600,) and np.all(spacing > 0)


# --------------------------------------------------------------------------------- public benchmark
def _bench(name: str):
    o3d = pytest.importorskip("open3d")
    path = BENCH / name / "scan.ply"
    if not path.exists():
        pytest.skip(f"{path} not available")
    cloud = o3d.io.read_point_cloud(str(path))
    return np.asarray(cloud.points), np.asarray(cloud.normals)


def test_benchmark_one_cylinder():
    seg = segment(*_bench("one_cylinder"))
    assert seg.counts() == {"cylinder": 1, "plane": 2}
    assert _only(seg, "cylinder").convex


def test_benchmark_two_cuboids_one_cylinder():
    seg = segment(*_bench("two_cuboids_one_cylinder"))
    counts = seg.counts()
    assert counts.get("cylinder") == 1 and not _only(seg, "cylinder").convex  # the drilled hole
    assert 8 <= counts.get("plane", 0) <= 10 and counts.get("free", 0) == 0
    assert (seg.labels >= 0).mean() > 0.99


# --------------------------------------------------------------------------------- normal orientation
def test_repair_cuts_undoes_a_wrongly_flipped_subtree():
    """A spanning tree whose one wrong link flipped a third of a box's outward normals: the k-NN edges along the
    flipped region's border disagree, and flipping the subtree below that link brings every sign back."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import depth_first_order, minimum_spanning_tree

    from csgfit.preprocess.normals import _agreement, _repair_cuts

    P, N = _scan(trimesh.creation.box([3.0, 2.0, 1.0]), n=3000, seed=4)
    nbr = cKDTree(P).query(P, k=13)[1]
    rows, cols = np.repeat(np.arange(len(P)), 12), nbr[:, 1:].reshape(-1)
    agree = _agreement(P, N, rows, cols, 0.0)
    graph = coo_matrix((1.0 - np.minimum(np.abs(agree), 1.0) + 1e-6, (rows, cols)), shape=(len(P),) * 2).tocsr()
    tree = minimum_spanning_tree(graph.maximum(graph.T))
    tree = tree.maximum(tree.T)
    order, parent = depth_first_order(tree, 0, directed=False, return_predecessors=True)
    size = np.ones(len(P), int)
    for node in order[:0:-1]:
        size[parent[node]] += size[node]
    x = int(np.argmin(np.abs(size - len(P) // 3)))  # the subtree nearest a third of the points
    pos = int(np.flatnonzero(order == x)[0])
    sign = np.ones(len(P))
    sign[order[pos:pos + size[x]]] = -1.0
    assert 0.25 < np.mean(sign < 0) < 0.4
    fixed = _repair_cuts(tree, 0, rows, cols, agree, sign, 12.0)
    assert np.all(fixed == 1.0)
    # a consistent orientation is left as it is
    assert np.all(_repair_cuts(tree, 0, rows, cols, agree, np.ones(len(P)), 12.0) == 1.0)


def test_scanned_part_whose_spanning_tree_went_wrong_keeps_outward_normals():
    """InverseCSG 114 through the virtual scanner (six noisy views, as benchmarks/scans.py poses it): down-sampled
    to 20,000 points, the spanning tree's propagation flipped 39 % of the normals and the noise estimate came out
    9x too large (0.54 mm for 0.06); repaired: under 2 % inward and the noise within 20 % of the unsampled cloud's."""
    import zlib

    from csgfit.geometry import raycasting_scene
    from csgfit.metrics import load_mesh
    from csgfit.synthetic.scanner import scanner_preset, virtual_scan

    path = BENCH / "114" / "mesh.off"
    if not path.exists():
        pytest.skip(f"{path} not available")
    o3d = pytest.importorskip("open3d")
    scan = virtual_scan(load_mesh(path), scanner_preset("full_noisy", diag_mm=100.0),
                        seed=zlib.crc32(b"114") & 0x7FFFFFFF)
    pre = preprocess(scan.points)
    full = preprocess(scan.points, config=PreprocessConfig(target_points=0))
    ans = raycasting_scene(scan.mesh).compute_closest_points(o3d.core.Tensor(pre.points.astype(np.float32)))
    true = ans["primitive_normals"].numpy().astype(np.float64)
    assert len(pre.points) < len(scan.points)  # the voxel path
    assert np.mean(np.einsum("ij,ij->i", pre.normals, true) < 0) < 0.02
    assert abs(pre.noise_sigma / full.noise_sigma - 1.0) < 0.2
