"""Numba kernels of the least-squares fit: per-face normal equations.

The CMV render of a mesh at pixel p of face F is
``sum_i w_f f_i + w_x gx_i + w_y gy_i`` over the corners i of F, with the
weights of ``node_weights_from_coords``.  Per face, with ``W`` the
``(m, 3n)`` weights of its m pixels (column ``3i + a`` for corner i and
a in (value, d/dx, d/dy)) and ``b`` their ``(m, k)`` values, the kernels
return the local Gram matrix ``W^T W`` and right-hand sides ``W^T b``.  The
global system, with node j's unknowns at ``3j, 3j + 1, 3j + 2``, is their
sum, formed by scipy from these slots (see :mod:`gradmesh.fit`).

Faces are passed flat, as in the rasterizer: ``corners[offsets[f]:offsets[f +
1]]`` are the corner positions of face f (positive shoelace area).  Face f
owns ``gram[9 * goff[f]:9 * goff[f + 1]]`` (``goff`` the cumulative sums of
n^2) and ``rhs[3 * offsets[f]:3 * offsets[f + 1]]``; no two faces write the
same slot, so faces run in parallel without races and the result does not
depend on the number of threads.  Pixels are those of the scanline rule of
:mod:`gradmesh._scan`, at scale 1; images are ``(H * W, k)``, float32 or
float64, and all sums are in float64.  No validation here.
"""

import numpy as np
from numba import njit, prange

from ._scan import polygon_pixels, polygon_spans, span_capacity
from .coords._cmv_kernels import cmv_node_weights_block, edge_frames


@njit(cache=True, error_model="numpy")
def _face_pixels(poly, height, width):
    return polygon_pixels(poly[:, 0], poly[:, 1], 1.0, 1.0, height, width)


@njit(cache=True, error_model="numpy")
def _pixel_weights(poly, pix, width):
    """CMV node weights of the pixel centres ``pix`` (flat indices), shape ``(m, 3n)``."""
    n = poly.shape[0]
    m = pix.shape[0]
    tau, nrm, elen = edge_frames(poly)
    rows = pix // width
    xs = (pix - rows * width) + 0.5
    ys = rows + 0.5
    out = np.empty((m, n, 3))
    cmv_node_weights_block(poly, tau, nrm, elen, xs, ys, out)
    return out.reshape((m, 3 * n))


# Pixels per pass of the Gram kernel: each pass reads and writes the upper
# triangle of ``out`` once, so blocking cuts that traffic by this factor.
_GRAM_BLOCK = 8


@njit(cache=True, error_model="numpy")
def _gram(w, out):
    """``out (q, q) = w^T w`` for ``w (m, q)``: upper triangle summed, then mirrored.

    Pixels are taken ``_GRAM_BLOCK`` at a time, their products summed in
    pixel order before they are added to ``out`` (twice as fast as one pixel
    at a time; a BLAS call is faster alone but slower inside the threaded
    face loop).
    """
    m, q = w.shape
    out[:] = 0.0
    blk = np.zeros((_GRAM_BLOCK, q))
    b0, b1, b2, b3 = blk[0], blk[1], blk[2], blk[3]
    b4, b5, b6, b7 = blk[4], blk[5], blk[6], blk[7]
    for p0 in range(0, m, _GRAM_BLOCK):
        nb = min(_GRAM_BLOCK, m - p0)
        blk[:nb] = w[p0:p0 + nb]
        blk[nb:] = 0.0
        for u in range(q):
            a0, a1, a2, a3 = b0[u], b1[u], b2[u], b3[u]
            a4, a5, a6, a7 = b4[u], b5[u], b6[u], b7[u]
            row = out[u]
            for v in range(u, q):
                row[v] += (a0 * b0[v] + a1 * b1[v] + a2 * b2[v] + a3 * b3[v]
                           + a4 * b4[v] + a5 * b5[v] + a6 * b6[v] + a7 * b7[v])
    for u in range(q):
        for v in range(u):
            out[u, v] = out[v, u]


