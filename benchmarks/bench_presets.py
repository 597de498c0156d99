"""Preset table: start cell and threshold against nodes, PSNR and time, per sample.

Usage: python benchmarks/bench_presets.py [--starts 8,4,3] [--thresholds 2,4,8,12,16,24,32]

For every bundled photograph and every start cell, one sweep over the
thresholds (refit per threshold); prints nodes, PSNR, SSIM and the time of
the sweep up to that threshold, and at the end the rate-distortion
comparison of each start against today's balanced preset (cell 8,
threshold 4): the PSNR each start reaches at the balanced preset's node
count (linear interpolation in log node count between the sweep's points).
"""

from __future__ import annotations

import argparse
import glob
import os
import time

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))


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
    a = ap.parse_args()
    starts = [float(x) for x in a.starts.split(",")]
    ts = [float(x) for x in a.thresholds.split(",")]
    warm = read_image(os.path.join(HERE, "..", "samples", "smooth.png")).pixels[:48, :48]
    simplify(fit_regular(warm, cell=8), warm, [1.0])
    summary = []
    for name in a.samples.split(","):
        img = read_image(os.path.join(HERE, "..", "samples", f"{name}.png")).pixels
        t = time.perf_counter()
        base = simplify(fit_regular(img, cell=8), img, 4.0)[0].mesh
        t_base = time.perf_counter() - t
        nb, pb = base.n_nodes, psnr(render(base), img)
        print(f"\n{name} {img.shape[1]}x{img.shape[0]}: balanced (cell 8, t=4) {nb} nodes "
              f"{pb:.2f} dB, {t_base:.2f} s")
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
    print("\nPSNR at the balanced preset's node count (gain over it)")
    print(f"{'sample':>10s} {'nodes':>6s} {'balanced':>9s} "
          + " ".join(f"{'cell ' + format(c, 'g'):>14s}" for c in starts))
    for name, nb, pb, *ps in summary:
        cells = " ".join(f"{'n/a':>14s}" if p is None else f"{p:7.2f} ({p - pb:+5.2f})" for p in ps)
        print(f"{name:>10s} {nb:6d} {pb:9.2f} {cells}")


if __name__ == "__main__":
    main()
