"""estimator/jit.py: a cached kernel is loaded without numba's context refresh, and numba's own loading takes over
where that quick load cannot run."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path
from types import ModuleType

import numpy as np
import pytest

from omnifuse.estimator import jit

pytestmark = pytest.mark.skipif(not jit.NUMBA_AVAILABLE, reason="numba not installed (the fast extra)")

SOURCE = '''
import numpy as np


def doubled(a):
    b = np.empty_like(a)  # an allocation: the loaded code needs numba's runtime (NRT) set up
    for i in range(a.size):
        b[i] = 2.0 * a[i] + 0.1
    return b
'''


def _module(tmp_path: Path, source: str = SOURCE, stem: str = "jit_probe") -> ModuleType:
    """A module of its own (its numba cache in tmp_path/__pycache__), imported from its file."""
    path = tmp_path / f"{stem}_{tmp_path.name}.py"
    path.write_text(source)
    spec = importlib.util.spec_from_file_location(path.stem, path)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules[path.stem] = module
    spec.loader.exec_module(module)
    return module


def _refreshes(monkeypatch: pytest.MonkeyPatch, dispatcher: object) -> list[int]:
    """A list that grows by one at every refresh of ``dispatcher``'s target context."""
    calls: list[int] = []
    context_class = type(dispatcher.targetctx)  # type: ignore[attr-defined]
    refresh = context_class.refresh

    def counted(self: object) -> None:
        calls.append(1)
        refresh(self)

    monkeypatch.setattr(context_class, "refresh", counted)
    return calls


