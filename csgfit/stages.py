"""The stage registry: pipeline config keys -> plain, timed stage functions with typed settings.

Every stage is ``fn(data_in, settings, *, seed, output) -> data_out``: frozen dataclasses in and out, so it
can be tested, timed and swapped alone. ``settings`` is the stage's frozen settings object
(:class:`~csgfit.preprocess.PreprocessConfig`, :class:`~csgfit.segmentation.SegmentationConfig`,
:class:`~csgfit.fit.FitConfig`, :class:`~csgfit.assemble.BuildConfig`), built by :func:`build_chain` from the
validated pipeline section — whose values the schema (:mod:`pipelines.schema`) completed with its defaults, the
only defaults a setting has. ``output`` is the pipeline's output section (:class:`OutputConfig`).
:data:`STAGES` maps ``section -> registry key -> Stage`` with the keys of :mod:`pipelines.schema`.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field, fields
from typing import Any, Callable, Mapping

import numpy as np

from pipelines.schema import defaults

from .exceptions import ConfigError

__all__ = ["STAGES", "SECTIONS", "Stage", "OutputConfig", "ScanInput", "Preprocessed", "Segmented", "Fitted",
           "Assembled", "Chain", "ChainResult", "build_chain", "output_config", "register", "GREEDY_BEAM"]

SECTIONS = ("preprocess", "segmentation", "fit", "assemble")
_OUT = defaults("output")


@dataclass(frozen=True)
class OutputConfig:
    """The pipeline's ``output`` section: mesh grid per primitive, whether and how to check against the scan, how
    many other seeds a poor fit is tried with, the seconds a fit may take (:mod:`csgfit.budget`)."""

    mesh_resolution: tuple[int, int] = _OUT["mesh_resolution"]
    check_against_scan: bool = _OUT["check_against_scan"]
    coverage_frac: float = _OUT["coverage_frac"]
    poor_retries: int = _OUT["poor_retries"]
    time_budget: float = _OUT["time_budget"]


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
    """``pre``: :class:`csgfit.preprocess.Preprocessed` (points, normals, noise_sigma, spacing, diag...)."""

    pre: Any


@dataclass(frozen=True, eq=False)
class Segmented:
    """``pre`` as above and ``segmentation``: :class:`csgfit.segmentation.Segmentation` of ``pre.points``."""

    pre: Any
    segmentation: Any


@dataclass(frozen=True, eq=False)
class Fitted:
    """``Segmented`` plus the free segments' fitted primitives (:class:`csgfit.fit.ClusterFit`)."""

    pre: Any
    segmentation: Any
    fits: tuple = ()


@dataclass(frozen=True, eq=False)
class Assembled:
    """``Fitted`` plus ``build``: :class:`csgfit.assemble.BuildResult` (tree, mesh, metrics)."""

    pre: Any
    segmentation: Any
    fits: tuple
    build: Any


# ------------------------------------------------------------------------------------------------
# stages
# ------------------------------------------------------------------------------------------------
def preprocess_open3d_voxel(data: ScanInput, settings, *, seed: int = 0, output: OutputConfig) -> Preprocessed:
    """Voxel down-sampling, statistical outlier removal, outward normals, noise estimate."""
    from .preprocess import preprocess

    return Preprocessed(preprocess(data.points, data.normals, settings, seed=seed))


def preprocess_passthrough(data: ScanInput, settings, *, seed: int = 0, output: OutputConfig) -> Preprocessed:
    """No down-sampling, no outlier removal; normals estimated only when missing."""
    from .preprocess import PreprocessConfig, preprocess

    cfg = PreprocessConfig(target_points=0, remove_outliers=False)
    return Preprocessed(preprocess(data.points, data.normals, cfg, seed=seed))


