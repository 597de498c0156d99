"""Numba kernels of the least-squares fit: per-face normal equations.

The CMV render of a mesh at pixel p of face F is
``sum_i w_f f_i + w_x gx_i + w_y gy_i`` over the corners i of F, with the
weights of ``node_weights_from_coords``.  Per face, with ``W`` the
``(m, 3n)`` weights of its m pixels (column ``3i + a`` for corner i and
a in (value, d/dx, d/dy)) and ``b`` their ``(m, k)`` values, the kernels
return the local Gram matrix ``W^T W`` and right-hand sides ``W^T b``.  The
global system, with node j's unknowns at ``3j, 3j + 1, 3j + 2``, is their
sum, formed as 3x3 blocks per node pair (``assemble_blocks``) and solved by
the conjugate-gradient kernels at the end (see :mod:`gradmesh.fit`).

Faces are passed flat, as in the rasterizer: ``corners[offsets[f]:offsets[f +
1]]`` are the corner positions of face f (positive shoelace area).  Face f
owns ``gram[9 * goff[f]:9 * goff[f + 1]]`` (``goff`` the cumulative sums of
n^2) and ``rhs[3 * offsets[f]:3 * offsets[f + 1]]``; no two faces write the
same slot, so faces run in parallel without races and the result does not
depend on the number of threads.  Pixels are those of the scanline rule of
:mod:`gradmesh._scan`, at scale 1; images are ``(H * W, k)``, float32 or
float64, and all sums are in float64.  No validation here.
"""

import math

import numpy as np
from numba import njit, prange

from ._scan import polygon_pixels, polygon_spans, span_capacity
from ._sort import sort_ints
from ._threads import in_threads
from .coords._cmv_kernels import cmv_node_weights_block, edge_frames


@njit(cache=True, error_model="numpy")
def _face_pixels(poly, height, width):
    # Contiguous copies of the columns: the scanline kernels are then the
    # ones the simplifier compiled ('C' arrays), not a second set for views.
    return polygon_pixels(poly[:, 0].copy(), poly[:, 1].copy(), 1.0, 1.0, height, width)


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
    face loop), and rows four at a time, so each loaded pixel value serves
    four rows (1.4x faster, same sums).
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
        u = 0
        while u + 4 <= q:
            a0, a1, a2, a3 = b0[u], b1[u], b2[u], b3[u]
            a4, a5, a6, a7 = b4[u], b5[u], b6[u], b7[u]
            c0, c1, c2, c3 = b0[u + 1], b1[u + 1], b2[u + 1], b3[u + 1]
            c4, c5, c6, c7 = b4[u + 1], b5[u + 1], b6[u + 1], b7[u + 1]
            d0, d1, d2, d3 = b0[u + 2], b1[u + 2], b2[u + 2], b3[u + 2]
            d4, d5, d6, d7 = b4[u + 2], b5[u + 2], b6[u + 2], b7[u + 2]
            e0, e1, e2, e3 = b0[u + 3], b1[u + 3], b2[u + 3], b3[u + 3]
            e4, e5, e6, e7 = b4[u + 3], b5[u + 3], b6[u + 3], b7[u + 3]
            r0, r1, r2, r3 = out[u], out[u + 1], out[u + 2], out[u + 3]
            # From v = u: rows u + 1.. also sum a few entries left of the
            # diagonal, which the mirroring overwrites.
            for v in range(u, q):
                x0, x1, x2, x3 = b0[v], b1[v], b2[v], b3[v]
                x4, x5, x6, x7 = b4[v], b5[v], b6[v], b7[v]
                r0[v] += (a0 * x0 + a1 * x1 + a2 * x2 + a3 * x3
                          + a4 * x4 + a5 * x5 + a6 * x6 + a7 * x7)
                r1[v] += (c0 * x0 + c1 * x1 + c2 * x2 + c3 * x3
                          + c4 * x4 + c5 * x5 + c6 * x6 + c7 * x7)
                r2[v] += (d0 * x0 + d1 * x1 + d2 * x2 + d3 * x3
                          + d4 * x4 + d5 * x5 + d6 * x6 + d7 * x7)
                r3[v] += (e0 * x0 + e1 * x1 + e2 * x2 + e3 * x3
                          + e4 * x4 + e5 * x5 + e6 * x6 + e7 * x7)
            u += 4
        while u < q:
            a0, a1, a2, a3 = b0[u], b1[u], b2[u], b3[u]
            a4, a5, a6, a7 = b4[u], b5[u], b6[u], b7[u]
            row = out[u]
            for v in range(u, q):
                row[v] += (a0 * b0[v] + a1 * b1[v] + a2 * b2[v] + a3 * b3[v]
                           + a4 * b4[v] + a5 * b5[v] + a6 * b6[v] + a7 * b7[v])
            u += 1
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


