"""Atomic file output with csgfit's errors: a reader never sees a half-written file, a failed write leaves no
trace.

Every csgfit output goes through here. The writing itself is :mod:`regpn.fileio` (temporary file in the
destination's folder, fsync, :func:`os.replace`; on any failure, ``KeyboardInterrupt`` included, the temporary
file is removed and an existing destination is left as it was); this module checks the destination first
and turns the standard errors into :class:`~csgfit.exceptions.OutputError` with the path in the message.
"""
from __future__ import annotations

import contextlib
import os
from pathlib import Path
from typing import IO, Callable, Iterator

from regpn import fileio

from .exceptions import OutputError, ParameterError

__all__ = ["atomic_write", "atomic_write_text", "atomic_save", "check_output_path"]

PathLike = str | os.PathLike


@contextlib.contextmanager
def atomic_write(path: PathLike, mode: str = "wb", *, encoding: str | None = None) -> Iterator[IO]:
    """Open a temporary file that replaces ``path`` when the ``with`` block succeeds.

    Parameters
    ----------
    path : str or PathLike
        Destination file. Its folder must exist and be writable; it must not be a directory.
    mode : str
        A write mode, ``"wb"`` (default) or ``"w"`` for text (``"wt"``, ``"w+b"`` ... also work).
    encoding : str, optional
        Text encoding for text modes; ``"utf-8"`` when not given.

    Yields
    ------
    file object
        Write to it; do not close it yourself.

    Raises
    ------
    OutputError
        If the destination is not writable, or flushing / renaming fails.
    ParameterError
        If ``mode`` is not a write mode (append and read modes cannot be atomic).
    """
    if not mode.startswith("w") or "a" in mode or "x" in mode:
        raise ParameterError(f"atomic_write mode must be a write mode such as 'wb' or 'w', got {mode!r}")
    dest = check_output_path(path)
    with _output_errors(dest), fileio.atomic_write(dest, mode, encoding=encoding) as handle:
        yield handle


def atomic_write_text(path: PathLike, text: str, *, encoding: str = "utf-8") -> Path:
    """Write ``text`` to ``path`` atomically and return the destination path."""
    with atomic_write(path, "w", encoding=encoding) as handle:
        handle.write(text)
    return Path(path)


def atomic_save(path: PathLike, writer_fn: Callable[[str], object]) -> Path:
    """Atomically save with a library that insists on writing to a file name itself.

    ``writer_fn(tmp_path)`` must write the whole file at ``tmp_path``, a temporary name in the
    destination folder that keeps the destination's suffix, so that libraries choosing the
    format by extension (trimesh, open3d) write the right one. A return value of ``False``
    (open3d's way to report failure) counts as a failure.

    Returns
    -------
    Path
        The destination path.

    Raises
    ------
    OutputError
        If the destination is not writable, ``writer_fn`` returns ``False`` or writes nothing
        at ``tmp_path``, or an ``OSError`` occurs. Other exceptions of ``writer_fn`` propagate unchanged.
    """
    dest = check_output_path(path)
    with _output_errors(dest), fileio.atomic_path(dest) as tmp:
        result = writer_fn(str(tmp))
        if result is False:
            raise OutputError(f"writing {str(dest)!r} failed: the writer reported failure")
        if not tmp.is_file() or tmp.stat().st_size == 0:
            raise OutputError(f"writing {str(dest)!r} failed: the writer wrote nothing at {str(tmp)!r}")
    return Path(path)


def check_output_path(path: PathLike) -> Path:
    """Return the resolved destination for ``path`` or raise :class:`OutputError`.

    A symbolic link is followed, so writing through it updates the file it points to.
    """
    try:
        dest = Path(os.path.realpath(os.fspath(path)))
    except TypeError:
        raise OutputError(f"output path must be a str or PathLike, got {type(path).__name__}") from None
    shown = repr(os.fspath(path))
    if dest.is_dir():
        raise OutputError(f"output path {shown} is a directory; expected a file name")
    parent = dest.parent
    if not parent.exists():
        raise OutputError(f"output folder {str(parent)!r} for {shown} does not exist; create it first")
    if not parent.is_dir():
        raise OutputError(f"output folder {str(parent)!r} for {shown} is not a directory")
    if not os.access(parent, os.W_OK | os.X_OK):
        raise OutputError(f"output folder {str(parent)!r} for {shown} is not writable")
    return dest


# ---------------------------------------------------------------------------------------------
# helpers


@contextlib.contextmanager
def _output_errors(dest: Path) -> Iterator[None]:
    """Report an ``OSError`` of the write (temporary file, flush, fsync, rename) as :class:`OutputError`."""
    try:
        yield
    except OutputError:
        raise
    except OSError as exc:
        raise OutputError(f"writing {str(dest)!r} failed: {exc.strerror or exc}") from None
