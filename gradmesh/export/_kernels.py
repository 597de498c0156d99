"""Numba kernels of the vector export: face triangulation and adaptive subdivision.

Faces are flat as in :mod:`gradmesh._raster_kernels`: ``corners[offsets[f]:
offsets[f + 1]]`` with positive shoelace area (x right, y down).  Each face is
cut into ``L - 2`` triangles by ear clipping; each triangle is split into
four at its edge midpoints, recursively, until linear interpolation of its
corner colours is within the tolerance of the face's interpolant.
Refinement is local because the error is: CMV and mean value interpolants
curve most near a face's corners, where a uniform subdivision fine enough
there would be wasted everywhere else.
"""

import numpy as np
from numba import njit, prange

from .._raster_kernels import CHUNK, face_values, make_scratch

# Deepest split: pieces 2^-MAX_DEPTH of the face triangle's size.
MAX_DEPTH = 12


@njit(cache=True, error_model="numpy")
def _cross(ax, ay, bx, by, cx, cy):
    return (bx - ax) * (cy - ay) - (by - ay) * (cx - ax)


@njit(cache=True, error_model="numpy")
def ear_clip(poly, out):
    """Triangles ``out (n - 2, 3)`` (corner indices) of a simple polygon with positive area.

    Each step clips the best-shaped ear: a strictly convex corner whose
    triangle holds no other remaining corner (closed test, so a corner on
    the cut is never skipped).  If rounding leaves no such ear, the best
    convex corner is clipped anyway.
    """
    n = poly.shape[0]
    idx = np.arange(n)
    m = n
    for t in range(n - 2):
        best, best_q, fallback, fallback_q = -1, -1.0, 0, -np.inf
        for k in range(m):
            a, b, c = idx[(k - 1) % m], idx[k], idx[(k + 1) % m]
            ax, ay = poly[a, 0], poly[a, 1]
            bx, by = poly[b, 0], poly[b, 1]
            cx, cy = poly[c, 0], poly[c, 1]
            area = _cross(ax, ay, bx, by, cx, cy)
            # Shape quality: area over the sum of squared sides.
            q = area / ((bx - ax) ** 2 + (by - ay) ** 2 + (cx - bx) ** 2 + (cy - by) ** 2
                        + (ax - cx) ** 2 + (ay - cy) ** 2)
            if q > fallback_q:
                fallback, fallback_q = k, q
            if area <= 0.0 or q <= best_q:
                continue
            clear = True
            for r in range(m):
                v = idx[r]
                if v == a or v == b or v == c:
                    continue
                px, py = poly[v, 0], poly[v, 1]
                if (_cross(ax, ay, bx, by, px, py) >= 0.0 and _cross(bx, by, cx, cy, px, py) >= 0.0
                        and _cross(cx, cy, ax, ay, px, py) >= 0.0):
                    clear = False
                    break
            if clear:
                best, best_q = k, q
        if best < 0:
            best = fallback
        out[t, 0] = idx[(best - 1) % m]
        out[t, 1] = idx[best]
        out[t, 2] = idx[(best + 1) % m]
        for r in range(best, m - 1):
            idx[r] = idx[r + 1]
        m -= 1


@njit(cache=True, error_model="numpy", parallel=True)
def triangulate(corners, offsets, tris, tri_face):
    """Ear-clip every face: ``tris (T, 3)`` flat corner indices, ``tri_face (T,)``.

    Face f's ``L - 2`` triangles start at row ``offsets[f] - 2 f``.
    """
    for f in prange(offsets.shape[0] - 1):
        lo, hi = offsets[f], offsets[f + 1]
        local = np.empty((hi - lo - 2, 3), np.int64)
        ear_clip(corners[lo:hi], local)
        base = lo - 2 * f
        for t in range(hi - lo - 2):
            tri_face[base + t] = f
            for c in range(3):
                tris[base + t, c] = lo + local[t, c]


@njit(cache=True, error_model="numpy")
def _face_eval(kind, poly, tau, nrm, elen, wcor, nodes, colors, gradients, xs, ys, scratch, out):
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
def _refine(kind, poly, tau, nrm, elen, wcor, nodes, colors, gradients, a, b, c, eff, emit,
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
    _face_eval(kind, poly, tau, nrm, elen, wcor, nodes, colors, gradients, xy[0, :, 0].copy(),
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
        _face_eval(kind, poly, tau, nrm, elen, wcor, nodes, colors, gradients, xs, ys, scratch,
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
def subdivide(kind, corners, offsets, nodes, tau, nrm, elen, wcor, colors, gradients, tris,
              tri_face, eff, emit, first, counts, out_xy, out_col):
    """Refine every face triangle: piece ``counts`` (``emit`` false) or the pieces themselves."""
    for t in prange(tris.shape[0]):
        f = tri_face[t]
        lo, hi = offsets[f], offsets[f + 1]
        counts[t] = _refine(kind, corners[lo:hi], tau[lo:hi], nrm[lo:hi], elen[lo:hi],
                            wcor[lo:hi], nodes[lo:hi], colors, gradients, corners[tris[t, 0]],
                            corners[tris[t, 1]], corners[tris[t, 2]], eff, emit, out_xy, out_col,
                            first[t])


@njit(cache=True, error_model="numpy")
def _put_be(out, pos, value, nbytes):
    for b in range(nbytes):
        out[pos + b] = (value >> (8 * (nbytes - 1 - b))) & 0xFF


@njit(cache=True, error_model="numpy", parallel=True)
def pack_type4(xy, col, width, height, coord_bits, comp_bits, grow, out):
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
            _put_be(out, pos + 1, np.int64(np.floor(x * top_c + 0.5)), cb)
            _put_be(out, pos + 1 + cb, np.int64(np.floor(y * top_c + 0.5)), cb)
            for ch in range(k):
                _put_be(out, pos + 1 + 2 * cb + ch * vb,
                        np.int64(np.floor(col[t, c, ch] * top_v + 0.5)), vb)
