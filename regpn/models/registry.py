"""The model registry: name -> class, and building a model from its name, its config or a checkpoint."""
from __future__ import annotations

import os
from typing import Callable

from ..errors import CheckpointError, first_line
from .base import SupershapeRegressor

__all__ = ["MODELS", "register", "build_model", "list_models", "model_from_checkpoint"]

#: name -> model class
MODELS: dict[str, type[SupershapeRegressor]] = {}


def register(name: str) -> Callable[[type[SupershapeRegressor]], type[SupershapeRegressor]]:
    """Class decorator adding a :class:`SupershapeRegressor` subclass to :data:`MODELS` as ``name``."""

    def deco(cls: type[SupershapeRegressor]) -> type[SupershapeRegressor]:
        if name in MODELS and MODELS[name] is not cls:
            raise ValueError(f"model name {name!r} already registered by {MODELS[name].__name__}")
        if not issubclass(cls, SupershapeRegressor):
            raise TypeError(f"{cls.__name__} must subclass SupershapeRegressor")
        cls.name = name
        MODELS[name] = cls
        return cls

    return deco


def build_model(name: str, preset: str = "paper", **kwargs) -> SupershapeRegressor:
    """Instantiate a registered model; ``build_model(m.name, **m.config)`` rebuilds ``m``."""
    if name not in MODELS:
        raise KeyError(f"unknown model {name!r}; registered: {', '.join(list_models())}")
    return MODELS[name](preset=preset, **kwargs)


def list_models() -> list[str]:
    """Registered model names, sorted."""
    return sorted(MODELS)


def model_from_checkpoint(ck: dict, path: str | os.PathLike) -> SupershapeRegressor:
    """The model a loaded checkpoint (:func:`regpn.checkpoint.load_checkpoint`) describes, its weights loaded.

    Float16 (shipped) weights load into the float32 model. Raises CheckpointError when the name, the
    config or the weights do not fit.
    """
    try:
        model = build_model(ck["model"], **ck["config"])
        model.load_state_dict(ck["state_dict"])
    except (KeyError, TypeError, ValueError, RuntimeError) as exc:  # unknown name, bad config, mismatched weights
        raise CheckpointError(path, f"{ck.get('model')!r} model cannot be built from it "
                                    f"({type(exc).__name__}: {first_line(exc, 'no message')})") from None
    return model
