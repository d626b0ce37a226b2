"""Reach times and their censored statistics, shared by the ``scaling`` study and the
``beyond`` ranking.

* :func:`first_reach` -- the first iteration at which a Strehl curve reaches its target;
  ``inf`` when it never does within the run (right-censored at the budget).
* :func:`censored_median` -- the median with censored values ordered above every observed
  one: finite when its middle order statistic(s) are observed, ``inf`` ("> budget",
  "not reached") otherwise. The same values as ``numpy.median`` on such data.
* :func:`bootstrap_indices` and :func:`interval` -- resampled realization indices (with
  replacement, ``numpy.random.default_rng(seed)``) and the percentile interval of bootstrap
  values without interpolation (the lower and upper order statistics), so an infinite
  median stays infinite.
"""

from __future__ import annotations

import math

import numpy as np


def first_reach(strehl: np.ndarray, target: np.ndarray) -> np.ndarray:
    """First iteration at which each curve reaches its target.

    Parameters
    ----------
    strehl : numpy.ndarray, shape (R, I + 1)
        True Strehl per realization, iteration 0 the initial state.
    target : numpy.ndarray, shape (R,) or (R, I + 1)
        The level per realization (e.g. 0.8 x its fitting limit), or per realization and
        iteration (e.g. 0.8 x the instantaneous fitting limit of a dynamic screen).

    Returns
    -------
    numpy.ndarray, shape (R,), float64
        The iteration index, ``inf`` where the curve never reaches it (censored at the
        budget ``I``).
    """
    s = np.asarray(strehl, dtype=np.float64)
    t = np.asarray(target, dtype=np.float64)
    if t.ndim == 1:
        t = t[:, None]
    with np.errstate(invalid="ignore"):  # a NaN target (no limit) is never reached
        hit = s >= t
    k = np.argmax(hit, axis=1).astype(np.float64)
    k[~hit.any(axis=1)] = np.inf
    return k


def censored_median(k: np.ndarray, axis: int = -1) -> np.ndarray:
    """Median with censored values (``inf``) ordered above every observed one.

    Exact for right-censored data: the median is finite when its middle order statistic(s)
    are observed (fewer than half the values censored; for an even count both middle ones
    observed) and ``inf`` ("> budget") otherwise.

    Parameters
    ----------
    k : numpy.ndarray
        Values, ``inf`` where censored.
    axis : int, default -1
        The axis of the realizations.

    Returns
    -------
    numpy.ndarray, float64
        The medians (``k``'s shape without ``axis``).
    """
    k = np.sort(np.asarray(k, dtype=float), axis=axis)
    n = k.shape[axis]
    lo = np.take(k, (n - 1) // 2, axis=axis)
    hi = np.take(k, n // 2, axis=axis)
    with np.errstate(invalid="ignore"):
        return np.where(np.isinf(lo) | np.isinf(hi), np.inf, 0.5 * (lo + hi))


def bootstrap_indices(n: int, replicates: int, seed: int) -> np.ndarray:
    """Resampled realization indices, with replacement.

    Parameters
    ----------
    n : int
        Realizations.
    replicates : int
        Bootstrap replicates.
    seed : int
        Seed of ``numpy.random.default_rng``.

    Returns
    -------
    numpy.ndarray, shape (replicates, n), int64
        Indices into the realizations.
    """
    return np.random.default_rng(seed).integers(0, n, size=(replicates, n))


def interval(values: np.ndarray, q: float = 0.95) -> tuple[float, float]:
    """Percentile interval of bootstrap ``values`` (may hold ``inf``): the lower and upper
    ``(1 - q) / 2`` order statistics, without interpolation; NaN values are left out.

    Parameters
    ----------
    values : numpy.ndarray
        Bootstrap replicates of a statistic.
    q : float, default 0.95
        Coverage.

    Returns
    -------
    tuple of (float, float)
        ``(low, high)``; ``(nan, nan)`` when no value is a number.
    """
    v = np.asarray(values, dtype=float)
    v = v[~np.isnan(v)]
    if v.size == 0:
        return (math.nan, math.nan)
    a = (1 - q) / 2
    return (float(np.quantile(v, a, method="lower")), float(np.quantile(v, 1 - a, method="higher")))
