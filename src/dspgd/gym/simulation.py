"""The simulated side of an environment: the plant of a registered method over
:class:`~dspgd.gym.screens.EpisodeAberration`, whose rows restart one by one.

:class:`SimulatedDriver` gives the environment what it needs of a simulated bench: the plant
(:class:`~dspgd.plant.simulation.SimulatedPlant`, built by :func:`dspgd.methods.build_plant`
for the method that names the environment's sensors), a seeded reset of every row, the restart
of some rows (a new episode: new realization, its own noise streams, its noise levels from its
own first frame, the plant's clock going on for the others), the true Strehl ratio of a frame
and its focal image. Everything a row sees derives from ``(seed, realization)``, as in
:func:`dspgd.loop.run_loop`, so a row is bit-identical alone or in any batch.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from dspgd.config.build import AberrationParameters
from dspgd.gym.parameters import EpisodeParameters
from dspgd.gym.screens import EpisodeAberration
from dspgd.methods import System, build_plant
from dspgd.optics.fourier import single_thread_blas
from dspgd.plant.simulation import SimulatedPlant
from dspgd.random import realization_seed

#: The plant's per-realization generators, by attribute (each a :class:`~dspgd.random.BatchRNG`).
_PLANT_STREAMS = ("_noise_rng", "_sensor_rng", "_slopes_rng")


class SimulatedDriver:
    """A simulated bench of ``batch`` rows for an environment.

    Parameters
    ----------
    method : str
        The registered method whose plant the environment uses (its sensors and mirror).
    system : System
        The system (must have a mirror stroke: it bounds the actions).
    aberration : AberrationParameters
        The turbulence.
    episode : EpisodeParameters
        The episode (frozen flow, slopes).
    batch : int
        Rows ``B``.
    """

    def __init__(
        self,
        method: str,
        system: System,
        aberration: AberrationParameters,
        episode: EpisodeParameters,
        batch: int,
    ) -> None:
        if system.mirror.stroke is None:
            raise ValueError(
                "mirror.stroke=None: an environment's actions are bounded by the stroke; set "
                "mirror.stroke (rad)"
            )
        if system.tiptilt.stage:
            raise ValueError("tiptilt.stage=True: the environments have no tip/tilt stage")
        self.method, self.system = method, system
        self.source = EpisodeAberration(aberration, episode, system, batch)
        self.plant: SimulatedPlant = build_plant(method, self.source, system)
        if episode.observe_slopes:
            sh = getattr(self.plant.local, "sh", None)
            if sh is None:
                raise ValueError(
                    f"episode.observe_slopes=True: the plant of {method!r} has no "
                    "Shack-Hartmann (use a Shack-Hartmann environment)"
                )
            self.plant.slopes_sensor = sh
        self.batch = self.plant.batch
        self.command_range = self.plant.command_range
        self.metric_maximize = bool(self.plant.metric_maximize)
        self._strehl = episode.strehl
        self._crop = episode.image_pixels

    # ------------------------------------------------------------------ episodes
    def reseed(self, seed: int, realizations: Sequence[int]) -> None:
        """Every row at the first frame of ``realizations`` under ``seed`` (frame 0)."""
        self.source.assign(seed, realizations)
        self.plant.seed = int(seed)
        self.plant.realizations = [int(r) for r in realizations]
        self.plant.reset()

    def restart(self, rows: Sequence[int], realizations: Sequence[int]) -> None:
        """Rows ``rows`` begin ``realizations`` at the plant's next frame; the others go on.

        The rows' noise streams restart from ``(seed, realization)`` and their noise levels
        are set from their first frame, as the plant's ``reset`` does for every row.
        """
        plant, rows = self.plant, [int(b) for b in rows]
        if not rows:
            return
        self.source.restart(rows, realizations, plant.frame)
        for b, r in zip(rows, realizations, strict=True):
            plant.realizations[b] = int(r)
            for name in _PLANT_STREAMS:
                rng = getattr(plant, name)
                rng.generators[b] = np.random.default_rng(
                    realization_seed(plant.seed, int(r), rng.stream)
                )
        for name in _PLANT_STREAMS:
            getattr(plant, name).realizations = tuple(plant.realizations)
        self._noise_levels(rows)

    def _noise_levels(self, rows: list[int]) -> None:
        """The noise levels of rows ``rows`` from their first frame (the plant's rule,
        :class:`~dspgd.plant.simulation.NoiseModel`)."""
        plant, nz = self.plant, self.plant.noise
        if not nz.active:
            return
        phi0 = self.source.initial_phase(rows)
        if nz.command_std is not None:
            plant._command_std[rows] = nz.command_std
        elif nz.command:
            plant._command_std[rows] = np.sqrt(nz.command) * plant.pupil.rms(phi0)
        if nz.metric_std is not None:
            plant._metric_std[rows] = nz.metric_std
            plant._local_std[rows] = nz.metric_std
        elif nz.metric:
            plant._metric_std[rows] = np.sqrt(nz.metric) * np.abs(plant._global_metric(phi0))
            if plant.local is not None:
                loc = np.asarray(plant.local.evaluate(phi0, None, noise=False), np.float64)
                plant._local_std[rows] = np.sqrt(nz.metric * loc.var(axis=-1))

    # ------------------------------------------------------------------ frames
    @property
    def clock(self) -> int:
        """int: the plant's frame counter (frames since the seeded reset)."""
        return int(self.plant.frame)

    def measure(self, commands: np.ndarray):
        """One frame of commands ``(B, n)``: the plant's :class:`~dspgd.plant.Reading`."""
        return self.plant.measure(commands[:, None, :])

    def _last_residual(self, commands: np.ndarray) -> np.ndarray:
        """The noiseless residual ``(B, P, P)`` of the last frame (the mirror's small
        products on one BLAS thread, as the plant's frames)."""
        frame = np.array([self.plant.frame - 1])
        with single_thread_blas():
            return self.plant.residual_phase(commands[:, None, :], frame)[:, 0]

    def strehl(self, commands: np.ndarray) -> np.ndarray | None:
        """The true Strehl ratio ``(B,)`` of the last frame with ``commands`` (None when off)."""
        if self._strehl == "none":
            return None
        phase = self._last_residual(commands)
        ff = self.plant.farfield
        return ff.on_axis_strehl(phase) if self._strehl == "on-axis" else ff.peak_strehl(phase)

    def image(self, commands: np.ndarray) -> np.ndarray:
        """The noiseless focal image ``(B, c, c)`` float32 of the last frame (Strehl units:
        the diffraction-limited peak is 1), cropped to ``image_pixels`` about the axis."""
        psf = self.plant.farfield.psf(self._last_residual(commands), centred=True)
        q, c = psf.shape[-1], self._crop
        lo = max(q // 2 - c // 2, 0)
        crop = psf[:, lo : lo + c, lo : lo + c]
        return np.ascontiguousarray(crop, dtype=np.float32)

    def close(self) -> None:
        """Nothing to release."""
