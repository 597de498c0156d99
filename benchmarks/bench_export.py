"""Compact mesh file and vector export: sizes, fidelity and time.

For every bundled sample the mesh is fitted and simplified with the
``vectorize`` default preset (taken from ``gradmesh.names.PRESETS``, so the
figures follow the preset when it changes), then:

- ``.gmz`` (quantised and ``--exact``) against JSON and gzipped JSON, in bytes
  per node, with the quantised mesh's render against the float64 mesh's: the
  change in PSNR against the image and the largest pixel difference;
- PDF export at the default tolerance: triangles, bytes per face, time, and
  the render by MuPDF (PyMuPDF) at 1x and 4x against ``gradmesh rasterize``,
  the pieces rasterized exactly at 4x (pixel centres, no viewer), and our
  render sampled at the top of each pixel row instead of its centre (where
  MuPDF's scan converter samples) against our render, which bounds MuPDF at
  1x; with ``--poppler`` / ``--inkscape`` also poppler's ``pdftoppm`` (4x)
  and Inkscape's SVG render (1x);
- with ``--sweep`` the same for tolerances 0.5, 1, 2 and 4;
- the export time of a 1024x1024 default-preset mesh (``--large``, with the
  preset's position optimisation), CPU and wall seconds; with ``--before``
  also ``write_pdf`` as of commit ``BEFORE`` (before the single-pass
  refinement; ``_revision.py``) in the same run.

Run: ``python benchmarks/bench_export.py [--large [--before]] [--sweep] [--poppler]
[--inkscape]``.
"""

from __future__ import annotations

import argparse
import gzip
import os
import shutil
import subprocess
import sys
import tempfile
import time

import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)

from numba import njit, prange  # noqa: E402

from gradmesh.formats import jsonfile
from gradmesh.names import PRESETS  # noqa: E402
from gradmesh.formats import gmz  # noqa: E402
from gradmesh.export import DEFAULT_TOLERANCE, tessellate, write_pdf, write_svg  # noqa: E402
from gradmesh.pipeline import VectorizeOptions, start_mesh  # noqa: E402
from gradmesh.io import read_image  # noqa: E402
from gradmesh.metrics import psnr  # noqa: E402
from gradmesh.raster import render  # noqa: E402
from gradmesh.simplify import simplify  # noqa: E402

SAMPLES = ["astronaut", "camera", "chelsea", "coffee", "smooth"]
PHOTOS = SAMPLES[:4]
PRESET = "balanced"   # the vectorize default
# The export before the single-pass refinement (main when the work began).
BEFORE = "ceab79d"
# pdftoppm and Inkscape are run on files of at most this many triangles
# (an SVG holds about 400 bytes per triangle).
TOOL_LIMIT = 50_000


def default_mesh(pixels, channels, preset=PRESET):
    """What ``vectorize`` writes at ``preset``: start budget, simplification, optimisation."""
    from gradmesh.optimize import optimize_positions, schedule

    options = VectorizeOptions(**PRESETS[preset])
    mesh = start_mesh(pixels, options, channels=channels)[0]
    mesh = simplify(mesh, pixels, options.threshold, metric=options.metric)[0].mesh
    if not options.optimize:
        return mesh
    rounds, sweeps = schedule(*pixels.shape[:2], options.optimize)
    return optimize_positions(mesh, pixels, rounds=rounds, sweeps=sweeps)


def ours(mesh, scale):
    return np.round(np.clip(render(mesh, scale=scale), 0, 1) * 255) / 255


def db(a, b):
    return 10 * np.log10(1.0 / np.mean((np.asarray(a, float) - b) ** 2))


def timed(f):
    """``f()``, its CPU seconds (all threads) and wall seconds."""
    c, w = time.process_time(), time.perf_counter()
    out = f()
    return out, time.process_time() - c, time.perf_counter() - w


@njit(cache=True, parallel=True)
def _raster_pieces(xy, col, scale, out):
    """Shade each pixel centre of ``out (H, W, k)`` linearly by the last piece holding it."""
    h, w, k = out.shape
    for band in prange(16):
        r0, r1 = band * h // 16, (band + 1) * h // 16
        for t in range(xy.shape[0]):
            ax, ay = xy[t, 0, 0] * scale, xy[t, 0, 1] * scale
            bx, by = xy[t, 1, 0] * scale, xy[t, 1, 1] * scale
            cx, cy = xy[t, 2, 0] * scale, xy[t, 2, 1] * scale
            y0 = max(r0, int(np.floor(min(ay, by, cy))))
            y1 = min(r1, int(np.ceil(max(ay, by, cy))))
            det = (bx - ax) * (cy - ay) - (by - ay) * (cx - ax)
            if y1 <= y0 or det == 0.0:
                continue
            x0 = max(0, int(np.floor(min(ax, bx, cx))))
            x1 = min(w, int(np.ceil(max(ax, bx, cx))))
            for r in range(y0, y1):
                py = r + 0.5
                for c in range(x0, x1):
                    px = c + 0.5
                    u = ((px - ax) * (cy - ay) - (py - ay) * (cx - ax)) / det
                    v = ((bx - ax) * (py - ay) - (by - ay) * (px - ax)) / det
                    if u >= -1e-9 and v >= -1e-9 and u + v <= 1 + 1e-9:
                        for ch in range(k):
                            out[r, c, ch] = ((1 - u - v) * col[t, 0, ch] + u * col[t, 1, ch]
                                             + v * col[t, 2, ch])


