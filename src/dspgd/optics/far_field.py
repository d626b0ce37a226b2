"""Far field: point-spread function by zero-padded FFT, and the SPGD performance metrics.

The PSF is normalised to the diffraction-limited peak, so its maximum is the Strehl ratio
(the paper's J4, Eq. 5) and the diffraction-limited PSF peaks at 1. Focal-plane pixels are
``lambda / (q D)`` wide for a padding factor ``q``; coordinates are given in ``lambda / D``.
The optical axis (zero spatial frequency) is at pixel ``(Q/2, Q/2)`` after centring, Q = q P.

Metrics (``METRICS``), each with its sense (maximise / minimise):

=====================  ==========  ===================================================
name                   sense       definition
=====================  ==========  ===================================================
``mean_square_radius`` minimise    J1 (Eq. 2): sum r^2 I / sum I about the centroid,
                                   in (lambda/D)^2. ``power=1`` gives the paper's
                                   formula as printed (mean radius, lambda/D).
``sharpness``          maximise    J2 (Eq. 3): sum I^2, normalised to 1 at the
                                   diffraction limit.
``power_in_bucket``    maximise    J3 (Eq. 4): fraction of the total power within a
                                   radius (lambda/D) of the optical axis.
``strehl``             maximise    J4 (Eq. 5): PSF maximum over the diffraction-limited
                                   maximum (sampled on the padded grid).
``on_axis_strehl``     maximise    on-axis intensity over its diffraction-limited value,
                                   what a pinhole photodetector on axis measures:
                                   |sum A exp(i phi)|^2 / (sum A)^2 (exact, no FFT).
=====================  ==========  ===================================================
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from dspgd._validation import check_choice, check_int, check_real
from dspgd.backend import fftshift, ifftshift
from dspgd.optics.fourier import (
    MatrixFourierTransform,
    fft2_padded,
    padded_intensity_argmax,
    padded_peak_from_phase,
    pupil_field,
)
from dspgd.optics.pupil import Pupil


class FarField:
    """Fraunhofer propagation of the pupil field to the focal plane.

    Parameters
    ----------
    pupil : Pupil
        The pupil grid (``P x P`` pixels) and aperture.
    padding : int, default 2
        Zero-padding factor ``q`` (integer >= 1; 2 gives Nyquist sampling of the PSF). The
        focal plane is ``Q x Q`` pixels, ``Q = q P``, each ``1 / q`` lambda/D wide.
    workers : int or None, optional
        FFT threads (None: all usable cores).

    Attributes
    ----------
    size : int
        ``Q``, the side of the focal plane in pixels.
    coords : numpy.ndarray, shape (Q,), float64
        Focal-plane coordinates in lambda/D, the optical axis at index ``Q // 2``.
    peak_norm : float
        Peak of ``|FFT|^2`` of the unaberrated field, ``(sum A)^2``.
    """

    def __init__(self, pupil: Pupil, padding: int = 2, workers: int | None = None) -> None:
        self.pupil = pupil
        self.padding = check_int("padding", padding, minimum=1)
        self.workers = workers
        self.size = self.padding * pupil.n_pix
        self.amplitude = pupil.amplitude
        self._amp_sum = float(self.amplitude.sum())
        #: Peak of |FFT|^2 of the unaberrated field: (sum A)^2.
        self.peak_norm = self._amp_sum**2
        q = self.size
        k = (np.arange(q) - q // 2) / self.padding
        #: Focal-plane coordinates in lambda/D, shape (Q,), axis at index Q//2.
        self.coords = k
        # coordinate grids for centred PSFs and for PSFs in FFT order (axis at [0, 0])
        self._grids = {}
        for centred, kk in ((True, k), (False, ifftshift(k))):
            fx, fy = np.meshgrid(kk, kk, indexing="xy")
            self._grids[centred] = (fx, fy, (fx**2 + fy**2).astype(np.float32))
        self._coords_fft = ifftshift(k)  # coordinates of the FFT-order pixels
        self._refine: dict[int, tuple[np.ndarray, MatrixFourierTransform]] = {}
        # amplitude scaled so that |FFT|^2 is directly in units of the diffraction-limited peak
        self._amp_scaled = (self.amplitude / self._amp_sum).astype(np.float32)
        # its sum: 1 up to the float32 rounding of A / sum(A) (removed from the on-axis value)
        self._amp_scaled_sum = float(self._amp_scaled.sum(dtype=np.float64))
        self._amp_valid: np.ndarray | None = None  # A on the aperture pixels (on-axis sums)
        self._sharpness_dl: float | None = None
        self._dl_psf: np.ndarray | None = None

    def field(
        self, phase: np.ndarray, amplitude: np.ndarray | None = None, centred: bool = True
    ) -> np.ndarray:
        """Focal-plane complex field, scaled so that its squared modulus is the PSF in units
        of the diffraction-limited peak.

        Parameters
        ----------
        phase : numpy.ndarray, shape (..., P, P), float32
            Pupil phase in rad; any leading axes (e.g. the batch axis ``B``).
        amplitude : numpy.ndarray, shape (P, P) or (..., P, P), optional
            Pupil amplitude; None uses the pupil's own. A custom amplitude is scaled by the
            pupil's ``sum A``.
        centred : bool, default True
            Optical axis at ``(Q/2, Q/2)``; False leaves the FFT order (axis at ``[0, 0]``),
            which the metrics use to skip the shift.

        Returns
        -------
        numpy.ndarray, shape (..., Q, Q), complex64
            The focal-plane field.
        """
        amp = self._amp_scaled if amplitude is None else amplitude / np.float32(self._amp_sum)
        f = fft2_padded(pupil_field(phase, amp), self.size, self.workers)
        return fftshift(f, axes=(-2, -1)) if centred else f

    def psf(
        self, phase: np.ndarray, amplitude: np.ndarray | None = None, centred: bool = True
    ) -> np.ndarray:
        """PSF normalised to the diffraction-limited peak (its maximum is the Strehl ratio).

        Parameters
        ----------
        phase : numpy.ndarray, shape (..., P, P), float32
            Pupil phase in rad; any leading axes (e.g. the batch axis ``B``).
        amplitude : numpy.ndarray, shape (P, P) or (..., P, P), optional
            Pupil amplitude; None uses the pupil's own (see :meth:`field`).
        centred : bool, default True
            Optical axis at ``(Q/2, Q/2)``; False leaves the FFT order (see :meth:`field`).

        Returns
        -------
        numpy.ndarray, shape (..., Q, Q), float32
            The PSF in units of the diffraction-limited peak.
        """
        f = self.field(phase, amplitude, centred)
        out = np.square(f.real)
        out += np.square(f.imag)
        return out

    @property
    def diffraction_limited_psf(self) -> np.ndarray:
        """numpy.ndarray, shape (Q, Q), float32: the unaberrated, centred PSF, peak 1."""
        if self._dl_psf is None:
            self._dl_psf = self.psf(np.zeros(self.amplitude.shape, np.float32))
        return self._dl_psf

    @property
    def sharpness_reference(self) -> float:
        """float: ``sum I_dl^2`` of the diffraction-limited PSF (normalises J2)."""
        if self._sharpness_dl is None:
            self._sharpness_dl = float(np.sum(self.diffraction_limited_psf.astype(np.float64) ** 2))
        return self._sharpness_dl

    def on_axis_strehl(self, phase: np.ndarray, amplitude: np.ndarray | None = None) -> np.ndarray:
        """Exact on-axis Strehl ``|sum A e^{i phi}|^2 / (sum A)^2`` (no FFT).

        The field is formed in single precision and summed in double precision (1e-7
        relative).

        Parameters
        ----------
        phase : numpy.ndarray, shape (..., P, P)
            Pupil phase in rad; any leading axes (e.g. the batch axis ``B``).
        amplitude : numpy.ndarray, shape (P, P), optional
            Pupil amplitude; None uses the pupil's own.

        Returns
        -------
        numpy.ndarray, shape (...), float64
            On-axis intensity over its diffraction-limited value.
        """
        if amplitude is None:
            if self._amp_valid is None:
                self._amp_valid = self.pupil.aperture_values(self.amplitude)
            a = self._amp_valid
        else:
            a = self.pupil.aperture_values(np.broadcast_to(amplitude, np.shape(phase)[-2:]))
        v = self.pupil.aperture_values(phase)
        total = pupil_field(v, a).sum(axis=-1, dtype=np.complex128)
        return (total.real**2 + total.imag**2) / self._amp_sum**2

    def peak_strehl(
        self, phase: np.ndarray, amplitude: np.ndarray | None = None, refine: int = 16
    ) -> np.ndarray:
        """Strehl ratio at the true image peak, without PSF sampling error: ``(...)`` float64.

        The peak is located on the ``padding``-times padded PSF; the field is then re-centred
        on that pixel (a phase ramp) and evaluated by a matrix Fourier transform on a
        ``(2 refine + 1)^2`` grid spanning one PSF pixel either side, ``lambda / (2 refine q D)``
        apart, and the maximum taken. With the default (``refine=16`` at ``q=2``) the result
        is below the continuous peak by at most ~0.2 % (Airy core curvature over half a
        step). Unlike the on-axis value it is unchanged by a tilt and by 2 pi steps in the
        phase, as the paper's J4.

        Parameters
        ----------
        phase : numpy.ndarray, shape (..., P, P)
            Pupil phase in rad; any leading axes (e.g. the batch axis ``B``).
        amplitude : numpy.ndarray, shape (P, P), optional
            Pupil amplitude; None uses the pupil's own.
        refine : int, default 16
            Refine steps per PSF pixel either side of the coarse peak (>= 1).

        Returns
        -------
        numpy.ndarray, shape (...), float64
            Strehl ratio at the refined peak.
        """
        refine = check_int("refine", refine, minimum=1)
        lead, field = self._scaled_field(phase, amplitude)
        return self._refined_peak(field, refine).reshape(lead)

    def peak_and_on_axis_strehl(
        self, phase: np.ndarray, refine: int = 16
    ) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`peak_strehl` and the on-axis Strehl of the same phases, from one field.

        The peak is :meth:`peak_strehl`'s, bit for bit. The on-axis value is the sum of the
        field that the peak is found from, ``A / sum(A) exp(i phi)`` (complex64, summed in
        complex128), squared and divided by the squared sum of that amplitude (1 but for
        the float32 rounding of ``A / sum(A)``): :meth:`on_axis_strehl`'s value, rounded
        differently (its field is ``A exp(i phi)``; agreement within 2e-7 relative, checked
        in tests/test_far_field.py), without forming a second field.

        Parameters
        ----------
        phase : numpy.ndarray, shape (..., P, P)
            Pupil phase in rad; any leading axes (e.g. the batch axis ``B``).
        refine : int, default 16
            Refine steps per PSF pixel of the peak (see :meth:`peak_strehl`).

        Returns
        -------
        peak : numpy.ndarray, shape (...), float64
            Strehl ratio at the refined peak.
        on_axis : numpy.ndarray, shape (...), float64
            On-axis intensity over its diffraction-limited value.
        """
        refine = check_int("refine", refine, minimum=1)
        lead, field = self._scaled_field(phase, None)
        total = field.reshape(field.shape[0], -1).sum(axis=-1, dtype=np.complex128)
        on_axis = (total.real**2 + total.imag**2) / self._amp_scaled_sum**2
        return self._refined_peak(field, refine).reshape(lead), on_axis.reshape(lead)

    def _scaled_field(
        self, phase: np.ndarray, amplitude: np.ndarray | None
    ) -> tuple[tuple[int, ...], np.ndarray]:
        """The leading shape of ``phase`` and its field ``(n, P, P)`` complex64 with the
        amplitude over its sum (so that ``|FFT|^2`` is the PSF in Strehl units)."""
        amp = self._amp_scaled if amplitude is None else amplitude / np.float32(self._amp_sum)
        ph = np.asarray(phase, dtype=np.float32)
        p = self.pupil.n_pix
        return ph.shape[:-2], pupil_field(ph.reshape((-1, p, p)), amp)

    def _refined_peak(self, field: np.ndarray, refine: int) -> np.ndarray:
        """:meth:`peak_strehl` of scaled fields ``(n, P, P)`` (modified in place): ``(n,)``."""
        q = self.size
        iy, ix = np.divmod(padded_intensity_argmax(field, q, self.workers), q)
        xn, steps = self._refine_grid(refine)
        # move the coarse peak to zero frequency, then one fixed MFT around it
        ry = np.exp(-2j * np.pi * self._coords_fft[iy][:, None] * xn).astype(np.complex64)
        rx = np.exp(-2j * np.pi * self._coords_fft[ix][:, None] * xn).astype(np.complex64)
        field *= ry[:, :, None]
        field *= rx[:, None, :]
        local = steps.forward(field, contract_first="y")  # (B, S, S)
        return (local.real.astype(np.float64) ** 2 + local.imag.astype(np.float64) ** 2).max(
            axis=(-2, -1)
        )

    def _refine_grid(self, refine: int) -> tuple[np.ndarray, MatrixFourierTransform]:
        """Pupil coordinate (units of D) ``(P,)`` and the matrix Fourier transform onto the
        ``(S, S)`` refine grid of :meth:`peak_strehl`, cached per ``refine``."""
        if refine not in self._refine:
            p = self.pupil.n_pix
            xn = (np.arange(p) - (p - 1) / 2) / p
            steps = np.arange(-refine, refine + 1) / (refine * self.padding)  # lambda/D
            w = np.exp(-2j * np.pi * steps[:, None] * xn).astype(np.complex64)
            self._refine[refine] = (xn, MatrixFourierTransform(w, w))
        return self._refine[refine]

    # --- metrics on a PSF (..., Q, Q) as returned by psf() ---

    def strehl(self, psf: np.ndarray) -> np.ndarray:
        """J4: PSF maximum (already normalised to the diffraction-limited peak).

        Parameters
        ----------
        psf : numpy.ndarray, shape (..., Q, Q)
            PSFs as returned by :meth:`psf` (either layout).

        Returns
        -------
        numpy.ndarray, shape (...), float64
            The Strehl ratio (sampled on the padded grid).
        """
        return psf.max(axis=(-2, -1)).astype(np.float64)

    def strehl_from_phase(self, phase: np.ndarray) -> np.ndarray:
        """J4 straight from phases ``(..., P, P)``: ``(...)`` float64, the metric's fast path.

        Equals ``strehl(psf(phase))`` within 1e-6 relative (tests/test_fast_paths.py): the
        maximum of ``|F|`` (one ``hypot`` pass over the focal field, complex64) squared, instead
        of forming the whole PSF and then its maximum
        (:func:`~dspgd.optics.fourier.padded_peak_from_phase`: on FFTW the field is written
        straight into the plan's buffer). Large stacks (a WFC calibration measures 162 frames
        of 50 realizations at once) go through in blocks or chunks, so memory stays bounded.

        Parameters
        ----------
        phase : numpy.ndarray, shape (..., P, P)
            Pupil phase in rad; any leading axes (e.g. the batch axis ``B``).

        Returns
        -------
        numpy.ndarray, shape (...), float64
            The Strehl ratio (PSF maximum on the padded grid).
        """
        return padded_peak_from_phase(phase, self._amp_scaled, self.size, self.workers)

    def axis_value(self, psf: np.ndarray, centred: bool = True) -> np.ndarray:
        """PSF value on the optical axis (equals :meth:`on_axis_strehl`).

        Parameters
        ----------
        psf : numpy.ndarray, shape (..., Q, Q)
            PSFs as returned by :meth:`psf`.
        centred : bool, default True
            The PSF layout: axis at ``(Q/2, Q/2)``, or at ``[0, 0]`` (FFT order) when False.

        Returns
        -------
        numpy.ndarray, shape (...), float64
            Intensity on axis, in units of the diffraction-limited peak.
        """
        c = self.size // 2 if centred else 0
        return psf[..., c, c].astype(np.float64)

    def sharpness(self, psf: np.ndarray) -> np.ndarray:
        """J2: ``sum I^2`` normalised to 1 at the diffraction limit.

        Parameters
        ----------
        psf : numpy.ndarray, shape (..., Q, Q)
            PSFs as returned by :meth:`psf` (either layout).

        Returns
        -------
        numpy.ndarray, shape (...), float64
            The sharpness, 1 for the diffraction-limited PSF.
        """
        p = psf.astype(np.float64)
        return np.einsum("...ij,...ij->...", p, p) / self.sharpness_reference

    def power_in_bucket(
        self, psf: np.ndarray, radius: float = 1.22, centred: bool = True
    ) -> np.ndarray:
        """J3: fraction of the total power within ``radius`` of the optical axis.

        Parameters
        ----------
        psf : numpy.ndarray, shape (..., Q, Q)
            PSFs as returned by :meth:`psf`.
        radius : float, default 1.22
            Bucket radius in lambda/D (> 0; 1.22 is the first Airy zero).
        centred : bool, default True
            The PSF layout (see :meth:`psf`).

        Returns
        -------
        numpy.ndarray, shape (...), float64
            Power in the bucket over the total power, in [0, 1].
        """
        check_real("radius", radius, minimum=0.0, inclusive=False)
        inside = (self._grids[centred][2] <= radius**2).astype(np.float32)
        p = psf.astype(np.float64)
        return np.einsum("...ij,ij->...", p, inside) / p.sum(axis=(-2, -1))

    def mean_square_radius(
        self, psf: np.ndarray, power: int = 2, centred: bool = True
    ) -> np.ndarray:
        """J1: intensity-weighted mean of ``r**power`` about the centroid, in (lambda/D)**power.

        ``power=2`` is the mean-square radius (Vorontsov's metric, the name the paper uses);
        ``power=1`` is the paper's Eq. 2 as printed (mean radius). ``centred``: the PSF layout
        (in FFT order the coordinates wrap at Q/2, which is the same labelling of the field).
        Computed over the whole field of view (``P`` lambda/D wide): the Airy wings make it
        grow with the field of view, as for any camera frame.

        Parameters
        ----------
        psf : numpy.ndarray, shape (..., Q, Q)
            PSFs as returned by :meth:`psf`.
        power : {1, 2}, default 2
            Exponent of the radius.
        centred : bool, default True
            The PSF layout (see :meth:`psf`).

        Returns
        -------
        numpy.ndarray, shape (...), float64
            The intensity-weighted mean of ``r**power``, in (lambda/D)**power.
        """
        check_choice("power", power, (1, 2))
        p = psf.astype(np.float64)
        tot = p.sum(axis=(-2, -1))
        x, y = self._grids[centred][:2]
        cx = np.einsum("...ij,ij->...", p, x) / tot
        cy = np.einsum("...ij,ij->...", p, y) / tot
        if power == 2:
            # sum r^2 I about the centroid = sum (x^2 + y^2) I - (cx^2 + cy^2) sum I
            m2 = np.einsum("...ij,ij->...", p, x**2 + y**2) / tot
            return m2 - cx**2 - cy**2
        dx = x - cx[..., None, None]
        dy = y - cy[..., None, None]
        return (np.sqrt(dx**2 + dy**2) * p).sum(axis=(-2, -1)) / tot


