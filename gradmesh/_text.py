"""Quoting user input in one-line error messages."""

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
