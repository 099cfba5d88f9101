"""csgfit.exchange.validation guards and csgfit.exceptions: bad clouds and options give typed one-line errors."""
from __future__ import annotations

import numpy as np
import pytest

from csgfit import exceptions as ex
from csgfit.exceptions import (ConfigError, CsgfitError, EmptyCloudError, InvalidCloudError, ParameterError)
from csgfit.exchange.io import read_cloud, write_cloud
from csgfit.exchange.validation import (check_choice, check_cloud, check_in_range, check_points_shape, check_positive)

RNG = np.random.default_rng(7)
SPHERE = RNG.normal(size=(200, 3))
SPHERE /= np.linalg.norm(SPHERE, axis=1, keepdims=True)


def box_surface(size=(100.0, 100.0, 1.0), n: int = 3000, seed: int = 0) -> np.ndarray:
    """Points uniformly on the faces of an axis-aligned box centred at the origin."""
    rng = np.random.default_rng(seed)
    half = np.asarray(size) / 2
    pts = rng.uniform(-half, half, size=(n, 3))
    axis = rng.integers(0, 3, n)
    pts[np.arange(n), axis] = np.where(rng.random(n) < 0.5, -1, 1) * half[axis]
    return pts


def random_rotation(seed: int = 1) -> np.ndarray:
    q, _ = np.linalg.qr(np.random.default_rng(seed).normal(size=(3, 3)))
    return q


def with_nan(rows: list[int], value=np.nan) -> np.ndarray:
    pts = SPHERE.copy()
    pts[rows, 1] = value
    return pts


ROT = random_rotation()
LINE = np.outer(RNG.uniform(-5, 5, 100), [1.0, 2.0, -0.5]) + [3.0, 1.0, 2.0]
PLANE = np.column_stack([RNG.uniform(-5, 5, (100, 2)), np.zeros(100)]) @ ROT.T + [10.0, -4.0, 7.0]

# (id, points, normals, exception, facts the one-line message names)
BAD_CLOUDS = [
    ("nan", with_nan([3, 8, 9]), None, InvalidCloudError, ["3 of 200 rows", "NaN or Inf", "row 3"]),
    ("inf", with_nan([150], np.inf), None, InvalidCloudError, ["1 of 200 rows", "row 150"]),
    ("one-point", SPHERE[:1], None, InvalidCloudError, ["1 point;", "at least 10"]),
    ("five-points", SPHERE[:5], None, InvalidCloudError, ["5 points", "at least 10"]),
    ("nine-points", SPHERE[:9], None, InvalidCloudError, ["9 points", "at least 10"]),
    ("empty", np.zeros((0, 3)), None, EmptyCloudError, ["no points"]),
    ("identical", np.tile([1.5, -2.0, 3.0], (50, 1)), None, InvalidCloudError, ["all 50 points", "identical",
                                                                                 "[1.5, -2, 3]"]),
    ("collinear", LINE, None, InvalidCloudError, ["one line", "direction"]),
    ("coplanar", PLANE, None, InvalidCloudError, ["one plane", "normal"]),
    ("huge", SPHERE + [1e12, 0.0, 0.0], None, InvalidCloudError, ["1e+12", "at most 1e+09"]),
    ("float64-precision", SPHERE * 1e-6 + 1e8, None, InvalidCloudError, ["float64 steps", "1e+08"]),
    ("shape-4-columns", RNG.normal(size=(20, 4)), None, InvalidCloudError, ["(20, 4)", "(N, 3)"]),
    ("shape-1d", np.zeros(3), None, InvalidCloudError, ["(3,)", "(N, 3)"]),
    ("dtype-complex", SPHERE.astype(complex), None, InvalidCloudError, ["complex128"]),
    ("dtype-bool", SPHERE > 0, None, InvalidCloudError, ["bool"]),
    ("ragged", [[1, 2, 3], [4, 5]], None, InvalidCloudError, ["not an array"]),
    ("normals-count", SPHERE, SPHERE[:10], InvalidCloudError, ["200 points", "10 normals"]),
    ("normals-shape", SPHERE, SPHERE[:, :2], InvalidCloudError, ["normals", "(200, 2)"]),
    ("normals-nan", SPHERE, with_nan([0, 1]), InvalidCloudError, ["2 of 200 rows", "normals"]),
]


@pytest.mark.parametrize("case_id, points, normals, error, facts", BAD_CLOUDS, ids=[c[0] for c in BAD_CLOUDS])
def test_bad_cloud_raises_typed_one_line_error(case_id, points, normals, error, facts):
    with pytest.raises(error) as info:
        check_cloud(points, normals, name="scan 7")
    msg = str(info.value)
    assert type(info.value) is error and "\n" not in msg
    for fact in facts + ["scan 7"]:
        assert fact in msg, f"{fact!r} not in {msg!r}"


FILE_CASES = [c for c in BAD_CLOUDS if c[0] in ("nan", "inf", "five-points", "identical", "collinear", "coplanar",
                                                "huge")]


