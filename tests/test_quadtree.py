"""Quadtree start meshes: the cubic residual against numpy's lstsq, the tree
against a recursive reference (split, then 2:1 balance), the mesh's
conformity at hanging nodes and its continuity, and fit_quadtree against
fit_regular where both give the same mesh."""

import numpy as np
import pytest

from gradmesh import quadtree as Q
from gradmesh.coords import cmv_interpolate
from gradmesh.fit import fit_quadtree, fit_regular, grid_shape, quadtree_lattice
from gradmesh.mesh import GradientMesh
from gradmesh.raster import render

CH = ("R", "G", "B")


def numpy_residual(img, rows, cols, i, j):
    """The cubic residual of cell (i, j), pixels selected by their centres."""
    height, width, k = img.shape
    y0, y1 = height * i / rows, height * (i + 1) / rows
    x0, x1 = width * j / cols, width * (j + 1) / cols
    yy, xx = np.mgrid[0:height, 0:width] + 0.5
    inside = (xx >= x0) & (xx < x1) & (yy >= y0) & (yy < y1)
    n = int(inside.sum())
    u = (xx[inside] - 0.5 * (x0 + x1)) / (0.5 * (x1 - x0))
    v = (yy[inside] - 0.5 * (y0 + y1)) / (0.5 * (y1 - y0))
    A = np.stack([u ** a * v ** b for d in range(4) for a, b in
                  [(d - e, e) for e in range(d + 1)]], axis=1)
    F = img[inside].astype(np.float64)
    rank = np.linalg.matrix_rank(A)
    if n <= rank:
        return 0.0
    coef = np.linalg.lstsq(A, F, rcond=None)[0]
    return float(np.sqrt(((F - A @ coef) ** 2).sum() / (k * (n - rank))))


@pytest.mark.parametrize("shape,grid", [((37, 29, 3), (3, 4)), ((64, 64, 1), (8, 8)),
                                        ((20, 33, 2), (5, 2)),
                                        ((40, 64, 3), (20, 4)),   # 2 rows: rank 7
                                        ((30, 64, 1), (10, 4))])  # 3 rows: rank 9
def test_cubic_residuals_match_numpy(shape, grid):
    img = np.random.default_rng(3).random(shape)
    got = Q.cubic_residuals(img, *grid)
    want = np.array([[numpy_residual(img, *grid, i, j) for j in range(grid[1])]
                     for i in range(grid[0])])
    np.testing.assert_allclose(got, want, rtol=1e-9, atol=1e-13)


def test_cubic_residual_vanishes_on_cubics_and_measures_noise():
    rng = np.random.default_rng(4)
    yy, xx = np.mgrid[0:96, 0:80] + 0.5
    x, y = xx / 80, yy / 96
    cubic = (0.3 + 0.2 * x - 0.4 * y + 0.5 * x * y - 0.3 * x ** 3 + 0.2 * x * y * y
             + 0.1 * y ** 3)[..., None]
    # The solver's diagonal shift (1e-12 of the largest) biases the fit by about that.
    assert Q.cubic_residuals(cubic, 3, 4).max() < 1e-11
    noisy = cubic + rng.normal(scale=0.01, size=cubic.shape)
    # Unbiased: the residual of pure noise is its standard deviation.
    np.testing.assert_allclose(Q.cubic_residuals(noisy, 1, 1), 0.01, rtol=0.05)


# ------------------------------------------------------------------ tree

