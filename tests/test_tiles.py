"""Tiled vectorization: pinned fits, kept nodes, seam continuity, determinism, resume,
failed tiles and the memory bound.

One 2-worker LocalCluster on the loopback serves the module; the command runs against it
with ``--scheduler``.  The kill and memory tests run in subprocesses.
"""

import json
import os
import re
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from gradmesh import batch as batch_mod
from gradmesh.cli.main import main
from gradmesh.coords import cmv_interpolate
from gradmesh.fit import Pins, fit_mesh, fit_regular, fit_quadtree
from gradmesh.formats import load_mesh
from gradmesh.io import read_image, read_region, write_image
from gradmesh.mesh import GradientMesh
from gradmesh.optimize import optimize_positions
from gradmesh.simplify import simplify
from gradmesh.tiles import TileBorder, TilePlan

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
SAMPLES = os.path.join(ROOT, "samples")
# Small, quick options: quadtree start, simplified and optimised like the default preset.
QUICK = ["--preset", "balanced", "--max-start-nodes", "1500", "--optimize", "1"]
TILE_FILE = re.compile(r"r\d+c\d+\.npz")


@pytest.fixture(scope="module")
def cluster():
    with batch_mod.local_cluster(2) as c:
        yield c


def gradient_image(h, w):
    """A smooth synthetic gradient (no seam of its own), RGB in [0.1, 0.9]."""
    y, x = np.mgrid[0:h, 0:w] + 0.5
    r = 0.5 + 0.4 * np.sin(x / 53.0) * np.cos(y / 71.0)
    g = 0.1 + 0.8 * (x + y) / (w + h)
    b = 0.5 + 0.3 * np.cos((x - 2 * y) / 97.0)
    return np.stack([r, g, b], axis=-1)


def photo_image(h, w, seed=0):
    """A bundled photograph upscaled to h x w with seeded noise."""
    import cv2

    px = read_image(os.path.join(SAMPLES, "chelsea.png")).pixels
    big = cv2.resize(px, (w, h), interpolation=cv2.INTER_CUBIC)
    rng = np.random.default_rng(seed)
    return np.clip(big + rng.normal(0, 0.01, big.shape), 0, 1)


def run(argv, capsys):
    code = main(argv)
    out = capsys.readouterr()
    return code, out.out, out.err


def run_tiled(src, out, scheduler, capsys):
    """``vectorize --tiles 128`` of ``src`` on the cluster at ``scheduler``."""
    return run(["vectorize", src, "-o", out, "--tiles", "128", *QUICK, "--scheduler", scheduler],
               capsys)


# ----------------------------------------------------------------------
# Pinned fits, against a dense constrained least squares built from CMV itself

def _design(mesh, h, w):
    """Rows: pixel centres; columns: the unknowns (3 per node, value, d/dx, d/dy)."""
    n = mesh.n_nodes
    ys, xs = np.mgrid[0:h, 0:w] + 0.5
    pts = np.stack([xs.ravel(), ys.ravel()], axis=1)
    rows = np.zeros((len(pts), 3 * n))
    for face in mesh.faces:
        poly = mesh.positions[face]
        # Convex faces, positive (y down): inside where every edge has the point on its left.
        e = np.roll(poly, -1, axis=0) - poly
        rel = pts[:, None, :] - poly[None, :, :]
        inside = (e[None, :, 0] * rel[..., 1] - e[None, :, 1] * rel[..., 0] > 0).all(axis=1)
        for c, node in enumerate(face):
            for a in range(3):
                vals = np.zeros((len(face), 1))
                grads = np.zeros((len(face), 1, 2))
                if a == 0:
                    vals[c, 0] = 1.0
                else:
                    grads[c, 0, a - 1] = 1.0
                rows[inside, 3 * node + a] = cmv_interpolate(poly, vals, grads, pts[inside])[:, 0]
    return rows


