"""Modules of ``gradmesh`` as of an earlier git revision, for same-run before/after benchmarks.

The old sources are written to a directory named by the commit (so numba's
cache of their kernels survives between runs) and loaded inside the
``gradmesh`` package as ``gradmesh.<package>.<name>_before``: their relative
imports of each other are redirected to the old copies, every other import
gets the current module.
"""

from __future__ import annotations

import importlib.util
import os
import re
import subprocess
import sys
import tempfile

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def modules_before(rev: str, package: str, names: list[str]) -> dict:
    """``{name: module}`` of ``gradmesh/<package>/<name>.py`` at ``rev``, in dependency order.

    ``package`` is "" for the top level; ``names`` must list a module before
    the ones that import it.
    """
    sha = subprocess.run(["git", "-C", ROOT, "rev-parse", rev], capture_output=True, text=True,
                         check=True).stdout.strip()
    where = os.path.join(tempfile.gettempdir(), f"gradmesh-before-{sha[:12]}",
                         package or "top")
    os.makedirs(where, exist_ok=True)
    parts = ["gradmesh"] + ([package] if package else [])
    out = {}
    for name in names:
        src = subprocess.run(["git", "-C", ROOT, "show",
                              f"{sha}:{'/'.join(parts)}/{name}.py"],
                             capture_output=True, text=True, check=True).stdout
        for old in names:  # `from .old import x` and `from . import old as y`
            src = re.sub(rf"(from \.){old}\b", rf"\g<1>{old}_before", src)
            src = re.sub(rf"(from \. import ){old}\b", rf"\g<1>{old}_before", src)
        path = os.path.join(where, f"{name}_before.py")
        if not os.path.exists(path) or open(path).read() != src:
            with open(path, "w") as f:
                f.write(src)
        spec = importlib.util.spec_from_file_location(".".join(parts + [f"{name}_before"]), path)
        module = importlib.util.module_from_spec(spec)
        sys.modules[spec.name] = module
        spec.loader.exec_module(module)
        out[name] = module
    return out
