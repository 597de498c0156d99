"""Tests for gradmesh.export: tessellation, PDF (pikepdf, MuPDF, poppler) and SVG (Inkscape)."""

import os
import shutil
import subprocess

import numpy as np
import pytest

from gradmesh.names import PRESETS
from gradmesh.coords import cmv_interpolate
from gradmesh.export import export, tessellate, write_pdf, write_svg
from gradmesh.io import read_image
from gradmesh.mesh import GradientMesh
from gradmesh.pipeline import VectorizeOptions, start_mesh
from gradmesh.raster import render
from gradmesh.simplify import simplify

from test_gmz import moved_mesh

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
SAMPLES = ["astronaut", "camera", "chelsea", "coffee", "smooth"]


def psnr(a, b):
    return 10 * np.log10(1.0 / np.mean((np.asarray(a, float) - b) ** 2))


def ours(mesh, scale):
    """``gradmesh rasterize`` at ``scale``: the render clipped and rounded to 8 bits."""
    return np.round(np.clip(render(mesh, scale=scale), 0, 1) * 255) / 255


@pytest.fixture(scope="module")
def sample_meshes():
    """Every bundled sample, centre 64x64 crop, fitted and simplified at the default preset."""
    options = VectorizeOptions(**PRESETS["balanced"])
    out = {}
    for name in SAMPLES:
        img = read_image(os.path.join(ROOT, "samples", f"{name}.png"))
        h, w = img.pixels.shape[:2]
        px = np.ascontiguousarray(img.pixels[h // 2 - 32:h // 2 + 32, w // 2 - 32:w // 2 + 32])
        mesh = start_mesh(px, options, channels=img.channels)[0]
        out[name] = simplify(mesh, px, options.threshold, metric=options.metric)[0].mesh
    return out


def test_triangles_match_the_interpolant_within_tolerance():
    m = moved_mesh()
    tol = 2.0
    t = tessellate(m, tol)
    rng = np.random.default_rng(5)
    worst = 0.0
    for f in range(m.n_faces):
        sel = np.flatnonzero(t.face == f)
        # Pieces tile the face: their areas add up to its area.
        p = t.points[sel]
        e1, e2 = p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]
        areas = 0.5 * np.abs(e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0])
        assert np.isclose(areas.sum(), m.face_areas()[f], rtol=1e-9)
        bary = rng.dirichlet(np.ones(3), size=len(sel))
        pts = np.einsum("sc,scd->sd", bary, p)
        lin = np.einsum("sc,sck->sk", bary, t.colors[sel])
        nodes = m.faces[f]
        ref = cmv_interpolate(m.positions[nodes], m.colors[nodes], m.gradients[nodes], pts)
        worst = max(worst, np.abs(lin - np.clip(ref, 0, 1)).max() * 255)
    assert worst <= tol * 1.05
    assert worst > tol / 8     # the tolerance is used, not wasted
    assert np.all(np.diff(t.face) >= 0)


def naive_pieces(m, tol):
    """The split rule of ``tessellate`` without its bookkeeping: every triangle of a
    generation evaluates its own three edge midpoints with ``cmv_interpolate``.

    Returns the pieces ``(S, 3, 2)``, their colours ``(S, 3, k)`` and the number of
    distinct points evaluated (face triangle corners and tested midpoints).
    """
    from gradmesh.export import _kernels as K

    flat, offsets = m.flat_faces()
    corners = m.positions[flat]
    n_tris = len(flat) - 2 * m.n_faces
    tris, tri_face = np.empty((n_tris, 3), np.int64), np.empty(n_tris, np.int64)
    K.triangulate(np.ascontiguousarray(corners), offsets, tris, tri_face)
    eff = 0.75 * tol / 255
    pieces, colors, evaluated = [], [], 0
    for t in range(n_tris):
        nodes = m.faces[tri_face[t]]

        def value(p):
            out = cmv_interpolate(m.positions[nodes], m.colors[nodes], m.gradients[nodes],
                                  p.reshape(-1, 2))
            return np.clip(out, 0, 1).reshape(p.shape[:-1] + (-1,))

        xy = corners[tris[t]][None]
        col = value(xy)
        evaluated += 3
        for depth in range(K.MAX_DEPTH + 1):
            if depth == K.MAX_DEPTH:
                pieces.append(xy)
                colors.append(col)
                break
            mid = 0.5 * (xy + xy[:, [1, 2, 0]])
            evaluated += len({tuple(p) for p in mid.reshape(-1, 2)})
            mcol = value(mid)
            err = np.abs(mcol - 0.5 * (col + col[:, [1, 2, 0]])).max(axis=(1, 2))
            keep = err <= eff
            pieces.append(xy[keep])
            colors.append(col[keep])
            s = ~keep
            if not s.any():
                break
            p3 = np.concatenate([xy[s], mid[s]], axis=1)
            c3 = np.concatenate([col[s], mcol[s]], axis=1)
            # corner children (q, mid q, mid q - 1), then the middle one
            idx = np.array([[0, 3, 5], [1, 4, 3], [2, 5, 4], [3, 4, 5]])
            xy = p3[:, idx].reshape(-1, 3, 2)
            col = c3[:, idx].reshape(-1, 3, m.n_channels)
    return np.concatenate(pieces), np.concatenate(colors), evaluated


