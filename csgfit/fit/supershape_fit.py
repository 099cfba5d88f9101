"""Fit one supershape primitive (shape + pose) to the points of a segment or cluster.

Starts come from the segment's RANSAC hint (plane group -> box, cylinder -> cylinder with its axis
fixed, sphere -> sphere), from :data:`regpn.params.TEMPLATES` and, when shipped weights exist, from the
regressor (``regpn.load_default()``) applied to the normalized 512-point cloud. Each start is refined
with ``scipy.optimize.least_squares`` on the radial residual of :mod:`regpn.supershape` in world units
(pose: translation, rotation vector, log per-axis scale; shape: log exponents bounded to [0.5, 100]);
the lowest robust residual wins. Everything is deterministic.
"""
from __future__ import annotations

import functools
from dataclasses import dataclass, replace

import numpy as np

from pipelines.schema import defaults
from regpn import supershape as ss
from regpn.params import TEMPLATES

from ..geometry import axis_from_normals, circle_fit
from ..notes import error_cause, fit_warning
from .normalize import normalize_cluster, resample

__all__ = ["FitResult", "FitSettings", "Start", "fit_primitive", "fit_starts", "refine", "radial_residual",
           "REGRESSOR_ERRORS"]

_SCHEMA = defaults("fit", "regpn_refine")

_LOG_N = (np.log(0.5), np.log(100.0))  # bounds of the free exponents (upper one: ``exponent_max``)
#: Shape vectors used for fitting (and for the final primitive unless its constructor sets its own).
BOX_SHAPE = np.array([4, 100, 100, 100, 4, 100, 100, 100, 1, 1], dtype=np.float64)
CYLINDER_SHAPE = np.array([4, 2, 2, 2, 4, 100, 100, 100, 1, 1], dtype=np.float64)
SPHERE_SHAPE = TEMPLATES["sphere"].copy()


@dataclass(frozen=True)
class Start:
    """One initial guess: kind, shape (10,), rotation (3, 3), translation (3,), scale (3,)."""

    kind: str
    shape: np.ndarray
    rotation: np.ndarray
    translation: np.ndarray
    scale: np.ndarray
    source: str = ""


@dataclass(frozen=True)
class FitResult:
    """A refined primitive: the :class:`csgfit.csg.primitives.Primitive`, its :class:`FitStats`, the winning
    start's source, the robust cost and the number of residual evaluations of all starts together."""

    primitive: object
    stats: object
    source: str
    rmse: float
    evaluations: int


@dataclass(frozen=True)
class FitSettings:
    """How :func:`fit_primitive` fits a cluster (what it fits, the points, hint, frame and regressor, are the
    function's arguments). :meth:`of_stage` gives the settings the fit stage uses. Of the fields that are pipeline
    ``fit`` keys, ``exponent_max`` and ``regressor_points`` (``n_points``) default to the schema's values (stage
    ``regpn_refine``); ``kinds`` and ``max_nfev`` (``multi_start``, ``refine_steps``) default to None for a direct
    call, which then gets the hint's starts and a budget per kind.

    kinds : starts: "box", "cylinder", "sphere", "rounded_box" (free supershape from the rounded-box template),
        "regressor" (free supershape from the regressor's prediction; the rounded-box template when no regressor
        is available), "supershape" (every template and the regressor); None: the hint's kind only when a hint is
        given, else all.
    max_points : points used for the refinement (farthest point sampled); the stats use all.
    max_nfev : refinement budget per start (None: per kind, 30 to 200 evaluations).
    exponent_max : upper bound of the free exponents (lower bound 0.5).
    regressor_points : points fed to the regressor (farthest point resampled; the model was trained on 512).
    polish, polish_nfev : the ``polish`` best refined starts are refined ``polish_nfev`` more evaluations each
        (a many-start fit, such as a part's body, spends its budget on the promising ones).
    screen_nfev, screen_keep : with more than ``screen_keep`` starts, every start is first refined
        ``screen_nfev`` evaluations and only the ``screen_keep`` best, and the best start of each symmetry count
        m, go on to ``max_nfev`` in all (successive halving).
    """

    kinds: tuple[str, ...] | None = None
    max_points: int = 1024
    max_nfev: int | None = None
    exponent_max: float = _SCHEMA["exponent_max"]
    regressor_points: int = _SCHEMA["n_points"]
    polish: int = 0
    polish_nfev: int | None = None
    screen_nfev: int = 0
    screen_keep: int = 0

    def __post_init__(self):
        if self.kinds is not None:  # a list from a caller: the settings stay immutable
            object.__setattr__(self, "kinds", tuple(self.kinds))

    @classmethod
    def of_stage(cls, config) -> "FitSettings":
        """The settings of the fit stage's clusters from its :class:`csgfit.fit.FitConfig` (the starts of
        ``multi_start`` once each, in order)."""
        return cls(kinds=tuple(dict.fromkeys(str(s) for s in config.multi_start)), max_points=config.fit_points,
                   max_nfev=config.refine_steps, exponent_max=config.exponent_max,
                   regressor_points=config.n_points)


