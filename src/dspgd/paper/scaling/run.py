"""Running the study: the tuning, then every case as one sweep into its own store, then the
analysis, the report and the figure.

Each case is one sweep on the study path (:func:`dspgd.study.sweep.run_sweep`: Dask, or in
this process; a resumable Zarr store ``OUT/stores/<case>.zarr``) with its own iteration budget
and its tuned gains, which the store's config records. A case with a current summary
(:mod:`dspgd.paper.scaling.summary`) is not run again.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from dspgd.paper.scaling.analysis import analyse, study_cost
from dspgd.paper.scaling.files import store_path, write_json
from dspgd.paper.scaling.plan import Case, Plan, case_sweep
from dspgd.paper.scaling.plot import plot
from dspgd.paper.scaling.report import write_report
from dspgd.paper.scaling.summary import read_summaries, read_summary, write_summary
from dspgd.paper.scaling.tuning import tune_all, tuning_cost
from dspgd.study.engine import executor
from dspgd.study.executors import IN_PROCESS, dask_client
from dspgd.study.integrity import check_writable_folder
from dspgd.study.sweep import run_sweep


def run_study(
    plan: Plan,
    out: str | Path,
    scheduler: Any = "local",
    workers: int | None = None,
    progress: bool | None = None,
    log: Callable[[str], None] | None = None,
    figure_format: str = "png",
) -> tuple[dict, list]:
    """Tune, run and analyse ``plan`` into ``out``; returns ``(results, failures)``.

    ``scheduler``: ``"local"`` (an embedded Dask cluster of ``workers`` processes), a
    scheduler address, ``"none"`` (in this process) or a ``distributed.Client``. Every case
    is one sweep into its store (resumed on a rerun); the tuned gains are cached in
    ``out/tuning.json``. Writes ``scaling.json``, ``SCALING.md`` and ``scaling.<figure_format>``
    (png, pdf or svg)."""
    log = log or (lambda msg: None)
    out = Path(out)
    check_writable_folder(out, "-o")
    (out / "stores").mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    for axis, method, x, reason in plan.skipped:
        log(f"{plan.name}: {method} left out at {'N' if axis == 'mirror' else 'M'} = {x}: {reason}")
    failures: list = []
    seconds: dict[str, float] = {}
    options = {"workers": workers, "progress": progress, "log": log}
    if isinstance(scheduler, str) and scheduler not in IN_PROCESS:
        with dask_client(scheduler, workers) as client:
            tuned = _tune_and_run(plan, out, client, options, seconds, failures)
    else:
        tuned = _tune_and_run(plan, out, scheduler, options, seconds, failures)
    summaries = read_summaries(plan, out, tuned)
    results = analyse(plan, out, tuned, summaries)
    results["seconds"] = {"total": round(time.perf_counter() - t0, 1), "cases": seconds}
    results["cost"] = study_cost(plan, out, summaries)
    write_json(out / "scaling.json", results)
    write_report(results, out)
    plot(results, out / f"scaling.{figure_format}")
    return results, failures


def _tune_and_run(
    plan: Plan, out: Path, sched: Any, options: dict, seconds: dict, failures: list
) -> dict:
    """Tune every case on ``sched`` (:func:`tune_all`), then run every case without a current
    summary (:func:`run_case`); returns the tuned gains by case key. ``options``: ``workers``,
    ``progress`` and ``log`` of :func:`run_study`; ``seconds`` and ``failures`` are filled."""
    log = options["log"]
    with executor(sched, name=plan.name, log=log) as ex:
        tuned = tune_all(plan, out, ex, log)
    kept = 0
    # shortest first (a cost proxy): an interrupted run has finished the most cases, and
    # the long ones start where there is time for them; the results do not depend on it
    for case in sorted(plan.cases, key=lambda c: tuning_cost(c, c.iterations, True)):
        if read_summary(plan, out, case, tuned) is not None:
            kept += 1
            continue
        failed, seconds[case.key] = run_case(plan, out, case, tuned, sched, **options)
        failures.extend(failed)
    if kept:
        log(f"{plan.name}: {kept} cases read from their summaries in {out / 'cases'}")
    return tuned


def run_case(
    plan: Plan,
    out: Path,
    case: Case,
    tuned: dict,
    sched: Any,
    workers: int | None,
    progress: bool | None,
    log: Callable[[str], None],
) -> tuple[list, float]:
    """Run the sweep of ``case`` at its tuned gain into its store (resumed where tasks are
    written), and write its summary when no task failed.

    Parameters
    ----------
    plan : Plan
        The study.
    out : Path
        The output folder.
    case : Case
        The case to run.
    tuned : dict
        The tuned gains by case key (:func:`tune_all`).
    sched : Any
        Scheduler or client, as :func:`dspgd.study.sweep.run_sweep` takes it.
    workers : int or None
        Processes of the embedded Dask cluster, as :func:`run_study` takes it.
    progress : bool or None
        A progress bar, as :func:`run_study` takes it.
    log : callable
        Receives one-line messages.

    Returns
    -------
    tuple of (list, float)
        The failed tasks of the sweep, and its wall time in seconds (rounded to 0.01 s).
    """
    t = tuned[case.key]
    sweep = case_sweep(plan.base, plan.settings, case, {t["gain"]: t["value"]})
    tc = time.perf_counter()
    done = run_sweep(
        sweep,
        store_path(out, case),
        scheduler=sched,
        workers=workers,
        progress=progress,
        log=log,
    )
    seconds = round(time.perf_counter() - tc, 2)
    if done.written:
        log(
            f"{plan.name}: {case.key}: {len(done.written)} tasks written "
            f"({case.iterations} iterations, {seconds:.0f} s)"
        )
    if not done.failed:
        write_summary(
            plan,
            out,
            case,
            tuned,
            run={
                "seconds": seconds,
                "tasks_written": len(done.written),
                "tasks": len(sweep.tasks()),
            },
        )
    return done.failed, seconds
