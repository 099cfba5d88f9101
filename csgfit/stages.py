"""The stage registry: pipeline config keys -> plain, timed stage functions.

Every stage is ``fn(data_in, params, *, seed) -> data_out`` with frozen dataclasses in and out, so it
can be tested, timed and swapped alone. :data:`STAGES` maps ``section -> registry key -> function`` with
the keys of :mod:`pipelines.schema`; :func:`build_chain` turns a validated ``PipelineConfig`` into the
:class:`Chain` that :func:`csgfit.api.fit_primitives` runs.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any, Callable, Mapping

import numpy as np

from .exceptions import ConfigError

__all__ = ["STAGES", "SECTIONS", "ScanInput", "Preprocessed", "Segmented", "Fitted", "FreeFit", "Assembled",
           "Chain", "ChainResult", "build_chain", "register"]

SECTIONS = ("preprocess", "segmentation", "fit", "assemble")


# ------------------------------------------------------------------------------------------------
# stage data
# ------------------------------------------------------------------------------------------------
@dataclass(frozen=True, eq=False)
class ScanInput:
    """Checked scan: points (N, 3), normals (N, 3) or None."""

    points: np.ndarray
    normals: np.ndarray | None


@dataclass(frozen=True, eq=False)
class Preprocessed:
    """``pre``: :class:`csgfit.segmentation.Preprocessed` (points, normals, noise_sigma, spacing, diag...)."""

    pre: Any


@dataclass(frozen=True, eq=False)
class Segmented:
    """``pre`` as above and ``segmentation``: :class:`csgfit.segmentation.Segmentation` of ``pre.points``."""

    pre: Any
    segmentation: Any


@dataclass(frozen=True, eq=False)
class FreeFit:
    """A primitive fitted to one free (or cone) segment: segment index, FitResult, point indices."""

    segment: int
    result: Any
    indices: np.ndarray


@dataclass(frozen=True, eq=False)
class Fitted:
    """``Segmented`` plus the free segments' fitted primitives."""

    pre: Any
    segmentation: Any
    fits: tuple = ()


@dataclass(frozen=True, eq=False)
class Assembled:
    """``Fitted`` plus ``build``: :class:`csgfit.csg.build.BuildResult` (tree, mesh, metrics)."""

    pre: Any
    segmentation: Any
    fits: tuple
    build: Any


# ------------------------------------------------------------------------------------------------
# stages
# ------------------------------------------------------------------------------------------------
def preprocess_open3d_voxel(data: ScanInput, params: Mapping, *, seed: int = 0) -> Preprocessed:
    """Voxel down-sampling, statistical outlier removal, outward normals, noise estimate."""
    from .segmentation import preprocess

    nb = int(params.get("outlier_neighbors", 20)) if params.get("remove_outliers", True) else 0
    pre = preprocess(data.points, data.normals, target_points=int(params.get("target_points", 20000)),
                     outlier_nb=nb, outlier_std=float(params.get("outlier_std", 2.5)),
                     normal_k=int(params.get("normal_k", 30)), seed=seed)
    return Preprocessed(pre)


def preprocess_passthrough(data: ScanInput, params: Mapping, *, seed: int = 0) -> Preprocessed:
    """No down-sampling, no outlier removal; normals estimated only when missing."""
    from .segmentation import preprocess

    return Preprocessed(preprocess(data.points, data.normals, target_points=0, outlier_nb=0, seed=seed))


