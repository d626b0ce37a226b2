"""The turbulence of ``B`` sub-environments whose episodes start at different frames.

:class:`EpisodeAberration` is an aberration source (:mod:`dspgd.plant.aberrations`) whose row
``b`` shows the episode that sub-environment ``b`` is in: its own realization, seen from the
frame at which that episode started. A row is replaced when its sub-environment resets, the
other rows going on untouched. Each row is drawn exactly as a config point draws realization
``r`` under seed ``s`` (:func:`dspgd.config.build.static_screens`, the AR(1) model of
:func:`dspgd.config.build.aberration_from`), so a row's episode is bit-identical alone, in any
batch, and in :func:`dspgd.loop.run_loop` on the same realization.

Episode ``e`` of sub-environment ``i`` is realization :func:`episode_realization` ``(i, e)``:
realization ``i`` for the first episode, as the ``i``-th realization of a config point.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import asdict

import numpy as np

from dspgd.config.build import AberrationParameters, static_screens
from dspgd.gym.parameters import EpisodeParameters
from dspgd.methods import System
from dspgd.optics.turbulence import FrozenFlow, ZernikeAR1
from dspgd.plant.aberrations import repeated_frames
from dspgd.random import BatchRNG, Stream, realization_seed

#: Sub-environment ids are below this; episode ``e`` of sub-environment ``i`` is
#: realization ``i + e * EPISODE_STRIDE``.
EPISODE_STRIDE = 2**32


def episode_realization(env_id: int, episode: int) -> int:
    """The realization id of episode ``episode`` of sub-environment ``env_id``.

    Parameters
    ----------
    env_id : int
        The sub-environment id, ``0 <= env_id <`` :data:`EPISODE_STRIDE`.
    episode : int
        Episodes since the seeded reset (0 for the first), ``>= 0``.

    Returns
    -------
    int
        ``env_id + episode * EPISODE_STRIDE``.
    """
    return int(env_id) + int(episode) * EPISODE_STRIDE


class EpisodeAberration:
    """Aberration source of ``batch`` rows, each one episode (see the module docstring).

    Parameters
    ----------
    aberration : AberrationParameters
        The turbulence (``kind``: a static kind or ``"ar1"``).
    episode : EpisodeParameters
        ``frozen_flow`` and ``flow_direction`` replace the static or AR(1) kind.
    system : System
        The pupil and the frame rate.
    batch : int
        Number of rows ``B``.
    """

    def __init__(
        self,
        aberration: AberrationParameters,
        episode: EpisodeParameters,
        system: System,
        batch: int,
    ) -> None:
        self.params, self.episode, self.system = aberration, episode, system
        self.batch = int(batch)
        self.kind = (
            "frozen-flow"
            if episode.frozen_flow
            else "ar1"
            if aberration.kind == "ar1"
            else "static"
        )
        self.seed = 0
        self.realizations = list(range(self.batch))
        self._start = np.zeros(self.batch, dtype=np.int64)
        p = system.n_pix
        self._static = np.zeros((self.batch, p, p), np.float32)
        self._flow: FrozenFlow | None = None  # every row's realization, one batch
        if self.kind == "ar1":
            a = aberration
            self._model = ZernikeAR1(
                a.wind_speed, d_over_r0=a.d_over_r0, diameter=system.pupil.diameter,
                frame_rate=system.frame_rate, max_radial_order=a.max_radial_order,
                form=a.ar1_form,
            )  # fmt: skip
            self._basis = self._model.basis(system.pupil)
            self._rng = BatchRNG(0, self.realizations, stream=Stream.AR1)
            m = self._model.n_modes
            self._coeffs = np.zeros((self.batch, m))
            self._initial = np.zeros((self.batch, m))
            self._at = 0

    # ------------------------------------------------------------------ episodes
    def assign(self, seed: int, realizations: Sequence[int]) -> None:
        """Every row's realization under ``seed`` (applied by the next :meth:`reset`)."""
        self.seed = int(seed)
        self.realizations = [int(r) for r in realizations]

    def reset(self) -> None:
        """Every row at the first frame of its realization (the plant's ``reset``)."""
        self._start[:] = 0
        self._draw(list(range(self.batch)))

    def restart(self, rows: Sequence[int], realizations: Sequence[int], start: int) -> None:
        """Rows ``rows`` begin realizations ``realizations`` at plant frame ``start``.

        Parameters
        ----------
        rows : sequence of int
            Batch rows.
        realizations : sequence of int
            Their new realization ids (under the current seed).
        start : int
            The plant frame that is frame 0 of the new episodes.
        """
        rows = [int(b) for b in rows]
        for b, r in zip(rows, realizations, strict=True):
            self.realizations[b] = int(r)
        self._start[rows] = int(start)
        self._draw(rows)

    def _config(self) -> dict:
        """The point config :func:`dspgd.config.build.static_screens` reads."""
        return {
            "aberration": asdict(self.params),
            "experiment": {"seed": self.seed, "frame_rate": self.system.frame_rate},
            "pupil": {"diameter": self.system.pupil.diameter},
        }

    def _draw(self, rows: list[int]) -> None:
        reals = [self.realizations[b] for b in rows]
        if self.kind == "static":
            self._static[rows] = static_screens(self._config(), self.system, reals)
        elif self.kind == "frozen-flow":
            a, s = self.params, self.system
            flow = FrozenFlow(  # the rows' realizations drawn together (batch-invariant)
                s.pupil, a.d_over_r0, a.wind_speed, s.frame_rate,
                direction_deg=self.episode.flow_direction, batch=len(rows),
                seed=BatchRNG(self.seed, reals, stream=Stream.SCREENS),
                outer_scale=a.outer_scale if a.kind == "von-karman" else None,
            )  # fmt: skip
            if self._flow is None or len(rows) == self.batch:
                self._flow = flow
            else:
                self._flow.replace_rows(np.asarray(rows), flow)
        else:
            if len(rows) == self.batch:
                self._rng = BatchRNG(self.seed, reals, stream=Stream.AR1)
                self._initial = self._model.initial(self.batch, self._rng)
                self._at = 0
            else:
                for b, r in zip(rows, reals, strict=True):
                    g = np.random.default_rng(realization_seed(self.seed, r, Stream.AR1))
                    self._rng.generators[b] = g
                    self._initial[b] = self._model.initial(1, self._rng.rows(slice(b, b + 1)))[0]
            self._coeffs[rows] = self._initial[rows]

    # ------------------------------------------------------------------ source protocol
    def on_pupil(self, pupil) -> None:
        """Check the grid against the plant's pupil (called by the plant)."""
        if pupil.n_pix != self.system.n_pix:
            raise ValueError(
                f"screens of n_pix={self.system.n_pix}: the plant's pupil has {pupil.n_pix}"
            )

    def initial_phase(self, rows: Sequence[int]) -> np.ndarray:
        """The phase ``(len(rows), P, P)`` (rad) of rows ``rows`` at the first frame of their
        episode."""
        rows = [int(b) for b in rows]
        if self.kind == "static":
            return self._static[rows]
        if self.kind == "frozen-flow":
            return self._flow.phase_rows(np.zeros(len(rows), np.int64), np.asarray(rows))
        return self._basis.phase(self._initial[rows])

    def _advance(self) -> None:
        """One plant frame on: every row past its first frame steps its AR(1) process."""
        self._at += 1
        local = self._at - self._start
        moving = np.flatnonzero(local >= 1)
        if len(moving) == self.batch:
            self._coeffs = self._model.step(self._coeffs, self._rng)
            return
        for b in moving:
            one = slice(b, b + 1)
            self._coeffs[one] = self._model.step(self._coeffs[one], self._rng.rows(one))

    def phase(self, frames: np.ndarray) -> np.ndarray:
        """Incident phase at plant frames ``frames`` ``(K,)``: ``(B, K, P, P)`` float32 (rad).

        Row ``b`` shows frame ``frames - start_b`` of its episode (a static row: its screen).
        """
        frames = np.atleast_1d(np.asarray(frames, dtype=np.int64))
        k = len(frames)
        if self.kind == "static":
            return repeated_frames(self._static, k)
        if self.kind == "frozen-flow":  # every row at its own frame, in one pass per frame
            return np.stack([self._flow.phase_rows(t - self._start) for t in frames], axis=1)
        out = []
        for t in frames:
            if t < self._at:
                raise ValueError(f"frame={int(t)}: the process is at frame {self._at}")
            while self._at < t:
                self._advance()
            out.append(self._coeffs.copy())
        return self._basis.phase(np.stack(out, axis=1))
