"""Tests for gradmesh.mesh: the GradientMesh model, its validation and JSON format."""

import json
import pathlib
import re

import numpy as np
import pytest

from gradmesh.formats import jsonfile
from gradmesh.mesh import GradientMesh

RGB = ("R", "G", "B")
# A 3 x 4 grid of 10 x 10 cells on a 40 x 30 image.  Node (i, j) is
# i * 5 + j; face 5 is cell (1, 1) = nodes [6, 7, 12, 11], an interior face
# whose top edge 6 -> 7 it shares with face 1 = [1, 2, 7, 6].
W, H, ROWS, COLS = 40, 30, 3, 4


@pytest.fixture
def mesh():
    m = GradientMesh.regular(W, H, ROWS, COLS, RGB)
    rng = np.random.default_rng(1234)
    # Arbitrary doubles, so the JSON float formatting is really exercised.
    m.colors[:] = rng.random(m.colors.shape)
    m.gradients[:] = rng.normal(size=m.gradients.shape) * 1e-3
    return m


def write_doc(path, doc):
    path.write_text(json.dumps(doc))
    return path


def split_top_edge(doc, both_faces):
    """Insert node 20 at the midpoint (15, 10) of edge 6-7 into face 5 and,
    if ``both_faces``, into face 1 too (else that leaves a T-junction)."""
    doc["positions"].append([15.0, 10.0])
    doc["colors"].append([0.0, 0.0, 0.0])
    doc["gradients"].append([[0.0, 0.0]] * 3)
    doc["faces"][5] = [6, 20, 7, 12, 11]
    if both_faces:
        doc["faces"][1] = [1, 2, 7, 20, 6]
    return doc


# ----------------------------------------------------------------------
# Valid meshes


def test_regular_grid_layout():
    m = GradientMesh.regular(W, H, ROWS, COLS, RGB)
    assert (m.n_nodes, m.n_faces, m.n_channels) == (20, 12, 3)
    assert m.n_scalars == 20 * 3 * 3
    assert m.positions[7].tolist() == [20.0, 10.0]          # node (1, 2)
    assert m.positions[-1].tolist() == [float(W), float(H)]  # last node on the corner
    assert m.faces[5].tolist() == [6, 7, 12, 11]
    np.testing.assert_array_equal(m.face_areas(), np.full(12, 100.0))
    assert m.face_polygon(5).tolist() == [[10, 10], [20, 10], [20, 20], [10, 20]]
    assert not m.colors.any() and not m.gradients.any()
    assert m.gradients.shape == (20, 3, 2)


def test_regular_grid_with_uneven_cells_is_valid():
    # W * j / cols is not exact in binary for these; the border nodes still are.
    m = GradientMesh.regular(97, 61, 7, 11, ("Y",), interpolant="wachspress")
    assert m.positions[:, 0].max() == 97 and m.positions[:, 1].max() == 61
    assert m.face_areas().sum() == pytest.approx(97 * 61, rel=1e-12)


@pytest.mark.parametrize("w, h, rows, cols", [(97, 61, 7, 11), (1, 1, 1, 1), (1000, 3, 3, 1000),
                                            (53, 37, 37, 53), (640, 480, 48, 64)])
def test_regular_grid_passes_the_full_validation(w, h, rows, cols):
    # regular() skips the face and edge rules (valid by construction): the
    # validating constructor must accept the same mesh and store the same faces.
    m = GradientMesh.regular(w, h, rows, cols, RGB)
    m.validate()
    full = GradientMesh(m.positions, [f.tolist() for f in m.faces], width=w, height=h,
                        channels=RGB)
    assert all(a.dtype == b.dtype == np.int64 and np.array_equal(a, b)
               for a, b in zip(m.faces, full.faces))


@pytest.mark.parametrize("kw, match", [(dict(channels="RGB"), "sequence of names"),
                                       (dict(channels=("R", "R")), "distinct"),
                                       (dict(interpolant="bogus"), "interpolant"),
                                       (dict(rows=0), "positive"),
                                       (dict(width=True), "integer"),
                                       (dict(width=2 ** 31), "larger than")])
