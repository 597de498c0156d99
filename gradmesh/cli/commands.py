"""Implementations of the ``gradmesh`` subcommands."""

from __future__ import annotations

import contextlib
import os
import shutil
import tempfile
import time

from gradmesh.names import MESH_EXTENSIONS, PRESETS, RENDER_EXTENSIONS
from gradmesh.pipeline import write_render as _write_render

from .errors import UsageError, check_out_dir, check_output, check_render_output

def _size(path: str) -> str:
    b = os.path.getsize(path)
    return f"{b / 1024:.1f} KiB" if b < 1024 ** 2 else f"{b / 1024 ** 2:.2f} MiB"


def _mesh_size(nbytes: int, nodes: int) -> str:
    return f"{nbytes} bytes, {nbytes / nodes:.1f} bytes/node"


# The kernel modules each command compiles on its first run.
_PIPELINE_KERNELS = ("_fit_kernels", "_raster_kernels", "_simplify_kernels", "_optimize_kernels",
                     "_quadtree_kernels", "coords/_cmv_kernels")
_RENDER_KERNELS = ("_raster_kernels", "coords/_cmv_kernels")


def _cold(modules) -> bool:
    import gradmesh
    from gradmesh._numba_cache import cold

    return cold(os.path.dirname(gradmesh.__file__), modules)


def _compile_ahead(steps, workers: int = 2) -> dict:
    """Compile ``steps`` (see :mod:`gradmesh._warmup`) in ``workers`` processes,
    with a line on stderr per part and every 15 s; returns ``{step: seconds}``."""
    import sys

    from gradmesh._warmup import compile_steps

    return compile_steps(steps, workers, lambda line: print(f"gradmesh: compiling kernels: {line}",
                                                            file=sys.stderr, flush=True))


def _compile_note(modules, steps) -> None:
    """On a cold cache, say so and compile ``steps`` ahead in two processes
    (the kernels of ``modules`` are then loaded from the cache); should that
    fail, the command compiles as it goes."""
    import sys

    from gradmesh._text import one_line
    from gradmesh._warmup import ESTIMATE

    if not _cold(modules):
        return
    print(f"gradmesh: compiling kernels once, {ESTIMATE} (cached for later runs; "
          "`gradmesh warmup` does it ahead)", file=sys.stderr, flush=True)
    try:
        _compile_ahead(steps)
    except (RuntimeError, OSError) as exc:
        print(f"gradmesh: compiling kernels ahead failed ({one_line(exc)}); compiling as the "
              "work goes", file=sys.stderr, flush=True)


def _pipeline_steps(options) -> tuple:
    from gradmesh._warmup import vectorize_steps

    return vectorize_steps(options.quadtree, options.threshold > 0, options.optimize > 0,
                           options.render is not None or options.optimize == 0)


def warmup(args) -> None:
    from gradmesh._warmup import NAMES

    unknown = [s for s in args.steps if s not in NAMES]
    if unknown:
        raise UsageError(f"argument STEP: invalid choice: {unknown[0]!r} "
                         f"(choose from {', '.join(NAMES)})")
    t0 = time.perf_counter()
    steps = args.steps or NAMES
    times = _compile_ahead(steps, args.workers)
    print(f"compiled {len(times)} parts in {time.perf_counter() - t0:.1f} s on {args.workers} "
          f"processes ({', '.join(f'{k} {v:.0f} s' for k, v in times.items())}); "
          "cached for every later run")


def _clip_text(fraction: float, bits: int) -> str:
    if bits == 32 or fraction == 0:
        return ""
    return f"; {100 * fraction:.2g}% of samples outside [0, 1] clipped (use .exr or .tif for float)"


@contextlib.contextmanager
def _staged(out_dir: str):
    """A scratch directory inside ``out_dir`` whose files move into ``out_dir``
    when the block succeeds.  On any exception (Ctrl-C too) it is deleted with
    whatever it holds, so ``out_dir`` gets all of a sweep's files or none."""
    stage = tempfile.mkdtemp(prefix=".partial-", dir=out_dir)
    try:
        yield stage
        for name in sorted(os.listdir(stage)):
            os.replace(os.path.join(stage, name), os.path.join(out_dir, name))
    finally:
        shutil.rmtree(stage, ignore_errors=True)


