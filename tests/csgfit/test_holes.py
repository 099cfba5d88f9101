"""Holes a scanner barely sees: round gaps in a face are found, measured and given walls; bosses and shafts are not."""
from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
import trimesh

from csgfit.assemble.holes import hole_wall, plane_holes
from csgfit.assemble.surfaces import PlaneSurface
from csgfit.synthetic.scanner import SCANNER_PRESETS, virtual_scan
from csgfit.synthetic.scenes import make_scene, posed_tree


def _faces(points, normal, offsets, tol):
    """PlaneSurfaces of the points within ``tol`` of the planes ``normal . x = offset`` (outward ``±normal``)."""
    out = []
    for off, sign in offsets:
        idx = np.flatnonzero(np.abs(points @ normal - off) < tol)
        out.append(PlaneSurface(sign * normal, sign * off, idx))
    return out


def _normals(points, mesh):
    """The true outward normal of each scan point: that of the nearest face of the scanned mesh."""
    import open3d as o3d

    from csgfit.geometry import raycasting_scene

    query = o3d.core.Tensor(points.astype(np.float32))
    tri = raycasting_scene(mesh).compute_closest_points(query)["primitive_ids"].numpy()
    return mesh.face_normals[tri]


def test_the_bolt_holes_of_a_scanned_flange_come_back_measured():
    # a flange (disc, bore, four 2.09 mm bolt holes through 9.6 mm) from the six-view scanner, xyz only: the
    # scanner sees next to nothing of the bolt holes' walls, only the round gaps in the two faces
    from csgfit import fit_primitives

    scene = make_scene("flange", 0)
    scan = virtual_scan(scene.mesh, replace(SCANNER_PRESETS["full_clean"], points=20000), seed=0)
    truth = {p.name: p for p in posed_tree(scene.tree, scan).primitives()}
    fit = fit_primitives(scan.points, seed=0, threads=1)
    assert fit.metrics["n_prims"] == 6 and fit.metrics["verdict"] == "good"
    axis = truth["disc"].matrix[:, 2]
    bolts = [p for n, p in truth.items() if n.startswith("bolt")]
    small = [p for p in fit.primitives if p.kind == "cylinder" and p.scale[0] < 5.0]
    assert len(small) == 4
    for b in bolts:
        off = [np.linalg.norm(np.cross(p.translation - b.translation, axis)) for p in small]
        p = small[int(np.argmin(off))]
        assert min(off) < 0.3 and abs(float(p.matrix[:, 2] @ axis)) > 0.999  # measured 0.09-0.23 mm off the axis
        assert p.scale[0] == pytest.approx(b.scale[0], abs=0.15)  # 2.087 mm: measured 2.11-2.16 mm


def test_a_shaft_through_a_collar_and_a_boss_on_a_plate_are_no_holes():
    shaft = trimesh.creation.cylinder(radius=10.0, height=60.0, sections=128)
    collar = trimesh.creation.cylinder(radius=25.0, height=8.0, sections=128)
    boss = trimesh.creation.cylinder(radius=6.0, height=10.0, sections=128).apply_translation((0, 0, 9.0))
    plate = trimesh.creation.box((60.0, 60.0, 8.0))
    for mesh in (trimesh.boolean.union([shaft, collar], engine="manifold"),
                 trimesh.boolean.union([plate, boss], engine="manifold")):
        cfg = replace(SCANNER_PRESETS["full_clean"], points=20000, random_pose=False)
        scan = virtual_scan(mesh, cfg, seed=1)
        normals = _normals(scan.points, scan.mesh)
        z = np.array([0.0, 0.0, 1.0])
        planes = _faces(scan.points, z, [(4.0, 1.0), (-4.0, -1.0)], 0.3)
        assert plane_holes(scan.points, normals, planes, tol=0.8) == []


def test_a_plate_hole_seen_from_above_is_found_and_its_wall_is_written():
    plate = trimesh.creation.box((60.0, 40.0, 6.0))
    hole = trimesh.creation.cylinder(radius=4.0, height=20.0, sections=128).apply_translation((10.0, 5.0, 0.0))
    part = trimesh.boolean.difference([plate, hole], engine="manifold")
    cfg = replace(SCANNER_PRESETS["top4_noisy"], points=20000, random_pose=False, stray_frac=0.0)
    scan = virtual_scan(part, cfg, seed=2)
    normals = _normals(scan.points, scan.mesh)
    planes = _faces(scan.points, np.array([0.0, 0.0, 1.0]), [(3.0, 1.0)], 0.2)
    (found,) = plane_holes(scan.points, normals, planes, tol=0.6)
    # measured: centre 0.03 mm off, radius 3.92 mm, depth 6.02 mm
    assert np.linalg.norm(found.centre[:2] - (10.0, 5.0)) < 0.2 and found.radius == pytest.approx(4.0, abs=0.2)
    assert found.depth == pytest.approx(6.0, abs=0.6)  # the plate's thickness from its rim (underside unseen)
    pts, nrm = hole_wall(found)
    radial = pts[:, :2] - found.centre[:2]
    assert np.allclose(np.linalg.norm(radial, axis=1), found.radius)
    assert np.allclose(np.einsum("ij,ij->i", nrm[:, :2], radial) / found.radius, -1.0)  # towards the axis
    assert pts[:, 2].max() < 3.0 and pts[:, 2].min() > 3.0 - found.depth
    assert len(pts) == pytest.approx(2 * np.pi * found.radius * found.depth / found.spacing ** 2, rel=0.3)