def test_regular_grid_still_checks_its_arguments(kw, match):
    args = dict(width=W, height=H, rows=ROWS, cols=COLS, channels=RGB) | kw
    with pytest.raises(ValueError, match=match):
        GradientMesh.regular(**args)


def test_edges_are_unique_and_sorted():
    e = GradientMesh.regular(W, H, ROWS, COLS, RGB).edges()
    assert e.shape == (ROWS * (COLS + 1) + COLS * (ROWS + 1), 2)
    assert (e[:, 0] < e[:, 1]).all()
    assert [0, 1] in e.tolist() and [6, 11] in e.tolist() and [6, 12] not in e.tolist()
    assert len({tuple(r) for r in e.tolist()}) == len(e)


def test_save_load_save_is_byte_identical(mesh, tmp_path):
    first, second = tmp_path / "a.json", tmp_path / "b.json"
    jsonfile.write(mesh, first)
    loaded = jsonfile.read(first)
    jsonfile.write(loaded, second)
    assert first.read_bytes() == second.read_bytes()
    for name in ("positions", "colors", "gradients"):
        np.testing.assert_array_equal(getattr(loaded, name), getattr(mesh, name))
    assert [f.tolist() for f in loaded.faces] == [f.tolist() for f in mesh.faces]
    assert (loaded.width, loaded.height, loaded.channels, loaded.interpolant) == (W, H, RGB, "cmv")


def test_file_layout(mesh, tmp_path):
    path = tmp_path / "m.json"
    jsonfile.write(mesh, path)
    text = path.read_text()
    doc = json.loads(text)
    assert list(doc) == ["format", "version", "width", "height", "channels", "interpolant",
                         "positions", "colors", "gradients", "faces"]
    assert doc["format"] == "gradmesh" and doc["version"] == 1
    lines = text.splitlines()
    # One node / face per line, shortest round-trip floats.
    assert lines[lines.index('  "positions": [') + 1] == "    [0.0, 0.0],"
    assert f"    {json.dumps(mesh.colors[3].tolist())}," in lines
    assert repr(float(mesh.colors[3, 0])) in lines[lines.index('  "colors": [') + 4]
    assert lines[-2:] == ["  ]", "}"] and text.endswith("}\n")
    assert jsonfile.to_dict(mesh) == doc


def test_dict_round_trip(mesh):
    again = jsonfile.from_dict(jsonfile.to_dict(mesh))
    assert jsonfile.to_dict(again) == jsonfile.to_dict(mesh)


def test_polygon_faces_without_t_junction_are_valid(mesh):
    m = jsonfile.from_dict(split_top_edge(jsonfile.to_dict(mesh), both_faces=True))
    assert m.n_faces == 12 and len(m.faces[5]) == 5
    assert m.face_areas()[5] == 100.0


def test_nonconvex_face_valid_for_mean_value_only(mesh):
    doc = jsonfile.to_dict(mesh)
    doc["positions"][6] = [19.0, 19.0]   # face 5 becomes a dart, reflex at node 6
    doc["interpolant"] = "mv"
    jsonfile.from_dict(doc)
    doc["interpolant"] = "wachspress"
    with pytest.raises(ValueError, match=r"face 5: not strictly convex at node 6"):
        jsonfile.from_dict(doc)


def test_wachspress_rejects_collinear_corner(mesh):
    doc = split_top_edge(jsonfile.to_dict(mesh), both_faces=True)
    doc["interpolant"] = "wachspress"
    with pytest.raises(ValueError, match=r"face 1: not strictly convex at node 20"):
        jsonfile.from_dict(doc)


def test_copy_is_independent(mesh):
    c = mesh.copy()
    c.colors[0, 0] = 5.0
    c.faces[0][0] = 3
    c.positions[6] = [11.0, 11.0]
    assert mesh.colors[0, 0] != 5.0 and mesh.faces[0][0] == 0
    assert mesh.positions[6].tolist() == [10.0, 10.0]


def test_validate_after_in_place_edit(mesh):
    mesh.validate()
    mesh.gradients[4, 2, 1] = np.inf
    with pytest.raises(ValueError, match=r"gradients: node 4 has a non-finite value"):
        mesh.validate()


