"""Reading and writing raster images with OpenImageIO.

Pixels are handled as ``float32`` arrays of shape ``(H, W, k)`` holding the
values *as stored in the file*: 8/16-bit integer samples are divided by
255/65535, float samples are kept, and no colour-space conversion happens
(a PNG's sRGB-encoded values stay sRGB-encoded).  Alpha is always
unassociated (straight): colour channels are never premultiplied on read or
write.

Channel layouts, by ``k``: 1 gray ``("Y",)``, 2 gray + alpha ``("Y", "A")``,
3 ``("R", "G", "B")``, 4 ``("R", "G", "B", "A")``.

Classes
-------
Image
    Pixels plus channel names, source bit depth and path.

Functions
---------
read_image
    Load any format OpenImageIO reads.
write_image
    Save PNG (8/16 bit), TIFF (8/16 bit or float) or EXR (float), atomically
    and with byte-identical output for identical input.
"""

from __future__ import annotations

import contextlib
import os
from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np
import OpenImageIO as oiio

from ._atomic import atomic_path
from ._text import one_line
from .names import RENDER_BITS

__all__ = ["Image", "ImageInfo", "read_image", "read_region", "image_info", "write_image",
           "open_image", "ImageWriter", "CHANNEL_NAMES"]

#: Channel names for each supported channel count ``k``.
CHANNEL_NAMES: dict[int, tuple[str, ...]] = {
    1: ("Y",),
    2: ("Y", "A"),
    3: ("R", "G", "B"),
    4: ("R", "G", "B", "A"),
}

# Source sample type -> (type OpenImageIO converts to on read, scale to [0, 1]
# or None for float data kept as is, reported bit depth).  Integer samples are
# read natively and scaled here so the float32 result is exactly
# float32(v / maxval), independent of OpenImageIO's conversion code.
_READ_TYPES = {
    oiio.UINT8: ("uint8", 255.0, 8),
    oiio.UINT16: ("uint16", 65535.0, 16),
    oiio.HALF: ("float", None, 32),
    oiio.FLOAT: ("float", None, 32),
    oiio.DOUBLE: ("float", None, 32),
}

# OpenImageIO premultiplies colour by alpha on read, and divides by it on
# write, for formats that store straight alpha (PNG, TIFF) unless told that
# the buffer is unassociated.  This hint is passed in both directions.
_UNASSOCIATED = "oiio:UnassociatedAlpha"


@dataclass(frozen=True, eq=False)
class Image:
    """An image as read from a file.

    Attributes
    ----------
    pixels : ndarray, float32, shape (H, W, k)
        Sample values as stored (sRGB-encoded for ordinary PNGs), integer data
        scaled to [0, 1]; alpha, if any, is the last channel and unassociated.
    channels : tuple of str, length k
        See :data:`CHANNEL_NAMES`.
    bits : int
        Bit depth of the source samples: 8, 16, or 32 for any float type
        (half, float, double).
    path : str
        The file it was read from.
    """

    pixels: np.ndarray
    channels: tuple[str, ...]
    bits: int
    path: str

    @property
    def height(self) -> int:
        return self.pixels.shape[0]

    @property
    def width(self) -> int:
        return self.pixels.shape[1]


def _oiio_error(message: str) -> str:
    """OpenImageIO errors may span lines; error messages here are one line."""
    return one_line(message) or "unknown OpenImageIO error"


def _read_error(path: str, reason: str) -> ValueError:
    return ValueError(f"cannot read image {path!r}: {_oiio_error(reason)}")


def read_image(path: str | os.PathLike) -> Image:
    """Read the first subimage of an image file.

    Parameters
    ----------
    path : str or os.PathLike
        Any file OpenImageIO can read (PNG, TIFF, EXR, JPEG, ...).

    Returns
    -------
    Image
        ``pixels`` is ``float32`` of shape ``(H, W, k)``, ``k`` in 1..4, with
        the values as stored in the file (no colour-space conversion);
        8/16-bit integer samples are scaled to [0, 1].

    Raises
    ------
    ValueError
        One line naming the file, if it is missing, empty, not an image,
        truncated or otherwise unreadable, has zero size or depth > 1, has a
        channel count other than 1-4 or a sample type other than uint8,
        uint16 or float, or holds non-finite float samples.
    """
    path = os.fspath(path)
    with _opened(path) as (inp, info, read_as, scale):
        data = inp.read_image(read_as)
        if data is None:
            raise _read_error(path, inp.geterror())
    return _image(path, info, scale, np.asarray(data).reshape(info.height, info.width, -1))


