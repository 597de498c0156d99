"""Compact mesh file and vector export: sizes, fidelity in real viewers, and time.

For every bundled sample the mesh is fitted and simplified with the
``vectorize`` default preset (taken from ``gradmesh.names.PRESETS``, so the
figures follow the preset when it changes), then:

- ``.gmz`` (quantised and ``--exact``) against JSON and gzipped JSON, in bytes
  per node, with the quantised mesh's render against the float64 mesh's;
- PDF at its default tolerance: bytes (and against the ``.gmz``), bytes per
  face, export time, and PSNR at 1x and 4x against ``gradmesh rasterize`` and
  (1x) against the source image, for the file rasterized exactly at pixel
  centres and for each viewer: MuPDF (PyMuPDF), poppler (``pdftoppm``) and
  pdf.js (``pdfjs-dist`` under ``.pdfjs/``, in headless Chromium); with the
  bound each viewer's sampling convention sets (our render sampled where the
  viewer samples, against the source);
- SVG at its default tolerance, plain and ``.svgz``: bytes, time, Inkscape's 1x render and
  time;
- with ``--sweep`` the PDF and SVG at several tolerances (bytes and MuPDF /
  Inkscape PSNR);
- with ``--large`` the export time of a 1024x1024 default-preset mesh (a
  bundled sample upscaled with seeded noise), PDF and SVG, CPU and wall
  seconds;
- with ``--before REV`` every PDF, SVG and 1024x1024 row twice, for the
  writers of git revision ``REV`` (``_revision.py``) and of this tree, in
  the same run (times: best of ``--repeats``, the two alternating).

"x gmz" is against the ``.gmz`` that ``vectorize`` writes (version 2, with
the image, ``--file-loss 0.1``).  Each viewer's "bound" is our render
sampled where the viewer samples (its convention, in device pixels), against
the source at 1x and against our render at 4x: what a perfect file scores.

Run: ``python benchmarks/bench_export.py [--viewers mupdf,poppler,pdfjs,inkscape]
[--sweep] [--large] [--meshes DIR] [--before REV] [--repeats N]``.
"""

from __future__ import annotations

import argparse
import gzip
import os
import sys
import tempfile
import time

import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)

sys.path.insert(0, os.path.join(ROOT, "tests"))

import viewers  # noqa: E402
from gradmesh.export import TOLERANCES, write_pdf, write_svg  # noqa: E402
from gradmesh.formats import gmz, jsonfile  # noqa: E402
from gradmesh.names import PRESETS  # noqa: E402
from lattice_reference import pdf_pieces, shade  # noqa: E402
from gradmesh.pipeline import VectorizeOptions, start_mesh  # noqa: E402
from gradmesh.io import read_image  # noqa: E402
from gradmesh.metrics import psnr  # noqa: E402
from gradmesh.raster import render  # noqa: E402
from gradmesh.simplify import simplify  # noqa: E402

SAMPLES = ["astronaut", "camera", "chelsea", "coffee", "smooth"]
PHOTOS = SAMPLES[:4]
PRESET = "balanced"   # the vectorize default
# Where each viewer takes a pixel's colour at 1x and at 4x, in device pixels
# from its centre (measured: docs/export.md).  pdf.js resamples instead (no
# offset).
CONVENTION = {"mupdf": (0.0, -0.5), "poppler": (0.5, 0.5), "pdfjs": (0.0, 0.0)}
CONVENTION_4X = {"mupdf": (-0.5, -0.5), "poppler": (0.0, 0.0), "pdfjs": (0.0, 0.0)}


def default_mesh(pixels, channels, preset=PRESET):
    """What ``vectorize`` writes at ``preset``: start budget, simplification, optimisation."""
    from gradmesh.optimize import optimize_positions, schedule

    options = VectorizeOptions(**PRESETS[preset])
    mesh = start_mesh(pixels, options, channels=channels)[0]
    mesh = simplify(mesh, pixels, options.threshold, metric=options.metric)[0].mesh
    if not options.optimize:
        return mesh
    rounds, sweeps = schedule(*pixels.shape[:2], options.optimize, mesh=mesh)
    return optimize_positions(mesh, pixels, rounds=rounds, sweeps=sweeps)


