"""The summary cache: each finished case's per-screen numbers in ``OUT/cases/<case>.json``.

A summary (:func:`summarize`) holds what the analysis needs of a case's store: the true
Strehl at the first and last iteration, the fitting limit, and per level the first iteration
whose true Strehl reaches ``level x`` the screen's fitting limit (:func:`first_reach`; None:
censored at the budget) with the frames consumed up to it. It carries the case's identity
(:func:`summary_identity`) and a checksum, so a finished study is reanalysed without its
stores, and a stale or tampered summary is recomputed.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np

from dspgd.config.points import digest, numbers_config
from dspgd.paper.censored import first_reach
from dspgd.paper.scaling.files import FORMAT, read_json, store_path, write_json
from dspgd.paper.scaling.plan import Case, Plan, case_sweep
from dspgd.study.zarr_store import METHOD_DIM, open_store, realization_mask


def case_arrays(path: Path) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(strehl (R, I+1), fitting limit (R,), frames (I+1,))`` of a one-method store, only
    the realizations written."""
    ds = open_store(path)
    try:
        mask = np.asarray(realization_mask(ds).isel({METHOD_DIM: 0}).values, dtype=bool)
        s = np.asarray(ds["strehl"].isel({METHOD_DIM: 0}).values)[mask]
        fl = np.asarray(ds["fitting_limit"].isel({METHOD_DIM: 0}).values)[mask]
        frames = np.asarray(ds["frames"].isel({METHOD_DIM: 0}).values)
    finally:
        ds.close()
    return s, fl, frames


def summarize(
    strehl: np.ndarray, fl: np.ndarray, frames: np.ndarray, levels: Sequence[float]
) -> dict:
    """The numbers of one case that the report needs, per screen: the true Strehl at the
    first and last iteration, the fitting limit, and per level the first iteration reaching
    ``level x`` the fitting limit and the frames consumed up to it (None: censored).

    Parameters
    ----------
    strehl : ndarray, shape (R, I+1)
        True Strehl per screen and iteration (NaN where not evaluated).
    fl : ndarray, shape (R,)
        Fitting limit (Strehl) of each screen.
    frames : ndarray, shape (I+1,)
        Sensor frames consumed up to each iteration, calibration included.
    levels : sequence of float
        Fractions of the fitting limit.

    Returns
    -------
    dict
        JSON-ready: ``screens``, ``dtype`` (of the Strehl values), ``strehl_start`` and
        ``strehl_final`` (R,), ``fitting_limit`` (R,) with ``fitting_limit_dtype``,
        ``frames_budget``, and ``levels[f"{level:g}"]`` with ``iterations`` and ``frames``
        (R,) (None where censored). Floats are exact (JSON keeps every float64 bit), so a
        report from summaries equals one from the stores.
    """
    doc: dict = {
        "screens": int(len(strehl)),
        "dtype": str(strehl.dtype),
        "strehl_start": [float(v) for v in strehl[:, 0]],
        "strehl_final": [float(v) for v in strehl[:, -1]],
        "fitting_limit": [float(v) for v in fl],
        "fitting_limit_dtype": str(fl.dtype),
        "frames_budget": int(frames[-1]),
        "levels": {},
    }
    for level in levels:
        k = first_reach(strehl, level * fl)
        fr = np.where(np.isfinite(k), frames[np.minimum(k, len(frames) - 1).astype(int)], np.inf)
        doc["levels"][f"{level:g}"] = {
            "iterations": [None if np.isinf(v) else int(v) for v in k],
            "frames": [None if np.isinf(v) else int(v) for v in fr],
        }
    return doc


def per_screen_k(values: Sequence[int | None]) -> np.ndarray:
    """A summary's per-screen K (None: censored) as floats, +inf where censored."""
    return np.array([np.inf if v is None else float(v) for v in values])


def summary_path(out: Path, case: Case) -> Path:
    """The summary of ``case`` under ``out`` (``cases/<case>.json``)."""
    return out / "cases" / f"{case.key}.json"


def summary_identity(plan: Plan, case: Case, tuned: dict) -> str:
    """Digest of everything the summary of ``case`` depends on: its sweep's numbers (tuned
    gain, budget, diagnostics rate, seed, screens) and the levels."""
    t = tuned[case.key]
    point = case_sweep(plan.base, plan.settings, case, {t["gain"]: t["value"]}).points[0]
    return digest(
        {
            "format": FORMAT,
            "method": case.method,
            "config": numbers_config(case.method, point.config),
            "realizations": plan.realizations,
            "levels": [float(v) for v in plan.settings["levels"]],
        }
    )


def _checksum(doc: dict) -> str:
    return digest({k: v for k, v in doc.items() if k != "checksum"})


def write_summary(plan: Plan, out: Path, case: Case, tuned: dict, run: dict) -> dict | None:
    """Summarize the store of ``case`` into ``out/cases/<case>.json`` (atomically, with its
    identity and a checksum) when every screen is in it; ``run`` (seconds, tasks written)
    is recorded beside the numbers. Returns the summary, or None (store incomplete)."""
    strehl, fl, frames = case_arrays(store_path(out, case))
    if len(strehl) != plan.realizations:
        return None
    doc = summarize(strehl, fl, frames, plan.settings["levels"])
    doc |= {
        "format": FORMAT,
        "case": case.key,
        "identity": summary_identity(plan, case, tuned),
        "run": run,
    }
    doc["checksum"] = _checksum(doc)
    path = summary_path(out, case)
    path.parent.mkdir(parents=True, exist_ok=True)
    write_json(path, doc)
    return doc


def read_summary(plan: Plan, out: Path, case: Case, tuned: dict) -> dict | None:
    """The summary of ``case`` when it is intact (checksum) and of this case (identity),
    else None: the case is then computed, or resumed from its store."""
    doc = read_json(summary_path(out, case))
    if not doc or doc.get("checksum") != _checksum(doc):
        return None
    if doc.get("identity") != summary_identity(plan, case, tuned):
        return None
    return doc


def read_summaries(plan: Plan, out: Path, tuned: dict) -> dict[str, dict]:
    """The intact, current summary of every case that has one (:func:`read_summary`), by
    case key: read once per run, for :func:`analyse` and :func:`study_cost`."""
    found = {c.key: read_summary(plan, out, c, tuned) for c in plan.cases}
    return {k: v for k, v in found.items() if v is not None}
