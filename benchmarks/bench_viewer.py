"""The WebGL2 viewer in headless Chromium (SwiftShader, CPU): fidelity, size and first-frame time.

For every bundled sample the mesh is made with the ``vectorize`` default
preset (``gradmesh.names.PRESETS``), exported with ``gradmesh.viewer.html_page``
and opened in headless Chromium over the DevTools protocol; then:

- size: the page against its ``.gmz`` (target: at most gmz x 1.4 + 80 KB);
- fidelity: PSNR of a 1x screenshot (canvas = image size, devicePixelRatio
  1) against ``gradmesh rasterize`` (clipped, 8-bit; target >= 45 dB), of a
  4x zoom of a 128 x 128 crop against ``rasterize --scale 4`` (target >= 40
  dB), and the largest difference of the shader's unclipped float32 output
  from the float64 render (the cost of float32), at 1x and at the 4x crop;
  one more row for the chelsea sample with a synthetic alpha channel over
  the viewer's checkerboard;
- speed: first-frame time of a 1024 x 1024 default-preset mesh (the
  astronaut sample upscaled 4x with cubic interpolation, plus seeded
  Gaussian noise of 2/255): page load to the first frame finished, best of
  ``--repeat`` fresh loads, with the redraw time of the same view and the
  browser's CPU seconds (steadier than wall time on a shared machine);
  target <= 1.5 s.

Meshes are cached in ``--cache`` (default a directory in the system temp
directory) by image, so reruns skip the fitting.

Run: ``python benchmarks/bench_viewer.py [--repeat N] [--cache DIR] [--no-large]``.
"""

from __future__ import annotations

import argparse
import hashlib
import os
import sys
import tempfile
import time

import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)

from gradmesh.formats import gmz  # noqa: E402
from gradmesh.io import read_image, write_image  # noqa: E402
from gradmesh.names import DEFAULT_PRESET, PRESETS  # noqa: E402
from gradmesh.pipeline import VectorizeOptions, vectorize_image  # noqa: E402
from gradmesh.raster import render  # noqa: E402
from gradmesh.viewer import displayed, write_html  # noqa: E402
from gradmesh.viewer.headless import Browser, find_browser  # noqa: E402

SAMPLES = ["astronaut", "camera", "chelsea", "coffee", "smooth"]
PRESET = DEFAULT_PRESET


def default_mesh(path: str, cache: str) -> bytes:
    """The default preset's .gmz of an image file, cached by the file's content."""
    with open(path, "rb") as f:
        key = hashlib.sha256(f.read() + PRESET.encode()).hexdigest()[:16]
    cached = os.path.join(cache, f"{os.path.basename(path)}-{key}.gmz")
    if not os.path.exists(cached):
        options = VectorizeOptions(**PRESETS[PRESET], mesh_format="gmz")
        data = vectorize_image(path, options).mesh_bytes
        with open(cached, "wb") as f:
            f.write(data)
    with open(cached, "rb") as f:
        return f.read()


def psnr(a, b):
    mse = np.mean((a - b) ** 2)
    return float("inf") if mse == 0 else 10 * np.log10(1.0 / mse)


def shot(b):
    import cv2

    png = np.frombuffer(b.screenshot(), np.uint8)
    return cv2.imdecode(png, cv2.IMREAD_COLOR)[..., ::-1].astype(np.float64) / 255


def floats(b, h, w, k):
    return np.frombuffer(b.evaluate_bytes("gradmeshViewer.readFloat()"), "<f4").reshape(h, w, k)


def fidelity(b, name, data, tmp):
    mesh = gmz.decode(data)
    h, w, k = mesh.height, mesh.width, mesh.n_channels
    page = os.path.join(tmp, f"{name}.html")
    size = write_html(data, page)
    url = "file://" + page
    b.open(f"{url}?1x#ui=0", w, h)
    ref = render(mesh)
    p1 = psnr(shot(b), displayed(ref, k))
    e1 = np.abs(floats(b, h, w, k) - ref).max()
    # 4x: a 128 x 128 canvas on the centre of the 4x render.
    c0, r0 = 2 * w - 64, 2 * h - 64
    b.open(f"{url}?4x#zoom=4&cx={(c0 + 64) / 4}&cy={(r0 + 64) / 4}&ui=0", 128, 128)
    ref4 = render(mesh, scale=4)[r0:r0 + 128, c0:c0 + 128]
    p4 = psnr(shot(b), displayed(ref4, k))
    e4 = np.abs(floats(b, 128, 128, k) - ref4).max()
    budget = 1.4 * len(data) + 80 * 1024
    print(f"{name:16s} {w}x{h} k={k} {mesh.n_nodes:6d} {mesh.n_faces:6d} {len(data):8d} {size:8d} "
          f"{size / len(data):6.2f} {size / budget:6.2f} {p1:7.2f} {p4:7.2f} {e1 * 255:9.2e} "
          f"{e4 * 255:9.2e}")