def face_normal_equations(corners, offsets, goff, order, img, height, width, gram, rhs, sq):
    """Local Gram matrices, right-hand sides and sums of squared values ``sq (F, k)`` of
    every face, from its own pixels.

    Faces are visited in ``order`` (a permutation: see
    :func:`gradmesh._threads.balanced_order`), split between threads.
    """
    in_threads(_face_normal_equations, order, corners, offsets, goff, img, height, width, gram,
               rhs, sq)


@njit(cache=True, error_model="numpy", nogil=True)
def _face_normal_equations(order, corners, offsets, goff, img, height, width, gram, rhs, sq):
    for i in range(order.shape[0]):
        f = order[i]
        lo = offsets[f]
        hi = offsets[f + 1]
        q = 3 * (hi - lo)
        poly = corners[lo:hi]
        pix = _face_pixels(poly, height, width)
        w = _pixel_weights(poly, pix, width)
        _gram(w, gram[9 * goff[f]:9 * goff[f + 1]].reshape((q, q)))
        _rhs(w, pix, img, rhs[3 * lo:3 * hi])
        sq[f] = 0.0
        for p in range(pix.shape[0]):
            for ch in range(img.shape[1]):
                v = np.float64(img[pix[p], ch])  # a float32 square would round to float32
                sq[f, ch] += v * v


@njit(cache=True, error_model="numpy")
def face_residuals(nodes, offsets, goff, gram, rhs, sq, u, out, scale):
    """Squared residual of every face's pixels under the node data ``u (S, 3, k)``.

    Face f's local system (``W`` its pixels' weights, ``b`` their values) gives
    ``|b - W x|^2 = b'b - 2 x'(W'b) + x'(W'W)x`` per channel, ``x`` the data of
    its corners (unknown ``nodes[c]`` at corner c).  ``out[f]`` is its sum over
    the channels; ``scale[f]`` that of ``b'b + x'(W'W)x``, the size of the
    terms that cancel (the rounding error is a small multiple of the machine
    epsilon times it).
    """
    k = u.shape[2]
    for f in range(offsets.shape[0] - 1):
        lo = offsets[f]
        hi = offsets[f + 1]
        q = 3 * (hi - lo)
        g = gram[9 * goff[f]:9 * goff[f + 1]].reshape((q, q))
        x = np.empty((q, k))
        for c in range(hi - lo):
            for a in range(3):
                for ch in range(k):
                    x[3 * c + a, ch] = u[nodes[lo + c], a, ch]
        total = 0.0
        size = 0.0
        for ch in range(k):
            quad = 0.0
            lin = 0.0
            for i in range(q):
                gx = 0.0
                for j in range(q):
                    gx += g[i, j] * x[j, ch]
                quad += x[i, ch] * gx
                lin += x[i, ch] * rhs[3 * lo + i, ch]
            total += sq[f, ch] - 2.0 * lin + quad
            size += sq[f, ch] + abs(quad)
        out[f] = total
        scale[f] = size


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
        ys = poly[:, 1].copy()  # contiguous, as in _face_pixels
        spans = np.empty((span_capacity(ys, poly.shape[0], 1.0), 3), np.int64)
        k = polygon_spans(poly[:, 0].copy(), ys, 1.0, 1.0, height, width, spans)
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
def template_rhs(offsets, box, faces, template, weights, woff, img, width, rhs):
    """Right-hand sides of ``faces`` from the weights of their templates.

    ``template[i]`` is the template of ``faces[i]``, an index into ``woff``;
    each face's pixels are its ``pixel_boxes`` box, in the row-major order of
    its template's.
    """
    for i in prange(faces.shape[0]):
        f = faces[i]
        t = template[i]
        r0, nr, c0, nc = box[f, 0], box[f, 1], box[f, 2], box[f, 3]
        pix = np.empty(nr * nc, np.int64)
        for a in range(nr):
            for b in range(nc):
                pix[a * nc + b] = (r0 + a) * width + c0 + b
        _rhs(weights[woff[t]:woff[t + 1]], pix, img, rhs[3 * offsets[f]:3 * offsets[f + 1]])


