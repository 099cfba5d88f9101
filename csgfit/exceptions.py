"""Typed errors raised by csgfit, each with a one-line message and a CLI exit code.

Every error a user can cause (bad file, bad cloud, bad option) is a subclass of
:class:`CsgfitError`; anything else escaping csgfit is a bug. Messages are a single line
that names the offending value or path and says what was expected, so the CLI can print
``str(exc)`` as is.

Exit codes (``exc.exit_code``; the CLI returns it, 0 is success):

====  =====================  ==========================================================
code  class                  raised for
====  =====================  ==========================================================
1     ``CsgfitError``        any other csgfit error (base class)
2     ``InputFileError``     input path missing, a directory, unreadable, truncated,
                             wrong format or unsupported extension
3     ``InvalidCloudError``  NaN/Inf, wrong shape or dtype, too few points, degenerate
                             (identical, collinear, coplanar), unsafe coordinates
4     ``ParameterError``     impossible parameter value (also a ``ValueError``)
5     ``OutputError``        output folder missing or unwritable, output is a directory
6     ``ConfigError``        unknown pipeline, invalid configuration
7     ``TreeFormatError``    malformed ``tree.json``
8     ``EmptyCloudError``    no points at all (a subclass of ``InvalidCloudError``)
9     ``FallbackError``      ``--strict`` and the result is a fallback, not a fitted tree
====  =====================  ==========================================================

Code 2 is also what typer/click return for a command-line usage error; both mean
"fix what you passed in".
"""
from __future__ import annotations

__all__ = [
    "CsgfitError",
    "InputFileError",
    "InvalidCloudError",
    "EmptyCloudError",
    "ParameterError",
    "OutputError",
    "ConfigError",
    "TreeFormatError",
    "EXIT_CODES", "FallbackError", "FitWarning", "ExportWarning"]


class CsgfitError(Exception):
    """Base class of every error csgfit raises on purpose.

    The message is forced onto one line (line breaks become spaces) so that log lines and
    the CLI's error output stay one line per error.
    """

    exit_code: int = 1

    def __init__(self, message: str = "") -> None:
        super().__init__(" ".join(str(message).splitlines()))


class InputFileError(CsgfitError):
    """An input file is missing, unreadable, truncated or not in the format its name says."""

    exit_code = 2


class InvalidCloudError(CsgfitError):
    """A point cloud that cannot be processed (NaN/Inf, bad shape, too few or degenerate points)."""

    exit_code = 3


class EmptyCloudError(InvalidCloudError):
    """A point cloud with no points (empty file, header-only PLY, array of shape (0, 3))."""

    exit_code = 8


class ParameterError(CsgfitError, ValueError):
    """A parameter value that is impossible (negative size, out of range, unknown choice)."""

    exit_code = 4


class OutputError(CsgfitError):
    """An output path that cannot be written (missing or read-only folder, path is a directory)."""

    exit_code = 5


class ConfigError(CsgfitError):
    """An unknown pipeline name or an invalid pipeline configuration."""

    exit_code = 6


class TreeFormatError(CsgfitError):
    """A ``tree.json`` that does not follow the CSG tree format."""

    exit_code = 7


class FallbackError(CsgfitError):
    """``csgfit --strict``: the result is a fallback (the convex hull), not a fitted tree."""

    exit_code = 9


class FitWarning(UserWarning):
    """A fit that is returned but is not what was asked for: the convex hull stood in for a tree that
    explained the scan worse than it, or for no valid tree (with ``--strict`` the run then ends with
    :class:`FallbackError`), or the fit went on without something and says why (no regressor, a failed
    evaluation of the tree: :func:`csgfit.notes.fit_warning`, also kept in the fit's ``metrics["notes"]``).
    The CLI prints it as one line."""


class ExportWarning(UserWarning):
    """An output that is written but not as asked for (a STEP solid written faceted because OpenCASCADE's exact
    booleans failed). The CLI prints it as one line."""


#: Exit code of each error class, as in the table above.
EXIT_CODES: dict[type[CsgfitError], int] = {
    cls: cls.exit_code
    for cls in (CsgfitError, InputFileError, InvalidCloudError, ParameterError, OutputError,
                ConfigError, TreeFormatError, EmptyCloudError, FallbackError)
}
