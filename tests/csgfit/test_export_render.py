"""Mesh export, quick-look rendering (OpenSCAD: test_export_scad.py, STEP: test_export_step.py)."""
from __future__ import annotations

import numpy as np
import pytest

from csgfit.csg import CSGTree, mesh_of
from csgfit.exceptions import CsgfitError, OutputError, ParameterError
from csgfit.exchange.export import MESH_FORMATS, export_mesh
from csgfit.csg.primitives import Primitive
from csgfit.report.render import render_fit, render_points


@pytest.fixture(scope="module")
def plate() -> CSGTree:
    body = CSGTree.union(Primitive.box([0, 0, 0], [4, 3, 1]), Primitive.sphere([1, 1, 0.5], 0.6))
    holes = [Primitive.cylinder([x, -0.5, 0], [0, 0, 1], 0.3, 2) for x in (-1.0, 0.5)]
    return CSGTree.difference(body, *holes).transformed([0.95, 0.2, 0.1, -0.2], [1.0, 2.0, 3.0])


@pytest.fixture(scope="module")
def plate_mesh(plate):
    return mesh_of(plate)


# ------------------------------------------------------------------ meshes
@pytest.mark.parametrize("ext", sorted(MESH_FORMATS))
def test_export_mesh_formats_load_back(plate_mesh, tmp_path, ext):
    import trimesh

    path = export_mesh(plate_mesh, tmp_path / f"part{ext}")
    loaded = trimesh.load(path, force="mesh")
    assert loaded.is_watertight
    assert loaded.volume == pytest.approx(plate_mesh.volume, rel=1e-5)
    assert [p.name for p in tmp_path.iterdir()] == [f"part{ext}"]  # no temporary left behind


def test_export_mesh_accepts_tree_and_primitive(plate, tmp_path):
    import trimesh

    p = export_mesh(plate, tmp_path / "tree.ply", n_theta=32, n_phi=16)
    assert trimesh.load(p, force="mesh").is_watertight
    q = export_mesh(Primitive.sphere([0, 0, 0], 1), tmp_path / "s.stl")
    assert trimesh.load(q, force="mesh").volume == pytest.approx(4 / 3 * np.pi, rel=0.005)


def test_export_mesh_errors(plate_mesh, tmp_path):
    with pytest.raises(OutputError, match="extension"):
        export_mesh(plate_mesh, tmp_path / "part.xyz")
    with pytest.raises(OutputError):
        export_mesh(plate_mesh, tmp_path / "missing" / "part.stl")
    with pytest.raises(ParameterError):
        export_mesh("not a mesh", tmp_path / "part.stl")
    empty = CSGTree.difference(Primitive.box([0, 0, 0], [1, 1, 1]), Primitive.box([0, 0, 0], [2, 2, 2]))
    with pytest.raises(CsgfitError, match="empty"):
        export_mesh(empty, tmp_path / "empty.stl")
    assert list(tmp_path.iterdir()) == []


# OpenSCAD output: tests/csgfit/test_export_scad.py


# ------------------------------------------------------------------ rendering
def _pixels(path):
    from PIL import Image

    img = np.asarray(Image.open(path).convert("RGB")).astype(int)
    red = (img[..., 0] > 150) & (img[..., 1] < 110) & (img[..., 2] < 110)
    green = (img[..., 1] > 120) & (img[..., 0] < 110) & (img[..., 2] < 110)
    return img.shape, red.sum(), green.sum()


def test_render_fit_shades_the_solid_and_colours_the_deviation(plate_mesh, tmp_path):
    import trimesh

    pts, nrm = trimesh.sample.sample_surface(plate_mesh, 20_000, seed=0)
    pts = pts + 0.02 * np.linalg.norm(plate_mesh.extents) * plate_mesh.face_normals[nrm]  # 2 % outside the fit
    path = render_fit(pts, plate_mesh, tmp_path / "fit.png", views=3, title="plate", units="mm")
    from PIL import Image

    img = np.asarray(Image.open(path).convert("RGB")).astype(int)
    assert img.shape[1] > 1.2 * img.shape[0]  # three views side by side, two rows
    top, bottom = img[: img.shape[0] // 2], img[img.shape[0] // 2:]
    green = (top[..., 1] > 100) & (top[..., 0] < 110) & (top[..., 2] < 110)
    red = (bottom[..., 0] > 150) & (bottom[..., 1] < 120) & (bottom[..., 2] < 120)
    assert green.sum() > 20_000 and red.sum() > 500  # shaded solid on top; points outside the fit are red


def test_shaded_image_shows_a_hole_from_above(plate_mesh):
    from csgfit.report.render import shaded_image

    img = shaded_image(plate_mesh, azim=0.0, elev=89.9, size=200)
    assert img.shape == (200, 200, 3) and 0.0 <= img.min() and img.max() <= 1.0
    solid = np.any(img < 0.99, axis=2)
    assert 0.2 < solid.mean() < 0.95  # the plate fills part of the frame; the background stays white
    hole_pixels = (~solid)[40:160, 40:160].sum()  # inside the plate's outline: the holes let the light through
    assert hole_pixels > 20


def test_render_points_and_errors(tmp_path):
    pts = np.random.default_rng(0).normal(size=(3000, 3))
    path = render_points(pts, tmp_path / "cloud.png", views=2)
    shape, red, green = _pixels(path)
    assert red > 500 and green == 0
    with pytest.raises(OutputError):
        render_points(pts, tmp_path / "cloud.bmp")
    with pytest.raises(ParameterError):
        render_points(pts, tmp_path / "cloud.png", views=0)
    with pytest.raises(ParameterError):
        render_points(pts[:, :2], tmp_path / "cloud.png")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["cloud.png"]
