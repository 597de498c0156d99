"""Numba kernels of the rasterizer: per-pixel interpolation inside faces.

A mesh's faces reach the kernels as one :class:`FaceArrays` bundle, flat:
``corners[offsets[f]:offsets[f + 1]]`` are the corner positions of face f
(counter-clockwise in the shoelace sense), ``nodes`` the matching rows of
``colors`` and ``gradients`` (a node's, or a torn mesh's corner override,
see ``GradientMesh.corner_data``); ``tau, nrm, elen`` the per-corner edge
frames of ``edge_frames``, ``wcor`` the Wachspress corner weights.  One face
is a :class:`Face` of the same arrays' slices.  Pixel ``(r, c)`` is evaluated at
``((c + 0.5) / sx, (r + 0.5) / sy)``.
"""

from typing import NamedTuple

import numba
import numpy as np
from numba import njit

from .coords._cmv_kernels import cmv_node_weights_block, edge_frames
from ._scan import face_rows, polygon_spans_rows
from ._threads import in_threads
from .coords._polygon_kernels import (mean_value_point, wachspress_corners,
                                      wachspress_point)

from ._codes import INTERPOLANT_CODES

CMV, MV, WACHSPRESS = (INTERPOLANT_CODES[k] for k in ("cmv", "mv", "wachspress"))


class Face(NamedTuple):
    """One face: corner positions ``poly (n, 2)``, edge frames ``tau, nrm (n, 2)``,
    ``elen (n,)``, Wachspress corner weights ``wcor (n,)`` and node indices ``nodes (n,)``."""
    poly: np.ndarray
    tau: np.ndarray
    nrm: np.ndarray
    elen: np.ndarray
    wcor: np.ndarray
    nodes: np.ndarray


class FaceArrays(NamedTuple):
    """Every face of a mesh, flat (see the module docstring), with the node data
    ``colors (N, k)``, ``gradients (N, k, 2)`` and the interpolant's code ``kind``.
    Built by :func:`gradmesh.raster.face_arrays`."""
    kind: int
    corners: np.ndarray
    offsets: np.ndarray
    nodes: np.ndarray
    tau: np.ndarray
    nrm: np.ndarray
    elen: np.ndarray
    wcor: np.ndarray
    colors: np.ndarray
    gradients: np.ndarray


@njit(cache=True, error_model="numpy")
def face_geometry(kind, poly, nodes):
    """The :class:`Face` of corners ``poly`` (a new array) and node indices ``nodes``.

    Wachspress corner weights are computed only for ``kind == WACHSPRESS``
    (the other interpolants never read them).
    """
    tau, nrm, elen = edge_frames(poly)
    wcor = wachspress_corners(poly) if kind == WACHSPRESS else elen
    return Face(poly, tau, nrm, elen, wcor, nodes)


@njit(cache=True, error_model="numpy")
def face_frames(corners, offsets):
    """Edge frames of every face, flat like ``corners``."""
    total = corners.shape[0]
    tau = np.empty((total, 2))
    nrm = np.empty((total, 2))
    elen = np.empty(total)
    wcor = np.empty(total)
    for f in range(offsets.shape[0] - 1):
        lo, hi = offsets[f], offsets[f + 1]
        t, nn, e = edge_frames(corners[lo:hi])
        tau[lo:hi] = t
        nrm[lo:hi] = nn
        elen[lo:hi] = e
        wcor[lo:hi] = wachspress_corners(corners[lo:hi])
    return tau, nrm, elen, wcor


@njit(cache=True, error_model="numpy")
def make_scratch(maxn):
    """Per-thread scratch for ``value_only_point`` on faces of up to ``maxn`` corners."""
    return (np.empty(maxn), np.empty(maxn), np.empty((1, maxn)), np.empty(maxn),
            np.empty(maxn + 1), np.empty(maxn + 1))


@njit(cache=True, error_model="numpy")
def value_only_point(kind, face, colors, x, y, scratch, out):
    """Colour ``out (k,)`` at (x, y) in ``face`` by mean value or Wachspress coordinates.

    Node gradients play no part.
    """
    poly, wcor, nodes = face.poly, face.wcor, face.nodes
    ux, uy, w, s1, s2, s3 = scratch
    n = poly.shape[0]
    k = out.shape[0]
    if kind == MV:
        mean_value_point(poly, x, y, ux, uy, s1, s2, w, 0)
    else:
        wachspress_point(poly, wcor, x, y, ux, uy, s1, s2, s3, w, 0)
    for ch in range(k):
        out[ch] = 0.0
    for i in range(n):
        v = nodes[i]
        for ch in range(k):
            out[ch] += w[0, i] * colors[v, ch]


