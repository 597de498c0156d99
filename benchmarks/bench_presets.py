"""Preset table: start cell and threshold against nodes, PSNR and time, per sample.

Usage: python benchmarks/bench_presets.py [--starts 8,4,3] [--thresholds 2,4,8,12,16,24,32]
                                          [--preset balanced] [--no-table]
                                          [--start grid|quadtree] [--metric rms|area] [--threshold T]
                                          [--cell S] [--optimize N] [--max-start-nodes N]
                                          [--levels L] [--qt-tol T] [--cap C] [--max-corners M]
                                          [--schedule S] [--sweeps K] [--step F] [--budget B]
                                          [--min-work W] [--small-pixels P] [--mults 0.5,1,..]
                                          [--no-schedule]

For every bundled photograph and every start cell, one sweep over the
thresholds (refit per threshold); prints nodes, PSNR, SSIM and the time of
the sweep up to that threshold, and the rate-distortion comparison of each
start against the old balanced preset (cell 8, threshold 4, 24 corners, no
optimisation): the PSNR each start reaches at that preset's node count
(linear interpolation in log node count between the sweep's points).

Then the preset itself (``gradmesh.names.PRESETS``: start cell grown to its
start-node budget, optimisation rounds) against the same baseline: its own
node count, PSNR and time, and its curve (thresholds around its own, each
snapshot optimised) at the baseline's node count.
"""

from __future__ import annotations

import argparse
import os
import time

import sys

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, os.path.join(HERE, ".."))

# The baseline: the balanced preset before the fine start (max_corners was 24 then).
OLD = dict(cell=8.0, threshold=4.0, max_corners=24)


def at_nodes(points, n):
    """PSNR at node count n from (nodes, psnr) points, linear in log(nodes); None outside."""
    pts = sorted(points)
    for (n0, p0), (n1, p1) in zip(pts, pts[1:]):
        if n0 <= n <= n1:
            if n1 == n0:
                return p0
            w = (np.log(n) - np.log(n0)) / (np.log(n1) - np.log(n0))
            return p0 + w * (p1 - p0)
    return None


OVERRIDES = {}  # preset fields from the command line
SIMPLIFY = {}  # simplifier options (cap, max_corners, schedule)
OPTIMIZE = {}  # optimiser options (sweeps, step, budget)
SCHEDULE = True  # the optimiser's rounds as vectorize runs them (optimize.schedule)
MULTS = [0.5, 1, 1.5, 2, 3, 4, 6, 8, 12]  # the curve's thresholds, times the preset's


def preset_row(preset, name, img, nb, pb, t_base):
    """The preset on one image, and its rate-distortion curve at ``nb`` nodes."""
    from gradmesh.names import PRESETS
    from gradmesh.metrics import psnr
    from gradmesh.optimize import DEFAULT_SWEEPS, optimize_positions, schedule
    from gradmesh.pipeline import VectorizeOptions, start_mesh
    from gradmesh.raster import render
    from gradmesh.simplify import simplify

    opts = dict(PRESETS[preset])
    opts.update(OVERRIDES)
    t, rounds, start = opts["threshold"], opts["optimize"], opts["start"]
    ts = sorted({t * m for m in MULTS} | {t})

    def snapshots(thresholds):
        """(snapshot, seconds of its start fit) per threshold: one sweep from a
        regular start, one start per threshold for a quadtree (its split bound
        is the threshold, as in ``vectorize --threshold``)."""
        runs = [thresholds] if start == "grid" else [[x] for x in thresholds]
        for run in runs:
            t0 = time.perf_counter()
            options = VectorizeOptions(**{**opts, "threshold": run[0]})
            mesh, used = start_mesh(img, options)
            t_fit = time.perf_counter() - t0
            for x in run:
                start_nodes[x] = mesh.n_nodes
            for s in simplify(mesh, img, run, metric=options.metric, **SIMPLIFY):
                yield s, t_fit, used

    pts, own = [], None
    start_nodes = {}
    t_all = time.perf_counter()
    for s, t_fit, used in snapshots(ts):
        t1 = time.perf_counter()
        if rounds:
            r, sw = schedule(img.shape[0], img.shape[1], rounds, mesh=s.mesh) if SCHEDULE else (
                rounds, DEFAULT_SWEEPS)
            m = optimize_positions(s.mesh, img, **{"rounds": r, "sweeps": sw, **OPTIMIZE})
        else:
            m = s.mesh
        p = psnr(render(m), img)
        pts.append((m.n_nodes, p))
        if s.threshold == t:
            own = (m.n_nodes, p, t_fit + s.seconds + time.perf_counter() - t1)
            own_cell = used
        print(f"  preset curve: t {s.threshold:g}: {m.n_nodes} nodes {p:.2f} dB")
    own_start = start_nodes[t]
    return [name, nb, pb, t_base, own_cell, *own, at_nodes(pts, nb), own_start, time.perf_counter() - t_all]


