"""Zernike modes in Noll's (1976) indexing and the Kolmogorov statistics of their coefficients.

Conventions
-----------
* Noll index ``j >= 1``; ``j -> (n, m)`` with ``m > 0`` for even ``j`` (cosine modes) and
  ``m < 0`` for odd ``j`` (sine modes). ``Z_1`` is piston, ``Z_2 = 2 rho cos(theta)`` (x tilt),
  ``Z_3 = 2 rho sin(theta)`` (y tilt), ``Z_4`` defocus.
* Normalisation: the mean of ``Z_j**2`` over the unit disc is 1 (Noll), so a coefficient is the
  RMS phase (radians) that the mode contributes.
* Kolmogorov covariances are returned in units of ``(D / r0)**(5/3)`` rad^2 unless ``d_over_r0``
  is given.
"""

from __future__ import annotations

from functools import lru_cache
from math import factorial

import numpy as np
from scipy.special import gammaln

from dspgd._linalg import rowwise_matmul
from dspgd._validation import check_int, check_real
from dspgd.optics.modes import ModeBasis
from dspgd.optics.pupil import Pupil

#: Noll's (1976) Table IV residual variances Delta_J after removing modes 1..J, in
#: (D/r0)^(5/3) rad^2, as printed (J = 1..21). Reference data for the tests and the docs.
NOLL_1976_RESIDUALS = (
    1.0299, 0.582, 0.134, 0.111, 0.0880, 0.0648, 0.0587, 0.0525, 0.0463, 0.0401,
    0.0377, 0.0352, 0.0328, 0.0304, 0.0279, 0.0267, 0.0255, 0.0243, 0.0232, 0.0220, 0.0208,
)  # fmt: skip


