"""Rejection in the frequency domain: temporal PSDs of modal coefficients, the closed-loop
rejection transfer function, its 0 dB crossing, the classical integrator's rejection, and
the frozen-flow asymptotes of Conan et al. (1995).

Frequencies are in cycles per sample (a sample is one iteration of the loop: ``K + L``
frames for ``K`` readouts and ``L`` frames of latency); times the iteration rate they are Hz.
"""

from __future__ import annotations

import math

import numpy as np


def psd(series: np.ndarray, window: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """One-sided temporal PSD of real series, averaged over the leading axes.

    Parameters
    ----------
    series : numpy.ndarray, shape (..., T)
        Samples along the last axis (e.g. ``(B, T)``: one series per screen).
    window : bool, default True
        Hann window after removing each series' mean (False: the series as they are, for a
        periodic series of exactly one period, which then has no leakage).

    Returns
    -------
    tuple of numpy.ndarray
        ``(nu, power)``: frequencies ``k / T`` (cycles per sample), ``k = 1 .. T // 2``, and
        the power per unit frequency (units of the series squared per cycle per sample).
    """
    x = np.asarray(series, dtype=np.float64)
    t = x.shape[-1]
    x = x - x.mean(axis=-1, keepdims=True)
    w = np.hanning(t) if window else np.ones(t)
    with np.errstate(divide="ignore", invalid="ignore"):  # T <= 2: a zero Hann window, NaN
        spec = np.abs(np.fft.rfft(x * w, axis=-1)) ** 2 / np.sum(w**2)
    power = 2 * spec.reshape(-1, spec.shape[-1]).mean(axis=0)
    k = np.arange(1, t // 2 + 1)
    return k / t, power[1 : t // 2 + 1]


def rejection(residual: np.ndarray, incident: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Closed-loop rejection ``|E(nu)|^2 = PSD(residual) / PSD(open loop)`` of one mode.

    Parameters
    ----------
    residual, incident : numpy.ndarray, shape (B, T)
        The mode's coefficient in the residual and in the incident phase at the same samples.

    Returns
    -------
    tuple of numpy.ndarray
        ``(nu, power ratio)`` (cycles per sample; 1 is 0 dB).
    """
    nu, closed = psd(residual)
    _, open_ = psd(incident)
    with np.errstate(divide="ignore", invalid="ignore"):
        return nu, closed / open_


def smooth(
    nu: np.ndarray, values: np.ndarray, per_octave: int = 4
) -> tuple[np.ndarray, np.ndarray]:
    """Geometric means of ``values`` in logarithmic frequency bands (``per_octave`` bands per
    octave), empty bands left out: ``(band centre, mean)``."""
    edges = 2.0 ** (
        np.arange(
            math.floor(np.log2(nu[0]) * per_octave), math.ceil(np.log2(nu[-1]) * per_octave) + 2
        )
        / per_octave
    )
    centres, means = [], []
    for lo, hi in zip(edges[:-1], edges[1:], strict=True):
        sel = (nu >= lo) & (nu < hi) & np.isfinite(values) & (values > 0)
        if sel.any():
            centres.append(math.sqrt(lo * hi))
            means.append(float(np.exp(np.mean(np.log(values[sel])))))
    return np.asarray(centres), np.asarray(means)


def crossing_0db(nu: np.ndarray, ratio: np.ndarray) -> float:
    """The lowest frequency where the (smoothed) rejection reaches 0 dB, interpolated in
    log-log; NaN when it never does below the Nyquist frequency, 0 when it is at or above
    0 dB at the lowest frequency."""
    nu, r = smooth(nu, ratio)
    if r.size == 0:
        return math.nan
    above = np.nonzero(r >= 1.0)[0]
    if above.size == 0:
        return math.nan
    j = int(above[0])
    if j == 0:
        return 0.0
    x0, x1, y0, y1 = np.log(nu[j - 1]), np.log(nu[j]), np.log(r[j - 1]), np.log(r[j])
    return float(np.exp(x0 + (0.0 - y0) * (x1 - x0) / (y1 - y0)))


def integrator_rejection(nu: np.ndarray, gain: float, delay: int = 1) -> np.ndarray:
    """``|1 / (1 + g z^-d / (1 - z^-1))|^2`` at ``z = exp(2 pi i nu)``: the rejection of the
    classical integrator ``u_{k+1} = u_k - g r_{k+1-d}`` (d = 1: the command computed from a
    sample acts at the next one).

    Parameters
    ----------
    nu : numpy.ndarray
        Frequencies (cycles per sample), in (0, 0.5].
    gain : float
        Integrator gain g.
    delay : int, default 1
        Loop delay d in samples (>= 1).

    Returns
    -------
    numpy.ndarray
        The power ratio (1 is 0 dB).
    """
    z = np.exp(2j * np.pi * np.asarray(nu, dtype=np.float64))
    e = 1.0 / (1.0 + gain * z ** (-delay) / (1.0 - 1.0 / z))
    return np.abs(e) ** 2


def integrator_crossing(gain: float, delay: int = 1) -> float:
    """The 0 dB crossing (cycles per sample) of :func:`integrator_rejection`, by bisection
    on a fine grid."""
    nu = np.linspace(1e-5, 0.5, 200001)
    r = integrator_rejection(nu, gain, delay)
    j = int(np.argmax(r >= 1.0))
    return float(nu[j]) if r[j] >= 1.0 else math.nan


def conan_cutoff(n: int, wind_speed: float, diameter: float) -> float:
    """``0.3 (n + 1) V / D`` (Hz): the frozen-flow cut-off of radial order ``n`` (Conan et
    al. 1995), below which the PSD of a mode goes as ``f^(-2/3)`` (n = 1) or ``f^0``
    (n >= 2) and above which as ``f^(-17/3)``."""
    return 0.3 * (n + 1) * wind_speed / diameter


def log_slope(nu: np.ndarray, power: np.ndarray, lo: float, hi: float) -> float:
    """Least-squares slope of ``log power`` on ``log nu`` over ``lo <= nu <= hi``."""
    sel = (nu >= lo) & (nu <= hi) & (power > 0)
    if sel.sum() < 3:
        return math.nan
    return float(np.polyfit(np.log(nu[sel]), np.log(power[sel]), 1)[0])
