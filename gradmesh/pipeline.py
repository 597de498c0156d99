"""The whole vectorization of one image file: read, fit, simplify, render, measure.

``gradmesh vectorize`` and ``gradmesh batch`` both go through
:func:`vectorize_image`, so a batch writes exactly the bytes ``vectorize``
writes for the same image and options.  The function computes the contents
of the output files without writing anything, which lets a batch write them
atomically in the client process: a worker that dies, or a batch that is
interrupted, never leaves a partial file in the output directory.

Classes
-------
VectorizeOptions
    Everything that decides the output bytes.
Vectorized
    What one image gave: sizes, counts, PSNR, time and the output files' bytes.

Functions
---------
vectorize_image
    Vectorize one image file.
write_outputs
    Write the files of a :class:`Vectorized`, each atomically.
write_render
    Write a rendered image, clipped to [0, 1], atomically.
"""

from __future__ import annotations

import math
import os
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING

from . import formats
from ._atomic import atomic_write
from ._checks import real
from ._text import progress_bar
from .names import DEFAULT_TEARS, METRICS, RENDER_EXTENSIONS, START_KINDS, TEAR_MODES

if TYPE_CHECKING:
    import numpy as np

    from .simplify import Snapshot

__all__ = ["SweepPoint", "SweepResult", "VectorizeOptions", "Vectorized", "sweep", "start_mesh", "vectorize_image",
           "vectorize_mesh", "write_outputs", "write_render"]




