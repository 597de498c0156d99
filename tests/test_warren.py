"""Warren coordinates for convex polytopes (Warren, Schaefer, Hirani, Desbrun, Section 2).

References are independent of the code under test: the paper's closed-form
weights typed in from Section 2.2, trilinear / triangle-times-interval
coordinates for tensor-product polytopes, the triangle-area (Meyer et al.)
form of Wachspress coordinates for polygons and facets, and Figure 3's fan
decomposition for non-simple vertices.  Vertex sets are typed in, and
results are compared in the typed vertex order.
"""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from gradmesh.coords import warren_coordinates

# Paper, Figure 2 left: triangular prism with a slanted top.
PRISM_N = np.array([[-1, 0, 0], [0, -1, 0], [1, 1, 0], [0, 0, -1], [1, 1, 1]], float)
PRISM_H = np.array([0, 0, 1, 0, 2], float)
PRISM_V = np.array([[0, 0, 0], [0, 1, 0], [1, 0, 0], [0, 0, 2], [0, 1, 1], [1, 0, 1]], float)

# Paper, Figure 2 right: square pyramid, apex (0, 0, 0) on four facets.
PYRAMID_N = np.array([[-1, 0, 0], [0, -1, 0], [1, 1, 0], [0, 0, -1], [-1, -1, 1]], float)
PYRAMID_H = np.array([0, 0, 1, 0, 0], float)
PYRAMID_V = np.array([[0, 0, 0], [0, 1, 0], [1, 0, 0], [0, 1, 1], [1, 0, 1]], float)

# Box [-1, 2] x [0, 1] x [0.5, 3], with normals of assorted lengths.
BOX_LO, BOX_HI = np.array([-1.0, 0.0, 0.5]), np.array([2.0, 1.0, 3.0])
BOX_N = np.array([[-2, 0, 0], [3, 0, 0], [0, -1, 0], [0, 0.5, 0], [0, 0, -1], [0, 0, 4]], float)
BOX_H = np.array([2, 6, 0, 0.5, -0.5, 12], float)
BOX_V = np.array(list(itertools.product(*zip(BOX_LO, BOX_HI))), float)

# |x| + |y| + |z| <= 1: every vertex lies on four facets.
OCTA_N = np.array(list(itertools.product([-1.0, 1.0], repeat=3)))
OCTA_H = np.ones(8)
OCTA_V = np.vstack([np.eye(3), -np.eye(3)])

# Icosahedron as the polar of the dodecahedron: n . x <= 1 over the
# dodecahedron's vertices; every vertex lies on five facets.
PHI = (1 + np.sqrt(5)) / 2
ICOSA_N = np.array(list(itertools.product([-1.0, 1.0], repeat=3))
                   + [q for a, b in itertools.product([-1.0, 1.0], repeat=2)
                      for q in [(0, a / PHI, b * PHI), (a / PHI, b * PHI, 0), (a * PHI, 0, b / PHI)]])
ICOSA_H = np.ones(20)
ICOSA_V = np.array([q for a, b in itertools.product([-1.0, 1.0], repeat=2)
                    for q in [(a * PHI, b, 0), (a, 0, b * PHI), (0, a * PHI, b)]]) / PHI ** 2

# Right prism: triangle T x [0, 1].
TRI = np.array([[0.0, 0.0], [2.0, 0.0], [0.5, 1.5]])

POLYTOPES = {
    "prism": (PRISM_N, PRISM_H, PRISM_V),
    "pyramid": (PYRAMID_N, PYRAMID_H, PYRAMID_V),
    "box": (BOX_N, BOX_H, BOX_V),
    "octahedron": (OCTA_N, OCTA_H, OCTA_V),
    "icosahedron": (ICOSA_N, ICOSA_H, ICOSA_V),
}


def polygon_halfspaces(poly):
    """Outward edge normals and offsets of a counter-clockwise polygon."""
    edge = np.roll(poly, -1, axis=0) - poly
    normals = np.column_stack([edge[:, 1], -edge[:, 0]])
    return normals, np.einsum("ij,ij->i", normals, poly)


