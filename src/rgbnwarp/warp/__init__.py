"""The whole method end to end: ``warp(rgbn, sketch) -> WarpResult`` (paper sections 3-7).

For every step of the sketch, in order, each deforming the result of the one
before:

1. the step's curves become constraint samples (:func:`rgbnwarp.constraints.build_constraints`);
2. the Hermite–Birkhoff RBF field F is fitted and evaluated, with its analytic
   Jacobian, only over the bounding box of the target region Λ (the rest of the
   picture cannot change), optionally on a coarse grid;
3. colours, albedo and the residue are transported by ``W(x) = x + F(x)``;
   normals are transported as height gradients, ``g(W(x)) · DW(x)``;
4. inside Λ the warped buffers are relit with the estimated light and the
   warped residue split (:func:`rgbnwarp.light.relight_split`: ratios of the
   model's terms plus an additive part, never negative); outside Λ the previous
   picture is kept bit for bit, but for a band ``outline`` px wide beyond L where the
   warped picture reaches, its coverage falling softly to 0 (:mod:`rgbnwarp.compose.outline`:
   the new outline as soft as the photo's own edges);
5. Γ = Ω − Λ (what the object no longer covers) is filled from the background
   around it (:func:`rgbnwarp.compose.fill_uncovered`), the band is blended over it, and
   the seam mask is extended along L and where W read outside the picture.

Step 3 runs as a compiled pass over Λ's pixels only
(:func:`rgbnwarp.transport.warp_relit_step`; :func:`rgbnwarp.transport.warp_step_colors`
in colour-only mode) that reads the previous state and writes straight into the
output pictures and the residue split, and step 4 is one compiled pass too.

Every option of a warp is one :class:`WarpOptions`, built by every front end.

Memory and work are the region's, not the picture's (issue 19): the state a warp carries
(colours, result, albedo, residue, normals, known, the residue split, alpha, Γ) is held
over the box it changes -- Λ's windows, what W reads (:func:`rgbnwarp.transport.read_box`),
the fill's and the seam's margins -- grown as steps need it (``_WarpState``), and the rest
of the picture is the input's own, shared: the result is a :class:`WindowedResult` whose
fields become full arrays only when read, and :func:`save_result` writes the files from
the input's codes with the box's pasted in. The same pictures to the bit as a state over
the whole picture (tests/warp/test_warp_tiled.py). A one-step warp with ``tile`` holds no residue
split at all: each block of rows is relit as soon as it is transported
(:func:`rgbnwarp.warp.step_tiled`), and ``residue_split`` is made again when read.

The light and material are estimated once, on the original buffers, from the
sketch's highlight and midtone strokes (or given as ``lighting``); the residue
``R = I − shade(ρ, n)`` (reported) and its split
(:func:`rgbnwarp.light.split_residue`, which relights) are computed once on
the original and transported like colour through every step.

Modes
-----
- *relit* (default): an RGBN image, relit under the estimated light.
- *colour-only*: a plain picture (no albedo/normals) or ``relight=False``:
  the same C¹ field warps the colours only.
- *global*: ``light=(azimuth, elevation)`` (or a direction; else the sketch's ``new_light``,
  which the editor's light widget sets): the known region (all of it, or
  the mask's) is relit under a new light (of the estimated light's colour, or
  ``light_color``), with the same material and the residue split carried over
  (:func:`rgbnwarp.light.split_residue`); the rest of a masked picture is kept. The new light casts shadows over the surface
  integrated from the normals (:func:`rgbnwarp.light.visibility`), the old
  light's leave the split (:func:`rgbnwarp.light.unshadow_split`), and the direct
  ratio's light-independent part is carried in full (:func:`rgbnwarp.light.direct_gain`).

Conventions: pixel (x, y) = (column, row), y down; normals in the OpenGL frame;
azimuth from +x toward +y (up) in the image plane, elevation from the image
plane toward the viewer, both in degrees.

Layout of the package (one call of :func:`warp`)::

    warp(rgbn, sketch, **options)                       run.py
      WarpOptions(**options)  -> checked once           options.py
      _Run: the checked inputs, passed stage to stage   run.py
      _start_state: estimate_light, _WarpState(rgbn)    run.py -> rgbnwarp.light, state.py
      (global mode) _unshadow_globally                  run.py -> rgbnwarp.light
      for every step of the sketch, one StepContext:
        _step_geometry        -> constraints, field     step.py -> constraints, field
        _step_transport       -> a strategy:            step.py -> transport
          _transport_box        (the field over Λ's window at once)
          _transport_tiled      (tile=: step_tiled(ctx))  tiled.py
        _step_compose         -> outline, fill, seam    step.py -> compose, light
        _step_report                                    step.py
      (global mode) _relight_globally, then _report     run.py
      _result(state)          -> WarpResult / WindowedResult     result.py
    check_warp_memory / check_memory / estimate_peak    run.py, memory.py

The files a result becomes are written by :func:`rgbnwarp.io.result.save_result`.
``rgbnwarp.warp`` is also callable: ``rgbnwarp.warp(rgbn, sketch)`` is :func:`warp`.
"""

from __future__ import annotations

import sys

from .options import EXACT_PIXELS, light_direction, auto_field_step, MIN_TILE, MAX_TILES, MAX_LIGHT_COLOR, MAX_DENSITY, WarpOptions, strokes_give_light, check_light_color
from .result import WarpResult, WindowedResult
from .run import as_rgbn, as_sketch, estimate_light, check_warp_memory, warp, premultiplied
from .tiled import step_tiled, SPLIT_ROWS, band_layer, first_step_split, band_hold, band_take
from .maps import inverse_map
from .memory import SUGGESTED_TILE, MemoryLimitError, LOAD_BYTES_PER_PIXEL, SAVE_BYTES_PER_PIXEL, BOX_MARGIN, estimate_peak, available_memory, check_memory, parse_size

__all__ = ['inverse_map', 'EXACT_PIXELS', 'light_direction', 'auto_field_step', 'MIN_TILE', 'MAX_TILES', 'MAX_LIGHT_COLOR', 'MAX_DENSITY', 'WarpOptions', 'strokes_give_light', 'check_light_color', 'WarpResult', 'WindowedResult', 'as_rgbn', 'as_sketch', 'estimate_light', 'check_warp_memory', 'warp', 'premultiplied', 'step_tiled', 'SPLIT_ROWS', 'band_layer', 'first_step_split', 'band_hold', 'band_take', 'SUGGESTED_TILE', 'MemoryLimitError', 'LOAD_BYTES_PER_PIXEL', 'SAVE_BYTES_PER_PIXEL', 'BOX_MARGIN', 'estimate_peak', 'available_memory', 'check_memory', 'parse_size']


class _CallableModule(type(sys.modules[__name__])):
    """``rgbnwarp.warp(rgbn, sketch)`` calls :func:`warp`: the package keeps the name the
    function had at the top of rgbnwarp before the package existed."""

    def __call__(self, *args, **kwargs):
        return warp(*args, **kwargs)


sys.modules[__name__].__class__ = _CallableModule
