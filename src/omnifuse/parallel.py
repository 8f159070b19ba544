"""Run independent jobs in parallel: on local processes, or on a Dask cluster given its scheduler's address.

Shared by the sweeps (:mod:`omnifuse.sim.sweep`) and the replay of many logs (:mod:`omnifuse.replay_batch`).
A job function returns a JSON-able dict and reports its own failures in it; what it cannot report (its worker
process died, e.g. with ``os._exit`` or a crash in native code, or Dask gave up on it) becomes ``failed(item,
detail)``. One dead worker does not stop the others: the jobs it took down with it are run again, each in a
process of its own, so only the job that kills its process fails.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor, ThreadPoolExecutor, as_completed
from concurrent.futures.process import BrokenProcessPool
from typing import Any, TypeVar

from omnifuse.errors import OmnifuseError

T = TypeVar("T")
Result = dict[str, Any]


def run_jobs(job: Callable[[T], Result], items: Sequence[T], collect: Callable[[Result], None],
             failed: Callable[[T, str], Result], *, workers: int | None = None, scheduler: str | None = None,
             in_process: bool = False) -> str:
    """Run ``job`` on every item, calling ``collect`` with each result as it arrives; return how it ran.

    ``scheduler``: a Dask scheduler address; else ``workers`` local processes (default: the CPU count);
    ``in_process``: run here, one after the other (no protection against a job that kills its process).
    """
    if scheduler:
        _run_dask(job, items, collect, failed, scheduler)
        return f"dask {scheduler}"
    if in_process:
        for item in items:
            collect(job(item))
        return "in process"
    workers = workers or os.cpu_count() or 1
    broken = _run_pool(job, items, collect, failed, workers)
    if broken:
        # Which job killed the pool is unknown: rerun each of them alone (still ``workers`` at a time).
        with ThreadPoolExecutor(max_workers=workers) as threads:
            for result in threads.map(lambda item: _run_alone(job, item, failed), broken):
                collect(result)
    return f"processes ({workers})"


def _run_pool(job: Callable[[T], Result], items: Sequence[T], collect: Callable[[Result], None],
              failed: Callable[[T, str], Result], workers: int) -> list[T]:
    """Run the items in one pool; return those lost with a dead worker."""
    broken: list[T] = []
    with ProcessPoolExecutor(max_workers=workers) as pool:
        futures = {pool.submit(job, item): item for item in items}
        for fut in as_completed(futures):
            try:
                collect(fut.result())
            except BrokenProcessPool:
                broken.append(futures[fut])
            except Exception as exc:  # e.g. a result that does not pickle: that job fails, the rest go on
                collect(failed(futures[fut], f"{type(exc).__name__}: {exc}"))
    return broken


def _run_alone(job: Callable[[T], Result], item: T, failed: Callable[[T, str], Result]) -> Result:
    with ProcessPoolExecutor(max_workers=1) as pool:
        try:
            return pool.submit(job, item).result()
        except BrokenProcessPool:
            return failed(item, "its worker process died (killed, or crashed in native code)")
        except Exception as exc:
            return failed(item, f"{type(exc).__name__}: {exc}")


LOST_WITH_POOL = ("completed in a worker before the process pool broke; its result went with the pool "
                  "(the output is complete)")
"""The note of a run that a batch relabels ``ok`` (see :func:`completed_here`)."""


def completed_here(result: Result, existed: bool) -> Result:
    """A job's result as a batch reports it: "skipped" (the output was complete) for an output that did not
    exist when the batch started means a worker of this batch completed it, and the pool broke before its result
    came back (so it was run again, and found done): that is ``ok``, with :data:`LOST_WITH_POOL` as its note."""
    if result.get("status") == "skipped" and not existed:
        return {**result, "status": "ok", "note": LOST_WITH_POOL}
    return result


def dask_client(scheduler: str) -> Any:
    """A Dask distributed client of the scheduler at ``scheduler``; one clear error without Dask or a scheduler."""
    try:
        from distributed import Client
    except ImportError:
        raise OmnifuseError("--scheduler needs Dask distributed: pip install 'omnifuse[cluster]'") from None
    try:
        return Client(scheduler, timeout="10s")
    except (OSError, TimeoutError, ValueError) as exc:
        raise OmnifuseError(f"cannot reach the Dask scheduler at {scheduler}: {exc}") from None


def _run_dask(job: Callable[[T], Result], items: Sequence[T], collect: Callable[[Result], None],
              failed: Callable[[T, str], Result], scheduler: str) -> None:
    client = dask_client(scheduler)  # checks that Dask is installed
    from distributed import as_completed as dask_completed

    try:
        futures = client.map(job, list(items), pure=False)
        item_of = {fut.key: item for fut, item in zip(futures, items, strict=True)}
        for fut in dask_completed(futures):
            try:
                collect(fut.result())
            except Exception as exc:  # a worker that died (KilledWorker) or a result that did not travel
                collect(failed(item_of[fut.key], f"{type(exc).__name__}: {exc}"))
    finally:
        client.close()
