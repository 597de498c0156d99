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

from ._atomic import atomic_write

__all__ = ["VectorizeOptions", "Vectorized", "vectorize_image", "write_outputs", "write_render"]


@dataclass(frozen=True)
class VectorizeOptions:
    """Options of one vectorization; the same options give byte-identical outputs.

    Attributes
    ----------
    cell : float
        Regular grid cell size in pixels, 2..4096 (ignored when ``grid`` is set).
    threshold : float
        Simplify up to this cost (8-bit RMS units, finite, >= 0); 0 keeps the
        regular mesh.
    grid : (int, int) or None
        ``(rows, cols)`` of cells, overriding ``cell``.
    refit : bool
        Refit the node data on the simplified topology.
    render : str or None
        Also produce the rendered image, in the format of this file extension:
        ``".png"``, ``".tif"``, ``".tiff"`` or ``".exr"``.
    bits : {8, 16}
        Bit depth of a rendered PNG or TIFF (EXR is float).
    mesh_format : {"json", "gmz"}
        The mesh file's format (see ``docs/mesh-format.md``).
    exact : bool
        For ``gmz``: keep float64 values losslessly.
    optimize : int
        Rounds of node position optimisation after simplifying (0 = none;
        see :func:`gradmesh.optimize.optimize_positions`).
    """

    cell: float
    threshold: float
    grid: tuple[int, int] | None = None
    refit: bool = True
    render: str | None = None
    bits: int = 8
    mesh_format: str = "json"
    exact: bool = False
    optimize: int = 0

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
        if self.render not in (None, ".png", ".tif", ".tiff", ".exr"):
            raise ValueError(f"render must be .png, .tif, .tiff or .exr, got {self.render!r}")
        if self.bits not in (8, 16):
            raise ValueError(f"bits must be 8 or 16, got {self.bits}")
        if not (isinstance(self.optimize, int) and 0 <= self.optimize <= 1000):
            raise ValueError(f"optimize must be a number of rounds in 0..1000, got {self.optimize}")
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
    """Write a rendering (float, any range) clipped to [0, 1], atomically."""
    import numpy as np

    from .io import write_image

    write_image(path, np.clip(img, 0.0, 1.0), bits=bits)


def _file_bytes(write: Callable[[str], None], suffix: str) -> bytes:
    """The bytes ``write(path)`` puts in a file (for writers that need a path)."""
    with tempfile.TemporaryDirectory(prefix="gradmesh-") as d:
        path = os.path.join(d, "out" + suffix)
        write(path)
        with open(path, "rb") as f:
            return f.read()


def vectorize_image(path: str | os.PathLike, options: VectorizeOptions, *,
                    log: Callable[[str], None] | None = None,
                    progress: bool = False) -> Vectorized:
    """Vectorize one image file; nothing is written.

    Parameters
    ----------
    path : str or os.PathLike
        Image file (anything :func:`gradmesh.io.read_image` reads).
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
    from .fit import fit_regular
    from .io import read_image
    from .metrics import baseline_raster, psnr
    from .raster import render
    from .simplify import simplify

    log = log or (lambda line: None)
    t0 = time.perf_counter()
    image = read_image(path)
    h, w, k = image.pixels.shape
    log(f"{os.fspath(path)}: {w}x{h}, {k} channel{'s' * (k > 1)} ({', '.join(image.channels)}), "
        f"{image.bits}-bit")
    mesh = fit_regular(image.pixels, cell=options.cell, grid=options.grid, channels=image.channels)
    log(f"regular mesh: {mesh.n_nodes} nodes, {mesh.n_faces} faces "
        f"({time.perf_counter() - t0:.2f} s)")
    if options.threshold > 0:
        mesh = simplify(mesh, image.pixels, options.threshold, refit=options.refit,
                        progress=progress)[0].mesh
    if options.optimize:
        from .metrics import rms255
        from .optimize import optimize_positions

        t = time.perf_counter()
        before = rms255(render(mesh), image.pixels)
        done = []
        mesh = optimize_positions(mesh, image.pixels, rounds=options.optimize,
                                  callback=done.append, progress=progress)
        after = done[-1].error if done else before
        log(f"optimised node positions: {len(done)} of {options.optimize} rounds kept, "
            f"{sum(r.moves for r in done)} moves, RMS error {before:.3f} -> {after:.3f} "
            f"({time.perf_counter() - t:.2f} s)")
    img = render(mesh)
    if options.mesh_format == "gmz":
        from . import gmz

        mesh_bytes = gmz.encode(mesh, exact=options.exact)
    else:
        mesh_bytes = mesh.to_json_text().encode()
    render_bytes = None
    if options.render:
        render_bytes = _file_bytes(lambda p: write_render(p, img, options.bits), options.render)
    return Vectorized(
        width=w, height=h, channels=image.channels, bits=image.bits, nodes=mesh.n_nodes,
        faces=mesh.n_faces, scalars=mesh.n_scalars, psnr=psnr(img, image.pixels),
        baseline_psnr=psnr(baseline_raster(image.pixels, 3 * mesh.n_nodes), image.pixels),
        seconds=time.perf_counter() - t0, mesh_bytes=mesh_bytes, render_bytes=render_bytes)
