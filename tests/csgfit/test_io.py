"""csgfit.exchange.io and csgfit._atomic: a generated corpus of bad files, round trips, atomic writes, fuzzing."""
from __future__ import annotations

import os
import struct
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st

from csgfit._atomic import atomic_save, atomic_write, atomic_write_text
from csgfit.exceptions import (CsgfitError, EmptyCloudError, InputFileError, InvalidCloudError, OutputError,
                               ParameterError)
from csgfit.exchange.io import SUPPORTED_EXTENSIONS, Cloud, read_cloud, write_cloud

RNG = np.random.default_rng(0)
POINTS = RNG.normal(size=(50, 3))
NORMALS = POINTS / np.linalg.norm(POINTS, axis=1, keepdims=True)
IS_ROOT = hasattr(os, "geteuid") and os.geteuid() == 0


def ply_bytes(n_declared: int, body: bytes = b"", fmt: str = "binary_little_endian",
              props: str = "float x\nproperty float y\nproperty float z") -> bytes:
    header = f"ply\nformat {fmt} 1.0\ncomment test\nelement vertex {n_declared}\nproperty {props}\nend_header\n"
    return header.encode("ascii") + body


def ascii_rows(points: np.ndarray) -> bytes:
    return "".join(" ".join(repr(float(v)) for v in row) + "\n" for row in points).encode("ascii")


def pcd_bytes(n: int, body: bytes, data: str = "binary") -> bytes:
    header = (f"# .PCD v0.7\nVERSION 0.7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nCOUNT 1 1 1\nWIDTH {n}\n"
              f"HEIGHT 1\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS {n}\nDATA {data}\n")
    return header.encode("ascii") + body


F32 = POINTS.astype("<f4").tobytes()
TEXT_IN_FLOAT = ascii_rows(POINTS[:3]) + b"1.0 abc 2.0\n" + ascii_rows(POINTS[4:10])
NPY_OBJECTS = b"\x93NUMPY\x01\x00v\x00{'descr': '|O', 'fortran_order': False, 'shape': (3,), }".ljust(128, b" ")

