"""Local metrics: a wavefront sensor's readings as one value per sensor channel.

The decoupled methods (DSPGD2-4, m-DSPGD) see, beside the global far-field metric, one local
metric per sensor channel, registered onto the actuators (paper §2.3, §3.2):

* :class:`PDIIntensity`: per-region fringe intensity of a point-diffraction interferometer
  (DSPGD2-PDI, Eq. 19, maximised);
* :class:`SubapertureRadius`: Shack-Hartmann centroid displacement ``S_r`` (Eq. 18,
  minimised);
* :class:`SubapertureSharpness`: per-subaperture ``J2`` of the Shack-Hartmann spots (DSPGD3,
  maximised).

Each adapter has ``size`` (channels), ``maximize``, ``registration`` (``(size, n_actuators)``
weights from :func:`dspgd.geometry.registration_matrix`) and ``evaluate(phase, rng, noise)``.
"""

from __future__ import annotations

import numpy as np

from dspgd._linalg import rowwise_matmul
from dspgd._validation import check_choice
from dspgd.geometry import normalize_columns, registration_matrix
from dspgd.random import BatchRNG

__all__ = ["PDIIntensity", "SubapertureRadius", "SubapertureSharpness"]


class PDIIntensity:
    """Local metrics from a point-diffraction interferometer: per-region fringe intensity
    (DSPGD2-PDI, maximised). The PDI's regions are an ``n_sensor x n_sensor`` block split.

    Parameters
    ----------
    pdi : PointDiffractionInterferometer
        The sensor, with ``n_sensor x n_sensor`` block regions.
    n_sensor : int
        Regions across the pupil.
    n_mirror : int
        Actuators across the mirror.

    Attributes
    ----------
    size : int
        Number of local metrics, ``n_sensor**2``.
    registration : numpy.ndarray, shape (n_sensor**2, n_mirror**2), float64
        Weights from the regions to the actuators (:func:`registration_matrix`).
    """

    maximize = True

    def __init__(self, pdi, n_sensor: int, n_mirror: int) -> None:
        self.pdi = pdi
        self.n_sensor = n_sensor
        self.size = n_sensor**2
        self.registration = registration_matrix(n_sensor, n_mirror)

    def evaluate(
        self, phase: np.ndarray, rng: BatchRNG | None = None, noise: bool = True
    ) -> np.ndarray:
        """The local metrics of pupil phases.

        Parameters
        ----------
        phase : numpy.ndarray, shape (B, P, P)
            Pupil phase in rad.
        rng : BatchRNG, optional
            Detector noise source (needed by a noisy detector).
        noise : bool, default True
            False: the detector's deterministic response only.

        Returns
        -------
        numpy.ndarray, shape (B, size), float32
            Mean interferogram intensity of each region.
        """
        return self.pdi.measure(phase, rng=rng, noise=noise).intensity


class _ShackHartmannLocal:
    """A per-subaperture Shack-Hartmann quantity as local metrics (see the subclasses)."""

    maximize: bool

    def __init__(
        self, sh, n_mirror: int, reduction: str = "rss", geometry: str = "centred"
    ) -> None:
        check_choice("reduction", reduction, ("rss", "weighted"))
        self.sh = sh
        n = sh.n_lenslets
        valid = np.asarray(sh.valid)
        # only illuminated subapertures report: each actuator averages those it has
        reg = normalize_columns(registration_matrix(n, n_mirror, geometry)[valid])
        self.geometry = geometry
        if reduction == "weighted":
            self.size = int(valid.sum())
            self.registration = reg
            self._membership = None
        else:  # "rss": combine subapertures inside each actuator cell before the metric
            member = (reg > 0).T.astype(np.float32)  # (n_act, n_valid_sub)
            self.size = n_mirror**2
            self.registration = np.eye(self.size)
            self._membership = member
        self.reduction = reduction

    def evaluate(
        self, phase: np.ndarray, rng: BatchRNG | None = None, noise: bool = True
    ) -> np.ndarray:
        """The local metrics of pupil phases.

        Parameters
        ----------
        phase : numpy.ndarray, shape (B, P, P)
            Pupil phase in rad.
        rng : BatchRNG, optional
            Detector noise source (needed by a noisy detector).
        noise : bool, default True
            False: the detector's deterministic response only.

        Returns
        -------
        numpy.ndarray, shape (B, size), float32
            ``S_r`` (detector pixels) or normalised ``J2``, per subaperture or combined per
            actuator.
        """
        values = self._values(self.sh.measure(phase, rng=rng, noise=noise))
        if self._membership is None:
            return values
        return self._combine(values.astype(np.float32))


class SubapertureRadius(_ShackHartmannLocal):
    """Local metrics from a Shack-Hartmann: centroid displacement ``S_r`` (Eq. 18, minimised).

    ``reduction="rss"`` gives each actuator the root sum of squares of the centroid
    displacements of the subapertures in its cell (Eq. 29; for a matched centred sensor this
    is ``S_r`` itself); ``"weighted"`` passes the per-subaperture ``S_r`` and lets the
    registration average them (Eq. 28).

    ``geometry`` is the registration of mirror and lenslets (:func:`registration_matrix`):
    ``"centred"`` (actuators at subaperture centres, the paper's matched layout) or
    ``"fried"`` (an (N+1) x (N+1) mirror with actuators on the subaperture corners). In the
    centred layout an actuator's symmetric bump adds no mean slope to its own subaperture, so
    its ``S_r`` does not respond to it at first order and DSPGD2-SH stalls; in the Fried
    layout every actuator tilts the four subapertures around it (docs/methods.md).

    Parameters
    ----------
    sh : ShackHartmann
        The sensor (``n x n`` lenslets, its valid subapertures report).
    n_mirror : int
        Actuators across the mirror.
    reduction : {"rss", "weighted"}, default "rss"
        How the subapertures of each actuator cell combine (see above).
    geometry : {"centred", "fried"}, default "centred"
        Registration of mirror and lenslets (:func:`registration_matrix`).

    Attributes
    ----------
    size : int
        Number of local metrics: ``n_mirror**2`` for ``"rss"``, the valid subapertures for
        ``"weighted"``.
    registration : numpy.ndarray, shape (size, n_mirror**2), float64
        Weights from the local metrics to the actuators.
    """

    maximize = False

    def _values(self, reading) -> np.ndarray:
        return reading.sr

    def _combine(self, sr: np.ndarray) -> np.ndarray:
        return np.sqrt(rowwise_matmul(sr**2, self._membership.T))


class SubapertureSharpness(_ShackHartmannLocal):
    """Local metrics from a Shack-Hartmann: per-subaperture ``J2`` of the spot (DSPGD3,
    maximised); with a finer sensor, summed over the subapertures of each actuator cell.

    Parameters
    ----------
    sh : ShackHartmann
        The sensor (``n x n`` lenslets, its valid subapertures report).
    n_mirror : int
        Actuators across the mirror.
    reduction : {"rss", "weighted"}, default "rss"
        How the subapertures of each actuator cell combine (see above).
    geometry : {"centred", "fried"}, default "centred"
        Registration of mirror and lenslets (:func:`registration_matrix`).

    Attributes
    ----------
    size : int
        Number of local metrics: ``n_mirror**2`` for ``"rss"``, the valid subapertures for
        ``"weighted"``.
    registration : numpy.ndarray, shape (size, n_mirror**2), float64
        Weights from the local metrics to the actuators.
    """

    maximize = True

    def _values(self, reading) -> np.ndarray:
        return reading.j2

    def _combine(self, j2: np.ndarray) -> np.ndarray:
        return rowwise_matmul(j2, self._membership.T)
