"""Optional numba: ``jitable`` marks a pure function as callable from numba-compiled code, and is the identity
when numba is not installed (the robot's core install) or ``OMNIFUSE_NUMBA=0``. Plain Python calls always run
the plain function, so the numpy fallback and the compiled kernels share one source.
"""

from __future__ import annotations

import os
from collections.abc import Callable
from typing import Any, TypeVar

F = TypeVar("F", bound=Callable[..., Any])

try:
    if os.environ.get("OMNIFUSE_NUMBA", "1") == "0":
        raise ImportError("disabled by OMNIFUSE_NUMBA=0")
    import numba
    from numba.extending import register_jitable

    NUMBA_AVAILABLE = True
except ImportError:
    numba = None
    NUMBA_AVAILABLE = False


def jitable(fn: F) -> F:
    """Register ``fn`` for use inside numba-compiled functions; returns ``fn`` itself."""
    if NUMBA_AVAILABLE:
        register_jitable(fn)
    return fn


def njit(fn: F) -> F:
    """numba.njit(cache=True) of ``fn`` (numba must be available)."""
    if not NUMBA_AVAILABLE:
        raise RuntimeError("numba is not installed")
    return numba.njit(cache=True)(fn)


def invalidate_stale_cache(module_file: str, sources: list[str]) -> None:
    """Drop numba's on-disk cache of ``module_file`` when any of ``sources`` changed since it was written.

    numba keys its cache on the jitted function's own file only, so an edit to a model it calls (in another
    module) would otherwise run stale machine code. A hash of all the sources sits next to the cache.
    """
    import hashlib
    from pathlib import Path

    digest = hashlib.sha256(b"".join(Path(s).read_bytes() for s in sources)).hexdigest()
    cache_dir = Path(module_file).parent / "__pycache__"
    stamp = cache_dir / f"{Path(module_file).stem}.sources.sha256"
    try:
        if stamp.exists() and stamp.read_text() == digest:
            return
        for old in cache_dir.glob(f"{Path(module_file).stem}.*.nb[ic]"):
            old.unlink()
        cache_dir.mkdir(exist_ok=True)
        stamp.write_text(digest)
    except OSError:
        pass  # a read-only install: numba then caches elsewhere (NUMBA_CACHE_DIR) or not at all
