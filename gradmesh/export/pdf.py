"""Vector PDF export: the mesh as type 5 (lattice-form Gouraud) shadings, one per tile.

:func:`gradmesh.export.lattice.plan` cuts the image into square tiles, each a
regular lattice of the mesh's colours fine enough that its linear shading
stays within the tolerance.  Each tile is one shading of type 5 painted with
``sh``: vertices are shared by the lattice's triangles (one vertex per two
triangles); coordinates are grid indices from the lattice's first point (8
bits, or 16 for a lattice spanning more than 255 grid steps) that the tile's
``/Decode`` maps onto the grid exactly (the grid's points are multiples of
1/``FINE`` pixel, so neighbouring tiles meet without gaps); colours are 8-bit
codes of ``color_levels(tolerance)`` steps (fewer than 255 where the tolerance
leaves room: smaller streams), mapped onto [0, 1] by ``/Decode``; no
``/Function``; each shading's ``/BBox`` is its tile; the lattice is written
transposed, a column of points a row (poppler draws it closer to the shading:
``shading_records``).  The page is the image, 1 px = 1 pt at 72 dpi.
"""

from __future__ import annotations

import os
import zlib
from concurrent.futures import ThreadPoolExecutor

import numba
import numpy as np

from .._atomic import atomic_path
from ..mesh import GradientMesh
from . import _kernels as K
from .lattice import Lattice, plan

__all__ = ["DEFAULT_TOLERANCE", "COLOR_SPACES", "BITS_PER_COMPONENT", "LEVELS_SHARE", "MARGIN",
           "color_levels", "color_mesh", "paeth_rows", "pdf_lattice", "shading_records",
           "write_pdf"]

COLOR_SPACES = {1: "/DeviceGray", 3: "/DeviceRGB"}
# 8-bit units, chosen from what viewers show (docs/export.md): the 1x views
# do not change from 1 to 8, MuPDF's 4x view of the smooth sample loses
# 2.9 dB from 2 to 4, and the photographs' files are the same size from 1 to 4.
DEFAULT_TOLERANCE = 2.0
BITS_PER_COMPONENT = 8
# Colour code counts (``color_levels``): 255 / n is exact in decimal.
_LEVELS = (51, 64, 85, 128)
# Share of the tolerance the colour codes' rounding may take.
LEVELS_SHARE = 0.5
# Bytes a kept point's coordinate byte and 8-bit colour code, and a tile,
# add to the file, for the tile planner.  Measured on the bundled
# photographs: Paeth-filtered, a vertex deflates to 1.45 bytes with 8-bit
# colours and to 1.1 with 128 levels (about one bit less a code for each
# halving), its coordinate bytes are nearly all zeros after the filter; a
# shading's dictionary, object header, cross-reference entry and paint
# operator take about 190 bytes.
_COORDINATE_BYTES, _COMPONENT_BYTES, _TILE_BYTES = 0.05, 0.45, 190.0
# zlib level 6 (the default): the streams are small.
_FLATE_LEVEL = 6
# Grid points of lattice beyond each tile, clipped by its /BBox (measured
# on camera.png: pdf.js 1x 22.0 dB without, 23.7 with 1 or 2, 20.9 with 4).
MARGIN = 1


def color_mesh(mesh: GradientMesh) -> GradientMesh:
    """The mesh's colour channels: gray or RGB as they are; gray+alpha and RGBA without alpha.

    Raises ValueError for any other channel set (vector export writes gray
    or RGB colour; alpha is not exported).
    """
    ch = tuple(c.upper() for c in mesh.channels)
    if len(ch) in COLOR_SPACES:
        return mesh
    if len(ch) - 1 in COLOR_SPACES and ch[-1] == "A":
        out = mesh.copy()
        k = len(ch) - 1
        out.channels = mesh.channels[:k]
        out.colors = np.ascontiguousarray(mesh.colors[:, :k])
        out.gradients = np.ascontiguousarray(mesh.gradients[:, :k])
        out.corner_colors = np.ascontiguousarray(mesh.corner_colors[:, :k])
        out.corner_gradients = np.ascontiguousarray(mesh.corner_gradients[:, :k])
        return out
    raise ValueError(f"vector export needs a gray, RGB or RGBA mesh, this one has channels "
                     f"{', '.join(mesh.channels)}")