@dataclass(frozen=True)
class VectorizeOptions:
    """Options of one vectorization; the same options give byte-identical outputs.

    Attributes
    ----------
    cell : float
        Start cell size in pixels, 2..4096: the regular grid's, or the
        quadtree's finest (ignored when ``grid`` is set).
    threshold : float
        Simplify up to this cost (in 1/255 of the image's range, see
        :func:`value_scale`, measured by ``metric``; finite, >= 0); 0 keeps
        the start mesh.
    grid : (int, int) or None
        ``(rows, cols)`` of cells, overriding ``cell``.
    refit : bool
        Refit the node data on the simplified topology.
    render : str or None
        Also produce the rendered image, in the format of this file extension:
        ``".png"``, ``".tif"``, ``".tiff"`` or ``".exr"``.
    bits : {8, 16, 32} or None
        Bit depth of the rendered image (32 = float); None: the input's, as
        far as the format allows (PNG at most 16, EXR always float).
    max_memory : int or None
        Refuse, before fitting, a fit estimated to need more bytes
        (:mod:`gradmesh._memory`); None: the memory available.
    mesh_format : {"json", "gmz"}
        The mesh file's format (see ``docs/mesh-format.md``).
    exact : bool
        For ``gmz``: keep float64 values losslessly.
    file_loss : float
        For ``gmz`` (not ``exact``): the PSNR against the image, in dB, that
        quantising may lose (0..10; see :func:`gradmesh.formats.gmz.quantise`).
    optimize : int
        Rounds of node position optimisation after simplifying (0 = none;
        see :func:`gradmesh.optimize.optimize_positions`); where a refit is
        cheap next to a sweep, two or four times as many rounds of one sweep
        each (:func:`gradmesh.optimize.schedule` decides from the mesh).
    max_start_nodes : int or None
        With ``grid`` unset: at most this many start nodes.  A regular start
        grows ``cell`` (see :func:`gradmesh.fit.cell_for_nodes`), a quadtree
        start raises its split bound (see :func:`gradmesh.fit.fit_quadtree`);
        None: ``cell`` as given.
    metric : {"rms", "area", "max", "p95"}
        The simplifier's cost (see :mod:`gradmesh.simplify`).
    start : {"grid", "quadtree"}
        The start mesh: the regular grid at ``cell``, or a quadtree with cells
        of ``cell`` pixels only where a cubic misses the image by more than
        ``threshold`` or :data:`gradmesh.fit.DEFAULT_QUADTREE_TOL` (8),
        whichever is smaller (:func:`gradmesh.fit.fit_quadtree`; ignored
        with ``grid``).
    tears : {"auto", "off"}
        ``auto``: last, tear the mesh edges on image steps where the refit
        pays for the bytes (:func:`gradmesh.tears.choose_tears`); ``off``: an
        untorn mesh.
    """

    cell: float
    threshold: float
    grid: tuple[int, int] | None = None
    refit: bool = True
    render: str | None = None
    bits: int | None = None
    mesh_format: str = "json"
    exact: bool = False
    file_loss: float = formats.gmz.DEFAULT_FILE_LOSS
    optimize: int = 0
    max_memory: int | None = None
    max_start_nodes: int | None = None
    start: str = "grid"
    metric: str = "rms"
    tears: str = DEFAULT_TEARS

    @property
    def quadtree(self) -> bool:
        """Whether the start is a quadtree (``start``, unless ``grid`` is set)."""
        return self.start == "quadtree" and self.grid is None

    @property
    def mesh_suffix(self) -> str:
        """Extension of the mesh file."""
        return "." + self.mesh_format

    def __post_init__(self):
        if not (math.isfinite(self.cell) and 2.0 <= self.cell <= 4096.0):
            raise ValueError(f"cell must be in [2, 4096], got {self.cell}")
        if not (math.isfinite(self.threshold) and self.threshold >= 0):
            raise ValueError(f"threshold must be finite and >= 0, got {self.threshold}")
        if self.grid is not None and (len(self.grid) != 2 or min(self.grid) < 1):
            raise ValueError(f"grid must be (rows, cols) with both >= 1, got {self.grid}")
        if self.render is not None and self.render not in RENDER_EXTENSIONS:
            raise ValueError(f"render must be one of {', '.join(RENDER_EXTENSIONS)}, got "
                             f"{self.render!r}")
        if self.bits not in (None, 8, 16, 32):
            raise ValueError(f"bits must be 8, 16, 32 or None (the input's), got {self.bits}")
        if not (isinstance(self.optimize, int) and 0 <= self.optimize <= 1000):
            raise ValueError(f"optimize must be a number of rounds in 0..1000, got {self.optimize}")
        if self.max_start_nodes is not None and not (
                isinstance(self.max_start_nodes, int) and self.max_start_nodes >= 4):
            raise ValueError(f"max_start_nodes must be an integer >= 4, got {self.max_start_nodes}")
        if self.metric not in METRICS:
            raise ValueError(f"metric must be one of {', '.join(METRICS)}, got {self.metric!r}")
        if self.start not in START_KINDS:
            raise ValueError(f"start must be one of {', '.join(START_KINDS)}, got {self.start!r}")
        if real(self.file_loss, "file_loss", 0.0, unit="dB") > 10:
            raise ValueError(f"file_loss must be at most 10 dB, got {self.file_loss!r}")
        if self.tears not in TEAR_MODES:
            raise ValueError(f"tears must be one of {', '.join(TEAR_MODES)}, got {self.tears!r}")
        if self.mesh_format not in ("json", "gmz"):
            raise ValueError(f"mesh format must be json or gmz, got {self.mesh_format!r}")


@dataclass(frozen=True)
class Vectorized:
    """The result of :func:`vectorize_image`.

    Attributes
    ----------
    width, height : int
        Image size in pixels.
    channels : tuple of str
        Channel names (see :data:`gradmesh.io.CHANNEL_NAMES`).
    bits : int
        Bit depth of the source samples.
    nodes, faces, scalars : int
        Size of the final mesh.
    psnr, baseline_psnr : float
        PSNR (dB) of the mesh's rendering and of the same-size raster
        baseline, both against the image.
    seconds : float
        Time from reading the image to having the output bytes.
    mesh_bytes : bytes
        The mesh file's contents.
    render_bytes : bytes or None
        The rendered image file's contents, if ``options.render``.
    """

    width: int
    height: int
    channels: tuple[str, ...]
    bits: int
    nodes: int
    faces: int
    scalars: int
    psnr: float
    baseline_psnr: float
    seconds: float
    mesh_bytes: bytes
    render_bytes: bytes | None


