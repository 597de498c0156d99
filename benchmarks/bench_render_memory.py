"""Render memory benchmark: peak resident memory and time of ``gradmesh rasterize``.

Usage: python benchmarks/bench_render_memory.py [--quick]

Each case runs ``gradmesh rasterize`` in a fresh process (kernels already
compiled: one warm-up run first) and reports the child's peak resident set
(``ru_maxrss``) and wall time:

* a 4-face mesh of 12000 x 12000 pixels (a 2 KB JSON) at scale 1;
* a regular cell-8 mesh of a 512 x 512 image at ``--scale 16`` (8192^2);
* the interpreter alone (a 64 x 48 render), the floor under every figure.

``--quick`` renders at a quarter of the sizes.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time

import numpy as np


def run(argv) -> tuple[float, float]:
    """Wall seconds and peak RSS (MB) of one ``gradmesh`` process (its own rusage, by wait4)."""
    t = time.perf_counter()
    proc = subprocess.Popen([sys.executable, "-m", "gradmesh.cli.main"] + argv,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    _, status, usage = os.wait4(proc.pid, 0)
    proc.returncode = os.waitstatus_to_exitcode(status)
    if proc.returncode:
        raise SystemExit(f"gradmesh {' '.join(argv)} failed with status {proc.returncode}")
    return time.perf_counter() - t, usage.ru_maxrss / 1024


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true")
    args = ap.parse_args()
    from gradmesh.fit import fit_regular
    from gradmesh.formats import jsonfile
    from gradmesh.mesh import GradientMesh

    div = 4 if args.quick else 1
    rng = np.random.default_rng(0)
    with tempfile.TemporaryDirectory() as d:
        small = GradientMesh.regular(64, 48, 2, 2, ("R", "G", "B"))
        small.colors[:] = rng.random(small.colors.shape)
        jsonfile.write(small, os.path.join(d, "small.json"))
        side = 12000 // div
        big = GradientMesh.regular(side, side, 2, 2, ("R", "G", "B"))
        big.colors[:] = rng.random(big.colors.shape)
        big.gradients[:] = rng.normal(scale=1e-4, size=big.gradients.shape)
        jsonfile.write(big, os.path.join(d, "big.json"))
        yy, xx = np.mgrid[0:512, 0:512] / 512
        img = np.stack([np.sin(9 * xx) * yy, xx * yy, np.cos(7 * yy)], -1) * 0.5 + 0.5
        jsonfile.write(fit_regular(img, cell=8), os.path.join(d, "m512.json"))
        out = os.path.join(d, "out.png")
        run(["rasterize", os.path.join(d, "small.json"), "-o", out])  # warm-up / compile
        cases = [("interpreter + 64x48 render", ["rasterize", os.path.join(d, "small.json")]),
                 (f"4 faces at {side}x{side}", ["rasterize", os.path.join(d, "big.json")]),
                 (f"512^2 mesh (4096 faces) --scale {16 // div}",
                  ["rasterize", os.path.join(d, "m512.json"), "--scale", str(16 // div)])]
        print(f"{'case':40s} {'seconds':>8s} {'peak MB':>8s}")
        for name, argv in cases:
            seconds, peak = run(argv + ["-o", out])
            print(f"{name:40s} {seconds:8.1f} {peak:8.0f}")


if __name__ == "__main__":
    main()
