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