def write_outputs(result: Vectorized, mesh_path: str, render_path: str | None = None) -> None:
    """Write ``result``'s mesh (and rendered image, if ``render_path``), each atomically.

    The directories must exist; ``render_path`` needs ``result.render_bytes``.
    """
    for path, data in ((mesh_path, result.mesh_bytes), (render_path, result.render_bytes)):
        if path:
            with atomic_write(path) as f:
                f.write(data)


def write_render(path: str, img, bits: int) -> None:
    """Write a rendering atomically: 8/16-bit clipped to [0, 1], float (32) as is."""
    from .io import write_image

    write_image(path, img, bits=bits)


def value_scale(image) -> float:
    """The unit of costs and thresholds, times 255: 1 for integer images, for
    float ones the range between the 0.1th and 99.9th percentile of the samples
    (1 if that is 0), so presets mean the same on linear EXRs."""
    import numpy as np

    if image.bits != 32:
        return 1.0
    lo, hi = np.percentile(image.pixels, [0.1, 99.9])
    return float(hi - lo) if hi > lo else 1.0


def describe(image, scale: float) -> str:
    h, w, k = image.pixels.shape
    text = (f"{image.path}: {w}x{h}, {k} channel{'s' * (k > 1)} ({', '.join(image.channels)}), "
            f"{'float' if image.bits == 32 else str(image.bits) + '-bit'}")
    if image.bits == 32:
        text += (f", values in [{float(image.pixels.min()):.4g}, {float(image.pixels.max()):.4g}]"
                 f"; costs in units of {scale:.4g}/255 (0.1-99.9th percentile range / 255)")
    return text


class StageBar:
    """A tqdm bar fed by the fitter's ``progress(stage, fraction)`` callback.

    ``n`` is the percentage done over all ``parts`` (fits), whether or not
    the bar is shown (tqdm hides it when stderr is not a terminal).
    """

    # Share of a fit's time: assembling the normal equations, then solving.
    SHARE = {"assemble": (0.0, 0.7), "solve": (0.7, 0.3)}

    def __init__(self, desc: str, parts: int = 1):
        self.bar = progress_bar(100 * parts, desc, "%", bar_format="{desc}: {percentage:3.0f}%|"
                                                                   "{bar}| [{elapsed}<{remaining}]")
        self.part = 0
        self.n = 0.0

    def __call__(self, stage: str, fraction: float) -> None:
        start, share = self.SHARE.get(stage, (0.0, 0.0))
        target = 100 * (self.part + start + share * min(1.0, fraction))
        if target > self.n:
            self.bar.update(target - self.n)
            self.n = target

    def next_part(self) -> None:
        self.part += 1

    def close(self) -> None:
        self.bar.close()


def simplify_refit(mesh, image, thresholds, refit, progress=True, pins=None, **options):
    """Simplify ``image`` (an :class:`gradmesh.io.Image`), then refit each result with a bar;
    ``pins`` (:class:`gradmesh.fit.Pins`) are kept through both."""
    import time as _time

    from gradmesh.fit import fit_mesh
    from gradmesh.simplify import simplify

    keep = None if pins is None else pins.mask(mesh)
    snaps = simplify(mesh, image.pixels, thresholds, refit=False, progress=progress, keep=keep,
                     **options)
    if refit:
        bar = StageBar("refit", len(snaps)) if progress else (lambda stage, fraction: None)
        extra = 0.0
        try:
            for s in snaps:
                t = _time.perf_counter()
                s.mesh = fit_mesh(s.mesh, image.pixels, progress=bar, pins=pins)
                extra += _time.perf_counter() - t
                s.seconds += extra
                if progress:
                    bar.next_part()
        finally:
            if progress:
                bar.close()
    return snaps