def fit_primitive(points, normals=None, settings: FitSettings | None = None, *, hint=None, regressor="auto",
                  seed: int = 0, noise: float | None = None, name: str = "", frame=None, extra_starts=(),
                  fit_index=None, **overrides) -> FitResult:
    """Fit the best single primitive to a cluster.

    Parameters
    ----------
    points : (N, 3) cluster points (world units). normals : (N, 3), optional.
    settings : :class:`FitSettings` (default: ``FitSettings()``); ``**overrides`` replace some of its fields,
        e.g. ``fit_primitive(p, n, kinds=["box"], max_nfev=20)``.
    hint : None, a kind name ("plane"/"box", "cylinder", "sphere", "free") or a segmentation
        ``Segment`` (its ``kind`` and ``params`` give the start and, for cylinders, the fixed axis).
    regressor : "auto" (the shipped default weights when available), None (off), or an object with
        ``predict(clouds (B, N, 3)) -> (B, 10)``. A missing regressor or one failing on the cluster with one of
        :data:`REGRESSOR_ERRORS` leaves the cluster to the other starts, with a
        :class:`~csgfit.exceptions.FitWarning` (:func:`csgfit.notes.fit_warning`); any other error propagates.
    noise : estimated noise sigma (robust-loss scale); default 0.2 % of the cluster diagonal.
    frame : (3, 3), optional: the frame the regressor and the templates see the cluster in (default its PCA).
    extra_starts : further :class:`Start` objects refined beside the others.
    fit_index : (K,) indices of the points the refinement uses instead of ``max_points`` resampled ones.

    Shapes: points (N, 3), normals (N, 3) -> FitResult
    """
    cfg = settings if settings is not None else FitSettings()
    if overrides:
        cfg = replace(cfg, **overrides)
    p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    if len(p) < 4:
        raise ValueError(f"fit_primitive needs at least 4 points, got {len(p)}")
    diag = float(np.linalg.norm(p.max(0) - p.min(0))) or 1.0
    sigma = float(noise) if noise else 2e-3 * diag
    if fit_index is not None:
        fit_pts = p[np.asarray(fit_index)]
    else:
        fit_pts = resample(p, cfg.max_points, seed) if len(p) > cfg.max_points else p
    starts = fit_starts(p, normals, hint=hint, kinds=cfg.kinds, regressor=regressor, seed=seed,
                        regressor_points=cfg.regressor_points, frame=frame) + list(extra_starts)
    f_scale = max(sigma, 1e-4 * diag)
    done, total = _refine_starts(fit_pts, starts, cfg, f_scale)
    best = None
    for fitted_start, cost, source, nfev in done:
        if best is None or cost < best[1] * (1 - 1e-9):
            best = (fitted_start, cost, nfev, source)
    if cfg.polish > 0 and cfg.polish_nfev:
        best, more = _polish(fit_pts, done, best, cfg, f_scale)
        total += more
    fitted: Start = best[0]
    return primitive_fit(p, Start(fitted.kind, fitted.shape, fitted.rotation, fitted.translation, fitted.scale,
                                  best[3]), noise=noise, name=name, evaluations=total)