# Points per call of face_values: enough for the batched CMV kernel to pay
# off, small enough that the (CHUNK, n, 3) weights stay in cache.
CHUNK = 256


@njit(cache=True, error_model="numpy")
def face_values(kind, face, colors, gradients, xs, ys, scratch, wbuf, out):
    """Interpolated colours ``out[p] (k,)`` at ``(xs[p], ys[p])``, all in ``face``.

    CMV goes through the batched kernel (``wbuf`` is ``(>= m, n, 3)``
    scratch); MV and Wachspress point by point (``scratch`` from
    ``make_scratch``).
    """
    m = xs.shape[0]
    k = out.shape[1]
    if kind != CMV:
        for p in range(m):
            value_only_point(kind, face, colors, xs[p], ys[p], scratch, out[p])
        return
    n = face.poly.shape[0]
    nodes = face.nodes
    cmv_node_weights_block(face.poly, face.tau, face.nrm, face.elen, xs, ys, wbuf)
    for p in range(m):
        for ch in range(k):
            out[p, ch] = 0.0
        for i in range(n):
            v = nodes[i]
            for ch in range(k):
                out[p, ch] += (wbuf[p, i, 0] * colors[v, ch] + wbuf[p, i, 1] * gradients[v, ch, 0]
                               + wbuf[p, i, 2] * gradients[v, ch, 1])


@njit(cache=True, error_model="numpy", inline="always")
def _flush(fa, face, px, py, pix, m, scratch, wbuf, vals, out):
    face_values(fa.kind, face, fa.colors, fa.gradients, px[:m], py[:m], scratch, wbuf, vals)
    for p in range(m):
        for ch in range(out.shape[1]):
            out[pix[p], ch] = vals[p, ch]


def render_kernel(fa, sx, sy, row0, row1, width, out):
    """Interpolate the pixels of rows ``[row0, row1)`` of :class:`FaceArrays` ``fa``
    into ``out ((row1 - row0) * width, k)``.

    Each face's pixels come from
    the same scanline rule as the face map, so faces write disjoint pixels
    and run in parallel (each thread every T-th face, so that a strip's
    faces are shared out too); faces outside the strip are skipped before any
    allocation, the others' arrays are sliced once per face, and their
    pixels go to the batched kernel CHUNK at a time.  Pixels of no face are
    left as they are.  A strip's pixels are bit-identical to the same rows
    of a whole-image render.
    """
    nf = fa.offsets.shape[0] - 1
    threads = max(1, min(numba.get_num_threads(), nf))
    in_threads(_render_faces, np.argsort(np.arange(nf) % threads, kind="stable"), fa, sx, sy,
               row0, row1, width, out)


@njit(cache=True, error_model="numpy", nogil=True)
def _render_faces(faces, fa, sx, sy, row0, row1, width, out):
    for f in faces:
        lo, hi = fa.offsets[f], fa.offsets[f + 1]
        n = hi - lo
        poly = fa.corners[lo:hi]
        ys = poly[:, 1].copy()
        r0, r1 = face_rows(ys, sy, row0, row1)
        if r1 <= r0:
            continue
        face = Face(poly, fa.tau[lo:hi], fa.nrm[lo:hi], fa.elen[lo:hi], fa.wcor[lo:hi],
                    fa.nodes[lo:hi])
        spans = np.empty(((r1 - r0) * (n // 2 + 1), 3), np.int64)
        ns = polygon_spans_rows(poly[:, 0].copy(), ys, sx, sy, row0, row1, width, spans)
        scratch = make_scratch(n)
        px = np.empty(CHUNK)
        py = np.empty(CHUNK)
        pix = np.empty(CHUNK, np.int64)
        wbuf = np.empty((CHUNK, n, 3))
        vals = np.empty((CHUNK, out.shape[1]))
        m = 0
        for q in range(ns):
            r = spans[q, 0]
            y = (r + 0.5) / sy
            for col in range(spans[q, 1], spans[q, 2]):
                px[m] = (col + 0.5) / sx
                py[m] = y
                pix[m] = (r - row0) * width + col
                m += 1
                if m == CHUNK:
                    _flush(fa, face, px, py, pix, m, scratch, wbuf, vals, out)
                    m = 0
        if m > 0:
            _flush(fa, face, px, py, pix, m, scratch, wbuf, vals, out)