@njit(cache=True, error_model="numpy")
def _rhs(w, pix, img, out):
    """``out (q, k) = w^T img[pix]``."""
    out[:] = 0.0
    k = img.shape[1]
    for p in range(w.shape[0]):
        px = pix[p]
        for u in range(w.shape[1]):
            wu = w[p, u]
            for ch in range(k):
                out[u, ch] += wu * img[px, ch]


@njit(cache=True, error_model="numpy", parallel=True)
def face_normal_equations(corners, offsets, goff, order, img, height, width, gram, rhs):
    """Local Gram matrices and right-hand sides of every face, from its own pixels.

    Faces are visited in ``order`` (a permutation: see
    :func:`gradmesh._threads.balanced_order`).
    """
    for i in prange(order.shape[0]):
        f = order[i]
        lo = offsets[f]
        hi = offsets[f + 1]
        q = 3 * (hi - lo)
        poly = corners[lo:hi]
        pix = _face_pixels(poly, height, width)
        w = _pixel_weights(poly, pix, width)
        _gram(w, gram[9 * goff[f]:9 * goff[f + 1]].reshape((q, q)))
        _rhs(w, pix, img, rhs[3 * lo:3 * hi])


# Regular grids: the weights of a pixel depend only on its offset from its
# cell, so cells that are integer translates of each other (same size, same
# sub-pixel phase) share them.  The caller groups cells into such templates;
# the weights and Gram matrix are computed once per template, and only the
# right-hand sides per cell.

@njit(cache=True, error_model="numpy", parallel=True)
def pixel_boxes(corners, offsets, height, width):
    """``(F, 4)`` rows ``(first row, rows, first col, cols)`` of each face's pixels.

    Meaningful for axis-aligned rectangles, whose spans all cover the same
    columns; zeros for a face that covers no pixel.
    """
    nf = offsets.shape[0] - 1
    out = np.zeros((nf, 4), np.int64)
    for f in prange(nf):
        poly = corners[offsets[f]:offsets[f + 1]]
        ys = poly[:, 1]
        spans = np.empty((span_capacity(ys, poly.shape[0], 1.0), 3), np.int64)
        k = polygon_spans(poly[:, 0], ys, 1.0, 1.0, height, width, spans)
        if k > 0:
            out[f, 0] = spans[0, 0]
            out[f, 1] = k
            out[f, 2] = spans[0, 1]
            out[f, 3] = spans[0, 2] - spans[0, 1]
    return out


@njit(cache=True, error_model="numpy", parallel=True)
def template_weights(corners, offsets, rep, woff, height, width, weights, gram):
    """Weights ``weights[woff[t]:woff[t + 1]] (m_t, 3n)`` and Gram matrix
    ``gram[t] (3n, 3n)`` of each template t, from its representative face ``rep[t]``."""
    for t in prange(rep.shape[0]):
        f = rep[t]
        poly = corners[offsets[f]:offsets[f + 1]]
        pix = _face_pixels(poly, height, width)
        w = _pixel_weights(poly, pix, width)
        weights[woff[t]:woff[t + 1]] = w
        _gram(w, gram[t])


@njit(cache=True, error_model="numpy", parallel=True)
def template_rhs(corners, offsets, faces, template, weights, woff, img, height, width, rhs):
    """Right-hand sides of ``faces`` from the weights of their templates.

    ``template[i]`` is the template of ``faces[i]``, an index into ``woff``;
    each face's pixels come in the same row-major order as its template's.
    """
    for i in prange(faces.shape[0]):
        f = faces[i]
        t = template[i]
        lo = offsets[f]
        hi = offsets[f + 1]
        pix = _face_pixels(corners[lo:hi], height, width)
        _rhs(weights[woff[t]:woff[t + 1]], pix, img, rhs[3 * lo:3 * hi])