def first_frames(b, data, tmp, repeat):
    mesh = gmz.decode(data)
    page = os.path.join(tmp, "large.html")
    size = write_html(data, page)
    print(f"\n1024x1024 {PRESET} mesh: {mesh.n_nodes} nodes, {mesh.n_faces} faces, "
          f"gmz {len(data)} bytes, page {size} bytes")
    rows = []
    for i in range(repeat):
        cpu = b.cpu_seconds()
        t = time.perf_counter()
        r = b.open(f"file://{page}?{i}#ui=0", 1024, 1024)
        wall = time.perf_counter() - t
        cpu = b.cpu_seconds() - cpu
        redraw = b.evaluate(
            "(() => { const v = gradmeshViewer, gl = v.gl, t = performance.now(); v.draw(); "
            "gl.readPixels(0, 0, 1, 1, gl.RGBA, gl.UNSIGNED_BYTE, new Uint8Array(4)); "
            "return performance.now() - t; })()")
        rows.append((r["firstFrameMs"] / 1000, wall, cpu, redraw / 1000))
        print(f"  load {i + 1}: first frame {rows[-1][0]:.2f} s after navigation "
              f"(wall {wall:.2f} s, browser CPU {cpu:.2f} s), redraw {rows[-1][3]:.2f} s")
    best = min(rows)
    print(f"  best first frame {best[0]:.2f} s (target <= 1.5 s); load average "
          f"{os.getloadavg()[0]:.1f} on {os.cpu_count()} cores")


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--repeat", type=int, default=3, help="fresh loads of the 1024 page (best of)")
    ap.add_argument("--cache", default=os.path.join(tempfile.gettempdir(), "gradmesh-bench-viewer"))
    ap.add_argument("--no-large", action="store_true", help="skip the 1024 x 1024 first frame")
    a = ap.parse_args()
    if find_browser() is None:
        sys.exit("no Chromium: install chromium-headless-shell")
    os.makedirs(a.cache, exist_ok=True)
    t = time.perf_counter()
    meshes = {name: default_mesh(os.path.join(ROOT, "samples", f"{name}.png"), a.cache)
              for name in SAMPLES}
    img = read_image(os.path.join(ROOT, "samples", "chelsea.png")).pixels
    h, w = img.shape[:2]
    yy, xx = np.mgrid[0:h, 0:w] + 0.5
    alpha = 0.1 + 0.9 * (xx / w) * np.exp(-((yy - 0.45 * h) / (0.6 * h)) ** 2)
    with tempfile.TemporaryDirectory() as tmp:
        rgba = os.path.join(a.cache, "chelsea_rgba.png")
        if not os.path.exists(rgba):
            write_image(rgba, np.concatenate([img, alpha[..., None]], axis=2), bits=8)
        meshes["chelsea + alpha"] = default_mesh(rgba, a.cache)
        if not a.no_large:
            import cv2

            big = os.path.join(a.cache, "astronaut1024.png")
            if not os.path.exists(big):
                px = read_image(os.path.join(ROOT, "samples", "astronaut.png")).pixels
                px = cv2.resize(px, (1024, 1024), interpolation=cv2.INTER_CUBIC)
                noise = np.random.default_rng(0).normal(scale=2 / 255, size=px.shape)
                write_image(big, np.clip(px + noise, 0, 1), bits=8)
            large = default_mesh(big, a.cache)
        print(f"meshes ready ({time.perf_counter() - t:.1f} s; cached in {a.cache})")
        t = time.perf_counter()
        with Browser() as b:
            print(f"Chromium started in {time.perf_counter() - t:.2f} s "
                  f"({b.evaluate('navigator.userAgent').split(' ')[-2]}, SwiftShader)")
            print(f"\n{'mesh':16s} {'size':7s} {'k':3s} {'nodes':>6s} {'faces':>6s} {'gmz B':>8s} "
                  f"{'html B':>8s} {'ratio':>6s} {'budget':>6s} {'PSNR1x':>7s} {'PSNR4x':>7s} "
                  f"{'f32 1x':>9s} {'f32 4x':>9s}")
            for name, data in meshes.items():
                fidelity(b, name.replace(" + ", "_"), data, tmp)
            print("(budget: page / (gmz x 1.4 + 80 KB); f32: largest |shader - float64 render| "
                  "in 8-bit levels)")
            if not a.no_large:
                first_frames(b, large, tmp, a.repeat)


if __name__ == "__main__":
    main()
