"""gradmesh: raster images to adaptive gradient meshes and back.

Subpackages and modules
-----------------------
coords
    Generalized barycentric coordinates: cubic mean value (CMV), mean value,
    Wachspress, and Warren's coordinates for convex polytopes and smooth
    convex curves.
"""

__version__ = "0.1.0"
