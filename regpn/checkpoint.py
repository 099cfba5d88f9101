"""Checkpoint files: plain data in one safetensors file, written atomically, read without running code.

Every file regpn writes for a model (a training run's ``last`` / ``best`` checkpoints, shipped weights) is
a ``.safetensors`` file: the tensors as safetensors stores them, and the rest of the checkpoint (model name,
constructor config, preset, optimiser settings, history, metadata: numbers, strings, bools, None and lists /
tuples / dicts of those) as JSON in the file's header. Reading parses JSON and copies arrays: no pickle, no
code, and no torch (:func:`read_checkpoint` returns numpy arrays; :func:`load_checkpoint` hands torch tensors
to training and the torch predictor). :func:`save_checkpoint` refuses anything that is not plain data.

Whatever goes wrong while reading (a pickle or zip file, a corrupt or truncated file, a file that is not a
regpn checkpoint) is one :class:`CheckpointError` with a one-line message naming the file and the reason.
A missing file stays a ``FileNotFoundError``.
"""
from __future__ import annotations

import json
import os
import sys
from pathlib import Path
from typing import Iterable

import numpy as np

from .errors import CheckpointError, first_line
from .fileio import atomic_write

__all__ = ["CheckpointError", "save_checkpoint", "read_checkpoint", "load_checkpoint", "checkpoint_meta",
           "shipped_weights", "MODEL_KEYS", "SUFFIX", "WEIGHTS_DIR"]

#: What every model checkpoint (training or shipped) holds.
MODEL_KEYS = ("model", "config", "state_dict")
#: The file suffix of every checkpoint.
SUFFIX = ".safetensors"
#: The weights shipped in the package (``<name>.safetensors`` + ``<name>.json``).
WEIGHTS_DIR = Path(__file__).resolve().parent / "weights"
#: The header entry naming this layout, and the one holding the checkpoint's structure.
_FORMAT, _TREE = "regpn-checkpoint/1", "regpn.tree"


def shipped_weights(name: str) -> Path:
    """``regpn/weights/<name>.safetensors``. Raises FileNotFoundError when the package has no such weights."""
    path = WEIGHTS_DIR / f"{name}{SUFFIX}"
    if not path.is_file():
        raise FileNotFoundError(f"shipped weights missing: {path}")
    return path


# -- writing ------------------------------------------------------------------------------------------------
def save_checkpoint(obj: dict, path: str | os.PathLike) -> None:
    """``obj`` (a dict of plain data; tensors may be torch tensors or numpy arrays) to ``path`` atomically.

    Raises TypeError (a programming error, before anything is written) naming the first value that is
    not a tensor, number, string, bool, None, list, tuple or dict with str / int keys.
    """
    from safetensors.numpy import save

    if not isinstance(obj, dict):
        raise TypeError(f"a checkpoint is a dict, not a {type(obj).__name__}")
    arrays: dict[str, np.ndarray] = {}
    tree = _encode(obj, arrays, "checkpoint")
    data = save(arrays, metadata={"format": _FORMAT, _TREE: json.dumps(tree, allow_nan=True)})
    with atomic_write(path) as handle:
        handle.write(data)


def _encode(obj, arrays: dict, where: str):
    """``obj`` as JSON-able data, each tensor replaced by ``{"__tensor__": key}`` and stored in ``arrays``."""
    if obj is None or type(obj) in (bool, int, float, str):
        return obj  # exact scalar types: numpy's float64 subclasses float but is not plain data
    array = _as_array(obj)
    if array is not None:
        key = where if where not in arrays else f"{where}#{len(arrays)}"
        arrays[key] = array
        return {"__tensor__": key}
    if isinstance(obj, tuple):
        return {"__tuple__": [_encode(v, arrays, f"{where}/{i}") for i, v in enumerate(obj)]}
    if isinstance(obj, list):
        return [_encode(v, arrays, f"{where}/{i}") for i, v in enumerate(obj)]
    if isinstance(obj, dict):
        for k in obj:
            if type(k) not in (str, int):
                raise TypeError(f"{where}: key {k!r} is a {type(k).__name__}; checkpoint keys are str or int")
        items = {k: _encode(v, arrays, f"{where}/{k}") for k, v in obj.items()}
        if all(type(k) is str and not k.startswith("__") for k in obj):
            return items
        return {"__dict__": [[k, v] for k, v in items.items()]}  # int keys (optimiser state), marker-like keys
    raise TypeError(f"{where} is a {type(obj).__module__}.{type(obj).__name__}; a checkpoint holds only "
                    "tensors, numbers, strings, bools, None, lists, tuples and dicts")