# ----------------------------------------------------------------------
# The global normal equations as 3x3 blocks per node pair.  Every global
# entry is owned by one node row, and each row sums its faces' slots in
# ascending face order, so rows run in parallel and the sums are the same
# whatever the number of threads.

@njit(cache=True, error_model="numpy")
def node_corners(nodes, n_nodes):
    """CSR over nodes of the flat corners (indices into ``nodes``) that are that
    node: ``ptr (N + 1,)`` and ``corner (C,)``, ascending, so in face order."""
    ptr = np.zeros(n_nodes + 1, np.int64)
    for c in range(nodes.shape[0]):
        ptr[nodes[c] + 1] += 1
    for i in range(n_nodes):
        ptr[i + 1] += ptr[i]
    fill = ptr[:-1].copy()
    corner = np.empty(nodes.shape[0], np.int64)
    for c in range(nodes.shape[0]):
        corner[fill[nodes[c]]] = c
        fill[nodes[c]] += 1
    return ptr, corner


@njit(cache=True, error_model="numpy")
def corner_faces(offsets):
    """The face of every flat corner."""
    face = np.empty(offsets[-1], np.int64)
    for f in range(offsets.shape[0] - 1):
        face[offsets[f]:offsets[f + 1]] = f
    return face


@njit(cache=True, error_model="numpy")
def _neighbours(nodes, offsets, face_of, ptr, corner, i):
    """The sorted distinct nodes that share a face with node i (i included)."""
    m = 0
    for s in range(ptr[i], ptr[i + 1]):
        f = face_of[corner[s]]
        m += offsets[f + 1] - offsets[f]
    buf = np.empty(m, np.int64)
    m = 0
    for s in range(ptr[i], ptr[i + 1]):
        f = face_of[corner[s]]
        for c in range(offsets[f], offsets[f + 1]):
            buf[m] = nodes[c]
            m += 1
    sort_ints(buf)
    u = 0
    for t in range(m):
        if t == 0 or buf[t] != buf[u - 1]:
            buf[u] = buf[t]
            u += 1
    return buf[:u]


def block_pattern(nodes, offsets, face_of, ptr, corner):
    """Node-pair pattern ``(indptr, indices)``: CSR over nodes, row i the sorted
    nodes sharing a face with i."""
    n = ptr.shape[0] - 1
    rows = np.arange(n)
    indptr = np.zeros(n + 1, np.int64)
    in_threads(_pattern_counts, rows, nodes, offsets, face_of, ptr, corner, indptr)
    np.cumsum(indptr, out=indptr)
    indices = np.empty(indptr[n], np.int64)
    in_threads(_pattern_rows, rows, nodes, offsets, face_of, ptr, corner, indptr, indices)
    return indptr, indices


@njit(cache=True, error_model="numpy", nogil=True)
def _pattern_counts(rows, nodes, offsets, face_of, ptr, corner, indptr):
    for i in rows:
        indptr[i + 1] = _neighbours(nodes, offsets, face_of, ptr, corner, i).shape[0]


@njit(cache=True, error_model="numpy", nogil=True)
def _pattern_rows(rows, nodes, offsets, face_of, ptr, corner, indptr, indices):
    for i in rows:
        indices[indptr[i]:indptr[i + 1]] = _neighbours(nodes, offsets, face_of, ptr, corner, i)


