"""Simplification benchmark: rate-distortion of adaptive vs regular meshes.

Usage: python benchmarks/bench_simplify.py [--cell 8] [--thresholds 1,2,4,8] [--quick | --large-only]
                                           [--start grid|quadtree]

For every image in samples/ (from cell 8, and from cell 2 with one more
threshold) and a 1024x1024 photograph (scikit-image's
astronaut, upscaled): nodes and scalars at each threshold; PSNR of the
simplified mesh with and without refit, of a regular mesh fitted with about
the same scalar count, and of the same-size raster baseline; the sweep time.
Also the simplifier scored with the value-only mean value interpolant
(gradients ignored), to show what the gradient constraints buy, and the two
schedules (interleaved queue vs removal-then-straightening).
"""

from __future__ import annotations

import argparse
import glob
import os
import time

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))


def regular_like(pixels, nodes):
    """A regular mesh fitted with about ``nodes`` nodes, the image's aspect ratio."""
    from gradmesh.fit import fit_regular, grid_for_nodes

    return fit_regular(pixels, grid=grid_for_nodes(pixels.shape[0], pixels.shape[1], nodes))


def large_image():
    import cv2
    from skimage import data

    img = cv2.resize(data.astronaut(), (1024, 1024), interpolation=cv2.INTER_CUBIC)
    return np.clip(img.astype(np.float32) / 255.0, 0, 1)


def run(name, pixels, cell, thresholds, extras, start="grid"):
    from gradmesh.fit import fit_mesh, fit_quadtree, fit_regular
    from gradmesh.metrics import baseline_raster, psnr
    from gradmesh.raster import render
    from gradmesh.simplify import simplify

    t = time.perf_counter()
    if start == "quadtree":
        # Split bound: the sweep's first threshold, so every snapshot may use the finest cells.
        base = fit_quadtree(pixels, cell=cell, tol=thresholds[0])
    else:
        base = fit_regular(pixels, cell=cell)
    t_fit = time.perf_counter() - t
    h, w, k = pixels.shape
    print(f"\n{name}: {w}x{h}x{k}, {start} cell {cell:g}: {base.n_nodes} nodes, "
          f"PSNR {psnr(render(base), pixels):.2f} dB, fit {t_fit:.2f} s")
    t, c = time.perf_counter(), time.process_time()
    raw = simplify(base, pixels, thresholds, refit=False)
    t_sweep, c_sweep = time.perf_counter() - t, time.process_time() - c
    t, c = time.perf_counter(), time.process_time()
    refit = [fit_mesh(s.mesh, pixels) for s in raw]
    t_refit, c_refit = time.perf_counter() - t, time.process_time() - c
    print(f"sweep over {','.join(f'{x:g}' for x in thresholds)}: {t_sweep:.2f} s "
          f"({c_sweep:.1f} CPU-s) + refits {t_refit:.2f} s ({c_refit:.1f} CPU-s) "
          f"= {t_sweep + t_refit:.2f} s")
    print(f"{'t':>5s} {'nodes':>7s} {'scalars':>8s} {'PSNR raw':>9s} {'refit':>7s} "
          f"{'regular':>8s} {'raster':>7s} {'gain':>6s}")
    for a, b in zip(raw, refit):
        reg = regular_like(pixels, b.n_nodes)
        p_raw, p_ref = psnr(render(a.mesh), pixels), psnr(render(b), pixels)
        p_reg = psnr(render(reg), pixels)
        p_ras = psnr(baseline_raster(pixels, 3 * b.n_nodes), pixels)
        print(f"{a.threshold:5g} {b.n_nodes:7d} {b.n_scalars:8d} {p_raw:9.2f} {p_ref:7.2f} "
              f"{p_reg:8.2f} {p_ras:7.2f} {p_ref - p_reg:+6.2f}")
    if not extras:
        return
    for label, opts in [("mv scoring (gradients ignored)", dict(interpolant="mv")),
                        ("sequential schedule", dict(schedule="sequential"))]:
        snaps = simplify(base, pixels, thresholds, refit=True, **opts)
        line = ", ".join(f"t={s.threshold:g}: {s.mesh.n_nodes} nodes "
                         f"{psnr(render(s.mesh), pixels):.2f} dB" for s in snaps)
        print(f"  {label}: {line}")


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cell", type=float, default=8.0)
    ap.add_argument("--thresholds", default="1,2,4,8")
    ap.add_argument("--quick", action="store_true", help="samples only, no 1024x1024 image")
    ap.add_argument("--large-only", action="store_true", help="only the 1024x1024 image")
    ap.add_argument("--start", choices=("grid", "quadtree"), default="grid",
                    help="start mesh (quadtree: split bound = the first threshold)")
    a = ap.parse_args()
    ts = [float(x) for x in a.thresholds.split(",")]

    from gradmesh.io import read_image

    # Warm up numba outside the timings.
    run("warm-up", read_image(os.path.join(HERE, "..", "samples", "smooth.png")).pixels[:64, :64],
        a.cell, ts[:1], False)
    for path in [] if a.large_only else sorted(glob.glob(os.path.join(HERE, "..", "samples",
                                                                       "*.png"))):
        run(os.path.basename(path), read_image(path).pixels, a.cell, ts, True, a.start)
        # The small samples are coarse at cell 8 (a 256 px image at cell 2
        # is what the 1024 px one is at cell 8); a finer start shows what
        # adaptivity buys there.
        run(os.path.basename(path), read_image(path).pixels, a.cell / 4, ts + [2 * ts[-1]], False,
            a.start)
    if not a.quick:
        import resource

        run("astronaut 1024x1024", large_image(), a.cell, ts, False, a.start)
        print(f"peak resident memory of the process: "
              f"{resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024:.0f} MB")


if __name__ == "__main__":
    main()
