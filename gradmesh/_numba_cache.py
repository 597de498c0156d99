"""Keep numba's on-disk cache consistent across the package's kernel modules.

Numba keys a cached function on its own source file only.  A kernel that
calls a function from another module (the rasterizer calls the CMV kernel,
the fitter and simplifier call both) keeps running the old compiled callee
after that module changes.  So the package stamps, per kernel module, a hash
of the sources its compiled code can depend on (the module and every package
module it imports, transitively) into its cache directory (``__pycache__``,
or numba's directory for it under ``NUMBA_CACHE_DIR``), and drops that
module's cached kernels when the hash differs.  Editing one kernel module
recompiles it and the modules that import it, not the others; edits
elsewhere (the CLI, the pipeline, validation) keep the cache: recompiling
costs minutes here.
"""

from __future__ import annotations

import glob
import hashlib
import os
import re

STAMP = "gradmesh-kernels.sha256"


# A decorator that compiles: a module with one holds cached machine code.
_COMPILED = re.compile(r"^\s*@(numba\.)?(njit|jit|vectorize|guvectorize|stencil|cfunc)\b", re.M)


# ``from X import names`` at the start of a line (names may be a
# parenthesised list over several lines).  Text, not a parse: an import
# quoted in a docstring only adds a file to the hash.
_IMPORT = re.compile(r"^[ \t]*from[ \t]+(\.*)([\w.]*)[ \t]+import[ \t]+(\([^)]*\)|[^\n#]*)", re.M)


def _package_imports(path: str, text: str, package_dir: str) -> set[str]:
    """Paths of the package modules that the module at ``path`` (source ``text``) imports."""
    here = os.path.dirname(path)
    found = set()
    for dots, module, names in _IMPORT.findall(text):
        if dots:
            base = here
            for _ in range(len(dots) - 1):
                base = os.path.dirname(base)
        elif module.split(".")[0] == os.path.basename(package_dir):
            base, module = package_dir, ".".join(module.split(".")[1:])
        else:
            continue
        stem = os.path.join(base, *module.split(".")) if module else base
        # ``from .mod import f`` names a module; ``from . import mod`` names
        # submodules of a package.
        candidates = [stem + ".py", os.path.join(stem, "__init__.py")] if module else []
        for name in names.strip("()").split(","):
            if name.split():
                candidates.append(os.path.join(stem, name.split()[0] + ".py"))
        found.update(c for c in candidates if os.path.isfile(c))
    return found


def _texts(package_dir: str) -> dict[str, str]:
    texts = {}
    for path in glob.glob(os.path.join(package_dir, "**", "*.py"), recursive=True):
        with open(path, encoding="utf-8") as f:
            texts[path] = f.read()
    return texts


def _closure(start, texts: dict[str, str], package_dir: str) -> dict[str, str]:
    """``{path: source}`` of the modules ``start`` and all package modules they import."""
    todo, seen = list(start), {}
    while todo:
        path = todo.pop()
        if path in seen or os.path.basename(path) == os.path.basename(__file__):
            continue
        seen[path] = texts[path]
        todo.extend(_package_imports(path, texts[path], package_dir) - seen.keys())
    return seen


def _kernel_modules(texts: dict[str, str]) -> list[str]:
    """The modules with a numba-compiled function, sorted."""
    return sorted(p for p, t in texts.items() if _COMPILED.search(t))


def _kernel_texts(package_dir: str) -> dict[str, str]:
    """``{path: source}`` of the sources compiled kernels can depend on:
    modules with a numba-compiled function, closed under package imports."""
    texts = _texts(package_dir)
    return _closure(_kernel_modules(texts), texts, package_dir)


def cache_dir(source_dir: str) -> str:
    """Where numba caches the kernels of the modules in ``source_dir``: its
    ``__pycache__``, or its subdirectory of ``NUMBA_CACHE_DIR`` if that is set."""
    user = os.environ.get("NUMBA_CACHE_DIR")
    if user:
        from numba.core.caching import UserProvidedCacheLocator

        sub = UserProvidedCacheLocator.get_suitable_cache_subpath(os.path.join(source_dir, "m.py"))
        return os.path.join(user, sub)
    return os.path.join(source_dir, "__pycache__")


def kernel_sources(package_dir: str) -> list[str]:
    """The sources compiled kernels can depend on, sorted (see :func:`refresh`)."""
    return sorted(_kernel_texts(package_dir))


def _digest(sources: dict[str, str], package_dir: str) -> str:
    h = hashlib.sha256()
    for path in sorted(sources):
        h.update(os.path.relpath(path, package_dir).encode() + b"\0" + sources[path].encode())
    return h.hexdigest()


def refresh(package_dir: str) -> None:
    """Delete the stale ``.nbi``/``.nbc`` files of every kernel module under
    ``package_dir``: those of a module whose own source or any package module
    it imports (see :func:`kernel_sources`) changed since they were stamped."""
    texts = _texts(package_dir)
    for module in _kernel_modules(texts):
        digest = _digest(_closure([module], texts, package_dir), package_dir)
        cache = cache_dir(os.path.dirname(module))
        name = os.path.splitext(os.path.basename(module))[0]
        stamp = os.path.join(cache, f"{name}.{STAMP}")
        try:
            with open(stamp) as f:
                if f.read() == digest:
                    continue
        except OSError:
            pass
        try:
            os.makedirs(cache, exist_ok=True)
            for stale in glob.glob(os.path.join(cache, f"{name}.*.nb[ic]")):
                os.remove(stale)
            # Written whole, then renamed: a process starting meanwhile never
            # reads half a stamp.
            with open(stamp + f".{os.getpid()}", "w") as f:
                f.write(digest)
            os.replace(stamp + f".{os.getpid()}", stamp)
        except OSError:
            # A read-only install: numba then caches elsewhere or not at all.
            pass


def cold(package_dir: str, modules) -> bool:
    """Whether any of the kernel ``modules`` (paths relative to the package,
    without ``.py``, e.g. ``"_raster_kernels"``) has nothing compiled in its
    cache yet, so its first use will compile for a while."""
    for mod in modules:
        head, name = os.path.split(mod)
        cache = cache_dir(os.path.join(package_dir, head))
        if not glob.glob(os.path.join(cache, f"{name}.*.nbi")):
            return True
    return False
