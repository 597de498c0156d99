"""Pipeline benchmark: least-squares fit of regular meshes (time, memory, PSNR).

Usage: python benchmarks/bench_pipeline.py [--repeat R] [--skip-compile] [--skip-large]
       python benchmarks/bench_pipeline.py --cell2 [--compare TREE] [--superlu] [--repeat R]

Prints
  * numba compile time of the fit kernels (cold private cache) and the time
    to load them from the cache, both in fresh processes;
  * fit time at cell 16, after warm-up, best of R, for a 512 x 512 sample-like
    photograph (skimage's astronaut), a 1024 x 1024 (1 MP) and a 2048 x 2048
    synthesized image: the split setup (validation, grid, prior) / assembly /
    factorization + solve, megapixels per second, and the peak resident memory
    above the resident set just before fitting, as a multiple of the float32
    image's size (each size in a fresh process, peak reset via
    /proc/self/clear_refs); the 1 MP image also through the general per-face
    path (``fit_mesh``, as the simplifier's refit uses it);
  * for every image in samples/ at cells 16 and 8: mesh PSNR against the
    same-size raster baseline (INTER_AREA down to at most 3 scalars per node
    and channel, INTER_CUBIC back up), and both SSIMs.

With ``--cell2``, the fit at scale instead: the 1024 x 1024
astronaut of ``bench_simplify.large_image`` at cell 2 (263,169 nodes), split
setup / assembly / solve in wall and CPU seconds with the peak resident set,
and the refit (``fit_mesh``) of the four snapshots of a sweep from cell 8
(thresholds 1, 2, 4, 8, ``refit=False``).  Each measurement runs in a fresh
process; ``--compare TREE`` runs the same children on another checkout of
the package (e.g. ``git archive`` of an older commit) in alternation with
this one, so both see the same machine load, and prints the relative
difference of their cell-2 solutions; ``--superlu`` adds the direct solve
(SuperLU, 1.5 min and 5 GB) as the accuracy reference.

Targets (issue): 1 MP under 2 s on the 2-core machine, memory under 10x the
image, mesh PSNR >= baseline PSNR for every sample.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

COMPILE_PROBE = r"""
import time, numpy as np
t = time.perf_counter()
from gradmesh.fit import fit_mesh, fit_regular
img = np.random.default_rng(0).random((40, 40, 3)).astype(np.float32)
fit_mesh(fit_regular(img, cell=8), img)
print(time.perf_counter() - t)
"""


def synthetic(n: int) -> np.ndarray:
    """A deterministic n x n RGB float32 test image: the smooth sample's ramps,
    a hard-edged disc, a fine stripe pattern and a little noise."""
    v, u = (np.mgrid[0:n, 0:n] + 0.5) / n
    r = 0.15 + 0.7 * np.exp(-((u - 0.3) ** 2 + (v - 0.35) ** 2) / (2 * 0.18 ** 2))
    g = 0.5 + 0.25 * np.sin(2 * np.pi * (u + 0.5 * v)) + 0.15 * np.cos(3 * np.pi * v)
    b = 0.2 + 0.6 * u * v + 0.15 * np.sin(3 * np.pi * u)
    img = np.stack([r, g, b], axis=-1)
    disc = (u - 0.65) ** 2 + (v - 0.6) ** 2 < 0.2 ** 2
    img[disc] = 0.8 * img[disc] + 0.2 * np.array([0.9, 0.2, 0.1])
    stripes = (u > 0.1) & (u < 0.4) & (v > 0.7) & (v < 0.9)
    img[stripes] += 0.1 * np.sin(2 * np.pi * 40 * u[stripes])[:, None]
    img += np.random.default_rng(n).normal(scale=0.01, size=img.shape)
    return np.clip(img, 0.0, 1.0).astype(np.float32)


def make_image(kind: str) -> np.ndarray:
    if kind == "astronaut":
        from skimage import data
        return (data.astronaut() / 255.0).astype(np.float32)
    return synthetic(int(kind))


def _status_kb(key: str) -> int:
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith(key + ":"):
                return int(line.split()[1])
    raise KeyError(key)


def child(kind: str, path: str, repeat: int) -> dict:
    """Time one fit in this (fresh) process; return the figures as a dict."""
    from gradmesh.fit import fit_mesh, fit_regular
    from gradmesh.metrics import psnr
    from gradmesh.raster import render

    img = make_image(kind)
    warm = img[:64, :64]
    fit_mesh(fit_regular(warm), warm)    # load the compiled kernels, float32 flavour
    mesh = fit_regular(img) if path == "general" else None
    rss0 = _status_kb("VmRSS")
    with open("/proc/self/clear_refs", "w") as f:
        f.write("5")                      # reset the peak resident set (VmHWM) to now
    runs = []
    for _ in range(repeat):
        marks = {}
        t0 = time.perf_counter()
        record = lambda stage, fraction: marks.setdefault((stage, fraction),  # noqa: E731
                                                          time.perf_counter())
        result = (fit_regular(img, progress=record) if path == "cached"
                  else fit_mesh(mesh, img, progress=record))
        t1 = time.perf_counter()
        runs.append({"total": t1 - t0,
                     "setup": marks[("assemble", 0.0)] - t0,
                     "assemble": marks[("assemble", 1.0)] - marks[("assemble", 0.0)],
                     "solve": marks[("solve", 1.0)] - marks[("solve", 0.0)]})
    peak = _status_kb("VmHWM")
    best = min(runs, key=lambda r: r["total"])
    best.update(kind=kind, path=path, shape=img.shape, nodes=result.n_nodes,
                extra_mem=(peak - rss0) * 1024 / img.nbytes,
                psnr=psnr(render(result), img))
    return best


def run_child(kind: str, path: str, repeat: int) -> dict:
    out = subprocess.run([sys.executable, __file__, "--child", kind, path, str(repeat)],
                         check=True, capture_output=True, text=True, cwd=ROOT)
    return json.loads(out.stdout.splitlines()[-1])


def compile_times() -> tuple[float, float]:
    """(cold compile, load from cache) seconds in fresh processes with a private cache."""
    with tempfile.TemporaryDirectory() as cache:
        env = dict(os.environ, NUMBA_CACHE_DIR=cache)

        def run():
            return float(subprocess.run([sys.executable, "-c", COMPILE_PROBE], env=env,
                                        check=True, capture_output=True, text=True,
                                        cwd=ROOT).stdout)
        return run(), run()


def timing_table(repeat: int, skip_large: bool) -> None:
    jobs = [("astronaut", "cached"), ("1024", "cached"), ("1024", "general")]
    if not skip_large:
        jobs.append(("2048", "cached"))
    print(f"fit at cell 16, float32 RGB, best of {repeat} (setup = validation, grid, prior)")
    print(f"{'image':>16s} {'path':>8s} {'nodes':>6s} {'total s':>8s} {'setup':>6s} "
          f"{'assem':>6s} {'solve':>6s} {'MP/s':>6s} {'peak mem':>9s} {'PSNR dB':>8s}")
    for kind, path in jobs:
        r = run_child(kind, path, repeat)
        h, w, _ = r["shape"]
        name = f"{kind} {w}x{h}" if kind == "astronaut" else f"synthetic {w}x{h}"
        print(f"{name:>16s} {path:>8s} {r['nodes']:6d} {r['total']:8.3f} {r['setup']:6.3f} "
              f"{r['assemble']:6.3f} {r['solve']:6.3f} {h * w / 1e6 / r['total']:6.2f} "
              f"{r['extra_mem']:8.2f}x {r['psnr']:8.2f}")


def render_table(repeat: int, skip_large: bool) -> None:
    """Render time of regular and adaptive meshes, 1 thread and all threads."""
    import numba

    from gradmesh.fit import fit_regular
    from gradmesh.raster import render
    from gradmesh.simplify import simplify

    sizes = ["astronaut", "1024"] + ([] if skip_large else ["2048"])
    meshes = []
    for kind in sizes:
        img = make_image(kind)
        mesh = fit_regular(img)
        meshes.append((f"{kind} regular", mesh))
        if kind == "astronaut":
            meshes.append(("astronaut adaptive t=8", simplify(mesh, img, 8.0)[0].mesh))
    render(meshes[0][1], scale=0.1)  # load the compiled kernels
    threads = numba.config.NUMBA_NUM_THREADS
    print(f"render (CMV), best of {repeat}; MP/s = output megapixels per second")
    print(f"{'mesh':>24s} {'nodes':>6s} {'faces':>6s} {'corners':>7s} {'scale':>5s} {'output':>10s} "
          f"{'1 thread s':>10s} {f'{threads} threads s':>11s} {'MP/s':>6s}")
    for name, mesh in meshes:
        corners = max(len(f) for f in mesh.faces)
        for scale in (1.0, 2.0):
            row = []
            for th in (1, threads):
                numba.set_num_threads(th)
                best = float("inf")
                for _ in range(repeat):
                    t = time.perf_counter()
                    out = render(mesh, scale=scale)
                    best = min(best, time.perf_counter() - t)
                row.append(best)
            numba.set_num_threads(threads)
            h, w = out.shape[:2]
            print(f"{name:>24s} {mesh.n_nodes:6d} {mesh.n_faces:6d} {corners:7d} {scale:5g} "
                  f"{f'{w}x{h}':>10s} {row[0]:10.3f} {row[1]:11.3f} {h * w / 1e6 / row[1]:6.2f}")


def psnr_table() -> None:
    from gradmesh.fit import fit_regular
    from gradmesh.io import read_image
    from gradmesh.metrics import baseline_raster, baseline_size, psnr, ssim
    from gradmesh.raster import render

    print("PSNR / SSIM on samples/: regular mesh vs same-size raster (3 scalars per node "
          "and channel)")
    print(f"{'sample':>14s} {'cell':>4s} {'nodes':>5s} {'scalars':>7s} {'raster':>7s} "
          f"{'mesh dB':>8s} {'raster dB':>9s} {'gain':>6s} {'mesh SSIM':>9s} {'raster SSIM':>11s}")
    for path in sorted((ROOT / "samples").glob("*.png")):
        img = read_image(path).pixels
        for cell in (16, 8):
            mesh = fit_regular(img, cell=cell)
            scalars = 3 * mesh.n_nodes
            rendered, base = render(mesh), baseline_raster(img, scalars)
            bh, bw = baseline_size(img.shape[0], img.shape[1], scalars)
            pm, pb = psnr(rendered, img), psnr(base, img)
            print(f"{path.name:>14s} {cell:4d} {mesh.n_nodes:5d} {scalars:7d} "
                  f"{f'{bw}x{bh}':>7s} {pm:8.2f} {pb:9.2f} {pm - pb:+6.2f} "
                  f"{ssim(rendered, img):9.4f} {ssim(base, img):11.4f}")


SCALE_CELL = 2
SWEEP = (1.0, 2.0, 4.0, 8.0)


def scale_child(tree: str, work: str, label: str, superlu: bool) -> dict:
    """The cell-2 fit and the refits with the package at ``tree``, in this process."""
    sys.path.insert(0, tree)
    sys.path.insert(1, str(ROOT / "benchmarks"))
    import pickle

    import gradmesh.fit as F
    from bench_simplify import large_image

    assert Path(F.__file__).resolve().is_relative_to(Path(tree).resolve()), F.__file__
    img = large_image()
    with open(Path(work) / "snapshots.pkl", "rb") as f:
        snapshots = pickle.load(f)
    warm = img[:64, :64]
    F.fit_mesh(F.fit_regular(warm, cell=4), warm)
    if superlu:
        F._CG_MIN_NODES = 1 << 62
    rss0 = _status_kb("VmRSS")
    with open("/proc/self/clear_refs", "w") as f:
        f.write("5")
    marks = {}

    def record(stage, fraction):
        marks.setdefault((stage, fraction), (time.perf_counter(), time.process_time()))
    t0 = (time.perf_counter(), time.process_time())
    mesh = F.fit_regular(img, cell=SCALE_CELL, progress=record)
    t1 = (time.perf_counter(), time.process_time())
    peak = _status_kb("VmHWM")
    np.save(Path(work) / f"{label}.npy",
            np.concatenate([mesh.colors.ravel(), mesh.gradients.ravel()]))
    a0, a1 = marks[("assemble", 0.0)], marks[("assemble", 1.0)]
    s0, s1 = marks[("solve", 0.0)], marks[("solve", 1.0)]
    out = {"nodes": mesh.n_nodes, "rss0": rss0, "peak": peak,
           "split": [[b[0] - a[0], b[1] - a[1]] for a, b in
                     ((t0, a0), (a0, a1), (s0, s1), (t0, t1))]}
    refits = []
    for snap in ([] if superlu else snapshots):
        t = (time.perf_counter(), time.process_time())
        F.fit_mesh(snap, img)
        refits.append([snap.n_nodes, time.perf_counter() - t[0], time.process_time() - t[1]])
    out["refits"] = refits
    return out


def make_snapshots(work: str) -> None:
    """Pickle the meshes of a sweep from cell 8 of the 1024 x 1024 image (no refit)."""
    out = str(Path(work) / "snapshots.pkl")
    code = (f"import pickle, sys; sys.path[:0] = [{str(ROOT)!r}, {str(ROOT / 'benchmarks')!r}]\n"
            "from bench_simplify import large_image\n"
            "from gradmesh.fit import fit_regular\n"
            "from gradmesh.simplify import simplify\n"
            "img = large_image()\n"
            f"snaps = simplify(fit_regular(img, cell=8), img, {list(SWEEP)!r}, refit=False)\n"
            f"pickle.dump([s.mesh for s in snaps], open({out!r}, 'wb'))\n")
    subprocess.run([sys.executable, "-c", code], check=True, cwd=ROOT)


def scale_table(repeat: int, compare: str | None, superlu: bool) -> None:
    trees = [("this", str(ROOT))] + ([("compare", str(Path(compare).resolve()))] if compare else [])
    with tempfile.TemporaryDirectory() as work:
        make_snapshots(work)
        runs = [(name, tree, f"{name}{i}", False) for i in range(repeat) for name, tree in trees]
        if superlu:
            runs.append(("superlu", str(ROOT), "superlu", True))
        print(f"1024x1024 astronaut, fit at cell {SCALE_CELL}, then fit_mesh of the sweep "
              f"{','.join(f'{t:g}' for t in SWEEP)} from cell 8 (fresh process each; "
              "wall s / CPU s)")
        for name, tree, label, direct in runs:
            out = subprocess.run([sys.executable, __file__, "--scale-child", tree, work, label,
                                  str(int(direct))], check=True, capture_output=True, text=True,
                                 cwd=ROOT)
            r = json.loads(out.stdout.splitlines()[-1])
            split = "  ".join(f"{stage} {w:6.2f} / {c:6.2f}" for stage, (w, c) in
                              zip(("setup", "assembly", "solve", "total"), r["split"]))
            print(f"{name:>8s} cell {SCALE_CELL}: {r['nodes']} nodes  {split};  peak RSS "
                  f"{r['peak'] / 1024:.0f} MB ({r['rss0'] / 1024:.0f} MB before)")
            if r["refits"]:
                each = ", ".join(f"{n} nodes {w:.2f}/{c:.2f}" for n, w, c in r["refits"])
                tw = sum(x[1] for x in r["refits"])
                tc = sum(x[2] for x in r["refits"])
                print(f"{name:>8s} refits: {each}; total {tw:.2f} / {tc:.2f}")
        solutions = {label: np.load(Path(work) / f"{label}.npy") for _, _, label, _ in runs}
        ref_label = "superlu" if superlu else "this0"
        ref = solutions[ref_label]
        for label, u in solutions.items():
            if label != ref_label:
                print(f"{label} vs {ref_label}: relative difference "
                      f"{np.linalg.norm(u - ref) / np.linalg.norm(ref):.2e}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--skip-compile", action="store_true", help="skip the cold-compile timing")
    ap.add_argument("--skip-large", action="store_true", help="skip the 2048 x 2048 image")
    ap.add_argument("--cell2", action="store_true",
                    help="the 1024x1024 fit at cell 2 and the refits of a sweep instead")
    ap.add_argument("--compare", metavar="TREE", help="with --cell2: also run this checkout")
    ap.add_argument("--superlu", action="store_true", help="with --cell2: add the direct solve")
    ap.add_argument("--child", nargs=3, help=argparse.SUPPRESS)
    ap.add_argument("--scale-child", nargs=4, help=argparse.SUPPRESS)
    a = ap.parse_args()
    if a.scale_child:
        tree, work, label, direct = a.scale_child
        print(json.dumps(scale_child(tree, work, label, direct == "1")))
        return
    if a.cell2:
        scale_table(a.repeat, a.compare, a.superlu)
        return
    if a.child:
        kind, path, repeat = a.child
        print(json.dumps(child(kind, path, int(repeat))))
        return

    import numba
    print(f"{os.cpu_count()} CPUs, numba threads {numba.config.NUMBA_NUM_THREADS}")
    if not a.skip_compile:
        cold, cached = compile_times()
        print(f"numba compile of the fit kernels (cold cache): {cold:.1f} s; "
              f"load from cache: {cached:.2f} s")
    timing_table(a.repeat, a.skip_large)
    render_table(a.repeat, a.skip_large)
    psnr_table()


if __name__ == "__main__":
    main()