def segment_ransac_dbscan(data: Preprocessed, settings, *, seed: int = 0, output: OutputConfig) -> Segmented:
    """Cylinder-first RANSAC shapes + DBSCAN pieces + free clusters on the preprocessed cloud."""
    from .segmentation import segment

    # the preprocessed cloud as is: passed as points + normals it would be preprocessed again and its estimated
    # normals taken for the scanner's (no ray-parity repair of the patches the orientation linked wrongly)
    return Segmented(data.pre, segment(data.pre, config=settings, seed=seed))


def fit_regpn_refine(data: Segmented, settings, *, seed: int = 0, output: OutputConfig) -> Fitted:
    """Regressor (when weights exist) + template starts, refined; one primitive per free segment."""
    return _fit(data, settings, seed)


def fit_templates_only(data: Segmented, settings, *, seed: int = 0, output: OutputConfig) -> Fitted:
    """Template starts only (no regressor), refined; one primitive per free segment."""
    return _fit(data, settings, seed)


#: Forward selection keeps this many partial trees: a strict greedy list (1) is brittle, an early wrong pick
#: cannot be undone (measured on InverseCSG 144: label error 0.052 with 1 against 0.006 with 3).
GREEDY_BEAM = 3


def assemble_greedy_labelled(data: Fitted, settings, *, seed: int = 0, output: OutputConfig) -> Assembled:
    """Greedy forward selection (keeping the :data:`GREEDY_BEAM` best partial trees) with pruning and
    reordering on labelled samples."""
    return _assemble(data, settings, output, seed)


def assemble_beam_labelled(data: Fitted, settings, *, seed: int = 0, output: OutputConfig) -> Assembled:
    """Beam search (``beam_width``) with pruning and reordering on labelled samples."""
    return _assemble(data, settings, output, seed)


def _preprocess_settings(params: Mapping):
    from .preprocess import PreprocessConfig

    return PreprocessConfig(**params)


def _passthrough_settings(params: Mapping):
    return None


def _segmentation_settings(params: Mapping):
    from .segmentation import SegmentationConfig

    return SegmentationConfig(preprocess=False, **params)


def _fit_settings(params: Mapping):
    from .fit import FitConfig, load_regressor

    cfg = FitConfig(**params)
    if "regressor" in cfg.multi_start and cfg.weights not in ("", "default"):
        # a bad checkpoint fails before any work (cached for the stage); the shipped default, which may be
        # absent, is loaded by the fit, which says so when it runs without it
        load_regressor(str(cfg.weights))
    return cfg


def _templates_settings(params: Mapping):
    from .fit import FitConfig

    return FitConfig(weights=None, **params)


def _greedy_settings(params: Mapping):
    from .assemble import BuildConfig

    return BuildConfig(beam_width=GREEDY_BEAM, **params)


def _beam_settings(params: Mapping):
    from .assemble import BuildConfig

    return BuildConfig(**params)


@dataclass(frozen=True)
class Stage:
    """A registered stage: its function and the builder of its settings from the validated parameters."""

    run: Callable
    settings: Callable[[Mapping], Any]


STAGES: dict[str, dict[str, Stage]] = {
    "preprocess": {"open3d_voxel": Stage(preprocess_open3d_voxel, _preprocess_settings),
                   "passthrough": Stage(preprocess_passthrough, _passthrough_settings)},
    "segmentation": {"ransac_dbscan": Stage(segment_ransac_dbscan, _segmentation_settings)},
    "fit": {"regpn_refine": Stage(fit_regpn_refine, _fit_settings),
            "templates_only": Stage(fit_templates_only, _templates_settings)},
    "assemble": {"greedy_labelled": Stage(assemble_greedy_labelled, _greedy_settings),
                 "beam_labelled": Stage(assemble_beam_labelled, _beam_settings)},
}


