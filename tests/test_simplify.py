"""Simplifier: the compiled engine against a plain-Python reference, costs against
independent renders, validity, sweep = single runs, determinism."""

import numpy as np
import pytest

from gradmesh.formats import jsonfile
from gradmesh import simplify as simplify_module
from gradmesh.mesh import GradientMesh
from gradmesh.raster import render
from gradmesh.simplify import REMOVE, STRAIGHTEN, Simplifier, simplify

from reference_simplify import ReferenceSimplifier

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


def noisy_scene(seed, rows=8, cols=12):
    """A textured image (noise plus a disc edge) and its fitted regular mesh: many operations
    of both kinds, faces of many shapes."""
    from gradmesh.fit import fit_regular

    rng = np.random.default_rng(seed)
    yy, xx = np.mgrid[0:H, 0:W] + 0.5
    disc = 1 / (1 + np.exp((np.hypot(xx - 30, yy - 22) - 14) / 1.5))
    img = np.stack([0.3 + 0.4 * disc, 0.5 - 0.2 * disc + 0.002 * xx, 0.2 + 0.003 * yy], -1)
    img = img + rng.normal(scale=0.01, size=img.shape)
    return fit_regular(img, grid=(rows, cols), channels=CH), img


def input_ids(mesh, snap_mesh):
    """Face loops of a snapshot in the input mesh's node ids (matched by position)."""
    ids = {tuple(p): i for i, p in enumerate(mesh.positions.tolist())}
    rows = [ids[tuple(p)] for p in snap_mesh.positions.tolist()]
    out = []
    for f in snap_mesh.faces:
        loop = [rows[u] for u in f]
        i = loop.index(min(loop))
        out.append(loop[i:] + loop[:i])
    return sorted(out)


def winding_pixels(poly, height, width):
    """Pixel centres strictly inside a polygon by the crossing rule, and those within 1e-9
    of its boundary (where the library's half-open tie rule decides)."""
    yy, xx = np.mgrid[0:height, 0:width] + 0.5
    inside = np.zeros((height, width), bool)
    near = np.zeros((height, width), bool)
    n = len(poly)
    for i in range(n):
        (x0, y0), (x1, y1) = poly[i], poly[(i + 1) % n]
        crosses = (y0 > yy) != (y1 > yy)
        with np.errstate(divide="ignore", invalid="ignore"):
            xc = x0 + (yy - y0) * (x1 - x0) / (y1 - y0)
        inside ^= crosses & (xx < xc)
        ex, ey = x1 - x0, y1 - y0
        t = np.clip(((xx - x0) * ex + (yy - y0) * ey) / (ex * ex + ey * ey), 0, 1)
        near |= np.hypot(xx - x0 - t * ex, yy - y0 - t * ey) < 1e-9
    return inside & ~near, near


def independent_cost(mesh, img, loop, metric="rms"):
    """Error (8-bit) of CMV over one face from ``cmv_interpolate`` and winding-number
    membership, over all its pixels and channels: the RMS, the largest, or the 95th
    percentile (the smallest error with at least 95% of them at or below it); None
    if a pixel centre lies on the face's boundary."""
    from gradmesh.coords import cmv_interpolate

    poly = mesh.positions[loop]
    sel, near = winding_pixels(poly, mesh.height, mesh.width)
    if near.any():
        return None
    r, c = np.nonzero(sel)
    pts = np.stack([c + 0.5, r + 0.5], -1)
    vals = cmv_interpolate(poly, mesh.colors[loop], mesh.gradients[loop], pts)
    err = np.abs(vals - img[r, c]) * 255
    if metric == "max":
        return float(err.max())
    if metric == "p95":
        return float(np.percentile(err, 95, method="inverted_cdf"))
    return float(np.sqrt(np.mean(err ** 2)))


@pytest.mark.parametrize("schedule", ["interleaved", "sequential"])
@pytest.mark.parametrize("metric,cap,ts", [("rms", 96, [0.8, 2.0, 5.0]), ("rms", 0, [0.8, 2.0, 5.0]),
                                           ("max", 40, [5.0, 9.0, 16.0]),
                                           ("area", 96, [14.0, 24.0, 40.0]),
                                           ("p95", 96, [3.0, 5.0, 9.0])])
