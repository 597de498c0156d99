"""Command line: what it prints, what it writes, and how it fails."""

import csv
import os
import re
import subprocess
import sys

import numpy as np
import pytest

from gradmesh.formats import jsonfile
from gradmesh.cli.main import main
from gradmesh.formats import gmz
from gradmesh.fit import fit_mesh, fit_quadtree, fit_regular
from gradmesh.io import read_image, write_image
from gradmesh.mesh import GradientMesh
from gradmesh.raster import render

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
SMOOTH = os.path.join(ROOT, "samples", "smooth.png")


@pytest.fixture(scope="module")
def small_image(tmp_path_factory):
    """A 48x40 crop of the synthetic sample (fast to fit)."""
    path = tmp_path_factory.mktemp("img") / "small.png"
    write_image(str(path), read_image(SMOOTH).pixels[:40, :48], bits=16)
    return str(path)


@pytest.fixture(scope="module")
def photo_image(tmp_path_factory):
    """A 48x40 crop of the cat photograph, 8-bit: detail enough that the
    simplifier's thresholds and options change its results."""
    path = tmp_path_factory.mktemp("photo") / "cat.png"
    write_image(str(path), read_image(os.path.join(ROOT, "samples", "chelsea.png"))
                .pixels[100:140, 100:148], bits=8)
    return str(path)


@pytest.fixture(scope="module")
def fitted_mesh(tmp_path_factory, photo_image):
    """``vectorize --cell 6 --threshold 0`` of the photo crop: a 9 x 8 regular mesh."""
    path = tmp_path_factory.mktemp("mesh") / "m.json"
    assert main(["vectorize", photo_image, "-o", str(path), "--cell", "6", "--threshold", "0"]) == 0
    return str(path)


def quantized(img, bits):
    """What an integer PNG of ``img`` reads back as: levels computed here."""
    maxval = 2 ** bits - 1
    levels = np.round(np.clip(img, 0.0, 1.0) * maxval)
    return levels.astype(np.float32) / np.float32(maxval)


def psnr_here(a, b):
    """PSNR of [0, 1] images, written out rather than taken from gradmesh.metrics."""
    mse = np.mean((np.asarray(a, np.float64) - np.asarray(b, np.float64)) ** 2)
    return 10.0 * np.log10(1.0 / mse)


def run(argv, capsys):
    code = main(argv)
    out = capsys.readouterr()
    return code, out.out, out.err


def assert_one_line_error(code, err, pattern):
    assert code == 2
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("gradmesh: error:"), err
    assert pattern in lines[0], lines[0]
    assert "Traceback" not in err


def test_version_and_help_via_console_script():
    exe = os.path.join(os.path.dirname(sys.executable), "gradmesh")
    cmd = [exe] if os.path.exists(exe) else [sys.executable, "-m", "gradmesh.cli.main"]
    out = subprocess.run(cmd + ["--version"], capture_output=True, text=True, check=True)
    assert out.stdout.strip().startswith("gradmesh ")
    out = subprocess.run(cmd + ["--help"], capture_output=True, text=True, check=True)
    assert "vectorize" in out.stdout and "rasterize" in out.stdout and "simplify" in out.stdout


def test_demo_writes_png(tmp_path, capsys):
    out = tmp_path / "demo.png"
    code, stdout, _ = run(["demo", "-o", str(out), "--resolution", "40"], capsys)
    assert code == 0 and out.exists() and "wrote" in stdout
    assert read_image(str(out)).pixels.shape[2] in (3, 4)


