"""Tests for gradmesh.formats.gmz, the compact binary mesh file, and load_mesh / save_mesh."""

import json
import os
import struct
import subprocess
import sys
import zlib

import numpy as np
import pytest
import zstandard

from gradmesh.formats import gmz, jsonfile, load_mesh, save_mesh
from gradmesh.io import read_image
from gradmesh.mesh import GradientMesh
from gradmesh.raster import render

import reference_gmz
import test_mesh

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
DATA = os.path.join(os.path.dirname(os.path.abspath(__file__)), "data")
SAMPLES = ["astronaut", "camera", "chelsea", "coffee", "smooth"]
# moved_mesh() as written by the version-1 writer (commit 40828cb), quantised and exact.
V1_FILE, V1_EXACT = os.path.join(DATA, "moved_v1.gmz"), os.path.join(DATA, "moved_v1_exact.gmz")
V1_COLOR_STEP = 2.0 ** -11   # the version-1 writer's steps
V1_POSITION_STEP = 1.0 / 1024


def moved_mesh(seed=3):
    """A 40x30 mesh with random data, 7 interior nodes moved off the lattice
    and one face split into a pentagon (node 20 on a straight side)."""
    doc = test_mesh.split_top_edge(jsonfile.to_dict(GradientMesh.regular(40, 30, 3, 4, ("R", "G", "B"))),
                                   both_faces=True)
    rng = np.random.default_rng(seed)
    pos = np.array(doc["positions"])
    interior = [6, 7, 8, 11, 12, 13]
    pos[interior] += rng.uniform(-2.5, 2.5, (len(interior), 2))
    doc["positions"] = pos.tolist()
    doc["colors"] = rng.uniform(0.05, 0.95, (21, 3)).tolist()
    doc["gradients"] = rng.normal(scale=0.01, size=(21, 3, 2)).tolist()
    return jsonfile.from_dict(doc)


def face_radius(mesh):
    """Per node, the largest bounding-box diagonal of its faces (loop over faces)."""
    r = np.zeros(mesh.n_nodes)
    for f in mesh.faces:
        p = mesh.positions[f]
        r[f] = np.maximum(r[f], np.hypot(*(p.max(0) - p.min(0))))
    return r


def loss_db(mesh, decoded, image):
    """PSNR lost by ``decoded`` against ``image``, compared with ``mesh`` (numpy, dB)."""
    mse = [np.mean(np.square(render(m) - image)) for m in (mesh, decoded)]
    return 10 * np.log10(mse[1] / mse[0])


def test_quantised_round_trip_within_the_chosen_steps():
    m = moved_mesh()
    q = gmz.quantise(m)          # no image: the bound against the float mesh
    d = gmz.decode(gmz.encode(m))
    assert [f.tolist() for f in d.faces] == [f.tolist() for f in m.faces]
    assert d.channels == m.channels and d.interpolant == m.interpolant
    assert (d.width, d.height) == (m.width, m.height)
    moved = np.zeros(m.n_nodes, bool)
    moved[[6, 7, 8, 11, 12, 13]] = True
    # Lattice nodes come back bit for bit, moved ones within half a step.
    assert np.array_equal(d.positions[~moved], m.positions[~moved])
    assert np.abs(d.positions - m.positions).max() <= 2.0 ** -q.position_bits / 2
    assert not np.array_equal(d.positions[moved], m.positions[moved])
    assert np.abs(d.colors - m.colors).max() <= q.color_step / 2 * (1 + 1e-9)
    bound = gmz.GRADIENT_RATIO * q.color_step / (2 * face_radius(m))
    assert np.all(np.abs(d.gradients - m.gradients) <= bound[:, None, None] * (1 + 1e-9))
    # The render moves by at most the fallback RMS (colours in [0, 1]: unit 1).
    rms = np.sqrt(np.mean(np.square(render(d) - render(m)))) * 255
    assert 0 < rms <= gmz.FALLBACK_RMS
    assert q.loss == pytest.approx(rms, rel=1e-9)


