"""Torn edges: the model, its validation, the renderer, the fit, the files and the CLI."""

import json
import os

import numpy as np
import pytest

import reference as ref
from gradmesh.cli.main import main
from gradmesh.coords import cmv_interpolate
from gradmesh.fit import fit_mesh
from gradmesh.formats import gmz, jsonfile
from gradmesh.mesh import GradientMesh
from gradmesh.raster import render

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
DATA = os.path.join(ROOT, "tests", "data")


def two_quads(seed=0, k=1):
    """The 4 x 2 example of docs/mesh-format.md, random data, torn along (1, 4), the
    right face with its own data at nodes 1 and 4."""
    rng = np.random.default_rng(seed)
    pos = [[0, 0], [2, 0], [4, 0], [0, 2], [2, 2], [4, 2]]
    ch = ("Y",) if k == 1 else ("R", "G", "B")
    return GradientMesh(pos, [[0, 1, 4, 3], [1, 2, 5, 4]], width=4, height=2, channels=ch,
                        colors=rng.random((6, k)), gradients=rng.normal(0, 0.2, (6, k, 2)),
                        tears=[[1, 4]], corners=[[1, 1], [1, 4]],
                        corner_colors=rng.random((2, k)),
                        corner_gradients=rng.normal(0, 0.2, (2, k, 2)))


def grid_torn(seed=1):
    """A 3 x 2 grid of 10 px cells, torn along x = 10 from the top border to the
    bottom one (edges (1, 5), (5, 9)), random data per sector."""
    mesh = GradientMesh.regular(30, 20, 2, 3, ("R", "G", "B"))
    mesh.tears = np.array([[1, 5], [9, 5]])
    sector, owner = mesh.corner_sectors()
    rng = np.random.default_rng(seed)
    mesh.set_sector_data(sector, rng.random((len(owner), 3)),
                         rng.normal(0, 0.05, (len(owner), 3, 2)))
    return GradientMesh(mesh.positions, mesh.faces, width=30, height=20, channels=mesh.channels,
                        colors=mesh.colors, gradients=mesh.gradients, tears=mesh.tears,
                        corners=mesh.corners, corner_colors=mesh.corner_colors,
                        corner_gradients=mesh.corner_gradients)


def face_data(mesh, f):
    """The colours and gradients face f sees at its corners."""
    index, colors, gradients = mesh.corner_data()
    _, offsets = mesh.flat_faces()
    rows = index[offsets[f]:offsets[f + 1]]
    return colors[rows], gradients[rows]


def face_interpolant(mesh, f, pts):
    c, g = face_data(mesh, f)
    return cmv_interpolate(mesh.positions[mesh.faces[f]], c, g, pts)


def test_sectors_split_at_the_tear_and_rejoin_nowhere_else():
    mesh = grid_torn()
    sector, owner = mesh.corner_sectors()
    # Nodes 1, 5, 9 lie on the tear: two sectors each; 12 nodes + 3 extra.
    assert len(owner) == 15 and sorted(owner[12:]) == [1, 5, 9]
    assert len(mesh.corners) == 4   # faces 1 and 4 right of x = 10: (1,1),(1,5),(4,5),(4,9)
    assert sorted(map(tuple, mesh.corners.tolist())) == [(1, 1), (1, 5), (4, 5), (4, 9)]


def test_render_steps_across_the_torn_edge_and_not_across_untorn_ones():
    mesh = grid_torn()
    img = render(mesh, scale=8)
    ys = (np.arange(160) + 0.5) / 8
    # Columns 79 and 80 are 1/16 px left and right of x = 10 (torn); 159/160 of x = 20.
    for col, face_rows in ((79, (0, 3)), (80, (1, 4)), (159, (1, 4)), (160, (2, 5))):
        x = (col + 0.5) / 8
        for f, sel in zip(face_rows, (ys < 10, ys > 10)):
            pts = np.column_stack([np.full(sel.sum(), x), ys[sel]])
            np.testing.assert_allclose(img[sel, col], face_interpolant(mesh, f, pts), rtol=0,
                                       atol=1e-9)
    on_torn = np.column_stack([np.full(9, 10.0), np.linspace(0.5, 9.5, 9)])
    on_untorn = np.column_stack([np.full(9, 20.0), np.linspace(0.5, 9.5, 9)])
    jump = np.abs(face_interpolant(mesh, 0, on_torn) - face_interpolant(mesh, 1, on_torn))
    assert jump.max() > 0.05
    # Across the untorn edge x = 20 the two faces agree (each is the edge's Hermite of
    # the shared node data there).
    np.testing.assert_allclose(face_interpolant(mesh, 1, on_untorn),
                               face_interpolant(mesh, 2, on_untorn), rtol=0, atol=1e-12)


