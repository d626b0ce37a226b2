"""One point of the bandwidth study on a chunk of screens: the closed loop with the residual
taken where the commands act.

The simulated plant depends on the wind speed ``V`` and the frame rate ``f`` only through the
displacement per frame ``delta = V / f`` (frozen flow: the screen moves ``V / f`` metres per
frame; AR(1): the pole ``exp(-c (n + 1) V / (f D))``), so a point is one ``delta`` (and one
latency); it runs at :data:`REFERENCE_RATE` frames per second with the wind
``delta * REFERENCE_RATE`` (``delta`` = 1 mm is the Fig. 13 setting, 1 m/s at 1 kHz, exactly).

The diagnostics are those of the loop as it runs: after iteration ``i`` the commands ``u_i``
meet the turbulence of the first frame they are on the mirror (``plant.frame +
plant.latency``), not of the frame they were computed from; the true Strehl, the
instantaneous fitting limit and the Zernike modes of the residual and of the incident phase
are taken there (they cost no frame).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from dspgd.methods import System, get_method
from dspgd.methods.system import MirrorParameters, SensorParameters
from dspgd.optics.fourier import single_thread_blas
from dspgd.optics.pupil import Pupil
from dspgd.optics.turbulence import FrozenFlow, ZernikeAR1
from dspgd.plant.aberrations import ModalProcess
from dspgd.random import BatchRNG, Stream

#: Frame rate (Hz) every point runs at; the wind is ``delta * REFERENCE_RATE``.
REFERENCE_RATE = 1000.0

#: The turbulence kinds of the study.
TURBULENCE = ("frozen-1", "frozen-2", "ar1-paper", "ar1-physical")


@dataclass(frozen=True)
class Setup:
    """The bench and the turbulence shared by every point.

    Attributes
    ----------
    n_pix : int
        Pupil grid samples across.
    diameter : float
        Aperture diameter D (m).
    n_actuators : int
        Mirror actuators across.
    channels : int
        PDI regions / Shack-Hartmann lenslets across of the model-free methods.
    wfc_channels : int
        Lenslets across of the WFC's Shack-Hartmann (on its Fried mirror).
    d_over_r0 : float
        D / r0 of the whole turbulence.
    max_radial_order : int
        Highest radial order of the AR(1) modes.
    layers : tuple of tuple of float
        Frozen flow with two layers: ``(weight, speed factor, direction in deg)`` per layer
        (weights of r0^(-5/3), summing to 1; the speed of a layer is ``factor * V``).
    modes : tuple of int
        Noll indices whose residual and incident coefficients are recorded (rejection).
    seed : int
        Master seed (screens, AR(1) innovations, perturbations).
    """

    n_pix: int = 128
    diameter: float = 0.8
    n_actuators: int = 8
    channels: int = 32
    wfc_channels: int = 8
    d_over_r0: float = 6.0
    max_radial_order: int = 11
    layers: tuple = ((0.6, 1.0, 0.0), (0.4, 0.5, 90.0))
    modes: tuple = (2, 3, 4, 7)
    seed: int = 1

    def system(self, method: str) -> System:
        """The :class:`~dspgd.methods.System` of ``method`` (the WFC on its own sensor)."""
        channels = self.wfc_channels if method == "wfc" else self.channels
        return System(
            pupil=Pupil(n_pix=self.n_pix, diameter=self.diameter),
            mirror=MirrorParameters(n_actuators=self.n_actuators),
            sensor=SensorParameters(channels=channels),
            frame_rate=REFERENCE_RATE,
            diagnostic_modes=max(self.modes) - 1,
        )


class FrozenLayers:
    """Frozen flow of one or more layers as an aberration source (the phase of each frame
    computed once: the study reads it for the sensors, the Strehl and the fitting limit).

    Parameters
    ----------
    layers : sequence of FrozenFlow
        The layers (same pupil and batch); the phase is their sum.
    """

    def __init__(self, layers: Sequence[FrozenFlow]) -> None:
        self.layers = list(layers)
        self.batch = self.layers[0].batch
        self._cache: tuple[int, np.ndarray] | None = None

    def reset(self) -> None:
        """Back to frame 0 (frozen flow has no state)."""

    def frame_phase(self, frame: int) -> np.ndarray:
        """``(B, P, P)`` float32 phase (rad) of one frame."""
        if self._cache is not None and self._cache[0] == frame:
            return self._cache[1]
        phase = self.layers[0].phase(frame)
        for layer in self.layers[1:]:
            phase = phase + layer.phase(frame)
        self._cache = (frame, phase)
        return phase

    def phase(self, frames: np.ndarray) -> np.ndarray:
        """``(B, K, P, P)`` float32 phase (rad) of the frames ``(K,)``."""
        return np.stack([self.frame_phase(int(f)) for f in np.atleast_1d(frames)], axis=1)


def aberration(
    setup: Setup, turbulence: str, delta: float, realizations: Sequence[int]
) -> FrozenLayers | ModalProcess:
    """The aberration source of ``turbulence`` at ``delta`` metres per frame.

    Parameters
    ----------
    setup : Setup
        The bench and turbulence parameters.
    turbulence : str
        One of :data:`TURBULENCE`: frozen flow of one layer (Kolmogorov, tip/tilt included)
        or of ``setup.layers``, or the AR(1) Zernike process of the paper's §5.3 (``paper``:
        the pole as printed; ``physical``: with the 2 pi).
    delta : float
        Displacement per frame ``V / f`` in metres (> 0).
    realizations : sequence of int
        Realization ids (each draws from its own streams).

    Returns
    -------
    FrozenLayers or ModalProcess
        The source, at frame 0.
    """
    wind = delta * REFERENCE_RATE
    pupil = Pupil(n_pix=setup.n_pix, diameter=setup.diameter)
    if turbulence.startswith("ar1"):
        model = ZernikeAR1(
            wind, d_over_r0=setup.d_over_r0, diameter=setup.diameter,
            frame_rate=REFERENCE_RATE, max_radial_order=setup.max_radial_order,
            form=turbulence.split("-", 1)[1],
        )  # fmt: skip
        return ModalProcess(model, model.basis(pupil), setup.seed, realizations)
    layers = [(1.0, 1.0, 0.0)] if turbulence == "frozen-1" else list(setup.layers)
    flows = []
    # the layers draw in turn from each realization's screen stream (batch-invariant)
    rng = BatchRNG(setup.seed, realizations, stream=Stream.SCREENS)
    for weight, factor, direction in layers:
        flows.append(
            FrozenFlow(
                pupil, setup.d_over_r0 * weight ** (3 / 5), wind * factor, REFERENCE_RATE,
                direction_deg=direction, batch=len(realizations), seed=rng,
            )
        )  # fmt: skip
    return FrozenLayers(flows)


# BLAS on one thread for the whole point, as every study's task: the results do not depend on
# the machine's cores (a threaded product rounds differently), and the processes of -j do not
# oversubscribe the cores with spinning BLAS threads (``run_point.__wrapped__``: the point on
# the caller's threads, for benchmarks/bench_bandwidth_blas.py)
@single_thread_blas()
def run_point(
    setup: Setup,
    turbulence: str,
    method: str,
    delta: float,
    latency: int,
    gains: dict,
    iterations: int,
    steady_from: int,
    realizations: Sequence[int],
) -> dict[str, np.ndarray]:
    """Run ``method`` on one point and record the loop where its commands act.

    Parameters
    ----------
    setup : Setup
        The bench and turbulence parameters.
    turbulence : str
        One of :data:`TURBULENCE`.
    method : str
        A registered method.
    delta : float
        Displacement per frame ``V / f`` (m).
    latency : int
        Dead frames per iteration (:attr:`dspgd.plant.simulation.SimulatedPlant.latency`).
    gains : dict
        The method's gains (the rest its defaults).
    iterations : int
        Iterations of the run.
    steady_from : int
        First iteration of the steady-state window (the transient before it is not kept).
    realizations : sequence of int
        Realization ids of the chunk.

    Returns
    -------
    dict of str to numpy.ndarray
        ``strehl`` and ``limit`` ``(B, W)`` (true peak Strehl of the residual and the
        instantaneous fitting limit at the iterations ``steady_from .. iterations``, W of
        them), ``seen`` ``(B, W)`` (the metric the controller saw in each iteration, signed
        so that larger is better), ``residual`` and ``incident`` ``(B, W, M)`` (Noll coefficients of
        ``setup.modes``, rad), ``frames`` ``(W,)`` (the frame each sample is at) and
        ``frames_per_iteration`` (one value: the method's readouts plus the latency).
    """
    realizations = list(realizations)
    spec = get_method(method)
    system = setup.system(method)
    source = aberration(setup, turbulence, delta, realizations)
    plant = spec.plant(source, system, setup.seed, realizations)
    plant.latency = latency
    controller = spec.controller(plant, system, spec.check_gains(gains, prefix="gains."))
    plant.reset()
    controller.start(plant, BatchRNG(setup.seed, realizations, stream=Stream.LOOP))
    keep = np.asarray(setup.modes) - 2  # diagnostic modes start at tip (Noll 2)
    out = {k: [] for k in ("strehl", "limit", "seen", "residual", "incident", "frames")}
    sense = 1.0 if getattr(plant, "metric_maximize", True) else -1.0
    with np.errstate(all="ignore"):
        for i in range(1, iterations + 1):
            info = controller.step(plant)
            if i < steady_from:
                continue
            out["seen"].append(sense * np.asarray(info.metric, dtype=np.float64))
            frame = plant.frame + plant.latency
            u = np.asarray(controller.commands, dtype=np.float64)
            incident = source.phase(np.array([frame]))
            resid = plant.residual_phase(u[:, None], np.array([frame]))[:, 0]
            strehl = plant.farfield.peak_strehl(resid)
            strehl[~np.all(np.isfinite(u), axis=1)] = np.nan
            out["strehl"].append(strehl)
            out["limit"].append(
                plant.farfield.peak_strehl(plant.mirror.fitting_residual(incident[:, 0]))
            )
            basis = plant.diagnostic_basis
            out["residual"].append(basis.coefficients(resid)[:, keep])
            out["incident"].append(basis.coefficients(incident[:, 0])[:, keep])
            out["frames"].append(frame)
    result = {k: np.stack(v, axis=1).astype(np.float64) for k, v in out.items() if k != "frames"}
    result["frames"] = np.asarray(out["frames"], dtype=np.int64)
    result["frames_per_iteration"] = np.asarray(spec.frames(system) + latency)
    return result
