"""Pure-numpy references for the export: shading lattices and reading PDF and SVG files back."""

from __future__ import annotations

import re
import xml.etree.ElementTree as ET

import numpy as np


def tile_points(tile):
    """Kept grid rows and columns of a tile ``(r0, r1, c0, c1, step)``, written out by hand."""
    r0, r1, c0, c1, step = (int(v) for v in tile)
    return np.array(list(range(r0, r1, step)) + [r1]), np.array(list(range(c0, c1, step)) + [c1])


def shade(pieces, height, width, scale, bilinear=False):
    """Paint lattices in order at each pixel centre of a ``scale`` x render.

    ``pieces``: ``(ys, xs, colors)`` or ``(ys, xs, colors, bbox)`` with
    increasing vertex coordinates ``ys (m,)``, ``xs (n,)`` in mesh pixels,
    ``colors (m, n, k)`` in [0, 1] and an optional clip ``(x0, y0, x1, y1)``;
    a later piece paints over an earlier one.  Cells are two linear triangles
    split along the top-right to bottom-left diagonal (PDF type 5), or
    bilinear patches.  Returns ``(H, W, k)``, NaN where nothing painted.
    """
    h, w = int(round(height * scale)), int(round(width * scale))
    out = np.full((h, w, pieces[0][2].shape[2]), np.nan)
    for ys, xs, q, *clip in pieces:
        x0, y0, x1, y1 = clip[0] if clip else (xs[0], ys[0], xs[-1], ys[-1])
        x0, y0, x1, y1 = max(x0, xs[0]), max(y0, ys[0]), min(x1, xs[-1]), min(y1, ys[-1])
        # Pixel centres in [y0, y1] x [x0, x1].
        py = np.arange(int(np.ceil(y0 * scale - 0.5)), int(np.floor(y1 * scale - 0.5)) + 1)
        px = np.arange(int(np.ceil(x0 * scale - 0.5)), int(np.floor(x1 * scale - 0.5)) + 1)
        py, px = py[(py >= 0) & (py < h)], px[(px >= 0) & (px < w)]
        gy, gx = (py + 0.5) / scale, (px + 0.5) / scale
        a = np.clip(np.searchsorted(ys, gy, side="right") - 1, 0, len(ys) - 2)
        c = np.clip(np.searchsorted(xs, gx, side="right") - 1, 0, len(xs) - 2)
        v = ((gy - ys[a]) / (ys[a + 1] - ys[a]))[:, None, None]
        u = ((gx - xs[c]) / (xs[c + 1] - xs[c]))[None, :, None]
        A, B = np.meshgrid(a, c, indexing="ij")
        q00, q01, q10, q11 = q[A, B], q[A, B + 1], q[A + 1, B], q[A + 1, B + 1]
        if bilinear:
            val = (1 - v) * ((1 - u) * q00 + u * q01) + v * ((1 - u) * q10 + u * q11)
        else:
            val = np.where(u + v <= 1, q00 + u * (q01 - q00) + v * (q10 - q00),
                           q11 + (1 - u) * (q10 - q11) + (1 - v) * (q01 - q11))
        out[np.ix_(py, px)] = val
    return out