def test_two_face_render_matches_plain_numpy_quadrature():
    mesh = two_quads()
    img = render(mesh, scale=2)
    for r in range(4):
        for c in range(8):
            x, y = (c + 0.5) / 2, (r + 0.5) / 2
            f = 0 if x < 2 else 1
            poly = mesh.positions[mesh.faces[f]]
            colors, grads = face_data(mesh, f)
            data = ref.data_from_gradients(poly, colors[:, 0], grads[:, 0])
            expected = ref.cmv_quadrature(poly, data, np.array([x, y]))
            assert abs(img[r, c, 0] - expected) <= 1e-9, (r, c, img[r, c, 0], expected)


def test_json_v2_round_trip_and_v1_for_untorn():
    mesh = two_quads(k=3)
    text = jsonfile.to_text(mesh)
    doc = json.loads(text)
    assert doc["version"] == 2 and list(doc)[-4:] == ["tears", "corners", "corner_colors",
                                                      "corner_gradients"]
    back = jsonfile.parse(text)
    assert jsonfile.to_text(back) == text
    for name in ("positions", "colors", "gradients", "tears", "corners", "corner_colors",
                 "corner_gradients"):
        np.testing.assert_array_equal(getattr(back, name), getattr(mesh, name))
    plain = GradientMesh.regular(4, 2, 1, 2, ("Y",))
    assert json.loads(jsonfile.to_text(plain))["version"] == 1


def test_v1_files_load_unchanged():
    for name in ("moved_v1.gmz", "moved_v1_exact.gmz"):
        mesh = gmz.read(os.path.join(DATA, name))
        assert not mesh.is_torn
        again = gmz.decode(gmz.encode(mesh, exact=True))
        np.testing.assert_array_equal(again.colors, mesh.colors)
    mesh = GradientMesh.regular(6, 4, 2, 3, ("R", "G", "B"))
    mesh.colors[:] = np.random.default_rng(5).random(mesh.colors.shape)
    text = jsonfile.to_text(mesh)
    assert jsonfile.to_text(jsonfile.parse(text)) == text and '"version": 1' in text


@pytest.mark.parametrize("exact", [True, False])
def test_gmz_round_trip_of_a_torn_mesh(exact):
    mesh = grid_torn()
    data = gmz.encode(mesh, exact=exact)
    back = gmz.decode(data)
    expected = mesh if exact else gmz.quantise(mesh).mesh
    for name in ("positions", "colors", "gradients", "tears", "corners", "corner_colors",
                 "corner_gradients"):
        np.testing.assert_array_equal(getattr(back, name), getattr(expected, name))
    assert gmz.encode(back, exact=exact) == data or not exact
    # The file still steps across the tear.
    np.testing.assert_allclose(render(back), render(mesh), rtol=0, atol=1e-9 if exact else 2e-3)


def test_untorn_gmz_has_no_section_4():
    mesh = GradientMesh.regular(6, 4, 2, 3, ("Y",))
    torn = two_quads()
    assert len(gmz.encode(mesh, exact=True)) < len(gmz.encode(torn, exact=True))
    assert not gmz.decode(gmz.encode(mesh)).is_torn


@pytest.mark.parametrize("change, match", [
    (lambda d: d["tears"].append([0, 5]), r"tear 1: \(0, 5\) is not an edge of the mesh"),
    (lambda d: d["tears"].append([0, 1]), r"tear 1: edge \(0, 1\) lies on the image border"),
    (lambda d: d["tears"].append([4, 1]), r"tear 1: edge \(4, 1\) is listed twice"),
    (lambda d: d["corners"].__setitem__(0, [0, 2]), r"corner override 0: node 2 is not a corner "
                                                    r"of face 0"),
    (lambda d: d["corners"].__setitem__(0, [7, 1]), r"corner override 0: face index 7"),
    (lambda d: d["corner_colors"].__setitem__(0, [float("nan")]),
     r"corner_colors: corner override 0 has a non-finite value"),
    (lambda d: d["corner_gradients"].__setitem__(1, [[1e999, 0.0]]),
     r"corner_gradients: corner override 1 has a non-finite value"),
    (lambda d: d.__setitem__("tears", []), r"share an untorn edge at node"),
    (lambda d: d.__setitem__("version", 1), r"unknown keys .*torn edges need version 2"),
])
def test_bad_v2_documents_are_rejected(change, match):
    doc = jsonfile.to_dict(two_quads())
    change(doc)
    with pytest.raises(ValueError, match=match):
        jsonfile.from_dict(doc)


