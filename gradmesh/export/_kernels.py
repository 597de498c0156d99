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


# Lattice of a face triangle's pieces: its corners are (0, 0), (SIDE, 0) and
# (0, SIDE), and every vertex down to the deepest midpoints has integer
# coordinates, which identify the edges that the triangles of a generation share.
SIDE = 2 ** (MAX_DEPTH + 1)


@njit(cache=True, error_model="numpy", nogil=True)
def _face_eval(kind, poly, tau, nrm, elen, wcor, nodes, colors, gradients, xs, ys, scratch, wbuf,
               out):
    """Interpolated colours at ``(xs, ys)`` in one face, clipped to [0, 1]."""
    m = xs.shape[0]
    for lo in range(0, m, CHUNK):
        hi = min(m, lo + CHUNK)
        face_values(kind, poly, tau, nrm, elen, wcor, nodes, colors, gradients, xs[lo:hi],
                    ys[lo:hi], scratch, wbuf, out[lo:hi])
    for p in range(m):
        for ch in range(out.shape[1]):
            out[p, ch] = min(1.0, max(0.0, out[p, ch]))


@njit(cache=True, error_model="numpy", nogil=True)
def _grow(a, n):
    """``a``, or a copy with room for at least ``n`` rows (doubling)."""
    if n <= a.shape[0]:
        return a
    b = np.empty((max(n, 2 * a.shape[0]),) + a.shape[1:], a.dtype)
    b[:a.shape[0]] = a
    return b


