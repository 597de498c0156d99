"""Cage deformation of points, images and gradient meshes (both papers' second application).

Modules
-------
cage
    :class:`Cage`: networks of cells with optional Bezier edges, or closed
    quadratic B-spline cages; the JSON cage file (``docs/cage-format.md``).
maps
    The maps from a rest cage to a deformed one: CMV or MV cage networks
    (CMV paper, Section 5.1), Warren's smooth convex cages (Warren et al.,
    Section 3.3), and their use on points, images and meshes.
"""

from .cage import Cage, check_pair
from .maps import (GRID_STEP, INTERPOLANTS, deform_image, deform_mesh, deform_points,
                   intermediate_image, map_jacobian, spline_points)

__all__ = ["Cage", "check_pair", "GRID_STEP", "INTERPOLANTS", "deform_image", "deform_mesh",
           "deform_points", "intermediate_image", "map_jacobian", "spline_points"]
