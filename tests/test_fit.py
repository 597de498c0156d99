"""Least-squares fit: exactness on quadratics, brute-force normal equations,
cached regular path vs general path, coverage, channels, PSNR on the samples,
input validation; and the quality metrics with the raster baseline."""

from pathlib import Path

import numpy as np
import pytest

import reference as ref
from conftest import at_one_and_two_threads
from gradmesh import fit as F
from gradmesh.coords import cmv_node_weights
from gradmesh.fit import fit_mesh, fit_regular, grid_shape
from gradmesh.io import read_image
from gradmesh.mesh import GradientMesh
from gradmesh.metrics import (PSNR_CAP, baseline_raster, baseline_size, psnr, psnr_from_rms255,
                              rms255,
                              ssim)
from gradmesh.raster import render

SAMPLES = Path(__file__).resolve().parent.parent / "samples"
CH = ("R", "G", "B")


def quadratic(rng, k, height, width):
    """A random quadratic per channel, of order 1 over the image, with its gradient."""
    coef = rng.normal(size=(k, 6)) / np.array([1, width, height, width ** 2,
                                                width * height, height ** 2])

    def f(x, y):
        return np.stack([np.ones_like(x), x, y, x * x, x * y, y * y], -1) @ coef.T

    def g(x, y):
        dx = np.stack([0 * x, 1 + 0 * x, 0 * x, 2 * x, y, 0 * x], -1) @ coef.T
        dy = np.stack([0 * x, 0 * x, 1 + 0 * x, 0 * x, x, 2 * y], -1) @ coef.T
        return np.stack([dx, dy], -1)
    return f, g


def centres(height, width):
    yy, xx = np.mgrid[0:height, 0:width]
    return xx + 0.5, yy + 0.5


def _fixed(pos, faces, width, height, channels=CH):
    """A mesh with every face listed with positive shoelace area."""
    return GradientMesh(pos, [f[::-1] if ref.signed_area(pos[f]) < 0 else f for f in faces],
                        width=width, height=height, channels=channels)


def irregular_mesh(channels=CH):
    """40 x 30 tiling with a pentagon, a non-convex hexagon and a triangle; no
    pixel centre lies on an edge (checked in the test that uses it)."""
    pos = np.array([[0, 0], [21.2, 0], [40, 0], [0, 30], [12.7, 30], [40, 30],
                    [23.3, 19.1], [11.1, 14.3], [40, 13.6], [0, 16.2]], dtype=float)
    faces = [[0, 9, 7, 6, 1], [1, 6, 8, 2], [9, 3, 4, 7], [7, 4, 5, 6], [6, 5, 8]]
    return _fixed(pos, faces, 40, 30, channels)


def dense_system(mesh, img):
    """Brute force: the (pixels x 3N) CMV weight matrix from ``cmv_node_weights``,
    each pixel assigned to its face by winding number (no edge passes through a
    pixel centre in the meshes used here), and the image as ``(pixels, k)``."""
    h, w, k = img.shape
    x, y = centres(h, w)
    pts = np.column_stack([x.ravel(), y.ravel()])
    owner = np.full(len(pts), -1)
    for fi, face in enumerate(mesh.faces):
        poly = mesh.positions[face]
        for p, q in enumerate(pts):
            assert ref.distance_to_boundary(poly, q) > 1e-9
            if ref.winding_number(poly, q) != 0:
                assert owner[p] == -1
                owner[p] = fi
    assert (owner >= 0).all()
    A = np.zeros((len(pts), 3 * mesh.n_nodes))
    for fi, face in enumerate(mesh.faces):
        sel = np.flatnonzero(owner == fi)
        W = cmv_node_weights(mesh.positions[face], pts[sel])       # (m, n, 3)
        cols = (3 * np.asarray(face)[:, None] + np.arange(3)).ravel()
        A[np.ix_(sel, cols)] = W.reshape(len(sel), -1)
    return A, img.reshape(-1, k)


def no_progress(stage, fraction):
    pass


# ----------------------------------------------------------------------
# Exactness and independent references

@pytest.mark.parametrize("shape, kw", [((48, 64), dict(grid=(3, 4))), ((37, 53), dict(cell=8)),
                                       ((30, 30), dict(cell=30))])
def test_quadratic_image_is_reproduced_exactly(shape, kw):
    h, w = shape
    f, g = quadratic(np.random.default_rng(0), 3, h, w)
    img = f(*centres(h, w))
    mesh = fit_regular(img, reg=0.0, **kw)
    # CMV reproduces quadratics, so the least-squares optimum is the quadratic's
    # own node data, and the render matches every pixel.
    x, y = mesh.positions.T
    np.testing.assert_allclose(mesh.colors, f(x, y), rtol=0, atol=1e-9)
    np.testing.assert_allclose(mesh.gradients, g(x, y), rtol=0, atol=1e-9)
    np.testing.assert_allclose(render(mesh), img, rtol=0, atol=1e-8)
    # The default regularization pulls only slightly towards the prior, whose
    # value is off by sigma^2 / 2 * laplacian (blur) and whose derivative is
    # off by f'' / 2 on the border (odd reflection): 1e-6 to 6e-6 here (the
    # single cell is all border).
    np.testing.assert_allclose(render(fit_regular(img, **kw)), img, rtol=0, atol=1e-5)


