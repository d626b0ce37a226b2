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
"""

from __future__ import annotations

import math
from fractions import Fraction
from functools import lru_cache
from typing import Any

import numpy as np
import scipy.fft
from scipy.special import gamma

from dspgd._linalg import rowwise_matmul
from dspgd._validation import check_choice, check_int, check_real
from dspgd.optics.pupil import Pupil
from dspgd.optics.zernike import ZernikeBasis, noll_covariance, radial_orders, zernike
from dspgd.random import BatchRNG, as_batch_rng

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

#: Exact Kolmogorov phase-PSD constant ``C = 0.0228956`` in ``Phi = C r0^(-5/3) f^(-11/3)``.
KOLMOGOROV_PSD_CONSTANT = float(
    gamma(11 / 6) ** 2 / (2 * np.pi ** (11 / 3)) * (24 / 5 * gamma(6 / 5)) ** (5 / 6)
)
#: Exact Kolmogorov structure-function constant ``2 (24/5 Gamma(6/5))^(5/6) = 6.8839``.
KOLMOGOROV_STRUCTURE_CONSTANT = float(2 * (24 / 5 * gamma(6 / 5)) ** (5 / 6))

# Realizations per FFT chunk: keeps the complex64 work array of a chunk near 64 MiB.
_CHUNK_BYTES = 64 * 2**20
_SUBHARMONIC_LEVELS = 3


# --- spectra --------------------------------------------------------------------------------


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


_GAUSS_X, _GAUSS_W = np.polynomial.legendre.leggauss(24)
# Main-grid cells with max(|kx|, |ky|) <= _MOMENT_CELLS get moment-matched weights.
_MOMENT_CELLS = 8


def _cell_weights(
    cx: np.ndarray, cy: np.ndarray, half: float, r0: float, outer_scale: float | None
) -> np.ndarray:
    """Moment-matched power of square frequency cells (centres ``cx, cy`` in cycles/m, half
    width ``half``): ``int_cell Phi(f) |f|^2 d^2f / |f_c|^2`` (rad^2), by 24 x 24 Gauss-Legendre
    quadrature. The cells must not contain the origin."""
    gx = cx[:, None, None] + half * _GAUSS_X[None, None, :]
    gy = cy[:, None, None] + half * _GAUSS_X[None, :, None]
    f2 = gx**2 + gy**2
    v = phase_psd(np.sqrt(f2), r0, outer_scale) * f2
    w = _GAUSS_W[:, None] * _GAUSS_W[None, :]
    return half * half * (w * v).sum(axis=(-2, -1)) / (cx**2 + cy**2)


def _hole_moment(half: float, r0: float, outer_scale: float | None) -> float:
    """``int Phi(f) |f|^2 d^2f`` over the square ``|fx|, |fy| <= half`` (cycles/m) around the
    origin, rad^2 m^-2. Polar quadrature over the 8 symmetric triangles with ``rho = R t^3``,
    which makes the Kolmogorov integrand (``rho^(-2/3)``) smooth."""
    theta = (np.pi / 8) * (1 + _GAUSS_X)  # [0, pi/4]
    t = 0.5 * (1 + _GAUSS_X)
    rmax = half / np.cos(theta)
    rho = rmax[:, None] * t[None, :] ** 3
    jac = 3 * rmax[:, None] * t[None, :] ** 2
    inner = (phase_psd(rho, r0, outer_scale) * rho**3 * jac * 0.5 * _GAUSS_W).sum(axis=1)
    return float(8 * (np.pi / 8) * (inner * _GAUSS_W).sum())


@lru_cache(maxsize=16)
def _fft_amplitude(
    n_grid: int, dx: float, r0: float, outer_scale: float | None, zero_nyquist_x: bool
) -> np.ndarray:
    """Amplitude ``sqrt(w_f)`` on the ``n_grid x n_grid`` FFT grid (unshifted order), float32.

    ``w_f = Phi(f) df^2`` (midpoint rule), except for the cells within ``_MOMENT_CELLS`` bins of
    the origin, where the steep spectrum makes the midpoint rule too low and ``w_f`` is the
    moment-matched cell power (:func:`_cell_weights`). The DC term is zero (it belongs to the
    subharmonics); ``zero_nyquist_x`` also zeroes the ``fx = -1/(2 dx)`` column so that the
    screen is exactly band-limited along x."""
    df = 1.0 / (n_grid * dx)
    f1 = scipy.fft.fftfreq(n_grid, d=dx)
    fy, fx = np.meshgrid(f1, f1, indexing="ij")
    w = phase_psd(np.hypot(fx, fy), r0, outer_scale) * df * df
    k = np.arange(-min(_MOMENT_CELLS, n_grid // 2 - 1), min(_MOMENT_CELLS, n_grid // 2 - 1) + 1)
    ky, kx = (a.ravel() for a in np.meshgrid(k, k, indexing="ij"))
    keep = (kx != 0) | (ky != 0)
    kx, ky = kx[keep], ky[keep]
    w[ky % n_grid, kx % n_grid] = _cell_weights(kx * df, ky * df, df / 2, r0, outer_scale)
    w[0, 0] = 0.0
    if zero_nyquist_x and n_grid % 2 == 0:
        w[:, n_grid // 2] = 0.0
    amp = np.sqrt(w).astype(np.float32)
    amp.setflags(write=False)
    return amp


@lru_cache(maxsize=16)
def _subharmonic_table(
    n_grid: int, dx: float, r0: float, outer_scale: float | None
) -> tuple[np.ndarray, np.ndarray]:
    """Subharmonics of an ``n_grid`` FFT grid of pitch ``dx`` (Lane et al. 1992 geometry).

    Level ``p = 1..3`` samples the (empty) DC cell of the level above with a 3 x 3 grid of
    spacing ``df / 3^p`` (the centre is left to the next level). Weights are moment-matched
    (:func:`_cell_weights`), and the second moment of the innermost hole left after level 3
    is shared equally (and isotropically) among the 8 points of level 3. Returns the spacing
    of each level in cycles per pixel, shape ``(3,)``, and the amplitudes ``sqrt(w)`` in rad,
    shape ``(3, 3, 3)`` indexed ``[level, ky + 1, kx + 1]`` (centre 0)."""
    df = 1.0 / (n_grid * dx)
    k = np.array([-1.0, 0.0, 1.0])
    ky, kx = (a.ravel() for a in np.meshgrid(k, k, indexing="ij"))
    centre = (kx == 0) & (ky == 0)
    spacing, amps = [], []
    for p in range(1, _SUBHARMONIC_LEVELS + 1):
        d = df / 3**p
        w = np.zeros(9)
        w[~centre] = _cell_weights(kx[~centre] * d, ky[~centre] * d, d / 2, r0, outer_scale)
        if p == _SUBHARMONIC_LEVELS:
            hole = _hole_moment(d / 2, r0, outer_scale)
            w[~centre] += hole / 8 / ((kx[~centre] ** 2 + ky[~centre] ** 2) * d * d)
        spacing.append(d * dx)
        amps.append(np.sqrt(w).reshape(3, 3))
    out = (np.array(spacing), np.stack(amps))
    for v in out:
        v.setflags(write=False)
    return out


def _draw_fft_screens(
    rng: BatchRNG,
    amp: np.ndarray,
    rows: slice,
    cols: slice,
    subharmonic_amp: np.ndarray | None,
) -> tuple[np.ndarray, np.ndarray | None]:
    """FFT part of ``rng.batch`` screens on the grid of ``amp``, cropped to ``rows, cols``.

    White Gaussian noise on the ``n x n`` grid is filtered by ``amp`` (``sqrt`` of the cell
    powers, symmetric under ``f -> -f``) in Fourier space, which gives a real Gaussian field
    with covariance ``sum_f amp_f^2 cos(2 pi f.r)``. Per realization the generator draws the
    ``n^2`` float32 normals of the grid first, then (if ``subharmonic_amp`` is given, shape
    ``(L, 3, 3)``) the subharmonic normals, so the FFT part is the same with and without
    subharmonics. Returns the float32 FFT part ``(B, n_rows, n_cols)`` and the complex
    subharmonic coefficients ``(B, L, 3, 3)`` (or None)."""
    n = amp.shape[0]
    half = (amp[:, : n // 2 + 1] * np.float32(n)).astype(np.float32)
    chunk = max(1, _CHUNK_BYTES // (8 * n * n))
    n_rows = len(range(*rows.indices(n)))
    n_cols = len(range(*cols.indices(n)))
    out = np.empty((rng.batch, n_rows, n_cols), dtype=np.float32)
    sub = None
    if subharmonic_amp is not None:
        sub = np.empty((rng.batch, *subharmonic_amp.shape), dtype=np.complex128)
    for b0 in range(0, rng.batch, chunk):
        gens = rng.generators[b0 : b0 + chunk]
        noise = np.empty((len(gens), n, n), dtype=np.float32)
        for k, g in enumerate(gens):
            noise[k] = g.standard_normal((n, n), dtype=np.float32)
            if sub is not None:
                zs = g.standard_normal((2, *subharmonic_amp.shape))
                sub[b0 + k] = (zs[0] + 1j * zs[1]) * subharmonic_amp
        spec = scipy.fft.rfft2(noise)
        spec *= half
        field = scipy.fft.irfft2(spec, s=(n, n), overwrite_x=True)
        out[b0 : b0 + len(gens)] = field[:, rows, cols]
    return out, sub


def _eval_subharmonics(
    coef: np.ndarray, table: tuple[np.ndarray, np.ndarray], u: np.ndarray, v: np.ndarray
) -> np.ndarray:
    """``sum Re(c exp(2 pi i (fx u + fy v)))`` over the subharmonics, on the grid ``v``
    (rows) x ``u`` (columns), both in pixels; ``coef`` shape ``(B, L, 3, 3)`` (``[ky, kx]``),
    ``table = (spacing (L,) in cycles/pixel, amplitudes)``. Returns ``(B, len(v), len(u))``
    float64 (the low orders can reach ~100 rad of piston and tilt over a wide grid).
    Separable (the 3 x 3 grid of a level has 3 distinct fx and fy), elementwise in a fixed
    order (no BLAS), so every row of the batch gets the same operations whatever ``B``."""
    spacing = table[0]
    k = np.array([-1.0, 0.0, 1.0])
    ex = np.exp(2j * np.pi * (spacing[:, None, None] * k[None, :, None]) * u)  # (L, 3kx, nu)
    ey = np.exp(2j * np.pi * (spacing[:, None, None] * k[None, :, None]) * v)  # (L, 3ky, nv)
    # g[b, l, kx, v] = sum_ky coef[b, l, ky, kx] ey[l, ky, v]
    g = coef[:, :, 0, :, None] * ey[None, :, 0, None, :]
    g = g + coef[:, :, 1, :, None] * ey[None, :, 1, None, :]
    g = g + coef[:, :, 2, :, None] * ey[None, :, 2, None, :]
    gr, gi, exr, exi = g.real, g.imag, ex.real, ex.imag
    out = np.zeros((coef.shape[0], v.size, u.size))
    for lev in range(spacing.size):
        for kx in range(3):
            out += gr[:, lev, kx, :, None] * exr[lev, kx]
            out -= gi[:, lev, kx, :, None] * exi[lev, kx]
    return out


@lru_cache(maxsize=16)
def _low_order_fit(pupil: Pupil, n_modes: int) -> tuple[np.ndarray, np.ndarray]:
    """Least-squares projector over the aperture (``(K, n_valid)``) and the same Noll modes
    1..K evaluated on the full square grid (``(K, P, P)``), both float64."""
    basis = ZernikeBasis(pupil, n_modes, first=1)
    rho, theta = pupil.rho_theta
    full = np.stack([zernike(j, rho, theta) for j in basis.indices])
    projector = basis.projector.copy()
    for a in (projector, full):
        a.setflags(write=False)
    return projector, full


def _remove_low_orders(screens: np.ndarray, pupil: Pupil, n_modes: int) -> np.ndarray:
    """Subtract the least-squares fit (over the aperture) of Noll modes 1..n_modes, extended
    over the whole square, in place on the float32 ``screens`` ``(B, P, P)``."""
    projector, full = _low_order_fit(pupil, n_modes)
    v = screens[:, pupil.mask].astype(np.float64)
    for k in range(n_modes):
        c = (v * projector[k]).sum(axis=-1)  # row-wise reduction, independent of B
        screens -= (c[:, None, None] * full[k]).astype(np.float32)
    return screens


# --- FFT screens ----------------------------------------------------------------------------


def kolmogorov_screens(
    pupil: Pupil,
    d_over_r0: float,
    batch: int = 1,
    seed: int | BatchRNG = 0,
    outer_scale: float | None = None,
    subharmonics: bool = True,
    screen_pixels: int | None = None,
    remove_piston: bool = True,
    remove_tiptilt: bool = False,
) -> np.ndarray:
    """FFT phase screens with the Kolmogorov or von Karman spectrum, shape ``(B, P, P)`` rad.

    Parameters
    ----------
    pupil : Pupil
        The grid; pixel pitch ``dx = pupil.pixel_scale`` (m), ``D = pupil.diameter``.
    d_over_r0 : float
        ``D / r0`` (> 0); the Fried parameter is ``r0 = D / d_over_r0`` at the simulation
        wavelength.
    batch : int, optional
        Number of realizations ``B``.
    seed : int or BatchRNG, optional
        Master seed (int, realizations ``0..B-1`` on stream 0) or a :class:`BatchRNG` with
        ``B`` rows. Pass ``BatchRNG(seed, B, stream=s)`` to keep the screens apart from other
        consumers of the same seed.
    outer_scale : float, optional
        Von Karman outer scale ``L0`` in metres (> 0), ``None`` for Kolmogorov.
    subharmonics : bool, optional
        Add 3 levels of 3 x 3 subharmonics (Lane et al. 1992; Johansson & Gavel 1994) for the
        frequencies below the FFT grid's first bin; without them tip/tilt is far too small.
    screen_pixels : int, optional
        Side ``N >= P`` of the square FFT grid (default ``2 P``); the central ``P x P`` is
        returned. The grid is ``N dx`` metres wide.
    remove_piston, remove_tiptilt : bool, optional
        Subtract the least-squares fit over the aperture of piston (Z1), and of tip/tilt (Z2,
        Z3), extended over the full square.

    Returns
    -------
    numpy.ndarray, shape (B, P, P), float32
        Phase in rad over the full square (not masked).

    Notes
    -----
    The FFT part is white Gaussian noise filtered by ``sqrt(w_f)``, a real Gaussian field with
    covariance ``sum_f w_f cos(2 pi f.r)``, where ``w_f`` is the spectral power of the cell
    (side ``df = 1 / (N dx)``) around grid frequency ``f``; the DC cell is left to the
    subharmonics. Far from the origin ``w_f = Phi(f) df^2`` (midpoint rule). Near the origin
    the midpoint rule is badly low for the steep ``f^(-11/3)`` spectrum, so the cells within
    8 bins of the origin and the 24 subharmonics (Lane et al. 1992 geometry: 3 levels of 3 x 3
    points of spacing ``df / 3^p`` filling the DC cell of the level above) carry
    moment-matched weights ``w = int_cell Phi(f) |f|^2 d^2f / |f_c|^2``: exact for the
    small-separation structure function and for tilt, whose filters grow as ``|f|^2``. The
    second moment of the hole left at the centre after level 3 is added to the 8 level-3
    points (isotropically). This reweighting of the low-frequency samples is in the spirit of
    Johansson & Gavel (1994). With ``N = 2 P`` the ensemble structure function is within
    1.5 % of ``6.88 (r / r0)^(5/3)`` (times the unavoidable band-limit factor, 0.93 at one
    pixel, 0.98 at two) for all ``r <= N dx / 4`` = ``D / 2``, and tip/tilt variance within
    3 % of Noll's 0.4489 ``(D/r0)^(5/3)``; plain midpoint Lane weights give 9 % (2 px) to
    29 % (``D / 2``) too little, no subharmonics 22 % to 67 % too little (ensemble sums).

    Each realization draws, from its own generator, the ``N^2`` float32 normals of the FFT
    part first and then the ``2 x 27`` subharmonic normals, so the same seed gives the same
    small-scale part with ``subharmonics=False``. The grid weights are cached per
    ``(N, dx, r0, L0)``.
    """
    if not isinstance(pupil, Pupil):
        raise TypeError(f"pupil={pupil!r}: expected a dspgd.optics.pupil.Pupil")
    d_over_r0, batch, outer_scale = _check_screen_args(d_over_r0, batch, outer_scale)
    p = pupil.n_pix
    n = 2 * p if screen_pixels is None else check_int("screen_pixels", screen_pixels, minimum=p)
    rng = _as_rng(seed, batch)
    r0 = pupil.diameter / d_over_r0
    dx = pupil.pixel_scale
    amp = _fft_amplitude(n, dx, r0, outer_scale, False)
    table = _subharmonic_table(n, dx, r0, outer_scale)
    start = (n - p) // 2
    window = slice(start, start + p)
    screens, sub = _draw_fft_screens(rng, amp, window, window, table[1] if subharmonics else None)
    if sub is not None:
        pix = np.arange(start, start + p, dtype=np.float64)
        screens += _eval_subharmonics(sub, table, pix, pix)
    if remove_tiptilt:
        _remove_low_orders(screens, pupil, 3)
    elif remove_piston:
        _remove_low_orders(screens, pupil, 1)
    return screens


def von_karman_screens(
    pupil: Pupil,
    d_over_r0: float,
    outer_scale: float,
    batch: int = 1,
    seed: int | BatchRNG = 0,
    **kwargs: Any,
) -> np.ndarray:
    """:func:`kolmogorov_screens` with a finite outer scale ``outer_scale`` (m, required).

    Parameters
    ----------
    pupil : Pupil
        The grid.
    d_over_r0 : float
        ``D / r0`` (> 0) at the simulation wavelength.
    outer_scale : float
        Von Karman outer scale ``L0`` in metres (> 0).
    batch : int, default 1
        Number of realizations ``B``.
    seed : int or BatchRNG, default 0
        Master seed or a :class:`BatchRNG` with ``B`` rows.
    **kwargs : Any
        Further arguments of :func:`kolmogorov_screens` (``subharmonics``,
        ``screen_pixels``, ``remove_piston``, ``remove_tiptilt``).

    Returns
    -------
    numpy.ndarray, shape (B, P, P), float32
        Phase in rad over the full square (not masked).
    """
    if outer_scale is None:
        raise ValueError("outer_scale=None: von_karman_screens needs a finite outer scale > 0")
    return kolmogorov_screens(
        pupil, d_over_r0, batch=batch, seed=seed, outer_scale=outer_scale, **kwargs
    )


# --- Zernike-statistics screens -------------------------------------------------------------


def _lower_mix(z: np.ndarray, lower: np.ndarray) -> np.ndarray:
    """``z @ lower.T`` (``z`` shape ``(..., M)``, ``lower`` ``(M, M)``), rounded row by row so
    batched and single draws are bit-identical."""
    return rowwise_matmul(z, lower.T)


def _cholesky(cov: np.ndarray, name: str) -> np.ndarray:
    """Cholesky factor of ``cov``, with a tiny diagonal jitter if rounding makes it fail."""
    scale = float(np.trace(cov)) / cov.shape[0]
    for jitter in (0.0, 1e-14, 1e-12, 1e-10):
        try:
            return np.linalg.cholesky(cov + jitter * scale * np.eye(cov.shape[0]))
        except np.linalg.LinAlgError:
            continue
    smallest = np.linalg.eigvalsh(cov)[0]
    raise ValueError(f"{name} is not positive definite (smallest eigenvalue {smallest:.3g})")


def zernike_screens(
    pupil: Pupil,
    d_over_r0: float,
    n_modes: int = 20,
    first: int = 4,
    batch: int = 1,
    seed: int | BatchRNG = 0,
    target_rms: float | None = None,
    basis: ZernikeBasis | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Screens made of Noll modes ``first .. n_modes`` with Kolmogorov (Noll 1976) statistics.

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
    n_modes : int, optional
        Noll index of the last mode (``>= first``).
    first : int, optional
        Noll index of the first mode (``>= 2``: piston has no Kolmogorov variance).
    batch : int, optional
        Number of realizations ``B``.
    seed : int or BatchRNG, optional
        Master seed (int, stream 0) or a :class:`BatchRNG` with ``B`` rows.
    target_rms : float, optional
        If given (rad, > 0), every realization is rescaled, coefficients included, so that its
        piston-removed RMS over the aperture (``pupil.rms``) is exactly ``target_rms``. This is
        a per-screen scaling: the shape statistics stay Kolmogorov, the strength does not
        fluctuate (the paper's §5.1 quotes RMS about 1.2 rad, Strehl about 0.27).
    basis : ZernikeBasis, optional
        A precomputed ``ZernikeBasis(pupil, n_modes - first + 1, first)`` to reuse.

    Returns
    -------
    phase : numpy.ndarray
        Float32 ``(B, P, P)`` in radians, zero outside the aperture.
    coefficients : numpy.ndarray
        Float64 ``(B, n_modes - first + 1)``: Noll coefficients (rad RMS) of modes
        ``first .. n_modes``.
    """
    if not isinstance(pupil, Pupil):
        raise TypeError(f"pupil={pupil!r}: expected a dspgd.optics.pupil.Pupil")
    d_over_r0 = check_real("d_over_r0", d_over_r0, minimum=0.0, inclusive=False)
    first = check_int("first", first, minimum=2)
    n_modes = check_int("n_modes", n_modes, minimum=first)
    batch = check_int("batch", batch, minimum=1)
    if target_rms is not None:
        target_rms = check_real("target_rms", target_rms, minimum=0.0, inclusive=False)
    m = n_modes - first + 1
    if basis is None:
        basis = _zernike_basis(pupil, m, first)
    elif not isinstance(basis, ZernikeBasis):
        raise TypeError(f"basis={basis!r}: expected a ZernikeBasis")
    elif basis.pupil != pupil or list(basis.indices) != list(range(first, n_modes + 1)):
        raise ValueError(
            f"basis has modes {basis.indices[0]}..{basis.indices[-1]} on {basis.pupil}: "
            f"expected modes {first}..{n_modes} on {pupil}"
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


# --- frozen flow ----------------------------------------------------------------------------


class FrozenFlow:
    """A long FFT screen blown across the pupil at constant wind speed (Taylor's hypothesis).

    Parameters
    ----------
    pupil : Pupil
        The grid (``P`` pixels of ``dx = D / P`` metres).
    d_over_r0 : float
        ``D / r0`` (> 0).
    wind_speed : float
        ``V`` in m/s (>= 0).
    frame_rate : float
        Frames per second (> 0); frame ``k`` is at time ``k / frame_rate``.
    direction_deg : float, optional
        Direction the turbulence moves to: 0 (+x), 90 (+y), 180 (-x) or 270 (-y). Other
        directions are refused (the shift is done along one grid axis).
    batch : int, optional
        Number of realizations ``B``.
    seed : int or BatchRNG, optional
        Master seed (int, stream 0) or a :class:`BatchRNG` with ``B`` rows.
    outer_scale : float, optional
        Von Karman outer scale ``L0`` in metres, ``None`` for Kolmogorov.
    length_pixels : int, optional
        ``L >= 2 P``: the screen is the first ``P`` rows of an ``L x L`` FFT screen (default
        ``4 P``), so the strip is ``L`` pixels long along the wind and ``L`` is also the FFT
        grid that sets the low-frequency content. Memory and set-up time grow as ``L^2`` per
        realization (generated one at a time).
    subharmonics : bool, optional
        Add the 3-level subharmonics (as :func:`kolmogorov_screens`), default True.
    remove_piston : bool, optional
        Subtract from every frame its least-squares piston over the aperture (default True:
        the subharmonics carry tens of radians of piston over a long strip). With False, the
        frames are the raw windows of :attr:`screen` described below.

    Geometry and time
    -----------------
    The screen travels ``s_k = k V / (frame_rate dx)`` pixels by frame ``k`` (computed exactly
    as a rational number from the float inputs: integer frames, no accumulated drift). For
    ``direction_deg=0``::

        phase(k)[..., i, j] = S(i, L - P + j - s_k)

    where ``S`` is the screen as a function of the (continuous) column coordinate; frame 0 shows
    the last ``P`` columns of :attr:`screen` and the features move towards +x, so for an
    integer ``s_k <= L - P``, ``phase(k) == screen[..., L - P - s_k : L - s_k]`` exactly
    (with ``remove_piston=False``; otherwise up to the piston of each frame).
    The strip wraps around periodically: the FFT part of ``S`` is periodic with period ``L``
    pixels (seamless, no edge), while the subharmonic part is evaluated analytically at any
    position and does not repeat. Choose ``L >= travel + P`` to avoid any repetition.

    Sub-pixel shifts are exact Fourier shifts of the FFT part (its x-Nyquist column is left
    empty, so it is exactly band-limited and periodic) and exact evaluation of the
    subharmonic sinusoids: the result equals the screen sampled at the shifted positions to
    float32 rounding (~1e-6 relative), with no interpolation smoothing. Cost per frame with a
    fractional shift: one length-``L`` real inverse FFT per row, ``O(B P L log L)``; integer
    shifts are pure indexing. Other directions are flips/transposes of the +x case.
    """

    def __init__(
        self,
        pupil: Pupil,
        d_over_r0: float,
        wind_speed: float,
        frame_rate: float,
        direction_deg: float = 0,
        batch: int = 1,
        seed: int | BatchRNG = 0,
        outer_scale: float | None = None,
        length_pixels: int | None = None,
        subharmonics: bool = True,
        remove_piston: bool = True,
    ) -> None:
        if not isinstance(pupil, Pupil):
            raise TypeError(f"pupil={pupil!r}: expected a dspgd.optics.pupil.Pupil")
        d_over_r0, batch, outer_scale = _check_screen_args(d_over_r0, batch, outer_scale)
        self.pupil = pupil
        self.d_over_r0 = d_over_r0
        self.outer_scale = outer_scale
        self.batch = batch
        self.remove_piston = bool(remove_piston)
        self.wind_speed = check_real("wind_speed", wind_speed, minimum=0.0)
        self.frame_rate = check_real("frame_rate", frame_rate, minimum=0.0, inclusive=False)
        direction = check_real("direction_deg", direction_deg) % 360.0
        if direction not in (0.0, 90.0, 180.0, 270.0):
            raise ValueError(
                f"direction_deg={direction_deg!r}: must be one of 0, 90, 180, 270 (mod 360)"
            )
        self.direction_deg = int(direction)
        p = pupil.n_pix
        L = 4 * p if length_pixels is None else length_pixels
        self.length_pixels = check_int("length_pixels", L, minimum=2 * p)
        dx = pupil.pixel_scale
        self._pixels_per_frame = Fraction(self.wind_speed) / (
            Fraction(self.frame_rate) * Fraction(dx)
        )
        rng = _as_rng(seed, batch)
        r0 = pupil.diameter / d_over_r0
        amp = _fft_amplitude(L, dx, r0, outer_scale, True)
        self._table = _subharmonic_table(L, dx, r0, outer_scale)
        periodic, sub = _draw_fft_screens(
            rng, amp, slice(0, p), slice(0, L), self._table[1] if subharmonics else None
        )
        self._periodic = periodic  # (B, P, L) float32, periodic along x
        self._spectrum = scipy.fft.rfft(periodic, axis=-1)  # (B, P, L//2+1) complex64
        self._freq = np.arange(L // 2 + 1) / L  # cycles per pixel
        self._sub = sub
        self._rows = np.arange(p, dtype=np.float64)
        screen = periodic.copy()
        if sub is not None:
            columns = np.arange(L, dtype=np.float64)
            screen += _eval_subharmonics(sub, self._table, columns, self._rows)
        self._screen = screen

    @property
    def screen(self) -> np.ndarray:
        """numpy.ndarray, shape (B, P, L), float32: the strip ``S`` on its integer columns,
        in rad (a copy), in the +x frame (before the flip/transpose of other directions)."""
        return self._screen.copy()

    @property
    def pixels_per_frame(self) -> float:
        """float: screen displacement per frame in pixels, ``V / (frame_rate dx)``."""
        return float(self._pixels_per_frame)

    def shift(self, frame: int) -> float:
        """Displacement ``s_k`` of the screen at a frame.

        Parameters
        ----------
        frame : int
            Frame index ``k`` (any integer).

        Returns
        -------
        float
            ``s_k`` in pixels.
        """
        return float(check_int("frame", frame) * self._pixels_per_frame)

    def phase(self, frame: int) -> np.ndarray:
        """Phase over the pupil at a frame.

        Parameters
        ----------
        frame : int
            Frame index ``k`` (any integer).

        Returns
        -------
        numpy.ndarray, shape (B, P, P), float32
            Phase in rad over the full square (not masked); piston removed over the
            aperture if ``remove_piston``.
        """
        frame = check_int("frame", frame)
        s = frame * self._pixels_per_frame
        n = math.floor(s)
        frac = float(s - n)
        p, L = self.pupil.n_pix, self.length_pixels
        cols = np.arange(p)
        if frac == 0.0:
            periodic = self._periodic
        else:
            ramp = np.exp(-2j * np.pi * self._freq * frac).astype(np.complex64)
            periodic = scipy.fft.irfft(self._spectrum * ramp, n=L, axis=-1)
        out = np.take(periodic, (L - p - n + cols) % L, axis=-1).astype(np.float32)
        if self._sub is not None:
            u = (L - p - n + cols).astype(np.float64) - frac
            out += _eval_subharmonics(self._sub, self._table, u, self._rows)
        if self.remove_piston:
            _remove_low_orders(out, self.pupil, 1)
        if self.direction_deg == 90:
            out = np.swapaxes(out, -1, -2)
        elif self.direction_deg == 180:
            out = out[..., ::-1]
        elif self.direction_deg == 270:
            out = np.swapaxes(out, -1, -2)[..., ::-1, :]
        return np.ascontiguousarray(out)
