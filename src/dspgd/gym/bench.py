"""The bench side of an environment: a :class:`~dspgd.bench.plant.BenchPlant` (one
sub-environment), so that a policy trained in simulation runs on the devices unchanged.

The bench keeps its safety: every action goes through :meth:`BenchPlant.apply
<dspgd.bench.plant.BenchPlant.apply>` (refused when not finite, clipped into the device range
and the stroke), every frame through its watchdog; an exception in a step (a lost device, a
dark or saturated frame, a non-finite metric) sends the mirror to flat before it propagates,
and :meth:`BenchDriver.close` leaves the mirror flat. A bench has no seed: ``reset`` flattens
the mirror, the turbulence is the bench's. Its true Strehl ratio is read from a truth channel
where the bench has one (the virtual bench), NaN otherwise.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np

from dspgd.bench.config import BenchConfig, load_bench
from dspgd.bench.plant import BenchPlant
from dspgd.bench.run import Bench, open_bench
from dspgd.gym.parameters import EpisodeParameters


class BenchDriver:
    """A bench for an environment (``batch = 1``).

    Parameters
    ----------
    bench : Bench or BenchConfig or str or pathlib.Path
        An opened :class:`~dspgd.bench.run.Bench` (the caller closes it), or a bench config
        (a :class:`~dspgd.bench.config.BenchConfig` or its TOML file), opened here with the
        local metric of its ``[control] method`` and closed by :meth:`close`.
    episode : EpisodeParameters
        The episode (a bench has no focal image observation and no frozen flow).
    """

    batch = 1

    def __init__(self, bench: Bench | BenchConfig | str | Path, episode: EpisodeParameters):
        if episode.observe_image:
            raise ValueError("episode.observe_image=True: the bench environment has no image")
        if episode.frozen_flow:
            raise ValueError("episode.frozen_flow=True: a bench's turbulence is its own")
        self.owned = not isinstance(bench, Bench)
        if self.owned:
            cfg = bench if isinstance(bench, BenchConfig) else load_bench(bench)
            bench = open_bench(cfg)
        self.bench = bench
        self.plant: BenchPlant = bench.plant
        if episode.observe_slopes and self.plant.local is not None:
            if not hasattr(self.plant.local, "sh"):
                raise ValueError("episode.observe_slopes=True: the bench has no Shack-Hartmann")
        self.command_range = self.plant.command_range
        self.metric_maximize = bool(self.plant.metric_maximize)
        self._want_strehl = episode.strehl != "none"
        self.closed = False

    # ------------------------------------------------------------------ episodes
    def reseed(self, seed: int, realizations: Sequence[int]) -> None:
        """Flatten the mirror (a bench has no seed)."""
        self._safely(self.plant.reset)

    def restart(self, rows: Sequence[int], realizations: Sequence[int]) -> None:
        """Flatten the mirror for the next episode."""
        if len(rows):
            self._safely(self.plant.reset)

    # ------------------------------------------------------------------ frames
    @property
    def clock(self) -> int:
        """int: the frames the bench has taken."""
        return int(self.plant.frames)

    def _safely(self, action, *args):
        """``action(*args)``; on any exception the mirror goes flat, then it propagates."""
        try:
            return action(*args)
        except BaseException:
            try:
                self.plant.flat()
            finally:
                raise

    def measure(self, commands: np.ndarray):
        """One frame of commands ``(1, n)``: the bench's :class:`~dspgd.plant.Reading`."""
        return self._safely(self.plant.measure, commands[:, None, :])

    def strehl(self, commands: np.ndarray) -> np.ndarray | None:
        """The truth channel's Strehl ratio ``(1,)`` of the last frame (NaN without one;
        None when off)."""
        if not self._want_strehl:
            return None
        truth = self.bench.truth
        return np.array([np.nan if truth is None else float(truth.true_strehl())])

    def image(self, commands: np.ndarray) -> np.ndarray:
        """Not offered (refused at construction)."""
        raise NotImplementedError("the bench environment has no image observation")

    def close(self) -> None:
        """Send the mirror to flat; close the bench when it was opened here (idempotent)."""
        if self.closed:
            return
        self.closed = True
        try:
            self.plant.flat()
        finally:
            if self.owned:
                self.bench.close()