# (id, file name, content or None for "do not create", exception, facts that the one-line message names)
BAD_FILES = [
    ("empty-xyz", "scan.xyz", b"", EmptyCloudError, ["0 bytes"]),
    ("zero-byte-ply", "scan.ply", b"", EmptyCloudError, ["0 bytes"]),
    ("comments-only-xyz", "scan.xyz", b"# nothing\n\n", EmptyCloudError, ["no data lines"]),
    ("header-only-ply", "scan.ply", ply_bytes(10), EmptyCloudError, ["header", "no data"]),
    ("zero-vertices", "scan.ply", ply_bytes(0, b"\n"), EmptyCloudError, ["element vertex 0"]),
    ("truncated-binary-ply", "scan.ply", ply_bytes(50, F32[:301]), InputFileError, ["truncated", "600", "301"]),
    ("too-many-declared-binary", "scan.ply", ply_bytes(80, F32), InputFileError, ["truncated", "element vertex 80"]),
    ("too-many-declared-ascii", "scan.ply", ply_bytes(80, ascii_rows(POINTS), "ascii"), InputFileError,
     ["element vertex 80", "only 50"]),
    ("too-few-declared-ascii", "scan.ply", ply_bytes(20, ascii_rows(POINTS), "ascii"), InputFileError,
     ["data after", "line 29"]),
    ("text-in-float-field", "scan.ply", ply_bytes(10, TEXT_IN_FLOAT, "ascii"), InputFileError,
     ["line 12", "y value 'abc'", "not a number"]),
    ("ascii-short-row", "scan.ply", ply_bytes(3, b"1 2 3\n4 5\n7 8 9\n", "ascii"), InputFileError,
     ["line 10", "2 values", "expected 3"]),
    ("png-named-ply", "scan.ply", b"\x89PNG\r\n\x1a\n" + bytes(64), InputFileError, ["not a PLY file", "PNG"]),
    ("pcd-named-ply", "scan.ply", pcd_bytes(50, F32), InputFileError, ["not a PLY file", "PCD"]),
    ("no-end-header", "scan.ply", b"ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\n", InputFileError,
     ["end_header"]),
    ("bad-format", "scan.ply", ply_bytes(50, F32, "binary_middle_endian"), InputFileError,
     ["header line 2", "binary_middle_endian"]),
    ("bad-property-type", "scan.ply", ply_bytes(50, F32, props="float128 x"), InputFileError,
     ["header line 5", "float128"]),
    ("no-z-property", "scan.ply", ply_bytes(5, bytes(40), props="float x\nproperty float y"), InputFileError,
     ["no z coordinate"]),
    ("no-vertex-element", "scan.ply", b"ply\nformat ascii 1.0\nelement face 0\nend_header\n", InputFileError,
     ["element vertex"]),
    ("unknown-extension", "scan.dxf", b"0\nSECTION\n", InputFileError, ["'.dxf'", ".ply", ".pcd", ".npy", ".e57", ".las"]),
    ("no-extension", "scan", b"1 2 3\n", InputFileError, ["unsupported extension", "(none)"]),
    ("missing-file", "missing.ply", None, InputFileError, ["missing.ply", "does not exist"]),
    ("truncated-pcd", "scan.pcd", pcd_bytes(50, F32[:100]), InputFileError, ["truncated", "600", "100"]),
    ("pcd-text-in-float", "scan.pcd", pcd_bytes(3, b"1 2 3\n4 x 6\n7 8 9\n", "ascii"), InputFileError,
     ["line 13", "y value 'x'"]),
    ("pcd-too-few-lines", "scan.pcd", pcd_bytes(5, b"1 2 3\n", "ascii"), InputFileError, ["POINTS 5", "only 1"]),
    ("png-named-pcd", "scan.pcd", b"\x89PNG\r\n\x1a\n" + bytes(64), InputFileError, ["not a PCD file", "PNG"]),
    ("xyz-two-columns", "scan.xyz", b"1 2 3\n4 5\n", InputFileError, ["line 2", "2 values", "expected 3"]),
    ("xyz-text", "scan.xyz", b"1 2 3\n# comment\n4 five 6\n", InputFileError, ["line 3", "'five'"]),
    ("xyzn-too-few-columns", "scan.xyzn", b"1 2 3\n4 5 6\n", InputFileError, ["line 1", "at least 6"]),
    ("pts-count-mismatch", "scan.pts", b"5\n1 2 3\n4 5 6\n", InputFileError, ["declares 5", "holds 2"]),
    ("npy-garbage", "scan.npy", b"not numpy at all", InputFileError, ["not a .npy"]),
    ("npy-truncated", "scan.npy", None, InputFileError, ["truncated", "(50, 3)"]),
    ("npy-objects", "scan.npy", NPY_OBJECTS, InputFileError, ["Python objects", "dtype object"]),
    ("npy-wrong-shape", "scan.npy", None, InvalidCloudError, ["(50, 4)", "(N, 3)"]),
]


def _make_bad_file(tmp_path: Path, case_id: str, name: str, content: bytes | None) -> Path:
    path = tmp_path / name
    if case_id == "npy-truncated":
        np.save(path, POINTS)
        path.write_bytes(path.read_bytes()[:-100])
    elif case_id == "npy-wrong-shape":
        np.save(path, RNG.normal(size=(50, 4)))
    elif content is not None:
        path.write_bytes(content)
    return path


def assert_one_line(exc: BaseException, facts: list[str]) -> None:
    msg = str(exc)
    assert "\n" not in msg and "\r" not in msg, msg
    for fact in facts:
        assert fact in msg, f"{fact!r} not in {msg!r}"


@pytest.mark.parametrize("case_id, name, content, error, facts", BAD_FILES, ids=[c[0] for c in BAD_FILES])
def test_bad_file_raises_typed_one_line_error(tmp_path, case_id, name, content, error, facts):
    path = _make_bad_file(tmp_path, case_id, name, content)
    with pytest.raises(error) as info:
        read_cloud(path)
    assert type(info.value) is error
    assert_one_line(info.value, facts + [name])


def test_directory_as_input(tmp_path):
    folder = tmp_path / "scans.ply"
    folder.mkdir()
    with pytest.raises(InputFileError) as info:
        read_cloud(folder)
    assert_one_line(info.value, ["scans.ply", "is a directory"])


@pytest.mark.skipif(IS_ROOT or os.name != "posix", reason="root reads files whatever their mode")
def test_unreadable_file(tmp_path):
    path = write_cloud(tmp_path / "scan.ply", POINTS)
    path.chmod(0)
    with pytest.raises(InputFileError) as info:
        read_cloud(path)
    assert_one_line(info.value, ["scan.ply", "cannot read", "ermission"])


