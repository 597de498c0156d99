"""Tiled vectorization benchmark: quality against an untiled run, seams, scaling, memory.

Usage: python benchmarks/bench_tiles.py [--size N] [--tile T] [--workers 1,2]
       [--sample chelsea] [--preset balanced] [--no-untiled] [--regular-seams] [--dir DIR]

Makes an N x N RGB 8-bit TIFF under DIR (default /tmp/gradmesh-bench-tiles): a bundled
sample upscaled (bicubic, in bands, so the image is never whole in memory) plus noise
of sigma 0.01 (seeded per band); then

  * untiled (unless --no-untiled; only for images that fit one process):
    ``vectorize_image`` in this process, the float mesh's PSNR, nodes, time;
  * tiled, once per worker count W: ``vectorize_tiled`` on a fresh local cluster of W
    single-threaded workers (start-up included), with a fresh work directory: wall
    time, nodes, PSNR, the largest worker peak resident set, and that the stitched
    .gmz bytes are the same for every W;
  * seams: the stitched mesh rendered in strips; the largest colour difference (8-bit
    units, over channels) between neighbouring pixels across each seam, against the
    distribution of neighbour differences inside the tiles (99th, 99.9th percentile and
    maximum), and the same figures for the untiled mesh's render and the image at the
    seam positions.

Prints the load average before and after.  Targets: PSNR within 0.3 dB of the untiled
run and nodes within 10 % (4096 x 4096); no seam jump above the largest jump inside the
tiles; 2 workers >= 1.6x faster than 1; 16384 x 16384 on 2 workers in <= 15 min with
<= 3 GB per process:

    python benchmarks/bench_tiles.py --size 16384 --tile 2048 --workers 2 --no-untiled
"""

from __future__ import annotations

import argparse
import os
import shutil
import sys
import time
from pathlib import Path

import cv2
import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from gradmesh.io import open_image, read_image, read_region  # noqa: E402

BAND = 512


def make_image(path: Path, size: int, sample: str) -> None:
    """The sample upscaled to size x size, noise added, written band by band (a scanline TIFF)."""
    src = read_image(ROOT / "samples" / f"{sample}.png").pixels
    if src.shape[2] == 1:
        src = np.repeat(src, 3, axis=2)
    h0, w0 = src.shape[:2]
    xs = ((np.arange(size) + 0.5) * w0 / size - 0.5).astype(np.float32)
    with open_image(path, size, size, 3, bits=8) as writer:
        for y in range(0, size, BAND):
            rows = np.arange(y, min(y + BAND, size))
            ys = ((rows + 0.5) * h0 / size - 0.5).astype(np.float32)
            mx, my = np.meshgrid(xs, ys)
            band = cv2.remap(src, mx, my, cv2.INTER_CUBIC, borderMode=cv2.BORDER_REFLECT)
            rng = np.random.default_rng(y)
            writer.write(np.clip(band + rng.normal(0, 0.01, band.shape), 0, 1))


def strips(path: Path, size: int):
    for y in range(0, size, BAND):
        yield y, read_region(str(path), 0, y, size, min(y + BAND, size)).pixels


def render_rows(mesh):
    from gradmesh.raster import render_strips

    h, w, it = render_strips(mesh, 1.0, max_memory=1 << 28)
    for y, s in it:
        yield y, s


def jumps(rows, size: int, tile: int) -> tuple[np.ndarray, np.ndarray]:
    """Neighbour differences (8-bit units, largest channel) across the seams and inside."""
    seam, inside = [], []
    seam_cols = np.arange(tile, size, tile) - 1       # between column c and c + 1
    inner_cols = np.setdiff1d(np.arange(size - 1), seam_cols)
    prev = None
    for y, s in rows:
        s = np.asarray(s, np.float64)
        dx = 255 * np.abs(np.diff(s, axis=1)).max(axis=2)
        seam.append(dx[:, seam_cols].ravel())
        inside.append(dx[:, inner_cols][:, ::7].ravel())   # a sample: the tail is what counts
        inside.append(dx[:, inner_cols].max(axis=1))         # ... with every row's maximum
        block = s if prev is None else np.concatenate([prev[-1:], s])
        dy = 255 * np.abs(np.diff(block, axis=0)).max(axis=2)
        first = y - (0 if prev is None else 1)
        r = np.arange(first, first + len(dy))
        is_seam = (r % tile) == tile - 1
        seam.append(dy[is_seam].ravel())
        inside.append(dy[~is_seam][:, ::7].ravel())
        if (~is_seam).any():
            inside.append(dy[~is_seam].max(axis=1))
        prev = s
    return np.concatenate(seam), np.concatenate(inside)


def describe(name: str, seam: np.ndarray, inside: np.ndarray) -> str:
    q = lambda a, p: float(np.percentile(a, p)) if a.size else float("nan")  # noqa: E731
    return (f"{name:9s} seam: p99 {q(seam, 99):6.2f}  p99.9 {q(seam, 99.9):6.2f}  max "
            f"{seam.max():6.2f} | inside: p99 {q(inside, 99):6.2f}  p99.9 {q(inside, 99.9):6.2f}"
            f"  max {inside.max():6.2f}")


