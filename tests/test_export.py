"""Tests for gradmesh.export: lattice tiles, PDF (pikepdf, MuPDF, poppler) and SVG (Inkscape)."""

import os

import numpy as np
import pytest

import viewers
from gradmesh.formats import gmz
from gradmesh.names import PRESETS
from gradmesh.coords import cmv_interpolate
from gradmesh.export import export, plan, write_pdf, write_svg
from gradmesh.export import _kernels as K
from gradmesh.export.lattice import STEPS, _size_errors, sample_grid
from gradmesh.export.svg import NOTE
from gradmesh.io import read_image
from gradmesh.mesh import GradientMesh
from gradmesh.pipeline import VectorizeOptions, start_mesh
from gradmesh.raster import render
from gradmesh.simplify import simplify
from lattice_reference import pdf_pieces, shade, svg_patches, tile_points

from test_gmz import moved_mesh

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
SAMPLES = ["astronaut", "camera", "chelsea", "coffee", "smooth"]


def psnr(a, b):
    return 10 * np.log10(1.0 / np.mean((np.asarray(a, float) - b) ** 2))


def ours(mesh, scale, shift=(0.0, 0.0)):
    """``gradmesh rasterize`` at ``scale`` (clipped, 8 bits), sampled ``shift`` device
    pixels from each pixel centre."""
    m = mesh.copy()
    m.positions = m.positions - np.asarray(shift) / scale
    return np.round(np.clip(render(m, scale=scale), 0, 1) * 255) / 255


def reference_colors(mesh, points):
    """The mesh's interpolant at ``points (n, 2)`` face by face with ``cmv_interpolate``."""
    from matplotlib.path import Path

    out = np.empty((len(points), mesh.n_channels))
    # Points on the image border belong to the face just inside.
    inside = np.clip(points, 1e-6, [mesh.width - 1e-6, mesh.height - 1e-6])
    done = np.zeros(len(points), bool)
    for f, nodes in enumerate(mesh.faces):
        sel = ~done & Path(mesh.positions[nodes]).contains_points(inside, radius=1e-9)
        if sel.any():
            out[sel] = cmv_interpolate(mesh.positions[nodes], mesh.colors[nodes],
                                       mesh.gradients[nodes], inside[sel])
            done |= sel
    assert done.all()
    return np.clip(out, 0, 1)


