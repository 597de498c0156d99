"""The compact binary mesh file (``.gmz``, version 2; version 1 files still load).

A ``.gmz`` file holds the same picture as the JSON format in a small fraction
of its size.  Quantised files (the default) choose their steps by
rate-distortion: the largest steps whose decoded mesh loses at most
``file_loss`` dB of PSNR against the source image, compared with the float
mesh, or, without the image, moves the render by at most
:data:`FALLBACK_RMS` (RMS, in 1/255 of the colour unit) from the float
mesh's.  Node colours and gradients are predicted from already decoded
neighbours (the kernel in :mod:`gradmesh.formats._kernels`), positions from the
mesh's lattice with quantised offsets, face loops are delta coded, and the
residual streams, byte plane by byte plane, are compressed with zstandard.
``exact=True`` stores float64 values losslessly.  The layout is specified
once in ``docs/mesh-format.md``; ``docs/gmz.md`` has the rate-distortion
figures.

Functions
---------
quantise
    The steps a file would use and the mesh it decodes to.
encode, decode
    Mesh to bytes and back.
write, read
    The same through files (atomic write; ``read`` names the file in errors).
"""

from __future__ import annotations

import math
import os
import re
import struct
import zlib
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from .._atomic import atomic_write
from .._checks import real
from ..mesh import GradientMesh
from ..names import INTERPOLANTS

__all__ = ["MAGIC", "VERSION", "DEFAULT_FILE_LOSS", "FALLBACK_RMS", "Quantised", "quantise",
           "encode", "decode", "write", "read"]

MAGIC = b"\x89GMZ\r\n\x1a\n"
VERSION = 2
_VERSIONS = (1, 2)
# magic, version u16, flags u16 (0), raw payload size u32, compressed size u32
_HEADER = struct.Struct("<8sHHII")
_CRC = struct.Struct("<I")
_MAX_RAW = 1 << 31
ZSTD_LEVEL = 19

#: Default PSNR a file may lose against the source image, in dB.
DEFAULT_FILE_LOSS = 0.1
#: Without the source image: the largest RMS change of the render from the
#: float mesh's, in 1/255 of the colour unit (``max(1, colour range)``).
FALLBACK_RMS = 0.1
#: Share of the budget spent on positions (the rest on colours and gradients).
POSITION_SHARE = 0.3
#: A node's gradient step is at most ``GRADIENT_RATIO * colour step / r``, r
#: the largest bounding-box diagonal of its faces.
GRADIENT_RATIO = 16.0
# Colour steps tried, in 1/255 of the colour unit (log2 bounds).
_STEP_RANGE = (-12.0, 6.0)
_STEP_START = 0.0             # the first colour step tried: one 255th of the range
_STEP_TOL = 0.02              # log2 of the colour step: about 0.2 % of the bytes
_POSITION_START = -3.0        # the first position step tried: 2^-3 px
# Position steps tried: 2^-p px for p in this range.
_POSITION_BITS = (1, 20)
_MAX_CODE = 2 ** 40          # larger codes: store float64 instead
_MAX_LATTICE = 1 << 20
_MAX_SHIFT = 60
_REPAIR_BITS = 4              # extra position bits per repair of a face
_REPAIRS = 200

_MODE_QUANTISED, _MODE_EXACT = 0, 1
_SEC_END, _SEC_FACES, _SEC_POSITIONS, _SEC_VALUES, _SEC_TEARS = 0, 1, 2, 3, 4
_REQUIRED = (_SEC_FACES, _SEC_POSITIONS, _SEC_VALUES)
_SEC_OPTIONAL = 0x80          # a reader may skip an unknown section with this bit
_SECTION = struct.Struct("<BI")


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

    def done(self, what: str) -> None:
        if self.pos != len(self.data):
            raise ValueError(f"corrupt payload: unexpected bytes after {what}")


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
# The steps: rate-distortion against the source image (or the float mesh).

@dataclass(frozen=True)
class Quantised:
    """What :func:`quantise` chose.

    Attributes
    ----------
    mesh : GradientMesh
        The mesh the file decodes to, value for value.
    position_bits : int or None
        Offsets from the lattice in steps of ``2^-position_bits`` px (finer
        where a face needed it); None: float64 positions.
    color_step : float or None
        Colour step; None: float64 colours and gradients.
    loss : float
        The PSNR lost against the image (dB), or without one the RMS change
        of the render in 1/255 of the colour unit.
    """

    mesh: GradientMesh
    position_bits: int | None
    color_step: float | None
    loss: float
    _positions: tuple | None = None
    _values: tuple | None = None
    against_image: bool = True

    def summary(self) -> str:
        """One line: the steps and the loss."""
        pos = (f"positions to 2^-{self.position_bits} px" if self.position_bits is not None
               else "float64 positions")
        val = (f"colour step {self.color_step:.3g}" if self.color_step is not None
               else "float64 colours and gradients")
        loss = (f"PSNR loss {self.loss:.3f} dB against the image" if self.against_image
                else f"render moved by an RMS of {self.loss:.3f}/255 of the colour unit")
        return f"{pos}, {val}: {loss}"


