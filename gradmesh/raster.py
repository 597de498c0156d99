"""Rasterizer: render a gradient mesh to pixels at any resolution.

Every output pixel centre is evaluated in the one face that contains it (the
half-open scanline rule of :mod:`gradmesh._scan`), with the mesh's
interpolant: CMV coordinates of the corners' colours and gradients, or
value-only mean value / Wachspress coordinates.  Along a shared edge the CMV
interpolant is the edge's cubic Hermite of the shared node data, so pixels
on an edge get the same value from either side.

Outputs smaller than the mesh (scale < 1) are area-averaged: the mesh is
rendered at its own size and each output pixel is the mean of the source
pixels it covers, weighted by overlap (as ``cv2.INTER_AREA`` does), so a
downscaled render does not alias.

Large outputs are made strip by strip (:func:`render_strips`,
:func:`render_to_file`): working memory is bounded by a budget, not by
the output size, and the file is written as the strips are made.
"""

from __future__ import annotations

import numpy as np

from . import _raster_kernels as K
from ._memory import mib
from ._scan import face_map
from ._text import progress_bar
from .mesh import GradientMesh
from .names import INTERPOLANT_CODES



def output_size(mesh: GradientMesh, scale: float | None = None,
                width: int | None = None) -> tuple[int, int]:
    """Output ``(height, width)`` for a scale factor or a target width.

    Parameters
    ----------
    mesh : GradientMesh
    scale : float, optional
        Output pixels per mesh pixel (default 1).
    width : int, optional
        Target width in pixels; the height follows the aspect ratio.  Give at
        most one of ``scale`` and ``width``.
    """
    if scale is not None and width is not None:
        raise ValueError("give either scale or width, not both")
    if width is not None:
        if not (isinstance(width, (int, np.integer)) and width >= 1):
            raise ValueError(f"width must be a positive integer, got {width!r}")
        scale = width / mesh.width
    scale = 1.0 if scale is None else float(scale)
    if not (np.isfinite(scale) and scale > 0):
        raise ValueError(f"scale must be a positive finite number, got {scale!r}")
    h = max(1, int(round(mesh.height * scale)))
    w = max(1, int(round(mesh.width * scale))) if width is None else int(width)
    if h * w > MAX_PIXELS:
        raise ValueError(f"output of {w}x{h} pixels is too large (at most {MAX_PIXELS})")
    return h, w


def pixel_faces(mesh: GradientMesh, height: int, width: int) -> np.ndarray:
    """Index of the face containing each output pixel centre.

    Returns
    -------
    (height, width) int64
        Face index per pixel; -1 cannot occur for a valid mesh (its faces
        tile the image) but is kept for robustness.
    """
    flat, offsets = mesh.flat_faces()
    out = np.empty(height * width, np.int64)
    face_map(mesh.positions, flat, offsets, width / mesh.width, height / mesh.height,
             height, width, out)
    return out.reshape(height, width)


#: Default working-memory budget of a render, in bytes (``--max-memory``).
DEFAULT_MAX_MEMORY = 1 << 30
# Working bytes per output sample of a strip: the float64 render, the copy
# the writer validates, its clipped / scaled / rounded temporaries and the
# encoded samples, the wireframe's float32 canvas and float64 result.
_BYTES_PER_SAMPLE = 64
# Samples per strip when the budget allows more: strips of a few tens of MB
# keep peak memory low and the progress bar moving; each strip costs one
# pass over the faces' bounding rows, which is cheap.
_STRIP_SAMPLES = 1 << 22