def test_quadratic_on_irregular_faces_is_reproduced_exactly():
    mesh = irregular_mesh()
    f, g = quadratic(np.random.default_rng(1), 3, mesh.height, mesh.width)
    img = f(*centres(mesh.height, mesh.width))
    fitted = fit_mesh(mesh, img, reg=0.0)
    x, y = mesh.positions.T
    np.testing.assert_allclose(fitted.colors, f(x, y), rtol=0, atol=1e-9)
    np.testing.assert_allclose(fitted.gradients, g(x, y), rtol=0, atol=1e-9)
    np.testing.assert_allclose(render(fitted), img, rtol=0, atol=1e-8)
    assert fitted.positions is not mesh.positions
    np.testing.assert_array_equal(fitted.positions, mesh.positions)
    assert all(np.array_equal(a, b) for a, b in zip(fitted.faces, mesh.faces))


@pytest.mark.parametrize("make", [lambda: GradientMesh.regular(12, 10, 2, 3, CH), irregular_mesh],
                         ids=["regular", "irregular"])
def test_normal_equations_equal_dense_brute_force(make):
    mesh = make()
    rng = np.random.default_rng(2)
    img = rng.random((mesh.height, mesh.width, 3))
    A, b = dense_system(mesh, img)
    paths = [F._face_equations]
    if make is not irregular_mesh:
        paths.append(F._template_equations)
    for equations in paths:
        gram, rhs, _ = equations(mesh, img, no_progress)
        np.testing.assert_allclose(F.as_sparse(gram).toarray(), A.T @ A, rtol=0, atol=1e-12)
        np.testing.assert_allclose(rhs, A.T @ b, rtol=0, atol=1e-12)
    # The solve, unregularized and regularized, against dense linear algebra.
    fitted = fit_mesh(mesh, img, reg=0.0)
    u = np.linalg.lstsq(A, b, rcond=None)[0].reshape(-1, 3, 3)
    np.testing.assert_allclose(fitted.colors, u[:, 0], rtol=0, atol=1e-9)
    np.testing.assert_allclose(fitted.gradients, np.moveaxis(u[:, 1:], 1, 2), rtol=0, atol=1e-9)
    reg = 0.05
    x0 = F._prior(img, mesh.positions, 1.0)
    lam = reg * np.diag(A.T @ A)
    u = np.linalg.solve(A.T @ A + np.diag(lam), A.T @ b + lam[:, None] * x0).reshape(-1, 3, 3)
    fitted = fit_mesh(mesh, img, reg=reg, smooth_sigma=1.0)
    np.testing.assert_allclose(fitted.colors, u[:, 0], rtol=0, atol=1e-10)
    np.testing.assert_allclose(fitted.gradients, np.moveaxis(u[:, 1:], 1, 2), rtol=0, atol=1e-10)


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_face_errors_equal_those_of_an_independent_render(dtype):
    from gradmesh.raster import pixel_faces

    mesh = irregular_mesh()
    rng = np.random.default_rng(5)
    f, _ = quadratic(rng, 3, mesh.height, mesh.width)
    x, y = centres(mesh.height, mesh.width)
    # A step, a quadratic and noise: no face fits exactly.
    img = (f(x, y) + 0.3 * (x > 0.7 * y)[..., None]
           + 0.02 * rng.standard_normal((mesh.height, mesh.width, 3))).astype(dtype)
    pins = F.Pins(mesh.positions[[2]], np.array([[0.1, 0.2, 0.3]]), np.zeros((1, 3, 2)))
    for kw in (dict(), dict(reg=0.0), dict(pins=pins)):
        fitted, err = fit_mesh(mesh, img, face_errors=True, **kw)
        plain = fit_mesh(mesh, img, **kw)
        np.testing.assert_array_equal(fitted.colors, plain.colors)
        sq = ((render(fitted) - img.astype(float)) * 255.0) ** 2
        label = pixel_faces(fitted, mesh.height, mesh.width)
        expect = np.array([sq[label == i].sum() for i in range(mesh.n_faces)])
        assert expect.min() > 1.0
        np.testing.assert_allclose(err, expect, rtol=1e-9)


def test_face_errors_are_unresolved_where_the_fit_is_exact():
    mesh = irregular_mesh()
    f, _ = quadratic(np.random.default_rng(1), 3, mesh.height, mesh.width)
    img = f(*centres(mesh.height, mesh.width))
    fitted, err = fit_mesh(mesh, img, reg=0.0, face_errors=True)
    assert (((render(fitted) - img) * 255.0) ** 2).sum() < 1e-12
    # Rounding decides an exact face's difference of sums: NaN, never a made-up number.
    assert np.isnan(err).all()