def _radius(mesh: GradientMesh) -> np.ndarray:
    """Per node the largest bounding-box diagonal of its faces ``(N,)``."""
    flat, offsets = mesh.flat_faces()
    p = mesh.positions[flat]
    lo = np.minimum.reduceat(p, offsets[:-1], axis=0)
    hi = np.maximum.reduceat(p, offsets[:-1], axis=0)
    diag = np.hypot(*(hi - lo).T)
    r = np.zeros(mesh.n_nodes)
    np.maximum.at(r, flat, np.repeat(diag, np.diff(offsets)))
    return r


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


def _pow2(shift: np.ndarray) -> np.ndarray:
    return np.ldexp(1.0, -np.asarray(shift, dtype=np.int64))


def _axis_positions(size: int, n: int, j: np.ndarray, o: np.ndarray, shift: np.ndarray):
    """``size * j / n + o * 2^-shift``, in float64 in that order."""
    return (size * j.astype(np.float64)) / float(n) + o.astype(np.float64) * _pow2(shift)


def _quantise_positions(mesh: GradientMesh, bits: int):
    """Valid quantised positions at ``2^-bits`` px, with finer steps on the
    nodes of faces that rounding breaks; None if that does not converge.

    Returns ``(positions (N, 2), axes)`` with per axis ``(n, j, o, extra)``.
    """
    extra = np.zeros((mesh.n_nodes, 2), np.int64)
    lattice = [(size, _lattice_divisions(mesh.positions[:, a], size))
               for a, size in enumerate((mesh.width, mesh.height))]
    for _ in range(_REPAIRS):
        axes, cols = [], []
        for a, (size, n) in enumerate(lattice):
            v = mesh.positions[:, a]
            j = np.round(v * n / size).astype(np.int64)
            shift = bits + extra[:, a]
            o = np.round((v - (size * j.astype(np.float64)) / n) / _pow2(shift)).astype(np.int64)
            axes.append((n, j, o, extra[:, a].copy()))
            cols.append(_axis_positions(size, n, j, o, bits + extra[:, a]))
        pos = np.column_stack(cols)
        if np.array_equal(pos, mesh.positions):
            return pos, axes
        try:
            GradientMesh(pos, mesh.faces, width=mesh.width, height=mesh.height,
                         channels=mesh.channels, interpolant=mesh.interpolant)
            return pos, axes
        except ValueError as exc:
            hit = re.match(r"face (\d+):", str(exc))
            if hit is None:
                return None
            nodes = mesh.faces[int(hit.group(1))]
            grow = (pos[nodes] != mesh.positions[nodes]) & (bits + extra[nodes] < _MAX_SHIFT)
            if not grow.any():
                return None
            extra[nodes] += _REPAIR_BITS * grow
    return None


def _gradient_exponents(mesh: GradientMesh) -> np.ndarray:
    """Per node e with ``2^e <= 1 / r`` (r: :func:`_radius`)."""
    return np.floor(-np.log2(_radius(mesh))).astype(np.int64)


class _Codes(NamedTuple):
    """Integer codes of the node colours and gradients, and of the corner
    overrides' (a gradient on its node's step)."""
    colors: np.ndarray
    gradients: np.ndarray
    gstep: np.ndarray
    corner_colors: np.ndarray
    corner_gradients: np.ndarray

    def mesh(self, placed: GradientMesh, step: float) -> GradientMesh:
        """A copy of ``placed`` with the values these codes decode to."""
        out = placed.copy()
        out.colors = self.colors * step
        out.gradients = self.gradients * self.gstep[:, None, None]
        out.corner_colors = self.corner_colors * step
        out.corner_gradients = self.corner_gradients * self.gstep[placed.corners[:, 1], None, None]
        return out


def _quantise_values(mesh: GradientMesh, step: float, expo: np.ndarray) -> _Codes | None:
    """Colour and gradient codes at colour step ``step``; None if too large."""
    gstep = GRADIENT_RATIO * step * np.ldexp(1.0, expo)
    codes = [np.round(mesh.colors / step), np.round(mesh.gradients / gstep[:, None, None]),
             np.round(mesh.corner_colors / step),
             np.round(mesh.corner_gradients / gstep[mesh.corners[:, 1], None, None])]
    if max(np.abs(c).max(initial=0.0) for c in codes) > _MAX_CODE:
        return None
    cc, gc, occ, ogc = (c.astype(np.int64) for c in codes)
    return _Codes(cc, gc, gstep, occ, ogc)


