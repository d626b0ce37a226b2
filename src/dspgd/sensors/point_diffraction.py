"""Point-diffraction interferometer (PDI): a pinhole makes its own reference wave.

Model (Smartt & Steel 1975; paper §2.3)
---------------------------------------
The beam ``E = A exp(i phi)`` on the pupil grid (``A`` the pupil amplitude) is focused onto a
semi-transparent plate with a pinhole on the axis. The pinhole, of diameter ``d`` (in units of
``lambda / D``), passes the centre of the focal spot; the light it lets through diverges into a
nearly spherical reference wave, which on the (re-imaged) pupil grid is

    E_ref = F^-1[ M * F[E] ]        restricted to the aperture,

with ``F`` the zero-padded FFT (``Q = padding * P`` samples, focal pixel
``lambda / (padding D)``) and ``M`` the pinhole transmission on the focal grid (area-weighted
for the pixels its edge crosses, see :data:`PINHOLE_OVERSAMPLING`). The plate transmits the
aberrated beam attenuated by the amplitude transmission ``t``; the two interfere:

    I = | t E + g E_ref |^2        on the pupil grid, shape (B, P, P), float32,

``g`` an optional reference gain (1 by default). ``I`` is in units of the incident intensity
(``|E|^2 = 1`` inside a clear aperture of unit amplitude).

Physics the model keeps (and the tests check)
---------------------------------------------
* Piston: ``E -> E exp(i c)`` gives ``E_ref -> E_ref exp(i c)``; ``I`` does not depend on it.
* A pinhole much larger than the PSF passes everything: ``E_ref = E`` and
  ``I = |t + g|^2 A^2``, a flat field.
* Small phase: for a real, centro-symmetric pinhole ``I(-phi) = I(phi)``, so the change of
  ``I`` is quadratic in ``phi`` (no linear term):
  ``dI = (t A phi + g psi)^2 - (t A + g R0)(t A phi^2 + g chi) + O(phi^4)`` with ``R0, psi,
  chi`` the pinhole-filtered ``A, A phi, A phi^2``.
* Flat is best: when the pinhole's diffraction kernel ``h`` (``E_ref = h * E``) is positive
  for every separation inside the aperture (``|dx| <= D``), ``|E_ref(x)| <= E_ref,flat(x)``
  and ``I(x) <= I_flat(x)`` at every pixel, so the interferogram and every per-region mean of
  it (the local metrics ``j_n`` of DSPGD2-PDI, paper Eq. 19) is maximal for a flat wavefront
  (at any piston). For a continuous disc of diameter ``d`` lambda/D, ``h`` has its first zero
  at ``1.22 D / d``: the condition holds for ``d <~ 1.2``; for the default ``d = 1`` on the
  padding-2 grid ``min h / h(0) = 0.001`` (0.13 at padding 3).
* Fringes: ``I = t^2 A^2 + g^2 |E_ref|^2 + 2 t g A |E_ref| cos(phi - arg E_ref)``. A tilt of
  ``m lambda/D`` moves the spot off the pinhole: the reference gets weak and ``I`` shows
  straight fringes, exactly ``m`` periods across ``D`` when the pinhole lies within one focal
  pixel (``E_ref`` is then a plane wave); a wider pinhole samples the tilted spot's slope and
  its reference follows part of the tilt.

The physical plate (transmission ``t`` outside the hole, 1 inside) gives
``t E + (1 - t) E_ref``: pass ``reference_gain=1 - t`` for it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from dspgd._linalg import rowwise_matmul
from dspgd._validation import check_choice, check_int, check_real, check_shape
from dspgd.backend import fftfreq
from dspgd.optics.fourier import (
    MatrixFourierTransform,
    dft_matrix,
    fft2_padded,
    ifft2_cropped,
    plan_transform,
    pupil_field,
)
from dspgd.optics.pupil import Pupil
from dspgd.sensors.regions import Regions

#: Sub-samples per focal-pixel side used to compute the area-weighted pinhole transmission:
#: a focal pixel crossed by the pinhole edge transmits the fraction of its
#: ``PINHOLE_OVERSAMPLING**2`` sub-pixel centres that lie inside the pinhole disc (pixels wholly
#: inside transmit 1, wholly outside 0). This keeps the reference continuous in the diameter.
PINHOLE_OVERSAMPLING = 16

_METHODS = ("auto", "fft", "mft")


@dataclass
class PDIReading:
    """One PDI frame for each of ``B`` realizations (leading axes as in the phase given).

    Attributes
    ----------
    intensity : numpy.ndarray, shape (B, n_regions), float32, or None
        Mean interferogram intensity of each region, in units of the incident intensity
        (detector counts when a detector is set): the local metrics ``j_n`` (maximal for a
        flat wavefront). None without regions.
    total : numpy.ndarray, shape (B,), float32
        Mean interferogram intensity over the aperture (same units).
    interferogram : numpy.ndarray, shape (B, P, P), float32, or None
        The image ``I`` (after the detector when one is set); None unless asked for
        (``return_image=True``) or when there are no regions.
    """

    intensity: np.ndarray | None
    total: np.ndarray
    interferogram: np.ndarray | None = None


def pinhole_transmission(n_fft: int, pixel: float, diameter: float) -> np.ndarray:
    """Area-weighted transmission of a centred circular pinhole on an FFT focal grid.

    Parameters
    ----------
    n_fft : int
        Focal grid size ``Q`` (pixels).
    pixel : float
        Focal pixel size in lambda/D (``P / Q``).
    diameter : float
        Pinhole diameter in lambda/D.

    Returns
    -------
    numpy.ndarray, shape (Q, Q), float32
        Transmission in [0, 1], in unshifted FFT order (zero frequency at ``[0, 0]``, index
        ``k`` at ``fftfreq(Q) * Q * pixel`` lambda/D).
    """
    q = n_fft
    r = diameter / 2
    f = fftfreq(q) * q * pixel  # (Q,) lambda/D
    fy, fx = f[:, None], f[None, :]
    dist = np.hypot(fx, fy)
    half_diag = pixel * np.sqrt(0.5)
    mask = (dist + half_diag <= r).astype(np.float64)
    edge = np.flatnonzero((dist - half_diag <= r) & (dist + half_diag > r))
    if edge.size:
        s = PINHOLE_OVERSAMPLING
        off = ((np.arange(s) + 0.5) / s - 0.5) * pixel  # (s,)
        iy, ix = np.unravel_index(edge, (q, q))
        sy = f[iy][:, None, None] + off[None, :, None]
        sx = f[ix][:, None, None] + off[None, None, :]
        mask.flat[edge] = ((sx**2 + sy**2) <= r * r).mean(axis=(1, 2))
    return mask.astype(np.float32)


def _check_gains(transmission: float | str, reference_gain: float | str) -> None:
    """``transmission`` and ``reference_gain``: numbers in range or ``"matched"``, not both
    matched, and a matched gain only with some transmission."""
    if isinstance(transmission, str):
        check_choice("transmission", transmission, ("matched",))
    else:
        check_real("transmission", transmission, minimum=0.0, maximum=1.0)
    if not isinstance(reference_gain, str):
        check_real("reference_gain", reference_gain, minimum=0.0)
        return
    check_choice("reference_gain", reference_gain, ("matched",))
    if isinstance(transmission, str):
        raise ValueError(
            "transmission='matched' and reference_gain='matched': at most one of them "
            "may be 'matched' (give a number for the other)"
        )
    if transmission == 0:
        raise ValueError(
            "reference_gain='matched' with transmission=0: matching needs transmission > 0"
        )


def _checked_regions(regions: Regions | None, p: int) -> Regions | None:
    """``regions``: None or a :class:`Regions` on the ``p x p`` grid."""
    if regions is None:
        return None
    if not isinstance(regions, Regions):
        raise TypeError(f"regions={type(regions).__name__}: expected a Regions or None")
    if regions.n_pix != p:
        raise ValueError(f"regions.n_pix={regions.n_pix}: must equal the pupil grid size P={p}")
    return regions


def _checked_detector(detector):
    """``detector``: None or an object with a ``read`` method."""
    if detector is not None and not callable(getattr(detector, "read", None)):
        raise TypeError(
            f"detector={type(detector).__name__}: expected an object with a "
            "read(image, rng) method, or None"
        )
    return detector


class PointDiffractionInterferometer:
    """Batched point-diffraction interferometer on a pupil grid.

    Parameters
    ----------
    pupil : Pupil
        The pupil grid (``P = pupil.n_pix``).
    pinhole_diameter : float, default 1.0
        Pinhole diameter in units of ``lambda / D`` (> 0; default 1.0, inside the Airy core so
        that the reference is a clean, nearly spherical wave). The focal pixel is
        ``lambda / (padding D)``; the pinhole edge is area-weighted on it.
    padding : float, default 2
        Zero-padding factor ``q >= 1`` of the focusing FFT: ``Q = round(q P)`` focal samples.
    transmission : float or "matched", default "matched"
        Amplitude transmission ``t`` of the plate for the aberrated beam, in [0, 1], or
        ``"matched"`` (default): ``t = g mean|E_ref,flat| / mean A`` over the aperture, so that
        for a flat wavefront the two beams have equal mean amplitude -- the fringe visibility is
        then ~1, the best contrast, which is how lab PDIs choose the plate density.
    reference_gain : float or "matched", default 1.0
        Factor ``g >= 0`` on the reference wave (default 1, the pinhole passes its light
        unattenuated), or ``"matched"``: ``g = t mean A / mean|E_ref,flat|`` for a given ``t``
        (not both ``"matched"``). ``1 - t`` gives the physical plate (see the module docstring).
    regions : Regions, optional
        A :class:`~dspgd.sensors.regions.Regions` on the same grid: the reading then carries
        the per-region mean intensity. None (default): the image only.
    detector : Detector, optional
        Any object with ``read(image, rng) -> counts`` (e.g. ``dspgd.sensors.detector.Detector``),
        applied to the ``(B, P, P)`` interferogram before region averaging (for more leading
        axes it is called with ``frame_ndim=2``). None: noiseless. Note that a ``Detector``
        with ``photons`` set rescales every frame to that many electrons, which removes the
        drop of the total PDI intensity with aberration; the per-region values then only carry
        the relative distribution of the light.
    method : {"auto", "fft", "mft"}, default "auto"
        ``"fft"`` (zero-padded batched FFTs), ``"mft"`` (the same DFT evaluated only on the
        focal pixels the pinhole transmits, by two small matrix products -- identical result,
        much faster for a small pinhole) or ``"auto"`` (default: ``"mft"`` when
        the cost model of :func:`~dspgd.optics.fourier.plan_transform` finds it cheaper: a
        pinhole up to ~``0.3 Q`` focal pixels across at ``Q = 2 P``; measured at ``P = 128``,
        ``Q = 256``, ``B = 50``: 1.3 ms against 18 ms for the default pinhole).
    workers : int, default -1
        FFT threads (-1: all cores).

    Attributes
    ----------
    n_fft : int
        Focal grid size ``Q``.
    focal_pixel : float
        Focal pixel size in lambda/D (``P / Q``).
    pinhole : numpy.ndarray, shape (Q, Q), float32
        Pinhole transmission on the focal grid, unshifted FFT order.
    reference_flat : numpy.ndarray, shape (P, P), complex64
        Reference wave for the flat wavefront and pupil amplitude (before the gain ``g``).
    transmission, reference_gain : float
        The resolved ``t`` and ``g``.
    flat_total : float
        Sum of the noiseless flat-wavefront interferogram over the grid (the detector's
        exposure reference).
    """

    def __init__(
        self,
        pupil: Pupil,
        pinhole_diameter: float = 1.0,
        padding: float = 2,
        transmission: float | str = "matched",
        reference_gain: float | str = 1.0,
        regions: Regions | None = None,
        detector=None,
        method: str = "auto",
        workers: int = -1,
    ) -> None:
        if not isinstance(pupil, Pupil):
            raise TypeError(f"pupil={type(pupil).__name__}: expected a dspgd.optics.Pupil")
        self.pupil = pupil
        self.pinhole_diameter = check_real(
            "pinhole_diameter", pinhole_diameter, minimum=0.0, inclusive=False
        )
        self.padding = check_real("padding", padding, minimum=1.0)
        self.workers = check_int("workers", workers)
        check_choice("method", method, _METHODS)
        _check_gains(transmission, reference_gain)
        self.regions = _checked_regions(regions, pupil.n_pix)
        self.detector = _checked_detector(detector)
        self._set_focal_grid()
        self._set_transforms(method)
        self._resolve_gains(transmission, reference_gain)
        #: Sum of the noiseless flat-wavefront interferogram over the grid (the exposure
        #: reference of the detector's photon budget).
        flat_phase = np.zeros((pupil.n_pix, pupil.n_pix), np.float32)
        self.flat_total = float(self.interferogram(flat_phase).sum(dtype=np.float64))

    # ------------------------------------------------------------------ construction
    def _set_focal_grid(self) -> None:
        """The focal grid, the pinhole on it and the aperture arrays (built once)."""
        pupil, p = self.pupil, self.pupil.n_pix
        self.n_fft = max(p, int(round(self.padding * p)))
        q = self.n_fft
        self.focal_pixel = p / q
        self.pinhole = pinhole_transmission(q, self.focal_pixel, self.pinhole_diameter)
        self._mask = pupil.mask
        self._mask_f32 = pupil.mask.astype(np.float32)
        self._amplitude = pupil.amplitude
        self._mean_weights = (self._mask_f32 / pupil.n_valid).ravel()  # aperture mean, (P*P,)

    def _set_transforms(self, method: str) -> None:
        """The planner's choice and, for the MFT, the transforms (owned by the sensor) onto the
        rows and columns of the focal grid that the pinhole touches."""
        p, q = self.pupil.n_pix, self.n_fft
        k = np.rint(fftfreq(q) * q).astype(np.int64)  # signed frequency index per bin
        rows = np.flatnonzero(self.pinhole.any(axis=1))
        cols = np.flatnonzero(self.pinhole.any(axis=0))
        #: The planner's choice and cost estimates for the pinhole's support.
        self.plan = plan_transform(p, q, len(rows), len(cols))
        self.method = self.plan.method if method == "auto" else method
        if self.method == "mft":
            # forward onto the support; the inverse is the adjoint of the 1/Q-scaled matrices
            self._mft = MatrixFourierTransform.padded_fft_bins(p, q, k[rows], k[cols])
            self._imft = MatrixFourierTransform(
                dft_matrix(p, q, k[rows], 1.0 / q), dft_matrix(p, q, k[cols], 1.0 / q)
            )
            self._pinhole_box = self.pinhole[np.ix_(rows, cols)].astype(np.complex64)

    def _resolve_gains(self, transmission: float | str, reference_gain: float | str) -> None:
        """The flat-wavefront reference and the resolved ``t`` and ``g``."""
        flat = self._amplitude.astype(np.complex64)[None]
        self.reference_flat = self.reference_wave(flat)[0]
        mean_ref = float(np.abs(self.reference_flat[self._mask]).astype(np.float64).mean())
        mean_amp = float(self._amplitude[self._mask].astype(np.float64).mean())
        if transmission == "matched":
            self.reference_gain = float(reference_gain)
            self.transmission = self.reference_gain * mean_ref / mean_amp
        elif reference_gain == "matched":
            self.transmission = float(transmission)
            if mean_ref == 0:
                raise ValueError(
                    f"reference_gain='matched': the pinhole (pinhole_diameter="
                    f"{self.pinhole_diameter}) transmits no light on this focal grid"
                )
            self.reference_gain = self.transmission * mean_amp / mean_ref
        else:
            self.transmission = float(transmission)
            self.reference_gain = float(reference_gain)

    # ------------------------------------------------------------------ fields
    def field(self, phase: np.ndarray, amplitude: np.ndarray | None = None) -> np.ndarray:
        """Pupil field ``E = A exp(i phase)`` (zero outside the aperture).

        Parameters
        ----------
        phase : numpy.ndarray, shape (..., P, P)
            Pupil phase in rad; any leading axes (e.g. ``B``).
        amplitude : numpy.ndarray, shape (P, P) or broadcastable to ``phase``, optional
            Pupil amplitude (default: the pupil's).

        Returns
        -------
        numpy.ndarray, shape (..., P, P), complex64
            The pupil field.
        """
        p = self.pupil.n_pix
        phase = np.asarray(phase)
        check_shape("phase", phase, (p, p))
        phase = phase.astype(np.float32, copy=False)
        if amplitude is None:
            amp = self._amplitude
        else:
            amp = np.asarray(amplitude)
            check_shape("amplitude", amp, (p, p))
            try:
                np.broadcast_shapes(amp.shape, phase.shape)
            except ValueError:
                raise ValueError(
                    f"amplitude has shape {amp.shape}: must broadcast to phase {phase.shape}"
                ) from None
            amp = np.where(self._mask, amp, 0).astype(np.float32)
        return pupil_field(phase, amp)

    def reference_wave(self, field: np.ndarray) -> np.ndarray:
        """Reference wave ``E_ref`` (before the gain ``g``) of pupil fields ``(..., P, P)``.

        ``F^-1[pinhole * F[field]]`` with zero padding to ``Q``, cropped to the pupil grid and
        restricted to the aperture.

        Parameters
        ----------
        field : numpy.ndarray, shape (..., P, P), complex
            Pupil fields (see :meth:`field`); any leading axes.

        Returns
        -------
        numpy.ndarray, shape (..., P, P), complex64
            The reference wave, zero outside the aperture.
        """
        p, q = self.pupil.n_pix, self.n_fft
        e = np.asarray(field, dtype=np.complex64)
        check_shape("field", e, (p, p))
        lead = e.shape[:-2]
        e = e.reshape(-1, p, p)
        if self.method == "mft":
            f = self._mft.forward(e)  # (B, Sy, Sx): F[E] on the pinhole support
            f *= self._pinhole_box
            ref = self._imft.adjoint(f)  # (B, P, P)
        else:
            f = fft2_padded(e, q, self.workers, "scipy")  # (B, Q, Q)
            f *= self.pinhole
            ref = ifft2_cropped(f, p, self.workers)
        ref *= self._mask_f32  # restrict to the aperture
        return ref.reshape(*lead, p, p)

    def interferogram(self, phase: np.ndarray, amplitude: np.ndarray | None = None) -> np.ndarray:
        """Noiseless interferogram ``I = |t E + g E_ref|^2``.

        Parameters
        ----------
        phase : numpy.ndarray, shape (..., P, P)
            Pupil phase in rad; any leading axes (e.g. ``B``).
        amplitude : numpy.ndarray, shape (P, P) or broadcastable to ``phase``, optional
            Pupil amplitude (default: the pupil's).

        Returns
        -------
        numpy.ndarray, shape (..., P, P), float32
            The interferogram, in units of the incident intensity.
        """
        e = self.field(phase, amplitude)
        z = self.reference_wave(e)
        if self.reference_gain != 1.0:
            z *= np.float32(self.reference_gain)
        e *= np.float32(self.transmission)
        z += e
        return np.square(z.real) + np.square(z.imag)

    # ------------------------------------------------------------------ measurement
    def measure(
        self,
        phase: np.ndarray,
        amplitude: np.ndarray | None = None,
        rng=None,
        return_image: bool = False,
        noise: bool = True,
    ) -> PDIReading:
        """One PDI frame per realization.

        Parameters
        ----------
        phase : numpy.ndarray, shape (B, P, P)
            Pupil phase in rad (any leading axes).
        amplitude : numpy.ndarray, shape (P, P) or broadcastable to ``phase``, optional
            Pupil amplitude; default the pupil's.
        rng : BatchRNG or int or None, optional
            Passed unchanged to ``detector.read(image, rng)`` (``int`` seed or
            :class:`~dspgd.random.BatchRNG`); unused without a detector.
        return_image : bool, default False
            Also return the ``(B, P, P)`` image (always returned when there are no regions).
        noise : bool, default True
            False: only the detector's deterministic response (exposure, clipping,
            quantisation), no random draws (for calibration frames).

        Returns
        -------
        PDIReading
            ``intensity`` ``(B, n_regions)``, ``total`` ``(B,)``, ``interferogram``
            ``(B, P, P)`` or None; float32.
        """
        image = self.interferogram(phase, amplitude)
        if self.detector is not None:
            # fixed exposure: `photons` photo-electrons for the flat-wavefront frame, so an
            # aberrated frame (less light through the fringes) holds fewer
            exposure = {"frame_ndim": 2, "reference_total": self.flat_total}
            if noise:
                counts = self.detector.read(image, rng, **exposure)
            else:
                counts = self.detector.noiseless(image, **exposure)
            image = np.asarray(counts, dtype=np.float32)
        p = self.pupil.n_pix
        total = rowwise_matmul(image.reshape(-1, p * p), self._mean_weights[:, None])[..., 0]
        total = total.reshape(image.shape[:-2])  # aperture mean
        if self.regions is None:
            return PDIReading(intensity=None, total=total, interferogram=image)
        intensity = self.regions.apply(image)
        return PDIReading(
            intensity=intensity, total=total, interferogram=image if return_image else None
        )

    def __repr__(self) -> str:
        return (
            f"PointDiffractionInterferometer(n_pix={self.pupil.n_pix}, "
            f"pinhole_diameter={self.pinhole_diameter}, padding={self.padding}, "
            f"transmission={self.transmission:.4g}, reference_gain={self.reference_gain:.4g}, "
            f"method={self.method!r})"
        )