def vectorize_options(args, render: str | None, mesh_format: str | None = None):
    """The :class:`gradmesh.pipeline.VectorizeOptions` of ``vectorize`` or ``batch`` arguments;
    ``render`` is the rendered image's extension or None, ``mesh_format`` the mesh file's
    (``json`` or ``gmz``; default ``args.format``)."""
    from gradmesh.pipeline import VectorizeOptions

    preset = PRESETS[args.preset]
    start_nodes, start = preset["max_start_nodes"], preset["start"]
    if args.grid is not None and args.start == "quadtree":
        raise UsageError("--grid sets a regular start; it cannot be combined with --start quadtree")
    if args.start is not None:
        start = args.start
    elif args.cell is not None or args.grid is not None:
        start = "grid"  # the regular grid asked for, as asked
    if args.max_start_nodes is not None:
        start_nodes = args.max_start_nodes
    elif args.cell is not None or args.grid is not None:
        start_nodes = None
    return VectorizeOptions(
        cell=args.cell if args.cell is not None else preset["cell"],
        max_start_nodes=start_nodes,
        start=start,
        metric=args.metric or preset["metric"],
        threshold=args.threshold if args.threshold is not None else preset["threshold"],
        optimize=args.optimize if args.optimize is not None else preset["optimize"],
        grid=args.grid, refit=not args.no_refit, render=render, bits=args.bits,
        max_memory=getattr(args, "max_memory", None),
        mesh_format=mesh_format or getattr(args, "format", "json"),
        exact=getattr(args, "exact", False), file_loss=args.file_loss, tears=args.tears)


def vectorize(args) -> int | None:
    from gradmesh.io import read_image
    from gradmesh.pipeline import vectorize_image, write_outputs

    check_output(args.output, MESH_EXTENSIONS, "mesh output")
    if args.render:
        check_render_output(args.render, args.bits)
    options = vectorize_options(args, os.path.splitext(args.render)[1].lower() if args.render
                                else None, os.path.splitext(args.output)[1].lower()[1:])
    if args.tiles is not None:
        return _vectorize_tiled(args, options)
    if args.workers is not None or args.scheduler is not None:
        raise UsageError("--workers and --scheduler need --tiles (a single image runs in this "
                         "process)")
    image = read_image(args.image)  # a bad input is refused before compiling
    _compile_note(_PIPELINE_KERNELS, _pipeline_steps(options))
    t0 = time.perf_counter()
    r = vectorize_image(image, options, log=print, progress=True)
    write_outputs(r, args.output, args.render)
    print(f"mesh: {r.nodes} nodes, {r.faces} faces, {r.scalars} scalars"
          + (f", simplified at threshold {options.threshold:g}" if options.threshold > 0 else ""))
    print(f"PSNR {r.psnr:.2f} dB (same-size raster baseline {r.baseline_psnr:.2f} dB)")
    print(f"wrote {args.output} ({_mesh_size(len(r.mesh_bytes), r.nodes)})")
    if args.render:
        print(f"wrote {args.render} ({_size(args.render)})")
    print(f"time {time.perf_counter() - t0:.2f} s")


