"""Implementations of the ``gradmesh`` subcommands."""

from __future__ import annotations

import os
import time

# Preset: (cell size, simplification threshold in 8-bit RMS units).
PRESETS = {"fast": (16.0, 4.0), "balanced": (12.0, 2.0), "quality": (8.0, 1.0)}


def _size(path: str) -> str:
    b = os.path.getsize(path)
    return f"{b / 1024:.1f} KiB" if b < 1024 ** 2 else f"{b / 1024 ** 2:.2f} MiB"


def _check_output(path: str, exts: tuple[str, ...], what: str) -> None:
    from .main import UsageError

    if not path.lower().endswith(exts):
        raise UsageError(f"{what} {path!r} must end in {' or '.join(exts)}")
    d = os.path.dirname(os.path.abspath(path))
    if not os.path.isdir(d):
        raise UsageError(f"output directory {d!r} does not exist")


def _write_render(path, img, bits):
    import numpy as np

    from gradmesh.io import write_image

    write_image(path, np.clip(img, 0.0, 1.0), bits=bits)


def vectorize(args) -> None:
    from gradmesh.fit import fit_regular
    from gradmesh.io import read_image
    from gradmesh.metrics import baseline_raster, psnr
    from gradmesh.raster import render

    _check_output(args.output, (".json",), "mesh output")
    if args.render:
        _check_output(args.render, (".png", ".tif", ".tiff", ".exr"), "render output")
    t0 = time.perf_counter()
    image = read_image(args.image)
    h, w, k = image.pixels.shape
    print(f"{args.image}: {w}x{h}, {k} channel{'s' * (k > 1)} ({', '.join(image.channels)}), "
          f"{image.bits}-bit")
    cell = args.cell if args.cell is not None else PRESETS[args.preset][0]
    mesh = fit_regular(image.pixels, cell=cell, grid=args.grid, channels=image.channels)
    img = render(mesh)
    p_mesh = psnr(img, image.pixels)
    p_base = psnr(baseline_raster(image.pixels, 3 * mesh.n_nodes), image.pixels)
    mesh.to_json(args.output)
    print(f"mesh: {mesh.n_nodes} nodes, {mesh.n_faces} faces, {mesh.n_scalars} scalars")
    print(f"PSNR {p_mesh:.2f} dB (same-size raster baseline {p_base:.2f} dB)")
    print(f"wrote {args.output} ({_size(args.output)})")
    if args.render:
        _write_render(args.render, img, args.bits)
        print(f"wrote {args.render} ({_size(args.render)})")
    print(f"time {time.perf_counter() - t0:.2f} s")


def rasterize(args) -> None:
    from gradmesh.mesh import GradientMesh
    from gradmesh.raster import draw_wireframe, output_size, render

    _check_output(args.output, (".png", ".tif", ".tiff", ".exr"), "output")
    t0 = time.perf_counter()
    mesh = GradientMesh.from_json(args.mesh)
    h, w = output_size(mesh, args.scale, args.width)
    img = render(mesh, args.scale, args.width)
    if args.wireframe:
        img = draw_wireframe(img, mesh)
    _write_render(args.output, img, args.bits)
    print(f"{args.mesh}: {mesh.n_nodes} nodes, {mesh.n_faces} faces, {mesh.width}x{mesh.height}, "
          f"interpolant {mesh.interpolant}")
    print(f"wrote {args.output}: {w}x{h}, {args.bits}-bit ({_size(args.output)}), "
          f"time {time.perf_counter() - t0:.2f} s")