def _as_array(obj) -> np.ndarray | None:
    """A numpy array or a torch tensor as a contiguous numpy array (its own bytes), else None."""
    torch = sys.modules.get("torch")  # a torch tensor can only exist when torch is imported
    if torch is not None and isinstance(obj, torch.Tensor):
        obj = obj.detach().cpu().numpy()
    if not isinstance(obj, np.ndarray):
        return None
    return obj if obj.flags.c_contiguous else obj.copy(order="C")  # (np.ascontiguousarray makes 0-d arrays 1-d)


# -- reading ------------------------------------------------------------------------------------------------
def read_checkpoint(path: str | os.PathLike, *, require: Iterable[str] = MODEL_KEYS) -> dict:
    """A checkpoint written by :func:`save_checkpoint`, tensors as numpy arrays; torch is not imported.

    ``require``: top-level keys it must have (default: a model's ``model``, ``config``, ``state_dict``).
    Raises FileNotFoundError when ``path`` is not a file, else CheckpointError for any unusable file.
    """
    from safetensors import SafetensorError, safe_open

    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"checkpoint not found: {path}")
    try:
        with safe_open(str(path), framework="np") as f:
            header = f.metadata() or {}
            arrays = {k: f.get_tensor(k) for k in f.keys()}
    except (SafetensorError, OSError, ValueError) as exc:
        raise CheckpointError(path, f"not a regpn checkpoint (not a readable safetensors file: "
                                    f"{first_line(exc)})") from None
    if header.get("format") != _FORMAT or _TREE not in header:
        raise CheckpointError(path, "not a regpn checkpoint (a safetensors file without regpn's header)")
    try:
        ck = _decode(json.loads(header[_TREE]), arrays)
    except (ValueError, KeyError, TypeError) as exc:
        raise CheckpointError(path, f"not a regpn checkpoint (damaged header: {type(exc).__name__}: "
                                    f"{first_line(exc)})") from None
    if not isinstance(ck, dict):
        raise CheckpointError(path, f"not a regpn checkpoint (holds a {type(ck).__name__}, not a dict)")
    missing = [k for k in require if k not in ck]
    if missing:
        raise CheckpointError(path, f"not a regpn checkpoint (no {', '.join(missing)})")
    if "state_dict" in ck and not (isinstance(ck["state_dict"], dict)
                                   and all(isinstance(v, np.ndarray) for v in ck["state_dict"].values())):
        raise CheckpointError(path, "not a regpn checkpoint (state_dict is not a dict of tensors)")
    return ck


def _decode(obj, arrays: dict):
    if isinstance(obj, list):
        return [_decode(v, arrays) for v in obj]
    if not isinstance(obj, dict):
        return obj
    if set(obj) == {"__tensor__"}:
        return arrays[obj["__tensor__"]]
    if set(obj) == {"__tuple__"}:
        return tuple(_decode(v, arrays) for v in obj["__tuple__"])
    if set(obj) == {"__dict__"}:
        return {k: _decode(v, arrays) for k, v in obj["__dict__"]}
    return {k: _decode(v, arrays) for k, v in obj.items()}


def load_checkpoint(path: str | os.PathLike, *, require: Iterable[str] = MODEL_KEYS) -> dict:
    """:func:`read_checkpoint` with every array as a torch tensor (training, the torch predictor)."""
    import torch

    def tensors(obj):
        if isinstance(obj, np.ndarray):
            return torch.from_numpy(obj)
        if isinstance(obj, dict):
            return {k: tensors(v) for k, v in obj.items()}
        if isinstance(obj, (list, tuple)):
            return type(obj)(tensors(v) for v in obj)
        return obj

    return tensors(read_checkpoint(path, require=require))


def checkpoint_meta(ck: dict, path: str | os.PathLike) -> dict:
    """The metadata of a read checkpoint: the one embedded in exported weights, else the .json beside the file,
    else {}. Raises CheckpointError when that .json cannot be read."""
    meta = ck.get("meta")
    meta_path = Path(path).with_suffix(".json")
    if meta is None and meta_path.is_file():
        try:
            meta = json.loads(meta_path.read_text())
        except (OSError, ValueError) as exc:
            raise CheckpointError(Path(path), f"unreadable metadata {meta_path.name} ({exc})") from None
    return meta or {}
