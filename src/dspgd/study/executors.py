"""Where the tasks run: in this process, in a pool of processes, or on a Dask cluster.

Every executor takes the pending tasks with their arguments and a task function, and yields
one :class:`Outcome` per task as it finishes (any order). A task that raises is tried again
up to ``retries`` times; one that still fails is yielded with its error and the others go on,
unless ``fail_fast`` (experiments): then the error is raised at once. ``in_flight`` names the
tasks started and not yet yielded (what Ctrl-C loses).

* :class:`Serial`: one task after the other here (progress per iteration);
* :class:`ProcessPool`: ``jobs`` spawned processes of one FFT thread each; the workers die
  with this process (``PR_SET_PDEATHSIG`` and a parent watchdog) and are killed at once on
  Ctrl-C, so nothing outlives the command;
* :class:`OnDask`: a ``distributed.Client`` (an embedded ``LocalCluster`` or a scheduler
  address, :func:`dask_client`); the scheduler reschedules the tasks of a worker that dies.
"""

from __future__ import annotations

import logging
import os
import threading
import traceback
import uuid
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from typing import Any

from dspgd._version import __version__
from dspgd.config.points import Task

#: ``--scheduler`` values that run every task in this process (no Dask).
IN_PROCESS = ("none", "in-process")

#: Environment of the embedded cluster's workers: one FFT thread each (one worker per core).
WORKER_ENV = {"DSPGD_FFT_WORKERS": "1"}

#: Allocator settings of the Dask workers, set before they start. Dask's nanny starts workers
#: with ``MALLOC_TRIM_THRESHOLD_=65536``, which also freezes glibc's mmap threshold at 128 KiB:
#: every large temporary array is then a fresh mmap, and the page faults made a dspgd task 2.5x
#: slower (0.7 s -> 1.8 s of which 0.8 s system time, 128 x 128 pupil, 8 realizations, 40
#: iterations). Memory above 128 MiB is still given back to the system.
WORKER_MALLOC = {"MALLOC_TRIM_THRESHOLD_": "134217728", "MALLOC_MMAP_THRESHOLD_": "33554432"}

#: Seconds to reach a Dask scheduler (connect and handshake) before giving up.
CONNECT_TIMEOUT = 20.0


class ClusterError(RuntimeError):
    """The Dask cluster cannot run the study (unreachable, not Dask, no workers, other dspgd
    version, lost)."""


class SchedulerLost(ClusterError):
    """The Dask scheduler went away while the study ran (killed, network lost): the tasks
    written before are kept; :func:`dspgd.study.engine.run_tasks` adds how many."""


@dataclass(frozen=True)
class Outcome:
    """A finished task: its result, or (``result`` None) the error of its last try."""

    task: Task
    result: Any = None
    error: str | None = None


#: ``(task, args)``: a task and the positional arguments of the task function.
Call = tuple[Task, tuple]


def error_text(exc: BaseException, tb: Any = None) -> str:
    """``Type: message (at file:line)`` of the innermost frame, one line."""
    text = f"{type(exc).__name__}: {exc}".replace("\n", " ")
    frames = traceback.extract_tb(tb if tb is not None else exc.__traceback__)
    if frames:
        f = frames[-1]
        text += f" (at {os.path.basename(f.filename)}:{f.lineno})"
    return text


class Serial:
    """Every task in this process, one after the other.

    ``progress(task)`` returns the per-iteration callback passed to the task function as
    ``callback=`` (None: no callback argument)."""

    def __init__(self, retries: int = 0, fail_fast: bool = False) -> None:
        self.retries, self.fail_fast = retries, fail_fast
        self.in_flight: list[Task] = []
        self.workers = 0

    def run(
        self, calls: Sequence[Call], fn: Callable, progress: Callable | None = None
    ) -> Iterator[Outcome]:
        for task, args in calls:
            self.in_flight = [task]
            kwargs = {} if progress is None else {"callback": progress(task)}
            for attempt in range(self.retries + 1):
                try:
                    result = fn(*args, **kwargs)
                except Exception as exc:  # noqa: BLE001 - reported with the task's parameters
                    if self.fail_fast:
                        raise
                    if attempt == self.retries:
                        self.in_flight = []
                        yield Outcome(task, error=error_text(exc))
                else:
                    self.in_flight = []
                    yield Outcome(task, result=result)
                    break

    def close(self) -> None:
        pass


def _die_with_parent(parent: int) -> None:
    """In a pool worker of the process ``parent``: exit when it dies (SIGKILL included),
    also when it died before this worker got here."""
    import signal

    try:  # Linux: the kernel sends SIGKILL when the parent exits
        import ctypes

        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG
    except (OSError, AttributeError):  # pragma: no cover - not Linux
        pass
    if os.getppid() != parent:
        os._exit(1)

    def watch() -> None:
        import time

        while os.getppid() == parent:
            time.sleep(1.0)
        os._exit(1)

    threading.Thread(target=watch, daemon=True).start()


