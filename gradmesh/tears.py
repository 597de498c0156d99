"""Torn edges: where the image steps, let the two sides' faces carry their own data.

A gradient mesh is continuous, so a step in the image costs a ramp one face
wide.  Tearing the mesh edges that lie on a step lets each side keep its own
colour and gradient there (:class:`gradmesh.mesh.GradientMesh` ``tears``); a
refit with one set of unknowns per sector of corners
(:meth:`GradientMesh.corner_sectors`) then fits both sides.

The choice is measured, not guessed: candidate edges are the interior edges
across which the image steps by at least a contrast (the image sampled a
pixel to each side of the edge); their nodes are moved onto the step (the
centroid of the image's slope across the edge), and of a few contrasts the
one whose refit gains the most PSNR after a charge for the bytes the corner
overrides add (:data:`DB_PER_BYTE_SHARE` per unit of ln bytes) is kept, or
none.

Functions
---------
tear
    A copy of a mesh with given edges torn (node data kept: nothing steps yet).
edge_contrast
    The interior edges, the image's step across each and where it lies.
snap
    Move edges' nodes onto the steps beside them.
choose_tears
    Tear the edges whose refit pays for its bytes, and refit.
"""

from __future__ import annotations

import math
import re
from typing import NamedTuple

import numpy as np

from .fit import DEFAULT_REG, DEFAULT_SMOOTH_SIGMA, _cmv_mesh_image, fit_mesh
from .mesh import GradientMesh

__all__ = ["tear", "edge_contrast", "snap", "choose_tears", "TearChoice", "CONTRASTS",
           "DB_PER_BYTE_SHARE", "NODE_BYTES", "OVERRIDE_BYTES"]

#: Contrasts tried (in 1/255 of the image's range), strongest first.
CONTRASTS = (96.0, 64.0, 40.0, 24.0)
#: Distance (pixels) from the edge at which the two sides are sampled.
SIDE = 1.0
#: PSNR (dB) a file gains per unit of ln(bytes) along the simplifier's curve
#: (chelsea: 7.7 dB for 6.2 times the nodes), the price of an override's bytes.
DB_PER_BYTE_SHARE = 4.2
#: Bytes of a ``.gmz`` file per node (the bundled photographs at the balanced
#: preset, docs/gmz.md), and per corner override (the flat-colour graphic of
#: benchmarks/bench_tears.py: 9.1).
NODE_BYTES = 8.3
OVERRIDE_BYTES = 9.0
# Faces a snap may put back before it gives up, and the share of its area a
# face must keep.
_REPAIRS = 400
_MIN_AREA = 0.25


def tear(mesh: GradientMesh, edges) -> GradientMesh:
    """A copy of ``mesh`` with ``edges`` torn as well.

    Parameters
    ----------
    mesh : GradientMesh
    edges : array_like of int, shape (T, 2)
        Node pairs of interior edges (either order), none already torn.

    Returns
    -------
    GradientMesh
        Validated; every sector keeps the node's data, so it renders as
        ``mesh`` until refitted (:func:`gradmesh.fit.fit_mesh`).

    Raises
    ------
    ValueError
        For an edge that is not an interior edge of the mesh, or is torn twice.
    """
    edges = np.asarray(edges, dtype=np.int64).reshape(-1, 2)
    return GradientMesh(mesh.positions, mesh.faces, width=mesh.width, height=mesh.height,
                        channels=mesh.channels, colors=mesh.colors, gradients=mesh.gradients,
                        interpolant=mesh.interpolant,
                        tears=np.concatenate([mesh.tears, edges]), corners=mesh.corners,
                        corner_colors=mesh.corner_colors, corner_gradients=mesh.corner_gradients)


