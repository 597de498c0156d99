"""``gradmesh batch``: same bytes as ``vectorize``, failed rows, skips, interrupts, worker deaths.

One 2-worker LocalCluster on the loopback serves the module (start-up costs
seconds); the tests reach it with ``--scheduler``.  One test runs the command's
own local cluster in a subprocess.
"""

import contextlib
import csv
import os
import shutil
import signal
import subprocess
import sys
import time

import dask
import pytest
from distributed import Client, WorkerPlugin

from gradmesh.formats import jsonfile, load_mesh
from gradmesh.cli.main import main
from gradmesh import batch as batch_mod, pipeline
from gradmesh.io import read_image, write_image

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
SAMPLES = os.path.join(ROOT, "samples")
FAST = ["--preset", "fast"]


@pytest.fixture(scope="module")
def cluster():
    with batch_mod.local_cluster(2) as c:
        yield c


@pytest.fixture(scope="module")
def small_dir(tmp_path_factory):
    """Three small crops of the samples (fast to fit), as 8- and 16-bit PNGs."""
    d = tmp_path_factory.mktemp("small")
    for name, bits in (("astronaut", 8), ("camera", 16), ("smooth", 16)):
        px = read_image(os.path.join(SAMPLES, f"{name}.png")).pixels
        write_image(str(d / f"{name}.png"), px[40:104, 60:132], bits=bits)
    return d


def run(argv, capsys):
    code = main(argv)
    out = capsys.readouterr()
    return code, out.out, out.err


def run_batch(argv, cluster, capsys):
    return run(["batch", *argv, "--scheduler", cluster.scheduler_address], capsys)


def read_rows(out_dir):
    with open(os.path.join(out_dir, "batch.csv"), newline="") as f:
        return {os.path.basename(r["input"]): r for r in csv.DictReader(f)}


def copy_dir(src, dst):
    shutil.copytree(src, dst)
    return str(dst)


def assert_only_whole_outputs(out_dir, allow_temporaries=False):
    """Every file is a complete mesh, render or CSV; no temporary file is left."""
    for name in os.listdir(out_dir):
        path = os.path.join(out_dir, name)
        if allow_temporaries and name.startswith(".") and ".tmp" in name:
            continue
        assert not name.startswith("."), f"temporary file left: {name}"
        if name.endswith(".json"):
            jsonfile.read(path)
        elif name.endswith(".gmz"):
            load_mesh(path)
        elif name.endswith(".png"):
            read_image(path)
        else:
            assert name == "batch.csv", name


def test_batch_outputs_are_byte_identical_to_vectorize(tmp_path, capsys, cluster):
    one_by_one = tmp_path / "vectorize"
    one_by_one.mkdir()
    names = sorted(f[:-4] for f in os.listdir(SAMPLES) if f.endswith(".png"))
    psnr = {}
    for name in names:
        code, out, err = run(["vectorize", os.path.join(SAMPLES, f"{name}.png"), *FAST,
                              "-o", str(one_by_one / f"{name}.json"),
                              "--render", str(one_by_one / f"{name}.png")], capsys)
        assert code == 0, err
        psnr[name] = float(out.split("PSNR ")[1].split()[0])
    out_dir = tmp_path / "batch"
    code, out, err = run_batch([SAMPLES, "-o", str(out_dir), *FAST, "--render"], cluster, capsys)
    assert code == 0, err
    assert f"{len(names)} ok, 0 skipped, 0 failed" in out
    rows = read_rows(out_dir)
    assert sorted(rows) == [f"{n}.png" for n in names]
    for name in names:
        mesh_bytes = (out_dir / f"{name}.json").read_bytes()
        assert mesh_bytes == (one_by_one / f"{name}.json").read_bytes(), name
        assert (out_dir / f"{name}.render.png").read_bytes() == \
            (one_by_one / f"{name}.png").read_bytes(), name
        row, mesh = rows[f"{name}.png"], jsonfile.read(str(out_dir / f"{name}.json"))
        assert row["status"] == "ok" and row["reason"] == ""
        assert (int(row["width"]), int(row["height"])) == (mesh.width, mesh.height)
        assert (int(row["nodes"]), int(row["faces"])) == (mesh.n_nodes, mesh.n_faces)
        assert int(row["bytes"]) == len(mesh_bytes)
        assert round(float(row["psnr"]), 2) == pytest.approx(psnr[name], abs=0.006)
        assert float(row["seconds"]) > 0


