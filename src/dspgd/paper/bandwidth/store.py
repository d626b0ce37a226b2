"""The bandwidth study's store and its study on the engine.

Each task (one point, one chunk of screens) is one ``.npz`` file
``OUT/points/<point key>/c<chunk>.npz``, written atomically from this process as it arrives,
holding the arrays of :func:`dspgd.paper.bandwidth.simulate.run_point` and an ``identity``
(a digest of everything the result depends on: the bench, the point, its gains, iterations
and screens). A task whose file is present with the current identity is done; one with
another identity (a changed config) is run again. :class:`BandwidthStudy` has the shape of
:class:`dspgd.study.engine.Study`, so :func:`dspgd.study.engine.run_study` runs it on Dask
(``--scheduler``), in a process pool or in this process, and resumes it.
"""

from __future__ import annotations

import dataclasses
import hashlib
import io
import json
import time
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import numpy as np

from dspgd.config.points import Task
from dspgd.files import write_bytes
from dspgd.paper.bandwidth.plan import Plan, Point
from dspgd.paper.bandwidth.simulate import Setup, run_point
from dspgd.study.lock import StoreLock

#: Format tag of the task files (bumped when their content changes meaning).
FORMAT = "dspgd-bandwidth-2"


def task_path(out: Path, point: Point, chunk: int) -> Path:
    """The file of one task under ``out``."""
    return out / "points" / point.key / f"c{chunk:03d}.npz"


def identity(plan: Plan, point: Point, realizations: Sequence[int]) -> str:
    """Digest of everything the result of ``point`` on ``realizations`` depends on."""
    doc = {
        "format": FORMAT,
        "setup": dataclasses.asdict(plan.setup),
        "point": dataclasses.asdict(point),
        "gains": plan.gains(point),
        "iterations": plan.iterations(point.method),
        "steady_from": plan.steady_from(point.method),
        "realizations": list(realizations),
    }
    text = json.dumps(doc, sort_keys=True, default=str)
    return hashlib.sha256(text.encode()).hexdigest()[:32]


def run_task(
    setup: Setup,
    point: Point,
    gains: dict,
    iterations: int,
    steady_from: int,
    realizations: Sequence[int],
) -> dict[str, np.ndarray]:
    """What a worker runs: :func:`~dspgd.paper.bandwidth.simulate.run_point` of one task,
    with its CPU time in ``cpu_seconds`` (s, this process)."""
    t0 = time.process_time()
    out = run_point(setup, point.turbulence, point.method, point.delta, point.latency, gains,
                    iterations, steady_from, realizations)  # fmt: skip
    out["cpu_seconds"] = np.asarray(time.process_time() - t0)
    return out


def read_task(path: Path, ident: str) -> dict[str, np.ndarray] | None:
    """The arrays of a task file, or None when it is missing, unreadable or of another
    identity."""
    try:
        with np.load(path, allow_pickle=False) as f:
            if str(f["identity"]) != ident:
                return None
            return {k: f[k] for k in f.files if k != "identity"}
    except (OSError, ValueError, KeyError):
        return None


class BandwidthStudy:
    """The plan's tasks and their files as one study (:class:`dspgd.study.engine.Study`).

    Parameters
    ----------
    plan : Plan
        The checked study.
    out : Path
        The output folder.
    log : callable, optional
        Receives one-line messages.
    """

    fail_fast = False
    unit = "task"
    iterations = 1
    retries = 1
    fn = staticmethod(run_task)

    def __init__(self, plan: Plan, out: Path, log: Callable[[str], None] | None = None) -> None:
        self.plan = plan
        self.out = Path(out)
        self.log = log or (lambda msg: None)
        self.name = plan.name
        self.where = repr(str(self.out / "points"))
        self._tasks = plan.tasks()

    @contextmanager
    def opened(self) -> Iterator[BandwidthStudy]:
        """Lock the study's folder of task files for the run."""
        (self.out / "points").mkdir(parents=True, exist_ok=True)
        with StoreLock(self.out / "points.lock", f"store {str(self.out / 'points')!r}"):
            yield self

    def tasks(self) -> list[Task]:
        """Every (point, chunk) task."""
        return self._tasks

    def _ident(self, task: Task) -> str:
        return identity(self.plan, self.plan.points[task.point], task.realizations)

    def done(self) -> set[int]:
        """The tasks whose file holds the current identity."""
        done = set()
        for t in self._tasks:
            path = task_path(self.out, self.plan.points[t.point], t.chunk)
            if path.exists() and read_task(path, self._ident(t)) is not None:
                done.add(t.id)
        if done:
            n = len(self._tasks)
            self.log(f"{self.name}: {len(done)} of {n} tasks done earlier, {n - len(done)} to run")
        return done

    def args(self, task: Task) -> tuple:
        """The arguments of :func:`run_task`."""
        p = self.plan.points[task.point]
        plan = self.plan
        return (plan.setup, p, plan.gains(p), plan.iterations(p.method),
                plan.steady_from(p.method), list(task.realizations))  # fmt: skip

    def write(self, task: Task, result: Any) -> None:
        """Write the task's file (atomically)."""
        buf = io.BytesIO()
        np.savez(buf, identity=np.asarray(self._ident(task)), **result)
        path = task_path(self.out, self.plan.points[task.point], task.chunk)
        write_bytes(path, buf.getvalue(), root=self.out)

    def describe(self, task: Task) -> str:
        """The task on one line."""
        p = self.plan.points[task.point]
        r = task.realizations
        return (f"{p.method} {p.turbulence} delta={1e3 * p.delta:g} mm latency={p.latency} "
                f"gain x{p.factor:g} screens {r.start}-{r.stop - 1}")  # fmt: skip


def read_point(plan: Plan, out: Path, index: int) -> dict[str, np.ndarray] | None:
    """The arrays of every chunk of point ``index`` joined along the screens, or None when a
    chunk is missing."""
    point = plan.points[index]
    parts = []
    for t in plan.tasks():
        if t.point != index:
            continue
        got = read_task(task_path(out, point, t.chunk), identity(plan, point, t.realizations))
        if got is None:
            return None
        parts.append(got)
    joined = {}
    for key in parts[0]:
        if parts[0][key].ndim >= 2:
            joined[key] = np.concatenate([p[key] for p in parts], axis=0)
        elif key == "cpu_seconds":
            joined[key] = np.asarray(sum(float(p[key]) for p in parts))
        else:
            joined[key] = parts[0][key]
    return joined
