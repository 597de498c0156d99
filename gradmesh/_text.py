"""What the user reads: one-line error messages, and progress bars."""

from __future__ import annotations

#: Longest quoted input in a message, in characters.
QUOTE_LIMIT = 100


def quote(value, limit: int = QUOTE_LIMIT) -> str:
    """``repr(value)``, cut to about ``limit`` characters with the full length named.

    A 10 MB string in a mesh file must not become a 10 MB "one line" error.
    """
    text = repr(value)
    if len(text) <= limit:
        return text
    return f"{text[:limit]}... ({len(text)} characters)"


#: Longest one-line message, in characters (quoted input is already cut to
#: about QUOTE_LIMIT where it is quoted; this catches anything else).
MESSAGE_LIMIT = 400


def one_line(message, limit: int = MESSAGE_LIMIT) -> str:
    """``message`` (a string or an exception) as one line of at most about ``limit`` characters.

    Runs of white space, line breaks included, become one space; an exception
    without a message gives its type's name.
    """
    text = " ".join(str(message).split())
    if not text and isinstance(message, BaseException):
        text = type(message).__name__
    return text if len(text) <= limit else text[:limit] + "..."


def progress_bar(total: int, desc: str, unit: str, enabled: bool = True, **options):
    """A tqdm bar on standard error that shows only on a terminal and after a second.

    ``enabled=False`` gives a bar that draws nothing (the code stays the
    same); ``options`` go to tqdm (``bar_format``, ...).
    """
    from tqdm import tqdm

    return tqdm(total=total, desc=desc, unit=unit, delay=1.0, leave=False,
                disable=None if enabled else True, **options)
