"""Atomic file output: every file regpn writes (checkpoints, JSON, PLY, npz, PNG) goes through here.

The data goes to a hidden temporary file in the destination's folder (same file system, so the final
rename is atomic), is flushed and fsynced, then moved over the destination with :func:`os.replace`. A
reader never sees a half-written file; if the writer fails (any exception, ``KeyboardInterrupt``
included) the temporary file is removed and an existing destination is left exactly as it was.

Errors are the standard ones (``OSError`` with the path, ``ValueError`` for a non-write mode), so a
caller with its own exception types (csgfit's ``OutputError``) can translate them at its boundary.
"""
from __future__ import annotations

import contextlib
import json
import os
import tempfile
from pathlib import Path
from typing import IO, Iterator

__all__ = ["atomic_write", "atomic_path", "write_text", "write_json"]


@contextlib.contextmanager
def atomic_write(path: str | os.PathLike, mode: str = "wb", *, encoding: str | None = None) -> Iterator[IO]:
    """Open a temporary file that replaces ``path`` when the ``with`` block ends without an exception.

    Parameters
    ----------
    path : destination file; its folder must exist. A symbolic link is followed (the file it points to
        is replaced).
    mode : ``"wb"`` (default) or ``"w"`` (text); any mode starting with ``w`` without ``a`` / ``x``.
    encoding : text encoding for text modes (default utf-8).

    Yields
    ------
    The open file object: write to it, do not close it. Libraries that take a file object (``torch.save``,
    ``numpy.savez``, ``Figure.savefig(..., format=...)``) write to it directly.
    """
    if not mode.startswith("w") or "a" in mode or "x" in mode:
        raise ValueError(f"atomic_write needs a write mode such as 'wb' or 'w', got {mode!r}")
    text = "b" not in mode
    with atomic_path(path) as tmp, open(tmp, mode, encoding=(encoding or "utf-8") if text else None) as handle:
        yield handle


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike) -> Iterator[Path]:
    """A temporary file name beside ``path`` that replaces ``path`` when the ``with`` block succeeds.

    For libraries that insist on writing to a file name themselves: the name ends with ``path``'s suffix
    (``.tmp.ply``), so a library that picks the format from the extension writes the right one. The file
    exists (empty) on entry; whatever is in it at the end is fsynced and moved into place, with an existing
    destination's permissions, else those of a normal create (umask). :func:`atomic_write` is built on it.
    """
    dest = Path(os.path.realpath(os.fspath(path)))
    fd, tmp = tempfile.mkstemp(dir=dest.parent, prefix=f".{dest.stem}.", suffix=f".tmp{dest.suffix}")
    os.close(fd)
    try:
        yield Path(tmp)
        with open(tmp, "rb+") as written:
            os.fsync(written.fileno())
        # mkstemp makes 0600 files: keep the destination's mode, else what a plain open() would give
        os.chmod(tmp, dest.stat().st_mode & 0o7777 if dest.exists() else 0o666 & ~_umask())
        os.replace(tmp, dest)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise
    _fsync_dir(dest.parent)


def write_text(path: str | os.PathLike, text: str, *, encoding: str = "utf-8") -> Path:
    """Write ``text`` to ``path`` atomically; returns ``Path(path)``."""
    with atomic_write(path, "w", encoding=encoding) as handle:
        handle.write(text)
    return Path(path)


def write_json(path: str | os.PathLike, obj, *, indent: int = 1) -> Path:
    """Write ``obj`` as JSON (``indent`` spaces, a final newline) to ``path`` atomically; returns ``Path(path)``."""
    return write_text(path, json.dumps(obj, indent=indent) + "\n")


def _fsync_dir(folder: Path) -> None:
    """Make the rename durable; some platforms / file systems do not allow it, which is harmless."""
    with contextlib.suppress(OSError, AttributeError):
        fd = os.open(folder, os.O_RDONLY | getattr(os, "O_DIRECTORY", 0))
        try:
            os.fsync(fd)
        finally:
            os.close(fd)


def _umask() -> int:
    # Linux shows the umask in /proc without changing it; elsewhere set-and-restore (not thread-safe).
    with contextlib.suppress(OSError, ValueError):
        with open("/proc/self/status", encoding="ascii") as status:
            for line in status:
                if line.startswith("Umask:"):
                    return int(line.split()[1], 8)
    mask = os.umask(0o022)
    os.umask(mask)
    return mask
