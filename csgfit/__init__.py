"""csgfit: 3D scan of an industrial part -> CSG tree of supershape primitives.

    >>> import csgfit
    >>> fit = csgfit.fit_primitives("scan.ply")
    >>> fit.save("tree.json")

Everything heavy (open3d, torch, manifold3d, trimesh) is imported lazily, so ``import csgfit`` is fast, and
importing it changes nothing outside csgfit (no patched modules, no signal handlers, no global settings).
"""
from __future__ import annotations

from importlib import import_module
from typing import TYPE_CHECKING

from .exceptions import CsgfitError

try:
    from importlib.metadata import PackageNotFoundError, version as _version

    __version__ = _version("csgfit")
except PackageNotFoundError:  # pragma: no cover - running from a source tree without installing
    __version__ = "0+unknown"

__all__ = ["fit_primitives", "CSGFit", "CsgfitError", "__version__"]

_LAZY = {"fit_primitives": ".api", "CSGFit": ".api"}

if TYPE_CHECKING:  # pragma: no cover
    from .api import CSGFit, fit_primitives


def __getattr__(name: str):
    if name in _LAZY:
        value = getattr(import_module(_LAZY[name], __name__), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module 'csgfit' has no attribute {name!r}")


def __dir__():
    return sorted(list(globals()) + list(_LAZY))
