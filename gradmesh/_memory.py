"""Up-front memory estimates, so a command refuses work it cannot finish.

The estimates are deliberately conservative linear models of peak resident
memory above the interpreter's own, fitted to measurements
(docs/performance.md, "Fit"): a fit keeps the image, its smoothed copy and per-pixel weight
blocks (bytes per pixel and channel), and the sparse normal equations and
their factorisation (bytes per node and channel).
"""

from __future__ import annotations

import os

#: Fit working memory per image sample (pixel x channel), bytes.
FIT_BYTES_PER_SAMPLE = 24
#: Fit working memory per node and channel (normal equations, solve), bytes.
FIT_BYTES_PER_NODE = 5_000
#: Fixed part, bytes.
FIT_BYTES_FIXED = 64 << 20


def fit_bytes(height: int, width: int, k: int, nodes: int) -> int:
    """Estimated peak working memory of fitting ``nodes`` nodes to an image, in bytes."""
    return int(FIT_BYTES_PER_SAMPLE * height * width * k + FIT_BYTES_PER_NODE * nodes * k
               + FIT_BYTES_FIXED)


def available() -> int | None:
    """Memory the system could give this process now (``MemAvailable``), or None if unknown."""
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    try:
        return os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
    except (ValueError, OSError, AttributeError):
        return None


def mib(n: int) -> str:
    """Bytes as a short MiB/GiB figure for messages."""
    if n >= 2 ** 30:
        return f"{n / 2 ** 30:.1f} GiB"
    return f"{n / 2 ** 20:.0f} MiB" if n >= 10 * 2 ** 20 else f"{n / 2 ** 20:.1f} MiB"


def check(need: int, budget: int | None, what: str) -> None:
    """Raise ValueError naming the size needed if ``need`` exceeds ``budget``.

    ``budget`` None means the memory available now (no check if unknown).
    """
    limit = budget if budget is not None else available()
    if limit is not None and need > limit:
        source = "--max-memory" if budget is not None else "available memory"
        raise ValueError(f"{what} needs about {mib(need)}, more than the {mib(limit)} of "
                         f"{source}")