def test_pinned_fit_is_the_constrained_least_squares():
    h, w = 12, 20
    mesh = GradientMesh(np.array([[0, 0], [9, 0], [20, 0], [0, 12], [11, 12], [20, 12]], float),
                        [[0, 1, 4, 3], [1, 2, 5, 4]], width=w, height=h, channels=("Y",))
    rng = np.random.default_rng(3)
    img = rng.random((h, w, 1))
    pins = Pins(mesh.positions[[1, 4]], np.array([[0.3], [0.7]]),
                np.array([[[0.01, -0.02]], [[0.0, 0.05]]]))
    got = fit_mesh(mesh, img, reg=0.0, pins=pins)
    a = _design(mesh, h, w)
    fixed = np.zeros(3 * mesh.n_nodes, bool)
    given = np.zeros(3 * mesh.n_nodes)
    for node, c, g in zip([1, 4], pins.colors, pins.gradients):
        fixed[3 * node:3 * node + 3] = True
        given[3 * node:3 * node + 3] = [c[0], g[0, 0], g[0, 1]]
    b = img.reshape(-1) - a[:, fixed] @ given[fixed]
    free = np.linalg.lstsq(a[:, ~fixed], b, rcond=None)[0]
    want = given.copy()
    want[~fixed] = free
    want = want.reshape(-1, 3)
    np.testing.assert_allclose(got.colors[:, 0], want[:, 0], atol=1e-8)
    np.testing.assert_allclose(got.gradients[:, 0], want[:, 1:], atol=1e-8)
    # The pinned values are kept to the bit.
    assert np.array_equal(got.colors[[1, 4]], pins.colors)
    assert np.array_equal(got.gradients[[1, 4]], pins.gradients)


def test_pinning_the_free_optimum_changes_nothing_with_cg():
    # A fit large enough for conjugate gradients (>= 2000 nodes), regularized.
    img = photo_image(200, 200)
    free = fit_regular(img, cell=4)
    pick = np.arange(0, free.n_nodes, 7)
    pins = Pins(free.positions[pick], free.colors[pick], free.gradients[pick])
    pinned = fit_mesh(free, img, pins=pins)
    np.testing.assert_allclose(pinned.colors, free.colors, atol=1e-6)
    np.testing.assert_allclose(pinned.gradients, free.gradients, atol=1e-6)


def test_pins_survive_simplification_and_optimisation():
    img = photo_image(96, 96)
    mesh = fit_regular(img, cell=8)
    x, y = mesh.positions.T
    keep = (x == 48) | ((y == 0) & (x > 0) & (x < 96))
    pins = Pins(mesh.positions[keep], np.full((keep.sum(), 3), 0.25),
                np.zeros((keep.sum(), 3, 2)))
    mesh = fit_mesh(mesh, img, pins=pins)
    simple = simplify(mesh, img, 6.0, keep=keep, refit=False)[0].mesh
    assert simple.n_nodes < mesh.n_nodes  # it did simplify
    at = pins.match(simple)   # raises if a kept node is gone
    refit = fit_mesh(simple, img, pins=pins)
    moved = optimize_positions(refit, img, rounds=2, pins=pins)
    assert np.array_equal(moved.positions[pins.match(moved)], pins.positions)
    assert np.array_equal(moved.colors[at], pins.colors)
    assert not np.array_equal(moved.positions, refit.positions)  # others did move


# ----------------------------------------------------------------------
# A tile's start mesh reshaped to the seam nodes

