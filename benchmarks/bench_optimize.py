"""Node position optimisation benchmark: PSNR gain at equal node count and time, before/after.

Usage: python benchmarks/bench_optimize.py [--before main] [--cell8] [--quick]

For every image in samples/ at the default preset (``balanced`` in
``gradmesh.names.PRESETS``; ``--cell8`` adds cell 8, threshold 4, the
preset before it changed), then for a 1024x1024 photograph (scikit-image's
astronaut, upscaled; not with ``--quick``): the simplified and refitted
mesh (the baseline: same node count, no position optimisation) against the
same mesh after the preset's rounds of
:func:`gradmesh.optimize.optimize_positions`, as
of this tree and as of the git revision ``--before`` (imported beside it),
in the same run: PSNR, rounds kept, wall and CPU seconds of each.  A render
of the 1024x1024 mesh is timed as a gauge of how loaded the machine is.
"""

from __future__ import annotations

import argparse
import glob
import os
import sys
import time

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)


def before_optimizer(rev):
    """``gradmesh.optimize`` as of git revision ``rev`` (see ``_revision.py``)."""
    from _revision import modules_before

    return modules_before(rev, "", ["_optimize_kernels", "optimize"])["optimize"]


def settings(cell8):
    """(label, start options, rounds) of the settings to run."""
    sys.path.insert(0, ROOT)
    from gradmesh.names import PRESETS
    from gradmesh.pipeline import VectorizeOptions

    balanced = VectorizeOptions(**PRESETS["balanced"])
    return [("balanced", balanced, balanced.optimize)] + (
        [("cell8 t4", VectorizeOptions(8.0, 4.0), balanced.optimize)] if cell8 else [])


def prepared(pixels, options):
    """The pipeline's mesh without optimisation: start fit, simplify, refit."""
    from gradmesh.pipeline import start_mesh
    from gradmesh.simplify import simplify

    mesh = start_mesh(pixels, options)[0]
    return (simplify(mesh, pixels, options.threshold, metric=options.metric)[0].mesh
            if options.threshold > 0 else mesh)


def optimise(module, mesh, pixels, rounds):
    """(mesh, rounds kept, wall s, CPU s) of ``module.optimize_positions``."""
    history = []
    t, c = time.perf_counter(), time.process_time()
    out = module.optimize_positions(mesh, pixels, rounds=rounds, callback=history.append)
    return out, history, time.perf_counter() - t, time.process_time() - c


def header(rev):
    print(f"{'image':>14s} {'setting':>8s} {'nodes':>6s} {'PSNR':>7s} | {'before':>7s} {'gain':>6s} "
          f"{'kept':>4s} {'wall s':>7s} {'CPU s':>7s} | {'after':>7s} {'gain':>6s} {'kept':>4s} "
          f"{'wall s':>7s} {'CPU s':>7s}   (before = {rev})")


def compare(name, label, mesh, pixels, rounds, old, new):
    """One row: the baseline, then the optimiser before and after."""
    from gradmesh.metrics import psnr
    from gradmesh.raster import render

    p0 = psnr(render(mesh), pixels)
    row = f"{name:>14s} {label:>8s} {mesh.n_nodes:6d} {p0:7.2f}"
    results = []
    for module in (old, new):
        out, history, wall, cpu = optimise(module, mesh, pixels, rounds)
        p = psnr(render(out), pixels)
        results.append((out, history))
        row += f" | {p:7.2f} {p - p0:+6.2f} {len(history):4d} {wall:7.2f} {cpu:7.2f}"
    print(row, flush=True)
    return results


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--before", default="main", help="git revision to compare with (main)")
    ap.add_argument("--cell8", action="store_true", help="also cell 8, threshold 4")
    ap.add_argument("--quick", action="store_true", help="samples only, no 1024x1024 image")
    a = ap.parse_args()
    import numba

    from gradmesh import optimize
    from gradmesh.fit import fit_regular
    from gradmesh.io import read_image
    from gradmesh.raster import render

    old = before_optimizer(a.before)
    t = time.perf_counter()
    # float32, as read_image gives: the kernels compile per image dtype.
    tiny = np.random.default_rng(0).random((32, 32, 1)).astype(np.float32)
    for module in (old, optimize):
        module.optimize_positions(fit_regular(tiny, cell=8), tiny, rounds=1)
    print(f"numba compile or cache load of both optimisers' kernels: "
          f"{time.perf_counter() - t:.2f} s; {numba.get_num_threads()} threads")
    header(a.before)
    runs = settings(a.cell8)
    for path in sorted(glob.glob(os.path.join(ROOT, "samples", "*.png"))):
        pixels = read_image(path).pixels
        for label, options, rounds in runs:
            compare(os.path.basename(path), label, prepared(pixels, options), pixels, rounds,
                    old, optimize)
    if a.quick:
        return
    sys.path.insert(0, HERE)
    from bench_simplify import large_image

    pixels = large_image()
    label, options, rounds = runs[0]
    mesh = prepared(pixels, options)
    t = time.perf_counter()
    render(mesh)
    print(f"load gauge: one render of the 1024x1024 mesh {time.perf_counter() - t:.3f} s "
          f"(docs/performance.md, quiet machine: ~0.15 s)")
    (_, before), (_, after) = compare("astronaut 1024", label, mesh, pixels, rounds, old,
                                      optimize)
    for label, history in (("before", before), ("after", after)):
        print(f"  {label}: " + "; ".join(f"round {h.index}: {h.moves} moves, RMS {h.error:.3f}, "
                                          f"{h.seconds:.2f} s" for h in history))


if __name__ == "__main__":
    main()
