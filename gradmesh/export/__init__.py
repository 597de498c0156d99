"""Vector export of gradient meshes: PDF (portable) and SVG 2 mesh gradients (Inkscape).

Modules
-------
tessellate
    Faces to linearly shaded triangles within a colour tolerance.
pdf
    One-page PDF with a type 4 (Gouraud triangle) shading.
svg
    SVG 2 ``<meshgradient>`` file.
"""

from .pdf import write_pdf
from .svg import write_svg
from .tessellate import DEFAULT_TOLERANCE, Tessellation, tessellate

__all__ = ["write_pdf", "write_svg", "tessellate", "Tessellation", "export", "DEFAULT_TOLERANCE"]

WRITERS = {".pdf": write_pdf, ".svg": write_svg}


def export(mesh, path, tolerance: float = DEFAULT_TOLERANCE, dpi: float = 72.0) -> dict:
    """Write ``mesh`` as PDF or SVG, chosen by ``path``'s extension (``dpi``: PDF only)."""
    import os

    ext = os.path.splitext(os.fspath(path))[1].lower()
    if ext not in WRITERS:
        raise ValueError(f"export file {os.fspath(path)!r} must end in .pdf or .svg")
    extra = {"dpi": dpi} if ext == ".pdf" else {}
    return WRITERS[ext](mesh, path, tolerance=tolerance, **extra)