def pdf_lattice(mesh: GradientMesh, tolerance: float = DEFAULT_TOLERANCE) -> Lattice:
    """The tiles :func:`write_pdf` writes (linear triangles, PDF type 5).

    Planned with 8-bit colours and with ``color_levels(tolerance)`` codes;
    the plan of fewer estimated bytes is kept (fewer levels shrink every
    vertex but leave less of the tolerance to the shading, which on a smooth
    mesh costs more vertices than it saves).
    """
    mesh = color_mesh(mesh)
    levels = sorted({255, color_levels(tolerance)})
    return plan(mesh, tolerance, K.TRIANGLES, [_vertex_bytes(mesh.n_channels, n) for n in levels],
                _TILE_BYTES, margin=MARGIN, levels=levels)


def _vertex_bytes(k: int, levels: int) -> float:
    """Estimated bytes of a vertex: two coordinate bytes and ``k`` colour codes."""
    return 2 * _COORDINATE_BYTES + k * (_COMPONENT_BYTES - np.log2(255 / levels) / 8)


def color_levels(tolerance: float, counts: tuple[int, ...] = _LEVELS) -> int:
    """The fewest colour codes ``0 .. levels`` whose rounding fits a share of the tolerance.

    The codes' rounding, ``127.5 / levels`` 8-bit units, may take up to
    ``LEVELS_SHARE`` of the tolerance (255 when none does).  The ``counts``
    tried (increasing) are by default those whose ``/Decode`` bound
    ``255 / levels`` is exact in decimal, so a viewer's top code is exactly 1.
    """
    for n in counts:
        if 127.5 / n <= LEVELS_SHARE * tolerance:
            return n
    return 255


def paeth_rows(rec: np.ndarray) -> np.ndarray:
    """PNG Paeth filter (type 4) of ``rec (..., rows, columns, bytes per item)`` uint8, tagged rows.

    Returns ``(..., rows, 1 + columns * bytes per item)`` uint8: each row's
    filter tag, then its filtered bytes (leading axes are separate images).
    The lattice's neighbours differ by a constant step in position and
    little in colour, so the filtered bytes are mostly repeats that deflate
    3-4 times smaller (``/DecodeParms`` with ``/Predictor`` >= 10 undoes it).
    """
    a = rec.astype(np.int16)
    left, up, upleft = np.zeros_like(a), np.zeros_like(a), np.zeros_like(a)
    left[..., 1:, :] = a[..., :-1, :]
    up[..., 1:, :, :] = a[..., :-1, :, :]
    upleft[..., 1:, 1:, :] = a[..., :-1, :-1, :]
    p = left + up - upleft
    pa, pb, pc = np.abs(p - left), np.abs(p - up), np.abs(p - upleft)
    pred = np.where((pa <= pb) & (pa <= pc), left, np.where(pb <= pc, up, upleft))
    rows = ((a - pred) & 0xFF).astype(np.uint8).reshape(a.shape[:-2] + (-1,))
    return np.concatenate([np.full(rows.shape[:-1] + (1,), 4, np.uint8), rows], axis=-1)


def _tile_lines(lat: Lattice, t: int) -> tuple[np.ndarray, np.ndarray]:
    """Tile ``t``'s kept rows and columns with ``MARGIN`` grid points beyond it (inside the image)."""
    r0, r1, c0, c1 = (int(v) for v in lat.tiles[t, :4])
    nr, nc = lat.colors.shape[0] - 1, lat.colors.shape[1] - 1
    rows, cols = lat.axes(t)
    return (np.concatenate([np.arange(max(r0 - MARGIN, 0), r0), rows,
                            np.arange(r1 + 1, min(r1 + MARGIN, nr) + 1)]),
            np.concatenate([np.arange(max(c0 - MARGIN, 0), c0), cols,
                            np.arange(c1 + 1, min(c1 + MARGIN, nc) + 1)]))


