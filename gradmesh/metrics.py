"""Image quality measures and the same-size raster baseline.

Functions
---------
psnr
    Peak signal-to-noise ratio in dB, capped at :data:`PSNR_CAP`.
ssim
    Structural similarity (scikit-image), channels averaged.
rms255
    Root mean square difference on the 0..255 scale.
baseline_size
    ``(h, w)`` of a raster with at most a given number of pixels.
baseline_raster
    The image downsampled to that size and upsampled back: the raster a
    mesh with the same parameter count has to beat.
"""

from __future__ import annotations

import math

import cv2
import numpy as np

from . import _checks

__all__ = ["psnr", "psnr_from_rms255", "ssim", "rms255", "baseline_size", "baseline_raster", "PSNR_CAP"]

#: PSNR reported for identical images (and the most ever reported), in dB:
#: finite so that no Inf reaches tables, JSON or plots.  Far above any real
#: difference (float32 rounding of [0, 1] data is about 150 dB).
PSNR_CAP = 200.0


def _pair(a, b) -> tuple[np.ndarray, np.ndarray]:
    a = np.asarray(a, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    if a.shape != b.shape:
        raise ValueError(f"images must have the same shape, got {a.shape} and {b.shape}")
    if a.size == 0:
        raise ValueError("images are empty")
    return a, b


def _mse(a, b) -> float:
    a, b = _pair(a, b)
    return float(np.mean(np.square(a - b)))


def psnr(a, b, peak: float = 1.0) -> float:
    """Peak signal-to-noise ratio ``10 log10(peak^2 / MSE)`` in dB.

    Parameters
    ----------
    a, b : array_like, float, same shape
        Nothing is clipped.
    peak : float, optional
        Signal peak (1 for [0, 1] data).

    Returns
    -------
    float
        At most :data:`PSNR_CAP` (200 dB), which is also the value for
        identical images; never Inf.
    """
    return _psnr_of_mse(_mse(a, b), peak)


def psnr_from_rms255(rms: float, peak: float = 1.0) -> float:
    """The :func:`psnr` of two images whose :func:`rms255` is ``rms``.

    For callers that already know the error (the optimiser accounts it face
    by face) and need not render to measure it.
    """
    return _psnr_of_mse((rms / 255.0) ** 2, peak)


def _psnr_of_mse(mse: float, peak: float) -> float:
    if mse <= peak * peak * 10.0 ** (-PSNR_CAP / 10.0):
        return PSNR_CAP
    return 10.0 * math.log10(peak * peak / mse)


def rms255(a, b) -> float:
    """Root mean square difference of [0, 1] images, in 0..255 levels."""
    return 255.0 * math.sqrt(_mse(a, b))


#: Smallest image side SSIM is defined for (scikit-image's default 7 x 7 window).
SSIM_MIN_SIDE = 7


def ssim(a, b, data_range: float = 1.0) -> float:
    """Mean structural similarity (scikit-image) of images with values over ``data_range``.

    ``(H, W, k)`` arrays are compared per channel (``channel_axis=-1``) and
    the channel values averaged; ``(H, W)`` arrays as one channel.

    Raises
    ------
    ValueError
        If a side is shorter than :data:`SSIM_MIN_SIDE` (the default window).
    """
    from skimage.metrics import structural_similarity

    a, b = _pair(a, b)
    if min(a.shape[:2]) < SSIM_MIN_SIDE:
        raise ValueError(f"SSIM needs images of at least {SSIM_MIN_SIDE} x {SSIM_MIN_SIDE} "
                         f"pixels, got {a.shape[1]} x {a.shape[0]}")
    return float(structural_similarity(a, b, data_range=float(data_range),
                                       channel_axis=-1 if a.ndim == 3 else None))


def baseline_size(height: int, width: int, pixels: int) -> tuple[int, int]:
    """Largest raster size ``(h, w)`` with ``h * w <= pixels`` and about the image's aspect.

    The rule: ``h0 = sqrt(pixels * height / width)`` is the exactly
    proportional height; for ``h`` in ``floor(h0)`` and ``ceil(h0)``
    (clamped to ``1..min(height, pixels)``) take ``w = min(width, pixels //
    h)``, and keep the candidate with more pixels (ties: the aspect closer
    to the image's).  So ``h`` is within one of the proportional height
    and the raster uses nearly all the budget; the full image size is
    returned once ``pixels >= height * width``.
    """
    for name, value in (("height", height), ("width", width), ("pixels", pixels)):
        _checks.integer(value, name, 1)
    if pixels >= height * width:
        return height, width
    h0 = math.sqrt(pixels * height / width)
    top = min(height, pixels)
    best = None
    for h in {min(top, max(1, math.floor(h0))), min(top, max(1, math.ceil(h0)))}:
        w = min(width, pixels // h)
        rank = (h * w, -abs(math.log((w / h) / (width / height))))
        if best is None or rank > best[0]:
            best = (rank, (h, w))
    return best[1]


def baseline_raster(pixels, scalars_per_channel: int) -> np.ndarray:
    """The same-size raster baseline of an image.

    The image is downsampled with ``cv2.INTER_AREA`` to
    :func:`baseline_size` ``(h, w)`` with ``h * w <= scalars_per_channel``
    (e.g. ``3 * n_nodes`` for a gradient mesh: one value and two derivatives
    per node and channel), then upsampled back with ``cv2.INTER_CUBIC``.

    Parameters
    ----------
    pixels : ndarray, float, shape (H, W, k)
    scalars_per_channel : int
        Parameter budget per channel, >= 1.

    Returns
    -------
    (H, W, k) float64
        Not clipped (bicubic overshoots a little at edges).
    """
    img = np.asarray(pixels)
    if img.ndim != 3 or img.dtype.kind != "f" or 0 in img.shape:
        raise ValueError(f"pixels must be a float (H, W, k) array, got {img.dtype} {img.shape}")
    height, width, k = img.shape
    h, w = baseline_size(height, width, scalars_per_channel)
    img = img.astype(np.float64)
    small = cv2.resize(img, (w, h), interpolation=cv2.INTER_AREA)
    back = cv2.resize(small, (width, height), interpolation=cv2.INTER_CUBIC)
    return back.reshape(height, width, k)  # cv2 drops a single channel's axis
