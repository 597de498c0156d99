"""``gradmesh deform`` and ``gradmesh demo deform``: outputs, messages, failures."""

import json
import os

import numpy as np
import pytest

from gradmesh.formats import jsonfile
from gradmesh.cli.main import main
from gradmesh.io import read_image, write_image
from gradmesh.mesh import GradientMesh

CELLS = [[0, 1, 6, 4, 5], [1, 2, 3, 4, 6]]
REST = [(0, 0), (32, 0), (64, 0), (64, 48), (32, 48), (0, 48), (32, 24)]
MOVED = [(0, 0), (38, 0), (64, 0), (64, 48), (28, 48), (0, 48), (36, 22)]


def cage_file(path, verts, cells=CELLS, **extra):
    data = {"format": "gradmesh-cage", "version": 1, "kind": "network",
            "vertices": [list(map(float, v)) for v in verts], "cells": cells, **extra}
    path.write_text(json.dumps(data))
    return str(path)


@pytest.fixture
def files(tmp_path):
    rng = np.random.default_rng(0)
    img = tmp_path / "in.png"
    write_image(str(img), rng.random((48, 64, 3)))
    return {"img": str(img), "rest": cage_file(tmp_path / "rest.json", REST),
            "moved": cage_file(tmp_path / "moved.json", MOVED), "dir": tmp_path}


def run(argv, capsys):
    code = main(argv)
    out = capsys.readouterr()
    return code, out.out, out.err


def assert_fails(code, err, pattern, path):
    assert code == 2
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("gradmesh: error:"), err
    assert pattern in lines[0], lines[0]
    assert not os.path.exists(path)
    if os.path.isdir(os.path.dirname(path)):  # no temporary file left behind either
        assert not [f for f in os.listdir(os.path.dirname(path)) if f.startswith(".")]


def test_deform_image(files, capsys):
    out = str(files["dir"] / "out.png")
    code, stdout, err = run(["deform", files["img"], "--cage", files["rest"], "--to",
                             files["moved"], "-o", out, "--background", "1,0,0"], capsys)
    assert code == 0, err
    assert "64x48" in stdout and "2-cell network" in stdout and "wrote" in stdout
    res = read_image(out).pixels
    assert res.shape == (48, 64, 3)
    # The cage covers the image and keeps its border: nothing is background.
    assert not np.all(res[2:-2, 2:-2] == [1, 0, 0], axis=-1).any()


def test_deform_mesh_to_mesh_and_image(files, capsys):
    mesh = GradientMesh.regular(64, 48, 6, 8, ("R", "G", "B"))
    mesh.colors[:] = np.random.default_rng(1).random(mesh.colors.shape)
    src = str(files["dir"] / "m.json")
    jsonfile.write(mesh, src)
    out = str(files["dir"] / "m2.json")
    code, stdout, err = run(["deform", src, "--cage", files["rest"], "--to", files["moved"],
                             "-o", out, "--interpolant", "mv"], capsys)
    assert code == 0, err
    moved = jsonfile.read(out)
    assert moved.n_nodes == mesh.n_nodes and not np.allclose(moved.positions, mesh.positions)
    png = str(files["dir"] / "m2.png")
    code, _, err = run(["deform", src, "--cage", files["rest"], "--to", files["moved"], "-o", png],
                       capsys)
    assert code == 0, err
    assert read_image(png).pixels.shape == (48, 64, 3)


def test_structure_differs(files, capsys):
    other = cage_file(files["dir"] / "other.json", MOVED + [(16, -10)],
                      cells=[[0, 1, 6, 4, 5], [1, 2, 3, 4, 6], [0, 7, 1]])
    out = str(files["dir"] / "out.png")
    code, _, err = run(["deform", files["img"], "--cage", files["rest"], "--to", other, "-o", out],
                       capsys)
    assert_fails(code, err, "vertices", out)


def test_self_intersecting_cell(files, capsys):
    bad = list(MOVED)
    bad[6] = (70, 24)  # the shared interior vertex pulled through the right cell's edge
    path = cage_file(files["dir"] / "bad.json", bad)
    out = str(files["dir"] / "out.png")
    code, _, err = run(["deform", files["img"], "--cage", files["rest"], "--to", path, "-o", out],
                       capsys)
    assert_fails(code, err, "self-intersects", out)


@pytest.mark.parametrize("argv, pattern", [
    (["-o", "{dir}/out.json"], "image input gives an image output"),
    (["-o", "{dir}/out.png", "--background", "2"], "--background"),
    (["-o", "{dir}/out.png", "--background", "0.1,0.2"], "background must have 1 or 3"),
    (["-o", "{dir}/out.png", "--interpolant", "wachspress"], "--interpolant"),
    (["-o", "{dir}/missing/out.png"], "does not exist"),
])
def test_bad_arguments(files, capsys, argv, pattern):
    argv = [a.format(dir=files["dir"]) for a in argv]
    code, _, err = run(["deform", files["img"], "--cage", files["rest"], "--to", files["moved"]]
                       + argv, capsys)
    assert_fails(code, err, pattern, argv[1])


