"""Import open3d without its plotly viewer (start-up time).

``open3d/__init__`` imports ``open3d.visualization``, which imports ``draw_plotly`` at once,
and that module imports plotly and Dash: about 480 modules, half of open3d's import time
(2-8 s on a loaded 2-core machine), for a viewer dexelmill never uses (it uses open3d's
ray casting and mesh types).  :func:`install` puts a stand-in for
``open3d.visualization.draw_plotly`` in ``sys.modules`` before open3d is imported: its three
functions (``get_plotly_fig``, ``draw_plotly``, ``draw_plotly_server``) and any other name
import the real module when first used, so nothing changes for a caller of the viewer.
Without open3d installed, or once it is imported, :func:`install` does nothing.
:func:`load` is how dexelmill's modules import open3d: the stand-in first, then open3d (the
library's own processes -- ``sim.simulate``, ``sim.pipeline.run`` and the rest called from a
user's script -- skip the viewer too, not only the command-line tool's).
"""
from __future__ import annotations

import importlib
import sys
import types

NAME = "open3d.visualization.draw_plotly"


def _real():
    mod = sys.modules.get(NAME)
    if isinstance(mod, _Deferred):
        del sys.modules[NAME]
        mod = importlib.import_module(NAME)
    return mod


class _Deferred(types.ModuleType):
    def __getattr__(self, name):
        if name.startswith("__"):
            raise AttributeError(name)
        return getattr(_real(), name)


def _forward(name):
    def call(*args, **kwargs):
        return getattr(_real(), name)(*args, **kwargs)
    call.__name__ = name
    call.__doc__ = f"open3d.visualization.{name} (imports plotly and Dash on first use)."
    return call


def install() -> None:
    """Defer open3d's plotly viewer (see the module doc); cheap, idempotent."""
    if "open3d" in sys.modules or NAME in sys.modules:
        return
    mod = _Deferred(NAME)
    for name in ("get_plotly_fig", "draw_plotly", "draw_plotly_server"):
        setattr(mod, name, _forward(name))
    sys.modules[NAME] = mod


def load():
    """``import open3d`` with its plotly viewer deferred (:func:`install` first); the module."""
    install()
    import open3d
    return open3d
