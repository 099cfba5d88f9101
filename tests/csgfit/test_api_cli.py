"""fit_primitives and the csgfit CLI on seeded synthetic parts (thresholds measured, see each case)."""
from __future__ import annotations

import json
import os
import signal
import subprocess
import sys

import numpy as np
import pytest
import trimesh
from scipy.spatial import cKDTree

import csgfit
from csgfit.cli import main
from csgfit.csg.evaluate import mesh_of
from csgfit.csg.serialize import loads_tree_json
from csgfit.exceptions import ConfigError, CsgfitError
from csgfit.synthetic.scenes import make_scene, scan_scene

N_POINTS = 10000
# (kind, scene seed, scan kwargs, primitives, max cd, min IoU). cd: symmetric point-to-point Chamfer on
# 20k samples / GT diagonal (sampling floor ~0.0033 here); measured values in the comments.
CASES = [
    ("box", 0, {}, 1, 0.0047, 0.999),                     # 0.00433 / 0.9995
    ("plate_holes", 0, {}, 2, 0.0041, 0.998),             # box with a through-hole: 0.00371 / 0.9984
    ("plate_holes", 5, {}, 5, 0.0042, 0.999),             # plate with 4 holes: 0.00380 / 0.9996
    ("flange", 0, {}, 6, 0.0039, 0.999),                  # 0.00359 / 0.9993
    ("l_bracket", 0, {}, 4, 0.0043, 0.999),               # 0.00391 / 0.9992
    ("shaft_collar", 0, {}, 2, 0.0039, 0.998),            # 0.00351 / 0.9990
    ("plate_holes", 5, {"noise": 0.005, "outliers": 0.01}, 5, 0.0042, 0.989),  # 0.00380 / 0.9898 snapped (0.9929 not)
]


def _scan(kind, seed, kw):
    scene = make_scene(kind, seed)
    pts, nrm = scan_scene(scene, N_POINTS, seed=0, **kw)
    return scene, pts, nrm


def _chamfer(a, b, n=20000):
    pa, _ = trimesh.sample.sample_surface(a, n, seed=0)
    pb, _ = trimesh.sample.sample_surface(b, n, seed=1)
    d = 0.5 * (cKDTree(pb).query(pa)[0].mean() + cKDTree(pa).query(pb)[0].mean())
    return d / np.linalg.norm(a.extents)


def _iou(a, b):
    inter = a.intersection(b, engine="manifold").volume
    return inter / a.union(b, engine="manifold").volume


@pytest.fixture(scope="module")
def fits():
    out = {}
    for kind, seed, kw, *_ in CASES:
        scene, pts, nrm = _scan(kind, seed, kw)
        out[(kind, seed, bool(kw))] = (scene, csgfit.fit_primitives(np.c_[pts, nrm], seed=0, threads=1))
    return out


@pytest.mark.parametrize("kind,seed,kw,n_prims,max_cd,min_iou", CASES,
                         ids=[f"{c[0]}{c[1]}{'-noisy' if c[2] else ''}" for c in CASES])
@pytest.mark.slow
def test_parts_are_recovered(fits, kind, seed, kw, n_prims, max_cd, min_iou):
    scene, fit = fits[(kind, seed, bool(kw))]
    mesh = fit.to_mesh()
    assert fit.metrics["valid"] and fit.metrics["fallback"] is False
    assert fit.metrics["n_prims"] == n_prims == len(fit.primitives)
    assert _chamfer(scene.mesh, mesh) <= max_cd
    assert _iou(scene.mesh, mesh) >= min_iou
    # coverage: scan points within 1 % of the diagonal; noise sigma 0.5 % keeps ~95 % of them there
    assert fit.metrics["coverage"] > (0.93 if kw else 0.99)
    assert set(fit.timings) >= {"preprocess", "segmentation", "fit", "assemble", "total"}


def test_tree_json_is_schema_valid_and_remeshes_identically(fits):
    _, fit = fits[("flange", 0, False)]
    text = fit.to_json()
    doc = loads_tree_json(text)  # validates against the shipped schema
    assert doc.tree == fit.tree and doc.seed == 0 and doc.pipeline_name == "default"
    data = json.loads(text)
    assert data["metrics"]["n_prims"] == 6 and data["input"]["n_points"] == N_POINTS
    again = mesh_of(doc.tree, n_theta=128, n_phi=64)
    assert np.array_equal(again.vertices, fit.to_mesh().vertices)
    assert np.array_equal(again.faces, fit.to_mesh().faces)


