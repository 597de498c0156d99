"""Cage deformation: exactness, boundary, continuity, Warren FFD, images, meshes, kernels."""

import numpy as np
import pytest
from matplotlib.path import Path

from gradmesh.deform import _kernels as K
from gradmesh.deform import Cage, check_pair
from gradmesh.coords import cmv_coordinates, mean_value_coordinates
from gradmesh.deform import (deform_image, deform_mesh, deform_points, intermediate_image,
                             map_jacobian)
from gradmesh.mesh import GradientMesh

# A three-cell network with a non-convex cell, a degree-3 vertex (1, 4),
# a straight degree-2 vertex (7) and a clockwise cell (2).
VERTS = np.array([(40.0, 40.0), (200.0, 40.0), (360.0, 40.0), (360.0, 260.0), (200.0, 260.0),
                  (40.0, 260.0), (120.0, 150.0), (280.0, 150.0), (200.0, 380.0), (120.0, 40.0)])
CELLS = [[0, 9, 1, 4, 6, 5], [1, 2, 7, 3, 4], [4, 3, 8]]
CELLS[2] = CELLS[2][::-1]  # clockwise on purpose
A = np.array([[1.1, 0.3], [-0.2, 0.9]])
B = np.array([5.0, -7.0])


def network(verts=VERTS, handles=None):
    return Cage("network", verts, CELLS, handles or {})


REST = network()
# Interior and shared vertices move; handles bend a shared edge and an outer one.
MOVED = VERTS.copy()
MOVED[[1, 4, 6, 7, 8]] += [(25.0, 10.0), (-30.0, 5.0), (10.0, -15.0), (15.0, 20.0), (20.0, 10.0)]
HANDLES = {(1, 4): ((200.0, 120.0), (150.0, 190.0)), (2, 7): ((390.0, 80.0), (330.0, 110.0))}
DEFORMED = network(MOVED)
CURVED = network(MOVED, HANDLES)


def region(cage, pts, margin):
    """(inside, outside): points in some cell, resp. in none, at least ``margin`` from
    every cell edge (matplotlib's inside test and numpy distances, independent of ours)."""
    return polygons_region([cage.vertices[list(c)] for c in cage.cells], pts, margin)


def polygons_region(polys, pts, margin):
    inside = np.zeros(len(pts), bool)
    dist = np.full(len(pts), np.inf)
    for poly in polys:
        inside |= Path(poly).contains_points(pts)
        for pa, pb in zip(poly, np.roll(poly, -1, axis=0)):
            t = np.clip(((pts - pa) @ (pb - pa)) / ((pb - pa) @ (pb - pa)), 0, 1)
            dist = np.minimum(dist, np.linalg.norm(pts - pa - t[:, None] * (pb - pa), axis=1))
    far = dist > margin
    return inside & far, ~inside & far


def inside_points(cage, count=400, seed=0):
    """Random points inside the cells, at least 1e-3 from their edges."""
    rng = np.random.default_rng(seed)
    lo, hi = cage.vertices.min(axis=0), cage.vertices.max(axis=0)
    pts = rng.uniform(lo, hi, (count * 4, 2))
    return pts[region(cage, pts, 1e-3)[0]][:count]


def edge_points(cage, a, b, ts):
    return cage.vertices[a] + ts[:, None] * (cage.vertices[b] - cage.vertices[a])


def bezier_ref(p0, p1, p2, p3, t):
    t = t[:, None]
    return ((1 - t) ** 3 * p0 + 3 * (1 - t) ** 2 * t * p1 + 3 * (1 - t) * t ** 2 * p2
            + t ** 3 * p3)


# ---------------------------------------------------------------- exactness


@pytest.mark.parametrize("interp", ["cmv", "mv"])
def test_identity(interp):
    pts = inside_points(REST)
    out = deform_points(pts, REST, REST, interp)
    assert np.abs(out - pts).max() <= 1e-9


@pytest.mark.parametrize("interp", ["cmv", "mv"])
def test_affine(interp):
    pts = inside_points(REST, seed=1)
    moved = network(VERTS @ A.T + B)
    out = deform_points(pts, REST, moved, interp)
    assert np.abs(out - (pts @ A.T + B)).max() <= 1e-9