def test_decoded_mesh_is_the_encoders_quantised_mesh_value_for_value():
    # Channels sharing their texture, as in a photograph: the colour and
    # gradient streams then subtract the G channel's.
    base = moved_mesh()
    rng = np.random.default_rng(9)
    gray = rng.uniform(0.1, 0.9, (base.n_nodes, 1))
    slope = rng.normal(0, 0.02, (base.n_nodes, 1, 2))
    m = GradientMesh(base.positions, base.faces, width=40, height=30, channels=base.channels,
                     colors=gray + rng.normal(0, 0.01, base.colors.shape),
                     gradients=slope + rng.normal(0, 0.001, base.gradients.shape))
    image = noisy_render(m, 0.02, seed=5)
    q = gmz.quantise(m, image)
    refs = gmz._streams(m, q)[1]
    assert list(refs["colour"]) == list(refs["gradient"]) == [1, 255, 1]
    data = gmz.encode(m, plan=q)
    assert data == gmz.encode(m, image=image)
    for got in (gmz.decode(data), reference_gmz.read(data)):
        got = got if isinstance(got, dict) else jsonfile.to_dict(got) | {
            "positions": got.positions, "colors": got.colors, "gradients": got.gradients}
        for name in ("positions", "colors", "gradients"):
            assert np.asarray(got[name]).tobytes() == getattr(q.mesh, name).tobytes(), name
        assert [list(f) for f in got["faces"]] == [f.tolist() for f in m.faces]
    assert q.position_bits is not None and q.color_step is not None


def noisy_render(mesh, sigma, seed):
    """The mesh's render plus seeded Gaussian noise: a source it misses by about sigma."""
    img = render(mesh)
    return img + np.random.default_rng(seed).normal(0, sigma, img.shape)


def random_mesh(channels, scale, seed):
    """moved_mesh's topology and moved nodes with random data in ``channels``, values
    times ``scale`` (HDR when large)."""
    base = moved_mesh(seed)
    rng = np.random.default_rng(seed)
    k = len(channels)
    return GradientMesh(base.positions, base.faces, width=base.width, height=base.height,
                        channels=channels, colors=scale * rng.uniform(0, 1, (base.n_nodes, k)),
                        gradients=scale * rng.normal(0, 0.01, (base.n_nodes, k, 2)))


@pytest.mark.parametrize("channels, scale", [(("Y",), 1.0), (("R", "G", "B", "A"), 1.0),
                                             (("R", "G", "B"), 40.0), (("Y", "A"), 1e-3)])
@pytest.mark.parametrize("budget", [0.1, 0.5])
def test_loss_bound_on_random_meshes(channels, scale, budget):
    m = random_mesh(channels, scale, seed=len(channels))
    image = noisy_render(m, 0.01 * scale, seed=11)
    d = gmz.decode(gmz.encode(m, image=image, file_loss=budget))
    loss = loss_db(m, d, image)
    assert loss <= budget + 1e-12
    assert not np.array_equal(d.colors, m.colors)   # it did quantise
    # Without the image: the render moves by at most the fallback RMS.
    unit = max(1.0, np.ptp(m.colors)) / 255
    d = gmz.decode(gmz.encode(m))
    assert np.sqrt(np.mean(np.square(render(d) - render(m)))) / unit <= gmz.FALLBACK_RMS


@pytest.fixture(scope="module")
def sample_meshes():
    """Every bundled sample fitted on a 12 px grid, then position-optimised (off-lattice nodes)."""
    from gradmesh.fit import fit_regular
    from gradmesh.optimize import optimize_positions

    out = {}
    for name in SAMPLES:
        img = read_image(os.path.join(ROOT, "samples", f"{name}.png"))
        m = optimize_positions(fit_regular(img.pixels, cell=12, channels=img.channels),
                               img.pixels, rounds=1, sweeps=1)
        out[name] = (m, img.pixels)
    return out