def _init_pool_worker(parent: int) -> None:
    """Worker of :class:`ProcessPool`: one FFT thread (the processes share the cores), quiet on
    Ctrl-C (the parent stops the pool), dies with its parent (PID ``parent``)."""
    import signal

    os.environ["DSPGD_FFT_WORKERS"] = "1"
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    _die_with_parent(parent)


class ProcessPool:
    """Tasks in ``jobs`` spawned processes (the results are those of :class:`Serial`)."""

    def __init__(self, jobs: int, retries: int = 0, fail_fast: bool = False) -> None:
        self.jobs, self.retries, self.fail_fast = jobs, retries, fail_fast
        self.in_flight: list[Task] = []
        self.workers = jobs
        self._pool = None

    def run(
        self, calls: Sequence[Call], fn: Callable, progress: Callable | None = None
    ) -> Iterator[Outcome]:
        import multiprocessing
        from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait

        ctx = multiprocessing.get_context("spawn")
        self._pool = pool = ProcessPoolExecutor(
            max_workers=self.jobs,
            mp_context=ctx,
            initializer=_init_pool_worker,
            initargs=(os.getpid(),),
        )
        tries = {}
        futures = {}
        for task, args in calls:
            futures[pool.submit(fn, *args)] = (task, args)
            tries[task.id] = 0
        pending = set(futures)
        try:
            while pending:
                self.in_flight = [futures[f][0] for f in pending if f.running()]
                finished, pending = wait(pending, timeout=1.0, return_when=FIRST_COMPLETED)
                for f in finished:
                    task, args = futures.pop(f)
                    exc = f.exception()
                    if exc is None:
                        yield Outcome(task, result=f.result())
                    elif self.fail_fast:
                        raise exc
                    elif tries[task.id] < self.retries:
                        tries[task.id] += 1
                        g = pool.submit(fn, *args)
                        futures[g] = (task, args)
                        pending.add(g)
                    else:
                        yield Outcome(task, error=error_text(exc))
            self.in_flight = []
        finally:
            if pending:
                self.in_flight = [futures[f][0] for f in pending if f.running()]
            self.close()

    def close(self) -> None:
        """Stop the pool now: queued tasks cancelled, running workers killed."""
        pool, self._pool = self._pool, None
        if pool is None:
            return
        procs = list(getattr(pool, "_processes", {}).values())
        pool.shutdown(wait=False, cancel_futures=True)
        for p in procs:
            if p.is_alive():
                p.kill()
        for p in procs:
            p.join(timeout=5)


def _connection_errors() -> tuple[type[BaseException], ...]:
    """Errors of the distributed machinery that mean the scheduler is gone."""
    from distributed.comm.core import CommClosedError

    return (CommClosedError, OSError, TimeoutError, EOFError)


class OnDask:
    """Tasks on a ``distributed.Client``; futures are released once yielded, and on an
    exception in the caller (Ctrl-C) the tasks still queued are cancelled. A scheduler that
    goes away raises :class:`SchedulerLost` (one line naming its address), never a
    distributed traceback."""

    def __init__(self, client: Any, name: str, retries: int = 0, fail_fast: bool = False):
        self.client, self.name = client, name
        self.retries, self.fail_fast = retries, fail_fast
        self.in_flight: list[Task] = []
        self.workers = 0
        self.address = str(getattr(getattr(client, "scheduler", None), "address", None) or "?")

    def _running(self) -> bool:
        return self.client.status in ("running", "newly-created")

    def _lost(self, why: str) -> SchedulerLost:
        return SchedulerLost(f"lost the Dask scheduler at {self.address} ({why})")

    def run(
        self, calls: Sequence[Call], fn: Callable, progress: Callable | None = None
    ) -> Iterator[Outcome]:
        from distributed import as_completed

        lost = _connection_errors()
        token = uuid.uuid4().hex[:8]
        futures = {}
        try:
            for task, args in calls:
                key = f"dspgd-{self.name}-{task.id}-{token}"
                f = self.client.submit(fn, *args, key=key, retries=self.retries, pure=False)
                futures[f.key] = (f, task)
        except lost as err:
            raise self._lost(f"{type(err).__name__} while submitting the tasks") from None
        done = set()
        try:
            pending = as_completed([f for f, _ in futures.values()], loop=self.client.loop)
            while True:
                try:
                    f = next(pending)
                except StopIteration:
                    break
                except lost as err:
                    raise self._lost(f"{type(err).__name__} while waiting for results") from None
                task = futures[f.key][1]
                if f.status == "finished":
                    try:
                        outcome = Outcome(task, result=f.result())
                    except lost as err:
                        raise self._lost(
                            f"{type(err).__name__} while fetching task {task.id}"
                        ) from None
                elif f.status == "cancelled" or not self._running():
                    raise self._lost(f"task {task.id} {f.status}")
                else:
                    try:
                        exc, tb = f.exception(), f.traceback()
                    except Exception as err:  # noqa: BLE001 - lost: still reported
                        raise self._lost(
                            f"{type(err).__name__} while fetching task {task.id}"
                        ) from None
                    if self.fail_fast:
                        raise exc
                    outcome = Outcome(task, error=error_text(exc, tb))
                done.add(f.key)
                f.release()
                self.in_flight = [t for k, (_, t) in futures.items() if k not in done]
                yield outcome
        finally:
            rest = [f for k, (f, _) in futures.items() if k not in done]
            self.in_flight = [futures[f.key][1] for f in rest]
            if rest and self.client.status == "running":
                try:
                    self.client.cancel(rest)
                except Exception:  # noqa: BLE001 - the scheduler is gone
                    pass

    def close(self) -> None:
        pass


