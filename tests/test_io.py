"""Tests for gradmesh.io (image files) and gradmesh._atomic (atomic writes)."""

import os
import re
import struct
import time
import zlib

import numpy as np
import OpenImageIO as oiio
import pytest

import gradmesh.io as gio
from gradmesh._atomic import _create_sibling, atomic_path, atomic_write, remove_stale
from gradmesh.io import read_image, write_image

RNG_SEED = 20240611


def levels(shape, maxval, seed=RNG_SEED):
    """Random integer levels 0..maxval, including both extremes."""
    q = np.random.default_rng(seed).integers(0, maxval + 1, size=shape)
    q.flat[0], q.flat[-1] = 0, maxval
    return q


def oiio_write(path, data, channels):
    """Write raw data with OpenImageIO directly, bypassing write_image's checks."""
    out = oiio.ImageOutput.create(str(path))
    spec = oiio.ImageSpec(data.shape[1], data.shape[0], data.shape[2], "float")
    spec.channelnames = channels
    assert out.open(str(path), spec) and out.write_image(data), out.geterror()
    out.close()


def png_chunk(kind, data):
    return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))


# A well-formed PNG stream whose header declares a 0 x 4 RGB image.
ZERO_WIDTH_PNG = (b"\x89PNG\r\n\x1a\n"
                  + png_chunk(b"IHDR", struct.pack(">IIBBBBB", 0, 4, 8, 2, 0, 0, 0))
                  + png_chunk(b"IEND", b""))


def read_error(path):
    return re.escape(f"cannot read image {str(path)!r}: ")


# ----------------------------------------------------------------------
# Round trips with exact expected values


@pytest.mark.parametrize("ext, bits", [("png", 8), ("png", 16), ("tif", 8), ("tif", 16)])
def test_integer_round_trip_is_exact(tmp_path, ext, bits):
    maxval = 2 ** bits - 1
    q = levels((6, 9, 3), maxval)
    path = tmp_path / f"x.{ext}"
    write_image(path, q / maxval, bits=bits)
    img = read_image(path)
    assert img.pixels.dtype == np.float32 and img.pixels.shape == (6, 9, 3)
    np.testing.assert_array_equal(img.pixels, q.astype(np.float32) / np.float32(maxval))
    assert (img.channels, img.bits, img.path) == (("R", "G", "B"), bits, str(path))
    assert (img.height, img.width) == (6, 9)


def test_png_stores_clipped_rounded_levels(tmp_path):
    path = tmp_path / "clip.png"
    # 127.5 rounds half to even -> 128; 0.2 / 255 -> 0; out-of-range values clip.
    write_image(path, np.array([[-0.3, 1.7, 127.5 / 255, 0.2 / 255, 0.6 / 255]]), bits=8)
    inp = oiio.ImageInput.open(str(path))
    raw = inp.read_image("uint8")
    inp.close()
    assert raw.ravel().tolist() == [0, 255, 128, 0, 1]


@pytest.mark.parametrize("ext", ["exr", "tif"])
def test_float_round_trip_is_exact(tmp_path, ext):
    # HDR values, negatives and tiny numbers survive unclipped.
    pixels = np.random.default_rng(RNG_SEED).normal(scale=3.0, size=(5, 4, 3)).astype(np.float32)
    pixels[0, 0] = [1e-30, 65504.0 * 4, -0.0]
    path = tmp_path / f"f.{ext}"
    write_image(path, pixels, bits=32)
    img = read_image(path)
    np.testing.assert_array_equal(img.pixels, pixels)
    assert (img.channels, img.bits) == (("R", "G", "B"), 32)


def test_exr_is_float_whatever_bits_says(tmp_path):
    path = tmp_path / "f.exr"
    write_image(path, np.full((2, 2, 3), 2.5))
    assert read_image(path).bits == 32
    assert read_image(path).pixels.max() == 2.5


def test_gray_round_trip(tmp_path):
    q = levels((7, 5), 255)
    path = tmp_path / "g.png"
    write_image(path, q / 255.0)          # (H, W) is accepted as gray
    img = read_image(path)
    assert img.channels == ("Y",) and img.pixels.shape == (7, 5, 1)
    np.testing.assert_array_equal(img.pixels[..., 0], q.astype(np.float32) / np.float32(255))