def test_vectorize_then_rasterize(tmp_path, capsys, small_image):
    mesh_path, render_path = tmp_path / "m.json", tmp_path / "r.png"
    code, stdout, err = run(["vectorize", small_image, "-o", str(mesh_path), "--cell", "8",
                             "--threshold", "0", "--render", str(render_path), "--bits", "16"],
                            capsys)
    assert code == 0, err
    assert "nodes" in stdout and "48x40" in stdout
    pixels = read_image(small_image).pixels
    # The file is the library's fit, through the library's loader.
    mesh = jsonfile.read(str(mesh_path))
    expected = fit_regular(pixels, cell=8)
    assert mesh.n_nodes == 7 * 6
    assert mesh.colors.tobytes() == expected.colors.tobytes()
    assert mesh.gradients.tobytes() == expected.gradients.tobytes()
    # The printed PSNR and the render's pixels, computed here.
    img = render(mesh)
    assert f"PSNR {psnr_here(img, pixels):.2f} dB" in stdout
    rendered = read_image(str(render_path))
    assert rendered.bits == 16
    np.testing.assert_array_equal(rendered.pixels, quantized(img, 16))

    for opts, size in ((["--scale", "2", "--bits", "16"], dict(scale=2.0)),
                       (["--width", "60", "--bits", "8"], dict(width=60))):
        out = tmp_path / "big.png"
        code, stdout, err = run(["rasterize", str(mesh_path), "-o", str(out)] + opts, capsys)
        assert code == 0, err
        im = read_image(str(out))
        assert im.bits == int(opts[-1])
        np.testing.assert_array_equal(im.pixels, quantized(render(mesh, **size), im.bits))
    wire = tmp_path / "wire.png"
    code, stdout, err = run(["rasterize", str(mesh_path), "-o", str(wire), "--scale", "2",
                             "--wireframe", "--bits", "16"], capsys)
    assert code == 0, err
    im = read_image(str(wire))
    assert im.pixels.shape == (80, 96, 3) and im.bits == 16
    plain = quantized(render(mesh, scale=2.0), 16)
    changed = np.any(im.pixels != plain, axis=-1)
    assert 0.05 < changed.mean() < 0.6        # the lines, not the whole image
    assert changed[0::16, :].all()             # node rows at y = 0, 8, ... (2 px per unit)


def test_outputs_are_deterministic(tmp_path, capsys, small_image):
    paths = [tmp_path / "a.json", tmp_path / "b.json"]
    for p in paths:
        assert run(["vectorize", small_image, "-o", str(p), "--cell", "8", "--threshold", "1"],
                   capsys)[0] == 0
    assert paths[0].read_bytes() == paths[1].read_bytes()


def sweep(tmp_path, capsys, image, cell, thresholds, *extra):
    """Fit a regular mesh with ``vectorize``, then run ``simplify`` on it into tmp_path/sweep."""
    mesh_path = tmp_path / "m.json"
    assert run(["vectorize", image, "-o", str(mesh_path), "--cell", cell, "--threshold", "0"],
               capsys)[0] == 0
    out = tmp_path / "sweep"
    code, stdout, err = run(["simplify", str(mesh_path), "--image", image, "--thresholds",
                             thresholds, "--out-dir", str(out), *extra], capsys)
    assert code == 0, err
    return out, stdout


def test_simplify_sweep_writes_results(tmp_path, capsys, photo_image, fitted_mesh):
    from skimage.metrics import structural_similarity

    out = tmp_path / "sweep"
    code, stdout, err = run(["simplify", fitted_mesh, "--image", photo_image, "--thresholds",
                             "6,12", "--out-dir", str(out), "--render"], capsys)
    assert code == 0, err
    names = sorted(os.listdir(out))
    assert names == ["mesh_t12.json", "mesh_t6.json", "render_t12.png", "render_t6.png",
                     "sweep.csv", "sweep.png"]
    with open(out / "sweep.csv", newline="") as f:
        assert f.readline().strip() == ("threshold,nodes,faces,scalars,file_bytes,gmz_bytes,psnr,"
                                          "ssim,seconds")
        f.seek(0)
        rows = list(csv.DictReader(f))
    assert [float(r["threshold"]) for r in rows] == [6.0, 12.0]
    pixels = read_image(photo_image).pixels
    source = jsonfile.read(fitted_mesh)
    nodes = []
    for r in rows:
        name = f"t{float(r['threshold']):g}"
        path = out / f"mesh_{name}.json"
        mesh = jsonfile.read(str(path))
        nodes.append(mesh.n_nodes)
        assert int(r["file_bytes"]) == path.stat().st_size
        assert int(r["gmz_bytes"]) == len(gmz.encode(mesh, image=pixels))
        assert (int(r["nodes"]), int(r["faces"]), int(r["scalars"])) == (
            mesh.n_nodes, mesh.n_faces, mesh.n_nodes * mesh.n_channels * 3)
        img = render(mesh)
        assert float(r["psnr"]) == pytest.approx(psnr_here(img, pixels), abs=5e-5)
        assert float(r["ssim"]) == pytest.approx(
            structural_similarity(img, pixels.astype(np.float64), data_range=1.0,
                                  channel_axis=-1), abs=5e-6)
        # Refitted (the default): the node data is the least-squares fit of
        # this topology, not the source mesh's values at those nodes.
        refit = fit_mesh(mesh, pixels)
        assert refit.colors.tobytes() == mesh.colors.tobytes()
        assert mesh.colors.tobytes() != source.colors[node_index(source, mesh)].tobytes()
        png = read_image(str(out / f"render_{name}.png"))
        np.testing.assert_array_equal(png.pixels, quantized(img, png.bits))
    assert source.n_nodes > nodes[0] > nodes[1]


