"""Named test polygons (CGAL-style set) and sample points shared by the coords tests."""

from __future__ import annotations

import contextlib
import os

import numpy as np
import pytest

import reference as ref

# The thread-count tests compare 1 thread with 2; numba's pool holds
# NUMBA_NUM_THREADS threads (default: the core count), read when numba is
# first imported, so a one-core runner gets a pool of 2 here.
if (os.cpu_count() or 1) < 2:
    os.environ.setdefault("NUMBA_NUM_THREADS", "2")


@contextlib.contextmanager
def numba_threads(n):
    """Run the block with ``n`` numba threads, then restore the previous count."""
    import numba

    if numba.config.NUMBA_NUM_THREADS < n:
        pytest.skip(f"NUMBA_NUM_THREADS={numba.config.NUMBA_NUM_THREADS} allows fewer than "
                    f"{n} threads")
    before = numba.get_num_threads()
    numba.set_num_threads(n)
    try:
        yield
    finally:
        numba.set_num_threads(before)


def at_one_and_two_threads(fn):
    """``fn()`` run with 1 and with 2 numba threads: ``(result_1, result_2)``."""
    out = []
    for n in (1, 2):
        with numba_threads(n):
            out.append(fn())
    return tuple(out)


def _star(n_tips=5):
    # Irregular radii so that no symmetry hides a wrong sign or index.
    radii = [1.0, 0.45, 0.9, 0.5, 1.1, 0.4, 0.95, 0.55, 1.05, 0.42]
    ang = np.pi / 2 + 2 * np.pi * np.arange(2 * n_tips) / (2 * n_tips)
    return np.column_stack([0.2 + np.multiply(radii, np.cos(ang)),
                            -0.1 + np.multiply(radii, np.sin(ang))])


# Some polygons are listed clockwise on purpose: every test then also
# exercises orientation handling.
POLYGONS = {
    "triangle": np.array([(0.0, 0.0), (1.0, 0.0), (0.3, 0.8)]),
    "unit_square": np.array([(0.0, 0.0), (1.0, 0.0), (1.0, 1.0), (0.0, 1.0)]),
    "weakly_convex_square": np.array([(0.0, 0.0), (0.5, 0.0), (1.0, 0.0), (1.0, 1.0), (0.0, 1.0)]),
    "nonconvex_7": np.array([(0.0, 2.0), (0.5, 1.2), (1.5, 2.5), (2.0, 1.0),
                             (3.0, 2.0), (3.0, 0.0), (0.0, 0.0)]),  # clockwise
    "star_10": _star(),
    "thin_rectangle": np.array([(0.0, 0.0), (0.0, 1e-3), (1.0, 1e-3), (1.0, 0.0)]),  # clockwise
    "l_shape": np.array([(0.0, 0.0), (2.0, 0.0), (2.0, 1.0), (1.0, 1.0), (1.0, 2.0), (0.0, 2.0)]),
}

NONCONVEX = ("nonconvex_7", "star_10", "l_shape")
# Polygons whose edges are axis-aligned with exactly representable vertices:
# points built on their edges lie exactly on the edge in floating point.
AXIS_ALIGNED = ("unit_square", "weakly_convex_square", "thin_rectangle", "l_shape")


SAMPLE_KINDS = ("inside", "outside", "far", "near_edge", "near_vertex")
# Outside, the signed measure of Eq. 6 sums to zero over the polygon, so any
# double-precision evaluation loses about (distance / thickness)^4 of its
# relative accuracy to cancellation between edges (the double quadrature
# reference as much as the closed form).  1e-9 holds to 10 diameters for
# polygons not much thinner than they are long; test_cmv.py checks the
# documented bound further out separately.
FAR_DIAMETERS = 10.0