def _refine_starts(fit_pts, starts, cfg: FitSettings, f_scale: float):
    """Every start refined (screened when ``cfg`` says so, see :class:`FitSettings`): a list of
    (fitted Start, cost, source, evaluations) in start order, and the evaluations of all together."""
    screen = bool(cfg.screen_nfev) and bool(cfg.max_nfev) and 0 < cfg.screen_keep < len(starts) and \
        cfg.screen_nfev < cfg.max_nfev
    done, total = [], 0
    for start in starts:
        res = refine(fit_pts, start, f_scale=f_scale, max_nfev=cfg.screen_nfev if screen else cfg.max_nfev,
                     exponent_max=cfg.exponent_max)
        total += res[2]
        done.append((res[0], res[1], start.source, res[2]))
    if screen:
        total += _continue_screened(fit_pts, done, cfg, f_scale)
    return done, total


def _continue_screened(fit_pts, done: list, cfg: FitSettings, f_scale: float) -> int:
    """The screened best starts go on to the whole budget (``done`` updated in place where they improve);
    returns the evaluations spent.

    The ``screen_keep`` best go on, and the best of every symmetry count m: after a third of the budget a wrong
    m can lead by a hair (a 13-tooth gear's 14-tooth starts, 4 of them, all ahead of its 13-tooth ones), and m
    is what the many starts are there to decide. A start that stopped before its screening budget has converged.
    """
    ranked = sorted(range(len(done)), key=lambda i: (done[i][1], i))
    go = set(ranked[:cfg.screen_keep])
    best_of_m: dict = {}
    for i in ranked:
        best_of_m.setdefault(int(round(float(done[i][0].shape[0]))), i)
    go |= set(best_of_m.values())
    total = 0
    for i in sorted(go, key=ranked.index):
        if done[i][3] < cfg.screen_nfev:
            continue
        res = refine(fit_pts, done[i][0], f_scale=f_scale, max_nfev=cfg.max_nfev - cfg.screen_nfev,
                     exponent_max=cfg.exponent_max)
        total += res[2]
        if res[1] < done[i][1]:
            done[i] = (res[0], res[1], done[i][2], done[i][3] + res[2])
    return total


def _polish(fit_pts, done: list, best: tuple, cfg: FitSettings, f_scale: float):
    """The ``polish`` best refined starts refined ``polish_nfev`` more evaluations each: (the best of all as
    (Start, cost, evaluations, source), the evaluations spent)."""
    order = sorted(range(len(done)), key=lambda i: (done[i][1], i))[:cfg.polish]  # stable: ties by start order
    total = 0
    for i in order:
        res = refine(fit_pts, done[i][0], f_scale=f_scale, max_nfev=cfg.polish_nfev, exponent_max=cfg.exponent_max)
        total += res[2]
        if res[1] < best[1] * (1 - 1e-9):
            best = (res[0], res[1], res[2], done[i][2])
    return best, total


def primitive_fit(points, fitted: Start, *, noise: float | None = None, name: str = "",
                  evaluations: int = 0) -> FitResult:
    """A :class:`FitResult` of a posed shape on all of a cluster's points: RMS radial residual and the share
    within max(3 sigma, 1 % of the diagonal) (sigma: ``noise``, default 0.2 % of the diagonal).

    Shapes: points (N, 3) -> FitResult
    """
    p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    diag = float(np.linalg.norm(p.max(0) - p.min(0))) or 1.0
    sigma = float(noise) if noise else 2e-3 * diag
    resid = radial_residual(p, fitted)
    rmse = float(np.sqrt(np.mean(resid ** 2)))
    coverage = float(np.mean(np.abs(resid) <= max(3.0 * sigma, 0.01 * diag)))
    return FitResult(primitive=to_primitive(fitted, name=name), stats=_fit_stats(len(p), rmse, coverage),
                     source=fitted.source, rmse=rmse, evaluations=int(evaluations))