def _with(mesh: GradientMesh, positions) -> GradientMesh:
    """A copy of a valid mesh with other positions (checked by the caller)."""
    out = mesh.copy()
    out.positions = positions
    return out


class _Judge:
    """The loss of a candidate mesh: PSNR lost against the image (dB), or
    without one the RMS change of the render (1/255 of the colour unit)."""

    def __init__(self, mesh: GradientMesh, image, budget: float):
        from ..raster import render

        self.render = render
        self.reference = render(mesh)
        if image is not None:
            image = np.asarray(image, dtype=np.float64)
            if image.shape != self.reference.shape:
                raise ValueError(f"image of shape {image.shape} does not match the mesh "
                                 f"({mesh.height}, {mesh.width}, {mesh.n_channels})")
            self.image = image
            self.base = float(np.mean(np.square(self.reference - image)))
            self.budget = budget
        else:
            self.image = None
            span = float(np.ptp(mesh.colors)) if mesh.colors.size else 0.0
            self.unit = max(1.0, span) / 255.0
            self.budget = FALLBACK_RMS

    def loss(self, candidate: GradientMesh) -> float:
        img = self.render(candidate)
        if self.image is None:
            return math.sqrt(float(np.mean(np.square(img - self.reference)))) / self.unit
        mse = float(np.mean(np.square(img - self.image)))
        if mse == self.base:
            return 0.0
        return math.inf if self.base == 0 else 10.0 * math.log10(mse / self.base)


def _coarsest(loss, lo: float, hi: float, start: float, tol: float, budget: float):
    """The largest ``x`` in ``[lo, hi]`` with ``loss(x) <= budget``, to ``tol``.

    Returns ``(x, loss(x))``, or ``(None, None)`` if ``lo`` fails too.  With
    ``tol = 1`` only integers are tried.  Each trial is aimed at where the
    model ``log2 loss = 2 x + c`` (quantisation noise of a step ``2^x``) puts
    the budget, fitted to the nearest passing and failing trials so far,
    and kept strictly inside their bracket, so the bracket shrinks every
    time: about four trials instead of a bisection's ten.  The result is the
    largest passing trial whose next failing one lies within ``tol``.
    """
    integer = tol >= 1.0
    tried = {}
    passing = failing = None   # the bracket: largest passing, smallest failing x

    def aim(x, value):
        if value <= 0.0:   # no loss, or a gain: far coarser
            return x + 4.0
        if not math.isfinite(value):
            return x - 4.0
        return x + 0.5 * math.log2(budget / value)

    x = start
    while True:
        tried[x] = value = loss(x)
        if value <= budget:
            passing = x if passing is None else max(passing, x)
        else:
            failing = x if failing is None else min(failing, x)
        if passing is not None and (passing >= hi or (failing is not None
                                                      and failing - passing <= tol)):
            return passing, tried[passing]
        if failing is not None and failing <= lo:
            return None, None
        if passing is not None and failing is not None:
            vp, vf = tried[passing], tried[failing]
            if 0.0 < vp and math.isfinite(vf) and vf > vp:  # secant in (x, log2 loss)
                target = passing + ((failing - passing) * math.log2(budget / vp)
                                    / math.log2(vf / vp))
            else:
                target = 0.5 * (passing + failing)
            low, high = passing, failing
        elif passing is not None:
            target, low, high = aim(passing, tried[passing]), passing, None
        else:
            target, low, high = aim(failing, tried[failing]), None, failing
        target -= 0.25 * tol   # just inside the budget: the next miss then closes the bracket
        if integer:
            target = math.floor(target + 0.5)
        # Strictly inside the bracket and the range, by at least a quarter tol
        # (one step for integers), so the search always ends.
        step = 1.0 if integer else 0.25 * tol
        if low is not None:
            target = max(target, low + step)
        if high is not None:
            target = min(target, high - step)
        x = min(max(target, lo), hi)


