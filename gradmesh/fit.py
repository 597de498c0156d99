"""Least-squares fitting of node colours and gradients to an image.

For a fixed mesh geometry the CMV render is linear in the node data, so the
colours and gradients that minimize the squared difference between the
render and the image over every pixel solve a sparse linear least-squares
problem.  With node j's unknowns ``[f_j, gx_j, gy_j]`` at ``3j, 3j + 1,
3j + 2``, the normal matrix ``G = W^T W`` (W: pixels x unknowns, the CMV
weights of each pixel on the corners of its face) is the same for every
channel, so it is formed and solved once (factorized, or iterated on
all channels together) with every channel a right-hand side column.

A torn mesh (:meth:`GradientMesh.corner_sectors`) has one set of unknowns
per sector of a node's corners instead of per node: the same equations with
the corners' sectors as the unknowns' indices (an untorn mesh's sectors are
its nodes).

A small Tikhonov term pulls each unknown towards a prior ``x0``: the
Gaussian-smoothed image's value and derivatives sampled bilinearly at the
node.  Unknown u gets weight ``reg * G[u, u]`` (Marquardt's scaling, so
``reg`` is relative to the data weight of that very unknown: dimensionless
and independent of image, cell size and channel count; a node that covers
no pixel centre takes a tiny floor weight and so exactly its prior).  The
prior decides what the pixels leave (nearly) undetermined: cells of a pixel
or two, pixel-less faces.  Measured on ``samples/`` against ``reg = 0``,
``reg = 1e-4`` costs under 0.002 dB at cells of 16 and 8 pixels and 0.1 dB
at 2 pixels, where it keeps the derivatives near the image's (``reg = 0``
reaches 750 per pixel there); ``1e-2`` costs 0.9 dB on the smooth sample.

Gradients are per pixel in mesh coordinates (x = column, y = row down).
Results are deterministic: every sum is formed in a fixed order whatever
the number of threads.

Functions
---------
fit_regular
    Build a regular grid mesh over the image and fit it.
fit_mesh
    Refit the colours and gradients of any mesh topology.
grid_shape
    The ``(rows, cols)`` of the regular grid for a cell size.
"""

from __future__ import annotations

import math
import numbers
from collections.abc import Callable, Sequence
from typing import NamedTuple

import cv2
import numpy as np
import scipy.sparse as sp
from scipy.sparse.linalg import splu

from . import _checks, _fit_kernels as K
from ._threads import balanced_order
from .io import CHANNEL_NAMES
from .mesh import GradientMesh

__all__ = ["fit_regular", "fit_quadtree", "quadtree_lattice", "fit_mesh", "grid_shape", "cell_for_nodes", "DEFAULT_CELL", "DEFAULT_REG",
           "DEFAULT_SMOOTH_SIGMA", "Pins"]

DEFAULT_CELL = 16
DEFAULT_REG = 1e-4
DEFAULT_SMOOTH_SIGMA = 1.0
# Quadtree start (fit_quadtree): levels below the coarse grid, split bound
# (the pipeline uses the smaller of it and the threshold).
DEFAULT_LEVELS = 3
DEFAULT_QUADTREE_TOL = 8.0
# Weight floor, relative to the mean diagonal of the same kind of unknown
# (value, d/dx or d/dy), for unknowns no pixel depends on: any positive
# value makes them well posed, and their rows are decoupled anyway.
_FLOOR = 1e-12
# Sectors at torn nodes: the least prior weight, relative to the mean diagonal
# of the kind of unknown, and how far (px) from the node into the sector the
# prior is sampled (see _sector_points).
_TORN_REG = 1e-5
_TORN_PRIOR = 1.0
# Quantum (pixels) to which cell corner offsets are rounded when grouping
# cells into templates: far below any weight-relevant shift, far above the
# rounding error of the grid positions (width * j / cols).
_KEY_QUANTUM = 2.0 ** -32
# At most this many template weight bytes per byte of the float32 image are
# held at once (templates are processed in chunks), but at least 64 K rows.
_TEMPLATE_MEMORY = 1.0
_MIN_TEMPLATE_ROWS = 1 << 16
# Conjugate gradients: relative residual per channel, the iterations after
# which the direct solver takes over, and the node count from which CG is
# used at all.  Measured with the Schwarz preconditioner (fit of astronaut):
# SuperLU is faster up to about 2000 nodes (1089: 0.030 against 0.039 s),
# CG from there (4225: 0.14 against 0.077 s; 16641: 1.06 against 0.33 s).
_CG_RTOL = 1e-11
_CG_MAXITER = 2000
_CG_MIN_NODES = 2_000
# A face's squared error from its normal equations is a difference of sums of
# squares, off by up to 55 machine epsilons of them against a render (1 MP
# and 0.3 MP photographs, cell 8 and the default preset; 1.2e-14).  Below
# this fraction of them it could be off by more than 1e-9 of itself (the
# optimiser's move tolerance), so fit_mesh(face_errors=True) gives NaN there.
_RESIDUAL_TOL = 1e-5

Progress = Callable[[str, float], None]


class Pins(NamedTuple):
    """Node data fixed in advance, for the nodes at given positions.

    A fit with pins solves the least squares for the other nodes only, the
    pinned nodes keeping exactly these colours and gradients; the simplifier
    keeps pinned nodes and the optimiser does not move them.  Nodes are
    found by exact position, so pins survive renumbering (simplification).

    Attributes
    ----------
    positions : (m, 2) float64
    colors : (m, k) float64
    gradients : (m, k, 2) float64
    """

    positions: np.ndarray
    colors: np.ndarray
    gradients: np.ndarray

    def match(self, mesh: GradientMesh) -> np.ndarray:
        """Index of the mesh node at each pin's position ``(m,) int64``.

        Raises
        ------
        ValueError
            If some pin has no node at its exact position.
        """
        where = {(float(x), float(y)): i for i, (x, y) in enumerate(mesh.positions)}
        found = np.array([where.get((float(x), float(y)), -1) for x, y in self.positions],
                         np.int64)
        if (found < 0).any():
            x, y = self.positions[int(np.flatnonzero(found < 0)[0])]
            raise ValueError(f"no node of the mesh at pinned position ({x}, {y})")
        return found

    def mask(self, mesh: GradientMesh) -> np.ndarray:
        """``(N,) bool``: the mesh's pinned nodes."""
        out = np.zeros(mesh.n_nodes, bool)
        out[self.match(mesh)] = True
        return out


