"""Rasterizer: exact reproduction, agreement with cmv_interpolate, shared edges, coverage."""

import numpy as np
import pytest

from conftest import at_one_and_two_threads
from gradmesh.coords import cmv_interpolate, mean_value_coordinates, wachspress_coordinates
from gradmesh.mesh import GradientMesh
from gradmesh.raster import draw_wireframe, output_size, pixel_faces, render, render_points

CH = ("R", "G", "B")


def quad_fn(rng):
    """A random quadratic per channel with its gradient: f(x, y) -> (.., 3)."""
    coef = rng.normal(size=(3, 6)) * np.array([1, 1e-2, 1e-2, 1e-4, 1e-4, 1e-4])

    def f(x, y):
        basis = np.stack([np.ones_like(x), x, y, x * x, x * y, y * y], -1)
        return basis @ coef.T

    def g(x, y):
        dx = np.stack([0 * x, 1 + 0 * x, 0 * x, 2 * x, y, 0 * x], -1) @ coef.T
        dy = np.stack([0 * x, 0 * x, 1 + 0 * x, 0 * x, x, 2 * y], -1) @ coef.T
        return np.stack([dx, dy], -1)
    return f, g


def adaptive_mesh(width=40, height=30):
    """Hand-built tiling with a 5-gon, a non-convex 6-gon and a node exactly on pixel centres.

    Nodes (x right, y down); faces listed with positive shoelace area.
    """
    pos = np.array([
        [0, 0], [20.5, 0], [40, 0],        # 0 1 2
        [0, 30], [12.5, 30], [40, 30],     # 3 4 5
        [20.5, 20.5], [12.5, 15.5],        # 6 7 (interior)
        [40, 15.5], [0, 15.5],             # 8 9 (border)
    ], dtype=float)
    faces = [
        [0, 9, 7, 6, 1],       # left top 5-gon
        [1, 6, 8, 2],          # right top quad
        [9, 3, 4, 7],          # left bottom quad
        [7, 4, 5, 8, 6],       # non-convex: node 6 is a reflex corner
    ]
    m = GradientMesh(pos, [f[::-1] if _area(pos[f]) < 0 else f for f in faces],
                     width=width, height=height, channels=CH)
    return m


def jittered_mesh(interpolant, width=40, height=30, rows=3, cols=4, seed=7):
    """A regular grid with its interior nodes moved up to 0.2 cells at random:
    strictly convex quads of different shapes (Wachspress needs convex faces)."""
    m = GradientMesh.regular(width, height, rows, cols, CH, interpolant=interpolant)
    rng = np.random.default_rng(seed)
    x, y = m.positions.T
    inner = (x > 0) & (x < width) & (y > 0) & (y < height)
    m.positions[inner] += rng.uniform(-0.2, 0.2, (inner.sum(), 2)) * [width / cols, height / rows]
    m.validate()
    return m


def random_data(mesh, seed):
    rng = np.random.default_rng(seed)
    mesh.colors[:] = rng.random(mesh.colors.shape)
    mesh.gradients[:] = rng.normal(scale=0.05, size=mesh.gradients.shape)
    return mesh


def winding_numbers(poly, pts):
    """Winding number of polygon ``poly (n, 2)`` around each of ``pts (m, 2)``:
    the signed angles its edges subtend, summed (independent of the scanline rule)."""
    u = poly[None, :, :] - pts[:, None, :]
    v = np.roll(u, -1, axis=1)
    ang = np.arctan2(u[..., 0] * v[..., 1] - u[..., 1] * v[..., 0], (u * v).sum(axis=-1))
    return np.rint(ang.sum(axis=1) / (2 * np.pi)).astype(int)


def boundary_distance(poly, pts):
    """Distance from each point to the polygon's boundary, ``(m,)``."""
    a, b = poly, np.roll(poly, -1, axis=0)
    d = b - a
    t = np.clip(((pts[:, None, :] - a) * d).sum(-1) / (d * d).sum(-1), 0.0, 1.0)
    return np.linalg.norm(pts[:, None, :] - (a + t[..., None] * d), axis=-1).min(axis=1)