def segment_ransac_dbscan(data: Preprocessed, params: Mapping, *, seed: int = 0) -> Segmented:
    """Cylinder-first RANSAC shapes + DBSCAN pieces + free clusters on the preprocessed cloud."""
    from .segmentation import SegmentationConfig, segment

    kw: dict = {"preprocess": False}
    if "shapes" in params:
        kw["kinds"] = tuple(params["shapes"])
    dist = params.get("distance_frac", "auto")
    if dist != "auto":
        kw.update(eps_sigma=0.0, eps_diag=float(dist))
    for src, dst in (("min_arc_deg", "min_arc_deg"), ("min_arc_fill", "min_arc_fill"),
                     ("normal_angle_deg", "angle_deg"), ("snap_axes_deg", "snap_deg"),
                     ("max_shapes", "max_shapes")):
        if src in params:
            kw[dst] = params[src]
    if "iterations" in params:  # the config counts iterations per shape; the detector, hypotheses per round
        kw["n_hypotheses"] = max(32, int(params["iterations"]) // 5)
    seg = segment(data.pre.points, data.pre.normals, config=SegmentationConfig(**kw), seed=seed)
    return Segmented(data.pre, seg)


def fit_regpn_refine(data: Segmented, params: Mapping, *, seed: int = 0) -> Fitted:
    """Regressor (when weights exist) + template starts, refined; one primitive per free/cone segment."""
    return _fit_free(data, params, seed, use_regressor="regressor" in params.get("multi_start", ["regressor"]))


def fit_templates_only(data: Segmented, params: Mapping, *, seed: int = 0) -> Fitted:
    """Template starts only (no regressor), refined; one primitive per free/cone segment."""
    return _fit_free(data, params, seed, use_regressor=False)


#: Forward selection keeps this many partial trees: a strict greedy list (1) is brittle (CSG_NOTES lesson 2;
#: measured on InverseCSG 144: label error 0.052 with 1 against 0.006 with 3).
GREEDY_BEAM = 3


def assemble_greedy_labelled(data: Fitted, params: Mapping, *, seed: int = 0) -> Assembled:
    """Greedy forward selection (keeping the :data:`GREEDY_BEAM` best partial trees) with pruning and
    reordering on labelled samples."""
    return _assemble(data, params, seed, beam=GREEDY_BEAM)


def assemble_beam_labelled(data: Fitted, params: Mapping, *, seed: int = 0) -> Assembled:
    """Beam search (``beam_width``) with pruning and reordering on labelled samples."""
    return _assemble(data, params, seed, beam=int(params.get("beam_width", 4)))


STAGES: dict[str, dict[str, Callable]] = {
    "preprocess": {"open3d_voxel": preprocess_open3d_voxel, "passthrough": preprocess_passthrough},
    "segmentation": {"ransac_dbscan": segment_ransac_dbscan},
    "fit": {"regpn_refine": fit_regpn_refine, "templates_only": fit_templates_only},
    "assemble": {"greedy_labelled": assemble_greedy_labelled, "beam_labelled": assemble_beam_labelled},
}


def register(section: str, key: str, fn: Callable) -> None:
    """Add a stage implementation under ``STAGES[section][key]``."""
    if section not in STAGES:
        raise ConfigError(f"unknown stage section {section!r}; expected one of {', '.join(SECTIONS)}")
    STAGES[section][key] = fn


# ------------------------------------------------------------------------------------------------
# chain
# ------------------------------------------------------------------------------------------------
@dataclass(frozen=True, eq=False)
class ChainResult:
    """The last stage's output and seconds per stage (plus "total")."""

    output: Assembled
    timings: dict = field(default_factory=dict)


@dataclass(frozen=True, eq=False)
class Chain:
    """Stages to run in order: tuples (section, key, function, params); ``output`` is the config's output
    section (mesh resolution, coverage threshold...)."""

    steps: tuple
    output: Mapping

    def run(self, scan: ScanInput, *, seed: int = 0, progress: Callable | None = None) -> ChainResult:
        """Run every stage, timing each; ``progress(section, key, index, total, seconds)`` is called with
        ``seconds=None`` before a stage and with its duration after it."""
        data: Any = scan
        timings: dict = {}
        t0 = time.perf_counter()
        for i, (section, key, fn, params) in enumerate(self.steps):
            if progress is not None:
                progress(section, key, i, len(self.steps), None)
            ts = time.perf_counter()
            data = fn(data, params, seed=seed)
            timings[section] = time.perf_counter() - ts
            if progress is not None:
                progress(section, key, i, len(self.steps), timings[section])
        timings["total"] = time.perf_counter() - t0
        return ChainResult(data, timings)


def build_chain(pipeline_config) -> Chain:
    """The :class:`Chain` of a validated ``pipelines.PipelineConfig``.

    Raises ConfigError when a section names a stage that is not registered.
    """
    steps = []
    for section in SECTIONS:
        sc = getattr(pipeline_config, section)
        impl = STAGES[section].get(sc.stage)
        if impl is None:
            raise ConfigError(f"pipeline {pipeline_config.name!r}: {section} stage {sc.stage!r} is not "
                              f"registered in csgfit (known: {', '.join(STAGES[section])})")
        params = dict(sc.params.to_dict())
        if section == "assemble":  # the assembly meshes its tree at the output resolution
            params["_output"] = dict(pipeline_config.output.to_dict())
        steps.append((section, sc.stage, impl, params))
    return Chain(tuple(steps), dict(pipeline_config.output.to_dict()))


# ------------------------------------------------------------------------------------------------
# helpers
# ------------------------------------------------------------------------------------------------
#: free clusters smaller than this fraction of the cloud are not fitted (fillets, edge slivers)
_MIN_FREE_FRAC = 0.02
_MAX_FREE = 6
#: points per start in the refinement (the stats use all of a cluster's points)
_FIT_POINTS = 256


def _fit_free(data: Segmented, params: Mapping, seed: int, *, use_regressor: bool) -> Fitted:
    from .fit import fit_primitive, load_regressor

    regressor = load_regressor(str(params.get("weights", "default"))) if use_regressor else None
    seg = data.segmentation
    P, Nn = seg.points, seg.normals
    kinds = _start_kinds(params.get("multi_start", ("box", "cylinder", "sphere")))
    steps = int(params.get("refine_steps", 60))
    n_min = max(30, int(_MIN_FREE_FRAC * len(P)))
    order = [i for i, s in enumerate(seg.segments) if s.kind in ("free", "cone") and len(s.indices) >= n_min]
    order = sorted(order, key=lambda i: (-len(seg.segments[i].indices), i))[:_MAX_FREE]
    fits = []
    for i in sorted(order):
        s = seg.segments[i]
        idx = np.asarray(s.indices)
        res = fit_primitive(P[idx], Nn[idx], kinds=kinds, regressor=regressor,
                            seed=seed, noise=data.pre.noise_sigma, max_points=_FIT_POINTS,
                            max_nfev=steps or None, exponent_max=float(params.get("exponent_max", 100.0)))
        fits.append(FreeFit(i, res, idx))
    return Fitted(data.pre, seg, tuple(fits))


def _start_kinds(starts) -> list[str]:
    """Config starts -> :func:`csgfit.fit.fit_starts` kinds (same names; order kept, duplicates dropped)."""
    return list(dict.fromkeys(str(s) for s in starts))


def _assemble(data: Fitted, params: Mapping, seed: int, *, beam: int) -> Assembled:
    from .csg.build import BuildConfig, build_tree

    pre = data.pre
    kw = {"beam": beam, "max_steps": int(params.get("max_primitives", 16))}
    res = dict(params.get("_output", {})).get("mesh_resolution")
    if res is not None:
        kw["mesh_resolution"] = (int(res[0]), int(res[1]))
    if "size_penalty" in params:
        kw["penalty"] = float(params["size_penalty"])
    if "n_volume_samples" in params:
        kw["n_volume"] = int(params["n_volume_samples"])
    if "split_components" in params:
        kw["split_components"] = bool(params["split_components"])
    eps = params.get("epsilon_frac", "auto")
    if eps != "auto":
        kw["epsilon_frac"] = float(eps)
    cfg = BuildConfig(**kw)
    free = [(f.result.primitive, f.result.stats, f.indices) for f in data.fits]
    res = build_tree(data.segmentation.points, data.segmentation.normals, data.segmentation.segments, free=free,
                     noise_sigma=pre.noise_sigma, spacing=pre.spacing, config=cfg, seed=seed)
    return Assembled(pre, data.segmentation, data.fits, res)