def assemble_blocks(nodes, offsets, face_of, ptr, corner, gram, gram_off, indptr, indices,
                    out):
    """Sum the local Gram matrices into the blocks ``out (nnzb, 3, 3)``.

    Face f's ``(3n, 3n)`` local matrix is ``gram[gram_off[f]:gram_off[f] + 9 n^2]``
    (faces may share one: a regular grid's templates).
    """
    in_threads(_assemble_rows, np.arange(indptr.shape[0] - 1), nodes, offsets, face_of, ptr,
               corner, gram, gram_off, indptr, indices, out)


@njit(cache=True, error_model="numpy", nogil=True)
def _assemble_rows(rows, nodes, offsets, face_of, ptr, corner, gram, gram_off, indptr, indices,
                   out):
    for i in rows:
        r0 = indptr[i]
        row = indices[r0:indptr[i + 1]]
        out[r0:indptr[i + 1]] = 0.0
        for s in range(ptr[i], ptr[i + 1]):
            c = corner[s]
            f = face_of[c]
            lo = offsets[f]
            n = offsets[f + 1] - lo
            q = 3 * n
            top = gram_off[f] + 3 * (c - lo) * q
            for b in range(n):
                t = r0 + np.searchsorted(row, nodes[lo + b])
                for p in range(3):
                    for r in range(3):
                        out[t, p, r] += gram[top + p * q + 3 * b + r]


def scatter_rhs(ptr, corner, rhs, out):
    """Sum local right-hand sides ``rhs (3C, k)`` into ``out (3N, k)``, in face order."""
    in_threads(_scatter_rows, np.arange(ptr.shape[0] - 1), ptr, corner, rhs, out)


@njit(cache=True, error_model="numpy", nogil=True)
def _scatter_rows(rows, ptr, corner, rhs, out):
    k = out.shape[1]
    for i in rows:
        for a in range(3):
            for ch in range(k):
                s = 0.0
                for t in range(ptr[i], ptr[i + 1]):
                    s += rhs[3 * corner[t] + a, ch]
                out[3 * i + a, ch] = s


# ----------------------------------------------------------------------
# Conjugate gradients on the block system, vectors ``(N, 3, k)``.  Dot
# products are summed per fixed chunk of nodes, then over the chunks in
# order: reproducible whatever the number of threads.

_CHUNK = 512


@njit(cache=True, error_model="numpy")
def _chunks(n):
    return (n + _CHUNK - 1) // _CHUNK


@njit(cache=True, error_model="numpy")
def _total(part):
    out = np.zeros(part.shape[1])
    for ch in range(part.shape[0]):
        out += part[ch]
    return out


@njit(cache=True, error_model="numpy")
def diagonal_slots(indptr, indices):
    """The slot of block (i, i) in every row."""
    n = indptr.shape[0] - 1
    out = np.empty(n, np.int64)
    for i in range(n):
        out[i] = indptr[i] + np.searchsorted(indices[indptr[i]:indptr[i + 1]], i)
    return out


@njit(cache=True, error_model="numpy", parallel=True)
def scale_blocks(indptr, indices, blocks, scale, extra):
    """In place: ``blocks[(i, j)] = S_i blocks[(i, j)] S_j`` with ``S = diag(scale)``,
    plus ``extra`` on the diagonal of the (i, i) blocks."""
    for i in prange(indptr.shape[0] - 1):
        for s in range(indptr[i], indptr[i + 1]):
            j = indices[s]
            for p in range(3):
                for r in range(3):
                    blocks[s, p, r] *= scale[3 * i + p] * scale[3 * j + r]
            if j == i:
                for p in range(3):
                    blocks[s, p, p] += extra[3 * i + p]


