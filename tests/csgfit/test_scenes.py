"""Synthetic scenes: valid solids, primitive counts, determinism, simulated scans, benchmark folders."""
from __future__ import annotations

import numpy as np
import pytest

from csgfit.exceptions import ParameterError
from csgfit.synthetic.scenes import SCENE_KINDS, SCENE_PRIMITIVES, make_scene, random_scene, scan_scene, write_scenes


def _distance_to(mesh, pts):
    import open3d as o3d

    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.core.Tensor(np.asarray(mesh.vertices, np.float32)),
                        o3d.core.Tensor(np.asarray(mesh.faces, np.uint32)))
    return scene.compute_distance(o3d.core.Tensor(np.asarray(pts, np.float32))).numpy().astype(np.float64)


def _diag(mesh):
    return float(np.linalg.norm(mesh.extents))


@pytest.fixture(scope="module")
def flange():
    return make_scene("flange", 3)


@pytest.mark.parametrize("kind", SCENE_KINDS)
def test_scene_is_valid_solid_with_expected_primitives(kind):
    scene = make_scene(kind, 11, random_pose=True)
    assert scene.name == f"{kind}_s000011" and scene.kind == kind
    mesh = scene.mesh
    assert mesh.is_watertight and mesh.is_winding_consistent and mesh.volume > 0
    lo, hi = SCENE_PRIMITIVES[kind]
    assert lo <= scene.tree.n_primitives <= hi
    assert 1 <= scene.tree.n_primitives <= 8
    # the solid is the tree: its mesh volume matches a Monte Carlo estimate from tree.contains
    rng = np.random.default_rng(0)
    blo, bhi = mesh.bounds
    pts = rng.uniform(blo, bhi, (20_000, 3))
    mc = scene.tree.contains(pts).mean() * np.prod(bhi - blo)
    assert mc == pytest.approx(mesh.volume, rel=0.06)


def test_primitive_counts_and_operations_over_seeds():
    ops = set()
    for kind in SCENE_KINDS:
        counts = set()
        for seed in range(6):
            tree = make_scene(kind, seed, n_theta=16, n_phi=8).tree
            counts.add(tree.n_primitives)
            ops.update(tree.op(n) for n in tree.graph if not tree.is_leaf(n))
        lo, hi = SCENE_PRIMITIVES[kind]
        assert counts <= set(range(lo, hi + 1)), kind
    assert ops == {"union", "difference", "intersection"}


def test_scenes_are_seeded():
    a, b = make_scene("pipe_tee", 5, random_pose=True), make_scene("pipe_tee", 5, random_pose=True)
    assert a.tree == b.tree
    assert np.array_equal(a.mesh.vertices, b.mesh.vertices) and np.array_equal(a.mesh.faces, b.mesh.faces)
    assert make_scene("pipe_tee", 6).tree != a.tree
    assert random_scene(42).tree == random_scene(42).tree
    assert len({random_scene(s, n_theta=16, n_phi=8).kind for s in range(40)}) >= 7
    with pytest.raises(ParameterError):
        make_scene("gear", 0)


def test_clean_scan_lies_on_surface_with_outward_normals(flange):
    pts, nrm = scan_scene(flange, 5000, seed=1)
    assert pts.shape == nrm.shape == (5000, 3) and pts.dtype == np.float64
    diag = _diag(flange.mesh)
    assert _distance_to(flange.mesh, pts).max() < 1e-5 * diag
    np.testing.assert_allclose(np.linalg.norm(nrm, axis=1), 1.0, atol=1e-9)
    eps = 1e-3 * diag
    assert flange.tree.contains(pts - eps * nrm).mean() > 0.98
    assert flange.tree.contains(pts + eps * nrm).mean() < 0.02
    p2, n2 = scan_scene(flange, 5000, seed=1)
    assert np.array_equal(pts, p2) and np.array_equal(nrm, n2)
    assert not np.array_equal(pts, scan_scene(flange, 5000, seed=2)[0])