def test_engine_matches_reference_operation_by_operation(schedule, metric, cap, ts):
    mesh, img = noisy_scene(11)
    sim = Simplifier(mesh, img, metric=metric, cap=cap, max_corners=12, schedule=schedule)
    snaps = sim.sweep(ts)
    ref = ReferenceSimplifier(mesh, img, metric=metric, cap=cap, max_corners=12,
                              schedule=schedule).sweep(ts)
    assert len(ref[-1][2]) > 40  # a real run: many operations of both kinds
    assert {op for _, op, _ in ref[-1][2]} == {REMOVE, STRAIGHTEN}
    got = [(int(v), int(op), c) for v, op, c in sim.history]
    assert got == ref[-1][2]
    for snap, (faces, stop, log) in zip(snaps, ref):
        assert input_ids(mesh, snap.mesh) == faces
        assert snap.stop_cost == stop and snap.operations == len(log)


def test_engine_matches_reference_with_an_mv_mesh():
    fitted, img = noisy_scene(11)
    mesh = GradientMesh(fitted.positions, fitted.faces, width=W, height=H, channels=CH,
                        colors=fitted.colors, gradients=fitted.gradients, interpolant="mv")
    ts = [2.0, 5.0]
    sim = Simplifier(mesh, img, max_corners=12)
    snaps = sim.sweep(ts)
    ref = ReferenceSimplifier(mesh, img, max_corners=12).sweep(ts)
    assert len(ref[-1][2]) > 30 and {op for _, op, _ in ref[-1][2]} == {REMOVE, STRAIGHTEN}
    assert [(int(v), int(op), c) for v, op, c in sim.history] == ref[-1][2]
    for snap, (faces, stop, log) in zip(snaps, ref):
        assert input_ids(mesh, snap.mesh) == faces and snap.operations == len(log)
        assert snap.mesh.interpolant == "mv"
    # The interpolant is used: the CMV mesh's run differs.
    assert ReferenceSimplifier(fitted, img, max_corners=12).sweep(ts)[-1][2] != ref[-1][2]


def test_wachspress_is_refused_up_front():
    # Merging faces leaves straight and reflex corners, where Wachspress is undefined:
    # the sweep used to stop at its first snapshot on an invalid mesh.
    fitted, img = noisy_scene(11)
    mesh = GradientMesh(fitted.positions, fitted.faces, width=W, height=H, channels=CH,
                        colors=fitted.colors, gradients=fitted.gradients,
                        interpolant="wachspress")
    for m, kw in ((mesh, {}), (mesh, {"interpolant": "cmv"}),
                  (fitted, {"interpolant": "wachspress"})):
        with pytest.raises(ValueError, match="wachspress interpolant needs strictly convex"):
            simplify(m, img, [2.0], **kw)


def test_engine_matches_reference_on_a_fine_quadtree_like_mesh():
    # A second shape of input: finer cells, more corners allowed.
    mesh, img = noisy_scene(12, rows=12, cols=18)
    ts = [1.0, 3.0]
    sim = Simplifier(mesh, img, max_corners=24)
    snaps = sim.sweep(ts)
    ref = ReferenceSimplifier(mesh, img, max_corners=24).sweep(ts)
    assert [(int(v), int(op), c) for v, op, c in sim.history] == ref[-1][2]
    assert [input_ids(mesh, s.mesh) for s in snaps] == [r[0] for r in ref]


@pytest.mark.parametrize("metric,t,limit", [("rms", 3.0, None), ("area", 30.0, None),
                                            ("max", 16.0, 30), ("p95", 9.0, 30)])
