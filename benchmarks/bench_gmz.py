"""Rate-distortion of the ``.gmz`` file against JPEG and WebP, on every bundled sample.

For each preset (taken from ``gradmesh.names.PRESETS``) and sample the mesh is
fitted, simplified and optimised as ``vectorize`` does, then written as
``.gmz`` at the default file-loss budget (against the sample); the table
gives nodes, bytes, bytes per node, the PSNR of the float mesh and of the
decoded file against the sample, and the version-1 file of the same mesh
(``gmz.py`` as of commit ``BEFORE``, ``_revision.py``).  JPEG and WebP
(``cv2.imencode``, 8-bit) are swept over quality 1..100; "JPEG B" is the
smallest JPEG with at least the file's PSNR ("unreached" if no quality gets
there), "x JPEG" the file's bytes over it.

Then, on the default preset's meshes, the residual streams coded by zstd
(as the file does) against ``constriction``'s range coder with a static
order-0 model per stream (its table counted at 2 bytes per symbol).

With ``--large``: a 1024x1024 image (``samples/astronaut.png`` upscaled 4x
by ``cv2.INTER_CUBIC`` plus seeded Gaussian noise of 2/255), vectorized at
the default preset, and the decode time of its file (best of 5; the first
call, numba compile or cache load, apart).

Needs the ``bench`` extra (``pip install -e .[bench]``: constriction).

Run: ``python benchmarks/bench_gmz.py [--presets fast,balanced,quality] [--large]
[--cache DIR]``.
"""

from __future__ import annotations

import argparse
import os
import sys
import time

import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)
sys.path.insert(0, os.path.join(ROOT, "benchmarks"))

from bench_export import default_mesh  # noqa: E402
from gradmesh.formats import gmz  # noqa: E402
from gradmesh.names import DEFAULT_PRESET  # noqa: E402
from gradmesh.io import read_image  # noqa: E402
from gradmesh.metrics import psnr  # noqa: E402
from gradmesh.raster import render  # noqa: E402

SAMPLES = ["astronaut", "camera", "chelsea", "coffee", "smooth"]
PHOTOS = SAMPLES[:4]
DEFAULT = DEFAULT_PRESET
BEFORE = "40828cb"   # the last version-1 writer


def raster_curve(pixels, codec):
    """``[(bytes, PSNR)]`` of ``codec`` ("jpg" or "webp") at quality 1..100 (8-bit)."""
    import cv2

    u8 = np.round(np.clip(pixels, 0, 1) * 255).astype(np.uint8)
    gray = u8.shape[2] == 1
    u8 = u8[..., 0] if gray else u8[..., ::-1]   # cv2 wants BGR
    flag = cv2.IMWRITE_JPEG_QUALITY if codec == "jpg" else cv2.IMWRITE_WEBP_QUALITY
    out = []
    for q in range(1, 101):
        ok, buf = cv2.imencode("." + codec, u8, [flag, q])
        back = cv2.imdecode(buf, cv2.IMREAD_GRAYSCALE if gray else cv2.IMREAD_COLOR)
        back = back.astype(np.float64).reshape(pixels.shape[0], pixels.shape[1], -1) / 255
        out.append((len(buf), psnr(back if gray else back[..., ::-1], pixels)))
    return out


def bytes_for(curve, target):
    """The smallest file of ``curve`` with PSNR >= target, or None."""
    sizes = [b for b, p in curve if p >= target]
    return min(sizes) if sizes else None


def rd_table(presets, meshes, images):
    from _revision import modules_before

    old = modules_before(BEFORE, "", ["gmz"])["gmz"]   # gradmesh/gmz.py then
    curves = {name: {c: raster_curve(images[name], c) for c in ("jpg", "webp")}
              for name in SAMPLES}
    print(f"gmz version {gmz.VERSION} at the default file loss {gmz.DEFAULT_FILE_LOSS:g} dB "
          f"against JPEG/WebP (cv2, quality 1..100); v1 = the file as of {BEFORE}")
    print(f"{'preset':>8s} {'sample':>10s} {'nodes':>6s} {'v1 B':>7s} {'gmz B':>7s} "
          f"{'B/node':>6s} {'float dB':>8s} {'file dB':>8s} {'loss dB':>7s} {'JPEG B':>9s} "
          f"{'x JPEG':>6s} {'WebP B':>9s} {'x WebP':>6s} {'JPEG max dB':>11s}")
    summary = {}
    for preset in presets:
        per_node, ratios = [], []
        for name in SAMPLES:
            m, img = meshes[preset, name], images[name]
            data = gmz.encode(m, image=img)
            p_float = psnr(render(m), img)
            p_file = psnr(render(gmz.decode(data)), img)
            row = (f"{preset:>8s} {name:>10s} {m.n_nodes:6d} {len(old.encode(m)):7d} "
                   f"{len(data):7d} {len(data) / m.n_nodes:6.2f} {p_float:8.2f} {p_file:8.2f} "
                   f"{p_float - p_file:7.3f}")
            for codec in ("jpg", "webp"):
                need = bytes_for(curves[name][codec], p_file)
                row += (f" {need:9d} {len(data) / need:6.2f}" if need
                        else f" {'unreached':>9s} {'-':>6s}")
                if codec == "jpg" and need and name in PHOTOS:
                    ratios.append(len(data) / need)
            row += f" {max(p for _, p in curves[name]['jpg']):11.2f}"
            print(row, flush=True)
            if name in PHOTOS:
                per_node.append(len(data) / m.n_nodes)
        summary[preset] = (np.mean(per_node), np.mean(ratios) if ratios else float("nan"),
                           max(ratios) if ratios else float("nan"))
    for preset, (bpn, mean_ratio, worst) in summary.items():
        print(f"{preset}: photographs {bpn:.2f} bytes/node (target <= 10 at {DEFAULT}); "
              f"x JPEG mean {mean_ratio:.2f}, worst {worst:.2f} (target <= 2.5)")