@pytest.mark.parametrize("ext, bits", [("png", 8), ("png", 16), ("tif", 16), ("tif", 32)])
def test_alpha_stays_unassociated(tmp_path, ext, bits):
    # Colour under partial and zero alpha: premultiplying on read or
    # un-premultiplying on write would change it.  Levels of 8 bits, which
    # 16 bits store exactly as level * 257.
    q = np.array([[[200, 100, 50, 128], [10, 20, 30, 0]],
                  [[255, 255, 255, 1], [0, 7, 9, 255]]])
    path = tmp_path / f"a.{ext}"
    write_image(path, q / 255, bits=bits)
    img = read_image(path)
    assert img.channels == ("R", "G", "B", "A")
    expected = (q / 255).astype(np.float32) if bits == 32 else \
        (q * 257).astype(np.float32) / np.float32(65535) if bits == 16 else \
        q.astype(np.float32) / np.float32(255)
    np.testing.assert_array_equal(img.pixels, expected)


def test_gray_alpha_round_trip(tmp_path):
    q = np.array([[[200, 128], [10, 0]]])
    path = tmp_path / "ga.png"
    write_image(path, q / 255.0)
    img = read_image(path)
    assert img.channels == ("Y", "A")
    np.testing.assert_array_equal(img.pixels, q.astype(np.float32) / np.float32(255))


def test_writes_are_byte_identical(tmp_path):
    pixels = np.random.default_rng(RNG_SEED).random((8, 8, 4))
    cases = [("png", 8), ("png", 16), ("tif", 16), ("tif", 32), ("exr", 32)]
    first = {}
    for ext, bits in cases:
        write_image(tmp_path / f"{bits}.{ext}", pixels, bits=bits)
        first[ext, bits] = (tmp_path / f"{bits}.{ext}").read_bytes()
    # The TIFF and EXR writers stamp the current time, to the second, unless
    # told not to; make sure a second has passed.
    time.sleep(1.1)
    for ext, bits in cases:
        write_image(tmp_path / f"{bits}.{ext}", pixels, bits=bits)
        assert (tmp_path / f"{bits}.{ext}").read_bytes() == first[ext, bits], (ext, bits)


# ----------------------------------------------------------------------
# Writing: validation and failure


@pytest.mark.parametrize("pixels, message", [
    (np.zeros((4, 4, 3), np.uint8), r"must be a float array"),
    (np.zeros((4, 4, 5)), r"must have shape"),
    (np.zeros((0, 4, 3)), r"must have shape"),
    (np.zeros(4), r"must have shape"),
    (np.full((2, 2, 3), np.nan), r"non-finite values, first at row 0, column 0, channel 0"),
])
def test_write_rejects_bad_pixels(tmp_path, pixels, message):
    with pytest.raises(ValueError, match=message):
        write_image(tmp_path / "x.png", pixels)
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("name, bits, message", [
    ("x.png", 32, r"\.png supports bits in \(8, 16\), got 32"),
    ("x.tif", 12, r"\.tif supports bits in \(8, 16, 32\), got 12"),
    ("x.jpg", 8, r"unsupported extension '\.jpg'"),
])
def test_write_rejects_bad_format(tmp_path, name, bits, message):
    with pytest.raises(ValueError, match=message):
        write_image(tmp_path / name, np.zeros((2, 2, 3)), bits=bits)
    assert list(tmp_path.iterdir()) == []


def test_write_rejects_float32_overflow(tmp_path):
    with pytest.raises(ValueError, match=r"overflow float32"):
        write_image(tmp_path / "x.exr", np.full((2, 2, 1), 1e300), bits=32)


@pytest.mark.parametrize("exc", [KeyboardInterrupt, OSError])
def test_failed_write_leaves_no_file(tmp_path, monkeypatch, exc):
    real = gio.ImageWriter.write

    def write_then_fail(self, pixels):
        real(self, pixels)
        assert len(os.listdir(tmp_path)) == 1   # the temporary file really exists
        raise exc("interrupted")

    monkeypatch.setattr(gio.ImageWriter, "write", write_then_fail)
    with pytest.raises(exc):
        write_image(tmp_path / "new.png", np.zeros((3, 3, 3)))
    assert list(tmp_path.iterdir()) == []


def test_failed_write_keeps_old_file(tmp_path, monkeypatch):
    path = tmp_path / "old.png"
    write_image(path, np.ones((3, 3, 3)))
    before = path.read_bytes()

    def fail(*args):
        raise ValueError("disk full")

    monkeypatch.setattr(gio.ImageWriter, "write", fail)
    with pytest.raises(ValueError, match="disk full"):
        write_image(path, np.zeros((3, 3, 3)))
    assert path.read_bytes() == before
    assert [p.name for p in tmp_path.iterdir()] == ["old.png"]


