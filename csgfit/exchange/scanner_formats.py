"""What scanner software writes besides plain point files: E57, LAS / LAZ, and scanned meshes.

* ``.e57`` (ASTM E57, read with pye57): every scan of the file, each in the file's common frame (its pose
  applied), the cartesian coordinates; intensity and colour are read and ignored. Scans stored only in spherical
  coordinates are converted.
* ``.las`` / ``.laz`` (ASPRS LAS, read with laspy; LAZ through its lazrs backend): the scaled, offset
  coordinates (double precision; survey coordinates of 1e6 m keep their millimetres).
* scanned meshes, ``.stl`` / ``.obj`` / ``.off`` / ``.glb`` and a ``.ply`` with faces (read with trimesh):
  :data:`MESH_SAMPLES` area-uniform samples (seeded) with their faces' normals.

Each broken file is one :class:`~csgfit.exceptions.InputFileError` (or :class:`~csgfit.exceptions.EmptyCloudError`)
naming the file and what is wrong.
"""
from __future__ import annotations

import contextlib
import importlib
from pathlib import Path

import numpy as np

from ..exceptions import EmptyCloudError, InputFileError

__all__ = ["read_e57", "read_las", "read_mesh_samples", "MESH_EXTENSIONS", "MESH_SAMPLES"]

#: Mesh files read as scans (a ``.ply`` with a face element is one too).
MESH_EXTENSIONS = (".stl", ".obj", ".off", ".glb")
#: Area-uniform samples drawn from a scanned mesh.
MESH_SAMPLES = 100_000


@contextlib.contextmanager
def _reading(shown: str, what: str):
    """Any failure of a format library inside the block as one clean error naming the file."""
    try:
        yield
    except (InputFileError, EmptyCloudError):
        raise
    except Exception as exc:  # noqa: BLE001 - libE57Format, laspy and trimesh raise their own types for bad files
        raise InputFileError(f"{shown} is not a readable {what} ({_first_line(exc)})") from None


def _library(name: str, shown: str, install: str):
    try:
        return importlib.import_module(name)
    except ImportError:  # pragma: no cover - a dependency of the package
        raise InputFileError(f"{shown}: reading it needs {name} (pip install {install})") from None


def read_e57(path: Path, shown: str) -> tuple[np.ndarray, None]:
    """The points of every scan of an E57 file, in the file's frame. Shapes: -> (N, 3) float64"""
    pye57 = _library("pye57", shown, "pye57")
    with _reading(shown, "E57 file"):
        e57 = pye57.E57(str(path))
        n_scans = int(e57.scan_count)
    if n_scans == 0:
        raise EmptyCloudError(f"{shown} holds no scans; expected at least one point cloud")
    parts = []
    for i in range(n_scans):
        with _reading(shown, f"E57 file (scan {i})"):
            scan = e57.read_scan(i, ignore_missing_fields=True, transform=True)
        parts.append(_cartesian(scan, shown, i))
    pts = np.concatenate(parts) if parts else np.zeros((0, 3))
    if len(pts) == 0:
        raise EmptyCloudError(f"{shown} holds {n_scans} scan(s) without points")
    return pts, None


def _cartesian(scan: dict, shown: str, i: int) -> np.ndarray:
    if all(k in scan for k in ("cartesianX", "cartesianY", "cartesianZ")):
        p = np.stack([scan["cartesianX"], scan["cartesianY"], scan["cartesianZ"]], axis=1)
    elif all(k in scan for k in ("sphericalRange", "sphericalAzimuth", "sphericalElevation")):
        r, az, el = (np.asarray(scan[k], dtype=np.float64) for k in
                     ("sphericalRange", "sphericalAzimuth", "sphericalElevation"))
        p = np.stack([r * np.cos(el) * np.cos(az), r * np.cos(el) * np.sin(az), r * np.sin(el)], axis=1)
    else:
        raise InputFileError(f"{shown}: scan {i} has neither cartesian nor spherical coordinates")
    p = np.asarray(p, dtype=np.float64)
    invalid = scan.get("cartesianInvalidState")
    if invalid is not None and len(invalid) == len(p):
        p = p[np.asarray(invalid) == 0]
    return p


def read_las(path: Path, shown: str) -> tuple[np.ndarray, None]:
    """The points of a LAS / LAZ file, scaled and offset as the header says. Shapes: -> (N, 3) float64"""
    laspy = _library("laspy", shown, "laspy[lazrs]")
    with _reading(shown, "LAS/LAZ file"):
        las = laspy.read(str(path))
    if len(las.points) == 0:
        raise EmptyCloudError(f"{shown} holds no points (its header says {las.header.point_count})")
    return np.stack([np.asarray(las.x, np.float64), np.asarray(las.y, np.float64),
                     np.asarray(las.z, np.float64)], axis=1), None


def read_mesh_samples(path: Path, shown: str, *, n: int = MESH_SAMPLES, seed: int = 0):
    """Area-uniform samples of a scanned mesh and their faces' unit normals. Shapes: -> (n, 3), (n, 3)"""
    import trimesh

    with _reading(shown, "mesh"):
        mesh = trimesh.load(str(path), force="mesh", process=False)
    faces = np.asarray(getattr(mesh, "faces", np.zeros((0, 3))))
    if len(faces) == 0 or not float(getattr(mesh, "area", 0.0)) > 0:
        raise EmptyCloudError(f"{shown} has no faces with area; expected a scanned mesh")
    if not np.all(np.isfinite(mesh.vertices)):
        raise InputFileError(f"{shown} has NaN or infinite vertex coordinates")
    pts, tri = trimesh.sample.sample_surface(mesh, n, seed=seed)
    nrm = np.asarray(mesh.face_normals, dtype=np.float64)[tri]
    good = np.linalg.norm(nrm, axis=1) > 0.5  # degenerate faces have no normal
    return np.asarray(pts[good], dtype=np.float64), nrm[good]


def _first_line(exc: BaseException) -> str:
    lines = [ln.strip() for ln in str(exc).splitlines() if ln.strip()]
    return f"{type(exc).__name__}: {lines[0][:200]}" if lines else type(exc).__name__
