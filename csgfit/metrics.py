"""Scan-to-CSG evaluator: the reference definition of the metrics csgfit's benchmarks report (below).

    >>> from csgfit.metrics import evaluate_prediction
    >>> evaluate_prediction("mesh.off", fit.to_mesh(), score_iou=True)
    {'cd': 0.0031, 'fscore': 0.98, 'iou': 0.97, 'nc': 0.99, 'valid': True, ...}

Definitions (GT and PR are triangle meshes with duplicate vertices merged, ``diag`` = length of the GT
axis-aligned bounding-box diagonal):

- samples: N = 50,000 area-uniform points per surface, GT with ``default_rng(0)``, PR with ``default_rng(1)``:
  a face with probability proportional to its area (one ``rng.choice``), then ``r1, r2 = rng.random(N)`` twice
  and barycentric ``(1 - sqrt(r1), sqrt(r1) (1 - r2), sqrt(r1) r2)``; each sample carries its face normal.
- ``cd``: ``0.5 (mean_GT min |p - q| + mean_PR min |p - q|) / diag`` (L2, not squared; nearest neighbours by
  ``scipy.spatial.cKDTree``); ``cd_raw`` is the same without ``/ diag``. Sampling floor ~0.003 (0.0024-0.0035).
- ``fscore``: precision = fraction of PR samples within ``tau = 0.01 diag`` of a GT sample, recall the other way,
  ``F = 2PR / (P + R)``.
- ``iou``: ``vol(GT & PR) / vol(GT | PR)`` from manifold3d booleans (float64 meshes; negative-volume meshes are
  inverted first). If manifold3d rejects a mesh: Monte Carlo with 200,000 uniform points in the union bbox
  (seed 0), inside tests by trimesh ``contains`` (needs ``rtree``; without it open3d ``compute_occupancy`` with
  3 rays is used and ``iou_method`` says so).
- ``nc``: mean over both directions of ``|n_p . n_q|``, q the nearest sample on the other mesh.
- ``cd_surface``: each sample's distance to the *other mesh* (open3d ``RaycastingScene.compute_distance``), the
  two means averaged, ``/ diag`` (no sampling floor).
- ``valid``: a non-empty, closed, consistently wound 2-manifold with positive volume that manifold3d accepts.
- ``coverage``: fraction of scan points within ``0.01 diag`` of the mesh surface (exact point-to-surface).

Failure convention (:func:`evaluate_prediction`): a missing, unreadable or empty prediction gets ``fscore = 0``,
``iou = 0`` (where IoU is scored), ``nc = 0``, ``cd = 1.0`` (and ``cd_surface = 1.0``, ``coverage = 0``) with
``failed = True``; a prediction that is not watertight for an IoU-scored GT gets ``iou = 0`` with
``iou_missing = True``.
"""
from __future__ import annotations

import os
from dataclasses import dataclass
from typing import Any

import numpy as np

from regpn.supershape import to_manifold

from . import geometry
from .csg.evaluate import is_solid
from .exceptions import InputFileError, ParameterError

__all__ = ["N_SAMPLES", "TAU_FRAC", "MC_POINTS", "load_mesh", "sample_surface", "chamfer", "fscore",
           "volumetric_iou", "normal_consistency", "cd_surface", "valid", "coverage", "evaluate_prediction",
           "failure_result"]

#: Samples per surface.
N_SAMPLES = 50_000
#: F-score / coverage threshold as a fraction of the GT diagonal.
TAU_FRAC = 0.01
#: Monte Carlo points of the IoU fallback.
MC_POINTS = 200_000
_GT_SEED, _PR_SEED = 0, 1


@dataclass(frozen=True)
class SampleMatch:
    """Samples of GT and PR with their nearest neighbours on the other set.

    Shapes: gt_points (n_gt, 3), gt_normals (n_gt, 3) or None (GT given as points without normals),
    pr_points / pr_normals (n_pr, 3), gt_dist / gt_nn (n_gt,) (to PR), pr_dist / pr_nn (n_pr,) (to GT).
    """

    gt_points: np.ndarray
    gt_normals: np.ndarray | None
    pr_points: np.ndarray
    pr_normals: np.ndarray
    gt_dist: np.ndarray
    gt_nn: np.ndarray
    pr_dist: np.ndarray
    pr_nn: np.ndarray
    diag: float