def _vectorize_tiled(args, options) -> int:
    """``vectorize --tiles``: the tiles on Dask, the stitched mesh written here."""
    from gradmesh._atomic import atomic_write
    from gradmesh._text import progress_bar
    from gradmesh.batch import available_cores, connect
    from gradmesh.formats import mesh_bytes
    from gradmesh.io import image_info
    from gradmesh.pipeline import default_bits
    from gradmesh.tiles import plan_tiles, remove_work_dir, vectorize_tiled

    if args.grid is not None:
        raise UsageError("--grid covers the whole image; give --cell with --tiles")
    info = image_info(args.image)  # a bad input is refused before compiling
    plan = plan_tiles(info.width, info.height, args.tiles, options)
    if not args.scheduler:
        _compile_note(_PIPELINE_KERNELS, _pipeline_steps(options) + ("cg",))
    n = args.workers or available_cores()
    where = (f"the cluster at {args.scheduler}" if args.scheduler else
             f"a local cluster of {n} single-threaded worker{'s' * (n != 1)}")
    work_dir = args.output + ".tiles"
    bar = None

    def start(todo, reused):
        nonlocal bar
        print(f"{args.image}: {info.width}x{info.height}, {len(info.channels)} channel"
              f"{'s' * (len(info.channels) > 1)}; {plan.rows}x{plan.cols} tiles of {args.tiles} "
              f"px, seam nodes every {plan.step:g} px; {reused} kept from an earlier run, "
              f"{todo} to run" + (f" on {where}" if todo else ""))
        bar = progress_bar(todo, "tiles", "tile")

    def done(tile, reason):
        if reason is not None:
            bar.write(f"failed: {tile}: {reason}")
        bar.update()

    t0 = time.perf_counter()
    try:
        r = vectorize_tiled(args.image, options, args.tiles, work_dir=work_dir, on_start=start,
                            on_tile=done, connect=lambda: connect(args.scheduler, args.workers))
    finally:
        if bar is not None:
            bar.close()
    if r.failed:
        print(f"{len(r.failed)} of {r.tiles} tiles failed; the {r.tiles - len(r.failed)} "
              f"finished are kept in {work_dir} for a rerun")
        return 1
    # Quantising a .gmz measures whole renders against the image; tiles keep float64.
    data = mesh_bytes(r.mesh, options.mesh_format, exact=True)
    with atomic_write(args.output) as f:
        f.write(data)
    print(f"mesh: {r.nodes} nodes, {r.faces} faces, stitched from {r.tiles} tiles"
          + (f", simplified at threshold {options.threshold:g}" if options.threshold > 0 else ""))
    print(f"PSNR {r.psnr:.2f} dB; largest worker peak memory {r.peak_rss / 2 ** 20:.0f} MiB")
    print(f"wrote {args.output} ({_mesh_size(len(data), r.nodes)}"
          + (", float64 values" if options.mesh_format == "gmz" else "") + ")")
    if args.render:
        from gradmesh.raster import DEFAULT_MAX_MEMORY, render_to_file

        bits = args.bits if args.bits is not None else default_bits(args.render, info.bits)
        render_to_file(r.mesh, args.render, 1.0, None, bits=bits, max_memory=DEFAULT_MAX_MEMORY,
                       progress=True)
        print(f"wrote {args.render} ({_size(args.render)})")
    remove_work_dir(work_dir)
    print(f"time {time.perf_counter() - t0:.2f} s")
    return 0


def rasterize(args) -> None:
    from gradmesh.formats import load_mesh
    from gradmesh.raster import DEFAULT_MAX_MEMORY, render_to_file

    bits = args.bits if args.bits is not None else (8 if args.output.lower().endswith(".png")
                                                    else 32)
    check_render_output(args.output, bits, "output")
    t0 = time.perf_counter()
    mesh = load_mesh(args.mesh)
    print(f"{args.mesh}: {mesh.n_nodes} nodes, {mesh.n_faces} faces, {mesh.width}x{mesh.height}, "
          f"interpolant {mesh.interpolant}")
    _compile_note(_RENDER_KERNELS, ("render",))
    budget = args.max_memory if args.max_memory is not None else DEFAULT_MAX_MEMORY
    stats = render_to_file(mesh, args.output, args.scale, args.width, bits=bits,
                           wireframe=args.wireframe, max_memory=budget, progress=True)
    print(f"wrote {args.output}: {stats['width']}x{stats['height']}, "
          f"{'float' if bits == 32 else f'{bits}-bit'} ({_size(args.output)}), "
          f"{stats['strips']} strip{'s' * (stats['strips'] > 1)}, "
          f"time {time.perf_counter() - t0:.2f} s{_clip_text(stats['clipped'], bits)}")


