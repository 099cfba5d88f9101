"""Virtual scanner: occlusion, seeds, units, range noise, stray points, registration error, pose, grazing cut."""
from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
import trimesh

from csgfit.exceptions import ParameterError
from csgfit.geometry import surface_distance
from csgfit.synthetic.scanner import SCANNER_PRESETS, ScannerConfig, part_pose, scanner_preset, virtual_scan

_STILL = dict(random_pose=False)


def _box(extents=(40.0, 30.0, 20.0), offset=(0.0, 0.0, 0.0)):
    return trimesh.creation.box(extents=extents, transform=trimesh.transformations.translation_matrix(offset))


def _on_plane(points, axis: int, value: float, tol: float, box_half=None, margin=0.0):
    """Points within ``tol`` of the plane x[axis] = value (and, with ``box_half``, inside the face by margin)."""
    sel = np.abs(points[:, axis] - value) < tol
    if box_half is not None:
        for j in range(3):
            if j != axis:
                sel &= np.abs(points[:, j]) < box_half[j] - margin
    return sel


def test_views_from_above_never_see_the_bottom():
    box = _box()
    half = np.array([20.0, 15.0, 10.0])
    tol = 1e-6 * np.linalg.norm(2 * half)
    above = virtual_scan(box, ScannerConfig(views=4, from_above=True, points=8000, **_STILL), seed=0)
    p = above.points
    assert _on_plane(p, 2, -10.0, tol).sum() == 0  # the bottom face z = min: no point, not even at its rim
    assert _on_plane(p, 2, 10.0, tol).sum() > 500
    for axis in (0, 1):
        for sign in (-1, 1):
            assert _on_plane(p, axis, sign * half[axis], tol).sum() > 200
    flipped = virtual_scan(box, ScannerConfig(views=6, **_STILL, points=8000), seed=0)
    assert _on_plane(flipped.points, 2, -10.0, tol, half, 0.5).sum() > 500  # turned over: the bottom is seen
    assert (above.cameras[:, 2] > 0).all() and (flipped.cameras[:, 2] < 0).sum() == 3


def test_hidden_inner_faces_of_an_l_get_no_points():
    # an L as two overlapping boxes: the base's top face under the upright and the upright's side face inside
    # the base are surfaces no ray reaches first, from whatever side
    base = _box((4.0, 1.0, 1.0), (2.0, 0.5, 0.5))
    upright = _box((1.0, 1.0, 3.0), (0.5, 0.5, 1.5))
    soup = trimesh.util.concatenate([base, upright])
    scan = virtual_scan(soup, ScannerConfig(views=16, from_above=False, flip=False, points=30000, **_STILL),
                        seed=1)
    p = scan.points
    tol = 1e-6 * np.sqrt(4 * 4 + 1 + 9)
    inner_y = (p[:, 1] > 0.02) & (p[:, 1] < 0.98)
    hidden_top = (np.abs(p[:, 2] - 1.0) < tol) & (p[:, 0] > 0.02) & (p[:, 0] < 0.98) & inner_y
    hidden_side = (np.abs(p[:, 0] - 1.0) < tol) & (p[:, 2] > 0.02) & (p[:, 2] < 0.98) & inner_y
    seen_top = (np.abs(p[:, 2] - 1.0) < tol) & (p[:, 0] > 1.02) & inner_y
    seen_side = (np.abs(p[:, 0] - 1.0) < tol) & (p[:, 2] > 1.02) & inner_y
    assert hidden_top.sum() == 0 and hidden_side.sum() == 0
    assert seen_top.sum() > 300 and seen_side.sum() > 300


def test_same_seed_same_points_other_seed_other_points():
    cfg = SCANNER_PRESETS["full_noisy"]
    a, b, c = (virtual_scan(_box(), cfg, seed=s) for s in (7, 7, 8))
    assert np.array_equal(a.points, b.points) and np.array_equal(a.pose, b.pose)
    assert a.points.dtype == np.float64 and a.points.shape[1] == 3
    assert not np.array_equal(a.pose, c.pose)
    assert a.points.shape != c.points.shape or not np.allclose(a.points, c.points)


def test_diag_mm_sets_the_units():
    box = _box((4.0, 3.0, 2.0))  # model units, diagonal sqrt(29)
    scan = virtual_scan(box, ScannerConfig(diag_mm=120.0, points=5000, **_STILL), seed=0)
    assert scan.scale == pytest.approx(120.0 / np.sqrt(29.0), rel=1e-12)
    assert scan.diag == pytest.approx(120.0, rel=1e-12)
    assert np.linalg.norm(scan.mesh.extents) == pytest.approx(120.0, rel=1e-12)
    assert np.linalg.norm(np.ptp(scan.points, axis=0)) == pytest.approx(120.0, rel=0.02)
    posed = virtual_scan(box, ScannerConfig(diag_mm=120.0, points=5000), seed=0)
    assert posed.diag == pytest.approx(120.0, rel=1e-12)
    assert posed.mesh.volume == pytest.approx(24.0 * scan.scale ** 3, rel=1e-9)
    native = virtual_scan(box, ScannerConfig(points=5000, **_STILL), seed=0)
    assert native.scale == 1.0 and native.diag == pytest.approx(np.sqrt(29.0), rel=1e-12)