def quantise(mesh: GradientMesh, image=None, file_loss: float = DEFAULT_FILE_LOSS) -> Quantised:
    """The steps of a quantised ``.gmz`` file and the mesh it decodes to.

    Parameters
    ----------
    mesh : GradientMesh
    image : (H, W, k) float ndarray, optional
        The source image the mesh approximates.  Steps are the largest that
        lose at most ``file_loss`` dB of PSNR against it (a share
        :data:`POSITION_SHARE` of it for positions first, then colours and
        gradients with a common step, gradients' scaled by
        :data:`GRADIENT_RATIO` over their faces' size).  Without it, the
        render may change by an RMS of :data:`FALLBACK_RMS` / 255 of the
        colour unit.  Steps that cannot meet the budget fall back to float64.
    file_loss : float, optional
        In dB, finite and >= 0.

    Returns
    -------
    Quantised
        Deterministic: every loss is measured by the (thread-count
        independent) renderer on the same arrays.
    """
    file_loss = real(file_loss, "file_loss", 0.0, unit="dB")
    judge = _Judge(mesh, image, file_loss)

    # Positions: the coarsest step whose loss fits their share.
    placements = {}

    def placed_at(x):  # x = -bits: larger is coarser
        if x not in placements:
            q = _quantise_positions(mesh, int(-x))
            placements[x] = (q, None if q is None else _with(mesh, q[0]))
        return placements[x]

    def position_loss(x):
        m = placed_at(x)[1]
        return math.inf if m is None else judge.loss(m)

    lo, hi = _POSITION_BITS
    x, pos_loss = _coarsest(position_loss, -hi, -lo, _POSITION_START, 1.0,
                            judge.budget * POSITION_SHARE)
    best_pos, placed = (None, mesh) if x is None else ((int(-x), placed_at(x)[0]), placed_at(x)[1])

    # Colours and gradients: the largest common step within the whole budget.
    expo = _gradient_exponents(mesh)
    unit = judge.unit if judge.image is None else max(1.0, float(np.ptp(mesh.colors))) / 255.0
    values = {}

    def valued_at(x):  # x = log2 of the step in units
        if x not in values:
            v = _quantise_values(mesh, unit * 2.0 ** x, expo)
            values[x] = (v, None if v is None else v.mesh(placed, unit * 2.0 ** x))
        return values[x]

    def value_loss(x):
        m = valued_at(x)[1]
        return math.inf if m is None else judge.loss(m)

    best_log, loss = _coarsest(value_loss, *_STEP_RANGE, _STEP_START, _STEP_TOL, judge.budget)
    best_val, best_mesh = (None, placed) if best_log is None else valued_at(best_log)
    if best_log is None:
        loss = pos_loss if best_pos else 0.0
    return Quantised(mesh=best_mesh, position_bits=best_pos[0] if best_pos else None,
                     color_step=unit * 2.0 ** best_log if best_val else None,
                     loss=loss,
                     _positions=best_pos[1][1] if best_pos else None,
                     _values=(best_val, expo) if best_val else None,
                     against_image=judge.image is not None)


# ----------------------------------------------------------------------
# Prediction order: the parents of node i are its edge neighbours j < i.

def _parents(faces_flat: np.ndarray, offsets: np.ndarray, n: int):
    """CSR ``(start (N + 1,), parents)`` of every node's parents, increasing."""
    a, b = faces_flat, faces_flat[GradientMesh._next(offsets)]
    key = np.unique(np.maximum(a, b) * n + np.minimum(a, b))
    child, parent = np.divmod(key, n)
    start = np.concatenate([[0], np.cumsum(np.bincount(child, minlength=n))])
    return start.astype(np.int64), parent.astype(np.int64)


def _predict(faces, n, positions, step, gradients, c, decode):
    from ._kernels import predict_colors

    flat = np.concatenate(faces)
    offsets = np.concatenate([[0], np.cumsum([len(f) for f in faces])])
    start, parents = _parents(flat, offsets, n)
    return predict_colors(start, parents, np.ascontiguousarray(positions), float(step),
                          np.ascontiguousarray(gradients), np.ascontiguousarray(c), decode)


# Channels decorrelated by subtracting a reference channel's residuals
# (photographs' channels share their texture): the reference is G when
# there is one, else the first channel.

_NO_REFERENCE = 255


def _references(residuals: np.ndarray, channels) -> np.ndarray:
    """Per channel the reference channel index, or _NO_REFERENCE; residuals ``(N, k, ...)``."""
    k = residuals.shape[1]
    ref = list(channels).index("G") if "G" in channels else 0
    out = np.full(k, _NO_REFERENCE, np.int64)
    base = np.abs(residuals[:, ref]).sum()
    for c in range(k):
        if c != ref and base and np.abs(residuals[:, c] - residuals[:, ref]).sum() < \
                np.abs(residuals[:, c]).sum():
            out[c] = ref
    return out


def _decorrelate(residuals: np.ndarray, refs: np.ndarray, sign: int) -> np.ndarray:
    out = residuals.copy()
    for c, ref in enumerate(refs):
        if ref != _NO_REFERENCE:
            out[:, c] += sign * residuals[:, ref]
    return out


