"""Node position optimisation benchmark: PSNR/SSIM gain at equal node count, and its speed.

Usage: python benchmarks/bench_optimize.py [--rounds 8] [--large-rounds 6] [--quick]

For every image in samples/, at the default preset (cell 8, threshold 4)
and a coarser one (cell 16, threshold 8): the simplified and refitted mesh
(the baseline: same mesh, same node count, no position optimisation)
against the same mesh after ``--rounds`` rounds of
:func:`gradmesh.optimize.optimize_positions`.  Then a 1024x1024 photograph
(scikit-image's astronaut, upscaled) at the default preset: time and PSNR
after each round, the time to 90% of the final gain.  A render of the same
mesh is timed in the same run as a gauge of how loaded the machine is.
"""

from __future__ import annotations

import argparse
import glob
import os
import sys
import time

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
SETTINGS = [("default", 8.0, 4.0), ("coarse", 16.0, 8.0)]


def prepared(pixels, cell, threshold):
    """The pipeline's mesh without optimisation: regular fit, simplify, refit."""
    from gradmesh.fit import fit_regular
    from gradmesh.simplify import simplify

    mesh = fit_regular(pixels, cell=cell)
    return simplify(mesh, pixels, threshold)[0].mesh if threshold > 0 else mesh


def optimise(mesh, pixels, rounds):
    from gradmesh.optimize import optimize_positions

    history = []
    t = time.perf_counter()
    out = optimize_positions(mesh, pixels, rounds=rounds, callback=history.append)
    return out, history, time.perf_counter() - t


def samples(rounds):
    from gradmesh.io import read_image
    from gradmesh.metrics import psnr, ssim
    from gradmesh.raster import render

    print(f"\nsamples, {rounds} rounds; baseline = the same simplified, refitted mesh unmoved")
    print(f"{'sample':>14s} {'setting':>8s} {'nodes':>6s} {'PSNR':>7s} {'opt.':>7s} {'gain':>6s} "
          f"{'SSIM':>7s} {'opt.':>7s} {'rounds':>6s} {'s':>6s}")
    gains = {}
    for path in sorted(glob.glob(os.path.join(HERE, "..", "samples", "*.png"))):
        name = os.path.basename(path)
        pixels = read_image(path).pixels
        for label, cell, threshold in SETTINGS:
            mesh = prepared(pixels, cell, threshold)
            out, history, seconds = optimise(mesh, pixels, rounds)
            a, b = render(mesh), render(out)
            p0, p1 = psnr(a, pixels), psnr(b, pixels)
            s0, s1 = ssim(a, pixels), ssim(b, pixels)
            gains[name, label] = p1 - p0
            print(f"{name:>14s} {label:>8s} {mesh.n_nodes:6d} {p0:7.2f} {p1:7.2f} {p1 - p0:+6.2f} "
                  f"{s0:7.4f} {s1:7.4f} {len(history):6d} {seconds:6.2f}", flush=True)
    return gains


def large(rounds):
    import numba

    sys.path.insert(0, HERE)
    from bench_simplify import large_image

    from gradmesh.metrics import psnr, ssim
    from gradmesh.raster import render

    pixels = large_image()
    t = time.perf_counter()
    mesh = prepared(pixels, 8.0, 4.0)
    t_prep = time.perf_counter() - t
    t = time.perf_counter()
    base = render(mesh)
    t_render = time.perf_counter() - t
    p0 = psnr(base, pixels)
    print(f"\nastronaut 1024x1024, cell 8, threshold 4: {mesh.n_nodes} nodes, {mesh.n_faces} faces, "
          f"PSNR {p0:.2f} dB, SSIM {ssim(base, pixels):.4f} (fit+simplify+refit {t_prep:.1f} s)")
    print(f"numba threads {numba.get_num_threads()}; load gauge: one render of this mesh "
          f"{t_render:.3f} s (README figure on an idle machine: ~0.15 s)")
    history = []
    t0 = time.perf_counter()
    from gradmesh.optimize import optimize_positions

    out = optimize_positions(mesh, pixels, rounds=rounds, callback=history.append)
    total = time.perf_counter() - t0
    print(f"{'round':>5s} {'moves':>6s} {'round s':>8s} {'renders':>8s} {'cum. s':>7s} "
          f"{'PSNR':>7s} {'gain':>6s}")
    cum, rows = 0.0, []
    for h in history:
        cum += h.seconds
        p = psnr(render(h.mesh), pixels)
        rows.append((cum, p - p0))
        print(f"{h.index:5d} {h.moves:6d} {h.seconds:8.2f} {h.seconds / t_render:8.1f} {cum:7.2f} "
              f"{p:7.2f} {p - p0:+6.2f}", flush=True)
    if rows:
        final = rows[-1][1]
        reach = next(c for c, g in rows if g >= 0.9 * final)
        print(f"final gain {final:+.2f} dB, SSIM {ssim(render(out), pixels):.4f}; 90% of it after "
              f"{reach:.2f} s ({reach / t_render:.0f} renders); longest round "
              f"{max(h.seconds for h in history):.2f} s "
              f"({max(h.seconds for h in history) / t_render:.1f} renders); "
              f"total {total:.2f} s")


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rounds", type=int, default=8)
    ap.add_argument("--large-rounds", type=int, default=6)
    ap.add_argument("--quick", action="store_true", help="samples only, no 1024x1024 image")
    a = ap.parse_args()
    from gradmesh.fit import fit_regular
    from gradmesh.optimize import optimize_positions

    t = time.perf_counter()
    # float32, as read_image gives: the kernels compile per image dtype.
    tiny = np.random.default_rng(0).random((32, 32, 1)).astype(np.float32)
    optimize_positions(fit_regular(tiny, cell=8), tiny, rounds=1)
    print(f"numba compile or cache load of the optimiser's kernels: {time.perf_counter() - t:.2f} s")
    samples(a.rounds)
    if not a.quick:
        large(a.large_rounds)


if __name__ == "__main__":
    main()
