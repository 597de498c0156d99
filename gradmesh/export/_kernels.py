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

from numba import njit, prange

TRIANGLES, BILINEAR = 0, 1


@njit(cache=True, error_model="numpy")
def _cell(i, lo, hi, step):
    """The kept points ``a < b`` around grid index ``i`` and ``i``'s fraction between them."""
    a = lo + min((i - lo) // step, (hi - 1 - lo) // step) * step
    b = min(a + step, hi)
    return a, b, (i - a) / (b - a)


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
                        q00, q01 = q[a, c, ch] / levels, q[a, d, ch] / levels
                        q10, q11 = q[b, c, ch] / levels, q[b, d, ch] / levels
                        if mode == BILINEAR:
                            val = ((1 - v) * ((1 - u) * q00 + u * q01)
                                   + v * ((1 - u) * q10 + u * q11))
                        elif u + v <= 1.0:
                            val = q00 + u * (q01 - q00) + v * (q10 - q00)
                        else:
                            val = q11 + (1 - u) * (q10 - q11) + (1 - v) * (q01 - q11)
                        worst = max(worst, abs(val - ref[i, j, ch]))
                if worst > limit:
                    break
            out[ty, tx, li] = worst