@pytest.mark.parametrize("start", ["quadtree", "grid"])
def test_reshaped_start_has_exactly_the_seam_nodes(start):
    # Seam nodes on the start's coarse lattice (every 32 px) and some split midpoints
    # between (inserted); the start's finer border nodes go (merged away).
    img = photo_image(224, 224)
    plan = TilePlan(224, 224, 96, 32.0)
    tile = plan.tiles()[plan.cols + 1]  # the inner tile: seams on all four sides
    assert len(plan.tile_seams(tile)) == 4
    sub = img[tile.y0:tile.y1, tile.x0:tile.x1]
    seams = {}
    for v, i in plan.tile_seams(tile):
        nodes = plan.seam_positions(v, i)
        a = 1 if v else 0
        extra = 0.5 * (nodes[:-1] + nodes[1:])[::3]   # every third segment split
        extra = np.concatenate([extra, 0.5 * (extra + nodes[:-1][::3])])
        nodes = np.concatenate([nodes, extra])
        nodes = nodes[np.argsort(nodes[:, a])]
        seams[v, i] = Pins(nodes, np.zeros((len(nodes), 3)), np.zeros((len(nodes), 3, 2)))
    border = TileBorder(tile, plan, seams, 3)
    if start == "quadtree":
        mesh = fit_quadtree(sub, cell=2, tol=2.0, levels=4)   # coarse cells of 32 px
    else:
        mesh = fit_regular(sub, cell=8)
    out = border.reshape(mesh)  # validated on construction: tiles the tile, no T-junction
    w, h = tile.x1 - tile.x0, tile.y1 - tile.y0
    x, y = out.positions.T
    on_border = (x == 0) | (x == w) | (y == 0) | (y == h)
    got = {tuple(p) for p in out.positions[on_border]}
    assert got == {tuple(p) for p in border.pins.positions}
    x0, y0 = mesh.positions.T
    inner = (x0 > 0) & (x0 < w) & (y0 > 0) & (y0 < h)
    assert inner.sum() == ((x > 0) & (x < w) & (y > 0) & (y < h)).sum()  # inside untouched


# ----------------------------------------------------------------------
# End to end on the cluster

def _seam_jumps(render, plan):
    """Largest neighbour difference across the seams and between other neighbours."""
    dx = np.abs(np.diff(render, axis=1)).max(axis=2)   # between columns c and c + 1
    dy = np.abs(np.diff(render, axis=0)).max(axis=2)
    xs = [c * plan.size - 1 for c in range(1, plan.cols)]
    ys = [r * plan.size - 1 for r in range(1, plan.rows)]
    seam = max(dx[:, xs].max(initial=0), dy[ys, :].max(initial=0))
    inside_x = np.delete(dx, xs, axis=1)
    inside_y = np.delete(dy, ys, axis=0)
    return seam, max(inside_x.max(), inside_y.max())


def _twin_edges(mesh, plan):
    """(face, face twin, a, b) for the edges on the seam lines."""
    owner = {}
    for f, face in enumerate(mesh.faces):
        for i, a in enumerate(face):
            owner[int(a), int(face[(i + 1) % len(face)])] = f
    out = []
    for (a, b), f in owner.items():
        pa, pb = mesh.positions[a], mesh.positions[b]
        on = any(pa[0] == pb[0] == c * plan.size for c in range(1, plan.cols)) or any(
            pa[1] == pb[1] == r * plan.size for r in range(1, plan.rows))
        if on and a < b:
            out.append((f, owner[b, a], a, b))
    return out