def _bilinear(img: np.ndarray, pts: np.ndarray) -> np.ndarray:
    """``img (H, W, k)`` at mesh points ``pts (m, 2)`` (pixel centres at +0.5), clamped."""
    h, w = img.shape[:2]
    u = np.clip(pts[:, 0] - 0.5, 0.0, w - 1.0)
    v = np.clip(pts[:, 1] - 0.5, 0.0, h - 1.0)
    c0 = np.minimum(np.floor(u).astype(np.int64), max(w - 2, 0))
    r0 = np.minimum(np.floor(v).astype(np.int64), max(h - 2, 0))
    c1, r1 = np.minimum(c0 + 1, w - 1), np.minimum(r0 + 1, h - 1)
    fu, fv = (u - c0)[:, None], (v - r0)[:, None]
    top = img[r0, c0] * (1 - fu) + img[r0, c1] * fu
    return (top * (1 - fv) + (img[r1, c0] * (1 - fu) + img[r1, c1] * fu) * fv)


def edge_contrast(mesh: GradientMesh, image, scale: float = 1.0):
    """The untorn interior edges, the step of the image across each, and where it is.

    Parameters
    ----------
    mesh : GradientMesh
    image : (H, W, k) float ndarray
    scale : float, optional
        The image's value range (contrasts are in 1/255 of it).

    Returns
    -------
    edges : (E, 2) int64
        Node pairs ``a < b`` of the interior edges not yet torn.
    contrast : (E,) float64
        The median over the edge's quarter points of the largest channel
        difference between the image :data:`SIDE` pixels to either side.
    offset : (E,) float64
        The median over the quarter points of the distance (pixels, signed
        along the edge's left normal) from the edge to the centroid of the
        image's slope across it, within ``SIDE`` (0 where it is flat).
    """
    flat, offsets = mesh.flat_faces()
    n = mesh.n_nodes
    nxt = mesh._next(offsets)
    key = np.minimum(flat, flat[nxt]) * n + np.maximum(flat, flat[nxt])
    keys, uses = np.unique(key, return_counts=True)
    keys = keys[uses == 2]
    if len(mesh.tears):
        keys = np.setdiff1d(keys, mesh.tears.min(axis=1) * n + mesh.tears.max(axis=1))
    edges = np.stack(np.divmod(keys, n), axis=1)
    pa, pb = mesh.positions[edges[:, 0]], mesh.positions[edges[:, 1]]
    d = pb - pa
    normal = _normals(mesh, edges)
    img = np.asarray(image, dtype=np.float64)
    # The profile across the edge at steps of SIDE / 4, from -SIDE to SIDE.
    along = np.linspace(-SIDE, SIDE, 9)
    steps, where = [], []
    for t in (0.25, 0.5, 0.75):
        p = pa + t * d
        prof = np.stack([_bilinear(img, p + s * normal) for s in along])   # (9, E, k)
        steps.append(np.abs(prof[-1] - prof[0]).max(axis=1))
        slope = np.abs(np.diff(prof, axis=0)).max(axis=2)                    # (8, E)
        mid = 0.5 * (along[:-1] + along[1:])
        total = slope.sum(axis=0)
        where.append(np.divide(mid @ slope, total, out=np.zeros_like(total), where=total > 0))
    return (edges, np.median(np.stack(steps), axis=0) * (255.0 / scale),
            np.median(np.stack(where), axis=0))


def _normals(mesh: GradientMesh, edges: np.ndarray) -> np.ndarray:
    """Unit left normals ``(E, 2)`` of edges ``a -> b``."""
    d = mesh.positions[edges[:, 1]] - mesh.positions[edges[:, 0]]
    return np.stack([-d[:, 1], d[:, 0]], axis=1) / np.hypot(*d.T)[:, None]


