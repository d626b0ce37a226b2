"""Parameter sweeps on Dask: scheduling overhead per task, and throughput against one process.

    python benchmarks/bench_sweep.py                 # about a minute on 2 cores
    python benchmarks/bench_sweep.py --workers 2 --realizations 64 --json out.json

(a) **Overhead per task.** ``--tasks`` tasks whose function returns a precomputed result at
once, so only the machinery is timed: submission, scheduling, transfer of the result, the
Zarr region write and the ``done`` flag, through :func:`dspgd.study.run_sweep` on the local
cluster, and the same in this process (the write alone); plus a bare ``client.submit`` of a
no-op for the Dask floor.

(b) **Throughput** of a realistic small sweep: 128 x 128 pupil, dspgd2-pdi and spgd, 8 x 8
mirror, 40 iterations, ``--realizations`` per point in chunks of ``--chunk``, in
realization-iterations per second: each point as one batch with ``run_point`` (the plain
experiment way), the sweep in this process, the sweep on ``--workers`` local workers with
the cluster already up, and the whole ``dspgd sweep`` path (cluster start included).

Other jobs on the machine change the numbers; the load average is printed with them.
"""

from __future__ import annotations

import argparse
import functools
import json
import os
import platform
import shutil
import tempfile
import time
from pathlib import Path

from dspgd import __version__
from dspgd.config.sweep import parse_sweep
from dspgd.study.executors import local_cluster
from dspgd.study.experiment import run_point
from dspgd.study.sweep import run_sweep
from dspgd.study.task import run_task

REALISTIC = """
[experiment]
name = "bench"
methods = ["dspgd2-pdi", "spgd"]
iterations = 40
[mirror]
n_actuators = 8
[aberration]
kind = "zernike"
rms = 1.2
[sweep]
realizations = {realizations}
chunk = {chunk}
"""

TRIVIAL = """
[experiment]
name = "overhead"
methods = ["spgd"]
iterations = 1
[pupil]
n_pix = 32
[mirror]
n_actuators = 4
[sweep]
realizations = {tasks}
chunk = 1
"""


def _relabel(ds, method: str, config: dict, realizations: list[int]):
    """The precomputed one-realization result ``ds`` relabelled: the task costs nothing."""
    return ds.assign_coords(realization=list(realizations))


def _noop(i: int) -> int:
    return i


def _load() -> str:
    return " ".join(f"{x:.2f}" for x in os.getloadavg())


def overhead(client, tasks: int, tmp: Path) -> dict:
    """Seconds per task of the sweep machinery alone (see the module notes)."""
    from distributed import as_completed

    s = parse_sweep(TRIVIAL.format(tasks=tasks))
    p = s.points[0]
    canned = functools.partial(_relabel, run_task(p.method, p.config, [0]))
    t = time.perf_counter()
    run = run_sweep(s, tmp / "inproc.zarr", scheduler="none", task_fn=canned)
    inproc = (time.perf_counter() - t) / tasks
    assert run.complete
    client.run(lambda: None)  # warm
    t = time.perf_counter()
    run = run_sweep(s, tmp / "dask.zarr", scheduler=client, task_fn=canned)
    dask = (time.perf_counter() - t) / tasks
    assert run.complete
    t = time.perf_counter()
    futures = [client.submit(_noop, i, pure=False) for i in range(tasks)]
    for f in as_completed(futures):
        f.result()
    bare = (time.perf_counter() - t) / tasks
    return {"tasks": tasks, "in_process_s": inproc, "dask_s": dask, "bare_dask_s": bare}


def throughput(client, workers: int, realizations: int, chunk: int, tmp: Path) -> dict:
    """Realization-iterations per second of the realistic sweep, four ways."""
    s = parse_sweep(REALISTIC.format(realizations=realizations, chunk=chunk))
    work = len(s.points) * realizations * s.iterations
    out = {"points": len(s.points), "realizations": realizations, "chunk": chunk,
           "tasks": len(s.tasks()), "iterations": s.iterations, "work": work}  # fmt: skip
    for p in s.points:  # warm caches (FFT plans, influence matrices) in this process
        run_task(p.method, p.config, [0])
    t = time.perf_counter()
    for p in s.points:
        run_point(p.method, p.config, range(realizations))
    out["run_point_s"] = time.perf_counter() - t
    t = time.perf_counter()
    assert run_sweep(s, tmp / "inproc.zarr", scheduler="none").complete
    out["in_process_s"] = time.perf_counter() - t
    t = time.perf_counter()
    run = run_sweep(s, tmp / "dask.zarr", scheduler=client)
    out["dask_s"] = time.perf_counter() - t
    assert run.complete
    t = time.perf_counter()
    run = run_sweep(s, tmp / "cold.zarr", scheduler="local", workers=workers)
    out["dask_cold_s"] = time.perf_counter() - t
    assert run.complete
    for key in ("run_point", "in_process", "dask", "dask_cold"):
        out[f"{key}_rate"] = work / out[f"{key}_s"]
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--workers", type=int, default=2, help="local Dask workers")
    parser.add_argument("--tasks", type=int, default=200, help="tasks of the overhead test")
    parser.add_argument("--realizations", type=int, default=32, help="per point (b)")
    parser.add_argument("--chunk", type=int, default=8, help="realizations per task (b)")
    parser.add_argument("--json", type=Path, default=None, help="also write the numbers here")
    args = parser.parse_args()
    from distributed import Client

    tmp = Path(tempfile.mkdtemp(prefix="bench-sweep-"))
    load_before = _load()
    try:
        with (
            local_cluster(args.workers) as cluster,
            Client(cluster) as client,
        ):  # fmt: skip
            (tmp / "a").mkdir()
            (tmp / "b").mkdir()
            a = overhead(client, args.tasks, tmp / "a")
            b = throughput(client, args.workers, args.realizations, args.chunk, tmp / "b")
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    info = (
        f"dspgd {__version__}, {platform.machine()}, {os.cpu_count()} cores, {args.workers} "
        f"workers; load average before {load_before}, after {_load()}"
    )
    print(f"# bench_sweep ({info})\n")
    print(f"(a) overhead per task ({a['tasks']} tasks returning a precomputed result):")
    print(f"    sweep on Dask  {1e3 * a['dask_s']:7.1f} ms/task  (submit, schedule, transfer, "
          "write, flag)")  # fmt: skip
    print(f"    in process     {1e3 * a['in_process_s']:7.1f} ms/task  (write and flag only)")
    print(f"    bare Dask      {1e3 * a['bare_dask_s']:7.1f} ms/task  (client.submit of a no-op)")
    print(f"\n(b) {b['points']} points x {b['realizations']} realizations x {b['iterations']} "
          f"iterations = {b['work']} realization-iterations, {b['tasks']} tasks of "
          f"{b['chunk']}:")  # fmt: skip
    rows = [
        ("run_point, one batch per point", "run_point"),
        ("sweep in this process", "in_process"),
        (f"sweep on {args.workers} workers (cluster up)", "dask"),
        (f"sweep on {args.workers} workers (cluster start incl.)", "dask_cold"),
    ]
    base = b["in_process_rate"]
    for label, key in rows:
        print(f"    {label:44s} {b[key + '_s']:6.2f} s  {b[key + '_rate']:7.0f} real-it/s  "
              f"({b[key + '_rate'] / base:.2f}x in-process sweep)")  # fmt: skip
    if args.json:
        args.json.write_text(json.dumps({"info": info, "overhead": a, "throughput": b}, indent=1))


if __name__ == "__main__":
    main()
