"""``gradmesh`` command: argument parsing, error reporting, dispatch."""

from __future__ import annotations

import argparse
import sys
import time

import gradmesh

# A non-convex polygon for the coordinates demo, in the spirit of Figure 3 of
# the CMV paper.
DEMO_POLYGON = [(0.0, 0.0), (4.0, 0.0), (4.0, 3.0), (2.6, 3.0), (2.6, 1.2), (1.4, 1.2),
                (1.4, 3.0), (0.0, 3.0)]


class UsageError(Exception):
    """Bad arguments or input: reported in one line, exit status 2."""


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
        if value != value:
            raise argparse.ArgumentTypeError("NaN is not allowed")
        if lo is not None and (value < lo or (lo_open and value == lo)):
            raise argparse.ArgumentTypeError(f"must be {'>' if lo_open else '>='} {lo}, got {text}")
        if hi is not None and value > hi:
            raise argparse.ArgumentTypeError(f"must be <= {hi}, got {text}")
        return value
    return parse


def cmd_demo(args) -> None:
    from gradmesh.plots import plot_cmv_coordinates

    t0 = time.perf_counter()
    if not 0 <= args.vertex < len(DEMO_POLYGON):
        raise UsageError(f"--vertex must be in [0, {len(DEMO_POLYGON) - 1}], got {args.vertex}")
    stats = plot_cmv_coordinates(DEMO_POLYGON, args.vertex, args.output, resolution=args.resolution)
    print(f"CMV coordinates of vertex {args.vertex} on a {len(DEMO_POLYGON)}-gon, "
          f"{stats['points']} points inside: value coordinate in "
          f"[{stats['min']:.3f}, {stats['max']:.3f}]")
    print(f"wrote {args.output} ({time.perf_counter() - t0:.2f} s)")


def build_parser() -> Parser:
    p = Parser(prog="gradmesh", description="Raster image to adaptive gradient mesh and back.")
    p.add_argument("--version", action="version", version=f"gradmesh {gradmesh.__version__}")
    sub = p.add_subparsers(dest="command", metavar="COMMAND", parser_class=Parser)
    d = sub.add_parser("demo", help="plot CMV coordinate functions over a non-convex polygon")
    d.add_argument("-o", "--output", default="cmv_demo.png", help="output PNG (default cmv_demo.png)")
    d.add_argument("--vertex", type=int, default=2, help="marked vertex (default 2)")
    d.add_argument("--resolution", type=number(int, 16, 4000), default=300,
                   help="grid points per side, 16..4000 (default 300)")
    d.set_defaults(func=cmd_demo)
    return p


def main(argv=None) -> int:
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
        if args.command is None:
            parser.print_help()
            return 0
        args.func(args)
    except (UsageError, ValueError, OSError) as exc:
        msg = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        print(f"gradmesh: error: {msg}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("gradmesh: interrupted", file=sys.stderr)
        return 130
    return 0


if __name__ == "__main__":
    sys.exit(main())