def load_mesh(obj: Any):
    """A ``trimesh.Trimesh`` copy with duplicate vertices merged, from a path, a Trimesh or ``(V, F)``.

    Raises
    ------
    InputFileError
        The file is missing, unreadable or holds no triangle mesh.
    """
    import trimesh

    if isinstance(obj, (str, os.PathLike)):
        path = os.fspath(obj)
        if not os.path.isfile(path):
            raise InputFileError(f"mesh file {path!r} does not exist")
        try:
            mesh = trimesh.load(path, force="mesh", process=False)
        except Exception as exc:  # trimesh raises many types for bad files
            raise InputFileError(f"cannot read mesh {path!r}: {type(exc).__name__}: {exc}") from None
        if not isinstance(mesh, trimesh.Trimesh):
            raise InputFileError(f"{path!r} holds no triangle mesh")
    elif isinstance(obj, trimesh.Trimesh):
        mesh = obj.copy()
    elif isinstance(obj, tuple) and len(obj) == 2:
        mesh = trimesh.Trimesh(vertices=np.asarray(obj[0], float), faces=np.asarray(obj[1], np.int64), process=False)
    else:
        raise ParameterError(f"expected a mesh path, trimesh.Trimesh or (vertices, faces), got {type(obj).__name__}")
    mesh.merge_vertices(merge_tex=True, merge_norm=True)
    return mesh