def ours(mesh, scale, shift=(0.0, 0.0)):
    """Our render at ``scale`` (clipped, 8 bits), sampled ``shift`` device pixels off centre."""
    m = mesh.copy()
    m.positions = m.positions - np.asarray(shift) / scale
    return np.round(np.clip(render(m, scale=scale), 0, 1) * 255) / 255


def db(a, b):
    mse = np.mean((np.asarray(a, float) - b) ** 2)
    return 10 * np.log10(1.0 / mse) if mse > 0 else np.inf


def timed(f):
    """``f()``, its CPU seconds (all threads) and wall seconds."""
    c, w = time.process_time(), time.perf_counter()
    out = f()
    return out, time.process_time() - c, time.perf_counter() - w


def best_of(variants, run, repeats):
    """``{label: (output, best CPU s, best wall s)}`` of ``run(variant)``, variants alternating."""
    out = {}
    for _ in range(repeats):
        for label, variant in variants.items():
            res, cpu, wall = timed(lambda: run(variant))
            if label in out:
                cpu, wall = min(cpu, out[label][1]), min(wall, out[label][2])
            out[label] = (res, cpu, wall)
    return out


def gmz_bytes(mesh, image):
    """Bytes of the ``.gmz`` that ``vectorize`` writes (with its image)."""
    return len(gmz.encode(mesh, image=image))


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


def pdf_table(meshes, images, tmp, names, writers, repeats):
    print("PDF at the default tolerance "
          f"({TOLERANCES['.pdf']:g}): PSNR dB at 1x vs our render / vs the source image / "
          "the viewer's bound vs the source, and at 4x vs our 4x render / the bound vs our 4x "
          "render (inf: the viewer samples pixel centres at 4x); 'exact' is the file rasterized "
          "at pixel centres (1x ours / src, 4x ours)")
    head = (f"{'sample':>10s} {'rev':>6s} {'own':>6s} {'bytes':>8s} {'x gmz':>5s} {'B/face':>6s} "
            f"{'time s':>6s} {'exact':>17s}")
    for v in names:
        head += f" | {v + ' 1x ours/src/bound':>24s} {'4x/bound':>13s} {'s':>5s}"
    print(head)
    for name in SAMPLES:
        m, src = meshes[name], images[name]
        k = m.n_channels
        g = gmz_bytes(m, src)
        r1, r4 = ours(m, 1), ours(m, 4)
        bounds = {v: (db(ours(m, 1, CONVENTION[v]), src), db(ours(m, 4, CONVENTION_4X[v]), r4))
                  for v in names}
        runs = best_of(writers, lambda w: w[0](m, os.path.join(tmp, f"{name}.pdf")), repeats)
        for label, (_, _, sec) in runs.items():
            path = os.path.join(tmp, f"{name}.pdf")
            st = writers[label][0](m, path)
            pieces, _ = pdf_pieces(path)
            e1 = shade(pieces, m.height, m.width, 1)
            e4 = shade(pieces, m.height, m.width, 4)
            line = (f"{name:>10s} {label:>6s} {db(r1, src):6.2f} {st['bytes']:8d} "
                    f"{st['bytes'] / g:5.1f} {st['bytes'] / m.n_faces:6.0f} {sec:6.2f} "
                    f"{db(e1, r1):5.1f}/{db(e1, src):5.2f}/{db(e4, r4):4.1f}")
            for v in names:
                t0 = time.perf_counter()
                a1, a4 = viewers.VIEWERS[v](path, 1, k), viewers.VIEWERS[v](path, 4, k)
                t = time.perf_counter() - t0
                line += (f" | {db(a1, r1):7.2f}/{db(a1, src):6.2f}/{bounds[v][0]:6.2f}     "
                         f"{db(a4, r4):6.2f}/{bounds[v][1]:6.2f} {t:5.1f}")
            print(line, flush=True)