@njit(cache=True, error_model="numpy", nogil=True)
def refine_block(kind, corners, offsets, nodes, tau, nrm, elen, wcor, colors, gradients, tris,
                 tri_face, t0, t1, eff):
    """Split face triangles ``t0 .. t1 - 1`` until they match; return their pieces.

    Works breadth first per triangle, a whole generation per interpolant
    call (the batched kernel wants many points).  A triangle is kept when
    its three edge midpoints are within ``eff`` of the linear interpolation
    of its corners; otherwise its four children (the three corner triangles
    and the middle one, with its orientation) form the next generation.  An
    edge that two triangles of a generation share is evaluated once, and a
    midpoint becomes the children's vertex, so every colour is computed
    once; children at ``MAX_DEPTH`` are kept untested.

    Returns ``xy (S, 3, 2)``, ``col (S, 3, k)``, ``tri (S,)`` (the face
    triangle of each piece, non-decreasing) and the number of interpolant
    evaluations.
    """
    k = colors.shape[1]
    out_xy = np.empty((1024, 3, 2))
    out_col = np.empty((1024, 3, k))
    out_tri = np.empty(1024, np.int64)
    n_out = 0
    n_eval = 0
    for t in range(t0, t1):
        f = tri_face[t]
        lo, hi = offsets[f], offsets[f + 1]
        poly, ftau, fnrm, felen = corners[lo:hi], tau[lo:hi], nrm[lo:hi], elen[lo:hi]
        fwcor, fnodes = wcor[lo:hi], nodes[lo:hi]
        scratch = make_scratch(hi - lo)
        wbuf = np.empty((CHUNK, hi - lo, 3))
        # The triangle's vertices: position, colour, lattice coordinates.
        vx, vy = np.empty(64), np.empty(64)
        vcol = np.empty((64, k))
        vij = np.zeros((64, 2), np.int64)
        for c in range(3):
            vx[c], vy[c] = corners[tris[t, c], 0], corners[tris[t, c], 1]
        vij[1, 0] = vij[2, 1] = SIDE
        _face_eval(kind, poly, ftau, fnrm, felen, fwcor, fnodes, colors, gradients, vx[:3],
                   vy[:3], scratch, wbuf, vcol[:3])
        nv = 3
        n_eval += 3
        gen = np.empty((1, 3), np.int64)     # the generation: vertex indices
        gen[0, 0], gen[0, 1], gen[0, 2] = 0, 1, 2
        for depth in range(MAX_DEPTH + 1):
            m = gen.shape[0]
            if m == 0:
                break
            keep = np.ones(m, np.bool_)
            mid = np.empty(3 * m, np.int64)   # vertex of edge e's midpoint: 3 q + e
            if depth < MAX_DEPTH:
                # Open-addressing table: lattice midpoint -> vertex.
                size = 1
                while size < 6 * m:
                    size *= 2
                table = np.full(size, -1, np.int64)
                tkey = np.empty(size, np.int64)
                vx, vy = _grow(vx, nv + 3 * m), _grow(vy, nv + 3 * m)
                vcol, vij = _grow(vcol, nv + 3 * m), _grow(vij, nv + 3 * m)
                nu = nv
                for q in range(m):
                    for e in range(3):
                        a, b = gen[q, e], gen[q, (e + 1) % 3]
                        i, j = (vij[a, 0] + vij[b, 0]) // 2, (vij[a, 1] + vij[b, 1]) // 2
                        key = i * (SIDE + 1) + j
                        h = ((key * 0x9E3779B1) >> 7) & (size - 1)
                        while table[h] >= 0 and tkey[h] != key:
                            h = (h + 1) & (size - 1)
                        if table[h] < 0:
                            table[h], tkey[h] = nu, key
                            # Symmetric in a and b, so the triangle across an
                            # edge of the face triangle gets the same point.
                            vx[nu], vy[nu] = 0.5 * (vx[a] + vx[b]), 0.5 * (vy[a] + vy[b])
                            vij[nu, 0], vij[nu, 1] = i, j
                            nu += 1
                        mid[3 * q + e] = table[h]
                _face_eval(kind, poly, ftau, fnrm, felen, fwcor, fnodes, colors, gradients,
                           vx[nv:nu], vy[nv:nu], scratch, wbuf, vcol[nv:nu])
                n_eval += nu - nv
                nv = nu
                for q in range(m):
                    err = 0.0
                    for e in range(3):
                        a, b, c = gen[q, e], gen[q, (e + 1) % 3], mid[3 * q + e]
                        for ch in range(k):
                            err = max(err, abs(vcol[c, ch] - 0.5 * (vcol[a, ch] + vcol[b, ch])))
                    keep[q] = err <= eff
            out_xy, out_col = _grow(out_xy, n_out + m), _grow(out_col, n_out + m)
            out_tri = _grow(out_tri, n_out + m)
            nxt = np.empty((4 * m, 3), np.int64)
            nm = 0
            for q in range(m):
                if keep[q]:
                    for v in range(3):
                        out_xy[n_out, v, 0], out_xy[n_out, v, 1] = vx[gen[q, v]], vy[gen[q, v]]
                        out_col[n_out, v] = vcol[gen[q, v]]
                    out_tri[n_out] = t
                    n_out += 1
                    continue
                # Midpoint e lies on edge e -> e + 1; corner child q is
                # (corner q, mid q, mid q - 1).
                m0, m1, m2 = mid[3 * q], mid[3 * q + 1], mid[3 * q + 2]
                c0, c1, c2 = gen[q, 0], gen[q, 1], gen[q, 2]
                nxt[nm, 0], nxt[nm, 1], nxt[nm, 2] = c0, m0, m2
                nxt[nm + 1, 0], nxt[nm + 1, 1], nxt[nm + 1, 2] = c1, m1, m0
                nxt[nm + 2, 0], nxt[nm + 2, 1], nxt[nm + 2, 2] = c2, m2, m1
                nxt[nm + 3, 0], nxt[nm + 3, 1], nxt[nm + 3, 2] = m0, m1, m2
                nm += 4
            gen = nxt[:nm]
    return out_xy[:n_out], out_col[:n_out], out_tri[:n_out], n_eval


@njit(cache=True, error_model="numpy", nogil=True)
def _put_be(out, pos, value, nbytes):
    for b in range(nbytes):
        out[pos + b] = (value >> (8 * (nbytes - 1 - b))) & 0xFF


@njit(cache=True, error_model="numpy", nogil=True)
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
    for t in range(xy.shape[0]):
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
