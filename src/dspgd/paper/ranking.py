"""The ranking of the ``beyond`` experiment: how fast each method gets near the fitting limit.

Per method and configuration, from a results file:

* **time to reach** a fraction ``level`` (80 %, 90 %) of the fitting limit, per realization:
  the first iteration ``i`` with ``strehl[r, i] >= level * fitting_limit_now[r, i]`` (the
  instantaneous fitting limit: the static one for a frozen screen, the current screen's for
  dynamic turbulence), in iterations and in sensor frames (``frames[i]``, calibration
  included). A realization that never gets there within the run is *censored*: its time is
  taken as infinite, so it sits above every reached one;
* the **median** over realizations (:func:`~dspgd.paper.censored.censored_median`, the
  same values as ``numpy.median``; with a censored realization in the
  middle it is infinite: "not reached", i.e. over half the screens need more than the run),
  with a **bootstrap 95 % interval**: :data:`BOOTSTRAP` resamples of the realizations with
  replacement (generator ``numpy.random.default_rng(BOOTSTRAP_SEED)``), the median of each,
  and their 2.5 % (``method="lower"``) and 97.5 % (``method="higher"``) percentiles (no
  interpolation, so an infinite median stays infinite);
* the **mean true Strehl at a common frame budget**: the budget is the smallest final frame
  count of all methods of the configuration; each method's Strehl is taken at its last
  iteration within it (NaN if even its iteration 0 needs more, e.g. a calibration longer
  than the budget).

Methods are ranked by frames, the fair axis (methods spend 1, 2 or 2 M + 1 frames per
iteration): by the median frames to 90 %, then to 80 %, then by the Strehl at the budget.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import xarray as xr

from dspgd.paper.censored import bootstrap_indices, censored_median, first_reach, interval
from dspgd.paper.view import md_cell

#: Fractions of the fitting limit the ranking times.
LEVELS = (0.8, 0.9)
#: Bootstrap resamples of the median's interval, and the seed of their generator.
BOOTSTRAP = 2000
BOOTSTRAP_SEED = 0


def median_interval(values: np.ndarray) -> tuple[float, float, float]:
    """Median of ``values`` ``(R,)`` (``inf`` = censored) and its bootstrap 95 % interval
    (see the module docstring): ``(median, low, high)``."""
    v = np.asarray(values, dtype=np.float64)
    meds = censored_median(v[bootstrap_indices(v.size, BOOTSTRAP, BOOTSTRAP_SEED)])
    return (float(censored_median(v)), *interval(meds))


@dataclass(frozen=True)
class Row:
    """One method in one configuration of the ranking (times as ``(median, low, high)``)."""

    method: str
    configuration: str
    iterations: dict[float, tuple[float, float, float]]
    frames: dict[float, tuple[float, float, float]]
    reached: dict[float, int]
    realizations: int
    limit: float
    budget: int
    strehl_at_budget: float
    final: float

    def key(self) -> tuple:
        """Sort key: frames to 90 %, to 80 % (lower first), Strehl at the budget (higher)."""
        s = self.strehl_at_budget
        return (
            *(self.frames[lvl][0] for lvl in sorted(LEVELS, reverse=True)),
            -(s if math.isfinite(s) else -np.inf),
        )


def _limit(ds: xr.Dataset, sel: dict) -> np.ndarray:
    if "fitting_limit_now" in ds:
        return ds["fitting_limit_now"].isel(sel).values
    return ds["fitting_limit"].isel(sel).values  # results written before the quantity


def ranking(ds: xr.Dataset, configuration: int) -> list[Row]:
    """The rows of configuration index ``configuration`` of the results ``ds``, ranked."""
    methods = [str(m) for m in ds["method_name"].values]
    label = str(ds["configuration"].values[configuration])
    last = {
        m: int(ds["frames"].isel(method_name=i, configuration=configuration).values[-1])
        for i, m in enumerate(methods)
    }
    budget = min(last.values())
    rows = []
    for i, m in enumerate(methods):
        sel = {"method_name": i, "configuration": configuration}
        strehl = ds["strehl"].isel(sel).values
        limit = _limit(ds, sel)
        frames = ds["frames"].isel(sel).values.astype(np.float64)
        its, frs, reached = {}, {}, {}
        for lvl in LEVELS:
            k = first_reach(strehl, lvl * np.asarray(limit, dtype=np.float64))
            ok = np.isfinite(k)
            f = np.full(k.shape, np.inf)
            f[ok] = frames[k[ok].astype(int)]
            its[lvl], frs[lvl] = median_interval(k), median_interval(f)
            reached[lvl] = int(ok.sum())
        within = np.flatnonzero(frames <= budget)
        at = float(strehl[:, within[-1]].mean()) if within.size else math.nan
        rows.append(Row(
            m, label, its, frs, reached, strehl.shape[0], float(np.nanmean(limit)), budget,
            at, float(strehl[:, -1].mean()),
        ))  # fmt: skip
    return sorted(rows, key=Row.key)


def _fmt(t: tuple[float, float, float]) -> str:
    med, low, high = t
    if not math.isfinite(med):
        return "not reached"

    def one(x: float) -> str:
        return f"{x:.0f}" if math.isfinite(x) else "not reached"

    return f"{one(med)} [{one(low)}, {one(high)}]"


def ranking_lines(ds: xr.Dataset, configuration: int) -> list[str]:
    """The Markdown ranking table of one configuration (see the module docstring)."""
    rows = ranking(ds, configuration)
    budget = rows[0].budget if rows else 0
    lvl = sorted(LEVELS)
    head = " | ".join(f"{u} to {100 * x:.0f} %" for x in lvl for u in ("frames", "iterations"))
    lines = [
        f"| rank | method | {head} | reached {'/'.join(f'{100 * x:.0f}' for x in lvl)} % | "
        f"mean limit | S at {budget} frames | final S |",
        "|" + "---|" * (6 + 2 * len(lvl)),
    ]
    for k, r in enumerate(rows, 1):
        cells = " | ".join(f"{_fmt(r.frames[x])} | {_fmt(r.iterations[x])}" for x in lvl)
        counts = "/".join(f"{r.reached[x]}" for x in lvl)
        s = "-" if not math.isfinite(r.strehl_at_budget) else f"{r.strehl_at_budget:.3f}"
        lines.append(
            f"| {k} | {md_cell(r.method)} | {cells} | {counts} of {r.realizations} | "
            f"{r.limit:.3f} | {s} | {r.final:.3f} |"
        )
    return lines