@pytest.mark.parametrize("elevation, incidence", [(90.0, 0.0), (35.0, 55.0)])
def test_range_noise_along_the_normal_is_sigma0(elevation, incidence):
    # sigma(theta) = sigma0 / cos(theta) along the ray is sigma0 along the normal at every angle
    box = _box((100.0, 100.0, 20.0))
    diag = float(np.linalg.norm([100.0, 100.0, 20.0]))
    cfg = ScannerConfig(views=1 if elevation == 90.0 else 4, from_above=True, elevation_deg=elevation,
                        points=20000, noise_frac=0.001, **_STILL)
    scan = virtual_scan(box, cfg, seed=3)
    sigma0 = 0.001 * diag
    top = (np.abs(scan.points[:, :2]) < 45.0).all(1) & (scan.points[:, 2] > 10.0 - 10 * sigma0)
    assert top.sum() > 4000
    assert np.median(scan.incidence_deg[top]) == pytest.approx(incidence, abs=8.0)  # pinhole: +-14.5 deg
    dz = scan.points[top, 2] - 10.0
    assert np.std(dz) == pytest.approx(sigma0, rel=0.05)
    assert abs(np.mean(dz)) < 0.1 * sigma0


def test_stray_fraction_and_clean_returns_on_the_surface():
    box = _box()
    scan = virtual_scan(box, ScannerConfig(points=10000, stray_frac=0.03, **_STILL), seed=2)
    n, n_stray = len(scan.points), int(scan.stray.sum())
    assert n_stray / n == pytest.approx(0.03, abs=1.0 / n)
    assert (scan.view == -1).sum() == round(0.2 * n_stray)
    assert np.isnan(scan.incidence_deg[scan.stray]).all() and not np.isnan(scan.incidence_deg[~scan.stray]).any()
    d = surface_distance(scan.mesh, scan.points) / scan.diag
    assert d[~scan.stray].max() < 1e-6
    # off the surface: mixed pixels veil the silhouettes (half a pixel out to the background), uniform ones fill
    # the box
    assert (d[scan.stray] > 1e-6).mean() > 0.99 and np.percentile(d[scan.stray], 90) > 0.03
    lo, hi = scan.mesh.bounds
    uniform = scan.points[scan.view == -1]
    assert (uniform >= lo - 0.051 * (hi - lo)).all() and (uniform <= hi + 0.051 * (hi - lo)).all()
    clean = virtual_scan(box, ScannerConfig(points=10000, **_STILL), seed=2)
    assert clean.stray.sum() == 0 and n - n_stray == len(clean.points)


def test_registration_error_moves_each_view_rigidly():
    box = _box()
    base_cfg = ScannerConfig(views=4, points=6000)
    base = virtual_scan(box, base_cfg, seed=4)
    moved = virtual_scan(box, replace(base_cfg, registration_frac=0.01, registration_deg=2.0), seed=4)
    assert np.allclose(base.registration, np.eye(4)) and np.allclose(moved.registration[0], np.eye(4))
    assert np.array_equal(base.view, moved.view)
    v0 = base.view == 0
    assert np.array_equal(base.points[v0], moved.points[v0])  # the reference view does not move
    centre = base.mesh.bounds.mean(0)
    for k in range(1, 4):
        T = moved.registration[k]
        angle = np.degrees(np.arccos((np.trace(T[:3, :3]) - 1) / 2))
        assert angle == pytest.approx(2.0, abs=1e-9)
        assert np.linalg.norm(T[:3, :3] @ centre + T[:3, 3] - centre) == pytest.approx(0.01 * base.diag, rel=1e-9)
        sel = base.view == k
        expected = base.points[sel] @ T[:3, :3].T + T[:3, 3]
        assert np.abs(moved.points[sel] - expected).max() < 1e-9 * base.diag
        d = surface_distance(moved.mesh, moved.points[sel]) / base.diag
        assert np.median(d) > 1e-3  # off the ground truth


def test_random_pose_is_returned_and_applied_consistently():
    box = _box((3.0, 2.0, 1.0), offset=(5.0, -2.0, 1.0))
    scan = virtual_scan(box, ScannerConfig(points=8000, diag_mm=80.0), seed=11)
    R, t = scan.pose[:3, :3], scan.pose[:3, 3]
    assert np.allclose(R @ R.T, np.eye(3), atol=1e-12) and np.linalg.det(R) == pytest.approx(1.0)
    assert not np.allclose(scan.pose, np.eye(4))
    assert np.abs(scan.mesh.vertices - scan.to_scan_frame(box.vertices)).max() < 1e-9 * scan.diag
    assert np.abs(scan.mesh.vertices - (scan.scale * box.vertices @ R.T + t)).max() < 1e-9 * scan.diag
    d = surface_distance(scan.mesh, scan.points) / scan.diag
    assert d.max() < 1e-6
    # the pose depends on the seed (and the units) only: every scanner setting scans the same posed part
    for name in SCANNER_PRESETS:
        other = virtual_scan(box, scanner_preset(name, points=2000, diag_mm=80.0), seed=11)
        assert np.array_equal(other.pose, scan.pose)
    assert np.array_equal(part_pose(box, 11, diag_mm=80.0)[0], scan.pose)
    still = virtual_scan(box, ScannerConfig(points=2000, **_STILL), seed=11)
    assert np.array_equal(still.pose, np.eye(4))
    assert np.abs(still.mesh.vertices - box.vertices).max() == 0.0