def coder_table(meshes, images):
    """zstd (as in the file) vs constriction's range coder per residual stream."""
    import constriction
    import zstandard

    print("residual streams of the default preset: zstd level 19 on the byte planes vs "
          "constriction range coding, static order-0 model (table at 2 B/symbol), bytes")
    print(f"{'sample':>10s} {'stream':>10s} {'values':>7s} {'zstd':>7s} {'range':>7s} "
          f"{'order-0':>8s}")
    tot = {"zstd": 0, "range": 0}
    for name in SAMPLES:
        m, img = meshes[DEFAULT, name], images[name]
        for what, values in gmz._streams(m, gmz.quantise(m, img))[0].items():
            out = []
            gmz._put_ints(out, values)
            z = len(zstandard.ZstdCompressor(level=gmz.ZSTD_LEVEL).compress(b"".join(out)))
            values = np.asarray(values).ravel()
            sym, idx, counts = np.unique(values, return_inverse=True, return_counts=True)
            p = counts / counts.sum()
            r = 2 * sym.size
            if sym.size > 1:   # one symbol: nothing to code but the table
                model = constriction.stream.model.Categorical(p.astype(np.float64), perfect=False)
                coder = constriction.stream.queue.RangeEncoder()
                coder.encode(idx.astype(np.int32), model)
                r += 4 * coder.get_compressed().size
            h = -(counts * np.log2(p)).sum() / 8
            tot["zstd"] += z
            tot["range"] += r
            print(f"{name:>10s} {what:>10s} {values.size:7d} {z:7d} {r:7d} {h:8.0f}")
    print(f"total: zstd {tot['zstd']} B, range coder {tot['range']} B "
          f"({100 * (tot['range'] / tot['zstd'] - 1):+.1f} %)")


def large():
    import cv2

    src = read_image(os.path.join(ROOT, "samples", "astronaut.png")).pixels
    up = cv2.resize(src, (1024, 1024), interpolation=cv2.INTER_CUBIC)
    rng = np.random.default_rng(1024)
    px = np.clip(up + rng.normal(0, 2 / 255, up.shape), 0, 1).astype(np.float32)
    t = time.perf_counter()
    m = default_mesh(px, ("R", "G", "B"), DEFAULT)
    fit_s = time.perf_counter() - t
    t = time.perf_counter()
    data = gmz.encode(m, image=px)
    enc_s = time.perf_counter() - t
    t = time.perf_counter()
    gmz.decode(data)
    first = time.perf_counter() - t
    times = []
    for _ in range(5):
        t = time.perf_counter()
        q = gmz.decode(data)
        times.append(time.perf_counter() - t)
    loss = psnr(render(m), px) - psnr(render(q), px)
    print(f"1024x1024 {DEFAULT}: {m.n_nodes} nodes (fit {fit_s:.0f} s), {len(data)} bytes "
          f"({len(data) / m.n_nodes:.2f} B/node), loss {loss:.3f} dB, encode {enc_s:.2f} s; "
          f"decode first call {first:.3f} s, then best {min(times):.3f} s "
          f"(target <= 0.2 s)")


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--presets", default="fast,balanced,quality",
                    help="comma-separated presets (default all)")
    ap.add_argument("--large", action="store_true", help="also the 1024x1024 decode time")
    ap.add_argument("--cache", default=None, metavar="DIR",
                    help="keep the fitted meshes in DIR as exact NAME_PRESET.gmz (reused)")
    a = ap.parse_args()
    presets = a.presets.split(",")
    if DEFAULT not in presets:
        presets.append(DEFAULT)
    t0 = time.perf_counter()
    meshes, images = {}, {}
    for name in SAMPLES:
        img = read_image(os.path.join(ROOT, "samples", f"{name}.png"))
        images[name] = img.pixels
        for preset in presets:
            path = a.cache and os.path.join(a.cache, f"{name}_{preset}.gmz")
            if path and os.path.exists(path):
                meshes[preset, name] = gmz.read(path)
                continue
            meshes[preset, name] = default_mesh(img.pixels, img.channels, preset)
            if path:
                gmz.write(meshes[preset, name], path, exact=True)
    print(f"fit + simplify + optimise of the samples: {time.perf_counter() - t0:.1f} s")
    rd_table(presets, meshes, images)
    coder_table(meshes, images)
    if a.large:
        large()


if __name__ == "__main__":
    main()