def node_index(source, mesh):
    """For each node of ``mesh``, the node of ``source`` at the same position."""
    where = {tuple(p): i for i, p in enumerate(source.positions.tolist())}
    return [where[tuple(p)] for p in mesh.positions.tolist()]


@pytest.mark.parametrize("flags, options", [
    (["--no-refit"], dict(refit=False)),
    (["--metric", "max"], dict(metric="max")),
    (["--metric", "p95"], dict(metric="p95")),
    (["--schedule", "sequential"], dict(schedule="sequential")),
    (["--cap", "0"], dict(cap=0)),
], ids=["no-refit", "metric-max", "metric-p95", "schedule", "cap"])
def test_simplify_options_reach_the_library(tmp_path, capsys, photo_image, fitted_mesh, flags,
                                            options):
    from gradmesh.simplify import simplify

    out = tmp_path / "sweep"
    code, _, err = run(["simplify", fitted_mesh, "--image", photo_image, "--thresholds", "8",
                        "--out-dir", str(out)] + flags, capsys)
    assert code == 0, err
    source = jsonfile.read(fitted_mesh)
    pixels = read_image(photo_image).pixels
    got = (out / "mesh_t8.json").read_text()
    with_option = simplify(source, pixels, [8], **options)[0].mesh
    default = simplify(source, pixels, [8])[0].mesh
    # The option changes the result here, and the file is the library's result with it.
    assert jsonfile.to_text(with_option) != jsonfile.to_text(default)
    assert got == jsonfile.to_text(with_option)
    if options == dict(refit=False):
        mesh = jsonfile.read(str(out / "mesh_t8.json"))
        assert mesh.colors.tobytes() == source.colors[node_index(source, mesh)].tobytes()


@pytest.mark.parametrize("refit", [True, False], ids=["refit", "no-refit"])
@pytest.mark.parametrize("metric", [None, "rms"])
def test_vectorize_simplifies_as_the_library(tmp_path, capsys, photo_image, refit, metric):
    from gradmesh.names import PRESETS
    from gradmesh.simplify import simplify

    out = tmp_path / "m.json"
    code, stdout, err = run(["vectorize", photo_image, "-o", str(out), "--cell", "6",
                             "--threshold", "8", "--optimize", "0"]
                            + ([] if refit else ["--no-refit"])
                            + ([] if metric is None else ["--metric", metric]), capsys)
    assert code == 0, err
    pixels = read_image(photo_image).pixels
    expected = simplify(fit_regular(pixels, cell=6), pixels, 8, refit=refit,
                        metric=metric or PRESETS["balanced"]["metric"])[0].mesh
    assert out.read_text() == jsonfile.to_text(expected)
    assert f"PSNR {psnr_here(render(expected), pixels):.2f} dB" in stdout


@pytest.fixture(scope="module")
def edge_image(tmp_path_factory):
    """A 48x40 soft disc edge (where moving nodes pays)."""
    path = tmp_path_factory.mktemp("edge") / "edge.png"
    yy, xx = np.mgrid[0:40, 0:48] + 0.5
    disc = 0.2 + 0.6 / (1 + np.exp(-(np.hypot(xx - 21.3, yy - 18.6) - 11.7) / 0.5))
    write_image(str(path), np.repeat(disc[:, :, None], 3, axis=2), bits=16)
    return str(path)


def test_vectorize_optimize_lowers_the_error(tmp_path, capsys, edge_image):
    psnrs = []
    for rounds in ("0", "3"):
        out = tmp_path / f"m{rounds}.json"
        code, stdout, err = run(["vectorize", edge_image, "-o", str(out), "--cell", "8",
                                 "--threshold", "0", "--optimize", rounds], capsys)
        assert code == 0, err
        assert ("optimised node positions" in stdout) == (rounds != "0")
        psnrs.append(float(stdout.split("PSNR ")[1].split()[0]))
    assert psnrs[1] > psnrs[0] + 1.0
    a, b = (jsonfile.read(str(tmp_path / f"m{r}.json")) for r in "03")
    assert a.n_nodes == b.n_nodes and not np.array_equal(a.positions, b.positions)


