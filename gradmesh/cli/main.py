"""``gradmesh`` command: error reporting and dispatch (the parser is in :mod:`.parser`)."""

from __future__ import annotations

import sys

from gradmesh._text import one_line

from .errors import UsageError
from .parser import build_parser


def main(argv=None) -> int:
    parser = build_parser()
    argv = sys.argv[1:] if argv is None else list(argv)
    debug = "--debug" in argv
    try:
        args = parser.parse_args(argv)
        if args.command is None:
            print(parser.format_usage().strip(), file=sys.stderr)
            return _fail(2, "no command given (gradmesh --help lists them)")
        code = args.func(args)
    except (UsageError, ValueError, OSError) as exc:
        if debug:
            raise
        return _fail(2, one_line(exc))
    except MemoryError:
        if debug:
            raise
        return _fail(2, "out of memory; try a smaller output or --max-memory")
    except RecursionError:
        if debug:
            raise
        return _fail(2, "input nested too deeply")
    except KeyboardInterrupt:
        print("gradmesh: interrupted", file=sys.stderr)
        return 130
    except Exception as exc:  # noqa: BLE001 -- the last line of defence: never a traceback
        if debug:
            raise
        print(f"gradmesh: internal error: {type(exc).__name__}: {one_line(exc)} "
              "(rerun with --debug for the traceback)", file=sys.stderr)
        return 1
    return code or 0


def _fail(code: int, message: str) -> int:
    print(f"gradmesh: error: {message}", file=sys.stderr)
    return code


if __name__ == "__main__":
    sys.exit(main())