def fit_starts(points, normals=None, *, hint=None, kinds=None, regressor="auto", seed: int = 0,
               regressor_points: int = 512, frame=None) -> list[Start]:
    """Initial guesses for a cluster (see :func:`fit_primitive`), in a fixed order.

    Shapes: points (N, 3) -> list of Start
    """
    p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    hint_kind, hint_params = _hint_kind(hint)
    if kinds is None:
        kinds = [hint_kind] if hint_kind not in (None, "supershape") else ["box", "cylinder", "sphere", "supershape"]
    kinds = list(kinds)
    norm = normalize_cluster(p, normals, rotation=frame)
    R, c, s = norm.rotation, norm.centre, norm.scale
    starts: list[Start] = []
    if "box" in kinds:
        starts.append(Start("box", BOX_SHAPE, R, c, s, "pca-box"))
        if normals is not None:
            Rn = _frame_from_normals(np.asarray(normals, dtype=np.float64))
            if Rn is not None:
                nb = normalize_cluster(p, rotation=Rn)
                starts.append(Start("box", BOX_SHAPE, Rn, nb.centre, nb.scale, "normal-box"))
    if "cylinder" in kinds:
        axis = _param(hint_params, "axis")
        # no hint: the normals' axis, then the PCA's long and short axes (a shaft, a disc)
        axes = [np.asarray(axis, dtype=np.float64)] if axis is not None else [R[:, 0], R[:, 2]]
        if axis is None and normals is not None:
            axes.insert(0, _axis_from_normals(np.asarray(normals, dtype=np.float64)))
        for k, ax in enumerate(axes):
            starts.append(_cylinder_start(p, ax, f"cylinder-axis{k}"))
    if "sphere" in kinds:
        centre = _param(hint_params, "center", "centre")
        radius = _param(hint_params, "radius")
        if centre is None or radius is None:
            centre, radius = c, float(np.mean(s))
        starts.append(Start("sphere", SPHERE_SHAPE, np.eye(3), np.asarray(centre, float),
                            np.full(3, float(radius)), "sphere"))
    templates = ("rounded_box", "box", "cylinder", "sphere") if "supershape" in kinds else \
        (("rounded_box",) if "rounded_box" in kinds else ())
    for key in templates:
        starts.append(Start("supershape", TEMPLATES[key].copy(), R, c, s, f"template-{key}"))
    if "supershape" in kinds or "regressor" in kinds:
        # the regressor sees the cluster in the templates' frame (PCA axes, per-axis extent 1): a box or a
        # rounded block then looks like the canonical supershape it was trained on, not a stretched one
        pred = _regress(p, norm, regressor, seed, regressor_points)
        if pred is not None:
            starts.append(Start("supershape", pred, R, c, s, "regressor"))
        elif not templates:
            starts.append(Start("supershape", TEMPLATES["rounded_box"].copy(), R, c, s, "template-rounded_box"))
    return starts


def refine(points, start: Start, *, f_scale: float, max_nfev: int | None = None, exponent_max: float = 100.0):
    """Refine one start with least squares on the radial residual; return (Start, cost, nfev).

    Box: translation, rotation vector, log scale. Cylinder: translation, tilt of the axis (no spin
    about it), log radius, log half-height. Sphere: centre, log radius. Supershape: box's pose plus the
    six log exponents (m, M, a, b fixed), bounded to [0.5, 100].

    ``max_nfev=0`` returns the start unrefined (with its cost); None: a budget per kind (30 to 200).

    Shapes: points (N, 3) -> (Start, float, int)
    """
    from scipy.optimize import least_squares

    p = np.asarray(points, dtype=np.float64)
    if max_nfev == 0:
        return start, _robust_cost(radial_residual(p, start), f_scale), 0
    x0, lo, hi, unpack = _parametrize(start, exponent_max)
    budget = max_nfev or {"box": 60, "cylinder": 60, "sphere": 30}.get(start.kind, 200)

    last: dict = {}  # the Jacobian comes with the residual: trf asks for it at the x it evaluated last

    def fun(x):
        r, last["J"] = _residual_and_jacobian(p, unpack, x)
        last["x"] = x.copy()
        return r

    def jac(x):
        J = last.get("J") if np.array_equal(last.get("x"), x) else _residual_and_jacobian(p, unpack, x)[1]
        if J is not None:
            return J
        # forward differences of all parameters in one batched evaluation (one numpy pass, not n)
        h = 1e-7 * np.maximum(1.0, np.abs(x))
        step = np.where(x + h > hi, -h, h)
        X = x[None, :] + np.diag(step)
        R = _batched_residual(p, *unpack(np.vstack([x[None], X])))
        return ((R[1:] - R[0]) / step[:, None]).T

    with np.errstate(over="ignore", divide="ignore", invalid="ignore"):  # a start may wander off: it loses
        res = least_squares(fun, x0, jac=jac, bounds=(lo, hi), loss="soft_l1", f_scale=f_scale,
                            max_nfev=budget, x_scale="jac", method="trf")
        t, R, s, shape = unpack(res.x[None])
        fitted = Start(start.kind, np.array(shape[0]), np.array(R[0]), np.array(t[0]), np.array(s[0]), start.source)
        if not all(np.all(np.isfinite(v)) for v in (t, R, s, shape)):
            # the unbounded log scales can overflow (seen on flat clusters: the thickness axis runs to inf);
            # keep the start as it was, so it simply loses to the others instead of failing the fit
            fitted = start
        r = radial_residual(p, fitted)
    return fitted, _robust_cost(r, f_scale), int(res.nfev)