def test_bad_files_are_failed_rows_and_exit_1(tmp_path, capsys, cluster, small_dir):
    src = copy_dir(small_dir, tmp_path / "in")
    good = read_image(os.path.join(src, "camera.png"))
    with open(os.path.join(src, "camera.png"), "rb") as f:
        data = f.read()
    with open(os.path.join(src, "corrupt.png"), "wb") as f:
        f.write(data[: len(data) // 2])  # truncated mid-stream
    os.symlink(os.path.join(src, "nowhere.png"), os.path.join(src, "gone.png"))
    bad = {"corrupt.png", "gone.png"}
    if os.geteuid() != 0:  # root reads a mode-000 file anyway
        shutil.copy(os.path.join(src, "camera.png"), os.path.join(src, "locked.png"))
        os.chmod(os.path.join(src, "locked.png"), 0)
        bad.add("locked.png")
    out_dir = tmp_path / "out"
    code, out, err = run_batch([src, "-o", str(out_dir), *FAST], cluster, capsys)
    assert code == 1, err
    assert f"3 ok, 0 skipped, {len(bad)} failed" in out
    rows = read_rows(out_dir)
    assert sorted(rows) == sorted(bad | {"astronaut.png", "camera.png", "smooth.png"})
    for name, row in rows.items():
        stem = name[:-4]
        if name in bad:
            assert row["status"] == "failed" and name in row["reason"], row
            assert "cannot read image" in row["reason"] and "\n" not in row["reason"]
            assert f"failed: {row['input']}: " in out
            assert not (out_dir / f"{stem}.json").exists()
        else:
            assert row["status"] == "ok" and row["reason"] == "", row
            assert int(row["nodes"]) == jsonfile.read(str(out_dir / f"{stem}.json")).n_nodes
    assert jsonfile.read(str(out_dir / "camera.json")).width == good.width
    assert_only_whole_outputs(out_dir)


def test_rerun_skips_force_redoes_and_a_newer_input_is_redone(tmp_path, capsys, cluster, small_dir):
    src = copy_dir(small_dir, tmp_path / "in")
    out_dir = tmp_path / "out"
    argv = [src, "-o", str(out_dir), *FAST, "--render"]
    assert run_batch(argv, cluster, capsys)[0] == 0
    first = read_rows(out_dir)
    outputs = sorted(p for p in os.listdir(out_dir) if p != "batch.csv")
    assert len(outputs) == 6
    stamp = {p: os.stat(out_dir / p).st_mtime_ns for p in outputs}
    content = {p: (out_dir / p).read_bytes() for p in outputs}

    code, out, _ = run_batch(argv, cluster, capsys)
    assert code == 0 and "0 ok, 3 skipped, 0 failed" in out
    again = read_rows(out_dir)
    assert all(r["status"] == "skipped" for r in again.values())
    for name, row in again.items():  # the figures of the run that made the outputs
        assert [row[k] for k in ("nodes", "faces", "bytes", "psnr")] == \
            [first[name][k] for k in ("nodes", "faces", "bytes", "psnr")]
    assert {p: os.stat(out_dir / p).st_mtime_ns for p in outputs} == stamp

    code, out, _ = run_batch(argv + ["--force"], cluster, capsys)
    assert code == 0 and "3 ok, 0 skipped, 0 failed" in out
    assert all(os.stat(out_dir / p).st_mtime_ns > stamp[p] for p in outputs)
    assert {p: (out_dir / p).read_bytes() for p in outputs} == content

    later = time.time() + 10
    os.utime(os.path.join(src, "camera.png"), (later, later))
    code, out, _ = run_batch(argv, cluster, capsys)
    assert code == 0 and "1 ok, 2 skipped, 0 failed" in out
    assert read_rows(out_dir)["camera.png"]["status"] == "ok"


def test_interrupted_write_leaves_whole_files_and_a_rerun_completes(tmp_path, capsys, cluster,
                                                                   small_dir, monkeypatch):
    src = copy_dir(small_dir, tmp_path / "in")
    out_dir = tmp_path / "out"
    real, writes = pipeline.atomic_write, []

    class HalfThenInterrupt:
        def __init__(self, f):
            self.f = f

        def write(self, data):
            self.f.write(data[: len(data) // 2])
            raise KeyboardInterrupt

    @contextlib.contextmanager
    def third_write_interrupted(path, mode="wb"):
        third = False
        if not path.endswith("batch.csv"):
            writes.append(path)
            third = len(writes) == 3
        with real(path, mode) as f:
            yield HalfThenInterrupt(f) if third else f
    monkeypatch.setattr(pipeline, "atomic_write", third_write_interrupted)
    code, _, err = run_batch([src, "-o", str(out_dir), *FAST], cluster, capsys)
    assert code == 130 and "interrupted" in err
    assert len(writes) == 3
    assert_only_whole_outputs(out_dir)
    assert sorted(f for f in os.listdir(out_dir) if f.endswith(".json")) == \
        sorted(os.path.basename(p) for p in writes[:2])
    assert [r["status"] for r in read_rows(out_dir).values()] == ["ok", "ok"]

    monkeypatch.setattr(pipeline, "atomic_write", real)
    code, out, err = run_batch([src, "-o", str(out_dir), *FAST], cluster, capsys)
    assert code == 0 and "1 ok, 2 skipped, 0 failed" in out, err
    assert sorted(os.listdir(out_dir)) == ["astronaut.json", "batch.csv", "camera.json",
                                           "smooth.json"]
    assert_only_whole_outputs(out_dir)


def test_ctrl_c_on_the_local_cluster_leaves_whole_files(tmp_path, capsys, cluster):
    src = tmp_path / "in"
    src.mkdir()
    for i in range(8):
        shutil.copy(os.path.join(SAMPLES, "coffee.png"), src / f"coffee{i}.png")
    out_dir = tmp_path / "out"
    proc = subprocess.Popen([sys.executable, "-m", "gradmesh.cli.main", "batch", str(src), "-o", str(out_dir),
                             *FAST, "--render", "--workers", "1"], cwd=ROOT, text=True,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, start_new_session=True)
    deadline = time.time() + 240
    while time.time() < deadline and proc.poll() is None:
        if out_dir.exists() and any(f.endswith(".json") and not f.startswith(".")
                                    for f in os.listdir(out_dir)):
            break
        time.sleep(0.02)
    os.killpg(proc.pid, signal.SIGINT)  # what Ctrl-C in a terminal does
    out, err = proc.communicate(timeout=120)
    assert proc.returncode == 130, (out, err)
    # A cold cache adds the compile-ahead progress lines; nothing else may come.
    lines = [ln for ln in err.strip().splitlines() if not ln.startswith("gradmesh: compiling")]
    assert lines == ["gradmesh: interrupted"], err
    assert_only_whole_outputs(out_dir)
    names = os.listdir(out_dir)
    # An image is done when both its files are (Ctrl-C may come between them).
    done = [f for f in names if f.endswith(".json") and f[:-5] + ".render.png" in names]
    assert 1 <= sum(f.endswith(".json") for f in names) and len(done) < 8
    code, out, err = run_batch([str(src), "-o", str(out_dir), *FAST, "--render"], cluster, capsys)
    assert code == 0, err
    assert f"{8 - len(done)} ok, {len(done)} skipped, 0 failed" in out
    assert len(os.listdir(out_dir)) == 17
    assert_only_whole_outputs(out_dir)


def test_a_killed_batch_leaves_whole_files_and_a_rerun_lists_every_image(tmp_path, capsys,
                                                                          cluster, small_dir):
    src = tmp_path / "in"
    src.mkdir()
    names = [f"{n}{i}" for i in range(3) for n in ("astronaut", "camera", "smooth")]
    for name in names:
        shutil.copy(small_dir / f"{name[:-1]}.png", src / f"{name}.png")
    out_dir = tmp_path / "out"
    argv = [str(src), "-o", str(out_dir), *FAST, "--format", "gmz"]
    proc = subprocess.Popen([sys.executable, "-m", "gradmesh.cli.main", "batch", *argv,
                             "--workers", "1"],
                            cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                            start_new_session=True)
    csv_path = out_dir / "batch.csv"
    first = None
    deadline = time.time() + 240
    while time.time() < deadline and proc.poll() is None:
        if first is None and out_dir.exists() and any(
                f.endswith(".gmz") and not f.startswith(".") for f in os.listdir(out_dir)):
            first = time.time()
        # batch.csv follows the first output within milliseconds (5 s: a loaded machine).
        if first is not None and (csv_path.exists() or time.time() > first + 5):
            break
        time.sleep(0.01)
    os.killpg(proc.pid, signal.SIGKILL)  # the driver, its cluster and its workers
    proc.wait(timeout=60)
    assert first is not None, "no output appeared"
    assert csv_path.exists(), "a killed batch left no batch.csv"
    killed = read_rows(out_dir)
    done = sorted(f[:-4] for f in os.listdir(out_dir) if f.endswith(".gmz") and f[0] != ".")
    assert 1 <= len(killed) < len(names) and len(done) < len(names)
    for name, row in killed.items():  # listed: finished, its output whole
        assert row["status"] == "ok" and name[:-4] in done, row
        assert load_mesh(str(out_dir / f"{name[:-4]}.gmz")).n_nodes == int(row["nodes"])
    # What a kill in the middle of a write leaves behind.
    stale = out_dir / f".{names[-1]}.gmz.0123456789ab.tmp.gmz"
    stale.write_bytes(b"partial")
    assert_only_whole_outputs(out_dir, allow_temporaries=True)

    code, out, err = run_batch(argv, cluster, capsys)
    assert code == 0, err
    assert f"{len(names) - len(done)} ok, {len(done)} skipped, 0 failed" in out
    rows = read_rows(out_dir)
    assert sorted(rows) == sorted(f"{n}.png" for n in names)
    assert sorted(f for f in os.listdir(out_dir) if f != "batch.csv") == \
        sorted(f"{n}.gmz" for n in names)  # no temporary file left
    assert_only_whole_outputs(out_dir)
    for name, row in rows.items():
        assert row["status"] == ("skipped" if name[:-4] in done else "ok"), row
        if name in killed:  # the figures of the killed run that made the file
            assert row["nodes"] == killed[name]["nodes"] and row["psnr"] == killed[name]["psnr"]
    # The same bytes as vectorize.
    single = tmp_path / "single.gmz"
    assert run(["vectorize", str(src / "camera1.png"), *FAST, "-o", str(single)], capsys)[0] == 0
    assert (out_dir / "camera1.gmz").read_bytes() == single.read_bytes()


class KillWorker(WorkerPlugin):
    """Worker plugin: the worker process exits as a task starts, ``times`` times in all
    (counted in files under ``marks``, shared by all worker processes)."""

    name = "kill-worker"

    def __init__(self, marks, times):
        self.marks, self.times = str(marks), times

    def transition(self, key, start, finish, **kwargs):
        if finish == "executing" and len(os.listdir(self.marks)) < self.times:
            open(os.path.join(self.marks, f"kill{len(os.listdir(self.marks))}"), "w").close()
            os._exit(1)


@contextlib.contextmanager
def worker_killer(cluster, marks, times):
    import cloudpickle

    cloudpickle.register_pickle_by_value(sys.modules[__name__])  # workers cannot import tests
    with Client(cluster) as client:
        client.register_plugin(KillWorker(marks, times), name=KillWorker.name)
        try:
            yield
        finally:
            client.unregister_worker_plugin(KillWorker.name)


@pytest.mark.parametrize("deaths", [1, 99])
def test_a_worker_killed_mid_task_ends_ok_or_failed(tmp_path, capsys, cluster, small_dir,
                                                    monkeypatch, deaths):
    image = os.path.join(small_dir, "camera.png")
    expected = tmp_path / "expected.json"
    assert run(["vectorize", image, "-o", str(expected), *FAST], capsys)[0] == 0
    # One worker death allowed: the image runs at most twice.
    monkeypatch.setattr(cluster.scheduler, "allowed_failures", 1)
    marks = tmp_path / "marks"
    marks.mkdir()
    out_dir = tmp_path / "out"
    with worker_killer(cluster, marks, deaths):
        code, out, err = run_batch([image, "-o", str(out_dir), *FAST], cluster, capsys)
    row = read_rows(out_dir)["camera.png"]
    if deaths == 1:
        assert len(os.listdir(marks)) == 1
        assert code == 0 and row["status"] == "ok", (row, err)
        assert (out_dir / "camera.json").read_bytes() == expected.read_bytes()
    else:
        assert len(os.listdir(marks)) == 2
        assert code == 1 and row["status"] == "failed"
        assert "worker died each of the 2 times" in row["reason"], row
        assert not (out_dir / "camera.json").exists()


def test_plan_mirrors_names_and_finds_images(tmp_path):
    (tmp_path / "a" / "sub").mkdir(parents=True)
    for rel in ("a/x.png", "a/y.JPG", "a/notes.txt", "a/sub/z.tif", "b.exr"):
        (tmp_path / rel).write_bytes(b"")
    out = str(tmp_path / "out")

    def rel(jobs, out=out):
        return [os.path.relpath(j.output, out) for j in jobs]
    a = str(tmp_path / "a")
    assert rel(batch_mod.plan([a], out)) == ["x.json", "y.json"]
    assert rel(batch_mod.plan([a], out, recursive=True)) == ["x.json", "y.json", "sub/z.json"]
    assert rel(batch_mod.plan([str(tmp_path / "a" / "*.png"), str(tmp_path / "b.exr"), a], out)) \
        == ["x.json", "b.json", "y.json"]  # x.png named twice: once
    assert rel(batch_mod.plan([str(tmp_path / "**" / "*.tif")], out, recursive=True)) == \
        ["a/sub/z.json"]
    jobs = batch_mod.plan([str(tmp_path / "a" / "x.png")], out, render=True)
    assert rel(jobs) == ["x.json"] and os.path.relpath(jobs[0].render, out) == "x.render.png"
    # Outputs inside an input directory are not inputs of the next run.
    (tmp_path / "a" / "out").mkdir()
    (tmp_path / "a" / "out" / "x.render.png").write_bytes(b"")
    inside = os.path.join(a, "out")
    assert rel(batch_mod.plan([a], inside, recursive=True), inside) == \
        ["x.json", "y.json", "sub/z.json"]


@pytest.mark.parametrize("argv,pattern", [
    (["batch", "{d}/missing", "-o", "{d}/out"], "missing"),
    (["batch", "{d}/*.webp", "-o", "{d}/out"], "no files match"),
    (["batch", "{d}/empty", "-o", "{d}/out"], "no images found"),
    (["batch", "{d}/clash", "-o", "{d}/out"], "would both write"),
    (["batch", "{d}/clash", "-o", "{d}/out", "--workers", "0"], "--workers"),
    (["batch", "{d}/clash", "-o", "{d}/out", "--workers", "2", "--scheduler", "tcp://x:1"],
     "not allowed with"),
    (["batch", "{d}/clash", "-o", "{d}/out", "--cell", "1"], "--cell"),
    (["batch", "{d}/clash", "-o", "{d}/clash"], "outside the output directory"),
])
def test_bad_arguments_exit_2_with_one_line(tmp_path, capsys, argv, pattern):
    (tmp_path / "empty").mkdir()
    (tmp_path / "clash").mkdir()
    (tmp_path / "clash" / "a.png").write_bytes(b"")
    (tmp_path / "clash" / "a.jpg").write_bytes(b"")
    code, _, err = run([a.format(d=tmp_path) for a in argv], capsys)
    assert code == 2
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("gradmesh: error:") and pattern in lines[0], err
    assert not (tmp_path / "out").exists()


def test_unreachable_scheduler_exits_2(tmp_path, capsys, small_dir):
    import socket

    with socket.socket() as s:  # a free loopback port nobody listens on
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    with dask.config.set({"distributed.comm.timeouts.connect": "2s"}):
        code, _, err = run(["batch", str(small_dir), "-o", str(tmp_path / "out"), *FAST,
                            "--scheduler", f"tcp://127.0.0.1:{port}"], capsys)
    assert code == 2 and len(err.strip().splitlines()) == 1, err
    assert "Traceback" not in err
