"""Crafted files for the safe-loading tests (tests/regpn/test_checkpoint.py, tests/csgfit/test_safe_weights.py)."""
from __future__ import annotations

import pickle
from pathlib import Path

import torch


class CreatesFile:
    """Unpickling this object calls open(target, "w"): a stand-in for any code a crafted pickle could run."""

    def __init__(self, target):
        self.target = str(target)

    def __reduce__(self):
        return (open, (self.target, "w"))


def write_crafted_checkpoint(path: Path, target: Path, *, raw_pickle: bool = False) -> Path:
    """A pickle that looks like a regpn checkpoint and creates ``target`` when unpickled with weights_only=False
    (torch's zip format, or with ``raw_pickle`` a bare pickle), under whatever name ``path`` gives it."""
    obj = {"model": "regpn_plus", "config": {}, "state_dict": {}, "extra": CreatesFile(target)}
    if raw_pickle:
        Path(path).write_bytes(pickle.dumps(obj, protocol=2))
    else:
        torch.save(obj, path)
    return Path(path)
