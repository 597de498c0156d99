"""Simplifier: costs against an independent render, validity, sweep = single runs."""

import numpy as np
import pytest

from gradmesh import simplify as simplify_module
from gradmesh.mesh import GradientMesh
from gradmesh.raster import pixel_faces, render
from gradmesh.simplify import REMOVE, STRAIGHTEN, Simplifier

CH = ("R", "G", "B")
W, H = 72, 48


def scene(rng):
    """A smooth image with a soft step, and a regular mesh sampling it (values + gradients)."""
    def f(x, y):
        s = 1 / (1 + np.exp(-(x - 0.6 * y - 20) / 3.0))
        return np.stack([0.2 + 0.5 * s + 0.002 * x, 0.6 - 0.3 * s * np.sin(y / 9), 0.4 + 1e-4 * x * y], -1)

    def grad(x, y, h=1e-5):
        return np.stack([(f(x + h, y) - f(x - h, y)) / (2 * h), (f(x, y + h) - f(x, y - h)) / (2 * h)], -1)
    mesh = GradientMesh.regular(W, H, 6, 9, CH)
    p = mesh.positions
    mesh.colors[:] = f(p[:, 0], p[:, 1])
    mesh.gradients[:] = grad(p[:, 0], p[:, 1])
    yy, xx = np.mgrid[0:H, 0:W] + 0.5
    img = f(xx, yy) + rng.normal(scale=0.002, size=(H, W, 3))
    return mesh, img


def quadratic_scene():
    rng = np.random.default_rng(7)
    coef = rng.normal(size=(3, 6)) * np.array([1, 1e-2, 1e-2, 1e-4, 1e-4, 1e-4])
    basis = lambda x, y: np.stack([np.ones_like(x), x, y, x * x, x * y, y * y], -1)  # noqa: E731
    dbx = lambda x, y: np.stack([0 * x, 1 + 0 * x, 0 * x, 2 * x, y, 0 * x], -1)  # noqa: E731
    dby = lambda x, y: np.stack([0 * x, 0 * x, 1 + 0 * x, 0 * x, x, 2 * y], -1)  # noqa: E731
    mesh = GradientMesh.regular(W, H, 6, 9, CH)
    p = mesh.positions
    mesh.colors[:] = basis(p[:, 0], p[:, 1]) @ coef.T
    mesh.gradients[:] = np.stack([dbx(p[:, 0], p[:, 1]) @ coef.T, dby(p[:, 0], p[:, 1]) @ coef.T], -1)
    yy, xx = np.mgrid[0:H, 0:W] + 0.5
    return mesh, basis(xx, yy) @ coef.T


def apply_to_mesh(mesh, s, v, op, st=None):
    """The mesh after one operation, built independently of the simplifier's bookkeeping.

    Returns it and the index of its first changed face (changed faces come last).
    """
    st = st or s._initial_state()
    loops, fids = s._candidate(st, v, op)
    faces = [list(f) for i, f in sorted(st.faces.items()) if i not in fids] + loops
    used = sorted({u for f in faces for u in f})
    remap = {u: i for i, u in enumerate(used)}
    m2 = GradientMesh(mesh.positions[used], [[remap[u] for u in f] for f in faces], width=W,
                      height=H, channels=CH, colors=mesh.colors[used], gradients=mesh.gradients[used])
    return m2, len(faces) - len(loops)


def test_removal_cost_equals_rasterizer_error():
    mesh, img = scene(np.random.default_rng(0))
    s = Simplifier(mesh, img, cap=0)
    st = s._initial_state()
    checked = 0
    for v in [20, 31, 5, 45]:  # interior nodes and a border node
        cand = s._candidate(st, v, REMOVE)
        assert cand is not None
        cost = s.score(cand[0])[0]
        m2, first_new = apply_to_mesh(mesh, s, v, REMOVE)
        fmap = pixel_faces(m2, H, W)
        sel = fmap == first_new
        err = (render(m2)[sel] - img[sel]) * 255
        assert cost == pytest.approx(np.sqrt(np.mean(err ** 2)), rel=1e-9)
        checked += 1
    assert checked == 4


def test_max_and_p95_metrics_against_render():
    mesh, img = scene(np.random.default_rng(1))
    v = 31
    m2 = None
    for metric in ["max", "p95"]:
        s = Simplifier(mesh, img, cap=0, metric=metric)
        cost = s.score(s._candidate(s._initial_state(), v, REMOVE)[0])[0]
        m2, new = apply_to_mesh(mesh, s, v, REMOVE)
        sel = pixel_faces(m2, H, W) == new
        err = np.abs(render(m2)[sel] - img[sel]).ravel() * 255
        ref = err.max() if metric == "max" else np.sort(err)[int(np.ceil(0.95 * err.size)) - 1]
        assert cost == pytest.approx(ref, rel=1e-9)


