"""The project's own pages: they speak of gradmesh, not of how it was built, and they cover it.

README.md, everything under docs/, and the comments and docstrings of the package
(read with :mod:`tokenize`) must not name work sessions, numbered issues or team
roles; README's synopsis names every command, docs/cli.md every flag, and both
give the presets the library has.
"""

from __future__ import annotations

import argparse
import io
import os
import re
import tokenize

import pytest

from gradmesh.cli.parser import build_parser

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
PACKAGE = os.path.join(ROOT, "gradmesh")

# How the project was built, not what it is.
HISTORY = re.compile(r"\bsessions?\b|\bissues?\s*#?\s*\d", re.I)
# A team role.  (Not "helper": the pages use it for code, as in numba's own helpers.)  The
# verb "lead to" is allowed.
ROLES = re.compile(r"\blead\b(?!\s+to\b)", re.I)


def comments_and_docstrings(source: str) -> list[tuple[int, str]]:
    """``(line, text)`` of every comment and every string that is a statement of its own
    (module, class and function docstrings, attribute docstrings) in Python ``source``."""
    found = []
    tokens = list(tokenize.generate_tokens(io.StringIO(source).readline))
    starts_line = True
    for i, tok in enumerate(tokens):
        if tok.type == tokenize.COMMENT:
            found.append((tok.start[0], tok.string))
            continue
        if tok.type == tokenize.STRING and starts_line:
            j = i + 1
            while j < len(tokens) and tokens[j].type in (tokenize.STRING, tokenize.NL,
                                                           tokenize.COMMENT):
                j += 1
            if j == len(tokens) or tokens[j].type in (tokenize.NEWLINE, tokenize.ENDMARKER):
                found.extend((t.start[0], t.string) for t in tokens[i:j]
                             if t.type == tokenize.STRING)
        if tok.type not in (tokenize.NL, tokenize.COMMENT, tokenize.ENCODING):
            starts_line = tok.type in (tokenize.NEWLINE, tokenize.INDENT, tokenize.DEDENT)
    return found


def _page_paths() -> list[str]:
    paths = [os.path.join(ROOT, "README.md")]
    for top, dirs, files in os.walk(os.path.join(ROOT, "docs")):
        dirs.sort()
        paths += [os.path.join(top, f) for f in sorted(files)]
    return paths


def _text(path: str) -> str | None:
    """The file's text, or None for a binary file (figures)."""
    with open(path, "rb") as f:
        data = f.read()
    if b"\0" in data:
        return None
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError:
        return None


# Code spans (``name`` or `name`) name code, such as a DevTools ``session`` argument: not prose.
CODE_SPAN = re.compile(r"``[^`\n]+``|`[^`\n]+`")


def _hits(pattern: re.Pattern, lines) -> list[str]:
    return [f"{where}: {m.group(0)!r} in {text.strip()[:80]!r}"
            for where, text in lines for m in pattern.finditer(CODE_SPAN.sub("", text))]


def _page_lines(path: str):
    text = _text(path)
    rel = os.path.relpath(path, ROOT)
    return [] if text is None else [(f"{rel}:{n}", line)
                                    for n, line in enumerate(text.splitlines(), 1)]


def _package_files() -> list[str]:
    out = []
    for top, dirs, files in os.walk(PACKAGE):
        dirs[:] = sorted(d for d in dirs if d != "__pycache__")
        out += [os.path.join(top, f) for f in sorted(files) if f.endswith(".py")]
    return out


@pytest.mark.parametrize("path", _page_paths(), ids=lambda p: os.path.relpath(p, ROOT))
def test_pages_do_not_speak_of_how_they_were_built(path):
    lines = _page_lines(path)
    assert not _hits(HISTORY, lines)
    assert not _hits(ROLES, lines)


def test_package_comments_and_docstrings_do_not_speak_of_how_it_was_built():
    hits = []
    for path in _package_files():
        with open(path, encoding="utf-8") as f:
            parts = comments_and_docstrings(f.read())
        rel = os.path.relpath(path, ROOT)
        hits += _hits(HISTORY, [(f"{rel}:{line}", text) for line, text in parts])
    assert not hits


