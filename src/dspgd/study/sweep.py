"""Run a sweep into its store: skip what is done, schedule the rest, write results as they come.

:func:`run_sweep` takes the store's lock, creates the store (or checks that it holds this
study), verifies the tasks with a ``done`` flag (:meth:`~dspgd.study.zarr_store.Writer.
verified_done`: a bad chunk is reported and recomputed), and runs the rest through the study
engine (:func:`dspgd.study.engine.run_tasks`), writing each result into its region from this
process as it arrives. Ctrl-C, a crash or a lost worker loses at most the tasks in flight.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from dspgd.config.sweep import Sweep, Task
from dspgd.study import task as task_module
from dspgd.study import zarr_store as st
from dspgd.study.engine import Failure, StudyRun, executor, run_tasks
from dspgd.study.lock import StoreLock

#: What one :func:`run_sweep` call did (the engine's :class:`~dspgd.study.engine.StudyRun`).
SweepRun = StudyRun

__all__ = ["Failure", "SweepRun", "lock_path", "run_sweep"]


def lock_path(path: str | Path) -> Path:
    """The lock file of the store at ``path`` (beside it: the store itself is renamed into
    place).

    Parameters
    ----------
    path : str or pathlib.Path
        The store.

    Returns
    -------
    pathlib.Path
        ``<path>.lock``.
    """
    path = Path(path)
    return path.with_name(f"{path.name}.lock")


def run_sweep(
    sweep: Sweep,
    path: str | Path,
    scheduler: Any = "local",
    workers: int | None = None,
    progress: bool | None = None,
    log: Callable[[str], None] | None = None,
    on_written: Callable[[Task], None] | None = None,
    task_fn: Callable | None = None,
    connect_timeout: float = 20.0,
) -> StudyRun:
    """Run the tasks of ``sweep`` missing from the store at ``path``.

    Parameters
    ----------
    sweep : Sweep
        The checked study (:func:`dspgd.config.sweep.load_sweep`).
    path : str or pathlib.Path
        Zarr store (a folder); created on the first run, resumed after. A second writer is
        refused (one line) while this one holds ``<path>.lock``.
    scheduler : str or distributed.Client, default "local"
        ``"local"``: an embedded ``LocalCluster`` of ``workers`` processes (default: one per
        core); ``"none"``: every task in this process; an address (``tcp://host:8786``): that
        Dask scheduler; or a ``distributed.Client`` to use as it is.
    workers : int, optional
        Processes of the embedded ``LocalCluster`` (default: one per core).
    progress : bool, optional
        A progress bar over tasks (None: only when stderr is a terminal).
    log : callable, optional
        Receives one-line messages (bad chunks, failures, summary).
    on_written : callable, optional
        Called after each task is written (its ``done`` flag set).
    task_fn : callable, optional
        The function run per task, ``(method, config, realizations) -> Dataset`` (default
        :func:`dspgd.study.task.run_task`).
    connect_timeout : float, default 20.0
        Seconds to reach a scheduler address (handshake included).

    Returns
    -------
    StudyRun
        The :class:`~dspgd.study.engine.StudyRun`; failed tasks are in ``failed`` and stay
        missing in the store.
    """
    log = log or (lambda msg: None)
    task_fn = task_fn or task_module.run_task
    t0 = time.perf_counter()
    path = Path(path)
    with StoreLock(lock_path(path), f"store {str(path)!r}"):
        st.prepare(path, sweep)
        writer = st.Writer(path, sweep)
        tasks = sweep.tasks()
        done = writer.verified_done(log)
        if done:
            log(f"{sweep.name}: {len(done)} of {len(tasks)} tasks done earlier, "
                f"{len(tasks) - len(done)} to run")  # fmt: skip
        if len(done) == len(tasks):
            return StudyRun(total=len(tasks), skipped=len(done), seconds=time.perf_counter() - t0)

        def args(task: Task) -> tuple:
            p = sweep.points[task.point]
            return p.method, p.config, list(task.realizations)

        with executor(scheduler, workers=workers, retries=sweep.retries, name=sweep.name,
                      log=log, connect_timeout=connect_timeout) as ex:  # fmt: skip
            result = run_tasks(
                tasks, done, writer.write, args, task_fn, ex, sweep.describe, sweep.name,
                progress=progress, unit="task", log=log, on_written=on_written,
                store=repr(str(path)),
            )  # fmt: skip
    result.seconds = time.perf_counter() - t0
    return result
