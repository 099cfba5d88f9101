"""Primitive: templates, frames, inside tests, meshes, serialisation."""
from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest

from csgfit.exceptions import ParameterError
from csgfit.csg.primitives import BOX_EXPONENT, KIND_PARAMS, Primitive, kind_params, quaternion_from_matrix
from regpn import supershape as ss

RNG_SEED = 1234


def _random_rotation(rng):
    from scipy.spatial.transform import Rotation

    return Rotation.random(random_state=rng).as_matrix()


def _random_prim(rng, kind):
    return Primitive.from_template(kind, rng.uniform(-5, 5, 3), rng.uniform(0.5, 3.0, 3), _random_rotation(rng))


# ------------------------------------------------------------------ templates
def test_box_template_is_bounded_cube():
    p = KIND_PARAMS["box"]
    assert p[0] == p[4] == 4 and np.all(p[[1, 2, 3, 5, 6, 7]] == BOX_EXPONENT)
    assert ss.volume(p) == pytest.approx(8.0, rel=1e-3)
    rng = np.random.default_rng(RNG_SEED)
    pts = rng.uniform(-1.3, 1.3, (40_000, 3))
    exact = np.all(np.abs(pts) <= 1, axis=1)
    assert np.mean(Primitive(p).contains(pts) != exact) < 0.002  # CSG_NOTES: 0.02 % at n = 100


def test_cylinder_template_is_unit_cylinder():
    """Circle in theta, square in phi: radius 1, z in [-1, 1], volume 2 pi."""
    p = KIND_PARAMS["cylinder"]
    assert ss.volume(p) == pytest.approx(2 * np.pi, rel=1e-3)
    rng = np.random.default_rng(RNG_SEED)
    pts = rng.uniform(-1.3, 1.3, (40_000, 3))
    exact = (np.hypot(pts[:, 0], pts[:, 1]) <= 1) & (np.abs(pts[:, 2]) <= 1)
    assert np.mean(Primitive(p).contains(pts) != exact) < 0.002
    verts, _ = Primitive(p).to_mesh()
    assert np.abs(verts[:, 2]).max() == pytest.approx(1.0, abs=1e-12)
    assert np.hypot(verts[:, 0], verts[:, 1]).max() == pytest.approx(1.0, abs=1e-12)


def test_sphere_and_constructors_volumes():
    s = Primitive.sphere([1, 2, 3], 2.0)
    assert s.volume() == pytest.approx(4 / 3 * np.pi * 8, rel=1e-9)
    b = Primitive.box([0, 0, 0], [2, 4, 6])
    assert b.volume() == pytest.approx(48.0, rel=1e-3)
    c = Primitive.cylinder([0, 0, 0], [1, 1, 1], 0.5, 3.0)
    assert c.volume() == pytest.approx(np.pi * 0.25 * 3.0, rel=1e-3)
    assert kind_params("box", 60.0)[1] == 60.0
    with pytest.raises(ParameterError):
        kind_params("torus")


def test_cylinder_axis_and_extent():
    axis = np.array([1.0, -2.0, 0.5])
    u = axis / np.linalg.norm(axis)
    c = Primitive.cylinder([1, 2, 3], axis, 0.4, 5.0)
    np.testing.assert_allclose(c.matrix @ [0, 0, 1], u, atol=1e-12)
    centre = np.array([1.0, 2.0, 3.0])
    along = centre + np.outer([-2.45, 0.0, 2.45, 2.55, -2.6], u)
    assert c.contains(along).tolist() == [True, True, True, False, False]
    side = np.cross(u, [0, 0, 1.0])
    side /= np.linalg.norm(side)
    assert c.contains(centre + np.outer([0.39, 0.41], side)).tolist() == [True, False]
    for axis in ([0, 0, 1], [0, 0, -1], [0, 1e-17, -1]):
        np.testing.assert_allclose(Primitive.cylinder([0, 0, 0], axis, 1, 1).matrix @ [0, 0, 1],
                                   np.array(axis) / np.linalg.norm(axis), atol=1e-12)