@pytest.mark.parametrize("name", SAMPLES)
def test_loss_bound_on_every_sample(sample_meshes, name):
    m, image = sample_meshes[name]
    data = gmz.encode(m, image=image)
    d = gmz.decode(data)
    assert loss_db(m, d, image) <= gmz.DEFAULT_FILE_LOSS + 1e-12
    assert len(data) < len(gmz.encode(m, exact=True)) / 3


def test_same_bytes_at_one_and_two_threads(tmp_path):
    script = (
        "import hashlib, os, sys\n"
        "from gradmesh.formats import gmz\n"
        "from gradmesh.fit import fit_regular\n"
        "from gradmesh.io import read_image\n"
        "from gradmesh.optimize import optimize_positions\n"
        "img = read_image(sys.argv[1])\n"
        "m = optimize_positions(fit_regular(img.pixels, cell=16), img.pixels, rounds=1, sweeps=1)\n"
        "print(hashlib.sha256(gmz.encode(m, image=img.pixels)).hexdigest())\n")
    out = []
    for threads in ("1", "2"):
        env = dict(os.environ, NUMBA_NUM_THREADS=threads)
        run = subprocess.run([sys.executable, "-c", script,
                              os.path.join(ROOT, "samples", "chelsea.png")],
                             env=env, capture_output=True, text=True, cwd=ROOT)
        assert run.returncode == 0, run.stderr
        out.append(run.stdout.strip())
    assert out[0] == out[1] and len(out[0]) == 64


def test_version_1_files_still_load():
    m = moved_mesh()
    exact = gmz.read(V1_EXACT)
    for name in ("positions", "colors", "gradients"):
        assert getattr(exact, name).tobytes() == getattr(m, name).tobytes(), name
    q = gmz.read(V1_FILE)
    assert [f.tolist() for f in q.faces] == [f.tolist() for f in m.faces]
    assert np.abs(q.positions - m.positions).max() <= V1_POSITION_STEP / 2
    assert np.abs(q.colors - m.colors).max() <= V1_COLOR_STEP / 2 * (1 + 1e-9)
    bound = V1_COLOR_STEP / (2 * face_radius(m))
    assert np.all(np.abs(q.gradients - m.gradients) <= bound[:, None, None] * (1 + 1e-9))
    with open(V1_FILE, "rb") as f:
        assert struct.unpack_from("<H", f.read(), 8)[0] == 1


def test_exact_round_trip_is_lossless():
    m = moved_mesh()
    m.colors[0, 0] = -0.0
    m.gradients[1, 2, 1] = 1e-300
    q = gmz.decode(gmz.encode(m, exact=True))
    for name in ("positions", "colors", "gradients"):
        assert getattr(q, name).tobytes() == getattr(m, name).tobytes(), name
    assert [f.tolist() for f in q.faces] == [f.tolist() for f in m.faces]


def test_json_gmz_json_through_the_file_api(tmp_path):
    m = moved_mesh()
    save_mesh(m, tmp_path / "a.json")
    n = save_mesh(load_mesh(tmp_path / "a.json"), tmp_path / "b.gmz")
    assert n == (tmp_path / "b.gmz").stat().st_size
    save_mesh(load_mesh(tmp_path / "b.gmz"), tmp_path / "c.json")
    back = load_mesh(tmp_path / "c.json")
    assert np.abs(back.colors - m.colors).max() <= gmz.quantise(m).color_step / 2 * (1 + 1e-9)
    save_mesh(m, tmp_path / "d.gmz", exact=True)
    save_mesh(load_mesh(tmp_path / "d.gmz"), tmp_path / "e.json")
    assert (tmp_path / "e.json").read_bytes() == (tmp_path / "a.json").read_bytes()