def export(args) -> None:
    from gradmesh.export import TOLERANCES, WRITERS
    from gradmesh.export import export as write_vector
    from gradmesh.export.pdf import color_mesh
    from gradmesh.formats import load_mesh

    check_output(args.output, tuple(WRITERS) + (".html",), "export output")
    t0 = time.perf_counter()
    mesh = load_mesh(args.mesh)
    if args.output.lower().endswith(".html"):
        return _export_html(args, mesh, t0)
    try:
        colour = color_mesh(mesh)
    except ValueError as exc:
        raise UsageError(f"{args.mesh}: {exc}") from None
    print(f"{args.mesh}: {mesh.n_nodes} nodes, {mesh.n_faces} faces, {mesh.width}x{mesh.height}"
          + ("" if colour is mesh else f"; alpha channel {mesh.channels[-1]} not exported"))
    ext = os.path.splitext(args.output)[1].lower()
    tolerance = TOLERANCES[ext] if args.tolerance is None else args.tolerance
    options = {"dpi": args.dpi} if ext == ".pdf" else {}
    _compile_note(("export/_kernels",) + _RENDER_KERNELS, ("render",))
    stats = write_vector(colour, args.output, tolerance=tolerance, **options)
    parts = ", ".join(f"{stats[key]} {key}" for key in ("tiles", "vertices", "patches")
                      if key in stats)
    print(f"{parts}, largest colour error {stats['error']:.2f}/255 (tolerance {tolerance:g})")
    print(f"wrote {args.output} ({stats['bytes']} bytes, {stats['bytes'] / mesh.n_faces:.0f} "
          f"bytes/face), time {time.perf_counter() - t0:.2f} s")


def _export_html(args, mesh, t0: float) -> None:
    from gradmesh.formats import gmz
    from gradmesh.viewer import write_html

    if not 1 <= mesh.n_channels <= 4:
        raise UsageError(f"{args.mesh}: the viewer draws meshes of 1 to 4 channels, this one "
                         f"has {mesh.n_channels}")
    if args.mesh.lower().endswith(".gmz"):
        with open(args.mesh, "rb") as f:
            data = f.read()   # the file as it is (load_mesh validated it)
    else:
        data = gmz.encode(mesh)
    size = write_html(data, args.output, title=os.path.basename(args.mesh))
    print(f"{args.mesh}: {mesh.n_nodes} nodes, {mesh.n_faces} faces, {mesh.width}x{mesh.height}, "
          f"interpolant {mesh.interpolant}")
    print(f"wrote {args.output} ({size} bytes: {len(data)} bytes of .gmz and the WebGL2 viewer), "
          f"time {time.perf_counter() - t0:.2f} s")


def viewer_js(args) -> None:
    from gradmesh.viewer import copy_module

    check_out_dir(args.output)
    paths = copy_module(args.output)
    total = sum(os.path.getsize(p) for p in paths)
    print(f"wrote {len(paths)} files ({total} bytes) to {args.output}: "
          + ", ".join(os.path.relpath(p, args.output) for p in paths))


def _ssim_text(value) -> str:
    return f"{value:>7s}" if isinstance(value, str) else f"{value:7.4f}"