@dataclass(frozen=True)
class ImageInfo:
    """An image file's size and sample layout (:func:`image_info`)."""

    width: int
    height: int
    channels: tuple[str, ...]
    bits: int
    #: Tile size of a tiled file, (0, 0) for a scanline file.
    tile: tuple[int, int] = (0, 0)


@contextlib.contextmanager
def _opened(path: str):
    """The open ``ImageInput``, the checked :class:`ImageInfo`, the type to read as and
    the scale of integer samples (None for float)."""
    if not os.path.exists(path):
        raise _read_error(path, "no such file")
    if not os.path.isfile(path):
        raise _read_error(path, "not a regular file")
    config = oiio.ImageSpec()
    config.attribute(_UNASSOCIATED, 1)
    inp = oiio.ImageInput.open(path, config)
    if inp is None:
        raise _read_error(path, oiio.geterror())
    try:
        spec = inp.spec()
        height, width, k = spec.height, spec.width, spec.nchannels
        if width <= 0 or height <= 0:
            raise _read_error(path, f"image has zero size ({width}x{height})")
        if spec.depth != 1:
            raise _read_error(path, f"volume images (depth {spec.depth}) are not supported")
        if k not in CHANNEL_NAMES:
            raise _read_error(path, f"{k} channels; expected 1 (gray), 2 (gray+alpha), "
                                    "3 (RGB) or 4 (RGBA)")
        if spec.format.basetype not in _READ_TYPES:
            raise _read_error(path, f"unsupported sample type {spec.format}; expected "
                                    "uint8, uint16 or a float type")
        read_as, scale, bits = _READ_TYPES[spec.format.basetype]
        yield inp, ImageInfo(width, height, CHANNEL_NAMES[k], bits,
                             (spec.tile_width, spec.tile_height)), read_as, scale
    finally:
        inp.close()


def _image(path: str, info: ImageInfo, scale: float | None, data: np.ndarray, x0: int = 0,
           y0: int = 0, finite: bool = True) -> Image:
    """Samples as read (``(h, w, k)``, the file's type) as an :class:`Image`: scaled,
    checked finite (if ``finite``); ``x0, y0`` place them in the file for the error message."""
    pixels = data.astype(np.float32)
    if scale is not None:
        pixels /= np.float32(scale)
    elif finite:
        bad = ~np.isfinite(pixels)
        if bad.any():
            r, c, ch = np.argwhere(bad)[0]
            raise _read_error(path, f"{int(bad.sum())} non-finite samples, first at "
                                    f"row {r + y0}, column {c + x0}, channel {ch}: "
                                    f"{pixels[r, c, ch]}")
    return Image(pixels=pixels, channels=info.channels, bits=info.bits, path=path)


def image_info(path: str | os.PathLike) -> ImageInfo:
    """The size and layout of an image file, without reading its pixels.

    Raises
    ------
    ValueError
        As :func:`read_image`, for a file it would refuse by its header.
    """
    with _opened(os.fspath(path)) as opened:
        return opened[1]


