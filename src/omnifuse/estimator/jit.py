"""Optional numba: ``jitable`` marks a pure function as callable from numba-compiled code, ``jitable_as`` gives
a numpy function a loop form for numba-compiled code, ``njit`` compiles.

numba is imported only when the numba kernels are first asked for (``njit``), so importing the estimator stays
cheap and works without numba (the robot's core install) or with ``OMNIFUSE_NUMBA=0``. Plain Python calls
always run the plain functions, so the numpy fallback and the compiled kernels share one source.
"""

from __future__ import annotations

import importlib.util
import os
from collections.abc import Callable
from typing import Any, TypeVar

F = TypeVar("F", bound=Callable[..., Any])



def _numba_installed() -> bool:
    if os.environ.get("OMNIFUSE_NUMBA", "1") == "0":
        return False
    try:
        return importlib.util.find_spec("numba") is not None
    except (ImportError, ValueError, AttributeError):  # e.g. sys.modules["numba"] = None: import blocked
        return False


NUMBA_AVAILABLE = _numba_installed()
_pending: list[Callable[..., Any]] = []  # jitable functions not yet registered with numba
_pending_loops: list[tuple[Callable[..., Any], Callable[..., Any]]] = []  # (plain function, its loops for numba)


def jitable(fn: F) -> F:
    """Mark ``fn`` for use inside numba-compiled functions (registered when numba is first used)."""
    _pending.append(fn)
    return fn


def jitable_as(loops: Callable[..., Any]) -> Callable[[F], F]:
    """Mark a plain function (numpy's vector expressions) whose calls inside numba-compiled code run ``loops``
    instead: the same arithmetic element by element, in the form each is fast in (numba's small temporary
    arrays cost more than its loops; numpy's loops in Python cost more than its temporaries)."""

    def mark(fn: F) -> F:
        _pending_loops.append((fn, loops))
        return fn

    return mark


def njit(fn: F) -> F:
    """numba.njit(cache=True) of ``fn`` (numba must be available); registers the pending jitable functions."""
    if not NUMBA_AVAILABLE:
        raise RuntimeError("numba is not installed")
    import numba
    from numba.extending import overload, register_jitable

    while _pending:
        register_jitable(_pending.pop())
    while _pending_loops:
        plain, loops = _pending_loops.pop()
        overload(plain, strict=False)(lambda *args, loops=loops: loops)
    return numba.njit(cache=True)(fn)


def invalidate_stale_cache(module_file: str, sources: list[str]) -> None:
    """Drop numba's on-disk cache of ``module_file`` when any of ``sources`` changed since it was written.

    numba keys its cache on the jitted function's own file only, so an edit to a model it calls (in another
    module) would otherwise run stale machine code. A hash of all the sources sits next to the cache.
    """
    import hashlib
    import os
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
        # written whole, then renamed: a process starting meanwhile (two test workers on a fresh clone) reads the
        # old stamp or the new one, never half of one (which would make it delete the other's fresh cache)
        part = cache_dir / f"{stamp.name}.{os.getpid()}.part"
        part.write_text(digest)
        os.replace(part, stamp)
    except OSError:
        pass  # a read-only install: numba then caches elsewhere (NUMBA_CACHE_DIR) or not at all
