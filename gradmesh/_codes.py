"""Integer codes the kernels dispatch on, and the ``.gmz`` format stores.

Kept apart from :mod:`gradmesh.names` because compiled kernels depend on
this file (the numba cache is dropped when it changes) and not on the rest
of the tables.  The interpolant order is part of the ``.gmz`` format.
"""

INTERPOLANTS = ("cmv", "mv", "wachspress")
INTERPOLANT_CODES = {name: code for code, name in enumerate(INTERPOLANTS)}
# Simplifier costs, in the order the command line lists them.
METRIC_CODES = {"rms": 0, "area": 3, "max": 1, "p95": 2}
