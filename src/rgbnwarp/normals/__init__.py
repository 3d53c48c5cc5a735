"""Normals and albedo for a single photo (no normal map): silhouette, shading, ratio.

Call chain of :func:`estimate_normals` (all on the mask's bounding box)::

    photo, mask ──► inflate.solve_poisson (−Δh = 4, h = 0 off the mask; user curves held fixed;
                    CG with a multigrid V-cycle of _kernels.py on the box grid)
                      ► inflate.profile_height (z ∝ h^e: round = sphere for a disc, flat)
                      ► inflated normals n₀
                ──► light: given Lighting | shading.estimate_lighting on the strokes
                    (or on pixels chosen by brightness, auto_light_masks), with n₀
                ──► refine.refine_height: Gauss–Newton on a height correction δ (grey shading
                    data term, Charbonnier loss, prior toward n₀, smoothness; the first
                    step factorised, later ones by CG preconditioned with it), on a grid
                    of about WORK_PIXELS pixels, upsampled; normals from z₀ + δ
                ──► albedo = (photo − specular) / shading, clamped; residue = the rest
                ──► NormalsResult (RGBNImage + lighting + report)

Public: :func:`estimate_normals`, :class:`NormalsResult`, :class:`Curve`,
:func:`auto_light_masks`, :func:`save_normals_result`, :class:`RefineSettings`,
:func:`angular_error`, :data:`PROFILES`, :data:`CURVE_KINDS`, :func:`load_curves`.
"""

from .estimate import (CURVE_KINDS, WORK_PIXELS, Curve, NormalsResult, angular_error,
                       auto_light_masks, estimate_normals)
from .inflate import PROFILES
from .io import check_normals_memory, load_curves, save_normals_result
from .refine import RefineSettings

__all__ = ["estimate_normals", "NormalsResult", "Curve", "CURVE_KINDS", "auto_light_masks",
           "save_normals_result", "load_curves", "RefineSettings", "angular_error", "PROFILES",
           "WORK_PIXELS", "check_normals_memory"]
