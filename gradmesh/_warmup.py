"""Compile the kernels ahead, in two processes at once (``gradmesh warmup``, a first ``vectorize``).

numba compiles a kernel on its first call, one at a time within a process
(a global lock), and a first ``gradmesh vectorize`` spends minutes that way
on one core.  Compilation in separate processes runs in parallel, and every
kernel lands in numba's on-disk cache, from which the real run then loads
it.  So the kernels are compiled in *steps*, each calling library code on a
tiny synthetic input with the argument types of the real pipeline (so the
same specialisations are compiled and cached), scheduled over two worker
processes in the order of :data:`STEPS`, a step starting once the steps it
depends on are done (``cmv`` is everyone's callee: compiling it twice would
cost two processes the same minute).

The workers are ``python -m gradmesh._warmup``: they read step names on
stdin and answer ``ok NAME SECONDS`` or ``error NAME MESSAGE`` on stdout.
"""

from __future__ import annotations

import contextlib
import os
import subprocess
import sys
import threading
import time
from collections.abc import Callable

# (name, what it compiles, steps it waits for).  The order is the
# schedule's priority: a free worker takes the first step whose
# dependencies are done.  The worker done with ``cmv`` takes the fit, the
# longest part, and the one done with the engine the short interpolation,
# then the scoring: measured idle, cmv 13 s and the engine 14 s, then the
# fit 24 s then the optimiser 13 s on one worker, the interpolation 3 s then
# the scoring 29 s on the other.  With the interpolation first, the
# optimiser waited for the fit with the other worker idle.
STEPS = (
    ("cmv", "CMV coordinates", ()),
    ("engine", "simplifier engine", ()),
    ("quadtree", "quadtree start and fit", ("cmv",)),
    ("values", "face interpolation", ("cmv",)),
    ("simplify", "face scoring", ("engine", "values")),
    ("optimize", "node optimiser", ("values", "quadtree")),
    ("grid", "regular-grid fit", ("quadtree",)),
    ("render", "renderer", ("values",)),
    ("cg", "conjugate-gradient solver", ("grid",)),
)
NAMES = tuple(name for name, _, _ in STEPS)

# numba's optimisation level (``NUMBA_OPT``) in the compiling workers.
OPT_LEVEL = "1"

# The cold compile's wall time, for the first-run message: 48-57 s measured
# idle (a whole first vectorize), 132-161 s at load 4-8.  See
# docs/performance.md.
ESTIMATE = "about 50 s on an idle 2-core machine, 2-3 min on a busy one"


def vectorize_steps(quadtree: bool, simplify: bool, optimize: bool, render: bool) -> tuple:
    """The steps a vectorization with these stages compiles (the conjugate
    gradients only run above 2000 nodes: not on a small image)."""
    wanted = ["quadtree" if quadtree else "grid"]
    wanted += ["simplify"] * simplify + ["optimize"] * optimize + ["render"] * render
    return tuple(wanted)


def _compile(kernel, *args) -> None:
    """Compile (into the cache) ``kernel`` for the types of ``args``, without running it."""
    import numba

    kernel.compile(tuple(numba.typeof(a) for a in args))


def _image(h=24, w=24, k=3):
    import numpy as np

    rng = np.random.default_rng(0)
    y, x = np.mgrid[0:h, 0:w] / max(h, w)
    base = np.stack([np.sin(3 * x + c) * np.cos(2 * y - c) for c in range(k)], axis=-1)
    return (0.5 + 0.4 * base + 0.02 * rng.standard_normal((h, w, k))).astype(np.float32)