def test_grazing_returns_are_dropped():
    sphere = trimesh.creation.icosphere(subdivisions=4, radius=10.0)
    for grazing in (60.0, 78.0):
        scan = virtual_scan(sphere, ScannerConfig(points=8000, grazing_deg=grazing, **_STILL), seed=0)
        assert scan.incidence_deg.max() <= grazing + 1e-6
        assert scan.incidence_deg.max() > grazing - 3.0
        # independent check with the radial normal (facets tilt it by under ~2 degrees)
        rays = scan.points - scan.cameras[scan.view]
        cos = np.einsum("ij,ij->i", -rays / np.linalg.norm(rays, axis=1, keepdims=True),
                        scan.points / np.linalg.norm(scan.points, axis=1, keepdims=True))
        assert np.degrees(np.arccos(np.clip(cos, -1, 1))).max() < grazing + 2.5


@pytest.mark.parametrize("name", sorted(SCANNER_PRESETS))
def test_presets_return_about_the_target_count(name):
    scan = virtual_scan(_box(), scanner_preset(name, points=12000), seed=5)
    assert (~scan.stray).sum() == pytest.approx(12000, rel=0.05)
    assert scan.stray.mean() == pytest.approx(SCANNER_PRESETS[name].stray_frac, abs=1e-3)
    assert len(scan.cameras) == SCANNER_PRESETS[name].views
    if SCANNER_PRESETS[name].from_above:
        assert (scan.cameras[:, 2] > scan.mesh.bounds.mean(0)[2]).all()


@pytest.mark.parametrize("bad", [dict(views=0), dict(points=0), dict(noise_frac=-0.1), dict(stray_frac=0.5),
                                 dict(grazing_deg=95.0), dict(diag_mm=0.0), dict(distance=0.4),
                                 dict(registration_deg=-1.0)])
def test_config_rejects_bad_values(bad):
    with pytest.raises(ParameterError, match=next(iter(bad))):
        ScannerConfig(**bad)


def test_preset_lookup_and_seed_errors():
    with pytest.raises(ParameterError, match="unknown scanner preset"):
        scanner_preset("nope")
    with pytest.raises(ParameterError, match="bogus"):
        scanner_preset("full_clean", bogus=1)
    with pytest.raises(ParameterError, match="seed"):
        virtual_scan(_box(), seed=-1)


def test_write_scene_with_a_scanner(tmp_path):
    from csgfit.exchange.io import read_cloud
    from csgfit.synthetic.scenes import make_scene, posed_tree, write_scene

    scene = make_scene("box", 3, n_theta=32, n_phi=16)
    folder = write_scene(scene, tmp_path, n_points=3000, scanner=SCANNER_PRESETS["full_noisy"])
    cloud = read_cloud(folder / "scan.ply")
    assert cloud.normals is None and len(cloud.points) == pytest.approx(3000 / 0.995, rel=0.05)
    scan = virtual_scan(scene.mesh, scanner_preset("full_noisy", points=3000), seed=scene.seed)
    assert np.allclose(cloud.points, scan.points)
    gt = trimesh.load(folder / "mesh.ply")
    assert np.allclose(gt.bounds, scan.mesh.bounds)
    assert np.allclose(posed_tree(scene.tree, scan).aabb(), scan.mesh.bounds, atol=1e-6 * scan.diag)
    with pytest.raises(ParameterError, match="noise"):
        write_scene(scene, tmp_path, scanner=SCANNER_PRESETS["full_clean"], noise=0.01)


def test_make_scenes_with_the_scanner_writes_xyz_scans_in_mm(tmp_path):
    from csgfit.cli import main
    from csgfit.exchange.io import read_cloud

    from scipy.spatial import ConvexHull
    from scipy.spatial.distance import pdist

    assert main(["make-scenes", "--n", "1", "--seed", "3", "--out", str(tmp_path / "a"), "--n-points", "3000",
                 "--scanner", "full_clean", "--diag-mm", "120", "-q"]) == 0
    (scene,) = (tmp_path / "a").iterdir()
    cloud = read_cloud(scene / "scan.ply")
    assert cloud.normals is None and 1500 < len(cloud.points) < 6000
    hull = cloud.points[ConvexHull(cloud.points).vertices]
    assert 60.0 < float(pdist(hull).max()) <= 120.0 + 1e-6  # the part's diameter: at most its 120 mm diagonal
    assert main(["make-scenes", "--n", "1", "--out", str(tmp_path / "b"), "--diag-mm", "3", "-q"]) == 4
