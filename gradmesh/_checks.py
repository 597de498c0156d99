"""Argument checks of the public functions: one message style, booleans refused as numbers."""

from __future__ import annotations

import math
import numbers

from ._text import quote


def integer(value, name: str, lo: int | None = None, hi: int | None = None) -> int:
    """``value`` as an ``int`` if it is an integer (not a bool) in ``[lo, hi]``; else ValueError."""
    if (isinstance(value, bool) or not isinstance(value, numbers.Integral)
            or (lo is not None and value < lo) or (hi is not None and value > hi)):
        if lo is None and hi is None:
            what = "an integer"
        elif hi is None:
            what = "a positive integer" if lo == 1 else f"an integer >= {lo}"
        else:
            what = f"an integer in {lo}..{hi}" if lo is not None else f"an integer <= {hi}"
        raise ValueError(f"{name} must be {what}, got {quote(value)}")
    return int(value)


def real(value, name: str, lo: float | None = None, *, lo_open: bool = False,
         unit: str = "") -> float:
    """``value`` as a ``float`` if it is a finite real (not a bool) ``>= lo`` (``> lo`` with
    ``lo_open``); else ValueError.  ``unit`` names what the number counts, e.g. ``"pixels"``."""
    if (isinstance(value, bool) or not isinstance(value, numbers.Real)
            or not math.isfinite(value)
            or (lo is not None and (value < lo or (lo_open and value == lo)))):
        bound = "" if lo is None else f" {'>' if lo_open else '>='} {lo:g}"
        raise ValueError(f"{name} must be a finite number{' of ' + unit if unit else ''}{bound}, "
                         f"got {quote(value)}")
    return float(value)