def grid_shape(height: int, width: int, cell: float = DEFAULT_CELL,
               grid: tuple[int, int] | None = None) -> tuple[int, int]:
    """Number of cell rows and columns of the regular grid over an image.

    Parameters
    ----------
    height, width : int
        Image size in pixels.
    cell : float, optional
        Target cell size in pixels, a real number >= 1 (ignored if ``grid``
        is given).  ``rows = max(1, round(height / cell))`` and likewise
        ``cols``, with Python's round (half to even), so the cells are
        ``height / rows`` by ``width / cols`` pixels, at least one pixel.
    grid : (int, int), optional
        ``(rows, cols)`` directly; each in ``1..height`` resp. ``1..width``.

    Returns
    -------
    (int, int)

    Raises
    ------
    ValueError
        For a cell that is not a finite number >= 1, or a grid that is not
        two positive integers with at most one cell per pixel.
    """
    if grid is not None:
        if (isinstance(grid, (str, bytes)) or not isinstance(grid, Sequence | np.ndarray)
                or len(grid) != 2
                or not all(isinstance(g, numbers.Integral) and not isinstance(g, bool)
                           for g in grid)):
            raise ValueError(f"grid must be two integers (rows, cols), got {grid!r}")
        rows, cols = int(grid[0]), int(grid[1])
        if not (1 <= rows <= height and 1 <= cols <= width):
            raise ValueError(f"grid (rows, cols) must be in 1..{height} x 1..{width} (at most "
                             f"one cell per pixel) for a {width}x{height} image, got {grid!r}")
        return rows, cols
    cell = _checks.real(cell, "cell", 1, unit="pixels")
    return max(1, round(height / cell)), max(1, round(width / cell))


def grid_for_nodes(height: int, width: int, nodes: int) -> tuple[int, int]:
    """Cell rows and columns of a regular grid with about ``nodes`` nodes.

    The cells keep the image's aspect ratio; used to compare an adaptive mesh
    with a regular one of the same size.
    """
    if nodes < 4:
        raise ValueError(f"a grid has at least 4 nodes, got {nodes}")
    cols = max(1, round(math.sqrt(nodes * width / height)) - 1)
    rows = max(1, round(nodes / (cols + 1)) - 1)
    return min(rows, height), min(cols, width)


def cell_for_nodes(height: int, width: int, cell: float, max_nodes: int) -> float:
    """The cell size to start from: ``cell``, grown if its grid has more than ``max_nodes`` nodes.

    The simplifier's time grows with the nodes it starts from, so a preset
    starts fine on small images and caps the start on large ones.

    Parameters
    ----------
    height, width : int
        Image size in pixels.
    cell : float
        Preferred cell size, >= 1.
    max_nodes : int
        Most nodes of the regular start, >= 4.

    Returns
    -------
    float
        ``cell`` if :func:`grid_shape` gives it at most ``max_nodes`` nodes,
        else the smallest multiple of 1/64 pixel that does.

    Raises
    ------
    ValueError
        For ``max_nodes < 4`` or a cell :func:`grid_shape` refuses.
    """
    _checks.integer(max_nodes, "max_nodes", 4)

    def nodes(c):
        rows, cols = grid_shape(height, width, c)
        return (rows + 1) * (cols + 1)

    if nodes(cell) <= max_nodes:
        return cell
    # The node count never rises with the cell: bisect on 1/64 px steps.
    lo = math.floor(cell * 64)
    hi = max(lo + 1, math.ceil(math.sqrt(height * width / max_nodes) * 64))
    while nodes(hi / 64) > max_nodes:
        hi *= 2
    while hi - lo > 1:
        mid = (lo + hi) // 2
        if nodes(mid / 64) <= max_nodes:
            hi = mid
        else:
            lo = mid
    return hi / 64