def test_bad_cage_file(files, capsys):
    path = files["dir"] / "v2.json"
    path.write_text(json.dumps({"format": "gradmesh-cage", "version": 2, "kind": "network",
                                "vertices": [], "cells": []}))
    out = str(files["dir"] / "out.png")
    code, _, err = run(["deform", files["img"], "--cage", str(path), "--to", files["moved"],
                        "-o", out], capsys)
    assert_fails(code, err, "unsupported cage version 2", out)


def test_demo_deform_writes_png(tmp_path, capsys):
    out = tmp_path / "deform.png"
    code, stdout, err = run(["demo", "deform", "-o", str(out)], capsys)
    assert code == 0, err
    assert out.exists() and "MV and CMV" in stdout
    assert read_image(str(out)).pixels.shape[1] > 600  # three panels side by side


def cages():
    from gradmesh.deform import Cage

    return Cage("network", REST, CELLS), Cage("network", MOVED, CELLS)


@pytest.mark.parametrize("interp", ["cmv", "mv"])
def test_deform_image_matches_the_api(files, capsys, interp):
    from gradmesh.deform import deform_image

    out = str(files["dir"] / "out.png")
    code, _, err = run(["deform", files["img"], "--cage", files["rest"], "--to", files["moved"],
                        "-o", out, "--interpolant", interp, "--background", "1,0,0"], capsys)
    assert code == 0, err
    rest, moved = cages()
    src = read_image(files["img"]).pixels
    ref = np.clip(deform_image(src, rest, moved, interp, (1, 0, 0)), 0, 1)
    got = read_image(out).pixels
    assert np.abs(got - ref).max() <= 1 / 255
    # The comparison tells the cages and the interpolants apart.
    swapped = np.clip(deform_image(src, moved, rest, interp, (1, 0, 0)), 0, 1)
    other = np.clip(deform_image(src, rest, moved, {"cmv": "mv", "mv": "cmv"}[interp],
                                 (1, 0, 0)), 0, 1)
    assert np.abs(swapped - ref).max() > 0.2 and np.abs(other - ref).max() > 0.05


def test_deform_mesh_matches_the_api(files, capsys):
    from gradmesh.deform import deform_mesh

    mesh = GradientMesh.regular(64, 48, 6, 8, ("R", "G", "B"))
    mesh.colors[:] = np.random.default_rng(1).random(mesh.colors.shape)
    src = str(files["dir"] / "m.json")
    jsonfile.write(mesh, src)
    rest, moved = cages()
    positions = {}
    for interp in ("cmv", "mv"):
        out = str(files["dir"] / f"{interp}.json")
        code, _, err = run(["deform", src, "--cage", files["rest"], "--to", files["moved"],
                            "-o", out, "--interpolant", interp], capsys)
        assert code == 0, err
        got = jsonfile.read(out)
        ref = deform_mesh(jsonfile.read(src), rest, moved, interp)
        assert np.abs(got.positions - ref.positions).max() <= 1e-12
        assert np.abs(got.gradients - ref.gradients).max() <= 1e-12
        assert np.array_equal(got.colors, ref.colors)
        positions[interp] = got.positions
    assert np.abs(positions["cmv"] - positions["mv"]).max() > 0.1
    swapped = deform_mesh(jsonfile.read(src), moved, rest, "cmv")
    assert np.abs(swapped.positions - positions["cmv"]).max() > 1.0


def test_deform_image_with_a_bspline_cage(files, capsys):
    from gradmesh.deform import Cage, deform_image

    ctrl = [(12.0, 8.0), (50.0, 6.0), (58.0, 30.0), (34.0, 44.0), (8.0, 32.0)]
    moved = [(14.0, 10.0), (54.0, 4.0), (60.0, 34.0), (30.0, 42.0), (6.0, 28.0)]
    paths = {}
    for name, pts in (("rest", ctrl), ("moved", moved)):
        Cage("bspline", pts).to_json(files["dir"] / f"b{name}.json")
        paths[name] = str(files["dir"] / f"b{name}.json")
    out = str(files["dir"] / "out.png")
    code, stdout, err = run(["deform", files["img"], "--cage", paths["rest"], "--to",
                             paths["moved"], "-o", out], capsys)
    assert code == 0, err
    assert "B-spline cage of 5 control points" in stdout and "wrote" in stdout
    ref = np.clip(deform_image(read_image(files["img"]).pixels, Cage("bspline", ctrl),
                               Cage("bspline", moved)), 0, 1)
    assert np.abs(read_image(out).pixels - ref).max() <= 1 / 255
    assert (ref == 0).all(axis=-1).mean() > 0.2  # outside the curve: background
    code, _, err = run(["deform", files["img"], "--cage", paths["rest"], "--to", paths["moved"],
                        "-o", out, "--interpolant", "mv"], capsys)
    assert code == 2 and "does not apply" in err