def test_a_tear_ending_inside_must_rejoin():
    # A 2 x 2 grid of 2 px cells; tearing only (1, 4) ends at the centre node 4.
    mesh = GradientMesh.regular(4, 4, 2, 2, ("Y",))
    with pytest.raises(ValueError, match="a tear ends at node 4 inside the image"):
        GradientMesh(mesh.positions, mesh.faces, width=4, height=4, channels=("Y",),
                     tears=[[1, 4]], corners=[[1, 1], [1, 4]], corner_colors=[[1.0], [1.0]])
    # With the data rejoining at node 4 it is valid, and so is a tear to the border.
    GradientMesh(mesh.positions, mesh.faces, width=4, height=4, channels=("Y",),
                 tears=[[1, 4]], corners=[[1, 1]], corner_colors=[[1.0]])
    GradientMesh(mesh.positions, mesh.faces, width=4, height=4, channels=("Y",),
                 tears=[[1, 4], [4, 7]], corners=[[1, 1], [1, 4], [3, 4], [3, 7]],
                 corner_colors=[[1.0]] * 4)


@pytest.mark.parametrize("change, words", [
    (lambda d: d["tears"].append([0, 5]), "is not an edge of the mesh"),
    (lambda d: d["corners"].__setitem__(0, [0, 2]), "is not a corner of face 0"),
    (lambda d: d["corner_colors"].__setitem__(0, [float("inf")]), "non-finite"),
])
def test_cli_rejects_bad_v2_files_with_exit_2_and_writes_nothing(tmp_path, capsys, change,
                                                                 words):
    doc = jsonfile.to_dict(two_quads())
    change(doc)
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps(doc))
    before = set(os.listdir(tmp_path))
    for argv in (["rasterize", str(bad), "-o", str(tmp_path / "out.png")],
                 ["export", str(bad), "-o", str(tmp_path / "out.pdf")]):
        code = main(argv)
        err = capsys.readouterr().err
        lines = err.strip().splitlines()
        assert code == 2 and len(lines) == 1 and words in lines[0], err
    assert set(os.listdir(tmp_path)) == before


def test_fit_gives_each_sector_its_own_unknowns():
    # A vertical step at x = 10 on the tear line: the torn fit reproduces it,
    # the untorn one cannot.
    h, w = 20, 30
    img = np.zeros((h, w, 3))
    img[:, 10:] = [0.9, 0.5, 0.1]
    img[:, :10] = [0.1, 0.2, 0.3]
    torn = fit_mesh(grid_torn(), img, reg=0)
    plain = fit_mesh(GradientMesh.regular(30, 20, 2, 3, ("R", "G", "B")), img, reg=0)
    err_torn = np.abs(render(torn) - img).max()
    err_plain = np.abs(render(plain) - img).max()
    assert err_torn < 1e-6 < 0.1 < err_plain
    # The tears survive the refit, and the data still rejoin where required.
    np.testing.assert_array_equal(torn.tears, grid_torn().tears)
    torn.validate()


def test_optimiser_refuses_a_torn_mesh():
    from gradmesh.optimize import optimize_positions

    with pytest.raises(ValueError, match="without torn edges"):
        optimize_positions(grid_torn(), np.zeros((20, 30, 3)))


def edge_positions(mesh, edges):
    """Edges as sets of their two end positions (node ids change in simplification)."""
    return {frozenset(map(tuple, mesh.positions[list(e)].tolist())) for e in edges}


@pytest.mark.parametrize("threshold", [20.0, 1e6])
def test_tears_survive_simplification_and_refit(threshold):
    from gradmesh.simplify import simplify

    # Two smooth ramps meeting in a step at x = 12 (a column of the 2 px grid),
    # torn along it from the top border to the bottom one.
    x = np.arange(24) + 0.5
    img = np.where(x < 12, 0.1 + 0.01 * x, 0.9 - 0.01 * x)[None, :, None] * np.ones((16, 1, 1))
    mesh = GradientMesh.regular(24, 16, 8, 12, ("Y",))
    col = np.flatnonzero(mesh.positions[:, 0] == 12)
    col = col[np.argsort(mesh.positions[col, 1])]
    torn = fit_mesh(GradientMesh(mesh.positions, mesh.faces, width=24, height=16,
                                 channels=("Y",), tears=np.stack([col[:-1], col[1:]], 1)), img,
                    reg=0)
    assert np.abs(render(torn) - img).max() < 1e-5     # float32 render
    out = simplify(torn, img, [threshold], refit=False)[0].mesh
    out.validate()
    assert not len(out.corners)                        # node data until refitted
    assert out.n_nodes < 0.6 * mesh.n_nodes           # the sides did merge
    # The chain is still there, as edges of two faces each, and torn.
    assert edge_positions(out, out.tears) == edge_positions(torn, torn.tears)
    flat, offsets = out.flat_faces()
    pairs = np.sort(np.stack([flat, flat[out._next(offsets)]], 1), axis=1)
    for e in np.sort(out.tears, axis=1):
        assert (pairs == e).all(axis=1).sum() == 2
    # The refit has a sector per side: both ramps and the step exactly.
    assert np.abs(render(fit_mesh(out, img, reg=0)) - img).max() < 1e-5
    assert np.abs(render(simplify(torn, img, [threshold])[0].mesh) - img).max() < 1e-3
    untorn = fit_mesh(GradientMesh(out.positions, out.faces, width=24, height=16,
                                   channels=("Y",)), img, reg=0)
    assert np.abs(render(untorn) - img).max() > 0.1


