"""The Optuna study: open (or resume) it in its database, and run trials on an executor with ask-and-tell.

One coordinator asks the study for parameters, hands each trial to an executor (in this process, local worker
processes, or a Dask cluster) and tells the study the result, so the database has one writer per run (several
``omnifuse tune`` runs on several machines may still share one study through ``--storage``). A trial that
raises is told as FAIL with its error as a user attribute, and the study goes on. ``n_trials`` counts the
study's finished trials (complete or failed), so rerunning the same command after an interruption continues
the study up to the same total. Trials cut short by the interruption are failed with ``interrupted`` set and do
not count.
"""

from __future__ import annotations

import concurrent.futures as cf
import contextlib
import math
import multiprocessing
import os
import signal
import sys
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from typing import Any

from omnifuse.errors import OmnifuseError
from omnifuse.tune.logs import LogSource, load_logs
from omnifuse.tune.objectives import log_figures, objective_value
from omnifuse.tune.run import run_messages
from omnifuse.tune.space import ParamSpec, apply_values, with_filter


@dataclass(frozen=True, slots=True)
class EvalTask:
    """Everything a worker needs to score one configuration (picklable)."""

    source: LogSource
    base_config: Any  # omnifuse.config.Config: the start config, topics remapped
    objective: str


def evaluate(task: EvalTask, values: dict[str, Any], indices: tuple[int, ...]) -> dict[str, Any]:
    """Score ``values`` (tuned keys) on the logs at ``indices``: objective value, its parts, per-log figures."""
    start = time.perf_counter()
    logs = load_logs(task.source, warn=False)
    config = with_filter(task.base_config, apply_values(task.base_config.filter, values))
    figures = []
    for i in indices:
        log = logs[i]
        figures.append(log_figures(log.name, run_messages(log.messages, log.vehicle, config), log.truth))
    value, parts = objective_value(task.objective, figures)
    return {"value": value, "parts": parts, "figures": figures, "wall_s": time.perf_counter() - start}


def suggest(trial: Any, specs: list[ParamSpec]) -> dict[str, Any]:
    """The trial's values for ``specs`` (Optuna's distributions)."""
    values: dict[str, Any] = {}
    for spec in specs:
        if spec.kind == "float":
            values[spec.key] = trial.suggest_float(spec.key, spec.low, spec.high, log=spec.log)
        else:
            values[spec.key] = trial.suggest_categorical(spec.key, list(spec.choices))
    return values


def import_optuna() -> Any:
    try:
        import optuna
    except ImportError:
        raise OmnifuseError("omnifuse tune needs Optuna: pip install 'omnifuse[tune]'") from None
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    return optuna


def storage_for(url: str) -> Any:
    """An Optuna RDB storage; SQLite waits for a busy database instead of failing at once."""
    optuna = import_optuna()
    kwargs: dict[str, Any] = {}
    if url.startswith("sqlite"):
        kwargs = {"connect_args": {"timeout": 60}}
    try:
        return optuna.storages.RDBStorage(url, engine_kwargs=kwargs)
    except Exception as exc:  # sqlalchemy raises many kinds for a bad URL or an unwritable file
        raise OmnifuseError(f"--storage {url}: cannot open the study database: {exc}") from None


def finished_trials(study: Any) -> list[Any]:
    """Complete and failed trials, without those an interruption cut short."""
    from optuna.trial import TrialState

    return [t for t in study.get_trials(deepcopy=False, states=(TrialState.COMPLETE, TrialState.FAIL))
            if not t.user_attrs.get("interrupted")]


def open_study(storage_url: str, name: str, setup: dict[str, Any], seed: int) -> Any:
    """Create or load the study; a loaded one must have been made for the same ``setup`` (logs, objective,
    parameters). The TPE sampler is seeded with ``seed`` plus the trials already there, so a resumed study
    draws new points rather than repeating its first ones."""
    optuna = import_optuna()
    storage = storage_for(storage_url)
    study = optuna.create_study(storage=storage, study_name=name, direction="minimize", load_if_exists=True)
    old = study.user_attrs.get("setup")
    if old is None:
        study.set_user_attr("setup", setup)
    elif old != setup:
        changed = sorted(k for k in set(old) | set(setup) if old.get(k) != setup.get(k))
        raise OmnifuseError(f"study {name!r} in {storage_url} was made for other {', '.join(changed)}; give "
                            f"another --study-name or -o, or the same logs and options")
    done = len(study.get_trials(deepcopy=False))
    study.sampler = optuna.samplers.TPESampler(seed=seed + done)
    return study


