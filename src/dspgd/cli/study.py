"""``dspgd paper <study>``: the built-in studies that run as several sweeps with an analysis of
their own (``dspgd/configs/studies/``: the scaling study, docs/scaling.md).

A study file of one's own (a copy of ``dspgd config scaling`` with other values) runs with
``dspgd run STUDY.toml -o OUT``. The options of ``dspgd paper``:

* ``-o``: the output folder (stores, tuned gains, report), resumed on a rerun;
* ``--quick``: the study's reduction (its ``[quick]`` table);
* ``--screens``: screens per case; ``--iterations``: one budget for every case;
* ``--seed``: the master seed (the held-out tuning screens follow it);
* ``--scheduler``: ``local`` (default here: an embedded Dask cluster), an address, or
  ``none`` (in this process); ``-j``: the embedded cluster's workers (default one per core);
* ``--format``: the figure's format.

Exit status as ``dspgd sweep``: 0 done, 1 some tasks failed (listed; rerun to retry them),
2 bad input, 130 interrupted (rerun to resume).
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

from dspgd.study.console import warn


def is_study(path: Path) -> bool:
    """Whether the TOML file at ``path`` is a study (it has a ``[scaling]`` or ``[bandwidth]``
    table, :data:`dspgd.paper.registry.STUDY_TABLES`) rather than
    an experiment config; False when it cannot be read. It reads through the config loader
    (:func:`dspgd.config.io.read_config_text`: a regular file of at most 1 MiB, read once),
    so ``/dev/zero`` or a huge file is refused by the experiment path in one line."""
    return study_kind_of(path) is not None


def study_kind_of(path: Path) -> str | None:
    """The study the TOML file at ``path`` is (:func:`dspgd.paper.registry.study_kind`:
    ``"scaling"``, ``"bandwidth"``), None for an experiment config or an unreadable file."""
    from dspgd.config.io import parse_toml, read_config_text
    from dspgd.errors import ConfigError
    from dspgd.paper.registry import study_kind

    try:
        return study_kind(parse_toml(read_config_text(path), str(path)))
    except ConfigError:
        return None  # the experiment loader says why in one line


def study_command(path: Path, args: argparse.Namespace, t0: float) -> int:
    """Run the study at ``path`` with the options of ``dspgd paper`` / ``dspgd run``; returns
    the exit status."""
    from dspgd._compat import missing_extra
    from dspgd.cli.options import check_path
    from dspgd.study.console import Console
    from dspgd.study.engine import Interrupted

    if study_kind_of(path) == "bandwidth":
        return bandwidth_command(path, args, t0)
    from dspgd.paper.scaling import load_plan, run_study

    missing = missing_extra("sweep")  # every case is a sweep into a Zarr store
    if missing is not None:
        what = missing.replace("dspgd sweep", "the scaling study", 1)
        warn(f"dspgd: error: {what}")
        return 1
    check_path("-o", args.outdir)
    plan = load_plan(
        path,
        quick=getattr(args, "quick", False),
        screens=args.screens,
        iterations=args.iterations,
        seed=args.seed,
    )
    log = Console(quiet=args.quiet)
    scheduler = args.scheduler or "local"
    workers = args.jobs if args.jobs > 1 else None
    progress = False if args.no_progress else None
    log(
        f"{plan.name}{' --quick' if plan.quick else ''}: {len(plan.cases)} cases, "
        f"{plan.realizations} screens each, {len(plan.skipped)} left out; output {args.outdir}"
    )
    try:
        results, failures = run_study(
            plan,
            args.outdir,
            scheduler=scheduler,
            workers=workers,
            progress=progress,
            log=log,
            figure_format=args.format,
        )
    except (Interrupted, KeyboardInterrupt):
        warn(
            f"dspgd: interrupted; the finished tasks and tuned gains are kept in "
            f"{args.outdir}; run the same command again to resume"
        )
        return 130
    for f in results["fits"]:
        if f["verdict"]:
            log(f"{plan.name}: {f['method']} at {100 * f['level']:.0f} %: {f['verdict']}")
    log(
        f"{plan.name}: wrote {args.outdir / 'SCALING.md'}, scaling.json and "
        f"scaling.{args.format} ({time.perf_counter() - t0:.1f} s in all)"
    )
    from dspgd.cli.sweep import report_failures

    return report_failures(failures)


def bandwidth_command(path: Path, args: argparse.Namespace, t0: float) -> int:
    """Run the bandwidth study at ``path`` (:mod:`dspgd.paper.bandwidth`) with the options of
    ``dspgd paper`` / ``dspgd run``; returns the exit status."""
    import importlib.util

    from dspgd.cli.options import check_path
    from dspgd.cli.sweep import report_failures
    from dspgd.paper.bandwidth import REPORT, load_plan, log_lines, run_study
    from dspgd.study.console import Console
    from dspgd.study.engine import Interrupted
    from dspgd.study.executors import IN_PROCESS

    # its store is its own (no Zarr): only a Dask scheduler needs the sweep extra (Dask)
    on_dask = (args.scheduler or "local") not in IN_PROCESS
    if on_dask and importlib.util.find_spec("distributed") is None:
        warn("dspgd: error: the bandwidth study on Dask needs dask[distributed]: pip install "
             "'dspgd[sweep]', or run it in this process with --scheduler none")  # fmt: skip
        return 1
    check_path("-o", args.outdir)
    plan = load_plan(path, quick=getattr(args, "quick", False), screens=args.screens,
                     iterations=args.iterations, seed=args.seed)  # fmt: skip
    log = Console(quiet=args.quiet)
    log(
        f"{plan.name}{' --quick' if plan.quick else ''}: {len(plan.points)} points, "
        f"{plan.realizations} screens each, {len(plan.tasks())} tasks; output {args.outdir}"
    )
    try:
        results, failures = run_study(
            plan, args.outdir, scheduler=args.scheduler or "local",
            workers=args.jobs if args.jobs > 1 else None,
            progress=False if args.no_progress else None, log=log, figure_format=args.format,
        )  # fmt: skip
    except (Interrupted, KeyboardInterrupt):
        warn(
            f"dspgd: interrupted; the finished tasks are kept in {args.outdir}; run the "
            "same command again to resume"
        )
        return 130
    for line in log_lines(results):
        log(f"{plan.name}: {line}")
    log(
        f"{plan.name}: wrote {args.outdir / REPORT}, bandwidth.json and "
        f"bandwidth.{args.format} ({time.perf_counter() - t0:.1f} s in all)"
    )
    return report_failures(failures)
