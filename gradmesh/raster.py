"""Rasterizer: render a gradient mesh to pixels at any resolution.

Every output pixel centre is evaluated in the one face that contains it (the
half-open scanline rule of :mod:`gradmesh._scan`), with the mesh's
interpolant: CMV coordinates of the corners' colours and gradients, or
value-only mean value / Wachspress coordinates.  Along a shared edge the CMV
interpolant is the edge's cubic Hermite of the shared node data, so pixels
on an edge get the same value from either side.
"""

from __future__ import annotations

import numpy as np

from . import _raster_kernels as K
from ._scan import face_map
from .mesh import GradientMesh

_KINDS = {"cmv": K.CMV, "mv": K.MV, "wachspress": K.WACHSPRESS}


def output_size(mesh: GradientMesh, scale: float | None = None,
                width: int | None = None) -> tuple[int, int]:
    """Output ``(height, width)`` for a scale factor or a target width.

    Parameters
    ----------
    mesh : GradientMesh
    scale : float, optional
        Output pixels per mesh pixel (default 1).
    width : int, optional
        Target width in pixels; the height follows the aspect ratio.  Give at
        most one of ``scale`` and ``width``.
    """
    if scale is not None and width is not None:
        raise ValueError("give either scale or width, not both")
    if width is not None:
        if not (isinstance(width, (int, np.integer)) and width >= 1):
            raise ValueError(f"width must be a positive integer, got {width!r}")
        scale = width / mesh.width
    scale = 1.0 if scale is None else float(scale)
    if not (np.isfinite(scale) and scale > 0):
        raise ValueError(f"scale must be a positive finite number, got {scale!r}")
    h = max(1, int(round(mesh.height * scale)))
    w = max(1, int(round(mesh.width * scale))) if width is None else int(width)
    if h * w > 400_000_000:
        raise ValueError(f"output of {w}x{h} pixels is too large")
    return h, w


def pixel_faces(mesh: GradientMesh, height: int, width: int) -> np.ndarray:
    """Index of the face containing each output pixel centre.

    Returns
    -------
    (height, width) int64
        Face index per pixel; -1 cannot occur for a valid mesh (its faces
        tile the image) but is kept for robustness.
    """
    flat, offsets = mesh.flat_faces()
    out = np.empty(height * width, np.int64)
    face_map(mesh.positions, flat, offsets, width / mesh.width, height / mesh.height,
             height, width, out)
    return out.reshape(height, width)


def render(mesh: GradientMesh, scale: float | None = None, width: int | None = None) -> np.ndarray:
    """Render a mesh.

    Parameters
    ----------
    mesh : GradientMesh
        Any valid mesh: faces with any number of corners, convex or not.
    scale : float, optional
        Output pixels per mesh pixel (default 1: the mesh's own size).
    width : int, optional
        Output width instead of a scale; the height keeps the aspect ratio.

    Returns
    -------
    (H, W, k) float64
        Interpolated colours, not clipped (clip before quantizing).
    """
    h, w = output_size(mesh, scale, width)
    flat, offsets = mesh.flat_faces()
    corners = np.ascontiguousarray(mesh.positions[flat])
    tau, nrm, elen, wcor = K.face_frames(corners, offsets)
    out = np.zeros((h * w, mesh.n_channels))
    K.render_kernel(corners, offsets, flat, tau, nrm, elen, wcor,
                    np.ascontiguousarray(mesh.colors), np.ascontiguousarray(mesh.gradients),
                    w / mesh.width, h / mesh.height, _KINDS[mesh.interpolant], h, w, out)
    return out.reshape(h, w, mesh.n_channels)


def draw_wireframe(image: np.ndarray, mesh: GradientMesh, color=None) -> np.ndarray:
    """Overlay the mesh's edges and nodes on a rendered image.

    Parameters
    ----------
    image : (H, W, k) float
        A render of ``mesh`` (any scale), values in [0, 1].
    mesh : GradientMesh
    color : sequence of float, optional
        Line colour per channel; default a contrasting magenta (white on gray).

    Returns
    -------
    (H, W, k) float64
        A copy with anti-aliased edges and node dots drawn in.
    """
    import cv2

    h, w, k = image.shape
    sx, sy = w / mesh.width, h / mesh.height
    shift = 4  # cv2 draws with sub-pixel precision in fixed point
    pts = np.round(mesh.positions * [sx * 2 ** shift, sy * 2 ** shift] - 0.5 * 2 ** shift).astype(np.int64)
    if color is None:
        color = {1: (1.0,), 2: (1.0, 1.0), 3: (1.0, 0.0, 1.0)}.get(k, (1.0, 0.0, 1.0, 1.0))
    canvas = np.ascontiguousarray(np.clip(image, 0.0, 1.0), dtype=np.float32)
    col = tuple(float(c) for c in color[:k])
    thickness = max(1, int(round(min(sx, sy) / 4)))
    for a, b in mesh.edges():
        cv2.line(canvas, tuple(map(int, pts[a])), tuple(map(int, pts[b])), col, thickness,
                 cv2.LINE_AA, shift)
    radius = max(1, int(round(0.75 * min(sx, sy)))) << shift
    for p in pts:
        cv2.circle(canvas, tuple(map(int, p)), radius, col, -1, cv2.LINE_AA, shift)
    if canvas.ndim == 2:
        canvas = canvas[:, :, None]
    return canvas.astype(np.float64)
