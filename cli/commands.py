"""Implementations of the ``gradmesh`` subcommands."""

from __future__ import annotations

import os
import time

from gradmesh.pipeline import write_render as _write_render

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


def vectorize_options(args, render: str | None):
    """The :class:`gradmesh.pipeline.VectorizeOptions` of ``vectorize`` or ``batch`` arguments;
    ``render`` is the rendered image's extension or None."""
    from gradmesh.pipeline import VectorizeOptions

    cell, threshold = PRESETS[args.preset]
    return VectorizeOptions(
        cell=args.cell if args.cell is not None else cell,
        threshold=args.threshold if args.threshold is not None else threshold,
        grid=args.grid, refit=not args.no_refit, render=render, bits=args.bits)


def vectorize(args) -> None:
    from gradmesh.pipeline import vectorize_image, write_outputs

    _check_output(args.output, (".json",), "mesh output")
    if args.render:
        _check_output(args.render, (".png", ".tif", ".tiff", ".exr"), "render output")
    t0 = time.perf_counter()
    options = vectorize_options(args, os.path.splitext(args.render)[1].lower() if args.render
                                else None)
    r = vectorize_image(args.image, options, log=print, progress=True)
    write_outputs(r, args.output, args.render)
    print(f"mesh: {r.nodes} nodes, {r.faces} faces, {r.scalars} scalars"
          + (f", simplified at threshold {options.threshold:g}" if options.threshold > 0 else ""))
    print(f"PSNR {r.psnr:.2f} dB (same-size raster baseline {r.baseline_psnr:.2f} dB)")
    print(f"wrote {args.output} ({_size(args.output)})")
    if args.render:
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
    rows, renders = [], []
    for s in snaps:
        img = render(s.mesh)
        text = s.mesh.to_json_text()
        rows.append({"threshold": s.threshold, "nodes": s.mesh.n_nodes, "faces": s.mesh.n_faces,
                     "scalars": s.mesh.n_scalars, "file_bytes": len(text.encode()),
                     "psnr": round(psnr(img, image.pixels), 4),
                     "ssim": round(ssim(img, image.pixels), 5), "seconds": round(s.seconds, 3)})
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
    plot_rate_distortion(rows, os.path.join(args.out_dir, "sweep.png"), baseline=regular)
    print(f"{'threshold':>9s} {'nodes':>7s} {'faces':>7s} {'scalars':>8s} {'bytes':>9s} "
          f"{'PSNR':>7s} {'SSIM':>7s} {'s':>7s}")
    for r in rows:
        print(f"{r['threshold']:9g} {r['nodes']:7d} {r['faces']:7d} {r['scalars']:8d} "
              f"{r['file_bytes']:9d} {r['psnr']:7.2f} {r['ssim']:7.4f} {r['seconds']:7.2f}")
    print(f"wrote {len(rows)} meshes, sweep.csv and sweep.png to {args.out_dir} "
          f"({time.perf_counter() - t0:.2f} s)")


def batch(args) -> int:
    from tqdm import tqdm

    from gradmesh.batch import ALLOWED_FAILURES, available_cores, connect, plan, run_batch

    t0 = time.perf_counter()
    options = vectorize_options(args, ".png" if args.render else None)
    jobs = plan(args.inputs, args.out_dir, recursive=args.recursive, render=args.render,
                mesh_suffix=options.mesh_suffix)
    n = args.workers or available_cores()
    where = (f" on the cluster at {args.scheduler}" if args.scheduler else
             f" on a local cluster of {n} single-threaded worker{'s' * (n != 1)} (an image "
             f"survives {ALLOWED_FAILURES} worker deaths)")
    bar = None
    failed = 0

    def start(todo, skipped):
        nonlocal bar
        print(f"{len(jobs)} images: {skipped} up to date (skipped), {todo} to vectorize"
              + (where if todo else ""))
        bar = tqdm(total=todo, desc="batch", unit="img", delay=1.0, leave=False, disable=None)

    def done(row):
        nonlocal failed
        if row["status"] == "failed":
            failed += 1
            bar.write(f"failed: {row['input']}: {row['reason']}")
        bar.set_postfix(failed=failed, refresh=False)
        bar.update()

    try:
        rows = run_batch(jobs, options, args.out_dir, force=args.force, on_start=start,
                         on_row=done, connect=lambda: connect(args.scheduler, args.workers))
    finally:
        if bar is not None:
            bar.close()
    seconds = time.perf_counter() - t0
    counts = {s: sum(r["status"] == s for r in rows) for s in ("ok", "skipped", "failed")}
    ran = counts["ok"] + counts["failed"]
    print(f"{counts['ok']} ok, {counts['skipped']} skipped, {counts['failed']} failed in "
          f"{seconds:.2f} s" + (f" ({ran / seconds:.2f} images/s)" if ran else ""))
    print(f"wrote {os.path.join(args.out_dir, 'batch.csv')}")
    return 1 if counts["failed"] else 0
