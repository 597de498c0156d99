"""Quadtree start meshes: fine cells only where the image needs them.

A regular start mesh at a fine cell spends most of its nodes on smooth
regions, which the simplifier then merges back at great cost.  A quadtree
start begins with a coarse grid of ``cell * 2**levels`` and splits a cell
into four while its pixels are further than ``tol`` from a cubic polynomial
(RMS over pixels and channels, in 1/255 of the value range, the unit of the
simplifier's thresholds; degrees of freedom of the cubic taken out).  CMV
patches reproduce cubics (Li et al. 2013, Section 3), so a cell that a cubic
fits well is a face the simplifier would most likely have merged anyway;
docs/performance.md measures what the shortcut costs and saves.

Neighbouring leaves differ by at most one level (2:1 balance), so a leaf has
at most one hanging node per side: the midpoint, a corner of the two smaller
neighbours.  It is an ordinary corner of the larger face (a straight angle),
which the mesh format and CMV allow; the shared boundary is the same two
edges on both sides, so the interpolant stays continuous.

Cells are those of :meth:`GradientMesh.regular` on the fine lattice
``(rows0 * 2**levels) x (cols0 * 2**levels)``: node ``(i, j)`` of the
lattice sits at ``(width * j / cols, height * i / rows)``.
"""

from __future__ import annotations

from typing import Sequence

import numpy as np

from . import _quadtree_kernels as K
from .mesh import GradientMesh

__all__ = ["cubic_residuals", "leaf_depths", "quadtree_mesh", "lattice_nodes"]


def cubic_residuals(img: np.ndarray, rows: int, cols: int) -> np.ndarray:
    """RMS distance of each cell of a ``rows x cols`` grid from its best cubic.

    Parameters
    ----------
    img : (H, W, k) float ndarray
        Finite values.
    rows, cols : int
        Grid size, each at least 1.

    Returns
    -------
    (rows, cols) float64 ndarray
        ``sqrt(SSR / (k (N - r)))`` over the cell's N pixels (centres in the
        half-open cell) and k channels, for the least-squares cubic per
        channel; ``r`` is the rank of the cubic basis on those pixels (10
        from 4 x 4 up, less for cells one to three pixels thin); 0 for cells
        of at most ``r`` pixels.
    """
    out = np.empty((rows, cols))
    K.cubic_residuals(np.ascontiguousarray(img), rows, cols, out)
    return out


