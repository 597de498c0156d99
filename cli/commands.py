"""Implementations of the ``gradmesh`` subcommands."""

from __future__ import annotations

import os
import time

# Preset: (cell size, simplification threshold in 8-bit RMS units).
PRESETS = {"fast": (16.0, 8.0), "balanced": (8.0, 4.0), "quality": (4.0, 2.0)}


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


def _optimize(mesh, pixels, rounds):
    """Node position optimisation, printing what it did."""
    from gradmesh.metrics import rms255
    from gradmesh.optimize import optimize_positions
    from gradmesh.raster import render

    t = time.perf_counter()
    before = rms255(render(mesh), pixels)
    done = []
    out = optimize_positions(mesh, pixels, rounds=rounds, callback=done.append, progress=True)
    after = done[-1].error if done else before
    print(f"optimised node positions: {len(done)} of {rounds} rounds kept, "
          f"{sum(r.moves for r in done)} moves, RMS error {before:.3f} -> {after:.3f} "
          f"({time.perf_counter() - t:.2f} s)")
    return out


def vectorize(args) -> None:
    from gradmesh.fit import fit_regular
    from gradmesh.io import read_image
    from gradmesh.metrics import baseline_raster, psnr
    from gradmesh.raster import render
    from gradmesh.simplify import simplify

    _check_output(args.output, (".json",), "mesh output")
    if args.render:
        _check_output(args.render, (".png", ".tif", ".tiff", ".exr"), "render output")
    t0 = time.perf_counter()
    image = read_image(args.image)
    h, w, k = image.pixels.shape
    print(f"{args.image}: {w}x{h}, {k} channel{'s' * (k > 1)} ({', '.join(image.channels)}), "
          f"{image.bits}-bit")
    cell = args.cell if args.cell is not None else PRESETS[args.preset][0]
    threshold = args.threshold if args.threshold is not None else PRESETS[args.preset][1]
    mesh = fit_regular(image.pixels, cell=cell, grid=args.grid, channels=image.channels)
    print(f"regular mesh: {mesh.n_nodes} nodes, {mesh.n_faces} faces "
          f"({time.perf_counter() - t0:.2f} s)")
    if threshold > 0:
        mesh = simplify(mesh, image.pixels, threshold, refit=not args.no_refit, progress=True)[0].mesh
    if args.optimize:
        mesh = _optimize(mesh, image.pixels, args.optimize)
    img = render(mesh)
    p_mesh = psnr(img, image.pixels)
    p_base = psnr(baseline_raster(image.pixels, 3 * mesh.n_nodes), image.pixels)
    mesh.to_json(args.output)
    print(f"mesh: {mesh.n_nodes} nodes, {mesh.n_faces} faces, {mesh.n_scalars} scalars"
          + (f", simplified at threshold {threshold:g}" if threshold > 0 else ""))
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


def simplify_sweep(args) -> None:
    import csv
    import io as _io

    from gradmesh._atomic import atomic_write
    from gradmesh.fit import fit_regular, grid_for_nodes
    from gradmesh.io import read_image
    from gradmesh.mesh import GradientMesh
    from gradmesh.metrics import psnr, ssim
    from gradmesh.optimize import optimize_positions
    from gradmesh.plots import plot_rate_distortion
    from gradmesh.raster import render
    from gradmesh.simplify import simplify

    t0 = time.perf_counter()
    mesh = GradientMesh.from_json(args.mesh)
    image = read_image(args.image)
    if image.pixels.shape != (mesh.height, mesh.width, mesh.n_channels):
        from .main import UsageError

        raise UsageError(f"image {args.image!r} is {image.pixels.shape[1]}x{image.pixels.shape[0]} "
                         f"with {image.pixels.shape[2]} channels, the mesh is "
                         f"{mesh.width}x{mesh.height} with {mesh.n_channels}")
    os.makedirs(args.out_dir, exist_ok=True)
    print(f"{args.mesh}: {mesh.n_nodes} nodes, {mesh.n_faces} faces; image {args.image}")
    snaps = simplify(mesh, image.pixels, args.thresholds, refit=not args.no_refit, progress=True,
                     metric=args.metric, schedule=args.schedule,
                     **({} if args.cap is None else {"cap": args.cap}))
    # Everything is computed before anything is written, so an interrupt
    # leaves no partial set of results.
    rows, renders, unoptimized = [], [], []
    for s in snaps:
        img = render(s.mesh)
        row = {}
        if args.optimize:
            # The written mesh is the optimised one; the curve keeps the other.
            t = time.perf_counter()
            row = {"psnr_unoptimized": round(psnr(img, image.pixels), 4),
                   "ssim_unoptimized": round(ssim(img, image.pixels), 5)}
            unoptimized.append((s.mesh.n_scalars, row["psnr_unoptimized"]))
            s.mesh = optimize_positions(s.mesh, image.pixels, rounds=args.optimize, progress=True)
            s.seconds += time.perf_counter() - t
            img = render(s.mesh)
        text = s.mesh.to_json_text()
        rows.append({"threshold": s.threshold, "nodes": s.mesh.n_nodes, "faces": s.mesh.n_faces,
                     "scalars": s.mesh.n_scalars, "file_bytes": len(text.encode()),
                     "psnr": round(psnr(img, image.pixels), 4),
                     "ssim": round(ssim(img, image.pixels), 5), **row,
                     "seconds": round(s.seconds, 3)})
        renders.append((s, text, img))
    # The regular mesh of the same size is the curve to beat.
    h, w = image.pixels.shape[:2]
    regular = []
    for r in rows:
        m = fit_regular(image.pixels, grid=grid_for_nodes(h, w, max(4, r["nodes"])),
                        channels=image.channels)
        regular.append((m.n_scalars, psnr(render(m), image.pixels)))
    for s, text, img in renders:
        name = f"t{s.threshold:g}"
        with atomic_write(os.path.join(args.out_dir, f"mesh_{name}.json"), "w") as f:
            f.write(text)
        if args.render:
            _write_render(os.path.join(args.out_dir, f"render_{name}.png"), img, 8)
    buf = _io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=list(rows[0]), lineterminator="\n")
    writer.writeheader()
    writer.writerows(rows)
    with atomic_write(os.path.join(args.out_dir, "sweep.csv"), "w") as f:
        f.write(buf.getvalue())
    plot_rate_distortion(rows, os.path.join(args.out_dir, "sweep.png"), baseline=regular,
                         unoptimized=unoptimized or None)
    extra = f" {'unopt.':>7s}" if args.optimize else ""
    print(f"{'threshold':>9s} {'nodes':>7s} {'faces':>7s} {'scalars':>8s} {'bytes':>9s} "
          f"{'PSNR':>7s}{extra} {'SSIM':>7s} {'s':>7s}")
    for r in rows:
        extra = f" {r['psnr_unoptimized']:7.2f}" if args.optimize else ""
        print(f"{r['threshold']:9g} {r['nodes']:7d} {r['faces']:7d} {r['scalars']:8d} "
              f"{r['file_bytes']:9d} {r['psnr']:7.2f}{extra} {r['ssim']:7.4f} {r['seconds']:7.2f}")
    print(f"wrote {len(rows)} meshes, sweep.csv and sweep.png to {args.out_dir} "
          f"({time.perf_counter() - t0:.2f} s)")