def test_bytes_are_deterministic_and_small(tmp_path):
    m = moved_mesh()
    save_mesh(m, tmp_path / "a.gmz")
    save_mesh(m.copy(), tmp_path / "b.gmz")
    assert (tmp_path / "a.gmz").read_bytes() == (tmp_path / "b.gmz").read_bytes()
    assert len(gmz.encode(m)) < len(gmz.encode(m, exact=True)) < len(jsonfile.to_text(m))


def test_regular_mesh_positions_on_an_uneven_lattice_are_exact():
    # 7 columns over 100 px: x = 100 j / 7 is not a dyadic number.
    m = GradientMesh.regular(100, 30, 3, 7, ("Y",))
    assert np.array_equal(gmz.decode(gmz.encode(m)).positions, m.positions)


def test_rounding_that_would_break_a_face_refines_its_nodes():
    # Whole-pixel steps: nodes 1 and 4 at x = 0.37 (off every lattice the
    # writer considers) would land on nodes 0 and 3 (zero-length edges), so
    # their faces' moved nodes get finer steps.
    doc = jsonfile.to_dict(GradientMesh.regular(4, 2, 1, 2, ("Y",)))
    doc["positions"][1][0] = doc["positions"][4][0] = 0.37
    m = jsonfile.from_dict(doc)
    pos, axes = gmz._quantise_positions(m, bits=0)
    n, j, o, extra = axes[0]
    assert extra[1] > 0 and extra[4] > 0 and not extra[[0, 2, 3, 5]].any()
    assert np.abs(pos - m.positions).max() <= 2.0 ** -extra[1] / 2
    GradientMesh(pos, m.faces, width=4, height=2, channels=("Y",))   # valid
    doc["positions"][1][0] = doc["positions"][4][0] = 1.37   # rounds to a valid mesh
    m = jsonfile.from_dict(doc)
    pos, axes = gmz._quantise_positions(m, bits=0)
    assert pos[1, 0] == 1.0 and not axes[0][3].any()


def test_a_rounding_that_cannot_be_repaired_keeps_float_positions(monkeypatch):
    monkeypatch.setattr(gmz, "_REPAIRS", 0)
    doc = jsonfile.to_dict(GradientMesh.regular(4, 2, 1, 2, ("Y",)))
    doc["positions"][1][0] = doc["positions"][4][0] = 0.37
    m = jsonfile.from_dict(doc)
    assert gmz._quantise_positions(m, bits=0) is None


# ----------------------------------------------------------------------
# Corrupt files: one clear ValueError, never another exception or a mesh.

def container(raw, version=gmz.VERSION):
    """A .gmz file around an arbitrary payload, with a correct checksum."""
    frame = zstandard.ZstdCompressor(level=3).compress(raw)
    head = struct.pack("<8sHHII", gmz.MAGIC, version, 0, len(raw), len(frame)) + frame
    return head + struct.pack("<I", zlib.crc32(head))


def raw_payload(data):
    return zstandard.ZstdDecompressor().decompress(data[20:-4])


@pytest.fixture(scope="module", params=["v2", "v1"])
def good(request):
    if request.param == "v1":
        with open(V1_FILE, "rb") as f:
            return f.read()
    return gmz.encode(moved_mesh())


def test_container_helper_matches_the_writer(good):
    version = struct.unpack_from("<H", good, 8)[0]
    assert gmz.decode(container(raw_payload(good), version)).n_nodes == 21


def test_every_truncation_is_rejected(good):
    for n in range(len(good)):
        with pytest.raises(ValueError, match="truncated"):
            gmz.decode(good[:n])
    with pytest.raises(ValueError, match="trailing"):
        gmz.decode(good + b"\0")