def enqueue_start(study: Any, specs: list[ParamSpec], start: Any) -> bool:
    """Make a new study's first trial the start config (when it lies inside the ranges), so the tuned result is
    never worse than the start on the fitted logs and a start config that cannot run shows at once."""
    if study.get_trials(deepcopy=False):
        return False
    values = {s.key: getattr(start, s.key) for s in specs}
    inside = all(s.kind != "float" or s.low <= values[s.key] <= s.high for s in specs)
    if inside:
        study.enqueue_trial(values)
    return inside


class _Deferral:
    """Where an interruption may land: the signal handlers of :func:`interrupt_handlers` raise at once outside
    :func:`_signals_deferred` and, inside, only when the outermost deferred block ends."""

    depth = 0
    pending: type[BaseException] | None = None


def interrupt_handlers(sigterm: type[BaseException]) -> dict[int, Callable[[int, Any], None]]:
    """SIGINT (KeyboardInterrupt) and SIGTERM (``sigterm``) handlers that respect :func:`_signals_deferred`.

    A signal mask would not do: the kernel hands a process-directed signal to any thread that does not block
    it (numpy's BLAS threads, for one), and Python then runs the handler in the main thread at its next
    bytecode, inside the block the mask was meant to protect (measured: a trial left RUNNING in about half
    of the runs of tests/tune/test_tune_cli.py::test_resumes_after_sigterm)."""

    def handler_for(exc: type[BaseException]) -> Callable[[int, Any], None]:
        def handler(signum: int, frame: Any) -> None:
            if _Deferral.depth:
                _Deferral.pending = exc
                return
            raise exc()
        return handler

    return {signal.SIGINT: handler_for(KeyboardInterrupt), signal.SIGTERM: handler_for(sigterm)}


@contextlib.contextmanager
def _signals_deferred() -> Iterator[None]:
    """Hold SIGINT/SIGTERM while the study's database is used, so an interruption lands between database calls,
    never inside one (where it could leave the session unusable and an asked trial RUNNING, unaccounted for).
    Effective with the handlers of :func:`interrupt_handlers` installed (``omnifuse tune`` does)."""
    _Deferral.depth += 1
    try:
        yield
    finally:
        _Deferral.depth -= 1
        if not _Deferral.depth and _Deferral.pending is not None:
            exc, _Deferral.pending = _Deferral.pending, None
            raise exc()


class _Inline:
    """An executor that runs each task at submit, in this process (one worker: the deterministic path)."""

    def submit(self, fn: Callable[..., Any], *args: Any) -> cf.Future:
        fut: cf.Future = cf.Future()
        try:
            fut.set_result(fn(*args))
        except Exception as exc:
            fut.set_exception(exc)
        return fut

    def shutdown(self, wait: bool = True, cancel_futures: bool = False) -> None:
        pass


@dataclass
class Executor:
    """Where trials run: ``pool`` (submit/shutdown), ``slots`` trials in flight, ``label`` for the report."""

    pool: Any
    slots: int
    label: str
    close: Callable[[], None] = field(default=lambda: None)


def make_executor(workers: int, scheduler: str | None) -> Executor:
    """In-process (1 worker), local processes (forked: they inherit the logs decoded here) or Dask."""
    if scheduler:
        from omnifuse.parallel import dask_client

        client = dask_client(scheduler)
        slots = max(1, sum(w.get("nthreads", 1) for w in client.scheduler_info()["workers"].values()))
        return Executor(client.get_executor(pure=False), slots, f"dask {scheduler} ({slots} threads)", client.close)
    if workers <= 1:
        return Executor(_Inline(), 1, "this process")
    methods = multiprocessing.get_all_start_methods()
    context = multiprocessing.get_context("fork" if "fork" in methods else None)
    return Executor(cf.ProcessPoolExecutor(max_workers=workers, mp_context=context), workers,
                    f"{workers} local processes")