def test_unreadable_file_reported(tmp_path, monkeypatch):
    """The same path as a chmod 000 file, for runs as root (who may read anything)."""
    path = write_cloud(tmp_path / "scan.ply", POINTS)

    def denied(*args, **kwargs):
        raise PermissionError(13, "Permission denied")

    monkeypatch.setattr("csgfit.exchange.io.open", denied, raising=False)
    with pytest.raises(InputFileError) as info:
        read_cloud(path)
    assert_one_line(info.value, ["scan.ply", "cannot read", "Permission denied"])


def test_path_with_spaces_and_non_ascii_works(tmp_path):
    folder = tmp_path / "scans é ü 日本"
    folder.mkdir()
    for ext in SUPPORTED_EXTENSIONS:
        path = write_cloud(folder / f"part 1 ñ{ext}", POINTS, NORMALS if ext != ".pts" else None)
        cloud = read_cloud(str(path))
        np.testing.assert_allclose(cloud.points, POINTS, rtol=0, atol=1e-12)
        assert cloud.source == str(path)
    with pytest.raises(InputFileError) as info:
        read_cloud(folder / "gone ñ.ply")
    assert_one_line(info.value, ["scans é ü 日本", "gone ñ.ply", "does not exist"])


# ------------------------------------------------------------------------------------------------ good inputs


@pytest.mark.parametrize("ext", SUPPORTED_EXTENSIONS)
@pytest.mark.parametrize("ascii", [False, True], ids=["binary", "ascii"])
@pytest.mark.parametrize("with_normals", [False, True], ids=["points", "normals"])
def test_round_trip(tmp_path, ext, ascii, with_normals):
    normals = NORMALS if with_normals or ext == ".xyzn" else None
    path = write_cloud(tmp_path / f"cloud{ext}", POINTS, normals, ascii=ascii)
    cloud = read_cloud(path)
    assert isinstance(cloud, Cloud) and len(cloud) == 50 and cloud.points.dtype == np.float64
    np.testing.assert_allclose(cloud.points, POINTS, rtol=0, atol=1e-12)  # lossless: float64 or %.17g
    if normals is not None and ext not in (".xyz", ".pts"):
        np.testing.assert_allclose(cloud.normals, NORMALS, rtol=0, atol=1e-12)
    else:
        assert cloud.normals is None


def test_binary_ply_is_float64_little_endian(tmp_path):
    path = write_cloud(tmp_path / "c.ply", Cloud(POINTS, NORMALS))
    head = path.read_bytes()[:400]
    assert b"format binary_little_endian 1.0" in head and b"property double nx" in head
    assert path.stat().st_size == head.index(b"end_header\n") + 11 + 50 * 6 * 8


def test_files_written_by_open3d(tmp_path):
    o3d = pytest.importorskip("open3d")
    pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(POINTS))
    pc.normals = o3d.utility.Vector3dVector(NORMALS)
    for name, kwargs, atol in [("b.ply", {}, 1e-12), ("a.ply", {"write_ascii": True}, 1e-5),
                               ("f.pcd", {}, 1e-6), ("a.pcd", {"write_ascii": True}, 1e-5), ("p.xyz", {}, 1e-12)]:
        assert o3d.io.write_point_cloud(str(tmp_path / name), pc, **kwargs)
        cloud = read_cloud(tmp_path / name)
        np.testing.assert_allclose(cloud.points, POINTS, atol=atol, err_msg=name)
        if not name.endswith(".xyz"):
            np.testing.assert_allclose(cloud.normals, NORMALS, atol=atol, err_msg=name)
    tpc = o3d.t.geometry.PointCloud(o3d.core.Tensor(POINTS))
    tpc.point.normals = o3d.core.Tensor(NORMALS)
    assert o3d.t.io.write_point_cloud(str(tmp_path / "c.pcd"), tpc, compressed=True)
    cloud = read_cloud(tmp_path / "c.pcd")
    np.testing.assert_allclose(cloud.points, POINTS, atol=1e-12)
    np.testing.assert_allclose(cloud.normals, NORMALS, atol=1e-12)


