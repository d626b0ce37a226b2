"""The sweep as a study: a grid of configs x chunks of realizations into one Zarr store.

:class:`SweepStudy` takes the store's lock, creates the store (or checks that it holds this
study), verifies the tasks with a ``done`` flag (:meth:`~dspgd.study.zarr_store.Writer.
verified_done`: a bad chunk is reported and recomputed), and writes each result into its
region from this process as it arrives; :func:`run_sweep` runs it through the study engine
(:func:`dspgd.study.engine.run_study`). Ctrl-C, a crash or a lost worker loses at most the
tasks in flight.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from dspgd.config.sweep import Sweep, Task
from dspgd.study import task as task_module
from dspgd.study import zarr_store as st
from dspgd.study.engine import Failure, StudyRun, run_study
from dspgd.study.lock import StoreLock

#: What one :func:`run_sweep` call did (the engine's :class:`~dspgd.study.engine.StudyRun`).
SweepRun = StudyRun

__all__ = ["Failure", "SweepRun", "SweepStudy", "lock_path", "run_sweep"]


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


class SweepStudy:
    """A sweep and its Zarr store as one study (:class:`dspgd.study.engine.Study`).

    Parameters
    ----------
    sweep : Sweep
        The checked study (:func:`dspgd.config.sweep.load_sweep`).
    path : str or pathlib.Path
        The Zarr store (a folder).
    log : callable, optional
        Receives one-line messages (bad chunks, tasks done earlier).
    task_fn : callable, optional
        The function run per task, ``(method, config, realizations) -> Dataset`` (default
        :func:`dspgd.study.task.run_task`).
    """

    fail_fast = False
    unit = "task"
    iterations = 1

    def __init__(
        self,
        sweep: Sweep,
        path: str | Path,
        log: Callable[[str], None] | None = None,
        task_fn: Callable | None = None,
    ) -> None:
        self.sweep = sweep
        self.path = Path(path)
        self.log = log or (lambda msg: None)
        self.fn = task_fn or task_module.run_task
        self.name = sweep.name
        self.retries = sweep.retries
        self.where = repr(str(self.path))
        self.writer: st.Writer | None = None

    @contextmanager
    def opened(self) -> Iterator[SweepStudy]:
        """Lock the store, create it or check that it holds this sweep."""
        with StoreLock(lock_path(self.path), f"store {str(self.path)!r}"):
            st.prepare(self.path, self.sweep)
            self.writer = st.Writer(self.path, self.sweep)
            yield self

    def tasks(self) -> list[Task]:
        """Every (grid point, chunk) task."""
        return self.sweep.tasks()

    def done(self) -> set[int]:
        """The tasks whose ``done`` flag is set and whose digest verifies."""
        done = self.writer.verified_done(self.log)
        if done:
            n = len(self.sweep.tasks())
            self.log(f"{self.name}: {len(done)} of {n} tasks done earlier, "
                     f"{n - len(done)} to run")  # fmt: skip
        return done

    def args(self, task: Task) -> tuple:
        """``(method, config, realizations)`` of the task's grid point."""
        p = self.sweep.points[task.point]
        return p.method, p.config, list(task.realizations)

    def write(self, task: Task, result: Any) -> None:
        """Write the task's region and set its ``done`` flag."""
        self.writer.write(task, result)

    def describe(self, task: Task) -> str:
        """The task's grid point and realizations on one line."""
        return self.sweep.describe(task)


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
    study = SweepStudy(sweep, path, log=log, task_fn=task_fn)
    return run_study(study, scheduler=scheduler, workers=workers, progress=progress, log=log,
                     on_written=on_written, connect_timeout=connect_timeout)  # fmt: skip
