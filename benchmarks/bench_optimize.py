"""Node position optimisation benchmark: PSNR gain at equal node count and time, before/after.

Usage: python benchmarks/bench_optimize.py [--before main] [--cell8] [--quick]
       python benchmarks/bench_optimize.py --photos [--before main] [--repeats 3] [--end-to-end]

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

``--photos``: a 0.3 MP and a 1 MP photograph (bundled samples upscaled,
with seeded noise; written to a temporary directory only), at the default
preset and at cell 8, threshold 4, 4 rounds: the mesh the pipeline
optimises, then the optimiser of ``--before`` and of this tree, each with
its own ``schedule``, alternating, ``--repeats`` times; the best wall time
of each, the PSNR gain, and the load average beside each pair.
``--end-to-end`` adds ``vectorize_image`` of both revisions (their
``pipeline`` and optimiser; the rest is this tree's) at the default preset,
on the photographs and, once each, on the bundled samples.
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


def load():
    """The 1-minute load average (the machine is shared)."""
    return os.getloadavg()[0]


def photos(where):
    """(name, path) of the test photographs, written into ``where``."""
    import cv2

    from gradmesh.io import read_image, write_image

    out = []
    for sample, side, seed in (("coffee", 548, 1), ("chelsea", 1024, 2)):
        src = read_image(os.path.join(ROOT, "samples", f"{sample}.png")).pixels
        big = cv2.resize(src, (side, side), interpolation=cv2.INTER_CUBIC)
        big = big.reshape(side, side, -1) + np.random.default_rng(seed).normal(
            0.0, 2.0 / 255.0, (side, side, src.shape[2]))
        path = os.path.join(where, f"{sample}{side}.png")
        write_image(path, np.clip(big, 0.0, 1.0).astype(np.float32))
        out.append((f"{sample} {side}^2", path))
    return out


def rounds_of(module, mesh, height, width, rounds):
    """(rounds, sweeps) the pipeline would pass to ``module.optimize_positions``."""
    try:
        return module.schedule(height, width, rounds, mesh=mesh)
    except TypeError:  # a revision whose schedule knows only the image size
        return module.schedule(height, width, rounds)


def photo_rows(old, new, old_pipeline, repeats, end_to_end, overrides=None, only="", only_setting=""):
    """The ``--photos`` table (see the module docstring)."""
    import tempfile

    from gradmesh import pipeline
    from gradmesh.io import read_image
    from gradmesh.metrics import psnr
    from gradmesh.names import DEFAULT_PRESET, PRESETS
    from gradmesh.pipeline import VectorizeOptions, simplify_refit, start_mesh
    from gradmesh.raster import render

    preset = VectorizeOptions(**PRESETS[DEFAULT_PRESET])
    cell8 = VectorizeOptions(8.0, 4.0, optimize=4)
    with tempfile.TemporaryDirectory() as where:
        images = photos(where) + ([(os.path.basename(p), p) for p in sorted(
            glob.glob(os.path.join(ROOT, "samples", "*.png")))] if end_to_end else [])
        print(f"{'image':>14s} {'setting':>9s} {'nodes':>6s} {'PSNR':>6s} | "
              f"{'before: gain':>12s} {'best s':>7s} | {'after: gain':>11s} {'best s':>7s} "
              f"{'ratio':>6s} | load per pair")
        for name, path in images:
            if not any(part in name for part in only.split(",")):
                continue
            image = read_image(path)
            pixels = image.pixels
            h, w = pixels.shape[:2]
            sample = name.endswith(".png")  # bundled: end to end only, once
            for label, options in () if sample else ((DEFAULT_PRESET, preset), ("cell8 t4", cell8)):
                if only_setting and only_setting != label:
                    continue
                mesh = start_mesh(pixels, options)[0]
                mesh = simplify_refit(mesh, image, options.threshold, options.refit,
                                      progress=False, metric=options.metric)[0].mesh
                p0 = psnr(render(mesh), pixels)
                best = {}
                loads = []
                for _ in range(repeats):
                    loads.append(load())
                    for key, module in (("old", old), ("new", new)):
                        r, sw = rounds_of(module, mesh, h, w, options.optimize)
                        extra = overrides if module is new and overrides else {}
                        t = time.perf_counter()
                        out = module.optimize_positions(mesh, pixels, **{"rounds": r,
                                                                         "sweeps": sw, **extra})
                        wall = time.perf_counter() - t
                        gain = psnr(render(out), pixels) - p0
                        if key not in best or wall < best[key][0]:
                            best[key] = (wall, gain)
                (to, go), (tn, gn) = best["old"], best["new"]
                print(f"{name:>14s} {label:>9s} {mesh.n_nodes:6d} {p0:6.2f} | {go:+12.2f} "
                      f"{to:7.2f} | {gn:+11.2f} {tn:7.2f} {tn / to:6.2f} | "
                      + " ".join(f"{x:.1f}" for x in loads), flush=True)
            if not end_to_end:
                continue
            best = {}
            loads = []
            for _ in range(1 if sample else repeats):
                loads.append(load())
                for key, module in (("old", old_pipeline), ("new", pipeline)):
                    out = module.vectorize_image(path, preset)
                    if key not in best or out.seconds < best[key][0]:
                        best[key] = (out.seconds, out.psnr, out.nodes)
            (to, po, no), (tn, pn, nn) = best["old"], best["new"]
            print(f"{name:>14s} {'vectorize':>9s} {DEFAULT_PRESET}: before {no} nodes {po:.2f} dB "
                  f"{to:.2f} s | after {nn} nodes {pn:.2f} dB {tn:.2f} s | ratio {tn / to:.2f} | "
                  + " ".join(f"{x:.1f}" for x in loads), flush=True)


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--before", default="main", help="git revision to compare with (main)")
    ap.add_argument("--cell8", action="store_true", help="also cell 8, threshold 4")
    ap.add_argument("--quick", action="store_true", help="samples only, no 1024x1024 image")
    ap.add_argument("--photos", action="store_true", help="the 0.3 MP and 1 MP photographs")
    ap.add_argument("--repeats", type=int, default=3, help="runs of each, alternating (3)")
    ap.add_argument("--end-to-end", action="store_true", help="with --photos: vectorize too")
    ap.add_argument("--only", default="", help="with --photos: images whose name has one of these (comma-separated)")
    ap.add_argument("--setting", default="", help="with --photos: only this setting")
    ap.add_argument("--set", action="append", default=[], metavar="NAME=VALUE",
                    help="with --photos: an optimize_positions option of this tree's run")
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
    if a.photos:
        from _revision import modules_before

        old_pipeline = (modules_before(a.before, "", ["_optimize_kernels", "optimize", "pipeline"])
                        ["pipeline"] if a.end_to_end else None)
        overrides = {k: float(v) if "." in v else int(v)
                     for k, v in (x.split("=") for x in a.set)}
        photo_rows(old, optimize, old_pipeline, a.repeats, a.end_to_end, overrides, a.only,
                   a.setting)
        return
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
