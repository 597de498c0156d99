"""Numba kernels of the cage deformation (no validation; see gradmesh.deform).

Cells are passed flat: ``verts[flat[offsets[c]:offsets[c + 1]]]`` is cell c.
The per-point CMV and mean value work is the coordinates library's batched
kernels (``cmv_coordinates_block``, ``mean_value_block``); these kernels only
combine coordinates with the cage data, locate points in cells and invert a
forward-mapped grid.
"""

import numpy as np
from numba import njit, prange

from ..coords._cmv_kernels import cmv_coordinates_block, edge_frames
from ..coords._polygon_kernels import mean_value_block, prange_chunk


@njit(cache=True, error_model="numpy", inline="always")
def _edge_distance(verts, flat, offsets, x, y):
    """Distance from (x, y) to the nearest cell edge, and that edge's cell."""
    best = 0
    bestd = np.inf
    for c in range(offsets.shape[0] - 1):
        lo = offsets[c]
        hi = offsets[c + 1]
        for k in range(lo, hi):
            a = flat[k]
            b = flat[k + 1] if k + 1 < hi else flat[lo]
            ax = verts[a, 0]
            ay = verts[a, 1]
            dx = verts[b, 0] - ax
            dy = verts[b, 1] - ay
            t = ((x - ax) * dx + (y - ay) * dy) / (dx * dx + dy * dy)
            t = min(1.0, max(0.0, t))
            ex = x - ax - t * dx
            ey = y - ay - t * dy
            d = ex * ex + ey * ey
            if d < bestd:
                bestd = d
                best = c
    return np.sqrt(bestd), best


@njit(cache=True, error_model="numpy", parallel=True)
def locate(verts, flat, offsets, xs, ys, cell, dist, edist):
    """Cell of each point: the one containing it (``dist = 0``), else the nearest
    cell and the distance to its boundary (``dist > 0``, or 0 on it).

    The inside test is the crossing rule, so a point exactly on an edge may
    come out as "nearest" with distance 0; either cell gives the same map there.
    If ``edist`` has one entry per point it receives the distance to the
    nearest cell edge of every point, inside or not (else pass an empty array).
    """
    nc = offsets.shape[0] - 1
    full = edist.shape[0] == xs.shape[0]
    for p in prange(xs.shape[0]):
        x = xs[p]
        y = ys[p]
        found = -1
        for c in range(nc):
            lo = offsets[c]
            hi = offsets[c + 1]
            inside = False
            for k in range(lo, hi):
                a = flat[k]
                b = flat[k + 1] if k + 1 < hi else flat[lo]
                ay = verts[a, 1]
                by = verts[b, 1]
                if (ay > y) != (by > y):
                    ax = verts[a, 0]
                    xc = ax + (y - ay) * (verts[b, 0] - ax) / (by - ay)
                    if x < xc:
                        inside = not inside
            if inside:
                found = c
                break
        if found >= 0 and not full:
            cell[p] = found
            dist[p] = 0.0
            continue
        bestd, best = _edge_distance(verts, flat, offsets, x, y)
        if full:
            edist[p] = bestd
        if found >= 0:
            cell[p] = found
            dist[p] = 0.0
        else:
            cell[p] = best
            dist[p] = bestd