def hexagon_mesh(channels=CH):
    """A 7 x 4 grid whose cells are merged in horizontal pairs (hexagons with a
    straight corner top and bottom), but for one column of quads."""
    rows, cols = 4, 7
    pos = np.stack(np.meshgrid(np.arange(cols + 1) * (46 / cols), np.arange(rows + 1) * 7.25),
                   -1).reshape(-1, 2)
    node = lambda i, j: i * (cols + 1) + j  # noqa: E731
    faces = [[node(i, 0), node(i, 1), node(i + 1, 1), node(i + 1, 0)] for i in range(rows)]
    faces += [[node(i, j), node(i, j + 1), node(i, j + 2), node(i + 1, j + 2), node(i + 1, j + 1),
               node(i + 1, j)] for i in range(rows) for j in range(1, cols, 2)]
    return _fixed(pos, faces, 46, 29, channels)


@pytest.mark.parametrize("make, regular", [(irregular_mesh, False), (hexagon_mesh, False),
                                           (lambda: GradientMesh.regular(37, 23, 5, 6, CH), True)],
                         ids=["irregular", "hexagons", "regular"])
def test_block_assembly_equals_ordered_slot_sums(make, regular):
    # Independent of the kernels' bookkeeping: every face's local Gram slot
    # and right-hand side added with np.add.at, face by face (so in the same
    # order as the kernels: bit for bit), into dense arrays; and the pattern
    # is exactly the node pairs that share a face.
    mesh = make()
    img = np.random.default_rng(9).random((mesh.height, mesh.width, 2))
    nodes, offsets, corners, goff = F._flat(mesh)
    k = img.shape[2]
    local_gram = np.empty(9 * goff[-1])
    local_rhs = np.empty((3 * offsets[-1], k))
    order = np.arange(mesh.n_faces)
    F.K.face_normal_equations(corners, offsets, goff, order, img.reshape(-1, k), mesh.height,
                              mesh.width, local_gram, local_rhs, np.empty((mesh.n_faces, k)))
    dense = np.zeros((3 * mesh.n_nodes, 3 * mesh.n_nodes))
    rhs = np.zeros((3 * mesh.n_nodes, k))
    pairs = np.zeros((mesh.n_nodes, mesh.n_nodes), bool)
    for f, face in enumerate(mesh.faces):
        q = 3 * len(face)
        idx = (3 * np.asarray(face)[:, None] + np.arange(3)).ravel()
        np.add.at(dense, np.ix_(idx, idx), local_gram[9 * goff[f]:9 * goff[f + 1]].reshape(q, q))
        np.add.at(rhs, idx, local_rhs[3 * offsets[f]:3 * offsets[f + 1]])
        pairs[np.ix_(face, face)] = True
    paths = [F._face_equations] + ([F._template_equations] if regular else [])
    for equations in paths:
        (indptr, indices, blocks), got_rhs, _ = equations(mesh, img, no_progress)
        got = np.zeros_like(pairs)
        for i in range(mesh.n_nodes):
            row = indices[indptr[i]:indptr[i + 1]]
            assert (np.diff(row) > 0).all()
            got[i, row] = True
        np.testing.assert_array_equal(got, pairs)
        if equations is F._face_equations:
            assert F.as_sparse((indptr, indices, blocks)).toarray().tobytes() == dense.tobytes()
            assert got_rhs.tobytes() == rhs.tobytes()
        else:   # a template's weights are those of a translate: equal to rounding
            np.testing.assert_allclose(F.as_sparse((indptr, indices, blocks)).toarray(), dense,
                                       rtol=0, atol=1e-12)
            np.testing.assert_allclose(got_rhs, rhs, rtol=0, atol=1e-12)


@pytest.mark.parametrize("shape, kw", [((48, 64), dict(cell=16)),   # divisible: one template
                                       ((70, 70), dict(grid=(4, 4))),  # cells of 17.5 px
                                       ((37, 53), dict(cell=8)),
                                       ((61, 45), dict(cell=5.5))])
def test_cached_regular_path_equals_general_path(shape, kw):
    rng = np.random.default_rng(3)
    img = rng.random(shape + (3,))
    mesh = fit_regular(img, **kw)
    gram_t, rhs_t, _ = F._template_equations(mesh, img, no_progress)
    gram_f, rhs_f, _ = F._face_equations(mesh, img, no_progress)
    assert abs(F.as_sparse(gram_t) - F.as_sparse(gram_f)).max() < 1e-12
    np.testing.assert_allclose(rhs_t, rhs_f, rtol=0, atol=1e-12)
    general = fit_mesh(mesh, img)
    np.testing.assert_allclose(mesh.colors, general.colors, rtol=0, atol=1e-10)
    np.testing.assert_allclose(mesh.gradients, general.gradients, rtol=0, atol=1e-10)