def read_region(path: str | os.PathLike, x0: int, y0: int, x1: int, y1: int,
                max_bytes: int = 1 << 24, finite: bool = True) -> Image:
    """Read the pixels ``[x0, x1) x [y0, y1)`` of an image file, and no more than needed.

    A tiled file (TIFF, EXR) is read tile by tile over the tiles the region
    touches; a scanline file by bands of whole rows of at most ``max_bytes``
    (but one row at least), each cropped to the region at once, so the
    memory held is the region's plus one band, whatever the image's size.

    Parameters
    ----------
    path : str or os.PathLike
    x0, y0, x1, y1 : int
        The region, ``0 <= x0 < x1 <= width`` and ``0 <= y0 < y1 <= height``.
    max_bytes : int, optional
        Largest band of a scanline file, in bytes as stored.
    finite : bool, optional
        Refuse non-finite float samples (as :func:`read_image`); False keeps them.

    Returns
    -------
    Image
        ``pixels (y1 - y0, x1 - x0, k) float32``, exactly the values
        :func:`read_image` gives there.

    Raises
    ------
    ValueError
        As :func:`read_image` (for samples of the region), or for a region
        outside the image.
    """
    path = os.fspath(path)
    with _opened(path) as (inp, info, read_as, scale):
        if not (0 <= x0 < x1 <= info.width and 0 <= y0 < y1 <= info.height):
            raise ValueError(f"region x {x0}-{x1}, y {y0}-{y1} is not inside the "
                             f"{info.width}x{info.height} image {path!r}")
        k = len(info.channels)
        tw, th = info.tile
        out = np.empty((y1 - y0, x1 - x0, k), np.dtype(read_as if read_as != "float" else
                                                       "float32"))
        if tw > 0 and th > 0:
            # Whole tiles only: the region grown to the tile grid, then cropped.
            tx0, ty0 = x0 - x0 % tw, y0 - y0 % th
            tx1, ty1 = min(info.width, -(-x1 // tw) * tw), min(info.height, -(-y1 // th) * th)
            for ty in range(ty0, ty1, th):
                ye = min(ty + th, ty1)
                data = inp.read_tiles(0, 0, tx0, tx1, ty, ye, 0, 1, 0, k, read_as)
                if data is None:
                    raise _read_error(path, inp.geterror())
                data = np.asarray(data).reshape(ye - ty, tx1 - tx0, k)
                a, b = max(y0, ty), min(y1, ye)
                out[a - y0:b - y0] = data[a - ty:b - ty, x0 - tx0:x1 - tx0]
        else:
            row = info.width * k * np.dtype(out.dtype).itemsize
            band = max(1, max_bytes // row)
            for y in range(y0, y1, band):
                ye = min(y + band, y1)
                data = inp.read_scanlines(0, 0, y, ye, 0, 0, k, read_as)
                if data is None:
                    raise _read_error(path, inp.geterror())
                out[y - y0:ye - y0] = np.asarray(data).reshape(ye - y, info.width, k)[:, x0:x1]
    return _image(path, info, scale, out, x0, y0, finite)


def _as_pixels(pixels) -> np.ndarray:
    """Validate ``pixels`` for writing and return them as ``(H, W, k) float64``."""
    arr = np.asarray(pixels)
    if arr.dtype.kind != "f":
        raise ValueError(f"pixels must be a float array with values in [0, 1], got dtype "
                         f"{arr.dtype}")
    if arr.ndim == 2:
        arr = arr[:, :, None]
    if arr.ndim != 3 or arr.shape[2] not in CHANNEL_NAMES or 0 in arr.shape[:2]:
        raise ValueError(f"pixels must have shape (H, W) or (H, W, k) with H, W > 0 and "
                         f"k in 1..4, got {np.shape(pixels)}")
    bad = ~np.isfinite(arr)
    if bad.any():
        r, c, ch = np.argwhere(bad)[0]
        raise ValueError(f"pixels contain {int(bad.sum())} non-finite values, first at "
                         f"row {r}, column {c}, channel {ch}")
    return arr.astype(np.float64)


def _output_type(path: str, bits: int) -> tuple[str, np.dtype, float | None]:
    """File sample type, numpy dtype and integer max value for ``path``."""
    ext = os.path.splitext(path)[1].lower()
    allowed = RENDER_BITS
    if ext not in allowed:
        raise ValueError(f"cannot write image {path!r}: unsupported extension {ext!r}; use "
                         f"{', '.join(allowed)}")
    if ext == ".exr":
        bits = 32  # EXR stores float; the integer depths have no meaning there.
    if bits not in allowed[ext]:
        raise ValueError(f"cannot write image {path!r}: {ext} supports bits in "
                         f"{allowed[ext]}, got {bits!r}")
    return {8: ("uint8", np.uint8, 255.0),
            16: ("uint16", np.uint16, 65535.0),
            32: ("float", np.float32, None)}[bits]


def check_output_type(path: str | os.PathLike, bits: int) -> None:
    """Raise the ValueError :func:`write_image` would for ``path``'s extension and ``bits``."""
    _output_type(os.fspath(path), bits)


def _encode(arr: np.ndarray, dtype, maxval: float | None, path: str) -> np.ndarray:
    """Float pixels as the file's samples: clipped and rounded integers, or float32."""
    if maxval is None:
        with np.errstate(over="ignore"):  # reported just below, with the file name
            data = arr.astype(dtype)
        if not np.isfinite(data).all():
            raise ValueError(f"cannot write image {path!r}: values overflow float32")
        return data
    return np.round(np.clip(arr, 0.0, 1.0) * maxval).astype(dtype)


class ImageWriter:
    """An image file being written strip by strip, top to bottom (see :func:`open_image`).

    Attributes
    ----------
    height, width, k : int
    rows_written : int
    """

    def __init__(self, out, path: str, height: int, width: int, k: int, dtype, maxval):
        self._out, self._path, self._dtype, self._maxval = out, path, dtype, maxval
        self.height, self.width, self.k = height, width, k
        self.rows_written = 0

    def write(self, pixels) -> None:
        """Write the next rows: ``pixels (rows, width, k)`` float, as for :func:`write_image`."""
        arr = _as_pixels(pixels)
        rows = arr.shape[0]
        if arr.shape[1:] != (self.width, self.k) or self.rows_written + rows > self.height:
            raise ValueError(f"cannot write image {self._path!r}: rows of shape {arr.shape} do "
                             f"not fit a {self.width}x{self.height} image with {self.k} channels "
                             f"after {self.rows_written} rows")
        data = np.ascontiguousarray(_encode(arr, self._dtype, self._maxval, self._path))
        y = self.rows_written
        if not self._out.write_scanlines(y, y + rows, 0, data):
            raise ValueError(f"cannot write image {self._path!r}: "
                             f"{_oiio_error(self._out.geterror())}")
        self.rows_written += rows


@contextlib.contextmanager
def open_image(path: str | os.PathLike, height: int, width: int, k: int,
               bits: int = 8) -> Iterator[ImageWriter]:
    """Write an image progressively, strip by strip, atomically.

    Parameters
    ----------
    path : str or os.PathLike
        Destination, as for :func:`write_image`.
    height, width, k : int
        Image size and channel count (1..4, named as in :data:`CHANNEL_NAMES`).
    bits : {8, 16, 32}, optional
        As for :func:`write_image`.

    Yields
    ------
    ImageWriter
        Call ``write(rows)`` until all ``height`` rows are written.  Only the
        current strip is in memory, so the file may be far larger than RAM.

    Raises
    ------
    ValueError
        As :func:`write_image`, and if the block ends before every row is
        written; then, as on any exception, no file is left behind.
    """
    path = os.fspath(path)
    file_type, dtype, maxval = _output_type(path, bits)
    if k not in CHANNEL_NAMES or height < 1 or width < 1:
        raise ValueError(f"cannot write image {path!r}: bad size {width}x{height}x{k}")
    spec = oiio.ImageSpec(width, height, k, file_type)
    spec.channelnames = CHANNEL_NAMES[k]
    spec.alpha_channel = k - 1 if CHANNEL_NAMES[k][-1] == "A" else -1
    spec.attribute(_UNASSOCIATED, 1)
    spec.attribute("DateTime", "")
    with atomic_path(path) as tmp:
        out = oiio.ImageOutput.create(tmp)
        if out is None:
            raise ValueError(f"cannot write image {path!r}: {_oiio_error(oiio.geterror())}")
        if not out.open(tmp, spec):
            raise ValueError(f"cannot write image {path!r}: {_oiio_error(out.geterror())}")
        closed = False
        try:
            writer = ImageWriter(out, path, height, width, k, dtype, maxval)
            yield writer
            if writer.rows_written != height:
                raise ValueError(f"cannot write image {path!r}: {writer.rows_written} of "
                                 f"{height} rows written")
            closed = True
            # close() flushes; its failure is as bad as a failed write.
            if not out.close():
                raise ValueError(f"cannot write image {path!r}: {_oiio_error(out.geterror())}")
        finally:
            if not closed:
                out.close()


def write_image(path: str | os.PathLike, pixels, bits: int = 8) -> None:
    """Write pixels to a PNG, TIFF or EXR file, atomically and reproducibly.

    Parameters
    ----------
    path : str or os.PathLike
        Destination; the extension picks the format: ``.png``, ``.tif`` /
        ``.tiff`` or ``.exr``.  Replaced atomically (see
        :func:`gradmesh._atomic.atomic_path`): on failure no file, and no
        temporary file, is left behind.
    pixels : array_like, float, shape (H, W, k) or (H, W)
        Values as they should be stored (sRGB-encoded for an ordinary PNG);
        channels named by ``k`` as in :data:`CHANNEL_NAMES`, alpha
        unassociated.
    bits : {8, 16, 32}, optional
        Sample depth.  8 and 16 (PNG, TIFF) clip to [0, 1] and store
        ``round(v * (2**bits - 1))`` (round half to even).  32 (TIFF, EXR)
        stores float32 unclipped.  EXR is always written as float32, whatever
        ``bits`` says.

    Raises
    ------
    ValueError
        For a non-float dtype, a bad shape, non-finite values (also after
        conversion to float32), an unsupported extension or depth, or an
        OpenImageIO failure.

    Notes
    -----
    The same input always gives byte-identical files: the ``DateTime``
    attribute that the TIFF and EXR writers otherwise fill with the current
    time is explicitly left empty, and no other varying metadata is written.
    """
    arr = _as_pixels(pixels)
    with open_image(path, arr.shape[0], arr.shape[1], arr.shape[2], bits) as out:
        out.write(arr)