@pytest.mark.parametrize("case_id, points, normals, error, facts", FILE_CASES, ids=[c[0] for c in FILE_CASES])
def test_bad_cloud_files_fail_at_the_boundary(tmp_path, case_id, points, normals, error, facts):
    """The same clouds as files: read_cloud accepts them, check_cloud names the file."""
    path = write_cloud(tmp_path / f"{case_id} ñ.ply", points)
    cloud = read_cloud(path)
    with pytest.raises(error) as info:
        check_cloud(cloud.points, cloud.normals, name=cloud.source)
    assert f"{case_id} ñ.ply" in str(info.value) and all(f in str(info.value) for f in facts)


@pytest.mark.parametrize("case_id, points", [
    ("thin-plate-100x100x1", box_surface()),
    ("thin-plate-rotated-offset", box_surface() @ ROT.T + [500.0, -20.0, 3.0]),
    ("sphere", SPHERE),
    ("mm-scan-far-from-origin", box_surface((40.0, 30.0, 20.0)) + [1e4, 2e4, -5e3]),
    ("exactly-ten", SPHERE[:10]),
    ("plane-with-one-bump", np.vstack([PLANE, PLANE.mean(axis=0) + ROT[:, 2]])),
])
def test_good_clouds_pass(case_id, points):
    pts, nrm = check_cloud(points)
    assert nrm is None and pts.dtype == np.float64 and pts.flags.c_contiguous
    np.testing.assert_array_equal(pts, points)


def test_conversions_and_normals():
    pts, nrm = check_cloud(np.round(SPHERE * 100).astype(np.int32), SPHERE.astype(np.float32))
    assert pts.dtype == nrm.dtype == np.float64
    np.testing.assert_allclose(nrm, SPHERE, atol=1e-7)
    assert check_cloud(SPHERE[:5], min_points=5)[0].shape == (5, 3)
    assert check_points_shape(np.zeros((0, 3))).shape == (0, 3)


def test_degeneracy_threshold_is_relative():
    """Scaling a cloud by any factor (within the safe range) does not change the verdict."""
    for scale in (1e-3, 1.0, 1e6):
        check_cloud(box_surface() * scale)
        with pytest.raises(InvalidCloudError, match="one plane"):
            check_cloud(PLANE * scale)


# ------------------------------------------------------------------------------------------------ scalar guards


@pytest.mark.parametrize("value", [0, -1.5, float("nan"), float("inf"), "3", None, True])
def test_check_positive_rejects(value):
    with pytest.raises(ParameterError) as info:
        check_positive("voxel_size", value)
    assert isinstance(info.value, ValueError) and "voxel_size" in str(info.value)
    assert repr(value) in str(info.value)


def test_check_positive_and_range_accept():
    assert check_positive("voxel_size", 0.5) == 0.5
    assert check_positive("noise", 0, allow_zero=True) == 0.0
    assert check_positive("n", np.int64(3)) == 3.0
    assert check_in_range("ratio", 1.0, 0.0, 1.0) == 1.0
    with pytest.raises(ParameterError, match=r"ratio must be in \[0.0, 1.0\], got 1.5"):
        check_in_range("ratio", 1.5, 0.0, 1.0)
    with pytest.raises(ParameterError, match="must be finite"):
        check_in_range("ratio", float("nan"), 0.0, 1.0)


def test_check_choice():
    assert check_choice("mesh format", "stl", ["stl", "ply", "glb"]) == "stl"
    with pytest.raises(ParameterError) as info:
        check_choice("mesh format", "sttl", ["stl", "ply", "glb"])
    assert str(info.value) == "unknown mesh format 'sttl'; expected one of: 'stl', 'ply', 'glb'; did you mean 'stl'?"
    with pytest.raises(ConfigError) as info:
        check_choice("pipeline", "industral", ("default", "industrial", "fast"), error=ConfigError)
    assert "did you mean 'industrial'" in str(info.value) and not isinstance(info.value, ValueError)


# ------------------------------------------------------------------------------------------------ exceptions


def test_exit_codes_are_distinct_and_documented():
    classes = [ex.CsgfitError, ex.InputFileError, ex.InvalidCloudError, ex.EmptyCloudError, ex.ParameterError,
               ex.OutputError, ex.ConfigError, ex.TreeFormatError, ex.FallbackError]
    codes = [c.exit_code for c in classes]
    assert codes == [1, 2, 3, 8, 4, 5, 6, 7, 9] and ex.EXIT_CODES == dict(zip(classes, codes))
    assert all(issubclass(c, CsgfitError) for c in classes)
    assert issubclass(EmptyCloudError, InvalidCloudError) and issubclass(ParameterError, ValueError)
    for cls, code in zip(classes, codes):
        assert f"{code}     ``{cls.__name__}``" in ex.__doc__


def test_messages_are_forced_onto_one_line():
    assert str(ex.TreeFormatError("bad node\nat 'root/0'\r\nexpected union")) == \
        "bad node at 'root/0' expected union"