def convex_polygon(seed, n=7):
    """Counter-clockwise points of an ellipse at jittered angles (convex position)."""
    rng = np.random.default_rng(seed)
    ang = 2 * np.pi * (np.arange(n) + rng.uniform(-0.3, 0.3, n)) / n
    return np.column_stack([1.5 + 2.0 * np.cos(ang), -0.5 + 0.8 * np.sin(ang)])


def right_prism():
    tn, th = polygon_halfspaces(TRI)
    normals = np.vstack([np.column_stack([tn, np.zeros(3)]), [[0, 0, -1], [0, 0, 1]]])
    verts = np.array([[*p, z] for z in (0.0, 1.0) for p in TRI])
    return normals, np.r_[th, 0.0, 1.0], verts


def inside(verts, m, seed):
    """Random convex combinations of the vertices: strictly inside a convex polytope."""
    rng = np.random.default_rng(seed)
    return rng.dirichlet(np.ones(len(verts)), size=m) @ verts


def in_order(vertices, coords, expected):
    """Columns of ``coords`` in the order of ``expected``; the vertex sets must agree."""
    assert vertices.shape == expected.shape
    dist = np.linalg.norm(vertices[None, :, :] - expected[:, None, :], axis=2)
    perm = np.argmin(dist, axis=1)
    assert np.all(dist[np.arange(len(expected)), perm] < 1e-12)
    assert len(set(perm)) == len(expected)
    return coords[:, perm]


def wachspress_2d(poly, x):
    """Wachspress coordinates of a CCW polygon from triangle areas (Meyer et al. 2002)."""
    def area(a, b, c):
        return 0.5 * ((b[..., 0] - a[..., 0]) * (c[..., 1] - a[..., 1])
                      - (b[..., 1] - a[..., 1]) * (c[..., 0] - a[..., 0]))
    prv, nxt = np.roll(poly, 1, axis=0), np.roll(poly, -1, axis=0)
    xx = x[:, None, :]
    w = area(prv, poly, nxt) / (area(xx, prv, poly) * area(xx, poly, nxt))
    return w / w.sum(axis=1, keepdims=True)


def ccw_in_plane(points3, normal):
    """2D coordinates of coplanar points in a plane basis, and their CCW order."""
    basis = np.linalg.svd(normal[None, :])[2][1:]
    flat = points3 @ basis.T
    c = flat.mean(axis=0)
    order = np.argsort(np.arctan2(flat[:, 1] - c[1], flat[:, 0] - c[0]))
    return flat, order


# --------------------------------------------------------------------------
# Vertices and the defining properties
# --------------------------------------------------------------------------


@pytest.mark.parametrize("name", sorted(POLYTOPES))
def test_vertex_set(name):
    normals, offsets, verts = POLYTOPES[name]
    vertices, coords = warren_coordinates(normals, offsets, inside(verts, 1, 0))
    in_order(vertices, coords, verts)


def test_vertex_order_is_lexicographic():
    vertices, _ = warren_coordinates(BOX_N[::-1], BOX_H[::-1], BOX_V.mean(axis=0))
    expected = np.array(sorted(tuple(v) for v in BOX_V))
    np.testing.assert_allclose(vertices, expected, atol=1e-12)


@pytest.mark.parametrize("name", sorted(POLYTOPES))
def test_linear_precision(name):
    normals, offsets, verts = POLYTOPES[name]
    x = inside(verts, 200, 1)
    vertices, coords = warren_coordinates(normals, offsets, x)
    np.testing.assert_allclose(coords @ vertices, x, atol=1e-13)


@pytest.mark.parametrize("name", sorted(POLYTOPES))
def test_partition_of_unity(name):
    normals, offsets, verts = POLYTOPES[name]
    _, coords = warren_coordinates(normals, offsets, inside(verts, 200, 2))
    np.testing.assert_allclose(coords.sum(axis=1), 1.0, atol=1e-14)


@pytest.mark.parametrize("name", sorted(POLYTOPES))
def test_positive_inside(name):
    normals, offsets, verts = POLYTOPES[name]
    _, coords = warren_coordinates(normals, offsets, inside(verts, 200, 3))
    assert np.all(coords > 0)