def _robust_cost(r: np.ndarray, f_scale: float) -> float:
    """RMS of the residuals clipped at 10 f_scale (a start that wandered off loses, it does not overflow)."""
    with np.errstate(over="ignore", invalid="ignore"):
        r = np.where(np.isfinite(r), r, 1e30)
        return float(np.sqrt(np.mean(np.minimum(r ** 2, (10 * f_scale) ** 2))))


def radial_residual(points, prim: Start) -> np.ndarray:
    """World-unit radial distance of each point to the posed supershape (> 0 outside).

    A point's ray from the primitive's centre stays a ray under the linear map to the local frame, so
    ``|p - t| (1 - R(q) / |q|)`` is the distance along that ray to the surface.

    Shapes: points (N, 3) -> (N,)
    """
    d = np.asarray(points, dtype=np.float64) - prim.translation
    q = (d @ prim.rotation) / prim.scale
    nq = np.maximum(np.linalg.norm(q, axis=1), 1e-12)
    rq = ss.surface_radius(q, prim.shape)
    return np.linalg.norm(d, axis=1) * (1.0 - rq / nq)


def to_primitive(fit: Start, name: str = ""):
    """Build a :class:`csgfit.csg.primitives.Primitive` from a fitted start."""
    from ..csg.primitives import Primitive, quaternion_from_matrix

    quat = np.asarray(quaternion_from_matrix(_proper(fit.rotation)), dtype=np.float64)
    return Primitive(shape=np.asarray(fit.shape, float).copy(), translation=np.asarray(fit.translation, float).copy(),
                     rotation=quat, scale=np.asarray(fit.scale, float).copy(), kind=fit.kind, name=name)