def test_csgfit_accessors(fits, tmp_path):
    _, fit = fits[("l_bracket", 0, False)]
    o3d_mesh = fit.to_open3d()
    assert len(o3d_mesh.triangles) == len(fit.to_mesh().faces) and o3d_mesh.has_vertex_normals()
    assert sorted(p.kind for p in fit.primitives) == ["box", "box", "cylinder", "cylinder"]
    path = fit.save(tmp_path / "t.json")
    assert path.read_text() == fit.to_json()
    assert "4 primitives" in repr(fit)


def test_what_the_fit_went_without_is_warned_and_noted_in_tree_json(monkeypatch):
    """A regressor failing on the part (an expected error, csgfit.fit.REGRESSOR_ERRORS): the fit goes on with
    its other starts, warns the cause and keeps it in metrics["notes"]; the tree.json stays schema-valid. A fit
    with nothing to say has no notes."""
    from csgfit.exceptions import FitWarning
    from csgfit.fit import clusters

    class Failing:
        def predict(self, clouds, refine=False):
            raise ValueError("cannot take this cloud")

        def predict_symmetry(self, clouds, k=3, seed=0):
            raise ValueError("cannot take this cloud")

    scene = make_scene("polygon_prism", 2010, random_pose=True)
    pts, nrm = scan_scene(scene, n_points=6000, seed=1)
    monkeypatch.setattr(clusters, "load_regressor", lambda weights: Failing())
    with pytest.warns(FitWarning, match="regressor failed"):
        fit = csgfit.fit_primitives(np.c_[pts, nrm], seed=0, threads=1)
    notes = fit.metrics["notes"]
    assert notes and all("ValueError: cannot take this cloud" in n for n in notes), notes
    assert fit.metrics["fallback"] is False and fit.tree.n_primitives >= 1
    doc = json.loads(fit.to_json())
    assert doc["metrics"]["notes"] == notes
    loads_tree_json(fit.to_json())  # validates against the shipped schema
    monkeypatch.undo()
    assert "notes" not in csgfit.fit_primitives(np.c_[pts, nrm], seed=0, threads=1).metrics


def test_same_seed_gives_byte_identical_tree_json():
    _, pts, nrm = _scan("plate_holes", 0, {})
    a = csgfit.fit_primitives(np.c_[pts, nrm], seed=3, threads=1).to_json()
    b = csgfit.fit_primitives(np.c_[pts, nrm], seed=3, threads=1).to_json()
    assert a == b


def test_points_without_normals_and_overrides():
    scene, pts, _ = _scan("box", 0, {})
    fit = csgfit.fit_primitives(pts[::2], seed=0, threads=1, **{"assemble.size_penalty": 0.002})
    assert fit.metrics["valid"] and fit.metrics["n_prims"] <= 2  # estimated normals: measured 2
    assert _iou(scene.mesh, fit.to_mesh()) > 0.99
    with pytest.raises(ConfigError):
        csgfit.fit_primitives(pts, **{"assemble.no_such_key": 1})
    with pytest.raises(ConfigError):
        csgfit.fit_primitives(pts, pipeline="no_such_pipeline")
    with pytest.raises(CsgfitError):
        csgfit.fit_primitives(pts, seed=-1)


# ------------------------------------------------------------------------------------------------ CLI
@pytest.fixture(scope="module")
def scan_file(tmp_path_factory):
    from csgfit.exchange.io import write_cloud

    _, pts, nrm = _scan("plate_holes", 0, {})
    path = tmp_path_factory.mktemp("scan") / "plate.ply"
    write_cloud(path, pts, nrm)
    return path


def _lines(text):
    return [ln for ln in text.splitlines() if ln.strip()]


def test_cli_fit_and_mesh(tmp_path, scan_file, capsys):
    tree, stl, scad = tmp_path / "tree.json", tmp_path / "part.stl", tmp_path / "part.scad"
    assert main([str(scan_file), "-o", str(tree), "--mesh", str(stl), "--scad", str(scad), "-q",
                 "--threads", "1"]) == 0
    assert tree.is_file() and stl.is_file() and scad.is_file()
    assert oct(tree.stat().st_mode & 0o777) != oct(0o600)
    doc = loads_tree_json(tree.read_text())
    assert doc.tree.n_primitives == 2 and doc.input.file == "plate.ply"
    again = tmp_path / "again.stl"
    assert main(["mesh", str(tree), "-o", str(again)]) == 0
    assert again.read_bytes() == stl.read_bytes()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["again.stl", "part.scad", "part.stl", "tree.json"]
    capsys.readouterr()


def test_cli_missing_file_is_one_line_exit_2(tmp_path, capsys):
    out = tmp_path / "tree.json"
    assert main([str(tmp_path / "missing.ply"), "-o", str(out)]) == 2
    err = capsys.readouterr().err
    assert len(_lines(err)) == 1 and err.startswith("error:") and "missing.ply" in err
    assert list(tmp_path.iterdir()) == []


