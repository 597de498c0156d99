"""The names and tables every part of gradmesh shares, in one numba-free module.

Parsing the command line imports this module and nothing heavier, so the
choices it offers always equal what the library accepts.
"""

from __future__ import annotations

from ._codes import INTERPOLANT_CODES, INTERPOLANTS, METRIC_CODES

__all__ = ["INTERPOLANTS", "INTERPOLANT_CODES", "DEFORM_INTERPOLANTS", "MESH_EXTENSIONS",
           "RENDER_BITS", "RENDER_EXTENSIONS", "IMAGE_EXTENSIONS", "METRICS", "METRIC_CODES",
           "START_KINDS", "SCHEDULES", "PRESETS", "DEFAULT_PRESET"]

# Cage deformation: CMV (C1 across shared edges) or MV (C0).
DEFORM_INTERPOLANTS = ("cmv", "mv")

# Mesh files by extension: JSON (docs/mesh-format.md) or the compact .gmz.
MESH_EXTENSIONS = (".json", ".gmz")
# Images gradmesh writes, with the sample depths each can hold (32 = float).
RENDER_BITS = {".png": (8, 16), ".tif": (8, 16, 32), ".tiff": (8, 16, 32), ".exr": (32,)}
RENDER_EXTENSIONS = tuple(RENDER_BITS)
# Images a directory scan picks up (anything OpenImageIO reads is accepted
# when named explicitly).
IMAGE_EXTENSIONS = (".png", ".jpg", ".jpeg", ".tif", ".tiff", ".exr", ".bmp", ".tga", ".webp",
                    ".hdr", ".ppm", ".pgm", ".pnm", ".jp2")

METRICS = tuple(METRIC_CODES)
# Simplifier queues: one for both operations, or the paper's removals first.
SCHEDULES = ("interleaved", "sequential")
# Start meshes of vectorize.
START_KINDS = ("grid", "quadtree")

# Presets: gradmesh.pipeline.VectorizeOptions fields (start cell, threshold,
# optimisation rounds, most start nodes, start mesh, simplifier metric).  A
# fine start simplified harder gives more PSNR per node, and the
# simplifier's time follows the start's size, so on large images the start
# is held to that many nodes: a quadtree start spends them only where a
# cubic misses the image, a regular one grows its cell.  Chosen from the
# measurements in docs/performance.md.
PRESETS = {
    "fast": dict(cell=16.0, threshold=8.0, optimize=0, max_start_nodes=None, start="grid",
                 metric="rms"),
    "balanced": dict(cell=4.0, threshold=8.0, optimize=2, max_start_nodes=20_000,
                     start="quadtree", metric="area"),
    "quality": dict(cell=4.0, threshold=4.0, optimize=4, max_start_nodes=80_000, start="grid",
                    metric="rms"),
}
DEFAULT_PRESET = "balanced"
# vectorize --tears: choose torn edges on image steps (gradmesh.tears), or none.
TEAR_MODES = ("auto", "off")
DEFAULT_TEARS = "off"
