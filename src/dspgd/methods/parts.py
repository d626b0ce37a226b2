"""The parts a method's plant is assembled from: mirrors, sensors, local metrics, gains.

Shared by the spec modules of :mod:`dspgd.methods` (and usable by third-party specs).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import numpy as np

from dspgd.methods.registry import GainSpec, Violation
from dspgd.methods.system import System
from dspgd.optics.deformable_mirror import DeformableMirror
from dspgd.optics.modes import on_mirror
from dspgd.optics.zernike import ZernikeBasis
from dspgd.plant.aberrations import AberrationSource
from dspgd.plant.local_metrics import PDIIntensity, SubapertureRadius, SubapertureSharpness
from dspgd.plant.simulation import SimulatedPlant
from dspgd.plant.tiptilt import TipTiltStage
from dspgd.sensors.point_diffraction import PointDiffractionInterferometer
from dspgd.sensors.regions import block_regions
from dspgd.sensors.shack_hartmann import ShackHartmann

#: Largest gradient gain: the paper's gains are <= 128; a step ``gamma * dJ * du`` must stay
#: far inside float32 (3.4e38) even for metric changes of order 1e3 and perturbations of
#: order 1 rad; 1e6 leaves 30 orders of magnitude.
MAX_GAMMA = 1e6
#: Largest perturbation amplitude (rad of phase per actuator): beyond pi a two-sided
#: perturbation wraps the phase and the metric difference no longer estimates a gradient.
MAX_TAU = float(np.pi)


def gamma(name: str = "gamma", default: float = 64.0, help: str = "gradient gain") -> GainSpec:
    """A gradient gain (> 0, <= :data:`MAX_GAMMA`).

    Parameters
    ----------
    name : str, default "gamma"
        The gain's name.
    default : float, default 64.0
        Its default.
    help : str, default "gradient gain"
        One line for the config docs.

    Returns
    -------
    GainSpec
        The gain.
    """
    return GainSpec(name, default, 0.0, MAX_GAMMA, help=help)


def tau(name: str = "tau", default: float = 0.1, help: str = "perturbation amplitude") -> GainSpec:
    """A perturbation amplitude (rad, > 0, <= :data:`MAX_TAU`).

    Parameters
    ----------
    name : str, default "tau"
        The gain's name.
    default : float, default 0.1
        Its default, in rad.
    help : str, default "perturbation amplitude"
        One line for the config docs.

    Returns
    -------
    GainSpec
        The gain.
    """
    return GainSpec(name, default, 0.0, MAX_TAU, units="rad", help=help)


def mirror(system: System) -> DeformableMirror:
    """The N x N mirror of the model-free methods.

    Parameters
    ----------
    system : System
        The system spec.

    Returns
    -------
    DeformableMirror
        ``mirror.n_actuators`` across, the system's coupling and stroke.
    """
    m = system.mirror
    return DeformableMirror(system.pupil, m.n_actuators, m.coupling, stroke=m.stroke)


def fried_mirror(system: System) -> DeformableMirror:
    """The (N+1) x (N+1) mirror, pitch D/N, actuators on the corners of an N x N grid.

    Parameters
    ----------
    system : System
        The system spec.

    Returns
    -------
    DeformableMirror
        The Fried-geometry mirror.
    """
    m = system.mirror
    n = m.n_actuators
    return DeformableMirror(
        system.pupil, n + 1, m.coupling, pitch=system.pupil.diameter / n, stroke=m.stroke
    )


def shack_hartmann(system: System, n: int, model: str | None = None) -> ShackHartmann:
    """An ``n x n`` Shack-Hartmann with the system's sensor settings.

    Parameters
    ----------
    system : System
        The system spec.
    n : int
        Lenslets across the pupil.
    model : {"diffractive", "geometric"}, optional
        Overrides ``sensor.model``; the geometric model has no detector.

    Returns
    -------
    ShackHartmann
        The sensor, calibrated.
    """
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
    """A PDI read out on an ``n x n`` block split of the pupil.

    Parameters
    ----------
    system : System
        The system spec.
    n : int
        Blocks across the pupil (must divide ``P``).

    Returns
    -------
    PointDiffractionInterferometer
        The sensor, with the system's pinhole diameter and detector.
    """
    return PointDiffractionInterferometer(
        system.pupil,
        pinhole_diameter=system.sensor.pinhole_diameter,
        regions=block_regions(system.pupil, n),
        detector=system.sensor.detector,
    )


def local_metric(
    kind: str, system: System, n_sensor: int, n_mirror: int, geometry: str = "centred"
) -> PDIIntensity | SubapertureRadius | SubapertureSharpness:
    """Local-metric adapter of an ``n_sensor`` sensor registered on an ``n_mirror`` mirror.

    Parameters
    ----------
    kind : {"pdi", "sr", "j2"}
        PDI region intensity, Shack-Hartmann spot radius S_r, or spot sharpness J2.
    system : System
        The system spec.
    n_sensor : int
        Sensor channels across the pupil.
    n_mirror : int
        Actuators across the mirror.
    geometry : {"centred", "fried"}, default "centred"
        Registration geometry of the Shack-Hartmann adapters
        (:func:`dspgd.geometry.registration_matrix`); unused for ``"pdi"``.

    Returns
    -------
    PDIIntensity or SubapertureRadius or SubapertureSharpness
        The adapter (:mod:`dspgd.plant.local_metrics`).
    """
    if kind == "pdi":
        return PDIIntensity(pdi(system, n_sensor), n_sensor, n_mirror)
    cls = SubapertureRadius if kind == "sr" else SubapertureSharpness
    return cls(shack_hartmann(system, n_sensor), n_mirror, system.sensor.reduction, geometry)


def simulated_plant(
    aberration: AberrationSource,
    system: System,
    dm: DeformableMirror,
    seed: int,
    realizations: Sequence[int] | None,
    *,
    local: PDIIntensity | SubapertureRadius | SubapertureSharpness | None = None,
    slopes: ShackHartmann | None = None,
    command_matrix: np.ndarray | None = None,
) -> SimulatedPlant:
    """The :class:`SimulatedPlant` of ``system`` with mirror ``dm`` and the given sensors (and
    the tip/tilt stage of ``[tiptilt]`` when ``tiptilt.stage`` is on).

    Parameters
    ----------
    aberration : AberrationSource
        Incident phase source with ``B`` realizations.
    system : System
        The system spec.
    dm : DeformableMirror
        The mirror.
    seed : int
        Seed of the plant's noise streams.
    realizations : sequence of int or None
        Realization ids of the ``B`` batch rows (None: ``0 .. B-1``).
    local : PDIIntensity or SubapertureRadius or SubapertureSharpness, optional
        Local-metric adapter (:func:`local_metric`), or None.
    slopes : ShackHartmann, optional
        A Shack-Hartmann whose slopes the plant returns (WFC), or None.
    command_matrix : numpy.ndarray, shape (N*N, n_commands), optional
        Map from controller commands to actuator commands; default identity.

    Returns
    -------
    SimulatedPlant
        The plant, at frame 0.
    """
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


def sensorless_plant(
    aberration: AberrationSource,
    system: System,
    seed: int,
    realizations: Sequence[int] | None,
) -> SimulatedPlant:
    """The plant of the sensorless methods: the N x N mirror and the global metric only.

    Parameters
    ----------
    aberration : AberrationSource
        Incident phase source with ``B`` realizations.
    system : System
        The system spec.
    seed : int
        Seed of the plant's noise streams.
    realizations : sequence of int or None
        Realization ids of the ``B`` batch rows (None: ``0 .. B-1``).

    Returns
    -------
    SimulatedPlant
        The plant, at frame 0.
    """
    return simulated_plant(aberration, system, mirror(system), seed, realizations)


def modal_matrix(plant: SimulatedPlant, system: System) -> np.ndarray:
    """The Zernike modal matrix of the modal methods (sspgd, dspgd1, modal-sensorless).

    Parameters
    ----------
    plant : SimulatedPlant
        The plant whose mirror is fitted.
    system : System
        The system spec.

    Returns
    -------
    numpy.ndarray, shape (n_commands, modes), float64
        ``modal.modes`` modes from Noll ``modal.first``, least-squares on the plant's
        mirror (commands per rad RMS of each mode: the ``commands`` of
        :func:`~dspgd.optics.modes.on_mirror`).
    """
    m = system.modal
    basis = ZernikeBasis(system.pupil, m.modes, first=m.first)
    return on_mirror(plant.mirror, basis).commands


def channels_key(system: System) -> str:
    """The config key that sets the sensor channel count of ``system``.

    Parameters
    ----------
    system : System
        The system spec.

    Returns
    -------
    str
        ``"sensor.channels"``, or the mirror's key when the sensor is matched.
    """
    if system.sensor.channels is None:
        return "mirror.n_actuators (matched sensor)"
    return "sensor.channels"


def coarser_sensor_rule(name: str) -> Callable[[System], Violation | None]:
    """Rule of the m-dspgd methods: a sensor coarser than the mirror whose channel count
    divides the actuator count (Eq. 26-27).

    Parameters
    ----------
    name : str
        The method's name, for the message.

    Returns
    -------
    callable
        ``rule(system) -> Violation | None``.
    """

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
