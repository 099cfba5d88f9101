"""Checkpoint files (.pt): plain data written atomically, read back with torch's weights-only unpickler.

A checkpoint holds only tensors, numbers, strings, bools, None and lists / tuples / dicts of those
(:func:`save_checkpoint` refuses anything else), so :func:`load_checkpoint` can read every regpn file
with ``torch.load(weights_only=True)``: a crafted file cannot run code while it is read. Whatever goes
wrong while reading (an unsafe pickle, a corrupt or truncated file, a file that is not a regpn
checkpoint, weights that do not fit their model) is one :class:`CheckpointError` with a one-line
message naming the file and the reason. A missing file stays a ``FileNotFoundError``.
"""
from __future__ import annotations

import os
import re
from pathlib import Path
from typing import Iterable

from .errors import CheckpointError
from .fileio import atomic_write

__all__ = ["CheckpointError", "save_checkpoint", "load_checkpoint", "model_from_checkpoint", "MODEL_KEYS"]

#: What every model checkpoint (training or shipped) holds.
MODEL_KEYS = ("model", "config", "state_dict")


def save_checkpoint(obj: dict, path: str | os.PathLike) -> None:
    """``torch.save(obj)`` to ``path`` atomically, after checking that ``obj`` is plain data.

    Raises TypeError (a programming error, before anything is written) naming the first value that is
    not a tensor, number, string, bool, None, list, tuple or dict with str / int keys.
    """
    import torch

    _check_plain(obj, "checkpoint")
    with atomic_write(path) as handle:
        torch.save(obj, handle)


def load_checkpoint(path: str | os.PathLike, *, require: Iterable[str] = MODEL_KEYS) -> dict:
    """Read a checkpoint written by :func:`save_checkpoint` (weights-only: no code runs while reading).

    ``require``: top-level keys it must have (default: a model's ``model``, ``config``, ``state_dict``).
    Raises FileNotFoundError when ``path`` is not a file, else CheckpointError for any unusable file.
    """
    import torch

    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"checkpoint not found: {path}")
    try:
        ck = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # noqa: BLE001 - every reader failure is the one clean error
        raise CheckpointError(path, _load_failure(exc)) from None
    if not isinstance(ck, dict):
        raise CheckpointError(path, f"not a regpn checkpoint (holds a {type(ck).__name__}, not a dict)")
    missing = [k for k in require if k not in ck]
    if missing:
        raise CheckpointError(path, f"not a regpn checkpoint (no {', '.join(missing)})")
    if "state_dict" in ck and not (isinstance(ck["state_dict"], dict)
                                   and all(isinstance(v, torch.Tensor) for v in ck["state_dict"].values())):
        raise CheckpointError(path, "not a regpn checkpoint (state_dict is not a dict of tensors)")
    return ck


def model_from_checkpoint(ck: dict, path: str | os.PathLike):
    """The model a loaded checkpoint describes (registry name + constructor config), its weights loaded.

    Float16 (shipped) weights load into the float32 model. Raises CheckpointError when the name, the
    config or the weights do not fit.
    """
    from .models import build_model

    try:
        model = build_model(ck["model"], **ck["config"])
        model.load_state_dict(ck["state_dict"])
    except Exception as exc:  # noqa: BLE001 - unknown name, bad config, mismatched weights
        raise CheckpointError(path, f"{ck.get('model')!r} model cannot be built from it "
                                    f"({type(exc).__name__}: {_first_line(exc)})") from None
    return model


def _load_failure(exc: Exception) -> str:
    text = str(exc)
    unsafe = re.search(r"Unsupported global: GLOBAL ([\w.]+)", text)
    if unsafe:
        return (f"refused: reading it would import {unsafe.group(1)} (checkpoints hold plain data only: "
                "tensors, numbers, strings, lists, dicts)")
    weights_only = re.search(r"WeightsUnpickler error:\s*(.+?)(?:\n\s*\n|\.?\s*Check the documentation|$)", text,
                             re.S)
    if weights_only:
        return f"not a readable torch checkpoint (weights-only reader: {' '.join(weights_only.group(1).split())})"
    if isinstance(exc, EOFError):
        return "empty or truncated file"
    return f"not a readable torch checkpoint ({type(exc).__name__}: {_first_line(exc)})"


def _first_line(exc: BaseException) -> str:
    lines = [ln.strip() for ln in str(exc).splitlines() if ln.strip()]
    return lines[0][:200] if lines else "no message"


def _check_plain(obj, where: str) -> None:
    import torch

    if obj is None or type(obj) in (bool, int, float, str) or isinstance(obj, torch.Tensor):
        return  # exact scalar types: numpy's float64 subclasses float but pickles as a numpy object
    if isinstance(obj, (list, tuple)):
        for i, v in enumerate(obj):
            _check_plain(v, f"{where}[{i}]")
        return
    if isinstance(obj, dict):
        for k, v in obj.items():
            if not isinstance(k, (str, int)):
                raise TypeError(f"{where}: key {k!r} is a {type(k).__name__}; checkpoint keys are str or int")
            _check_plain(v, f"{where}[{k!r}]")
        return
    raise TypeError(f"{where} is a {type(obj).__module__}.{type(obj).__name__}; a checkpoint holds only "
                    "tensors, numbers, strings, bools, None, lists, tuples and dicts")
