"""gradmesh: raster images to adaptive gradient meshes and back.

Subpackages and modules
-----------------------
coords
    Generalized barycentric coordinates: cubic mean value (CMV), mean value,
    Wachspress, and Warren's coordinates for convex polytopes and smooth
    convex curves.
io
    Reading and writing images (OpenImageIO).
mesh
    The gradient mesh data model and its JSON file format; ``load_mesh`` and
    ``save_mesh`` read and write ``.json`` or ``.gmz`` by extension.
gmz
    The compact binary mesh file.
export
    Vector export: PDF (type 5 lattice shadings) and SVG 2 mesh gradients.
fit
    Least-squares fitting of node colours and gradients to an image.
raster
    Rendering a mesh at any resolution.
simplify
    Greedy CMV-scored simplification and threshold sweeps.
metrics
    PSNR, SSIM, RMS and the same-size raster baseline.
"""

import os as _os

# numba's OpenMP threads spin between parallel regions by default.  The
# simplifier opens one small region per operation, and on a machine whose
# other cores are busy (a shared box, a batch run with several workers) the
# spinning threads starve the working one: a 1024x1024 simplification took
# 49 s on 2 threads against 13 s on 1 thread, 19 s on 2 threads when waiting
# threads sleep (measured in one run, load ~5).  libgomp reads this when
# numba first starts its threads, which is after this import.
_os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

from . import _numba_cache  # noqa: E402

__version__ = "0.1.0"

_numba_cache.refresh(_os.path.dirname(_os.path.abspath(__file__)))
