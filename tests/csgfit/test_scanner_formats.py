"""csgfit.exchange.scanner_formats: E57, LAS / LAZ and scanned meshes read as clouds; every broken file is one line."""
from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import trimesh

from csgfit.exceptions import EmptyCloudError, InputFileError
from csgfit.exchange.io import READ_EXTENSIONS, read_cloud

RNG = np.random.default_rng(0)
POINTS = RNG.normal(size=(500, 3)) * [0.1, 0.2, 0.05] + [1.5e6, 2.1e5, 40.0]  # survey-sized coordinates


def _e57(path: Path, scans) -> Path:
    import pye57

    e = pye57.E57(str(path), mode="w")
    for p in scans:
        e.write_scan_raw({"cartesianX": p[:, 0], "cartesianY": p[:, 1], "cartesianZ": p[:, 2],
                          "intensity": np.ones(len(p))})
    e.close()
    return path


def test_e57_every_scan(tmp_path):
    local = POINTS - POINTS.mean(0)  # (pye57 writes single-precision coordinates)
    path = _e57(tmp_path / "site.e57", [local[:300], local[300:]])
    cloud = read_cloud(path)
    assert cloud.normals is None and cloud.points.dtype == np.float64
    np.testing.assert_allclose(cloud.points, local, rtol=0, atol=1e-6)


@pytest.mark.parametrize("ext", [".las", ".laz"])
def test_las_and_laz_scaled_and_offset(tmp_path, ext):
    import laspy

    header = laspy.LasHeader(point_format=3, version="1.2")
    header.scales, header.offsets = [0.0001] * 3, [1.5e6, 2.1e5, 0.0]
    las = laspy.LasData(header)
    las.x, las.y, las.z = POINTS.T
    las.intensity = np.arange(len(POINTS)) % 100
    path = tmp_path / f"site{ext}"
    las.write(str(path))
    np.testing.assert_allclose(read_cloud(path).points, POINTS, rtol=0, atol=1e-4)  # the file's 0.1 mm grid


@pytest.mark.parametrize("ext", [".stl", ".obj", ".ply"])
def test_scanned_meshes_are_sampled_with_face_normals(tmp_path, ext):
    box = trimesh.creation.box(extents=[30.0, 20.0, 10.0])
    path = tmp_path / f"scan{ext}"
    box.export(path)
    cloud = read_cloud(path)
    assert len(cloud) > 50_000 and cloud.normals is not None
    assert np.all(np.abs(cloud.points) <= [15 + 1e-6, 10 + 1e-6, 5 + 1e-6])
    # each sample's normal is its face's: the axis it lies flush on
    axis = np.argmax(np.abs(cloud.normals), axis=1)
    assert np.allclose(np.abs(cloud.points[np.arange(len(cloud)), axis]), np.take([15.0, 10.0, 5.0], axis))
    again = read_cloud(path)
    assert np.array_equal(cloud.points, again.points)  # seeded


def test_a_ply_cloud_with_a_stray_face_stays_a_cloud(tmp_path):
    header = ("ply\nformat ascii 1.0\nelement vertex 4\nproperty float x\nproperty float y\nproperty float z\n"
              "element face 1\nproperty list uchar int vertex_indices\nend_header\n")
    path = tmp_path / "c.ply"
    path.write_text(header + "0 0 0\n1 0 0\n0 1 0\n0 0 1\n3 0 1 2\n")
    assert len(read_cloud(path)) == 4


@pytest.mark.parametrize("ext", [".e57", ".las", ".laz", ".stl", ".obj", ".off", ".glb"])
@pytest.mark.parametrize("content", [b"\x00" * 64, b"not a scan at all\n" * 5, b"\xff" * 7])
def test_broken_files_are_one_line_errors(tmp_path, ext, content):
    path = tmp_path / f"broken{ext}"
    path.write_bytes(content)
    with pytest.raises((InputFileError, EmptyCloudError)) as err:
        read_cloud(path)
    msg = str(err.value)
    assert "\n" not in msg and "broken" in msg and len(msg) < 400


def test_truncated_e57_and_las(tmp_path):
    import laspy

    good = _e57(tmp_path / "good.e57", [POINTS]).read_bytes()
    (tmp_path / "cut.e57").write_bytes(good[: len(good) // 2])
    las = laspy.LasData(laspy.LasHeader(point_format=3, version="1.2"))
    las.x, las.y, las.z = POINTS.T
    las.write(str(tmp_path / "good.las"))
    data = (tmp_path / "good.las").read_bytes()
    (tmp_path / "cut.las").write_bytes(data[: len(data) // 2])
    for name in ("cut.e57", "cut.las"):
        with pytest.raises((InputFileError, EmptyCloudError)) as err:
            read_cloud(tmp_path / name)
        assert "\n" not in str(err.value) and name in str(err.value)


def test_the_cli_reads_a_las_scan(tmp_path):
    import laspy

    box = trimesh.creation.box(extents=[60.0, 40.0, 20.0])
    pts, _ = trimesh.sample.sample_surface(box, 8000, seed=1)
    las = laspy.LasData(laspy.LasHeader(point_format=3, version="1.2"))
    las.header.scales = [0.001] * 3
    las.x, las.y, las.z = (pts + [1000.0, 2000.0, 30.0]).T
    las.write(str(tmp_path / "box.las"))
    exe = Path(sys.executable).with_name("csgfit")
    r = subprocess.run([str(exe), str(tmp_path / "box.las"), "-o", str(tmp_path / "t.json"), "--threads", "1", "-q"],
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr[-1000:]
    assert (tmp_path / "t.json").is_file()
    assert ".las" in READ_EXTENSIONS
