"""Keep numba's on-disk cache consistent across the package's kernel modules.

Numba keys a cached function on its own source file only.  A kernel that
calls a function from another module (the rasterizer calls the CMV kernel,
the fitter and simplifier call both) keeps running the old compiled callee
after that module changes.  So the package stamps a hash of all its sources
into each ``__pycache__`` and drops the cached kernels there when it differs.
"""

from __future__ import annotations

import glob
import hashlib
import os

STAMP = "gradmesh-kernels.sha256"


def refresh(package_dir: str) -> None:
    """Delete stale ``.nbi``/``.nbc`` files under ``package_dir`` if any source changed."""
    sources = sorted(glob.glob(os.path.join(package_dir, "**", "*.py"), recursive=True))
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
