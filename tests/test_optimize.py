"""Node position optimisation: edges found, error monotone, meshes valid, deterministic."""

from __future__ import annotations

import numba
import numpy as np
import pytest

from gradmesh.formats import jsonfile
from gradmesh import _optimize_kernels as K
from gradmesh.fit import fit_regular
from gradmesh.mesh import GradientMesh
from gradmesh.metrics import rms255
from gradmesh.optimize import optimize_positions
from gradmesh.raster import render
from gradmesh.simplify import simplify

SIZE = 64


def _soft_step(distance, width):
    """A logistic step across a signed distance field, levels 0.2 -> 0.8."""
    return (0.2 + 0.6 / (1.0 + np.exp(-distance / width)))[:, :, None]


def _pixel_grid():
    yy, xx = np.mgrid[0:SIZE, 0:SIZE] + 0.5
    return xx, yy


def _segment_distance(points, a, b):
    """Distance from each point to the nearest of the segments a[i] -> b[i] (numpy reference)."""
    d = b - a
    t = np.clip(((points[:, None] - a[None]) * d[None]).sum(-1) / (d * d).sum(-1)[None], 0, 1)
    nearest = a[None] + t[..., None] * d[None]
    return np.linalg.norm(points[:, None] - nearest, axis=-1).min(axis=1)


def _mesh_segments(mesh):
    e = mesh.edges()
    return mesh.positions[e[:, 0]], mesh.positions[e[:, 1]]


def _run(image, rounds, **kw):
    mesh = fit_regular(image, cell=8)
    history = []
    out = optimize_positions(mesh, image, rounds=rounds, callback=history.append, **kw)
    return mesh, out, history


def test_edge_at_20_degrees_gets_mesh_lines_within_a_pixel():
    xx, yy = _pixel_grid()
    angle = np.deg2rad(20.0)
    normal = np.array([-np.sin(angle), np.cos(angle)])
    along = np.array([np.cos(angle), np.sin(angle)])
    centre = np.array([32.0, 32.0]) + 0.37 * normal  # off every lattice line
    image = _soft_step((xx - centre[0]) * normal[0] + (yy - centre[1]) * normal[1], 0.1)
    mesh, out, _ = _run(image, 10)
    before, after = rms255(render(mesh), image), rms255(render(out), image)
    assert after <= 0.5 * before
    edge = centre + np.linspace(-30, 30, 241)[:, None] * along
    assert _segment_distance(edge, *_mesh_segments(mesh)).max() > 2.0  # the lattice misses it
    assert _segment_distance(edge, *_mesh_segments(out)).max() <= 1.0


def test_vertical_edge_off_the_lattice_is_bracketed_by_close_mesh_lines():
    """x = 37.3, between lattice lines 32 and 40.

    A narrow step only constrains the lines up to the pixel centres around
    it (any line between 36.5 and 37.5 fits the same samples), so the test
    asks for the band of mesh lines around the edge: on every row it must
    contain the edge and be at most half a cell (4 px) wide, where the
    lattice's is 8 px.
    """
    xx, _ = _pixel_grid()
    x_edge = 37.3
    image = _soft_step(xx - x_edge, 0.2)
    mesh, out, _ = _run(image, 10)
    assert rms255(render(out), image) <= 0.5 * rms255(render(mesh), image)
    a, b = _mesh_segments(out)
    ys = np.linspace(0.5, SIZE - 0.5, 64)
    for y in ys:
        # Crossings of the horizontal line at y with the (non-horizontal) mesh edges.
        span = (np.minimum(a[:, 1], b[:, 1]) <= y) & (y <= np.maximum(a[:, 1], b[:, 1])) & (
            a[:, 1] != b[:, 1])
        pa, pb = a[span], b[span]
        x = pa[:, 0] + (y - pa[:, 1]) * (pb[:, 0] - pa[:, 0]) / (pb[:, 1] - pa[:, 1])
        left, right = x[x <= x_edge].max(), x[x >= x_edge].min()
        assert right - left <= 4.0, (y, left, right)


