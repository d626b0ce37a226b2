"""Frozen flow: a long FFT screen translated past the pupil by the wind (Taylor's
hypothesis), with exact Fourier sub-pixel shifts."""

from __future__ import annotations

import math
from fractions import Fraction

import numpy as np

from dspgd._validation import check_int, check_real
from dspgd.optics._kernels import window_columns_into
from dspgd.optics.fourier import irfft, rfft
from dspgd.optics.pupil import Pupil
from dspgd.optics.turbulence.kolmogorov import (
    _draw_fft_screens,
    _eval_subharmonics,
    _fft_amplitude,
    _remove_low_orders,
    _subharmonic_table,
)
from dspgd.optics.turbulence.spectra import _as_rng, _check_screen_args
from dspgd.random import BatchRNG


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
        self._spectrum = rfft(periodic, axis=-1)  # (B, P, L//2+1) complex64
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
        return self.phase_rows(np.full(self.batch, frame, dtype=np.int64))

    def phase_rows(self, frames: np.ndarray, rows: np.ndarray | None = None) -> np.ndarray:
        """Phase over the pupil of each realization at a frame of its own.

        Row ``b`` is ``phase(frames[b])[b]``, bit for bit, all rows in one pass (the
        realizations of a batch whose episodes started at different frames).

        Parameters
        ----------
        frames : numpy.ndarray, shape (R,), int
            Frame index of each row.
        rows : numpy.ndarray, shape (R,), int, optional
            The realizations (default all ``B``, in order).

        Returns
        -------
        numpy.ndarray, shape (R, P, P), float32
            Phase in rad over the full square; piston removed over the aperture if
            ``remove_piston``.
        """
        rows = np.arange(self.batch) if rows is None else np.asarray(rows, dtype=np.int64)
        frames = np.asarray(frames, dtype=np.int64).reshape(-1)
        if frames.shape != rows.shape:
            raise ValueError(f"frames: {frames.shape[0]} values for {rows.shape[0]} rows")
        # the exact shift of each distinct frame (rational arithmetic: once per frame, not
        # per row; a batch of episodes shares a few)
        distinct, which = np.unique(frames, return_inverse=True)
        shifts = [int(f) * self._pixels_per_frame for f in distinct]
        whole = np.array([math.floor(v) for v in shifts], dtype=np.int64)
        frac = np.array([float(v - math.floor(v)) for v in shifts])
        whole, frac = whole[which], frac[which]
        p, L = self.pupil.n_pix, self.length_pixels
        cols = np.arange(p)
        start = L - p - whole  # each row's first column (modulo L)
        out = np.empty((rows.size, p, p), np.float32)
        moved = np.flatnonzero(frac != 0.0)  # sub-pixel shifts: a Fourier shift each
        still = np.flatnonzero(frac == 0.0)  # integer shifts: the strip's own columns
        for part, strips, index in (
            (still, self._periodic, rows[still]),
            (moved, self._shifted(rows[moved], frac[moved]), np.arange(moved.size)),
        ):
            if part.size == rows.size:  # every row: straight into the output
                window_columns_into(strips, index, start, out)
            elif part.size:
                window = np.empty((part.size, p, p), np.float32)
                window_columns_into(strips, index, start[part], window)
                out[part] = window
        if self._sub is not None:
            u = (start[:, None] + cols).astype(np.float64) - frac[:, None]
            out += _eval_subharmonics(self._sub[rows], self._table, u, self._rows)
        if self.remove_piston:
            _remove_low_orders(out, self.pupil, 1)
        if self.direction_deg == 90:
            out = np.swapaxes(out, -1, -2)
        elif self.direction_deg == 180:
            out = out[..., ::-1]
        elif self.direction_deg == 270:
            out = np.swapaxes(out, -1, -2)[..., ::-1, :]
        return np.ascontiguousarray(out)

    def _shifted(self, rows: np.ndarray, frac: np.ndarray) -> np.ndarray | None:
        """The FFT part of realizations ``rows`` shifted by ``frac`` pixels (Fourier
        shifts): ``(R, P, L)`` float32, None for no rows."""
        if not rows.size:
            return None
        ramp = np.exp(-2j * np.pi * self._freq * frac[:, None]).astype(np.complex64)
        every = rows.size == self.batch and (rows == np.arange(self.batch)).all()
        spectrum = self._spectrum if every else self._spectrum[rows]
        return irfft(spectrum * ramp[:, None], n=self.length_pixels, axis=-1)

    def replace_rows(self, rows: np.ndarray, other: FrozenFlow) -> None:
        """Realizations ``rows`` become those of ``other`` (its ``len(rows)`` rows, in order):
        a sub-environment's new episode, the other rows untouched.

        Parameters
        ----------
        rows : numpy.ndarray, shape (R,), int
            The rows replaced.
        other : FrozenFlow
            ``R`` realizations on the same grid, screen length, wind and frame rate.
        """
        rows = np.asarray(rows, dtype=np.int64)
        same = (
            other.pupil == self.pupil and other.length_pixels == self.length_pixels
            and other._pixels_per_frame == self._pixels_per_frame
            and other.direction_deg == self.direction_deg
            and (other._sub is None) == (self._sub is None)
            and other.remove_piston == self.remove_piston
            and other.d_over_r0 == self.d_over_r0 and other.outer_scale == self.outer_scale
        )  # fmt: skip
        if not same or other.batch != rows.size:
            raise ValueError("replace_rows: another grid, flow, or number of rows")
        self._periodic[rows] = other._periodic
        self._spectrum[rows] = other._spectrum
        self._screen[rows] = other._screen
        if self._sub is not None:
            self._sub[rows] = other._sub