def fit_regular(pixels, cell: float = DEFAULT_CELL, grid: tuple[int, int] | None = None,
                reg: float = DEFAULT_REG, smooth_sigma: float = DEFAULT_SMOOTH_SIGMA,
                channels: Sequence[str] | None = None,
                progress: Progress | None = None) -> GradientMesh:
    """Fit a regular grid gradient mesh to an image by linear least squares.

    Parameters
    ----------
    pixels : ndarray, float, shape (H, W, k)
        The image, finite values (float32 is used as is, other float types
        as float64).
    cell : float, optional
        Cell size in pixels, >= 1; see :func:`grid_shape`.
    grid : (int, int), optional
        ``(rows, cols)`` of cells, overriding ``cell``.
    reg : float, optional
        Relative Tikhonov weight (>= 0) towards the smoothed image's values
        and derivatives; see the module notes.  0 gives the plain least
        squares, which is ill-posed for cells of a pixel or two.
    smooth_sigma : float, optional
        Standard deviation in pixels (>= 0) of the Gaussian applied before
        taking the prior's values and derivatives.
    channels : sequence of str, optional
        Channel names, length k; by default :data:`gradmesh.io.CHANNEL_NAMES`
        for k = 1..4 (required for other k).
    progress : callable, optional
        Called as ``progress(stage, fraction)``, stage ``"assemble"`` or
        ``"solve"``, fraction from 0 to 1.

    Returns
    -------
    GradientMesh
        ``(rows + 1) * (cols + 1)`` nodes laid out as by
        :meth:`GradientMesh.regular` (the last row and column on the image
        border), interpolant ``"cmv"``, with the fitted ``colors (N, k)``
        and ``gradients (N, k, 2)`` (per pixel).

    Raises
    ------
    ValueError
        For pixels that are not a finite float ``(H, W, k)`` array, a bad
        ``cell``, ``grid``, ``reg``, ``smooth_sigma`` or ``channels``, or a
        singular system (only possible with ``reg = 0``).

    Notes
    -----
    A pixel's CMV weights depend only on its offset in its cell, so cells
    that are integer translates of each other share them: weights and Gram
    matrix are computed once per distinct cell and only the right-hand
    sides per cell.  Distinct cells: one when the cell size divides the
    image (1024 x 1024 or 1920 x 1080 at cell 8), 17 for 1920 x 1080 at
    cell 16, 961 of 3844 for 1000 x 1000 at cell 16; in the worst case
    (1021 x 1023) every cell, which costs about as much as :func:`fit_mesh`.
    """
    img = _as_image(pixels)
    height, width, k = img.shape
    names = _channel_names(channels, k)
    rows, cols = grid_shape(height, width, cell, grid)
    reg, smooth_sigma = _check_weights(reg, smooth_sigma)
    mesh = GradientMesh.regular(width, height, rows, cols, names)
    return _fit(mesh, img, reg, smooth_sigma, progress, _template_equations)


def quadtree_lattice(height: int, width: int, cell: float, levels: int,
                     max_nodes: int | None = None) -> tuple[int, int, int]:
    """The coarse grid ``(rows0, cols0)`` and the levels of :func:`fit_quadtree`.

    The coarse cells are about ``cell * 2**levels`` pixels (:func:`grid_shape`),
    so the finest are about ``cell``.  With a budget, levels are added
    (up to 8) while the coarse grid has more than ``max_nodes / 4`` nodes, so
    the splits have room (a 4000 x 3000 image at cell 4 has 12k nodes at 32
    px); then removed while the image's short side is smaller than a coarse
    cell.  Should the coarse grid still exceed the budget (a very elongated
    image), its cells grow as :func:`cell_for_nodes` grows a grid's.
    """
    while (max_nodes is not None and levels < 8 and
           math.prod(n + 1 for n in grid_shape(height, width, cell * 2 ** levels)) > max_nodes / 4):
        levels += 1
    while levels > 0 and min(height, width) < cell * 2 ** levels:
        levels -= 1
    coarse = cell * 2 ** levels
    if max_nodes is not None:
        coarse = cell_for_nodes(height, width, coarse, max_nodes)
    rows0, cols0 = grid_shape(height, width, coarse)
    return rows0, cols0, levels


def fit_quadtree(pixels, cell: float = DEFAULT_CELL, tol: float = DEFAULT_QUADTREE_TOL,
                 levels: int = DEFAULT_LEVELS, max_nodes: int | None = None,
                 reg: float = DEFAULT_REG, smooth_sigma: float = DEFAULT_SMOOTH_SIGMA,
                 channels: Sequence[str] | None = None,
                 progress: Progress | None = None) -> GradientMesh:
    """Fit a quadtree gradient mesh: cells of ``cell`` pixels only where needed.

    The image is covered by a coarse grid of about ``cell * 2**levels``
    pixels, and cells are split in four while a cubic polynomial fits
    their pixels worse than ``tol``, down to about ``cell`` pixels; see
    :mod:`gradmesh.quadtree`.  Then the mesh is fitted as by
    :func:`fit_mesh`.

    Parameters
    ----------
    pixels : ndarray, float, shape (H, W, k)
        The image, finite values.
    cell : float, optional
        Finest cell size in pixels, >= 2.
    tol : float, optional
        Split bound: RMS distance from a cubic, in 1/255 of the value range
        (the simplifier's unit), >= 0.  0 splits every cell a cubic does not
        fit exactly (a cell of at most 10 pixels never is).
    levels : int, optional
        Levels between the coarse and the finest cells, 0..8; adjusted as
        :func:`quadtree_lattice` says.
    max_nodes : int, optional
        Raise ``tol`` (by bisection, to 0.1 %) until the mesh has at most
        this many nodes; the coarse grid, grown to the budget if need be,
        is the limit.
    reg, smooth_sigma, channels, progress
        As for :func:`fit_regular`.

    Returns
    -------
    GradientMesh
        Nodes on the lattice of the finest cells (``rows x cols`` cells over
        the image, ``rows = rows0 * 2**levels``, see :func:`quadtree_lattice`;
        the finest cells are ``height / rows`` by ``width / cols``, about
        ``cell``), faces with 4 to 8 corners.

    Raises
    ------
    ValueError
        For bad pixels, ``cell``, ``tol``, ``levels``, ``max_nodes``,
        ``reg``, ``smooth_sigma`` or ``channels``.
    """
    img = _as_image(pixels)
    reg, smooth_sigma = _check_weights(reg, smooth_sigma)
    mesh = _quadtree_topology(img, cell, tol, levels, max_nodes, channels)
    return _fit(mesh, img, reg, smooth_sigma, progress, _face_equations)


