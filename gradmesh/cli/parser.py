"""The ``gradmesh`` argument parser: one function per command, argument types with range checks.

Parsing imports no numba (the tables come from :mod:`gradmesh.names`, and
:mod:`.commands` imports the library inside each command), so ``--help``
and bad arguments answer at once.
"""

from __future__ import annotations

import argparse

import gradmesh
from gradmesh._text import quote
from gradmesh._warmup import NAMES as WARMUP_STEPS
from gradmesh.names import (DEFAULT_PRESET, DEFAULT_TEARS, DEFORM_INTERPOLANTS, METRICS, PRESETS,
                            SCHEDULES, START_KINDS, TEAR_MODES)

from . import commands
from .errors import UsageError


class Parser(argparse.ArgumentParser):
    def error(self, message):  # one line, no usage dump
        raise UsageError(message)


def number(kind, lo=None, hi=None, lo_open=False):
    """argparse type: a number of ``kind`` checked against a range, with a message."""
    def parse(text):
        try:
            value = kind(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected {kind.__name__}, got {text!r}") from None
        if value != value or value in (float("inf"), float("-inf")):
            raise argparse.ArgumentTypeError(f"must be a finite number, got {quote(text)}")
        if lo is not None and (value < lo or (lo_open and value == lo)):
            raise argparse.ArgumentTypeError(f"must be {'>' if lo_open else '>='} {lo}, got {text}")
        if hi is not None and value > hi:
            raise argparse.ArgumentTypeError(f"must be <= {hi}, got {text}")
        return value
    return parse


def memory_size(text):
    """argparse type for a memory budget: ``512M``, ``1.5G``, ``800K``; a bare number is MiB."""
    units = {"k": 2 ** 10, "m": 2 ** 20, "g": 2 ** 30, "t": 2 ** 40}
    t = text.strip().lower().removesuffix("ib").removesuffix("b")
    unit = units.get(t[-1:], None)
    try:
        value = float(t[:-1] if unit else t) * (unit or 2 ** 20)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a size such as 512M or 2G, got "
                                         f"{quote(text)}") from None
    if not (value == value and 2 ** 20 <= value <= 2 ** 50):
        raise argparse.ArgumentTypeError(f"must be between 1M and 1024T, got {quote(text)}")
    return int(value)


def grid_spec(text):
    """argparse type for ``ROWSxCOLS``."""
    try:
        rows, cols = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected ROWSxCOLS such as 16x24, got {quote(text)}") from None
    if rows < 1 or cols < 1:
        raise argparse.ArgumentTypeError(f"rows and columns must be >= 1, got {quote(text)}")
    return rows, cols


def threshold_list(text):
    """argparse type for ``T1,T2,...``: finite, >= 0, strictly increasing."""
    try:
        ts = [float(v) for v in text.split(",")]
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected numbers separated by commas, got {quote(text)}") from None
    if not all(t == t and t not in (float("inf"), float("-inf")) and t >= 0 for t in ts):
        raise argparse.ArgumentTypeError(f"thresholds must be finite and >= 0, got {quote(text)}")
    if any(b <= a for a, b in zip(ts, ts[1:])):
        raise argparse.ArgumentTypeError(f"thresholds must be strictly increasing, got {quote(text)}")
    return ts


def color_spec(text):
    """argparse type for ``V[,V...]``: 1 to 4 values in [0, 1]."""
    try:
        vals = [float(v) for v in text.split(",")]
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"expected numbers separated by commas, got {quote(text)}") from None
    if not 1 <= len(vals) <= 4 or not all(0.0 <= v <= 1.0 for v in vals):
        raise argparse.ArgumentTypeError(f"expected 1 to 4 values in [0, 1], got {quote(text)}")
    return vals


def add_file_loss(p) -> None:
    """``--file-loss``: the PSNR a quantised .gmz may lose (gradmesh.formats.gmz.DEFAULT_FILE_LOSS)."""
    p.add_argument("--file-loss", type=number(float, 0.0, 10.0), default=0.1, metavar="DB",
                   help=".gmz output: PSNR against the image that quantising may lose, in dB, "
                        "0..10 (default 0.1); --exact keeps everything")