def test_choose_tears_tears_a_step_and_gains():
    from gradmesh.tears import choose_tears, edge_contrast

    img = np.zeros((20, 30, 3))
    img[:, 10:] = 1.0
    mesh = fit_mesh(GradientMesh.regular(30, 20, 2, 3, ("R", "G", "B")), img)
    edges, contrast, offset = edge_contrast(mesh, img)
    strong = contrast > 100
    assert {tuple(e) for e in edges[strong].tolist()} == {(1, 5), (5, 9)}
    # The step at x = 10 (a ramp from 9.5 to 10.5 in the bilinear image) is on the edge.
    np.testing.assert_allclose(offset[strong], 0.0, atol=1e-12)
    tried = []
    torn = choose_tears(mesh, img, reg=0, log=tried)
    assert {tuple(sorted(t)) for t in torn.tears.tolist()} == {(1, 5), (5, 9)}
    assert tried and tried[0].gain > 10
    assert np.abs(render(torn) - img).max() < 1e-6


def test_deformation_carries_the_tears_and_turns_override_gradients():
    from gradmesh.deform import Cage, deform_mesh
    from gradmesh.deform.maps import map_jacobian

    cells = [[0, 1, 6, 4, 5], [1, 2, 3, 4, 6]]
    rest = Cage("network", [(0, 0), (15, 0), (30, 0), (30, 20), (15, 20), (0, 20), (15, 10)],
                cells)
    moved = Cage("network", [(0, 0), (17, 0), (30, 0), (30, 20), (13, 20), (0, 20), (16, 9)],
                 cells)
    mesh = grid_torn()
    out = deform_mesh(mesh, rest, moved)
    np.testing.assert_array_equal(out.tears, mesh.tears)
    np.testing.assert_array_equal(out.corners, mesh.corners)
    np.testing.assert_array_equal(out.corner_colors, mesh.corner_colors)
    nodes = mesh.corners[:, 1]
    jac = map_jacobian(mesh.positions[nodes], rest, moved)
    np.testing.assert_allclose(np.einsum("mkj,mji->mki", out.corner_gradients, jac),
                               mesh.corner_gradients, rtol=0, atol=1e-12)
    assert not np.allclose(out.corner_gradients, mesh.corner_gradients)


def test_export_lattice_samples_each_side_with_its_own_data():
    from gradmesh.export.lattice import sample_grid

    mesh = grid_torn()
    grid = sample_grid(mesh, 2)          # the interpolant at (c / 2, r / 2), clipped
    ys = np.arange(1, 20) / 2            # rows inside the top row of faces (y < 10)
    for x, f in ((9.5, 0), (10.5, 1)):   # half a pixel left and right of the tear
        pts = np.column_stack([np.full(len(ys), x), ys])
        want = np.clip(face_interpolant(mesh, f, pts), 0, 1)
        np.testing.assert_allclose(grid[1:20, int(2 * x)], want, rtol=0, atol=1e-5)


def test_vectorize_tears_flag(tmp_path, capsys):
    from gradmesh.io import write_image

    img = np.full((40, 48, 3), 0.2, np.float32)
    img[:, 21:] = 0.8                                   # a step at x = 21
    path = tmp_path / "step.png"
    write_image(str(path), img, bits=8)
    out = tmp_path / "m.json"
    assert main(["vectorize", str(path), "-o", str(out), "--preset", "fast", "--tears",
                 "auto"]) == 0
    lines = [l for l in capsys.readouterr().out.splitlines() if l.startswith("tears: ")]
    assert len(lines) == 1, lines
    mesh = jsonfile.read(str(out))
    assert ("none kept" in lines[0]) == (not mesh.is_torn)
    assert main(["vectorize", str(path), "-o", str(tmp_path / "x.json"), "--tears", "on"]) == 2
    assert "--tears" in capsys.readouterr().err
    assert not (tmp_path / "x.json").exists()