def test_error_never_rises_and_every_round_validates():
    xx, yy = _pixel_grid()
    rng = np.random.default_rng(7)
    # A disc edge plus a ramp and a little noise: a real search, many rounds.
    image = _soft_step(np.hypot(xx - 27.4, yy - 35.1) - 17.3, 0.6)
    image = image + 0.1 * (xx / SIZE)[:, :, None] + 0.01 * rng.standard_normal(image.shape)
    mesh, out, history = _run(image, 6)
    errors = [rms255(render(mesh), image)] + [h.error for h in history]
    assert len(history) >= 3
    assert all(b < a for a, b in zip(errors, errors[1:]))
    # Each round's starting error is the render's of the mesh it started from.
    assert [h.before for h in history] == pytest.approx(errors[:-1], rel=1e-9)
    corner = np.isin(mesh.positions[:, 0], (0, SIZE)) & np.isin(mesh.positions[:, 1], (0, SIZE))
    on_x = np.isin(mesh.positions[:, 0], (0, SIZE))
    on_y = np.isin(mesh.positions[:, 1], (0, SIZE))
    for h in history:
        # The error the optimiser accounts face by face is the render's.
        assert h.error == pytest.approx(rms255(render(h.mesh), image), rel=1e-9)
        jsonfile.from_dict(jsonfile.to_dict(h.mesh))  # the loader's validation
        p = h.mesh.positions
        assert np.array_equal(p[corner], mesh.positions[corner])
        assert np.array_equal(p[on_x, 0], mesh.positions[on_x, 0])  # border nodes slide along
        assert np.array_equal(p[on_y, 1], mesh.positions[on_y, 1])
    assert out is history[-1].mesh
    assert np.abs(out.positions - mesh.positions).max() > 1.0


def test_round_gaining_too_little_keeps_its_moves_without_a_refit(monkeypatch):
    import gradmesh.optimize as opt

    xx, yy = _pixel_grid()
    image = _soft_step(np.hypot(xx - 27.4, yy - 35.1) - 17.3, 0.6)
    mesh = fit_regular(image, cell=8)

    def no_refit(*args, **kwargs):
        raise AssertionError("refitted")

    monkeypatch.setattr(opt, "_MIN_GAIN", 1.0)  # every round gains too little
    monkeypatch.setattr(opt._Refits, "__call__", no_refit)
    history = []
    out = optimize_positions(mesh, image, rounds=3, callback=history.append)
    assert len(history) == 1 and out is history[0].mesh and history[0].moves > 0
    assert np.array_equal(out.colors, mesh.colors) and np.array_equal(out.gradients, mesh.gradients)
    assert not np.array_equal(out.positions, mesh.positions)
    jsonfile.from_dict(jsonfile.to_dict(out))
    # Its error, accounted face by face at fixed node data, is the render's, and lower.
    assert history[0].error == pytest.approx(rms255(render(out), image), rel=1e-9)
    assert history[0].error < rms255(render(mesh), image)


def test_every_move_lowers_its_star_error_even_with_tiny_windows(monkeypatch):
    import gradmesh.optimize as opt

    # A 3x3-pixel window makes the first-stage score a poor guide: the exact
    # check must still reject every move that does not lower its star's error.
    monkeypatch.setattr(opt, "_WINDOW", 0.0)
    monkeypatch.setattr(opt, "_MARGIN", 1.0)
    xx, yy = _pixel_grid()
    rng = np.random.default_rng(5)
    image = _soft_step(np.hypot(xx - 30.2, yy - 33.7) - 14.6, 0.5)
    image = image + 0.1 * (yy / SIZE)[:, :, None] + 0.02 * rng.standard_normal(image.shape)
    mesh = simplify(fit_regular(image, cell=4), image, 2.0)[0].mesh
    img = opt._cmv_mesh_image(mesh, image, "test")
    o = opt._Optimizer(mesh, img, opt.DEFAULT_STEP, opt.GAP)
    face_err = o.errors(mesh)
    start = face_err.sum()
    o.select(face_err, np.inf)
    pos = mesh.positions.copy()
    moves = 0
    for sweep in range(2):
        for nodes in list(o.classes):  # one colour at a time: stars disjoint
            o.classes = [nodes]
            before, was = face_err.copy(), pos.copy()
            moves += o.sweep(pos, mesh.colors, mesh.gradients, face_err, sweep)
            for v in nodes[(pos[nodes] != was[nodes]).any(axis=1)]:
                star = o.node_face[o.node_ptr[v]:o.node_ptr[v + 1]]
                assert face_err[star].sum() < before[star].sum()
    moved = mesh.copy()
    moved.positions = pos
    assert moves > 10 and face_err.sum() < start
    np.testing.assert_array_equal(face_err, o.errors(moved))  # the bookkeeping is exact