def test_simplify_optimize_keeps_both_curves(tmp_path, capsys, edge_image):
    out, stdout = sweep(tmp_path, capsys, edge_image, "4", "1,4", "--optimize", "2")
    assert "unopt." in stdout
    header, *rows = (out / "sweep.csv").read_text().splitlines()
    cols = header.split(",")
    assert cols[-5:] == ["psnr", "ssim", "psnr_unoptimized", "ssim_unoptimized", "seconds"]
    for r in rows:
        v = dict(zip(cols, r.split(",")))
        assert float(v["psnr"]) > float(v["psnr_unoptimized"])
    for t in ("1", "4"):
        jsonfile.read(str(out / f"mesh_t{t}.json"))
    assert (out / "sweep.png").stat().st_size > 0


@pytest.mark.parametrize("argv,pattern", [
    (["vectorize", "{img}", "-o", "{d}/m.json", "--optimize", "-1"], "--optimize"),
    (["vectorize", "{img}", "-o", "{d}/m.json", "--optimize", "1.5"], "--optimize"),
    (["simplify", "{bad}", "--image", "{img}", "--thresholds", "1", "--out-dir", "{d}/s",
      "--optimize", "x"], "--optimize"),
    (["vectorize", "missing.png", "-o", "{d}/m.json"], "missing.png"),
    (["vectorize", "{img}", "-o", "{d}/m.txt"], ".json"),
    (["vectorize", "{img}", "-o", "{d}/m.json", "--cell", "0"], "--cell"),
    (["vectorize", "{img}", "-o", "{d}/m.json", "--cell", "nan"], "--cell"),
    (["vectorize", "{img}", "-o", "{d}/m.json", "--grid", "0x3"], "--grid"),
    (["vectorize", "{img}", "-o", "{d}/m.json", "--threshold", "-1"], "--threshold"),
    (["vectorize", "{img}", "-o", "{d}/m.json", "--max-start-nodes", "3"], "--max-start-nodes"),
    (["vectorize", "{img}", "-o", "{d}/m.json", "--start", "tree"], "--start"),
    (["batch", "{img}", "-o", "{d}/b", "--max-start-nodes", "1e5"], "--max-start-nodes"),
    (["vectorize", "{img}", "-o", "{d}/nodir/m.json"], "does not exist"),
    (["rasterize", "{d}/nothing.json", "-o", "{d}/o.png"], "nothing.json"),
    (["rasterize", "{bad}", "-o", "{d}/o.png"], "bad.json"),
    (["rasterize", "{bad}", "-o", "{d}/o.png", "--scale", "0"], "--scale"),
    (["simplify", "{bad}", "--image", "{img}", "--thresholds", "2,1", "--out-dir", "{d}/s"], "increasing"),
    (["simplify", "{bad}", "--image", "{img}", "--thresholds", "-1", "--out-dir", "{d}/s"], "--thresholds"),
    (["simplify", "{bad}", "--image", "{img}", "--thresholds", "nan", "--out-dir", "{d}/s"], "--thresholds"),
    (["vectorize", "{img}", "-o", "{d}/m.gmzz"], ".gmz"),
    (["vectorize", "{img}", "-o", "{d}/m.gmz", "--file-loss", "-0.1"], "--file-loss"),
    (["batch", "{img}", "-o", "{d}/b", "--file-loss", "11"], "--file-loss"),
    (["simplify", "{mesh}", "--image", "{img}", "--thresholds", "1", "--out-dir", "{d}/s",
      "--file-loss", "nan"], "--file-loss"),
    (["rasterize", "{d}/bad.gmz", "-o", "{d}/o.png"], "truncated"),
    (["export", "{bad}", "-o", "{d}/o.png"], ".pdf or .svg"),
    (["export", "{bad}", "-o", "{d}/o.pdf", "--tolerance", "0"], "--tolerance"),
    (["export", "{bad}", "-o", "{d}/o.pdf"], "bad.json"),
    (["frobnicate"], "invalid choice"),
    (["vectorize", "{img}", "-o", "{d}/m.json", "--cell", "8", "--grid", "3x3"], "--grid"),
    (["vectorize", "{img}", "-o", "{d}/m.json", "--render", "{d}/r.jpg"], "r.jpg"),
    (["rasterize", "{mesh}", "-o", "{d}/o.png", "--scale", "2", "--width", "10"], "--width"),
    (["rasterize", "{mesh}", "-o", "{d}/o.jpg"], "o.jpg"),
    (["rasterize", "{tall}", "-o", "{d}/o.png", "--width", "65536"], "65536"),
    (["demo", "-o", "{d}/demo.png", "--vertex", "99"], "--vertex"),
    (["simplify", "{mesh}", "--image", "{img}", "--thresholds", "1", "--out-dir", "{file}"],
     "a_file"),
    (["simplify", "{mesh}", "--image", "{img}", "--thresholds", "1,abc", "--out-dir", "{d}/s"],
     "--thresholds"),
    (["simplify", "{mesh}", "--image", "{img}", "--thresholds", "1", "--out-dir", "{d}/s",
      "--cap", "-1"], "--cap"),
    (["simplify", "{mesh}", "--image", "{img}", "--thresholds", "1", "--out-dir", "{d}/s",
      "--max-corners", "2"], "--max-corners"),
    (["simplify", "{mesh}", "--image", "{img}", "--thresholds", "1", "--out-dir", "{d}/s",
      "--metric", "mean"], "--metric"),
    (["simplify", "{mesh}", "--image", "{img}", "--thresholds", "1", "--out-dir", "{d}/s",
      "--schedule", "random"], "--schedule"),
])
def test_bad_input_exits_2_with_one_line_and_no_file(tmp_path, capsys, small_image, argv, pattern):
    bad = tmp_path / "bad.json"
    bad.write_text('{"format": "gradmesh", "version": 1}')
    mesh = tmp_path / "mesh.json"              # fits the 48x40 RGB image
    jsonfile.write(GradientMesh.regular(48, 40, 2, 2, ("R", "G", "B")), str(mesh))
    tall = tmp_path / "tall.json"              # 65536 wide is 6.5e9 pixels for this one
    jsonfile.write(GradientMesh.regular(10, 1000, 1, 1, ("Y",)), str(tall))
    a_file = tmp_path / "a_file"
    a_file.write_text("not a directory")
    (tmp_path / "bad.gmz").write_bytes(b"\x89GMZ")
    argv = [a.format(d=tmp_path, img=small_image, bad=bad, mesh=mesh, tall=tall, file=a_file)
            for a in argv]
    before = set(os.listdir(tmp_path))
    code, _, err = run(argv, capsys)
    assert_one_line_error(code, err, pattern)
    assert set(os.listdir(tmp_path)) == before


