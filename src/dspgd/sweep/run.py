"""Run a sweep into its store: skip what is done, schedule the rest, write results as they come.

:func:`run_sweep` creates the store (or checks that it holds this study), lists the tasks
without a ``done`` flag, runs them (in this process or on Dask, :mod:`dspgd.sweep.execute`)
and writes each result into its region from this process as it arrives. Ctrl-C, a crash or a
lost worker loses at most the tasks in flight: a rerun computes only the missing ones.
"""

from __future__ import annotations

import sys
import time
from collections.abc import Callable, Iterator
from contextlib import ExitStack, contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from dspgd.sweep import store as st
from dspgd.sweep import task as task_module
from dspgd.sweep.config import Sweep, Task
from dspgd.sweep.execute import (
    IN_PROCESS,
    Outcome,
    TaskFn,
    check_workers,
    dask_client,
    run_in_process,
    run_on_dask,
)


@dataclass(frozen=True)
class Failure:
    """A task that failed on every try: its parameters (one line) and the last error."""

    task: Task
    where: str
    error: str

    def __str__(self) -> str:
        return f"{self.where} failed: {self.error}"


@dataclass
class SweepRun:
    """What one :func:`run_sweep` call did."""

    total: int
    skipped: int  # done before this run
    written: list[int] = field(default_factory=list)  # task ids, in the order written
    failed: list[Failure] = field(default_factory=list)
    seconds: float = 0.0
    workers: int = 0  # Dask workers (0: in this process)

    @property
    def complete(self) -> bool:
        return self.skipped + len(self.written) == self.total


def run_sweep(
    sweep: Sweep,
    path: str | Path,
    scheduler: Any = "local",
    workers: int | None = None,
    progress: bool | None = None,
    log: Callable[[str], None] | None = None,
    on_written: Callable[[Task], None] | None = None,
    task_fn: TaskFn | None = None,
) -> SweepRun:
    """Run the tasks of ``sweep`` missing from the store at ``path``.

    Parameters
    ----------
    sweep:
        The checked study (:func:`dspgd.sweep.config.load_sweep`).
    path:
        Zarr store (a folder); created on the first run, resumed after.
    scheduler:
        ``"local"``: an embedded ``LocalCluster`` of ``workers`` processes (default: one per
        core); ``"none"``: every task in this process; an address (``tcp://host:8786``): that
        Dask scheduler; or a ``distributed.Client`` to use as it is.
    progress:
        A progress bar over tasks (None: only when stderr is a terminal).
    log:
        Receives one-line messages (failures, summary).
    on_written:
        Called after each task is written (its ``done`` flag set).
    task_fn:
        The function run per task, ``(method, config, realizations) -> Dataset`` (default
        :func:`dspgd.sweep.task.run_task`).

    Returns a :class:`SweepRun`; failed tasks are in ``failed`` and stay missing in the store.
    """
    from tqdm.auto import tqdm

    log = log or (lambda msg: None)
    task_fn = task_fn or task_module.run_task
    t0 = time.perf_counter()
    st.prepare(path, sweep)
    writer = st.Writer(path, sweep)
    tasks = sweep.tasks()
    done = writer.done_tasks()
    pending = [t for t in tasks if t.id not in done]
    result = SweepRun(total=len(tasks), skipped=len(done))
    if done:
        log(f"{sweep.name}: {len(done)} of {len(tasks)} tasks done earlier, {len(pending)} to run")
    if not pending:
        result.seconds = time.perf_counter() - t0
        return result
    disable = (not sys.stderr.isatty()) if progress is None else not progress
    with (
        _outcomes(scheduler, workers, sweep, pending, task_fn, result, log) as outcomes,
        tqdm(total=len(tasks), initial=len(done), desc=sweep.name, unit="task",
             disable=disable, leave=True) as bar,
    ):  # fmt: skip
        for outcome in outcomes:
            if outcome.error is not None:
                failure = Failure(outcome.task, sweep.describe(outcome.task), outcome.error)
                result.failed.append(failure)
                log(f"{sweep.name}: {failure}")
            else:
                writer.write(outcome.task, outcome.result)
                result.written.append(outcome.task.id)
                if on_written is not None:
                    on_written(outcome.task)
            bar.update()
    result.seconds = time.perf_counter() - t0
    return result


@contextmanager
def _outcomes(
    scheduler, workers, sweep, pending, task_fn, result, log
) -> Iterator[Iterator[Outcome]]:
    """The outcome iterator of the chosen executor; the iterator is closed (queued Dask
    tasks cancelled) and an embedded cluster shut down on exit."""
    with ExitStack() as stack:
        if isinstance(scheduler, str) and scheduler in IN_PROCESS:
            gen = run_in_process(sweep, pending, task_fn, sweep.retries)
        else:
            client = scheduler
            if isinstance(scheduler, str):
                client = stack.enter_context(dask_client(scheduler, workers))
            result.workers = check_workers(client, log=log)
            gen = run_on_dask(client, sweep, pending, task_fn, sweep.retries)
        stack.callback(gen.close)
        yield gen