def snap(mesh: GradientMesh, edges: np.ndarray, offset: np.ndarray) -> GradientMesh:
    """A copy of ``mesh`` with the nodes of ``edges`` moved onto the steps beside them.

    Each node moves by the mean of ``offset * normal`` over its edges among
    ``edges`` (border nodes along their border only, image corners not at all);
    the nodes of a face the moves would break stay where they were.
    """
    n = mesh.n_nodes
    move = np.zeros((n, 2))
    count = np.zeros(n)
    shift = offset[:, None] * _normals(mesh, edges)
    for end in (0, 1):
        np.add.at(move, edges[:, end], shift)
        np.add.at(count, edges[:, end], 1)
    move[count > 0] /= count[count > 0, None]
    x, y = mesh.positions.T
    move[(x == 0) | (x == mesh.width), 0] = 0.0
    move[(y == 0) | (y == mesh.height), 1] = 0.0
    out = mesh.copy()
    out.positions = mesh.positions + move
    flat, offsets = mesh.flat_faces()
    for _ in range(_REPAIRS):
        # Faces the moves fold or crush first, all at once; then what validation finds.
        thin = np.flatnonzero(out.face_areas() < _MIN_AREA * np.maximum(mesh.face_areas(), 0))
        if thin.size:
            back = np.concatenate([mesh.faces[f] for f in thin])
        else:
            try:
                out.validate()
                return out
            except ValueError as exc:
                hit = re.match(r"face (\d+):", str(exc))
                if hit is None:
                    return mesh
                back = mesh.faces[int(hit.group(1))]
        if np.array_equal(out.positions[back], mesh.positions[back]):
            return mesh
        out.positions[back] = mesh.positions[back]
    return mesh


class TearChoice(NamedTuple):
    """What :func:`choose_tears` tried: per contrast the torn edges, corner
    overrides, PSNR gain (dB) and its score (gain less the bytes' price)."""
    contrast: float
    tears: int
    overrides: int
    gain: float
    score: float


def choose_tears(mesh: GradientMesh, image, scale: float = 1.0, reg: float = DEFAULT_REG,
                 smooth_sigma: float = DEFAULT_SMOOTH_SIGMA, max_offset: float = SIDE,
                 snap_nodes: bool = True, log: list | None = None) -> GradientMesh:
    """Tear the edges on image steps if the refit pays for its bytes.

    Parameters
    ----------
    mesh : GradientMesh
        A fitted, untorn ``"cmv"`` mesh (usually simplified and optimised).
    image : (H, W, k) float ndarray
    scale : float, optional
        The image's value range (:func:`gradmesh.pipeline.value_scale`).
    reg, smooth_sigma
        As for :func:`gradmesh.fit.fit_mesh`.
    max_offset : float, optional
        Candidates are the edges whose step lies at most this far (pixels)
        from them (:func:`edge_contrast`'s ``offset``).
    snap_nodes : bool, optional
        Move the candidates' nodes onto the step first (:func:`snap`).
    log : list, optional
        Receives a :class:`TearChoice` per contrast tried.

    Returns
    -------
    GradientMesh
        The refitted torn mesh with the best score, or ``mesh`` itself if no
        contrast scores above zero.  Deterministic.

    Raises
    ------
    ValueError
        For an invalid or non-CMV mesh or an image of the wrong shape.
    """
    from .raster import render

    img = _cmv_mesh_image(mesh, image, "choose_tears")
    edges, contrast, offset = edge_contrast(mesh, img, scale)
    near = np.abs(offset) <= max_offset
    base = float(np.mean(np.square(render(mesh) - img)))
    best, best_score = mesh, 0.0
    size = NODE_BYTES * mesh.n_nodes
    seen = 0
    for c in CONTRASTS:
        sel = (contrast >= c) & near
        pick = edges[sel]
        if len(pick) == seen or base == 0:
            continue
        seen = len(pick)
        placed = snap(mesh, pick, offset[sel]) if snap_nodes else mesh
        torn = fit_mesh(tear(placed, pick), img, reg=reg, smooth_sigma=smooth_sigma)
        mse = float(np.mean(np.square(render(torn) - img)))
        gain = 10.0 * math.log10(base / mse) if mse > 0 else math.inf
        score = gain - DB_PER_BYTE_SHARE * math.log1p(OVERRIDE_BYTES * len(torn.corners) / size)
        if log is not None:
            log.append(TearChoice(c, len(pick), len(torn.corners), gain, score))
        if score > best_score:
            best, best_score = torn, score
    return best