# ----------------------------------------------------------------------
# Reading: errors name the file


def test_read_missing_file(tmp_path):
    path = tmp_path / "missing.png"
    with pytest.raises(ValueError, match=read_error(path) + "no such file"):
        read_image(path)


def test_read_directory(tmp_path):
    with pytest.raises(ValueError, match=read_error(tmp_path) + "not a regular file"):
        read_image(tmp_path)


@pytest.mark.parametrize("name, content", [
    ("empty.png", b""),
    ("garbage.png", b"this is not an image\n" * 20),
    ("garbage.exr", bytes(range(256)) * 4),
    ("notes.txt", b"hello"),
    ("zero.png", ZERO_WIDTH_PNG),
])
def test_read_garbage(tmp_path, name, content):
    path = tmp_path / name
    path.write_bytes(content)
    with pytest.raises(ValueError, match=read_error(path)) as info:
        read_image(path)
    assert "\n" not in str(info.value)


def test_read_truncated_png(tmp_path):
    path = tmp_path / "t.png"
    write_image(path, np.random.default_rng(RNG_SEED).random((64, 64, 3)))
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])
    with pytest.raises(ValueError, match=read_error(path)) as info:
        read_image(path)
    assert "\n" not in str(info.value)


def test_read_rejects_non_finite_floats(tmp_path):
    path = tmp_path / "nan.exr"
    data = np.zeros((3, 4, 3), np.float32)
    data[1, 2, 0] = np.nan
    data[2, 3, 1] = np.inf
    oiio_write(path, data, ("R", "G", "B"))
    with pytest.raises(ValueError, match=read_error(path)
                       + r"2 non-finite samples, first at row 1, column 2, channel 0"):
        read_image(path)


def test_read_rejects_five_channels(tmp_path):
    path = tmp_path / "five.exr"
    oiio_write(path, np.zeros((2, 2, 5), np.float32), ("R", "G", "B", "A", "Z"))
    with pytest.raises(ValueError, match=read_error(path) + r"5 channels"):
        read_image(path)


# ----------------------------------------------------------------------
# Atomic helpers


def test_atomic_write_text_and_binary(tmp_path):
    with atomic_write(tmp_path / "t.txt", "w") as f:
        f.write("héllo\n")
    assert (tmp_path / "t.txt").read_bytes() == "héllo\n".encode()
    with atomic_write(tmp_path / "b.bin") as f:
        f.write(b"\x00\x01")
    assert (tmp_path / "b.bin").read_bytes() == b"\x00\x01"
    # Permissions follow the umask like a plain open(), not mkstemp's 0o600.
    umask = os.umask(0)
    os.umask(umask)
    assert (tmp_path / "b.bin").stat().st_mode & 0o777 == 0o666 & ~umask


def test_atomic_write_interrupted(tmp_path):
    path = tmp_path / "t.txt"
    path.write_text("old")
    with pytest.raises(KeyboardInterrupt):
        with atomic_write(path, "w") as f:
            f.write("new, partial")
            raise KeyboardInterrupt
    assert path.read_text() == "old"
    assert [p.name for p in tmp_path.iterdir()] == ["t.txt"]


def test_atomic_write_rejects_non_truncating_modes(tmp_path):
    for mode in ("a", "r+", "xb", "rb"):
        with pytest.raises(ValueError, match="needs a 'w' mode"):
            with atomic_write(tmp_path / "x", mode):
                pass
    assert list(tmp_path.iterdir()) == []


def test_atomic_path_keeps_extension_and_directory(tmp_path):
    with atomic_path(tmp_path / "img.exr") as tmp:
        assert os.path.dirname(tmp) == str(tmp_path)
        assert tmp.endswith(".exr") and os.path.exists(tmp)
        with open(tmp, "w") as f:
            f.write("data")
    assert (tmp_path / "img.exr").read_text() == "data"
    assert [p.name for p in tmp_path.iterdir()] == ["img.exr"]


