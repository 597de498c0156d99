"""Cage validation and the cage file format: one clear error per problem, round trips."""

import json

import numpy as np
import pytest

from gradmesh.deform import Cage, check_pair

SQUARES = [(0, 0), (1, 0), (2, 0), (2, 1), (1, 1), (0, 1)]
CELLS = [[0, 1, 4, 5], [1, 2, 3, 4]]


def test_round_trip(tmp_path):
    cage = Cage("network", SQUARES, CELLS, {(1, 4): ((1.2, 0.3), (0.9, 0.7))})
    path = tmp_path / "c.json"
    cage.to_json(path)
    back = Cage.from_json(path)
    assert back.cells == cage.cells and np.array_equal(back.vertices, cage.vertices)
    assert np.array_equal(back.edge_handles(4, 1), [(0.9, 0.7), (1.2, 0.3)])
    assert json.loads(path.read_text())["format"] == "gradmesh-cage"


@pytest.mark.parametrize("verts, cells, handles, message", [
    (SQUARES, [[0, 1, 4, 5], [1, 2, 3, 9]], {}, "out of range"),
    (SQUARES, [[0, 1, 4, 5], [1, 2, 3, 3]], {}, "more than once"),
    (SQUARES, [[0, 1, 4, 5], [1, 2]], {}, "needs at least 3"),
    (SQUARES, [[0, 1, 4, 5], [1, 2, 3, 4], [0, 1, 4]], {}, "same direction"),
    ([(0, 0), (3, 0), (0, 1), (2, 2)], [[0, 1, 2, 3]], {}, "cell 0 self-intersects"),
    (SQUARES, [[0, 1, 4, 5]], {}, "not used"),
    (SQUARES + [(1.5, 0.5)], [[0, 1, 4, 5], [1, 2, 3, 4], [1, 6, 4]], {}, "shared by 3"),
    (SQUARES + [(1, 0.5)], [[0, 1, 6, 4, 5], [1, 2, 3, 4]], {}, "T-junction"),
    (SQUARES + [(0.2, 0.2), (0.6, 0.2), (0.4, 0.6)], [[0, 1, 4, 5], [1, 2, 3, 4], [6, 7, 8]], {},
     "inside cell 0"),
    (SQUARES, CELLS, {(0, 2): ((0, 0), (1, 1))}, "not an edge"),
    # The shared edge bulges through the right cell's top edge.
    (SQUARES, CELLS, {(1, 4): ((2.5, 1.5), (-0.5, 1.5))},
     "cell 1 self-intersects (with its curved"),
    ([(0, 0), (1, 0), (np.nan, 1)], [[0, 1, 2]], {}, "not finite"),
])
def test_invalid_networks(verts, cells, handles, message):
    with pytest.raises(ValueError, match=message.replace("(", r"\(").replace(")", r"\)")):
        Cage("network", verts, cells, handles)


def test_cells_may_share_a_vertex_only():
    cage = Cage("network", SQUARES[:4] + [(1, 1), (0, 1)], [[0, 1, 4, 5], [1, 2, 3]])
    assert len(cage.edges()) == 7


def test_bspline_cages():
    ok = Cage("bspline", [(0, 0), (2, 0), (3, 2), (1, 3), (-1, 2)])
    assert ok.n_vertices == 5
    with pytest.raises(ValueError, match="not strictly convex"):
        Cage("bspline", [(0, 0), (2, 0), (1, 0.2), (2, 2), (0, 2)])
    with pytest.raises(ValueError, match="control points only"):
        Cage("bspline", [(0, 0), (2, 0), (1, 2)], [[0, 1, 2]])


def test_pairs():
    square = [(0, 0), (1, 0), (1, 1), (0, 1)]
    mirrored = [(-x, y) for x, y in square]
    with pytest.raises(ValueError, match="cell 0 is turned inside out"):
        check_pair(Cage("network", square, [[0, 1, 2, 3]]),
                   Cage("network", mirrored, [[0, 1, 2, 3]]))
    rest = Cage("network", SQUARES, CELLS)
    with pytest.raises(ValueError, match="bspline cage"):
        check_pair(rest, Cage("bspline", [(0, 0), (2, 0), (1, 2)]))
    other = Cage("network", SQUARES, [[0, 1, 4, 5], [4, 1, 2, 3]])
    with pytest.raises(ValueError, match="cell 1 differs"):
        check_pair(rest, other)


@pytest.mark.parametrize("data, message", [
    ([], "JSON object"),
    ({"format": "x", "version": 1}, "format must be"),
    ({"format": "gradmesh-cage", "version": 1, "kind": "network", "vertices": SQUARES,
      "cells": CELLS, "colour": 1}, "unknown key 'colour'"),
    ({"format": "gradmesh-cage", "version": 1, "vertices": SQUARES}, "no 'kind'"),
    ({"format": "gradmesh-cage", "version": 1, "kind": "mesh", "vertices": SQUARES}, "kind must"),
    ({"format": "gradmesh-cage", "version": 1, "kind": "network", "vertices": SQUARES,
      "cells": CELLS, "handles": [{"edge": [1, 4]}]}, "keys 'edge' and 'points'"),
    ({"format": "gradmesh-cage", "version": 1, "kind": "network", "vertices": [[0, 0], [1]],
      "cells": CELLS}, "pairs"),
])
def test_bad_files(tmp_path, data, message):
    path = tmp_path / "c.json"
    path.write_text(json.dumps(data))
    with pytest.raises(ValueError, match=message) as info:
        Cage.from_json(path)
    assert str(path) in str(info.value) and "\n" not in str(info.value)
    with pytest.raises(ValueError, match="not valid JSON"):
        path.write_text("{")
        Cage.from_json(path)
