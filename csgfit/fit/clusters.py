"""Fit one posed supershape to each free cluster of a segmentation (the fit stage's loop).

Which clusters: the part's outward surfaces together as one free-form *body* (:mod:`csgfit.fit.body`) when
the segmentation cut it into ``body_min_segments`` or more segments and its outline is not only planes facing three
perpendicular directions (a box or a union of boxes: :func:`csgfit.fit.body.orthogonal_planes_only`), and "free" segments holding at least ``min_free_frac`` of the points (and 30), the
``max_free`` largest; plane / cylinder / sphere / cone / torus segments need no fit (the assembly builds them
exactly).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from pipelines.schema import defaults

from .body import body_indices, fit_body, flat_capped, is_template_like, orthogonal_planes_only, without_bosses
from .supershape_fit import FitResult, FitSettings, fit_primitive, load_regressor

__all__ = ["FitConfig", "ClusterFit", "fit_clusters", "clusters_to_fit"]

_D = defaults("fit", "regpn_refine")


@dataclass(frozen=True)
class FitConfig:
    """Settings of the fit stage: the pipeline's ``fit`` keys (defaults: the schema's, stage ``regpn_refine``;
    ``weights=None`` runs without the regressor, as stage ``templates_only`` does) and the loop's constants.

    multi_start: refinement starts ("regressor", "box", "cylinder", "sphere", "rounded_box"; duplicates
    ignored); refine_steps: least-squares evaluations per start (0: the start as it is); exponent_max: upper
    bound of every exponent; n_points: points fed to the regressor; min_free_frac / max_free: which clusters are
    fitted; fit_points: points per start in the refinement (the statistics use all of a cluster's points).
    """

    weights: str | None = _D["weights"]
    n_points: int = _D["n_points"]
    multi_start: tuple[str, ...] = _D["multi_start"]
    refine_steps: int = _D["refine_steps"]
    exponent_max: float = _D["exponent_max"]
    body_weights: str | None = _D["body_weights"]
    body_starts: tuple[str, ...] = _D["body_starts"]
    # loop constants (not pipeline settings)
    min_free_frac: float = 0.02  # smaller clusters are fillets and edge slivers
    max_free: int = 6
    body_min_segments: int = 3  # fewer: the per-face candidates already describe the part compactly
    fit_points: int = 256


@dataclass(frozen=True, eq=False)
class ClusterFit:
    """A primitive fitted to one free segment (or the part's body: segment -1): segment index, FitResult,
    point indices."""

    segment: int
    result: FitResult
    indices: np.ndarray
    info: dict | None = None  # the body's: what decided it (csgfit.fit.body.fit_body)


def clusters_to_fit(segments, n_points: int, config: FitConfig) -> list[int]:
    """Indices (ascending) of the segments the fit stage fits, see the module docstring."""
    n_min = max(30, int(config.min_free_frac * n_points))
    order = [i for i, s in enumerate(segments) if s.kind == "free" and len(s.indices) >= n_min]
    return sorted(sorted(order, key=lambda i: (-len(segments[i].indices), i))[:config.max_free])


def fit_clusters(points, normals, segments, *, noise_sigma: float, config: FitConfig, seed: int = 0
                 ) -> tuple[ClusterFit, ...]:
    """One :func:`csgfit.fit.fit_primitive` per selected segment.

    The regressor start runs only when ``"regressor"`` is among the starts and ``weights`` names one (the
    shipped "default" may be absent: then the rounded-box template stands in).

    Shapes: points (N, 3), normals (N, 3) -> tuple of ClusterFit
    """
    use_regressor = config.weights is not None and "regressor" in config.multi_start
    regressor = load_regressor(str(config.weights)) if use_regressor else None
    settings = FitSettings.of_stage(config)
    P, Nn = np.asarray(points), np.asarray(normals)
    fits = []
    for i in clusters_to_fit(segments, len(P), config):
        idx = np.asarray(segments[i].indices)
        res = fit_primitive(P[idx], Nn[idx], settings, regressor=regressor, seed=seed, noise=noise_sigma)
        fits.append(ClusterFit(i, res, idx))
    if len(segments) >= config.body_min_segments:
        body_regressor = load_regressor(str(config.body_weights)) if use_regressor and config.body_weights \
            else None
        idx = body_indices(segments)
        # the outline, and (when it has bosses) the outline without them: the assembly keeps what pays
        for points_of, sub in (("outline", idx), ("outline without bosses", without_bosses(P, segments, idx))):
            if sub is None or len(sub) == 0 or orthogonal_planes_only(segments, sub):
                continue
            res, info = fit_body(P[sub], Nn[sub], body_regressor=body_regressor,
                                 starts=config.body_starts, seed=seed, noise=noise_sigma,
                                 max_points=config.fit_points, max_nfev=config.refine_steps,
                                 exponent_max=config.exponent_max, regressor_points=config.n_points)
            if res is not None and not is_template_like(res.primitive):
                fits.append(ClusterFit(-1, res, sub, {"points": points_of, **info}))
                flat = flat_capped(res, P[sub], Nn[sub], noise_sigma)
                if flat is not None and not is_template_like(flat.primitive):
                    fits.append(ClusterFit(-1, flat, sub, {"points": points_of, **info, "start": flat.source}))
    return tuple(fits)
