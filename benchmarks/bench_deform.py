"""Deformation benchmark: the cage map at every pixel, and whole-image warps.

Usage: python benchmarks/bench_deform.py [--repeat R] [--skip-compile]

Prints numba compile time of the deformation kernels (cold, empty private
cache, fresh process) and the time to load them from the cache, separately
from run times (best of R, after a warm-up call):

* the CMV map of a two-cell network covering the image (straight and with
  curved edges) at all 750x1000 pixel centres; the paper: < 0.5 s on 16 cores for its Figure 6;
  target <= 0.5 s on 2 threads;
* the mean value map of the same network, for scale;
* deforming a 1024x1024 RGB image (forward grid, inversion, cv2.remap);
  target <= 1 s;
* Warren's B-spline free-form deformation of a 256x256 image, for scale.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time

import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)

CELLS = [[0, 1, 2, 7, 8, 9], [2, 3, 4, 5, 6, 7]]


def network(width, height, curved=False):
    """A two-cell network of hexagons covering a width x height image (as the cage of the
    paper's Figure 6 covers its image), and a deformation of it."""
    from gradmesh.deform import Cage

    w, h = width, height
    rest = np.array([(0.0, 0.0), (0.25, 0.0), (0.5, 0.0), (0.75, 0.0), (1.0, 0.0), (1.0, 1.0),
                     (0.75, 1.0), (0.5, 1.0), (0.25, 1.0), (0.0, 1.0)]) * (w, h)
    moved = rest.copy()
    moved[[2, 7]] += np.array([(0.08, 0.0), (-0.05, 0.0)]) * (w, h)
    moved[[1, 8]] += np.array([(0.03, 0.0), (0.0, 0.0)]) * (w, h)
    handles = {}
    if curved:
        a, b = moved[2], moved[7]
        handles[(2, 7)] = (a + (b - a) / 3 + (0.06 * w, 0), a + 2 * (b - a) / 3 - (0.06 * w, 0))
    return Cage("network", rest, CELLS), Cage("network", moved, CELLS, handles)


def cases(width, height):
    """(rest, deformed, interpolant, label): CMV and MV with straight edges, CMV curved."""
    for curved in (False, True):
        rest, moved = network(width, height, curved)
        for interp in ("cmv",) if curved else ("cmv", "mv"):
            yield rest, moved, interp, f"{interp.upper()}, {'curved' if curved else 'straight'}"


def best(fn, repeat):
    fn()
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return min(times)


WARM = ("import numpy as np, sys; sys.path.insert(0, {root!r}); "
        "sys.path.insert(0, {bench!r}); from bench_deform import network; "
        "from gradmesh.deform import deform_image; "
        "r, d = network(64, 48, True); deform_image(np.zeros((48, 64, 3)), r, d); "
        "r, d = network(64, 48); deform_image(np.zeros((48, 64, 3)), r, d, 'mv')")


def compile_times() -> tuple[float, float]:
    """(cold compile, load from cache) seconds in fresh processes with a private cache."""
    with tempfile.TemporaryDirectory() as cache:
        env = dict(os.environ, NUMBA_CACHE_DIR=cache)
        out = []
        for _ in range(2):
            t0 = time.perf_counter()
            code = WARM.format(root=ROOT, bench=os.path.dirname(os.path.abspath(__file__)))
            subprocess.run([sys.executable, "-c", code], env=env, check=True)
            out.append(time.perf_counter() - t0)
    return out[0], out[1]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--skip-compile", action="store_true")
    a = ap.parse_args()

    import numba

    from gradmesh.deform import Cage
    from gradmesh.deform import deform_image, deform_points

    print(f"threads: {numba.get_num_threads()}")
    if not a.skip_compile:
        cold, cached = compile_times()
        print(f"numba compile of the deformation kernels (cold cache, fresh process incl. "
              f"imports): {cold:.1f} s; load from cache: {cached:.2f} s")

    # Baseline in the same run: the coordinates library's own CMV kernel on the
    # bench_coords job (1M points in a quad; docs/performance.md: 0.037 s on 2 idle threads),
    # to tell a loaded machine from a slow map.
    from gradmesh.coords import _cmv_kernels as CK

    quad = np.array([[0.0, 0.0], [1.2, 0.1], [1.0, 1.1], [-0.1, 0.9]])
    qpts = np.random.default_rng(0).uniform(0, 1, (1_000_000, 2))
    qout = np.empty((len(qpts), 4, 3))
    t = best(lambda: CK.cmv_node_weights_kernel(quad, qpts, qout), a.repeat)
    print(f"{'baseline: library CMV kernel':32s} 1M points in a quad: {t:.3f} s")

    w, h = 1000, 750
    ys, xs = np.mgrid[0:h, 0:w] + 0.5
    pts = np.column_stack([xs.ravel(), ys.ravel()])
    for rest, moved, interp, label in cases(w, h):
        t = best(lambda: deform_points(pts, rest, moved, interp), a.repeat)
        print(f"{label + ' map':32s} {w}x{h} pixels: {t:.3f} s ({len(pts) / t / 1e6:.2f} Mpt/s)"
              + ("   target <= 0.5 s" if interp == "cmv" else ""))

    n = 1024
    img = np.random.default_rng(0).random((n, n, 3)).astype(np.float32)
    for rest, moved, interp, label in cases(n, n):
        t = best(lambda: deform_image(img, rest, moved, interp), a.repeat)
        print(f"{'deform ' + label:32s} {n}x{n} RGB: {t:.3f} s"
              + ("   target <= 1 s" if interp == "cmv" else ""))
    # A curved rest cage goes through the straightened cage: two maps per pixel.
    rest, moved = network(n, n, True)
    t = best(lambda: deform_image(img, moved, rest), a.repeat)
    print(f"{'deform 1024x1024, curved rest':32s}: {t:.3f} s")

    ctrl = np.array([(0.5, 0.1), (0.85, 0.2), (0.9, 0.6), (0.6, 0.9), (0.2, 0.85),
                     (0.1, 0.4)]) * 256
    bent = ctrl + np.array([(10, 0), (0, 10), (-15, 0), (0, -5), (5, 5), (10, 0)])
    small = img[:256, :256]
    t = best(lambda: deform_image(small, Cage("bspline", ctrl), Cage("bspline", bent)),
             max(1, a.repeat // 2))
    print(f"{'Warren FFD 256x256 RGB':32s}: {t:.3f} s")


if __name__ == "__main__":
    main()
