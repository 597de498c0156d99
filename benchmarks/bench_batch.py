"""Batch benchmark: ``gradmesh batch`` against a serial loop of ``gradmesh vectorize`` processes.

Usage: python benchmarks/bench_batch.py [--repeat R] [--preset P] [--workers W]

Makes 16 images of 512 x 512 from the bundled samples (each sample upscaled
with INTER_CUBIC, then flipped and rotated into distinct images), and, R times
in alternation so both see the same machine load:

  * serial: one ``gradmesh vectorize IMG -o OUT.json --preset P`` process per
    image, one after the other (numba's default threads: all cores);
  * batch: one ``gradmesh batch DIR -o OUT --preset P --force`` process, its
    own local cluster of W single-threaded workers (start-up included).

Prints the wall time, images per second and CPU seconds per image (all
processes) of each run, the median speed-up with its spread over the repeats
(the machine is shared: the spread is the noise) and the best-of speed-up,
the load average before and after, and checks the batch's meshes are
byte-identical to the serial ones.  Then, in this process, on one local
cluster: its start-up time, and the per-image overhead of the cluster for
these images, ``(wall x W - sum of task seconds) / images``, and for 64
32 x 32 images at cell 16 without simplification (almost no work per image,
so the figure is the scheduling, transfer and writing cost).

Target (issue): batch throughput >= 1.6x the serial loop on 2 cores.
"""

from __future__ import annotations

import argparse
import os
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from gradmesh.io import read_image, write_image  # noqa: E402


def make_images(d: Path, n: int = 16, size: int = 512) -> list[Path]:
    samples = sorted((ROOT / "samples").glob("*.png"))
    paths = []
    for i in range(n):
        px = read_image(samples[i % len(samples)]).pixels
        px = cv2.resize(px, (size, size), interpolation=cv2.INTER_CUBIC)
        px = np.rot90(px[:, ::-1] if (i // len(samples)) % 2 else px, i // len(samples))
        path = d / f"img{i:02d}.png"
        write_image(path, np.clip(px, 0, 1), bits=8)
        paths.append(path)
    return paths


def gradmesh(*args: str) -> None:
    subprocess.run([sys.executable, "-m", "gradmesh.cli.main", *args], cwd=ROOT, check=True,
                   stdout=subprocess.DEVNULL)


def children_cpu() -> float:
    r = resource.getrusage(resource.RUSAGE_CHILDREN)
    return r.ru_utime + r.ru_stime


def timed(run) -> tuple[float, float]:
    """Wall and CPU seconds (all child processes) of ``run()``."""
    c0, t0 = children_cpu(), time.perf_counter()
    run()
    return time.perf_counter() - t0, children_cpu() - c0


def serial(images, out: Path, preset: str) -> tuple[float, float]:
    out.mkdir(exist_ok=True)
    return timed(lambda: [gradmesh("vectorize", str(p), "-o", str(out / (p.stem + ".json")),
                                   "--preset", preset) for p in images])


def batch(src: Path, out: Path, preset: str, workers: int) -> tuple[float, float]:
    return timed(lambda: gradmesh("batch", str(src), "-o", str(out), "--preset", preset,
                                  "--force", "--workers", str(workers)))


def overhead(src: Path, out: Path, options, workers: int, client) -> tuple[float, float]:
    """Wall time of a batch on ``client`` and the per-image overhead in ms."""
    from contextlib import nullcontext

    from gradmesh.batch import plan, run_batch

    jobs = plan([str(src)], str(out))
    t0 = time.perf_counter()
    rows = run_batch(jobs, options, str(out), force=True, connect=lambda: nullcontext(client))
    wall = time.perf_counter() - t0
    assert all(r["status"] == "ok" for r in rows), rows
    busy = sum(float(r["seconds"]) for r in rows)
    return wall, (wall * workers - busy) / len(rows) * 1e3


def main() -> None:
    from gradmesh.batch import available_cores

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=2)
    ap.add_argument("--preset", default="fast")
    ap.add_argument("--workers", type=int, default=available_cores())
    args = ap.parse_args()

    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        src = tmp / "in"
        src.mkdir()
        images = make_images(src)
        print(f"{len(images)} images of 512x512, preset {args.preset}, {available_cores()} cores, "
              f"{args.workers} workers; load average {os.getloadavg()[0]:.2f}")
        gradmesh("vectorize", str(images[0]), "-o", str(tmp / "warm.json"))  # numba cache
        runs = []
        n = len(images)
        for r in range(args.repeat):
            (ts, cs), (tb, cb) = serial(images, tmp / "serial", args.preset), \
                batch(src, tmp / "batch", args.preset, args.workers)
            runs.append((ts, tb))
            print(f"run {r + 1}: serial vectorize loop {ts:7.2f} s {n / ts:5.2f} img/s "
                  f"(CPU {cs / n:.2f} s/img) | batch {tb:7.2f} s {n / tb:5.2f} img/s "
                  f"(CPU {cb / n:.2f} s/img) | speed-up {ts / tb:.2f}x")
        same = all((tmp / "serial" / (p.stem + ".json")).read_bytes() ==
                   (tmp / "batch" / (p.stem + ".json")).read_bytes() for p in images)
        ups = [ts / tb for ts, tb in runs]
        best = min(ts for ts, _ in runs) / min(tb for _, tb in runs)
        print(f"speed-up median {statistics.median(ups):.2f}x, range {min(ups):.2f}-{max(ups):.2f}x "
              f"over {len(ups)} runs, best-of {best:.2f}x; load average now "
              f"{os.getloadavg()[0]:.2f}; meshes byte-identical: {same}")

        from gradmesh.names import PRESETS
        from gradmesh.batch import local_cluster
        from gradmesh.pipeline import VectorizeOptions
        from distributed import Client

        t0 = time.perf_counter()
        with local_cluster(args.workers) as cluster, Client(cluster) as client:
            start = time.perf_counter() - t0
            wall, ms = overhead(src, tmp / "lib", VectorizeOptions(**PRESETS[args.preset]),
                                args.workers, client)
            print(f"local cluster start-up {start:.2f} s; the 16 images on it: {wall:.2f} s "
                  f"({len(images) / wall:.2f} img/s), overhead {ms:.0f} ms per image")
            tiny = tmp / "tiny"
            tiny.mkdir()
            px = read_image(images[0]).pixels[:32, :32]
            for i in range(64):
                write_image(tiny / f"t{i:02d}.png", px, bits=8)
            wall, ms = overhead(tiny, tmp / "tiny_out", VectorizeOptions(16.0, 0.0),
                                args.workers, client)
            print(f"64 images of 32x32, cell 16, no simplification: {wall:.2f} s "
                  f"({64 / wall:.1f} img/s), overhead {ms:.1f} ms per image")


if __name__ == "__main__":
    main()
