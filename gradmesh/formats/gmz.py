"""The compact binary mesh file (``.gmz``, version 1).

A ``.gmz`` file holds the same mesh as the JSON format in about a tenth of a
JSON file's gzipped size: colours and gradients are quantised with steps
derived from an error budget in 8-bit units, positions are integer lattice
coordinates with a fixed-point fraction, face loops are delta coded, and the
whole is compressed with zstandard.  ``exact=True`` stores float64 values
losslessly instead.  The layout is specified in ``docs/mesh-format.md``.

Error budget of the quantised encoding, per channel and pixel of a render
(8-bit units, values in [0, 1] = 0..255):

- colours: step ``COLOR_STEP`` = 2^-11 (1/8 level), error <= 1/16 level
  times the sum of the value weights' magnitudes;
- gradients: per node a power-of-two step ``<= COLOR_STEP / r``, with r the
  largest bounding-box diagonal of the node's faces, so a gradient error
  moves a colour anywhere in those faces by at most about one step;
- positions: the mesh's own lattice (exact for lattice nodes) refined by
  ``frac_bits`` so that off-lattice nodes move by at most 1/1024 px.

``benchmarks/bench_export.py`` measures the resulting render error.

Functions
---------
encode, decode
    Mesh to bytes and back.
write, read
    The same through files (atomic write; ``read`` names the file in errors).
"""

from __future__ import annotations

import math
import os
import struct
import zlib

import numpy as np

from .._atomic import atomic_write
from ..mesh import GradientMesh
from ..names import INTERPOLANTS

__all__ = ["MAGIC", "VERSION", "COLOR_STEP", "POSITION_STEP", "encode", "decode", "write", "read"]

MAGIC = b"\x89GMZ\r\n\x1a\n"
VERSION = 1
# magic, version u16, reserved u16, raw payload size u32, compressed size u32
_HEADER = struct.Struct("<8sHHII")
_CRC = struct.Struct("<I")
_MAX_RAW = 1 << 31
ZSTD_LEVEL = 19

COLOR_STEP = 2.0 ** -11
POSITION_STEP = 1.0 / 1024
_MAX_CODE = 2 ** 50          # larger integer codes: store float64 instead
_MAX_LATTICE = 1 << 20

_MODE_QUANTISED, _MODE_EXACT = 0, 1


# ----------------------------------------------------------------------
# Integer streams: u8 byte width, u32 count, then the bytes of all values
# plane by plane (all low bytes first), which zstd compresses far better
# than interleaved words.

def _zigzag(v: np.ndarray) -> np.ndarray:
    v = v.astype(np.int64)
    return ((v << 1) ^ (v >> 63)).view(np.uint64)


def _unzigzag(u: np.ndarray) -> np.ndarray:
    return ((u >> np.uint64(1)) ^ (np.uint64(0) - (u & np.uint64(1)))).view(np.int64)


def _put_words(out: list, u: np.ndarray) -> None:
    u = np.ascontiguousarray(u, dtype="<u8").ravel()
    top = int(u.max()) if u.size else 0
    width = next(w for w in (1, 2, 4, 8) if top < 1 << (8 * w))
    planes = u.view(np.uint8).reshape(-1, 8)[:, :width]
    out.append(struct.pack("<BI", width, u.size))
    out.append(np.ascontiguousarray(planes.T).tobytes())


def _put_ints(out: list, v: np.ndarray) -> None:
    _put_words(out, _zigzag(np.asarray(v).ravel()))


def _put_floats(out: list, v: np.ndarray) -> None:
    _put_words(out, np.ascontiguousarray(v, dtype="<f8").ravel().view(np.uint64))


class _Reader:
    """Cursor over the decompressed payload; every overrun is a clear error."""

    def __init__(self, data: bytes):
        self.data, self.pos = data, 0

    def take(self, n: int) -> bytes:
        if n < 0 or self.pos + n > len(self.data):
            raise ValueError("corrupt payload: it ends early")
        chunk = self.data[self.pos:self.pos + n]
        self.pos += n
        return chunk

    def unpack(self, fmt: str) -> tuple:
        s = struct.Struct("<" + fmt)
        return s.unpack(self.take(s.size))

    def words(self, count: int, what: str) -> np.ndarray:
        width, n = self.unpack("BI")
        if width not in (1, 2, 4, 8) or n != count:
            raise ValueError(f"corrupt payload: {what} stream has {n} values of {width} bytes, "
                             f"expected {count}")
        planes = np.frombuffer(self.take(width * n), np.uint8).reshape(width, n)
        full = np.zeros((n, 8), np.uint8)
        full[:, :width] = planes.T
        return full.view("<u8").ravel().astype(np.uint64)

    def ints(self, count: int, what: str) -> np.ndarray:
        return _unzigzag(self.words(count, what))

    def floats(self, count: int, what: str) -> np.ndarray:
        return self.words(count, what).view("<f8").astype(np.float64)


