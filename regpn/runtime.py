"""The regressor a fit runs: :func:`load` picks the numpy model when it covers the weights, else torch.

csgfit calls :func:`load` with a shipped name or a checkpoint path; for the shipped ``regpn_plus`` weights
that is :class:`regpn.numpy_model.NumpyRegressor` and torch is never imported.
"""
from __future__ import annotations

from pathlib import Path

from .checkpoint import SUFFIX, read_checkpoint, shipped_weights
from .errors import CheckpointError
from .numpy_model import SUPPORTED_MODELS, NumpyRegressor

__all__ = ["load", "weights_path"]


def weights_path(weights: str | Path) -> Path:
    """A shipped name (``regpn/weights/<name>.safetensors``) or a checkpoint path, as the file's path.

    Raises FileNotFoundError when a shipped name has no weights in the package.
    """
    path = Path(str(weights)).expanduser()
    if path.suffix != SUFFIX and path.parent == Path("."):
        return shipped_weights(str(weights))
    return path


def load(weights: str | Path = "default"):
    """A :class:`NumpyRegressor` when the numpy model runs the weights' model, else the torch
    :class:`regpn.predict.Regressor`.

    Raises FileNotFoundError (no such weights) or CheckpointError (unusable file).
    """
    path = weights_path(weights)
    ck = read_checkpoint(path)
    if ck["model"] in SUPPORTED_MODELS:
        try:
            return NumpyRegressor.from_checkpoint(path, ck)
        except CheckpointError:
            pass  # a config the numpy model does not cover: the torch model builds it or says why
    from .predict import Regressor

    return Regressor.from_checkpoint(path)
