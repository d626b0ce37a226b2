"""The engine shared by the environments: ``B`` sub-environments stepping as one batch over a
driver (:class:`~dspgd.gym.simulation.SimulatedDriver` or :class:`~dspgd.gym.bench.
BenchDriver`).

One step is one sensor frame of every sub-environment, in one ``plant.measure`` call. The
engine holds each sub-environment's commands, its step count and its episode count, turns the
plant's reading into the observation, the reward and the end flags, and restarts the
sub-environments whose episode ended (next-step autoreset: the step after the end returns the
first observation of the next episode, with zero reward; its action is not used).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from gymnasium import spaces

from dspgd.gym.parameters import EpisodeParameters
from dspgd.gym.screens import EPISODE_STRIDE, episode_realization


@dataclass
class StepResult:
    """One batched step: arrays with a leading axis ``B``.

    Attributes
    ----------
    observation : dict of str to numpy.ndarray
        The observation of each sub-environment (see :func:`observation_space`).
    reward : numpy.ndarray, shape (B,), float64
        The reward.
    terminated, truncated : numpy.ndarray, shape (B,), bool
        Episode ends: the target was reached; the episode ran its ``steps`` frames.
    info : dict of str to numpy.ndarray
        ``strehl`` (true Strehl ratio of the frame, NaN where none), ``metric`` (the seen
        metric, as measured), ``realization`` (the episode's realization id), ``step``
        (frames into the episode) and ``frame`` (the plant's clock).
    """

    observation: dict[str, np.ndarray]
    reward: np.ndarray
    terminated: np.ndarray
    truncated: np.ndarray
    info: dict[str, np.ndarray]


def observation_space(driver, episode: EpisodeParameters) -> spaces.Dict:
    """The observation space of one sub-environment.

    Keys: ``metric`` ``(1,)`` float64, the global metric of the frame as measured; with the
    options, ``local`` ``(L,)`` float64, ``slopes`` ``(2, S)`` float64, ``image`` ``(c, c)``
    float32 (Strehl units) and ``commands`` ``(history, n)`` float64 (the last applied
    commands, rad, most recent first).

    Parameters
    ----------
    driver : SimulatedDriver or BenchDriver
        The bench the environment runs on.
    episode : EpisodeParameters
        The options.

    Returns
    -------
    gymnasium.spaces.Dict
        The space.
    """
    plant = driver.plant
    box = {"metric": spaces.Box(-np.inf, np.inf, (1,), np.float64)}
    if episode.observe_local:
        if plant.local_size is None:
            raise ValueError(
                "episode.observe_local=True: the plant has no local metrics (use a PDI or "
                "Shack-Hartmann environment)"
            )
        box["local"] = spaces.Box(-np.inf, np.inf, (int(plant.local_size),), np.float64)
    if episode.observe_slopes:
        sensor = getattr(plant, "slopes_sensor", None) or plant.local.sh
        box["slopes"] = spaces.Box(-np.inf, np.inf, (2, int(sensor.n_valid)), np.float64)
    if episode.observe_image:
        q = int(plant.farfield.size)  # the padded PSF side
        if episode.image_pixels > q:
            raise ValueError(
                f"episode.image_pixels={episode.image_pixels}: must be <= the PSF side {q}"
            )
        c = episode.image_pixels
        box["image"] = spaces.Box(0.0, np.inf, (c, c), np.float32)
    if episode.history:
        lo, hi = _limits(driver)
        shape = (episode.history, plant.n_commands)
        box["commands"] = spaces.Box(
            np.broadcast_to(lo, shape), np.broadcast_to(hi, shape), shape, np.float64
        )
    return spaces.Dict(box)


def _limits(driver) -> tuple[np.ndarray, np.ndarray]:
    """The command range ``(lo, hi)``, two ``(n,)`` float64 arrays."""
    n = driver.plant.n_commands
    lo, hi = driver.command_range
    lo = np.broadcast_to(np.asarray(lo, np.float64), (n,)).copy()
    hi = np.broadcast_to(np.asarray(hi, np.float64), (n,)).copy()
    return lo, hi


def action_space(driver, episode: EpisodeParameters) -> spaces.Box:
    """The action space of one sub-environment: ``(n,)`` float32 commands within the range
    (absolute), or changes within ``+-max_step`` (incremental), in rad.

    Parameters
    ----------
    driver : SimulatedDriver or BenchDriver
        The bench the environment runs on.
    episode : EpisodeParameters
        The options.

    Returns
    -------
    gymnasium.spaces.Box
        The space.
    """
    n = driver.plant.n_commands
    if episode.action == "incremental":
        return spaces.Box(-episode.max_step, episode.max_step, (n,), np.float32)
    lo, hi = _limits(driver)
    return spaces.Box(lo.astype(np.float32), hi.astype(np.float32), (n,), np.float32)


class BatchCore:
    """``B`` sub-environments over one driver (see the module docstring).

    Parameters
    ----------
    driver : SimulatedDriver or BenchDriver
        The bench, with ``batch = B`` rows.
    episode : EpisodeParameters
        The options.
    env_ids : sequence of int
        The sub-environment id of each row (``0 <= id <`` :data:`EPISODE_STRIDE`): with the
        seed, it alone sets what the row sees.
    """

    def __init__(self, driver, episode: EpisodeParameters, env_ids: Sequence[int]) -> None:
        self.driver, self.episode = driver, episode
        self.env_ids = np.array([int(i) for i in env_ids], dtype=np.int64)
        b = driver.batch
        if self.env_ids.shape != (b,) or np.any(self.env_ids < 0):
            raise ValueError(f"env_ids={list(env_ids)}: need {b} ids >= 0")
        if np.any(self.env_ids >= EPISODE_STRIDE) or len(set(self.env_ids.tolist())) != b:
            raise ValueError(f"env_ids={list(env_ids)}: need distinct ids < {EPISODE_STRIDE}")
        self.batch, self.n = b, driver.plant.n_commands
        self.lo, self.hi = _limits(driver)
        self.sense = 1.0 if driver.metric_maximize else -1.0
        self.single_observation_space = observation_space(driver, episode)
        self.single_action_space = action_space(driver, episode)
        self.seed: int | None = None
        self.episodes = np.zeros(b, dtype=np.int64)
        self.commands = np.zeros((b, self.n))
        self.steps = np.zeros(b, dtype=np.int64)
        self.previous = np.full(b, np.nan)
        self.history = np.zeros((b, episode.history, self.n))
        self.pending = np.zeros(b, dtype=bool)  # ended: restarted at the next step

    # ------------------------------------------------------------------ episodes
    def realizations(self, rows: Sequence[int] | None = None) -> list[int]:
        """The realization id of the current episode of rows ``rows`` (default all)."""
        rows = range(self.batch) if rows is None else rows
        return [episode_realization(self.env_ids[b], self.episodes[b]) for b in rows]

    def reset(self, seed: int | None) -> StepResult:
        """Every row at the start of an episode: episode 0 under ``seed``, or each row's next
        episode when ``seed`` is None (after a seeded reset)."""
        if seed is not None:
            self.seed = int(seed)
            self.episodes[:] = 0
        else:
            self.episodes += 1
        self.driver.reseed(self.seed, self.realizations())
        rows = np.arange(self.batch)
        self._clear(rows)
        self.pending[:] = False
        if not self.episode.reset_frame:
            return self._result(self._zero_obs(rows), rows, rows)
        reading = self.driver.measure(self.commands)
        obs = self._observe(reading)
        self.previous = self.sense * reading.metric[:, 0]
        return self._result(obs, rows, np.array([], np.int64), reading)

    def _clear(self, rows: np.ndarray) -> None:
        self.commands[rows] = 0.0
        self.steps[rows] = 0
        self.previous[rows] = np.nan
        self.history[rows] = 0.0

    # ------------------------------------------------------------------ steps
    def apply(self, actions: np.ndarray) -> np.ndarray:
        """The commands ``(B, n)`` that ``actions`` ``(B, n)`` give (clipped into range)."""
        a = np.asarray(actions, dtype=np.float64).reshape(self.batch, self.n)
        if self.episode.action == "incremental":
            m = self.episode.max_step
            a = self.commands + np.clip(a, -m, m)
        return np.clip(a, self.lo, self.hi)

    def step(self, actions: np.ndarray, autoreset: bool = True) -> StepResult:
        """One frame of every row; see the module docstring.

        Parameters
        ----------
        actions : numpy.ndarray, shape (B, n)
            The actions (rad).
        autoreset : bool, default True
            Restart the rows whose episode ended at the previous step (the vector env);
            False: they go on (a single environment, which its user resets).

        Returns
        -------
        StepResult
            The rows' observations, rewards, flags and info.
        """
        restart = np.flatnonzero(self.pending) if autoreset else np.array([], np.int64)
        # the rows that go on (every row, most steps: a slice, no index array)
        active = np.setdiff1d(np.arange(self.batch), restart) if len(restart) else slice(None)
        new = self.apply(actions)
        if len(restart):
            self.episodes[restart] += 1
            self._clear(restart)
            new[restart] = 0.0
            if self.episode.reset_frame:
                self.driver.restart(restart, self.realizations(restart))
        self.commands[active] = new[active]
        reading = self.driver.measure(self.commands)
        obs = self._observe(reading)
        seen = self.sense * reading.metric[:, 0]
        reward = seen if self.episode.reward == "metric" else seen - self.previous
        reward = np.where(np.isfinite(self.previous) | (self.episode.reward == "metric"),
                          reward, 0.0)  # fmt: skip
        self.previous = seen.copy()
        self.steps[active] += 1
        if len(restart):
            reward[restart] = 0.0
            if not self.episode.reset_frame:
                self.driver.restart(restart, self.realizations(restart))
                self.previous[restart] = np.nan
                self.history[restart] = 0.0
                zero = self._zero_obs(restart)
                for key, value in zero.items():
                    obs[key][restart] = value
        unmeasured = restart if not self.episode.reset_frame else np.array([], np.int64)
        result = self._result(obs, restart, unmeasured, reading)
        result.reward = reward
        self.pending[:] = False
        if autoreset:
            self.pending[active] = result.terminated[active] | result.truncated[active]
        return result

    # ------------------------------------------------------------------ observations
    def _observe(self, reading) -> dict[str, np.ndarray]:
        ep = self.episode
        if ep.history:
            self.history[:, 1:] = self.history[:, :-1]
            self.history[:, 0] = self.commands
        obs = {"metric": np.array(reading.metric[:, :1], dtype=np.float64)}
        if ep.observe_local:
            obs["local"] = np.array(reading.local[:, 0], dtype=np.float64)
        if ep.observe_slopes:
            obs["slopes"] = np.array(reading.slopes[:, 0], dtype=np.float64)
        if ep.observe_image:
            obs["image"] = self.driver.image(self.commands)
        if ep.history:
            obs["commands"] = self.history.copy()
        return obs

    def _zero_obs(self, rows: np.ndarray) -> dict[str, np.ndarray]:
        """The observation of rows that took no frame: zeros."""
        return {
            key: np.zeros((len(rows),) + space.shape, space.dtype)
            for key, space in self.single_observation_space.spaces.items()
        }

    def _clock(self) -> int:
        """The plant's frame count (a simulated plant's clock, a bench's frames)."""
        return int(self.driver.clock)

    def _result(self, obs, fresh: np.ndarray, unmeasured: np.ndarray, reading=None) -> StepResult:
        """The flags and the info of a step (``fresh``: rows at the start of an episode;
        ``unmeasured``: rows that took no frame)."""
        b = self.batch
        strehl = None if reading is None else self.driver.strehl(self.commands)
        strehl = np.full(b, np.nan) if strehl is None else np.array(strehl, np.float64)
        metric = np.full(b, np.nan) if reading is None else reading.metric[:, 0].copy()
        strehl[unmeasured] = np.nan
        metric[unmeasured] = np.nan
        target = self.episode.target
        terminated = np.zeros(b, dtype=bool)
        if target is not None:
            terminated = np.nan_to_num(self.sense * metric, nan=-np.inf) >= target
        truncated = self.steps >= self.episode.steps
        terminated[fresh] = False
        truncated[fresh] = False
        info = {
            "strehl": strehl,
            "metric": metric,
            "realization": self.env_ids + self.episodes * EPISODE_STRIDE,  # episode_realization
            "step": self.steps.copy(),
            "frame": np.full(b, self._clock(), dtype=np.int64),
        }
        return StepResult(obs, np.zeros(b), terminated, truncated, info)
