"""The allowed values of the warp's method options, in one place.

The stages define their methods with these tuples (``compose.FILL_METHODS``, ``light.METHODS``,
``transport.DEPTH_MODES``) and the command line offers them as choices: this module imports
nothing, so ``rgbnwarp --help`` lists them without loading the stages (Numba, SciPy).
"""

#: How Γ, what the deformed object no longer covers, is filled (:mod:`rgbnwarp.compose.fill`).
FILL_METHODS = ("membrane", "telea", "ns", "none")
DEFAULT_FILL = "membrane"

#: How the light is estimated from the strokes (:func:`rgbnwarp.light.estimate_lighting`).
LIGHT_METHODS = ("joint", "paper")
DEFAULT_LIGHT_METHOD = "joint"

#: How the height follows the warp when the normals are carried (:mod:`rgbnwarp.transport.depth`).
DEPTH_MODES = ("keep", "scale")
DEFAULT_DEPTH = "scale"