@pytest.mark.parametrize("mode", ["quantised", "exact", "v1", "v1 exact"])
def test_every_truncated_payload_with_a_valid_checksum_is_rejected(mode):
    if mode.startswith("v1"):
        with open(V1_EXACT if "exact" in mode else V1_FILE, "rb") as f:
            data, version = f.read(), 1
    else:
        data, version = gmz.encode(moved_mesh(), exact=mode == "exact"), 2
    raw = raw_payload(data)
    for n in range(len(raw)):
        with pytest.raises(ValueError, match="corrupt payload|face"):
            gmz.decode(container(raw[:n], version))
    with pytest.raises(ValueError, match="unexpected bytes"):
        gmz.decode(container(raw + b"\0", version))


def test_every_bit_flip_is_rejected(good):
    data = bytearray(good)
    for i in range(len(data)):
        for bit in range(8):
            data[i] ^= 1 << bit
            with pytest.raises(ValueError, match="checksum|truncated|trailing|magic|version"):
                gmz.decode(bytes(data))
            data[i] ^= 1 << bit


def test_random_payload_corruption_never_escapes_as_another_error(good):
    version = struct.unpack_from("<H", good, 8)[0]
    raw = bytearray(raw_payload(good))
    rng = np.random.default_rng(7)
    outcomes = set()
    for _ in range(300):
        bad = raw.copy()
        for i in rng.integers(0, len(raw), 3):
            bad[i] = int(rng.integers(256))
        try:
            gmz.decode(container(bytes(bad), version))
            outcomes.add("mesh")
        except ValueError:
            outcomes.add("error")
    assert "error" in outcomes


def test_wrong_version_and_magic(good):
    with pytest.raises(ValueError, match="unsupported .gmz version 3; this reader knows versions "
                                         "1, 2"):
        gmz.decode(container(raw_payload(good), version=3))
    with pytest.raises(ValueError, match="magic"):
        gmz.decode(b"{" + good[1:])
    with pytest.raises(ValueError, match="corrupted"):
        gmz.decode(good[:-1] + bytes([good[-1] ^ 1]))


def invalid_mesh(doc):
    """A GradientMesh object holding ``doc`` unvalidated (to encode a bad mesh)."""
    m = object.__new__(GradientMesh)
    m.width, m.height, m.channels = doc["width"], doc["height"], tuple(doc["channels"])
    m.interpolant = doc["interpolant"]
    m.positions = np.array(doc["positions"], float)
    m.colors = np.array(doc["colors"], float)
    m.gradients = np.array(doc["gradients"], float)
    m.faces = [np.array(f, np.int64) for f in doc["faces"]]
    m._set_tears(None, None, None, None)   # untorn
    return m


@pytest.mark.parametrize("corrupt", [
    test_mesh.drop_interior_face, test_mesh.reverse_face, test_mesh.bow_tie,
    test_mesh.t_junction, test_mesh.index_out_of_range, test_mesh.node_outside,
    test_mesh.repeated_node, test_mesh.unused_node, test_mesh.coincident_nodes,
    test_mesh.nan_color, test_mesh.short_face,
])
def test_invalid_meshes_fail_with_the_json_loaders_message(corrupt):
    doc = jsonfile.to_dict(GradientMesh.regular(40, 30, 3, 4, ("R", "G", "B")))
    corrupt(doc)
    with pytest.raises(ValueError) as from_json:
        jsonfile.from_dict(json.loads(json.dumps(doc)))
    with pytest.raises(ValueError) as from_gmz:
        gmz.decode(gmz.encode(invalid_mesh(doc), exact=True))
    assert str(from_gmz.value) == str(from_json.value)


def test_load_errors_name_the_file(tmp_path):
    p = tmp_path / "m.gmz"
    p.write_bytes(b"not a mesh")
    with pytest.raises(ValueError, match=r"cannot load gradient mesh '.*m.gmz': truncated"):
        load_mesh(p)
    with pytest.raises(ValueError, match="cannot load gradient mesh .*missing.gmz"):
        load_mesh(tmp_path / "missing.gmz")
    with pytest.raises(ValueError, match=r"must end in .json or .gmz"):
        load_mesh(tmp_path / "m.txt")
    with pytest.raises(ValueError, match=r"must end in .json or .gmz"):
        save_mesh(moved_mesh(), tmp_path / "m.txt")
    assert sorted(q.name for q in tmp_path.iterdir()) == ["m.gmz"]


