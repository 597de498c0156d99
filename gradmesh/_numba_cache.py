"""Keep numba's on-disk cache consistent across the package's kernel modules.

Numba keys a cached function on its own source file only.  A kernel that
calls a function from another module (the rasterizer calls the CMV kernel,
the fitter and simplifier call both) keeps running the old compiled callee
after that module changes.  So the package stamps a hash of the sources that
compiled code can depend on (every module that uses numba, and every package
module those import, transitively) into each ``__pycache__`` and drops the
cached kernels there when it differs.  Edits elsewhere (the CLI, the
pipeline, validation) keep the cache: recompiling costs minutes here.
"""

from __future__ import annotations

import ast
import glob
import hashlib
import os
import re

STAMP = "gradmesh-kernels.sha256"


# A decorator that compiles: a module with one holds cached machine code.
_COMPILED = re.compile(r"^\s*@(numba\.)?(njit|jit|vectorize|guvectorize|stencil|cfunc)\b", re.M)


def _package_imports(path: str, package_dir: str) -> set[str]:
    """Paths of the package modules that the module at ``path`` imports."""
    with open(path, "rb") as f:
        tree = ast.parse(f.read(), path)
    here = os.path.dirname(path)
    found = set()
    for node in ast.walk(tree):
        if not isinstance(node, ast.ImportFrom):
            continue
        if node.level:
            base = here
            for _ in range(node.level - 1):
                base = os.path.dirname(base)
        elif node.module and node.module.split(".")[0] == os.path.basename(package_dir):
            base, node.module = package_dir, ".".join(node.module.split(".")[1:]) or None
        else:
            continue
        stem = os.path.join(base, *(node.module or "").split(".")) if node.module else base
        # ``from .mod import f`` names a module; ``from . import mod`` names
        # submodules of a package.
        if node.module:
            candidates = [stem + ".py", os.path.join(stem, "__init__.py")]
        else:
            candidates = []
        candidates += [os.path.join(stem, a.name + ".py") for a in node.names]
        found.update(c for c in candidates if os.path.isfile(c))
    return found


def kernel_sources(package_dir: str) -> list[str]:
    """The sources compiled kernels can depend on, sorted: modules with a
    numba-compiled function, closed under package imports."""
    sources = glob.glob(os.path.join(package_dir, "**", "*.py"), recursive=True)
    todo = []
    for path in sources:
        with open(path, encoding="utf-8") as f:
            if _COMPILED.search(f.read()):
                todo.append(path)
    seen = set()
    while todo:
        path = todo.pop()
        if path in seen or os.path.basename(path) == os.path.basename(__file__):
            continue
        seen.add(path)
        todo.extend(_package_imports(path, package_dir) - seen)
    return sorted(seen)


def refresh(package_dir: str) -> None:
    """Delete stale ``.nbi``/``.nbc`` files under ``package_dir`` if any kernel
    source (see :func:`kernel_sources`) changed."""
    sources = kernel_sources(package_dir)
    h = hashlib.sha256()
    for path in sources:
        with open(path, "rb") as f:
            h.update(os.path.relpath(path, package_dir).encode() + b"\0" + f.read())
    digest = h.hexdigest()
    for cache in {os.path.join(os.path.dirname(p), "__pycache__") for p in sources}:
        stamp = os.path.join(cache, STAMP)
        try:
            with open(stamp) as f:
                if f.read() == digest:
                    continue
        except OSError:
            pass
        try:
            os.makedirs(cache, exist_ok=True)
            for stale in glob.glob(os.path.join(cache, "*.nb[ic]")):
                os.remove(stale)
            with open(stamp, "w") as f:
                f.write(digest)
        except OSError:
            # A read-only install: numba then caches elsewhere or not at all.
            pass


def cold(package_dir: str, modules) -> bool:
    """Whether any of the kernel ``modules`` (paths relative to the package,
    without ``.py``, e.g. ``"_raster_kernels"``) has nothing compiled in its
    cache yet, so its first use will compile for a while."""
    for mod in modules:
        head, name = os.path.split(mod)
        cache = os.path.join(package_dir, head, "__pycache__")
        if not glob.glob(os.path.join(cache, f"{name}.*.nbi")):
            return True
    return False
