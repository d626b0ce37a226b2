"""Atmospheric phase perturbations: static screens and dynamic (time-correlated) turbulence.

Four generators, all batched over ``B`` realizations and seeded per realization with
:class:`dspgd.random.BatchRNG` (realization ``i`` is bit-identical whether drawn alone or inside
any batch):

* :func:`kolmogorov_screens` / :func:`von_karman_screens`: FFT phase screens with the
  Kolmogorov (``outer_scale=None``) or von Karman spectrum, plus subharmonics (Lane et al.
  1992: 3 levels of 3 x 3; moment-matched weights in the spirit of Johansson & Gavel 1994)
  for the low orders the FFT grid cannot hold.
* :func:`zernike_screens`: correlated Noll coefficients (Kolmogorov covariance, Cholesky) of a
  range of Zernike modes, the screens of the paper's §5.1.
* :class:`ZernikeAR1`: first-order autoregressive dynamics of the Zernike coefficients (the
  paper's §5.3), stationary with the Noll covariance.
* :class:`FrozenFlow`: a long FFT screen (with subharmonics) translated past the pupil by the
  wind (Taylor's hypothesis), with exact Fourier sub-pixel shifts.

Conventions: SI units (metres, seconds, hertz), spatial frequencies ``f`` in cycles per metre,
phase in radians at the simulation wavelength, screens of shape ``(B, P, P)`` (row = y,
column = x) in float32; statistics and coefficients in float64.

Phase power spectral density (Kolmogorov for ``L0 = None``)::

    Phi(f) = 0.022896 r0^(-5/3) (f^2 + 1/L0^2)^(-11/6)      [rad^2 m^2]

whose Kolmogorov structure function is ``D(r) = 6.8839 (r / r0)^(5/3)``. ``0.022896`` is the
exact constant ``Gamma(11/6)^2 / (2 pi^(11/3)) (24/5 Gamma(6/5))^(5/6)``.

Modules: :mod:`~dspgd.optics.turbulence.spectra` (PSD, structure function),
:mod:`~dspgd.optics.turbulence.kolmogorov` (FFT screens), :mod:`~dspgd.optics.turbulence.noll`
(Zernike screens, AR(1)) and :mod:`~dspgd.optics.turbulence.frozen_flow`; every public name is
importable from here. The FFTs go through :mod:`dspgd.optics.fourier`.
"""

from __future__ import annotations

from dspgd.optics.turbulence.frozen_flow import FrozenFlow
from dspgd.optics.turbulence.kolmogorov import kolmogorov_screens, von_karman_screens
from dspgd.optics.turbulence.noll import ZernikeAR1, zernike_screens
from dspgd.optics.turbulence.spectra import (
    KOLMOGOROV_PSD_CONSTANT,
    KOLMOGOROV_STRUCTURE_CONSTANT,
    kolmogorov_structure_function,
    phase_psd,
)

__all__ = [
    "KOLMOGOROV_PSD_CONSTANT",
    "KOLMOGOROV_STRUCTURE_CONSTANT",
    "FrozenFlow",
    "ZernikeAR1",
    "kolmogorov_screens",
    "kolmogorov_structure_function",
    "phase_psd",
    "von_karman_screens",
    "zernike_screens",
]