@njit(cache=True, error_model="numpy", parallel=True)
def dots(a, b):
    """Per-channel dot products of ``a, b (N, 3, k)``."""
    n, _, k = a.shape
    part = np.zeros((_chunks(n), k))
    for ch in prange(part.shape[0]):
        for i in range(ch * _CHUNK, min(n, (ch + 1) * _CHUNK)):
            for p in range(3):
                for c in range(k):
                    part[ch, c] += a[i, p, c] * b[i, p, c]
    return _total(part)


@njit(cache=True, error_model="numpy", parallel=True)
def matvec(indptr, indices, a, x, out):
    """``out = A x``."""
    n, _, k = x.shape
    for ch in prange(_chunks(n)):
        for i in range(ch * _CHUNK, min(n, (ch + 1) * _CHUNK)):
            for p in range(3):
                for c in range(k):
                    out[i, p, c] = 0.0
            for s in range(indptr[i], indptr[i + 1]):
                j = indices[s]
                for p in range(3):
                    for r in range(3):
                        for c in range(k):
                            out[i, p, c] += a[s, p, r] * x[j, r, c]


@njit(cache=True, error_model="numpy", parallel=True)
def cg_step(indptr, indices, a, z, beta, p, q, x, alpha):
    """One fused pass of CG: ``x += alpha p``, then ``p = z + beta p`` and
    ``q = A z + beta q`` (which is ``A p``); returns ``p . q`` per channel.

    Channels go in threes with scalar accumulators (twice as fast as a loop
    over an accumulator array), the rest one at a time.
    """
    n, _, k = z.shape
    part = np.zeros((_chunks(n), k))
    for ch in prange(part.shape[0]):
        for i in range(ch * _CHUNK, min(n, (ch + 1) * _CHUNK)):
            s0 = indptr[i]
            s1 = indptr[i + 1]
            c = 0
            while c < k:
                if c + 3 <= k:
                    a00 = a01 = a02 = a10 = a11 = a12 = a20 = a21 = a22 = 0.0
                    for s in range(s0, s1):
                        j = indices[s]
                        z00 = z[j, 0, c]
                        z01 = z[j, 0, c + 1]
                        z02 = z[j, 0, c + 2]
                        z10 = z[j, 1, c]
                        z11 = z[j, 1, c + 1]
                        z12 = z[j, 1, c + 2]
                        z20 = z[j, 2, c]
                        z21 = z[j, 2, c + 1]
                        z22 = z[j, 2, c + 2]
                        m0, m1, m2 = a[s, 0, 0], a[s, 0, 1], a[s, 0, 2]
                        a00 += m0 * z00 + m1 * z10 + m2 * z20
                        a01 += m0 * z01 + m1 * z11 + m2 * z21
                        a02 += m0 * z02 + m1 * z12 + m2 * z22
                        m0, m1, m2 = a[s, 1, 0], a[s, 1, 1], a[s, 1, 2]
                        a10 += m0 * z00 + m1 * z10 + m2 * z20
                        a11 += m0 * z01 + m1 * z11 + m2 * z21
                        a12 += m0 * z02 + m1 * z12 + m2 * z22
                        m0, m1, m2 = a[s, 2, 0], a[s, 2, 1], a[s, 2, 2]
                        a20 += m0 * z00 + m1 * z10 + m2 * z20
                        a21 += m0 * z01 + m1 * z11 + m2 * z21
                        a22 += m0 * z02 + m1 * z12 + m2 * z22
                    _step_entry(i, 0, c, a00, z, beta, p, q, x, alpha, part[ch])
                    _step_entry(i, 0, c + 1, a01, z, beta, p, q, x, alpha, part[ch])
                    _step_entry(i, 0, c + 2, a02, z, beta, p, q, x, alpha, part[ch])
                    _step_entry(i, 1, c, a10, z, beta, p, q, x, alpha, part[ch])
                    _step_entry(i, 1, c + 1, a11, z, beta, p, q, x, alpha, part[ch])
                    _step_entry(i, 1, c + 2, a12, z, beta, p, q, x, alpha, part[ch])
                    _step_entry(i, 2, c, a20, z, beta, p, q, x, alpha, part[ch])
                    _step_entry(i, 2, c + 1, a21, z, beta, p, q, x, alpha, part[ch])
                    _step_entry(i, 2, c + 2, a22, z, beta, p, q, x, alpha, part[ch])
                    c += 3
                else:
                    a0 = a1 = a2 = 0.0
                    for s in range(s0, s1):
                        j = indices[s]
                        z0 = z[j, 0, c]
                        z1 = z[j, 1, c]
                        z2 = z[j, 2, c]
                        a0 += a[s, 0, 0] * z0 + a[s, 0, 1] * z1 + a[s, 0, 2] * z2
                        a1 += a[s, 1, 0] * z0 + a[s, 1, 1] * z1 + a[s, 1, 2] * z2
                        a2 += a[s, 2, 0] * z0 + a[s, 2, 1] * z1 + a[s, 2, 2] * z2
                    _step_entry(i, 0, c, a0, z, beta, p, q, x, alpha, part[ch])
                    _step_entry(i, 1, c, a1, z, beta, p, q, x, alpha, part[ch])
                    _step_entry(i, 2, c, a2, z, beta, p, q, x, alpha, part[ch])
                    c += 1
    return _total(part)