# ----------------------------------------------------------------------
# Faces: loop lengths, then each loop's first node as a delta from the
# previous loop's first node and every other node as a delta from its
# predecessor in the loop.

def _face_deltas(mesh: GradientMesh) -> tuple[np.ndarray, np.ndarray]:
    flat, offsets = mesh.flat_faces()
    starts = offsets[:-1]
    prev = np.concatenate([[0], flat[:-1]])
    prev[starts] = np.concatenate([[0], flat[starts[:-1]]])
    return np.diff(offsets), flat - prev


def _faces_from_deltas(lengths: np.ndarray, deltas: np.ndarray) -> list[np.ndarray]:
    offsets = np.concatenate([[0], np.cumsum(lengths)])
    starts = offsets[:-1]
    x = deltas.copy()
    x[starts] = np.cumsum(deltas[starts])
    total = np.cumsum(x)
    flat = total - np.repeat(total[starts] - x[starts], lengths)
    return np.split(flat, offsets[1:-1])


# ----------------------------------------------------------------------
# Positions on a lattice: x = W * u / (n * 2^F) for an integer u, computed
# in that order, reproduces a node of an n-column regular grid (placed at
# W * j / n, see GradientMesh.regular) bit for bit when u = j * 2^F.

def _lattice_divisions(values: np.ndarray, size: int) -> int:
    """The lattice (divisions of [0, size]) that holds the most values exactly."""
    xs = np.unique(values)
    gaps = np.diff(xs)
    candidates = {size}
    if gaps.size:
        for gap in (gaps.min(), np.median(gaps)):
            candidates.add(int(round(size / gap)))
    best, best_hits = size, -1
    for n in sorted(c for c in candidates if 1 <= c <= _MAX_LATTICE):
        hits = int(np.count_nonzero(size * np.round(values * n / size) / n == values))
        if hits > best_hits:
            best, best_hits = n, hits
    return best


def _frac_bits(size: int, n: int) -> int:
    return max(0, math.ceil(math.log2(size / (n * POSITION_STEP))))


def _quantise_positions(mesh: GradientMesh):
    """``(divisions, frac_bits, codes)`` per axis; codes ``(N,)`` int64."""
    out = []
    for axis, size in ((0, mesh.width), (1, mesh.height)):
        v = mesh.positions[:, axis]
        n = _lattice_divisions(v, size)
        f = _frac_bits(size, n)
        out.append((n, f, np.round(v * (n * 2 ** f) / size).astype(np.int64)))
    return out


def _positions_from_codes(size: int, n: int, f: int, u: np.ndarray) -> np.ndarray:
    return (size * u).astype(np.float64) / float(n * 2 ** f)


def _gradient_exponents(mesh: GradientMesh) -> np.ndarray:
    """Per node the exponent e of its gradient step 2^e <= COLOR_STEP / r."""
    flat, offsets = mesh.flat_faces()
    p = mesh.positions[flat]
    lo = np.minimum.reduceat(p, offsets[:-1], axis=0)
    hi = np.maximum.reduceat(p, offsets[:-1], axis=0)
    diag = np.hypot(*(hi - lo).T)
    r = np.zeros(mesh.n_nodes)
    np.maximum.at(r, flat, np.repeat(diag, np.diff(offsets)))
    return np.floor(np.log2(COLOR_STEP / r)).astype(np.int64)


# ----------------------------------------------------------------------