def main():
    from gradmesh.fit import fit_regular
    from gradmesh.io import read_image
    from gradmesh.metrics import psnr, ssim
    from gradmesh.raster import render
    from gradmesh.simplify import simplify

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--starts", default="8,4,3")
    ap.add_argument("--thresholds", default="2,4,8,12,16,24,32")
    ap.add_argument("--samples", default="astronaut,camera,chelsea,coffee")
    ap.add_argument("--preset", default="balanced")
    ap.add_argument("--no-table", action="store_true", help="only the preset comparison")
    ap.add_argument("--start", choices=("grid", "quadtree"), default=None,
                    help="the preset's start mesh instead of its own")
    ap.add_argument("--metric", choices=("rms", "area"), default=None,
                    help="the preset's simplifier metric instead of its own")
    ap.add_argument("--threshold", type=float, default=None,
                    help="the preset's threshold instead of its own")
    ap.add_argument("--cell", type=float, default=None)
    ap.add_argument("--optimize", type=int, default=None)
    ap.add_argument("--max-start-nodes", type=int, default=None)
    ap.add_argument("--levels", type=int, default=None, help="fit.DEFAULT_LEVELS")
    ap.add_argument("--qt-tol", type=float, default=None, help="fit.DEFAULT_QUADTREE_TOL")
    ap.add_argument("--cap", type=int, default=None)
    ap.add_argument("--max-corners", type=int, default=None)
    ap.add_argument("--schedule", default=None)
    ap.add_argument("--sweeps", type=int, default=None)
    ap.add_argument("--step", type=float, default=None)
    ap.add_argument("--budget", type=float, default=None)
    ap.add_argument("--min-work", type=float, default=None, help="optimize._MIN_WORK")
    ap.add_argument("--small-pixels", type=int, default=None, help="optimize.SMALL_IMAGE")
    ap.add_argument("--mults", default=None, help="curve thresholds as multiples of the preset's")
    ap.add_argument("--no-schedule", action="store_true",
                    help="the preset's rounds as given, not optimize.schedule's")
    a = ap.parse_args()
    global SCHEDULE
    SCHEDULE = not a.no_schedule
    OVERRIDES.update({k: v for k, v in (("cell", a.cell), ("optimize", a.optimize),
                                        ("max_start_nodes", a.max_start_nodes)) if v is not None})
    SIMPLIFY.update({k: v for k, v in (("cap", a.cap), ("max_corners", a.max_corners),
                                       ("schedule", a.schedule)) if v is not None})
    OPTIMIZE.update({k: v for k, v in (("sweeps", a.sweeps), ("step", a.step),
                                       ("budget", a.budget)) if v is not None})
    import gradmesh.fit as _fit
    import gradmesh.optimize as _opt
    if a.levels is not None:
        _fit.DEFAULT_LEVELS = a.levels
    if a.qt_tol is not None:
        _fit.DEFAULT_QUADTREE_TOL = a.qt_tol
    if a.min_work is not None:
        _opt._MIN_WORK = a.min_work
    if a.small_pixels is not None:
        _opt.SMALL_IMAGE = a.small_pixels
    if a.mults:
        MULTS[:] = [float(x) for x in a.mults.split(",")]
    print("overrides:", OVERRIDES, SIMPLIFY, OPTIMIZE, "levels", _fit.DEFAULT_LEVELS,
          "qt_tol", _fit.DEFAULT_QUADTREE_TOL, "min_work", _opt._MIN_WORK, "mults", MULTS)
    OVERRIDES.update({k: v for k, v in (("start", a.start), ("metric", a.metric),
                                        ("threshold", a.threshold)) if v is not None})
    starts = [float(x) for x in a.starts.split(",")]
    ts = [float(x) for x in a.thresholds.split(",")]
    warm = read_image(os.path.join(HERE, "..", "samples", "smooth.png")).pixels[:48, :48]
    simplify(fit_regular(warm, cell=8), warm, [1.0])
    summary, presets = [], []
    for name in a.samples.split(","):
        img = read_image(os.path.join(HERE, "..", "samples", f"{name}.png")).pixels
        t = time.perf_counter()
        base = simplify(fit_regular(img, cell=OLD["cell"]), img, OLD["threshold"],
                        max_corners=OLD["max_corners"])[0].mesh
        t_base = time.perf_counter() - t
        nb, pb = base.n_nodes, psnr(render(base), img)
        print(f"\n{name} {img.shape[1]}x{img.shape[0]}: old balanced (cell 8, t=4, 24 corners) "
              f"{nb} nodes {pb:.2f} dB, {t_base:.2f} s")
        presets.append(preset_row(a.preset, name, img, nb, pb, t_base))
        if a.no_table:
            continue
        print(f"{'cell':>5s} {'t':>5s} {'nodes':>7s} {'PSNR':>7s} {'SSIM':>7s} {'s':>7s}")
        row = [name, nb, pb]
        for cell in starts:
            t = time.perf_counter()
            mesh = fit_regular(img, cell=cell)
            t_fit = time.perf_counter() - t
            snaps = simplify(mesh, img, ts)
            pts = []
            for s in snaps:
                r = render(s.mesh)
                p = psnr(r, img)
                pts.append((s.mesh.n_nodes, p))
                print(f"{cell:5g} {s.threshold:5g} {s.mesh.n_nodes:7d} {p:7.2f} "
                      f"{ssim(r, img):7.4f} {t_fit + s.seconds:7.2f}")
            row.append(at_nodes(pts, nb))
        summary.append(row)
    print(f"\npreset {a.preset!r} against the old balanced preset (its curve: thresholds "
          "x1/2..x12 around the preset's, each optimised)")
    print(f"{'sample':>10s} {'old n':>6s} {'old dB':>7s} {'old s':>6s} | {'cell':>5s} {'nodes':>6s} "
          f"{'dB':>6s} {'s':>6s} | {'curve at old n':>14s} {'gain':>6s} {'start n':>7s} {'curve s':>7s}")
    for r in presets:
        print("{:>10s} {:6d} {:7.2f} {:6.1f} | {:5.2f} {:6d} {:6.2f} {:6.1f} | {:>14s} {:>6s} {:7d} {:7.1f}".format(
            *r[:8], "n/a" if r[8] is None else f"{r[8]:.2f}",
            "n/a" if r[8] is None else f"{r[8] - r[2]:+.2f}", r[9], r[10]))
    if a.no_table:
        return
    print("\nPSNR at the old balanced preset's node count (gain over it)")
    print(f"{'sample':>10s} {'nodes':>6s} {'balanced':>9s} "
          + " ".join(f"{'cell ' + format(c, 'g'):>14s}" for c in starts))
    for name, nb, pb, *ps in summary:
        cells = " ".join(f"{'n/a':>14s}" if p is None else f"{p:7.2f} ({p - pb:+5.2f})" for p in ps)
        print(f"{name:>10s} {nb:6d} {pb:9.2f} {cells}")


if __name__ == "__main__":
    main()