@pytest.mark.parametrize("dim", [2, 4])
def test_linear_precision_cross_polytope(dim):
    # Every vertex of the cross-polytope is non-simple for dim >= 3; in 4D
    # its dual facet is a cube, triangulated in 3D.
    normals = np.array(list(itertools.product([-1.0, 1.0], repeat=dim)))
    verts = np.vstack([np.eye(dim), -np.eye(dim)])
    x = inside(verts, 100, 4)
    vertices, coords = warren_coordinates(normals, np.ones(len(normals)), x)
    in_order(vertices, coords, verts)
    np.testing.assert_allclose(coords @ vertices, x, atol=1e-13)
    assert np.all(coords > 0)


# --------------------------------------------------------------------------
# Independent references
# --------------------------------------------------------------------------


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_polygon_is_wachspress(seed):
    poly = convex_polygon(seed)
    normals, offsets = polygon_halfspaces(poly)
    x = inside(poly, 100, seed)
    vertices, coords = warren_coordinates(normals, offsets, x)
    np.testing.assert_allclose(in_order(vertices, coords, poly), wachspress_2d(poly, x),
                               rtol=1e-12, atol=1e-15)


def test_box_is_trilinear():
    x = inside(BOX_V, 100, 5)
    vertices, coords = warren_coordinates(BOX_N, BOX_H, x)
    t = (x - BOX_LO) / (BOX_HI - BOX_LO)
    upper = BOX_V == BOX_HI
    expected = np.prod(np.where(upper[None], t[:, None, :], 1 - t[:, None, :]), axis=2)
    np.testing.assert_allclose(in_order(vertices, coords, BOX_V), expected, atol=1e-14)


def test_right_prism_is_tensor_product():
    normals, offsets, verts = right_prism()
    x = inside(verts, 100, 6)
    vertices, coords = warren_coordinates(normals, offsets, x)
    lam = np.linalg.solve(np.vstack([TRI.T, np.ones(3)]),
                          np.vstack([x[:, :2].T, np.ones(len(x))])).T
    z = x[:, 2:]
    expected = np.hstack([lam * (1 - z), lam * z])
    np.testing.assert_allclose(in_order(vertices, coords, verts), expected, atol=1e-14)


def test_trapezoid_closed_form():
    # Paper, Figure 1.  (The paper lists the positions of v12, v23, v34, v14
    # as (2,0), (1,1), (0,1), (0,0): shifted by one; solving the facet
    # equations gives (0,0), (2,0), (1,1), (0,1).)
    normals = np.array([[-1, 0], [0, -1], [1, 1], [0, 1]], float)
    offsets = np.array([0, 0, 2, 1], float)
    verts = np.array([[0, 0], [2, 0], [1, 1], [0, 1]], float)
    x = inside(verts, 100, 7)
    x1, x2 = x.T
    w = np.column_stack([1 / (x1 * x2), 1 / ((2 - x1 - x2) * x2),
                         1 / ((1 - x2) * (2 - x1 - x2)), 1 / (x1 * (1 - x2))])
    vertices, coords = warren_coordinates(normals, offsets, x)
    np.testing.assert_allclose(in_order(vertices, coords, verts),
                               w / w.sum(axis=1, keepdims=True), rtol=1e-12)


def test_prism_closed_form():
    x = inside(PRISM_V, 100, 8)
    x1, x2, x3 = x.T
    a, t = 1 - x1 - x2, 2 - x1 - x2 - x3
    w = np.column_stack([1 / (x1 * x2 * x3), 1 / (x1 * a * x3), 1 / (a * x2 * x3),
                         1 / (x1 * x2 * t), 1 / (x1 * a * t), 1 / (a * x2 * t)])
    vertices, coords = warren_coordinates(PRISM_N, PRISM_H, x)
    np.testing.assert_allclose(in_order(vertices, coords, PRISM_V),
                               w / w.sum(axis=1, keepdims=True), rtol=1e-12)