def _quadtree_topology(img: np.ndarray, cell: float, tol: float, levels: int,
                       max_nodes: int | None, channels) -> GradientMesh:
    """The unfitted mesh of :func:`fit_quadtree` (arguments checked here)."""
    from . import quadtree as Q

    height, width, k = img.shape
    names = _channel_names(channels, k)
    _checks.real(cell, "cell", 2, unit="pixels")
    tol = _checks.real(tol, "tol", 0)
    _checks.integer(levels, "levels", 0, 8)
    if max_nodes is not None:
        _checks.integer(max_nodes, "max_nodes", 4)
    rows0, cols0, levels = quadtree_lattice(height, width, cell, int(levels), max_nodes)
    # Residuals of every level's cells, in the unit of tol.
    pyramid = [255.0 * Q.cubic_residuals(img, rows0 << lv, cols0 << lv) for lv in range(levels)]
    def depths(t):
        return Q.leaf_depths(pyramid, t, levels, (rows0, cols0))

    def over(depth):
        return max_nodes is not None and Q.lattice_nodes(depth, levels)[1].sum() > max_nodes

    depth = depths(tol)
    top = max([float(p.max()) for p in pyramid], default=0.0)
    if over(depth) and top > tol:
        lo, hi = tol, top  # over budget at lo, within it at hi
        # To 0.1 % of the bound: far finer than any use of it needs.
        while not (lo > 0 and hi <= 1.001 * lo):
            mid = math.sqrt(lo * hi) if lo > 0 else hi / 1024.0
            lo, hi = (mid, hi) if over(depths(mid)) else (lo, mid)
        depth = depths(hi)
    return Q.quadtree_mesh(width, height, depth, levels, names)


def fit_mesh(mesh: GradientMesh, pixels, reg: float = DEFAULT_REG,
             smooth_sigma: float = DEFAULT_SMOOTH_SIGMA,
             progress: Progress | None = None, pins: Pins | None = None,
             face_errors: bool = False):
    """Refit the colours and gradients of a mesh to an image, keeping its geometry.

    Parameters
    ----------
    mesh : GradientMesh
        Any valid mesh with the ``"cmv"`` interpolant: faces with any number
        of corners, convex or not.
    pixels : ndarray, float, shape (mesh.height, mesh.width, mesh.n_channels)
        The image, finite values.
    reg, smooth_sigma, progress
        As for :func:`fit_regular`.
    pins : Pins, optional
        Nodes whose data are given: the others are fitted with these fixed.
    face_errors : bool, optional
        Also return the squared error of every face from its normal equations
        (no render, see :func:`gradmesh._fit_kernels.face_residuals`).

    Returns
    -------
    GradientMesh
        A copy of ``mesh`` with the same positions and faces and the fitted
        ``colors (N, k)`` and ``gradients (N, k, 2)``; pinned nodes hold
        exactly their pins' values.
    errors : ndarray, shape (n_faces,) float64
        With ``face_errors``: each face's squared error against the image in
        8-bit units (``(255 (render - image))^2`` summed over its pixel
        centres and channels, as the optimiser scores it); NaN where it is
        below ``_RESIDUAL_TOL`` of the terms that cancel in it, so rounding
        could decide it (an image the mesh reproduces nearly exactly).

    Raises
    ------
    ValueError
        For a mesh that is invalid or not CMV, pixels of the wrong shape or
        not finite floats, bad ``reg`` or ``smooth_sigma``, pins that match
        no node or do not have the mesh's channels, or a singular system
        (only possible with ``reg = 0``).
    """
    img = _cmv_mesh_image(mesh, pixels, "fit_mesh")
    reg, smooth_sigma = _check_weights(reg, smooth_sigma)
    return _fit(mesh.copy(), img, reg, smooth_sigma, progress, _face_equations, pins,
                face_errors)


class _Refits:
    """Refits of one untorn mesh topology whose nodes move in places (the
    optimiser's rounds), each with its faces' squared errors (as
    ``fit_mesh(..., face_errors=True)``).

    Each face's local normal equations are kept and recomputed only where a
    corner moved: the same sums, so the same system as :func:`fit_mesh`'s.
    Conjugate gradients start from the mesh's current data, not the prior:
    the same solution to the solver's tolerance, in fewer iterations.
    """

    def __init__(self, img: np.ndarray, reg: float, smooth_sigma: float, pins: Pins | None):
        self.img, self.reg, self.smooth_sigma, self.pins = img, reg, smooth_sigma, pins
        self.keep = None

    def __call__(self, mesh: GradientMesh) -> tuple[GradientMesh, np.ndarray]:
        mesh.validate()
        keep = self.keep

        def equations(m, img, report, sectors):
            gram, rhs, faces = _face_equations(m, img, report, sectors, keep)
            self.keep = (m.positions.copy(), faces.local)
            return gram, rhs, faces
        start = np.concatenate([mesh.colors[:, None], np.moveaxis(mesh.gradients, 2, 1)], axis=1)
        return _fit(mesh.copy(), self.img, self.reg, self.smooth_sigma, None, equations,
                    self.pins, True, start.reshape(-1, mesh.n_channels))


# ----------------------------------------------------------------------
# Validation

def _as_image(pixels) -> np.ndarray:
    arr = np.asarray(pixels)
    if arr.dtype.kind != "f":
        raise ValueError(f"pixels must be a float array, got dtype {arr.dtype}")
    if arr.ndim != 3 or 0 in arr.shape:
        raise ValueError(f"pixels must have shape (H, W, k) with H, W, k > 0, got {arr.shape}")
    finite = np.isfinite(arr)
    if not finite.all():
        r, c, ch = np.argwhere(~finite)[0]
        raise ValueError(f"pixels contain {int(finite.size - finite.sum())} non-finite values, "
                         f"first at row {r}, column {c}, channel {ch}")
    if arr.dtype != np.float32:
        arr = arr.astype(np.float64, copy=False)
    return np.ascontiguousarray(arr)