def test_to_json_failure_keeps_old_file(mesh, tmp_path, monkeypatch):
    path = tmp_path / "m.json"
    jsonfile.write(mesh, path)
    before = path.read_bytes()
    mesh.colors[0, 0] = 0.25
    monkeypatch.setattr(jsonfile, "to_text", lambda m: 1 / 0)  # fails inside the atomic write
    with pytest.raises(ZeroDivisionError):
        jsonfile.write(mesh, path)
    assert path.read_bytes() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["m.json"]


# ----------------------------------------------------------------------
# The loader rejects bad files: one corruption at a time.


def drop_interior_face(doc):
    del doc["faces"][5]


def duplicate_interior_face(doc):
    doc["faces"].append(list(doc["faces"][5]))


def duplicate_corner_face(doc):
    # Face 0's border edges then appear twice in the same direction; its
    # interior edges three times, which is reported first.
    doc["faces"].insert(1, list(doc["faces"][0]))


def reverse_face(doc):
    doc["faces"][5].reverse()


def bow_tie(doc):
    doc["faces"][5] = [6, 12, 7, 11]


def t_junction(doc):
    split_top_edge(doc, both_faces=False)


def index_out_of_range(doc):
    doc["faces"][3][2] = 25


def nan_color(doc):
    doc["colors"][3][1] = float("nan")


def infinite_position(doc):
    doc["positions"][8][0] = float("inf")


def two_channel_gradients(doc):
    doc["gradients"] = [g[:2] for g in doc["gradients"]]


def ragged_gradients(doc):
    doc["gradients"][2] = [[0.0, 0.0]]


def null_gradients(doc):
    doc["gradients"] = None


def wrong_version(doc):
    doc["version"] = 3


def float_version(doc):
    doc["version"] = 1.0


def wrong_format(doc):
    doc["format"] = "svg"


def missing_key(doc):
    del doc["faces"]


def extra_key(doc):
    doc["comment"] = "hello"


def node_outside(doc):
    doc["positions"][0] = [-1.0, 0.0]


def repeated_node(doc):
    doc["faces"][5] = [6, 7, 6, 11]


def short_face(doc):
    doc["faces"][5] = [6, 7]


def float_index(doc):
    doc["faces"][5] = [6.0, 7, 12, 11]


def unused_node(doc):
    doc["positions"].append([5.0, 5.0])
    doc["colors"].append([0.0, 0.0, 0.0])
    doc["gradients"].append([[0.0, 0.0]] * 3)


def coincident_nodes(doc):
    doc["positions"][7] = [10.0, 10.0]   # same place as node 6


def wrong_channel_count(doc):
    doc["channels"] = ["R", "G"]


def bad_interpolant(doc):
    doc["interpolant"] = "bilinear"


def zero_width(doc):
    doc["width"] = 0


def shrunk_image(doc):
    # All faces still fit, but the right-hand column of nodes is no longer
    # on the border, so their edges there have no partner.
    doc["width"] = 41


# JSON true/false are not numbers (numpy would read them as 1 and 0): each
# of these documents would otherwise load as the valid mesh it mimics.
def boolean_index(doc):
    doc["faces"][0] = [0, True, 6, 5]         # face 0 is [0, 1, 6, 5]


def boolean_coordinate(doc):
    doc["positions"][0] = [0.0, False]        # node 0 is at (0, 0)


def boolean_color(doc):
    doc["colors"][4][2] = True


def boolean_gradient(doc):
    doc["gradients"][19][1][0] = False


def boolean_width(doc):
    doc["width"] = True


def boolean_version(doc):
    doc["version"] = True                     # True == 1 in Python


def duplicate_channel_names(doc):
    doc["channels"] = ["R", "G", "R"]


def no_faces(doc):
    doc["faces"] = []


def fold_back(doc):
    # Node 20 at the midpoint of edge 6-7: face 5 runs 6 -> 7, then back to 20.
    doc["positions"].append([15.0, 10.0])
    doc["colors"].append([0.0, 0.0, 0.0])
    doc["gradients"].append([[0.0, 0.0]] * 3)
    doc["faces"][5] = [6, 7, 20, 12, 11]


def fold_back_across_the_loop_end(doc):
    # The same spike with the fold between the last edge and the first.
    fold_back(doc)
    doc["faces"][5] = [7, 20, 12, 11, 6]