class _Plan:
    """How a render is cut into strips: sizes, strip heights and memory."""

    def __init__(self, mesh: GradientMesh, height: int, width: int, max_memory: int):
        self.height, self.width, self.k = height, width, mesh.n_channels
        # Downscaling renders the mesh at its own size (the source) and
        # area-averages; otherwise the source is the output itself.
        self.area = height < mesh.height or width < mesh.width
        self.src_h, self.src_w = (mesh.height, mesh.width) if self.area else (height, width)
        if self.area and self.src_h * self.src_w > MAX_PIXELS:
            raise ValueError(f"a {width}x{height} render area-averages a {self.src_w}x"
                             f"{self.src_h} render, which is too large (at most {MAX_PIXELS} "
                             "pixels)")
        n_corners = sum(len(f) for f in mesh.faces)
        # Mesh-side arrays: corners, frames (7 floats per corner), node data.
        self.fixed = 8 * (9 * n_corners + mesh.n_nodes * (2 + 3 * self.k)
                          + len(mesh.corners) * 3 * self.k) + (1 << 20)
        out_row = _BYTES_PER_SAMPLE * width * self.k
        src_row = _BYTES_PER_SAMPLE * self.src_w * self.k if self.area else 0
        # At least one output row and, when downscaling, one source row.
        self.needed = self.fixed + out_row + src_row
        if max_memory < self.needed:
            raise ValueError(f"rendering {width}x{height} needs at least {mib(self.needed)} "
                             f"of working memory, more than the {mib(max_memory)} of "
                             "--max-memory")
        free = max_memory - self.fixed
        if self.area:
            free //= 2  # half for the source strips, half for the output strips
            self.src_rows = self._rows(free, src_row, self.src_w, self.src_h)
        self.rows = self._rows(free, out_row, width, height)

    def _rows(self, free: int, row_bytes: int, width: int, height: int) -> int:
        return int(max(1, min(height, free // row_bytes, _STRIP_SAMPLES // (width * self.k))))

    @property
    def peak(self) -> int:
        """Estimated peak working memory in bytes."""
        out = _BYTES_PER_SAMPLE * self.rows * self.width * self.k
        src = _BYTES_PER_SAMPLE * self.src_rows * self.src_w * self.k if self.area else 0
        return self.fixed + out + src


MAX_PIXELS = 400_000_000


def face_arrays(mesh: GradientMesh, positions: np.ndarray | None = None) -> K.FaceArrays:
    """The flat face arrays every render kernel takes, built once per mesh.

    Parameters
    ----------
    mesh : GradientMesh
    positions : (N, 2) float64, optional
        Node positions to use instead of ``mesh.positions`` (a shifted or
        scaled copy); the topology, colours and gradients (and a torn mesh's
        corner overrides) are the mesh's.

    Returns
    -------
    FaceArrays
        See :mod:`gradmesh._raster_kernels`.
    """
    flat, offsets = mesh.flat_faces()
    pos = mesh.positions if positions is None else positions
    corners = np.ascontiguousarray(pos[flat], dtype=np.float64)
    tau, nrm, elen, wcor = K.face_frames(corners, offsets)
    # The kernels read a corner's data through this index: a torn mesh's
    # corner overrides are rows after the nodes'.
    index, colors, gradients = mesh.corner_data()
    return K.FaceArrays(INTERPOLANT_CODES[mesh.interpolant], corners, offsets, index, tau, nrm,
                        elen, wcor, np.ascontiguousarray(colors), np.ascontiguousarray(gradients))


class _Kernel:
    """The mesh's flat arrays, prepared once, rendering any rows at a given size."""

    def __init__(self, mesh: GradientMesh):
        self.faces = face_arrays(mesh)
        self.mesh = mesh

    def rows(self, height: int, width: int, row0: int, row1: int) -> np.ndarray:
        """Rows ``[row0, row1)`` of the point-sampled ``height x width`` render, ``(rows, w, k)``."""
        m = self.mesh
        out = np.zeros(((row1 - row0) * width, m.n_channels))
        K.render_kernel(self.faces, width / m.width, height / m.height, row0, row1, width, out)
        return out.reshape(row1 - row0, width, m.n_channels)


def area_weights(n_src: int, n_dst: int):
    """Overlap weights of a 1-D area resampling, ``(n_dst, n_src)`` sparse CSR.

    Output pixel i covers ``[i r, (i + 1) r)`` of the source, ``r = n_src /
    n_dst``; its weight on source pixel j is the length of the overlap with
    ``[j, j + 1)`` over ``r``, so each row sums to 1.
    """
    import scipy.sparse as sp

    r = n_src / n_dst
    lo = np.arange(n_dst) * r
    hi = lo + r
    first = np.floor(lo).astype(np.int64)
    last = np.minimum(np.ceil(hi).astype(np.int64), n_src)  # exclusive
    counts = last - first
    rows = np.repeat(np.arange(n_dst), counts)
    starts = np.repeat(np.cumsum(counts) - counts, counts)  # each row's first entry
    cols = np.repeat(first, counts) + np.arange(counts.sum()) - starts
    w = (np.minimum(hi[rows], cols + 1) - np.maximum(lo[rows], cols)) / r
    keep = w > 0
    return sp.csr_matrix((w[keep], (rows[keep], cols[keep])), shape=(n_dst, n_src))


def render_strips(mesh: GradientMesh, scale: float | None = None, width: int | None = None,
                  max_memory: int = DEFAULT_MAX_MEMORY, wireframe: bool = False):
    """Render a mesh strip by strip, top to bottom, within a memory budget.

    Parameters
    ----------
    mesh : GradientMesh
    scale, width : optional
        As for :func:`render`.
    max_memory : int, optional
        Working-memory budget in bytes (the interpreter and libraries not
        counted).  Checked before any work.
    wireframe : bool, optional
        Overlay the mesh's edges and nodes (:func:`draw_wireframe`).

    Returns
    -------
    (height, width, iterator)
        The output size, and an iterator over ``(row0, strip)`` with
        ``strip (rows, width, k) float64``; the strips, stacked, are exactly
        :func:`render` (with the wireframe drawn in).

    Raises
    ------
    ValueError
        For a bad size, or if no strip fits in ``max_memory``: the message
        names the memory needed.
    """
    h, w = output_size(mesh, scale, width)
    plan = _Plan(mesh, h, w, max_memory)
    return h, w, _strips(mesh, plan, wireframe)


def _strips(mesh: GradientMesh, plan: _Plan, wireframe: bool):
    kernel = _Kernel(mesh)
    h, w = plan.height, plan.width
    if plan.area:
        ay = area_weights(plan.src_h, h)
        ax_t = area_weights(plan.src_w, w).T.tocsr()  # (src_w, w)
    for row0 in range(0, h, plan.rows):
        row1 = min(h, row0 + plan.rows)
        if plan.area:
            strip = _area_rows(kernel, plan, ay, ax_t, row0, row1)
        else:
            strip = kernel.rows(h, w, row0, row1)
        if wireframe:
            strip = _wireframe_rows(strip, mesh, h, w, row0)
        yield row0, strip


def _area_rows(kernel: _Kernel, plan: _Plan, ay, ax_t, row0: int, row1: int) -> np.ndarray:
    """Output rows ``[row0, row1)`` of an area-averaged render."""
    k, w = plan.k, plan.width
    block = ay[row0:row1]
    s0, s1 = int(block.indices.min()), int(block.indices.max()) + 1
    out = np.zeros((row1 - row0, w * k))
    for a in range(s0, s1, plan.src_rows):
        b = min(s1, a + plan.src_rows)
        src = kernel.rows(plan.src_h, plan.src_w, a, b)  # (rows, src_w, k)
        # Columns first: (src_w, rows * k) -> (w, rows * k), then rows.
        cols = ax_t.T @ src.transpose(1, 0, 2).reshape(plan.src_w, -1)
        cols = cols.reshape(w, b - a, k).transpose(1, 0, 2).reshape(b - a, w * k)
        out += block[:, a:b] @ cols
    return out.reshape(row1 - row0, w, k)


def render(mesh: GradientMesh, scale: float | None = None, width: int | None = None) -> np.ndarray:
    """Render a mesh.

    Parameters
    ----------
    mesh : GradientMesh
        Any valid mesh: faces with any number of corners, convex or not.
    scale : float, optional
        Output pixels per mesh pixel (default 1: the mesh's own size).
        Below 1 the output is area-averaged from the render at scale 1.
    width : int, optional
        Output width instead of a scale; the height keeps the aspect ratio.

    Returns
    -------
    (H, W, k) float64
        Interpolated colours, not clipped (clip before quantizing).  The
        whole image is in memory: use :func:`render_strips` or
        :func:`render_to_file` for outputs larger than RAM.
    """
    h, w = output_size(mesh, scale, width)
    plan = _Plan(mesh, h, w, max_memory=1 << 62)
    if not plan.area:
        return _Kernel(mesh).rows(h, w, 0, h)
    return np.concatenate([strip for _, strip in _strips(mesh, plan, False)])


def render_points(mesh: GradientMesh, scale: float | None = None,
                  width: int | None = None) -> np.ndarray:
    """The interpolant at each output pixel centre, one sample per pixel at any scale.

    The same as :func:`render` for scales >= 1; below 1 it is the aliased
    point-sampled image that :func:`render` area-averages away.
    """
    h, w = output_size(mesh, scale, width)
    return _Kernel(mesh).rows(h, w, 0, h)


def render_to_file(mesh: GradientMesh, path, scale: float | None = None, width: int | None = None,
                   bits: int = 8, wireframe: bool = False, max_memory: int = DEFAULT_MAX_MEMORY,
                   progress: bool = False) -> dict:
    """Render a mesh into an image file, strip by strip, within a memory budget.

    Parameters
    ----------
    mesh : GradientMesh
    path : str or os.PathLike
        ``.png``, ``.tif``/``.tiff`` or ``.exr``; written atomically.
    scale, width, wireframe, max_memory
        As for :func:`render_strips`.
    bits : {8, 16, 32}, optional
        As for :func:`gradmesh.io.write_image`: 8 and 16 clip to [0, 1],
        32 (float TIFF, EXR) keeps the values.
    progress : bool, optional
        Show a progress bar over the output rows.

    Returns
    -------
    dict
        ``height``, ``width``, ``strips``, ``peak_estimate`` (bytes) and
        ``clipped``: the fraction of samples outside [0, 1] (clipped when
        ``bits`` is 8 or 16).

    Raises
    ------
    ValueError
        As :func:`render_strips` (before any work, so nothing is written)
        and :func:`gradmesh.io.open_image`.
    """
    from .io import open_image

    h, w = output_size(mesh, scale, width)
    plan = _Plan(mesh, h, w, max_memory)
    bar = progress_bar(h, "render", "row", enabled=progress)
    outside = strips = 0
    try:
        with open_image(path, h, w, mesh.n_channels, bits) as out:
            for _, strip in _strips(mesh, plan, wireframe):
                outside += int(np.count_nonzero((strip < 0) | (strip > 1)))
                out.write(strip)
                strips += 1
                bar.update(strip.shape[0])
    finally:
        bar.close()
    return {"height": h, "width": w, "strips": strips, "peak_estimate": plan.peak,
            "clipped": outside / (h * w * mesh.n_channels)}


def draw_wireframe(image: np.ndarray, mesh: GradientMesh, color=None) -> np.ndarray:
    """Overlay the mesh's edges and nodes on a rendered image.

    Parameters
    ----------
    image : (H, W, k) float
        A render of ``mesh`` (any scale), values in [0, 1].
    mesh : GradientMesh
    color : sequence of float, optional
        Line colour per channel; default a contrasting magenta (white on gray).

    Returns
    -------
    (H, W, k) float64
        A copy, clipped to [0, 1], with anti-aliased edges and node dots drawn in.
    """
    h, w = image.shape[:2]
    return _wireframe_rows(image, mesh, h, w, 0, color)


def _wireframe_rows(strip: np.ndarray, mesh: GradientMesh, height: int, width: int, row0: int,
                    color=None) -> np.ndarray:
    """:func:`draw_wireframe` on rows ``[row0, row0 + len(strip))`` of a ``height x width`` render.

    Coverage is computed per pixel from its centre's distance to each edge
    and node (not by an incremental line walker, whose pixels move when a
    line is clipped to a strip), so stacked strips equal the whole image
    drawn at once, bit for bit.
    """
    rows, w, k = strip.shape
    sx, sy = width / mesh.width, height / mesh.height
    half = 0.5 * max(1, int(round(min(sx, sy) / 4)))  # half the line width, in pixels
    radius = max(1, int(round(0.75 * min(sx, sy))))
    pts = mesh.positions * [sx, sy]
    if color is None:
        color = {1: (1.0,), 2: (1.0, 1.0), 3: (1.0, 0.0, 1.0)}.get(k, (1.0, 0.0, 1.0, 1.0))
    col = np.array([float(c) for c in color[:k]])
    canvas = np.clip(strip, 0.0, 1.0).astype(np.float64)
    edges = mesh.edges()
    # Segments (edges, then the nodes as zero-length ones) with their reach.
    ps = np.concatenate([pts[edges[:, 0]], pts])
    qs = np.concatenate([pts[edges[:, 1]], pts])
    rs = np.concatenate([np.full(len(edges), half), np.full(len(pts), float(radius))])
    reach = rs + 1.0
    lo = np.floor(np.minimum(ps[:, 1], qs[:, 1]) - reach)
    hi = np.ceil(np.maximum(ps[:, 1], qs[:, 1]) + reach)
    for i in np.flatnonzero((hi > row0) & (lo < row0 + rows)):
        p, q, r = ps[i], qs[i], rs[i]
        c0 = max(0, int(np.floor(min(p[0], q[0]) - reach[i])))
        c1 = min(w, int(np.ceil(max(p[0], q[0]) + reach[i])))
        r0, r1 = max(row0, int(lo[i])), min(row0 + rows, int(hi[i]))
        if c1 <= c0 or r1 <= r0:
            continue
        y, x = np.mgrid[r0:r1, c0:c1] + 0.5
        d = q - p
        dd = float(d @ d)
        t = np.clip(((x - p[0]) * d[0] + (y - p[1]) * d[1]) / dd, 0.0, 1.0) if dd > 0 else 0.0
        dist = np.hypot(x - p[0] - t * d[0], y - p[1] - t * d[1])
        alpha = np.clip(r + 0.5 - dist, 0.0, 1.0)[..., None]
        view = canvas[r0 - row0:r1 - row0, c0:c1]
        view += alpha * (col - view)
    return canvas
