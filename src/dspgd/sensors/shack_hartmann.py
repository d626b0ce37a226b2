"""Shack-Hartmann wavefront sensor: lenslet spots, centres of gravity, slopes, S_r and J2.

Geometry
--------
``n x n`` lenslets, each over a ``m x m`` block of pupil pixels, ``m = P / n`` (``P % n == 0``),
of width ``d = D / n`` metres. Subaperture ``(i, j)`` (row ``i`` = y, column ``j`` = x) has
index ``i * n + j`` and centre ``((j + 1/2) d - D/2, (i + 1/2) d - D/2)``: the centre of
actuator ``i * N + j`` of a matched ``N = n`` deformable mirror (docs/design.md). A subaperture
is *valid* when at least ``min_illumination`` of its pixels lie in ``pupil.mask``; all outputs
list the valid subapertures only, in increasing index order (``valid_indices``).

Models
------
``"diffractive"``
    The field ``A exp(i phi)`` of each subaperture (complex64), zero-padded to
    ``M = padding * m`` samples, goes through one batched FFT to its spot image
    ``|FFT|^2`` (``M x M`` bins of ``lambda f / (padding d)``; ``padding = 2`` samples the spot
    at Nyquist), optionally binned by ``M / pixels_per_lenslet`` into detector pixels and read
    by a :class:`~dspgd.sensors.detector.Detector`. The centroid is the centre of gravity of
    the spot, after an optional threshold (pixels below ``threshold`` times the spot maximum
    are set to zero). The optical axis falls on the centre of each spot image: a phase ramp on
    the subaperture field shifts the spectrum by ``(M - 1) / 2`` bins, i.e. ``fftshift`` plus
    half a bin for even ``M`` (the axis is then a pixel corner), so the window is symmetric and
    the centroid response to a tilt is odd. Spot images are normalised so that a flat, fully
    illuminated subaperture has unit on-axis intensity on the unbinned grid (binned pixels sum
    their bins).
``"geometric"``
    The centroid is the mean phase gradient over the illuminated part of the subaperture,
    computed by **finite differences**: the mean of ``(phi[r, c+1] - phi[r, c]) / dx`` over the
    horizontally adjacent pixel pairs of the block with both pixels illuminated (weighted by
    the product of their amplitudes, i.e. the intensity-weighted mean gradient that a centre
    of gravity measures), and likewise in y. It is exact for a tilt; it is the *G-tilt*
    (average gradient), not a least-squares plane fit (Z-tilt). No spot images, no J2.

Units and conventions
---------------------
* Centroids are in **detector pixels**, measured from the optical axis of the lenslet (the
  centre of its spot image), reported relative to the flat-wavefront reference of
  :meth:`ShackHartmann.calibrate`: ``S_x - S_x0``, ``S_y - S_y0`` (the reference itself is 0 to
  float precision, every subaperture spot being symmetric). Axis 0 of the ``2`` axis is x,
  axis 1 is y. A phase increasing along +x moves the spot to +x.
* Slopes are mean phase gradients in **rad/m**. A shift of ``s`` FFT bins corresponds to the
  gradient ``g = 2 pi s / (padding d)``; with binning ``b`` one detector pixel is ``b`` bins,
  so nominally ``g = slope_per_pixel * centroid`` with ``slope_per_pixel = 2 pi b /
  (padding d)``.
* **Centroid gain.** The centre of gravity of a diffraction spot on the periodic FFT window
  (equivalently, a lenslet array whose spot tails spill into the neighbouring images) is not
  exactly the shift: for small tilts it over-reads (``padding = 2``: 1.7 % at ``m = 16``,
  3.5 % at ``m = 8``, 6.6 % at ``m = 4``; ``padding = 4``: 0.35 %, 0.7 %, 1.4 %), reads
  exactly at a half-bin shift and under-reads beyond (``padding = 2`` over shifts up to a
  quarter of the image: down to -4 % at ``m = 16``, -20 % at ``m = 4``).
  As on a bench, :meth:`ShackHartmann.calibrate` measures the small-signal gain per
  subaperture and axis with a push-pull tilt of ``GAIN_CALIBRATION_SHIFT`` FFT bins and
  divides it out of ``slopes`` (``calibrate_gain=False``: the nominal conversion).
  ``centroids`` and ``sr`` are always the raw detector-pixel values; the residual
  non-linearity of the centre of gravity is not corrected.
* ``sr``: the paper's Eq. 18, ``sqrt((S_x - S_x0)^2 + (S_y - S_y0)^2)`` in detector pixels.
* ``j2``: per-subaperture sharpness ``sum I^2 / (sum I)^2`` of the spot image as read (before
  the threshold), divided by its value for an ideal flat, fully illuminated subaperture:
  a flat full subaperture gives 1, a flat partial one ``j2_flat`` (< 1), any aberration less.
  Without scintillation and noise ``sum I`` is fixed by the pupil (Parseval), so this is the
  paper's per-subaperture J2 (sum of the squared spot intensity) up to a constant per
  subaperture; the normalisation by the spot's own energy makes it independent of exposure.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from dspgd._validation import check_choice, check_int, check_real, check_shape
from dspgd.optics.fourier import (
    MatrixFourierTransform,
    default_workers,
    padded_intensity,
    plan_transform,
    pupil_field,
    single_thread_blas,
)
from dspgd.optics.pupil import Pupil
from dspgd.random import BatchRNG
from dspgd.sensors.centroids import centre_of_gravity, spot_sharpness
from dspgd.sensors.detector import Detector

MODELS = ("diffractive", "geometric")

#: Push-pull tilt (in FFT bins of spot shift) used to calibrate the centroid gain.
GAIN_CALIBRATION_SHIFT = 0.1


@dataclass
class ShackHartmannReading:
    """One Shack-Hartmann frame per batch element (``...`` = the phase's leading axes).

    Attributes
    ----------
    centroids : numpy.ndarray, shape (..., 2, n_valid), float32
        Centroids in detector pixels, relative to the flat reference (row 0: x, row 1: y).
    slopes : numpy.ndarray, shape (..., 2, n_valid), float32
        Mean phase gradient in rad/m (gain-calibrated).
    sr : numpy.ndarray, shape (..., n_valid), float32
        ``hypot`` of the centroids (detector pixels), Eq. 18.
    j2 : numpy.ndarray, shape (..., n_valid), float32, or None
        Normalised spot sharpness; None for the geometric model.
    spots : numpy.ndarray, shape (..., n_valid, L, L), float32, or None
        Detector images (electrons or normalised intensity) when ``return_spots=True`` in
        the diffractive model, else None.
    """

    centroids: np.ndarray
    slopes: np.ndarray
    sr: np.ndarray
    j2: np.ndarray | None
    spots: np.ndarray | None = None


def _check_lenslets(p: int, n_lenslets: int) -> int:
    """``n_lenslets`` checked against the pupil grid ``P = p``: it must divide ``P`` with at
    least 2 pupil pixels per subaperture."""
    n = check_int("n_lenslets", n_lenslets, minimum=1)
    if p % n:
        divisors = [k for k in range(1, p // 2 + 1) if p % k == 0]
        raise ValueError(f"n_lenslets={n}: must divide the pupil grid P={p} (allowed: {divisors})")
    if p // n < 2:
        raise ValueError(
            f"n_lenslets={n}: each subaperture needs at least 2 x 2 pupil pixels "
            f"(P / n_lenslets >= 2 with P={p})"
        )
    return n


class ShackHartmann:
    """A Shack-Hartmann sensor on a pupil grid (see the module notes for the conventions).

    Parameters
    ----------
    pupil : Pupil
        The pupil grid; subapertures are ``P / n_lenslets`` pixels wide.
    n_lenslets : int
        Lenslets across the pupil, ``n`` (must divide ``P``, with at least 2 pixels per
        subaperture).
    model : {"diffractive", "geometric"}, default "diffractive"
        ``"diffractive"`` (FFT spots, centre of gravity) or ``"geometric"`` (mean gradient).
    padding : int, default 2
        Zero-padding factor of each subaperture field (integer >= 1; spot bins are
        ``lambda f / (padding d)``).
    threshold : float, default 0.0
        Centre-of-gravity threshold as a fraction of each spot's maximum, in ``[0, 1)``;
        pixels below it are set to zero. 0 disables it.
    min_illumination : float, default 0.5
        Minimum fraction of a subaperture's pixels inside the aperture for it to be used,
        in ``(0, 1]``.
    detector : Detector, optional
        A :class:`Detector` reading the spot images (diffractive model only). Its frame is
        the set of all valid spot images: ``photons`` is the expected total over them.
    pixels_per_lenslet : int, optional
        Detector pixels across each spot image, ``L``; must divide ``M = padding * P / n``
        (binning by ``M / L``). Default ``M`` (no binning).
    calibrate_gain : bool, default True
        Measure and divide out the centroid gain in :meth:`calibrate` (diffractive model).
    workers : int, optional
        FFT threads (None: all usable cores).

    Attributes
    ----------
    valid : numpy.ndarray, shape (n*n,), bool
        Valid subapertures (row-major index ``row * n + col``).
    valid_indices : numpy.ndarray, shape (n_valid,), int
        Indices of the valid subapertures.
    illumination : numpy.ndarray, shape (n*n,), float64
        Illuminated fraction of every subaperture.
    subaperture_width : float
        Subaperture width ``d`` in m.
    slope_per_pixel : float
        rad/m of mean phase gradient per detector pixel of spot shift (nominal).
    reference : numpy.ndarray, shape (2, n_valid), float32
        Flat-wavefront reference centroids in detector pixels (see :meth:`calibrate`).
    centroid_gain : numpy.ndarray, shape (2, n_valid), float32
        Measured over nominal centroid shift (ones unless ``calibrate_gain``).
    j2_flat : numpy.ndarray, shape (n_valid,), float32, or None
        Flat-wavefront J2 of each subaperture (None for the geometric model).
    """

    def __init__(
        self,
        pupil: Pupil,
        n_lenslets: int,
        model: str = "diffractive",
        padding: int = 2,
        threshold: float = 0.0,
        min_illumination: float = 0.5,
        detector: Detector | None = None,
        pixels_per_lenslet: int | None = None,
        calibrate_gain: bool = True,
        workers: int | None = None,
    ) -> None:
        if not isinstance(pupil, Pupil):
            raise TypeError(f"pupil={pupil!r}: expected a dspgd.optics.pupil.Pupil")
        self.pupil = pupil
        self.n_lenslets = _check_lenslets(pupil.n_pix, n_lenslets)
        self.model = check_choice("model", model, MODELS)
        self.padding = check_int("padding", padding, minimum=1)
        self.threshold = check_real(
            "threshold", threshold, minimum=0.0, maximum=1.0, inclusive_max=False
        )
        self.min_illumination = check_real(
            "min_illumination", min_illumination, minimum=0.0, maximum=1.0, inclusive=False
        )
        self.detector = self._checked_detector(detector)
        self.calibrate_gain = bool(calibrate_gain)
        self.workers = default_workers() if workers is None else check_int("workers", workers)
        self._set_spot_grid(pixels_per_lenslet)
        self._select_subapertures()
        self._set_spot_model()
        self.reference = np.zeros((2, self.n_valid), dtype=np.float32)
        self.centroid_gain = np.ones((2, self.n_valid), dtype=np.float32)
        self.j2_flat: np.ndarray | None = None
        self._j2_norm = 1.0
        self.calibrate()

    # --- construction ----------------------------------------------------------------------

    def _checked_detector(self, detector: Detector | None) -> Detector | None:
        """The detector argument, checked against the model."""
        if detector is not None and not isinstance(detector, Detector):
            raise TypeError(f"detector={detector!r}: expected a dspgd.sensors.detector.Detector")
        if detector is not None and self.model == "geometric":
            raise ValueError(
                "detector: the geometric model forms no spot images; use model='diffractive'"
            )
        return detector

    def _set_spot_grid(self, pixels_per_lenslet: int | None) -> None:
        """The sizes of a subaperture, its spot image and its detector pixels."""
        m = self.pupil.n_pix // self.n_lenslets
        #: Pupil pixels across a subaperture, ``m``.
        self.sub_pixels = m
        #: FFT samples across a spot image, ``M = padding * m``.
        self.fft_size = self.padding * m
        if pixels_per_lenslet is None:
            pixels_per_lenslet = self.fft_size
        check_int("pixels_per_lenslet", pixels_per_lenslet, minimum=1)
        if self.fft_size % pixels_per_lenslet:
            raise ValueError(
                f"pixels_per_lenslet={pixels_per_lenslet}: must divide the FFT grid "
                f"padding * P / n_lenslets = {self.fft_size}"
            )
        #: Detector pixels across a spot image, ``L``.
        self.pixels_per_lenslet = int(pixels_per_lenslet)
        #: FFT bins per detector pixel (per axis), ``b = M / L``.
        self.binning = self.fft_size // self.pixels_per_lenslet
        #: Subaperture width ``d`` in metres.
        self.subaperture_width = self.pupil.diameter / self.n_lenslets
        #: rad/m of mean phase gradient per detector pixel of spot shift (nominal).
        self.slope_per_pixel = 2 * np.pi * self.binning / (self.padding * self.subaperture_width)

    def _select_subapertures(self) -> None:
        """The valid subapertures and the gather indices of their pupil pixels."""
        p, n, m = self.pupil.n_pix, self.n_lenslets, self.sub_pixels
        blocks = self.pupil.mask.reshape(n, m, n, m).transpose(0, 2, 1, 3).reshape(n * n, m * m)
        #: Illuminated fraction of every subaperture, ``(n*n,)`` float64.
        self.illumination = blocks.mean(axis=1)
        #: Valid subapertures, ``(n*n,)`` bool (row-major index ``row * n + col``).
        self.valid = self.illumination >= self.min_illumination
        #: Indices of the valid subapertures, ``(n_valid,)``.
        self.valid_indices = np.flatnonzero(self.valid)
        if self.n_valid == 0:
            raise ValueError(
                f"min_illumination={self.min_illumination}: no subaperture of the {n} x {n} "
                f"array is that well illuminated (max fraction {self.illumination.max():.3f})"
            )
        pix = np.arange(p * p).reshape(n, m, n, m).transpose(0, 2, 1, 3).reshape(n * n, m * m)
        self._idx = np.ascontiguousarray(pix[self.valid])  # (n_valid, m*m) into P*P
        self._flat_zero = np.zeros((1, p, p), dtype=np.float32)

    def _set_spot_model(self) -> None:
        """The spot transform (owned by the sensor), the centring ramp, the amplitude blocks,
        the detector pixel coordinates and, for the geometric model, its coefficients."""
        m, mm = self.sub_pixels, self.fft_size
        # 1/m^2: the flat, fully illuminated spot has unit on-axis intensity. The ramp
        # exp(i pi (M-1) r / M) per axis shifts the spectrum by (M-1)/2 bins: the optical axis
        # lands on the centre of the M x M image (fftshift, plus half a bin when M is even, so
        # the window is symmetric about the axis and the centroid response is odd).
        #: Spot transform: ``"mft"`` (two matrix products per frame) or ``"fft"`` (zero-padded
        #: FFTs), whichever :func:`~dspgd.optics.fourier.plan_transform` finds cheaper (the MFT
        #: up to ``M = 16`` at ``padding = 2``). Both give the same spots within 1e-6 of the
        #: brightest (tests/test_fast_paths.py).
        self.transform = plan_transform(m, mm, mm, mm).method
        self._mft_op = MatrixFourierTransform.padded_fft_bins(m, mm)
        r = np.arange(m)
        ramp = np.exp(1j * np.pi * (mm - 1) / mm * np.add.outer(r, r)) / m**2
        self._block_ramp = ramp.astype(np.complex64)
        self._amp = self._gather(self.pupil.amplitude[None])[0] * self._block_ramp
        #: Detector pixel centres from the optical axis (image centre), detector pixels, ``(L,)``.
        self.pixel_coords = (
            np.arange(self.pixels_per_lenslet) - (self.pixels_per_lenslet - 1) / 2
        ).astype(np.float32)
        uy, ux = np.meshgrid(self.pixel_coords, self.pixel_coords, indexing="ij")
        self._wx = ux.ravel().copy()  # x coordinate of every pixel of a flattened spot image
        self._wy = uy.ravel().copy()
        if self.model == "geometric":  # finite-difference coefficients
            a = self._gather(self.pupil.amplitude[None])[0].astype(np.float64)
            self._geo = self._difference_coefficients(a).astype(np.float32)

    # --- geometry --------------------------------------------------------------------------

    @property
    def n_valid(self) -> int:
        """int: number of valid subapertures (of ``valid_indices``, fixed at construction)."""
        return int(self.valid_indices.size)

    @property
    def n_subapertures(self) -> int:
        """int: all subapertures, ``n * n``."""
        return self.n_lenslets**2

    def subaperture_centres(self, valid_only: bool = True) -> np.ndarray:
        """Subaperture centres ``(x, y)`` in m.

        Centre of subaperture ``(i, j)``: ``((j + 1/2) d - D/2, (i + 1/2) d - D/2)``, the centre
        of actuator ``i * N + j`` of a matched mirror.

        Parameters
        ----------
        valid_only : bool, default True
            Only the valid subapertures; False gives all ``n * n``.

        Returns
        -------
        numpy.ndarray, shape (n_valid, 2) or (n*n, 2), float64
            ``(x, y)`` of each subaperture centre, in m.
        """
        n, d = self.n_lenslets, self.subaperture_width
        c = (np.arange(n) + 0.5) * d - self.pupil.diameter / 2
        yy, xx = np.meshgrid(c, c, indexing="ij")
        xy = np.stack([xx.ravel(), yy.ravel()], axis=1)
        return xy[self.valid_indices] if valid_only else xy

    # --- internals -------------------------------------------------------------------------

    def _gather(self, values: np.ndarray) -> np.ndarray:
        """``(B, P, P)`` -> ``(B, n_valid, m, m)`` float32 blocks of the valid subapertures."""
        v = np.asarray(values, dtype=np.float32).reshape(values.shape[0], -1)
        m = self.sub_pixels
        return np.take(v, self._idx, axis=1).reshape(v.shape[0], self.n_valid, m, m)

    def _difference_coefficients(self, a: np.ndarray) -> np.ndarray:
        """Linear map phase block -> mean finite-difference gradient (rad/m).

        ``a``: amplitude blocks ``(..., n_valid, m, m)``; each adjacent pixel pair is weighted
        by ``a_i a_j``. Returns ``(..., 2, n_valid, m*m)`` (x row, y row), float64."""
        dx = self.pupil.pixel_scale
        wx = a[..., :, 1:] * a[..., :, :-1]
        wy = a[..., 1:, :] * a[..., :-1, :]
        cx = np.zeros_like(a)
        cy = np.zeros_like(a)
        cx[..., :, 1:] += wx
        cx[..., :, :-1] -= wx
        cy[..., 1:, :] += wy
        cy[..., :-1, :] -= wy
        nx = wx.sum(axis=(-2, -1))[..., None, None] * dx
        ny = wy.sum(axis=(-2, -1))[..., None, None] * dx
        cx = np.divide(cx, nx, out=np.zeros_like(cx), where=nx > 0)
        cy = np.divide(cy, ny, out=np.zeros_like(cy), where=ny > 0)
        c = np.stack([cx, cy], axis=-4)
        return c.reshape(c.shape[:-2] + (-1,))

    def _spots(self, phase_blocks: np.ndarray, amp_blocks: np.ndarray) -> np.ndarray:
        """Noiseless spot images ``(B, n_valid, L, L)`` float32 from gathered blocks."""
        field = pupil_field(phase_blocks, amp_blocks)
        if self.transform == "mft":
            with single_thread_blas():  # one small product per frame: bound by memory
                f = self._mft_op.forward(field)
            img = np.square(f.real)
            img += np.square(f.imag)
        else:
            # rows first on the m non-zero rows only, then columns: padded rows cost nothing;
            # the FFT library of the backend (FFTW by default: blocks of 16 spots of
            # 32 x 32 for 8 x 8 lenslets on 128 x 128, 2.4x faster than scipy.fft's loop),
            # the intensity formed from each block's output (no complex copy)
            img = padded_intensity(field, self.fft_size, self.workers)
        b = self.binning
        if b > 1:
            s = img.shape[:-2] + (self.pixels_per_lenslet, b, self.pixels_per_lenslet, b)
            img = img.reshape(s).sum(axis=(-3, -1))
        return img

    def _read(self, img: np.ndarray, rng: BatchRNG | int | None, noise: bool) -> np.ndarray:
        """Apply the detector to ``(R, ..., n_valid, L, L)`` images (axis 0 = realizations)."""
        if self.detector is None:
            return img
        if noise:
            return self.detector.read(img, rng, frame_ndim=3)
        return self.detector.noiseless(img, frame_ndim=3)

    def _cog(self, img: np.ndarray) -> np.ndarray:
        """Raw centres of gravity ``(..., 2, n_valid)`` in detector pixels from the optical axis
        of ``(..., n_valid, L, L)`` images (:func:`~dspgd.sensors.centroids.centre_of_gravity`)."""
        flat = img.reshape(img.shape[:-2] + (-1,))
        return centre_of_gravity(flat, self._wx, self._wy, self.threshold)

    def _sharpness(self, img: np.ndarray) -> np.ndarray:
        """``sum I^2 / (sum I)^2`` per spot, ``(..., n_valid)`` float32 (unnormalised)."""
        return spot_sharpness(img.reshape(img.shape[:-2] + (-1,)))

    def _raw_centroids_noiseless(
        self, phase: np.ndarray, detector: bool = True
    ) -> tuple[np.ndarray, np.ndarray | None]:
        """Raw centroids ``(B, 2, n_valid)`` and unnormalised sharpness of ``(B, P, P)`` phases
        with the pupil amplitude and (if ``detector``) the detector's deterministic response."""
        if self.model == "geometric":
            blocks = self._gather(phase).reshape(phase.shape[0], 1, self.n_valid, -1)
            g = (blocks * self._geo).sum(axis=-1)
            return g / np.float32(self.slope_per_pixel), None
        img = self._spots(self._gather(phase), self._amp)
        if detector:
            img = self._read(img, None, noise=False)
        return self._cog(img), self._sharpness(img)

    # --- calibration -----------------------------------------------------------------------

    def calibrate(self) -> np.ndarray:
        """Measure the flat-wavefront reference centroids ``(S_x0, S_y0)`` and store them.

        Noise-free (the detector's deterministic response only). Also stores ``j2_flat``
        (``(n_valid,)``, the flat-wavefront J2) and, when ``calibrate_gain`` is set, the
        diffractive model's ``centroid_gain`` (``(2, n_valid)``: measured over nominal centroid
        shift for a push-pull tilt of ``GAIN_CALIBRATION_SHIFT`` FFT bins along x and along y,
        on ideal spot images with the threshold: an optical property, measured without the
        detector, whose quantisation would hide so small a shift in faint subapertures).
        Called by the constructor; call it again after changing ``threshold`` or ``detector``.

        Returns
        -------
        numpy.ndarray, shape (2, n_valid), float32
            The reference centroids in detector pixels (also stored as ``reference``).
        """
        p = self.pupil.n_pix
        ref, _ = self._raw_centroids_noiseless(self._flat_zero)
        self.reference = ref[0].astype(np.float32)
        self.centroid_gain = np.ones((2, self.n_valid), dtype=np.float32)
        if self.model == "geometric":
            self.j2_flat = None
            return self.reference

        # J2 of an ideal flat, fully illuminated subaperture (no detector): the normaliser
        m = self.sub_pixels
        full = self._spots(np.zeros((1, 1, m, m), np.float32), self._block_ramp[None, None])
        self._j2_norm = float(self._sharpness(full)[0, 0])
        _, s = self._raw_centroids_noiseless(self._flat_zero)
        self.j2_flat = (s[0] / np.float32(self._j2_norm)).astype(np.float32)

        if self.calibrate_gain:
            shift = GAIN_CALIBRATION_SHIFT
            g = 2 * np.pi * shift / (self.padding * self.subaperture_width)
            x, y = self.pupil.xy
            tilts = np.stack([g * x, -g * x, g * y, -g * y]).astype(np.float32)
            c, _ = self._raw_centroids_noiseless(tilts.reshape(4, p, p), detector=False)
            nominal = 2 * shift / self.binning  # push-pull swing in detector pixels
            gain = np.stack([c[0, 0] - c[1, 0], c[2, 1] - c[3, 1]]) / nominal
            if not np.all(np.isfinite(gain)) or np.any(gain <= 0.05):
                raise RuntimeError(
                    f"centroid gain calibration failed (min gain {np.nanmin(gain):.3g}); "
                    "check threshold / detector, or pass calibrate_gain=False"
                )
            self.centroid_gain = gain.astype(np.float32)
        return self.reference

    # --- measurement -----------------------------------------------------------------------

    def measure(
        self,
        phase: np.ndarray,
        amplitude: np.ndarray | None = None,
        rng: BatchRNG | int | None = None,
        return_spots: bool = False,
        noise: bool = True,
    ) -> ShackHartmannReading:
        """One sensor frame per phase screen.

        Parameters
        ----------
        phase : numpy.ndarray, shape (..., P, P)
            Pupil phase in rad (e.g. ``(B, P, P)``).
        amplitude : numpy.ndarray, shape (P, P) or (..., P, P), optional
            Field amplitude on the grid, replacing ``pupil.amplitude`` (include the
            aperture). Default: the pupil transmission. The valid set is fixed by
            ``pupil.mask``.
        rng : BatchRNG or int or None, optional
            Detector noise source (a :class:`BatchRNG` over the first leading axis, or a seed);
            required when the detector is noisy.
        return_spots : bool, default False
            Also return the detector spot images (diffractive model).
        noise : bool, default True
            False: the detector's deterministic response only (exposure, saturation,
            quantisation), no random draws and no ``rng`` needed (noiseless reference frames).

        Returns
        -------
        ShackHartmannReading
            Arrays of shape ``(..., 2, n_valid)`` / ``(..., n_valid)``.
        """
        p = self.pupil.n_pix
        check_shape("phase", phase, (p, p))
        phase = np.asarray(phase)
        lead = phase.shape[:-2]
        ph = phase.reshape(-1, p, p)
        nb = ph.shape[0]
        if amplitude is not None:
            check_shape("amplitude", amplitude, (p, p))
            amplitude = np.asarray(amplitude, dtype=np.float32)
            if amplitude.size == p * p:
                amplitude = amplitude.reshape(1, p, p)
            else:
                try:
                    amplitude = np.broadcast_to(amplitude, phase.shape).reshape(nb, p, p)
                except ValueError:
                    raise ValueError(
                        f"amplitude has shape {amplitude.shape}: expected (P, P) or a shape "
                        f"broadcastable to phase's {phase.shape}"
                    ) from None

        if self.model == "geometric":
            blocks = self._gather(ph).reshape(nb, 1, self.n_valid, -1)
            if amplitude is None:
                coef = self._geo  # (2, n_valid, m*m)
            else:  # (1 or B, 2, n_valid, m*m)
                a = self._gather(amplitude).astype(np.float64)
                coef = self._difference_coefficients(a).astype(np.float32)
            slopes = (blocks * coef).sum(axis=-1)
            cent = slopes / np.float32(self.slope_per_pixel) - self.reference
            j2 = spots = None
        else:
            amp = self._amp if amplitude is None else self._gather(amplitude) * self._block_ramp
            img = self._spots(self._gather(ph), amp)
            if self.detector is not None:
                # axis 0 = realizations (first leading axis), then frames of each realization
                r = img.reshape((lead[0] if lead else 1, -1) + img.shape[1:])
                img = self._read(r, rng, noise=noise).reshape(img.shape)
            cent = self._cog(img) - self.reference
            slopes = cent * (np.float32(self.slope_per_pixel) / self.centroid_gain)
            j2 = self._sharpness(img) / np.float32(self._j2_norm)
            spots = img.reshape(lead + img.shape[1:]) if return_spots else None

        sr = np.hypot(cent[:, 0], cent[:, 1])
        out = lead + (2, self.n_valid)
        return ShackHartmannReading(
            centroids=cent.reshape(out),
            slopes=slopes.reshape(out),
            sr=sr.reshape(lead + (self.n_valid,)),
            j2=None if j2 is None else j2.reshape(lead + (self.n_valid,)),
            spots=spots,
        )

    def mosaic(self, spots: np.ndarray) -> np.ndarray:
        """Tile spot images into the full detector frame, for display.

        Parameters
        ----------
        spots : numpy.ndarray, shape (..., n_valid, L, L)
            Spot images, as in :attr:`ShackHartmannReading.spots`.

        Returns
        -------
        numpy.ndarray, shape (..., n L, n L)
            The detector frame (invalid subapertures dark), row = y; dtype of ``spots``.
        """
        spots = np.asarray(spots)
        n, ll = self.n_lenslets, self.pixels_per_lenslet
        check_shape("spots", spots, (self.n_valid, ll, ll))
        lead = spots.shape[:-3]
        full = np.zeros(lead + (n * n, ll, ll), dtype=spots.dtype)
        full[..., self.valid_indices, :, :] = spots
        full = full.reshape(lead + (n, n, ll, ll))
        nd = len(lead)
        axes = tuple(range(nd)) + (nd, nd + 2, nd + 1, nd + 3)
        return full.transpose(axes).reshape(lead + (n * ll, n * ll))