@dataclass
class SweepPoint:
    """One threshold of :func:`sweep`: the mesh, its file, its render and its figures."""

    snapshot: Snapshot   # the simplifier's result (mesh optimised if asked)
    data: bytes          # the mesh file's bytes
    render: np.ndarray   # (H, W, k) float64
    row: dict                     # the sweep table's row (see :data:`SWEEP_COLUMNS`)


@dataclass
class SweepResult:
    """What :func:`sweep` computed; nothing is written."""

    points: list[SweepPoint]
    regular: list[tuple[int, float]]             # (scalars, PSNR) of same-size regular meshes
    unoptimized: list[tuple[int, float]] | None  # (scalars, PSNR) before optimisation


def _ssim_or_na(a, b, scale: float):
    """SSIM rounded for the table, or "n/a" where the image is smaller than its 7 x 7 window."""
    from .metrics import SSIM_MIN_SIDE, ssim

    if min(a.shape[:2]) < SSIM_MIN_SIDE:
        return "n/a"
    return round(ssim(a, b, data_range=scale), 5)


def sweep(mesh, image, thresholds, *, refit: bool = True, optimize: int = 0,
          mesh_format: str = "json", exact: bool = False,
          file_loss: float = formats.gmz.DEFAULT_FILE_LOSS,
          progress: bool = True, **options) -> SweepResult:
    """A whole threshold sweep in one pass, with the table and curves ``gradmesh simplify`` writes.

    Parameters
    ----------
    mesh : GradientMesh
        The start mesh, fitted to ``image``.
    image : gradmesh.io.Image
    thresholds : sequence of float
        Strictly increasing costs, in 1/255 of the image's range
        (:func:`value_scale`).
    refit : bool
        Refit node data on each result's topology.
    optimize : int
        Rounds of node position optimisation per result
        (:func:`gradmesh.optimize.schedule`); the row then also has
        ``psnr_unoptimized`` and ``ssim_unoptimized``.
    mesh_format : {"json", "gmz"}
        The format of each point's ``data``.
    exact : bool
        ``.gmz``: float64 values losslessly.
    file_loss : float
        ``.gmz`` (not ``exact``): the PSNR against the image (dB) quantising may lose.
    **options
        For :class:`gradmesh.simplify.Simplifier` (``metric``, ``schedule``,
        ``cap``, ``max_corners``).

    Returns
    -------
    SweepResult
        Per threshold, the mesh file's bytes, the render and the table row
        (threshold, nodes, faces, scalars, file_bytes, gmz_bytes, psnr, ssim,
        seconds); the regular meshes of the same node counts, the curve to
        beat.
    """
    from .fit import fit_regular, grid_for_nodes
    from .metrics import psnr
    from .optimize import optimize_positions, schedule
    from .raster import render

    scale = value_scale(image)
    snaps = simplify_refit(mesh, image, [t * scale for t in thresholds], refit, progress,
                           **options)
    points, unoptimized = [], []
    for t, s in zip(thresholds, snaps):
        s.threshold = t  # reported in the image's units
        img = render(s.mesh)
        extra = {}
        if optimize:
            # The kept mesh is the optimised one; the curve keeps the other.
            t0 = time.perf_counter()
            extra = {"psnr_unoptimized": round(psnr(img, image.pixels, peak=scale), 4),
                     "ssim_unoptimized": _ssim_or_na(img, image.pixels, scale)}
            unoptimized.append((s.mesh.n_scalars, extra["psnr_unoptimized"]))
            rounds, sweeps = schedule(*image.pixels.shape[:2], optimize, mesh=s.mesh)
            s.mesh = optimize_positions(s.mesh, image.pixels, rounds=rounds, sweeps=sweeps,
                                        progress=progress)
            s.seconds += time.perf_counter() - t0
            img = render(s.mesh)
        compact = formats.mesh_bytes(s.mesh, "gmz", exact, image.pixels, file_loss)
        data = compact if mesh_format == "gmz" else formats.mesh_bytes(s.mesh, mesh_format)
        row = {"threshold": t, "nodes": s.mesh.n_nodes, "faces": s.mesh.n_faces,
               "scalars": s.mesh.n_scalars, "file_bytes": len(data), "gmz_bytes": len(compact),
               "psnr": round(psnr(img, image.pixels, peak=scale), 4),
               "ssim": _ssim_or_na(img, image.pixels, scale), **extra,
               "seconds": round(s.seconds, 3)}
        points.append(SweepPoint(s, data, img, row))
    h, w = image.pixels.shape[:2]
    regular = []
    for pt in points:
        m = fit_regular(image.pixels, grid=grid_for_nodes(h, w, max(4, pt.row["nodes"])),
                        channels=image.channels)
        regular.append((m.n_scalars, psnr(render(m), image.pixels, peak=scale)))
    return SweepResult(points, regular, unoptimized or None)