def simplify_sweep(args) -> None:
    import csv
    import io as _io

    from gradmesh._atomic import atomic_write
    from gradmesh._memory import check, fit_bytes
    from gradmesh.formats import load_mesh
    from gradmesh.io import read_image
    from gradmesh.pipeline import default_bits, describe, sweep, value_scale
    from gradmesh.plots import plot_rate_distortion

    check_out_dir(args.out_dir)
    t0 = time.perf_counter()
    mesh = load_mesh(args.mesh)
    image = read_image(args.image)
    if image.pixels.shape != (mesh.height, mesh.width, mesh.n_channels):
        raise UsageError(f"image {args.image!r} is {image.pixels.shape[1]}x{image.pixels.shape[0]} "
                         f"with {image.pixels.shape[2]} channels, the mesh is "
                         f"{mesh.width}x{mesh.height} with {mesh.n_channels}")
    print(f"{args.mesh}: {mesh.n_nodes} nodes, {mesh.n_faces} faces; image "
          + describe(image, value_scale(image)))
    check(fit_bytes(mesh.height, mesh.width, mesh.n_channels, mesh.n_nodes), args.max_memory,
          f"fitting {mesh.n_nodes} nodes to a {mesh.width}x{mesh.height} image")
    _compile_note(_PIPELINE_KERNELS, ("grid", "simplify", "optimize", "render"))
    result = sweep(mesh, image, args.thresholds, refit=not args.no_refit, optimize=args.optimize,
                   mesh_format=args.format, exact=args.exact, file_loss=args.file_loss,
                   metric=args.metric,
                   schedule=args.schedule,
                   **{k: v for k, v in (("cap", args.cap), ("max_corners", args.max_corners))
                      if v is not None})
    rows = [p.row for p in result.points]
    # Everything is computed before anything is written, and written to a
    # scratch directory first, so an interrupt leaves no partial set of results.
    os.makedirs(args.out_dir, exist_ok=True)
    bits = default_bits(".png", image.bits)
    buf = _io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=list(rows[0]), lineterminator="\n")
    writer.writeheader()
    writer.writerows(rows)
    with _staged(args.out_dir) as stage:
        for p in result.points:
            name = f"t{p.row['threshold']:g}"
            with atomic_write(os.path.join(stage, f"mesh_{name}.{args.format}")) as f:
                f.write(p.data)
            if args.render:
                _write_render(os.path.join(stage, f"render_{name}.png"), p.render, bits)
        with atomic_write(os.path.join(stage, "sweep.csv"), "w") as f:
            f.write(buf.getvalue())
        plot_rate_distortion(rows, os.path.join(stage, "sweep.png"), baseline=result.regular,
                             unoptimized=result.unoptimized)
    extra = f" {'unopt.':>7s}" if args.optimize else ""
    print(f"{'threshold':>9s} {'nodes':>7s} {'faces':>7s} {'scalars':>8s} {'bytes':>9s} "
          f"{'B/node':>6s} {'gmz B':>8s} {'PSNR':>7s}{extra} {'SSIM':>7s} {'s':>7s}")
    for r in rows:
        extra = f" {r['psnr_unoptimized']:7.2f}" if args.optimize else ""
        print(f"{r['threshold']:9g} {r['nodes']:7d} {r['faces']:7d} {r['scalars']:8d} "
              f"{r['file_bytes']:9d} {r['file_bytes'] / r['nodes']:6.1f} {r['gmz_bytes']:8d} "
              f"{r['psnr']:7.2f}{extra} {_ssim_text(r['ssim'])} {r['seconds']:7.2f}")
    print(f"wrote {len(rows)} meshes, sweep.csv and sweep.png to {args.out_dir} "
          f"({time.perf_counter() - t0:.2f} s)")


# A non-convex polygon for the coordinates demo, in the spirit of Figure 3 of
# the CMV paper.
DEMO_POLYGON = [(0.0, 0.0), (4.0, 0.0), (4.0, 3.0), (2.6, 3.0), (2.6, 1.2), (1.4, 1.2),
                (1.4, 3.0), (0.0, 3.0)]


def demo(args) -> None:
    if args.what == "deform":
        demo_deform(args)
        return
    from gradmesh.plots import plot_cmv_coordinates

    args.output = args.output or "cmv_demo.png"
    check_output(args.output, (".png",), "demo output")
    t0 = time.perf_counter()
    if not 0 <= args.vertex < len(DEMO_POLYGON):
        raise UsageError(f"--vertex must be in [0, {len(DEMO_POLYGON) - 1}], got {args.vertex}")
    stats = plot_cmv_coordinates(DEMO_POLYGON, args.vertex, args.output, resolution=args.resolution)
    print(f"CMV coordinates of vertex {args.vertex} on a {len(DEMO_POLYGON)}-gon, "
          f"{stats['points']} points inside: value coordinate in "
          f"[{stats['min']:.3f}, {stats['max']:.3f}]")
    print(f"wrote {args.output} ({time.perf_counter() - t0:.2f} s)")


# The demo's two-cell network on a 400x300 checkerboard: the shared edge
# (vertices 1 and 4) moves right and shears, stretching the left cell and
# squeezing the right one, the outer corners stay.
DEMO_SIZE = (300, 400)
DEMO_REST = [(40.0, 40.0), (200.0, 40.0), (360.0, 40.0), (360.0, 260.0), (200.0, 260.0),
             (40.0, 260.0)]
