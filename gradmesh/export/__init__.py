"""Vector export of gradient meshes: PDF (portable) and SVG 2 mesh gradients (Inkscape).

Modules
-------
lattice
    The image cut into tiles of lattices within a colour tolerance.
pdf
    One-page PDF, one type 5 (lattice-form Gouraud) shading per tile.
svg
    SVG 2 file, one ``<meshgradient>`` of bilinear Coons patches per tile
    (``.svgz``: gzip-compressed).
"""

from . import pdf, svg
from .lattice import Lattice, plan
from .pdf import write_pdf
from .svg import write_svg

__all__ = ["write_pdf", "write_svg", "plan", "Lattice", "export", "WRITERS", "TOLERANCES"]

# Writers by output extension; each takes (mesh, path, tolerance=..., **options).
WRITERS = {".pdf": write_pdf, ".svg": write_svg, ".svgz": write_svg}
# Each format's default tolerance, 8-bit units.
TOLERANCES = {".pdf": pdf.DEFAULT_TOLERANCE, ".svg": svg.DEFAULT_TOLERANCE,
              ".svgz": svg.DEFAULT_TOLERANCE}


def export(mesh, path, tolerance: float | None = None, **options) -> dict:
    """Write ``mesh`` in the format named by ``path``'s extension (see ``WRITERS``).

    ``tolerance`` defaults to the format's (``TOLERANCES``); ``options`` go
    to the writer (``dpi``: PDF only).
    """
    import os

    ext = os.path.splitext(os.fspath(path))[1].lower()
    if ext not in WRITERS:
        raise ValueError(f"export file {os.fspath(path)!r} must end in "
                         f"{' or '.join(sorted(WRITERS))}")
    tol = TOLERANCES[ext] if tolerance is None else tolerance
    return WRITERS[ext](mesh, path, tolerance=tol, **options)
