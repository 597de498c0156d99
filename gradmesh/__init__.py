"""gradmesh: raster images to adaptive gradient meshes and back.

Subpackages and modules
-----------------------
coords
    Generalized barycentric coordinates: cubic mean value (CMV), mean value,
    Wachspress, and Warren's coordinates for convex polytopes and smooth
    convex curves.
names
    The shared names and tables: interpolants, extensions, metrics, presets.
io
    Reading and writing images (OpenImageIO).
mesh
    The gradient mesh data model (:class:`~gradmesh.mesh.GradientMesh`).
formats
    Mesh files: ``load_mesh`` and ``save_mesh`` read and write ``.json``
    (:mod:`~gradmesh.formats.jsonfile`) or the compact ``.gmz``
    (:mod:`~gradmesh.formats.gmz`) by extension.
fit, quadtree
    Least-squares fitting of node colours and gradients to an image, on a
    regular grid or a quadtree start.
simplify
    Greedy CMV-scored simplification and threshold sweeps.
optimize
    Node position optimisation.
raster
    Rendering a mesh at any resolution.
pipeline, batch
    Image to mesh file in one call; many images on Dask.
export
    Vector export: PDF (type 5 lattice shadings) and SVG 2 mesh gradients.
deform
    Cage deformation of points, images and meshes.
metrics
    PSNR, SSIM, RMS and the same-size raster baseline.
cli
    The ``gradmesh`` command.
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
