"""csgfit batch: local pool and dask (local cluster) on 4 small scans; failures reported, reruns skip."""
from __future__ import annotations

import json

import numpy as np
import pytest

from csgfit.batch import fit_batch, find_scans
from csgfit.exceptions import ConfigError, InputFileError
from csgfit.exchange.io import write_cloud
from csgfit.synthetic.scenes import make_scene, scan_scene


@pytest.fixture(scope="module")
def scan_dir(tmp_path_factory):
    d = tmp_path_factory.mktemp("scans")
    for i, kind in enumerate(["box", "box", "sphere_on_box"]):
        scene = make_scene(kind, i)
        pts, nrm = scan_scene(scene, n_points=3000, seed=i)
        write_cloud(d / f"part{i}.ply", pts, nrm)
    (d / "broken.ply").write_bytes(b"ply\nformat ascii 1.0\nelement vertex 5\nproperty float x\nend_header\n1\n")
    (d / "notes.txt").write_text("not a scan")
    return d


def test_find_scans(scan_dir, tmp_path):
    assert [p.name for p in find_scans(scan_dir)] == ["broken.ply", "part0.ply", "part1.ply", "part2.ply"]
    with pytest.raises(InputFileError):
        find_scans(tmp_path / "missing")
    with pytest.raises(InputFileError):
        find_scans(tmp_path)


@pytest.mark.slow
@pytest.mark.parametrize("engine", ["local", "dask"])
def test_batch_engines(scan_dir, tmp_path, engine):
    if engine == "dask":
        pytest.importorskip("dask.distributed")
    out = tmp_path / engine
    rep = fit_batch(scan_dir, out, workers=2, engine=engine, pipeline="fast", progress=False)
    assert rep.counts == {"ok": 3, "skipped": 0, "failed": 1}
    assert [r.name for r in rep.failed] == ["broken"] and "\n" not in rep.failed[0].error
    for i in range(3):
        assert (out / f"part{i}" / "tree.json").is_file() and (out / f"part{i}" / "mesh.stl").is_file()
    doc = json.loads((out / "batch_report.json").read_text())
    assert doc["counts"]["failed"] == 1 and len(doc["results"]) == 4
    # re-running skips what is done and retries only the failure
    rep2 = fit_batch(scan_dir, out, workers=1, engine="local", pipeline="fast", progress=False)
    assert rep2.counts == {"ok": 0, "skipped": 3, "failed": 1}


@pytest.mark.slow
def test_batch_same_trees_as_single_runs(scan_dir, tmp_path):
    a = fit_batch(scan_dir, tmp_path / "a", workers=1, pipeline="fast", progress=False)
    b = fit_batch(scan_dir, tmp_path / "b", workers=2, pipeline="fast", progress=False)
    assert a.counts == b.counts
    for i in range(3):
        ta = (tmp_path / "a" / f"part{i}" / "tree.json").read_bytes()
        assert ta == (tmp_path / "b" / f"part{i}" / "tree.json").read_bytes()


def test_unknown_engine(scan_dir, tmp_path):
    with pytest.raises(ConfigError):
        fit_batch(scan_dir, tmp_path, engine="spark")


def test_cli_batch(scan_dir, tmp_path, capsys):
    from csgfit.cli import main

    rc = main(["batch", str(scan_dir), "-o", str(tmp_path / "o"), "--workers", "1", "--pipeline", "fast", "-q"])
    err = capsys.readouterr().err
    assert rc == 1 and "broken" in err and "Traceback" not in err     # one failure -> non-zero exit
    assert sorted(p.name for p in (tmp_path / "o").iterdir()) == ["batch_report.json", "part0", "part1", "part2"]