def test_simplified_mesh_with_many_cornered_faces():
    xx, yy = _pixel_grid()
    image = _soft_step(np.hypot(xx - 30.2, yy - 33.7) - 14.6, 0.5)
    image = np.concatenate([image, image[:, ::-1] * 0.5 + 0.1 * (yy / SIZE)[:, :, None]], axis=2)
    coarse = simplify(fit_regular(image, cell=4), image, 2.0)[0].mesh
    assert max(len(f) for f in coarse.faces) > 6
    history = []
    out = optimize_positions(coarse, image, rounds=3, callback=history.append)
    assert history
    for h in history:
        jsonfile.from_dict(jsonfile.to_dict(h.mesh))
    assert rms255(render(out), image) < rms255(render(coarse), image)
    assert [len(f) for f in out.faces] == [len(f) for f in coarse.faces]


def test_deterministic_whatever_the_thread_count():
    xx, yy = _pixel_grid()
    image = _soft_step(np.hypot(xx - 27.4, yy - 35.1) - 17.3, 0.6)
    mesh = fit_regular(image, cell=8)
    first = jsonfile.to_text(optimize_positions(mesh, image, rounds=3))
    assert jsonfile.to_text(optimize_positions(mesh, image, rounds=3)) == first
    threads = numba.get_num_threads()
    try:
        numba.set_num_threads(1)
        single = jsonfile.to_text(optimize_positions(mesh, image, rounds=3))
    finally:
        numba.set_num_threads(threads)
    assert single == first
    assert first != jsonfile.to_text(mesh)


def test_quadratic_image_stays_exact():
    xx, yy = _pixel_grid()
    u, v = xx / SIZE, yy / SIZE
    image = np.stack([0.3 + 0.4 * u * u - 0.2 * u * v + 0.1 * v, 0.5 - 0.3 * v * v + 0.2 * u],
                     axis=2)
    mesh = fit_regular(image, cell=8, reg=0.0)
    before = rms255(render(mesh), image)
    assert before < 1e-6
    out = optimize_positions(mesh, image, rounds=3, reg=0.0)
    assert rms255(render(out), image) <= max(before, 1e-9)
    jsonfile.from_dict(jsonfile.to_dict(out))


def test_rounds_zero_and_bad_arguments():
    image = np.full((16, 16, 1), 0.5)
    mesh = fit_regular(image, cell=8)
    same = optimize_positions(mesh, image, rounds=0)
    assert same is not mesh and jsonfile.to_text(same) == jsonfile.to_text(mesh)
    for kw, word in [(dict(rounds=-1), "rounds"), (dict(rounds=1.5), "rounds"),
                     (dict(sweeps=0), "sweeps"), (dict(step=0.0), "step"),
                     (dict(gap=float("nan")), "gap"), (dict(budget=0), "budget")]:
        with pytest.raises(ValueError, match=word):
            optimize_positions(mesh, image, **kw)
    with pytest.raises(ValueError, match="shape"):
        optimize_positions(mesh, image[:8], rounds=1)
    with pytest.raises(ValueError, match="non-finite"):
        optimize_positions(mesh, np.full((16, 16, 1), np.nan), rounds=1)
    with pytest.raises(ValueError, match="GradientMesh"):
        optimize_positions("mesh.json", image)


# ----------------------------------------------------------------------
# Kernels against plain references