# ------------------------------------------------------------------ frames
def test_local_world_inverse_and_transformed():
    rng = np.random.default_rng(RNG_SEED)
    p = _random_prim(rng, "box")
    pts = rng.normal(size=(500, 3)) * 4
    np.testing.assert_allclose(p.to_world(p.to_local(pts)), pts, atol=1e-12)
    rot, t = _random_rotation(rng), rng.normal(size=3)
    q = p.transformed(rot, t)
    assert np.array_equal(q.contains(pts @ rot.T + t), p.contains(pts))
    np.testing.assert_allclose(q.inside_outside(pts @ rot.T + t), p.inside_outside(pts), atol=1e-9)


def test_quaternion_normalisation_keeps_unit_bits():
    q = quaternion_from_matrix(_random_rotation(np.random.default_rng(3)))
    p = Primitive(KIND_PARAMS["box"], rotation=q)
    assert np.array_equal(p.rotation, q)
    p2 = Primitive(KIND_PARAMS["box"], rotation=[2.0, 0, 0, 0])
    assert p2.rotation.tolist() == [1.0, 0.0, 0.0, 0.0]


def test_surface_distance_approx_in_world_units():
    b = Primitive.box([10, 0, 0], [2, 4, 6])
    pts = np.array([[10, 0, 0], [10.5, 0, 0], [10, 1.5, 0], [10, 0, 4], [10, 0, -3]])
    np.testing.assert_allclose(b.surface_distance_approx(pts), [1.0, 0.5, 0.5, -1.0, 0.0], atol=1e-9)


def test_aabb_of_rotated_box():
    q = quaternion_from_matrix(np.array([[np.cos(np.pi / 4), -np.sin(np.pi / 4), 0],
                                         [np.sin(np.pi / 4), np.cos(np.pi / 4), 0], [0, 0, 1]]))
    box = Primitive.box([1, 1, 1], [2, 2, 2], rotation=q).aabb()
    np.testing.assert_allclose(box[1] - 1, [np.sqrt(2), np.sqrt(2), 1.0], rtol=0.01)
    np.testing.assert_allclose(box[0] + box[1], [2, 2, 2], atol=1e-9)


# ------------------------------------------------------------------ meshes
@pytest.mark.parametrize("kind", ["box", "cylinder", "sphere", "rounded_box"])
def test_meshes_watertight_outward_and_close_to_volume(kind):
    p = _random_prim(np.random.default_rng(7), kind)
    tm = p.to_trimesh()
    assert tm.is_watertight and tm.is_winding_consistent
    assert tm.volume > 0
    assert p.to_manifold().volume() == pytest.approx(p.volume(), rel=0.005)
    assert tm.volume == pytest.approx(p.volume(), rel=0.005)


def test_mesh_resolution_is_corner_aligned_for_boxes():
    box = Primitive.box([0, 0, 0], [1, 1, 1])
    assert box.mesh_resolution(100, 50) == (104, 52)
    assert Primitive.sphere([0, 0, 0], 1).mesh_resolution(100, 50) == (100, 50)
    v1, f1 = box.to_mesh(resolution=(16, 8))
    v2, f2 = box.to_mesh(16, 8)
    assert np.array_equal(v1, v2) and np.array_equal(f1, f2)
    assert len(v1) == 16 * 7 + 2
    # the corner of the parametrisation (theta = phi = 45 degrees) is a mesh vertex
    v, _ = box.to_mesh(16, 8, local=True)
    corner = ss.surface_points(np.pi / 4, np.pi / 4, box.shape)
    assert np.min(np.linalg.norm(v - corner, axis=1)) < 1e-12
    with pytest.raises(ParameterError):
        box.to_mesh(2, 1)


def test_contains_agrees_with_mesh_occupancy():
    import open3d as o3d

    rng = np.random.default_rng(11)
    p = _random_prim(rng, "cylinder")
    v, f = p.to_mesh()
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.core.Tensor(v.astype(np.float32)), o3d.core.Tensor(f.astype(np.uint32)))
    lo, hi = p.aabb()
    pts = rng.uniform(lo - 0.1, hi + 0.1, (20_000, 3))
    occ = scene.compute_occupancy(o3d.core.Tensor(pts.astype(np.float32))).numpy() > 0.5
    assert np.mean(occ == p.contains(pts)) > 0.995