def default_bits(path: str, source_bits: int) -> int:
    """The source's depth as far as the format allows: EXR float, PNG at most 16.

    ``path`` is a file name or a bare extension such as ``".png"``
    (``os.path.splitext`` reads the latter as a name without extension).
    """
    name = os.path.basename(path)
    ext = "." + name.rsplit(".", 1)[1].lower() if "." in name else ""
    if ext == ".exr":
        return 32
    return min(source_bits, 16) if ext == ".png" else source_bits


def _file_bytes(write: Callable[[str], None], suffix: str) -> bytes:
    """The bytes ``write(path)`` puts in a file (for writers that need a path)."""
    with tempfile.TemporaryDirectory(prefix="gradmesh-") as d:
        path = os.path.join(d, "out" + suffix)
        write(path)
        with open(path, "rb") as f:
            return f.read()


def quadtree_tol(options: VectorizeOptions) -> float:
    """The quadtree start's split bound: the threshold, at most
    :data:`gradmesh.fit.DEFAULT_QUADTREE_TOL` (in 1/255 of the value range)."""
    from .fit import DEFAULT_QUADTREE_TOL

    return min(options.threshold, DEFAULT_QUADTREE_TOL)


def start_mesh(pixels, options: VectorizeOptions, scale: float = 1.0, channels=None,
               progress=None, border=None):
    """The fitted start mesh of ``options`` (before simplification), and its cell.

    Parameters
    ----------
    pixels : (H, W, k) float ndarray
    options : VectorizeOptions
        ``cell``, ``grid``, ``max_start_nodes``, ``start``, ``threshold``
        (for the quadtree's split bound) and ``max_memory`` are used.
    scale : float, optional
        The image's value range (:func:`value_scale`): thresholds are in
        1/255 of it.
    channels, progress
        As for :func:`gradmesh.fit.fit_regular`.
    border : gradmesh.tiles.TileBorder, optional
        Border nodes given in advance (a tile's shared borders): the start
        topology is reshaped to them and fitted around their pinned data.

    Returns
    -------
    (GradientMesh, float)
        The mesh, and the cell size used: ``options.cell`` grown to the
        start budget for a regular start.

    Raises
    ------
    ValueError
        As :func:`gradmesh.fit.fit_regular`, or if the fit's estimated memory
        exceeds ``options.max_memory``.
    """
    from ._memory import check, fit_bytes
    from .fit import (DEFAULT_LEVELS, cell_for_nodes, fit_quadtree, fit_regular, grid_shape,
                      quadtree_lattice)

    h, w, k = pixels.shape
    cell = options.cell
    if options.grid is None and options.max_start_nodes is not None and not options.quadtree:
        cell = cell_for_nodes(h, w, cell, options.max_start_nodes)
    if options.quadtree:
        rows0, cols0, levels = quadtree_lattice(h, w, cell, DEFAULT_LEVELS,
                                                options.max_start_nodes)
        nodes = ((rows0 << levels) + 1) * ((cols0 << levels) + 1)
        if options.max_start_nodes is not None:
            nodes = min(nodes, max(options.max_start_nodes, (rows0 + 1) * (cols0 + 1)))
    else:
        rows, cols = grid_shape(h, w, cell, options.grid)
        nodes = (rows + 1) * (cols + 1)
    check(fit_bytes(h, w, k, nodes), options.max_memory,
          f"fitting {nodes} nodes to a {w}x{h} image")
    if border is not None:
        from .fit import _as_image, _quadtree_topology, fit_mesh
        from .mesh import GradientMesh

        img = _as_image(pixels)
        if options.quadtree:
            topology = _quadtree_topology(img, cell, quadtree_tol(options) * scale,
                                          DEFAULT_LEVELS, options.max_start_nodes, channels)
        else:
            rows, cols = grid_shape(h, w, cell, options.grid)
            topology = GradientMesh.regular(w, h, rows, cols, channels)
        mesh = fit_mesh(border.reshape(topology), img, progress=progress, pins=border.pins)
    elif options.quadtree:
        mesh = fit_quadtree(pixels, cell=cell, tol=quadtree_tol(options) * scale,
                            levels=DEFAULT_LEVELS, max_nodes=options.max_start_nodes,
                            channels=channels, progress=progress)
    else:
        mesh = fit_regular(pixels, cell=cell, grid=options.grid, channels=channels,
                           progress=progress)
    return mesh, cell


