"""The picture registry: the data types' notebook pictures, drawn by :mod:`rgbnwarp.display`.

The data types (``RGBNImage``, ``Sketch``, ``Lighting``, ``WarpResult``) keep their notebook
methods (``_repr_png_``, ``_repr_html_``, ``Sketch.show``) as one-line calls of :func:`draw`,
and never import :mod:`rgbnwarp.display` (which imports them): the first picture asked for
loads it by name, and it registers its drawing functions here (:func:`register`).
"""

from __future__ import annotations

import importlib

#: The module that registers the drawing functions when it is loaded.
PLUGIN = "rgbnwarp.display"

_DRAWERS = {}


def register(name, function):
    """Make ``function`` the one :func:`draw` calls for ``name`` (``"rgbn_png"``, ...)."""
    _DRAWERS[name] = function


def draw(name, *args, **kwargs):
    """Call the drawing function registered for ``name``, loading :data:`PLUGIN` first if needed."""
    if name not in _DRAWERS:
        importlib.import_module(PLUGIN)
    return _DRAWERS[name](*args, **kwargs)
