"""The constraints stage (paper section 5.1): drawn curves to the samples of the warping field.

Call chain::

    build_constraints(step, shape, ...)              build.py    -> WarpConstraints
      curve_lengths(roi, ...) / step_size(roi)       build.py    every length relative to the ROI
      smooth(points, ...)                            _smooth.py  B-spline reverse subdivision
      arc_length, resample, project, crossings       _polyline.py
      rasterize_polygon(polygon, shape)              _polyline.py  Λ and Ω, pixel-centre rule
      blend_feet(...)                                _feet.py    L's steep feet blended into the ROI
                                                                 where the field folds beside them
    pair_curves(cons, spacing)                       build.py    L and the moving curve paired as
                                                                 the samples are (animate)
    summarize(sketch, shape) / canvas_shape(sketch)  build.py    reports for the CLI

Public: the names below. ``_polyline.py``, ``_smooth.py`` and ``_feet.py`` are private
helpers (their public functions are re-exported here; ``_feet`` fits the field, imported when
first needed, to find folds at L's feet).

Conventions (README, "Conventions"): points are (x, y) = (column, row) pixels, y down; the
centre of pixel ``[row, col]`` is ``(col, row)``; closed curves are stored without a repeated
last point and oriented clockwise on screen; every length is a fraction of the step's size
unless given in pixels.
"""

from .._shared.polyline import (arc_length,
    point_at, project, rasterize_polygon, resample, self_intersections, signed_area)
from ._smooth import LEVELS, SUPERSAMPLE, reverse_subdivide, smooth, subdivide
from ..sketch.lengths import (CLOSE_DISTANCE,
    FIXED_SPACING, MIN_TARGET_SAMPLES, SNAP_DISTANCE, SPACING, CurveLengths, curve_lengths,
    step_size, target_is_closed)
from .curves import MAX_SAMPLES, SQUEEZE_RATIO, ProcessedCurves, WarpConstraints
from .build import build_constraints, canvas_shape, pair_curves, summarize

__all__ = ["build_constraints", "pair_curves", "WarpConstraints", "ProcessedCurves", "CurveLengths",
           "curve_lengths", "step_size", "target_is_closed", "canvas_shape", "summarize",
           "smooth", "reverse_subdivide", "subdivide", "arc_length", "point_at", "project",
           "resample", "self_intersections", "signed_area", "rasterize_polygon", "SUPERSAMPLE",
           "LEVELS", "SNAP_DISTANCE", "SPACING", "FIXED_SPACING", "CLOSE_DISTANCE",
           "MAX_SAMPLES", "MIN_TARGET_SAMPLES", "SQUEEZE_RATIO"]