def test_template_memory_chunks_give_the_same_system(monkeypatch):
    img = np.random.default_rng(4).random((61, 45, 3))
    mesh = GradientMesh.regular(45, 61, 11, 8, CH)
    whole = F._template_equations(mesh, img, no_progress)
    monkeypatch.setattr(F, "_MIN_TEMPLATE_ROWS", 1)
    monkeypatch.setattr(F, "_TEMPLATE_MEMORY", 1e-3)   # about one template per chunk
    seen = []
    chunked = F._template_equations(mesh, img, lambda stage, fraction: seen.append(fraction))
    assert len(seen) > 10
    assert abs(F.as_sparse(whole[0]) - F.as_sparse(chunked[0])).max() == 0
    np.testing.assert_array_equal(whole[1], chunked[1])


@pytest.mark.parametrize("shape, cell", [((37, 53), 8), ((29, 31), 7.3), ((17, 100), 16)])
def test_every_pixel_counted_once(shape, cell):
    # Constant-value weights sum to 1 (CMV reproduces constants), so the value
    # rows of the right-hand side sum to the image total and the value block
    # of the Gram matrix to the pixel count exactly when each pixel is in one face.
    img = np.random.default_rng(5).random(shape + (2,))
    rows, cols = grid_shape(*shape, cell)
    mesh = GradientMesh.regular(shape[1], shape[0], rows, cols, ("Y", "A"))
    for equations in (F._template_equations, F._face_equations):
        gram, rhs, _ = equations(mesh, img, no_progress)
        np.testing.assert_allclose(rhs[0::3].sum(axis=0), img.sum(axis=(0, 1)), rtol=1e-12)
        assert F.as_sparse(gram).tocsr()[0::3, 0::3].sum() == pytest.approx(shape[0] * shape[1], rel=1e-12)
    # The unregularized fit is the least-squares optimum over every pixel
    # counted once: its residual is orthogonal to every function the mesh
    # can represent, in particular (CMV reproduces them) to 1, x, y, x^2, xy
    # and y^2 over the pixel centres.
    fitted = fit_regular(img, cell=cell, reg=0.0)
    assert fitted.n_nodes == (rows + 1) * (cols + 1)
    resid = render(fitted) - img
    x, y = centres(*shape)
    for b in (np.ones_like(x), x, y, x * x, x * y, y * y):
        dots = np.einsum("hw,hwk->k", b, resid)
        assert np.all(np.abs(dots) <= 1e-12 * np.linalg.norm(b) * np.linalg.norm(resid)), dots


def test_node_seeing_no_pixel_takes_the_prior():
    # A fan of four tiny triangles around node 8 holds no pixel centre.
    pos = np.array([[0, 0], [2, 0], [2, 2], [0, 2], [0.9, 0.9], [1.1, 0.9], [1.1, 1.1],
                    [0.9, 1.1], [1, 1]], dtype=float)
    faces = [[0, 1, 5, 4], [1, 2, 6, 5], [2, 3, 7, 6], [3, 0, 4, 7],
             [4, 5, 8], [5, 6, 8], [6, 7, 8], [7, 4, 8]]
    mesh = _fixed(pos, faces, 2, 2, ("Y",))
    x, y = centres(2, 2)
    img = (0.3 + 0.1 * x - 0.05 * y)[:, :, None]
    with pytest.raises(ValueError, match="node 8 influences no pixel"):
        fit_mesh(mesh, img, reg=0.0)
    fitted = fit_mesh(mesh, img)
    # The prior of a linear image is exact (odd reflection continues it).
    np.testing.assert_allclose(fitted.colors[8], [0.3 + 0.1 - 0.05], atol=1e-6)
    np.testing.assert_allclose(fitted.gradients[8], [[0.1, -0.05]], atol=1e-6)


# ----------------------------------------------------------------------
# Channels, determinism, progress

def test_channels_are_independent_right_hand_sides():
    rng = np.random.default_rng(6)
    img = rng.random((40, 36, 4)).astype(np.float32)
    rgba = fit_regular(img, cell=8)
    assert rgba.channels == ("R", "G", "B", "A")
    assert rgba.colors.shape == (rgba.n_nodes, 4)
    assert rgba.gradients.shape == (rgba.n_nodes, 4, 2)
    # Not bitwise: OpenCV blurs 1 and 4 channels with different float32 code,
    # which moves the prior, and so the result, by ~1e-11.
    for c in range(4):
        gray = fit_regular(img[:, :, c:c + 1], cell=8)
        assert gray.channels == ("Y",)
        np.testing.assert_allclose(gray.colors[:, 0], rgba.colors[:, c], rtol=0, atol=1e-9)
        np.testing.assert_allclose(gray.gradients[:, 0], rgba.gradients[:, c], rtol=0,
                                   atol=1e-9)
    five = fit_regular(rng.random((20, 20, 5)), cell=5, channels=list("abcde"))
    assert five.channels == tuple("abcde")


def test_float32_and_float64_agree():
    img = np.random.default_rng(7).random((32, 48, 3)).astype(np.float32)
    a = fit_regular(img, cell=8)
    b = fit_regular(img.astype(np.float64), cell=8)
    np.testing.assert_allclose(a.colors, b.colors, rtol=0, atol=1e-6)


