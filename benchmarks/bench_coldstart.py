"""Cold start benchmark: the first ``gradmesh vectorize`` with an empty numba cache.

Usage: python benchmarks/bench_coldstart.py [--image PNG] [--repeat R] [--compare TREE]
                                            [--table-only] [--keep DIR]
       python benchmarks/bench_coldstart.py --runtime --keep DIR [--compare TREE] [--repeat R]

Each run is a fresh process with an empty ``NUMBA_CACHE_DIR`` running
``gradmesh vectorize IMAGE -o out.json`` (cold; default image
samples/chelsea.png), then the same command again on the now filled cache
(warm).  ``--compare TREE`` runs another checkout of the package (e.g. ``git
archive`` of an older commit into a directory) in alternation with this one,
so both see the same machine load; ``--keep DIR`` keeps the runs' caches,
compile logs and outputs there.

Prints
  * cold and warm wall time of every run and the CPU time of its processes,
    with the load average at its start, the best of each, and (with
    ``--compare``) whether every run wrote the same mesh bytes;
  * how many kernels the warm run compiled (0: the cold run cached all);
  * the per-kernel compile table of the best cold run of each tree: every
    compiled specialisation's compile time, exclusive of the kernels
    compiled inside its own typing (numba's ``numba:compile`` events, from
    every process of the run, warm-up workers included), summed per kernel,
    with the number of specialisations, and what the command compiled itself
    after a warm-up.

``--runtime`` instead times warm ``vectorize`` runs of every sample in both
trees, alternating (the command's own ``time`` line, best of R), on the caches
an earlier run with the same ``--keep`` left, and compares the output bytes.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import resource
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
DEFAULT_IMAGE = ROOT / "samples" / "chelsea.png"

# Installed in every Python process of a run (the command and any process it
# starts) as ``sitecustomize`` on PYTHONPATH: a listener on numba's compile
# events appending one JSON line per compiled specialisation to
# GRADMESH_COMPILE_LOG.
SITECUSTOMIZE = r"""
import json, os, sys, threading, time

log = os.environ.get("GRADMESH_COMPILE_LOG")
if log:
    import numba.core.event as ev

    class _Exclusive(ev.Listener):
        def __init__(self):
            self.local = threading.local()

        def _stack(self):
            if not hasattr(self.local, "s"):
                self.local.s = []
            return self.local.s

        def on_start(self, event):
            self._stack().append([time.perf_counter(), 0.0, time.thread_time(), 0.0])

        def on_end(self, event):
            s = self._stack()
            t0, inner, c0, cinner = s.pop()
            total = time.perf_counter() - t0
            cpu = time.thread_time() - c0
            if s:
                s[-1][1] += total
                s[-1][3] += cpu
            f = event.data["dispatcher"].py_func
            rec = dict(kernel=f"{f.__module__}.{f.__qualname__}", args=str(event.data["args"]),
                       warmup="_warmup" in sys.argv[0],
                       exclusive=total - inner, inclusive=total, cpu=cpu - cinner, top=not s,
                       pid=os.getpid())
            with open(log, "a") as fh:
                fh.write(json.dumps(rec) + "\n")

    ev.register("numba:compile", _Exclusive())