def noll_to_nm(j: int) -> tuple[int, int]:
    """Radial order ``n`` and signed azimuthal order ``m`` of a Noll index.

    Parameters
    ----------
    j : int
        Noll index (>= 1).

    Returns
    -------
    n : int
        Radial order.
    m : int
        Signed azimuthal order (> 0 cosine modes, < 0 sine modes).
    """
    j = check_int("j", j, minimum=1)
    n = int((np.sqrt(8 * (j - 1) + 1) - 1) // 2)
    p = j - n * (n + 1) // 2  # position within radial order n, 1..n+1
    k = n % 2
    m = 2 * ((p + k) // 2) - k
    if m != 0 and j % 2 == 1:
        m = -m
    return n, m


def nm_to_noll(n: int, m: int) -> int:
    """Inverse of :func:`noll_to_nm`.

    Parameters
    ----------
    n : int
        Radial order (>= 0).
    m : int
        Signed azimuthal order (``|m| <= n``, ``n - |m|`` even).

    Returns
    -------
    int
        The Noll index ``j``.
    """
    start = n * (n + 1) // 2 + 1
    for j in range(start, start + n + 1):
        if noll_to_nm(j) == (n, m):
            return j
    raise ValueError(f"(n, m)=({n}, {m}): not a valid Zernike order pair (|m| <= n, n - |m| even)")


def radial_orders(n_modes: int, first: int = 1) -> np.ndarray:
    """Radial order ``n`` of Noll modes ``first .. first + n_modes - 1``.

    Parameters
    ----------
    n_modes : int
        Number of modes.
    first : int, default 1
        Noll index of the first mode.

    Returns
    -------
    numpy.ndarray, shape (n_modes,), int
        The radial orders.
    """
    return np.array([noll_to_nm(j)[0] for j in range(first, first + n_modes)])


def zernike(j: int, rho: np.ndarray, theta: np.ndarray) -> np.ndarray:
    """Noll-normalised Zernike polynomial ``Z_j`` at polar coordinates.

    Values outside ``rho <= 1`` are returned as computed (mask them yourself).

    Parameters
    ----------
    j : int
        Noll index (>= 1).
    rho : numpy.ndarray
        Radius in units of the pupil radius (any shape).
    theta : numpy.ndarray
        Azimuth in rad (shape of ``rho``).

    Returns
    -------
    numpy.ndarray, shape of ``rho``, float64
        ``Z_j(rho, theta)`` (mean square 1 over the unit disc).
    """
    n, m = noll_to_nm(j)
    ma = abs(m)
    radial = np.zeros_like(rho, dtype=np.float64)
    for s in range((n - ma) // 2 + 1):
        c = (
            (-1) ** s
            * factorial(n - s)
            / (factorial(s) * factorial((n + ma) // 2 - s) * factorial((n - ma) // 2 - s))
        )
        radial += c * rho ** (n - 2 * s)
    if m == 0:
        return np.sqrt(n + 1) * radial
    ang = np.cos(ma * theta) if m > 0 else np.sin(ma * theta)
    return np.sqrt(2 * (n + 1)) * radial * ang


class ZernikeBasis(ModeBasis):
    """Noll modes ``first .. first + n_modes - 1`` sampled on a pupil: a
    :class:`~dspgd.optics.modes.ModeBasis` with float32 fit and removal.

    Parameters
    ----------
    pupil : Pupil
        The sampling grid.
    n_modes : int
        Number of modes (a count, >= 1).
    first : int, optional
        Noll index of the first mode (1 includes piston, 2 starts at tip, 4 at defocus).

    Attributes
    ----------
    modes : numpy.ndarray
        ``(n_modes, P, P)`` float64, zero outside the aperture.
    indices : numpy.ndarray
        Noll indices ``first .. first + n_modes - 1``, shape ``(n_modes,)``.
    matrix : numpy.ndarray
        Modes on the aperture pixels, shape ``(n_valid, n_modes)``, float64.
    projector : numpy.ndarray
        Least-squares projector ``pinv(matrix)``, shape ``(n_modes, n_valid)``:
        coefficients = projector @ phase.
    """

    def __init__(self, pupil: Pupil, n_modes: int, first: int = 1) -> None:
        check_int("n_modes", n_modes, minimum=1)
        check_int("first", first, minimum=1)
        self.indices = np.arange(first, first + n_modes)
        rho, theta = pupil.rho_theta
        mask = pupil.mask
        values = np.stack([zernike(j, rho, theta)[mask] for j in self.indices])
        super().__init__(pupil, values.T.copy())
        #: Least-squares projector, shape (n_modes, n_valid): coefficients = projector @ phase.
        self.projector = self.fitting_matrix()
        self._projector32 = self.projector.astype(np.float32)

    @property
    def last(self) -> int:
        """int: Noll index of the last mode, ``first + n_modes - 1``."""
        return int(self.indices[-1])

    def coefficients(self, phase: np.ndarray) -> np.ndarray:
        """Least-squares modal coefficients of a phase.

        Only aperture pixels are used; the fit is exact for a phase inside the span of the
        sampled modes.

        Parameters
        ----------
        phase : numpy.ndarray, shape (..., P, P)
            Phase in rad; any leading axes (e.g. ``B``).

        Returns
        -------
        numpy.ndarray, shape (..., n_modes), float32
            Coefficients in rad RMS.
        """
        v = self.pupil.aperture_values(phase)
        return rowwise_matmul(v.astype(np.float32), self._projector32.T)

    def remove(self, phase: np.ndarray) -> np.ndarray:
        """A phase minus its least-squares projection on these modes.

        Parameters
        ----------
        phase : numpy.ndarray, shape (..., P, P)
            Phase in rad; any leading axes (e.g. ``B``).

        Returns
        -------
        numpy.ndarray, shape (..., P, P), float32
            The residual in rad, zero outside the aperture.
        """
        return np.where(self.pupil.mask, phase - self.phase(self.coefficients(phase)), 0.0).astype(
            np.float32
        )


# --- Kolmogorov statistics (Noll 1976) ---------------------------------------------------

# Prefactor of Noll's (1976) covariance integral, evaluated with the Weber-Schafheitlin integral
# for the exact Kolmogorov PSD 0.022896 r0^(-5/3) f^(-11/3) (the constant that gives the 6.88
# structure function). The often-quoted "Gamma(14/3) [...] / (2 pi^2)" form is 1.06 % larger;
# this one reproduces the direct numerical integral (tilt variance 0.4489, Noll quotes 0.448).
_KOLMOGOROV_CONST = float(
    np.exp(gammaln(14 / 3))
    * ((24 / 5) * np.exp(gammaln(6 / 5))) ** (5 / 6)
    * np.exp(gammaln(11 / 6)) ** 2
    / (2 ** (8 / 3) * np.pi)
)


def _noll_cov_nm(n1: int, m1: int, j1: int, n2: int, m2: int, j2: int) -> float:
    if abs(m1) != abs(m2):
        return 0.0
    if m1 != 0 and (j1 % 2) != (j2 % 2):
        return 0.0
    if n1 == 0 or n2 == 0:
        return 0.0  # piston has no finite Kolmogorov variance; treat as removed
    sign = (-1) ** ((n1 + n2 - 2 * abs(m1)) // 2)
    lg = (
        gammaln((n1 + n2 - 5 / 3) / 2)
        - gammaln((n1 - n2 + 17 / 3) / 2)
        - gammaln((n2 - n1 + 17 / 3) / 2)
        - gammaln((n1 + n2 + 23 / 3) / 2)
    )
    return _KOLMOGOROV_CONST * sign * np.sqrt((n1 + 1) * (n2 + 1)) * np.exp(lg)


@lru_cache(maxsize=64)
def _noll_covariance_cached(n_modes: int, first: int) -> np.ndarray:
    idx = range(first, first + n_modes)
    nm = [noll_to_nm(j) for j in idx]
    cov = np.zeros((n_modes, n_modes))
    for a, (ja, (na, ma)) in enumerate(zip(idx, nm, strict=True)):
        for b in range(a, n_modes):
            jb = first + b
            nb, mb = nm[b]
            cov[a, b] = cov[b, a] = _noll_cov_nm(na, ma, ja, nb, mb, jb)
    cov.setflags(write=False)
    return cov


def noll_covariance(n_modes: int, first: int = 2, d_over_r0: float | None = None) -> np.ndarray:
    """Kolmogorov covariance of Noll coefficients ``first .. first + n_modes - 1``.

    Noll (1976), Eq. 25 (also Wang & Markey 1978): nonzero only between modes of equal
    ``|m|`` and equal parity.

    Parameters
    ----------
    n_modes : int
        Number of modes (>= 1).
    first : int, default 2
        Noll index of the first mode (>= 1; piston rows are zero).
    d_over_r0 : float, optional
        ``D / r0``; None gives the covariance in units of ``(D/r0)**(5/3)``.

    Returns
    -------
    numpy.ndarray, shape (n_modes, n_modes), float64
        Covariance in rad^2 (in units of ``(D/r0)**(5/3)`` unless ``d_over_r0`` is given).
    """
    check_int("n_modes", n_modes, minimum=1)
    check_int("first", first, minimum=1)
    cov = np.array(_noll_covariance_cached(n_modes, first))
    if d_over_r0 is not None:
        cov *= check_real("d_over_r0", d_over_r0, minimum=0.0) ** (5 / 3)
    return cov


def noll_variances(n_modes: int, first: int = 2, d_over_r0: float | None = None) -> np.ndarray:
    """Diagonal of :func:`noll_covariance`: the variance of each coefficient.

    Parameters
    ----------
    n_modes : int
        Number of modes (>= 1).
    first : int, default 2
        Noll index of the first mode (>= 1; piston rows are zero).
    d_over_r0 : float, optional
        ``D / r0``; None gives the covariance in units of ``(D/r0)**(5/3)``.

    Returns
    -------
    numpy.ndarray, shape (n_modes,), float64
        Variances in rad^2 (in units of ``(D/r0)**(5/3)`` unless ``d_over_r0`` is given).
    """
    return np.diag(noll_covariance(n_modes, first, d_over_r0)).copy()


def _radial_order_variance(n: np.ndarray) -> np.ndarray:
    """Kolmogorov variance of one mode of radial order ``n >= 1`` in (D/r0)^(5/3)."""
    lg = gammaln(n - 5 / 6) - 2 * gammaln(17 / 6) - gammaln(n + 23 / 6)
    return _KOLMOGOROV_CONST * (n + 1) * np.exp(lg)


@lru_cache(maxsize=1)
def kolmogorov_piston_removed_variance() -> float:
    """Phase variance over the pupil with piston removed, in (D/r0)^(5/3) rad^2 (Noll's Delta_1).

    Summed over radial orders (n + 1 modes each) with an asymptotic integral tail;
    Noll (1976) quotes 1.0299.

    Returns
    -------
    float
        The variance in units of (D/r0)^(5/3) rad^2.
    """
    n_max = 20000
    n = np.arange(1, n_max + 1, dtype=np.float64)
    total = float(np.sum((n + 1) * _radial_order_variance(n)))
    # tail: (n+1)^2 C' n^-14/3 ~ C' n^{-8/3}; integrate n from n_max+1/2 to infinity
    c_asym = _KOLMOGOROV_CONST / np.exp(2 * gammaln(17 / 6))
    nt = n_max + 0.5
    total += c_asym * nt ** (-5 / 3) / (5 / 3)
    return total


def noll_residual(n_corrected: int, d_over_r0: float | None = None) -> float:
    """Residual phase variance Delta_J after removing the first ``J = n_corrected`` Noll modes.

    ``noll_residual(1)`` is the piston-removed Kolmogorov variance (1.0299); the paper's
    Table 1 ``A_N`` are ``noll_residual(2) .. noll_residual(10)``.

    Parameters
    ----------
    n_corrected : int
        ``J``, the number of corrected Noll modes from piston (>= 1).
    d_over_r0 : float, optional
        ``D / r0``; None gives the result in units of ``(D/r0)**(5/3)``.

    Returns
    -------
    float
        Residual variance in rad^2 (in units of ``(D/r0)**(5/3)`` unless ``d_over_r0`` is
        given).
    """
    check_int("n_corrected", n_corrected, minimum=1)
    # variances of modes 2..J, summed per radial order (all modes of an order share it)
    removed = 0.0
    if n_corrected >= 2:
        n = radial_orders(n_corrected - 1, first=2).astype(np.float64)
        removed = float(np.sum(_radial_order_variance(n)))
    res = kolmogorov_piston_removed_variance() - removed
    if d_over_r0 is not None:
        res *= check_real("d_over_r0", d_over_r0, minimum=0.0) ** (5 / 3)
    return res