def test_deterministic_and_thread_count_independent():
    # Byte for byte, colours and gradients, 1 thread against 2 (the faces are
    # dealt to threads differently), and a repeated call.
    img = np.random.default_rng(8).random((64, 80, 3))

    def fits():
        return (fit_regular(img, cell=8), fit_regular(img, cell=5.5),
                fit_mesh(irregular_mesh(), img[:30, :40]))
    one, two = at_one_and_two_threads(fits)
    again = fits()
    for a, b, c in zip(one, two, again):
        for name in ("colors", "gradients"):
            assert getattr(a, name).tobytes() == getattr(b, name).tobytes(), name
            assert getattr(a, name).tobytes() == getattr(c, name).tobytes(), name


def test_progress_reports_stages():
    calls = []
    fit_regular(np.zeros((32, 32, 1)), progress=lambda s, f: calls.append((s, f)))
    assert calls[0] == ("assemble", 0.0) and calls[-1] == ("solve", 1.0)
    assert ("assemble", 1.0) in calls and ("solve", 0.0) in calls


def test_grid_shape_rule():
    assert grid_shape(256, 256) == (16, 16)
    assert grid_shape(37, 53, 8) == (5, 7)            # 4.625 -> 5, 6.625 -> 7
    assert grid_shape(40, 40, 16) == (2, 2)           # 2.5 -> 2 (half to even)
    assert grid_shape(10, 10, 100) == (1, 1)
    assert grid_shape(10, 10, 1) == (10, 10)
    assert grid_shape(10, 12, 3, grid=(2, 5)) == (2, 5)
    mesh = fit_regular(np.zeros((37, 53, 3)), cell=8)
    assert mesh.n_nodes == 6 * 8
    assert mesh.positions[:, 0].max() == 53 and mesh.positions[:, 1].max() == 37


# ----------------------------------------------------------------------
# Quality on the samples

# PSNR (dB) of the regular fit and of the same-size raster baseline, measured
# (numpy 2.4, OpenCV 5.1, OpenImageIO 3.2): the fit is deterministic, so each
# floor is the measured figure less 0.1 dB, and the gain over the baseline
# must stay within 0.1 dB of the measured one.  smooth at cell 8 is at the
# 16-bit quantization floor of the file (107.1 dB).
SAMPLE_PSNR = {
    ("smooth", 16): (94.38, 52.79), ("smooth", 8): (106.52, 59.97),
    ("astronaut", 16): (18.99, 18.47), ("astronaut", 8): (22.78, 21.82),
    ("camera", 16): (22.05, 21.86), ("camera", 8): (24.58, 24.22),
    ("chelsea", 16): (25.90, 25.22), ("chelsea", 8): (29.78, 29.22),
    ("coffee", 16): (23.52, 23.04), ("coffee", 8): (26.98, 26.66),
}


@pytest.mark.parametrize("name", ["smooth", "astronaut", "camera", "chelsea", "coffee"])
@pytest.mark.parametrize("cell", [16, 8])
def test_samples_beat_the_same_size_raster(name, cell):
    img = read_image(SAMPLES / f"{name}.png").pixels
    mesh = fit_regular(img, cell=cell)
    mesh_psnr = psnr(render(mesh), img)
    base = psnr(baseline_raster(img, 3 * mesh.n_nodes), img)
    measured, measured_base = SAMPLE_PSNR[name, cell]
    assert mesh_psnr >= measured - 0.1, (mesh_psnr, measured)
    assert mesh_psnr - base >= measured - measured_base - 0.1, (mesh_psnr, base)


# ----------------------------------------------------------------------
# Validation

@pytest.mark.parametrize("kw, match", [
    (dict(cell=0), "cell"), (dict(cell=-4), "cell"), (dict(cell=0.5), "cell"),
    (dict(cell=float("nan")), "cell"), (dict(cell=float("inf")), "cell"),
    (dict(cell=True), "cell"), (dict(cell="16"), "cell"),
    (dict(grid=(0, 3)), "grid"), (dict(grid=(3, -1)), "grid"), (dict(grid=(3,)), "grid"),
    (dict(grid=(2.0, 3)), "grid"), (dict(grid=(21, 3)), "grid"), (dict(grid="23"), "grid"),
    (dict(reg=-1e-4), "reg"), (dict(reg=float("nan")), "reg"),
    (dict(smooth_sigma=-1), "smooth_sigma"), (dict(channels=("R", "G")), "channels"),
    (dict(channels="RGB"), "channels"),
])
def test_bad_parameters_raise(kw, match):
    with pytest.raises(ValueError, match=match):
        fit_regular(np.zeros((20, 30, 3)), **kw)


@pytest.mark.parametrize("pixels", [np.zeros((20, 30)), np.zeros((2, 20, 30, 3)),
                                    np.zeros((0, 30, 3)), np.zeros((20, 30, 3), np.uint8),
                                    [[[1, 2, 3]]], np.full((20, 30, 3), np.nan)],
                         ids=["2d", "4d", "empty", "uint8", "list-of-ints", "nan"])