def _worker_info() -> tuple[str, str | None, str | None]:
    from dspgd._version import __version__

    env = os.environ
    return __version__, env.get("MALLOC_TRIM_THRESHOLD_"), env.get("MALLOC_MMAP_THRESHOLD_")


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
            preload=["dspgd.study._worker"],  # the workers ignore Ctrl-C
            silence_logs=logging.ERROR,  # failures are reported by the study itself
        )  # fmt: skip


def connect(address: str, timeout: float = CONNECT_TIMEOUT) -> Any:
    """A ``distributed.Client`` of the scheduler at ``address``, or :class:`ClusterError`
    within ``timeout`` seconds (also when something listens there that is not a Dask
    scheduler and never answers its handshake)."""
    from distributed import Client

    box: dict[str, Any] = {}

    def attempt() -> None:
        try:
            box["client"] = Client(address, timeout=f"{timeout}s", set_as_default=False)
        except BaseException as err:  # noqa: BLE001 - reported below
            _discard_client(err, Client)
            box["error"] = err.with_traceback(None)

    t = threading.Thread(target=attempt, daemon=True, name="dspgd-connect")
    t.start()
    t.join(timeout + 2.0)
    if "client" in box:
        return box["client"]
    err = box.get("error")
    why = (
        f"{type(err).__name__}: {err}".replace("\n", " ")
        if err
        else (
            f"no Dask handshake in {timeout:g} s: is it a Dask scheduler port? (8786 by default; "
            "8787 is the dashboard)"
        )
    )
    raise ClusterError(f"cannot reach the Dask scheduler at {address} ({why})")


def _discard_client(err: BaseException, client_class: type) -> None:
    """Close the ``distributed.Client`` that a failed constructor left behind (found in the
    traceback of ``err``), so that nothing of it is left to print: its ``__del__`` would
    otherwise try to close it again at exit, wait twice the connect timeout and print a
    ``TimeoutError`` traceback."""
    tb, client = err.__traceback__, None
    while tb is not None and client is None:
        candidate = tb.tb_frame.f_locals.get("self")
        client = candidate if isinstance(candidate, client_class) else None
        tb = tb.tb_next
    if client is None:
        return
    try:
        client.close(timeout=1)
    except Exception:  # noqa: BLE001 - nothing to close, or a scheduler that never answered
        pass
    try:  # closed now, whatever close() managed: __del__ has nothing left to do
        client.status = "closed"
        client._loop_runner.stop()
    except Exception:  # noqa: BLE001 - an older or newer distributed: best effort
        pass


@contextmanager
def dask_client(
    scheduler: str = "local", workers: int | None = None, timeout: float = CONNECT_TIMEOUT
) -> Iterator[Any]:
    """A ``distributed.Client``: on an embedded ``LocalCluster`` (``scheduler="local"``;
    ``workers`` processes of one thread each, default :func:`local_workers`) or connected to
    the scheduler at the address ``scheduler`` (e.g. ``tcp://host:8786``, :func:`connect`).
    Closed on exit (the embedded cluster with it)."""
    from distributed import Client

    quiet: dict[str, int] = {}
    if scheduler == "local":
        cluster = local_cluster(workers)
        client = Client(cluster)
    else:
        cluster = None
        quiet = _silence_distributed()
        try:
            client = connect(scheduler, timeout)
        except BaseException:
            _restore_levels(quiet)
            raise
    try:
        yield client
    finally:
        try:
            client.close()
        except Exception:  # noqa: BLE001 - the scheduler is gone: nothing left to close
            pass
        finally:
            if cluster is not None:
                cluster.close()
            _restore_levels(quiet)


def _silence_distributed() -> dict[str, int]:
    """Set distributed's loggers to CRITICAL; returns their levels before. A scheduler lost
    midway is reported by dspgd in one line, which distributed's own reconnection errors
    (tracebacks on stderr) would bury."""
    names = ["distributed"] + [
        n for n in list(logging.root.manager.loggerDict) if n.startswith("distributed.")
    ]
    levels = {}
    for n in names:
        logger = logging.getLogger(n)
        levels[n] = logger.level
        logger.setLevel(logging.CRITICAL)
    return levels


def _restore_levels(levels: dict[str, int]) -> None:
    for n, level in levels.items():
        logging.getLogger(n).setLevel(level)