def _read_references(r: _Reader, k: int, what: str) -> np.ndarray:
    refs = np.frombuffer(r.take(k), np.uint8).astype(np.int64)
    for c, ref in enumerate(refs):
        if ref != _NO_REFERENCE and (ref >= k or refs[ref] != _NO_REFERENCE):
            raise ValueError(f"corrupt payload: {what} channel {c} has reference {ref}")
    return refs


# ----------------------------------------------------------------------

def encode(mesh: GradientMesh, exact: bool = False, image=None,
           file_loss: float = DEFAULT_FILE_LOSS, plan: Quantised | None = None) -> bytes:
    """The ``.gmz`` bytes of a mesh.

    Parameters
    ----------
    mesh : GradientMesh
    exact : bool, optional
        Store positions, colours and gradients as float64 (lossless).
    image : (H, W, k) float ndarray, optional
        The source image, for the rate-distortion steps (see :func:`quantise`).
    file_loss : float, optional
        PSNR (dB) the file may lose against ``image`` (default 0.1).
    plan : Quantised, optional
        ``quantise(mesh, image, file_loss)`` if already made (``image`` and
        ``file_loss`` are then not used).

    Returns
    -------
    bytes
        Deterministic: the same mesh (and image) give the same bytes.
    """
    import zstandard

    payload = [struct.pack("<IIIIBB", mesh.width, mesh.height, mesh.n_nodes, mesh.n_faces,
                           mesh.n_channels, INTERPOLANTS.index(mesh.interpolant))]
    for name in mesh.channels:
        raw = name.encode("utf-8")
        if len(raw) > 255:
            raise ValueError(f"channel name {name[:20]!r}... is longer than 255 bytes")
        payload.append(struct.pack("<B", len(raw)) + raw)
    q = None if exact else plan if plan is not None else quantise(mesh, image, file_loss)
    streams, refs = _streams(mesh, q)
    body = []
    _put_words(body, streams["face length"])
    _put_ints(body, streams["face node"])
    payload.append(_section(_SEC_FACES, body))
    body = []
    if "x offset" not in streams:
        body.append(struct.pack("<B", _MODE_EXACT))
        _put_floats(body, mesh.positions)
    else:
        body.append(struct.pack("<BB", _MODE_QUANTISED, q.position_bits))
        for axis, (n, *_) in zip("xy", q._positions):
            body.append(struct.pack("<I", n))
            _put_ints(body, streams[f"{axis} lattice"])
            _put_words(body, streams[f"{axis} extra bits"])
            _put_ints(body, streams[f"{axis} offset"])
    payload.append(_section(_SEC_POSITIONS, body))
    body = []
    if "colour" not in streams:
        body.append(struct.pack("<B", _MODE_EXACT))
        _put_floats(body, mesh.colors)
        _put_floats(body, mesh.gradients)
    else:
        body.append(struct.pack("<Bdd", _MODE_QUANTISED, q.color_step,
                                GRADIENT_RATIO * q.color_step))
        _put_ints(body, streams["gradient step"])
        for name in ("gradient", "colour"):
            body.append(refs[name].astype(np.uint8).tobytes())
            _put_ints(body, streams[name])
    payload.append(_section(_SEC_VALUES, body))
    if mesh.is_torn:
        payload.append(_section(_SEC_TEARS, _tear_body(mesh, streams)))
    payload.append(struct.pack("<B", _SEC_END))
    raw = b"".join(payload)
    frame = zstandard.ZstdCompressor(level=ZSTD_LEVEL).compress(raw)
    head = _HEADER.pack(MAGIC, VERSION, 0, len(raw), len(frame)) + frame
    return head + _CRC.pack(zlib.crc32(head))


def _tear_body(mesh: GradientMesh, streams: dict) -> list:
    """Section 4: torn edges, the overrides' corners and their values."""
    body = [struct.pack("<II", len(mesh.tears), len(mesh.corners))]
    for name in ("tear node", "tear span", "override face", "override corner"):
        (_put_words if name == "override corner" else _put_ints)(body, streams[name])
    if "override colour" not in streams:
        _put_floats(body, mesh.corner_colors)
        _put_floats(body, mesh.corner_gradients)
    else:
        _put_ints(body, streams["override gradient"])
        _put_ints(body, streams["override colour"])
    return body


def _previous_at_node(nodes: np.ndarray) -> np.ndarray:
    """Per entry the index of the last earlier entry with the same node, or -1."""
    order = np.lexsort((np.arange(len(nodes)), nodes))
    prev = np.full(len(nodes), -1)
    same = nodes[order][1:] == nodes[order][:-1]
    prev[order[1:][same]] = order[:-1][same]
    return prev