def test_image_mesh_mismatch_exits_2(tmp_path, capsys, small_image):
    mesh = GradientMesh.regular(10, 10, 2, 2, ("R", "G", "B"))
    mp = tmp_path / "m.json"
    jsonfile.write(mesh, str(mp))
    code, _, err = run(["simplify", str(mp), "--image", small_image, "--thresholds", "1",
                        "--out-dir", str(tmp_path / "s")], capsys)
    assert_one_line_error(code, err, "48x40")


def test_float_rgba_input_survives(tmp_path, capsys):
    rng = np.random.default_rng(0)
    yy, xx = np.mgrid[0:32, 0:40] / 40.0
    img = np.stack([xx, yy, xx * yy, 0.5 + 0.3 * xx], -1) + rng.normal(scale=1e-3, size=(32, 40, 4))
    src = tmp_path / "in.exr"
    write_image(str(src), img.astype(np.float32))
    out = tmp_path / "m.json"
    code, stdout, err = run(["vectorize", str(src), "-o", str(out), "--cell", "8", "--threshold", "0.5"],
                            capsys)
    assert code == 0, err
    assert jsonfile.read(str(out)).channels == ("R", "G", "B", "A")
    # A PNG render of a float input defaults to 16 bits (PNG's most), and likewise the
    # simplify command's renders.
    png = tmp_path / "r.png"
    code, _, err = run(["vectorize", str(src), "-o", str(out), "--cell", "8", "--threshold",
                        "0.5", "--render", str(png)], capsys)
    assert code == 0, err
    assert read_image(str(png)).bits == 16
    code, _, err = run(["simplify", str(out), "--image", str(src), "--thresholds", "1",
                        "--out-dir", str(tmp_path / "s"), "--render"], capsys)
    assert code == 0, err
    assert read_image(str(tmp_path / "s" / "render_t1.png")).bits == 16