def test_pieces_match_the_naive_split_and_each_point_is_evaluated_once():
    from gradmesh import _raster_kernels as RK
    from gradmesh.export import _kernels as K

    m = moved_mesh()
    tol = 2.0
    ref_xy, ref_col, evaluated = naive_pieces(m, tol)
    t = tessellate(m, tol)
    assert len(t.face) == len(ref_xy) > 100
    order_t = np.lexsort(t.points.reshape(-1, 6).T)
    order_r = np.lexsort(ref_xy.reshape(-1, 6).T)
    assert np.array_equal(t.points[order_t], ref_xy[order_r])
    assert np.allclose(t.colors[order_t], ref_col[order_r], rtol=0, atol=1e-9)
    # The kernel evaluates each distinct point of a face triangle once.
    flat, offsets = m.flat_faces()
    corners = np.ascontiguousarray(m.positions[flat])
    n_tris = len(flat) - 2 * m.n_faces
    tris, tri_face = np.empty((n_tris, 3), np.int64), np.empty(n_tris, np.int64)
    K.triangulate(corners, offsets, tris, tri_face)
    *_, n_eval = K.refine_block(RK.CMV, corners, offsets, flat, *RK.face_frames(corners, offsets),
                                m.colors, m.gradients, tris, tri_face, 0, n_tris,
                                0.75 * tol / 255)
    assert n_eval == evaluated


def test_tessellation_does_not_depend_on_the_block_split(monkeypatch):
    import importlib

    T = importlib.import_module("gradmesh.export.tessellate")   # the module, not the function
    m = moved_mesh()
    a = tessellate(m, 1.0)
    monkeypatch.setattr(T, "_BLOCKS", 3)
    b = tessellate(m, 1.0)
    assert all(np.array_equal(x, y) for x, y in zip(a, b))


def test_bad_tolerance_and_channels():
    m = moved_mesh()
    with pytest.raises(ValueError, match="tolerance"):
        tessellate(m, 0.0)
    gray_alpha = m.copy()
    gray_alpha.channels = ("Y", "A")
    gray_alpha.colors = gray_alpha.colors[:, :2].copy()
    gray_alpha.gradients = gray_alpha.gradients[:, :2].copy()
    with pytest.raises(ValueError, match="gray or RGB"):
        write_pdf(gray_alpha, "unused.pdf")
    with pytest.raises(ValueError, match=r"\.pdf or \.svg"):
        export(m, "out.png")


def decode_type4(shading, width, height, k):
    """Triangles ``(S, 3, 2)`` and colours ``(S, 3, k)`` from a type 4 shading stream."""
    raw = np.frombuffer(shading.read_bytes(), np.uint8)
    rec = 1 + 6 + 2 * k
    v = raw.reshape(-1, rec).astype(np.int64)
    assert np.all(v[:, 0] == 0)                       # edge flag 0 everywhere
    x = (v[:, 1] << 16) | (v[:, 2] << 8) | v[:, 3]
    y = (v[:, 4] << 16) | (v[:, 5] << 8) | v[:, 6]
    c = (v[:, 7::2] << 8) | v[:, 8::2]
    xy = np.column_stack([x * width, y * height]) / (2 ** 24 - 1)
    return xy.reshape(-1, 3, 2), (c / 65535).reshape(-1, 3, k)