def test_remove_stale_deletes_only_the_temporaries_of_the_given_paths(tmp_path):
    left = [_create_sibling(str(tmp_path / n)) for n in ("a.json", "a.render.png", "b.csv")]
    keep = [".a.json.0123456789ab.tmp.png", ".a.json.0123456789a.tmp.json",
            ".c.json.0123456789ab.tmp.json",
            ".hidden", "a.json"]
    for name in keep:
        (tmp_path / name).write_text("x")
    assert remove_stale([tmp_path / "a.json", tmp_path / "a.render.png", tmp_path / "b.csv",
                         tmp_path / "missing" / "d.json"]) == 3
    assert not any(os.path.exists(p) for p in left)
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(keep)


# ----------------------------------------------------------------------
# Files from elsewhere: sample types and encoders write_image never uses


def oiio_write_typed(path, data, type_name):
    """Write ``data (H, W, k)`` with OpenImageIO in the sample type ``type_name``."""
    out = oiio.ImageOutput.create(str(path))
    spec = oiio.ImageSpec(data.shape[1], data.shape[0], data.shape[2], type_name)
    assert out.open(str(path), spec) and out.write_image(data), out.geterror()
    out.close()


def test_half_float_exr_reads_exactly(tmp_path):
    # Every kind of half: subnormal, the largest finite (65504), negative,
    # over 1 (kept: float data is not clipped) and ordinary fractions.
    halves = np.array([2.0 ** -24, 6.1e-5, 65504.0, -3.25, 1.0 / 3.0, 0.0, 7.5, 1e-3, 0.999],
                      np.float16)
    data = np.resize(halves, (3, 4, 3)).astype(np.float16)
    path = tmp_path / "half.exr"
    oiio_write_typed(path, data, "half")
    img = read_image(path)
    assert img.bits == 32 and img.channels == ("R", "G", "B")
    np.testing.assert_array_equal(img.pixels, data.astype(np.float32))


@pytest.mark.parametrize("bits", [8, 16])
def test_every_level_survives_read_and_write(tmp_path, bits):
    # read_image gives float32(q / maxval); writing that back must store q
    # for every level, not q - 1 or q + 1 from float32 rounding.
    maxval = 2 ** bits - 1
    q = np.arange(maxval + 1).reshape(-1, 256)
    raw = tmp_path / "raw.png"
    oiio_write_typed(raw, q.astype(f"uint{bits}")[:, :, None], f"uint{bits}")
    pixels = read_image(raw).pixels
    np.testing.assert_array_equal(pixels[:, :, 0], q.astype(np.float32) / np.float32(maxval))
    again = tmp_path / "again.png"
    write_image(again, pixels, bits=bits)
    inp = oiio.ImageInput.open(str(again))
    stored = inp.read_image(f"uint{bits}")
    inp.close()
    np.testing.assert_array_equal(stored[:, :, 0], q)


def test_png16_stores_clipped_nearest_levels(tmp_path):
    # 0.5 * 65535 = 32767.5 exactly, which rounds to the even 32768; 1000.5
    # levels plus or minus a hair go to the nearer level; out of range clips.
    values = np.array([[-0.3, 1.7, 0.5, (1000.5 - 1e-6) / 65535, (1000.5 + 1e-6) / 65535,
                        0.49 / 65535, 0.51 / 65535, (65534.5 - 1e-6) / 65535]])
    path = tmp_path / "r16.png"
    write_image(path, values, bits=16)
    inp = oiio.ImageInput.open(str(path))
    raw = inp.read_image("uint16")
    inp.close()
    assert raw.ravel().tolist() == [0, 65535, 32768, 1000, 1001, 0, 1, 65534]


@pytest.mark.parametrize("type_name", ["int8", "int16"])
def test_read_rejects_signed_integer_samples(tmp_path, type_name):
    # Signed samples have no agreed mapping to [0, 1]: refused, not guessed.
    path = tmp_path / f"{type_name}.tif"
    oiio_write_typed(path, np.zeros((2, 3, 3), type_name), type_name)
    with pytest.raises(ValueError, match=read_error(path) + rf"unsupported sample type {type_name}"):
        read_image(path)


def test_read_rejects_32_bit_integer_samples(tmp_path):
    pil = pytest.importorskip("PIL.Image")
    path = tmp_path / "int32.tif"
    pil.fromarray(np.arange(12, dtype=np.int32).reshape(3, 4) * 1000, mode="I").save(path)
    with pytest.raises(ValueError, match=read_error(path) + r"unsupported sample type"):
        read_image(path)