@dataclass(frozen=True)
class Metric:
    """A far-field performance metric and its sense.

    ``evaluate(farfield, phase, **options)`` computes the metric for phases ``(..., P, P)``
    (the PSF, when one is needed, in FFT order to skip the centring shift).

    Attributes
    ----------
    name : str
        The metric's name (a key of ``METRICS``).
    maximize : bool
        True if larger is better (J2, J3, J4), False for J1.
    needs_psf : bool
        True if the metric is computed on the PSF rather than on the phase.
    """

    name: str
    maximize: bool
    needs_psf: bool
    _fn: Callable[..., np.ndarray]
    #: Optional ``(farfield, phase, **options) -> values`` that skips forming the PSF
    #: (same values as ``_fn`` on the PSF within a stated float tolerance).
    _from_phase: Callable[..., np.ndarray] | None = None

    def evaluate(self, farfield: FarField, phase: np.ndarray, **options: object) -> np.ndarray:
        """Compute the metric for pupil phases.

        Parameters
        ----------
        farfield : FarField
            The propagator (pupil, padding) that forms the PSF.
        phase : numpy.ndarray, shape (..., P, P)
            Pupil phase in rad; any leading axes (e.g. the batch axis ``B``).
        **options : int or float
            Keyword options of the metric (``radius`` for J3, ``power`` for J1).

        Returns
        -------
        numpy.ndarray, shape (...), float64
            The metric values.
        """
        if self._from_phase is not None:
            return self._from_phase(farfield, phase, **options)
        if not self.needs_psf:
            return self._fn(farfield, phase, **options)
        return self._fn(farfield, farfield.psf(phase, centred=False), **options)