def vectorize_mesh(image, options: VectorizeOptions, scale: float,
                   log: Callable[[str], None], progress: bool = False, border=None,
                   cost_factor: float = 1.0):
    """The mesh of :func:`vectorize_image` before it is measured and encoded.

    Parameters
    ----------
    image : gradmesh.io.Image
    options : VectorizeOptions
    scale : float
        :func:`value_scale` of the image (of the whole image, for a tile).
    log, progress
        As for :func:`vectorize_image`.
    border : gradmesh.tiles.TileBorder, optional
        Pinned border nodes, kept through every step (see :func:`start_mesh`).
    cost_factor : float, optional
        Multiplies the simplifier's threshold (a tile's ``area`` costs are
        relative to the tile's size: see :func:`gradmesh.tiles.run_tile`).

    Returns
    -------
    (GradientMesh, list of gradmesh.optimize.Round)
        The mesh, and the optimiser's accepted rounds.
    """
    t0 = time.perf_counter()
    h, w = image.pixels.shape[:2]
    pins = None if border is None else border.pins
    done = []  # the optimiser's rounds
    bar = StageBar("fit") if progress else None
    try:
        mesh, cell = start_mesh(image.pixels, options, scale, image.channels, bar, border)
    finally:
        if bar is not None:
            bar.close()
    if options.quadtree:
        import numpy as np

        nodes, offsets = mesh.flat_faces()
        x = mesh.positions[nodes, 0]
        sides = np.maximum.reduceat(x, offsets[:-1]) - np.minimum.reduceat(x, offsets[:-1])
        log(f"quadtree mesh: {mesh.n_nodes} nodes, {mesh.n_faces} faces, cells of "
            f"{sides.min():.3g} pixels where a cubic misses by more than "
            f"{quadtree_tol(options):g}, up to {sides.max():.3g} elsewhere "
            f"({time.perf_counter() - t0:.2f} s)")
    else:
        grown = (f", cell {cell:g} (not {options.cell:g}: at most {options.max_start_nodes} "
                 "start nodes)" if cell != options.cell else "")
        log(f"regular mesh: {mesh.n_nodes} nodes, {mesh.n_faces} faces{grown} "
            f"({time.perf_counter() - t0:.2f} s)")
    if options.threshold > 0:
        limit = options.threshold * scale * cost_factor
        mesh = simplify_refit(mesh, image, limit, options.refit, progress=progress, pins=pins,
                              metric=options.metric)[0].mesh
    if options.optimize:
        from .optimize import optimize_positions, schedule

        t = time.perf_counter()
        rounds, sweeps = schedule(h, w, options.optimize, mesh=mesh)
        mesh = optimize_positions(mesh, image.pixels, rounds=rounds, sweeps=sweeps,
                                  callback=done.append, progress=progress, pins=pins)
        change = (f"RMS error {done[0].before:.3f} -> {done[-1].error:.3f}" if done
                  else "no move lowered the error")
        log(f"optimised node positions: {len(done)} of {rounds} rounds kept, "
            f"{sum(r.moves for r in done)} moves, {change} ({time.perf_counter() - t:.2f} s)")
    if options.tears == "auto":
        from .tears import choose_tears

        t = time.perf_counter()
        tried = []
        mesh = choose_tears(mesh, image.pixels, scale, log=tried)
        kept = (f"{len(mesh.tears)} torn edges, {len(mesh.corners)} corner overrides"
                if mesh.is_torn else "none kept")
        gains = ", ".join(f"{c.tears} at contrast {c.contrast:g}: {c.gain:+.2f} dB" for c in tried)
        log(f"tears: {kept} ({gains or 'no edge on a step'}; {time.perf_counter() - t:.2f} s)")
    return mesh, done