def test_a_cached_kernel_loads_without_a_refresh_and_computes_the_same(tmp_path: Path,
                                                                      monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(jit, "QUICK_LOAD", True)  # whatever OMNIFUSE_NUMBA_QUICK_LOAD says
    module = _module(tmp_path)
    a = np.linspace(-1.0, 1.0, 7)
    compiled = jit.njit(module.doubled)
    expected = compiled(a)  # compiled (a miss) and saved in the cache
    assert sum(compiled.stats.cache_misses.values()) == 1
    assert np.array_equal(expected, 2.0 * a + 0.1)

    loaded = jit.njit(module.doubled)  # another dispatcher of the same function: its first call loads the cache
    calls = _refreshes(monkeypatch, loaded)
    assert np.array_equal(loaded(a), expected)
    assert sum(loaded.stats.cache_hits.values()) == 1 and not loaded.stats.cache_misses
    assert not calls  # no refresh of numba's context

    monkeypatch.setattr(jit, "QUICK_LOAD", False)  # OMNIFUSE_NUMBA_QUICK_LOAD=0: numba's own loading
    plain = jit.njit(module.doubled)
    assert np.array_equal(plain(a), expected)
    assert sum(plain.stats.cache_hits.values()) == 1
    assert calls  # numba refreshed before its look-up


def test_a_quick_load_that_fails_falls_back_to_numbas_own_loading(tmp_path: Path,
                                                                  monkeypatch: pytest.MonkeyPatch) -> None:
    from numba.core import caching

    monkeypatch.setattr(jit, "QUICK_LOAD", True)
    module = _module(tmp_path)
    a = np.arange(5.0)
    expected = jit.njit(module.doubled)(a)
    failures: list[int] = []
    load = caching.Cache._load_overload

    def fails_once(self: object, sig: object, target_context: object) -> object:
        if not failures:
            failures.append(1)
            raise RuntimeError("an internal that changed")
        return load(self, sig, target_context)

    monkeypatch.setattr(caching.Cache, "_load_overload", fails_once)
    loaded = jit.njit(module.doubled)
    calls = _refreshes(monkeypatch, loaded)
    assert np.array_equal(loaded(a), expected)
    assert failures and calls  # the quick load raised; numba's load (with its refresh) found the cached entry
    assert sum(loaded.stats.cache_hits.values()) == 1


def test_a_dispatcher_without_the_internals_keeps_numbas_loading() -> None:
    import numba

    uncached = numba.njit(lambda x: x + 1.0)  # no disk cache: a NullCache without _load_overload
    before = uncached._cache.load_overload
    jit._load_without_refresh(uncached)
    assert uncached._cache.load_overload == before
    jit._load_without_refresh(object())  # no _cache at all: left alone, no error
    assert uncached(1.0) == 2.0


def test_a_numba_release_not_checked_keeps_its_own_loading(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    import numba

    module = _module(tmp_path)
    monkeypatch.setattr(jit, "QUICK_LOAD", True)
    dispatcher = numba.njit(cache=True)(module.doubled)
    before = dispatcher._cache.load_overload
    monkeypatch.setattr(numba, "__version__", "0.99.0")
    jit._load_without_refresh(dispatcher)
    assert dispatcher._cache.load_overload == before
    monkeypatch.setattr(numba, "__version__", "0.68.1")
    jit._load_without_refresh(dispatcher)
    assert dispatcher._cache.load_overload != before


def test_without_a_writable_cache_directory_the_kernel_compiles_uncached(tmp_path: Path,
                                                                         monkeypatch: pytest.MonkeyPatch) -> None:
    from numba.core import caching

    module = _module(tmp_path)
    monkeypatch.setattr(caching.CacheImpl, "_locator_classes", [])  # numba finds no place it can write
    monkeypatch.setattr(jit, "_WARNED", [])
    with pytest.warns(RuntimeWarning, match="NUMBA_CACHE_DIR"):
        uncached = jit.njit(module.doubled)
    assert np.array_equal(uncached(np.ones(3)), np.full(3, 2.1))
    assert not list((tmp_path / "__pycache__").glob("*.nbi"))


def test_a_changed_source_drops_the_kernels_cache_in_the_tree_and_under_numba_cache_dir(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    from numba.core import config

    monkeypatch.setattr(config, "CACHE_DIR", str(tmp_path / "numba-cache"))
    module_file = tmp_path / "src" / "kern.py"
    module_file.parent.mkdir()
    module_file.write_text("x = 1\n")
    callee = tmp_path / "src" / "model.py"
    callee.write_text("y = 1\n")
    in_tree, user = jit._cache_dirs(str(module_file))
    assert in_tree == module_file.parent / "__pycache__" and user.parent == tmp_path / "numba-cache"

    def cached() -> list[Path]:
        for d in (in_tree, user):
            d.mkdir(parents=True, exist_ok=True)
            for name in ("kern.f-3.py311.nbi", "kern.f-3.py311.1.nbc", "other.g-1.py311.nbi"):
                (d / name).write_bytes(b"entry")
        return [d / "kern.f-3.py311.nbi" for d in (in_tree, user)]

    sources = [str(module_file), str(callee)]
    entries = cached()
    jit.invalidate_stale_cache(str(module_file), sources)  # no stamp yet: whatever is cached is of unknown sources
    assert not any(e.exists() for e in entries) and all((d / "other.g-1.py311.nbi").exists() for d in (in_tree, user))
    entries = cached()
    jit.invalidate_stale_cache(str(module_file), sources)  # the same sources: kept
    assert all(e.exists() for e in entries)
    callee.write_text("y = 2\n")  # a callee changed: dropped in both places
    jit.invalidate_stale_cache(str(module_file), sources)
    assert not any(e.exists() for e in entries)
    assert not list(in_tree.glob("*.part")) and not list(user.glob("*.part"))


SCRATCH_SOURCE = '''
import numpy as np

from omnifuse.estimator.jit import borrowed, stack_zeros


def scratch_sums(a, n, capacity_fits):
    """Fill a scratch of n floats from a (after reading it: it must start zeroed), twice in one call."""
    total = 0.0
    for _ in range(2):
        buf = stack_zeros(8, n) if capacity_fits else stack_zeros(2, n)
        for i in range(n):
            total += buf[i]  # zeros: any leftover of the previous round or call would show here
            buf[i] = a[i]
        for i in range(n):
            total += buf[i]
    return total


def write_through(a):
    b = borrowed(a)
    v = b[1:3]
    v[0] = 5.0
    b[3] += 1.0
    return b[0] + v[1]
'''


def test_stack_scratch_is_zeroed_per_use_and_a_larger_one_allocated_and_a_borrowed_array_is_the_callers(
        tmp_path: Path) -> None:
    module = _module(tmp_path, SCRATCH_SOURCE, "jit_scratch")
    a = np.arange(1.0, 7.0)
    plain = module.scratch_sums(a, 6, True)  # numpy: fresh zeros each time
    assert plain == 2 * a.sum()
    sums = jit.njit(module.scratch_sums)
    for _ in range(3):  # the frame's floats were written by the previous call: zeroed again
        assert sums(a, 6, True) == plain  # on the stack (6 <= 8)
        assert sums(a, 6, False) == plain  # allocated (6 > 2)
    write = jit.njit(module.write_through)
    b = a.copy()
    assert write(b) == 1.0 + b[2]
    assert b.tolist() == [1.0, 5.0, 3.0, 5.0, 5.0, 6.0]  # written in the caller's array
    assert module.write_through(a.copy()) == 4.0  # numpy: the same
