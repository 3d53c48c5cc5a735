"""Which kernels each command compiles on its first run (see rgbnwarp._compiling)."""

PLANS = {}