def _mesh(img, cell=6):
    """A regular mesh over ``img`` with smooth node data, without fitting."""
    import numpy as np

    from .mesh import GradientMesh

    h, w, k = img.shape
    mesh = GradientMesh.regular(w, h, h // cell, w // cell, channels=("R", "G", "B")[:k])
    x, y = mesh.positions.T / max(h, w)
    mesh.colors = np.stack([0.5 + 0.3 * np.sin(3 * x + c) for c in range(k)], axis=1)
    mesh.gradients = np.zeros((mesh.n_nodes, k, 2))
    mesh.gradients[:, :, 0] = 0.9 * np.cos(3 * x)[:, None] / max(h, w)
    return mesh


def _step_cmv():
    import numpy as np

    from .coords._cmv_kernels import cmv_node_weights_block, edge_frames

    poly = np.array([[0.0, 0.0], [4.0, 0.0], [4.0, 3.0], [0.0, 3.0]])
    tau, nrm, elen = edge_frames(poly)
    xs = np.linspace(0.5, 3.5, 40)
    ys = np.linspace(0.5, 2.5, 40)
    cmv_node_weights_block(poly, tau, nrm, elen, xs, ys, np.empty((40, 4, 3)))


def _step_engine():
    """The simplifier's topology operations and cost cache, without face scoring."""
    import numpy as np

    from . import _simplify_kernels as K
    from ._sort import sort_ints
    from ._threads import deal
    from .simplify import Simplifier

    # The scorers' split of faces between threads and the shared sort:
    # compiled first, so the fit and the scoring (on the two workers)
    # both find them cached.
    _compile(deal, np.ones(4), np.int64(2))
    _compile(sort_ints, np.ones(4, np.int64))
    img = _image()
    s = Simplifier(_mesh(img), img)
    st = s._initial_state()
    meta = st.topo[6]
    buf = np.empty(8 * s._const[4], np.int64)
    _compile(K.apply_op, st.topo, st.heap, s._const, s._scr, np.int64(0), np.int64(0), buf)
    _compile(K.cache_slot, s._cache, meta, buf, np.int64(0))
    _compile(K.cache_clear, s._cache, meta)
    _compile(K.heap_set, st.heap, meta, np.int64(0), 0.0, True)


def _step_values():
    """Interpolation of a face's points, as the scorers and the renderer call it."""
    import numpy as np

    from . import _raster_kernels as R
    from .coords._cmv_kernels import edge_frames

    poly = np.array([[0.0, 0.0], [4.0, 0.0], [4.0, 3.0], [0.0, 3.0]])
    tau, nrm, elen = edge_frames(poly)
    k = 3
    face = R.Face(poly, tau, nrm, elen, elen, np.arange(4))
    _compile(R.face_values, np.int64(0), face, np.zeros((4, k)), np.zeros((4, k, 2)),
             np.zeros(8), np.zeros(8), R.make_scratch(4), np.zeros((8, 4, 3)), np.zeros((8, k)))


def _step_quadtree():
    from .fit import fit_quadtree

    fit_quadtree(_image(32, 32), cell=4, tol=0.5)


def _step_grid():
    from .fit import fit_regular

    fit_regular(_image(), cell=6)


def _step_simplify():
    from .simplify import simplify

    img = _image()
    simplify(_mesh(img), img, [1.0, 4.0], refit=False, metric="area")


def _step_optimize():
    from .optimize import optimize_positions

    img = _image()
    optimize_positions(_mesh(img), img, rounds=1, budget=float("inf"))


def _step_render():
    from .raster import render

    render(_mesh(_image()))


def _step_cg():
    from .fit import fit_regular

    fit_regular(_image(96, 96), cell=2)


_FUNCTIONS: dict[str, Callable[[], None]] = {name: globals()[f"_step_{name}"] for name in NAMES}


_TAG = "gradmesh-warmup"


def _worker() -> None:
    """Run the steps named on stdin, one per line, answering on stdout."""
    for line in sys.stdin:
        name = line.strip()
        t = time.perf_counter()
        try:
            _FUNCTIONS[name]()
        except Exception as exc:  # noqa: BLE001 -- reported to the scheduler, which raises it
            from ._text import one_line

            print(f"{_TAG} error {name} {type(exc).__name__}: {one_line(exc)}", flush=True)
        else:
            print(f"{_TAG} ok {name} {time.perf_counter() - t:.1f}", flush=True)


def compile_steps(steps=NAMES, workers: int = 2, report: Callable[[str], None] | None = None,
                  heartbeat: float = 15.0) -> dict[str, float]:
    """Compile the kernels of ``steps`` (names of :data:`STEPS`) in ``workers`` processes.

    The steps they wait for run too.  ``report`` gets a line of text when a
    step ends, and every ``heartbeat`` seconds naming what is compiling.
    Returns ``{step: seconds}`` of the steps run.

    Raises
    ------
    ValueError
        For an unknown step name.
    RuntimeError
        If a step failed (with its message) or a worker died.
    """
    deps = {name: d for name, _, d in STEPS}
    what = {name: w for name, w, _ in STEPS}
    unknown = [s for s in steps if s not in deps]
    if unknown:
        raise ValueError(f"unknown warm-up step {unknown[0]!r}; steps: {', '.join(NAMES)}")
    todo, stack = set(), list(steps)
    while stack:
        s = stack.pop()
        if s not in todo:
            todo.add(s)
            stack.extend(deps[s])
    pending = [s for s in NAMES if s in todo]
    report = report or (lambda line: None)
    events: list[tuple[int, str]] = []
    cond = threading.Condition()

    def listen(i, stream):
        for line in stream:
            if line.startswith(_TAG + " "):
                with cond:
                    events.append((i, line[len(_TAG) + 1:].strip()))
                    cond.notify()
        with cond:
            events.append((i, "exit"))
            cond.notify()

    # Each worker in a scheduling group of its own (setsid): Linux's
    # scheduler shares the CPU between such groups (autogroups), so on a
    # busy machine workers in the caller's group would split its one share
    # and compile no sooner than one process; and Ctrl-C reaches only the
    # caller, which stops them.
    #
    # LLVM's -O1 unless the caller chose a level: it compiles in 0.87x the CPU
    # time of numba's default -O3 (same run), and the kernels run as fast and
    # give the same bits (no fastmath anywhere; see docs/performance.md).
    env = dict(os.environ, NUMBA_OPT=os.environ.get("NUMBA_OPT", OPT_LEVEL))
    procs = [subprocess.Popen([sys.executable, "-m", "gradmesh._warmup"], stdin=subprocess.PIPE,
                              stdout=subprocess.PIPE, text=True, bufsize=1,
                              start_new_session=True, env=env)
             for _ in range(max(1, min(workers, len(pending))))]
    for i, p in enumerate(procs):
        threading.Thread(target=listen, args=(i, p.stdout), daemon=True).start()
    done: dict[str, float] = {}
    busy: dict[int, str] = {}
    t0 = time.perf_counter()

    def status() -> str:
        return f"{len(done)} of {len(todo)} parts, {time.perf_counter() - t0:.0f} s"

    try:
        while pending or busy:
            for i in range(len(procs)):
                ready = [s for s in pending if all(d in done for d in deps[s])]
                if i not in busy and ready:
                    pending.remove(ready[0])
                    busy[i] = ready[0]
                    procs[i].stdin.write(ready[0] + "\n")
                    procs[i].stdin.flush()
            with cond:
                if not events:
                    cond.wait(heartbeat)
                if not events:
                    report(f"compiling {' and '.join(what[s] for s in busy.values())} "
                           f"({status()})")
                    continue
                i, line = events.pop(0)
            kind, _, rest = line.partition(" ")
            if kind == "exit":
                raise RuntimeError(f"a compiling process exited while compiling "
                                   f"{what.get(busy.get(i), 'nothing')}")
            name, _, detail = rest.partition(" ")
            if kind == "error":
                raise RuntimeError(f"compiling {what[name]}: {detail}")
            done[name] = float(detail)
            del busy[i]
            report(f"compiled {what[name]} ({status()})")
    except BaseException:
        for p in procs:  # Ctrl-C or a failed step: nothing more to wait for
            p.kill()
        raise
    finally:
        for p in procs:
            with contextlib.suppress(OSError):
                p.stdin.close()
        for p in procs:
            p.wait()
    return done


if __name__ == "__main__":
    _worker()