def reference_depths(residuals, tol, levels):
    """Recursive split of every coarse cell, then 2:1 balance by splitting
    one offending leaf at a time (a set of leaves (level, i, j))."""
    rows0, cols0 = residuals[0].shape
    leaves = set()

    def split(level, i, j):
        if level < levels and residuals[level][i, j] > tol:
            for di in (0, 1):
                for dj in (0, 1):
                    split(level + 1, 2 * i + di, 2 * j + dj)
        else:
            leaves.add((level, i, j))
    for i in range(rows0):
        for j in range(cols0):
            split(0, i, j)

    def paint():
        d = np.zeros((rows0 << levels, cols0 << levels), np.int8)
        for level, i, j in leaves:
            s = 1 << (levels - level)
            d[i * s:(i + 1) * s, j * s:(j + 1) * s] = level
        return d
    while True:
        d = paint()
        bad = None
        for level, i, j in sorted(leaves):
            s = 1 << (levels - level)
            r0, c0 = i * s, j * s
            ring = []
            if r0 > 0:
                ring.append(d[r0 - 1, c0:c0 + s])
            if r0 + s < d.shape[0]:
                ring.append(d[r0 + s, c0:c0 + s])
            if c0 > 0:
                ring.append(d[r0:r0 + s, c0 - 1])
            if c0 + s < d.shape[1]:
                ring.append(d[r0:r0 + s, c0 + s])
            if max((int(r.max()) for r in ring), default=0) > level + 1:
                bad = (level, i, j)
                break
        if bad is None:
            return d
        leaves.remove(bad)
        level, i, j = bad
        leaves.update((level + 1, 2 * i + di, 2 * j + dj) for di in (0, 1) for dj in (0, 1))


@pytest.mark.parametrize("seed", range(6))
def test_leaf_depths_match_recursive_reference(seed):
    rng = np.random.default_rng(seed)
    levels = int(rng.integers(1, 5))
    rows0, cols0 = (int(v) for v in rng.integers(1, 4, size=2))
    # Sparse large residuals: deep isolated leaves, which balance must ripple out.
    res = [np.where(rng.random((rows0 << lv, cols0 << lv)) < 0.3, 10.0, 0.0)
           for lv in range(levels)]
    got = Q.leaf_depths(res, 1.0, levels, (rows0, cols0))
    np.testing.assert_array_equal(got, reference_depths(res, 1.0, levels))
    # Balance, checked directly.
    assert np.abs(np.diff(got.astype(int), axis=0)).max(initial=0) <= 1
    assert np.abs(np.diff(got.astype(int), axis=1)).max(initial=0) <= 1


def quadtree_case(seed=0, levels=3, shape=(70, 90)):
    rng = np.random.default_rng(seed)
    rows0, cols0 = 2, 3
    res = [rng.random((rows0 << lv, cols0 << lv)) for lv in range(levels)]
    depth = Q.leaf_depths(res, 0.6, levels, (rows0, cols0))
    return Q.quadtree_mesh(shape[1], shape[0], depth, levels, CH), depth


@pytest.mark.parametrize("seed", range(4))
def test_mesh_passes_the_full_validation(seed):
    # quadtree_mesh skips the face and edge rules, as GradientMesh.regular does.
    mesh, _ = quadtree_case(seed)
    mesh.validate()
    again = GradientMesh(mesh.positions, mesh.faces, width=mesh.width, height=mesh.height,
                         channels=mesh.channels)
    assert [list(f) for f in again.faces] == [list(f) for f in mesh.faces]


def test_mesh_tiles_the_image_and_is_conforming():
    mesh, depth = quadtree_case()
    assert mesh.face_areas().sum() == pytest.approx(90 * 70, rel=1e-12)
    sizes = [len(f) for f in mesh.faces]
    assert min(sizes) == 4 and max(sizes) <= 8 and max(sizes) > 4
    # Every node on a face's boundary is one of its corners (no T-junction
    # hidden in an edge): test every node against every edge of every face.
    pos = mesh.positions
    for f in mesh.faces:
        p, q = pos[f], pos[np.roll(f, -1)]
        for a, b in zip(p, q):
            d = b - a
            t = ((pos - a) @ d) / (d @ d)
            off = np.abs((pos[:, 0] - a[0]) * d[1] - (pos[:, 1] - a[1]) * d[0])
            on = (t > 1e-9) & (t < 1 - 1e-9) & (off < 1e-9 * np.hypot(*d))
            assert not on.any()
    # Nodes are exactly the corners of leaves, lattice-numbered.
    leaves, used = Q.lattice_nodes(depth, 3)
    assert mesh.n_nodes == used.sum() and mesh.n_faces == len(leaves)


