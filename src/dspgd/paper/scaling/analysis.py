"""The analysis of a finished study: per case and level the median K with its interval, per
method the fitted exponent and the verdict, and the measured cost.

K of a screen is the first iteration whose true Strehl reaches ``level x`` its fitting limit;
a screen that never does within the budget is censored at the budget (K = +inf). The median
over screens (:func:`~dspgd.paper.censored.censored_median`) orders the censored screens above
every observed K, which is exact for a median: it is finite when fewer than half of the
screens are censored, and reads "> budget" otherwise. Its interval is the percentile
bootstrap over screens, lower and upper 2.5 % order statistics (no interpolation, so a
censored bound stays "> budget").
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from dspgd.config.build import system_from
from dspgd.methods import build_plant
from dspgd.paper.censored import bootstrap_indices, censored_median, interval
from dspgd.paper.scaling.files import FORMAT, read_json, store_path
from dspgd.paper.scaling.fits import VERDICT_RULE, Fit, fit_with_interval, held_gain_fits, verdict
from dspgd.paper.scaling.plan import MODAL, Case, Plan, case_sweep
from dspgd.paper.scaling.summary import case_arrays, per_screen_k, summarize
from dspgd.plant.aberrations import StaticAberration

#: Per-screen K of one case at one level: ``(iterations (R,), frames (R,), every screen in)``
#: (``inf``: censored).
PerScreen = tuple[np.ndarray, np.ndarray, bool]


def study_cost(plan: Plan, out: Path, summaries: dict[str, dict]) -> dict:
    """The measured wall time of the whole study, over every run that computed part of it:
    the tuning runs (``tuning.json``) and the sweep of each case in the run that finished it
    (its summary in ``summaries``, from :func:`read_summaries`). ``partial``: cases whose
    sweep was finished from tasks written by an earlier run, whose earlier part is not
    counted; ``not_timed``: cases without a summary that records its run."""
    runs = read_json(out / "tuning.json").get("runs", [])
    sweeps, partial, missing = 0.0, [], []
    for case in plan.cases:
        run = summaries.get(case.key, {}).get("run", {})
        if "seconds" not in run:
            missing.append(case.key)
            continue
        sweeps += float(run["seconds"])
        if run.get("tasks_written", 0) < run.get("tasks", 0):
            partial.append(case.key)
    tuning = sum(float(r.get("seconds", 0.0)) for r in runs)
    return {
        "tuning_seconds": round(tuning, 1),
        "tuning_runs": len(runs),
        "sweep_seconds": round(sweeps, 1),
        "total_seconds": round(tuning + sweeps, 1),
        "partial": partial,
        "not_timed": missing,
    }


def _channels(plan: Plan, case: Case, tuned: dict) -> int:
    """The control channels of ``case``: M modes for a modal method on the modes axis, else
    the plant's command count (from the tuning, or from a plant built on a flat screen)."""
    if case.axis == "modes" and case.method in MODAL:
        return int(case.modes)
    if "commands" in tuned:
        return int(tuned["commands"])
    system = system_from(case_sweep(plan.base, plan.settings, case, {}).points[0].config)
    flat = np.zeros((1, system.n_pix, system.n_pix), dtype=np.float32)
    return int(build_plant(case.method, StaticAberration(flat), system).n_commands)


def _fit_row(f: Fit) -> dict:
    """The numbers of a fit as ``scaling.json`` holds them."""
    return {"alpha": f.alpha, "alpha_ci": [f.low, f.high], "used": f.used, "dropped": f.dropped}


def analyse(plan: Plan, out: Path, tuned: dict, summaries: dict | None = None) -> dict:
    """Per case and level the median iterations and frames with their bootstrap intervals
    and censored counts; per axis, method and level the fitted exponent and the verdict.

    Parameters
    ----------
    plan : Plan
        The study.
    out : Path
        The output folder (the stores of the cases without a summary are read there).
    tuned : dict
        The tuned gains by case key (:func:`~dspgd.paper.scaling.tuning.tune_all`).
    summaries : dict, optional
        The current case summaries by case key
        (:func:`~dspgd.paper.scaling.summary.read_summaries`).

    Returns
    -------
    dict
        The JSON-ready document of ``scaling.json`` (without its timing fields).
    """
    s = plan.settings
    n = plan.realizations
    idx = bootstrap_indices(n, s["bootstrap"], s["bootstrap_seed"])
    cases, per_k, channels = [], {}, {}
    for case in plan.cases:
        summ = (summaries or {}).get(case.key) or summarize(
            *case_arrays(store_path(out, case)), s["levels"]
        )
        channels[case.key] = _channels(plan, case, tuned[case.key])
        row, at = case_row(case, tuned[case.key], summ, channels[case.key], s["levels"], n, idx)
        per_k |= {(case.key, level): v for level, v in at.items()}
        cases.append(row)
    fits, held = axis_fits(plan, tuned, per_k, channels, idx)
    return {
        "format": FORMAT,
        "study": plan.name,
        "quick": plan.quick,
        "seed": plan.seed,
        "tuning_seed": plan.seed + s["tuning"]["seed_offset"],
        "screens": n,
        "pupil_n_pix": int(plan.base.get("pupil", {}).get("n_pix", 128)),
        "levels": s["levels"],
        "bootstrap": s["bootstrap"],
        "cases": cases,
        "fits": fits,
        "held_gain_fits": held,
        "skipped": [list(v) for v in plan.skipped],
        "rule": VERDICT_RULE,
    }


