"""Turbulence with Noll (1976) statistics: Zernike-coefficient screens (the paper's §5.1) and
the AR(1) Zernike dynamics (the paper's §5.3)."""

from __future__ import annotations

import math
from functools import lru_cache

import numpy as np

from dspgd._linalg import rowwise_matmul
from dspgd._validation import check_choice, check_int, check_real
from dspgd.backend import single_thread_blas
from dspgd.optics.pupil import Pupil
from dspgd.optics.turbulence.spectra import _as_rng
from dspgd.optics.zernike import ZernikeBasis, noll_covariance, radial_orders
from dspgd.random import BatchRNG


def _lower_mix(z: np.ndarray, lower: np.ndarray) -> np.ndarray:
    """``z @ lower.T`` (``z`` shape ``(..., M)``, ``lower`` ``(M, M)``), rounded row by row so
    batched and single draws are bit-identical."""
    return rowwise_matmul(z, lower.T)


def _cholesky(cov: np.ndarray, name: str) -> np.ndarray:
    """Cholesky factor of ``cov``, with a tiny diagonal jitter if rounding makes it fail."""
    scale = float(np.trace(cov)) / cov.shape[0]
    for jitter in (0.0, 1e-14, 1e-12, 1e-10):
        try:
            with single_thread_blas():  # the same bits whatever the cores
                return np.linalg.cholesky(cov + jitter * scale * np.eye(cov.shape[0]))
        except np.linalg.LinAlgError:
            continue
    smallest = np.linalg.eigvalsh(cov)[0]
    raise ValueError(f"{name} is not positive definite (smallest eigenvalue {smallest:.3g})")


def zernike_screens(
    pupil: Pupil,
    d_over_r0: float,
    first: int = 4,
    last: int = 20,
    batch: int = 1,
    seed: int | BatchRNG = 0,
    target_rms: float | None = None,
    basis: ZernikeBasis | None = None,
    **removed: object,
) -> tuple[np.ndarray, np.ndarray]:
    """Screens made of Noll modes ``first .. last`` with Kolmogorov (Noll 1976) statistics.

    The coefficients are drawn from ``N(0, C)`` with ``C = noll_covariance(...) (D/r0)^(5/3)``
    through its Cholesky factor, so the correlations between modes of equal azimuthal order
    (e.g. Z4 and Z11, correlation -0.51) are kept. The default (modes 4..20: "the first 20
    modes without piston and tip/tilt") is the paper's §5.1 set.

    Parameters
    ----------
    pupil : Pupil
        The grid.
    d_over_r0 : float
        ``D / r0`` (> 0).
    first : int, default 4
        Noll index of the first mode (``>= 2``: piston has no Kolmogorov variance).
    last : int, default 20
        Noll index of the last mode (``>= first``); ``last - first + 1`` modes.
    batch : int, default 1
        Number of realizations ``B``.
    seed : int or BatchRNG, default 0
        Master seed (int, stream 0) or a :class:`BatchRNG` with ``B`` rows.
    target_rms : float, optional
        If given (rad, > 0), every realization is rescaled, coefficients included, so that its
        piston-removed RMS over the aperture (``pupil.rms``) is exactly ``target_rms``. This is
        a per-screen scaling: the shape statistics stay Kolmogorov, the strength does not
        fluctuate (the paper's §5.1 quotes RMS about 1.2 rad, Strehl about 0.27).
    basis : ZernikeBasis, optional
        A precomputed ``ZernikeBasis(pupil, last - first + 1, first)`` to reuse.
    **removed : object
        No other keyword is accepted; ``n_modes`` (the former name of ``last``) raises a
        ``TypeError`` naming ``last``.

    Returns
    -------
    phase : numpy.ndarray
        Float32 ``(B, P, P)`` in radians, zero outside the aperture.
    coefficients : numpy.ndarray
        Float64 ``(B, last - first + 1)``: Noll coefficients (rad RMS) of modes
        ``first .. last``.
    """
    _refuse_removed(removed)
    if not isinstance(pupil, Pupil):
        raise TypeError(f"pupil={pupil!r}: expected a dspgd.optics.pupil.Pupil")
    d_over_r0 = check_real("d_over_r0", d_over_r0, minimum=0.0, inclusive=False)
    first = check_int("first", first, minimum=2)
    last = check_int("last", last, minimum=first)
    batch = check_int("batch", batch, minimum=1)
    if target_rms is not None:
        target_rms = check_real("target_rms", target_rms, minimum=0.0, inclusive=False)
    m = last - first + 1
    if basis is None:
        basis = _zernike_basis(pupil, m, first)
    elif not isinstance(basis, ZernikeBasis):
        raise TypeError(f"basis={basis!r}: expected a ZernikeBasis")
    elif basis.pupil != pupil or list(basis.indices) != list(range(first, last + 1)):
        raise ValueError(
            f"basis has modes {basis.indices[0]}..{basis.indices[-1]} on {basis.pupil}: "
            f"expected modes {first}..{last} on {pupil}"
        )
    rng = _as_rng(seed, batch)
    lower = _noll_cholesky(m, first) * d_over_r0 ** (5 / 6)
    coefficients = _lower_mix(rng.standard_normal((m,)), lower)
    phase = basis.phase(coefficients)
    if target_rms is not None:
        scale = target_rms / pupil.rms(phase)
        coefficients *= scale[:, None]
        phase *= scale[:, None, None].astype(np.float32)
    return phase, coefficients