def test_big_endian_ply_with_colour_and_faces(tmp_path):
    dtype = np.dtype([("x", ">f4"), ("red", "u1"), ("y", ">f4"), ("z", ">f4"), ("nx", ">f8"), ("ny", ">f8"),
                      ("nz", ">f8")])
    rec = np.zeros(50, dtype)
    for i, c in enumerate("xyz"):
        rec[c], rec["n" + c] = POINTS[:, i], NORMALS[:, i]
    props = "float x\nproperty uchar red\nproperty float y\nproperty float z\nproperty double nx\n" \
            "property double ny\nproperty double nz\nelement face 1\nproperty list uchar int vertex_indices"
    path = tmp_path / "be.ply"
    path.write_bytes(ply_bytes(50, rec.tobytes() + b"\x03" + struct.pack(">3i", 0, 1, 2), "binary_big_endian", props))
    cloud = read_cloud(path)
    np.testing.assert_allclose(cloud.points, POINTS, atol=1e-6)
    np.testing.assert_allclose(cloud.normals, NORMALS, atol=1e-12)


def test_ascii_ply_with_crlf_and_element_before_vertex(tmp_path):
    header = ("ply\r\nformat ascii 1.0\r\nelement camera 1\r\nproperty float fov\r\nelement vertex 50\r\n"
              "property double x\r\nproperty double y\r\nproperty double z\r\nelement face 1\r\n"
              "property list uchar int vertex_indices\r\nend_header\r\n")
    body = b"60\r\n" + ascii_rows(POINTS).replace(b"\n", b"\r\n") + b"3 0 1 2\r\n"
    path = tmp_path / "crlf.ply"
    path.write_bytes(header.encode() + body)
    np.testing.assert_allclose(read_cloud(path).points, POINTS, rtol=0, atol=0)


def test_signalling_nan_in_binary_ply_is_read_as_nan_without_a_warning(tmp_path):
    # float32 0x7f800001 (big-endian) is a signalling NaN: numpy warns "invalid value encountered in cast" as it is
    # widened; the reader keeps it as NaN and the validation rejects it in one line
    import warnings

    from csgfit.exchange.validation import check_cloud

    rows = np.arange(36, dtype=">f4").reshape(12, 3)
    body = bytearray(rows.tobytes())
    body[4 * 7:4 * 8] = b"\x7f\x80\x00\x01"  # row 2, y
    path = tmp_path / "snan.ply"
    path.write_bytes(b"ply\nformat binary_big_endian 1.0\nelement vertex 12\nproperty float x\nproperty float y\n"
                     b"property float z\nend_header\n" + bytes(body))
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        cloud = read_cloud(path)
    assert np.isnan(cloud.points[2, 1]) and np.isfinite(np.delete(cloud.points.ravel(), 7)).all()
    with pytest.raises(InvalidCloudError) as info:
        check_cloud(cloud.points)
    assert "NaN or Inf" in str(info.value) and "row 2" in str(info.value) and "\n" not in str(info.value)


def test_pts_with_count_and_intensity(tmp_path):
    path = tmp_path / "leica.pts"
    path.write_bytes(b"50\n" + ascii_rows(np.hstack([POINTS, RNG.integers(0, 255, (50, 4))])))
    np.testing.assert_allclose(read_cloud(path).points, POINTS, rtol=0, atol=0)


def test_in_memory_sources():
    o3d = pytest.importorskip("open3d")
    six = read_cloud(np.hstack([POINTS, NORMALS]), name="scan A")
    assert six.source == "scan A" and six.normals is not None
    np.testing.assert_array_equal(six.normals, NORMALS)
    ints = read_cloud(np.arange(30).reshape(10, 3))
    assert ints.points.dtype == np.float64 and ints.normals is None and ints.source == "<array>"
    pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(POINTS))
    pc.normals = o3d.utility.Vector3dVector(NORMALS)
    from_o3d = read_cloud(pc)
    np.testing.assert_array_equal(from_o3d.points, POINTS)
    np.testing.assert_array_equal(from_o3d.normals, NORMALS)
    assert read_cloud(six) is six and read_cloud(six, name="B").source == "B"
    assert repr(six) == "Cloud(50 points, normals=True, source='scan A')"