def vectorize_image(path, options: VectorizeOptions, *,
                    log: Callable[[str], None] | None = None,
                    progress: bool = False) -> Vectorized:
    """Vectorize one image file; nothing is written.

    Parameters
    ----------
    path : str, os.PathLike or gradmesh.io.Image
        Image file (anything :func:`gradmesh.io.read_image` reads), or the
        image already read.
    options : VectorizeOptions
    log : callable, optional
        Called with a line of text as the work proceeds (image description,
        regular mesh size); ``print`` for the command line.
    progress : bool, optional
        Show the simplifier's progress bar.

    Returns
    -------
    Vectorized

    Raises
    ------
    ValueError
        One line naming the problem, for an unreadable image (see
        :func:`gradmesh.io.read_image`) or a grid that does not fit it.
    """
    from .io import Image, read_image
    from .metrics import baseline_raster, psnr, psnr_from_rms255
    from .raster import render

    log = log or (lambda line: None)
    t0 = time.perf_counter()
    image = path if isinstance(path, Image) else read_image(path)
    h, w, k = image.pixels.shape
    scale = value_scale(image)
    log(describe(image, scale))
    mesh, done = vectorize_mesh(image, options, scale, log, progress)
    # The optimiser's last round knows the final error (face by face, the
    # render's to 1e-9); render only for the output image or without it.
    img = render(mesh) if options.render or not done or mesh.is_torn else None
    if img is not None:
        final_psnr = psnr(img, image.pixels, peak=scale)
    else:
        final_psnr = psnr_from_rms255(done[-1].error, peak=scale)
    if options.mesh_format == "gmz" and not options.exact:
        t = time.perf_counter()
        plan = formats.gmz.quantise(mesh, image.pixels, options.file_loss)
        log(f"gmz: {plan.summary()} (budget {options.file_loss:g} dB, "
            f"{time.perf_counter() - t:.2f} s)")
        mesh_bytes = formats.gmz.encode(mesh, plan=plan)
    else:
        mesh_bytes = formats.mesh_bytes(mesh, options.mesh_format, options.exact)
    render_bytes = None
    if options.render:
        bits = options.bits if options.bits is not None else default_bits(options.render,
                                                                           image.bits)
        render_bytes = _file_bytes(lambda p: write_render(p, img, bits), options.render)
    return Vectorized(
        width=w, height=h, channels=image.channels, bits=image.bits, nodes=mesh.n_nodes,
        faces=mesh.n_faces, scalars=mesh.n_scalars, psnr=final_psnr,
        baseline_psnr=psnr(baseline_raster(image.pixels, mesh.n_scalars // k), image.pixels,
                           peak=scale),
        seconds=time.perf_counter() - t0, mesh_bytes=mesh_bytes, render_bytes=render_bytes)
