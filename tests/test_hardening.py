"""Hostile input: bad files, huge outputs, float images, tiny images; each has its right outcome.

Big outputs are exercised through small memory budgets on small meshes
(the strip logic is the same); the measured 12000 x 12000 figures are in
docs/performance.md.
"""

import json
import os
import sys

import cv2
import numpy as np
import pytest

from gradmesh.formats import jsonfile
from gradmesh.cli.main import main
from gradmesh.io import read_image, write_image
from gradmesh.mesh import GradientMesh
from gradmesh.raster import DEFAULT_MAX_MEMORY, _Plan, output_size, render

sys.path.insert(0, os.path.dirname(__file__))
from test_cli import assert_one_line_error as _one_line_error, run  # noqa: E402


def assert_one_line_error(code, err, pattern):
    # The first run's compile note (a cold kernel cache) is not part of the error.
    _one_line_error(code, "\n".join(line for line in err.splitlines()
                                     if "compiling kernels" not in line), pattern)

CH = ("R", "G", "B")


def random_mesh(w, h, rows, cols, seed=0, channels=CH):
    m = GradientMesh.regular(w, h, rows, cols, channels)
    rng = np.random.default_rng(seed)
    m.colors[:] = rng.random(m.colors.shape)
    m.gradients[:] = rng.normal(scale=0.3 / max(w, h), size=m.gradients.shape)
    return m


@pytest.fixture
def mesh_file(tmp_path):
    path = tmp_path / "m.json"
    jsonfile.write(random_mesh(30, 20, 3, 4), path)
    return path


def smooth_image(h, w, k=3, seed=0):
    yy, xx = np.mgrid[0:h, 0:w] / max(h, w, 2)
    chans = [0.5 + 0.4 * np.sin(3 * xx + c) * np.cos(2 * yy - c) for c in range(k)]
    return np.stack(chans, -1)


# ----------------------------------------------------------------------
# Bounded memory: strips, budgets, refusals


def test_strip_render_is_byte_identical_to_a_single_strip(tmp_path, capsys, mesh_file):
    # 1M is the smallest budget: a 300 x 200 render then takes many strips.
    a, b = tmp_path / "a.png", tmp_path / "b.png"
    code, out, err = run(["rasterize", str(mesh_file), "-o", str(a), "--scale", "10",
                          "--max-memory", "1.2M", "--wireframe"], capsys)
    assert code == 0, err
    strips = int(out.split(" strip")[0].split()[-1])
    assert strips > 10
    code, out, err = run(["rasterize", str(mesh_file), "-o", str(b), "--scale", "10",
                          "--wireframe"], capsys)
    assert code == 0 and " 1 strip," in out
    assert a.read_bytes() == b.read_bytes()


def test_strips_equal_the_whole_render(mesh_file):
    from gradmesh.raster import draw_wireframe, render_strips

    mesh = jsonfile.read(mesh_file)
    for scale, wire, budget in ((3.0, True, 100_000), (0.45, False, 16_000), (1.6, True, 20_000)):
        h, w, strips = render_strips(mesh, scale, max_memory=(1 << 20) + budget, wireframe=wire)
        strips = list(strips)
        assert len(strips) > 1
        whole = render(mesh, scale)
        if wire:
            whole = draw_wireframe(whole, mesh)
        np.testing.assert_array_equal(np.concatenate([s for _, s in strips]), whole)


@pytest.mark.parametrize("side", [12000, 20000])
def test_huge_outputs_plan_within_the_default_budget(side):
    # The 12000^2 (16.7 GB before) and 20000^2 (MemoryError) cases.
    mesh = random_mesh(side, side, 2, 2)
    plan = _Plan(mesh, side, side, DEFAULT_MAX_MEMORY)
    assert plan.rows < side and plan.peak <= DEFAULT_MAX_MEMORY


def test_scale_64_plans_within_the_budget():
    # The "--scale 64" MemoryError: a 256^2 mesh of 64^2 cells at 16384^2.
    mesh = random_mesh(256, 256, 64, 64)
    h, w = output_size(mesh, 64)
    plan = _Plan(mesh, h, w, DEFAULT_MAX_MEMORY)
    assert (h, w) == (16384, 16384) and plan.peak <= DEFAULT_MAX_MEMORY