def sections_of(raw):
    """The preamble and the ``(tag, body)`` sections of a version-2 payload."""
    k = raw[16]
    at = 18
    for _ in range(k):
        at += 1 + raw[at]
    head, out = raw[:at], []
    while raw[at] != 0:
        tag, size = struct.unpack_from("<BI", raw, at)
        out.append((tag, raw[at + 5:at + 5 + size]))
        at += 5 + size
    assert at == len(raw) - 1
    return head, out


def payload_of(head, sections):
    return head + b"".join(struct.pack("<BI", t, len(b)) + b for t, b in sections) + b"\0"


def test_sections_unknown_optional_skipped_required_rejected():
    m = moved_mesh()
    head, secs = sections_of(raw_payload(gmz.encode(m)))
    assert [t for t, _ in secs] == [1, 2, 3]
    want = gmz.decode(container(payload_of(head, secs)))
    extra = secs + [(0x84, b"per-face corner data of a later writer")]
    got = gmz.decode(container(payload_of(head, extra)))
    assert got.colors.tobytes() == want.colors.tobytes()
    with pytest.raises(ValueError, match="unknown section 5"):
        gmz.decode(container(payload_of(head, secs + [(5, b"")])))
    with pytest.raises(ValueError, match="ends early"):   # section 4: torn edges
        gmz.decode(container(payload_of(head, secs + [(4, b"")])))
    with pytest.raises(ValueError, match="section 2 out of order or repeated"):
        gmz.decode(container(payload_of(head, [secs[0], secs[2], secs[1]])))
    with pytest.raises(ValueError, match="section 2 out of order or repeated"):
        gmz.decode(container(payload_of(head, [secs[0], secs[1], secs[1], secs[2]])))
    with pytest.raises(ValueError, match="section 3 is missing"):
        gmz.decode(container(payload_of(head, secs[:2])))
    with pytest.raises(ValueError, match="unexpected bytes after section 2"):
        gmz.decode(container(payload_of(head, [secs[0], (2, secs[1][1] + b"\0"), secs[2]])))


def test_nonzero_flags_are_rejected(good):
    raw = raw_payload(good)
    frame = zstandard.ZstdCompressor(level=3).compress(raw)
    head = struct.pack("<8sHHII", gmz.MAGIC, gmz.VERSION, 1, len(raw), len(frame)) + frame
    with pytest.raises(ValueError, match="corrupt header"):
        gmz.decode(head + struct.pack("<I", zlib.crc32(head)))


def test_file_loss_is_checked():
    for bad in (-0.1, float("nan"), float("inf"), "0.1"):
        with pytest.raises(ValueError, match="file_loss"):
            gmz.quantise(moved_mesh(), file_loss=bad)
    with pytest.raises(ValueError, match="does not match the mesh"):
        gmz.quantise(moved_mesh(), np.zeros((30, 40, 1)))


# ----------------------------------------------------------------------
# Edge cases: header fields behind a valid checksum, large and unusual meshes.


def with_header(data, reserved=0, raw_size=None):
    """``data`` with its header's reserved and raw size fields replaced, checksum fixed."""
    magic, version, _, size, comp = struct.unpack_from("<8sHHII", data)
    head = struct.pack("<8sHHII", magic, version, reserved,
                       size if raw_size is None else raw_size, comp) + data[20:-4]
    return head + struct.pack("<I", zlib.crc32(head))


def test_reserved_or_oversized_header_fields_are_a_corrupt_header(good):
    assert gmz.decode(with_header(good)).n_nodes == 21  # the helper itself keeps the file
    for bad in (with_header(good, reserved=1), with_header(good, reserved=0x8000),
                with_header(good, raw_size=2 ** 31 + 1), with_header(good, raw_size=2 ** 32 - 1)):
        with pytest.raises(ValueError, match="^corrupt header$"):
            gmz.decode(bad)