CORRUPTIONS = [
    (drop_interior_face, r"face 1: edge \(7, 6\) has no neighbouring face and is not on the "
                         r"image border \(a gap"),
    (duplicate_interior_face, r"face 1: edge \(7, 6\) is used by 3 faces \(1, 5, 12\)"),
    (duplicate_corner_face, r"edge \(1, 6\) is used by 3 faces \(0, 1, 2\)"),
    (reverse_face, r"face 5: signed area -100\.0 is not positive"),
    (bow_tie, r"face 5: not simple: edges \(6, 12\) and \(7, 11\) intersect"),
    (t_junction, r"face 1: T-junction: node 20 lies inside edge \(7, 6\)"),
    (index_out_of_range, r"face 3: node index 25 is out of range \[0, 20\)"),
    (nan_color, r"colors: node 3 has a non-finite value"),
    (infinite_position, r"positions: node 8 has a non-finite value"),
    (two_channel_gradients, r"gradients must have shape \(20, 3, 2\).*got \(20, 2, 2\)"),
    (ragged_gradients, r"gradients: not a rectangular array: entry 2 has a different shape"),
    (null_gradients, r"gradients must be a list, got NoneType"),
    (wrong_version, r"unsupported version 3"),
    (float_version, r"unsupported version 1\.0"),
    (wrong_format, r"format is 'svg', expected 'gradmesh'"),
    (missing_key, r"missing keys \['faces'\]"),
    (extra_key, r"unknown keys \['comment'\]"),
    (node_outside, r"node 0 at \(-1\.0, 0\.0\) lies outside the image \[0, 40\] x \[0, 30\]"),
    (repeated_node, r"face 5: node 6 appears more than once"),
    (short_face, r"face 5: has 2 nodes, needs at least 3"),
    (float_index, r"face 5: expected a list of integer node indices"),
    (unused_node, r"node 20 is not used by any face"),
    (coincident_nodes, r"face 1: edge \(7, 6\) has zero length"),
    (wrong_channel_count, r"colors must have shape \(20, 2\)"),
    (bad_interpolant, r"interpolant must be one of"),
    (zero_width, r"width must be a positive integer"),
    (shrunk_image, r"not on the image border"),
    (boolean_index, r"face 0: expected a list of integer node indices, got \[0, True, 6, 5\]"),
    (boolean_coordinate, r"positions: expected numbers, got a boolean at index \[0, 1\]"),
    (boolean_color, r"colors: expected numbers, got a boolean at index \[4, 2\]"),
    (boolean_gradient, r"gradients: expected numbers, got a boolean at index \[19, 1, 0\]"),
    (boolean_width, r"width must be an integer, got True"),
    (boolean_version, r"unsupported version True"),
    (duplicate_channel_names, r"channels must be distinct non-empty names"),
    (no_faces, r"the mesh has no faces"),
    (fold_back, r"face 5: not simple: edges \(6, 7\) and \(7, 20\) fold back onto each other"),
    (fold_back_across_the_loop_end,
     r"face 5: not simple: edges \(6, 7\) and \(7, 20\) fold back onto each other"),
]


@pytest.mark.parametrize("corrupt, message", CORRUPTIONS, ids=[c.__name__ for c, _ in CORRUPTIONS])
def test_loader_rejects(mesh, tmp_path, corrupt, message):
    doc = jsonfile.to_dict(mesh)
    corrupt(doc)
    path = write_doc(tmp_path / "bad.json", doc)
    with pytest.raises(ValueError, match=message) as info:
        jsonfile.read(path)
    assert str(info.value).startswith(f"cannot load gradient mesh {str(path)!r}: ")
    assert "\n" not in str(info.value)


@pytest.mark.parametrize("text, message", [
    ("{not json", r"not valid JSON"),
    ("", r"not valid JSON"),
    ("[1, 2, 3]", r"expected a JSON object at the top level, got list"),
    ('{"format": "gradmesh", "format": "gradmesh"}', r"repeated keys \['format'\]"),
])
def test_loader_rejects_text(tmp_path, text, message):
    path = tmp_path / "bad.json"
    path.write_text(text)
    with pytest.raises(ValueError, match=re.escape(f"cannot load gradient mesh {str(path)!r}: ")
                       + message):
        jsonfile.read(path)


