"""build123d script export (csgfit.exchange.script): the script runs in a fresh interpreter and rebuilds the tree's
solid, every primitive kind included; bad paths and inputs are one-line errors."""
from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest
import trimesh

from csgfit.csg import CSGTree, mesh_of
from csgfit.csg.primitives import Primitive
from csgfit.exceptions import ParameterError
from csgfit.exchange.script import export_script, script_program

TILT = trimesh.transformations.rotation_matrix(0.4, (0.3, -0.5, 0.8))[:3, :3]


def _every_kind() -> CSGTree:
    """A posed box with a cylinder, an elliptic cylinder and a cone cut out, unioned with a sphere, an ellipsoid, a
    torus and a free-form 5-lobed supershape."""
    body = CSGTree.difference(
        Primitive.box((0, 0, 0), (40, 30, 10), TILT),
        Primitive.cylinder((5, 3, 0), TILT[:, 2], 3.0, 14.0),
        Primitive.from_template("cylinder", (-10, -5, 0), (4.0, 2.5, 7.0), TILT),
        Primitive.cone((12, -8, 0), TILT[:, 2], 3.0, 1.5, 14.0))
    star = Primitive(np.array([5, 2.5, 7, 7, 4, 100, 100, 100, 1, 1], float), (0, 25, 0), np.eye(3), (8, 8, 3),
                     "supershape")
    return CSGTree.union(body, Primitive.sphere((-22, 0, 0), 5.0),
                         Primitive.from_template("sphere", (22, 0, 0), (5.0, 3.0, 4.0)),
                         Primitive.torus((0, -25, 0), (0, 0, 1), 6.0, 1.5), star)


def test_the_script_rebuilds_every_kind(tmp_path):
    pytest.importorskip("build123d")
    tree = _every_kind()
    script = export_script(tree, tmp_path / "part.py")
    text = script.read_text()
    for call in ("Box(", "Cylinder(", "extrude(Ellipse(", "Cone(", "Sphere(", "scale(Sphere(1)", "Torus(",
                 "supershape(*supershape_"):
        assert call in text, call
    stl = tmp_path / "part.stl"
    run = subprocess.run([sys.executable, str(script), str(stl)], capture_output=True, text=True, timeout=300,
                         cwd=tmp_path)
    assert run.returncode == 0, run.stderr[-2000:]
    exact = float(run.stdout.splitlines()[0].split("volume")[-1])
    truth = mesh_of(tree, n_theta=256, n_phi=128)
    assert abs(exact - truth.volume) <= 0.01 * truth.volume, (exact, truth.volume)
    assert "warning" not in run.stdout and "FIT_VOLUME = " in text
    import manifold3d

    def man(m):
        return manifold3d.Manifold(manifold3d.Mesh(np.asarray(m.vertices, np.float32), np.asarray(m.faces, np.uint32)))

    a, b = man(trimesh.load(stl)), man(truth)
    assert (a - b).volume() + (b - a).volume() <= 0.02 * truth.volume  # the same solid, placed the same


def test_names_dimensions_and_errors(tmp_path):
    text = script_program(CSGTree.difference(Primitive.box((0, 0, 0), (40, 30, 10)),
                                             Primitive.cylinder((5, 3, 0), (0, 0, 1), 3.0, 14.0, name="bore")))
    assert "box_1_size = (40, 30, 10)" in text and "cylinder_2_bore_r = 3" in text
    assert "part = (box_1() - cylinder_2_bore())" in text
    compile(text, "part.py", "exec")  # valid Python whatever runs it
    # the fit's volume, to warn when OpenCASCADE's booleans rebuild another solid
    assert abs(float(text.split("FIT_VOLUME = ")[1].split()[0]) - (40 * 30 * 10 - np.pi * 9 * 10)) < 0.01 * 12000
    with pytest.raises(ParameterError, match="a build123d script is a .py file"):
        export_script(Primitive.sphere((0, 0, 0), 1.0), tmp_path / "part.txt")
    with pytest.raises(ParameterError, match="expects a CSGTree or Primitive"):
        script_program("not a tree")
    assert not (tmp_path / "part.txt").exists()