def unusual(m, channels, colors, interpolant="cmv"):
    return GradientMesh(m.positions, m.faces, width=m.width, height=m.height, channels=channels,
                        colors=colors, gradients=np.repeat(m.gradients[:, :1], len(channels), 1)
                        * np.arange(1, len(channels) + 1)[None, :, None],
                        interpolant=interpolant)


def round_trip_cases():
    m = moved_mesh()
    rng = np.random.default_rng(4)
    convex = GradientMesh.regular(40, 30, 3, 4, ("R", "G", "B"))
    convex.colors[:] = rng.uniform(0, 1, convex.colors.shape)
    convex.gradients[:] = rng.normal(scale=0.01, size=convex.gradients.shape)
    return {
        "hdr-negative": unusual(m, ("R", "G", "B"), m.colors * 40 - 15),
        "gray": unusual(m, ("Y",), m.colors[:, :1]),
        "gray-alpha": unusual(m, ("Y", "A"), m.colors[:, :2]),
        "rgba": unusual(m, ("R", "G", "B", "A"), np.column_stack([m.colors, m.colors[:, 0]])),
        "mv": unusual(m, ("R", "G", "B"), m.colors, "mv"),
        "wachspress": unusual(convex, ("R", "G", "B"), convex.colors, "wachspress"),
    }


@pytest.mark.parametrize("name", ["hdr-negative", "gray", "gray-alpha", "rgba", "mv",
                                  "wachspress"])
def test_unusual_meshes_round_trip(name):
    m = round_trip_cases()[name]
    e = gmz.decode(gmz.encode(m, exact=True))
    plan = gmz.quantise(m)
    q = gmz.decode(gmz.encode(m, plan=plan))
    for back in (e, q):
        assert back.channels == m.channels and back.interpolant == m.interpolant
        assert [f.tolist() for f in back.faces] == [f.tolist() for f in m.faces]
    for attr in ("positions", "colors", "gradients"):
        assert getattr(e, attr).tobytes() == getattr(m, attr).tobytes(), attr
    assert np.abs(q.positions - m.positions).max() <= 2.0 ** -plan.position_bits / 2
    assert np.abs(q.colors - m.colors).max() <= plan.color_step / 2 * (1 + 1e-9)
    bound = gmz.GRADIENT_RATIO * plan.color_step / (2 * face_radius(m))
    assert np.all(np.abs(q.gradients - m.gradients) <= bound[:, None, None] * (1 + 1e-9))
    assert not np.array_equal(q.colors, m.colors)  # quantised, not stored exactly


def test_a_mesh_of_more_than_65536_nodes_round_trips():
    m = GradientMesh.regular(520, 130, 130, 520, ("Y",))  # 131 * 521 = 68251 nodes
    rng = np.random.default_rng(5)
    m.colors[:] = rng.uniform(0, 1, m.colors.shape)
    m.gradients[:] = rng.normal(scale=0.01, size=m.gradients.shape)
    assert m.n_nodes > 65536
    plan = gmz.quantise(m)
    q = gmz.decode(gmz.encode(m, plan=plan))
    assert np.array_equal(q.positions, m.positions)
    assert all(np.array_equal(a, b) for a, b in zip(q.faces, m.faces))
    assert len(q.faces) == len(m.faces)
    assert np.abs(q.colors - m.colors).max() <= plan.color_step / 2 * (1 + 1e-9)