def _undo_previous(nodes: np.ndarray, first: np.ndarray, diffs: np.ndarray) -> np.ndarray:
    """Codes from :func:`_previous_at_node` differences: per node, its first entry's
    ``first`` plus the running sum of the differences of its entries, in order."""
    order = np.lexsort((np.arange(len(nodes)), nodes))
    run = np.cumsum(diffs[order], axis=0)
    start = np.ones(len(nodes), bool)
    start[1:] = nodes[order][1:] != nodes[order][:-1]
    group = np.cumsum(start) - 1
    before = (run - diffs[order])[start]          # the running sum before each group
    out = np.empty_like(diffs)
    out[order] = first[order] + run - before[group]
    return out


def _corner_positions(mesh: GradientMesh) -> np.ndarray:
    """Per corner override the position of its node in its face's loop."""
    flat, offsets = mesh.flat_faces()
    return mesh._override_corners(flat, offsets) - offsets[mesh.corners[:, 0]]


def _section(tag: int, body: list) -> bytes:
    data = b"".join(body)
    return _SECTION.pack(tag, len(data)) + data


def _streams(mesh: GradientMesh, q: Quantised | None) -> tuple[dict, dict]:
    """The integer streams of a file by name, in file order (what zstandard
    sees), and the channel references of the gradient and colour streams."""
    lengths, deltas = _face_deltas(mesh)
    streams, refs = {"face length": lengths, "face node": deltas}, {}
    if mesh.is_torn:
        streams["tear node"] = np.diff(mesh.tears[:, 0], prepend=0)
        streams["tear span"] = mesh.tears[:, 1] - mesh.tears[:, 0]
        streams["override face"] = np.diff(mesh.corners[:, 0], prepend=0)
        streams["override corner"] = _corner_positions(mesh)
    if q is not None and q._positions is not None:
        for axis, (_, j, o, extra) in zip("xy", q._positions):
            streams[f"{axis} lattice"] = np.diff(j, prepend=0)    # lattice steps
            streams[f"{axis} extra bits"] = extra                 # zero but where repaired
            streams[f"{axis} offset"] = o                         # from the lattice node
    if q is not None and q._values is not None:
        codes, expo = q._values
        c, g = codes.colors, codes.gradients
        if mesh.is_torn:
            # An override's codes minus the previous override's at the same node
            # (zero within a sector), the first minus the node's.
            prev = _previous_at_node(mesh.corners[:, 1])
            node = mesh.corners[:, 1]
            for name, own, base in (("override gradient", codes.corner_gradients, g),
                                    ("override colour", codes.corner_colors, c)):
                ref = np.where((prev >= 0).reshape((-1,) + (1,) * (own.ndim - 1)),
                               own[np.maximum(prev, 0)], base[node])
                streams[name] = np.moveaxis(own - ref, 0, -1)
        cres = _predict(mesh.faces, mesh.n_nodes, q.mesh.positions, q.color_step,
                        q.mesh.gradients, c, False)
        streams["gradient step"] = np.diff(expo, prepend=0)
        for name, res in (("gradient", g), ("colour", cres)):
            refs[name] = _references(res, mesh.channels)
            # channel by channel (and x then y)
            streams[name] = np.moveaxis(_decorrelate(res, refs[name], -1), 0, -1)
    return streams, refs