def exact_db(mesh, tolerance, scale=4):
    """PSNR of the pieces rasterized at pixel centres against our render, at ``scale``."""
    t = tessellate(mesh, tolerance)
    ref = np.clip(render(mesh, scale=scale), 0, 1)
    out = np.full(ref.shape, np.nan)
    _raster_pieces(t.points, t.colors, float(scale), out)
    assert not np.isnan(out).any()
    return db(out, ref)


def row_top_db(mesh):
    """Our render sampled half a pixel up (row tops, as MuPDF samples) against our render."""
    up = mesh.copy()
    up.positions = up.positions + np.array([0.0, 0.5])
    return db(ours(up, 1)[1:], ours(mesh, 1)[1:])


def mupdf(path, scale, k):
    import pymupdf

    with pymupdf.open(path) as doc:
        pix = doc[0].get_pixmap(matrix=pymupdf.Matrix(scale, scale), alpha=False,
                                colorspace=pymupdf.csRGB if k == 3 else pymupdf.csGRAY)
        return np.frombuffer(pix.samples, np.uint8).reshape(pix.height, pix.width, k) / 255


def gmz_table(meshes, images):
    print(f"gmz at preset {PRESET!r} (cell {PRESETS[PRESET]['cell']:g}, threshold "
          f"{PRESETS[PRESET]['threshold']:g}); bytes per node")
    print(f"{'sample':>10s} {'nodes':>6s} {'json':>7s} {'json.gz':>7s} {'exact':>7s} {'gmz':>6s} "
          f"{'gmz B':>7s} {'PSNR dB':>8s} {'dPSNR dB':>9s} {'max diff':>9s} {'encode s':>8s} "
          f"{'decode s':>8s}")
    per_node = []
    for name in SAMPLES:
        m, img = meshes[name], images[name]
        text = jsonfile.to_text(m).encode()
        t0 = time.perf_counter()
        data = gmz.encode(m)
        t1 = time.perf_counter()
        q = gmz.decode(data)
        t2 = time.perf_counter()
        exact = gmz.encode(m, exact=True)
        r0, r1 = np.clip(render(m), 0, 1), np.clip(render(q), 0, 1)
        d_psnr = psnr(r0, img) - psnr(r1, img)
        n = m.n_nodes
        print(f"{name:>10s} {n:6d} {len(text) / n:7.1f} {len(gzip.compress(text, 9)) / n:7.1f} "
              f"{len(exact) / n:7.1f} {len(data) / n:6.2f} {len(data):7d} {psnr(r1, img):8.2f} "
              f"{d_psnr:+9.4f} "
              f"{np.abs(r0 - r1).max() * 255:7.3f}/255 {t1 - t0:8.3f} {t2 - t1:8.3f}")
        if name in PHOTOS:
            per_node.append(len(data) / n)
    print(f"mean over the photographs: {np.mean(per_node):.2f} bytes/node (target <= 24)")