def raster_triangles(tris, cols, height, width):
    """Reference rasterizer: each pixel centre shaded linearly by the last triangle holding it."""
    out = np.full((height, width, cols.shape[2]), np.nan)
    for t, c in zip(tris, cols):
        lo = np.maximum(np.floor(t.min(0) - 0.5).astype(int), 0)
        hi = np.minimum(np.ceil(t.max(0) + 0.5).astype(int), [width, height])
        yy, xx = np.mgrid[lo[1]:hi[1], lo[0]:hi[0]] + 0.5
        a, b, d = t
        m = np.array([b - a, d - a]).T
        if abs(np.linalg.det(m)) < 1e-12:
            continue
        uv = np.linalg.solve(m, np.stack([xx.ravel() - a[0], yy.ravel() - a[1]]))
        bary = np.stack([1 - uv[0] - uv[1], uv[0], uv[1]])
        inside = np.all(bary >= -1e-9, axis=0)
        val = (bary[:, inside].T @ c)
        out[(yy.ravel()[inside] - 0.5).astype(int), (xx.ravel()[inside] - 0.5).astype(int)] = val
    return out


def test_pdf_structure_parses_with_pikepdf(tmp_path):
    import pikepdf

    m = moved_mesh()
    path = tmp_path / "m.pdf"
    stats = write_pdf(m, path, tolerance=1.0, dpi=144)
    with pikepdf.open(path) as pdf:
        assert len(pdf.pages) == 1
        page = pdf.pages[0]
        assert [float(v) for v in page.MediaBox] == [0, 0, m.width / 2, m.height / 2]
        shadings = page.Resources.Shading
        total, tris = 0, []
        for name in sorted(shadings.keys(), key=lambda s: int(s[3:])):
            sh = shadings[name]
            assert sh.ShadingType == 4 and sh.ColorSpace == pikepdf.Name.DeviceRGB
            assert (sh.BitsPerCoordinate, sh.BitsPerComponent, sh.BitsPerFlag) == (24, 16, 8)
            assert "/Function" not in sh
            assert [float(v) for v in sh.Decode] == [0, m.width, 0, m.height, 0, 1, 0, 1, 0, 1]
            xy, col = decode_type4(sh, m.width, m.height, 3)
            total += len(xy)
            tris.append((xy, col))
        assert total == stats["triangles"]
        ops = [str(op) for _, op in pikepdf.parse_content_stream(page)]
        assert ops == ["q", "cm"] + ["sh"] * len(shadings) + ["Q"]
    xy = np.concatenate([t[0] for t in tris])
    col = np.concatenate([t[1] for t in tris])
    # The file's own triangles, shaded at pixel centres by an independent
    # rasterizer, reproduce the mesh's render.
    ref = raster_triangles(xy, col, m.height, m.width)
    assert not np.isnan(ref).any()
    assert psnr(ref, np.clip(render(m), 0, 1)) >= 50


def test_outputs_are_deterministic(tmp_path):
    m = moved_mesh()
    for ext in ("pdf", "svg"):
        a, b = tmp_path / f"a.{ext}", tmp_path / f"b.{ext}"
        export(m, a, tolerance=2.0)
        export(m.copy(), b, tolerance=2.0)
        assert a.read_bytes() == b.read_bytes(), ext


def mupdf_render(path, scale, k):
    import pymupdf

    with pymupdf.open(path) as doc:
        pix = doc[0].get_pixmap(matrix=pymupdf.Matrix(scale, scale), alpha=False,
                                colorspace=pymupdf.csRGB if k == 3 else pymupdf.csGRAY)
        return np.frombuffer(pix.samples, np.uint8).reshape(pix.height, pix.width, k) / 255