@njit(cache=True, error_model="numpy", inline="always")
def _step_entry(i, a, c, az, z, beta, p, q, x, alpha, part):
    pv = p[i, a, c]
    x[i, a, c] += alpha[c] * pv
    pv = z[i, a, c] + beta[c] * pv
    qv = az + beta[c] * q[i, a, c]
    p[i, a, c] = pv
    q[i, a, c] = qv
    part[c] += pv * qv


@njit(cache=True, error_model="numpy", parallel=True)
def cg_residual(r, q, alpha):
    """``r -= alpha q``; returns ``r . r`` per channel."""
    n, _, k = r.shape
    part = np.zeros((_chunks(n), k))
    for ch in prange(part.shape[0]):
        for i in range(ch * _CHUNK, min(n, (ch + 1) * _CHUNK)):
            for a in range(3):
                for c in range(k):
                    v = r[i, a, c] - alpha[c] * q[i, a, c]
                    r[i, a, c] = v
                    part[ch, c] += v * v
    return _total(part)


# The preconditioner: additive Schwarz over the faces, ``z = sum_f R_f^T
# A_f^-1 R_f r`` with A_f the principal submatrix of the face's corners'
# unknowns.  Face f's inverse is ``inv[inv_off[f]:]`` (faces with equal
# local systems may share one).

@njit(cache=True, error_model="numpy")
def _spd_inverse(a, out):
    """``out = a^-1`` for a symmetric positive definite ``a`` by Cholesky, exactly
    symmetric; False if a pivot is not positive."""
    q = a.shape[0]
    low = np.zeros((q, q))
    for j in range(q):
        d = a[j, j]
        for t in range(j):
            d -= low[j, t] * low[j, t]
        if not d > 0.0:
            return False
        low[j, j] = math.sqrt(d)
        for i in range(j + 1, q):
            v = a[i, j]
            for t in range(j):
                v -= low[i, t] * low[j, t]
            low[i, j] = v / low[j, j]
    # m = low^-1 (lower triangular), then a^-1 = m^T m.
    m = np.zeros((q, q))
    for c in range(q):
        m[c, c] = 1.0 / low[c, c]
        for i in range(c + 1, q):
            v = 0.0
            for t in range(c, i):
                v -= low[i, t] * m[t, c]
            m[i, c] = v / low[i, i]
    for u in range(q):
        for v in range(u, q):
            acc = 0.0
            for t in range(v, q):
                acc += m[t, u] * m[t, v]
            out[u, v] = acc
            out[v, u] = acc
    return True