def pdf_table(meshes, tmp, poppler, inkscape, tolerances):
    print("PDF (type 4 shading); MuPDF render vs gradmesh rasterize; exact 4x: the pieces "
          "rasterized at pixel centres; row tops: our render sampled at pixel row tops (MuPDF's "
          "convention) vs ours, the bound of MuPDF at 1x")
    head = (f"{'sample':>10s} {'tol':>4s} {'faces':>6s} {'triangles':>9s} {'bytes':>9s} "
            f"{'B/face':>7s} {'export s':>8s} {'MuPDF 1x':>8s} {'MuPDF 4x':>8s} {'exact 4x':>8s} "
            f"{'row tops':>8s}")
    if poppler:
        head += f" {'pdftoppm 4x':>11s}"
    if inkscape:
        head += f" {'SVG bytes':>10s} {'Inkscape 1x':>11s}"
    print(head)
    for name in SAMPLES:
        m = meshes[name]
        k = m.n_channels
        top = row_top_db(m)
        for tol in tolerances:
            path = os.path.join(tmp, f"{name}.pdf")
            st, _, sec = timed(lambda: write_pdf(m, path, tolerance=tol))
            line = (f"{name:>10s} {tol:4g} {m.n_faces:6d} {st['triangles']:9d} {st['bytes']:9d} "
                    f"{st['bytes'] / m.n_faces:7.0f} {sec:8.2f} "
                    f"{db(mupdf(path, 1, k), ours(m, 1)):8.2f} "
                    f"{db(mupdf(path, 4, k), ours(m, 4)):8.2f} {exact_db(m, tol):8.2f} {top:8.2f}")
            if poppler and st["triangles"] > TOOL_LIMIT:
                line += f" {'(skipped)':>11s}"
            elif poppler:
                subprocess.run(["pdftoppm", "-r", "288", "-png", "-singlefile", path,
                                os.path.join(tmp, "pp")], check=True, capture_output=True)
                got = read_image(os.path.join(tmp, "pp.png")).pixels[..., :k]
                line += f" {db(got, ours(m, 4)):11.2f}"
            if inkscape and st["triangles"] > TOOL_LIMIT:
                line += f" {'(skipped)':>10s} {'':>11s}"
            elif inkscape:
                svg = os.path.join(tmp, f"{name}.svg")
                sv = write_svg(m, svg, tolerance=tol)
                png = os.path.join(tmp, "ink.png")
                subprocess.run(["inkscape", svg, "--export-type=png", f"--export-filename={png}",
                                f"--export-width={m.width}", "--export-background=white",
                                "--export-background-opacity=1"], check=True,
                               capture_output=True)
                got = read_image(png).pixels[..., :k]
                line += f" {sv['bytes']:10d} {db(got, ours(m, 1)):11.2f}"
            print(line, flush=True)


def large(tmp, before):
    sys.path.insert(0, os.path.join(ROOT, "benchmarks"))
    from bench_simplify import large_image

    px = large_image()
    m, _, sec = timed(lambda: default_mesh(px, ("R", "G", "B")))
    print(f"1024x1024 {PRESET}: {m.n_nodes} nodes, {m.n_faces} faces (fit, simplify and "
          f"{PRESETS[PRESET]['optimize']} optimisation rounds {sec:.1f} s), "
          f"gmz {len(gmz.encode(m)) / m.n_nodes:.2f} B/node; export target <= 5 s")
    if before:
        from _revision import modules_before

        old = modules_before(BEFORE, "export", ["_kernels", "tessellate", "pdf"])
        same = all(np.array_equal(a, b) for a, b in zip(
            old["tessellate"].tessellate(m, DEFAULT_TOLERANCE), tessellate(m, DEFAULT_TOLERANCE)))
        print(f"  pieces identical before ({BEFORE}) and after at tolerance "
              f"{DEFAULT_TOLERANCE:g}: {same}")
    path = os.path.join(tmp, "large.pdf")
    for tol in (0.5, 1.0, 2.0, 4.0):
        line = f"  tolerance {tol:g}:"
        if before:
            st, cpu, wall = timed(lambda: old["pdf"].write_pdf(m, path, tolerance=tol))
            line += (f" before: write_pdf {cpu:.2f} CPU-s {wall:.2f} wall-s "
                     f"({st['bytes'] / 1e6:.1f} MB);")
        st, cpu, wall = timed(lambda: write_pdf(m, path, tolerance=tol))
        print(f"{line} write_pdf {st['triangles']} triangles, {st['bytes'] / 1e6:.1f} MB "
              f"({st['bytes'] / m.n_faces:.0f} B/face), {cpu:.2f} CPU-s, {wall:.2f} wall-s",
              flush=True)


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--large", action="store_true", help="also time the 1024x1024 export")
    ap.add_argument("--before", action="store_true",
                    help="with --large, also time the export before the single-pass refinement")
    ap.add_argument("--sweep", action="store_true", help="PDF table at tolerances 0.5, 1, 2, 4")
    ap.add_argument("--poppler", action="store_true", help="also render with pdftoppm")
    ap.add_argument("--inkscape", action="store_true", help="also export SVG and render it")
    a = ap.parse_args()
    for tool, flag in (("pdftoppm", a.poppler), ("inkscape", a.inkscape)):
        if flag and shutil.which(tool) is None:
            ap.error(f"{tool} is not installed")
    t0 = time.perf_counter()
    meshes, images = {}, {}
    for name in SAMPLES:
        img = read_image(os.path.join(ROOT, "samples", f"{name}.png"))
        images[name] = img.pixels
        meshes[name] = default_mesh(img.pixels, img.channels)
    print(f"fit + simplify of the samples: {time.perf_counter() - t0:.1f} s")
    gmz_table(meshes, images)
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        write_pdf(meshes["smooth"], os.path.join(tmp, "warm.pdf"))
        print(f"export kernels, first call (numba compile or cache load): "
              f"{time.perf_counter() - t0:.2f} s")
        pdf_table(meshes, tmp, a.poppler, a.inkscape,
                  (0.5, 1.0, 2.0, 4.0) if a.sweep else (DEFAULT_TOLERANCE,))
        if a.large:
            large(tmp, a.before)


if __name__ == "__main__":
    main()