def _coordinate_bytes(rows: np.ndarray, cols: np.ndarray) -> int:
    """Bytes per coordinate of a lattice of kept lines ``rows``, ``cols``: 1 up to 255 grid steps."""
    return 1 if max(rows[-1] - rows[0], cols[-1] - cols[0]) < 256 else 2


def _records(lat: Lattice, rows: np.ndarray, cols: np.ndarray, nb: int) -> np.ndarray:
    """Vertex records ``(G, rows, columns, 2 nb + k)`` uint8 of ``G`` tiles of equal shape
    (kept lines ``rows (G, m)``, ``cols (G, n)``), ``nb`` bytes per coordinate."""
    r0, c0 = rows[:, :1], cols[:, :1]
    k = lat.colors.shape[2]
    rec = np.empty(rows.shape + cols.shape[1:] + (2 * nb + k,), np.uint8)
    for axis, idx, at in ((0, cols - c0, np.s_[:, None, :]), (nb, rows - r0, np.s_[:, :, None])):
        for b in range(nb):
            rec[..., axis + b] = ((idx >> (8 * (nb - 1 - b))) & 0xFF)[at]
    rec[..., 2 * nb:] = lat.colors[rows[:, :, None], cols[:, None, :]]
    return rec


def shading_records(lat: Lattice) -> list[tuple[np.ndarray, int, list[float]]]:
    """Every tile's Paeth-filtered vertex rows (:func:`paeth_rows` of ``(columns, rows,
    2 b + k)`` records), bits per coordinate and ``/Decode`` coordinates, in tile order.

    The lattice is written transposed: each of its rows is one column of
    the tile's points, top to bottom, the columns left to right.  Its cells
    are split along the same diagonal (top right to bottom left in the
    image) and every viewer draws the same triangles, but poppler fills a
    triangle in flat pieces from its first vertex on, and with each
    triangle's vertices in this order its 4x view of camera.png is 40.21 dB
    against our render instead of 39.77 (1x: 28.21 against 28.07; MuPDF
    the same to the bit; docs/export.md).

    Per vertex: x and y (``b`` bytes each, big-endian: the grid
    index from the lattice's first, so ``/Decode`` maps them exactly; one
    byte when the lattice spans at most 255 grid steps), then each colour
    code (one byte).  Inside the image the lattice reaches ``MARGIN`` grid
    points beyond the tile on every side; the shading's ``/BBox`` (the tile)
    clips that margin away.  pdf.js draws each shading into its own canvas
    and resamples it, which darkens the canvas's edge pixels; with the
    margin those fall outside the clip.  Tiles of the same lattice shape
    are built and filtered together (one array operation per shape).
    """
    lines = [_tile_lines(lat, t) for t in range(len(lat.tiles))]
    groups: dict[tuple[int, int, int], list[int]] = {}
    for t, (rows, cols) in enumerate(lines):
        groups.setdefault((len(rows), len(cols), _coordinate_bytes(rows, cols)), []).append(t)
    out: list = [None] * len(lines)
    f = lat.fine
    for (_, _, nb), members in groups.items():
        rows = np.stack([lines[t][0] for t in members])
        cols = np.stack([lines[t][1] for t in members])
        rec = _records(lat, rows, cols, nb)
        filtered = paeth_rows(rec.transpose(0, 2, 1, 3))
        top = 2 ** (8 * nb) - 1
        for g, t in enumerate(members):
            r0, c0 = int(rows[g, 0]), int(cols[g, 0])
            out[t] = (filtered[g], 8 * nb, [c0 / f, (c0 + top) / f, r0 / f, (r0 + top) / f])
    return out