def test_interrupted_sweep_leaves_no_files(tmp_path, capsys, photo_image, fitted_mesh,
                                           monkeypatch):
    import gradmesh.simplify

    def interrupt(*args, **kwargs):
        raise KeyboardInterrupt
    monkeypatch.setattr(gradmesh.simplify, "simplify", interrupt)
    out = tmp_path / "sweep"
    code, _, err = run(["simplify", fitted_mesh, "--image", photo_image, "--thresholds", "1,2",
                        "--out-dir", str(out)], capsys)
    assert code == 130 and "interrupted" in err
    assert not out.exists() or os.listdir(out) == []


@pytest.mark.parametrize("at", [2, 6], ids=["second-file", "last-file"])
def test_sweep_interrupted_while_writing_leaves_no_files(tmp_path, capsys, photo_image,
                                                         fitted_mesh, monkeypatch, at):
    # Every output goes through atomic_path (atomic_write, write_image, the
    # plot); Ctrl-C when the at-th file is about to be written, the earlier
    # ones complete.  There are 6: two meshes, two renders, the CSV, the plot.
    import gradmesh._atomic
    import gradmesh.io
    import gradmesh.plots

    real = gradmesh._atomic.atomic_path
    calls = []

    def counting(path):
        calls.append(os.path.basename(path))
        if len(calls) == at:
            raise KeyboardInterrupt
        return real(path)
    for module in (gradmesh._atomic, gradmesh.io, gradmesh.plots):
        monkeypatch.setattr(module, "atomic_path", counting)
    out = tmp_path / "sweep"
    code, _, err = run(["simplify", fitted_mesh, "--image", photo_image, "--thresholds", "1,2",
                        "--out-dir", str(out), "--render"], capsys)
    assert code == 130 and "interrupted" in err
    assert len(calls) == at
    assert not out.exists() or os.listdir(out) == []


def test_simplify_help_states_the_library_defaults(capsys):
    from gradmesh.simplify import DEFAULT_CAP, DEFAULT_MAX_CORNERS

    with pytest.raises(SystemExit) as exc:
        main(["simplify", "--help"])
    assert exc.value.code == 0
    help_text = " ".join(capsys.readouterr().out.split())
    assert f"0 = all (default {DEFAULT_CAP})" in help_text
    assert f"3..1000 (default {DEFAULT_MAX_CORNERS})" in help_text


def test_every_parser_choice_is_accepted_by_the_library(small_image):
    # The parser's choices come from gradmesh.names; each one must be a value
    # the library takes, and the kernels must tell them apart.
    from gradmesh.cli.parser import build_parser
    from gradmesh.fit import fit_regular
    from gradmesh.io import read_image
    from gradmesh.pipeline import VectorizeOptions
    from gradmesh.simplify import Simplifier

    choices = {}
    parser = build_parser()
    for name in ("vectorize", "batch", "simplify"):
        sub = parser._subparsers._group_actions[0].choices[name]
        for action in sub._actions:
            if action.dest in ("metric", "start", "schedule"):
                choices.setdefault(action.dest, set()).update(action.choices)
    assert choices["metric"] and choices["start"] and choices["schedule"]
    for start in choices["start"]:
        VectorizeOptions(cell=4.0, threshold=8.0, start=start)
    image = read_image(small_image).pixels
    mesh = fit_regular(image, cell=8)
    first = {}
    for metric in sorted(choices["metric"]):
        VectorizeOptions(cell=4.0, threshold=8.0, metric=metric)
        for schedule in sorted(choices["schedule"]):
            sim = Simplifier(mesh, image, metric=metric, schedule=schedule)
            sim.sweep([1e9])
            assert len(sim.history)
            first[metric, schedule] = tuple(sim.history[:3, 2])
    # Each metric scores the first operations its own way.
    assert len({first[m, "interleaved"] for m in choices["metric"]}) == len(choices["metric"])


def test_simplify_max_corners_caps_every_face(tmp_path, capsys, fitted_mesh, photo_image):
    out = tmp_path / "s"
    code, _, _ = run(["simplify", fitted_mesh, "--image", photo_image, "--thresholds", "10",
                      "--out-dir", str(out), "--max-corners", "5"], capsys)
    assert code == 0
    faces = jsonfile.read(str(out / "mesh_t10.json")).faces
    assert max(len(f) for f in faces) <= 5
    code, _, _ = run(["simplify", fitted_mesh, "--image", photo_image, "--thresholds", "10",
                      "--out-dir", str(out)], capsys)
    assert code == 0
    assert max(len(f) for f in jsonfile.read(str(out / "mesh_t10.json")).faces) > 5