def pdf_pieces(path):
    """The lattices of every type 5 shading of page 1, in painting order, decoded by hand.

    Returns ``(pieces, shadings)``: pieces as for :func:`shade` (clipped by
    each shading's ``/BBox``), and the
    shading stream objects (for checking their dictionaries).
    """
    import pikepdf

    out, objs = [], []
    with pikepdf.open(path) as pdf:
        page = pdf.pages[0]
        res = page.Resources.Shading
        for operands, op in pikepdf.parse_content_stream(page):
            if str(op) != "sh":
                continue
            sh = res[str(operands[0])]
            objs.append({key: sh.get(key) for key in sh.keys()})
            k = len(sh.Decode) // 2 - 2
            per_row = int(sh.VerticesPerRow)
            bc = int(sh.BitsPerCoordinate) // 8
            raw = np.frombuffer(sh.read_bytes(), np.uint8)    # pikepdf undoes the predictor
            rec = raw.reshape(-1, per_row, 2 * bc + k).astype(np.int64)
            x = sum(rec[..., i] << (8 * (bc - 1 - i)) for i in range(bc))
            y = sum(rec[..., bc + i] << (8 * (bc - 1 - i)) for i in range(bc))
            d = [float(v) for v in sh.Decode]
            top = 2 ** (8 * bc) - 1
            xs, ys = d[0] + x * (d[1] - d[0]) / top, d[2] + y * (d[3] - d[2]) / top
            # Colour codes through their /Decode ranges.
            lo, hi = np.array(d[4::2]), np.array(d[5::2])
            colors = lo + rec[..., 2 * bc:] * (hi - lo) / 255.0
            if per_row > 1 and xs[0, 0] == xs[0, 1]:
                # A transposed lattice (its rows are columns of points):
                # the same cells and diagonals, read back as image rows.
                xs, ys, colors = xs.T, ys.T, colors.transpose(1, 0, 2)
            # A lattice: x varies along rows only, y down columns only.
            assert np.all(xs == xs[:1]) and np.all(ys == ys[:, :1])
            assert np.all(np.diff(xs[0]) > 0) and np.all(np.diff(ys[:, 0]) > 0)
            bbox = tuple(float(v) for v in sh.BBox)
            out.append((ys[:, 0], xs[0], colors, bbox))
    return out, objs


_STOP = re.compile(r"l(-?[\d.]+),(-?[\d.]+)$")


def svg_patches(path):
    """Every patch of every ``<meshgradient>``, read by the SVG 2 stop rules.

    Returns a list per mesh gradient of ``(corners (P, 4, 2), colors (P, 4, 3))``,
    corners in the order top-left, top-right, bottom-right, bottom-left, and
    the gradients' ``type`` attribute.
    """
    ns = "{http://www.w3.org/2000/svg}"
    root = ET.parse(path).getroot()
    grads = []
    for g in root.iter(f"{ns}meshgradient"):
        pos = {(0, 0): np.array([float(g.get("x")), float(g.get("y"))])}
        col = {}
        for i, row in enumerate(g.findall(f"{ns}meshrow")):
            for j, patch in enumerate(row.findall(f"{ns}meshpatch")):
                stops = patch.findall(f"{ns}stop")
                # Stops give the edges leaving corners 0..3 (top, right,
                # bottom, left) and those corners' colours; an edge shared
                # with the patch above or to the left is not repeated.
                sides = [e for e in range(4) if not (e == 0 and i > 0) and not (e == 3 and j > 0)]
                assert len(stops) == len(sides)
                corner = [(i, j), (i, j + 1), (i + 1, j + 1), (i + 1, j)]
                for e, stop in zip(sides, stops):
                    a, b = corner[e], corner[(e + 1) % 4]
                    m = _STOP.match(stop.get("path"))
                    rgb = stop.get("stop-color")
                    c = np.array([int(rgb[1:3], 16), int(rgb[3:5], 16), int(rgb[5:7], 16)]) / 255
                    assert a not in col or np.array_equal(col[a], c), "a corner has one colour"
                    col[a] = c
                    end = pos[a] + np.array([float(m.group(1)), float(m.group(2))])
                    if b in pos:
                        assert np.allclose(pos[b], end), "patch edges meet"
                    pos[b] = end
        n_rows, n_cols = max(r for r, _ in pos), max(c for _, c in pos)
        cells = [[(i, j), (i, j + 1), (i + 1, j + 1), (i + 1, j)]
                 for i in range(n_rows) for j in range(n_cols)]
        grads.append((np.array([[pos[c] for c in cs] for cs in cells]),
                      np.array([[col[c] for c in cs] for cs in cells]), g.get("type")))
    return grads