def one_tile(path: Path, plan, options, workers) -> None:
    """Time an inner tile and its four seam fits here, on one thread; extrapolate."""
    import numba

    from gradmesh.pipeline import quadtree_tol
    from gradmesh.tiles import fit_seam, run_tile

    numba.set_num_threads(1)
    tile = plan.tiles()[(plan.rows // 2) * plan.cols + plan.cols // 2]
    split = dict(tol=quadtree_tol(options) / 255.0, finest=options.cell)
    seams, seam_s = {}, []
    for s in sorted(plan.tile_seams(tile), key=lambda s: not s[0]):
        t = time.perf_counter()
        crossing = [v for k, v in seams.items() if k[0]] if not s[0] else []
        seams[s] = fit_seam(str(path), plan, *s, *crossing, **split)
        seam_s.append((s[0], time.perf_counter() - t))
    t = time.perf_counter()
    r = run_tile(str(path), plan, tile, options, 1.0, seams)
    tile_s = time.perf_counter() - t
    v = [x for a, x in seam_s if a]
    h = [x for a, x in seam_s if not a]
    print(f"{tile}: {len(r['positions'])} nodes, {tile_s:.1f} s; seam fits: vertical "
          f"{np.mean(v):.1f} s, horizontal {np.mean(h):.1f} s; process peak RSS "
          f"{int(r['rss']) / 2 ** 30:.2f} GiB")
    n_tiles, n_v, n_h = plan.rows * plan.cols, plan.cols - 1, plan.rows - 1
    for w in workers:
        total = (n_v * np.mean(v) + n_h * np.mean(h) + n_tiles * tile_s) / w
        print(f"extrapolated to {w} single-threaded workers at this machine's speed: "
              f"{total / 60:.1f} min ({n_tiles} tiles, {n_v + n_h} seams, every tile as long as "
              f"this one)")
    print(f"load average after: {os.getloadavg()}")


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--size", type=int, default=4096)
    ap.add_argument("--tile", type=int, default=2048)
    ap.add_argument("--workers", default="1,2")
    ap.add_argument("--sample", default="chelsea")
    ap.add_argument("--preset", default="balanced")
    ap.add_argument("--no-untiled", action="store_true")
    ap.add_argument("--one-tile", action="store_true",
                    help="only time one inner tile and its seam fits in this process (one "
                         "thread) and extrapolate to the whole image on the workers")
    ap.add_argument("--regular-seams", action="store_true",
                    help="seam nodes at the regular spacing only (no split segments)")
    ap.add_argument("--dir", default="/tmp/gradmesh-bench-tiles")
    args = ap.parse_args()

    from gradmesh.batch import connect
    from gradmesh.formats import mesh_bytes
    from gradmesh.names import PRESETS
    from gradmesh.pipeline import VectorizeOptions, vectorize_mesh, value_scale
    from gradmesh.tiles import plan_tiles, vectorize_tiled

    print(f"load average before: {os.getloadavg()}")
    d = Path(args.dir)
    d.mkdir(parents=True, exist_ok=True)
    path = d / f"{args.sample}{args.size}.tif"
    if not path.exists():
        t = time.perf_counter()
        make_image(path, args.size, args.sample)
        print(f"made {path} in {time.perf_counter() - t:.1f} s")
    options = VectorizeOptions(**PRESETS[args.preset])
    plan = plan_tiles(args.size, args.size, args.tile, options)
    print(f"{args.size}x{args.size}, preset {args.preset}, {plan.rows}x{plan.cols} tiles of "
          f"{args.tile}, seam nodes every {plan.step:g} px")

    if args.one_tile:
        return one_tile(path, plan, options, [int(v) for v in args.workers.split(",")])
    untiled = None
    if not args.no_untiled:
        from gradmesh.metrics import psnr
        from gradmesh.raster import render

        t = time.perf_counter()
        image = read_image(path)
        mesh, _ = vectorize_mesh(image, options, value_scale(image), lambda line: None)
        seconds = time.perf_counter() - t
        p = psnr(render(mesh), image.pixels)
        del image
        untiled = mesh
        print(f"untiled : {mesh.n_nodes:7d} nodes  PSNR {p:.3f} dB  {seconds:8.1f} s")

    data, times = {}, {}
    for w in [int(v) for v in args.workers.split(",")]:
        work = d / f"work-{w}"
        shutil.rmtree(work, ignore_errors=True)
        t = time.perf_counter()
        r = vectorize_tiled(str(path), options, args.tile, work_dir=str(work),
                            connect=lambda: connect(None, w), split_seams=not args.regular_seams)
        times[w] = time.perf_counter() - t
        assert not r.failed, r.failed
        data[w] = mesh_bytes(r.mesh, "gmz", exact=True)
        tiled = r.mesh
        shutil.rmtree(work, ignore_errors=True)
        extra = ""
        if untiled is not None:
            extra = (f"  ({100 * (r.nodes / untiled.n_nodes - 1):+.1f} % nodes, "
                     f"{r.psnr - p:+.3f} dB against untiled)")
        print(f"tiled {w}w: {r.nodes:7d} nodes  PSNR {r.psnr:.3f} dB  {times[w]:8.1f} s (tiles "
              f"{r.tile_seconds:.1f} s summed)  worker peak RSS {r.peak_rss / 2 ** 30:.2f} GiB"
              f"{extra}")
    ws = sorted(times)
    if len(ws) > 1:
        print(f"speed-up {ws[-1]} workers over {ws[0]}: {times[ws[0]] / times[ws[-1]]:.2f}x; "
              f"same bytes: {len({bytes(v) for v in data.values()}) == 1}")
    print("neighbour differences, 8-bit units (largest channel):")
    print(describe("tiled", *jumps(render_rows(tiled), args.size, args.tile)))
    if untiled is not None:
        print(describe("untiled", *jumps(render_rows(untiled), args.size, args.tile)))
    print(describe("image", *jumps(strips(path, args.size), args.size, args.tile)))
    import resource

    print(f"this process's peak RSS {resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2 ** 20:.2f}"
          f" GiB; load average after: {os.getloadavg()}")


if __name__ == "__main__":
    main()