@pytest.fixture(scope="module")
def sample_meshes():
    """Every bundled sample, centre 64x64 crop, fitted and simplified at the default preset,
    with its crop."""
    options = VectorizeOptions(**PRESETS["balanced"])
    out = {}
    for name in SAMPLES:
        img = read_image(os.path.join(ROOT, "samples", f"{name}.png"))
        h, w = img.pixels.shape[:2]
        px = np.ascontiguousarray(img.pixels[h // 2 - 32:h // 2 + 32, w // 2 - 32:w // 2 + 32])
        mesh = start_mesh(px, options, channels=img.channels)[0]
        out[name] = (simplify(mesh, px, options.threshold, metric=options.metric)[0].mesh, px)
    return out


def test_grid_samples_are_the_interpolant_at_grid_points():
    m = moved_mesh()
    grid = sample_grid(m, 2)
    assert grid.shape == (2 * m.height + 1, 2 * m.width + 1, 3)
    rng = np.random.default_rng(1)
    r = np.concatenate([[0, 2 * m.height], rng.integers(0, 2 * m.height + 1, 300)])
    c = np.concatenate([[0, 2 * m.width], rng.integers(0, 2 * m.width + 1, 300)])
    ref = reference_colors(m, np.column_stack([c, r]) / 2.0)
    # The border is reached by enlarging the mesh by 1e-7 (far below 1/255).
    assert np.abs(grid[r, c] - ref).max() < 1e-6


@pytest.mark.parametrize("mode", [K.TRIANGLES, K.BILINEAR])
@pytest.mark.parametrize("tol, levels", [(1.0, 255), (6.0, 255), (6.0, 85)])
@pytest.mark.parametrize("prune", [False, True])
def test_tiles_cover_the_grid_once_and_meet_the_tolerance(mode, tol, levels, prune):
    m = moved_mesh()
    lat = plan(m, tol, mode, vertex_cost=2.0, tile_cost=100.0, margin=1, levels=levels,
               prune=prune)
    assert lat.levels == levels and lat.colors.max() <= levels
    ref = sample_grid(m, 2)
    nr, nc = ref.shape[0] - 1, ref.shape[1] - 1
    cover = np.zeros((nr, nc), int)
    worst = 0.0
    kept = 0
    for t, tile in enumerate(lat.tiles):
        rows, cols = lat.axes(t)
        # A regular lattice, or one pruned: its rows and columns are the
        # regular lattice's, the tile's sides included.
        regular = tile_points(tile)
        assert set(rows) <= set(regular[0]) and set(cols) <= set(regular[1])
        assert (rows[0], rows[-1], cols[0], cols[-1]) == tuple(tile[:4])
        assert np.all(np.diff(rows) > 0) and np.all(np.diff(cols) > 0)
        kept += len(rows) * len(cols) - len(regular[0]) * len(regular[1])
        cover[rows[0]:rows[-1], cols[0]:cols[-1]] += 1
        # The tile's shading at every grid point inside it, by hand.
        gy, gx = np.arange(rows[0], rows[-1] + 1), np.arange(cols[0], cols[-1] + 1)
        for i in gy:
            a = min(np.searchsorted(rows, i, side="right") - 1, len(rows) - 2)
            v = (i - rows[a]) / (rows[a + 1] - rows[a])
            for j in gx:
                b = min(np.searchsorted(cols, j, side="right") - 1, len(cols) - 2)
                u = (j - cols[b]) / (cols[b + 1] - cols[b])
                q = lat.colors[np.ix_(rows[a:a + 2], cols[b:b + 2])] / levels
                if mode == K.BILINEAR:
                    val = (1 - v) * ((1 - u) * q[0, 0] + u * q[0, 1]) + v * (
                        (1 - u) * q[1, 0] + u * q[1, 1])
                elif u + v <= 1:
                    val = q[0, 0] + u * (q[0, 1] - q[0, 0]) + v * (q[1, 0] - q[0, 0])
                else:
                    val = q[1, 1] + (1 - u) * (q[1, 0] - q[1, 1]) + (1 - v) * (q[0, 1] - q[1, 1])
                worst = max(worst, np.abs(val - ref[i, j]).max() * 255)
    assert np.array_equal(cover, np.ones_like(cover))
    assert kept < 0 if prune else kept == 0        # pruning drops points
    assert worst <= tol + 1e-9
    assert worst > tol / 4        # the tolerance is used, not wasted
    assert abs(worst - lat.error) < 1e-9


@pytest.mark.parametrize("mode", [K.TRIANGLES, K.BILINEAR])
def test_tile_errors_from_quadrants_are_the_direct_ones(mode):
    # The planner takes a tile's errors at steps up to half its side from its
    # quadrants, and stops scanning past the tolerance: both must give the
    # errors of every step computed over the whole tile where they meet it.
    m = moved_mesh()
    ref = sample_grid(m, 2)
    q = np.round(ref * 255).astype(np.uint8)
    tol, err = 3 / 255, None
    for size in (16, 32, 64):
        nty, ntx = -(-(ref.shape[0] - 1) // size), -(-(ref.shape[1] - 1) // size)
        err = _size_errors(ref, q, 255.0, size, mode, tol, err, nty, ntx)
        direct = np.full(err.shape, np.inf)
        K.tile_errors(ref, q, 255.0, size, STEPS, mode, np.inf, direct)
        meets = direct <= tol
        assert meets.any() and not meets.all()
        assert np.array_equal(err <= tol, meets)
        assert np.abs(err[meets] - direct[meets]).max() < 1e-12
        assert np.abs(err[:, :, 0] - direct[:, :, 0]).max() < 1e-12     # step 1: exact


def test_bad_tolerance_and_channels(tmp_path):
    m = moved_mesh()
    for tol in (0.0, -1.0, float("nan"), float("inf")):
        with pytest.raises(ValueError, match="tolerance"):
            write_pdf(m, tmp_path / "x.pdf", tolerance=tol)
    cmyk = m.copy()
    cmyk.channels = ("C", "M", "Y", "K")
    cmyk.colors = np.column_stack([m.colors, m.colors[:, :1]])
    cmyk.gradients = np.concatenate([m.gradients, m.gradients[:, :1]], axis=1)
    for writer in (write_pdf, write_svg):
        with pytest.raises(ValueError, match="gray, RGB or RGBA"):
            writer(cmyk, tmp_path / "x.out")
    with pytest.raises(ValueError, match=r"\.pdf or \.svg"):
        export(m, tmp_path / "out.png")
    assert os.listdir(tmp_path) == []


@pytest.mark.parametrize("tol, levels", [(1.0, 255), (4.0, 64)])
def test_pdf_shadings_parse_with_pikepdf_and_reproduce_the_mesh(tmp_path, monkeypatch, tol,
                                                                levels):
    import importlib

    import pikepdf

    # Tiles that pay: the planner splits down to the smallest, so tiles meet inside the page.
    monkeypatch.setattr(importlib.import_module("gradmesh.export.pdf"), "_TILE_BYTES", -1e9)
    m = moved_mesh()
    path = tmp_path / "m.pdf"
    stats = write_pdf(m, path, tolerance=tol, dpi=144)
    assert stats["tiles"] >= 12
    with pikepdf.open(path) as pdf:
        assert [float(v) for v in pdf.pages[0].MediaBox] == [0, 0, m.width / 2, m.height / 2]
    pieces, shadings = pdf_pieces(path)
    assert len(shadings) == stats["tiles"]
    for sh in shadings:
        assert sh["/ShadingType"] == 5 and sh["/ColorSpace"] == pikepdf.Name.DeviceRGB
        # Small tiles: one byte per coordinate.
        assert (sh["/BitsPerCoordinate"], sh["/BitsPerComponent"]) == (8, 8)
        assert "/Function" not in sh and "/BitsPerFlag" not in sh
        d = [float(v) for v in sh["/Decode"]]
        # Codes in half-pixel steps from the tile's corner; colour codes
        # 0 .. levels mapped onto [0, 1].
        assert d[1] - d[0] == d[3] - d[2] == 255 / 2 and d[4:] == [0, 255 / levels] * 3
        assert d[0] * 2 == int(d[0] * 2) and d[2] * 2 == int(d[2] * 2)
        assert sh["/DecodeParms"].Predictor >= 10
        assert all(2 * float(v) == int(2 * float(v)) for v in sh["/BBox"])
    assert sum(len(ys) * len(xs) for ys, xs, _, _ in pieces) == stats["vertices"]
    # Lattices written transposed: a row of the lattice is a column of points.
    assert [int(sh["/VerticesPerRow"]) for sh in shadings] == [len(ys) for ys, *_ in pieces]
    assert any(len(ys) != len(xs) for ys, xs, *_ in pieces)
    # Each lattice reaches one grid point (half a pixel) beyond its /BBox
    # inside the image, and the boxes tile the page.
    boxes = np.array([b for *_, b in pieces])
    assert np.isclose(((boxes[:, 2] - boxes[:, 0]) * (boxes[:, 3] - boxes[:, 1])).sum(),
                      m.width * m.height)
    for ys, xs, _, (x0, y0, x1, y1) in pieces:
        assert xs[0] == max(x0 - 0.5, 0) and xs[-1] == min(x1 + 0.5, m.width)
        assert ys[0] == max(y0 - 0.5, 0) and ys[-1] == min(y1 + 0.5, m.height)
    # Every vertex is a grid point with the interpolant's colour code.
    pts = np.concatenate([np.stack(np.meshgrid(xs, ys), -1).reshape(-1, 2)
                          for ys, xs, *_ in pieces])
    cols = np.concatenate([q.reshape(-1, 3) for _, _, q, _ in pieces])
    assert np.all(pts * 2 == np.round(pts * 2))
    assert np.allclose(cols * levels, np.round(cols * levels))
    assert np.abs(cols - reference_colors(m, pts)).max() <= 0.5 / levels + 1e-6
    # Clipped and painted in order by an independent rasterizer at pixel
    # centres, the file's lattices cover the page and reproduce the render.
    for scale in (1, 4):
        got = shade(pieces, m.height, m.width, scale)
        want = np.clip(render(m, scale=scale), 0, 1)
        assert not np.isnan(got).any()
        assert psnr(got, want) >= (50 if tol == 1 else 44)
        if scale == 1:     # pixel centres are grid points: within the tolerance
            assert np.abs(got - want).max() * 255 <= tol + 1e-3


def test_pdf_large_tiles_take_two_bytes_per_coordinate(tmp_path):
    # A linear ramp, which CMV reproduces: tiles up to 128 px, and a lattice
    # with its margin spanning more than 255 half-pixel steps.
    m = GradientMesh.regular(200, 150, 2, 2, ("Y",))
    slope = np.array([0.3 / 200, 0.3 / 150])
    m.colors = (0.2 + m.positions @ slope)[:, None]
    m.gradients = np.broadcast_to(slope, (m.n_nodes, 1, 2)).copy()
    path = tmp_path / "m.pdf"
    write_pdf(m, path, tolerance=2.0)
    pieces, shadings = pdf_pieces(path)
    bits = [int(sh["/BitsPerCoordinate"]) for sh in shadings]
    spans = [max(ys[-1] - ys[0], xs[-1] - xs[0]) * 2 for ys, xs, _, _ in pieces]
    assert set(bits) == {8, 16}
    assert all((b == 8) == (s < 256) for b, s in zip(bits, spans))
    got = shade(pieces, m.height, m.width, 1)
    assert np.abs(got - np.clip(render(m), 0, 1)).max() * 255 <= 2.0 + 1e-6


def gray_mesh():
    """``moved_mesh`` with one channel, its colours past 0 and 1 in places (clipped on display)."""
    m = moved_mesh()
    return GradientMesh(m.positions, m.faces, width=m.width, height=m.height, channels=("Y",),
                        colors=2.0 * m.colors[:, :1] - 0.5, gradients=m.gradients[:, :1])


@pytest.mark.parametrize("gray", [False, True], ids=["rgb", "gray"])
def test_svg_patch_corners_are_the_interpolant(tmp_path, gray):
    m = gray_mesh() if gray else moved_mesh()
    tol = 3.0
    stats = write_svg(m, tmp_path / "m.svg", tolerance=tol)
    text = (tmp_path / "m.svg").read_text()
    assert NOTE in text and "Inkscape" in NOTE and "browsers do not draw" in NOTE
    grads = svg_patches(tmp_path / "m.svg")
    assert len(grads) == stats["tiles"] and sum(len(c) for c, _, _ in grads) == stats["patches"]
    corners = np.concatenate([c.reshape(-1, 2) for c, _, _ in grads])
    colors = np.concatenate([q.reshape(-1, 3) for _, q, _ in grads])
    # A gray mesh's stops are gray: the one channel three times.
    want = np.repeat(reference_colors(m, corners), 3 // m.n_channels, axis=1)
    assert np.abs(colors - want).max() <= 0.5 / 255 + 1e-6
    if gray:
        assert want.min() == 0 and want.max() == 1      # clipped, as a display does
    # The patches tile the image: their areas add up to it.
    d1, d2 = corners.reshape(-1, 4, 2)[:, 2] - corners.reshape(-1, 4, 2)[:, 0], \
        corners.reshape(-1, 4, 2)[:, 3] - corners.reshape(-1, 4, 2)[:, 1]
    area = np.abs(d1[:, 0] * d2[:, 1] - d1[:, 1] * d2[:, 0]).sum() / 2
    assert np.isclose(area, m.width * m.height)
    # Bilinear patches within the tolerance at every grid point: at pixel
    # centres (grid points at FINE = 2) they are close to the render.
    pieces = []
    for c, q, _ in grads:
        xs, ys = np.unique(c[..., 0]), np.unique(c[..., 1])
        grid = np.empty((len(ys), len(xs), 3))
        for cell, qc in zip(c, q):
            for p, col in zip(cell, qc):
                grid[np.searchsorted(ys, p[1]), np.searchsorted(xs, p[0])] = col
        pieces.append((ys, xs, grid))
    got = shade(pieces, m.height, m.width, 1, bilinear=True)
    assert np.abs(got - np.clip(render(m), 0, 1)).max() * 255 <= tol + 0.5
    assert {t for _, _, t in grads} == {None}
    write_svg(m, tmp_path / "b.svg", tolerance=tol, bicubic=True)
    assert {t for _, _, t in svg_patches(tmp_path / "b.svg")} == {"bicubic"}


def test_svgz_is_the_gzipped_svg_of_fewer_colour_levels(tmp_path):
    import gzip

    m = moved_mesh()
    tol = 8.0
    stats = export(m, tmp_path / "m.svgz", tolerance=tol)
    assert stats["bytes"] == os.path.getsize(tmp_path / "m.svgz")
    (tmp_path / "m.svg").write_bytes(gzip.decompress((tmp_path / "m.svgz").read_bytes()))
    assert NOTE in (tmp_path / "m.svg").read_text()
    grads = svg_patches(tmp_path / "m.svg")
    assert sum(len(c) for c, _, _ in grads) == stats["patches"]
    corners = np.concatenate([c.reshape(-1, 2) for c, _, _ in grads])
    colors = np.concatenate([q.reshape(-1, 3) for _, q, _ in grads])
    # 51 levels at tolerance 8: every stop colour a multiple of 5 / 255,
    # the interpolant's colour rounded to the nearest.
    assert np.array_equal(np.round(colors * 255) % 5, np.zeros_like(colors))
    assert np.abs(colors - reference_colors(m, corners)).max() <= 0.5 / 51 + 1e-6
    plain = write_svg(m, tmp_path / "p.svg", tolerance=tol)
    assert stats["bytes"] < plain["bytes"] / 5


def test_outputs_are_deterministic(tmp_path):
    m = moved_mesh()
    for ext in ("pdf", "svg", "svgz"):
        a, b = tmp_path / f"a.{ext}", tmp_path / f"b.{ext}"
        export(m, a, tolerance=2.0)
        export(m.copy(), b, tolerance=2.0)
        assert a.read_bytes() == b.read_bytes(), ext


@pytest.mark.parametrize("name", SAMPLES)
def test_pdf_file_size_bound(sample_meshes, tmp_path, name):
    m, px = sample_meshes[name]
    st = write_pdf(m, tmp_path / "m.pdf")
    # Against the .gmz that vectorize writes (version 2, with the image).
    ratio = st["bytes"] / len(gmz.encode(m, image=px))
    assert ratio <= 20, ratio


# Where each viewer takes a pixel's colour, device pixels from its centre, at
# 1x and at 4x (docs/export.md): MuPDF at the top edge at 1x and the top-left
# corner at 4x, poppler at 1x at the corner its last painted neighbour
# touches (bottom right: the tiles are painted top-down, left to right), at
# 4x at the centre.
CONVENTION = {1: {"mupdf": (0.0, -0.5), "poppler": (0.5, 0.5)},
              4: {"mupdf": (-0.5, -0.5), "poppler": (0.0, 0.0)}}


@pytest.mark.parametrize("viewer", ["mupdf", "poppler"])
@pytest.mark.parametrize("name", SAMPLES)
def test_pdf_in_viewers_at_1x_and_4x(sample_meshes, tmp_path, name, viewer):
    if not viewers.have(viewer):
        pytest.skip(f"{viewer} not installed")
    m, src = sample_meshes[name]
    path = tmp_path / "m.pdf"
    write_pdf(m, path)
    k = m.n_channels
    own = psnr(ours(m, 1), src)
    for scale in (1, 4):
        got = viewers.VIEWERS[viewer](path, scale, k)
        # The file is faithful under the viewer's sampling convention ...
        assert psnr(got[1:-1, 1:-1], ours(m, scale, CONVENTION[scale][viewer])[1:-1, 1:-1]) >= 38
        # ... which is what it costs against our render and the source
        # (measured floors; at 1x MuPDF is 1.1-3.5 dB below the mesh's own
        # PSNR on the photographs' crops, poppler 1.6-5.2 dB).  Near 50 dB
        # the 8-bit colours and the viewers' integer arithmetic dominate.
        assert psnr(got, ours(m, scale)) >= (24 if scale == 1 else 34)
        if scale == 1:
            bound = psnr(ours(m, 1, CONVENTION[1][viewer]), src)
            assert psnr(got, src) >= min(bound - 0.8, 45)
            assert psnr(got, src) >= min(own - 6, 45)
    # No unpainted pixel between tiles (it would be white).
    assert np.abs(viewers.VIEWERS[viewer](path, 4, k) - ours(m, 4)).max() < 0.6


@pytest.mark.skipif(not viewers.have("inkscape"), reason="inkscape not installed")
@pytest.mark.parametrize("name", ["smooth", "chelsea"])
def test_svg_rendered_by_inkscape(sample_meshes, tmp_path, name):
    m, src = sample_meshes[name]
    write_svg(m, tmp_path / "m.svg", tolerance=2.0)
    got = viewers.inkscape(tmp_path / "m.svg", m.width, m.n_channels)
    assert psnr(got, ours(m, 1)) >= 35


def test_plan_of_several_levels_is_the_cheaper_single_plan():
    m = moved_mesh()
    single = [plan(m, 6.0, K.TRIANGLES, cost, 100.0, margin=1, levels=n)
              for n, cost in ((64, 1.5), (255, 2.0))]
    both = plan(m, 6.0, K.TRIANGLES, [1.5, 2.0], 100.0, margin=1, levels=[64, 255])
    want = min(single, key=lambda lat: lat.estimate)
    assert single[0].estimate != single[1].estimate
    assert both.levels == want.levels and both.estimate == want.estimate
    for got, ref in zip(both, want):
        assert np.array_equal(got, ref)
    with pytest.raises(ValueError, match="vertex_cost"):
        plan(m, 6.0, K.TRIANGLES, [1.5], 100.0, levels=[64, 255])
    with pytest.raises(ValueError, match="levels"):
        plan(m, 6.0, K.TRIANGLES, [1.5, 2.0], 100.0, levels=[64, 256])


def test_paeth_filter_of_a_batch_is_the_png_filter_of_each_image():
    from gradmesh.export.pdf import paeth_rows

    rec = np.random.default_rng(3).integers(0, 256, (3, 5, 7, 4)).astype(np.uint8)
    got = paeth_rows(rec)
    assert got.shape == (3, 5, 1 + 7 * 4)
    for g in range(3):
        # PNG's Paeth predictor byte by byte (RFC 2083), written out by hand.
        img = rec[g].reshape(5, -1).astype(int)
        for y in range(5):
            assert got[g, y, 0] == 4
            for x in range(img.shape[1]):
                a = img[y, x - 4] if x >= 4 else 0
                b = img[y - 1, x] if y else 0
                c = img[y - 1, x - 4] if x >= 4 and y else 0
                p = a + b - c
                pa, pb, pc = abs(p - a), abs(p - b), abs(p - c)
                pred = a if pa <= pb and pa <= pc else (b if pb <= pc else c)
                assert got[g, y, 1 + x] == (img[y, x] - pred) % 256
