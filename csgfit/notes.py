"""Notes of a fit: what it went on without (the regressor, a growth of the tree) and why.

A stage that continues without something calls :func:`fit_warning`: the cause is warned as a
:class:`~csgfit.exceptions.FitWarning` and, inside :func:`collecting_notes`, kept so that
:func:`csgfit.fit_primitives` writes it to the fit's ``metrics["notes"]`` (present only when a fit has any).
"""
from __future__ import annotations

import warnings
from contextlib import contextmanager
from contextvars import ContextVar
from typing import Iterator

from .exceptions import FitWarning

__all__ = ["fit_warning", "collecting_notes", "error_cause"]


# A context variable holds the notes, so concurrent fits in other threads or tasks keep their own.
_NOTES: ContextVar[list[str] | None] = ContextVar("csgfit_fit_notes", default=None)


def fit_warning(message: str, *, stacklevel: int = 2) -> None:
    """Warn ``message`` (one line) as a :class:`~csgfit.exceptions.FitWarning` and keep it as a note of the fit
    being collected (:func:`collecting_notes`), once however often it is warned."""
    message = " ".join(str(message).split())
    warnings.warn(message, FitWarning, stacklevel=stacklevel + 1)
    notes = _NOTES.get()
    if notes is not None and message not in notes:
        notes.append(message)


@contextmanager
def collecting_notes() -> Iterator[list[str]]:
    """Collect the :func:`fit_warning` messages of the enclosed code into the yielded list (in order, unique)."""
    notes: list[str] = []
    token = _NOTES.set(notes)
    try:
        yield notes
    finally:
        _NOTES.reset(token)


def error_cause(exc: BaseException) -> str:
    """``Type: message`` of an exception for a note: one line, at most 200 characters."""
    text = " ".join(f"{type(exc).__name__}: {exc}".split())
    return text if len(text) <= 200 else text[:197] + "..."