def test_sampled_cost_close_to_full_cost():
    mesh, img = scene(np.random.default_rng(2))
    full = Simplifier(mesh, img, cap=0)
    sampled = Simplifier(mesh, img, cap=64)
    loops = full._candidate(full._initial_state(), 31, REMOVE)[0]
    a, b = full.score(loops)[0], sampled.score(loops)[0]
    assert a != b and b == pytest.approx(a, rel=0.3)


def test_straightening_cost_is_worse_of_two_faces():
    mesh, img = scene(np.random.default_rng(3))
    s = Simplifier(mesh, img, cap=0)
    st = s._initial_state()
    # Nodes 22 and 24 gone, node 23 between them lies on exactly two edges.
    s._apply(st, 22, REMOVE)
    s._apply(st, 24, REMOVE)
    assert len(st.node_faces[23]) == 2
    loops, fids = s._straightening(st, 23)
    cost = max(s.score(loops))
    m2, first = apply_to_mesh(mesh, s, 23, STRAIGHTEN, st)
    fmap = pixel_faces(m2, H, W)
    r = render(m2)
    errs = []
    for f in (first, first + 1):
        sel = fmap == f
        errs.append(np.sqrt(np.mean(((r[sel] - img[sel]) * 255) ** 2)))
    assert cost == pytest.approx(max(errs), rel=1e-9)


@pytest.mark.parametrize("schedule", ["interleaved", "sequential"])
def test_outputs_are_valid_and_monotone(schedule):
    mesh, img = scene(np.random.default_rng(4))
    snaps = Simplifier(mesh, img, schedule=schedule).sweep([0.5, 2, 8, 40])
    nodes = [sn.mesh.n_nodes for sn in snaps]
    assert nodes == sorted(nodes, reverse=True) and nodes[0] > nodes[-1]
    for sn in snaps:
        again = GradientMesh.from_dict(sn.mesh.to_dict())  # the loader's full validation
        assert again.n_faces == sn.mesh.n_faces
        corners = {(0.0, 0.0), (W, 0.0), (0.0, H), (W, H)}
        assert corners <= {tuple(p) for p in sn.mesh.positions}


@pytest.mark.parametrize("schedule", ["interleaved", "sequential"])
def test_sweep_snapshots_equal_single_runs(schedule):
    mesh, img = scene(np.random.default_rng(5))
    ts = [0.5, 2.0, 8.0]
    sweep = Simplifier(mesh, img, schedule=schedule).sweep(ts)
    for t, sn in zip(ts, sweep):
        single = Simplifier(mesh, img, schedule=schedule).sweep([t])[0]
        assert single.mesh.to_json_text() == sn.mesh.to_json_text()


def test_cost_cache_eviction_changes_nothing(monkeypatch):
    # A tiny cache evicts on nearly every call, including entries the same
    # call hits; the result must equal a run with nothing evicted.
    mesh, img = scene(np.random.default_rng(8))
    full = Simplifier(mesh, img).sweep([4.0])[0].mesh.to_json_text()
    monkeypatch.setattr(simplify_module, "_CACHE", 3)
    sim = Simplifier(mesh, img)
    assert sim.sweep([4.0])[0].mesh.to_json_text() == full
    assert len(sim._cache) <= 3


def test_quadratic_collapses_and_renders_exactly():
    mesh, img = quadratic_scene()
    sn = Simplifier(mesh, img).sweep([1e-6])[0]
    assert sn.mesh.n_faces <= 4
    np.testing.assert_allclose(render(sn.mesh), img, rtol=0, atol=1e-9)


def test_value_only_interpolant_cannot_collapse_quadratic():
    mesh, img = quadratic_scene()
    sn = Simplifier(mesh, img, interpolant="mv").sweep([1e-6])[0]
    assert sn.mesh.n_faces > 4  # MV reproduces only linear functions


def test_deterministic():
    mesh, img = scene(np.random.default_rng(6))
    a = Simplifier(mesh, img).sweep([3.0])[0].mesh.to_json_text()
    b = Simplifier(mesh, img).sweep([3.0])[0].mesh.to_json_text()
    assert a == b


@pytest.mark.parametrize("ts", [[-1.0], [float("nan")], [2.0, 1.0], [1.0, 1.0], [], [float("inf")]])
def test_bad_thresholds_raise(ts):
    mesh, img = scene(np.random.default_rng(0))
    with pytest.raises(ValueError, match="threshold"):
        Simplifier(mesh, img).sweep(ts)


def test_bad_options_raise():
    mesh, img = scene(np.random.default_rng(0))
    for kw, pat in [(dict(metric="mean"), "metric"), (dict(schedule="x"), "schedule"),
                    (dict(cap=-1), "cap"), (dict(max_corners=2), "max_corners")]:
        with pytest.raises(ValueError, match=pat):
            Simplifier(mesh, img, **kw)
    with pytest.raises(ValueError, match="does not match"):
        Simplifier(mesh, img[:-1])