# ------------------------------------------------------------------ serialisation and validation
def test_dict_round_trip_is_exact():
    rng = np.random.default_rng(5)
    p = dataclasses.replace(_random_prim(rng, "rounded_box"), name="r1")
    d = json.loads(json.dumps(p.to_dict()))
    assert set(d) == {"type", "name", "params", "pose", "description"}  # rounded boxes have no "dims"
    assert d["description"].startswith("rounded rectangular block with rounded edges, 4 sides")
    assert list(d["params"]) == ["m", "n1", "n2", "n3", "M", "N1", "N2", "N3", "a", "b"]
    q = Primitive.from_dict(d)
    assert q == p and hash(q) == hash(p)
    assert "name" not in Primitive.sphere([0, 0, 0], 1).to_dict()


def test_frozen_and_read_only():
    p = Primitive.sphere([0, 0, 0], 1)
    with pytest.raises(dataclasses.FrozenInstanceError):
        p.kind = "box"
    with pytest.raises(ValueError):
        p.translation[0] = 1.0


@pytest.mark.parametrize("kwargs, word", [
    ({"shape": [4, 0, 2, 2, 4, 2, 2, 2, 1, 1]}, "n1"),
    ({"shape": [4, 2, 2]}, "shape"),
    ({"scale": [1, 0, 1]}, "scale"),
    ({"rotation": [0, 0, 0, 0]}, "quaternion"),
    ({"rotation": [1, 0, 0]}, "rotation"),
    ({"translation": [0, np.nan, 0]}, "translation"),
    ({"kind": "pyramid"}, "kind"),
    ({"kind": "torus"}, "torus shape must be one parameter"),
    ({"kind": "cone", "shape": [1.5]}, "taper"),
])
def test_invalid_primitive_raises_parameter_error(kwargs, word):
    args = {"shape": KIND_PARAMS["sphere"], **kwargs}
    with pytest.raises(ParameterError, match=word) as info:
        Primitive(**args)
    assert "\n" not in str(info.value)


def test_invalid_constructor_values():
    with pytest.raises(ParameterError):
        Primitive.cylinder([0, 0, 0], [0, 0, 0], 1, 1)
    with pytest.raises(ParameterError):
        Primitive.sphere([0, 0, 0], -1)
    with pytest.raises(ParameterError):
        Primitive.box([0, 0, 0], [1, 1, 1], rotation=np.diag([1.0, 1.0, -1.0]))


@pytest.mark.parametrize("shape, scale, text", [
    ([6, 1000, 400, 400, 4, 100, 100, 100, 1, 1], [17, 17, 6],
     "hexagonal prism, 6 sides, across-flats 34.0, across-corners 39.0, height 12.0"),
    ([5, 2, 7, 7, 4, 100, 100, 100, 1, 1], [10, 10, 3], "star prism, 5 points, outer diameter 47.6, inner 20.0"),
    ([4, 6, 6, 6, 4, 100, 100, 100, 1, 1], [30, 20, 2], "rounded rectangular prism, 4 sides, across-flats 60.0 x 40.0"),
    ([4, 2, 2, 2, 4, 2, 2, 2, 1, 1], [3, 3, 2], "ellipsoid, diameters 6.00 x 6.00 x 4.00"),
])
def test_description_reads_the_shape_from_its_curves(shape, scale, text):
    from csgfit.report.describe import describe

    prim = Primitive(np.array(shape, float), [0, 0, 0], None, scale, "supershape")
    assert describe(prim).startswith(text)
    assert describe(Primitive.cone([0, 0, 0], [0, 0, 1], 4, 8, 4), "mm") == \
        "cone, diameters 16.0 and 8.00 mm, height 4.00 mm, half angle 45.0 deg"
