"""The light stage (paper sections 4 and 7): the shading model, the strokes, the estimate,
and the residue that carries what the model cannot explain.

Call chain::

    stroke_pixels(sketch.light, shape)               strokes.py   flat pixel indices
      -> estimate_lighting(ρ, n, I, hl, mt, ...)     estimate.py  -> Lighting
         (its confidence and warnings)               confidence.py
    shade(ρ, n, lighting)                            model.py     Blinn–Phong, float32
    residue / split_residue(I, ρ, n, lighting)       model.py     R = I − shade; its split
    relight_split(ρ∘W, n*, split∘W, lighting)        model.py     the relit step
    relit_start(I, ρ, n, mask, lighting)             model.py     R and the copies a warp starts from
    height_from_normals(n, mask)                     shadows.py   the surface, integrated
      -> visibility(n, mask, d, height=)             shadows.py   cast shadows of a light, (H, W)
    direct_gain(I, ρ, n, lighting, mask=, V_old)     model.py     the direct ratio's light-free part
    unshadow_split(split, V_old, gain)               model.py     old shadows (and the gain) out of it

Public: the names below. ``_kernels.py`` holds the compiled loops (private; NumPy twins in
``tests/naive.py``).

Conventions (README, "Conventions"): normals and light directions in the OpenGL frame (x
right, y up, z toward the viewer), directions from the surface to the light, viewer at
(0, 0, 1); stroke points pixel (x, y) = (column, row), y down; colour linear.
"""

from .estimate import DEFAULT_METHOD, METHODS, estimate_lighting
from .model import (NEUTRAL_SPLIT, SAME_LIGHT_ANGLE, SPLIT_CHANNELS, Lighting, light_change_carry,
                    relight_split, relit_start, residue, shade, split_residue, unshadow_split, direct_gain)
from .strokes import stroke_masks, stroke_pixels
from .confidence import confidence_summary, confidence_warnings
from .shadows import height_from_normals, visibility

__all__ = ["Lighting", "shade", "residue", "split_residue", "relight_split", "relit_start",
           "light_change_carry", "SAME_LIGHT_ANGLE", "estimate_lighting", "stroke_pixels", "stroke_masks", "METHODS",
           "DEFAULT_METHOD", "SPLIT_CHANNELS", "NEUTRAL_SPLIT", "height_from_normals", "visibility",
           "unshadow_split", "direct_gain", "confidence_warnings", "confidence_summary"]
