"""Guards at csgfit's boundary: typed errors whose message names the value and what was expected.

In the spirit of kornia's ``KORNIA_CHECK_SHAPE``: each guard either returns the (converted)
value or raises a :mod:`csgfit.exceptions` error with a one-line message.

- :func:`check_cloud` — a point cloud (and its normals) the pipeline can process.
- :func:`check_points_shape` — only the (N, 3) shape and numeric dtype.
- :func:`check_positive`, :func:`check_in_range`, :func:`check_choice` — scalar options.
"""
from __future__ import annotations

import difflib
import math
import numbers
from typing import Any, Iterable

import numpy as np

from ..exceptions import CsgfitError, EmptyCloudError, InvalidCloudError, ParameterError

__all__ = [
    "check_cloud",
    "check_points_shape",
    "check_positive",
    "check_in_range",
    "check_choice",
    "MAX_ABS_COORDINATE",
    "DEGENERATE_RATIO",
    "MIN_COORDINATE_STEPS",
]

#: Coordinates beyond this magnitude are refused (rescale the cloud to mm or m first).
MAX_ABS_COORDINATE = 1e9
#: A cloud is flat (or a line) when its smallest (second) singular value is below this fraction of
#: the largest one. Only exact degeneracy up to round-off trips it: a 100 x 100 x 1 plate is ~1e-2.
DEGENERATE_RATIO = 1e-6
#: The object's extent must span at least this many float64 steps at its distance from the origin, so that its
#: shape survived in the coordinates given. (Stages that work in float32, the network and ray casting, see the
#: cloud about :func:`csgfit.api.local_origin`, within a few diagonals of the origin: a part far from the origin
#: keeps its float32 precision there.)
MIN_COORDINATE_STEPS = 1000


def check_cloud(
    points: Any,
    normals: Any = None,
    *,
    min_points: int = 10,
    name: str = "cloud",
) -> tuple[np.ndarray, np.ndarray | None]:
    """Check that a point cloud can be processed and return it as float64 arrays.

    Checks, in order: shape and dtype, emptiness, point count, NaN/Inf, coordinate magnitude,
    all points identical, float64 precision of the extent at the cloud's offset, collinear,
    coplanar; then the normals' shape and values.

    Parameters
    ----------
    points : array_like
        Point coordinates.
    normals : array_like, optional
        Per-point normals (need not be unit length).
    min_points : int
        Fewest points accepted.
    name : str
        What to call the cloud in messages (a file name, ``"cluster 3"`` ...).

    Returns
    -------
    points : ndarray
        float64, C-contiguous.
    normals : ndarray or None
        float64, C-contiguous, or ``None`` if none were given.

    Raises
    ------
    EmptyCloudError
        The cloud has no points.
    InvalidCloudError
        Any other failed check.

    Shapes:
        points (N, 3), normals (N, 3) or None -> (N, 3) float64, (N, 3) float64 or None
    """
    pts = check_points_shape(points, name=name)
    n = pts.shape[0]
    if n == 0:
        raise EmptyCloudError(f"{name} has no points; expected at least {min_points}")
    if n < min_points:
        raise InvalidCloudError(f"{name} has {n} point{'s' * (n != 1)}; at least {min_points} are needed")
    _check_finite(pts, name, "coordinates")
    _check_magnitude(pts, name)
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    if np.all(lo == hi):
        raise InvalidCloudError(f"all {n} points of {name} are identical ({_vec(lo)}); expected a 3D shape")
    _check_precision(pts, lo, hi, name)
    _check_not_flat(pts, name)
    return pts, None if normals is None else _checked_normals(normals, n, name)


def _checked_normals(normals: Any, n: int, name: str) -> np.ndarray:
    """The normals of a cloud of ``n`` points as float64 (N, 3): one per point, finite."""
    nrm = check_points_shape(normals, name=f"normals of {name}")
    if nrm.shape[0] != n:
        raise InvalidCloudError(f"{name} has {n} points but {nrm.shape[0]} normals; expected one normal per point")
    _check_finite(nrm, name, "normals")
    return nrm


def check_points_shape(array: Any, *, name: str = "points") -> np.ndarray:
    """Return ``array`` as a float64 (N, 3) array, or raise :class:`InvalidCloudError`.

    Only the shape and dtype are checked (an empty (0, 3) array passes); integer and lower
    precision floats are converted, anything else (bool, complex, strings, objects) is refused.

    Shapes:
        (N, 3) -> (N, 3) float64
    """
    try:
        arr = np.asarray(array)
    except (ValueError, TypeError) as exc:  # ragged nested lists and the like
        raise InvalidCloudError(f"{name} is not an array of shape (N, 3): {exc}") from None
    if arr.dtype.kind not in "iuf":
        raise InvalidCloudError(f"{name} has dtype {arr.dtype}; expected real numbers, shape (N, 3)")
    if arr.ndim != 2 or arr.shape[1] != 3:
        raise InvalidCloudError(f"{name} has shape {arr.shape}; expected (N, 3)")
    return np.ascontiguousarray(arr, dtype=np.float64)