def sample_points(polygon, seed=0):
    """Deterministic evaluation points around ``polygon``, grouped by kind.

    ``inside`` / ``outside``: random points of 3x the bounding box, clear of
    the boundary; ``far``: 10 diameters away (``FAR_DIAMETERS``); ``near_edge``: 1e-3 and 1e-6
    from the interior of one edge on both sides; ``near_vertex``: 1e-5 from a
    vertex on both sides.
    """
    p = np.asarray(polygon, dtype=float)
    rng = np.random.default_rng(seed)
    lo, hi = p.min(axis=0), p.max(axis=0)
    diam = float(np.hypot(*(hi - lo)))
    thick = float(min(hi - lo))
    inside, outside = [], []
    while len(inside) < 3 or len(outside) < 2:
        q = lo + (hi - lo) * rng.uniform(-1.0, 2.0, 2)
        if ref.distance_to_boundary(p, q) < 0.05 * thick:
            continue
        if ref.winding_number(p, q) != 0:
            if len(inside) < 3:
                inside.append(q)
        elif len(outside) < 2:
            outside.append(q)
    theta = rng.uniform(0, 2 * np.pi)
    far = [0.5 * (lo + hi) + FAR_DIAMETERS * diam * np.array([np.cos(theta), np.sin(theta)])]

    t, _, nrm = ref.edge_frames(p)
    near_edge = []
    i = int(rng.integers(len(p)))
    foot = p[i] + 0.37 * (p[(i + 1) % len(p)] - p[i])
    for delta in (1e-3, 1e-6):
        for side in (-1.0, 1.0):
            q = foot + side * delta * nrm[i]
            # Keep only points whose closest boundary feature is this edge
            # (1e-3 inwards would cross the thin rectangle).
            if abs(ref.distance_to_boundary(p, q) - delta) < 1e-3 * delta:
                near_edge.append(q)
    j = (i + 1) % len(p)
    bis = nrm[j - 1] + nrm[j]
    bis /= np.hypot(*bis)
    near_vertex = [p[j] - 1e-5 * bis, p[j] + 1e-5 * bis]
    return {"inside": np.array(inside), "outside": np.array(outside), "far": np.array(far),
            "near_edge": np.array(near_edge), "near_vertex": np.array(near_vertex)}


def all_sample_points(polygon, seed=0):
    """All kinds of ``sample_points`` stacked into one ``(m, 2)`` array."""
    return np.vstack(list(sample_points(polygon, seed).values()))


def dense_grid(polygon, num=241):
    """``num x num`` grid over 3x the bounding box, plus vertices and edge points.

    With ``num = 241`` the grid steps are 1/80 of the bounding box and the box
    corners are nodes, so for axis-aligned polygons many nodes fall exactly on
    edges and vertices.
    """
    p = np.asarray(polygon, dtype=float)
    lo, hi = p.min(axis=0), p.max(axis=0)
    w = hi - lo
    xs = np.linspace(lo[0] - w[0], hi[0] + w[0], num)
    ys = np.linspace(lo[1] - w[1], hi[1] + w[1], num)
    gx, gy = np.meshgrid(xs, ys)
    nxt = np.roll(p, -1, axis=0)
    on_edges = [p + s * (nxt - p) for s in (0.25, 0.5, 1 / 3)]
    return np.vstack([np.column_stack([gx.ravel(), gy.ravel()]), p] + on_edges)


@pytest.fixture(params=sorted(POLYGONS))
def named_polygon(request):
    """``(name, polygon)`` for every polygon of the named set."""
    return request.param, POLYGONS[request.param]


@pytest.fixture(scope="session")
def reference_coordinates():
    """``get(name, kind) -> (points, [coords])``: quadrature CMV coordinates at
    the ``sample_points`` of one kind around a named polygon, computed once
    per session."""
    cache = {}

    def get(name, kind):
        if (name, kind) not in cache:
            pts = sample_points(POLYGONS[name])[kind]
            cache[name, kind] = (pts, [ref.cmv_coordinates_quadrature(POLYGONS[name], v) for v in pts])
        return cache[name, kind]
    return get
