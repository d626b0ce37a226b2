"""The parts a method's plant is assembled from: mirrors, sensors, local metrics, gains.

Shared by the spec modules of :mod:`dspgd.methods` (and usable by third-party specs).
"""

from __future__ import annotations

import numpy as np

from dspgd.aberrations import AberrationSource
from dspgd.local_metrics import PDIIntensity, SubapertureRadius, SubapertureSharpness
from dspgd.methods.registry import GainSpec, Violation
from dspgd.methods.system import System
from dspgd.optics.deformable_mirror import DeformableMirror
from dspgd.optics.zernike import ZernikeBasis
from dspgd.sensors.point_diffraction import PointDiffractionInterferometer
from dspgd.sensors.regions import block_regions
from dspgd.sensors.shack_hartmann import ShackHartmann
from dspgd.simulation import SimulatedPlant
from dspgd.tiptilt import TipTiltStage

#: Largest gradient gain: the paper's gains are <= 128; a step ``gamma * dJ * du`` must stay
#: far inside float32 (3.4e38) even for metric changes of order 1e3 and perturbations of
#: order 1 rad; 1e6 leaves 30 orders of magnitude.
MAX_GAMMA = 1e6
#: Largest perturbation amplitude (rad of phase per actuator): beyond pi a two-sided
#: perturbation wraps the phase and the metric difference no longer estimates a gradient.
MAX_TAU = float(np.pi)


def gamma(name: str = "gamma", default: float = 64.0, help: str = "gradient gain") -> GainSpec:
    """A gradient gain (> 0, <= :data:`MAX_GAMMA`)."""
    return GainSpec(name, default, 0.0, MAX_GAMMA, help=help)


def tau(name: str = "tau", default: float = 0.1, help: str = "perturbation amplitude") -> GainSpec:
    """A perturbation amplitude (rad, > 0, <= :data:`MAX_TAU`)."""
    return GainSpec(name, default, 0.0, MAX_TAU, units="rad", help=help)


def mirror(system: System) -> DeformableMirror:
    """The N x N mirror of the model-free methods."""
    m = system.mirror
    return DeformableMirror(system.pupil, m.n_actuators, m.coupling, stroke=m.stroke)


def fried_mirror(system: System) -> DeformableMirror:
    """The (N+1) x (N+1) mirror, pitch D/N, actuators on the corners of an N x N grid."""
    m = system.mirror
    n = m.n_actuators
    return DeformableMirror(
        system.pupil, n + 1, m.coupling, pitch=system.pupil.diameter / n, stroke=m.stroke
    )


def shack_hartmann(system: System, n: int, model: str | None = None) -> ShackHartmann:
    """An ``n x n`` Shack-Hartmann with the system's sensor settings (``model`` overrides
    ``sensor.model``; the geometric model has no detector)."""
    s = system.sensor
    model = s.model if model is None else model
    return ShackHartmann(
        system.pupil,
        n,
        model=model,
        padding=s.padding,
        detector=s.detector if model == "diffractive" else None,
    )


def pdi(system: System, n: int) -> PointDiffractionInterferometer:
    """A PDI read out on an ``n x n`` block split of the pupil."""
    return PointDiffractionInterferometer(
        system.pupil,
        pinhole_diameter=system.sensor.pinhole_diameter,
        regions=block_regions(system.pupil, n),
        detector=system.sensor.detector,
    )


def local_metric(kind: str, system: System, n_sensor: int, n_mirror: int, geometry="centred"):
    """Local-metric adapter ``kind`` (``"pdi"``, ``"sr"`` or ``"j2"``) of an ``n_sensor``
    sensor registered on an ``n_mirror`` mirror (:mod:`dspgd.local_metrics`)."""
    if kind == "pdi":
        return PDIIntensity(pdi(system, n_sensor), n_sensor, n_mirror)
    cls = SubapertureRadius if kind == "sr" else SubapertureSharpness
    return cls(shack_hartmann(system, n_sensor), n_mirror, system.sensor.reduction, geometry)


def simulated_plant(
    aberration: AberrationSource,
    system: System,
    dm: DeformableMirror,
    seed: int,
    realizations,
    *,
    local=None,
    slopes=None,
    command_matrix: np.ndarray | None = None,
) -> SimulatedPlant:
    """The :class:`SimulatedPlant` of ``system`` with mirror ``dm`` and the given sensors (and
    the tip/tilt stage of ``[tiptilt]`` when ``tiptilt.stage`` is on)."""
    return SimulatedPlant(
        aberration,
        dm,
        metric=system.metric.name,
        metric_options=system.metric.options,
        local=local,
        slopes=slopes,
        command_matrix=command_matrix,
        noise=system.noise,
        frame_rate=system.frame_rate,
        seed=seed,
        realizations=realizations,
        padding=system.metric.padding,
        diagnostic_modes=system.diagnostic_modes,
        tiptilt=TipTiltStage.from_parameters(system.tiptilt, system.pupil, system.channels),
    )


def sensorless_plant(aberration: AberrationSource, system: System, seed: int, realizations):
    """The plant of the sensorless methods: the N x N mirror and the global metric only."""
    return simulated_plant(aberration, system, mirror(system), seed, realizations)


def modal_matrix(plant: SimulatedPlant, system: System) -> np.ndarray:
    """The Zernike modal matrix of the modal methods (sspgd, dspgd1, modal-sensorless):
    ``modal.modes`` modes from Noll ``modal.first``, least-squares on the plant's mirror,
    ``(n_commands, modes)``."""
    m = system.modal
    basis = ZernikeBasis(system.pupil, m.modes, first=m.first)
    return plant.mirror.modal_matrix(basis)


def channels_key(system: System) -> str:
    """The config key that sets the sensor channel count of ``system``."""
    if system.sensor.channels is None:
        return "mirror.n_actuators (matched sensor)"
    return "sensor.channels"


def coarser_sensor_rule(name: str):
    """Rule of the m-dspgd methods: a sensor coarser than the mirror whose channel count
    divides the actuator count (Eq. 26-27)."""

    def rule(system: System) -> Violation | None:
        c, n = system.channels, system.n_actuators
        if c >= n or n % c:
            return Violation(
                channels_key(system), c,
                f"{name} needs a sensor coarser than the mirror whose channel count divides "
                f"mirror.n_actuators = {n}",
            )  # fmt: skip
        return None

    return rule