def svg_table(meshes, images, tmp, inkscape, writers, repeats):
    print(f"SVG at the default tolerance ({TOLERANCES['.svg']:g}), as .svg and .svgz "
          "(gzip-compressed; a revision without it writes plain text there); Inkscape 1x PSNR dB "
          "vs our render / vs the source image")
    print(f"{'sample':>10s} {'rev':>6s} {'ext':>5s} {'bytes':>9s} {'x gmz':>6s} {'B/face':>7s} "
          f"{'patches':>8s} {'time s':>6s} {'Inkscape 1x':>13s} {'Inkscape s':>10s}")
    for name in SAMPLES:
        m, src = meshes[name], images[name]
        g = gmz_bytes(m, src)
        for ext in (".svg", ".svgz"):
            path = os.path.join(tmp, name + ext)
            runs = best_of(writers, lambda w: w[1](m, path), repeats)
            for label, (_, _, sec) in runs.items():
                st = writers[label][1](m, path)
                line = (f"{name:>10s} {label:>6s} {ext:>5s} {st['bytes']:9d} "
                        f"{st['bytes'] / g:6.1f} {st['bytes'] / m.n_faces:7.0f} "
                        f"{st['patches']:8d} {sec:6.2f}")
                if inkscape:
                    t0 = time.perf_counter()
                    got = viewers.inkscape(path, m.width, m.n_channels)
                    line += (f" {db(got, ours(m, 1)):6.2f}/{db(got, src):6.2f} "
                             f"{time.perf_counter() - t0:10.1f}")
                print(line, flush=True)


def sweep(meshes, images, tmp, inkscape):
    print("Tolerance sweep: bytes (x gmz); PDF exact 4x and MuPDF 1x / 4x vs our render; SVG "
          "Inkscape 1x vs our render")
    print(f"{'sample':>10s} {'tol':>4s} {'PDF bytes':>10s} {'x gmz':>5s} {'exact 4x':>8s} "
          f"{'MuPDF 1x':>8s} {'MuPDF 4x':>8s} {'SVG bytes':>10s} {'x gmz':>6s} "
          f"{'Inkscape':>8s}")
    for name in SAMPLES:
        m = meshes[name]
        g = gmz_bytes(m, images[name])
        r1, r4 = ours(m, 1), ours(m, 4)
        for tol in (1.0, 2.0, 4.0, 8.0, 16.0, 32.0):
            path = os.path.join(tmp, f"{name}.pdf")
            st = write_pdf(m, path, tolerance=tol)
            pieces, _ = pdf_pieces(path)
            e4 = shade(pieces, m.height, m.width, 4)
            sv = write_svg(m, os.path.join(tmp, f"{name}.svg"), tolerance=tol)
            line = (f"{name:>10s} {tol:4g} {st['bytes']:10d} {st['bytes'] / g:5.1f} "
                    f"{db(e4, r4):8.2f} {db(viewers.mupdf(path, 1, m.n_channels), r1):8.2f} "
                    f"{db(viewers.mupdf(path, 4, m.n_channels), r4):8.2f} {sv['bytes']:10d} "
                    f"{sv['bytes'] / g:6.1f}")
            if inkscape:
                got = viewers.inkscape(os.path.join(tmp, f"{name}.svg"), m.width, m.n_channels)
                line += f" {db(got, r1):8.2f}"
            print(line, flush=True)


def large_image():
    """astronaut.png upscaled to 1024x1024 (bicubic) with seeded noise of 2 levels."""
    import cv2

    img = read_image(os.path.join(ROOT, "samples", "astronaut.png")).pixels
    big = cv2.resize(img, (1024, 1024), interpolation=cv2.INTER_CUBIC)
    noise = np.random.default_rng(0).normal(0.0, 2.0 / 255, big.shape)
    return np.clip(big + noise, 0, 1).astype(np.float32)


def cached(folder, name, make):
    """The mesh ``folder/name.gmz`` if there, else ``make()`` (saved there when a folder is given)."""
    from gradmesh.formats import load_mesh, save_mesh

    path = os.path.join(folder, f"{name}.gmz") if folder else None
    if path and os.path.exists(path):
        return load_mesh(path)
    mesh = make()
    if path:
        save_mesh(mesh, path, exact=True)
    return mesh


