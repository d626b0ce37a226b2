"""FFT phase screens with the Kolmogorov or von Karman spectrum, plus subharmonics (Lane et al.
1992) for the low orders the FFT grid cannot hold, and the low-order removal they share with
frozen flow."""

from __future__ import annotations

from functools import lru_cache
from typing import Any

import numpy as np

from dspgd._validation import check_int
from dspgd.backend import fftfreq
from dspgd.optics._kernels import subharmonic_sum_into, subtract_modes_into
from dspgd.optics.fourier import irfft2, rfft2
from dspgd.optics.pupil import Pupil
from dspgd.optics.turbulence.spectra import _as_rng, _check_screen_args, phase_psd
from dspgd.optics.zernike import ZernikeBasis, zernike
from dspgd.random import BatchRNG

# Realizations per FFT chunk: keeps the complex64 work array of a chunk near 64 MiB.
_CHUNK_BYTES = 64 * 2**20
_SUBHARMONIC_LEVELS = 3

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
    f1 = fftfreq(n_grid, d=dx)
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
        spec = rfft2(noise)
        spec *= half
        field = irfft2(spec, s=(n, n), overwrite_x=True)
        out[b0 : b0 + len(gens)] = field[:, rows, cols]
    return out, sub


def _eval_subharmonics(
    coef: np.ndarray, table: tuple[np.ndarray, np.ndarray], u: np.ndarray, v: np.ndarray
) -> np.ndarray:
    """``sum Re(c exp(2 pi i (fx u + fy v)))`` over the subharmonics, on the grid ``v``
    (rows) x ``u`` (columns), both in pixels; ``coef`` shape ``(B, L, 3, 3)`` (``[ky, kx]``),
    ``table = (spacing (L,) in cycles/pixel, amplitudes)``; ``u`` ``(nu,)``, or ``(B, nu)``
    for columns of each realization. Returns ``(B, len(v), nu)`` float64 (the low orders can
    reach ~100 rad of piston and tilt over a wide grid). Separable (the 3 x 3 grid of a level
    has 3 distinct fx and fy), elementwise in a fixed order (no BLAS), so every row of the
    batch gets the same operations whatever ``B``."""
    spacing = table[0]
    k = np.array([-1.0, 0.0, 1.0])
    uu = np.atleast_2d(u)[:, None, None, :]  # (1 or B, 1, 1, nu)
    ex = np.exp(2j * np.pi * (spacing[:, None, None] * k[None, :, None]) * uu)  # (., L, 3, nu)
    ey = np.exp(2j * np.pi * (spacing[:, None, None] * k[None, :, None]) * v)  # (L, 3ky, nv)
    # g[b, l, kx, v] = sum_ky coef[b, l, ky, kx] ey[l, ky, v]
    g = coef[:, :, 0, :, None] * ey[None, :, 0, None, :]
    g = g + coef[:, :, 1, :, None] * ey[None, :, 1, None, :]
    g = g + coef[:, :, 2, :, None] * ey[None, :, 2, None, :]
    gr, gi = np.ascontiguousarray(g.real), np.ascontiguousarray(g.imag)
    exr, exi = np.ascontiguousarray(ex.real), np.ascontiguousarray(ex.imag)
    out = np.empty((coef.shape[0], v.size, uu.shape[-1]))
    subharmonic_sum_into(gr, gi, exr, exi, out)  # one pass, the numpy terms' order and bits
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
    c = np.empty((screens.shape[0], n_modes))
    for k in range(n_modes):
        c[:, k] = (v * projector[k]).sum(axis=-1)  # row-wise reduction, independent of B
    subtract_modes_into(screens, c, full[:n_modes])  # numpy's roundings, in one pass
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