@pytest.mark.parametrize("dtype", [np.int16, np.uint16, np.int64, np.bool_])
def test_write_rejects_integer_and_boolean_pixels(tmp_path, dtype):
    with pytest.raises(ValueError, match=r"must be a float array"):
        write_image(tmp_path / "x.png", np.ones((2, 2, 3), dtype), bits=16)
    assert list(tmp_path.iterdir()) == []


def palette_png(width, height, palette, indices, alpha=None):
    """A colour-type-3 (palette) PNG, built byte by byte from the PNG spec."""
    raw = b"".join(b"\x00" + bytes(row) for row in indices)   # filter 0 per row
    chunks = [png_chunk(b"IHDR", struct.pack(">IIBBBBB", width, height, 8, 3, 0, 0, 0)),
              png_chunk(b"PLTE", bytes(np.asarray(palette, np.uint8).ravel()))]
    if alpha is not None:
        chunks.append(png_chunk(b"tRNS", bytes(alpha)))
    chunks += [png_chunk(b"IDAT", zlib.compress(raw)), png_chunk(b"IEND", b"")]
    return b"\x89PNG\r\n\x1a\n" + b"".join(chunks)


@pytest.mark.parametrize("with_alpha", [False, True])
def test_palette_png_expands_to_its_colours(tmp_path, with_alpha):
    palette = [(255, 0, 0), (0, 128, 255), (10, 20, 30)]
    indices = [[0, 1, 2], [2, 2, 1]]
    alpha = [255, 128, 0] if with_alpha else None
    path = tmp_path / "palette.png"
    path.write_bytes(palette_png(3, 2, palette, indices, alpha))
    img = read_image(path)
    levels_ = np.array(palette)[np.array(indices)]
    if with_alpha:
        levels_ = np.concatenate([levels_, np.array(alpha)[np.array(indices)][..., None]], axis=-1)
    assert img.channels == (("R", "G", "B", "A") if with_alpha else ("R", "G", "B"))
    assert img.bits == 8
    # Colour under partial and zero alpha is kept (not premultiplied).
    np.testing.assert_array_equal(img.pixels, levels_.astype(np.float32) / np.float32(255))


def jpeg_test_image():
    """Smooth ramps (JPEG keeps them to a level or two) with distinct channels."""
    yy, xx = np.mgrid[0:24, 0:32]
    return np.stack([8 * xx, 10 * yy, 255 - 5 * (xx + yy)], -1).clip(0, 255).astype(np.uint8)


def assert_levels_near(pixels, levels_):
    """8-bit ``pixels`` are exactly ``level / 255``, each level within one of
    another decoder's (which may round the inverse DCT differently)."""
    np.testing.assert_array_equal(pixels, np.round(pixels * 255).astype(np.float32) / np.float32(255))
    assert np.abs(pixels * 255 - levels_).max() <= 1.0


@pytest.mark.parametrize("gray", [False, True], ids=["rgb", "gray"])
def test_jpeg_written_by_opencv(tmp_path, gray):
    import cv2

    rgb = jpeg_test_image()
    path = tmp_path / "cv.jpg"
    assert cv2.imwrite(str(path), rgb[:, :, 0] if gray else rgb[:, :, ::-1])   # OpenCV is BGR
    img = read_image(path)
    decoded = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE if gray else cv2.IMREAD_COLOR)
    expected = decoded[:, :, None] if gray else decoded[:, :, ::-1]
    assert img.channels == (("Y",) if gray else ("R", "G", "B")) and img.bits == 8
    assert_levels_near(img.pixels, expected)
    # And close to what was encoded: channels in RGB order, not BGR.
    source = rgb[:, :, :1] if gray else rgb
    assert np.abs(img.pixels * 255 - source).mean() < 2.0


@pytest.mark.parametrize("mode", ["RGB", "L", "CMYK"])
def test_jpeg_written_by_pillow(tmp_path, mode):
    pil = pytest.importorskip("PIL.Image")
    rgb = jpeg_test_image()
    path = tmp_path / f"pil_{mode}.jpg"
    pil.fromarray(rgb).convert(mode).save(path, quality=95)
    img = read_image(path)
    # CMYK comes back as RGB (as Pillow converts it), gray as one channel.
    with pil.open(path) as f:
        expected = np.asarray(f.convert("L" if mode == "L" else "RGB"), dtype=np.float64)
    expected = expected.reshape(img.pixels.shape)
    assert img.channels == (("Y",) if mode == "L" else ("R", "G", "B"))
    assert_levels_near(img.pixels, expected)