def test_render_that_cannot_fit_is_refused_before_any_work(tmp_path, capsys, monkeypatch):
    path = tmp_path / "wide.json"
    jsonfile.write(random_mesh(60000, 2, 1, 2), path)
    import gradmesh.raster

    def no_work(*args, **kwargs):
        raise AssertionError("rendered although refused")
    monkeypatch.setattr(gradmesh.raster, "_Kernel", no_work)
    before = set(os.listdir(tmp_path))
    code, _, err = run(["rasterize", str(path), "-o", str(tmp_path / "o.png"),
                        "--max-memory", "2M"], capsys)
    assert_one_line_error(code, err, "needs at least")
    assert "MiB" in err and "--max-memory" in err
    assert set(os.listdir(tmp_path)) == before


def test_fit_estimated_over_budget_is_refused_up_front(tmp_path, capsys, monkeypatch):
    src = tmp_path / "in.png"
    write_image(src, smooth_image(64, 64))
    import gradmesh.fit

    monkeypatch.setattr(gradmesh.fit, "_fit", lambda *a: pytest.fail("fitted although refused"))
    code, _, err = run(["vectorize", str(src), "-o", str(tmp_path / "m.json"), "--cell", "2",
                        "--max-memory", "1M"], capsys)
    assert_one_line_error(code, err, "needs about")
    assert not (tmp_path / "m.json").exists()


def measured_peak(*args):
    """``tests/memory_probe.py`` run in a fresh interpreter: its JSON figures."""
    import json
    import subprocess
    import sys

    env = dict(os.environ, MALLOC_MMAP_THRESHOLD_="65536")
    out = subprocess.run([sys.executable, os.path.join(os.path.dirname(__file__),
                                                       "memory_probe.py"), *map(str, args)],
                         capture_output=True, text=True, env=env, timeout=600)
    assert out.returncode == 0, out.stderr
    return json.loads(out.stdout)


@pytest.mark.skipif(not os.path.exists("/proc/self/clear_refs"), reason="needs Linux")
def test_render_strips_peak_memory_is_within_its_budget():
    # A 2000 x 2000 RGB render is 96 MB of float64; at a 4 MiB budget its strips,
    # measured (resident set and tracemalloc), stay within the budget.
    budget = 4 << 20
    small, large = measured_peak(budget, 100_000_000)
    assert small["result"][:3] == [2000, 2000, 2000] and small["result"][3] > 10
    assert small["rss"] <= budget and small["traced"] <= budget, small
    # The measurement sees the strips: a budget of 100 MB gives a few large strips.
    assert large["result"][3] < 10 and large["rss"] > 4 * budget, large


# ----------------------------------------------------------------------
# HDR / float


def test_float_exr_keeps_its_range_and_is_called_float(tmp_path, capsys):
    img = 4.0 * smooth_image(24, 32)  # values up to about 3.6
    src, mesh_path, r1, r2 = (tmp_path / n for n in ("in.exr", "m.json", "r.exr", "r2.tif"))
    write_image(src, img.astype(np.float32))
    code, out, err = run(["vectorize", str(src), "-o", str(mesh_path), "--cell", "4",
                          "--threshold", "0", "--render", str(r1)], capsys)
    assert code == 0, err
    assert "float" in out.splitlines()[0] and "8-bit" not in out
    back = read_image(r1).pixels
    assert back.max() > 3.0
    np.testing.assert_allclose(back, img, atol=0.05)
    code, out, err = run(["rasterize", str(mesh_path), "-o", str(r2)], capsys)
    assert code == 0, err
    assert read_image(r2).bits == 32 and read_image(r2).pixels.max() > 3.0


def test_float_thresholds_are_relative_to_the_image_range(tmp_path, capsys):
    # The same picture at two exposures simplifies to the same mesh.
    img = smooth_image(24, 32)
    sizes = []
    for gain in (1.0, 4.0):
        src = tmp_path / f"in{gain}.exr"
        write_image(src, (gain * img).astype(np.float32))
        out = tmp_path / f"m{gain}.json"
        code, _, err = run(["vectorize", str(src), "-o", str(out), "--cell", "4",
                            "--threshold", "3"], capsys)
        assert code == 0, err
        sizes.append(jsonfile.read(out).n_nodes)
    assert sizes[0] == sizes[1] < 9 * 7


def test_render_defaults_to_the_input_bit_depth(tmp_path, capsys):
    src, r = tmp_path / "in.png", tmp_path / "r.png"
    write_image(src, smooth_image(16, 16), bits=16)
    code, out, err = run(["vectorize", str(src), "-o", str(tmp_path / "m.json"), "--cell", "4",
                          "--threshold", "0", "--render", str(r)], capsys)
    assert code == 0, err
    assert read_image(r).bits == 16 and "16-bit" in out


