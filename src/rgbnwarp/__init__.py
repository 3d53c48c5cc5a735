"""rgbnwarp: sketch-based warping of RGBN images with relighting.

The package has one subpackage per stage of the method (see the README's
"Architecture"): ``sketch`` (what the user drew, its files, the one validation),
``constraints`` (curves to the field's samples, paper section 5.1), ``field`` (the
Hermite–Birkhoff RBF warping field, 5.2), ``transport`` (colours, albedo, residue and
normals carried through W, 6), ``light`` (the shading model, the estimate from two
strokes and the residue, 4 and 7) and ``compose`` (the seam, the soft outline and the fill
of what the object uncovers, 7); ``warp`` runs them (``WarpOptions``, ``warp``). ``capture``
and ``normals`` make RGBN buffers from photos; ``io`` reads and writes every file
(``RGBNImage``, ``load_rgbn``, ``save_result``); ``display`` draws pictures for notebooks;
``apps`` holds the front ends (``cli``, ``server``, ``batch``, ``animate``, ``notebook``,
``demo``); ``_shared`` small helpers.

Heavy modules are imported lazily so that ``import rgbnwarp`` stays cheap.
"""

from __future__ import annotations

import os as _os
import importlib

__version__ = "0.1.0"

# Numba's OpenMP threads sleep while they wait for work instead of spinning: with another
# program busy on one of the cores, GNU OpenMP's default spin made a warp 2-4x slower (the
# spinning thread takes the core the late one needs; benchmarks/README.md, 2026-12-24), and
# on an idle machine both cost the same. libgomp reads it when it is loaded (Numba loads it at
# the first parallel kernel), so a program that loaded OpenMP before importing rgbnwarp keeps
# its own policy; a value the user set is kept, and child processes inherit it.
_os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

_LAZY = {
    "WarpResult": ("rgbnwarp.warp", "WarpResult"),
    "RGBNImage": ("rgbnwarp.io", "RGBNImage"),
    "HBRBFField": ("rgbnwarp.field", "HBRBFField"),
    "Lighting": ("rgbnwarp.light", "Lighting"),
}

__all__ = ["__version__", "warp", *_LAZY]


#: Submodules reachable as attributes without their own import (``rgbnwarp.apps.notebook.Editor``).
_SUBMODULES = ("warp", "display", "io", "notebook")

#: Where a submodule of the flat layout lives now.
_SUBMODULE_PATHS = {"notebook": "rgbnwarp.apps.notebook"}


def __getattr__(name):
    if name in _SUBMODULES:
        return importlib.import_module(_SUBMODULE_PATHS.get(name, f"rgbnwarp.{name}"))
    if name in _LAZY:
        module, attr = _LAZY[name]
        return getattr(importlib.import_module(module), attr)
    raise AttributeError(f"module 'rgbnwarp' has no attribute {name!r}")