def test_bad_pixels_raise(pixels):
    with pytest.raises(ValueError, match="pixels"):
        fit_regular(pixels)


def test_nan_pixel_is_located():
    img = np.zeros((20, 30, 3))
    img[4, 7, 2] = np.inf
    with pytest.raises(ValueError, match="row 4, column 7, channel 2"):
        fit_regular(img)


def test_fit_mesh_rejects_bad_input():
    mesh = irregular_mesh()
    with pytest.raises(ValueError, match="shape"):
        fit_mesh(mesh, np.zeros((30, 41, 3)))
    with pytest.raises(ValueError, match="shape"):
        fit_mesh(mesh, np.zeros((30, 40, 1)))
    with pytest.raises(ValueError, match="GradientMesh"):
        fit_mesh("mesh", np.zeros((30, 40, 3)))
    mv = mesh.copy()
    mv.interpolant = "mv"
    with pytest.raises(ValueError, match="cmv"):
        fit_mesh(mv, np.zeros((30, 40, 3)))
    broken = mesh.copy()
    broken.positions[6] = [50.0, 10.0]
    with pytest.raises(ValueError):
        fit_mesh(broken, np.zeros((30, 40, 3)))


def test_singular_unregularized_system_raises():
    with pytest.raises(ValueError, match="singular"):
        fit_regular(np.random.default_rng(9).random((6, 5, 1)), grid=(6, 5), reg=0.0)


# ----------------------------------------------------------------------
# Metrics

def test_psnr_values_and_cap():
    a = np.full((4, 5, 3), 0.25)
    assert psnr(a, a) == PSNR_CAP == 200.0
    assert psnr(a, a + 0.1) == pytest.approx(20.0)
    assert psnr(a, a + 0.1, peak=255.0) == pytest.approx(20.0 + 20 * np.log10(255.0))
    assert psnr(a, a + 1e-12) == PSNR_CAP            # 240 dB: capped, finite
    assert rms255(a, a + 2 / 255) == pytest.approx(2.0)
    with pytest.raises(ValueError, match="same shape"):
        psnr(a, a[:, :4])
    b = a + np.random.default_rng(11).normal(scale=0.02, size=a.shape)
    for peak in (1.0, 4.0):
        assert psnr_from_rms255(rms255(a, b), peak) == pytest.approx(psnr(a, b, peak), rel=1e-12)
    assert psnr_from_rms255(0.0) == PSNR_CAP


def test_ssim():
    rng = np.random.default_rng(10)
    a = rng.random((32, 40, 3))
    assert ssim(a, a) == pytest.approx(1.0)
    assert ssim(a, rng.random((32, 40, 3))) < 0.2
    assert ssim(a[:, :, 0], a[:, :, 0]) == pytest.approx(1.0)


def test_baseline_size_rule():
    assert baseline_size(256, 256, 867) == (29, 29)
    assert baseline_size(100, 200, 5000) == (50, 100)
    assert baseline_size(37, 53, 144) == (11, 13)    # 143 px beats 10 x 14 = 140
    assert baseline_size(10, 1000, 50) == (1, 50)
    assert baseline_size(1000, 10, 50) == (50, 1)
    assert baseline_size(4, 4, 100) == (4, 4)
    for h, w, n in [(37, 53, 144), (256, 320, 1000), (3, 500, 7), (9, 9, 80)]:
        bh, bw = baseline_size(h, w, n)
        assert bh * bw <= n and 1 <= bh <= h and 1 <= bw <= w
    with pytest.raises(ValueError):
        baseline_size(10, 10, 0)


def test_baseline_raster():
    rng = np.random.default_rng(11)
    img = rng.random((40, 60, 3))
    out = baseline_raster(img, 10 ** 6)                # no budget limit: the image itself
    np.testing.assert_allclose(out, img, atol=1e-12)
    const = np.full((40, 60, 1), 0.3)
    np.testing.assert_allclose(baseline_raster(const, 24), const, atol=1e-12)
    assert baseline_raster(img, 24).shape == img.shape
    # Independent check of the rule: an exactly 4x smaller raster of block means.
    blocks = img.reshape(10, 4, 15, 4, 3).mean(axis=(1, 3))
    import cv2
    expected = cv2.resize(blocks, (60, 40), interpolation=cv2.INTER_CUBIC)
    np.testing.assert_allclose(baseline_raster(img, 150), expected, atol=1e-12)
    with pytest.raises(ValueError):
        baseline_raster(img, 0)
    with pytest.raises(ValueError):
        baseline_raster(img[:, :, 0], 10)


@pytest.mark.parametrize("h,w,nodes", [(256, 256, 900), (1024, 512, 5000), (40, 300, 64), (10, 10, 4),
                                       (480, 640, 1234), (300, 200, 77)])