def test_bits_the_format_cannot_hold_are_refused_up_front(tmp_path, capsys, mesh_file):
    code, _, err = run(["rasterize", str(mesh_file), "-o", str(tmp_path / "o.png"), "--bits",
                        "32"], capsys)
    assert_one_line_error(code, err, "bits")


# ----------------------------------------------------------------------
# No tracebacks


def test_deeply_nested_json_is_one_line(tmp_path, capsys):
    path = tmp_path / "deep.json"
    path.write_text("[" * 100_000 + "]" * 100_000)
    code, _, err = run(["rasterize", str(path), "-o", str(tmp_path / "o.png")], capsys)
    assert_one_line_error(code, err, "nested deeper")


def test_brackets_inside_strings_do_not_count_as_depth(tmp_path):
    doc = jsonfile.to_dict(random_mesh(4, 4, 1, 1))
    doc["channels"] = ["[[[[" * 20 + '\\"', "G", "B"]
    path = tmp_path / "m.json"
    path.write_text(json.dumps(doc))
    assert jsonfile.read(path).channels[0].startswith("[[[[")


def test_huge_quoted_input_is_truncated(tmp_path, capsys):
    doc = jsonfile.to_dict(random_mesh(4, 4, 1, 1))
    doc["interpolant"] = "x" * 10_000_000
    path = tmp_path / "m.json"
    path.write_text(json.dumps(doc))
    code, _, err = run(["rasterize", str(path), "-o", str(tmp_path / "o.png")], capsys)
    assert_one_line_error(code, err, "interpolant")
    assert len(err) < 400 and "10000002 characters" in err


@pytest.mark.parametrize("key,value", [("gradients", 1e308), ("colors", 1e300),
                                       ("gradients", 1e29)])
def test_non_physical_magnitudes_are_rejected_at_load(tmp_path, capsys, key, value):
    mesh = random_mesh(40, 30, 2, 2)
    getattr(mesh, key)[3] = value
    path = tmp_path / "m.json"
    path.write_text(jsonfile.to_text(mesh))  # to_json_text does not validate
    for argv in (["rasterize", str(path), "-o", str(tmp_path / "o.png")],
                 ["simplify", str(path), "--image", str(path), "--thresholds", "1",
                  "--out-dir", str(tmp_path / "s")]):
        code, _, err = run(argv, capsys)
        assert_one_line_error(code, err, "rendering would overflow")
        assert "node 3" in err
    assert sorted(os.listdir(tmp_path)) == ["m.json"]


def test_largest_allowed_magnitude_renders_finite():
    mesh = random_mesh(40, 30, 2, 2)
    mesh.colors[:] = 1e30
    mesh.gradients[:] = 0.99e30 / 40
    mesh.validate()
    img = render(mesh)
    assert np.isfinite(img).all() and np.isfinite(img.astype(np.float32)).all()


@pytest.mark.parametrize("target", ["dir", "nodir"])
def test_output_path_checked_before_work(tmp_path, capsys, mesh_file, monkeypatch, target):
    import gradmesh.raster

    monkeypatch.setattr(gradmesh.raster, "render_to_file",
                        lambda *a, **k: pytest.fail("rendered before checking the output"))
    out = tmp_path / "out.png"
    if target == "dir":
        out.mkdir()
    else:
        out = tmp_path / "missing" / "out.png"
    code, _, err = run(["rasterize", str(mesh_file), "-o", str(out)], capsys)
    assert_one_line_error(code, err, "directory")
    assert "tmp" not in err.split(str(tmp_path))[-1]  # names the path given, not a temporary


def test_simplify_out_dir_that_is_a_file_is_refused_before_work(tmp_path, capsys, mesh_file):
    f = tmp_path / "file"
    f.write_text("x")
    code, _, err = run(["simplify", str(mesh_file), "--image", "nothing.png", "--thresholds", "1",
                        "--out-dir", str(f)], capsys)
    assert_one_line_error(code, err, "not a directory")


@pytest.mark.parametrize("exc,code,pattern", [
    (MemoryError, 2, "out of memory"), (RecursionError, 2, "nested too deeply"),
    (ZeroDivisionError, 1, "rerun with --debug")])
def test_unexpected_errors_are_one_line(tmp_path, capsys, mesh_file, monkeypatch, exc, code,
                                        pattern):
    import gradmesh.raster

    def boom(*args, **kwargs):
        raise exc("x" * 5000)
    monkeypatch.setattr(gradmesh.raster, "render_to_file", boom)
    argv = ["rasterize", str(mesh_file), "-o", str(tmp_path / "o.png")]
    got, _, err = run(argv, capsys)
    assert got == code
    lines = err.strip().splitlines()
    assert len(lines) == 1 and pattern in lines[0] and len(lines[0]) < 600
    with pytest.raises(exc):
        main(["--debug"] + argv)


