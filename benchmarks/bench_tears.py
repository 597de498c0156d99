"""Torn edges (``vectorize --tears auto``) against untorn meshes: rate-distortion, edge width, time.

1. Rate-distortion at equal ``.gmz`` bytes.  Images: a flat-colour graphic
   (shapes and text drawn with OpenCV at 4x, then area-downsampled to
   256 x 256: anti-aliased edges) and every bundled sample.  Each is vectorized
   at the default preset with ``--tears off`` at the preset's threshold and at
   ``THRESHOLD_STEPS`` times it (the untorn curve), and with ``--tears auto``;
   the PSNR is that of the decoded ``.gmz`` file against the image, and the
   untorn curve is interpolated (linear in log bytes) at the torn file's
   bytes ("off at B": extrapolated when outside the curve, marked ``*``).
2. Edge width: a hard step (0.2 to 0.8, supersampled 16x16 per pixel) along a
   line at 17 degrees through a point off the lattice, 128 x 128, vectorized
   both ways and rendered at 4x; the 10-90 % width of the profile across the
   line, in output pixels, median over 21 places along the line.  Beside it
   the bound of tearing with this fit: an 8 x 8 grid whose middle row of nodes
   is moved onto the line (the rows above and below stretched to meet it),
   torn along that row from border to border and fitted.
3. Time: ``vectorize_image`` at the default preset, off and auto alternated,
   best of ``--repeats``, on the graphic and on chelsea.

Run: ``python benchmarks/bench_tears.py [--repeats N] [--only NAME,...]``.
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import os
import sys
import time

import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)

from gradmesh.formats import gmz  # noqa: E402
from gradmesh.fit import fit_mesh  # noqa: E402
from gradmesh.io import Image, read_image  # noqa: E402
from gradmesh.mesh import GradientMesh  # noqa: E402
from gradmesh.metrics import psnr  # noqa: E402
from gradmesh.names import DEFAULT_PRESET, PRESETS  # noqa: E402
from gradmesh.pipeline import VectorizeOptions, vectorize_image  # noqa: E402
from gradmesh.raster import render  # noqa: E402

SAMPLES = ["astronaut", "camera", "chelsea", "coffee", "smooth"]
THRESHOLD_STEPS = (0.7, 0.5)


def graphic(size: int = 256) -> np.ndarray:
    """Flat-colour shapes and text drawn at 4x with OpenCV, area-downsampled: (size, size, 3)."""
    import cv2

    big = 4 * size
    img = np.full((big, big, 3), (235, 225, 200), np.uint8)
    cv2.rectangle(img, (60, 80), (430, 380), (40, 90, 200), -1)
    cv2.circle(img, (700, 300), 190, (200, 60, 50), -1)
    cv2.fillPoly(img, [np.array([[120, 950], [480, 520], [560, 980]], np.int32)], (30, 160, 70))
    cv2.ellipse(img, (760, 760), (210, 110), 30, 0, 360, (250, 200, 30), -1)
    cv2.putText(img, "gradmesh", (90, 700), cv2.FONT_HERSHEY_DUPLEX, 4.2, (20, 20, 20), 18)
    small = cv2.resize(img, (size, size), interpolation=cv2.INTER_AREA)
    return small.astype(np.float32) / 255.0


def hard_step(size: int = 128, angle: float = 17.0, sub: int = 16):
    """A 0.2 / 0.8 step along a line at ``angle`` degrees through (size/2 + 0.37,
    size/2 - 0.21), each pixel the mean of sub x sub samples; and the line."""
    c = np.array([size / 2 + 0.37, size / 2 - 0.21])
    n = np.array([-math.sin(math.radians(angle)), math.cos(math.radians(angle))])
    s = (np.arange(size * sub) + 0.5) / sub
    x, y = np.meshgrid(s, s)
    side = ((x - c[0]) * n[0] + (y - c[1]) * n[1]) > 0
    v = np.where(side, 0.8, 0.2).reshape(size, sub, size, sub).mean(axis=(1, 3))
    return v[..., None].astype(np.float32), c, n


def edge_width(img4: np.ndarray, c: np.ndarray, n: np.ndarray, scale: int = 4) -> float:
    """Median 10-90 % width (output pixels) of ``img4`` across the line (c, n) at 21 places."""
    t = np.array([-n[1], n[0]])
    widths = []
    for s in np.linspace(-30, 30, 21):
        base = (c + s * t) * scale
        d = np.linspace(-6 * scale, 6 * scale, 24 * scale * 8 + 1)
        pts = base[None, :] + d[:, None] * n[None, :]
        u, v = pts[:, 0] - 0.5, pts[:, 1] - 0.5
        c0, r0 = np.floor(u).astype(int), np.floor(v).astype(int)
        fu, fv = u - c0, v - r0
        g = img4[..., 0]
        prof = ((g[r0, c0] * (1 - fu) + g[r0, c0 + 1] * fu) * (1 - fv)
                + (g[r0 + 1, c0] * (1 - fu) + g[r0 + 1, c0 + 1] * fu) * fv)
        lo, hi = prof[0], prof[-1]
        f = (prof - lo) / (hi - lo)
        d10 = d[np.argmax(f >= 0.1)]
        d90 = d[np.argmax(f >= 0.9)]
        widths.append(d90 - d10)
    return float(np.median(widths))


def options(**kw) -> VectorizeOptions:
    return VectorizeOptions(**{**PRESETS[DEFAULT_PRESET], "mesh_format": "gmz", **kw})


def run(image: Image, **kw):
    """(bytes, PSNR of the decoded file, result, seconds) of one vectorization."""
    t = time.perf_counter()
    res = vectorize_image(image, options(**kw))
    seconds = time.perf_counter() - t
    back = gmz.decode(res.mesh_bytes)
    return len(res.mesh_bytes), psnr(render(back), image.pixels), back, seconds


def at_bytes(curve, b):
    """The untorn curve's PSNR at b bytes (linear in log bytes) and whether extrapolated."""
    curve = sorted(curve)
    xs = np.log([p[0] for p in curve])
    ys = [p[1] for p in curve]
    x = math.log(b)
    i = int(np.clip(np.searchsorted(xs, x), 1, len(xs) - 1))
    y = ys[i - 1] + (ys[i] - ys[i - 1]) * (x - xs[i - 1]) / (xs[i] - xs[i - 1])
    return y, not (xs[0] <= x <= xs[-1])


