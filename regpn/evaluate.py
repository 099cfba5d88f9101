"""The metrics of supershape regression, always beside the mean-predictor baseline.

* parameter metrics: ``mse[p]``, ``nmse[p]``, ``acc_strict`` (+ per parameter), ``acc_loose``, ``symmetry_acc``;
* geometry: ``cd`` (symmetric point-to-surface distance / true bbox diagonal; 10,000 area-uniform samples per
  surface with fixed seeds, distances to the other surface's 256 x 128 mesh with open3d RaycastingScene) and
  ``iou`` (manifold3d volumes of the two meshes); median, mean and the fraction with cd <= 0.002.
"""
from __future__ import annotations

import numpy as np

from . import supershape as ss
from .params import MAX_SYMMETRY, PARAM_NAMES, SYMMETRY_IDX, Preset

CD_SAMPLES = 10_000
CD_MESH = (256, 128)
CD_HIT = 0.002


def param_metrics(pred: np.ndarray, true: np.ndarray, preset: Preset) -> dict:
    """Parameter metrics. Shapes: pred (N,10), true (N,10) raw units."""
    pred, true = np.asarray(pred, np.float64), np.asarray(true, np.float64)
    bounds = preset.bounds_array()
    width = bounds[:, 1] - bounds[:, 0]
    const = preset.constant_mask()
    err = pred - true
    mse = (err ** 2).mean(0)
    var = true.var(0)
    hits = np.abs(err) <= 0.05 * width
    for i in SYMMETRY_IDX:
        hits[:, i] = np.round(pred[:, i]) == true[:, i]
    active = ~const
    loose = 1.0 - np.abs(err[:, active]) / width[active]
    out = {
        "mse": {p: float(mse[i]) for i, p in enumerate(PARAM_NAMES)},
        "nmse": {p: float(mse[i] / var[i]) for i, p in enumerate(PARAM_NAMES) if active[i] and var[i] > 0},
        "acc_strict": float(hits[:, active].mean()),
        "acc_strict_per_param": {p: float(hits[:, i].mean()) for i, p in enumerate(PARAM_NAMES) if active[i]},
        "acc_loose": float(max(0.0, loose.mean())),
        "symmetry_acc": float(np.mean(np.all(hits[:, list(SYMMETRY_IDX)], axis=1))),
        "m_acc": float(hits[:, SYMMETRY_IDX[0]].mean()),
        "M_acc": float(hits[:, SYMMETRY_IDX[1]].mean()),
    }
    return out


def _raycast_scene(verts: np.ndarray, faces: np.ndarray):
    import open3d as o3d

    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.core.Tensor(verts.astype(np.float32)), o3d.core.Tensor(faces.astype(np.uint32)))
    return scene


def _dist(scene, pts: np.ndarray) -> np.ndarray:
    import open3d as o3d

    return scene.compute_distance(o3d.core.Tensor(pts.astype(np.float32))).numpy()


def shape_cd_iou(pred: np.ndarray, true: np.ndarray, *, with_iou: bool = True) -> tuple[float, float]:
    """cd and iou of one predicted vs true supershape (the definitions above). Shapes: (10,), (10,)."""
    vt, ft = ss.mesh(true, *CD_MESH)
    vp, fp = ss.mesh(pred, *CD_MESH)
    st, sp = _raycast_scene(vt, ft), _raycast_scene(vp, fp)
    pt = ss.sample_surface(true, CD_SAMPLES, seed=0, n_theta=CD_MESH[0], n_phi=CD_MESH[1])
    pp = ss.sample_surface(pred, CD_SAMPLES, seed=1, n_theta=CD_MESH[0], n_phi=CD_MESH[1])
    diag = float(np.linalg.norm(vt.max(0) - vt.min(0)))
    cd = 0.5 * (_dist(sp, pt).mean() + _dist(st, pp).mean()) / diag
    iou = float("nan")
    if with_iou:
        mt, mp = ss.to_manifold(vt, ft), ss.to_manifold(vp, fp)
        inter = (mt ^ mp).volume()
        union = (mt + mp).volume()
        iou = inter / union if union > 0 else 0.0
    return float(cd), float(iou)


def geometry_metrics(pred: np.ndarray, true: np.ndarray, *, limit: int | None = None,
                     iou_limit: int | None = 200, progress=None) -> tuple[dict, np.ndarray]:
    """cd over the first ``limit`` objects (all when None), iou over the first ``iou_limit`` of those.

    cd costs ~0.13 s per object; manifold3d booleans of two nearly coincident 64k-triangle meshes cost up to
    ~2 s, hence the separate, smaller iou subset (both sizes are reported).
    """
    n = len(true) if limit is None else min(limit, len(true))
    n_iou = n if iou_limit is None else min(iou_limit, n)
    cds, ious = np.empty(n), np.empty(n_iou)
    for i in range(n):
        p = _sanitize(pred[i])
        cd, iou = shape_cd_iou(p, true[i], with_iou=i < n_iou)
        cds[i] = cd
        if i < n_iou:
            ious[i] = iou
        if progress:
            progress(1)
    out = {"cd_median": float(np.median(cds)), "cd_mean": float(np.mean(cds)),
           "cd_hit_frac": float(np.mean(cds <= CD_HIT)), "n_geometry": int(n), "n_iou": int(n_iou)}
    if n_iou:
        out.update({"iou_median": float(np.median(ious)), "iou_mean": float(np.mean(ious))})
    return out, cds


def _sanitize(p: np.ndarray) -> np.ndarray:
    """Clip a prediction into the valid domain so it can be meshed (regressors may predict n <= 0)."""
    q = np.array(p, dtype=np.float64)
    q[[1, 2, 3, 5, 6, 7, 8, 9]] = np.maximum(q[[1, 2, 3, 5, 6, 7, 8, 9]], 1e-2)
    q[list(SYMMETRY_IDX)] = np.clip(q[list(SYMMETRY_IDX)], 0.0, MAX_SYMMETRY + 1)
    return q


def mean_predictor(train_params: np.ndarray, n: int) -> np.ndarray:
    """The mean-predictor baseline: the training-set mean of every parameter. Shapes: -> (n, 10)."""
    return np.repeat(np.asarray(train_params, np.float64).mean(0, keepdims=True), n, axis=0)


def full_report(pred: np.ndarray, true: np.ndarray, preset: Preset, *, geometry_limit: int | None = 500,
                iou_limit: int | None = 200, progress=None) -> dict:
    """Every regression metric for one predictor (geometry on the first objects, see above)."""
    rep = param_metrics(pred, true, preset)
    geo, _ = geometry_metrics(pred, true, limit=geometry_limit, iou_limit=iou_limit, progress=progress)
    rep.update(geo)
    return rep


def format_table(rows: dict[str, dict]) -> str:
    """Markdown table of the headline metrics for several predictors (rows: name -> report)."""
    cols = [("symmetry_acc", "{:.3f}"), ("m_acc", "{:.3f}"), ("M_acc", "{:.3f}"), ("acc_strict", "{:.3f}"),
            ("acc_loose", "{:.3f}"), ("cd_median", "{:.5f}"), ("cd_mean", "{:.5f}"), ("cd_hit_frac", "{:.3f}"),
            ("iou_median", "{:.3f}")]
    head = "| predictor | " + " | ".join(c for c, _ in cols) + " |"
    sep = "|---" * (len(cols) + 1) + "|"
    lines = [head, sep]
    for name, r in rows.items():
        vals = [f.format(r[c]) if c in r and r[c] == r[c] else "–" for c, f in cols]
        lines.append(f"| {name} | " + " | ".join(vals) + " |")
    return "\n".join(lines)
