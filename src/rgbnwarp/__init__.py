"""rgbnwarp: sketch-based warping of RGBN images with relighting.

The package is organised by pipeline stage (see the README's "Architecture"):
``sketch`` and ``curves`` turn drawn curves into constraint samples, ``field``
fits the Hermite–Birkhoff RBF warping field, ``deform`` transports colours and
normals, ``shading`` estimates light and material and relights, ``compose``
assembles the final picture, and ``pipeline`` wires them together.

Heavy modules are imported lazily so that ``import rgbnwarp`` stays cheap.
"""

from __future__ import annotations

__version__ = "0.1.0"

_LAZY = {
    "warp": ("rgbnwarp.pipeline", "warp"),
    "WarpResult": ("rgbnwarp.pipeline", "WarpResult"),
    "RGBNImage": ("rgbnwarp.buffers", "RGBNImage"),
    "HBRBFField": ("rgbnwarp.field", "HBRBFField"),
    "Lighting": ("rgbnwarp.light", "Lighting"),
}

__all__ = ["__version__", *_LAZY]


#: Submodules reachable as attributes without their own import (``rgbnwarp.notebook.Editor``).
_SUBMODULES = ("display", "notebook")


def __getattr__(name):
    if name in _SUBMODULES:
        import importlib

        return importlib.import_module(f"rgbnwarp.{name}")
    if name in _LAZY:
        import importlib

        module, attr = _LAZY[name]
        return getattr(importlib.import_module(module), attr)
    raise AttributeError(f"module 'rgbnwarp' has no attribute {name!r}")
