"""Tip/tilt stage: a steering mirror with its own tilt sensor and integrator, in front of the
deformable-mirror loop (as real AO systems have).

Model
-----
* **Mirror.** A plane over the pupil, ``phi_tt(x, y) = t_x x + t_y y`` (rad), ``x, y`` the
  pupil coordinates in metres (:attr:`Pupil.xy`), ``t = (t_x, t_y)`` in rad/m per
  realization. It adds to the residual like the deformable mirror
  (``residual = turbulence + phi_dm(u) + phi_tt``).
* **Sensor.** ``"centroid"`` (default): the far-field centroid (centre of gravity of the
  image), which for a uniformly illuminated pupil is the intensity-weighted mean phase
  gradient over the aperture (the G-tilt); computed as the geometric Shack-Hartmann with one
  lenslet spanning the pupil. ``"sh"``: the mean of the slopes of the ``channels x channels``
  geometric Shack-Hartmann (a tip/tilt loop driven from the SH mean slope). Both read a plane
  exactly: the finite differences of ``t_x x`` are ``t_x dx``.
* **Loop.** Before each measurement of the deformable-mirror loop (each
  :meth:`~dspgd.plant.simulation.SimulatedPlant.measure` call, one per controller iteration for
  every built-in method) the stage reads its sensor on the residual averaged over the frames
  of that call (their commands are ``u +- du`` or ``u``: the perturbations cancel, and a
  gradient is linear in the phase) and integrates ``t <- t - gain * s``. The frames of the
  call are then formed with the new ``t``: the DM loop sees the residual after the stage.
  The stage has its own camera; its readings are not counted in the DM loop's frames.

Use. Every method takes the stage: ``tiptilt.stage = true`` in any config (a ``[tiptilt]``
section, a configuration's ``set``, an override or a sweep axis). It matters on screens with
tilt (``aberration.kind = "kolmogorov"``): dspgd2-pdi needs it, dspgd4 and dspgd2-sh gain, the
global-metric methods neither see nor correct tilt, the WFC corrects it itself (the methods
page of the documentation, "Tip/tilt stage", has the measured numbers). The ``"sh"`` sensor's
lenslets must divide the pupil grid (a config where they do not is refused in one line).

Known answers (``tests/test_tiptilt.py``): with ``gain = 1`` a pure tilt is removed exactly in
one update, and a screen without mean gradient (defocus, astigmatism, spherical ...) leaves
the stage at 0. Coma has a mean gradient (G-tilt without Z-tilt) and moves it, as it moves a
real centroid.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from dspgd.optics.pupil import Pupil
from dspgd.parameters import check_parameters, parameter
from dspgd.sensors.shack_hartmann import ShackHartmann

#: Accepted values of ``TipTiltParameters.sensor``.
SENSORS = ("centroid", "sh")


@dataclass(frozen=True)
class TipTiltParameters:
    """The ``[tiptilt]`` section: whether the plant has a tip/tilt stage, and its loop."""

    stage: bool = parameter(
        False, kind="bool", help="a tip/tilt mirror corrects the tilt before the DM loop"
    )
    gain: float = parameter(
        1.0, kind="float", minimum=0.0, maximum=2.0, exclusive_min=True, exclusive_max=True,
        help="integrator gain of the tip/tilt loop (stable in (0, 2); 1 = deadbeat)",
    )  # fmt: skip
    sensor: str = parameter(
        "centroid", kind="str", choices=SENSORS,
        help="tip/tilt sensor: far-field centroid, or the mean Shack-Hartmann slope",
    )  # fmt: skip

    def __post_init__(self) -> None:
        check_parameters(self, prefix="tiptilt.")


class TipTiltStage:
    """Tip/tilt mirror + tilt sensor + integrator for ``B`` realizations (module docstring).

    Parameters
    ----------
    pupil : Pupil
        The pupil grid.
    gain : float, default 1.0
        Integrator gain, in (0, 2).
    sensor : {"centroid", "sh"}, default "centroid"
        The tilt sensor: the far-field centroid or a Shack-Hartmann's mean slope.
    channels : int, default 1
        Lenslets across of the ``"sh"`` sensor (must divide ``pupil.n_pix``).

    Attributes
    ----------
    tilt : numpy.ndarray, shape (B, 2)
        ``t``, shape ``(B, 2)`` (x, y), rad/m; zeros after :meth:`reset`.
    """

    def __init__(
        self, pupil: Pupil, gain: float = 1.0, sensor: str = "centroid", channels: int = 1
    ) -> None:
        params = TipTiltParameters(stage=True, gain=gain, sensor=sensor)
        self.pupil = pupil
        self.gain = params.gain
        self.sensor_name = params.sensor
        n = 1 if sensor == "centroid" else channels
        self.sensor = ShackHartmann(pupil, n, model="geometric")
        x, y = pupil.xy
        self._planes = np.stack([x, y]).astype(np.float32)  # (2, P, P), m
        self.tilt = np.zeros((0, 2))

    @classmethod
    def from_parameters(cls, params: TipTiltParameters, pupil: Pupil, channels: int):
        """The stage of a ``[tiptilt]`` section, or None when ``stage`` is off."""
        if not params.stage:
            return None
        return cls(pupil, params.gain, params.sensor, channels)

    def reset(self, batch: int) -> None:
        """Flat tip/tilt mirror for ``batch`` realizations."""
        self.tilt = np.zeros((batch, 2))

    def phase(self) -> np.ndarray:
        """The mirror's phase ``(B, P, P)`` float32 (rad)."""
        return np.einsum("bk,kyx->byx", self.tilt.astype(np.float32), self._planes)

    def read(self, phase: np.ndarray) -> np.ndarray:
        """The sensor's tilt ``(B, 2)`` (rad/m, x then y) of residual phases ``(B, P, P)``."""
        slopes = np.asarray(self.sensor.measure(phase, noise=False).slopes, np.float64)
        return slopes.mean(axis=-1)

    def update(self, residual: np.ndarray) -> None:
        """One integrator step from the residual ``(B, P, P)`` seen with the current tilt."""
        self.tilt = self.tilt - self.gain * self.read(residual)


def tilt_planes(pupil: Pupil) -> np.ndarray:
    """The two mirror planes ``x``, ``y`` (m) on the aperture pixels, ``(n_valid, 2)``."""
    x, y = pupil.xy
    return np.stack([x[pupil.mask], y[pupil.mask]], axis=1).astype(np.float64)