@pytest.mark.parametrize("name", SAMPLES)
def test_pdf_rendered_by_mupdf_matches_our_render(sample_meshes, tmp_path, name):
    m = sample_meshes[name]
    path = tmp_path / "m.pdf"
    write_pdf(m, path)
    at4 = mupdf_render(path, 4, m.n_channels)
    ref4 = ours(m, 4)
    # MuPDF's triangle filler paints each pixel row from its top edge, not
    # its centre (README, "Compact files and vector export").  Against our
    # render sampled there the file must be faithful; against the centred
    # render the default preset's sharp meshes lose what that half pixel
    # costs (measured at cell 4 / threshold 8: 38.4-51.8 dB at 4x, 26.1-50.2
    # at 1x; the 40 dB is not reached at 1x, nor at 4x on camera
    # and astronaut).
    tops = m.copy()
    tops.positions = tops.positions + np.array([0.0, 0.5 / 4])
    assert psnr(at4[1:-1, 1:-1], ours(tops, 4)[1:-1, 1:-1]) >= 39.5
    assert psnr(at4, ref4) >= 37.5
    # No unpainted pixel between pieces (they would be white).
    assert np.abs(at4 - ref4).max() < 0.25
    assert psnr(mupdf_render(path, 1, m.n_channels), ours(m, 1)) >= 25


@pytest.mark.skipif(shutil.which("pdftoppm") is None, reason="poppler's pdftoppm not installed")
def test_pdf_rendered_by_poppler(sample_meshes, tmp_path):
    m = sample_meshes["smooth"]
    write_pdf(m, tmp_path / "m.pdf")
    subprocess.run(["pdftoppm", "-r", "288", "-png", "-singlefile", str(tmp_path / "m.pdf"),
                    str(tmp_path / "pp")], check=True, capture_output=True)
    got = read_image(str(tmp_path / "pp.png")).pixels[..., :3]
    assert psnr(got, ours(m, 4)) >= 40


@pytest.mark.skipif(shutil.which("inkscape") is None, reason="inkscape not installed")
def test_svg_rendered_by_inkscape(sample_meshes, tmp_path):
    m = sample_meshes["smooth"]
    write_svg(m, tmp_path / "m.svg")
    text = (tmp_path / "m.svg").read_text()
    assert "<meshgradient" in text and "browsers do not draw" in text.lower()
    subprocess.run(["inkscape", str(tmp_path / "m.svg"), "--export-type=png",
                    f"--export-filename={tmp_path / 'ink.png'}", f"--export-width={m.width}",
                    "--export-background=white", "--export-background-opacity=1"],
                   check=True, capture_output=True, timeout=300)
    got = read_image(str(tmp_path / "ink.png")).pixels[..., :3]
    assert psnr(got, ours(m, 1)) >= 35


def svg_pieces(path):
    """The drawn pieces of an SVG of mesh gradients, read with ``xml.etree``, in paint
    order: triangle outlines of the filled paths ``(S, 3, 2)``, and their patches' corners
    ``(S, 4, 2)`` and corner colours ``(S, 4, 3)`` (the SVG 2 mesh gradient rules: a
    stop's colour is at the corner its path starts from)."""
    import re
    import xml.etree.ElementTree as ET

    svg = "{http://www.w3.org/2000/svg}"
    root = ET.parse(path).getroot()
    nums = lambda text: [float(v) for v in re.findall(r"-?[\d.]+(?:e-?\d+)?", text)]  # noqa: E731
    patches = {}
    for grad in root.iter(svg + "meshgradient"):
        assert grad.get("gradientUnits") == "userSpaceOnUse"
        rows = list(grad)
        stops = list(rows[0][0])
        assert len(rows) == 1 and rows[0].tag == svg + "meshrow" and len(rows[0]) == 1
        assert len(stops) == 4 and all(s.tag == svg + "stop" for s in stops)
        x, y = float(grad.get("x")), float(grad.get("y"))
        corners, colours = [], []
        for stop in stops:
            d = stop.get("path").strip()
            assert d[0] in "lc", d  # relative line or cubic; its end is the next corner
            corners.append((x, y))
            colour = stop.get("stop-color")
            colours.append((int(colour[1:3], 16), int(colour[3:5], 16), int(colour[5:7], 16)))
            dx, dy = nums(d[1:])[-2:]
            x, y = x + dx, y + dy
        assert abs(x - corners[0][0]) + abs(y - corners[0][1]) <= 4e-3  # the patch closes
        patches[grad.get("id")] = (corners, colours)
    outlines, corners, colours = [], [], []
    for p in root.iter(svg + "path"):
        d = p.get("d")
        assert re.fullmatch(r"M[-\d.,]+L[-\d.,]+L[-\d.,]+Z", d), d
        outlines.append(np.reshape(nums(d), (3, 2)))
        patch = patches[re.fullmatch(r"url\(#(.+)\)", p.get("fill")).group(1)]
        corners.append(patch[0])
        colours.append(patch[1])
    return np.array(outlines), np.array(corners), np.array(colours) / 255