def _deflate_all(chunks: list[np.ndarray]) -> list[bytes]:
    """zlib streams of ``chunks``, in order, compressed in threads (zlib releases the GIL)."""
    threads = min(numba.get_num_threads(), len(chunks))
    if threads <= 1:
        return [zlib.compress(c.tobytes(), _FLATE_LEVEL) for c in chunks]
    with ThreadPoolExecutor(threads) as pool:
        return list(pool.map(lambda c: zlib.compress(c.tobytes(), _FLATE_LEVEL), chunks,
                             chunksize=max(1, len(chunks) // (4 * threads))))


def write_pdf(mesh: GradientMesh, path: str | os.PathLike,
              tolerance: float = DEFAULT_TOLERANCE,
              dpi: float = 72.0) -> dict:
    """Write the mesh as a one-page vector PDF (atomically).

    Parameters
    ----------
    mesh : GradientMesh
        Gray or RGB; with an alpha channel last, the alpha is not exported.
    path : str or os.PathLike
    tolerance : float, optional
        Largest colour error of the shading, 8-bit units; see
        :func:`~gradmesh.export.lattice.plan`.
    dpi : float, optional
        Image pixels per inch: the page is ``W * 72 / dpi`` by ``H * 72 / dpi``
        points (default 72: 1 px = 1 pt).

    Returns
    -------
    dict
        ``tiles``, ``vertices``, ``triangles`` (two per lattice cell),
        ``error`` (8-bit units) and ``bytes`` (the file's size).
    """
    import pikepdf
    from pikepdf import Array, Dictionary, Name, Operator

    if not (np.isfinite(dpi) and dpi > 0):
        raise ValueError(f"dpi must be a positive number, got {dpi!r}")
    lat = pdf_lattice(mesh, tolerance)
    k = lat.colors.shape[2]
    pdf = pikepdf.new()
    shadings, n_vert, n_tri = {}, 0, 0
    # Codes 0 .. levels of 8 bits: /Decode maps 255 to 255 / levels.
    top = 255 / lat.levels
    top = int(top) if top == int(top) else top
    records = shading_records(lat)
    streams = _deflate_all([rec for rec, _, _ in records])
    for i, (tile, (rec, bits, decode), data) in enumerate(zip(lat.tiles, records, streams)):
        n_rows = rec.shape[0]
        per_row = (rec.shape[1] - 1) // (bits // 4 + k)
        n_vert += n_rows * per_row
        n_tri += 2 * (n_rows - 1) * (per_row - 1)
        shadings[f"/S{i}"] = pdf.make_stream(
            data, Filter=Name.FlateDecode,
            DecodeParms=Dictionary(Predictor=14, Colors=bits // 4 + k, BitsPerComponent=8,
                                   Columns=per_row),
            ShadingType=5, ColorSpace=Name(COLOR_SPACES[k]),
            BitsPerCoordinate=bits, BitsPerComponent=BITS_PER_COMPONENT,
            VerticesPerRow=per_row, Decode=Array(decode + [0, top] * k),
            BBox=Array([int(tile[2]) / lat.fine, int(tile[0]) / lat.fine,
                        int(tile[3]) / lat.fine, int(tile[1]) / lat.fine]))
    s = 72.0 / float(dpi)
    page = pdf.add_blank_page(page_size=(mesh.width * s, mesh.height * s))
    page.Resources = Dictionary(Shading=Dictionary(shadings))
    # Mesh pixels (y down) to page points (y up).
    page.Contents = pdf.make_stream(pikepdf.unparse_content_stream(
        [([], Operator("q")), ([s, 0, 0, -s, 0, mesh.height * s], Operator("cm"))]
        + [([Name(f"/S{i}")], Operator("sh")) for i in range(len(lat.tiles))]
        + [([], Operator("Q"))]))
    with atomic_path(path) as tmp:
        pdf.save(tmp, deterministic_id=True, compress_streams=True,
                 object_stream_mode=pikepdf.ObjectStreamMode.generate)
    return {"tiles": len(lat.tiles), "vertices": n_vert, "triangles": n_tri,
            "error": lat.error, "bytes": os.path.getsize(path)}