def test_a_huge_gradient_takes_the_exact_path():
    m = moved_mesh()
    m.gradients[5, 1, 0] = 1e20  # its code would need far more than 40 bits
    plan = gmz.quantise(m)
    q = gmz.decode(gmz.encode(m, plan=plan))
    assert q.gradients.tobytes() == m.gradients.tobytes()
    assert q.colors.tobytes() == m.colors.tobytes()  # the whole value block is exact
    assert plan.color_step is None
    # Across a gradient of 1e20 any rounding of a position shows: they stay exact too.
    assert plan.position_bits is None and q.positions.tobytes() == m.positions.tobytes()


def raised_by_gradmesh(exc):
    """Whether the innermost frame of ``exc``'s traceback is in the gradmesh package (its own
    message), not in numpy, struct or zstandard."""
    tb = exc.__traceback__
    while tb.tb_next is not None:
        tb = tb.tb_next
    return f"{os.sep}gradmesh{os.sep}" in tb.tb_frame.f_code.co_filename


@pytest.mark.parametrize("exact", [False, True], ids=["quantised", "exact"])
def test_every_payload_bit_flip_reaches_the_payload_parser(monkeypatch, exact):
    raw = bytearray(raw_payload(gmz.encode(moved_mesh(), exact=exact)))
    calls = []
    real = gmz._decode_payload
    monkeypatch.setattr(gmz, "_decode_payload",
                        lambda r, version: calls.append(1) or real(r, version))
    # 500 single-bit flips spread over the payload (every byte of a short one).
    rng = np.random.default_rng(8)
    flips = [(i, int(rng.integers(8))) for i in np.linspace(0, len(raw) - 1, 500).astype(int)]
    errors = meshes = 0
    for i, bit in flips:
        raw[i] ^= 1 << bit
        try:
            back = gmz.decode(container(bytes(raw)))
            assert np.isfinite(back.colors).all() and np.isfinite(back.gradients).all()
            meshes += 1
        except ValueError as exc:  # anything else escapes and fails the test
            assert "\n" not in str(exc) and str(exc), exc
            assert raised_by_gradmesh(exc), f"{type(exc).__name__} from a library: {exc}"
            errors += 1
        raw[i] ^= 1 << bit
    assert len(calls) == len(flips) == errors + meshes
    assert errors > 50 and meshes > 50  # flips in the values still decode


@pytest.mark.parametrize("seed", range(20))
def test_step_search_finds_the_coarsest_passing_step(seed):
    """Against brute force, on monotone losses the model fits (4^x, the
    quantisation noise) and does not (a staircase and a power of 1.3)."""
    rng = np.random.default_rng(seed)
    edge = rng.uniform(-11.0, 5.0)
    budget = 0.1
    shapes = [lambda x: budget * 4.0 ** (x - edge),
              lambda x: budget * (1.5 + np.floor(x - edge)) if x > edge else budget * 0.5,
              lambda x: budget * 1.3 ** (x - edge)]
    for shape in shapes:
        calls = []

        def loss(x):
            calls.append(x)
            return shape(x)

        x, value = gmz._coarsest(loss, -12.0, 6.0, 0.0, 0.02, budget)
        assert value == shape(x) <= budget
        assert x <= edge + 1e-12 and edge - x <= 0.02 + 1e-12
        assert len(calls) <= 40
    # Integers: exactly the brute-force answer.
    k = int(rng.integers(-20, 0))
    x, _ = gmz._coarsest(lambda x: budget * 4.0 ** (x - k - 0.5), -20.0, -1.0, -3.0, 1.0, budget)
    assert x == k
    assert gmz._coarsest(lambda x: 2 * budget, -20.0, -1.0, -3.0, 1.0, budget) == (None, None)
    assert gmz._coarsest(lambda x: 0.0, -12.0, 6.0, 0.0, 0.02, budget)[0] == 6.0


def test_step_search_needs_few_renders_on_the_noise_model():
    calls = []
    gmz._coarsest(lambda x: calls.append(x) or 0.1 * 4.0 ** (x - 1.37), -12.0, 6.0, 0.0, 0.02, 0.1)
    assert len(calls) <= 5   # a bisection to the same tolerance takes 11