def _metric_table() -> dict[str, Metric]:
    table = {
        "mean_square_radius": Metric(
            "mean_square_radius", False, True,
            lambda ff, psf, **kw: ff.mean_square_radius(psf, centred=False, **kw),
        ),
        "sharpness": Metric("sharpness", True, True, lambda ff, psf: ff.sharpness(psf)),
        "power_in_bucket": Metric(
            "power_in_bucket", True, True,
            lambda ff, psf, **kw: ff.power_in_bucket(psf, centred=False, **kw),
        ),
        "strehl": Metric(
            "strehl", True, True, lambda ff, psf: ff.strehl(psf),
            lambda ff, phase: ff.strehl_from_phase(phase),
        ),
        "on_axis_strehl": Metric(
            "on_axis_strehl", True, False, lambda ff, phase: ff.on_axis_strehl(phase)
        ),
    }  # fmt: skip
    aliases = {"J1": "mean_square_radius", "J2": "sharpness", "J3": "power_in_bucket"}
    aliases["J4"] = "strehl"
    for a, n in aliases.items():
        table[a] = table[n]
    return table


#: Metric registry by name (and the paper's aliases J1..J4).
METRICS: dict[str, Metric] = _metric_table()


def get_metric(name: str) -> Metric:
    """Look up a metric by name or alias (``J1`` .. ``J4``).

    Parameters
    ----------
    name : str
        A key of ``METRICS``.

    Returns
    -------
    Metric
        The metric and its sense.
    """
    check_choice("metric", name, tuple(METRICS))
    return METRICS[name]


def evaluate_metric(
    farfield: FarField, name: str, phase: np.ndarray, **options: object
) -> np.ndarray:
    """Evaluate a metric for pupil phases, computing a PSF only if needed.

    Parameters
    ----------
    farfield : FarField
        The propagator.
    name : str
        Metric name or alias (a key of ``METRICS``).
    phase : numpy.ndarray, shape (..., P, P)
        Pupil phase in rad; any leading axes (e.g. the batch axis ``B``).
    **options : int or float
        Keyword options of the metric (``radius`` for J3, ``power`` for J1).

    Returns
    -------
    numpy.ndarray, shape (...), float64
        The metric values.
    """
    return get_metric(name).evaluate(farfield, phase, **options)