"""


def _load() -> str:
    try:
        return f"{os.getloadavg()[0]:.1f}"
    except OSError:
        return "?"


def _run(tree: Path, command: list, cache: str, log: str, out_dir: str,
         site: str) -> tuple[float, float, str]:
    env = dict(os.environ, NUMBA_CACHE_DIR=cache, GRADMESH_COMPILE_LOG=log,
               PYTHONPATH=os.pathsep.join([str(tree), site]))
    load = _load()
    t = time.perf_counter()
    cpu = _children_cpu()
    p = subprocess.run([sys.executable, "-m", "gradmesh.cli.main", *command], env=env,
                       capture_output=True, text=True, cwd=out_dir)
    wall = time.perf_counter() - t
    if p.returncode:
        sys.exit(f"{tree}: {' '.join(command)} failed:\n{p.stdout}\n{p.stderr}")
    with open(os.path.join(out_dir, "stderr.txt"), "a") as f:
        f.write(p.stderr)
    return wall, _children_cpu() - cpu, load


def _children_cpu() -> float:
    """CPU seconds of the waited-for child processes (and theirs) so far."""
    r = resource.getrusage(resource.RUSAGE_CHILDREN)
    return r.ru_utime + r.ru_stime


def _table(log: str) -> list[tuple[str, float, int, float]]:
    """``(kernel, exclusive CPU s, specialisations, top-level s)`` from a compile log, largest
    first (CPU: the compiling thread's, robust to the machine's load)."""
    per = {}
    try:
        lines = open(log).read().splitlines()
    except OSError:
        return []
    for line in lines:
        r = json.loads(line)
        k = per.setdefault(r["kernel"], [0.0, 0, 0.0])
        k[0] += r.get("cpu", r["exclusive"])
        k[1] += 1
        k[2] += r["inclusive"] if r["top"] else 0.0
    return sorted(((k, *v) for k, v in per.items()), key=lambda x: -x[1])


def _print_table(name: str, log: str) -> None:
    rows = _table(log)
    total = sum(r[1] for r in rows)
    pids = set()
    with contextlib.suppress(OSError):
        pids = {json.loads(line)["pid"] for line in open(log)}
    print(f"\n{name}: compile CPU time per kernel (the compiling thread's, exclusive of the "
          f"kernels compiled inside it, summed over its specialisations; "
          f"{len(pids)} process{'es' * (len(pids) != 1)}), total {total:.1f} s")
    for kernel, excl, n, _top in rows:
        if excl >= 0.2:
            print(f"  {excl:7.2f} s  {n:3d}  {kernel}")
    with contextlib.suppress(OSError):
        recs = [json.loads(line) for line in open(log)]
        if any(r.get("warmup") for r in recs):
            late = sorted({r["kernel"] for r in recs if not r.get("warmup")})
            print(f"  compiled ahead in the warm-up processes: "
                  f"{sum(r.get('cpu', r['exclusive']) for r in recs if r.get('warmup')):.1f} s; "
                  "then by the "
                  f"command itself: {len(late)} kernels {', '.join(late)}")
    small = [r for r in rows if r[1] < 0.2]
    if small:
        print(f"  {sum(r[1] for r in small):7.2f} s  {sum(r[2] for r in small):3d}  "
              f"({len(small)} kernels under 0.2 s each)")


def _runtime(trees, keep: Path, repeat: int, site: str) -> None:
    """Warm ``vectorize`` of every sample in every tree, alternating, with the
    caches of the cold runs under ``keep``: best ``time`` line of each, and
    whether the trees wrote the same bytes."""
    samples = sorted((ROOT / "samples").glob("*.png"))
    print(f"warm vectorize time (the command's own 'time' line, best of {repeat}; "
          "load beside each pair)")
    ratios = []
    for sample in samples:
        best, data = {}, {}
        loads = []
        for i in range(repeat):
            loads.append(_load())
            for name, tree in (trees if i % 2 == 0 else trees[::-1]):
                run = keep / f"{name}-0"
                out = run / f"{sample.stem}.json"
                env = dict(os.environ, NUMBA_CACHE_DIR=str(run / "cache"),
                           PYTHONPATH=os.pathsep.join([str(tree), site]))
                # cwd: ``python -m`` looks there first, before PYTHONPATH.
                p = subprocess.run([sys.executable, "-m", "gradmesh.cli.main", "vectorize",
                                    str(sample), "-o", str(out)], env=env, capture_output=True,
                                   text=True, check=True, cwd=run)
                t = float(p.stdout.rsplit("time ", 1)[1].split()[0])
                best[name] = min(best.get(name, t), t)
                data[name] = out.read_bytes()
        line = f"  {sample.name:14s} " + ", ".join(f"{n} {best[n]:6.2f} s" for n, _ in trees)
        if len(trees) == 2:
            ratios.append(best["this"] / best["compare"])
            line += (f"  this/compare {ratios[-1]:.3f}, bytes "
                     f"{'identical' if data['this'] == data['compare'] else 'DIFFER'}")
        print(line + f" (load {', '.join(loads)})", flush=True)
    if ratios:
        print(f"  geometric mean this/compare: {np.prod(ratios) ** (1 / len(ratios)):.3f}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--image", type=Path, default=DEFAULT_IMAGE)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--compare", type=Path, help="another checkout of the package (its root)")
    ap.add_argument("--table-only", action="store_true", help="one cold run of this tree, "
                    "then its per-kernel table")
    ap.add_argument("--keep", type=Path, help="keep the runs' caches, logs and outputs here")
    ap.add_argument("--runtime", action="store_true", help="instead: warm vectorize times of "
                    "the samples, with the caches a run with the same --keep left")
    args = ap.parse_args()
    if args.runtime:
        if not args.keep:
            ap.error("--runtime needs --keep DIR of an earlier run")
        trees = [("this", ROOT)] + ([("compare", args.compare.resolve())] if args.compare else [])
        _runtime(trees, args.keep.resolve(), args.repeat, str(args.keep.resolve() / "site"))
        return
    trees = [("this", ROOT)] + ([("compare", args.compare.resolve())] if args.compare else [])
    repeat = 1 if args.table_only else args.repeat
    results = {name: [] for name, _ in trees}
    best_log = {}
    command = ["vectorize", str(args.image.resolve()), "-o", "out.json"]
    with tempfile.TemporaryDirectory(prefix="gradmesh-coldstart-") as tmp:
        top = str(args.keep.resolve()) if args.keep else tmp
        site = os.path.join(top, "site")
        os.makedirs(site, exist_ok=True)
        with open(os.path.join(site, "sitecustomize.py"), "w") as f:
            f.write(SITECUSTOMIZE)
        outputs = {}
        for i in range(repeat):
            order = trees if i % 2 == 0 else trees[::-1]
            for name, tree in order:
                run = os.path.join(top, f"{name}-{i}")
                shutil.rmtree(run, ignore_errors=True)
                os.makedirs(run)
                cache, log = os.path.join(run, "cache"), os.path.join(run, "compile.jsonl")
                cold, cpu_c, load_c = _run(tree, command, cache, log, run, site)
                with open(os.path.join(run, "out.json"), "rb") as f:
                    outputs.setdefault(name, set()).add(f.read())
                warm = load_w = None
                left = 0
                if not args.table_only:
                    wlog = os.path.join(run, "warm.jsonl")
                    warm, cpu_w, load_w = _run(tree, command, cache, wlog, run, site)
                    left = len(_table(wlog))
                results[name].append((cold, cpu_c, warm, load_w))
                if min(r[0] for r in results[name]) == cold:
                    best_log[name] = log
                print(f"{name:8s} run {i + 1}: cold {cold:6.1f} s wall, {cpu_c:6.1f} s CPU "
                      f"(load {load_c})" + (f"; warm {warm:5.1f} s wall, {cpu_w:5.1f} s CPU "
                                            f"(load {load_w}; {left} kernels compiled)"
                                            if warm is not None else ""), flush=True)
        print()
        for name, tree in trees:
            rs = results[name]
            line = (f"{name:8s} {tree}: best cold {min(r[0] for r in rs):.1f} s wall, "
                    f"least CPU {min(r[1] for r in rs):.1f} s")
            if rs[0][2] is not None:
                line += f", best warm {min(r[2] for r in rs):.1f} s"
            print(line)
        if args.compare:
            ratio = min(r[0] for r in results["this"]) / min(r[0] for r in results["compare"])
            cpu = min(r[1] for r in results["this"]) / min(r[1] for r in results["compare"])
            print(f"cold start this/compare: {ratio:.2f}x wall, {cpu:.2f}x CPU (best of {repeat} "
                  "each)")
            same = len(outputs["this"] | outputs["compare"]) == 1
            print(f"mesh files of all runs byte-identical: {'yes' if same else 'NO'}")
        for name, _ in trees:
            _print_table(name, best_log[name])


if __name__ == "__main__":
    main()