def decode(data: bytes) -> GradientMesh:
    """Read ``.gmz`` bytes (version 1 or 2) into a validated mesh.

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
    magic, version, flags, raw_size, comp_size = _HEADER.unpack_from(data)
    if magic != MAGIC:
        raise ValueError("not a .gmz file (wrong magic bytes)")
    if version not in _VERSIONS:
        raise ValueError(f"unsupported .gmz version {version}; this reader knows versions "
                         f"{', '.join(map(str, _VERSIONS))}")
    expected = _HEADER.size + comp_size + _CRC.size
    if len(data) != expected:
        what = "truncated" if len(data) < expected else "trailing bytes"
        raise ValueError(f"{what}: the header gives {expected} bytes, the file has {len(data)}")
    (crc,) = _CRC.unpack_from(data, expected - _CRC.size)
    if zlib.crc32(data[:expected - _CRC.size]) != crc:
        raise ValueError("checksum mismatch: the file is corrupted")
    if flags != 0 or raw_size > _MAX_RAW:
        raise ValueError("corrupt header")
    try:
        raw = zstandard.ZstdDecompressor().decompress(data[_HEADER.size:expected - _CRC.size],
                                                      max_output_size=raw_size)
    except zstandard.ZstdError as exc:
        raise ValueError(f"corrupt compressed data: {exc}") from None
    if len(raw) != raw_size:
        raise ValueError("corrupt compressed data: wrong decompressed size")
    return _decode_payload(_Reader(raw), version)


def _decode_payload(r: _Reader, version: int) -> GradientMesh:
    width, height, n, n_faces, k, interp = r.unpack("IIIIBB")
    if interp >= len(INTERPOLANTS):
        raise ValueError(f"corrupt payload: interpolant code {interp}")
    try:
        channels = [r.take(r.unpack("B")[0]).decode("utf-8") for _ in range(k)]
    except UnicodeDecodeError:
        raise ValueError("corrupt payload: a channel name is not UTF-8") from None
    head = dict(width=width, height=height, channels=channels, interpolant=INTERPOLANTS[interp])
    if version == 1:
        faces = _decode_faces(r, n_faces)
        positions = _decode_positions_v1(r, width, height, n)
        colors, gradients = _decode_values_v1(r, n, k)
    else:
        bodies = _sections(r)
        faces = _decode_faces(bodies[_SEC_FACES], n_faces)
        positions = _decode_positions(bodies[_SEC_POSITIONS], width, height, n)
        colors, gradients, codes = _decode_values(bodies[_SEC_VALUES], n, k, faces, positions,
                                                  head)
        if _SEC_TEARS in bodies:
            head.update(_decode_tears(bodies[_SEC_TEARS], n, k, faces, codes))
        for tag, body in bodies.items():
            body.done(f"section {tag}")
    r.done("the mesh")
    return GradientMesh(positions, faces, colors=colors, gradients=gradients, **head)


def _decode_tears(r: _Reader, n: int, k: int, faces, codes) -> dict:
    """Section 4 as the constructor's keyword arguments."""
    t, m = r.unpack("II")
    lengths = np.array([len(f) for f in faces], np.int64)
    if max(t, m) > lengths.sum():
        raise ValueError("corrupt payload: more tears or corner overrides than corners")
    a = np.cumsum(r.ints(t, "tear node"))
    tears = np.stack([a, a + r.ints(t, "tear span")], axis=1)
    face = np.cumsum(r.ints(m, "override face"))
    pos = r.words(m, "override corner").astype(np.int64)
    if m and (face.min() < 0 or face.max() >= len(faces) or (pos >= lengths[face]).any()):
        raise ValueError("corrupt payload: a corner override names no corner of a face")
    node = np.array([faces[f][p] for f, p in zip(face, pos)], np.int64)
    if codes is None:
        cc = r.floats(m * k, "override colour").reshape(m, k)
        cg = r.floats(m * k * 2, "override gradient").reshape(m, k, 2)
    else:
        step, gstep, c, g = codes
        dg = np.moveaxis(r.ints(m * k * 2, "override gradient").reshape(k, 2, m), -1, 0)
        dc = r.ints(m * k, "override colour").reshape(k, m).T
        if m and max(np.abs(dg).max(), np.abs(dc).max()) > _MAX_CODE:
            raise ValueError("corrupt payload: override codes out of range")
        oc, og = _undo_previous(node, c[node], dc), _undo_previous(node, g[node], dg)
        if m and max(np.abs(oc).max(), np.abs(og).max()) > _MAX_CODE:
            raise ValueError("corrupt payload: override codes out of range")
        cc = oc * step
        cg = og * gstep[node, None, None]
    return dict(tears=tears, corners=np.stack([face, node], axis=1), corner_colors=cc,
                corner_gradients=cg)


def _sections(r: _Reader) -> dict:
    """The required sections' readers by tag, up to the end tag; unknown
    optional ones skipped."""
    bodies = {}
    while (tag := r.unpack("B")[0]) != _SEC_END:
        (size,) = r.unpack("I")
        body = _Reader(r.take(size))
        if tag & _SEC_OPTIONAL:
            continue
        if tag not in _REQUIRED + (_SEC_TEARS,):
            raise ValueError(f"corrupt payload: unknown section {tag} (a newer writer's?)")
        if bodies and tag <= max(bodies):
            raise ValueError(f"corrupt payload: section {tag} out of order or repeated")
        bodies[tag] = body
    missing = set(_REQUIRED) - set(bodies)
    if missing:
        raise ValueError(f"corrupt payload: section {min(missing)} is missing")
    return bodies


def _decode_faces(r: _Reader, n_faces: int) -> list[np.ndarray]:
    lengths = r.words(n_faces, "face length").astype(np.int64)
    short = np.flatnonzero(lengths < 3)
    if short.size:  # the constructor's message, before the loops are split
        raise ValueError(f"face {short[0]}: has {lengths[short[0]]} nodes, needs at least 3")
    corners = int(lengths.sum()) if n_faces else 0
    return _faces_from_deltas(lengths, r.ints(corners, "face node"))