def encode(mesh: GradientMesh, exact: bool = False) -> bytes:
    """The ``.gmz`` bytes of a mesh.

    Parameters
    ----------
    mesh : GradientMesh
    exact : bool, optional
        Store positions, colours and gradients as float64 (lossless).  By
        default they are quantised (see the module docstring); positions fall
        back to float64 if their quantised values would not form a valid
        mesh, colours and gradients if their codes would not fit in 50 bits.

    Returns
    -------
    bytes
        Deterministic: the same mesh gives the same bytes.
    """
    import zstandard

    payload = [struct.pack("<IIIIBB", mesh.width, mesh.height, mesh.n_nodes, mesh.n_faces,
                           mesh.n_channels, INTERPOLANTS.index(mesh.interpolant))]
    for name in mesh.channels:
        raw = name.encode("utf-8")
        if len(raw) > 255:
            raise ValueError(f"channel name {name[:20]!r}... is longer than 255 bytes")
        payload.append(struct.pack("<B", len(raw)) + raw)
    lengths, deltas = _face_deltas(mesh)
    _put_words(payload, lengths)
    _put_ints(payload, deltas)
    payload.append(_encode_positions(mesh, exact))
    payload.append(_encode_values(mesh, exact))
    raw = b"".join(payload)
    frame = zstandard.ZstdCompressor(level=ZSTD_LEVEL).compress(raw)
    head = _HEADER.pack(MAGIC, VERSION, 0, len(raw), len(frame)) + frame
    return head + _CRC.pack(zlib.crc32(head))


def _encode_positions(mesh: GradientMesh, exact: bool) -> bytes:
    out = []
    if not exact:
        axes = _quantise_positions(mesh)
        decoded = np.column_stack([_positions_from_codes(s, n, f, u) for s, (n, f, u)
                                   in zip((mesh.width, mesh.height), axes)])
        if not np.array_equal(decoded, mesh.positions):
            try:
                GradientMesh(decoded, mesh.faces, width=mesh.width, height=mesh.height,
                             channels=mesh.channels, interpolant=mesh.interpolant)
            except ValueError:
                exact = True   # rounding would fold or overlap a face
    if exact:
        out.append(struct.pack("<B", _MODE_EXACT))
        _put_floats(out, mesh.positions)
        return b"".join(out)
    out.append(struct.pack("<B", _MODE_QUANTISED))
    for n, f, u in axes:
        out.append(struct.pack("<IB", n, f))
        _put_ints(out, np.diff(u >> f, prepend=0))     # lattice steps
        _put_words(out, u & ((1 << f) - 1))            # fractions (zero on the lattice)
    return b"".join(out)


def _encode_values(mesh: GradientMesh, exact: bool) -> bytes:
    out = []
    if not exact:
        lo = mesh.colors.min(axis=0)
        ccodes = np.round((mesh.colors - lo) / COLOR_STEP)
        expo = _gradient_exponents(mesh)
        gcodes = np.round(mesh.gradients / np.exp2(expo)[:, None, None])
        exact = max(np.abs(ccodes).max(), np.abs(gcodes).max()) > _MAX_CODE
    if exact:
        out.append(struct.pack("<B", _MODE_EXACT))
        _put_floats(out, mesh.colors)
        _put_floats(out, mesh.gradients)
        return b"".join(out)
    out.append(struct.pack("<Bd", _MODE_QUANTISED, COLOR_STEP))
    out.append(np.ascontiguousarray(lo, dtype="<f8").tobytes())
    _put_ints(out, np.diff(ccodes.astype(np.int64), axis=0, prepend=0))
    _put_ints(out, np.diff(expo, prepend=0))
    _put_ints(out, gcodes.astype(np.int64))
    return b"".join(out)


def decode(data: bytes) -> GradientMesh:
    """Read ``.gmz`` bytes into a validated mesh.

    Raises
    ------
    ValueError
        One line naming the problem: too short or truncated, not a ``.gmz``
        file, an unknown version, a checksum mismatch (corruption), a
        malformed payload, or an invalid mesh (the rules of the JSON loader,
        :meth:`GradientMesh.validate`).
    """
    import zstandard

    data = bytes(data)
    if len(data) < _HEADER.size + _CRC.size:
        raise ValueError(f"truncated: {len(data)} bytes, a .gmz file has at least "
                         f"{_HEADER.size + _CRC.size}")
    magic, version, reserved, raw_size, comp_size = _HEADER.unpack_from(data)
    if magic != MAGIC:
        raise ValueError("not a .gmz file (wrong magic bytes)")
    if version != VERSION:
        raise ValueError(f"unsupported .gmz version {version}; this reader knows version "
                         f"{VERSION}")
    expected = _HEADER.size + comp_size + _CRC.size
    if len(data) != expected:
        what = "truncated" if len(data) < expected else "trailing bytes"
        raise ValueError(f"{what}: the header gives {expected} bytes, the file has {len(data)}")
    (crc,) = _CRC.unpack_from(data, expected - _CRC.size)
    if zlib.crc32(data[:expected - _CRC.size]) != crc:
        raise ValueError("checksum mismatch: the file is corrupted")
    if reserved != 0 or raw_size > _MAX_RAW:
        raise ValueError("corrupt header")
    try:
        raw = zstandard.ZstdDecompressor().decompress(data[_HEADER.size:expected - _CRC.size],
                                                      max_output_size=raw_size)
    except zstandard.ZstdError as exc:
        raise ValueError(f"corrupt compressed data: {exc}") from None
    if len(raw) != raw_size:
        raise ValueError("corrupt compressed data: wrong decompressed size")
    return _decode_payload(_Reader(raw))