class Progress:
    """One line on stderr per finished trial: trials done, best so far, time per trial and time left."""

    def __init__(self, total: int, done: int, enabled: bool = True) -> None:
        self.total, self.start_done = total, done
        self.enabled = enabled
        self.start = time.perf_counter()

    def __call__(self, done: int, failed: int, number: int, value: float | None, best: tuple[int, float] | None,
                 error: str | None = None) -> None:
        if not self.enabled:
            return
        elapsed = time.perf_counter() - self.start
        new = done - self.start_done
        per = elapsed / new if new else 0.0
        left = per * max(0, self.total - done)
        what = f"value {value:.6g}" if value is not None else f"FAILED ({error})"
        best_text = f"best {best[1]:.6g} (#{best[0]})" if best else "no result yet"
        left_text = f"{left:.0f} s" if left < 120 else f"{left / 60:.1f} min"
        print(f"tune: trial #{number} {what}; {done}/{self.total} done ({failed} failed), {best_text}, "
              f"{per:.1f} s/trial, ~{left_text} left", file=sys.stderr, flush=True)


def run_study(study: Any, task: EvalTask, specs: list[ParamSpec], indices: tuple[int, ...], n_trials: int,
              executor: Executor, progress: Progress | None = None) -> int:
    """Run trials until the study has ``n_trials`` finished ones; returns how many this call ran."""
    from optuna.trial import TrialState

    in_flight: dict[cf.Future, Any] = {}
    asked: Any = None  # asked but not yet in flight (the in-process executor evaluates inside submit)
    ran = 0
    try:
        while True:
            with _signals_deferred():
                done = len(finished_trials(study))
            while len(in_flight) < executor.slots and done + len(in_flight) < n_trials:
                with _signals_deferred():
                    asked = study.ask()
                    values = suggest(asked, specs)
                in_flight[executor.pool.submit(evaluate, task, values, indices)] = asked
                asked = None
            if not in_flight:
                return ran
            finished, _ = cf.wait(list(in_flight), return_when=cf.FIRST_COMPLETED)
            for fut in finished:
                value, error = None, None
                with _signals_deferred():  # from taking the trial out of in_flight to telling the study
                    trial = in_flight.pop(fut)
                    ran += 1
                    try:
                        result = fut.result()
                        value = float(result["value"])
                        trial.set_user_attr("parts", result["parts"])
                        trial.set_user_attr("wall_s", result["wall_s"])
                        study.tell(trial, value)
                    except Exception as exc:  # a failed trial is recorded and the study goes on
                        error = f"{type(exc).__name__}: {exc}"[:300]
                        trial.set_user_attr("error", error)
                        study.tell(trial, state=TrialState.FAIL)
                    if progress is not None:
                        trials = finished_trials(study)
                        failed = sum(t.state == TrialState.FAIL for t in trials)
                        complete = [t for t in trials if t.state == TrialState.COMPLETE and t.value is not None]
                        best = min(complete, key=lambda t: t.value) if complete else None
                        progress(len(trials), failed, trial.number, value,
                                 (best.number, best.value) if best else None, error)
    except BaseException:
        for trial in [*in_flight.values(), *([asked] if asked is not None else [])]:
            try:
                trial.set_user_attr("interrupted", True)
                study.tell(trial, state=TrialState.FAIL)
            except Exception:  # the database may be what failed: the trial stays RUNNING, uncounted
                pass
        raise
    finally:
        for fut in in_flight:
            fut.cancel()  # those not started yet (Dask's executor has no shutdown(cancel_futures=))
        executor.pool.shutdown(wait=False)
        executor.close()


def best_trial(study: Any) -> Any:
    """The best complete trial (an OmnifuseError when every trial failed)."""
    from optuna.trial import TrialState

    complete = [t for t in study.get_trials(deepcopy=False, states=(TrialState.COMPLETE,))
                if t.value is not None and math.isfinite(t.value)]
    if not complete:
        errors = {t.user_attrs.get("error") for t in study.get_trials(deepcopy=False) if t.user_attrs.get("error")}
        raise OmnifuseError("every trial failed" + (f": {'; '.join(sorted(errors))[:400]}" if errors else ""))
    return min(complete, key=lambda t: (t.value, t.number))


def default_storage(output: str) -> str:
    """``sqlite:///`` a file next to ``-o``: tuned.toml -> tuned.optuna.db."""
    base, _ = os.path.splitext(os.path.abspath(output))
    return f"sqlite:///{base}.optuna.db"