def image_of(name: str) -> Image:
    if name == "graphic":
        px = graphic()
        return Image(pixels=px, channels=("R", "G", "B"), bits=8, path="graphic")
    return read_image(os.path.join(ROOT, "samples", f"{name}.png"))


def rate_distortion(names):
    t0 = PRESETS[DEFAULT_PRESET]["threshold"]
    print(f"{'image':>10} | {'off B':>7} {'off dB':>7} | {'auto B':>7} {'auto dB':>7} "
          f"{'tears':>6} {'overr.':>6} | {'off at B':>8} {'gain':>6}")
    for name in names:
        image = image_of(name)
        curve = []
        for f in (1.0,) + THRESHOLD_STEPS:
            b, p, _, _ = run(image, threshold=t0 * f, tears="off")
            curve.append((b, p))
        b, p, mesh, _ = run(image, tears="auto")
        ref, extra = at_bytes(curve, b)
        print(f"{name:>10} | {curve[0][0]:7d} {curve[0][1]:7.2f} | {b:7d} {p:7.2f} "
              f"{len(mesh.tears):6d} {len(mesh.corners):6d} | {ref:8.2f}{'*' if extra else ' '}"
              f"{p - ref:+6.2f}   curve {', '.join(f'{x}/{y:.2f}' for x, y in curve)}",
              flush=True)


def chain_on_step(size: int, c: np.ndarray, n: np.ndarray, cells: int = 8) -> GradientMesh:
    """A ``cells x cells`` grid, its middle row on the line (c, n) and torn along it."""
    grid = GradientMesh.regular(size, size, cells, cells, ("Y",))
    x, y = grid.positions.T
    line = c[1] - (x - c[0]) * n[0] / n[1]          # the line's y above each node
    mid = size / 2
    y = np.where(y <= mid, y * line / mid, line + (y - mid) * (size - line) / (size - mid))
    row = np.flatnonzero(grid.positions[:, 1] == mid)
    row = row[np.argsort(x[row])]
    return GradientMesh(np.column_stack([x, y]), grid.faces, width=size, height=size,
                        channels=("Y",), tears=np.stack([row[:-1], row[1:]], axis=1))


def widths():
    px, c, n = hard_step()
    image = Image(pixels=px, channels=("Y",), bits=16, path="hard step")
    for mode in ("off", "auto"):
        _, p, mesh, _ = run(image, tears=mode)
        w = edge_width(render(mesh, scale=4), c, n)
        print(f"hard step 128^2, tears {mode:4s}: {mesh.n_nodes} nodes, {len(mesh.tears)} torn "
              f"edges, file PSNR {p:.2f} dB, 10-90 % width at 4x {w:.2f} px", flush=True)
    torn = chain_on_step(px.shape[0], c, n)
    for label, mesh in (("untorn", GradientMesh(torn.positions, torn.faces, width=torn.width,
                                                height=torn.height, channels=("Y",))),
                        ("torn on the line", torn)):
        fitted = fit_mesh(mesh, px)
        w = edge_width(render(fitted, scale=4), c, n)
        print(f"hard step, 8 x 8 grid with a row on the line, {label}: PSNR "
              f"{psnr(render(fitted), px):.2f} dB, 10-90 % width at 4x {w:.2f} px", flush=True)


def times(repeats: int):
    for name in ("graphic", "chelsea"):
        image = image_of(name)
        best = {"off": math.inf, "auto": math.inf}
        for _ in range(repeats):
            for mode in best:
                best[mode] = min(best[mode], run(image, tears=mode)[3])
        print(f"{name:>10} vectorize {DEFAULT_PRESET}: off {best['off']:.2f} s, auto "
              f"{best['auto']:.2f} s, ratio {best['auto'] / best['off']:.2f} (best of {repeats}; "
              f"load {os.getloadavg()[0]:.1f})", flush=True)


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=2)
    ap.add_argument("--only", default="graphic," + ",".join(SAMPLES))
    ap.add_argument("--skip", default="", help="comma list of parts to skip: rd, width, time")
    args = ap.parse_args()
    skip = set(filter(None, args.skip.split(",")))
    print(f"load average {os.getloadavg()[0]:.1f}")
    if "rd" not in skip:
        rate_distortion(args.only.split(","))
    if "width" not in skip:
        widths()
    if "time" not in skip:
        times(args.repeats)


if __name__ == "__main__":
    main()
