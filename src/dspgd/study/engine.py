"""The study engine: run the tasks a store is missing, with one executor, one progress bar.

A study is anything that has the shape of :class:`Study`: its tasks, a store that is opened
(and locked) for the run, says which tasks are done (verified) and writes each result as it
arrives, a task function and the arguments of each task. An experiment
(:class:`dspgd.study.experiment.ExperimentStudy`: a labelled configuration axis x methods,
all realizations of a point at once, NetCDF parts) and a sweep
(:class:`dspgd.study.sweep.SweepStudy`: a grid, chunks of realizations, one Zarr store) are
the two kinds; :func:`run_study` runs either. Results are written from this process as they
arrive; Ctrl-C loses only the tasks in flight (:class:`Interrupted` names them).
"""

from __future__ import annotations

import sys
import time
from collections.abc import Callable, Iterator, Sequence
from contextlib import AbstractContextManager, contextmanager
from dataclasses import dataclass, field
from typing import Any, Protocol

from dspgd.config.points import Task
from dspgd.study.executors import (
    IN_PROCESS,
    OnDask,
    ProcessPool,
    SchedulerLost,
    Serial,
    check_workers,
    dask_client,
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
class StudyRun:
    """What one :func:`run_tasks` call did."""

    total: int
    skipped: int  # done before this run
    written: list[int] = field(default_factory=list)  # task ids, in the order written
    failed: list[Failure] = field(default_factory=list)
    seconds: float = 0.0
    workers: int = 0  # Dask workers or pool processes (0: in this process)

    @property
    def complete(self) -> bool:
        return self.skipped + len(self.written) == self.total


class Interrupted(KeyboardInterrupt):
    """Ctrl-C during a study: ``kept`` (written this run) and ``lost`` (in flight) tasks, as
    one-line descriptions."""

    def __init__(self, kept: list[str], lost: list[str]) -> None:
        super().__init__(f"{len(kept)} kept, {len(lost)} lost")
        self.kept, self.lost = kept, lost

    def lost_text(self, most: int = 5) -> str:
        """``; lost (in flight): a, b and 3 more`` (empty when nothing was lost)."""
        if not self.lost:
            return ""
        text = "; ".join(self.lost[:most])
        if len(self.lost) > most:
            text += f" and {len(self.lost) - most} more"
        return f"; lost (in flight): {text}"


@contextmanager
def executor(
    scheduler: Any = None,
    jobs: int = 1,
    workers: int | None = None,
    retries: int = 0,
    fail_fast: bool = False,
    name: str = "study",
    log: Callable[[str], None] | None = None,
    connect_timeout: float = 20.0,
) -> Iterator[Any]:
    """The one executor choice of every study.

    ``scheduler`` None or ``"none"``: in this process (``jobs`` 1) or a pool of ``jobs``
    processes; ``"local"``: an embedded Dask cluster of ``workers`` processes; an address
    (``tcp://host:8786``): that Dask scheduler; a ``distributed.Client``: used as it is."""
    if scheduler is None or (isinstance(scheduler, str) and scheduler in IN_PROCESS):
        ex = Serial(retries, fail_fast) if jobs <= 1 else ProcessPool(jobs, retries, fail_fast)
        try:
            yield ex
        finally:
            ex.close()
        return
    if isinstance(scheduler, str):
        with dask_client(scheduler, workers, connect_timeout) as client:
            ex = OnDask(client, name, retries, fail_fast)
            ex.workers = check_workers(client, log=log)
            yield ex
    else:
        ex = OnDask(scheduler, name, retries, fail_fast)
        ex.workers = check_workers(scheduler, log=log)
        yield ex


def run_tasks(
    tasks: Sequence[Task],
    done: set[int],
    write: Callable[[Task, Any], None],
    args: Callable[[Task], tuple],
    fn: Callable,
    ex: Any,
    describe: Callable[[Task], str],
    name: str,
    progress: bool | None = None,
    unit: str = "task",
    iterations: int = 1,
    log: Callable[[str], None] | None = None,
    on_written: Callable[[Task], None] | None = None,
    store: str = "",
) -> StudyRun:
    """Run the ``tasks`` not in ``done`` on the executor ``ex`` and ``write`` each result.

    ``args(task)``: the task function's arguments; ``fn``: the task function; ``unit``:
    ``"task"`` (the bar counts tasks) or ``"it"`` (iterations: ``iterations`` per task; in
    this process the bar moves every iteration). ``progress``: a bar (None: only when stderr
    is a terminal). Failed tasks (after the executor's retries) are in the result; Ctrl-C
    raises :class:`Interrupted`; a Dask scheduler lost midway raises
    :class:`~dspgd.study.executors.SchedulerLost` (one line: its address, and how many tasks
    are kept, in ``store``)."""
    from tqdm.auto import tqdm

    log = log or (lambda msg: None)
    t0 = time.perf_counter()
    result = StudyRun(total=len(tasks), skipped=len(done), workers=ex.workers)
    pending = [t for t in tasks if t.id not in done]
    if not pending:
        result.seconds = time.perf_counter() - t0
        return result
    per = iterations if unit == "it" else 1
    disable = (not sys.stderr.isatty()) if progress is None else not progress
    with tqdm(total=len(tasks) * per, initial=len(done) * per, desc=name, unit=unit,
              disable=disable, leave=True) as bar:  # fmt: skip
        cb = None
        if unit == "it" and isinstance(ex, Serial):

            def cb(task):  # noqa: ANN001, ANN202
                bar.set_postfix_str(describe(task))
                return lambda i: bar.update()

        gen = ex.run([(t, args(t)) for t in pending], fn, cb)
        try:
            for outcome in gen:
                if outcome.error is not None:
                    failure = Failure(outcome.task, describe(outcome.task), outcome.error)
                    result.failed.append(failure)
                    log(f"{name}: {failure}")
                else:
                    write(outcome.task, outcome.result)
                    result.written.append(outcome.task.id)
                    if on_written is not None:
                        on_written(outcome.task)
                if cb is None:
                    bar.update(per)
        except SchedulerLost as err:
            gen.close()
            where = f" in {store}" if store else ""
            raise SchedulerLost(
                f"{err}; {len(result.written)} tasks written this run and {len(done)} earlier "
                f"are kept{where}, {len(tasks) - len(done) - len(result.written)} not done; "
                "run the same command again to resume (with another scheduler, or "
                "--scheduler none)"
            ) from None
        except KeyboardInterrupt as err:
            lost = [describe(t) for t in ex.in_flight]
            gen.close()
            by_id = {t.id: t for t in tasks}
            kept = [describe(by_id[i]) for i in result.written]
            raise Interrupted(kept, lost) from err
        finally:
            gen.close()
    result.seconds = time.perf_counter() - t0
    return result


class Study(Protocol):
    """What :func:`run_study` needs of a study.

    Attributes
    ----------
    name : str
        The study's name (progress bar, log lines).
    retries : int
        Extra tries of a task that raised.
    fail_fast : bool
        Stop at the first failed task (an experiment) instead of running the others (a sweep).
    unit : str
        ``"task"`` (the bar counts tasks) or ``"it"`` (iterations, ``iterations`` per task).
    iterations : int
        Iterations per task, for ``unit = "it"``.
    fn : callable
        The task function, run on the executor with ``args(task)``.
    where : str
        The store, as log and error messages name it.
    """

    name: str
    retries: int
    fail_fast: bool
    unit: str
    iterations: int
    fn: Callable
    where: str

    def opened(self) -> AbstractContextManager[Any]:
        """The store, opened (and locked) for the run."""

    def tasks(self) -> Sequence[Task]:
        """Every task of the study, done or not."""

    def done(self) -> set[int]:
        """The ids of the tasks whose verified results are in the store."""

    def args(self, task: Task) -> tuple:
        """The arguments of the task function for ``task``."""

    def write(self, task: Task, result: Any) -> None:
        """Write the result of ``task`` into the store (in this process)."""

    def describe(self, task: Task) -> str:
        """``task`` on one line, for log lines and errors."""


def run_study(
    study: Study,
    scheduler: Any = None,
    jobs: int = 1,
    workers: int | None = None,
    progress: bool | None = None,
    log: Callable[[str], None] | None = None,
    on_written: Callable[[Task], None] | None = None,
    connect_timeout: float = 20.0,
) -> StudyRun:
    """Run the tasks of ``study`` that its store is missing, and write each result.

    Parameters
    ----------
    study : Study
        An experiment or a sweep (see :class:`Study`).
    scheduler : str or distributed.Client, optional
        None or ``"none"``: in this process (``jobs`` 1) or a pool of ``jobs`` processes;
        ``"local"``: an embedded Dask cluster of ``workers`` processes; an address
        (``tcp://host:8786``): that Dask scheduler; a ``distributed.Client``: used as it is.
    jobs : int, default 1
        Processes of the pool when no scheduler is named.
    workers : int, optional
        Processes of the embedded Dask cluster (default: one per core).
    progress : bool, optional
        A progress bar (None: only when stderr is a terminal).
    log : callable, optional
        Receives one-line messages.
    on_written : callable, optional
        Called with each task after its result is written.
    connect_timeout : float, default 20.0
        Seconds to reach a scheduler address (handshake included).

    Returns
    -------
    StudyRun
        What was skipped, written and failed, and the wall time in seconds.
    """
    log = log or (lambda msg: None)
    t0 = time.perf_counter()
    with study.opened():
        tasks = study.tasks()
        done = study.done()
        if len(done) == len(tasks):
            return StudyRun(total=len(tasks), skipped=len(done), seconds=time.perf_counter() - t0)
        with executor(scheduler, jobs, workers, retries=study.retries, fail_fast=study.fail_fast,
                      name=study.name, log=log, connect_timeout=connect_timeout) as ex:  # fmt: skip
            result = run_tasks(
                tasks, done, study.write, study.args, study.fn, ex, study.describe, study.name,
                progress=progress, unit=study.unit, iterations=study.iterations, log=log,
                on_written=on_written, store=study.where,
            )  # fmt: skip
    result.seconds = time.perf_counter() - t0
    return result