@pytest.mark.parametrize("src, error, fact", [
    (np.zeros((0, 3)), EmptyCloudError, "no points"),
    (np.zeros((4, 5)), InvalidCloudError, "(4, 5)"),
    (np.zeros(3), InvalidCloudError, "(3,)"),
    (np.array([["a", "b", "c"]]), InvalidCloudError, "dtype <U1"),
    ({"points": 1}, ParameterError, "dict"),
])
def test_bad_in_memory_sources(src, error, fact):
    with pytest.raises(error) as info:
        read_cloud(src)
    assert_one_line(info.value, [fact])


def test_cloud_rejects_mismatched_normals():
    with pytest.raises(InvalidCloudError) as info:
        Cloud(POINTS, NORMALS[:10], "scan")
    assert_one_line(info.value, ["50 points", "10 normals"])


def test_write_cloud_errors(tmp_path):
    with pytest.raises(OutputError) as info:
        write_cloud(tmp_path / "c.obj", POINTS)
    assert_one_line(info.value, ["'.obj'", ".ply"])
    with pytest.raises(ParameterError) as info:
        write_cloud(tmp_path / "c.xyzn", POINTS)
    assert_one_line(info.value, ["c.xyzn", "normals"])
    with pytest.raises(OutputError) as info:
        write_cloud(tmp_path, POINTS)
    assert_one_line(info.value, [str(tmp_path), "is a directory"])
    assert list(tmp_path.iterdir()) == []


def test_read_million_point_binary_ply(tmp_path):
    # speed is measured by benchmarks/, not asserted here (machines are noisy)
    points = np.random.default_rng(1).normal(size=(1_000_000, 3))
    path = write_cloud(tmp_path / "big.ply", points, points)
    cloud = read_cloud(path)
    np.testing.assert_array_equal(cloud.points, points)
    np.testing.assert_array_equal(cloud.normals[-5:], points[-5:])
    path.unlink()  # 48 MB; pytest keeps the last runs' temp folders


# ------------------------------------------------------------------------------------------------ atomic writes


def _leftovers(folder: Path) -> list[str]:
    return sorted(p.name for p in folder.iterdir() if ".tmp" in p.name)


@pytest.mark.parametrize("error", [RuntimeError, KeyboardInterrupt])
def test_existing_file_survives_failing_writer(tmp_path, error):
    path = tmp_path / "tree.json"
    path.write_text("old")
    with pytest.raises(error):
        with atomic_write(path, "w") as f:
            f.write("half of the new")
            raise error("boom")
    assert path.read_text() == "old" and _leftovers(tmp_path) == []

    def half_writer(tmp: str) -> None:
        Path(tmp).write_bytes(b"solid half")
        raise error("boom")

    with pytest.raises(error):
        atomic_save(tmp_path / "mesh.stl", half_writer)
    assert not (tmp_path / "mesh.stl").exists() and _leftovers(tmp_path) == []


def test_atomic_write_replaces_and_keeps_permissions(tmp_path):
    path = tmp_path / "out.txt"
    atomic_write_text(path, "première\n")
    assert path.read_text(encoding="utf-8") == "première\n"
    umask = os.umask(0o022)
    os.umask(umask)
    assert path.stat().st_mode & 0o777 == 0o666 & ~umask
    path.chmod(0o640)
    with atomic_write(path) as f:
        f.write(b"\x00\x01")
    assert path.read_bytes() == b"\x00\x01" and path.stat().st_mode & 0o777 == 0o640
    assert _leftovers(tmp_path) == []


def test_atomic_save_keeps_suffix(tmp_path):
    o3d = pytest.importorskip("open3d")
    seen = []

    def writer(tmp: str) -> bool:
        seen.append(tmp)
        return o3d.io.write_point_cloud(tmp, o3d.geometry.PointCloud(o3d.utility.Vector3dVector(POINTS)))

    path = atomic_save(tmp_path / "cloud.pcd", writer)
    assert seen[0].endswith(".pcd") and Path(seen[0]).parent == tmp_path
    np.testing.assert_allclose(read_cloud(path).points, POINTS, atol=1e-6)
    with pytest.raises(OutputError) as info:
        atomic_save(tmp_path / "other.ply", lambda tmp: False)
    assert_one_line(info.value, ["other.ply", "failure"])
    assert sorted(p.name for p in tmp_path.iterdir()) == ["cloud.pcd"]