@njit(cache=True, error_model="numpy", parallel=True)
def cell_map(mv, poly, data, xs, ys, out):
    """The map of one cell at the points ``(xs[p], ys[p])`` into ``out (m, 2)``.

    CMV (``mv`` false): ``out[p] = sum_i a f_i + b- f-_i + b+ f+_i + c- h-_i +
    c+ h+_i`` with ``data (5, n, 2)`` holding f, f-, f+, h-, h+ per vertex in
    that order.  MV: ``out[p] = sum_i lambda_i f_i`` (only ``data[0]`` is
    read).  ``poly`` is the counter-clockwise ``(n, 2)`` cell.
    """
    m = xs.shape[0]
    n = poly.shape[0]
    tau, nrm, elen = edge_frames(poly)
    terms = 1 if mv else 5
    chunk = prange_chunk(m)
    for blk in prange((m + chunk - 1) // chunk):
        lo = blk * chunk
        hi = min(m, lo + chunk)
        k = hi - lo
        c = np.empty((terms, k, n))
        if mv:
            mean_value_block(poly, xs[lo:hi], ys[lo:hi], c[0])
        else:
            cmv_coordinates_block(poly, tau, nrm, elen, xs[lo:hi], ys[lo:hi], c[0], c[1], c[2],
                                  c[3], c[4])
        for p in range(k):
            sx = 0.0
            sy = 0.0
            for t in range(terms):
                for i in range(n):
                    sx += c[t, p, i] * data[t, i, 0]
                    sy += c[t, p, i] * data[t, i, 1]
            out[lo + p, 0] = sx
            out[lo + p, 1] = sy


@njit(cache=True, error_model="numpy", inline="always")
def _triangle(ax, ay, bx, by, cx, cy, sa, sb, sc, r0, r1, width, deep, srcx, srcy, check):
    """Write into rows ``[r0, r1)`` the source point of every pixel centre inside the
    mapped triangle (a, b, c): the barycentric mix of the grid points ``sa, sb, sc``;
    ``check`` is set unless the triangle is ``deep`` inside one cell."""
    det = (bx - ax) * (cy - ay) - (by - ay) * (cx - ax)
    if det == 0.0:
        return
    inv = 1.0 / det
    ymin = min(ay, min(by, cy))
    ymax = max(ay, max(by, cy))
    xmin = min(ax, min(bx, cx))
    xmax = max(ax, max(bx, cx))
    ra = max(r0, int(np.ceil(ymin - 0.5)))
    rb = min(r1 - 1, int(np.floor(ymax - 0.5)))
    ca = max(0, int(np.ceil(xmin - 0.5)))
    cb = min(width - 1, int(np.floor(xmax - 0.5)))
    eps = -1e-12
    for r in range(ra, rb + 1):
        py = r + 0.5 - ay
        for c in range(ca, cb + 1):
            px = c + 0.5 - ax
            lb = (px * (cy - ay) - py * (cx - ax)) * inv
            lc = ((bx - ax) * py - (by - ay) * px) * inv
            la = 1.0 - lb - lc
            if la >= eps and lb >= eps and lc >= eps:
                srcx[r, c] = sa[0] + lb * (sb[0] - sa[0]) + lc * (sc[0] - sa[0])
                srcy[r, c] = sa[1] + lb * (sb[1] - sa[1]) + lc * (sc[1] - sa[1])
                check[r, c] = 0 if deep else 1


@njit(cache=True, error_model="numpy", parallel=True)
def invert_grid(mx, my, valid, deep, x0, y0, step, nband, srcx, srcy, check):
    """Invert a forward-mapped grid per output pixel.

    Grid point (i, j) sits at ``(x0 + j step, y0 + i step)`` and maps to
    ``(mx[i, j], my[i, j])`` if ``valid[i, j]``.  Each grid square of four
    valid points is split into two triangles; every output pixel centre
    inside a mapped triangle gets, in ``srcx, srcy (H, W)``, the point of the
    grid square that maps there (piecewise linear inverse).  Output rows are
    dealt to ``nband`` bands run in parallel; within a band triangles are
    drawn in grid order, so where mapped triangles overlap (a folding map)
    the last in grid order wins whatever the number of threads.  ``deep[i, j]``
    says the square with corner (i, j) lies inside one cell (its pixels get
    ``check = 0``; the others ``check = 1``, to be tested exactly).
    """
    gh, gw = mx.shape
    height, width = srcx.shape
    rlo = np.full(gh, np.inf)
    rhi = np.full(gh, -np.inf)
    for i in range(gh - 1):
        for j in range(gw):
            for ii in range(i, i + 2):
                if valid[ii, j]:
                    rlo[i] = min(rlo[i], my[ii, j])
                    rhi[i] = max(rhi[i], my[ii, j])
    band = (height + nband - 1) // nband
    for b in prange(nband):
        r0 = b * band
        r1 = min(height, r0 + band)
        sa = np.empty(2)
        sb = np.empty(2)
        sc = np.empty(2)
        sd = np.empty(2)
        for i in range(gh - 1):
            if rhi[i] < r0 - 0.5 or rlo[i] > r1 + 0.5:
                continue
            for j in range(gw - 1):
                if not (valid[i, j] and valid[i, j + 1] and valid[i + 1, j]
                        and valid[i + 1, j + 1]):
                    continue
                ymin = min(min(my[i, j], my[i, j + 1]), min(my[i + 1, j], my[i + 1, j + 1]))
                ymax = max(max(my[i, j], my[i, j + 1]), max(my[i + 1, j], my[i + 1, j + 1]))
                if ymax < r0 - 0.5 or ymin > r1 + 0.5:
                    continue
                sa[0] = x0 + j * step
                sa[1] = y0 + i * step
                sb[0] = sa[0] + step
                sb[1] = sa[1]
                sc[0] = sb[0]
                sc[1] = sa[1] + step
                sd[0] = sa[0]
                sd[1] = sc[1]
                dp = deep[i, j]
                _triangle(mx[i, j], my[i, j], mx[i, j + 1], my[i, j + 1], mx[i + 1, j + 1],
                          my[i + 1, j + 1], sa, sb, sc, r0, r1, width, dp, srcx, srcy, check)
                _triangle(mx[i, j], my[i, j], mx[i + 1, j + 1], my[i + 1, j + 1], mx[i + 1, j],
                          my[i + 1, j], sa, sc, sd, r0, r1, width, dp, srcx, srcy, check)