def test_interpolant_is_continuous_across_hanging_nodes():
    mesh, _ = quadtree_case(seed=1)
    rng = np.random.default_rng(5)
    mesh.colors = rng.random((mesh.n_nodes, 3))
    mesh.gradients = rng.normal(scale=0.05, size=(mesh.n_nodes, 3, 2))
    pos = mesh.positions
    checked = 0
    big = [f for f in mesh.faces if len(f) > 4]
    for f in big:
        for a, b in zip(f, np.roll(f, -1)):
            # The other face on edge a-b.
            other = [g for g in mesh.faces if g is not f and a in g and b in g]
            if not other:
                continue
            g = other[0]
            mid, d = 0.5 * (pos[a] + pos[b]), pos[b] - pos[a]
            n = np.array([d[1], -d[0]]) / np.hypot(*d) * 1e-7
            ff = np.asarray(f)
            gg = np.asarray(g)
            va = cmv_interpolate(pos[ff], mesh.colors[ff], mesh.gradients[ff],
                                 [mid + n, mid - n])
            vb = cmv_interpolate(pos[gg], mesh.colors[gg], mesh.gradients[gg],
                                 [mid + n, mid - n])
            # Whichever side is inside each face, both agree to O(1e-7).
            assert np.abs(va - vb).max() < 1e-5
            checked += 1
    assert checked > 10


def test_fit_quadtree_with_every_cell_split_is_the_regular_fit():
    rng = np.random.default_rng(6)
    img = rng.random((64, 48, 3)).astype(np.float32)
    q = fit_quadtree(img, cell=4, tol=0.0, levels=2)
    r = fit_regular(img, cell=4)
    assert grid_shape(64, 48, 4) == (16, 12)
    np.testing.assert_array_equal(q.positions, r.positions)
    assert sorted(map(tuple, q.faces)) == sorted(map(tuple, r.faces))
    np.testing.assert_allclose(q.colors, r.colors, atol=1e-8)
    np.testing.assert_allclose(q.gradients, r.gradients, atol=1e-8)


def test_fit_quadtree_keeps_smooth_regions_coarse():
    yy, xx = np.mgrid[0:128, 0:128] + 0.5
    img = np.stack([xx / 128, (yy / 128) ** 2, 0.5 + 0 * xx], -1)
    img[40:60, 70:90] = 1.0  # one sharp square
    m = fit_quadtree(img, cell=4, tol=2.0, levels=3)
    sides = [np.ptp(m.positions[f][:, 0]) for f in m.faces]
    assert max(sides) == 32 and min(sides) == 4
    assert m.n_nodes < 0.4 * 33 * 33
    assert np.abs(render(m) - img)[:30, :30].max() < 2e-3


def test_fit_quadtree_respects_the_node_budget():
    img = np.random.default_rng(7).random((128, 128, 3))
    free = fit_quadtree(img, cell=4, tol=1.0, levels=3)
    capped = fit_quadtree(img, cell=4, tol=1.0, levels=3, max_nodes=400)
    assert free.n_nodes > 400 >= capped.n_nodes > 100
    again = fit_quadtree(img, cell=4, tol=1.0, levels=3, max_nodes=400)
    np.testing.assert_array_equal(again.colors, capped.colors)


@pytest.mark.parametrize("kwargs,match", [
    (dict(cell=1.5), "cell"), (dict(cell=float("nan")), "cell"), (dict(tol=-1), "tol"),
    (dict(tol=float("inf")), "tol"), (dict(levels=9), "levels"), (dict(levels=1.5), "levels"),
    (dict(max_nodes=3), "max_nodes"), (dict(max_nodes=True), "max_nodes"),
    (dict(reg=-1), "reg")])
def test_fit_quadtree_rejects_bad_arguments(kwargs, match):
    with pytest.raises(ValueError, match=match):
        fit_quadtree(np.zeros((32, 32, 3)), **kwargs)