def _decode_payload(r: _Reader) -> GradientMesh:
    width, height, n, n_faces, k, interp = r.unpack("IIIIBB")
    if interp >= len(INTERPOLANTS):
        raise ValueError(f"corrupt payload: interpolant code {interp}")
    try:
        channels = [r.take(r.unpack("B")[0]).decode("utf-8") for _ in range(k)]
    except UnicodeDecodeError:
        raise ValueError("corrupt payload: a channel name is not UTF-8") from None
    lengths = r.words(n_faces, "face length").astype(np.int64)
    short = np.flatnonzero(lengths < 3)
    if short.size:  # the constructor's message, before the loops are split
        raise ValueError(f"face {short[0]}: has {lengths[short[0]]} nodes, needs at least 3")
    corners = int(lengths.sum()) if n_faces else 0
    faces = _faces_from_deltas(lengths, r.ints(corners, "face node"))
    positions = _decode_positions(r, width, height, n)
    colors, gradients = _decode_values(r, n, k)
    if r.pos != len(r.data):
        raise ValueError("corrupt payload: unexpected bytes after the mesh")
    return GradientMesh(positions, faces, width=width, height=height, channels=channels,
                        colors=colors, gradients=gradients, interpolant=INTERPOLANTS[interp])


def _decode_positions(r: _Reader, width: int, height: int, n: int) -> np.ndarray:
    (mode,) = r.unpack("B")
    if mode == _MODE_EXACT:
        return r.floats(2 * n, "position").reshape(n, 2)
    if mode != _MODE_QUANTISED:
        raise ValueError(f"corrupt payload: position mode {mode}")
    axes = []
    for size, what in ((width, "x"), (height, "y")):
        div, f = r.unpack("IB")
        if not (1 <= div <= _MAX_LATTICE and f <= 40):
            raise ValueError(f"corrupt payload: {what} lattice {div} x 2^{f}")
        steps = np.cumsum(r.ints(n, f"{what} lattice"))
        frac = r.words(n, f"{what} fraction").astype(np.int64)
        axes.append(_positions_from_codes(size, div, f, (steps << f) + frac))
    return np.column_stack(axes) if n else np.zeros((0, 2))


def _decode_values(r: _Reader, n: int, k: int) -> tuple[np.ndarray, np.ndarray]:
    (mode,) = r.unpack("B")
    if mode == _MODE_EXACT:
        return (r.floats(n * k, "colour").reshape(n, k),
                r.floats(n * k * 2, "gradient").reshape(n, k, 2))
    if mode != _MODE_QUANTISED:
        raise ValueError(f"corrupt payload: value mode {mode}")
    (step,) = r.unpack("d")
    lo = np.frombuffer(r.take(8 * k), "<f8").astype(np.float64)
    colors = lo + np.cumsum(r.ints(n * k, "colour").reshape(n, k), axis=0) * step
    expo = np.cumsum(r.ints(n, "gradient step"))
    if expo.size and (expo.min() < -1000 or expo.max() > 1000):
        raise ValueError("corrupt payload: gradient step out of range")
    gradients = r.ints(n * k * 2, "gradient").reshape(n, k, 2) * np.exp2(expo)[:, None, None]
    return colors, gradients


def write(mesh: GradientMesh, path: str | os.PathLike, exact: bool = False) -> int:
    """Write ``encode(mesh, exact)`` to ``path`` atomically; return the byte count."""
    data = encode(mesh, exact)
    with atomic_write(path, "wb") as f:
        f.write(data)
    return len(data)


def read(path: str | os.PathLike) -> GradientMesh:
    """Load and validate a ``.gmz`` file.

    Raises
    ------
    ValueError
        ``"cannot load gradient mesh '<path>': <problem>"``, see :func:`decode`.
    """
    path = os.fspath(path)
    try:
        with open(path, "rb") as f:
            return decode(f.read())
    except (OSError, ValueError) as exc:
        reason = str(exc)
    raise ValueError(f"cannot load gradient mesh {path!r}: {reason}") from None