def test_loader_rejects_missing_and_binary_files(tmp_path):
    with pytest.raises(ValueError, match=r"cannot load gradient mesh .*nope\.json"):
        jsonfile.read(tmp_path / "nope.json")
    path = tmp_path / "bin.json"
    path.write_bytes(b"\xff\xfe\x00garbage")
    with pytest.raises(ValueError, match=r"cannot load gradient mesh .*bin\.json"):
        jsonfile.read(path)


def test_constructor_validates():
    with pytest.raises(ValueError, match=r"signed area -1\.0 is not positive"):
        GradientMesh([[0, 0], [1, 0], [1, 1], [0, 1]], [[0, 3, 2, 1]],
                     width=1, height=1, channels=("Y",))
    with pytest.raises(ValueError, match=r"channels must be a sequence of names"):
        GradientMesh([[0, 0], [1, 0], [1, 1], [0, 1]], [[0, 1, 2, 3]],
                     width=1, height=1, channels="RGB")
    single = GradientMesh([[0, 0], [1, 0], [1, 1], [0, 1]], [[0, 1, 2, 3]],
                          width=1, height=1, channels=("Y",))
    assert single.n_faces == 1 and single.colors.shape == (4, 1)


def test_constructor_rejects_booleans_as_numbers():
    square = [[0, 0], [1, 0], [1, 1], [0, 1]]
    kw = dict(width=1, height=1, channels=("Y",))
    with pytest.raises(ValueError, match=r"face 0: expected a list of integer node indices"):
        GradientMesh(square, [[0, np.True_, 2, 3]], **kw)
    with pytest.raises(ValueError, match=r"positions: expected numbers, got a boolean at index "
                                         r"\[1, 0\]"):
        GradientMesh([[0, 0], [True, 0], [1, 1], [0, 1]], [[0, 1, 2, 3]], **kw)
    with pytest.raises(ValueError, match=r"positions: expected numbers, got array of dtype bool"):
        GradientMesh(np.array(square, dtype=bool), [[0, 1, 2, 3]], **kw)
    # Integer and float arrays and lists of numpy integers stay accepted.
    GradientMesh(np.array(square), [np.array([0, 1, 2, 3])], **kw)
    GradientMesh(square, [list(np.arange(4))], **kw)


def test_two_triangles_tile_a_square():
    m = GradientMesh([[0, 0], [2, 0], [2, 2], [0, 2]], [[0, 1, 2], [0, 2, 3]],
                     width=2, height=2, channels=RGB)
    assert m.edges().tolist() == [[0, 1], [0, 2], [0, 3], [1, 2], [2, 3]]


def test_same_face_twice_is_an_overlap():
    square = [[0, 0], [1, 0], [1, 1], [0, 1]]
    with pytest.raises(ValueError, match=r"face 0: edge \(0, 1\) is used in the same direction "
                                         r"by faces 0, 1: they overlap"):
        GradientMesh(square, [[0, 1, 2, 3], [1, 2, 3, 0]], width=1, height=1, channels=RGB)


def test_stacked_layers_fail_the_area_check():
    # Two faces covering the whole image with separate nodes: every edge is
    # on the border and no node lies inside an edge, only the area is wrong.
    square = [[0, 0], [1, 0], [1, 1], [0, 1]]
    with pytest.raises(ValueError, match=r"face areas sum to 2\.0, not width \* height = 1"):
        GradientMesh(square + square, [[0, 1, 2, 3], [4, 5, 6, 7]],
                     width=1, height=1, channels=RGB)


def test_documented_example_is_canonical(tmp_path):
    """docs/mesh-format.md's example loads and is exactly what the writer prints."""
    doc = (pathlib.Path(__file__).parents[1] / "docs" / "mesh-format.md").read_text()
    example = re.search(r"```json\n(.*?)```", doc, re.S).group(1)
    path = tmp_path / "example.json"
    path.write_text(example)
    mesh = jsonfile.read(path)
    assert (mesh.n_nodes, mesh.n_faces, mesh.channels) == (6, 2, ("Y",))
    assert jsonfile.to_text(mesh) == example
