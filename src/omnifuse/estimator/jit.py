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

import numpy as np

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
    if not _STACK:
        _STACK.append(_register_stack_zeros() if _numba_checked() else _register_plain_scratch())
    try:
        dispatcher = numba.njit(cache=True)(fn)
    except RuntimeError as e:  # numba found no writable cache directory (in the tree, NUMBA_CACHE_DIR, the user's)
        _warn_uncached(str(e))
        return numba.njit(fn)  # type: ignore[no-any-return]
    if QUICK_LOAD:
        _load_without_refresh(dispatcher)
    return dispatcher


def stack_zeros(capacity: int, n: int) -> np.ndarray:
    """``n`` zeros as a float64 array, for scratch that does not outlive the calling function: ``np.zeros(n)``;
    compiled, where ``n`` <= ``capacity`` (a constant), the first ``n`` of ``capacity`` floats on the calling
    function's stack (no allocation, and no reference count: the array has no meminfo), zeroed at each call.

    The array is valid until its function returns (or yields) or the same call site runs again: never return it,
    store it where it outlives the call, or keep it from one loop iteration to the next (a test checks that no
    compiled kernel returns an array). On a numba release outside :data:`QUICK_LOAD_NUMBA` (whose internals the
    intrinsic was checked against) it is ``np.zeros(n)`` compiled, as is :func:`borrowed` the identity."""
    return np.zeros(n)


_STACK: list[Any] = []  # the compiled form of stack_zeros, registered once


def _register_stack_zeros() -> Any:
    """Register :func:`stack_zeros`'s compiled form with numba (an ``alloca`` in the caller's entry block) and
    :func:`borrowed`'s. numba's array internals are imported in the code generation only, which runs when a kernel
    is compiled, not when its cached form is loaded (their import costs ~20 ms of every start)."""
    from numba import types
    from numba.extending import intrinsic, overload

    vector = types.Array(types.float64, 1, "C")

    @intrinsic
    def _on_stack(typingctx: Any, capacity: Any, n: Any) -> Any:
        if not isinstance(capacity, types.IntegerLiteral) or not isinstance(n, types.Integer):
            return None
        size = capacity.literal_value

        def codegen(context: Any, builder: Any, sig: Any, args: Any) -> Any:
            from llvmlite import ir
            from numba.core import cgutils
            from numba.np.arrayobj import make_array, populate_array

            intp = context.get_value_type(types.intp)
            with builder.goto_entry_block():  # once per call of the function, not per loop iteration
                data = builder.alloca(ir.DoubleType(), size=ir.Constant(intp, size))
            count = context.cast(builder, args[1], sig.args[1], types.intp)
            eight = ir.Constant(intp, 8)
            cgutils.memset(builder, data, builder.mul(count, eight), 0)
            array = make_array(vector)(context, builder)
            populate_array(array, data=data, shape=[count], strides=[eight], itemsize=eight, meminfo=None)
            return array._getvalue()

        return vector(capacity, n), codegen

    @overload(stack_zeros, prefer_literal=True, inline="always")  # the alloca in the caller's frame
    def _stack_zeros(capacity, n):  # type: ignore[no-untyped-def]  # (numba compares the two signatures)
        if not isinstance(capacity, types.IntegerLiteral):
            return None
        size = capacity.literal_value

        def impl(capacity, n):  # type: ignore[no-untyped-def]
            if n > size or n < 0:
                return np.zeros(n)
            return _on_stack(size, n)

        return impl

    @intrinsic
    def _borrowed(typingctx, array):  # type: ignore[no-untyped-def]
        if not isinstance(array, types.Array):
            return None

        def codegen(context: Any, builder: Any, sig: Any, args: Any) -> Any:
            from numba.core import cgutils
            from numba.np.arrayobj import make_array

            view = make_array(array)(context, builder, value=args[0])
            view.meminfo = cgutils.get_null_value(view.meminfo.type)
            return view._getvalue()

        return array(array), codegen

    @overload(borrowed, inline="always")
    def _borrowed_overload(array):  # type: ignore[no-untyped-def]
        def impl(array):  # type: ignore[no-untyped-def]
            return _borrowed(array)

        return impl

    return _on_stack


def _register_plain_scratch() -> Any:
    """:func:`stack_zeros` and :func:`borrowed` compiled as their plain forms (a numba release the intrinsics were
    not checked against: the same results, with numba's allocation and reference counts)."""
    from numba.extending import register_jitable

    register_jitable(stack_zeros)
    register_jitable(borrowed)
    return None


def borrowed(array: np.ndarray) -> np.ndarray:
    """``array`` itself; compiled, the same array without its meminfo: no reference counting on it or on any
    view of it (numba's increfs and decrefs of a null meminfo return at once). Only for an array that outlives
    every use of what is returned (the caller's arguments, for the length of the call)."""
    return array