def test_the_scan_finds_comments_and_docstrings_and_nothing_else():
    source = '''"""Module docstring: session one."""
import os  # issue 12 fixed here
X = "issue 3 in a string value"
#: attribute comment
Y = 2
"""Attribute docstring, issue 4."""


class A:
    """Class docstring."""

    def f(self, a=("issue 5",)):
        """Function docstring,
        over two lines (issue 6)."""
        return {"k": "session"}[
            "k"]


def g():
    "single-quoted docstring"
    s = ("implicitly "
         "concatenated")
    return s
'''
    texts = [text for _, text in comments_and_docstrings(source)]
    assert texts == ['"""Module docstring: session one."""', "# issue 12 fixed here",
                     "#: attribute comment", '"""Attribute docstring, issue 4."""',
                     '"""Class docstring."""',
                     '"""Function docstring,\n        over two lines (issue 6)."""',
                     '"single-quoted docstring"']
    found = _hits(HISTORY, [(str(n), t) for n, t in comments_and_docstrings(source)])
    assert [h.split(":")[0] for h in found] == ["1", "2", "6", "13"]


def test_code_spans_are_not_prose():
    lines = [("a", "Send it to ``session``, the DevTools target."), ("b", "`issue 5` is a name"),
             ("c", "as in session 4, with ``x``")]
    assert [h.split(":")[0] for h in _hits(HISTORY, lines)] == ["c"]


@pytest.mark.parametrize("text, flagged", [
    ("last session's preset", True), ("Session 3", True), ("sessions", True),
    ("before issue 13", True), ("issues 12/13", True), ("Issue #8", True), ("issue8", True),
    ("a sessional", False), ("an issue with the cache", False), ("the issue's table", False)])
def test_history_words(text, flagged):
    assert bool(HISTORY.search(text)) == flagged


@pytest.mark.parametrize("text, flagged", [
    ("the lead's solver", True), ("left for the lead", True), ("Lead: review", True),
    ("these lead to faces", False), ("leading zeros", False), ("mislead", False),
    ("numba's own helpers", False)])
def test_role_words(text, flagged):
    assert bool(ROLES.search(text)) == flagged


def _commands() -> dict[str, argparse.ArgumentParser]:
    sub = next(a for a in build_parser()._actions if isinstance(a, argparse._SubParsersAction))
    return dict(sub.choices)


def test_readme_synopsis_names_every_command():
    with open(os.path.join(ROOT, "README.md"), encoding="utf-8") as f:
        readme = f.read()
    missing = [name for name in _commands()
               if not re.search(rf"^gradmesh {re.escape(name)}\b", readme, re.M)]
    assert not missing


def test_cli_reference_lists_every_flag_of_every_command():
    with open(os.path.join(ROOT, "docs", "cli.md"), encoding="utf-8") as f:
        sections = re.split(r"^## ", f.read(), flags=re.M)
    by_name = {s.split("\n", 1)[0].strip(): s for s in sections[1:]}
    missing = []
    for name, parser in _commands().items():
        section = by_name.get(name)
        if section is None:
            missing.append(name)
            continue
        for action in parser._actions:
            for flag in action.option_strings:
                if flag not in ("-h", "--help") and f"`{flag}" not in section and \
                        f", {flag}" not in section:
                    missing.append(f"{name} {flag}")
    assert not missing


@pytest.mark.parametrize("page", ["README.md", os.path.join("docs", "cli.md")])
def test_preset_tables_match_the_library(page):
    from gradmesh.names import PRESETS

    with open(os.path.join(ROOT, page), encoding="utf-8") as f:
        rows = re.findall(r"^\| `(\w+)`(?: \(default\))? \|(.*)\|$", f.read(), re.M)
    table = {name: [c.strip() for c in cells.split("|")] for name, cells in rows
             if name in PRESETS}
    assert sorted(table) == sorted(PRESETS)
    for name, (start, cell, threshold, rounds, most, metric) in table.items():
        p = PRESETS[name]
        assert ("quadtree" if "quadtree" in start else "grid") == p["start"]
        assert float(cell.removesuffix(" px")) == p["cell"]
        assert float(threshold) == p["threshold"]
        assert int(rounds) == p["optimize"]
        assert (None if most in ("-", "none") else int(most.replace(",", ""))) == \
            p["max_start_nodes"]
        assert metric == p["metric"]
