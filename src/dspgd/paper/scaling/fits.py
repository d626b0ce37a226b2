"""Power-law fits ``K = c n^alpha`` of the median K against the channels, their bootstrap
intervals, and the verdict on the paper's sqrt(N) statement.

The exponent (:func:`fit_exponent`) is the least-squares slope of ``log K`` on ``log n`` over
the grid values whose median is finite; its interval (:func:`fit_with_interval`) is the
percentile bootstrap over screens, the same resampled screens at every grid value (screen
``r`` is the same screen at every N: common random numbers), with the replicates in which a
used median is censored left out and counted. :func:`held_gain_fits` fits each run of grid
values that kept one tuned gain; :func:`verdict` applies :data:`VERDICT_RULE`.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from dspgd.paper.censored import censored_median, interval


@dataclass(frozen=True)
class Fit:
    """``K = c x^alpha`` fitted by least squares in log-log.

    Attributes
    ----------
    alpha, c : float
        Exponent and prefactor (NaN with fewer than two usable points).
    low, high : float
        Bootstrap 95 % interval of ``alpha`` (NaN without a bootstrap).
    used : list of int
        The grid values (x) that entered the fit.
    dropped : int
        Bootstrap replicates left out because a used median was censored in them.
    replicates : int
        Bootstrap replicates drawn (0: no bootstrap).
    """

    alpha: float
    c: float
    low: float = math.nan
    high: float = math.nan
    used: list = field(default_factory=list)
    dropped: int = 0
    replicates: int = 0


def fit_exponent(x: Sequence[float], k: Sequence[float]) -> tuple[float, float]:
    """``(alpha, c)`` of ``k = c x^alpha``: least squares of ``log k`` on ``log x`` over the
    pairs with finite ``k > 0`` (NaN, NaN with fewer than two)."""
    x = np.asarray(x, dtype=float)
    k = np.asarray(k, dtype=float)
    ok = np.isfinite(k) & (k > 0) & (x > 0)
    if ok.sum() < 2 or np.unique(x[ok]).size < 2:
        return (math.nan, math.nan)
    alpha, logc = np.polyfit(np.log(x[ok]), np.log(k[ok]), 1)
    return float(alpha), float(np.exp(logc))


def fit_with_interval(x: Sequence[float], ks: Sequence[np.ndarray], idx: np.ndarray) -> Fit:
    """Fit ``median K = c x^alpha`` over the grid values ``x`` (``ks[i]``: the per-screen K
    at ``x[i]``, ``inf`` censored) with the bootstrap interval from the resampled screen
    indices ``idx`` ``(replicates, R)``, the same for every grid value (paired)."""
    x = np.asarray(x, dtype=float)
    med = np.array([float(censored_median(k)) for k in ks])
    used = np.isfinite(med) & (med > 0)
    alpha, c = fit_exponent(x[used], med[used])
    if not np.isfinite(alpha) or idx is None:
        return Fit(alpha, c, used=[int(v) for v in x[used]])
    boot = np.stack(
        [censored_median(np.asarray(k)[idx]) for k, u in zip(ks, used, strict=True) if u]
    )
    lx = np.log(x[used])
    ok = np.all(np.isfinite(boot) & (boot > 0), axis=0)
    slopes = np.full(boot.shape[1], np.nan)
    if ok.any():
        ly = np.log(boot[:, ok])
        xm = lx - lx.mean()
        slopes[ok] = (xm[:, None] * (ly - ly.mean(axis=0))).sum(axis=0) / (xm**2).sum()
    low, high = interval(slopes)
    return Fit(alpha, c, low, high, [int(v) for v in x[used]], int((~ok).sum()), len(ok))


def held_gain_fits(
    x: Sequence[float],
    gains: Sequence[float],
    ks: Sequence[np.ndarray],
    idx: np.ndarray | None,
) -> list[tuple[float, Fit]]:
    """The fit of :func:`fit_with_interval` over each run of consecutive grid values that
    share one tuned gain, the runs of at least two values only.

    The tuned gain moves in grid steps (a factor of 4); where it switches between two
    neighbouring grid values, K jumps with it and the fit over the whole axis carries the
    jump. Over a run of values at one gain the exponent is free of it.

    Parameters
    ----------
    x : sequence of float, length G
        The grid values (channels or modes), in the order of the axis.
    gains : sequence of float, length G
        The tuned gain at each value.
    ks : sequence of numpy.ndarray, each shape (R,)
        Per-screen K at each value (``inf`` censored).
    idx : numpy.ndarray, shape (replicates, R), or None
        The bootstrap's resampled screen indices (None: no interval).

    Returns
    -------
    list of (float, Fit)
        ``(gain, fit)`` per run of two or more values, in axis order.
    """
    out, start = [], 0
    for gain, run in itertools.groupby(gains):
        stop = start + len(list(run))
        if stop - start >= 2:
            out.append((float(gain), fit_with_interval(x[start:stop], ks[start:stop], idx)))
        start = stop
    return out


def verdict(fit: Fit, claim: float = 0.5, other: float = 1.0) -> str:
    """The verdict on ``K ∝ n^claim`` against ``K ∝ n^other`` (the rule is in the text)."""
    if not np.isfinite(fit.alpha):
        return "no verdict: fewer than two channel counts with a finite median"
    if not (np.isfinite(fit.low) and np.isfinite(fit.high)):
        return f"no verdict: alpha = {fit.alpha:.2f} without a bootstrap interval"
    if fit.dropped > 0.025 * fit.replicates:
        return (
            f"no verdict: alpha = {fit.alpha:.2f}, but a fitted median is censored in "
            f"{fit.dropped} of {fit.replicates} bootstrap replicates (more than 2.5 %: the "
            "interval is not trusted; raise the budget)"
        )
    a = fit.low <= claim <= fit.high
    b = fit.low <= other <= fit.high
    where = f"alpha = {fit.alpha:.2f} [{fit.low:.2f}, {fit.high:.2f}]"
    if a and not b:
        return (
            f"consistent with sqrt(n) (alpha = {claim:g}), not with n (alpha = {other:g}): {where}"
        )
    if b and not a:
        return (
            f"consistent with n (alpha = {other:g}), not with sqrt(n) (alpha = {claim:g}): {where}"
        )
    if a and b:
        return f"undecided: both alpha = {claim:g} and {other:g} lie in {where}"
    side = "slower" if fit.low > other else ("between" if fit.low > claim else "faster")
    detail = {
        "slower": f"K grows faster than n^{other:g}",
        "between": f"K grows faster than n^{claim:g} and slower than n^{other:g}",
        "faster": f"K grows slower than n^{claim:g}",
    }[side]
    return f"neither alpha = {claim:g} nor {other:g}: {detail} ({where})"


VERDICT_RULE = (
    "Rule: the paper's sqrt(N) statement (K ∝ n^0.5, n the control channels) is *supported* "
    "when 0.5 lies in the bootstrap 95 % interval of alpha and 1 does not, *refuted in favour "
    "of n* when 1 lies in it and 0.5 does not, *undecided* when both do, and refuted by "
    "either when neither does; no verdict when a fitted median is censored in more than "
    "2.5 % of the bootstrap replicates."
)