def _simple_reference(poly):
    """Positive shoelace area and no two non-adjacent edges touching (exact predicates)."""
    n = len(poly)
    area = sum(poly[i, 0] * poly[(i + 1) % n, 1] - poly[(i + 1) % n, 0] * poly[i, 1]
               for i in range(n))
    if area <= 0:
        return False

    def orient(p, q, r):
        return np.sign((q[0] - p[0]) * (r[1] - p[1]) - (q[1] - p[1]) * (r[0] - p[0]))

    def on(p, q, r):
        return min(p[0], q[0]) <= r[0] <= max(p[0], q[0]) and min(p[1], q[1]) <= r[1] <= max(
            p[1], q[1])

    def touch(a, b, c, d):
        o1, o2, o3, o4 = orient(a, b, c), orient(a, b, d), orient(c, d, a), orient(c, d, b)
        if o1 * o2 < 0 and o3 * o4 < 0:
            return True
        return ((o1 == 0 and on(a, b, c)) or (o2 == 0 and on(a, b, d))
                or (o3 == 0 and on(c, d, a)) or (o4 == 0 and on(c, d, b)))

    for i in range(n):
        for j in range(i + 1, n):
            if j == i + 1 or (i == 0 and j == n - 1):
                # Adjacent edges only fold back if collinear and opposite.
                a, b, c = (poly[i], poly[j], poly[(j + 1) % n]) if j == i + 1 else (
                    poly[j], poly[0], poly[1])
                if orient(a, b, c) == 0 and np.dot(b - a, c - b) < 0:
                    return False
                continue
            if touch(poly[i], poly[(i + 1) % n], poly[j], poly[(j + 1) % n]):
                return False
    return True


def test_moved_face_ok_matches_a_brute_force_simplicity_check():
    rng = np.random.default_rng(3)
    hexagon = np.array([[0, 0], [2, -0.3], [3.5, 1], [3, 3], [1, 3.5], [-0.5, 1.5]])
    agree = {True: 0, False: 0}
    for _ in range(3000):
        poly = hexagon.copy()
        c = int(rng.integers(6))
        poly[c] = rng.uniform(-2, 5, 2)
        expect = _simple_reference(poly)
        # With a tiny gap the kernel is the exact test; a large gap only refuses more.
        assert K.moved_face_ok(poly, c, 1e-12) == expect
        if not expect:
            assert not K.moved_face_ok(poly, c, 0.3)
        agree[expect] += 1
    assert min(agree.values()) > 300  # both outcomes well exercised
    # Exactly touching another edge, and a fold onto the neighbouring edge.
    touching = hexagon.copy()
    touching[0] = [3.25, 2.0]   # on the edge (3.5, 1) -> (3, 3)
    assert not K.moved_face_ok(touching, 0, 1e-12)
    fold = np.array([[0.0, 0], [4, 0], [4, 4], [0, 4]])
    fold[1] = [-1.0, 0.0]
    assert not K.moved_face_ok(fold, 1, 1e-12)


def test_face_sq_errors_match_a_numpy_reference():
    from gradmesh.raster import pixel_faces

    xx, yy = _pixel_grid()
    image = _soft_step(np.hypot(xx - 27.4, yy - 35.1) - 17.3, 0.6)
    image = np.concatenate([image, image[::-1, ::-1]], axis=2)  # two channels
    base = fit_regular(image, cell=4)
    mesh = optimize_positions(simplify(base, image, 1.0)[0].mesh, image, rounds=2)
    assert mesh.n_faces < base.n_faces and not np.array_equal(mesh.positions % 1, 0)
    flat, offsets = mesh.flat_faces()
    rng = np.random.default_rng(3)
    box = np.sort(rng.integers(-5, SIZE + 5, (mesh.n_faces, 2, 2)), axis=2).reshape(-1, 4)
    box[:4] = [0, SIZE, 0, SIZE]
    out = np.full(mesh.n_faces, np.nan)
    K.face_sq_errors(offsets, flat, rng.permutation(mesh.n_faces), mesh.positions, mesh.colors,
                     mesh.gradients, image, box, out)
    # Reference: the renderer's pixels, the face map, masks built with numpy.
    sq = ((render(mesh) - image) * 255.0) ** 2
    label = pixel_faces(mesh, SIZE, SIZE)
    rr, cc = np.mgrid[0:SIZE, 0:SIZE]
    expect = np.array([sq[(label == f) & (cc >= b[0]) & (cc < b[1]) & (rr >= b[2])
                          & (rr < b[3])].sum() for f, b in enumerate(box)])
    assert (expect[4:] == 0).any() and (expect[4:] > 0).any()
    np.testing.assert_allclose(out, expect, rtol=1e-10, atol=1e-9)
    # A fifth column s: every s-th row and column of the box, from its first.
    step = rng.integers(1, 4, mesh.n_faces)
    step[:3] = [1, 2, 3]
    K.face_sq_errors(offsets, flat, rng.permutation(mesh.n_faces), mesh.positions, mesh.colors,
                     mesh.gradients, image, np.column_stack([box, step]), out)
    expect = np.array([sq[(label == f) & (cc >= b[0]) & (cc < b[1]) & (rr >= b[2]) & (rr < b[3])
                          & ((cc - b[0]) % s == 0) & ((rr - b[2]) % s == 0)].sum()
                       for f, (b, s) in enumerate(zip(box, step))])
    assert (expect[step > 1] > 0).any()
    np.testing.assert_allclose(out, expect, rtol=1e-10, atol=1e-9)