def _warn_uncached(reason: str) -> None:
    """One warning per process that the kernels are compiled anew in every process (seconds at each start)."""
    if not _WARNED:
        _WARNED.append(reason)
        import warnings

        warnings.warn(f"numba cannot cache omnifuse's kernels ({reason}); they are compiled in every process: "
                      "set NUMBA_CACHE_DIR to a writable directory", RuntimeWarning, stacklevel=3)


_WARNED: list[str] = []


QUICK_LOAD = os.environ.get("OMNIFUSE_NUMBA_QUICK_LOAD", "1") != "0"
"""Load cached kernels without numba's target-context refresh (:func:`_load_without_refresh`); ``0`` in the
environment variable ``OMNIFUSE_NUMBA_QUICK_LOAD`` restores numba's own loading (a fallback, and for tests)."""


def _load_without_refresh(dispatcher: Any) -> None:
    """Make ``dispatcher``'s cache hits skip numba's ``BaseContext.refresh``.

    numba refreshes its target context before every cache lookup (``Cache.load_overload``); the first refresh
    imports and installs every implementation registry numba has (its numpy support, and with it scipy.linalg
    for BLAS): about 0.4 s of CPU, more than loading all of a replay's kernels. Machine code loaded from the
    cache needs none of that, only numba's runtime (NRT) set up, which the replacement does. A cache miss
    compiles as before: numba's compiler refreshes both contexts itself before it types anything. This leans on
    three numba internals (``Dispatcher._cache``, ``Cache._load_overload``, ``rtsys.initialize``): where any
    is missing the dispatcher keeps numba's own loading, and a quick load that raises falls back to it.
    """
    if not _numba_checked():
        return
    try:
        from numba.core.runtime.nrt import rtsys

        cache = dispatcher._cache
        load, guard, numba_load = cache._load_overload, cache._guard_against_spurious_io_errors, cache.load_overload
        initialize = rtsys.initialize
    except (ImportError, AttributeError):  # another numba, or a dispatcher without a disk cache
        return

    def load_overload(sig: Any, target_context: Any) -> Any:
        try:
            initialize(target_context)
            with guard():
                return load(sig, target_context)
        except Exception:  # whatever went wrong, numba's own path decides (and reports)
            return numba_load(sig, target_context)

    cache.load_overload = load_overload


QUICK_LOAD_NUMBA = ((0, 60), (0, 68))
"""The numba releases (major, minor; both included) whose loading the quick load was checked against (0.68.1 run,
0.60-0.67's ``Cache.load_overload`` the same code); another release keeps numba's own loading until checked: the
loaded machine code must need nothing that numba's registries set up when imported (in 0.68 only the hash
secret's symbols, for hashing in compiled code, and ``parallel=True``'s; the kernels use neither)."""


def _numba_checked() -> bool:
    """Whether the installed numba is one of :data:`QUICK_LOAD_NUMBA`."""
    import numba

    try:
        version = tuple(int(part) for part in numba.__version__.split(".")[:2])
    except ValueError:  # a development build's odd version string
        return False
    low, high = QUICK_LOAD_NUMBA
    return low <= version <= high


def invalidate_stale_cache(module_file: str, sources: list[str]) -> None:
    """Drop numba's on-disk cache of ``module_file`` when any of ``sources`` changed since it was written.

    numba keys its cache on the jitted function's own file only, so an edit to a model it calls (in another
    module) would otherwise run stale machine code. A hash of all the sources sits next to the cache: in the
    source tree's ``__pycache__`` and, where ``NUMBA_CACHE_DIR`` is set, in the directory numba uses there.
    """
    import hashlib
    from pathlib import Path

    digest = hashlib.sha256(b"".join(Path(s).read_bytes() for s in sources)).hexdigest()
    stem = Path(module_file).stem
    for cache_dir in _cache_dirs(module_file):
        stamp = cache_dir / f"{stem}.sources.sha256"
        try:
            if stamp.exists() and stamp.read_text() == digest:
                continue
            for old in cache_dir.glob(f"{stem}.*.nb[ic]"):
                old.unlink()
            cache_dir.mkdir(parents=True, exist_ok=True)
            # written whole, then renamed: a process starting meanwhile (two test workers on a fresh clone) reads
            # the old stamp or the new one, never half of one (which would make it delete the other's fresh cache)
            part = cache_dir / f"{stamp.name}.{os.getpid()}.part"
            part.write_text(digest)
            os.replace(part, stamp)
        except OSError:
            pass  # not writable: numba then caches elsewhere, or not at all (njit)


def _cache_dirs(module_file: str) -> list[Any]:
    """The directories numba may cache ``module_file``'s kernels in: its ``__pycache__``, and the one under
    ``NUMBA_CACHE_DIR`` (numba's own mapping of a source directory; none where that numba has no such
    mapping)."""
    from pathlib import Path

    dirs = [Path(module_file).parent / "__pycache__"]
    try:
        from numba.core import config
        from numba.core.caching import _CacheLocator

        if config.CACHE_DIR:
            dirs.append(Path(config.CACHE_DIR) / _CacheLocator.get_suitable_cache_subpath(module_file))
    except (ImportError, AttributeError):
        pass
    return dirs
