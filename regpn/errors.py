"""The exceptions regpn raises for its callers to catch (the ``regpn`` and ``csgfit`` command lines turn
them into one-line messages). Importing this module is cheap: no torch."""
from __future__ import annotations

import os
from pathlib import Path

__all__ = ["CheckpointError", "TrainingInterrupted", "first_line"]


def first_line(exc: BaseException, default: str | None = None) -> str:
    """The first non-blank line of an exception's message (at most 200 characters), for one-line errors;
    ``default`` (else the exception's type name) when it has none."""
    lines = [ln.strip() for ln in str(exc).splitlines() if ln.strip()]
    return lines[0][:200] if lines else (default or type(exc).__name__)


class CheckpointError(ValueError):
    """A checkpoint that cannot be used (unsafe pickle, corrupt or foreign file, weights that do not fit).

    ``str()`` is one line, ``checkpoint PATH: REASON`` (the reason's whitespace collapsed, at most 300
    characters); ``path`` and ``reason`` are kept as attributes.
    """

    def __init__(self, path: str | os.PathLike, reason: str):
        reason = " ".join(str(reason).split())
        self.path, self.reason = Path(path), reason if len(reason) <= 300 else reason[:297] + "..."
        super().__init__(f"checkpoint {self.path}: {self.reason}")


class TrainingInterrupted(RuntimeError):
    """Training stopped by SIGINT after finishing its current step; ``checkpoint`` resumes it exactly
    (``--resume``: same weights, optimizer, epoch order and random draws as an uninterrupted run).
    ``how``: what continues it, the end of the message."""

    def __init__(self, checkpoint: Path, epoch: int, step: int, how: str = "continue with --resume"):
        super().__init__(f"training interrupted in epoch {epoch} after step {step}; "
                         f"state saved to {checkpoint}, {how}")
        self.checkpoint, self.epoch, self.step = checkpoint, epoch, step
