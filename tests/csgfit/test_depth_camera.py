"""csgfit.synthetic.depth_camera: one seeded view (or two) in metres and the camera's frame, with the errors a
depth camera makes: range-squared noise, depth layers, waves, smeared silhouettes, dropouts, the support."""
from __future__ import annotations

import numpy as np
import pytest
import trimesh

from csgfit.exceptions import ParameterError
from csgfit.geometry import raycasting_scene, surface_distance
from csgfit.synthetic.depth_camera import (DEPTH_CAMERA_PRESETS, capture_statistics, depth_camera_preset,
                                           depth_capture)

BOX = trimesh.creation.box(extents=[0.16, 0.06, 0.22])


def test_seeded_metres_camera_frame():
    cfg = depth_camera_preset("depth_camera", size=0.28, range_m=0.77)
    a, b = depth_capture(BOX, cfg, seed=3), depth_capture(BOX, cfg, seed=3)
    assert np.array_equal(a.points, b.points) and np.array_equal(a.on_part, b.on_part)
    assert not np.array_equal(a.points, depth_capture(BOX, cfg, seed=4).points)
    part = a.points[a.on_part]
    assert 2000 < len(part) < 60000
    assert 0.6 < np.median(part[:, 2]) < 0.8  # z forward, the part about 0.77 m away
    assert np.ptp(part, axis=0).max() < 0.3 and a.scale == pytest.approx(0.28 / np.linalg.norm([0.16, 0.06, 0.22]))
    # on the posed part's surface, within the sensor's errors (a few mm at this range)
    dist = surface_distance(a.part_mesh, part[::7])
    assert np.median(dist) < 0.002 and np.quantile(dist, 0.99) < 0.01
    assert (~a.on_part).any()  # the support plane around it


def test_statistics_follow_the_range_squared():
    near = depth_capture(BOX, depth_camera_preset("depth_camera", size=0.28, range_m=0.5, support=False), seed=1)
    far = depth_capture(BOX, depth_camera_preset("depth_camera", size=0.28, range_m=1.0, support=False), seed=1)
    sn, sf = capture_statistics(near.points), capture_statistics(far.points)
    assert sf["noise"] > 2 * sn["noise"]  # sigma ~ z^2: x4 from 0.5 to 1.0 m
    assert sf["layer_step"] > 2 * sn["layer_step"] and sf["layered"] > 0.9
    assert sf["spacing"] > 1.5 * sn["spacing"]


def test_two_views_see_both_sides():
    one = depth_capture(BOX, DEPTH_CAMERA_PRESETS["depth_camera"], seed=2)
    two = depth_capture(BOX, DEPTH_CAMERA_PRESETS["depth_camera_2"], seed=2)
    mesh = one.part_mesh
    for cap, lo, hi in ((one, 0.2, 0.75), (two, 0.75, 1.01)):
        p = cap.points[cap.on_part]
        tri = _closest_faces(cap.part_mesh, p[::5])
        dirs, counts = np.unique(np.round(cap.part_mesh.face_normals[tri], 1), axis=0, return_counts=True)
        seen = dirs[counts >= 0.03 * len(tri)]  # a face direction holding 3 % of the points was seen
        assert len(seen) >= 2 and len(p) > 1000
        share = len(seen) / 6  # of the box's six faces
        assert lo <= share <= hi, share


def _closest_faces(mesh, points):
    import open3d as o3d

    ans = raycasting_scene(mesh).compute_closest_points(o3d.core.Tensor(np.asarray(points, np.float32)))
    return ans["primitive_ids"].numpy().astype(np.int64)


def test_bad_settings_are_one_line_errors():
    with pytest.raises(ParameterError, match="unknown depth camera preset"):
        depth_camera_preset("lidar")
    with pytest.raises(ParameterError, match="unknown depth camera setting"):
        depth_camera_preset("depth_camera", colour=True)
    with pytest.raises(ParameterError, match="farther away"):
        depth_capture(BOX, depth_camera_preset("depth_camera", size=1.0, range_m=0.5))
    with pytest.raises(ParameterError, match="seed"):
        depth_capture(BOX, seed=-1)
    with pytest.raises(ParameterError, match="without faces"):
        depth_capture((np.zeros((3, 3)), np.zeros((0, 3), int)))