# ------------------------------------------------------------------------------------------------
# helpers
# ------------------------------------------------------------------------------------------------
def _parametrize(start: Start, exponent_max: float = 100.0):
    """x0, bounds and a batched ``unpack(X (B, n)) -> (t (B, 3), R (B, 3, 3), s (B, 3), shape (B, 10))``."""
    from scipy.spatial.transform import Rotation

    R0, t0, s0 = start.rotation, start.translation, np.maximum(start.scale, 1e-9)
    shape0 = np.asarray(start.shape, dtype=np.float64)
    inf = np.inf

    def rot(v):
        return np.einsum("ij,bjk->bik", R0, Rotation.from_rotvec(v).as_matrix())

    def same_shape(B):
        return np.broadcast_to(shape0, (B, 10))

    if start.kind == "sphere":
        x0 = np.r_[t0, np.log(float(np.mean(s0)))]

        def unpack(X):
            return X[:, :3], np.broadcast_to(np.eye(3), (len(X), 3, 3)), np.repeat(np.exp(X[:, 3:4]), 3, 1), \
                same_shape(len(X))
        return x0, np.full(4, -inf), np.full(4, inf), unpack
    if start.kind == "cylinder":  # no spin about the axis: it is a free direction of a circle
        x0 = np.r_[t0, 0.0, 0.0, np.log(s0[0]), np.log(s0[2])]

        def unpack(X):
            tilt = np.c_[X[:, 3:5], np.zeros(len(X))]
            r = np.exp(X[:, 5])
            return X[:, :3], rot(tilt), np.stack([r, r, np.exp(X[:, 6])], 1), same_shape(len(X))
        lim = np.r_[np.full(3, inf), 0.3, 0.3, inf, inf]
        return x0, -lim, lim, unpack
    pose0 = np.r_[t0, 0.0, 0.0, 0.0, np.log(s0)]
    if start.kind == "box":
        def unpack(X):
            return X[:, :3], rot(X[:, 3:6]), np.exp(X[:, 6:9]), same_shape(len(X))
        return pose0, np.full(9, -inf), np.full(9, inf), unpack
    nidx = [1, 2, 3, 5, 6, 7]
    log_hi = np.log(max(float(exponent_max), 1.0))
    logn0 = np.clip(np.log(shape0[nidx]), _LOG_N[0] + 1e-6, log_hi - 1e-6)
    x0 = np.r_[pose0, logn0]
    lo = np.r_[np.full(9, -inf), np.full(6, _LOG_N[0])]
    hi = np.r_[np.full(9, inf), np.full(6, log_hi)]

    def unpack(X):
        shape = np.repeat(shape0[None], len(X), 0)
        shape[:, nidx] = np.exp(X[:, 9:15])
        return X[:, :3], rot(X[:, 3:6]), np.exp(X[:, 6:9]), shape
    return x0, lo, hi, unpack


def _batched_residual(points, t, R, s, shape):
    """:func:`radial_residual` of B posed shapes at once. Shapes: points (N, 3), t (B, 3), R (B, 3, 3),
    s (B, 3), shape (B, 10) -> (B, N)"""
    d = points[None, :, :] - t[:, None, :]
    q = np.einsum("bnj,bjk->bnk", d, R) / s[:, None, :]
    nq = np.maximum(np.linalg.norm(q, axis=2), 1e-12)
    rq = ss.surface_radius(q, shape[:, None, :])
    return np.linalg.norm(d, axis=2) * (1.0 - rq / nq)


#: Relative step of the central differences of a parametrization's pose and shape (``unpack``, a few 3 x 3
#: matrices): their error, ~1e-10 relative, is far below the forward differences of the residuals it replaced.
_UNPACK_STEP = 1e-5


def _residual_and_jacobian(points, unpack, x):
    """The residual of :func:`_batched_residual` at one parameter vector, (N,), and d residual / d x, (N, n):
    the residual's exact derivatives in the posed shape (:func:`regpn.supershape.surface_radius_grad`) chained
    with central differences of ``unpack`` (translation, rotation, scale and shape are smooth functions of x).
    One pass over the points instead of n + 1; the Jacobian is None where a derivative is not finite (a cusp, an
    overflow), and the caller falls back to differencing the residuals.

    ``r = |d| (1 - R(q) / |q|)`` with ``d = p - t``, ``q = (d Rm) / s``; a change of x moves t, Rm, s and the
    shape: ``dq = (-dt Rm + d dRm) / s - q ds / s``.
    """
    n = len(x)
    h = _UNPACK_STEP * np.maximum(1.0, np.abs(x))
    X = np.vstack([x[None], x[None] + np.diag(h), x[None] - np.diag(h)])
    T, Rm, S, SH = unpack(X)
    rm, sc, shape = Rm[0], S[0], SH[0]
    w = 0.5 / h

    def diff(A):
        return (A[1:n + 1] - A[n + 1:]) * w.reshape((-1,) + (1,) * (A.ndim - 1))
    dt, drm, ds, dshape = diff(T), diff(Rm), diff(S), diff(SH)
    with np.errstate(over="ignore", divide="ignore", invalid="ignore"):
        # the residual with _batched_residual's arithmetic (the same bits)
        d3 = points[None, :, :] - T[:1, None, :]
        q = (np.einsum("bnj,bjk->bnk", d3, Rm[:1]) / S[:1, None, :])[0]
        d = d3[0]
        nq = np.maximum(np.linalg.norm(q, axis=1), 1e-12)
        nd = np.linalg.norm(d, axis=1)
        R, gq, gp = ss.surface_radius_grad(q, shape)
        r = nd * (1.0 - R / nq)
        ratio = R / nq
        dr_dd = d * ((1.0 - ratio) / np.maximum(nd, 1e-300))[:, None]  # through |d|
        dr_dq = -(nd / nq)[:, None] * (gq - (ratio / nq)[:, None] * q)
        dr_dsh = -(nd / nq)[:, None] * gp
        J = -(dr_dd @ dt.T)
        J += dr_dq @ (-(dt @ rm) / sc).T
        J += (d[:, :, None] * dr_dq[:, None, :]).reshape(len(d), 9) @ (drm / sc[None, None, :]).reshape(n, 9).T
        J -= (dr_dq * q) @ (ds / sc).T
        J += dr_dsh @ dshape.T
    return r, (J if np.all(np.isfinite(J)) else None)