def check_positive(name: str, value: Any, *, allow_zero: bool = False) -> float:
    """Return ``value`` as a float if it is finite and > 0 (>= 0 with ``allow_zero``).

    Raises
    ------
    ParameterError
        If it is not a real number, not finite, or not positive.
    """
    x = _real(name, value)
    if not (x >= 0 if allow_zero else x > 0):
        raise ParameterError(f"{name} must be {'>= 0' if allow_zero else '> 0'}, got {value!r}")
    return x


def check_in_range(name: str, value: Any, lo: float, hi: float) -> float:
    """Return ``value`` as a float if ``lo <= value <= hi``.

    Raises
    ------
    ParameterError
        If it is not a real number, not finite, or outside ``[lo, hi]``.
    """
    x = _real(name, value)
    if not lo <= x <= hi:
        raise ParameterError(f"{name} must be in [{lo}, {hi}], got {value!r}")
    return x


def check_choice(
    name: str,
    value: Any,
    choices: Iterable[Any],
    *,
    error: type[CsgfitError] = ParameterError,
) -> Any:
    """Return ``value`` if it is one of ``choices``; else raise ``error`` (``ConfigError`` for
    pipeline names) listing the choices and the closest match.

    Raises
    ------
    ParameterError or ConfigError
        If ``value`` is not among ``choices`` (the class given as ``error``).
    """
    options = list(choices)
    if value in options:
        return value
    listed = ", ".join(repr(c) for c in options)
    close = difflib.get_close_matches(str(value), [str(c) for c in options], n=1)
    hint = f"; did you mean {close[0]!r}?" if close else ""
    raise error(f"unknown {name} {value!r}; expected one of: {listed}{hint}")


# ---------------------------------------------------------------------------------------------
# helpers


def _check_finite(arr: np.ndarray, name: str, what: str) -> None:
    bad = ~np.isfinite(arr).all(axis=1)
    count = int(bad.sum())
    if count:
        first = int(np.argmax(bad))
        raise InvalidCloudError(
            f"{name} has {count} of {arr.shape[0]} rows with NaN or Inf {what} (first at row {first}); "
            f"expected finite values (drop them with arr[np.isfinite(arr).all(axis=1)])"
        )


def _check_magnitude(pts: np.ndarray, name: str) -> None:
    biggest = float(np.abs(pts).max())
    if biggest > MAX_ABS_COORDINATE:
        raise InvalidCloudError(
            f"{name} has coordinates up to {biggest:.3g} in magnitude; expected at most "
            f"{MAX_ABS_COORDINATE:.0e} (rescale the cloud, e.g. to metres or millimetres)"
        )


def _check_precision(pts: np.ndarray, lo: np.ndarray, hi: np.ndarray, name: str) -> None:
    offset = float(np.abs(pts).max())
    extent = float((hi - lo).max())
    step = float(np.spacing(offset))
    if extent < MIN_COORDINATE_STEPS * step:
        raise InvalidCloudError(
            f"{name} spans only {extent:.3g} at {offset:.3g} from the origin, {extent / step:.2g} float64 steps; "
            f"expected at least {MIN_COORDINATE_STEPS} (its coordinates cannot hold its shape: export it in a frame "
            f"nearer the part, or in smaller units)"
        )


def _check_not_flat(pts: np.ndarray, name: str) -> None:
    centred = pts - pts.mean(axis=0)
    _, s, vt = np.linalg.svd(centred, full_matrices=False)
    if s[1] < DEGENERATE_RATIO * s[0]:
        raise InvalidCloudError(
            f"all {pts.shape[0]} points of {name} lie on one line (direction {_vec(vt[0])}, "
            f"width/length {s[1] / s[0]:.1e}); expected a 3D shape"
        )
    if s[2] < DEGENERATE_RATIO * s[0]:
        raise InvalidCloudError(
            f"all {pts.shape[0]} points of {name} lie on one plane (normal {_vec(vt[2])}, "
            f"thickness/extent {s[2] / s[0]:.1e}); expected a 3D shape with depth"
        )


def _real(name: str, value: Any) -> float:
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise ParameterError(f"{name} must be a real number, got {value!r} ({type(value).__name__})")
    x = float(value)
    if not math.isfinite(x):
        raise ParameterError(f"{name} must be finite, got {value!r}")
    return x


def _vec(v: np.ndarray) -> str:
    return "[" + ", ".join(f"{float(c):.4g}" for c in v) + "]"