def test_noise_and_outliers(flange):
    diag = _diag(flange.mesh)
    sigma = 0.005
    pts, _ = scan_scene(flange, 5000, seed=0, noise=sigma)
    d = _distance_to(flange.mesh, pts)
    # distance to the surface ~ |N(0, sigma)| (a bit less near edges)
    assert np.sqrt(np.mean(d**2)) == pytest.approx(sigma * diag, rel=0.2)
    pts, nrm = scan_scene(flange, 5000, seed=0, outliers=0.05)
    far = _distance_to(flange.mesh, pts) > 0.01 * diag
    assert 0.6 * 250 < far.sum() <= 250 and len(pts) == 5000
    np.testing.assert_allclose(np.linalg.norm(nrm, axis=1), 1.0, atol=1e-9)


def test_partial_scan_removes_hidden_surface(flange):
    full, _ = scan_scene(flange, 4000, seed=0)
    part, nrm = scan_scene(flange, 4000, seed=0, n_views=1)
    assert len(part) == 4000
    assert _distance_to(flange.mesh, part).max() < 1e-5 * _diag(flange.mesh)
    from scipy.spatial import cKDTree

    gap = 0.03 * _diag(flange.mesh)
    uncovered_full = np.mean(cKDTree(full).query(full[::4])[0] > gap)
    probe, _ = scan_scene(flange, 4000, seed=9)
    uncovered_part = np.mean(cKDTree(part).query(probe)[0] > gap)
    uncovered_ref = np.mean(cKDTree(full).query(probe)[0] > gap)
    assert uncovered_full == 0 and uncovered_ref < 0.01
    assert uncovered_part > 0.3  # one camera sees well under 70 % of a flange
    more, _ = scan_scene(flange, 4000, seed=0, n_views=4)
    assert np.mean(cKDTree(more).query(probe)[0] > gap) < uncovered_part


def test_nonuniform_density(flange):
    from scipy.spatial import cKDTree

    def spread(p):
        d = cKDTree(p).query(p, k=6)[0][:, -1]
        return np.std(np.log(d))

    uni, _ = scan_scene(flange, 4000, seed=0)
    non, _ = scan_scene(flange, 4000, seed=0, density="nonuniform")
    assert len(non) == 4000 and spread(non) > 1.3 * spread(uni)


@pytest.mark.parametrize("kwargs", [dict(n_points=0), dict(noise=-0.1), dict(outliers=1.0), dict(n_views=-1),
                                    dict(density="dense")])
def test_scan_argument_errors(flange, kwargs):
    with pytest.raises(ParameterError):
        scan_scene(flange, **kwargs)


def test_write_scenes_folder(tmp_path):
    from csgfit.csg import mesh_of, read_tree_json
    from csgfit.exchange.io import read_cloud

    folders = write_scenes(2, 7, tmp_path / "bench", n_points=3000, noise=0.002, progress=False)
    assert len(folders) == 2 and len({f.name for f in folders}) == 2
    for folder in folders:
        assert sorted(p.name for p in folder.iterdir()) == ["mesh.ply", "scan.ply", "tree.json"]
        cloud = read_cloud(folder / "scan.ply")
        assert cloud.points.shape == (3000, 3) and cloud.normals is not None
        doc = read_tree_json(folder / "tree.json")
        assert doc.input.n_points == 3000 and doc.input.file == "scan.ply"
        assert doc.pipeline_name == "scenes" and doc.pipeline_config["noise"] == 0.002
        kind = doc.pipeline_config["kind"]
        scene = make_scene(kind, doc.pipeline_config["scene_seed"])
        assert scene.name == folder.name and doc.tree == scene.tree
        assert mesh_of(doc.tree).volume == pytest.approx(scene.mesh.volume, rel=1e-12)
        import trimesh

        assert trimesh.load(folder / "mesh.ply", force="mesh").is_watertight
