"""Compiling ahead: the step schedule, the worker processes and ``gradmesh warmup``."""

import numpy as np
import pytest

from gradmesh import _warmup
from gradmesh.cli.main import main


def test_every_step_waits_only_for_earlier_steps():
    # The scheduler takes steps in STEPS order; a dependency listed later
    # (or unknown) would leave a worker waiting on a step never started.
    seen = set()
    for name, what, deps in _warmup.STEPS:
        assert set(deps) <= seen, name
        assert callable(getattr(_warmup, f"_step_{name}")) and what
        seen.add(name)


@pytest.mark.parametrize("options, steps", [
    ((True, True, True, False), ("quadtree", "simplify", "optimize")),
    ((False, False, False, True), ("grid", "render")),
])
def test_vectorize_steps_follow_its_stages(options, steps):
    assert _warmup.vectorize_steps(*options) == steps


def test_a_step_runs_after_the_steps_it_waits_for_in_worker_processes():
    lines = []
    times = _warmup.compile_steps(["values"], workers=2, report=lines.append)
    assert list(times) == ["cmv", "values"]
    assert all(t >= 0 for t in times.values())
    assert lines[-1].startswith("compiled face interpolation (2 of 2 parts")


def test_unknown_step_is_refused_before_any_process_starts():
    with pytest.raises(ValueError, match="'nope'"):
        _warmup.compile_steps(["cmv", "nope"])


def test_the_synthetic_mesh_interpolates_smooth_data():
    # The warm-up's input must be a valid mesh with data the kernels can
    # score (finite, non-constant): the library functions it calls run.
    img = _warmup._image()
    mesh = _warmup._mesh(img)
    mesh.validate()
    assert img.dtype == np.float32 and img.shape == (24, 24, 3)
    assert np.isfinite(mesh.colors).all() and np.ptp(mesh.colors) > 0.1


def test_warmup_command_reports_what_it_compiled(capsys):
    assert main(["warmup", "cmv", "--workers", "1"]) == 0
    out, err = capsys.readouterr()
    assert out.startswith("compiled 1 parts in ") and "cmv " in out
    assert "gradmesh: compiling kernels: compiled CMV coordinates (1 of 1 parts" in err


def test_warmup_without_steps_compiles_every_part(monkeypatch, capsys):
    from gradmesh.cli import commands

    asked = []
    monkeypatch.setattr(commands, "_compile_ahead",
                        lambda steps, workers: asked.append(tuple(steps)) or {})
    assert main(["warmup", "--workers", "1"]) == 0
    assert asked == [_warmup.NAMES]


@pytest.mark.parametrize("argv, pattern", [
    (["warmup", "bogus"], "invalid choice: 'bogus'"),
    (["warmup", "cmv", "bogus"], "invalid choice: 'bogus'"),
    (["warmup", "--workers", "0"], "--workers"),
])
def test_warmup_bad_arguments_exit_2(capsys, argv, pattern):
    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("gradmesh: error:") and pattern in err[0]


@pytest.fixture
def tiny_png(tmp_path):
    from gradmesh.io import write_image

    path = tmp_path / "tiny.png"
    write_image(str(path), _warmup._image(32, 40).astype(np.float64), bits=8)
    return str(path)


def test_a_cold_vectorize_compiles_its_stages_ahead_then_runs(tmp_path, capsys, monkeypatch,
                                                              tiny_png):
    from gradmesh.cli import commands

    asked = []
    monkeypatch.setattr(commands, "_cold", lambda modules: True)
    monkeypatch.setattr(commands, "_compile_ahead", lambda steps: asked.append(steps) or {})
    out = tmp_path / "m.json"
    assert main(["vectorize", tiny_png, "-o", str(out), "--cell", "8", "--threshold", "4",
                 "--optimize", "0"]) == 0
    err = capsys.readouterr().err
    assert asked == [("grid", "simplify", "render")]
    assert f"compiling kernels once, {_warmup.ESTIMATE}" in err
    assert out.exists()


def test_a_failed_warm_up_leaves_the_command_to_compile_as_it_goes(tmp_path, capsys, monkeypatch,
                                                                     tiny_png):
    from gradmesh.cli import commands

    def fail(steps):
        raise RuntimeError("compiling CMV coordinates: boom")

    monkeypatch.setattr(commands, "_cold", lambda modules: True)
    monkeypatch.setattr(commands, "_compile_ahead", fail)
    out = tmp_path / "m.json"
    assert main(["vectorize", tiny_png, "-o", str(out), "--cell", "8", "--threshold", "0"]) == 0
    err = capsys.readouterr().err
    assert "compiling kernels ahead failed (compiling CMV coordinates: boom)" in err
    assert out.exists()
