"""Running the study: every task on the study engine (Dask, a pool or this process;
resumed from the task files), then the analysis, ``bandwidth.json``, ``BANDWIDTH.md`` and
the figure."""

from __future__ import annotations

import json
import math
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from dspgd.files import write_text
from dspgd.paper.bandwidth.analysis import analyse
from dspgd.paper.bandwidth.plan import Plan
from dspgd.paper.bandwidth.plot import plot
from dspgd.paper.bandwidth.report import basis_text, write_report
from dspgd.paper.bandwidth.store import BandwidthStudy
from dspgd.study.engine import run_study as run_engine
from dspgd.study.integrity import check_writable_folder


def _finite(value: Any) -> Any:
    """JSON without NaN or inf: those become the strings "nan", "inf", "-inf"."""
    if isinstance(value, float) and not math.isfinite(value):
        return str(value)
    if isinstance(value, dict):
        return {k: _finite(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_finite(v) for v in value]
    return value


def run_study(
    plan: Plan,
    out: str | Path,
    scheduler: Any = "local",
    workers: int | None = None,
    progress: bool | None = None,
    log: Callable[[str], None] | None = None,
    figure_format: str = "png",
) -> tuple[dict, list]:
    """Run ``plan`` into ``out`` and analyse it; returns ``(results, failures)``.

    Parameters
    ----------
    plan : Plan
        The checked study (:func:`~dspgd.paper.bandwidth.plan.load_plan`).
    out : str or Path
        The output folder: ``points/`` (one file per task), ``bandwidth.json``,
        ``BANDWIDTH.md`` and ``bandwidth.<figure_format>``.
    scheduler : str or distributed.Client, default "local"
        As :func:`dspgd.study.engine.run_study` takes it (``"none"``: in this process).
    workers : int, optional
        Processes of the embedded Dask cluster (default one per core).
    progress : bool, optional
        A progress bar (None: only when stderr is a terminal).
    log : callable, optional
        Receives one-line messages.
    figure_format : str, default "png"
        png, pdf or svg.

    Returns
    -------
    tuple of (dict, list)
        Every number of the report, and the failed tasks (a rerun retries them; the
        analysis then covers the points whose every task is done).
    """
    log = log or (lambda msg: None)
    out = Path(out)
    check_writable_folder(out, "-o")
    t0 = time.perf_counter()
    study = BandwidthStudy(plan, out, log=log)
    done = run_engine(study, scheduler=scheduler, workers=workers, progress=progress, log=log)
    if done.written:
        log(f"{plan.name}: {len(done.written)} tasks written ({done.seconds:.0f} s)")
    results = analyse(plan, out)
    total = round(time.perf_counter() - t0, 1)
    results["seconds"] = {"run": round(done.seconds, 1), "total": total, "workers": done.workers}
    write_text(out / "bandwidth.json", json.dumps(_finite(results), indent=1, sort_keys=True)
               + "\n", root=out)  # fmt: skip
    write_report(results, out)
    plot(results, out / f"bandwidth.{figure_format}")
    return results, done.failed


def log_lines(results: dict) -> list[str]:
    """One line per verdict and the best method beyond the paper, for the console."""
    lines = [
        f"{v['turbulence']} {basis_text(v)}: {v['method']} needs "
        f"{v['ratio']:.3g} x the WFC's rate: {v['verdict']}"
        for v in results["verdict"]
    ]
    if results["best_beyond"]:
        lines.append(f"best method beyond the paper at the Fig. 13 setting: "
                     f"{results['best_beyond']}")  # fmt: skip
    return lines