def _cmv_mesh_image(mesh: GradientMesh, pixels, caller: str) -> np.ndarray:
    """Check a valid CMV mesh and its image (as :func:`_as_image`); return the image."""
    if not isinstance(mesh, GradientMesh):
        raise ValueError(f"mesh must be a GradientMesh, got {type(mesh).__name__}")
    mesh.validate()
    if mesh.interpolant != "cmv":
        raise ValueError(f"{caller} works on the 'cmv' interpolant; the mesh uses "
                         f"{mesh.interpolant!r}")
    img = _as_image(pixels)
    expected = (mesh.height, mesh.width, mesh.n_channels)
    if img.shape != expected:
        raise ValueError(f"pixels must have shape {expected} (the mesh's height, width and "
                         f"channels), got {img.shape}")
    return img


def _channel_names(channels, k: int) -> tuple[str, ...]:
    if channels is None:
        if k not in CHANNEL_NAMES:
            raise ValueError(f"pixels have {k} channels; give their names in channels")
        return CHANNEL_NAMES[k]
    if isinstance(channels, str) or len(channels) != k:
        raise ValueError(f"channels must name the {k} channels of pixels, got {channels!r}")
    return tuple(channels)


def _check_weights(reg, smooth_sigma) -> tuple[float, float]:
    return _checks.real(reg, "reg", 0), _checks.real(smooth_sigma, "smooth_sigma", 0)


# ----------------------------------------------------------------------
# Normal equations

def _fit(mesh: GradientMesh, img: np.ndarray, reg: float, smooth_sigma: float,
         progress: Progress | None, equations, pins: Pins | None = None,
         errors: bool = False, start: np.ndarray | None = None):
    """Fill ``mesh``'s colours and gradients (in place) and return it (and with
    ``errors``, its faces' squared errors, see :func:`fit_mesh`).  ``start``
    (``(3S, k)``, the solver's layout): where conjugate gradients start, instead
    of the prior."""
    report = progress or (lambda stage, fraction: None)
    sector, owner = mesh.corner_sectors()
    where, torn = _sector_points(mesh, sector, owner)
    x0 = _prior(img, where, smooth_sigma)
    gram, rhs, faces = equations(mesh, img, report, (sector, len(owner)))
    if pins is not None:
        nodes, given = _pinned_unknowns(mesh, pins)
        _pin(gram, rhs, x0, nodes, given)
        if start is not None:
            start.reshape(len(owner), 3, -1)[nodes] = given
    report("solve", 0.0)
    u = _solve(gram, rhs, x0, reg, faces, np.repeat(torn, 3), start).reshape(len(owner), 3, -1)
    if pins is not None:
        u[nodes] = given  # exact: the solve returns them only to rounding
    report("solve", 1.0)
    mesh.set_sector_data(sector, u[:, 0], np.moveaxis(u[:, 1:], 1, 2))
    if not errors:
        return mesh
    goff, local_gram, local_rhs, sq = faces.local
    out = np.empty(len(goff) - 1)
    size = np.empty(len(goff) - 1)
    K.face_residuals(faces.nodes, faces.offsets, goff, local_gram, local_rhs, sq,
                     np.ascontiguousarray(u), out, size)
    out[out < _RESIDUAL_TOL * size] = np.nan
    return mesh, out * (255.0 * 255.0)


def _pinned_unknowns(mesh: GradientMesh, pins: Pins) -> tuple[np.ndarray, np.ndarray]:
    """The pinned nodes and their unknowns ``(m, 3, k)`` in the solver's layout."""
    k = mesh.n_channels
    colors, gradients = np.asarray(pins.colors, float), np.asarray(pins.gradients, float)
    m = len(pins.positions)
    if colors.shape != (m, k) or gradients.shape != (m, k, 2):
        raise ValueError(f"pins must have colours ({m}, {k}) and gradients ({m}, {k}, 2) for "
                         f"the mesh's {k} channels, got {colors.shape} and {gradients.shape}")
    if not (np.isfinite(colors).all() and np.isfinite(gradients).all()):
        raise ValueError("pins hold non-finite values")
    given = np.concatenate([colors[:, None, :], np.moveaxis(gradients, 2, 1)], axis=1)
    nodes = pins.match(mesh)
    if len(mesh.tears) and np.isin(nodes, mesh.tears).any():
        raise ValueError("a pinned node is on a torn edge; pins hold one colour per node")
    # An untorn node's unknowns are those of its own sector, numbered as the node.
    return nodes, given


def _pin(gram, rhs: np.ndarray, x0: np.ndarray, nodes: np.ndarray, given: np.ndarray) -> None:
    """Turn the normal equations (in place) into those of the unpinned unknowns.

    The pinned unknowns' columns move to the right-hand side and their rows
    become ``u = given``, so the system stays symmetric positive definite
    and both solvers apply unchanged; the prior of a pinned unknown is its
    value, so the regularization leaves it where it is.
    """
    indptr, indices, blocks = gram
    n = len(indptr) - 1
    k = rhs.shape[1]
    fixed = np.zeros((n, 3, k))
    fixed[nodes] = given
    rhs -= as_sparse(gram) @ fixed.reshape(3 * n, k)
    pinned = np.zeros(n, bool)
    pinned[nodes] = True
    row = np.repeat(np.arange(n), np.diff(indptr))
    blocks[pinned[row] | pinned[indices]] = 0.0
    blocks[pinned[row] & (row == indices)] = np.eye(3)
    rhs.reshape(n, 3, k)[nodes] = given
    x0.reshape(n, 3, k)[nodes] = given


def _sector_points(mesh: GradientMesh, sector: np.ndarray, owner: np.ndarray):
    """Where each sector's prior is sampled, and which sectors are at a torn node.

    A node's own position, but for the sectors of a node on a torn edge: there
    :data:`_TORN_PRIOR` px from the node towards the mean of its faces'
    centroids in the sector, so that each side of a step gets its own side's
    value, not the blur across it.
    """
    n = mesh.n_nodes
    pos = mesh.positions[owner]
    torn = np.zeros(len(owner), bool)
    if not len(mesh.tears):
        return pos, torn
    torn[np.unique(mesh.tears)] = True
    torn[n:] = True
    flat, offsets = mesh.flat_faces()
    corners = mesh.positions[flat]
    centroid = np.add.reduceat(corners, offsets[:-1]) / np.diff(offsets)[:, None]
    toward = np.zeros((len(owner), 2))
    np.add.at(toward, sector, np.repeat(centroid, np.diff(offsets), axis=0) - corners)
    length = np.hypot(*toward.T)
    move = torn & (length > 0)
    pos = pos.copy()
    pos[move] += _TORN_PRIOR * toward[move] / length[move, None]
    np.clip(pos, 0.0, [mesh.width, mesh.height], out=pos)
    return pos, torn