def _decode_positions(r: _Reader, width: int, height: int, n: int) -> np.ndarray:
    (mode,) = r.unpack("B")
    if mode == _MODE_EXACT:
        return r.floats(2 * n, "position").reshape(n, 2)
    if mode != _MODE_QUANTISED:
        raise ValueError(f"corrupt payload: position mode {mode}")
    (bits,) = r.unpack("B")
    axes = []
    for size, what in ((width, "x"), (height, "y")):
        (div,) = r.unpack("I")
        if not 1 <= div <= _MAX_LATTICE:
            raise ValueError(f"corrupt payload: {what} lattice of {div} divisions")
        j = np.cumsum(r.ints(n, f"{what} lattice"))
        shift = bits + r.words(n, f"{what} extra bits").astype(np.int64)
        o = r.ints(n, f"{what} offset")
        if n and (shift.max() > _MAX_SHIFT or np.abs(j).max() > _MAX_CODE
                  or np.abs(o).max() > _MAX_CODE):
            raise ValueError(f"corrupt payload: {what} position codes out of range")
        axes.append(_axis_positions(size, div, j, o, shift))
    return np.column_stack(axes) if n else np.zeros((0, 2))


def _exact_values(r: _Reader, n: int, k: int):
    """``(colours, gradients)`` of a mode-1 value block, or None for mode 0."""
    (mode,) = r.unpack("B")
    if mode == _MODE_EXACT:
        return (r.floats(n * k, "colour").reshape(n, k),
                r.floats(n * k * 2, "gradient").reshape(n, k, 2))
    if mode != _MODE_QUANTISED:
        raise ValueError(f"corrupt payload: value mode {mode}")
    return None


def _decode_values(r: _Reader, n: int, k: int, faces, positions, head):
    """``(colours, gradients, codes)``: codes ``(step, gradient steps (N,), colour codes,
    gradient codes)`` of a quantised block, for the overrides; None for an exact one."""
    if (exact := _exact_values(r, n, k)) is not None:
        return exact + (None,)
    step, gbase = r.unpack("dd")
    if not (math.isfinite(step) and step > 0 and math.isfinite(gbase) and gbase > 0):
        raise ValueError("corrupt payload: value steps")
    expo = np.cumsum(r.ints(n, "gradient step"))
    if n and np.abs(expo).max() > 1000:
        raise ValueError("corrupt payload: gradient step out of range")
    grefs = _read_references(r, k, "gradient")
    g = _decorrelate(np.moveaxis(r.ints(n * k * 2, "gradient").reshape(k, 2, n), -1, 0), grefs, 1)
    crefs = _read_references(r, k, "colour")
    cres = _decorrelate(r.ints(n * k, "colour").reshape(k, n).T, crefs, 1)
    if n and max(np.abs(g).max(), np.abs(cres).max()) > _MAX_CODE:
        raise ValueError("corrupt payload: value codes out of range")
    flat = np.concatenate(faces) if faces else np.zeros(0, np.int64)
    if flat.size and (flat.min() < 0 or flat.max() >= n):
        GradientMesh(positions, faces, **head)   # the loader's message for the index
    gstep = gbase * np.ldexp(1.0, expo)
    gradients = g * gstep[:, None, None]
    c = _predict(faces, n, positions, step, gradients, cres, True)
    return c * step, gradients, (step, gstep, c, g)


# ----------------------------------------------------------------------
# Version 1 (read only): lattice positions u = j * 2^f + r, colours on one
# step from the channel minima, gradients on per-node power-of-two steps.

def _positions_from_codes(size: int, n: int, f: int, u: np.ndarray) -> np.ndarray:
    return (size * u).astype(np.float64) / float(n * 2 ** f)


def _decode_positions_v1(r: _Reader, width: int, height: int, n: int) -> np.ndarray:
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


def _decode_values_v1(r: _Reader, n: int, k: int) -> tuple[np.ndarray, np.ndarray]:
    if (exact := _exact_values(r, n, k)) is not None:
        return exact
    (step,) = r.unpack("d")
    lo = np.frombuffer(r.take(8 * k), "<f8").astype(np.float64)
    colors = lo + np.cumsum(r.ints(n * k, "colour").reshape(n, k), axis=0) * step
    expo = np.cumsum(r.ints(n, "gradient step"))
    if expo.size and (expo.min() < -1000 or expo.max() > 1000):
        raise ValueError("corrupt payload: gradient step out of range")
    gradients = r.ints(n * k * 2, "gradient").reshape(n, k, 2) * np.exp2(expo)[:, None, None]
    return colors, gradients


def write(mesh: GradientMesh, path: str | os.PathLike, exact: bool = False, image=None,
          file_loss: float = DEFAULT_FILE_LOSS) -> int:
    """Write ``encode(mesh, exact, image, file_loss)`` to ``path`` atomically; return the
    byte count."""
    data = encode(mesh, exact, image, file_loss)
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