def test_costs_of_removal_and_straightening_equal_independent_renders(metric, t, limit):
    # Every operation's cost (or up to ``limit / 2`` of each kind), recomputed from the
    # faces it made with cmv_interpolate over winding-number pixels (cap 0: every
    # pixel), at that point of the run.  The area cost is the RMS times
    # sqrt(face pixels / (image pixels / 1024)).
    mesh, img = noisy_scene(13)
    sim = Simplifier(mesh, img, cap=0, metric=metric)
    sim.sweep([t])
    log = sim.history
    ref = ReferenceSimplifier(mesh, img, cap=0)
    st = ref._initial()
    checked = {REMOVE: 0, STRAIGHTEN: 0}
    for v, op, cost in log:
        v, op = int(v), int(op)
        if limit is not None and checked[op] >= limit // 2:  # enough of this kind
            ref._apply(st, v, op)
            continue
        loops, _ = ref._candidate(st, v, op)
        errs = [independent_cost(mesh, img, l, "rms" if metric == "area" else metric)
                for l in loops]
        if metric == "area" and None not in errs:
            sizes = [winding_pixels(mesh.positions[l], H, W)[0].sum() for l in loops]
            errs = [e * np.sqrt(n / (H * W / 1024)) for e, n in zip(errs, sizes)]
        if None not in errs:
            assert cost == pytest.approx(max(errs), rel=1e-9, abs=1e-12)
            checked[op] += 1
        ref._apply(st, v, op)
    if limit is None:
        assert checked[REMOVE] > 20 and checked[STRAIGHTEN] > 5
    else:
        assert sum(checked.values()) >= 0.6 * limit and min(checked.values()) >= 4, checked


def test_final_faces_within_threshold_and_corner_cap():
    mesh, img = noisy_scene(14)
    t = 2.5
    snap = Simplifier(mesh, img, cap=0, max_corners=10).sweep([t])[0]
    original = {tuple(sorted(map(tuple, mesh.positions[f].tolist()))) for f in mesh.faces}
    checked = 0
    for f in snap.mesh.faces:
        assert 3 <= len(f) <= 10
        if tuple(sorted(map(tuple, snap.mesh.positions[f].tolist()))) in original:
            continue  # never touched: its error is the fit's
        err = independent_cost(snap.mesh, img, list(f))
        if err is not None:
            assert err <= t * (1 + 1e-9)
            checked += 1
    assert checked >= 5
    assert snap.stop_cost > t


def test_sampled_cost_follows_the_stated_sample_rule():
    # More than cap pixels: cap of them, sample s at index int((s + 0.5) * cnt / cap) of the
    # face's pixels in raster order; recomputed here from winding-number pixels.
    from gradmesh import _simplify_kernels as K
    from gradmesh.coords import cmv_interpolate

    mesh, img = noisy_scene(15)
    loop = [0, 1, 2, 15, 28, 27, 26, 13]  # the 2x2 block of cells at the top-left corner
    cap = 50
    poly = mesh.positions[loop]
    sel, near = winding_pixels(poly, H, W)
    assert not near.any()
    flat = np.flatnonzero(sel.ravel())
    assert flat.size > cap
    pick = flat[((np.arange(cap) + 0.5) * flat.size / cap).astype(int)]
    r, c = np.divmod(pick, W)
    vals = cmv_interpolate(poly, mesh.colors[loop], mesh.gradients[loop],
                           np.stack([c + 0.5, r + 0.5], -1))
    ref = np.sqrt(np.mean(((vals - img[r, c]) * 255) ** 2))
    out = np.empty(1)
    for metric, want in ((K.RMS, ref), (K.AREA, ref * np.sqrt(flat.size / (H * W / 1024)))):
        K.face_costs(np.array([0, 8]), np.array(loop, np.int64), np.zeros(1, np.int64),
                     mesh.positions, mesh.colors, mesh.gradients,
                     np.ascontiguousarray(img, np.float64), 0, metric, cap, out)
        # The area cost: the sample's RMS, scaled by all the face's pixels.
        assert out[0] == pytest.approx(want, rel=1e-9)
    full = np.empty(1)
    K.face_costs(np.array([0, 8]), np.array(loop, np.int64), np.zeros(1, np.int64),
                 mesh.positions, mesh.colors, mesh.gradients, np.ascontiguousarray(img, np.float64),
                 0, K.RMS, 0, full)
    assert full[0] != out[0]


def test_refit_equals_fit_mesh_of_the_snapshot():
    from gradmesh.fit import fit_mesh

    mesh, img = noisy_scene(16)
    raw = simplify(mesh, img, [2.0, 4.0], refit=False)
    fitted = simplify(mesh, img, [2.0, 4.0], refit=True)
    for a, b in zip(raw, fitted):
        assert jsonfile.to_text(b.mesh) == jsonfile.to_text(fit_mesh(a.mesh, img))


