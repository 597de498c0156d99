"""Numba kernels of the vector export: interpolation error of lattice tiles.

Samples are a grid ``q (R, C, k)`` of colour codes (colour ``q / levels``) at
the lattice points ``(c / fine, r / fine)`` of the image, beside the
unquantised ``ref``.  A tile
covers rows ``r0 .. r1`` and columns ``c0 .. c1`` (inclusive); at step ``s``
its lattice keeps rows ``r0, r0 + s, ...`` and ``r1`` (likewise columns),
and every grid point inside is compared with the shading that a viewer
draws between the kept points: two linear triangles per cell, split along
the diagonal from the top-right to the bottom-left corner (the PDF type 5
rule), or the bilinear patch of an SVG mesh gradient.
"""

import numpy as np
from numba import njit, prange

TRIANGLES, BILINEAR = 0, 1


@njit(cache=True, error_model="numpy")
def _cell(i, lo, hi, step):
    """The kept points ``a < b`` around grid index ``i`` and ``i``'s fraction between them."""
    a = lo + min((i - lo) // step, (hi - 1 - lo) // step) * step
    b = min(a + step, hi)
    return a, b, (i - a) / (b - a)


@njit(cache=True, error_model="numpy", inline="always")
def _shade(q00, q01, q10, q11, u, v, mode):
    """The shading of a cell with corner colours ``q00 q01 / q10 q11`` at fractions ``(u, v)``."""
    if mode == BILINEAR:
        return (1 - v) * ((1 - u) * q00 + u * q01) + v * ((1 - u) * q10 + u * q11)
    if u + v <= 1.0:
        return q00 + u * (q01 - q00) + v * (q10 - q00)
    return q11 + (1 - u) * (q10 - q11) + (1 - v) * (q01 - q11)


@njit(cache=True, error_model="numpy", parallel=True)
def tile_errors(ref, q, levels, size, steps, mode, limit, out):
    """Largest error of each tile of side ``size`` at each step: ``out (nty, ntx, len(steps))``.

    Errors are in [0, 1] colour units: the shading of the kept points'
    coded colours (``q / levels``) against ``ref`` at every grid point of the
    tile.  A step longer than the tile is skipped (``out`` left as is).
    Once a tile's error passes ``limit`` its rows are no longer scanned:
    the value stored is then only a lower bound above ``limit`` (enough to
    reject the step; ``limit = inf`` scans every point).
    """
    nr, nc, k = ref.shape
    nty, ntx = out.shape[0], out.shape[1]
    for t in prange(nty * ntx):
        ty, tx = t // ntx, t % ntx
        r0, c0 = ty * size, tx * size
        r1, c1 = min(r0 + size, nr - 1), min(c0 + size, nc - 1)
        for li in range(steps.shape[0]):
            s = steps[li]
            if s > size:
                continue
            worst = 0.0
            for i in range(r0, r1 + 1):
                a, b, v = _cell(i, r0, r1, s)
                for j in range(c0, c1 + 1):
                    c, d, u = _cell(j, c0, c1, s)
                    for ch in range(k):
                        val = _shade(q[a, c, ch] / levels, q[a, d, ch] / levels,
                                     q[b, c, ch] / levels, q[b, d, ch] / levels, u, v, mode)
                        worst = max(worst, abs(val - ref[i, j, ch]))
                if worst > limit:
                    break
            out[ty, tx, li] = worst


@njit(cache=True, error_model="numpy")
def _cell_error(ref, q, levels, a, b, c, d, mode, limit):
    """Largest error at the grid points of the cell rows ``a .. b``, columns ``c .. d``
    (scanning stops past ``limit``, as in ``tile_errors``)."""
    worst = 0.0
    for i in range(a, b + 1):
        v = (i - a) / (b - a)
        for j in range(c, d + 1):
            u = (j - c) / (d - c)
            for ch in range(ref.shape[2]):
                val = _shade(q[a, c, ch] / levels, q[a, d, ch] / levels,
                             q[b, c, ch] / levels, q[b, d, ch] / levels, u, v, mode)
                worst = max(worst, abs(val - ref[i, j, ch]))
        if worst > limit:
            break
    return worst


@njit(cache=True, error_model="numpy")
def _fill(lines, lo, hi, step):
    """``lo, lo + step, ...`` and ``hi`` into ``lines``; their count."""
    n = 0
    x = lo
    while x < hi:
        lines[n] = x
        n += 1
        x += step
    lines[n] = hi
    return n + 1


@njit(cache=True, error_model="numpy")
def _prune(ref, q, levels, lines, n, other, n_other, rows, mode, tol):
    """Drop the inner ``lines[:n]`` (kept rows if ``rows``, else columns) whose cells,
    merged with their neighbours' across every ``other`` line, stay within ``tol``.

    One sweep from the first line: a line goes if the band from the last
    line kept to the next line meets the tolerance without it.  Compacts
    ``lines`` in place; returns the count kept.
    """
    out = 1
    for i in range(1, n - 1):
        a, b = lines[out - 1], lines[i + 1]
        keep = False
        for j in range(n_other - 1):
            if rows:
                e = _cell_error(ref, q, levels, a, b, other[j], other[j + 1], mode, tol)
            else:
                e = _cell_error(ref, q, levels, other[j], other[j + 1], a, b, mode, tol)
            if e > tol:
                keep = True
                break
        if keep:
            lines[out] = lines[i]
            out += 1
    lines[out] = lines[n - 1]
    return out + 1


@njit(cache=True, error_model="numpy")
def _lattice_error(ref, q, levels, rr, nr, cc, nc, mode):
    """Largest error of the lattice of rows ``rr[:nr]`` and columns ``cc[:nc]`` (exact)."""
    worst = 0.0
    for i in range(nr - 1):
        for j in range(nc - 1):
            worst = max(worst, _cell_error(ref, q, levels, rr[i], rr[i + 1], cc[j], cc[j + 1],
                                           mode, np.inf))
    return worst


@njit(cache=True, error_model="numpy", parallel=True)
def prune_tiles(ref, q, levels, tiles, mode, floor, tol, rows, row_start, cols, col_start,
                counts, err):
    """Each tile's regular lattice with the rows, then the columns, it can do without.

    ``tiles (T, 5)`` are ``r0, r1, c0, c1, step``; tile ``t`` writes its kept
    rows to ``rows[row_start[t]:]`` and columns to ``cols[col_start[t]:]``
    (room for the regular lattice's), their counts to ``counts[t]`` and its
    largest error (exact) to ``err[t]``.  A line goes only if the tile's
    error stays within its regular lattice's error or ``floor``, whichever
    is larger, and within ``tol`` (< 0: none goes).
    """
    for t in prange(tiles.shape[0]):
        r0, r1, c0, c1, s = tiles[t, 0], tiles[t, 1], tiles[t, 2], tiles[t, 3], tiles[t, 4]
        rr = rows[row_start[t]:row_start[t + 1]]
        cc = cols[col_start[t]:col_start[t + 1]]
        nr = _fill(rr, r0, r1, s)
        nc = _fill(cc, c0, c1, s)
        limit = min(max(_lattice_error(ref, q, levels, rr, nr, cc, nc, mode), floor), tol)
        nr = _prune(ref, q, levels, rr, nr, cc, nc, True, mode, limit)
        nc = _prune(ref, q, levels, cc, nc, rr, nr, False, mode, limit)
        counts[t, 0], counts[t, 1] = nr, nc
        err[t] = _lattice_error(ref, q, levels, rr, nr, cc, nc, mode)
