"""The vector export as it was before the issue 10 speed-up, for before/after figures.

A count pass and a fill pass over every face triangle (``prange``, one
contiguous run of triangles per thread), each testing all three edge
midpoints of every triangle it visits (a midpoint shared by two triangles is
evaluated twice); the stream packed whole in one pass and deflated at level
6 in 8 chunks.  Only ``benchmarks/bench_export.py`` uses it.
"""

import os
import zlib
from concurrent.futures import ThreadPoolExecutor

import numpy as np
from numba import njit, prange

from gradmesh import _raster_kernels as RK
from gradmesh._raster_kernels import CHUNK, face_values, make_scratch
from gradmesh.export import _kernels as K
from gradmesh.export.pdf import GROW
from gradmesh.export.tessellate import _KINDS

MAX_DEPTH = K.MAX_DEPTH


@njit(cache=True, error_model="numpy")
def _old_face_eval(kind, poly, tau, nrm, elen, wcor, nodes, colors, gradients, xs, ys, scratch,
                   out):
    """Interpolated colours at ``(xs, ys)`` in one face, clipped to [0, 1]."""
    m = xs.shape[0]
    wbuf = np.empty((CHUNK, poly.shape[0], 3))
    for lo in range(0, m, CHUNK):
        hi = min(m, lo + CHUNK)
        face_values(kind, poly, tau, nrm, elen, wcor, nodes, colors, gradients, xs[lo:hi],
                    ys[lo:hi], scratch, wbuf, out[lo:hi])
    for p in range(m):
        for ch in range(out.shape[1]):
            out[p, ch] = min(1.0, max(0.0, out[p, ch]))


@njit(cache=True, error_model="numpy")
def _old_refine(kind, poly, tau, nrm, elen, wcor, nodes, colors, gradients, a, b, c, eff, emit,
            out_xy, out_col, first):
    """Split triangle ``a, b, c`` of one face until it matches; return the piece count.

    Works breadth first, a whole generation of triangles per interpolant
    call (the batched kernel wants many points).  A triangle is kept when
    its three edge midpoints are within ``eff`` of the linear interpolation
    of its corners.  With ``emit``, pieces go to ``out_xy[first + i] (3, 2)``
    and ``out_col[first + i] (3, k)``.
    """
    k = colors.shape[1]
    scratch = make_scratch(poly.shape[0])
    xy = np.empty((4, 3, 2))       # generation: corners
    col = np.empty((4, 3, k))      # and their colours
    for d in range(2):
        xy[0, 0, d], xy[0, 1, d], xy[0, 2, d] = a[d], b[d], c[d]
    _old_face_eval(kind, poly, tau, nrm, elen, wcor, nodes, colors, gradients, xy[0, :, 0].copy(),
               xy[0, :, 1].copy(), scratch, col[0])
    m = 1
    count = 0
    for depth in range(MAX_DEPTH + 1):
        xs = np.empty(3 * m)
        ys = np.empty(3 * m)
        for t in range(m):
            for e in range(3):
                xs[3 * t + e] = 0.5 * (xy[t, e, 0] + xy[t, (e + 1) % 3, 0])
                ys[3 * t + e] = 0.5 * (xy[t, e, 1] + xy[t, (e + 1) % 3, 1])
        mid = np.empty((3 * m, k))
        _old_face_eval(kind, poly, tau, nrm, elen, wcor, nodes, colors, gradients, xs, ys, scratch,
                   mid)
        nxy = np.empty((4 * m, 3, 2))
        ncol = np.empty((4 * m, 3, k))
        nm = 0
        for t in range(m):
            err = 0.0
            for e in range(3):
                for ch in range(k):
                    lin = 0.5 * (col[t, e, ch] + col[t, (e + 1) % 3, ch])
                    err = max(err, abs(mid[3 * t + e, ch] - lin))
            if err <= eff or depth == MAX_DEPTH:
                if emit:
                    out_xy[first + count] = xy[t]
                    out_col[first + count] = col[t]
                count += 1
                continue
            # Children: the three corner triangles and the middle one, all
            # with the parent's orientation.  Midpoint e lies on edge e -> e+1.
            for q in range(4):
                for v in range(3):
                    if q < 3:   # corner q: (corner q, mid q, mid q-1)
                        src = (q, 3 + q, 3 + (q + 2) % 3)[v]
                    else:
                        src = (3, 4, 5)[v]
                    if src < 3:
                        nxy[nm, v, 0], nxy[nm, v, 1] = xy[t, src, 0], xy[t, src, 1]
                    else:
                        nxy[nm, v, 0], nxy[nm, v, 1] = xs[3 * t + src - 3], ys[3 * t + src - 3]
                    for ch in range(k):
                        ncol[nm, v, ch] = col[t, src, ch] if src < 3 else mid[3 * t + src - 3, ch]
                nm += 1
        if nm == 0:
            break
        xy, col, m = nxy, ncol, nm
    return count