DEMO_DEFORMED = [(40.0, 40.0), (265.0, 55.0), (360.0, 40.0), (360.0, 260.0), (235.0, 245.0),
                 (40.0, 260.0)]
DEMO_CELLS = [[0, 1, 4, 5], [1, 2, 3, 4]]


def _is_mesh(path: str) -> bool:
    return path.lower().endswith(MESH_EXTENSIONS)


def deform(args) -> None:
    from gradmesh.deform import Cage, deform_image, deform_mesh

    if _is_mesh(args.output):
        if not _is_mesh(args.input):
            raise UsageError(f"an image input gives an image output, not {args.output!r}")
        check_output(args.output, MESH_EXTENSIONS, "output")
    else:
        check_output(args.output, RENDER_EXTENSIONS, "output")
    t0 = time.perf_counter()
    rest = Cage.from_json(args.cage)
    deformed = Cage.from_json(args.to)
    what = (f"{len(rest.cells)}-cell network" if rest.kind == "network"
            else f"B-spline cage of {rest.n_vertices} control points")
    if _is_mesh(args.input):
        from gradmesh.formats import load_mesh, save_mesh
        from gradmesh.raster import render

        mesh = load_mesh(args.input)
        out = deform_mesh(mesh, rest, deformed, args.interpolant)
        print(f"{args.input}: {mesh.n_nodes} nodes, {mesh.n_faces} faces, "
              f"{mesh.width}x{mesh.height}; {what}, interpolant {args.interpolant}")
        if _is_mesh(args.output):
            save_mesh(out, args.output)
        else:
            _write_render(args.output, render(out), args.bits)
    else:
        import numpy as np

        from gradmesh.io import read_image

        image = read_image(args.input)
        h, w, k = image.pixels.shape
        print(f"{args.input}: {w}x{h}, {k} channel{'s' * (k > 1)}; {what}, "
              f"interpolant {args.interpolant}")
        out = deform_image(image.pixels, rest, deformed, args.interpolant, args.background)
        bits = 32 if args.output.lower().endswith(".exr") else args.bits
        from gradmesh.io import write_image

        write_image(args.output, out if bits == 32 else np.clip(out, 0, 1), bits=bits)
    print(f"wrote {args.output} ({_size(args.output)}), time {time.perf_counter() - t0:.2f} s")


def demo_deform(args) -> None:
    import numpy as np

    from gradmesh.deform import Cage
    from gradmesh.deform import deform_image
    from gradmesh.plots import plot_deformation_comparison

    t0 = time.perf_counter()
    output = args.output or "deform_demo.png"
    check_output(output, (".png",), "output")
    h, w = DEMO_SIZE
    r, c = np.mgrid[0:h, 0:w]
    board = ((r // 20 + c // 20) % 2).astype(np.float32)
    image = np.stack([0.15 + 0.8 * board, 0.15 + 0.8 * board, 0.3 + 0.6 * board], axis=-1)
    rest = Cage("network", DEMO_REST, DEMO_CELLS)
    deformed = Cage("network", DEMO_DEFORMED, DEMO_CELLS)
    panels = [(f"{name.upper()} coordinates", deform_image(image, rest, deformed, name, 1.0))
              for name in ("mv", "cmv")]
    plot_deformation_comparison(image, rest, deformed, output, panels)
    print(f"checkerboard {w}x{h} through a {len(DEMO_CELLS)}-cell network, MV and CMV")
    print(f"wrote {output} ({time.perf_counter() - t0:.2f} s)")


def batch(args) -> int:
    from gradmesh._text import progress_bar
    from gradmesh.batch import ALLOWED_FAILURES, available_cores, connect, plan, run_batch

    t0 = time.perf_counter()
    options = vectorize_options(args, ".png" if args.render else None)
    jobs = plan(args.inputs, args.out_dir, recursive=args.recursive, render=args.render,
                mesh_suffix=options.mesh_suffix)
    if not args.scheduler and jobs:
        # A local cluster's workers share this machine's cache: compile once,
        # here, rather than in every worker at once.
        _compile_note(_PIPELINE_KERNELS, _pipeline_steps(options) + ("cg",))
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
        bar = progress_bar(todo, "batch", "img")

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