def _cylinder_start(points, axis, source: str) -> Start:
    """Cylinder start with local z along ``axis``: centre/radius from a 2D circle fit of the projection."""
    z = np.asarray(axis, dtype=np.float64)
    z = z / max(np.linalg.norm(z), 1e-12)
    x = np.cross(z, [1.0, 0.0, 0.0] if abs(z[0]) < 0.9 else [0.0, 1.0, 0.0])
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    R = np.stack([x, y, z], 1)
    q = points @ R
    cx, cy, r = circle_fit(q[:, 0], q[:, 1], fallback=True)
    zlo, zhi = float(q[:, 2].min()), float(q[:, 2].max())
    centre = R @ np.array([cx, cy, 0.5 * (zlo + zhi)])
    return Start("cylinder", CYLINDER_SHAPE, R, centre, np.array([r, r, max(0.5 * (zhi - zlo), 1e-9)]), source)


def _axis_from_normals(normals):
    """Cylinder axis from the normals, its largest component made positive (a reproducible sign)."""
    ax = axis_from_normals(normals)
    return ax * (np.sign(ax[np.argmax(np.abs(ax))]) or 1.0)


def _frame_from_normals(normals):
    """Box frame from the dominant normal directions (first two orthogonalized); None if unclear."""
    n = normals / np.maximum(np.linalg.norm(normals, axis=1, keepdims=True), 1e-12)
    w, v = np.linalg.eigh(n.T @ n)
    if w[-1] <= 0:
        return None
    d1 = v[:, -1]
    rest = n - np.outer(n @ d1, d1)
    w2, v2 = np.linalg.eigh(rest.T @ rest)
    d2 = v2[:, -1] - (v2[:, -1] @ d1) * d1
    if np.linalg.norm(d2) < 1e-6:
        return None
    d2 /= np.linalg.norm(d2)
    return np.stack([d1, d2, np.cross(d1, d2)], 1)


def _hint_kind(hint):
    if hint is None:
        return None, None
    if isinstance(hint, str):
        kind, params = hint, None
    else:
        kind, params = getattr(hint, "kind", None), getattr(hint, "params", None)
    kind = {"plane": "box", "free": "supershape", "cone": "supershape", "rounded_box": "supershape"}.get(kind, kind)
    return kind, params


def _param(params, *names):
    if params is None:
        return None
    for nm in names:
        v = params.get(nm) if isinstance(params, dict) else getattr(params, nm, None)
        if v is not None:
            return v
    return None


#: What a regressor's prediction raises on a cluster it cannot handle, so the cluster is fitted without it:
#: ValueError (a cloud it does not take, a singular system in its refinement: numpy's LinAlgError and regpn's
#: CheckpointError are ValueErrors) and ArithmeticError (an overflow under ``np.errstate(all="raise")``).
#: Anything else, a RuntimeError of a broken model or a TypeError / AttributeError of a bug, propagates.
REGRESSOR_ERRORS = (ValueError, ArithmeticError)


def load_regressor(weights: str = "default"):
    """The regressor a pipeline's ``fit.weights`` names: "default" (the shipped weights; None when they are
    missing, so fitting runs on template starts alone), another shipped name (``regpn/weights/<name>.safetensors``)
    or a path to a checkpoint. A named or path weights that cannot be loaded is a ConfigError."""
    if weights in (None, "", "default"):
        return _default_regressor()  # not cached here: every fit without the shipped weights says so
    return _named_regressor(weights)