def register(section: str, key: str, fn: Callable, settings: Callable[[Mapping], Any] = dict) -> None:
    """Add a stage implementation under ``STAGES[section][key]``; ``settings`` turns the validated parameter
    mapping into what ``fn`` receives (default: a plain dict)."""
    if section not in STAGES:
        raise ConfigError(f"unknown stage section {section!r}; expected one of {', '.join(SECTIONS)}")
    STAGES[section][key] = Stage(fn, settings)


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
    """Stages to run in order: tuples (section, key, function, settings); ``output`` is the config's output
    section."""

    steps: tuple
    output: OutputConfig

    def run(self, scan: ScanInput, *, seed: int = 0, progress: Callable | None = None, start: int = 0,
            stop: int | None = None, label: str = "") -> ChainResult:
        """Run every stage, timing each; ``progress(section, key, index, total, seconds)`` is called with
        ``seconds=None`` before a stage and with its duration after it.

        ``start``: run from that stage on, ``scan`` being what the stage before it returned (a re-run of the later
        stages with another seed); ``stop``: stop before that stage (what the stage before it returned is the
        output); ``label`` is appended to the key shown to ``progress``."""
        data: Any = scan
        timings: dict = {}
        t0 = time.perf_counter()
        for i, (section, key, fn, settings) in enumerate(self.steps):
            if i < start:
                continue
            if stop is not None and i >= stop:
                break
            key = f"{key}{label}"
            if progress is not None:
                progress(section, key, i, len(self.steps), None)
            ts = time.perf_counter()
            data = fn(data, settings, seed=seed, output=self.output)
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
        stage = STAGES[section].get(sc.stage)
        if stage is None:
            raise ConfigError(f"pipeline {pipeline_config.name!r}: {section} stage {sc.stage!r} is not "
                              f"registered in csgfit (known: {', '.join(STAGES[section])})")
        steps.append((section, sc.stage, stage.run, stage.settings(_frozen(sc.params.to_dict()))))
    return Chain(tuple(steps), output_config(pipeline_config))


def output_config(pipeline_config) -> OutputConfig:
    """The :class:`OutputConfig` of a validated ``pipelines.PipelineConfig``'s output section."""
    out = _frozen(pipeline_config.output.to_dict())
    known = {f.name for f in fields(OutputConfig)}
    return OutputConfig(**{k: v for k, v in out.items() if k in known})


# ------------------------------------------------------------------------------------------------
# helpers
# ------------------------------------------------------------------------------------------------
def _frozen(params: Mapping) -> dict:
    """Validated parameters with lists as tuples (settings objects are frozen and hashable)."""
    return {k: tuple(v) if isinstance(v, list) else v for k, v in params.items()}


def _fit(data: Segmented, settings, seed: int) -> Fitted:
    from .fit import fit_clusters

    seg = data.segmentation
    fits = fit_clusters(seg.points, seg.normals, seg.segments, noise_sigma=data.pre.noise_sigma, config=settings,
                        seed=seed)
    return Fitted(data.pre, seg, fits)


def _assemble(data: Fitted, settings, output: OutputConfig, seed: int) -> Assembled:
    from dataclasses import replace

    from .assemble import build_tree
    from .budget import current as current_budget

    cfg = replace(settings, mesh_resolution=tuple(int(v) for v in output.mesh_resolution))
    free = [(f.result.primitive, f.result.stats, f.indices) for f in data.fits]
    seg = data.segmentation
    res = build_tree(seg.points, seg.normals, seg.segments, free=free, noise_sigma=data.pre.noise_sigma,
                     spacing=data.pre.spacing, config=cfg, seed=seed)
    if cfg.snap and not current_budget().expired("design-intent snapping"):
        # design intent (csgfit.assemble.snap): a step of the assembly, so the guard judges the snapped tree
        from .assemble.snap import SnapConfig, snap_build

        res = snap_build(res, seg.points, noise_sigma=data.pre.noise_sigma, spacing=data.pre.spacing,
                         config=SnapConfig(cfg.snap_angle_deg, cfg.snap_grid, cfg.snap_cost_frac),
                         mesh_resolution=cfg.mesh_resolution, cd_samples=cfg.cd_samples, seed=seed)
    return Assembled(data.pre, seg, data.fits, res)
