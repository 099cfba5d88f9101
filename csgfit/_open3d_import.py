"""open3d without its plotly / dash viewer at import time.

``import open3d`` imports ``open3d.visualization``, whose ``draw_plotly`` module imports plotly and dash at its
top: a third of open3d's import time in a process that never draws with plotly. Only the ``csgfit`` program
installs it (:mod:`csgfit.cli`, run as the console script); ``import csgfit`` leaves open3d alone.

:func:`defer_plotly_viewer` puts a stand-in for that one module in ``sys.modules`` before open3d is imported:
its three public functions, and any other attribute asked for, load the real module on first use and hand over
to it, so ``open3d.visualization.draw_plotly(...)`` still works. Nothing happens when open3d is already
imported or is not installed, or when ``CSGFIT_EAGER_OPEN3D`` is set in the environment.
"""
from __future__ import annotations

import importlib
import importlib.util
import os
import sys
import types

__all__ = ["defer_plotly_viewer"]

_NAME = "open3d.visualization.draw_plotly"
_PUBLIC = ("get_plotly_fig", "draw_plotly", "draw_plotly_server")


def _real():
    """The real module, imported now (the stand-in leaves ``sys.modules``); open3d.visualization's names of it
    become the real functions."""
    module = sys.modules.get(_NAME)
    if module is None or getattr(module, "__csgfit_stand_in__", False):
        sys.modules.pop(_NAME, None)
        module = importlib.import_module(_NAME)
        parent = sys.modules.get("open3d.visualization")
        if parent is not None:
            for name in _PUBLIC:
                if getattr(getattr(parent, name, None), "__csgfit_stand_in__", False) and hasattr(module, name):
                    setattr(parent, name, getattr(module, name))
    return module


def _forward(name: str):
    def call(*args, **kwargs):
        return getattr(_real(), name)(*args, **kwargs)

    call.__name__ = call.__qualname__ = name
    call.__doc__ = f"open3d.visualization.{name} (its module, which imports plotly and dash, loads on first call)."
    call.__csgfit_stand_in__ = True
    return call


def _getattr(name: str):
    if name.startswith("__") and name.endswith("__"):  # the import system's probes (__path__, __file__ ...)
        raise AttributeError(name)
    return getattr(_real(), name)


def defer_plotly_viewer() -> bool:
    """Install the stand-in (see the module docstring); True when it was installed now."""
    if os.environ.get("CSGFIT_EAGER_OPEN3D") or "open3d" in sys.modules or _NAME in sys.modules:
        return False
    try:
        if importlib.util.find_spec("open3d") is None:
            return False
    except (ImportError, ValueError):
        return False
    stand_in = types.ModuleType(_NAME, "Stand-in for open3d's plotly viewer until it is used (csgfit).")
    stand_in.__csgfit_stand_in__ = True
    for name in _PUBLIC:
        setattr(stand_in, name, _forward(name))
    stand_in.__getattr__ = _getattr  # PEP 562: any other public name loads the real module
    sys.modules[_NAME] = stand_in
    return True
