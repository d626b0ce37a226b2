"""Where the tasks run: in this process, or on a Dask cluster (embedded or given by address).

Both executors take the tasks and a task function and yield one :class:`Outcome` per task as
it finishes (any order). A task that raises is tried again up to ``retries`` times; one that
still fails is yielded with its error, and the others go on. On Dask the scheduler also
reschedules the tasks of a worker that dies (a task whose workers die
``distributed.scheduler.allowed-failures`` times, 3 by default, fails with ``KilledWorker``).
"""

from __future__ import annotations

import logging
import os
import traceback
import uuid
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from typing import Any

from dspgd import __version__
from dspgd.sweep.config import Sweep, Task

#: ``--scheduler`` values that run every task in this process (no Dask).
IN_PROCESS = ("none", "in-process")

#: Environment of the embedded cluster's workers: one FFT thread each (one worker per core).
WORKER_ENV = {"DSPGD_FFT_WORKERS": "1"}

#: Allocator settings of the workers, set before they start. Dask's nanny starts workers with
#: ``MALLOC_TRIM_THRESHOLD_=65536``, which also freezes glibc's mmap threshold at 128 KiB: every
#: large temporary array is then a fresh mmap, and the page faults made a dspgd task 2.5x
#: slower (0.7 s -> 1.8 s of which 0.8 s system time, 128 x 128 pupil, 8 realizations, 40
#: iterations). Memory above 128 MiB is still given back to the system.
WORKER_MALLOC = {"MALLOC_TRIM_THRESHOLD_": "134217728", "MALLOC_MMAP_THRESHOLD_": "33554432"}


class ClusterError(RuntimeError):
    """The Dask cluster cannot run the sweep (unreachable, no workers, other dspgd version)."""


@dataclass(frozen=True)
class Outcome:
    """A finished task: its result, or (``result`` None) the error of its last try."""

    task: Task
    result: Any = None
    error: str | None = None


TaskFn = Callable[[str, dict, list[int]], Any]


def _error_text(exc: BaseException, tb: Any = None) -> str:
    """``Type: message (at file:line)`` of the innermost frame, one line."""
    text = f"{type(exc).__name__}: {exc}".replace("\n", " ")
    frames = traceback.extract_tb(tb if tb is not None else exc.__traceback__)
    if frames:
        f = frames[-1]
        text += f" (at {os.path.basename(f.filename)}:{f.lineno})"
    return text


def _args(sweep: Sweep, task: Task) -> tuple[str, dict, list[int]]:
    p = sweep.points[task.point]
    return p.method, p.config, list(task.realizations)


def run_in_process(
    sweep: Sweep, tasks: Sequence[Task], fn: TaskFn, retries: int
) -> Iterator[Outcome]:
    """Run ``tasks`` one after the other in this process (debugging, reference results)."""
    for task in tasks:
        for attempt in range(retries + 1):
            try:
                result = fn(*_args(sweep, task))
            except Exception as exc:  # noqa: BLE001 - reported with the task's parameters
                if attempt == retries:
                    yield Outcome(task, error=_error_text(exc))
            else:
                yield Outcome(task, result=result)
                break


def run_on_dask(
    client: Any, sweep: Sweep, tasks: Sequence[Task], fn: TaskFn, retries: int
) -> Iterator[Outcome]:
    """Submit every task to ``client`` (a ``distributed.Client``) and yield them as they
    finish. Futures are released once yielded; on an exception in the caller (Ctrl-C) the
    tasks still queued are cancelled."""
    from distributed import as_completed

    token = uuid.uuid4().hex[:8]
    futures = {}
    for task in tasks:
        key = f"dspgd-{sweep.name}-{task.id}-{token}"
        f = client.submit(fn, *_args(sweep, task), key=key, retries=retries, pure=False)
        futures[f.key] = (f, task)
    done = set()
    try:
        for f in as_completed([f for f, _ in futures.values()]):
            task = futures[f.key][1]
            if f.status == "finished":
                outcome = Outcome(task, result=f.result())
            else:
                try:
                    exc, tb = f.exception(), f.traceback()
                    outcome = Outcome(task, error=_error_text(exc, tb))
                except Exception as err:  # noqa: BLE001 - cancelled / lost: still reported
                    outcome = Outcome(task, error=f"{type(err).__name__}: {err} ({f.status})")
            done.add(f.key)
            f.release()
            yield outcome
    finally:
        rest = [f for k, (f, _) in futures.items() if k not in done]
        if rest:
            client.cancel(rest)