def test_bad_output_destinations(tmp_path):
    (tmp_path / "file.txt").write_text("x")
    cases = [(tmp_path, "is a directory"), (tmp_path / "nope" / "out.ply", "does not exist"),
             (tmp_path / "file.txt" / "out.ply", "not a directory")]
    for dest, fact in cases:
        with pytest.raises(OutputError) as info:
            with atomic_write(dest) as f:
                f.write(b"x")
        assert_one_line(info.value, [fact])
    with pytest.raises(ParameterError):
        with atomic_write(tmp_path / "a.txt", "a"):
            pass


@pytest.mark.skipif(IS_ROOT or os.name != "posix", reason="root may write into read-only folders")
def test_unwritable_parent(tmp_path):
    folder = tmp_path / "ro"
    folder.mkdir()
    folder.chmod(0o555)
    try:
        with pytest.raises(OutputError) as info:
            atomic_write_text(folder / "out.json", "{}")
        assert_one_line(info.value, ["ro", "not writable"])
    finally:
        folder.chmod(0o755)


def test_unwritable_parent_reported(tmp_path, monkeypatch):
    monkeypatch.setattr(os, "access", lambda *args, **kwargs: False)
    with pytest.raises(OutputError) as info:
        write_cloud(tmp_path / "out.ply", POINTS)
    assert_one_line(info.value, [str(tmp_path), "not writable"])


# ------------------------------------------------------------------------------------------------ fuzzing

PLY_SIZES = {"float": 4, "double": 8, "uchar": 1, "int": 4, "short": 2}
PLY_TYPES = [*PLY_SIZES, "float128", "list uchar int"]
XYZ = [("float", "x"), ("float", "y"), ("float", "z")]


@st.composite
def ply_like(draw) -> bytes:
    """PLY headers that are often right and sometimes wrong, followed by fitting or random data."""
    fmt = draw(st.sampled_from(["ascii", "binary_little_endian", "binary_big_endian"] * 3 + ["binary", ""]))
    count = draw(st.one_of(st.integers(0, 12), st.sampled_from([-1, 10**15])))
    props = draw(st.one_of(st.just(XYZ), st.lists(st.tuples(st.sampled_from(PLY_TYPES), st.sampled_from(
        ["x", "y", "z", "nx", "ny", "nz", "red"])), max_size=7)))
    lines = ["ply", f"format {fmt} 1.0", f"element vertex {count}"] + [f"property {t} {n}" for t, n in props]
    if draw(st.booleans()):
        lines += ["element face 1", "property list uchar int vertex_indices"]
    end = draw(st.sampled_from(["end_header\n"] * 6 + ["end_header\r\n", "end_header", "end_head\n"]))
    rows = draw(st.lists(st.lists(st.floats(width=32).map(repr), min_size=len(props), max_size=len(props))
                         .map(" ".join), min_size=max(0, min(count, 12) - 1), max_size=14))
    if rows and draw(st.booleans()):  # one bad token or a short row somewhere
        rows[draw(st.integers(0, len(rows) - 1))] = draw(st.sampled_from(["1 abc 2", "1 2", "", "nan 1e 3"]))
    exact = max(0, min(count, 12)) * sum(PLY_SIZES.get(t, 0) for t, _ in props)
    body = draw(st.one_of(st.binary(max_size=400), st.binary(min_size=exact, max_size=exact + 2),
                          st.just("\n".join(rows).encode())))
    return ("\n".join(lines) + "\n" + end).encode() + body


@settings(max_examples=int(os.environ.get("FUZZ_N", 200)), deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(data=st.one_of(ply_like().map(lambda b: (".ply", b)),
                      st.tuples(st.sampled_from(SUPPORTED_EXTENSIONS),
                                st.tuples(st.sampled_from([b"", b"ply\n", b"# .PCD\nVERSION 0.7\n", b"\x93NUMPY"]),
                                          st.binary(max_size=300)).map(b"".join))))
def test_fuzzed_files_give_cloud_or_csgfit_error(tmp_path_factory, data):
    ext, content = data
    path = tmp_path_factory.getbasetemp() / f"fuzz{ext}"
    path.write_bytes(content)
    try:
        cloud = read_cloud(path)
    except CsgfitError as exc:
        assert "\n" not in str(exc)
        event(type(exc).__name__)
        return
    event("Cloud")
    assert cloud.points.ndim == 2 and cloud.points.shape[1] == 3 and len(cloud) >= 1
    assert cloud.points.dtype == np.float64
    assert cloud.normals is None or cloud.normals.shape == cloud.points.shape