def sample_surface(mesh, n: int = N_SAMPLES, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Area-uniform surface samples with their (unit) face normals, as the reference evaluator draws them.

    Shapes: -> points (n, 3), normals (n, 3)
    """
    try:
        points, normals, _ = geometry.sample_surface(mesh, n, seed)
    except ValueError as exc:
        raise ParameterError(str(exc)) from None
    return points, normals


def match_samples(gt, pr, n: int = N_SAMPLES) -> SampleMatch:
    """Sample GT (mesh, or points (N, 3) / (N, 6) used as they are) and PR and match them both ways."""
    from scipy.spatial import cKDTree

    gt_mesh, gt_pts = _as_gt(gt)
    pr = load_mesh(pr)
    if gt_mesh is not None:
        gp, gn = sample_surface(gt_mesh, n, _GT_SEED)
        lo, hi = gt_mesh.bounds
    else:
        gp, gn = gt_pts[:, :3], (_unit(gt_pts[:, 3:6]) if gt_pts.shape[1] >= 6 else None)
        lo, hi = gp.min(0), gp.max(0)
    pp, pn = sample_surface(pr, n, _PR_SEED)
    gd, gi = cKDTree(pp).query(gp)
    pd, pi = cKDTree(gp).query(pp)
    return SampleMatch(gp, gn, pp, pn, gd, gi, pd, pi, float(np.linalg.norm(np.asarray(hi) - np.asarray(lo))))


def chamfer(gt_mesh, pr_mesh, n: int = N_SAMPLES) -> dict:
    """Point-to-point Chamfer distance: ``{"cd_raw", "cd_norm", "diag"}`` (``cd_norm = cd_raw / diag``)."""
    return _chamfer(match_samples(gt_mesh, pr_mesh, n))


def fscore(gt_mesh, pr_mesh, n: int = N_SAMPLES, tau: float | None = None) -> dict:
    """F-score of the samples: ``{"fscore", "precision", "recall", "tau"}``; ``tau`` default 0.01 x diag."""
    return _fscore(match_samples(gt_mesh, pr_mesh, n), tau)


def normal_consistency(gt_mesh, pr_mesh, n: int = N_SAMPLES) -> float:
    """Mean over both directions of ``|n_p . n_q|`` with q the nearest sample on the other mesh."""
    return _normal_consistency(match_samples(gt_mesh, pr_mesh, n))


def cd_surface(gt_mesh, pr_mesh, n: int = N_SAMPLES) -> float:
    """Point-to-surface Chamfer / diag: samples of each mesh to the other mesh's triangles, means averaged."""
    m = match_samples(gt_mesh, pr_mesh, n)
    return _cd_surface(m, load_mesh(gt_mesh), load_mesh(pr_mesh))


def volumetric_iou(gt_mesh, pr_mesh, *, method: str = "auto", n_mc: int = MC_POINTS, seed: int = 0) -> float:
    """Volumetric IoU of two closed meshes.

    ``method``: "auto" (exact manifold3d booleans, Monte Carlo if manifold3d rejects a mesh), "exact" or
    "monte_carlo". See :func:`iou_with_method` for which one ran.
    """
    return iou_with_method(gt_mesh, pr_mesh, method=method, n_mc=n_mc, seed=seed)[0]


def iou_with_method(gt_mesh, pr_mesh, *, method: str = "auto", n_mc: int = MC_POINTS,
                    seed: int = 0) -> tuple[float, str]:
    """``(iou, method)`` with method "exact", "monte_carlo" (trimesh contains) or "monte_carlo_o3d"."""
    if method not in ("auto", "exact", "monte_carlo"):
        raise ParameterError(f"IoU method must be 'auto', 'exact' or 'monte_carlo', got {method!r}")
    a, b = (_outward(load_mesh(x)) for x in (gt_mesh, pr_mesh))
    if method != "monte_carlo":
        try:
            ma, mb = (to_manifold(x.vertices, x.faces, double=True) for x in (a, b))
        except ValueError:
            if method == "exact":
                raise
        else:
            union = (ma + mb).volume()
            return (float((ma ^ mb).volume() / union) if union > 0 else 0.0), "exact"
    return _iou_monte_carlo(a, b, n_mc, seed)


def valid(mesh) -> bool:
    """True for a non-empty closed, consistently wound 2-manifold with positive volume (manifold3d accepts it)."""
    if mesh is None:
        return False
    try:
        m = load_mesh(mesh)
    except (InputFileError, ParameterError):
        return False
    return is_solid(m)


def coverage(points, mesh, frac: float = TAU_FRAC, diag: float | None = None) -> float:
    """Fraction of ``points`` within ``frac x diag`` of the mesh surface (``diag``: the points' bbox diagonal).

    Shapes: points (N, 3) -> float
    """
    P = np.asarray(points, np.float64)[:, :3]
    if diag is None:
        diag = float(np.linalg.norm(P.max(0) - P.min(0)))
    import trimesh

    # merging duplicate vertices (load_mesh) moves no triangle: a Trimesh is measured as it is
    surface = mesh if isinstance(mesh, trimesh.Trimesh) else load_mesh(mesh)
    return float(np.mean(geometry.surface_distance(surface, P) <= frac * diag))


def evaluate_prediction(gt_mesh_or_points, pr_mesh, *, score_iou: bool, points=None, n: int = N_SAMPLES) -> dict:
    """All scan-to-CSG metrics of one prediction; a missing or invalid prediction is scored as the failure the
    definitions above give it.

    Parameters
    ----------
    gt_mesh_or_points : mesh path, trimesh.Trimesh, (V, F), or points (N, 3) / (N, 6) when no mesh exists
        (then ``cd_surface`` and ``iou`` are None, and ``nc`` needs normals).
    pr_mesh : mesh path, trimesh.Trimesh, (V, F) or None (missing prediction)
    score_iou : bool
        The GT is a watertight solid whose IoU is scored (``meta.json`` ``score_iou``).
    points : optional scan points (N, 3) for ``coverage`` (threshold 0.01 x the GT diagonal).

    Returns
    -------
    dict
        ``cd`` (CD_norm), ``cd_raw``, ``cd_surface``, ``fscore``, ``precision``, ``recall``, ``iou``
        (None when not scored), ``iou_method``, ``iou_missing``, ``nc``, ``valid``, ``watertight``, ``coverage``,
        ``diag``, ``n_faces``, ``failed``, ``error``.
    """
    gt_mesh, gt_pts = _as_gt(gt_mesh_or_points)
    if score_iou and gt_mesh is None:
        raise ParameterError("score_iou needs a ground-truth mesh, got points")
    try:
        if pr_mesh is None:
            raise InputFileError("no prediction")
        pr = load_mesh(pr_mesh)
        if len(pr.faces) == 0 or not pr.area > 0:
            raise InputFileError("empty prediction mesh")
    except (InputFileError, ParameterError) as exc:
        return failure_result(str(exc), score_iou=score_iou, with_coverage=points is not None)
    gt = gt_mesh if gt_mesh is not None else gt_pts
    m = match_samples(gt, pr, n)
    out = {"cd": _chamfer(m)["cd_norm"], "cd_raw": _chamfer(m)["cd_raw"],
           "cd_surface": _cd_surface(m, gt_mesh, pr) if gt_mesh is not None else None, **_fscore(m, None),
           "nc": _normal_consistency(m), "valid": valid(pr), "watertight": bool(pr.is_watertight),
           "iou": None, "iou_method": None, "iou_missing": False, "coverage": None, "diag": m.diag,
           "n_faces": int(len(pr.faces)), "failed": False, "error": None}
    del out["tau"]
    if score_iou:
        if out["watertight"]:
            out["iou"], out["iou_method"] = iou_with_method(gt_mesh, pr)
        else:
            out["iou"], out["iou_missing"] = 0.0, True
    if points is not None:
        out["coverage"] = coverage(points, pr, diag=m.diag)
    return out


def failure_result(error: str, *, score_iou: bool, with_coverage: bool = False) -> dict:
    """The metrics of a missing / unreadable prediction (counted in the means)."""
    return {"cd": 1.0, "cd_raw": None, "cd_surface": 1.0, "fscore": 0.0, "precision": 0.0, "recall": 0.0,
            "nc": 0.0, "valid": False, "watertight": False, "iou": 0.0 if score_iou else None, "iou_method": None,
            "iou_missing": False, "coverage": 0.0 if with_coverage else None, "diag": None, "n_faces": 0,
            "failed": True, "error": error}


# ---------------------------------------------------------------------------------------------
# helpers


def _as_gt(obj):
    """(mesh, None) for a mesh-like GT, (None, points (N, 3|6)) for an array of points."""
    if isinstance(obj, np.ndarray) or (isinstance(obj, list) and obj and np.ndim(obj) == 2):
        pts = np.asarray(obj, np.float64)
        if pts.ndim != 2 or pts.shape[1] not in (3, 6) or len(pts) == 0:
            raise ParameterError(f"GT points must be (N, 3) or (N, 6), got shape {pts.shape}")
        return None, pts
    return load_mesh(obj), None


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.maximum(np.linalg.norm(v, axis=1, keepdims=True), 1e-300)


def _chamfer(m: SampleMatch) -> dict:
    raw = 0.5 * (float(m.gt_dist.mean()) + float(m.pr_dist.mean()))
    return {"cd_raw": raw, "cd_norm": raw / m.diag, "diag": m.diag}


def _fscore(m: SampleMatch, tau: float | None) -> dict:
    tau = TAU_FRAC * m.diag if tau is None else float(tau)
    precision, recall = float(np.mean(m.pr_dist <= tau)), float(np.mean(m.gt_dist <= tau))
    f = 2 * precision * recall / (precision + recall) if precision + recall > 0 else 0.0
    return {"fscore": f, "precision": precision, "recall": recall, "tau": tau}


def _normal_consistency(m: SampleMatch) -> float | None:
    if m.gt_normals is None:
        return None
    a = np.abs(np.einsum("ij,ij->i", m.gt_normals, m.pr_normals[m.gt_nn]))
    b = np.abs(np.einsum("ij,ij->i", m.pr_normals, m.gt_normals[m.pr_nn]))
    return 0.5 * (float(a.mean()) + float(b.mean()))


def _cd_surface(m: SampleMatch, gt, pr) -> float:
    d_gt = geometry.surface_distance(pr, m.gt_points)
    d_pr = geometry.surface_distance(gt, m.pr_points)
    return 0.5 * (float(d_gt.mean()) + float(d_pr.mean())) / m.diag


def _outward(mesh):
    if mesh.volume < 0:
        mesh.invert()
    return mesh


def _iou_monte_carlo(a, b, n: int, seed: int) -> tuple[float, str]:
    lo = np.minimum(a.bounds[0], b.bounds[0])
    hi = np.maximum(a.bounds[1], b.bounds[1])
    pts = np.random.default_rng(seed).uniform(lo, hi, (int(n), 3))
    try:
        import rtree  # noqa: F401  (trimesh's contains needs it)

        ina, inb, how = a.contains(pts), b.contains(pts), "monte_carlo"
    except ImportError:
        import open3d as o3d

        q = o3d.core.Tensor(pts.astype(np.float32))
        ina, inb = (geometry.raycasting_scene(x).compute_occupancy(q, nsamples=3).numpy() > 0 for x in (a, b))
        how = "monte_carlo_o3d"
    union = int(np.sum(ina | inb))
    return (float(np.sum(ina & inb) / union) if union else 0.0), how
