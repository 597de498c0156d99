"""Command line: what it prints, what it writes, and how it fails."""

import json
import os
import subprocess
import sys

import numpy as np
import pytest

from cli.main import main
from gradmesh.io import read_image, write_image
from gradmesh.mesh import GradientMesh

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
SMOOTH = os.path.join(ROOT, "samples", "smooth.png")


@pytest.fixture(scope="module")
def small_image(tmp_path_factory):
    """A 48x40 crop of the synthetic sample (fast to fit)."""
    path = tmp_path_factory.mktemp("img") / "small.png"
    write_image(str(path), read_image(SMOOTH).pixels[:40, :48], bits=16)
    return str(path)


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
    cmd = [exe] if os.path.exists(exe) else [sys.executable, "-m", "cli.main"]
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
                             "--threshold", "0", "--render", str(render_path)], capsys)
    assert code == 0, err
    assert "PSNR" in stdout and "nodes" in stdout and "48x40" in stdout
    mesh = GradientMesh.from_json(str(mesh_path))
    assert mesh.n_nodes == 7 * 6
    assert read_image(str(render_path)).pixels.shape == (40, 48, 3)
    big = tmp_path / "big.png"
    code, stdout, err = run(["rasterize", str(mesh_path), "-o", str(big), "--scale", "2",
                             "--wireframe", "--bits", "16"], capsys)
    assert code == 0, err
    im = read_image(str(big))
    assert im.pixels.shape == (80, 96, 3) and im.bits == 16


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


def test_simplify_sweep_writes_results(tmp_path, capsys, small_image):
    out, _ = sweep(tmp_path, capsys, small_image, "6", "0.5,2", "--render")
    names = sorted(os.listdir(out))
    assert names == ["mesh_t0.5.json", "mesh_t2.json", "render_t0.5.png", "render_t2.png",
                     "sweep.csv", "sweep.png"]
    rows = (out / "sweep.csv").read_text().splitlines()
    assert rows[0] == "threshold,nodes,faces,scalars,file_bytes,psnr,ssim,seconds"
    nodes = [int(r.split(",")[1]) for r in rows[1:]]
    assert len(nodes) == 2 and nodes[0] >= nodes[1]
    for name in ("mesh_t0.5.json", "mesh_t2.json"):
        assert json.loads((out / name).read_text())["format"] == "gradmesh"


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
    a, b = (GradientMesh.from_json(str(tmp_path / f"m{r}.json")) for r in "03")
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
        GradientMesh.from_json(str(out / f"mesh_t{t}.json"))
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
    (["vectorize", "{img}", "-o", "{d}/nodir/m.json"], "does not exist"),
    (["rasterize", "{d}/nothing.json", "-o", "{d}/o.png"], "nothing.json"),
    (["rasterize", "{bad}", "-o", "{d}/o.png"], "bad.json"),
    (["rasterize", "{bad}", "-o", "{d}/o.png", "--scale", "0"], "--scale"),
    (["simplify", "{bad}", "--image", "{img}", "--thresholds", "2,1", "--out-dir", "{d}/s"], "increasing"),
    (["simplify", "{bad}", "--image", "{img}", "--thresholds", "-1", "--out-dir", "{d}/s"], "--thresholds"),
    (["simplify", "{bad}", "--image", "{img}", "--thresholds", "nan", "--out-dir", "{d}/s"], "--thresholds"),
    (["frobnicate"], "invalid choice"),
])
def test_bad_input_exits_2_with_one_line_and_no_file(tmp_path, capsys, small_image, argv, pattern):
    bad = tmp_path / "bad.json"
    bad.write_text('{"format": "gradmesh", "version": 1}')
    argv = [a.format(d=tmp_path, img=small_image, bad=bad) for a in argv]
    before = set(os.listdir(tmp_path))
    code, _, err = run(argv, capsys)
    assert_one_line_error(code, err, pattern)
    assert set(os.listdir(tmp_path)) == before


def test_image_mesh_mismatch_exits_2(tmp_path, capsys, small_image):
    mesh = GradientMesh.regular(10, 10, 2, 2, ("R", "G", "B"))
    mp = tmp_path / "m.json"
    mesh.to_json(str(mp))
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
    assert GradientMesh.from_json(str(out)).channels == ("R", "G", "B", "A")


def test_interrupted_sweep_leaves_no_files(tmp_path, capsys, small_image, monkeypatch):
    mesh_path = tmp_path / "m.json"
    assert run(["vectorize", small_image, "-o", str(mesh_path), "--cell", "8", "--threshold", "0"],
               capsys)[0] == 0
    import gradmesh.simplify

    def interrupt(*args, **kwargs):
        raise KeyboardInterrupt
    monkeypatch.setattr(gradmesh.simplify, "simplify", interrupt)
    out = tmp_path / "sweep"
    code, _, err = run(["simplify", str(mesh_path), "--image", small_image, "--thresholds", "1,2",
                        "--out-dir", str(out)], capsys)
    assert code == 130 and "interrupted" in err
    assert not out.exists() or os.listdir(out) == []


def test_simplify_help_states_the_library_sample_cap(capsys):
    from gradmesh.simplify import DEFAULT_CAP

    with pytest.raises(SystemExit) as exc:
        main(["simplify", "--help"])
    assert exc.value.code == 0
    help_text = " ".join(capsys.readouterr().out.split())
    assert f"0 = all (default {DEFAULT_CAP})" in help_text