def _bar_with_bore(blind_depth: float | None = None):
    """An 80 x 30 x 30 bar with a radius-6 bore along x: through, or two blind holes ``blind_depth`` deep from
    the two ends (a web between them)."""
    bar = trimesh.creation.box((80.0, 30.0, 30.0))
    turn = trimesh.transformations.rotation_matrix(np.pi / 2, (0, 1, 0))
    if blind_depth is None:
        return bar.difference(trimesh.creation.cylinder(radius=6.0, height=100.0, sections=96, transform=turn))
    for side in (-1, 1):
        hole = trimesh.creation.cylinder(radius=6.0, height=2 * blind_depth, sections=96, transform=turn)
        bar = bar.difference(hole.apply_translation((side * 40.0, 0, 0)))
    return bar


def _clevis():
    """Two 8 mm lugs on a base, 44 mm apart, with a coaxial radius-6 pin hole through both: air between them."""
    base = trimesh.creation.box((60.0, 30.0, 8.0)).apply_translation((0, 0, -4.0))
    lugs = [trimesh.creation.box((8.0, 30.0, 40.0)).apply_translation((s * 26.0, 0, 20.0)) for s in (-1, 1)]
    turn = trimesh.transformations.rotation_matrix(np.pi / 2, (0, 1, 0))
    pin = trimesh.creation.cylinder(radius=6.0, height=100.0, sections=96, transform=turn).apply_translation((0, 0, 25.0))
    return trimesh.boolean.union([base, *lugs]).difference(pin)


def _stubs(centre_x, half, z=0.0):
    """Hole cylinder surfaces (radius 6, axis x) covering [c - half, c + half] for each centre in ``centre_x``."""
    from csgfit.assemble.surfaces import CylinderSurface

    return [CylinderSurface(np.array([1.0, 0, 0]), np.array([c, 0, z]), 6.0, -half, half, False, np.arange(0))
            for c in centre_x]


def test_a_bore_seen_only_from_its_two_ends_is_joined_through():
    from csgfit.assemble.holes import bore_joins

    mesh = _bar_with_bore()
    scan = virtual_scan(mesh, replace(SCANNER_PRESETS["full_clean"], random_pose=False, diag_mm=None), seed=0)
    (join,) = bore_joins(scan.points, _normals(scan.points, mesh), _stubs((-35.0, 35.0), 5.0), tol=0.8,
                         spacing=0.8)
    assert join.kind == "coaxial" and join.radius == 6.0
    assert join.wall.depth == pytest.approx(60.0) and join.hi - join.lo == pytest.approx(80.0)


def test_two_blind_holes_with_a_web_between_them_stay_two():
    from csgfit.assemble.holes import bore_joins

    mesh = _bar_with_bore(blind_depth=30.0)
    pts, face = trimesh.sample.sample_surface_even(mesh, 20000, seed=0)  # the web's faces are sampled too
    assert bore_joins(pts, mesh.face_normals[face], _stubs((-35.0, 35.0), 5.0), tol=0.8, spacing=0.8) == []


def test_the_coaxial_pin_holes_of_a_clevis_are_not_joined_across_the_air_between_them():
    from csgfit.assemble.holes import bore_joins

    mesh = _clevis()
    scan = virtual_scan(mesh, replace(SCANNER_PRESETS["full_clean"], random_pose=False, diag_mm=None), seed=0)
    assert bore_joins(scan.points, _normals(scan.points, mesh), _stubs((-26.0, 26.0), 4.0, z=25.0), tol=0.8,
                      spacing=0.8) == []


@pytest.mark.slow
def test_a_scanned_pipe_tee_comes_back_with_its_bores_through():
    # the conditions benchmark's mm_6_views pipe tee: its bores were fitted from each opening and left a plug
    # in the middle (IoU 0.515, 5 primitives, verdict good); joined: measured IoU 0.988, CD 0.0024, 4 primitives
    from csgfit import fit_primitives
    from csgfit.metrics import volumetric_iou
    from csgfit.synthetic.scanner import ScannerConfig

    scene = make_scene("pipe_tee", 7005)
    scan = virtual_scan(scene.mesh, ScannerConfig(views=6, diag_mm=100.0, noise_frac=0.0005, registration_frac=0.0005,
                                                  registration_deg=0.05, stray_frac=0.005), seed=7005)
    fit = fit_primitives(scan.points, seed=0, threads=1)
    assert fit.metrics["n_prims"] == 4 and fit.metrics["verdict"] == "good"
    assert fit.metrics["n_bore_joins"] == 2  # the run's two bores through the middle, the branch into the run
    assert volumetric_iou(scan.mesh, fit.to_mesh()) > 0.95