@functools.lru_cache(maxsize=4)
def _named_regressor(weights: str):
    """:func:`load_regressor` of a shipped name or a path (loaded once a process)."""
    import regpn
    from regpn import runtime

    from ..exceptions import ConfigError

    try:
        return runtime.load(weights)
    except FileNotFoundError as exc:
        raise ConfigError(f"fit.weights {weights!r}: {exc}") from None
    except regpn.CheckpointError as exc:  # unsafe, corrupt or foreign: its message names the file and why
        raise ConfigError(f"fit.weights: {exc}") from None
    except ModuleNotFoundError as exc:  # weights only the torch model runs, on an install without torch
        raise ConfigError(f"fit.weights {weights!r} could not be loaded: {type(exc).__name__}: {exc}") from None


def _default_regressor():
    """The shipped default regressor, or None with a :class:`~csgfit.exceptions.FitWarning` saying why it is
    missing (the fit then runs on template starts alone)."""
    model, why = _shipped_default()
    if model is None:
        fit_warning(f"fitting without the regressor: the shipped default weights could not be loaded ({why}); "
                    f"template starts stand in")
    return model


@functools.lru_cache(maxsize=1)
def _shipped_default():
    """(the shipped default regressor, "") or (None, why not), loaded once a process. Missing weights
    (FileNotFoundError), an unusable file (CheckpointError) or model code this install lacks
    (ModuleNotFoundError) leave the fit without the regressor; anything else is a bug and propagates."""
    import regpn

    try:
        from regpn import runtime  # numpy inference: a fit never imports torch for the shipped weights

        return runtime.load("default"), ""
    except (FileNotFoundError, ModuleNotFoundError, regpn.CheckpointError) as exc:
        return None, error_cause(exc)


def _regress(points, norm, regressor, seed, n_points):
    """The regressor's parameters for the normalized cluster, refined in its frame (top-3 x 3 (m, M)
    pairs, the posterior's pick) when the regressor supports ``refine``; None without a regressor or when it
    fails on the cluster (:data:`REGRESSOR_ERRORS`, warned and noted)."""
    model = _default_regressor() if regressor == "auto" else regressor
    if model is None:
        return None
    cloud = resample(norm.points_local, n_points, seed)[None].astype(np.float32)
    try:
        try:
            out = model.predict(cloud, refine=True)
        except TypeError:  # a plain predict(clouds) regressor
            out = model.predict(cloud)
        pred = np.asarray(out, dtype=np.float64).reshape(-1)[:10]
        if pred.size != 10:
            raise ValueError(f"it returned {pred.size} parameters, not 10")
    except REGRESSOR_ERRORS as exc:  # the cluster's template starts still run: the fit says what it went without
        fit_warning(f"the regressor failed on a cluster ({error_cause(exc)}); the cluster was fitted without its start")
        return None
    pred = clip_prediction(pred)
    pred[[0, 4]] = np.clip(np.round(pred[[0, 4]]), 1, 9)
    return pred


def clip_prediction(pred: np.ndarray) -> np.ndarray:
    """A regressor's parameters with the exponents in [0.5, 100] and a, b in [0.5, 2] (in place; returned).

    Shapes: (10,) -> (10,)
    """
    pred[[1, 2, 3, 5, 6, 7]] = np.clip(pred[[1, 2, 3, 5, 6, 7]], 0.5, 100.0)
    pred[8:10] = np.clip(pred[8:10], 0.5, 2.0)
    return pred


def _fit_stats(points: int, rmse: float, coverage: float):
    try:
        from ..csg.tree import FitStats
    except ImportError:  # pragma: no cover - tree module not available
        return {"points": points, "rmse": rmse, "coverage": coverage}
    return FitStats(points=points, rmse=rmse, coverage=coverage)


def _proper(R):
    """Nearest rotation matrix (det +1)."""
    u, _, vt = np.linalg.svd(np.asarray(R, dtype=np.float64))
    Q = u @ vt
    if np.linalg.det(Q) < 0:
        u[:, -1] *= -1
        Q = u @ vt
    return Q