def _worker_info() -> tuple[str, str | None, str | None]:
    import dspgd

    env = os.environ
    return dspgd.__version__, env.get("MALLOC_TRIM_THRESHOLD_"), env.get("MALLOC_MMAP_THRESHOLD_")


def local_workers() -> int:
    """Workers of the embedded cluster by default: the usable cores."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # pragma: no cover - non-Linux
        return max(1, os.cpu_count() or 1)


def check_workers(
    client: Any, timeout: float = 60.0, log: Callable[[str], None] | None = None
) -> int:
    """Wait for a worker, check that every worker runs this dspgd version; returns the
    number of workers. ``log`` gets a warning if the workers run with Dask's allocator
    setting that slows dspgd down (see :data:`WORKER_MALLOC`)."""
    try:
        client.wait_for_workers(1, timeout=timeout)
    except TimeoutError:
        raise ClusterError(f"no Dask worker joined the scheduler in {timeout:g} s "
                           "(start some with `dask worker ADDRESS`)") from None  # fmt: skip
    try:
        info = client.run(_worker_info)
    except Exception as err:  # noqa: BLE001 - e.g. dspgd not installed on the workers
        raise ClusterError(f"the Dask workers cannot import dspgd ({err})") from None
    versions = {w: i[0] for w, i in info.items()}
    other = {w: v for w, v in versions.items() if v != __version__}
    if other:
        w, v = next(iter(other.items()))
        raise ClusterError(f"Dask worker {w} runs dspgd {v}, this client {__version__} "
                           "(install the same version on every worker)")  # fmt: skip
    slow = [w for w, (_, trim, mmap) in info.items() if trim is not None and mmap is None]
    if slow and log is not None:
        log(f"warning: {len(slow)} Dask worker(s) run with MALLOC_TRIM_THRESHOLD_ set and no "
            "MALLOC_MMAP_THRESHOLD_ (Dask's default), which makes dspgd ~2.5x slower; start "
            "them with " + " ".join(f"{k}={v}" for k, v in WORKER_MALLOC.items())
            + " in the environment (docs/sweeps.md)")  # fmt: skip
    return len(versions)


def local_cluster(workers: int | None = None, env: dict[str, str] | None = None) -> Any:
    """An embedded ``LocalCluster``: ``workers`` processes (default :func:`local_workers`) of
    one thread each, with :data:`WORKER_ENV` (and ``env``) and :data:`WORKER_MALLOC`."""
    import dask
    from distributed import LocalCluster

    pre_spawn = {f"distributed.nanny.pre-spawn-environ.{k}": v for k, v in WORKER_MALLOC.items()}
    with dask.config.set(pre_spawn):
        return LocalCluster(
            n_workers=workers or local_workers(), threads_per_worker=1, processes=True,
            dashboard_address=":0", env=WORKER_ENV | (env or {}),
            preload=["dspgd.sweep._worker"],  # the workers ignore Ctrl-C
            silence_logs=logging.ERROR,  # failures are reported by the sweep itself
        )  # fmt: skip


@contextmanager
def dask_client(scheduler: str = "local", workers: int | None = None) -> Iterator[Any]:
    """A ``distributed.Client``: on an embedded ``LocalCluster`` (``scheduler="local"``;
    ``workers`` processes of one thread each, default :func:`local_workers`) or connected to
    the scheduler at the address ``scheduler`` (e.g. ``tcp://host:8786``). Closed on exit
    (the embedded cluster with it)."""
    from distributed import Client

    if scheduler == "local":
        cluster = local_cluster(workers)
        client = Client(cluster)
    else:
        cluster = None
        try:
            client = Client(scheduler, timeout="20s")
        except (OSError, TimeoutError, ValueError) as err:
            raise ClusterError(f"cannot reach the Dask scheduler at {scheduler} ({err})") from None
    try:
        yield client
    finally:
        client.close()
        if cluster is not None:
            cluster.close()
