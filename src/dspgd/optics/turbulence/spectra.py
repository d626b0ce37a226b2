"""Turbulence spectra: the Kolmogorov / von Karman phase PSD and structure function, and the
argument checks the screen generators share."""

from __future__ import annotations

import numpy as np
from scipy.special import gamma

from dspgd._validation import check_int, check_real
from dspgd.random import BatchRNG, as_batch_rng

#: Exact Kolmogorov phase-PSD constant ``C = 0.0228956`` in ``Phi = C r0^(-5/3) f^(-11/3)``.
KOLMOGOROV_PSD_CONSTANT = float(
    gamma(11 / 6) ** 2 / (2 * np.pi ** (11 / 3)) * (24 / 5 * gamma(6 / 5)) ** (5 / 6)
)
#: Exact Kolmogorov structure-function constant ``2 (24/5 Gamma(6/5))^(5/6) = 6.8839``.
KOLMOGOROV_STRUCTURE_CONSTANT = float(2 * (24 / 5 * gamma(6 / 5)) ** (5 / 6))


def phase_psd(f: np.ndarray, r0: float, outer_scale: float | None = None) -> np.ndarray:
    """Phase power spectral density ``Phi(f)`` in rad^2 m^2 (2-D, per unit area of frequency).

    Parameters
    ----------
    f : numpy.ndarray
        Spatial frequency modulus in cycles per metre (any shape). ``f = 0`` gives ``inf`` for
        Kolmogorov.
    r0 : float
        Fried parameter in metres.
    outer_scale : float, optional
        Von Karman outer scale ``L0`` in metres, or ``None`` for Kolmogorov.

    Returns
    -------
    numpy.ndarray, shape of ``f``, float64
        ``Phi(f)`` in rad^2 m^2.
    """
    r0 = check_real("r0", r0, minimum=0.0, inclusive=False)
    f2 = np.asarray(f, dtype=np.float64) ** 2
    if outer_scale is not None:
        f2 = f2 + 1.0 / check_real("outer_scale", outer_scale, minimum=0.0, inclusive=False) ** 2
    with np.errstate(divide="ignore"):
        return KOLMOGOROV_PSD_CONSTANT * r0 ** (-5 / 3) * f2 ** (-11 / 6)


def kolmogorov_structure_function(r: np.ndarray, r0: float) -> np.ndarray:
    """Kolmogorov phase structure function ``D(r) = 6.8839 (r / r0)^(5/3)`` in rad^2.

    Parameters
    ----------
    r : numpy.ndarray
        Separation in metres (any shape).
    r0 : float
        Fried parameter in metres (> 0).

    Returns
    -------
    numpy.ndarray, shape of ``r``, float64
        ``D(r)`` in rad^2.
    """
    r0 = check_real("r0", r0, minimum=0.0, inclusive=False)
    return KOLMOGOROV_STRUCTURE_CONSTANT * (np.asarray(r, dtype=np.float64) / r0) ** (5 / 3)


def _check_screen_args(d_over_r0, batch, outer_scale) -> tuple[float, int, float | None]:
    d_over_r0 = check_real("d_over_r0", d_over_r0, minimum=0.0, inclusive=False)
    batch = check_int("batch", batch, minimum=1)
    if outer_scale is not None:
        outer_scale = check_real("outer_scale", outer_scale, minimum=0.0, inclusive=False)
    return d_over_r0, batch, outer_scale


def _as_rng(seed: int | BatchRNG, batch: int) -> BatchRNG:
    if not isinstance(seed, BatchRNG):
        check_int("seed", seed)
    return as_batch_rng(seed, batch)