def case_row(
    case: Case,
    tuned: dict,
    summ: dict,
    channels: int,
    levels: list[float],
    screens: int,
    idx: np.ndarray,
) -> tuple[dict, dict[float, PerScreen]]:
    """The row of ``case`` in ``scaling.json`` and its per-screen K per level.

    Parameters
    ----------
    case : Case
        The case.
    tuned : dict
        Its tuning record (``gain``, ``value``, ``values``, ``scores``, ``edge``, ...).
    summ : dict
        Its summary (:func:`~dspgd.paper.scaling.summary.summarize`).
    channels : int
        Its control channels (:func:`_channels`).
    levels : list of float
        The fractions of the fitting limit (``scaling.levels``).
    screens : int
        The screens of the study; a summary with fewer gets no bootstrap interval.
    idx : numpy.ndarray, shape (replicates, screens)
        The bootstrap's resampled screen indices.

    Returns
    -------
    tuple of (dict, dict)
        The row, and per level ``(iterations (R,), frames (R,), complete)`` (:data:`PerScreen`).
    """
    strehl_start, strehl_final = (
        np.asarray(summ[k], dtype=summ["dtype"]) for k in ("strehl_start", "strehl_final")
    )
    fl = np.asarray(summ["fitting_limit"], dtype=summ["fitting_limit_dtype"])
    row = {
        "key": case.key,
        "axis": case.axis,
        "method": case.method,
        "x": case.x,
        "n_actuators": case.n_actuators,
        "modes": case.modes,
        "channels": channels,
        "budget": case.iterations,
        "every": case.every,
        "screens": int(summ["screens"]),
        "gain": {tuned["gain"]: tuned["value"]},
        "gain_grid": tuned["values"],
        "gain_scores": tuned["scores"],
        "gain_at_grid_edge": tuned["edge"],
        "gain_grid_extended": tuned.get("extended", []),
        "strehl_start": float(np.mean(strehl_start)),
        "strehl_final": float(np.mean(strehl_final)),
        "fitting_limit": float(np.mean(fl)),
        "frames_budget": int(summ["frames_budget"]),
        "levels": {},
    }
    complete = summ["screens"] == screens
    per_k: dict[float, PerScreen] = {}
    for level in levels:
        k, fr = (per_screen_k(summ["levels"][f"{level:g}"][q]) for q in ("iterations", "frames"))
        per_k[level] = (k, fr, complete)
        row["levels"][f"{level:g}"] = level_row(k, fr, idx if complete else None)
    return row, per_k


def level_row(k: np.ndarray, frames: np.ndarray, idx: np.ndarray | None) -> dict:
    """The numbers of one case at one level: the median iterations and frames over screens,
    their bootstrap 95 % intervals, and the censored count.

    Parameters
    ----------
    k, frames : numpy.ndarray, shape (R,)
        Per-screen iterations and frames to the level (``inf``: censored).
    idx : numpy.ndarray, shape (replicates, R), or None
        The bootstrap's resampled screen indices; None (a case missing screens): the
        intervals are ``[nan, nan]``.

    Returns
    -------
    dict
        ``iterations``, ``iterations_ci``, ``frames``, ``frames_ci`` and ``censored``.
    """
    med = float(censored_median(k))
    boot = censored_median(k[idx]) if idx is not None else np.array([np.nan])
    fmed = float(censored_median(frames))
    fboot = censored_median(frames[idx]) if idx is not None else np.array([np.nan])
    return {
        "iterations": med,
        "iterations_ci": interval(boot),
        "frames": fmed,
        "frames_ci": interval(fboot),
        "censored": int(np.isinf(k).sum()),
    }


def axis_fits(
    plan: Plan,
    tuned: dict,
    per_k: dict[tuple[str, float], PerScreen],
    channels: dict[str, int],
    idx: np.ndarray,
) -> tuple[list[dict], list[dict]]:
    """Per axis, method and level the fit of ``median K = c x^alpha`` with its interval (and,
    on the mirror axis, the verdict), and the fits at a held gain
    (:func:`~dspgd.paper.scaling.fits.held_gain_fits`).

    Parameters
    ----------
    plan : Plan
        The study.
    tuned : dict
        The tuned gains by case key.
    per_k : dict
        Per ``(case key, level)`` the per-screen K (:data:`PerScreen`).
    channels : dict
        The control channels of each case (the x of the mirror axis; M on the modes axis).
    idx : numpy.ndarray, shape (replicates, R)
        The bootstrap's resampled screen indices (not used where a case misses screens).

    Returns
    -------
    tuple of (list of dict, list of dict)
        The rows of ``fits`` and of ``held_gain_fits`` in ``scaling.json``.
    """
    fits, held = [], []
    for axis in ("mirror", "modes"):
        methods = list(dict.fromkeys(c.method for c in plan.cases if c.axis == axis))
        for method in methods:
            mine = [c for c in plan.cases if c.axis == axis and c.method == method]
            xs = [channels[c.key] if axis == "mirror" else c.x for c in mine]
            for level in plan.settings["levels"]:
                ks = [per_k[c.key, level][0] for c in mine]
                ok = all(per_k[c.key, level][2] for c in mine)
                where = {"axis": axis, "method": method, "level": level}
                f = fit_with_interval(xs, ks, idx if ok else None)
                fits.append(
                    where
                    | _fit_row(f)
                    | {
                        "x": "channels n (commands)" if axis == "mirror" else "modes M",
                        "c": f.c,
                        "alpha_across": 2 * f.alpha if axis == "mirror" else None,
                        "verdict": verdict(f) if axis == "mirror" else None,
                    }
                )
                name = tuned[mine[0].key]["gain"]
                gains = [tuned[c.key]["value"] for c in mine]
                for gain, h in held_gain_fits(xs, gains, ks, idx if ok else None):
                    held.append(where | {"gain": {name: gain}} | _fit_row(h))
    return fits, held
