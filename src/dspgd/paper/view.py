"""Summaries of a results Dataset for the report: mean curves over realizations, the Strehl
at an iteration, convergence, fitting limits, frames and the 2 pi steps of a point.

"Converged at iteration k" means the mean curve first reaches 95 % of its total gain
(``S0 + 0.95 (S_end - S0)``).
"""

from __future__ import annotations

import warnings

import numpy as np
import xarray as xr

from dspgd.loop import diagnosed_iterations
from dspgd.study.experiment import has_steps


class View:
    """Summaries of a results Dataset (means over realizations)."""

    def __init__(self, ds: xr.Dataset) -> None:
        self.ds = ds
        self.methods = [str(m) for m in ds["method_name"].values]
        self.labels = [str(c) for c in ds.configuration.values]
        self.iterations = ds.sizes["iteration"] - 1
        self.realizations = ds.sizes["realization"]
        #: ``[diagnostics] every`` of the run and the iterations it evaluated (dspgd.loop)
        self.every = int(ds.attrs.get("diagnostics_every", 1))
        self.evaluated = diagnosed_iterations(self.iterations, self.every)

    def has(self, *methods: str) -> bool:
        return all(m in self.methods for m in methods)

    def _sel(self, method: str, conf: int | str = 0) -> dict:
        j = conf if isinstance(conf, int) else self.labels.index(conf)
        return {"method_name": self.methods.index(method), "configuration": j}

    def curve(self, method: str, conf: int | str = 0, q: str = "strehl") -> np.ndarray:
        with warnings.catch_warnings():  # eta is NaN at iteration 0 and without perturbation
            warnings.simplefilter("ignore", RuntimeWarning)
            return np.nanmean(self.ds[q].isel(self._sel(method, conf)).values, axis=0)

    def at(self, method: str, k: int, conf: int | str = 0) -> float:
        """Mean Strehl at iteration ``k`` (the last one if beyond), or, with diagnostics every
        k > 1 iterations, at the last evaluated iteration up to it."""
        k = int(np.flatnonzero(self.evaluated[: min(k, self.iterations) + 1])[-1])
        return float(self.curve(method, conf)[k])

    def final(self, method: str, conf: int | str = 0) -> float:
        return float(self.curve(method, conf)[-1])

    def plateau(self, method: str, conf: int | str = 0) -> float:
        """Mean over the last fifth of the iterations (dynamic runs fluctuate)."""
        c = self.curve(method, conf)
        return float(np.nanmean(c[-max(1, self.iterations // 5) :]))  # NaN: not evaluated

    def converged(self, method: str, conf: int | str = 0, level: float | None = None) -> int | None:
        """First iteration reaching 95 % of the gain to the end (or to ``level``); None if the
        curve never gets there (or gains nothing)."""
        c = self.curve(method, conf)
        end = c[-1] if level is None else level
        if level is None and end <= c[0]:
            return None
        target = c[0] + 0.95 * (end - c[0]) if level is None else level
        hit = np.flatnonzero(c >= target)
        return int(hit[0]) if hit.size else None

    def limit(self, method: str, conf: int | str = 0) -> float:
        """Mean fitting limit (NaN for dynamic turbulence)."""
        lim = self.ds["fitting_limit"].isel(self._sel(method, conf)).values
        return float(lim.mean())

    def peak_rss(self, method: str, conf: int | str = 0) -> float:
        """Peak resident memory of the process that ran a point.

        Parameters
        ----------
        method : str
            Method name.
        conf : int or str, default 0
            Configuration index or label.

        Returns
        -------
        float
            Bytes; NaN where not recorded (results written before it was).
        """
        if "peak_rss" not in self.ds:
            return float("nan")
        return float(self.ds["peak_rss"].isel(self._sel(method, conf)).values)

    def limit_now(self, method: str, conf: int | str = 0) -> np.ndarray:
        """Mean instantaneous fitting limit per iteration (NaN for results written before the
        quantity existed)."""
        if "fitting_limit_now" not in self.ds:
            return np.full(self.iterations + 1, np.nan)
        return self.curve(method, conf, q="fitting_limit_now")

    def gap(self, method: str, conf: int | str = 0) -> tuple[float, float, float]:
        """``(final mean true Strehl, final mean instantaneous fitting limit, their gap)``."""
        final, lim = self.final(method, conf), float(self.limit_now(method, conf)[-1])
        return final, lim, lim - final

    def frames_per_iteration(self, method: str, conf: int | str = 0) -> float:
        f = self.ds["frames"].isel(self._sel(method, conf)).values
        return float((f[-1] - f[0]) / max(1, self.iterations))

    def step_fraction(self, method: str, conf: int | str = 0) -> float:
        """Fraction of realizations whose final residual holds 2 pi steps."""
        s = self._sel(method, conf)
        wrapped = self.ds["final_wrapped_rms"].isel(s).values
        steps = self.ds["final_step_fraction"].isel(s).values
        return float(np.mean(has_steps(wrapped, steps)))