def barycentric(tri, pts):
    """Barycentric coordinates ``(..., 3)`` of ``pts (..., 2)`` in triangles ``tri (..., 3, 2)``."""
    a = tri[..., 0, :]
    m = np.stack([tri[..., 1, :] - a, tri[..., 2, :] - a], axis=-1)
    uv = np.linalg.solve(m, (pts - a)[..., None])[..., 0]
    return np.concatenate([1 - uv.sum(axis=-1, keepdims=True), uv], axis=-1)


def patch_colour(corners, colours, pts):
    """Colours ``(S, n, 3)`` of patches ``(S, 4, ...)`` at ``pts (S, n, 2)``.  Each patch has
    one collapsed side (corners 2 and 3 equal): the bilinear Coons patch is then linear
    in the barycentric coordinates of its triangle."""
    assert np.allclose(corners[:, 2], corners[:, 3], atol=2e-3)
    tri = np.broadcast_to(corners[:, None, :3], pts.shape[:2] + (3, 2))
    return np.einsum("snc,sck->snk", barycentric(tri, pts), colours[:, :3])


def last_piece(outlines, pts):
    """Per point, the last piece whose outline holds it (-1 if none)."""
    from scipy.spatial import cKDTree

    lo, hi = outlines.min(axis=1), outlines.max(axis=1)
    hits = cKDTree(pts).query_ball_point((lo + hi) / 2, np.hypot(*(hi - lo).T) / 2 + 1e-9)
    piece = np.repeat(np.arange(len(outlines)), [len(h) for h in hits])
    point = np.concatenate([np.asarray(h, int) for h in hits])
    inside = np.all(barycentric(outlines[piece], pts[point]) >= 0, axis=1)
    owner = np.full(len(pts), -1)
    np.maximum.at(owner, point[inside], piece[inside])
    return owner


@pytest.mark.parametrize("gray", [False, True], ids=["rgb", "gray"])
def test_svg_content_matches_tessellation_and_render(tmp_path, gray):
    m = moved_mesh()
    if gray:  # one channel, its colours past 0 and 1 in places (clipped on display)
        m = GradientMesh(m.positions, m.faces, width=m.width, height=m.height, channels=("Y",),
                         colors=1.3 * m.colors[:, :1] - 0.15, gradients=m.gradients[:, :1])
    path = tmp_path / "m.svg"
    write_svg(m, path)
    outlines, corners, colours = svg_pieces(path)
    t = tessellate(m)
    grey = lambda c: np.repeat(c, 3, axis=-1) if c.shape[-1] == 1 else c  # noqa: E731
    # The piece painting each tessellation triangle's centre (the last one holding
    # it) shades the triangle with its corner colours: its patch, extended
    # linearly to the triangle's corners, has their colours there.
    owner = last_piece(outlines, t.points.mean(axis=1))
    assert np.all(owner >= 0)
    got = patch_colour(corners[owner], colours[owner], t.points)
    assert np.abs(got - grey(t.colors)).max() <= 1 / 255
    # Drawn independently at the pixel centres, the file reproduces the render.
    ys, xs = np.mgrid[0:m.height, 0:m.width] + 0.5
    centres = np.column_stack([xs.ravel(), ys.ravel()])
    owner = last_piece(outlines, centres)
    assert np.all(owner >= 0)
    img = patch_colour(corners[owner], colours[owner], centres[:, None])[:, 0]
    assert psnr(img, grey(np.clip(render(m), 0, 1)).reshape(-1, 3)) >= 45