def test_gradient_image_is_seamless_and_the_same_on_1_and_2_workers(tmp_path, capsys, cluster):
    src = str(tmp_path / "grad.png")
    write_image(src, gradient_image(320, 384), bits=16)
    out2, out1 = str(tmp_path / "two.gmz"), str(tmp_path / "one.gmz")
    code, text, err = run_tiled(src, out2, cluster.scheduler_address, capsys)
    assert code == 0, err
    assert "3x3 tiles" in text and "mesh:" in text
    assert not os.path.exists(out2 + ".tiles")  # the work directory goes on success
    with batch_mod.local_cluster(1) as one:
        code, _, err = run_tiled(src, out1, one.scheduler_address, capsys)
    assert code == 0, err
    with open(out1, "rb") as f1, open(out2, "rb") as f2:
        assert f1.read() == f2.read()
    mesh = load_mesh(out2)   # the loader's validation: tiles the image, no T-junction
    plan = TilePlan(384, 320, 128, 1.0)  # the tile lines (the step is not used)
    # Continuity: both faces of every seam edge give the same colour on it.
    edges = _twin_edges(mesh, plan)
    assert len(edges) > 10
    worst = 0.0
    for f, g, a, b in edges:
        pts = mesh.positions[a] + np.outer([0.25, 0.5, 0.75], mesh.positions[b] - mesh.positions[a])
        vals = []
        for face in (mesh.faces[f], mesh.faces[g]):
            vals.append(cmv_interpolate(mesh.positions[face], mesh.colors[face],
                                        mesh.gradients[face], pts))
        worst = max(worst, float(np.abs(vals[0] - vals[1]).max()))
    assert worst < 1e-9
    # The render: no jump across a seam larger than the largest jump inside the tiles.
    from gradmesh.raster import render

    seam, inside = _seam_jumps(render(mesh), plan)
    assert seam <= inside


def test_a_killed_run_resumes_with_the_finished_tiles(tmp_path, capsys, cluster):
    src = str(tmp_path / "photo.png")
    write_image(src, photo_image(256, 384), bits=8)
    ref, out = str(tmp_path / "ref.gmz"), str(tmp_path / "out.gmz")
    code, _, err = run_tiled(src, ref, cluster.scheduler_address, capsys)
    assert code == 0, err
    cmd = [sys.executable, "-m", "gradmesh.cli.main", "vectorize", src, "-o", out, "--tiles",
           "128", *QUICK, "--scheduler", cluster.scheduler_address]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                            start_new_session=True)
    work = out + ".tiles"
    deadline = time.monotonic() + 300
    try:
        while time.monotonic() < deadline and proc.poll() is None:
            if os.path.isdir(work) and any(map(TILE_FILE.fullmatch, os.listdir(work))):
                break
            time.sleep(0.05)
        assert proc.poll() is None, "the run ended before a tile was saved"
        os.killpg(proc.pid, signal.SIGKILL)
    finally:
        proc.wait()
    assert not os.path.exists(out)
    kept = sum(1 for n in os.listdir(work) if TILE_FILE.fullmatch(n))
    assert kept >= 1
    code, text, err = run_tiled(src, out, cluster.scheduler_address, capsys)
    assert code == 0, err
    assert f"{kept} kept from an earlier run" in text
    with open(ref, "rb") as f1, open(out, "rb") as f2:
        assert f1.read() == f2.read()


def test_a_corrupt_region_fails_its_tile_by_name_and_the_others_finish(tmp_path, capsys,
                                                                        cluster):
    img = photo_image(256, 384).astype(np.float32)
    img[170:200, 300:330] = np.nan   # inside tile r1c2 (x 256-384, y 128-256), off the seams
    src = str(tmp_path / "bad.tif")
    import OpenImageIO as oiio   # write_image refuses non-finite samples

    out = oiio.ImageOutput.create(src)
    assert out.open(src, oiio.ImageSpec(img.shape[1], img.shape[0], 3, "float"))
    assert out.write_image(img)
    out.close()
    out = str(tmp_path / "out.gmz")
    code, text, err = run_tiled(src, out, cluster.scheduler_address, capsys)
    assert code == 1, err
    assert "failed: tile r1c2 (x 256-384, y 128-256)" in err + text
    assert "non-finite" in err + text
    assert "1 of 6 tiles failed" in text
    assert not os.path.exists(out)
    assert sorted(os.listdir(out + ".tiles")) == sorted(
        f"r{r}c{c}.npz" for r in range(2) for c in range(3) if (r, c) != (1, 2))