def test_sweep_is_identical_on_one_and_two_threads():
    import numba

    mesh, img = noisy_scene(17)
    before = numba.get_num_threads()
    out = []
    try:
        for threads in (1, min(2, numba.config.NUMBA_NUM_THREADS)):
            numba.set_num_threads(threads)
            snaps = simplify(mesh, img, [1.0, 3.0], refit=True)
            out.append([jsonfile.to_text(s.mesh) for s in snaps])
    finally:
        numba.set_num_threads(before)
    assert out[0] == out[1]


@pytest.mark.parametrize("schedule", ["interleaved", "sequential"])
def test_outputs_are_valid_and_monotone(schedule):
    mesh, img = scene(np.random.default_rng(4))
    snaps = Simplifier(mesh, img, schedule=schedule).sweep([0.5, 2, 8, 40])
    nodes = [sn.mesh.n_nodes for sn in snaps]
    assert nodes == sorted(nodes, reverse=True) and nodes[0] > nodes[-1]
    for sn in snaps:
        again = jsonfile.from_dict(jsonfile.to_dict(sn.mesh))  # the loader's full validation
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
        assert jsonfile.to_text(single.mesh) == jsonfile.to_text(sn.mesh)


def test_small_cost_cache_changes_nothing(monkeypatch):
    # A cache that fills on nearly every operation is emptied again and again; the result
    # must equal a run with the normal cache.
    mesh, img = noisy_scene(8)
    full = jsonfile.to_text(Simplifier(mesh, img).sweep([4.0])[0].mesh)
    monkeypatch.setattr(simplify_module, "_CACHE_SLOTS", 64)
    assert jsonfile.to_text(Simplifier(mesh, img).sweep([4.0])[0].mesh) == full


def test_quadratic_collapses_and_renders_exactly():
    mesh, img = quadratic_scene()
    sn = Simplifier(mesh, img).sweep([1e-6])[0]
    assert sn.mesh.n_faces <= 4
    np.testing.assert_allclose(render(sn.mesh), img, rtol=0, atol=1e-9)


def test_value_only_interpolant_cannot_collapse_quadratic():
    mesh, img = quadratic_scene()
    sn = Simplifier(mesh, img, interpolant="mv").sweep([1e-6])[0]
    assert sn.mesh.n_faces > 4  # MV reproduces only linear functions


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


def _two_faces_through_a_chain():
    """Two faces of the square [0, 2]^2 meeting along the chain m-u-v-t (x = 1)."""
    pos = np.array([[0, 0], [1, 0], [2, 0], [2, 2], [1, 2], [0, 2], [1, 1], [1, 0.5]], float)
    o, m, r, rt, t, lt, v, u = range(8)
    faces = [[o, m, u, v, t, lt], [m, r, rt, t, v, u]]
    mesh = GradientMesh(pos, faces, width=2, height=2, channels=("Y",),
                        colors=np.full((8, 1), 0.5), gradients=np.zeros((8, 1, 2)))
    return mesh, np.full((2, 2, 1), 0.5), u, v


def test_a_removal_never_takes_a_kept_node_with_it():
    # Removing v merges both faces; u, on those two faces only, would be
    # interior to the union and go with v.
    mesh, img, u, v = _two_faces_through_a_chain()
    free = Simplifier(mesh, img, cap=0).sweep([1e9])[0].mesh
    assert not any(np.array_equal(p, mesh.positions[u]) for p in free.positions)
    keep = np.zeros(mesh.n_nodes, bool)
    keep[u] = True
    kept = Simplifier(mesh, img, cap=0, keep=keep).sweep([1e9])[0].mesh
    assert any(np.array_equal(p, mesh.positions[u]) for p in kept.positions)


def test_a_removal_never_opens_an_edge_between_kept_nodes():
    # With u and v both kept, no operation may merge the faces across u-v.
    mesh, img, u, v = _two_faces_through_a_chain()
    keep = np.zeros(mesh.n_nodes, bool)
    keep[[u, v]] = True
    out = Simplifier(mesh, img, cap=0, keep=keep).sweep([1e9])[0].mesh
    iu = np.flatnonzero((out.positions == mesh.positions[u]).all(axis=1))
    iv = np.flatnonzero((out.positions == mesh.positions[v]).all(axis=1))
    assert len(iu) == 1 and len(iv) == 1
    shared = [f for f in out.faces if iu[0] in f and iv[0] in f]
    assert len(shared) == 2