def interpolant_values(mesh, face, pts):
    """The mesh's interpolant on one face at ``pts``, from the coordinates library."""
    poly, nodes = mesh.positions[face], np.asarray(face)
    if mesh.interpolant == "cmv":
        return cmv_interpolate(poly, mesh.colors[nodes], mesh.gradients[nodes], pts)
    coords = mean_value_coordinates if mesh.interpolant == "mv" else wachspress_coordinates
    return coords(poly, pts) @ mesh.colors[nodes]


def _area(p):
    return 0.5 * np.sum(p[:, 0] * np.roll(p[:, 1], -1) - np.roll(p[:, 0], -1) * p[:, 1])


def fill(mesh, f, g):
    mesh.colors[:] = f(mesh.positions[:, 0], mesh.positions[:, 1])
    mesh.gradients[:] = g(mesh.positions[:, 0], mesh.positions[:, 1])
    return mesh


def centres(h, w, sx=1.0, sy=1.0):
    yy, xx = np.mgrid[0:h, 0:w]
    return (xx + 0.5) / sx, (yy + 0.5) / sy


@pytest.mark.parametrize("make", [lambda: GradientMesh.regular(64, 48, 3, 4, CH), adaptive_mesh])
def test_quadratic_reproduced_at_every_pixel(make):
    f, g = quad_fn(np.random.default_rng(0))
    mesh = fill(make(), f, g)
    img = render(mesh)
    x, y = centres(mesh.height, mesh.width)
    np.testing.assert_allclose(img, f(x, y), rtol=0, atol=1e-9)


def test_quadratic_reproduced_at_scale():
    f, g = quad_fn(np.random.default_rng(1))
    mesh = fill(adaptive_mesh(), f, g)
    img = render(mesh, scale=2.5)
    h, w = img.shape[:2]
    assert (h, w) == (75, 100)
    x, y = centres(h, w, w / mesh.width, h / mesh.height)
    np.testing.assert_allclose(img, f(x, y), rtol=0, atol=1e-9)


def test_fixture_has_a_non_convex_face():
    mesh = adaptive_mesh()
    p = mesh.positions[mesh.faces[3]]
    d1 = np.roll(p, -1, axis=0) - p
    d0 = p - np.roll(p, 1, axis=0)
    turns = d0[:, 0] * d1[:, 1] - d0[:, 1] * d1[:, 0]
    assert (turns > 0).any() and (turns < 0).any()


def test_every_pixel_in_exactly_one_face():
    mesh = adaptive_mesh()
    fmap = pixel_faces(mesh, mesh.height, mesh.width)
    assert fmap.min() >= 0
    # Independent point-in-polygon count (matplotlib) away from edges.
    from matplotlib.path import Path
    x, y = centres(mesh.height, mesh.width)
    pts = np.column_stack([x.ravel(), y.ravel()])
    hits = np.zeros(len(pts), int)
    for face in mesh.faces:
        hits += Path(mesh.positions[face]).contains_points(pts, radius=-1e-9)
    interior = hits == 1
    assert interior.mean() > 0.8
    owner = np.full(len(pts), -1)
    for fi, face in enumerate(mesh.faces):
        owner[Path(mesh.positions[face]).contains_points(pts, radius=-1e-9)] = fi
    np.testing.assert_array_equal(fmap.ravel()[interior], owner[interior])


def test_edge_pixels_agree_from_both_faces():
    # Node 6 and 1 at x = 20.5 put the edge (1, 6) through pixel centres of column 20.
    rng = np.random.default_rng(3)
    mesh = adaptive_mesh()
    mesh.colors[:] = rng.random(mesh.colors.shape)
    mesh.gradients[:] = rng.normal(scale=0.05, size=mesh.gradients.shape)
    pts = np.column_stack([np.full(10, 20.5), np.arange(10) + 0.5])
    left = cmv_interpolate(mesh.positions[mesh.faces[0]], mesh.colors[mesh.faces[0]],
                           mesh.gradients[mesh.faces[0]], pts)
    right = cmv_interpolate(mesh.positions[mesh.faces[1]], mesh.colors[mesh.faces[1]],
                            mesh.gradients[mesh.faces[1]], pts)
    np.testing.assert_allclose(left, right, rtol=0, atol=1e-12)
    img = render(mesh)
    np.testing.assert_allclose(img[0:10, 20], left, rtol=0, atol=1e-12)