def add_vectorize_options(p) -> None:
    """The fitting options ``vectorize`` and ``batch`` share (read by commands.vectorize_options)."""
    p.add_argument("--preset", choices=sorted(PRESETS), default=DEFAULT_PRESET,
                   help="cell size and threshold defaults (default balanced)")
    size = p.add_mutually_exclusive_group()
    size.add_argument("--cell", type=number(float, 2.0, 4096.0), default=None,
                      help="start cell size in pixels, 2..4096 (preset default): the grid's, or "
                           "the quadtree's finest")
    size.add_argument("--grid", type=grid_spec, default=None, metavar="ROWSxCOLS",
                      help="regular grid of ROWS x COLS cells")
    p.add_argument("--metric", choices=METRICS, default=None,
                   help="simplifier cost of a merged face: its RMS error, the RMS weighted by "
                        "the square root of its share of the image (area), the maximum or "
                        "the 95th percentile (preset default)")
    p.add_argument("--start", choices=START_KINDS, default=None,
                   help="start mesh: the regular grid at --cell, or a quadtree with cells that "
                        "small only where a cubic misses the image by more than the threshold "
                        "(at most 8) (default: the preset's; grid with --cell or --grid)")
    p.add_argument("--max-start-nodes", type=number(int, 4, 10 ** 9), default=None, metavar="N",
                   help="at most N start nodes: a grid start grows its cell, a quadtree start "
                        "splits less (default: the preset's, none with --cell or --grid)")
    p.add_argument("--bits", type=int, choices=(8, 16, 32), default=None,
                   help="render bit depth, 32 = float (default: the input's, as far as the "
                        "format allows)")
    p.add_argument("--threshold", type=number(float, 0.0), default=None,
                   help="simplify up to this cost (in 1/255 of the image's range, see "
                        "--metric; >= 0; preset default); 0 keeps the start mesh")
    p.add_argument("--no-refit", action="store_true", help="keep fitted node data after simplifying")
    p.add_argument("--exact", action="store_true", help=".gmz output: keep float64 values losslessly")
    add_file_loss(p)
    p.add_argument("--optimize", type=number(int, 0, 1000), default=None, metavar="N",
                   help="then N rounds of node position optimisation, 0..1000 (preset default;"
                        " images up to 2^17 pixels: 4N rounds of one sweep)")
    p.add_argument("--tears", choices=TEAR_MODES, default=DEFAULT_TEARS,
                   help="auto: last, tear the mesh edges on image steps where that pays for "
                        f"its bytes; off: none (default {DEFAULT_TEARS})")


def _vectorize(sub) -> None:
    """gradmesh vectorize IMAGE -o MESH"""
    v = sub.add_parser("vectorize", help="fit a gradient mesh to an image")
    v.add_argument("image", help="input image (PNG, JPEG, TIFF, EXR, ...)")
    v.add_argument("-o", "--output", required=True, help="output mesh (.json, or .gmz: compact)")
    add_vectorize_options(v)
    v.add_argument("--render", default=None, metavar="OUT.png", help="also render the mesh to OUT.png")
    v.add_argument("--max-memory", type=memory_size, default=None, metavar="SIZE",
                   help="refuse up front a fit estimated to need more memory, e.g. 2G "
                        "(default: the machine's available memory)")
    v.add_argument("--tiles", type=number(int, 64, 1 << 20), default=None, metavar="SIZE",
                   help="cut the image into tiles of SIZE pixels (>= 64), vectorized side by "
                        "side on Dask with shared borders and stitched into one mesh; only "
                        "the tiles are ever in memory, and a rerun keeps finished tiles")
    add_cluster_options(v, "with --tiles: ")
    v.set_defaults(func=commands.vectorize)


def add_cluster_options(p, prefix: str = "") -> None:
    """``--scheduler`` or ``--workers``: where ``batch`` and tiled ``vectorize`` run."""
    where = p.add_mutually_exclusive_group()
    where.add_argument("--scheduler", default=None, metavar="tcp://HOST:PORT",
                       help=prefix + "run on this existing Dask cluster (default: a local "
                                     "cluster)")
    where.add_argument("--workers", type=number(int, 1, 1024), default=None,
                       help=prefix + "local cluster worker processes, 1..1024 (default one per "
                                     "core)")


def _batch(sub) -> None:
    """gradmesh batch INPUT... -o DIR"""
    b = sub.add_parser("batch", help="vectorize many images, locally or on a Dask cluster")
    b.add_argument("inputs", nargs="+", metavar="INPUT",
                   help="image files, directories (images found by extension) or glob patterns")
    b.add_argument("-o", "--out-dir", required=True,
                   help="output directory (created if missing): meshes mirror the input names")
    b.add_argument("--recursive", action="store_true",
                   help="also look in subdirectories (and let ** in a pattern match them)")
    add_vectorize_options(b)
    b.add_argument("--render", action="store_true", help="also render each mesh to NAME.render.png")
    b.add_argument("--format", choices=("json", "gmz"), default="json",
                   help="mesh file format (default json; gmz is compact)")
    b.add_argument("--force", action="store_true",
                   help="redo images whose outputs are newer than the input")
    add_cluster_options(b)
    b.set_defaults(func=commands.batch)