def large(tmp, folder, writers, repeats):
    px = large_image()
    m, _, sec = timed(lambda: cached(folder, "large", lambda: default_mesh(px, ("R", "G", "B"))))
    g = gmz_bytes(m, px)
    print(f"1024x1024 {PRESET}: {m.n_nodes} nodes, {m.n_faces} faces (fit, simplify and "
          f"optimisation {sec:.1f} s), gmz {g} B; export target <= 5 s; best of {repeats}")
    for i, ext in enumerate((".pdf", ".svg")):
        path = os.path.join(tmp, "large" + ext)
        runs = best_of(writers, lambda w: w[i](m, path), repeats)
        for label, (st, cpu, wall) in runs.items():
            print(f"  {label:>6s} {ext[1:].upper()} at tolerance {TOLERANCES[ext]:g}: "
                  f"{st['bytes'] / 1e6:.2f} MB ({st['bytes'] / g:.1f}x gmz, "
                  f"{st['bytes'] / m.n_faces:.0f} B/face), {st['tiles']} tiles, "
                  f"{cpu:.2f} CPU-s, {wall:.2f} wall-s", flush=True)


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--viewers", default="mupdf,poppler,pdfjs,inkscape",
                    help="comma-separated: mupdf, poppler, pdfjs, inkscape")
    ap.add_argument("--sweep", action="store_true", help="PDF and SVG at tolerances 1 to 32")
    ap.add_argument("--large", action="store_true", help="also time the 1024x1024 export")
    ap.add_argument("--meshes", metavar="DIR",
                    help="load NAME.gmz (exact) from DIR instead of fitting, and save them there "
                         "when missing (large.gmz: the 1024x1024 mesh)")
    ap.add_argument("--before", metavar="REV",
                    help="also run the writers of this git revision, same run")
    ap.add_argument("--repeats", type=int, default=1, help="timed runs per writer (best of)")
    a = ap.parse_args()
    names = [v for v in a.viewers.split(",") if v]
    for v in names:
        if v not in ("mupdf", "poppler", "pdfjs", "inkscape"):
            ap.error(f"unknown viewer {v!r}")
        if not viewers.have(v):
            ap.error(f"{v} is not installed (pdf.js: npm install --prefix .pdfjs pdfjs-dist)")
    t0 = time.perf_counter()
    meshes, images = {}, {}
    for name in SAMPLES:
        img = read_image(os.path.join(ROOT, "samples", f"{name}.png"))
        images[name] = img.pixels
        meshes[name] = cached(a.meshes, name, lambda: default_mesh(img.pixels, img.channels))
    print(f"fit + simplify of the samples (or loading them): {time.perf_counter() - t0:.1f} s")
    gmz_table(meshes, images)
    writers = {"now": (write_pdf, write_svg)}
    if a.before:
        from _revision import modules_before

        old = modules_before(a.before, "export", ["_kernels", "lattice", "pdf", "svg"])
        writers = {"before": (old["pdf"].write_pdf, old["svg"].write_svg), **writers}
    print(f"load average {os.getloadavg()[0]:.1f}")
    with tempfile.TemporaryDirectory() as tmp:
        for label, (pdf, svg) in writers.items():
            t0 = time.perf_counter()
            pdf(meshes["smooth"], os.path.join(tmp, "warm.pdf"))
            svg(meshes["smooth"], os.path.join(tmp, "warm.svg"))
            print(f"export kernels ({label}), first call (numba compile or cache load): "
                  f"{time.perf_counter() - t0:.2f} s")
        pdf_table(meshes, images, tmp, [v for v in names if v != "inkscape"], writers, a.repeats)
        svg_table(meshes, images, tmp, "inkscape" in names, writers, a.repeats)
        if a.sweep:
            sweep(meshes, images, tmp, "inkscape" in names)
        if a.large:
            large(tmp, a.meshes, writers, a.repeats)
    print(f"load average {os.getloadavg()[0]:.1f}")


if __name__ == "__main__":
    main()
