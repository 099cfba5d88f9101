"""Fitting stage: one posed supershape per free cluster.

Each cluster is normalised into its own frame (:mod:`csgfit.fit.normalize`), gets starts from the regressor
(Reg-PointNet++, :mod:`regpn`) and from templates (box, cylinder, sphere, rounded box), and every start is refined
by least squares on the radial residual (:mod:`csgfit.fit.supershape_fit`); the best refined start wins.
"""
from __future__ import annotations

from .clusters import ClusterFit, FitConfig, clusters_to_fit, fit_clusters
from .normalize import Normalized, denormalize, normalize_cluster, pca_frame, resample
from .supershape_fit import (BOX_SHAPE, CYLINDER_SHAPE, REGRESSOR_ERRORS, SPHERE_SHAPE, FitResult, FitSettings, Start,
                             fit_primitive, fit_starts, load_regressor, radial_residual, refine, to_primitive)

__all__ = ["ClusterFit", "FitConfig", "clusters_to_fit", "fit_clusters", "BOX_SHAPE", "CYLINDER_SHAPE", "SPHERE_SHAPE",
           "FitResult", "FitSettings", "Start", "fit_primitive", "fit_starts", "load_regressor", "radial_residual",
           "refine", "to_primitive", "Normalized", "denormalize", "normalize_cluster", "pca_frame", "resample",
           "REGRESSOR_ERRORS"]