def _blocks(a: np.ndarray, level: int, levels: int) -> np.ndarray:
    """View of a fine-lattice cell array as ``(R, s, C, s)`` blocks of level ``level``."""
    s = 1 << (levels - level)
    return a.reshape(a.shape[0] // s, s, a.shape[1] // s, s)


def _expand(mask: np.ndarray, level: int, levels: int) -> np.ndarray:
    s = 1 << (levels - level)
    return np.repeat(np.repeat(mask, s, axis=0), s, axis=1)


def leaf_depths(residuals: Sequence[np.ndarray], tol: float, levels: int,
                coarse: tuple[int, int]) -> np.ndarray:
    """Depth of the leaf holding each fine cell, after splitting and 2:1 balance.

    Parameters
    ----------
    residuals : sequence of ``levels`` arrays
        ``residuals[l]`` of shape ``(rows0 * 2**l, cols0 * 2**l)``: the split
        criterion of each cell of level ``l`` (in the unit of ``tol``).
    tol : float
        A cell of level ``l < levels`` is split while its residual exceeds it.
    levels : int
        Depth of the finest cells.
    coarse : (int, int)
        ``(rows0, cols0)``, the coarse grid.

    Returns
    -------
    (rows0 * 2**levels, cols0 * 2**levels) int8 ndarray
        The level of the leaf covering each fine cell.  Leaves are aligned
        blocks of ``2**(levels - depth)`` fine cells a side, and edge
        neighbours differ by at most one level.
    """
    rows0, cols0 = coarse
    depth = np.zeros((rows0 << levels, cols0 << levels), np.int8)
    for level in range(levels):
        leaf = _blocks(depth, level, levels)[:, 0, :, 0] == level
        depth[_expand(leaf & (residuals[level] > tol), level, levels)] = level + 1
    # Balance: split any leaf with an edge neighbour two or more levels
    # deeper, until none is left (splitting only ever increases depths).
    while True:
        near = depth.copy()
        np.maximum(near[1:], depth[:-1], out=near[1:])
        np.maximum(near[:-1], depth[1:], out=near[:-1])
        np.maximum(near[:, 1:], depth[:, :-1], out=near[:, 1:])
        np.maximum(near[:, :-1], depth[:, 1:], out=near[:, :-1])
        changed = False
        for level in range(levels):
            blk = _blocks(depth, level, levels)
            leaf = (blk.max(axis=(1, 3)) == level) & (blk.min(axis=(1, 3)) == level)
            split = leaf & (_blocks(near, level, levels).max(axis=(1, 3)) > level + 1)
            if split.any():
                depth[_expand(split, level, levels)] = level + 1
                changed = True
        if not changed:
            return depth


def _leaves(depth: np.ndarray, levels: int) -> np.ndarray:
    """``(n, 3)`` int64: top-left lattice row, column and side (in fine cells) of
    every leaf, in raster order of the top-left corner."""
    out = []
    for level in range(levels + 1):
        blk = _blocks(depth, level, levels)
        leaf = (blk.max(axis=(1, 3)) == level) & (blk.min(axis=(1, 3)) == level)
        s = 1 << (levels - level)
        i, j = np.nonzero(leaf)
        out.append(np.stack([i * s, j * s, np.full(len(i), s)], axis=1))
    leaves = np.concatenate(out).astype(np.int64)
    return leaves[np.lexsort((leaves[:, 1], leaves[:, 0]))]


def lattice_nodes(depth: np.ndarray, levels: int) -> tuple[np.ndarray, np.ndarray]:
    """The leaves (as :func:`_leaves`) and the ``(rows + 1, cols + 1)`` bool mask
    of lattice points that are a corner of some leaf (the mesh's nodes)."""
    leaves = _leaves(depth, levels)
    used = np.zeros((depth.shape[0] + 1, depth.shape[1] + 1), bool)
    i, j, s = leaves.T
    for di, dj in ((0, 0), (0, 1), (1, 1), (1, 0)):
        used[i + di * s, j + dj * s] = True
    return leaves, used


def quadtree_mesh(width: int, height: int, depth: np.ndarray, levels: int,
                  channels: Sequence[str]) -> GradientMesh:
    """The mesh of a balanced quadtree, zero colours and gradients.

    Parameters
    ----------
    width, height : int
        Image size.
    depth : (rows, cols) int8 ndarray
        From :func:`leaf_depths`.
    levels : int
    channels : sequence of str

    Returns
    -------
    GradientMesh
        One face per leaf, in raster order of the top-left corners; each
        loop runs top-left, top-right, bottom-right, bottom-left (positive
        shoelace area, y down) with the midpoint of a side between its ends
        where it is a node.  Nodes are numbered in raster order of the lattice.
    """
    rows, cols = depth.shape
    leaves, used = lattice_nodes(depth, levels)
    index = np.full(used.shape, -1, np.int64)
    index[used] = np.arange(int(used.sum()))
    gi, gj = np.nonzero(used)
    positions = np.stack([width * gj / cols, height * gi / rows], axis=1)
    i, j, s = leaves.T
    h = s // 2
    # Corners and side midpoints in loop order; a midpoint is -1 where it is
    # not a node (always so for leaves one fine cell wide: h = 0 lands on a
    # corner, which is masked out below).
    ring = [(i, j), (i, j + h), (i, j + s), (i + h, j + s), (i + s, j + s), (i + s, j + h),
            (i + s, j), (i + h, j)]
    loops = np.stack([index[a, b] for a, b in ring], axis=1)
    loops[:, 1::2][np.broadcast_to((h == 0)[:, None], (len(h), 4))] = -1
    faces = [row[row >= 0] for row in loops]
    # Valid by construction (leaves tile the image, every node on a side is a
    # corner of the loop; tested against the full validation).
    return GradientMesh._valid_by_construction(positions, faces, width, height, channels)
