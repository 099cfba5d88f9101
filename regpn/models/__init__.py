"""Supershape regressors, registered by name.

>>> model = build_model("regpn_plus", preset="paper")
>>> ckpt = {"model": model.name, "config": model.config, "state": model.state_dict()}
>>> clone = build_model(ckpt["model"], **ckpt["config"]); clone.load_state_dict(ckpt["state"])

Models: ``pointnet_mo`` (PointNet, one multi-output head), ``pointnet_mt`` (PointNet, one head
per parameter), ``regpn`` (Reg-PointNet++ as in the paper), ``regpn_plus`` (our default:
PointNet++ with classified symmetries, log-space exponents, meridian features, geometric loss).
"""
from __future__ import annotations

from .base import NormalizedRegressor, SupershapeRegressor, SymmetryCandidates
from .registry import MODELS, build_model, list_models, model_from_checkpoint, register

__all__ = ["MODELS", "register", "build_model", "list_models", "model_from_checkpoint", "SupershapeRegressor",
           "NormalizedRegressor", "SymmetryCandidates"]

# Each model module registers itself (regpn.models.registry.register) when imported.
from . import pointnet_mo, pointnet_mt, regpn, regpn_plus  # noqa: E402,F401