def test_affine_jacobian():
    pts = inside_points(REST, count=50, seed=2)
    jac = map_jacobian(pts, REST, network(VERTS @ A.T + B))
    assert np.abs(jac - A).max() <= 1e-6


# ---------------------------------------------------------------- boundary


def test_straight_edges_map_onto_deformed_edges():
    ts = np.linspace(0.03, 0.97, 17)
    for cell in CELLS:
        for k, a in enumerate(cell):
            b = cell[(k + 1) % len(cell)]
            out = deform_points(edge_points(REST, a, b, ts), REST, DEFORMED)
            assert np.abs(out - edge_points(DEFORMED, a, b, ts)).max() <= 1e-9, (a, b)


def test_curved_edges_map_onto_bezier_curves():
    ts = np.linspace(0.03, 0.97, 17)
    for (a, b), (h0, h1) in HANDLES.items():
        out = deform_points(edge_points(REST, a, b, ts), REST, CURVED)
        ref = bezier_ref(MOVED[a], np.array(h0), np.array(h1), MOVED[b], ts)
        assert np.abs(out - ref).max() <= 1e-9, (a, b)


# ---------------------------------------------------------------- continuity


def side_jacobian(p, t, n, cage, interp, h=1e-3):
    """Jacobian at edge points ``p`` seen from the side ``n`` points to, by one-sided
    second-order differences (every sample on that side or on the edge)."""
    f = lambda q: deform_points(q, REST, cage, interp)  # noqa: E731
    f0, f1, f2 = f(p), f(p + h * n), f(p + 2 * h * n)
    dn = (-3 * f0 + 4 * f1 - f2) / (2 * h)
    dt1 = (f(p + h * n + h * t) - f(p + h * n - h * t)) / (2 * h)
    dt2 = (f(p + 2 * h * n + h * t) - f(p + 2 * h * n - h * t)) / (2 * h)
    dt = 2 * dt1 - dt2  # linear extrapolation to the edge
    # Columns d/dx, d/dy from the derivatives along t and n (t, n orthonormal).
    return np.einsum("mi,j->mij", dt, t) + np.einsum("mi,j->mij", dn, n)


def shared_edge_jump(cage, interp, a=1, b=4, h=1e-3):
    """Largest difference of the Jacobians on either side of shared edge a-b, from t = 0.01
    to 0.99 along it (both ends are degree-3 vertices), differences of step ``h``."""
    ts = np.linspace(0.01, 0.99, 25)
    p = edge_points(REST, a, b, ts)
    e = REST.vertices[b] - REST.vertices[a]
    t = e / np.linalg.norm(e)
    n = np.array([-t[1], t[0]])
    return np.abs(side_jacobian(p, t, n, cage, interp, h)
                  - side_jacobian(p, t, -n, cage, interp, h)).max()


@pytest.mark.parametrize("cage", [DEFORMED, CURVED], ids=["straight", "curved"])
def test_cmv_is_c1_across_shared_edges(cage):
    # Measured 1e-8 to 1.7e-8 at step 1e-4 (the differences' truncation error, 1e-6
    # at step 1e-3 near the vertices, would hide jumps that small).
    for a, b in ((1, 4), (4, 3)):
        assert shared_edge_jump(cage, "cmv", a, b, h=1e-4) <= 1e-6


def test_mv_jumps_across_shared_edges():
    # The seam of the paper's Figure 5 (b): MV's Jacobian is discontinuous.
    assert shared_edge_jump(DEFORMED, "mv") > 0.05


# ---------------------------------------------------------------- Warren FFD

CTRL = np.array([(100.0, 60.0), (220.0, 50.0), (300.0, 140.0), (250.0, 250.0), (120.0, 240.0),
                 (60.0, 150.0)])


def bspline_ref(ctrl, seg, t):
    """Uniform periodic quadratic B-spline segment ``seg`` at ``t``."""
    p0, p1, p2 = ctrl[seg % len(ctrl)], ctrl[(seg + 1) % len(ctrl)], ctrl[(seg + 2) % len(ctrl)]
    t = t[:, None]
    return 0.5 * (1 - t) ** 2 * p0 + (0.5 + t - t * t) * p1 + 0.5 * t * t * p2


