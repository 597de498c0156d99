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
from gradmesh._atomic import atomic_path, atomic_write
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
    real = gio._write_oiio

    def write_then_fail(tmp, *args):
        real(tmp, *args)
        assert os.path.getsize(tmp) > 0   # the temporary file really was written
        raise exc("interrupted")

    monkeypatch.setattr(gio, "_write_oiio", write_then_fail)
    with pytest.raises(exc):
        write_image(tmp_path / "new.png", np.zeros((3, 3, 3)))
    assert list(tmp_path.iterdir()) == []


def test_failed_write_keeps_old_file(tmp_path, monkeypatch):
    path = tmp_path / "old.png"
    write_image(path, np.ones((3, 3, 3)))
    before = path.read_bytes()

    def fail(*args):
        raise ValueError("disk full")

    monkeypatch.setattr(gio, "_write_oiio", fail)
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
