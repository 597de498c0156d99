"""Peak memory of ``render_strips``, measured in a fresh process (run by test_hardening).

``python memory_probe.py BUDGET...`` renders a 200 x 200 mesh at 2000 x 2000 within each
budget in turn and prints JSON, one entry per budget: ``result`` (height, width, rows
rendered, strips), ``rss``, the rise of the peak resident set (``VmHWM``, reset through
``/proc/self/clear_refs``) over the resident set before the work, and ``traced``, the
tracemalloc peak (Python and numpy allocations), both in bytes.  Run it with
``MALLOC_MMAP_THRESHOLD_`` set low, so that freed blocks go back to the system and the
resident set follows what is live.
"""
import json
import sys
import tracemalloc

import numpy as np


def status():
    """``VmRSS`` and ``VmHWM`` in bytes."""
    out = {}
    with open("/proc/self/status") as f:
        for line in f:
            k, _, v = line.partition(":")
            if k in ("VmRSS", "VmHWM"):
                out[k] = int(v.split()[0]) * 1024
    return out


def measure(run):
    with open("/proc/self/clear_refs", "w") as f:
        f.write("5")  # reset the peak resident set to the current one
    base = status()["VmRSS"]
    tracemalloc.start()
    result = run()
    py = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    return {"rss": status()["VmHWM"] - base, "traced": py, "result": result}

from gradmesh.mesh import GradientMesh  # noqa: E402
from gradmesh.raster import render_strips  # noqa: E402

mesh = GradientMesh.regular(200, 200, 20, 20, ("R", "G", "B"))
rng = np.random.default_rng(0)
mesh.colors[:] = rng.random(mesh.colors.shape)
mesh.gradients[:] = rng.normal(scale=0.01, size=mesh.gradients.shape)
for _ in render_strips(mesh, 1.0)[2]:
    pass  # compile and warm up at 200 x 200


def run(budget):
    h, w, strips = render_strips(mesh, 10.0, max_memory=budget)
    rows = n = 0
    for _, s in strips:
        rows += len(s)
        n += 1
        del s
    return [h, w, rows, n]


print(json.dumps([measure(lambda: run(int(b))) for b in sys.argv[1:]]))