def spline_inside(count=200, seed=3):
    rng = np.random.default_rng(seed)
    pts = rng.uniform(CTRL.min(axis=0), CTRL.max(axis=0), (count * 3, 2))
    outline = np.concatenate([bspline_ref(CTRL, s, np.arange(40) / 40) for s in range(6)])
    return pts[polygons_region([outline], pts, 1.0)[0]][:count]


def test_warren_identity_and_affine():
    rest = Cage("bspline", CTRL)
    pts = spline_inside()
    assert np.abs(deform_points(pts, rest, rest) - pts).max() <= 1e-9
    out = deform_points(pts, rest, Cage("bspline", CTRL @ A.T + B))
    assert np.abs(out - (pts @ A.T + B)).max() <= 1e-9


def test_warren_boundary_maps_onto_deformed_spline():
    rest = Cage("bspline", CTRL)
    moved = CTRL + np.array([(10, -5), (0, 15), (-20, 0), (5, 10), (0, 0), (15, 5)], float)
    ts = np.linspace(0.05, 0.95, 7)
    for s in range(len(CTRL)):
        out = deform_points(bspline_ref(CTRL, s, ts), rest, Cage("bspline", moved))
        assert np.abs(out - bspline_ref(moved, s, ts)).max() <= 1e-9


# ---------------------------------------------------------------- images