def test_grid_for_nodes_is_close_and_keeps_aspect(h, w, nodes):
    # The rule: (cols + 1) is the node count per row of a grid with the image's
    # aspect, sqrt(nodes * w / h) rounded; (rows + 1) = nodes / (cols + 1)
    # rounded.  So the node count is within half a row of the request, and
    # a request that is an exact grid of that aspect is met exactly.
    from gradmesh.fit import grid_for_nodes

    rows, cols = grid_for_nodes(h, w, nodes)
    assert abs((cols + 1) - np.sqrt(nodes * w / h)) <= 0.5
    assert abs((rows + 1) * (cols + 1) - nodes) <= (cols + 1) / 2
    assert 1 <= rows <= h and 1 <= cols <= w


@pytest.mark.parametrize("h,w,rows,cols", [(256, 256, 29, 29), (1024, 512, 99, 49),
                                           (480, 640, 30, 40), (100, 300, 9, 29)])
def test_grid_for_nodes_returns_an_exact_grid(h, w, rows, cols):
    from gradmesh.fit import grid_for_nodes

    assert grid_for_nodes(h, w, (rows + 1) * (cols + 1)) == (rows, cols)


def test_grid_for_nodes_rejects_too_few():
    from gradmesh.fit import grid_for_nodes

    with pytest.raises(ValueError, match="at least 4"):
        grid_for_nodes(10, 10, 3)


def cg_image(h=60, w=72, k=3):
    rng = np.random.default_rng(21)
    yy, xx = np.mgrid[0:h, 0:w] + 0.5
    base = [np.sin(xx / 7) * np.cos(yy / 5), xx / w, yy / h, np.cos(xx * yy / 300), (xx - yy) / w]
    return np.stack(base[:k], -1) + rng.normal(scale=0.05, size=(h, w, k))


@pytest.mark.parametrize("fit, shape, k", [
    (lambda img: fit_regular(img, cell=8), (60, 72), 3),
    (lambda img: fit_regular(img, cell=3), (60, 72), 3),
    (lambda img: fit_regular(img, cell=5.5), (60, 72), 4),
    (lambda img: fit_mesh(hexagon_mesh(tuple("abcde")), img), (29, 46), 5),
    (lambda img: fit_mesh(irregular_mesh(("Y",)), img), (30, 40), 1)],
    ids=["cell8", "cell3", "cell5.5-rgba", "hexagons-5ch", "irregular-1ch"])
def test_conjugate_gradients_equal_the_direct_solve(monkeypatch, fit, shape, k):
    # The iterative path (used from _CG_MIN_NODES nodes) against SuperLU on the same system.
    img = cg_image(*shape, k)
    monkeypatch.setattr(F, "_CG_MIN_NODES", 0)
    iterative = fit(img)
    monkeypatch.setattr(F, "_CG_MIN_NODES", 1 << 60)
    direct = fit(img)
    a = np.concatenate([iterative.colors.ravel(), iterative.gradients.ravel()])
    b = np.concatenate([direct.colors.ravel(), direct.gradients.ravel()])
    assert np.linalg.norm(a - b) <= 1e-8 * np.linalg.norm(b)
    assert not np.array_equal(a, b)  # two different solvers really ran


@pytest.mark.parametrize("h,w,cell,budget", [(256, 256, 4.0, 20000), (1024, 1024, 4.0, 20000),
                                             (3000, 4000, 4.0, 20000), (600, 512, 4.0, 5000),
                                             (50, 7000, 2.0, 100), (1024, 1024, 8.0, 4)])
def test_cell_for_nodes_is_the_smallest_cell_within_the_budget(h, w, cell, budget):
    # Checked by brute force on the 1/64 px grid, from the grid rule itself.
    from gradmesh.fit import cell_for_nodes, grid_shape

    def nodes(c):
        rows, cols = grid_shape(h, w, c)
        return (rows + 1) * (cols + 1)

    got = cell_for_nodes(h, w, cell, budget)
    assert got >= cell and nodes(got) <= budget
    if nodes(cell) <= budget:
        assert got == cell
    else:
        assert got * 64 == int(got * 64)
        assert nodes(got - 1 / 64) > budget or got - 1 / 64 < cell


def test_cell_for_nodes_rejects_a_budget_below_one_cell():
    from gradmesh.fit import cell_for_nodes

    for bad in (3, 0, 2.5, True):
        with pytest.raises(ValueError, match="max_nodes"):
            cell_for_nodes(100, 100, 4.0, bad)


def test_conjugate_gradients_thread_count_independent(monkeypatch):
    # The CG path byte for byte at 1 and 2 threads: several 512-node chunks
    # of partial dot products, shared (regular) and per-face (fit_mesh) inverses.
    monkeypatch.setattr(F, "_CG_MIN_NODES", 0)
    img = cg_image(80, 90)

    def fits():
        regular = fit_regular(img, cell=2)
        return regular, fit_mesh(regular, img)
    one, two = at_one_and_two_threads(fits)
    assert one[0].n_nodes > 3 * 512
    for a, b in zip(one, two):
        for name in ("colors", "gradients"):
            assert getattr(a, name).tobytes() == getattr(b, name).tobytes(), name