def test_pyramid_closed_form():
    # Apex weight = w_{1,2,4} + w_{1,2,5} (= w_{1,4,5} + w_{2,4,5}).
    x = inside(PYRAMID_V, 100, 9)
    x1, x2, x3 = x.T
    a, s = 1 - x1 - x2, x1 + x2 - x3
    w = np.column_stack([(x1 + x2) / (x1 * x2 * s * x3), 1 / (x1 * a * x3), 1 / (a * x2 * x3),
                         1 / (x1 * a * s), 1 / (a * x2 * s)])
    vertices, coords = warren_coordinates(PYRAMID_N, PYRAMID_H, x)
    np.testing.assert_allclose(in_order(vertices, coords, PYRAMID_V),
                               w / w.sum(axis=1, keepdims=True), rtol=1e-12)


@pytest.mark.parametrize("start", [0, 1])
def test_octahedron_matches_figure3_fan(start):
    # Figure 3: order a vertex's facets around it and fan from one of them,
    # w_v = sum_j |N_1 . (N_j x N_j+1)| / (n_1 n_j n_j+1).  Two different
    # fans must both match (the weight does not depend on the split).
    x = inside(OCTA_V, 50, 10)
    dist = OCTA_H - x @ OCTA_N.T
    w = np.zeros((len(x), len(OCTA_V)))
    for v, vert in enumerate(OCTA_V):
        sig = np.flatnonzero(OCTA_N @ vert == OCTA_H)
        flat, order = ccw_in_plane(OCTA_N[sig], vert)
        sig = np.roll(sig[order], -start)
        for j in range(1, len(sig) - 1):
            f = sig[[0, j, j + 1]]
            w[:, v] += abs(np.linalg.det(OCTA_N[f])) / np.prod(dist[:, f], axis=1)
    vertices, coords = warren_coordinates(OCTA_N, OCTA_H, x)
    np.testing.assert_allclose(in_order(vertices, coords, OCTA_V),
                               w / w.sum(axis=1, keepdims=True), rtol=1e-12)


# --------------------------------------------------------------------------
# Boundary
# --------------------------------------------------------------------------

FACETS = [  # (polytope, facet row)
    ("box", 1), ("box", 4), ("prism", 0), ("prism", 4), ("pyramid", 2), ("pyramid", 4),
    ("octahedron", 3), ("icosahedron", 0),
]


@pytest.mark.parametrize("name, facet", FACETS)
def test_face_restriction(name, facet):
    normals, offsets, verts = POLYTOPES[name]
    n = normals[facet] / np.linalg.norm(normals[facet])
    on = np.abs(verts @ normals[facet] - offsets[facet]) < 1e-12
    rng = np.random.default_rng(facet)
    x = rng.dirichlet(np.ones(on.sum()), size=50) @ verts[on]
    vertices, coords = warren_coordinates(normals, offsets, x)
    coords = in_order(vertices, coords, verts)
    assert np.all(coords[:, ~on] == 0)
    flat, order = ccw_in_plane(verts[on], n)
    xf, _ = ccw_in_plane(x, n)
    expected = np.empty((len(x), on.sum()))
    expected[:, order] = wachspress_2d(flat[order], xf)
    np.testing.assert_allclose(coords[:, on], expected, rtol=1e-11, atol=1e-15)


@pytest.mark.parametrize("name", sorted(POLYTOPES))
def test_vertices_get_unit_coordinates(name):
    normals, offsets, verts = POLYTOPES[name]
    vertices, coords = warren_coordinates(normals, offsets, verts)
    np.testing.assert_array_equal(in_order(vertices, coords, verts), np.eye(len(verts)))


@pytest.mark.parametrize("name", ["pyramid", "octahedron", "icosahedron", "prism"])
def test_boundary_is_limit_from_inside(name):
    # Points on the segments between all vertex pairs (edges, facet
    # diagonals and interior chords) and the vertices themselves, compared
    # with points 1e-9 further towards random interior points.
    normals, offsets, verts = POLYTOPES[name]
    i, j = np.array(list(itertools.combinations(range(len(verts)), 2))).T
    s = np.random.default_rng(11).uniform(0.1, 0.9, (len(i), 1))
    x = np.vstack([s * verts[i] + (1 - s) * verts[j], verts])
    near = x + 1e-9 * (inside(verts, len(x), 12) - x)
    _, on = warren_coordinates(normals, offsets, x)
    _, off = warren_coordinates(normals, offsets, near)
    assert np.all(np.isfinite(on))
    np.testing.assert_allclose(on, off, atol=1e-6)