def test_mv_interpolant_is_value_only():
    rng = np.random.default_rng(4)
    mesh = adaptive_mesh()
    mesh.interpolant = "mv"
    mesh.colors[:] = rng.random(mesh.colors.shape)
    mesh.gradients[:] = rng.normal(size=mesh.gradients.shape)  # must be ignored
    img = render(mesh)
    fmap = pixel_faces(mesh, mesh.height, mesh.width)
    x, y = centres(mesh.height, mesh.width)
    sel = fmap == 3
    w = mean_value_coordinates(mesh.positions[mesh.faces[3]], np.column_stack([x[sel], y[sel]]))
    np.testing.assert_allclose(img[sel], w @ mesh.colors[mesh.faces[3]], atol=1e-12)


def test_output_size_options():
    mesh = adaptive_mesh()
    assert output_size(mesh) == (30, 40)
    assert output_size(mesh, width=100) == (75, 100)
    assert output_size(mesh, scale=0.5) == (15, 20)
    for bad in [dict(scale=0), dict(scale=-1), dict(scale=float("nan")), dict(width=0),
                dict(scale=2, width=10)]:
        with pytest.raises(ValueError):
            output_size(mesh, **bad)


def test_wireframe_marks_edges_and_keeps_size():
    mesh = adaptive_mesh()
    img = np.full((30, 40, 3), 0.5)
    out = draw_wireframe(img, mesh)
    assert out.shape == img.shape
    # The vertical border-free edge (1, 6) at x = 20.5 is drawn: magenta there.
    assert out[5, 20, 1] < 0.4 and out[5, 20, 0] > 0.6
    # Far from every edge nothing changes.
    assert np.allclose(out[25, 30], 0.5)


@pytest.mark.parametrize("interpolant", ["cmv", "mv", "wachspress"])
def test_render_is_deterministic_and_thread_count_independent(interpolant):
    # 1 thread against 2, byte for byte: with 48 faces both threads get work.
    mesh = random_data(jittered_mesh(interpolant, 64, 48, 6, 8), seed=5)
    one, two = at_one_and_two_threads(lambda: render(mesh, scale=1.7))
    assert one.tobytes() == two.tobytes()
    assert render(mesh, scale=1.7).tobytes() == one.tobytes()


MESHES = {"adaptive": lambda interpolant: adaptive_mesh(), "jittered": jittered_mesh}


@pytest.mark.parametrize("size, shape", [(dict(), (30, 40)), (dict(scale=2.5), (75, 100)),
                                         (dict(scale=0.37), (11, 15)), (dict(width=57), (43, 57))],
                         ids=["scale-1", "scale-2.5", "scale-0.37", "width-57"])
@pytest.mark.parametrize("name, interpolant", [("adaptive", "cmv"), ("adaptive", "mv"),
                                               ("jittered", "cmv"), ("jittered", "mv"),
                                               ("jittered", "wachspress")])