def test_gmz_through_every_command(tmp_path, capsys, small_image):
    gm = tmp_path / "m.gmz"
    code, stdout, err = run(["vectorize", small_image, "-o", str(gm), "--cell", "6",
                             "--threshold", "0"], capsys)
    assert code == 0, err
    assert "bytes/node" in stdout and f"{gm.stat().st_size} bytes" in stdout
    assert run(["rasterize", str(gm), "-o", str(tmp_path / "r.png")], capsys)[0] == 0
    out = tmp_path / "sweep"
    code, stdout, err = run(["simplify", str(gm), "--image", small_image, "--thresholds", "2",
                             "--out-dir", str(out), "--format", "gmz", "--exact"], capsys)
    assert code == 0, err
    rows = (out / "sweep.csv").read_text().splitlines()
    fields = dict(zip(rows[0].split(","), rows[1].split(",")))
    assert int(fields["file_bytes"]) == int(fields["gmz_bytes"]) == (out / "mesh_t2.gmz").stat().st_size
    code, stdout, err = run(["export", str(out / "mesh_t2.gmz"), "-o", str(tmp_path / "m.pdf"),
                             "--tolerance", "2"], capsys)
    assert code == 0, err
    assert "tiles" in stdout and "vertices" in stdout and "bytes/face" in stdout
    assert (tmp_path / "m.pdf").read_bytes().startswith(b"%PDF-")


@pytest.mark.parametrize("channels", [("C", "M", "Y", "K"), ("R", "G", "B", "A", "X"),
                                      ("U", "V")])
def test_export_rejects_other_channel_sets(tmp_path, capsys, channels):
    m = GradientMesh.regular(10, 10, 2, 2, channels)
    mp = tmp_path / "m.json"
    jsonfile.write(m, str(mp))
    for ext in ("pdf", "svg", "svgz"):
        code, _, err = run(["export", str(mp), "-o", str(tmp_path / f"o.{ext}")], capsys)
        assert_one_line_error(code, err, "gray, RGB or RGBA")
    assert sorted(os.listdir(tmp_path)) == ["m.json"]


def test_export_drops_alpha_and_says_so(tmp_path, capsys):
    m = GradientMesh.regular(10, 10, 2, 2, ("R", "G", "B", "A"))
    mp = tmp_path / "m.json"
    jsonfile.write(m, str(mp))
    code, out, err = run(["export", str(mp), "-o", str(tmp_path / "o.pdf")], capsys)
    assert code == 0, err
    assert "alpha channel A not exported" in out


@pytest.mark.parametrize("tolerance", ["0", "nan", "-1", "inf"])
def test_export_rejects_bad_tolerance(tmp_path, capsys, tolerance):
    mp = tmp_path / "m.json"
    jsonfile.write(GradientMesh.regular(10, 10, 2, 2, ("R", "G", "B")), str(mp))
    code, _, err = run(["export", str(mp), "-o", str(tmp_path / "o.svg"), "--tolerance",
                        tolerance], capsys)
    assert_one_line_error(code, err, "--tolerance")
    assert sorted(os.listdir(tmp_path)) == ["m.json"]


def test_export_rejects_unwritable_output(tmp_path, capsys):
    mp = tmp_path / "m.json"
    jsonfile.write(GradientMesh.regular(10, 10, 2, 2, ("R", "G", "B")), str(mp))
    (tmp_path / "sub.pdf").mkdir()
    cases = [(tmp_path / "nodir" / "o.svg", "does not exist"),
             (mp / "o.pdf", "does not exist"),
             (tmp_path / "sub.pdf", "is a directory")]
    if os.geteuid() != 0:   # root writes anywhere
        locked = tmp_path / "sub.pdf"
        locked.chmod(0o500)
        cases.append((locked / "o.pdf", "not writable"))
    try:
        for target, pattern in cases:
            code, _, err = run(["export", str(mp), "-o", str(target)], capsys)
            assert_one_line_error(code, err, pattern)
    finally:
        (tmp_path / "sub.pdf").chmod(0o700)
    assert sorted(os.listdir(tmp_path)) == ["m.json", "sub.pdf"]
    assert os.listdir(tmp_path / "sub.pdf") == []