@pytest.mark.parametrize("h,w", [(1, 1), (2, 3), (3, 9)])
def test_tiny_images_get_one_level(h, w):
    m = fit_quadtree(np.full((h, w, 1), 0.5), cell=2, tol=1.0, channels=("Y",),
                     max_nodes=4)
    assert m.n_faces >= 1 and np.isfinite(m.colors).all()
    np.testing.assert_allclose(render(m), 0.5, atol=1e-6)


def test_small_image_uses_fewer_levels():
    m = fit_quadtree(np.random.default_rng(8).random((10, 12, 1)), cell=2, tol=0, levels=4,
                     channels=("Y",))
    assert isinstance(m, GradientMesh) and m.n_faces == 4 * 8  # levels 2: 1 x 2 coarse cells of 8 px, split twice


def test_pipeline_start_mesh_kinds():
    from gradmesh.pipeline import VectorizeOptions, start_mesh

    img = np.random.default_rng(9).random((64, 80, 3)).astype(np.float32)
    with pytest.raises(ValueError, match="start"):
        VectorizeOptions(4.0, 8.0, start="tree")
    q, cell = start_mesh(img, VectorizeOptions(4.0, 8.0, max_start_nodes=120, start="quadtree"))
    want = fit_quadtree(img, cell=4.0, tol=8.0, max_nodes=120)
    assert cell == 4.0 and q.n_nodes <= 120
    assert q.colors.tobytes() == want.colors.tobytes()
    # A grid overrides the quadtree; a grid start grows its cell to the budget.
    g, _ = start_mesh(img, VectorizeOptions(4.0, 8.0, grid=(3, 5), start="quadtree"))
    assert g.n_nodes == 4 * 6
    g, cell = start_mesh(img, VectorizeOptions(4.0, 8.0, max_start_nodes=120))
    assert cell > 4.0 and g.n_nodes <= 120


def test_a_tight_budget_on_a_large_image_adds_levels():
    # 512 x 384 at cell 4: 3 levels give a 32 px coarse grid of 17 x 13 = 221 nodes, more
    # than a quarter of 600; a fourth level (64 px: 9 x 7 = 63) leaves room to split.
    img = np.random.default_rng(12).random((384, 512, 1))
    m = fit_quadtree(img, cell=4, tol=1e9, levels=3, max_nodes=600, channels=("Y",))
    sides = {float(np.ptp(m.positions[f][:, 0])) for f in m.faces}
    assert sides == {64.0} and m.n_nodes == 63


def test_budget_holds_on_an_elongated_image_and_from_tol_zero():
    # 24 x 2000 at cell 4: the short side allows 2 levels (16 px coarse cells: 2 x 125 cells,
    # 378 nodes), over a budget of 100; the coarse cells then grow as a grid's would.
    img = np.random.default_rng(13).random((24, 2000, 1))
    m = fit_quadtree(img, cell=4, tol=0.0, max_nodes=100, channels=("Y",))
    assert 50 < m.n_nodes <= 100
    # tol = 0 with a budget: the bisection starts from 0.
    img = np.random.default_rng(14).random((96, 96, 3))
    m = fit_quadtree(img, cell=4, tol=0.0, max_nodes=150)
    assert 100 < m.n_nodes <= 150


@pytest.mark.parametrize("h,w,cell", [(100, 100, 16.0), (37, 91, 3.0), (512, 384, 4.0)])
def test_lattice_bounds_the_node_count(h, w, cell):
    # The memory estimate's premise: no quadtree has more nodes than its full lattice, and
    # tol = 0 on noise (every cell of more pixels than its cubic's rank is split) reaches it.
    rows0, cols0, levels = quadtree_lattice(h, w, cell, 3)
    img = np.random.default_rng(15).random((h, w, 1))
    m = fit_quadtree(img, cell=cell, tol=0.0, channels=("Y",))
    full = ((rows0 << levels) + 1) * ((cols0 << levels) + 1)
    assert m.n_nodes <= full
    if min(h / (rows0 << levels), w / (cols0 << levels)) * 2 >= 4:  # splittable cells
        assert m.n_nodes == full