# --------------------------------------------------------------------------
# Input forms
# --------------------------------------------------------------------------


def test_scaling_an_inequality_changes_nothing():
    x = inside(PYRAMID_V, 50, 13)
    _, ref = warren_coordinates(PYRAMID_N, PYRAMID_H, x)
    scale = np.array([0.25, 3.0, 1.0, 7.0, 0.5])
    _, scaled = warren_coordinates(PYRAMID_N * scale[:, None], PYRAMID_H * scale, x)
    np.testing.assert_allclose(scaled, ref, rtol=1e-13)


def test_redundant_and_repeated_inequalities_are_ignored():
    x = inside(PRISM_V, 50, 14)
    ref = in_order(*warren_coordinates(PRISM_N, PRISM_H, x), PRISM_V)
    # x3 <= 5 misses the prism, 2 x1 + 2 x2 + 2 x3 <= 4 repeats a facet, and
    # x1 + x2 + 2 x3 <= 4 touches it only at the vertex (0, 0, 2).
    extra_n = np.vstack([PRISM_N, [[0, 0, 1], [2, 2, 2], [1, 1, 2]]])
    extra_h = np.r_[PRISM_H, 5, 4, 4]
    coords = in_order(*warren_coordinates(extra_n, extra_h, x), PRISM_V)
    np.testing.assert_allclose(coords, ref, rtol=1e-13)


def test_single_point_shape():
    vertices, coords = warren_coordinates(BOX_N, BOX_H, BOX_V.mean(axis=0))
    assert vertices.shape == (8, 3) and coords.shape == (1, 8)


# --------------------------------------------------------------------------
# Bad input
# --------------------------------------------------------------------------


@pytest.mark.parametrize("normals, offsets, points, match", [
    (BOX_N[:, 0], BOX_H, [0.0, 0.5, 1.0], "normals must have shape"),
    (BOX_N[:, :1], BOX_H, [0.0], "d >= 2"),
    (BOX_N, BOX_H[:-1], [0.0, 0.5, 1.0], "offsets must have shape"),
    (np.where(BOX_N == 3, np.nan, BOX_N), BOX_H, [0.0, 0.5, 1.0], "NaN or Inf"),
    (BOX_N, np.r_[BOX_H[:-1], np.inf], [0.0, 0.5, 1.0], "NaN or Inf"),
    (np.vstack([BOX_N, [0, 0, 0]]), np.r_[BOX_H, 1], [0.0, 0.5, 1.0], "normal 6 is zero"),
    (BOX_N, BOX_H, [0.0, 0.5], "points must have shape"),
    (BOX_N, BOX_H, [[0.0, 0.5, np.nan]], "NaN or Inf"),
])
def test_bad_shapes_and_values(normals, offsets, points, match):
    with pytest.raises(ValueError, match=match):
        warren_coordinates(normals, offsets, points)


def test_unbounded_polytope():
    with pytest.raises(ValueError, match="unbounded"):
        warren_coordinates(BOX_N[:-1], BOX_H[:-1], [0.0, 0.5, 1.0])


def test_unbounded_slab():
    # Rank-deficient normals: a slab in 3D.
    with pytest.raises(ValueError, match="unbounded"):
        warren_coordinates([[0, 0, 1], [0, 0, -1]], [1, 0], [0.0, 0.0, 0.5])


def test_empty_polytope():
    normals = np.vstack([BOX_N, [[1, 0, 0]]])
    with pytest.raises(ValueError, match="empty"):
        warren_coordinates(normals, np.r_[BOX_H, -5.0], [0.0, 0.5, 1.0])


def test_flat_polytope():
    # The box squeezed to the plane x3 = 0.5.
    with pytest.raises(ValueError, match="no interior"):
        warren_coordinates(BOX_N, np.r_[BOX_H[:-1], 2.0], [0.0, 0.5, 0.5])


@pytest.mark.parametrize("point", [[2.0 + 1e-6, 0.5, 1.0], [0.0, -0.5, 1.0], [10.0, 10.0, 10.0]])
def test_point_outside(point):
    with pytest.raises(ValueError, match="outside the polytope"):
        warren_coordinates(BOX_N, BOX_H, [BOX_V.mean(axis=0), point])