def test_pixel_equals_interpolant_of_its_winding_number_face(name, interpolant, size, shape):
    # Random node data, so every face interpolates differently and a pixel
    # evaluated in the wrong face, or at the wrong point, shows.  Each pixel
    # centre ((c + 0.5) / sx, (r + 0.5) / sy), sx = W_out / W and sy = H_out / H,
    # is given to the face whose winding number around it is not zero;
    # centres within 1e-9 of an edge may go to either face (the interpolants
    # agree there: at scale 1, column 20 of the adaptive mesh lies on edge 1-6).
    # The adaptive mesh has non-convex faces, so no Wachspress there.
    mesh = MESHES[name](interpolant)
    mesh.interpolant = interpolant
    random_data(mesh, seed=12)
    img = render_points(mesh, **size)  # below scale 1, render() area-averages these samples
    assert img.shape == shape + (3,)
    h, w = shape
    x, y = centres(h, w, w / mesh.width, h / mesh.height)
    pts = np.column_stack([x.ravel(), y.ravel()])
    got = img.reshape(-1, 3)
    checked = np.zeros(len(pts), bool)
    for face in mesh.faces:
        poly = mesh.positions[face]
        inside = winding_numbers(poly, pts) != 0
        on_edge = boundary_distance(poly, pts) <= 1e-9
        sel = inside & ~on_edge
        assert not checked[sel].any(), "a pixel centre inside two faces"
        np.testing.assert_allclose(got[sel], interpolant_values(mesh, face, pts[sel]),
                                   rtol=0, atol=1e-12)
        checked |= sel
        if on_edge.any():
            np.testing.assert_allclose(got[on_edge], interpolant_values(mesh, face, pts[on_edge]),
                                       rtol=0, atol=1e-9)
            checked |= on_edge
    assert checked.all()


def test_wachspress_render_is_bilinear_on_a_regular_grid():
    # Wachspress coordinates of a rectangle are the bilinear ones.
    rng = np.random.default_rng(6)
    mesh = GradientMesh.regular(30, 20, 2, 3, CH, interpolant="wachspress")
    mesh.colors[:] = rng.random(mesh.colors.shape)
    img = render(mesh)
    grid = mesh.colors.reshape(3, 4, 3)  # nodes row by row: (rows + 1, cols + 1)
    x, y = centres(20, 30)
    u, v = x / 10.0, y / 10.0
    j, i = np.floor(u).astype(int), np.floor(v).astype(int)
    s, t = (u - j)[..., None], (v - i)[..., None]
    ref = ((1 - s) * (1 - t) * grid[i, j] + s * (1 - t) * grid[i, j + 1]
           + (1 - s) * t * grid[i + 1, j] + s * t * grid[i + 1, j + 1])
    np.testing.assert_allclose(img, ref, rtol=0, atol=1e-12)


def _even_odd_pixels(xs, ys, sx, sy, height, width):
    """Reference scanline rule in numpy: a centre is inside when an odd number
    of the row's half-open edge crossings lie at or left of it."""
    n = len(xs)
    rows, cols = np.mgrid[0:height, 0:width]
    cx, cy = (cols + 0.5) / sx, (rows + 0.5) / sy
    count = np.zeros((height, width), np.int64)
    for i in range(n):
        j = (i + 1) % n
        (ay, ax), (by, bx) = sorted([(ys[i], xs[i]), (ys[j], xs[j])])
        if ay == by:
            continue
        on_row = (ay <= cy) & (cy < by)
        x = ax + (cy - ay) * (bx - ax) / (by - ay)
        count += on_row & (x <= cx)
    return np.flatnonzero(count % 2 == 1)


@pytest.mark.parametrize("seed", range(6))
def test_scanline_pixels_of_star_polygons_match_even_odd_reference(seed):
    # Stars cross each row up to 2 * spikes times, in no order: the crossing
    # sort is exercised on long, unsorted lists.
    from gradmesh._scan import polygon_pixels

    rng = np.random.default_rng(seed)
    spikes = int(rng.integers(5, 12))
    t = np.linspace(0, 2 * np.pi, 2 * spikes, endpoint=False) + rng.uniform(0, 1)
    r = np.where(np.arange(2 * spikes) % 2 == 0, 19.0, 6.0) * rng.uniform(0.8, 1.2, 2 * spikes)
    xs, ys = 20.3 + r * np.cos(t), 20.7 + r * np.sin(t)
    sx, sy = rng.uniform(0.6, 1.8, 2)
    h, w = 50, 45
    got = polygon_pixels(xs, ys, sx, sy, h, w)
    assert np.array_equal(np.sort(got), _even_odd_pixels(xs, ys, sx, sy, h, w))
    assert len(got) > 100