def _flat(mesh: GradientMesh):
    """Flat node list, offsets, corner positions and cumulative n^2 of the faces."""
    nodes, offsets = mesh.flat_faces()
    corners = np.ascontiguousarray(mesh.positions[nodes])
    goff = np.concatenate([[0], np.cumsum(np.diff(offsets) ** 2)])
    return nodes, offsets, corners, goff


def _face_equations(mesh: GradientMesh, img: np.ndarray, report: Progress, sectors=None,
                    keep=None):
    """Normal equations of any mesh: every face's weights from its own pixels.

    The unknowns are those of ``sectors``, ``(sector (C,), S)`` of
    :meth:`GradientMesh.corner_sectors` (the nodes, and a torn mesh's other
    sectors); by default the mesh's own.  ``keep``: ``(positions, local)`` of
    an earlier call on the same topology, whose per-face systems ``local``
    (overwritten) serve the faces none of whose corners moved since.
    """
    report("assemble", 0.0)
    height, width, k = img.shape
    _, offsets, corners, goff = _flat(mesh)
    if sectors is None:
        sector, owner = mesh.corner_sectors()
        sectors = sector, len(owner)
    # A face's work: its pixels times the squared unknowns of its Gram matrix.
    work = mesh.face_areas() * np.diff(offsets) ** 2.0
    if keep is None:
        local_gram = np.empty(9 * goff[-1])
        local_rhs = np.empty((3 * offsets[-1], k))
        sq = np.empty((len(offsets) - 1, k))
        order = balanced_order(work)
    else:
        before, (_, local_gram, local_rhs, sq) = keep
        moved = (before != mesh.positions).any(axis=1)
        redo = np.flatnonzero(np.logical_or.reduceat(moved[mesh.flat_faces()[0]], offsets[:-1]))
        order = redo[balanced_order(work[redo])]
    K.face_normal_equations(corners, offsets, goff, order, img.reshape(-1, k), height, width,
                            local_gram, local_rhs, sq)
    gram, rhs, faces = _global(sectors[1], sectors[0], offsets, local_gram, 9 * goff[:-1],
                               local_rhs)
    report("assemble", 1.0)
    return gram, rhs, faces._replace(local=(goff, local_gram, local_rhs, sq))


def _template_equations(mesh: GradientMesh, img: np.ndarray, report: Progress, sectors=None):
    """Normal equations of a :meth:`GradientMesh.regular` mesh, weights shared per template
    (an untorn mesh: its sectors are its nodes, ``sectors`` is not used).

    A cell's template is the size of its pixel box and the position of its
    corners relative to the box's first pixel (rounded to ``_KEY_QUANTUM``):
    cells with equal templates are integer translates of each other, so
    their pixels have the same weights in the same (row-major) order.
    """
    report("assemble", 0.0)
    height, width, k = img.shape
    nodes, offsets, corners, goff = _flat(mesh)
    box = K.pixel_boxes(corners, offsets, height, width)
    quad = corners.reshape(-1, 4, 2)
    # Corners 0 and 2 of a regular cell are its top-left and bottom-right.
    rel = np.concatenate([quad[:, [0, 2], 0] - box[:, 2:3], quad[:, [0, 2], 1] - box[:, 0:1]],
                         axis=1)
    key = np.concatenate([box[:, [1, 3]], np.round(rel / _KEY_QUANTUM).astype(np.int64)], axis=1)
    rep, template = _unique_rows(key)
    sizes = box[rep, 1] * box[rep, 3]
    order = np.argsort(template, kind="stable")
    first = np.searchsorted(template[order], np.arange(len(rep) + 1))
    gram_t = np.empty((len(rep), 12, 12))
    local_rhs = np.empty((3 * offsets[-1], k))
    budget = max(_MIN_TEMPLATE_ROWS, int(_TEMPLATE_MEMORY * img.size * 4 / (12 * 8)))
    cum = np.concatenate([[0], np.cumsum(sizes)])
    t0 = 0
    while t0 < len(rep):
        # Templates t0..t1-1: as many as fit the budget, at least one.
        t1 = max(t0 + 1, int(np.searchsorted(cum, cum[t0] + budget, side="right")) - 1)
        woff = cum[t0:t1 + 1] - cum[t0]
        weights = np.empty((woff[-1], 12))
        K.template_weights(corners, offsets, rep[t0:t1], woff, height, width, weights,
                           gram_t[t0:t1])
        faces = order[first[t0]:first[t1]]
        K.template_rhs(offsets, box, faces, template[faces] - t0, weights, woff,
                       img.reshape(-1, k), width, local_rhs)
        if t1 < len(rep):
            report("assemble", t1 / len(rep))
        t0 = t1
    # Every cell reads its template's Gram matrix in place.
    gram, rhs, faces = _global(mesh.n_nodes, nodes, offsets, gram_t.ravel(), 144 * template,
                               local_rhs)
    # A cell's local system (the blocks among its corners, scaled by their
    # diagonals) sums the Gram matrices of the 3 x 3 cells around it, in the
    # same order for every cell: equal neighbourhoods of templates give
    # equal local systems (one for every interior cell when a single template
    # covers the image).
    cols = int(mesh.faces[0][3]) - 1
    cells = np.pad(template.reshape(-1, cols), 1, constant_values=-1)
    rows = cells.shape[0] - 2
    around = np.stack([cells[i:i + rows, j:j + cols] for i in range(3) for j in range(3)], -1)
    shared = _unique_rows(around.reshape(-1, 9))[1]
    report("assemble", 1.0)
    return gram, rhs, faces._replace(shared=shared)