def test_no_command_exits_2_with_usage(capsys):
    code, _, err = run([], capsys)
    assert code == 2
    assert err.startswith("usage: gradmesh") and "no command" in err


def test_demo_refuses_a_jpeg_name(tmp_path, capsys):
    code, _, err = run(["demo", "-o", str(tmp_path / "x.jpg"), "--resolution", "16"], capsys)
    assert_one_line_error(code, err, ".png")
    assert os.listdir(tmp_path) == []


# ----------------------------------------------------------------------
# Tiny images


@pytest.mark.parametrize("h,w", [(1, 1), (2, 2), (2, 3)])
def test_every_command_on_tiny_images(tmp_path, capsys, h, w):
    src, mesh_path, out = tmp_path / "in.png", tmp_path / "m.json", tmp_path / "sweep"
    write_image(src, smooth_image(h, w), bits=8)
    code, stdout, err = run(["vectorize", str(src), "-o", str(mesh_path), "--threshold", "2",
                             "--render", str(tmp_path / "r.png")], capsys)
    assert code == 0, err
    assert read_image(tmp_path / "r.png").pixels.shape == (h, w, 3)
    regular = tmp_path / "reg.json"
    assert run(["vectorize", str(src), "-o", str(regular), "--threshold", "0"], capsys)[0] == 0
    code, stdout, err = run(["simplify", str(regular), "--image", str(src), "--thresholds",
                             "0.5,4", "--out-dir", str(out), "--render"], capsys)
    assert code == 0, err
    assert "n/a" in stdout and "n/a" in (out / "sweep.csv").read_text()
    for scale in ("0.5", "3"):
        code, stdout, err = run(["rasterize", str(mesh_path), "-o", str(tmp_path / "x.png"),
                                 "--scale", scale, "--wireframe"], capsys)
        assert code == 0, err


# ----------------------------------------------------------------------
# Downscaled renders


@pytest.mark.parametrize("scale", [0.25, 0.5, 0.3, 0.77])
def test_downscaled_render_is_area_averaged(scale):
    # Cells of 2 pixels with random colours: detail a point-sampled downscale aliases.
    mesh = random_mesh(64, 48, 24, 32, seed=3)
    full = render(mesh)
    small = render(mesh, scale)
    ref = cv2.resize(full, (small.shape[1], small.shape[0]), interpolation=cv2.INTER_AREA)
    assert 255 * np.sqrt(np.mean((small - ref) ** 2)) < 1.0


def test_point_sampled_downscale_would_fail_the_area_check():
    from gradmesh.raster import _Kernel

    mesh = random_mesh(64, 48, 24, 32, seed=3)
    ref = cv2.resize(render(mesh), (16, 12), interpolation=cv2.INTER_AREA)
    point = _Kernel(mesh).rows(12, 16, 0, 12)
    assert 255 * np.sqrt(np.mean((point - ref) ** 2)) > 2.0


def test_area_weights_rows_sum_to_one():
    from gradmesh.raster import area_weights

    for n_src, n_dst in ((10, 3), (7, 7), (100, 33), (5, 1)):
        a = area_weights(n_src, n_dst).toarray()
        np.testing.assert_allclose(a.sum(axis=1), 1.0, rtol=0, atol=1e-12)
        np.testing.assert_allclose(a.sum(axis=0), n_dst / n_src, rtol=0, atol=1e-12)


# ----------------------------------------------------------------------
# Start-up and progress


def test_cold_cache_is_detected(tmp_path):
    from gradmesh._numba_cache import cold

    (tmp_path / "__pycache__").mkdir()
    assert cold(str(tmp_path), ["_raster_kernels"])
    (tmp_path / "__pycache__" / "_raster_kernels.render_kernel-110.py311.nbi").write_bytes(b"")
    assert not cold(str(tmp_path), ["_raster_kernels"])
    assert cold(str(tmp_path), ["_raster_kernels", "coords/_cmv_kernels"])


def test_fit_progress_reaches_100_percent(monkeypatch):
    from gradmesh.pipeline import StageBar as _StageBar
    from gradmesh.fit import fit_mesh, fit_regular

    bar = _StageBar("fit")
    mesh = fit_regular(smooth_image(16, 16), cell=4, progress=bar)
    assert bar.n == 100
    bar = _StageBar("refit", 2)
    for _ in range(2):
        fit_mesh(mesh, smooth_image(16, 16), progress=bar)
        bar.next_part()
    assert bar.n == 200