def test_workers_without_tiles_and_a_grid_with_tiles_exit_2(tmp_path, capsys):
    src = os.path.join(SAMPLES, "chelsea.png")
    out = str(tmp_path / "o.gmz")
    code, _, err = run(["vectorize", src, "-o", out, "--workers", "2"], capsys)
    assert code == 2 and "--tiles" in err and len(err.strip().splitlines()) == 1
    code, _, err = run(["vectorize", src, "-o", out, "--tiles", "128", "--grid", "4x4"], capsys)
    assert code == 2 and "--grid" in err


def test_read_region_equals_the_crop_of_read_image(tmp_path):
    img = photo_image(90, 130)
    for name, bits in (("a.png", 8), ("b.tif", 16), ("c.exr", 32)):
        path = str(tmp_path / name)
        write_image(path, img, bits=bits)
        whole = read_image(path).pixels
        part = read_region(path, 17, 5, 101, 77, max_bytes=1000)  # bands of a few rows
        assert np.array_equal(part.pixels, whole[5:77, 17:101])
    with pytest.raises(ValueError, match="not inside"):
        read_region(path, 0, 0, 131, 10)


# ----------------------------------------------------------------------
# The memory bound, in a fresh process

PROBE = r"""
import json, sys
import numpy as np
from gradmesh.io import open_image
from gradmesh.pipeline import VectorizeOptions
from gradmesh.tiles import fit_seam, plan_tiles, run_tile

path, h, w, size = sys.argv[1], int(sys.argv[2]), int(sys.argv[3]), int(sys.argv[4])
with open_image(path, h, w, 1, bits=8) as out:   # written in bands, never whole
    for y in range(0, h, 256):
        yy, xx = np.mgrid[y:y + 256, 0:w] + 0.5
        out.write((0.5 + 0.4 * np.sin(xx / 97.0) * np.cos(yy / 61.0))[..., None])
options = VectorizeOptions(cell=16, threshold=8, max_start_nodes=None)
plan = plan_tiles(w, h, size, options)
tile = plan.tiles()[plan.cols + 1]

def status():
    with open("/proc/self/status") as f:
        return {k: int(v.split()[0]) * 1024 for k, _, v in (l.partition(":") for l in f)
                if k in ("VmRSS", "VmHWM")}

def measure(fn):
    with open("/proc/self/clear_refs", "w") as f:
        f.write("5")
    base = status()["VmRSS"]
    out = fn()
    return out, status()["VmHWM"] - base

# Warm up (imports, numba loading) on another tile first.
warm = plan.tiles()[0]
seams = {s: fit_seam(path, plan, *s) for s in plan.tile_seams(warm) if s[0]}
seams |= {s: fit_seam(path, plan, *s, *seams.values()) for s in plan.tile_seams(warm) if not s[0]}
run_tile(path, plan, warm, options, 1.0, seams)

def one():
    vert = {s: fit_seam(path, plan, *s) for s in plan.tile_seams(tile) if s[0]}
    hor = {s: fit_seam(path, plan, *s, *vert.values()) for s in plan.tile_seams(tile) if not s[0]}
    r = run_tile(path, plan, tile, options, 1.0, vert | hor)
    return int(len(r["positions"]))

nodes, rise = measure(one)
print(json.dumps({"nodes": nodes, "rise": rise}))
"""


def test_memory_is_set_by_the_tile_not_the_image(tmp_path):
    h, w, size = 8192, 12288, 1024   # 100 MP: 400 MB as float32 pixels, a tile 4 MB
    path = str(tmp_path / "big.tif")
    env = dict(os.environ, MALLOC_MMAP_THRESHOLD_="65536", NUMBA_NUM_THREADS="1")
    res = subprocess.run([sys.executable, "-c", PROBE, path, str(h), str(w), str(size)],
                         capture_output=True, text=True, env=env, timeout=900)
    assert res.returncode == 0, res.stderr
    got = json.loads(res.stdout.strip().splitlines()[-1])
    assert got["nodes"] > 100
    whole = h * w * 4
    # The seams and one tile: well under a quarter of the image as float32.
    assert got["rise"] < whole / 4, got