def _simplify(sub) -> None:
    """gradmesh simplify MESH --image IMAGE --thresholds T,... --out-dir DIR"""
    s = sub.add_parser("simplify", help="simplify a mesh for a sweep of thresholds")
    s.add_argument("mesh", help="input mesh (.json or .gmz), usually from vectorize --threshold 0")
    s.add_argument("--image", required=True, help="the image the mesh approximates")
    s.add_argument("--thresholds", type=threshold_list, required=True, metavar="T1,T2,...",
                   help="strictly increasing costs, e.g. 1,2,4,8")
    s.add_argument("--out-dir", required=True, help="output directory (created if missing)")
    s.add_argument("--metric", choices=METRICS, default="rms",
                   help="cost of a face: RMS (default), the RMS weighted by the square root of "
                        "its share of the image (area), max or 95th percentile error, in 1/255 "
                        "of the image's range")
    s.add_argument("--schedule", choices=SCHEDULES, default=SCHEDULES[0],
                   help="one queue for removal and straightening (default) or removal first")
    # The defaults are gradmesh.simplify.DEFAULT_CAP and DEFAULT_MAX_CORNERS
    # (not imported here: it would load numba for --help; a test keeps them in
    # step).
    s.add_argument("--cap", type=number(int, 0, 10 ** 7), default=None,
                   help="pixel sample cap per scored face, 0 = all (default 96)")
    s.add_argument("--max-corners", type=number(int, 3, 1000), default=None, metavar="N",
                   help="most corners of a merged face, 3..1000 (default 16)")
    s.add_argument("--no-refit", action="store_true", help="do not refit node data per result")
    s.add_argument("--render", action="store_true", help="also write DIR/render_tT.png per threshold")
    s.add_argument("--format", choices=("json", "gmz"), default="json",
                   help="format of DIR/mesh_tT.* (default json)")
    s.add_argument("--exact", action="store_true", help="gmz: keep float64 values losslessly")
    add_file_loss(s)
    s.add_argument("--optimize", type=number(int, 0, 1000), default=0, metavar="N",
                   help="N rounds of node position optimisation per result, 0..1000 (default 0;"
                        " images up to 2^17 pixels: 4N rounds of one sweep)")
    s.add_argument("--max-memory", type=memory_size, default=None, metavar="SIZE",
                   help="refuse up front a sweep estimated to need more memory, e.g. 2G "
                        "(default: the machine's available memory)")
    s.set_defaults(func=commands.simplify_sweep)


def _rasterize(sub) -> None:
    """gradmesh rasterize MESH -o IMAGE"""
    r = sub.add_parser("rasterize", help="render a gradient mesh to an image")
    r.add_argument("mesh", help="input mesh (.json or .gmz)")
    r.add_argument("-o", "--output", required=True, help="output image (.png, or .exr/.tif)")
    sc = r.add_mutually_exclusive_group()
    sc.add_argument("--scale", type=number(float, 0.0, 64.0, lo_open=True), default=None,
                    help="output pixels per mesh pixel, (0, 64] (default 1)")
    sc.add_argument("--width", type=number(int, 1, 65536), default=None, help="output width in pixels")
    r.add_argument("--wireframe", action="store_true", help="overlay face edges and nodes")
    r.add_argument("--bits", type=int, choices=(8, 16, 32), default=None,
                   help="bit depth, 32 = float (default: 32 for .exr and .tif, 8 for .png)")
    r.add_argument("--max-memory", type=memory_size, default=None, metavar="SIZE",
                   help="working memory budget, e.g. 512M or 2G (default 1G); bigger outputs "
                        "are made in strips, and a render that cannot fit is refused")
    r.set_defaults(func=commands.rasterize)


