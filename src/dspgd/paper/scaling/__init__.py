"""The scaling study, ``dspgd paper scaling``: the iterations K (and sensor frames) that each
screen needs to reach 80 % and 90 % of its own fitting limit, per method, against the number of
control channels, with the fit ``K = c n^alpha`` and a verdict on the paper's statement that
SPGD's convergence velocity falls as sqrt(N).

==================  ===========================================================================
module              what
==================  ===========================================================================
``plan``            the study config checked (``[scaling]``, ``[quick]``), its cases and budgets
``files``           the output folder: the stores' paths, the JSON files and their format
``tuning``          the gains re-tuned per case on held-out screens, cached in ``tuning.json``
``fits``            power-law fits, their bootstrap intervals, the verdict and its rule
``summary``         the summary cache: each finished case's per-screen K in ``cases/``
``analysis``        medians, intervals, exponents per case and method; the measured cost
``run``             running the study: tuning, one sweep per case, analysis, report, figure
``report``          the text of ``SCALING.md``
``plot``            the figure ``scaling.png``
==================  ===========================================================================

Design (the built-in config ``dspgd/configs/studies/scaling.toml`` says it key by key):

* **Cases** (:mod:`~dspgd.paper.scaling.plan`): a case is one method at one grid value: on the
  *mirror* axis an ``N x N`` mirror (``n = N^2`` channels, matched sensors) on the paper's
  screens (Noll 4-20, 1.2 rad RMS, the same at every N: only the mirror changes); on the
  *modes* axis one fixed mirror and screens of Noll modes ``4..last`` at a fixed D/r0
  (``M = last - 3`` modes, not rescaled), with the modal methods controlling those ``M``
  modes and spgd all actuators.
* **One sweep per case** (:mod:`~dspgd.paper.scaling.run`) on the study path
  (:func:`dspgd.study.sweep.run_sweep`: Dask, in process, resumable Zarr store
  ``OUT/stores/<case>.zarr``), each with its own iteration budget and its own tuned gains,
  which the store's config records.
* **Gains re-tuned per case** (:mod:`~dspgd.paper.scaling.tuning`) on held-out screens (seed
  ``experiment.seed + seed_offset``) with :func:`dspgd.control.tune_gains`, scored by the mean
  over the tuning horizon of the metric the controller sees (never the true Strehl), cached in
  ``OUT/tuning.json`` (keyed by a digest of everything the tuning depends on).
* **Levels and censoring** (:func:`first_reach`, :func:`censored_median`): K of a screen is
  the first iteration whose true Strehl reaches ``level x`` its fitting limit; a screen that
  never does within the budget is censored at the budget (K = +inf). The median over screens
  orders the censored screens above every observed K, which is exact for a median: it is
  finite when fewer than half of the screens are censored (for an even count, when the two
  middle ones are observed), and is reported as "> budget" otherwise.
* **Intervals**: percentile bootstrap over screens (the same resampled screens at every grid
  value: common random numbers), lower and upper 2.5 % order statistics (no interpolation, so
  a censored bound stays "> budget").
* **Exponent** (:func:`fit_exponent`): least squares of ``log K`` on ``log n`` over the grid
  values whose median is finite; its interval from the same bootstrap (replicates in which a
  used median is censored are left out and counted).
* **Verdict** (:func:`verdict`): the rule (:data:`VERDICT_RULE`) is written into the report
  with the numbers.

Outputs in ``OUT``: ``stores/`` (one Zarr store per case), ``tuning.json``, ``cases/`` (one
summary per finished case), ``scaling.json`` (every number of the report), ``SCALING.md`` and
``scaling.png``.
"""

from __future__ import annotations

from dspgd.paper.censored import bootstrap_indices, censored_median, first_reach, interval
from dspgd.paper.scaling.analysis import analyse, study_cost
from dspgd.paper.scaling.files import FORMAT, store_path
from dspgd.paper.scaling.fits import (
    VERDICT_RULE,
    Fit,
    fit_exponent,
    fit_with_interval,
    held_gain_fits,
    verdict,
)
from dspgd.paper.scaling.plan import (
    MODAL,
    X0,
    Case,
    Plan,
    budget,
    case_raw,
    case_sweep,
    load_plan,
    study_path,
)
from dspgd.paper.scaling.plot import plot
from dspgd.paper.scaling.report import report_text, write_report
from dspgd.paper.scaling.run import run_case, run_study
from dspgd.paper.scaling.summary import (
    read_summaries,
    read_summary,
    summarize,
    summary_identity,
    summary_path,
    write_summary,
)
from dspgd.paper.scaling.tuning import (
    EVALUATION_WEIGHT,
    STEP_WEIGHT,
    best_gain,
    extended_tuning,
    next_gain,
    tune_all,
    tune_task,
    tuned_gain_name,
    tuning_cost,
    tuning_grid,
    tuning_identity,
)

__all__ = [
    "EVALUATION_WEIGHT",
    "FORMAT",
    "MODAL",
    "STEP_WEIGHT",
    "VERDICT_RULE",
    "X0",
    "Case",
    "Fit",
    "Plan",
    "analyse",
    "best_gain",
    "bootstrap_indices",
    "budget",
    "case_raw",
    "case_sweep",
    "censored_median",
    "extended_tuning",
    "first_reach",
    "fit_exponent",
    "fit_with_interval",
    "held_gain_fits",
    "interval",
    "load_plan",
    "next_gain",
    "plot",
    "read_summaries",
    "read_summary",
    "report_text",
    "run_case",
    "run_study",
    "store_path",
    "study_cost",
    "study_path",
    "summarize",
    "summary_identity",
    "summary_path",
    "tune_all",
    "tune_task",
    "tuned_gain_name",
    "tuning_cost",
    "tuning_grid",
    "tuning_identity",
    "verdict",
    "write_report",
    "write_summary",
]