def _refuse_removed(removed: dict[str, object]) -> None:
    """The ``TypeError`` of :func:`zernike_screens` for a keyword it does not take."""
    if "n_modes" in removed:
        raise TypeError(
            f"zernike_screens(n_modes={removed['n_modes']!r}): n_modes was the Noll index of the "
            "last mode and is now called last; pass first=... and last=... (Noll indices)"
        )
    if removed:
        name = next(iter(removed))
        raise TypeError(f"zernike_screens() got an unexpected keyword argument {name!r}")


@lru_cache(maxsize=8)
def _zernike_basis(pupil: Pupil, n_modes: int, first: int) -> ZernikeBasis:
    return ZernikeBasis(pupil, n_modes, first)


@lru_cache(maxsize=16)
def _noll_cholesky(n_modes: int, first: int) -> np.ndarray:
    lower = _cholesky(noll_covariance(n_modes, first), "noll_covariance")
    lower.setflags(write=False)
    return lower


# --- AR(1) Zernike dynamics -----------------------------------------------------------------


class ZernikeAR1:
    """First-order autoregressive model of the Zernike coefficients (the paper's §5.3).

    ``phi_{k+1} = A phi_k + w_k`` for the Noll modes ``j = 2 .. J`` with
    ``J = (n_max + 1)(n_max + 2) / 2`` (piston excluded; ``n_max = 11`` gives 77 modes).
    ``A = diag(a_i)`` with, for a mode of radial order ``n_i``:

    * ``form="paper"``: ``a_i = exp(-0.3 (n_i + 1) V / (f D))``, as printed in the paper;
    * ``form="physical"``: ``a_i = exp(-2 pi 0.3 (n_i + 1) V / (f D))``.

    The temporal spectrum of a Zernike mode of order ``n`` under frozen flow at speed ``V``
    has its cut-off near ``f_c = 0.3 (n + 1) V / D`` (Conan et al. 1995). A first-order
    (Lorentzian) process with cut-off ``f_c`` has the autocorrelation ``exp(-2 pi f_c tau)``;
    sampled at ``tau = 1 / f`` this is the "physical" ``a_i``. The "paper" form omits the
    ``2 pi``: its correlation time is ``2 pi`` times longer (cut-off ``f_c / (2 pi)``), i.e. the
    turbulence evolves ~6.3 times more slowly than the cut-off frequency suggests.

    The driving noise ``w_k ~ N(0, C_w)``, ``C_w = C_phi - A C_phi A^T`` (the paper prints it
    with the opposite sign), where ``C_phi`` is the full Noll (1976) covariance of the modes
    for ``D / r0``; the process is then stationary with covariance ``C_phi`` and lag-1
    autocorrelation ``a_i`` per mode. ``w`` is drawn via the Cholesky factor of ``C_w`` (a
    diagonal jitter of at most 1e-10 of its mean variance is added only if rounding requires).

    The phase of coefficients ``c`` (shape ``(..., n_modes)``) on a pupil is
    ``ZernikeBasis(pupil, model.n_modes, first=2).phase(c)`` (or :meth:`phase`).

    Parameters
    ----------
    wind_speed : float
        ``V`` in m/s (> 0).
    d_over_r0 : float, optional
        ``D / r0`` (> 0), default 6 (the paper's §5.3).
    diameter : float, optional
        Telescope diameter ``D`` in metres (default 0.8).
    frame_rate : float, optional
        Sampling rate ``f`` in Hz (default 1000).
    max_radial_order : int, optional
        Highest radial order ``n_max`` (default 11).
    form : str, optional
        ``"paper"`` or ``"physical"``, see above.
    """

    def __init__(
        self,
        wind_speed: float,
        d_over_r0: float = 6.0,
        diameter: float = 0.8,
        frame_rate: float = 1000.0,
        max_radial_order: int = 11,
        form: str = "paper",
    ) -> None:
        self.wind_speed = check_real("wind_speed", wind_speed, minimum=0.0, inclusive=False)
        self.d_over_r0 = check_real("d_over_r0", d_over_r0, minimum=0.0, inclusive=False)
        self.diameter = check_real("diameter", diameter, minimum=0.0, inclusive=False)
        self.frame_rate = check_real("frame_rate", frame_rate, minimum=0.0, inclusive=False)
        self.max_radial_order = check_int("max_radial_order", max_radial_order, minimum=1)
        self.form = check_choice("form", form, ("paper", "physical"))
        n_max = self.max_radial_order
        n_modes = (n_max + 1) * (n_max + 2) // 2 - 1
        #: Noll indices of the modes, ``2 .. J``, shape ``(n_modes,)``.
        self.noll_indices = np.arange(2, n_modes + 2)
        #: Radial order of each mode, shape ``(n_modes,)``.
        self.radial_orders = radial_orders(n_modes, first=2)
        rate = 0.3 * (self.radial_orders + 1) * self.wind_speed / (self.frame_rate * self.diameter)
        if self.form == "physical":
            rate = 2 * np.pi * rate
        self._a = np.exp(-rate)
        self._cov = noll_covariance(n_modes, first=2, d_over_r0=self.d_over_r0)
        self._noise_cov = self._cov - self._a[:, None] * self._cov * self._a[None, :]
        self._chol_cov = _cholesky(self._cov, "stationary covariance")
        self._chol_noise = _cholesky(self._noise_cov, "noise covariance C_w")
        for arr in (self._a, self._cov, self._noise_cov, self._chol_cov, self._chol_noise):
            arr.setflags(write=False)

    @property
    def n_modes(self) -> int:
        """int: number of modes (``J - 1``)."""
        return self.noll_indices.size

    @property
    def correlation(self) -> np.ndarray:
        """numpy.ndarray, shape (n_modes,), float64: lag-1 (one frame) autocorrelation
        ``a_i`` of each mode."""
        return self._a.copy()

    @property
    def covariance(self) -> np.ndarray:
        """numpy.ndarray, shape (n_modes, n_modes), float64: stationary covariance
        ``C_phi`` (rad^2)."""
        return self._cov.copy()

    @property
    def noise_covariance(self) -> np.ndarray:
        """numpy.ndarray, shape (n_modes, n_modes), float64: driving-noise covariance
        ``C_w = C_phi - A C_phi A^T`` (rad^2)."""
        return self._noise_cov.copy()

    def initial(self, batch: int = 1, seed: int | BatchRNG = 0) -> np.ndarray:
        """Coefficients drawn from the stationary distribution ``N(0, C_phi)``.

        Parameters
        ----------
        batch : int, default 1
            Number of realizations ``B`` (>= 1).
        seed : int or BatchRNG, default 0
            An int seed (stream 0) or a :class:`BatchRNG` with ``B`` rows.

        Returns
        -------
        numpy.ndarray, shape (B, n_modes), float64
            Coefficients in rad RMS.
        """
        batch = check_int("batch", batch, minimum=1)
        rng = _as_rng(seed, batch)
        return _lower_mix(rng.standard_normal((self.n_modes,)), self._chol_cov)

    def step(self, coefficients: np.ndarray, rng: BatchRNG) -> np.ndarray:
        """One frame: ``A c + w``.

        Parameters
        ----------
        coefficients : numpy.ndarray, shape (B, n_modes)
            Coefficients ``c`` at the current frame (rad RMS).
        rng : BatchRNG
            Generators with ``B`` rows (an int seed would repeat the same noise every frame,
            so it is refused).

        Returns
        -------
        numpy.ndarray, shape (B, n_modes), float64
            Coefficients at the next frame.
        """
        c = np.asarray(coefficients, dtype=np.float64)
        if c.ndim != 2 or c.shape[1] != self.n_modes:
            raise ValueError(f"coefficients has shape {c.shape}: expected (B, {self.n_modes})")
        if not isinstance(rng, BatchRNG):
            raise TypeError(f"rng={rng!r}: expected a BatchRNG (not a seed)")
        if rng.batch != c.shape[0]:
            raise ValueError(f"rng has {rng.batch} realizations: expected {c.shape[0]}")
        return self._a * c + _lower_mix(rng.standard_normal((self.n_modes,)), self._chol_noise)

    def run(self, n_frames: int, batch: int = 1, seed: int | BatchRNG = 0) -> np.ndarray:
        """``n_frames`` frames from a stationary start: ``(B, n_frames, n_modes)`` float64.

        Identical to ``c = initial(B, rng)`` followed by ``n_frames - 1`` calls of
        ``step(c, rng)`` on the same ``rng`` (the noise is drawn in one block per realization,
        which yields the same numbers).

        Parameters
        ----------
        n_frames : int
            Number of frames (>= 1).
        batch : int, default 1
            Number of realizations ``B`` (>= 1).
        seed : int or BatchRNG, default 0
            An int seed (stream 0) or a :class:`BatchRNG` with ``B`` rows.

        Returns
        -------
        numpy.ndarray, shape (B, n_frames, n_modes), float64
            Coefficients in rad RMS.
        """
        n_frames = check_int("n_frames", n_frames, minimum=1)
        batch = check_int("batch", batch, minimum=1)
        rng = _as_rng(seed, batch)
        out = np.empty((batch, n_frames, self.n_modes))
        out[:, 0] = self.initial(batch, rng)
        if n_frames > 1:
            noise = _lower_mix(rng.standard_normal((n_frames - 1, self.n_modes)), self._chol_noise)
            for k in range(1, n_frames):
                out[:, k] = self._a * out[:, k - 1] + noise[:, k - 1]
        return out

    def basis(self, pupil: Pupil) -> ZernikeBasis:
        """The modes of this model on a pupil.

        Parameters
        ----------
        pupil : Pupil
            The grid; its diameter must be the model's.

        Returns
        -------
        ZernikeBasis
            ``ZernikeBasis(pupil, n_modes, first=2)``.
        """
        self._check_pupil(pupil)
        return _zernike_basis(pupil, self.n_modes, 2)

    def phase(self, coefficients: np.ndarray, pupil: Pupil) -> np.ndarray:
        """Phase of modal coefficients on a pupil.

        Parameters
        ----------
        coefficients : numpy.ndarray, shape (..., n_modes)
            Coefficients in rad RMS (e.g. ``(B, K, n_modes)`` from :meth:`run`).
        pupil : Pupil
            The grid; its diameter must be the model's.

        Returns
        -------
        numpy.ndarray, shape (..., P, P), float32
            Phase in rad, zero outside the aperture.
        """
        return self.basis(pupil).phase(coefficients)

    def _check_pupil(self, pupil: Pupil) -> None:
        if not isinstance(pupil, Pupil):
            raise TypeError(f"pupil={pupil!r}: expected a dspgd.optics.pupil.Pupil")
        if not math.isclose(pupil.diameter, self.diameter, rel_tol=1e-9):
            raise ValueError(
                f"pupil.diameter={pupil.diameter!r}: the model was built for "
                f"diameter={self.diameter!r}"
            )
