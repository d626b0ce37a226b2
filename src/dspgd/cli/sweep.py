"""``dspgd sweep CONFIG -o STORE``: a parameter study on Dask into a Zarr store.

Imports nothing heavy at module level, so ``dspgd --help`` stays quick. ``ConfigError`` (bad
input) propagates to :func:`dspgd.cli.main.main` (exit status 2, one line).
"""

from __future__ import annotations

import argparse
from pathlib import Path

from dspgd.cli.options import (
    MAX_PROCESSES,
    check_path,
    chunk_size,
    positive_int,
    processes,
    retries,
    seconds,
    seed,
)
from dspgd.study.console import warn


def add_parser(sub) -> None:
    """Add ``dspgd sweep`` to the argparse sub-parsers ``sub``."""
    sweep = sub.add_parser(
        "sweep", help="run a parameter study (grid of configs x realizations) on Dask",
        description="Run the parameter study of CONFIG (an experiment config with a [sweep] "
        "table: axes to vary, realizations, realizations per task; docs/sweeps.md) into the "
        "Zarr store STORE, one task (grid point x chunk of realizations) at a time, on an "
        "embedded Dask cluster (default), an existing one (--scheduler ADDRESS) or in this "
        "process (--scheduler none). Everything is validated before anything is scheduled. "
        "Results are written as tasks finish; the same command again computes only the "
        "missing tasks. Exit status: 0 complete, 1 some tasks failed (listed; rerun to retry "
        "them) or the scheduler was lost midway (rerun to resume), 2 bad input (an "
        "unreachable scheduler included), 130 interrupted.",
    )  # fmt: skip
    sweep.add_argument("config", type=Path, help="sweep config (TOML)")
    sweep.add_argument(
        "-o",
        "--store",
        required=True,
        type=Path,
        help="Zarr store (a folder): created on the first run, resumed after",
    )
    sweep.add_argument(
        "--scheduler",
        default="local",
        metavar="ADDRESS",
        help="'local': an embedded Dask cluster sized to this machine "
        "(default); a scheduler address such as tcp://host:8786; or "
        "'none': every task in this process (debugging)",
    )
    sweep.add_argument(
        "--workers",
        type=processes,
        default=None,
        help="worker processes of the embedded cluster, one thread each (default: one per "
        f"core; at most {MAX_PROCESSES})",
    )
    sweep.add_argument("--realizations", type=positive_int, default=None,
                       help="realizations per grid point (default: from the config)")  # fmt: skip
    sweep.add_argument("--chunk", type=chunk_size, default=None, help="realizations per "
                       "task (default: from the config, else 25)")  # fmt: skip
    sweep.add_argument("--retries", type=retries, default=None, help="extra tries of a task "
                       "that raised (default: from the config, else 2)")  # fmt: skip
    sweep.add_argument("--iterations", type=positive_int, default=None,
                       help="controller iterations (default: from the config)")  # fmt: skip
    sweep.add_argument("--seed", type=seed, default=None,
                       help="master random seed (default: from the config)")  # fmt: skip
    sweep.add_argument(
        "--no-progress",
        action="store_true",
        help="no progress bar (it is off anyway when stderr is not a terminal)",
    )
    sweep.add_argument(
        "--connect-timeout",
        type=seconds,
        default=20.0,
        metavar="SECONDS",
        help="seconds to reach a --scheduler ADDRESS, handshake included (default 20)",
    )
    sweep.add_argument(
        "--max-points",
        type=positive_int,
        default=None,
        metavar="N",
        help="largest grid the sweep may have (default: DSPGD_MAX_POINTS, else 10000); "
        "checked before any point is validated",
    )
    sweep.add_argument("-q", "--quiet", action="store_true", help="no log lines")


def command(args: argparse.Namespace) -> int:
    """Run ``dspgd sweep``; returns the exit status."""
    from dspgd.config.sweep import load_sweep
    from dspgd.study.executors import ClusterError, SchedulerLost
    from dspgd.study.sweep import run_sweep

    names = ("realizations", "chunk", "retries", "iterations", "seed")
    overrides = {k: getattr(args, k) for k in names if getattr(args, k) is not None}
    from dspgd.errors import ConfigError
    from dspgd.study.console import Console
    from dspgd.study.engine import Interrupted

    if not args.connect_timeout > 0:
        raise ConfigError(f"--connect-timeout = {args.connect_timeout}: must be > 0 seconds")
    check_path("-o", args.store)
    sweep = load_sweep(args.config, overrides, max_points=args.max_points)  # checked first
    log = Console(quiet=args.quiet)
    progress = False if args.no_progress else None
    try:
        done = run_sweep(sweep, args.store, scheduler=args.scheduler, workers=args.workers,
                         progress=progress, log=log,
                         connect_timeout=args.connect_timeout)  # fmt: skip
    except ClusterError as err:  # unreachable (2), or lost midway: tasks not done (1)
        warn(f"dspgd: error: {err}")
        return 1 if isinstance(err, SchedulerLost) else 2
    except Interrupted as err:
        lost = err.lost_text()
        warn(f"dspgd: interrupted; {len(err.kept)} tasks written this run and every earlier "
             f"one are kept in {args.store}{lost}; run the same command again to "
             "resume")  # fmt: skip
        return 130
    except KeyboardInterrupt:
        warn(f"dspgd: interrupted; finished tasks are kept in {args.store}; run the same "
              "command again to resume")  # fmt: skip
        return 130
    where = "in this process" if not done.workers else f"on {done.workers} Dask workers"
    if done.written or done.failed:  # else run_sweep said that everything was done earlier
        log(
            f"{sweep.name}: {len(done.written)} tasks written, {done.skipped} done earlier, "
            f"{len(done.failed)} failed, {done.seconds:.1f} s {where}; store {args.store}"
        )
    return report_failures(done.failed, done.total)


def report_failures(failures: list, total: int | None = None) -> int:
    """Print each failed task and the rerun hint to stderr; the exit status (1, or 0 when
    nothing failed). Shared by ``dspgd sweep`` and the studies (``dspgd paper scaling``).

    Parameters
    ----------
    failures : list
        The failed tasks (their printed form names the task and the error).
    total : int, optional
        All tasks of the run, named in the hint when given.

    Returns
    -------
    int
        1 when ``failures`` is not empty, else 0.
    """
    if not failures:
        return 0
    for f in failures:
        warn(f"dspgd: {f}")
    of = f" of {total}" if total is not None else ""
    warn(
        f"dspgd: {len(failures)}{of} tasks failed; the others are written; run the same "
        "command again to retry the failed ones"
    )
    return 1