def _unique_rows(a: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """First occurrence of every distinct row of an int64 array, and each row's
    class (classes numbered in byte order): the partition of
    ``np.unique(axis=0)``, 4x faster with rows viewed as single byte strings."""
    rows = np.ascontiguousarray(a).view(np.dtype((np.void, 8 * a.shape[1]))).ravel()
    _, first, inverse = np.unique(rows, return_index=True, return_inverse=True)
    return first, inverse.ravel()


class _Faces(NamedTuple):
    """The face loops (``nodes``, ``offsets``) with the face of every corner and
    the corners of every node (``ptr``, ``corner``: CSR over nodes, in face
    order), for the preconditioner.  ``shared``: faces with equal values have
    equal local systems (None: take every face as distinct).  ``local``: the
    per-face systems ``(goff, gram, rhs, sq)`` of ``_face_equations`` (see
    :func:`gradmesh._fit_kernels.face_residuals`), or None."""
    nodes: np.ndarray
    offsets: np.ndarray
    face_of: np.ndarray
    ptr: np.ndarray
    corner: np.ndarray
    shared: np.ndarray | None = None
    local: tuple | None = None


def _global(n, nodes, offsets, gram, gram_off, local_rhs):
    """Sum per-face Gram matrices (face f's at ``gram[gram_off[f]:]``) and
    right-hand sides into the global Gram matrix, as 3x3 blocks per node pair
    ``(indptr, indices, blocks)`` (CSR over nodes, columns sorted), and
    ``R (3N, k)``; and the :class:`_Faces`."""
    face_of = K.corner_faces(offsets)
    ptr, corner = K.node_corners(nodes, n)
    indptr, indices = K.block_pattern(nodes, offsets, face_of, ptr, corner)
    blocks = np.empty((len(indices), 3, 3))
    K.assemble_blocks(nodes, offsets, face_of, ptr, corner, gram, gram_off, indptr, indices,
                      blocks)
    rhs = np.empty((3 * n, local_rhs.shape[1]))
    K.scatter_rhs(ptr, corner, local_rhs, rhs)
    return (indptr, indices, blocks), rhs, _Faces(nodes, offsets, face_of, ptr, corner)


# ----------------------------------------------------------------------
# Prior and solve

def _prior(img: np.ndarray, positions: np.ndarray, sigma: float) -> np.ndarray:
    """Smoothed value, d/dx and d/dy of the image at each node, as ``(3N, k)``.

    Computed in float32 (it is only a regularization target).  The image is
    extended by odd reflection (``2 f[0] - f[i]``), which continues linear
    ramps: blur and derivatives are not flattened at the border, and
    sampling a border node half a pixel outside the first pixel centre
    extrapolates linearly instead of clamping.  The Scharr kernel's weights
    sum to 32 per unit step, hence its scale.
    """
    height, width, k = img.shape
    radius = max(1, math.ceil(3.0 * sigma)) if sigma > 0 else 0
    pad = radius + 2
    work = np.pad(img.astype(np.float32, copy=False), ((pad, pad), (pad, pad), (0, 0)),
                  mode="reflect", reflect_type="odd")
    if sigma > 0:
        work = cv2.GaussianBlur(work, (2 * radius + 1, 2 * radius + 1), sigma,
                                borderType=cv2.BORDER_REPLICATE).reshape(work.shape)
    # Keep a margin of 2: 1 to sample the border nodes from, 1 more for Scharr.
    work = np.ascontiguousarray(work[radius:pad + height + 2, radius:pad + width + 2])
    out = np.empty((len(positions), 3, k))
    out[:, 0] = _bilinear(work[1:-1, 1:-1], positions)
    for a, (dx, dy) in ((1, (1, 0)), (2, (0, 1))):
        deriv = cv2.Scharr(work, cv2.CV_32F, dx, dy, scale=1.0 / 32.0).reshape(work.shape)
        out[:, a] = _bilinear(deriv[1:-1, 1:-1], positions)
    return out.reshape(-1, k)


def _bilinear(img: np.ndarray, positions: np.ndarray) -> np.ndarray:
    """Bilinear samples ``(N, k)`` at mesh points of ``img (H + 2, W + 2, k)``, the
    image with a margin of one pixel: its pixel (r, c) is the sample at
    ``(c - 0.5, r - 0.5)``."""
    height, width = img.shape[:2]
    u = np.clip(positions[:, 0] + 0.5, 0.0, width - 1)
    v = np.clip(positions[:, 1] + 0.5, 0.0, height - 1)
    c0 = np.minimum(np.floor(u).astype(np.int64), width - 2)
    r0 = np.minimum(np.floor(v).astype(np.int64), height - 2)
    fu = (u - c0)[:, None]
    fv = (v - r0)[:, None]
    top = img[r0, c0] * (1.0 - fu) + img[r0, c0 + 1] * fu
    bottom = img[r0 + 1, c0] * (1.0 - fu) + img[r0 + 1, c0 + 1] * fu
    return top * (1.0 - fv) + bottom * fv


def _solve(gram, rhs: np.ndarray, x0: np.ndarray, reg: float, faces: _Faces,
           torn: np.ndarray | None = None, start: np.ndarray | None = None) -> np.ndarray:
    """Minimize ``|W u - b|^2 + sum_u lam_u (u - x0_u)^2`` for all channels at once.

    ``gram = W^T W`` as node blocks (see ``_global``; its blocks are
    overwritten), ``rhs = W^T b``.  The SPD matrix is scaled to unit
    diagonal (unknowns of very different face sizes then have comparable
    pivots) and solved by conjugate gradients, started from the prior, to a
    relative residual of ``_CG_RTOL`` per channel.  The preconditioner is
    additive Schwarz over the faces: each face's local system (the unknowns
    of its corners) solved exactly, the corrections summed.  It takes a
    third of the iterations of the 3x3 block Jacobi preconditioner (36
    against 101 at cell 2): at cells of a few pixels the weakly determined
    directions couple the neighbouring nodes of a cell.  The matrix is a
    mass-matrix-like Gram plus a diagonal, so its condition does not grow
    with the mesh size (a direct factorization's fill grows faster than
    linearly).  Below ``_CG_MIN_NODES`` nodes, with ``reg = 0``, or should
    CG not converge in ``_CG_MAXITER`` iterations, SuperLU solves it
    directly (and detects a singular system).
    """
    indptr, indices, a = gram
    n = len(indptr) - 1
    k = rhs.shape[1]
    dslot = K.diagonal_slots(indptr, indices)
    diag = np.diagonal(a[dslot], axis1=1, axis2=2).ravel()
    kind_mean = diag.reshape(-1, 3).mean(axis=0)
    lam = reg * np.maximum(diag, _FLOOR * np.tile(kind_mean, len(diag) // 3))
    if reg > 0 and torn is not None and torn.any():
        # A sector beside a tear may see a sliver of pixels only: its unknowns
        # get at least _TORN_REG of the mean weight of their kind.
        lam[torn] = np.maximum(lam[torn], _TORN_REG * np.tile(kind_mean, len(diag) // 3)[torn])
    total = diag + lam
    if not (total > 0).all():
        node = int(np.flatnonzero(total <= 0)[0]) // 3
        raise ValueError(f"node {node} influences no pixel; the least-squares system is "
                         "singular without regularization (use reg > 0)")
    scale = 1.0 / np.sqrt(total)
    K.scale_blocks(indptr, indices, a, scale, lam * scale * scale)
    b = (scale[:, None] * (rhs + lam[:, None] * x0)).reshape(n, 3, k)
    # Without regularization the system may be singular (cells of a pixel or
    # two), which only the direct solver detects.
    y = None
    if reg > 0 and n >= _CG_MIN_NODES:
        first = x0 if start is None else start
        y = _cg(indptr, indices, a, b, (first / scale[:, None]).reshape(n, 3, k), faces)
    if y is None:
        system = as_sparse((indptr, indices, a)).tocsc()
        try:
            lu = splu(system, permc_spec="MMD_AT_PLUS_A", diag_pivot_thresh=0.0,
                      options={"SymmetricMode": True})
        except RuntimeError as exc:  # SuperLU: "Factor is exactly singular"
            raise ValueError(f"the least-squares system is singular ({exc}); use reg > 0") from None
        y = lu.solve(b.reshape(3 * n, k))
    return scale[:, None] * y.reshape(3 * n, k)


def as_sparse(gram) -> sp.bsr_matrix:
    """The block Gram matrix of ``_global`` as a scipy sparse matrix ``(3N, 3N)``.

    Parameters
    ----------
    gram : (indptr, indices, blocks)
        CSR over nodes of the 3x3 blocks ``blocks (nnzb, 3, 3)``.

    Returns
    -------
    scipy.sparse.bsr_matrix
        Sharing ``blocks``.
    """
    indptr, indices, blocks = gram
    n = 3 * (len(indptr) - 1)
    return sp.bsr_matrix((blocks, indices, indptr), shape=(n, n))


def _cg(indptr, indices, a, b, x, faces: _Faces):
    """Preconditioned conjugate gradients on every channel at once, ``x`` updated
    in place; None if not converged (or a local system is not positive definite).

    Each iteration is three passes over the nodes: ``K.cg_step`` forms the
    new direction p and ``q = A p`` as ``A z + beta q`` (so z is the only
    vector read at the neighbours) and applies the previous step to x,
    ``K.cg_residual`` updates the residual, ``K.schwarz`` preconditions it.
    """
    k = b.shape[2]
    nodes, offsets = faces.nodes, faces.offsets
    if faces.shared is None:
        solo = np.arange(len(offsets) - 1)
        shared = solo
    else:
        shared = faces.shared
        _, solo = np.unique(shared, return_index=True)
    size = 9 * np.diff(offsets)[solo] ** 2
    inv_off = np.concatenate([[0], np.cumsum(size)[:-1]])[shared]
    inv = np.empty(size.sum())
    if not K.face_inverses(nodes, offsets, solo, inv_off, indptr, indices, a, inv):
        return None

    def precondition(r, z):
        return K.schwarz(nodes, offsets, faces.face_of, faces.ptr, faces.corner, inv, inv_off,
                         r, z)
    r = np.empty_like(b)
    K.matvec(indptr, indices, a, x, r)
    np.subtract(b, r, out=r)
    z = np.empty_like(r)
    rr = K.dots(r, r)
    rz = precondition(r, z)
    p = np.zeros_like(r)
    q = np.zeros_like(r)
    alpha = beta = np.zeros(k)
    goal = (_CG_RTOL ** 2) * K.dots(b, b)
    for _ in range(_CG_MAXITER + 1):
        if (rr <= goal).all():
            x += alpha[None, None, :] * p
            return x
        pq = K.cg_step(indptr, indices, a, z, beta, p, q, x, alpha)
        alpha = np.divide(rz, pq, out=np.zeros_like(rz), where=pq > 0)
        rr = K.cg_residual(r, q, alpha)
        rz_new = precondition(r, z)
        beta = np.divide(rz_new, rz, out=np.zeros_like(rz), where=rz > 0)
        rz = rz_new
    return None