def test_colouring_separates_nodes_of_a_face():
    xx, yy = _pixel_grid()
    image = _soft_step(np.hypot(xx - 30.2, yy - 33.7) - 14.6, 0.5)
    mesh = simplify(fit_regular(image, cell=4), image, 2.0)[0].mesh
    flat, offsets = mesh.flat_faces()
    face_of = np.repeat(np.arange(mesh.n_faces), np.diff(offsets))
    order = np.argsort(flat, kind="stable")
    ptr = np.concatenate([[0], np.cumsum(np.bincount(flat, minlength=mesh.n_nodes))])
    movable = np.ones(mesh.n_nodes, bool)
    movable[0] = False
    color = K.face_conflict_colors(offsets, flat, ptr, face_of[order], movable)
    assert color[0] == -1 and (color[1:] >= 0).all()
    for f in mesh.faces:
        c = color[f][color[f] >= 0]
        assert len(set(c.tolist())) == len(c)


def test_schedule_follows_the_mesh_not_the_pixel_count():
    from gradmesh.optimize import DEFAULT_SWEEPS, MID_ROUNDS, SMALL_ROUNDS, schedule

    def grid(width, height, cell):
        return GradientMesh.regular(width, height, height // cell, width // cell, ["Y"])

    assert SMALL_ROUNDS > MID_ROUNDS > 1 and DEFAULT_SWEEPS > 1
    # Quads: a trial sweep selects 2^21 pixel-corners of stars (4.2e6 up to
    # 2^17 pixels), or a quarter of a render; a refit costs about a render,
    # 4 pixel-corners per pixel.
    assert schedule(256, 256, 2, mesh=grid(256, 256, 8)) == (2 * SMALL_ROUNDS, 1)  # 4 renders
    assert schedule(1024, 1024, 2, mesh=grid(1024, 1024, 8)) == (2 * MID_ROUNDS, 1)  # 0.5
    assert schedule(3000, 4000, 2, mesh=grid(4000, 3000, 16)) == (2, DEFAULT_SWEEPS)  # 0.25
    # One image size, two meshes: triangles make a render 3/4 the work of
    # quads (sweep 0.36 renders against 0.27).
    quads = grid(1400, 1400, 10)
    assert schedule(1400, 1400, 2, mesh=quads) == (2, DEFAULT_SWEEPS)
    tris = GradientMesh(quads.positions, [t for f in quads.faces for t in (f[:3], f[[0, 2, 3]])],
                        width=1400, height=1400, channels=["Y"])
    assert schedule(1400, 1400, 2, mesh=tris) == (2 * MID_ROUNDS, 1)


def test_small_images_get_a_doubled_work_floor_that_falls_back_to_the_default():
    from gradmesh import optimize as O

    small = O.SMALL_IMAGE
    assert O._min_work(1) == O._min_work(small) == 2 * O._MIN_WORK
    assert O._min_work(2 * small) == O._min_work(1024 * 1024) == O._MIN_WORK
    floors = [O._min_work(p) for p in range(small, 2 * small + 1, 997)]
    assert all(a >= b for a, b in zip(floors, floors[1:]))


def _reference_star_error(mesh, image, node, p):
    """Squared error (8-bit units^2) over the pixels of ``node``'s star with the node at ``p``,
    by quadrature of the CMV definition (``reference``), pixels by winding number."""
    import reference as ref

    pos = mesh.positions.copy()
    pos[node] = p
    total = 0.0
    for face in mesh.faces:
        if node not in face:
            continue
        poly = pos[list(face)]
        data = ref.data_from_gradients(poly, mesh.colors[list(face)],
                                       mesh.gradients[list(face)])
        lo = np.floor(poly.min(axis=0)).astype(int)
        hi = np.ceil(poly.max(axis=0)).astype(int)
        for r in range(max(lo[1], 0), min(hi[1], image.shape[0])):
            for c in range(max(lo[0], 0), min(hi[0], image.shape[1])):
                pt = np.array([c + 0.5, r + 0.5])
                if ref.winding_number(poly, pt) == 0:
                    continue
                value = ref.combine(ref.cmv_coordinates_quadrature(poly, pt), data)
                total += float((((value - image[r, c]) * 255.0) ** 2).sum())
    return total


def test_model_step_slopes_match_central_differences_of_an_independent_render():
    from gradmesh.optimize import _Optimizer, parabola_step

    yy, xx = np.mgrid[0:4, 0:4] + 0.5
    image = _soft_step(0.8 * (xx - 1.6) + 0.6 * (yy - 2.3), 1.0)
    mesh = fit_regular(image, cell=2)
    node = int(np.flatnonzero((mesh.positions == 2.0).all(axis=1))[0])
    # Off the lattice: no pixel centre is equally far from two corners of a
    # face there (where the kernel's scaling by the farthest corner switches).
    mesh.positions[node] = [2.13, 1.91]
    p = mesh.positions[node]
    h = 0.02
    opt = _Optimizer(mesh.copy(), image, 0.25, 0.05)
    opt.step[node] = h
    axes = np.eye(2)
    td = np.repeat(axes, 2, axis=0) * [[1], [-1], [1], [-1]]  # +x, -x, +y, -y
    trials = np.concatenate([p + h * td, [p]])
    star = opt.star_scores(np.array([node] * 5), trials, mesh.positions,
                           np.ascontiguousarray(mesh.colors),
                           np.ascontiguousarray(mesh.gradients))[3]
    # The parabola's slope at the node (a central difference of step h of the
    # kernel's star error) against the derivative of the quadrature render.
    slope = (star[[0, 2]] - star[[1, 3]]) / (2 * h)
    d = 1e-3
    fine = np.array([(_reference_star_error(mesh, image, node, p + d * e)
                      - _reference_star_error(mesh, image, node, p - d * e)) / (2 * d)
                     for e in axes])
    assert np.abs(fine).min() > 0.1  # a real slope on both axes
    np.testing.assert_allclose(slope, fine, rtol=0.01)
    # The model's move is the minimum of the parabola on each axis.
    curv = (star[[0, 2]] + star[[1, 3]] - 2 * star[4]) / h ** 2
    assert (curv > 0).all()
    t = parabola_step(star[[0, 2]], star[[1, 3]], star[[4, 4]], np.array([h, h]))
    np.testing.assert_allclose(t, np.clip(-slope / curv, -h, h), rtol=1e-9)
    cand, cpos = opt.model_moves(np.array([node]), mesh.positions, td, star[:4], star[4:])
    assert list(cand) == [node] and np.allclose(cpos[0], p + t)


_THREADS_SCRIPT = """
import hashlib, sys
import numpy as np
sys.path.insert(0, {tests!r})
from test_optimize import _pixel_grid, _soft_step
from gradmesh.fit import fit_regular
from gradmesh.formats import jsonfile
from gradmesh.optimize import optimize_positions
import numba
xx, yy = _pixel_grid()
image = _soft_step(np.hypot(xx - 27.4, yy - 35.1) - 17.3, 0.6)
mesh = fit_regular(image, cell=8)
out = optimize_positions(mesh, image, rounds=3)
print(numba.get_num_threads(), hashlib.sha256(jsonfile.to_text(mesh).encode()).hexdigest(),
      hashlib.sha256(jsonfile.to_text(out).encode()).hexdigest())
"""


def test_same_bytes_at_one_and_two_threads_in_fresh_processes():
    import os
    import subprocess
    import sys

    script = _THREADS_SCRIPT.format(tests=os.path.dirname(os.path.abspath(__file__)))
    lines = []
    for threads in ("1", "2"):
        env = dict(os.environ, NUMBA_NUM_THREADS=threads)
        lines.append(subprocess.run([sys.executable, "-c", script], env=env, check=True,
                                    capture_output=True, text=True).stdout.split())
    assert [line[0] for line in lines] == ["1", "2"]
    assert lines[0][2] == lines[1][2] != lines[0][1]


def _disc_image(seed=7):
    xx, yy = _pixel_grid()
    rng = np.random.default_rng(seed)
    image = _soft_step(np.hypot(xx - 27.4, yy - 35.1) - 17.3, 0.6)
    return image + 0.1 * (xx / SIZE)[:, :, None] + 0.01 * rng.standard_normal(image.shape)


def _point_segment(p, a, b):
    d = b - a
    t = np.clip(((p - a) * d).sum(-1) / (d * d).sum(-1), 0, 1)
    return np.linalg.norm(p - a - t[..., None] * d, axis=-1)


def _closest_gaps(mesh, moved):
    """Per face, the smallest distance between an edge at a moved node and a non-adjacent
    edge of the face, and the smallest distance of an edge's far end from the adjacent edge
    at a moved corner (numpy, segments that do not cross)."""
    out = []
    for f in mesh.faces:
        p, n = mesh.positions[f], len(f)
        for e in range(n):
            if not (moved[f[e]] or moved[f[(e + 1) % n]]):
                continue
            a, b = p[e], p[(e + 1) % n]
            for i in range(n):
                c, d = p[i], p[(i + 1) % n]
                if i == e:
                    continue
                if (i + 1) % n == e:    # edge i ends where e starts
                    out.append(min(_point_segment(c, a, b), _point_segment(b, c, d)))
                elif i == (e + 1) % n:  # edge i starts where e ends
                    out.append(min(_point_segment(d, a, b), _point_segment(a, c, d)))
                else:
                    out.append(min(_point_segment(a, c, d), _point_segment(b, c, d),
                                   _point_segment(c, a, b), _point_segment(d, a, b)))
    return min(out)


def test_gap_is_kept_by_every_moved_edge():
    image = _disc_image()
    mesh = fit_regular(image, cell=8)
    gaps = {}
    for gap in (0.05, 2.5):
        out = optimize_positions(mesh, image, rounds=4, gap=gap)
        moved = np.any(out.positions != mesh.positions, axis=1)
        assert moved.sum() > 10
        gaps[gap] = _closest_gaps(out, moved)
    assert gaps[2.5] >= 2.5 - 1e-9
    assert gaps[0.05] < 2.5  # the option binds: without it edges come closer


def test_non_cmv_meshes_are_refused():
    image = _disc_image()
    fitted = fit_regular(image, cell=8)
    for interp in ("mv", "wachspress"):
        mesh = GradientMesh(fitted.positions, fitted.faces, width=SIZE, height=SIZE,
                            channels=fitted.channels, colors=fitted.colors,
                            gradients=fitted.gradients, interpolant=interp)
        with pytest.raises(ValueError, match=f"'cmv'.*'{interp}'|{interp}.*cmv"):
            optimize_positions(mesh, image, rounds=1)


def test_an_unlimited_budget_is_no_worse_than_the_default(monkeypatch):
    import gradmesh.optimize as O

    # Without the work floor (which lets every node of a small image move), the
    # default budget selects some of the nodes each round; inf selects them all.
    monkeypatch.setattr(O, "_MIN_WORK", 0.0)
    image = _disc_image(3)
    mesh = fit_regular(image, cell=8)
    runs = {}
    for budget in (O.DEFAULT_BUDGET, np.inf):
        history = []
        out = optimize_positions(mesh, image, rounds=3, budget=budget, callback=history.append)
        runs[budget] = (rms255(render(out), image), history[0].moves)
    (default, few), (unlimited, many) = runs[O.DEFAULT_BUDGET], runs[np.inf]
    assert few < many
    assert unlimited <= default * (1 + 1e-12) and unlimited < rms255(render(mesh), image)
