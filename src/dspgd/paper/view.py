"""Summaries of a results Dataset for the report: mean curves over realizations, the Strehl
at an iteration, convergence, fitting limits, frames and the 2 pi steps of a point.

"Converged at iteration k" means the mean curve first reaches 95 % of its total gain
(``S0 + 0.95 (S_end - S0)``). :func:`md_cell` makes any text one cell of a Markdown table.
"""

from __future__ import annotations

import re
import unicodedata
import warnings

import numpy as np
import xarray as xr

from dspgd.config.io import parse_config
from dspgd.config.schema import point_config
from dspgd.loop import diagnosed_iterations
from dspgd.study.experiment import has_steps

#: Unicode categories that end a Markdown line or table row: controls, line and paragraph
#: separators.
_BREAKS = ("Cc", "Zl", "Zp")
#: A ``|`` and the backslashes right before it.
_PIPE = re.compile(r"(\\*)\|")


def md_line(text: object) -> str:
    """``text`` on one line (a heading, a bold label): line breaks, line and paragraph
    separators and every other control character replaced by a space."""
    return "".join(" " if unicodedata.category(ch) in _BREAKS else ch for ch in str(text))


def md_cell(text: object) -> str:
    """``text`` as one cell of a Markdown table: on one line (:func:`md_line`) with every
    ``|`` escaped (``\\|``; backslashes right before it doubled, so that they stay text),
    so that no label, title or method name splits a cell or ends a row.

    Parameters
    ----------
    text : object
        The cell's content (``str()`` of it).

    Returns
    -------
    str
        One line without an unescaped ``|``.
    """
    return _PIPE.sub(lambda m: 2 * m.group(1) + "\\|", md_line(text))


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
        self._config: dict | None = None  # the resolved config, parsed when first needed

    def mirror(self, method: str, conf: int | str = 0) -> str:
        """The mirror the method drives in a configuration, from the actuator positions of
        its results and the point's config: ``"N x N"`` (``mirror.n_actuators`` across, the
        actuators on the centres of an N x N grid), ``"N+1 x N+1 Fried"`` (the actuators on
        its corners, pitch D / N, e.g. the Shack-Hartmann methods with
        ``sensor.geometry = "fried"`` and the WFC baseline), ``"K actuators"`` for another
        layout, ``"-"`` for results without actuator positions or config."""
        if "actuator_x" not in self.ds or "config" not in self.ds.attrs:
            return "-"
        x = np.asarray(self.ds["actuator_x"].isel(self._sel(method, conf)).values, float)
        x = x[np.isfinite(x)]  # the padding past this mirror's actuators is NaN
        side = int(round(np.sqrt(x.size)))
        if side < 2 or side * side != x.size:
            return f"{x.size} actuators"
        if self._config is None:
            self._config = parse_config(self.ds.attrs["config"])
        j = conf if isinstance(conf, int) else self.labels.index(conf)
        point = point_config(self._config, method, j)
        n, diameter = point["mirror"]["n_actuators"], point["pupil"]["diameter"]
        span = float(x.max() - x.min())
        if side == n + 1 and abs(span - diameter) <= 1e-6 * diameter:
            return f"{side} x {side} Fried"
        return f"{side} x {side}"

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


def bandwidth_rows(v: View, frame_rate: float) -> list[dict]:
    """§5.2's bandwidth estimate per method: loop frames until converged at ``frame_rate``
    (a calibration, e.g. the WFC's interaction matrix, is listed apart: it is done once).

    Parameters
    ----------
    v : View
        The results.
    frame_rate : float
        Sensor frames per second (Hz).

    Returns
    -------
    list of dict
        Per method: ``method``, ``iterations`` (to converge, None if never),
        ``frames_per_iteration``, ``calibration`` (frames before iteration 1), ``frames``
        (loop frames to converge), ``final`` (Strehl), ``time_ms`` and ``bandwidth_hz``
        (None where it did not converge).
    """
    rows = []
    for m in v.methods:
        k = v.converged(m)
        fpi = v.frames_per_iteration(m)
        f0 = float(v.ds["frames"].isel(v._sel(m)).values[0])
        frames = None if k is None else k * fpi
        rows.append({
            "method": m, "iterations": k, "frames_per_iteration": fpi, "calibration": f0,
            "frames": frames, "final": v.final(m),
            "time_ms": None if frames is None else 1e3 * frames / frame_rate,
            "bandwidth_hz": None if not frames else frame_rate / frames,
        })  # fmt: skip
    return rows