@njit(cache=True, error_model="numpy", parallel=True)
def old_subdivide(kind, corners, offsets, nodes, tau, nrm, elen, wcor, colors, gradients, tris,
              tri_face, eff, emit, first, counts, out_xy, out_col):
    """Refine every face triangle: piece ``counts`` (``emit`` false) or the pieces themselves."""
    for t in prange(tris.shape[0]):
        f = tri_face[t]
        lo, hi = offsets[f], offsets[f + 1]
        counts[t] = _old_refine(kind, corners[lo:hi], tau[lo:hi], nrm[lo:hi], elen[lo:hi],
                            wcor[lo:hi], nodes[lo:hi], colors, gradients, corners[tris[t, 0]],
                            corners[tris[t, 1]], corners[tris[t, 2]], eff, emit, out_xy, out_col,
                            first[t])


@njit(cache=True, error_model="numpy")
def _old_put_be(out, pos, value, nbytes):
    for b in range(nbytes):
        out[pos + b] = (value >> (8 * (nbytes - 1 - b))) & 0xFF


@njit(cache=True, error_model="numpy", parallel=True)
def old_pack_type4(xy, col, width, height, coord_bits, comp_bits, grow, out):
    """PDF type 4 vertex records of triangles ``xy (S, 3, 2)``, colours ``col (S, 3, k)``.

    Per vertex, big-endian: flag byte 0, x and y in ``coord_bits`` (mapping
    ``[0, width]``, ``[0, height]`` to ``[0, 2^bits - 1]``), each colour
    component in ``comp_bits``.  Each triangle is first grown by ``grow``
    (mesh pixels) away from its centroid at every corner, so that viewers
    that round vertex positions leave no unpainted pixel between pieces
    (T-junctions are not exactly on the line once rounded).
    """
    k = col.shape[2]
    cb, vb = coord_bits // 8, comp_bits // 8
    rec = 1 + 2 * cb + k * vb
    top_c = 2.0 ** coord_bits - 1.0
    top_v = 2.0 ** comp_bits - 1.0
    for t in prange(xy.shape[0]):
        cx = (xy[t, 0, 0] + xy[t, 1, 0] + xy[t, 2, 0]) / 3.0
        cy = (xy[t, 0, 1] + xy[t, 1, 1] + xy[t, 2, 1]) / 3.0
        for c in range(3):
            dx, dy = xy[t, c, 0] - cx, xy[t, c, 1] - cy
            dist = np.sqrt(dx * dx + dy * dy)
            g = grow / dist if dist > 0.0 else 0.0
            pos = (3 * t + c) * rec
            out[pos] = 0
            x = min(1.0, max(0.0, (xy[t, c, 0] + g * dx) / width))
            y = min(1.0, max(0.0, (xy[t, c, 1] + g * dy) / height))
            _old_put_be(out, pos + 1, np.int64(np.floor(x * top_c + 0.5)), cb)
            _old_put_be(out, pos + 1 + cb, np.int64(np.floor(y * top_c + 0.5)), cb)
            for ch in range(k):
                _old_put_be(out, pos + 1 + 2 * cb + ch * vb,
                        np.int64(np.floor(col[t, c, ch] * top_v + 0.5)), vb)


def old_tessellate(mesh, tolerance):
    """``(face, points, colors)`` of the old two-pass subdivision (same pieces, same order)."""
    flat, offsets = mesh.flat_faces()
    corners = np.ascontiguousarray(mesh.positions[flat])
    tau, nrm, elen, wcor = RK.face_frames(corners, offsets)
    n_tris = int(offsets[-1]) - 2 * mesh.n_faces
    tris = np.empty((n_tris, 3), np.int64)
    tri_face = np.empty(n_tris, np.int64)
    K.triangulate(corners, offsets, tris, tri_face)
    k = mesh.n_channels
    args = (_KINDS[mesh.interpolant], corners, offsets, flat, tau, nrm, elen, wcor,
            np.ascontiguousarray(mesh.colors), np.ascontiguousarray(mesh.gradients), tris,
            tri_face, 0.75 * tolerance / 255.0)
    counts = np.empty(n_tris, np.int64)
    first = np.zeros(n_tris, np.int64)
    old_subdivide(*args, False, first, counts, np.empty((0, 3, 2)), np.empty((0, 3, k)))
    first = np.concatenate([[0], np.cumsum(counts)[:-1]])
    total = int(counts.sum())
    points, colors = np.empty((total, 3, 2)), np.empty((total, 3, k))
    old_subdivide(*args, True, first, counts, points, colors)
    return np.repeat(tri_face, counts), points, colors


def old_streams(mesh, tolerance):
    """The old PDF streams: the whole stream packed, then deflated in 8 chunks."""
    face, points, colors = old_tessellate(mesh, tolerance)
    n = len(face)
    rec = 1 + 6 + 2 * mesh.n_channels
    out = np.empty(3 * rec * n, np.uint8)
    old_pack_type4(points, colors, float(mesh.width), float(mesh.height), 24, 16, GROW, out)
    data = out.tobytes()
    per = max(1, -(-n // 8)) * 3 * rec
    with ThreadPoolExecutor(max_workers=os.cpu_count() or 1) as pool:
        return list(pool.map(lambda lo: zlib.compress(data[lo:lo + per], 6),
                             range(0, len(data), per))), n