def test_max_start_nodes_grows_the_cell_and_says_so(tmp_path, capsys, small_image):
    # 48x40 at cell 2: 25 x 21 = 525 nodes.  The smallest cell with at most
    # 100 is just above 40/8.5 = 4.71: round(40/c) = 8 rows, round(48/c) = 10
    # columns, 9 x 11 = 99 nodes.
    out = tmp_path / "m.json"
    code, stdout, _ = run(["vectorize", small_image, "-o", str(out), "--cell", "2",
                           "--threshold", "0", "--max-start-nodes", "100"], capsys)
    assert code == 0
    mesh = jsonfile.read(str(out))
    assert mesh.n_nodes <= 100
    assert mesh.n_nodes == 99
    assert "at most 100 start nodes" in stdout
    code, stdout, _ = run(["vectorize", small_image, "-o", str(out), "--cell", "2",
                           "--threshold", "0"], capsys)
    assert code == 0 and jsonfile.read(str(out)).n_nodes == 25 * 21
    assert "start nodes" not in stdout


def test_quadtree_start_is_the_library_fit_and_is_said(tmp_path, capsys, small_image):
    out = tmp_path / "m.json"
    code, stdout, _ = run(["vectorize", small_image, "-o", str(out), "--cell", "2",
                           "--start", "quadtree", "--threshold", "0"], capsys)
    assert code == 0 and "quadtree mesh" in stdout
    pixels = read_image(small_image).pixels
    mesh = jsonfile.read(str(out))
    expected = fit_quadtree(pixels, cell=2, tol=0.0)
    assert [list(f) for f in mesh.faces] == [list(f) for f in expected.faces]
    assert mesh.colors.tobytes() == expected.colors.tobytes()


def test_default_preset_starts_from_a_quadtree_and_cell_alone_from_a_grid(
        tmp_path, capsys, small_image):
    out = tmp_path / "m.json"
    code, stdout, _ = run(["vectorize", small_image, "-o", str(out), "--optimize", "0"],
                          capsys)
    assert code == 0 and "quadtree mesh" in stdout and "regular mesh" not in stdout
    code, stdout, _ = run(["vectorize", small_image, "-o", str(out), "--optimize", "0",
                           "--cell", "4"], capsys)
    assert code == 0 and "regular mesh" in stdout


def test_quadtree_start_with_a_grid_is_refused(tmp_path, capsys, small_image):
    code, _, err = run(["vectorize", small_image, "-o", str(tmp_path / "m.json"),
                        "--start", "quadtree", "--grid", "4x4"], capsys)
    assert code == 2 and "--start quadtree" in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "m.json").exists()


def test_vectorize_with_optimisation_prints_the_psnr_of_the_written_mesh(tmp_path, capsys,
                                                                          edge_image):
    # Without --render the PSNR comes from the optimiser's own error accounting.
    out = tmp_path / "m.json"
    code, stdout, err = run(["vectorize", edge_image, "-o", str(out), "--cell", "6",
                             "--threshold", "2", "--optimize", "2"], capsys)
    assert code == 0, err
    # A small image: 2 rounds become 8 rounds of one sweep (optimize.schedule).
    kept = re.search(r"(\d+) of 8 rounds kept", stdout)
    assert kept and int(kept.group(1)) > 0
    mesh = jsonfile.read(str(out))
    pixels = read_image(edge_image).pixels
    assert f"PSNR {psnr_here(render(mesh), pixels):.2f} dB" in stdout


def test_file_loss_sets_the_gmz_budget(tmp_path, capsys, photo_image):
    from gradmesh.pipeline import VectorizeOptions

    sizes = {}
    for loss in ("0.1", "2"):
        gm = tmp_path / f"m{loss}.gmz"
        code, stdout, err = run(["vectorize", photo_image, "-o", str(gm), "--cell", "8",
                                 "--threshold", "0", "--file-loss", loss], capsys)
        assert code == 0, err
        assert f"(budget {loss} dB" in stdout and "PSNR loss" in stdout
        sizes[loss] = gm.stat().st_size
    assert sizes["2"] < sizes["0.1"]
    # The CLI's and the pipeline's defaults are the library's.
    from gradmesh.cli.parser import build_parser

    assert VectorizeOptions(cell=8, threshold=0).file_loss == gmz.DEFAULT_FILE_LOSS
    for argv in (["vectorize", photo_image, "-o", "x.gmz"], ["batch", photo_image, "-o", "d"],
                 ["simplify", "m.gmz", "--image", photo_image, "--thresholds", "1",
                  "--out-dir", "d"]):
        assert build_parser().parse_args(argv).file_loss == gmz.DEFAULT_FILE_LOSS