@pytest.mark.parametrize("k", [1, 2, 3, 4, 5])
def test_schwarz_preconditioner_equals_dense_sum(k):
    # z = sum over faces of R_f^T A_f^-1 R_f r, with numpy's inverses of the
    # principal submatrices, against the node-by-node kernel.
    mesh = hexagon_mesh()
    img = cg_image(29, 46, 2)
    (indptr, indices, blocks), _, faces = F._face_equations(mesh, img, no_progress)
    blocks += 0.1 * np.eye(3)[None] * (indices == np.repeat(np.arange(mesh.n_nodes),
                                                             np.diff(indptr)))[:, None, None]
    dense = F.as_sparse((indptr, indices, blocks)).toarray()
    r = np.random.default_rng(22).normal(size=(mesh.n_nodes, 3, k))
    want = np.zeros((3 * mesh.n_nodes, k))
    for face in mesh.faces:
        idx = (3 * np.asarray(face)[:, None] + np.arange(3)).ravel()
        want[idx] += np.linalg.inv(dense[np.ix_(idx, idx)]) @ r.reshape(-1, k)[idx]
    size = 9 * np.diff(faces.offsets) ** 2
    inv_off = np.concatenate([[0], np.cumsum(size)[:-1]])
    inv = np.empty(size.sum())
    assert F.K.face_inverses(faces.nodes, faces.offsets, np.arange(mesh.n_faces), inv_off, indptr,
                             indices, blocks, inv)
    z = np.empty_like(r)
    rz = F.K.schwarz(faces.nodes, faces.offsets, faces.face_of, faces.ptr, faces.corner, inv,
                     inv_off, r, z)
    np.testing.assert_allclose(z.reshape(-1, k), want, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(rz, np.einsum("uk,uk->k", r.reshape(-1, k), want), rtol=1e-12)
    # A local system that is not positive definite is reported.
    blocks[:] = -blocks
    assert not F.K.face_inverses(faces.nodes, faces.offsets, np.arange(mesh.n_faces), inv_off,
                                 indptr, indices, blocks, inv)


def test_shared_local_systems_change_nothing(monkeypatch):
    # The template path lets cells with equal neighbourhoods of templates share
    # one inverse local system; solving with every face's own gives the same bytes.
    img = cg_image(70, 140)
    mesh = GradientMesh.regular(140, 70, 4, 8, CH)     # cells of 17.5 px: 4 templates
    (indptr, indices, blocks), rhs, faces = F._template_equations(mesh, img, no_progress)
    assert 1 < len(np.unique(faces.shared)) < mesh.n_faces
    x0 = F._prior(img, mesh.positions, 1.0)
    monkeypatch.setattr(F, "_CG_MIN_NODES", 0)
    shared = F._solve((indptr, indices, blocks.copy()), rhs, x0, 1e-4, faces)
    own = F._solve((indptr, indices, blocks.copy()), rhs, x0, 1e-4, faces._replace(shared=None))
    assert shared.tobytes() == own.tobytes()


@pytest.mark.parametrize("cg", [False, True])
def test_refits_of_moved_nodes_equal_fresh_fits(monkeypatch, cg):
    if cg:  # conjugate gradients from the current data, not the direct solver
        monkeypatch.setattr(F, "_CG_MIN_NODES", 0)
    rng = np.random.default_rng(11)
    x, y = centres(40, 48)
    img = (0.5 + 0.3 * np.sin(x / 5.0) * np.cos(y / 7.0))[..., None] * np.array([1.0, 0.8, 0.6])
    img = img + 0.01 * rng.standard_normal(img.shape)
    mesh = fit_regular(img, cell=6)
    inner = np.flatnonzero((mesh.positions > 0).all(1)
                           & (mesh.positions < [mesh.width, mesh.height]).all(1))
    refits = F._Refits(img, F.DEFAULT_REG, F.DEFAULT_SMOOTH_SIGMA, None)
    current = mesh
    for step in range(3):
        moved = current.copy()
        pick = rng.choice(inner, 4, replace=False)
        moved.positions[pick] += rng.uniform(-1.0, 1.0, (4, 2))
        got, err = refits(moved)
        want, want_err = fit_mesh(moved, img, face_errors=True)
        # The kept faces' systems are bit for bit those of a fresh assembly.
        fresh = F._face_equations(moved, img, no_progress)[2].local
        for a, b in zip(refits.keep[1], fresh):
            np.testing.assert_array_equal(a, b)
        if cg:
            np.testing.assert_allclose(got.colors, want.colors, rtol=0, atol=1e-8)
            np.testing.assert_allclose(got.gradients, want.gradients, rtol=0, atol=1e-8)
            np.testing.assert_allclose(err, want_err, rtol=1e-7)
        else:
            np.testing.assert_array_equal(got.colors, want.colors)
            np.testing.assert_array_equal(err, want_err)
        current = got