def _export(sub) -> None:
    """gradmesh export MESH -o FILE"""
    e = sub.add_parser("export", help="write a mesh as vector PDF, SVG 2 (mesh gradients) or "
                                      "a self-contained WebGL2 viewer page (HTML)")
    e.add_argument("mesh", help="input mesh (.json or .gmz): gray, RGB or RGBA (alpha is dropped "
                                "from PDF and SVG)")
    e.add_argument("-o", "--output", required=True,
                   help="output by extension: .pdf (portable: MuPDF, poppler, pdf.js), .svg "
                        "(Inkscape; browsers do not draw mesh gradients), .svgz (the same, "
                        "gzip-compressed) or .html (the exact mesh in any browser with WebGL2; "
                        "one file, no network)")
    e.add_argument("--tolerance", type=number(float, 0.0, 255.0, lo_open=True), default=None,
                   help="PDF and SVG: largest colour error of the shading against the mesh at "
                        "half-pixel steps, 8-bit units, (0, 255] (default 2 for PDF, 8 for SVG)")
    e.add_argument("--dpi", type=number(float, 1.0, 10000.0), default=72.0,
                   help="PDF page size: image pixels per inch, 1..10000 (default 72: 1 px = 1 pt)")
    e.set_defaults(func=commands.export)


def _deform(sub) -> None:
    """gradmesh deform INPUT --cage REST --to DEFORMED -o OUT"""
    df = sub.add_parser("deform", help="warp an image or a mesh with a cage")
    df.add_argument("input", help="input image, or mesh (.json or .gmz)")
    df.add_argument("--cage", required=True, metavar="REST.json",
                    help="rest cage (docs/cage-format.md)")
    df.add_argument("--to", required=True, metavar="DEFORMED.json",
                    help="deformed cage, same structure as the rest cage")
    df.add_argument("-o", "--output", required=True,
                    help="output image (.png, .tif, .exr), or mesh (.json or .gmz) for a mesh "
                         "input")
    df.add_argument("--interpolant", choices=DEFORM_INTERPOLANTS, default=DEFORM_INTERPOLANTS[0],
                    help="network interpolant: cmv (C1 across shared edges, default) or mv")
    df.add_argument("--background", type=color_spec, default=None, metavar="V[,V...]",
                    help="colour outside the deformed cage, 1 or k values in [0, 1] (default 0; "
                         "images with alpha are transparent there)")
    df.add_argument("--bits", type=int, choices=(8, 16), default=8,
                    help="PNG bit depth (default 8)")
    df.set_defaults(func=commands.deform)


def _demo(sub) -> None:
    """gradmesh demo [coords|deform]"""
    d = sub.add_parser("demo", help="plot CMV coordinate functions over a non-convex polygon, or "
                                    "(demo deform) the MV vs CMV cage-network comparison")
    d.add_argument("what", nargs="?", choices=("coords", "deform"), default="coords",
                   help="coords: CMV coordinate functions (default); deform: a checkerboard "
                        "warped through a two-cell network by MV and by CMV")
    d.add_argument("-o", "--output", default=None,
                   help="output PNG (default cmv_demo.png, or deform_demo.png)")
    d.add_argument("--vertex", type=int, default=2, help="marked vertex (default 2)")
    d.add_argument("--resolution", type=number(int, 16, 4000), default=300,
                   help="grid points per side, 16..4000 (default 300)")
    d.set_defaults(func=commands.demo)


def _warmup(sub) -> None:
    """gradmesh warmup [STEP...]"""
    w = sub.add_parser("warmup", help="compile the kernels ahead into the cache (for images of "
                                      "containers and cluster workers; a first run does it anyway)")
    # No choices=: with nargs="*" Python 3.11's argparse checks the empty
    # default against them and refuses a bare `gradmesh warmup`.
    w.add_argument("steps", nargs="*", metavar="STEP",
                   help=f"parts to compile, with the parts they need: {', '.join(WARMUP_STEPS)} "
                        "(default all; export and deform compile on first use)")
    w.add_argument("--workers", type=number(int, 1, 64), default=2,
                   help="compiling processes, 1..64 (default 2)")
    w.set_defaults(func=commands.warmup)


def _viewer_js(sub) -> None:
    """gradmesh viewer-js -o DIR"""
    j = sub.add_parser("viewer-js", help="copy the viewer's JavaScript modules, for embedding")
    j.add_argument("-o", "--output", required=True, metavar="DIR",
                   help="directory to write gradmesh.js, gmz.js and vendor/ into (created)")
    j.set_defaults(func=commands.viewer_js)


COMMANDS = (_demo, _vectorize, _batch, _simplify, _deform, _rasterize, _export, _viewer_js,
            _warmup)


def build_parser() -> Parser:
    p = Parser(prog="gradmesh", description="Raster image to adaptive gradient mesh and back.")
    p.add_argument("--version", action="version", version=f"gradmesh {gradmesh.__version__}")
    p.add_argument("--debug", action="store_true",
                   help="show the Python traceback of an unexpected error")
    sub = p.add_subparsers(dest="command", metavar="COMMAND", parser_class=Parser)
    for add in COMMANDS:
        add(sub)
    return p