def test_cli_state_is_per_invocation_and_a_host_keeps_its_sigint(tmp_path, capsys):
    before, finders = signal.getsignal(signal.SIGINT), list(sys.meta_path)
    missing, out = str(tmp_path / "missing.ply"), str(tmp_path / "tree.json")
    assert main([missing, "-o", out, "-v"]) == 2
    assert "Traceback" in capsys.readouterr().err        # -v: the traceback too
    assert main([missing, "-o", out]) == 2
    assert "Traceback" not in capsys.readouterr().err    # the next run does not inherit -v
    assert signal.getsignal(signal.SIGINT) is before and sys.meta_path == finders


def test_cli_unknown_pipeline_is_one_line_exit_6_without_output(tmp_path, scan_file, capsys):
    out, stl = tmp_path / "tree.json", tmp_path / "m.stl"
    assert main([str(scan_file), "-o", str(out), "--mesh", str(stl), "--pipeline", "nope"]) == 6
    err = capsys.readouterr().err
    assert len(_lines(err)) == 1 and "unknown pipeline 'nope'" in err
    assert list(tmp_path.iterdir()) == []


def test_cli_bad_output_folder_and_usage(tmp_path, scan_file, capsys):
    assert main([str(scan_file), "-o", str(tmp_path / "nodir" / "t.json")]) == 5
    assert len(_lines(capsys.readouterr().err)) == 1
    assert main([str(scan_file)]) == 2  # -o is required: a usage error
    assert main(["--help"]) == 0
    assert "csgfit SCAN -o tree.json" in capsys.readouterr().out


def test_console_script_and_fast_import(tmp_path):
    env = {**os.environ, "PYTHONPATH": os.getcwd()}
    code = "import sys, csgfit; print(csgfit.__version__); " \
           "print(sorted(m for m in ('torch', 'open3d', 'trimesh', 'manifold3d') if m in sys.modules))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, check=True)
    assert out.stdout.splitlines()[1] == "[]"
    res = subprocess.run([sys.executable, "-m", "csgfit.cli", str(tmp_path / "none.ply"), "-o",
                          str(tmp_path / "t.json")], capture_output=True, text=True, env=env)
    assert res.returncode == 2 and len(_lines(res.stderr)) == 1 and "Traceback" not in res.stderr


@pytest.mark.slow
def test_a_scan_far_from_the_origin_fits_as_it_does_near_it():
    """A part 1 km from the origin (a scan in a site's frame, mm) is fitted in small coordinates and handed back
    in the input's: the same tree, moved by the offset (at that distance float32 stages lose 0.06 mm)."""
    from csgfit.api import local_origin

    pts, _ = scan_scene(make_scene("l_bracket", 0), 3000, seed=0)
    assert not local_origin(pts).any()  # near the origin: coordinates untouched
    offset = np.array([1.0e6, -2.0e6, 5.0e5])
    assert local_origin(pts + offset).tolist() == offset.tolist()
    near = csgfit.fit_primitives(pts, seed=0, threads=1)
    far = csgfit.fit_primitives(pts + offset, seed=0, threads=1)
    assert far.origin.tolist() == offset.tolist() and far.metrics["verdict"] == near.metrics["verdict"] == "good"
    assert [p.kind for p in far.primitives] == [p.kind for p in near.primitives]
    for a, b in zip(near.primitives, far.primitives):
        np.testing.assert_allclose(b.translation - offset, a.translation, atol=1e-6)
        np.testing.assert_allclose(b.scale, a.scale, rtol=1e-9)
    np.testing.assert_allclose(far.to_mesh().bounds - offset, near.to_mesh().bounds, atol=1e-6)
    assert far.input.bbox[0][0] > 9.9e5  # the summary describes the input as given
    np.testing.assert_allclose(far.scan_points - offset, near.scan_points, atol=1e-6)  # the checked points, moved


def test_summary_shows_the_seen_surface_distance_not_the_closed_back(capsys):
    """A part scanned from one side: the summary's cd is the guard's (seen-surface) distance, with its share,
    not the symmetric one that charges the closed, unseen back."""
    from types import SimpleNamespace

    from csgfit.cli import _summary

    fit = SimpleNamespace(metrics={"n_prims": 2, "cd": 0.0912, "cd_seen": 0.00412, "seen": 0.62, "coverage": 0.97,
                                   "verdict": "partial"}, timings={}, tree=None)
    _summary(fit, 1.0, verbose=False)
    out = capsys.readouterr().out
    assert "0.00412" in out and "0.62" in out and "partial" in out and "0.0912" not in out
    fit.metrics.update(cd_seen=None, seen=None)  # no check against the scan: the plain distance
    _summary(fit, 1.0, verbose=False)
    assert "0.0912" in capsys.readouterr().out