def checker(h=300, w=400, k=3):
    r, c = np.mgrid[0:h, 0:w]
    base = (0.2 + 0.6 * ((r // 16 + c // 16) % 2) + 0.1 * np.sin(r / 7.0)).astype(np.float32)
    return np.repeat(base[..., None], k, axis=2)


def pixel_region(cage, h, w, margin):
    """(inside, outside) pixel masks, ``margin`` pixels clear of the cell edges."""
    ys, xs = np.mgrid[0:h, 0:w] + 0.5
    inside, outside = region(cage, np.column_stack([xs.ravel(), ys.ravel()]), margin)
    return inside.reshape(h, w), outside.reshape(h, w)


def test_identity_image_is_unchanged_inside_and_background_outside():
    img = checker()
    out = deform_image(img, REST, REST, background=(0.5, 0.25, 1.0))
    inside, outside = pixel_region(REST, *img.shape[:2], margin=1.0)
    assert np.abs(out[inside] - img[inside]).max() <= 1e-5
    assert np.all(out[outside] == np.float32([0.5, 0.25, 1.0]))


def test_affine_image_matches_direct_resampling():
    import cv2

    img = checker()
    moved = network(VERTS @ (0.8 * np.eye(2)).T + [30.0, 20.0])
    out = deform_image(img, REST, moved)
    # Output pixel y comes from x = (y - b) / 0.8; cv2 pixel index = centre - 0.5.
    ys, xs = np.mgrid[0:300, 0:400] + 0.5
    mapx = ((xs - 30.0) / 0.8 - 0.5).astype(np.float32)
    mapy = ((ys - 20.0) / 0.8 - 0.5).astype(np.float32)
    ref = cv2.remap(img, mapx, mapy, cv2.INTER_LINEAR)
    inside = pixel_region(moved, 300, 400, margin=1.0)[0]
    assert np.abs(out[inside] - ref[inside]).max() <= 1e-3


def test_rgba_outside_is_transparent():
    img = checker(k=4)
    img[..., 3] = 1.0
    out = deform_image(img, REST, DEFORMED, background=1.0)
    inside, outside = pixel_region(DEFORMED, 300, 400, margin=2.0)
    assert np.all(out[outside] == 0)
    assert np.allclose(out[inside, 3], 1.0, atol=1e-6)


def test_grid_step_changes_the_image_by_little():
    img = checker()
    fine = deform_image(img, REST, CURVED, grid_step=0.5)
    coarse = deform_image(img, REST, CURVED)
    inside = pixel_region(CURVED, 300, 400, margin=3.0)[0]
    d = np.abs(fine[inside] - coarse[inside])
    # Sharp checker edges move a level by 0.6 per pixel of shift: the two
    # inverses differ by well under 0.1 pixel everywhere, 1e-3 on average.
    assert d.max() <= 0.1 and d.mean() <= 1e-3


def test_deform_image_is_deterministic():
    img = checker()
    a = deform_image(img, REST, CURVED)
    b = deform_image(img, REST, CURVED)
    assert a.tobytes() == b.tobytes()


def test_curved_rest_cage_through_straightened_cage():
    img = checker()
    rest = network(MOVED, HANDLES)
    # Identity on a curved cage: S(S^-1(y)) = y.
    out = deform_image(img, rest, rest)
    star = intermediate_image(img, rest)
    assert np.isfinite(star).all()
    ys, xs = np.mgrid[0:300, 0:400] + 0.5
    # Pixels well inside every straight and curved cell are unchanged.
    inside = pixel_region(rest, 300, 400, margin=25.0)[0]
    assert inside.sum() > 20000
    assert np.abs(out[inside] - img[inside]).max() <= 2e-2
    # The curved rest cage to its straightening gives back the intermediate image.
    flat = deform_image(img, rest, rest.straightened())
    inner = pixel_region(rest.straightened(), 300, 400, margin=2.0)[0]
    assert np.abs(flat[inner] - star[inner]).max() <= 1e-4


# ---------------------------------------------------------------- meshes


@pytest.fixture(scope="module")
def smooth_mesh():
    from gradmesh.fit import fit_regular
    from gradmesh.io import read_image
    import os

    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    img = read_image(os.path.join(root, "samples", "smooth.png")).pixels[:128, :128]
    return fit_regular(img, cell=8)


# A two-cell network over the whole 128x128 image; border vertices slide
# along their sides, the interior vertex moves freely.
MESH_CELLS = [[0, 1, 6, 4, 5], [1, 2, 3, 4, 6]]
MESH_REST = Cage("network", [(0, 0), (64, 0), (128, 0), (128, 128), (64, 128), (0, 128),
                             (64, 64)], MESH_CELLS)
MESH_MOVED = Cage("network", [(0, 0), (75, 0), (128, 0), (128, 128), (55, 128), (0, 128),
                              (70, 60)], MESH_CELLS)


def test_deformed_mesh_renders_like_deformed_render(smooth_mesh):
    from gradmesh.raster import render

    before = render(smooth_mesh)
    warped = deform_image(before, MESH_REST, MESH_MOVED)
    mesh2 = deform_mesh(smooth_mesh, MESH_REST, MESH_MOVED)
    after = render(mesh2)
    d = (after - warped)[2:-2, 2:-2]
    rms = np.sqrt(np.mean(d ** 2)) * 255
    assert rms <= 1.0  # the bound
    # Measured 0.0075; leaving the gradients as they are gives 0.10, J^T for
    # J^-1 0.17: this catches a wrong gradient transform.
    assert rms <= 0.05
    # The test can fail: the undeformed render is far from the warped one.
    assert np.sqrt(np.mean(((before - warped)[2:-2, 2:-2]) ** 2)) * 255 > 2.0
    assert np.array_equal(mesh2.colors, smooth_mesh.colors)


def test_mesh_gradients_follow_inverse_jacobian(smooth_mesh):
    # An affine map of the interior with a fixed border is not possible, so check
    # the rule at one node: g' = J^-T g.
    mesh2 = deform_mesh(smooth_mesh, MESH_REST, MESH_MOVED)
    p = smooth_mesh.positions[200]
    jac = map_jacobian(p[None], MESH_REST, MESH_MOVED)[0]
    assert np.allclose(mesh2.gradients[200] @ jac, smooth_mesh.gradients[200], atol=1e-9)


def test_mesh_fold_or_moving_border_is_an_error(smooth_mesh):
    bad = Cage("network", [(0, 0), (64, -10), (128, 0), (128, 128), (64, 128), (0, 128),
                           (64, 64)], MESH_CELLS)
    with pytest.raises(ValueError, match="not valid"):
        deform_mesh(smooth_mesh, MESH_REST, bad)
    small = network()
    with pytest.raises(ValueError, match="outside the cage"):
        deform_mesh(smooth_mesh, small, DEFORMED)


def test_mesh_fold_at_a_node_is_an_error():
    # Both handles at the interior vertex point back along the edges: a valid deformed
    # cage of unmoved vertices (check_pair passes), whose map reverses the vertical
    # direction at the vertex, where a mesh node sits.
    mesh = GradientMesh.regular(128, 128, 16, 16, ("R", "G", "B"))
    folded = Cage("network", MESH_REST.vertices, MESH_CELLS,
                  {(1, 6): ((64, 20), (72, 84)), (6, 4): ((56, 44), (64, 108))})
    check_pair(MESH_REST, folded)
    node = int(np.flatnonzero(np.all(mesh.positions == (64, 64), axis=1))[0])
    assert np.linalg.det(map_jacobian(mesh.positions[[node]], MESH_REST, folded))[0] < -0.5
    with pytest.raises(ValueError, match=rf"folds at mesh node {node} \(Jacobian determinant -"):
        deform_mesh(mesh, MESH_REST, folded)


# ---------------------------------------------------------------- kernels vs references


def flat_cells(cage):
    flat = np.concatenate([np.array(c) for c in cage.cells]).astype(np.int64)
    offsets = np.concatenate([[0], np.cumsum([len(c) for c in cage.cells])]).astype(np.int64)
    return flat, offsets


def test_locate_matches_matplotlib_and_brute_force_distance():
    rng = np.random.default_rng(5)
    pts = rng.uniform([0, 0], [420, 420], (3000, 2))
    flat, offsets = flat_cells(REST)
    cell = np.empty(len(pts), np.int64)
    dist = np.empty(len(pts))
    edist = np.empty(len(pts))
    K.locate(REST.vertices, flat, offsets, pts[:, 0].copy(), pts[:, 1].copy(), cell, dist, edist)
    for c, loop in enumerate(REST.cells):
        inside = Path(REST.vertices[list(loop)]).contains_points(pts)
        assert np.all(cell[inside] == c) and np.all(dist[inside] == 0)
    out = dist > 0
    segs = [(REST.vertices[a], REST.vertices[b]) for loop in REST.cells
            for a, b in zip(loop, np.roll(loop, -1))]
    ref = np.full(len(pts), np.inf)
    for a, b in segs:
        t = np.clip(((pts - a) @ (b - a)) / ((b - a) @ (b - a)), 0, 1)
        ref = np.minimum(ref, np.linalg.norm(pts - a - t[:, None] * (b - a), axis=1))
    assert np.allclose(dist[out], ref[out], rtol=1e-12, atol=1e-12)
    assert np.allclose(edist, ref, rtol=1e-12, atol=1e-12)


def test_cmv_and_mv_map_kernels_match_coordinates():
    rng = np.random.default_rng(6)
    poly = REST.vertices[CELLS[0]]
    pts = rng.uniform(poly.min(axis=0), poly.max(axis=0), (700, 2))
    data = rng.normal(size=(5, len(poly), 2))
    out = np.empty((len(pts), 2))
    K.cell_map(False, poly, data, pts[:, 0].copy(), pts[:, 1].copy(), out)
    c = cmv_coordinates(poly, pts)
    ref = (c.a @ data[0] + c.b_minus @ data[1] + c.b_plus @ data[2] + c.c_minus @ data[3]
           + c.c_plus @ data[4])
    assert np.allclose(out, ref, rtol=1e-12, atol=1e-10)
    K.cell_map(True, poly, data, pts[:, 0].copy(), pts[:, 1].copy(), out)
    assert np.allclose(out, mean_value_coordinates(poly, pts) @ data[0], rtol=1e-12, atol=1e-10)


def test_invert_grid_inverts_an_affine_grid_exactly():
    gh, gw = 60, 80
    gx, gy = np.meshgrid(10.5 + np.arange(gw), 20.5 + np.arange(gh))
    m = np.stack([gx, gy], axis=-1) @ A.T + B
    srcx = np.full((150, 150), np.nan)
    srcy = np.full((150, 150), np.nan)
    valid = np.ones((gh, gw), bool)
    deep = np.zeros((gh, gw), bool)
    deep[:, : gw // 2] = True
    check = np.full((150, 150), 7, np.uint8)
    K.invert_grid(m[..., 0].copy(), m[..., 1].copy(), valid, deep, 10.5, 20.5, 1.0, 7, srcx, srcy,
                  check)
    hit = np.isfinite(srcx)
    assert set(np.unique(check[hit])) == {0, 1} and np.all(check[~hit] == 7)
    assert hit.sum() > 3000
    r, c = np.nonzero(hit)
    y = np.column_stack([c + 0.5, r + 0.5])
    ref = (y - B) @ np.linalg.inv(A).T
    got = np.column_stack([srcx[hit], srcy[hit]])
    assert np.abs(got - ref).max() <= 1e-9
    # Every pixel centre mapped from the grid's interior is hit (no holes).
    ys, xs = np.mgrid[0:150, 0:150] + 0.5
    pre = (np.column_stack([xs.ravel(), ys.ravel()]) - B) @ np.linalg.inv(A).T
    want = ((pre[:, 0] > 11) & (pre[:, 0] < 9.5 + gw - 1) & (pre[:, 1] > 21)
            & (pre[:, 1] < 19.5 + gh - 1))
    assert np.all(hit.ravel()[want])


# ---------------------------------------------------------------- B-spline cages on images


def spline_region(ctrl, h, w, margin):
    """(inside, outside) pixel masks of the closed quadratic B-spline with control points
    ``ctrl``, ``margin`` pixels clear of the curve (matplotlib and scipy only: with the
    curve sampled every 0.3 px or closer, the distance to the nearest sample exceeds the
    distance to the curve, d, by at most 0.15^2 / (2 d), under 0.01 px from d = 1.2 px)."""
    from scipy.spatial import cKDTree

    outline = np.concatenate([bspline_ref(ctrl, s, np.arange(512) / 512)
                              for s in range(len(ctrl))])
    assert np.linalg.norm(np.diff(outline, axis=0), axis=1).max() < 0.3
    ys, xs = np.mgrid[0:h, 0:w] + 0.5
    pts = np.column_stack([xs.ravel(), ys.ravel()])
    inside = Path(outline).contains_points(pts)
    far = cKDTree(outline).query(pts)[0] > margin + 0.01
    return (inside & far).reshape(h, w), (~inside & far).reshape(h, w)


def test_bspline_cage_affine_image_matches_direct_resampling():
    import cv2

    img = checker()
    rest = Cage("bspline", CTRL)
    moved = Cage("bspline", CTRL @ A.T + B)
    out = deform_image(img, rest, moved, background=(0.5, 0.25, 1.0))
    # Output pixel centre y comes from x = A^-1 (y - B); cv2 pixel index = centre - 0.5.
    inv = np.linalg.inv(A)
    ys, xs = np.mgrid[0:300, 0:400] + 0.5
    mapx = (inv[0, 0] * (xs - B[0]) + inv[0, 1] * (ys - B[1]) - 0.5).astype(np.float32)
    mapy = (inv[1, 0] * (xs - B[0]) + inv[1, 1] * (ys - B[1]) - 0.5).astype(np.float32)
    ref = cv2.remap(img, mapx, mapy, cv2.INTER_LINEAR)
    inside, outside = spline_region(moved.vertices, 300, 400, margin=2.0)
    assert inside.sum() > 20000
    assert np.abs(out[inside] - ref[inside]).max() <= 1e-3
    assert np.all(out[outside] == np.float32([0.5, 0.25, 1.0]))


def test_bspline_cage_identity_image_is_unchanged():
    img = checker()
    rest = Cage("bspline", CTRL)
    out = deform_image(img, rest, rest)
    inside, outside = spline_region(CTRL, 300, 400, margin=2.0)
    assert np.abs(out[inside] - img[inside]).max() <= 1e-5
    assert np.all(out[outside] == 0)


def test_bspline_cage_json_round_trip(tmp_path):
    import json

    cage = Cage("bspline", CTRL @ A.T + B)
    cage.to_json(tmp_path / "c.json")
    back = Cage.from_json(tmp_path / "c.json")
    assert back.kind == "bspline" and np.array_equal(back.vertices, cage.vertices)
    assert back.cells == () and back.handles == {}
    data = json.loads((tmp_path / "c.json").read_text())
    assert set(data) == {"format", "version", "kind", "vertices"}