@njit(cache=True, error_model="numpy", parallel=True)
def face_inverses(nodes, offsets, faces, inv_off, indptr, indices, a, inv):
    """The inverse local systems of ``faces`` into ``inv``; False if one is not
    positive definite."""
    ok = np.ones(faces.shape[0], np.bool_)
    for t in prange(faces.shape[0]):
        f = faces[t]
        lo = offsets[f]
        n = offsets[f + 1] - lo
        q = 3 * n
        sub = np.empty((q, q))
        for u in range(n):
            i = nodes[lo + u]
            row = indices[indptr[i]:indptr[i + 1]]
            for v in range(n):
                s = indptr[i] + np.searchsorted(row, nodes[lo + v])
                for p in range(3):
                    for r in range(3):
                        sub[3 * u + p, 3 * v + r] = a[s, p, r]
        ok[t] = _spd_inverse(sub, inv[inv_off[f]:inv_off[f] + q * q].reshape((q, q)))
    return ok.all()


@njit(cache=True, error_model="numpy", parallel=True)
def schwarz(nodes, offsets, face_of, ptr, corner, inv, inv_off, r, z):
    """``z = M r`` for the Schwarz preconditioner M, node by node (each node
    sums its rows of its faces' corrections, in face order); returns
    ``r . z`` per channel.  Channels in threes as in ``cg_step``."""
    n, _, k = r.shape
    part = np.zeros((_chunks(n), k))
    for ch in prange(part.shape[0]):
        for i in range(ch * _CHUNK, min(n, (ch + 1) * _CHUNK)):
            c = 0
            while c < k:
                if c + 3 <= k:
                    a00 = a01 = a02 = a10 = a11 = a12 = a20 = a21 = a22 = 0.0
                    for t in range(ptr[i], ptr[i + 1]):
                        f = face_of[corner[t]]
                        lo = offsets[f]
                        q = 3 * (offsets[f + 1] - lo)
                        row = inv_off[f] + 3 * (corner[t] - lo) * q
                        for b in range(q // 3):
                            j = nodes[lo + b]
                            for e in range(3):
                                w0 = inv[row + 3 * b + e]
                                w1 = inv[row + q + 3 * b + e]
                                w2 = inv[row + 2 * q + 3 * b + e]
                                x0 = r[j, e, c]
                                x1 = r[j, e, c + 1]
                                x2 = r[j, e, c + 2]
                                a00 += w0 * x0
                                a01 += w0 * x1
                                a02 += w0 * x2
                                a10 += w1 * x0
                                a11 += w1 * x1
                                a12 += w1 * x2
                                a20 += w2 * x0
                                a21 += w2 * x1
                                a22 += w2 * x2
                    _precond_entry(i, 0, c, a00, r, z, part[ch])
                    _precond_entry(i, 0, c + 1, a01, r, z, part[ch])
                    _precond_entry(i, 0, c + 2, a02, r, z, part[ch])
                    _precond_entry(i, 1, c, a10, r, z, part[ch])
                    _precond_entry(i, 1, c + 1, a11, r, z, part[ch])
                    _precond_entry(i, 1, c + 2, a12, r, z, part[ch])
                    _precond_entry(i, 2, c, a20, r, z, part[ch])
                    _precond_entry(i, 2, c + 1, a21, r, z, part[ch])
                    _precond_entry(i, 2, c + 2, a22, r, z, part[ch])
                    c += 3
                else:
                    a0 = a1 = a2 = 0.0
                    for t in range(ptr[i], ptr[i + 1]):
                        f = face_of[corner[t]]
                        lo = offsets[f]
                        q = 3 * (offsets[f + 1] - lo)
                        row = inv_off[f] + 3 * (corner[t] - lo) * q
                        for b in range(q // 3):
                            j = nodes[lo + b]
                            for e in range(3):
                                x0 = r[j, e, c]
                                a0 += inv[row + 3 * b + e] * x0
                                a1 += inv[row + q + 3 * b + e] * x0
                                a2 += inv[row + 2 * q + 3 * b + e] * x0
                    _precond_entry(i, 0, c, a0, r, z, part[ch])
                    _precond_entry(i, 1, c, a1, r, z, part[ch])
                    _precond_entry(i, 2, c, a2, r, z, part[ch])
                    c += 1
    return _total(part)


@njit(cache=True, error_model="numpy", inline="always")
def _precond_entry(i, a, c, value, r, z, part):
    z[i, a, c] = value
    part[c] += r[i, a, c] * value