@njit(cache=True, error_model="numpy")
def gram_triplets(nodes, offsets, goff, rows, cols):
    """Global row and column of every local Gram entry (same layout as ``gram``)."""
    for f in range(offsets.shape[0] - 1):
        lo = offsets[f]
        q = 3 * (offsets[f + 1] - lo)
        base = 9 * goff[f]
        for u in range(q):
            gu = 3 * nodes[lo + u // 3] + u % 3
            for v in range(q):
                rows[base + u * q + v] = gu
                cols[base + u * q + v] = 3 * nodes[lo + v // 3] + v % 3


@njit(cache=True, error_model="numpy")
def scatter_rhs(nodes, rhs, out):
    """Sum local right-hand sides ``rhs (3 * len(nodes), k)`` into ``out (3N, k)``.

    Serial, in face order, so the sums are reproducible.
    """
    for c in range(nodes.shape[0]):
        for a in range(3):
            out[3 * nodes[c] + a] += rhs[3 * c + a]


# ----------------------------------------------------------------------
# The normal equations as 3x3 blocks per node pair, and their CG solve.

@njit(cache=True, error_model="numpy")
def assemble_blocks(nodes, offsets, goff, local_gram, indptr, indices, out):
    """Sum every face's local Gram matrix into the blocks ``out (nnzb, 3, 3)``.

    Block row i of the node-pair pattern ``indptr, indices`` (CSR over
    nodes, columns sorted) holds the node pairs (i, j) that share a face.
    Serial, in face order, so the sums are reproducible.
    """
    out[:] = 0.0
    for f in range(offsets.shape[0] - 1):
        lo = offsets[f]
        n = offsets[f + 1] - lo
        q = 3 * n
        base = 9 * goff[f]
        for a in range(n):
            i = nodes[lo + a]
            row = indices[indptr[i]:indptr[i + 1]]
            for b in range(n):
                j = nodes[lo + b]
                s = indptr[i] + np.searchsorted(row, j)
                for p in range(3):
                    for r in range(3):
                        out[s, p, r] += local_gram[base + (3 * a + p) * q + 3 * b + r]


@njit(cache=True, error_model="numpy", parallel=True)
def block_matvec(indptr, indices, data, x, out):
    """``out = A x`` for the block matrix A, ``x, out (N, 3, k)``; each row in a fixed order."""
    n = indptr.shape[0] - 1
    k = x.shape[2]
    for i in prange(n):
        for p in range(3):
            for c in range(k):
                out[i, p, c] = 0.0
        for s in range(indptr[i], indptr[i + 1]):
            j = indices[s]
            for p in range(3):
                for r in range(3):
                    a = data[s, p, r]
                    for c in range(k):
                        out[i, p, c] += a * x[j, r, c]


@njit(cache=True, error_model="numpy", parallel=True)
def block_apply(blocks, x, out):
    """``out[i] = blocks[i] @ x[i]`` for ``blocks (N, 3, 3)``, ``x, out (N, 3, k)``."""
    for i in prange(x.shape[0]):
        for p in range(3):
            for c in range(x.shape[2]):
                s = 0.0
                for r in range(3):
                    s += blocks[i, p, r] * x[i, r, c]
                out[i, p, c] = s


@njit(cache=True, error_model="numpy")
def column_dots(a, b):
    """Per-channel dot products of ``a, b (N, 3, k)``, summed serially (reproducible)."""
    k = a.shape[2]
    out = np.zeros(k)
    for i in range(a.shape[0]):
        for p in range(3):
            for c in range(k):
                out[c] += a[i, p, c] * b[i, p, c]
    return out


@njit(cache=True, error_model="numpy")
def face_pairs(nodes, offsets, goff, n_nodes, out):
    """Keys ``i * n_nodes + j`` of every corner pair (i, j) of every face, ``out (goff[-1],)``."""
    for f in range(offsets.shape[0] - 1):
        lo = offsets[f]
        n = offsets[f + 1] - lo
        base = goff[f]
        for a in range(n):
            for b in range(n):
                out[base + a * n + b] = nodes[lo + a] * n_nodes + nodes[lo + b]
