"""The transport stage (paper section 6): buffers carried through the inverse warp W.

Call chain::

    deform.py   identity_map, map_dw                   W(x) = x + F(x) and DW
                warp_colors(I, W)                      bilinear colour
                warp_masked(ρ, known, W)               known corners only (albedo, residue)
                warp_normals(n, W, dw)                 g*(x) = g(W(x)) · DW(x)
    depth.py    source_height(n, known, Ω)             the relief the scale depth model reads
                                                       (warp_normals / warp_relit_step with
                                                       height=; Stretch, its s and ∇s)
                fold_count(dw), fold_warning           det(DW) ≤ 0
    step.py     start -> warp_relit_step (+ the residue split) / warp_step_colors
                                                       one fused pass per pipeline step
                warp_split_step, split_window          the split alone (unfused)

Public: the names below; ``_kernels.py`` holds the compiled loops (private; NumPy twins in
``tests/naive.py``).

Conventions (README, "Conventions"): pixel (x, y) = (column, row), y down;
``inverse_map[r, c] = W(c, r)``; ``jacobian`` is DF (of the displacement) and ``dw`` is
DW = I + DF (of the map); normals in the OpenGL frame.
"""

from .deform import (MIN_NZ, fold_count, fold_warning, gradients_to_normals, identity_map, map_dw,
                     normals_to_gradients, warp_colors, warp_masked, warp_normals)
from .depth import DEPTH_MODES, MIN_DET, SourceHeight, Stretch, height_box, source_height
from .step import (RelitBuffers, carry_defect, read_box, split_window, start, warp_relit_step, warp_split_step,
                   warp_step_colors, window_slices)

__all__ = ["MIN_NZ", "identity_map", "map_dw", "normals_to_gradients", "gradients_to_normals",
           "warp_colors", "warp_masked", "warp_normals", "fold_count", "fold_warning",
           "RelitBuffers", "start", "warp_relit_step", "carry_defect", "warp_split_step", "split_window", "warp_step_colors",
           "window_slices", "read_box", "DEPTH_MODES", "MIN_DET", "SourceHeight", "Stretch", "source_height",
           "height_box"]
