"""The environments: :class:`SensorlessVectorEnv`, ``B`` sub-environments stepping as one
batch (a :class:`gymnasium.vector.VectorEnv`), and :class:`SensorlessEnv`, one
(a :class:`gymnasium.Env`), over the simulated plant or over a bench.

Both are :class:`~dspgd.gym.core.BatchCore` over a driver; the single environment is the batch
of one, so sub-environment ``i`` of a vector env and ``SensorlessEnv(env_id=i)`` give the same
episodes, bit for bit, from the same seed.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import gymnasium
import numpy as np
from gymnasium.utils import seeding
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from dspgd.gym.core import BatchCore, StepResult
from dspgd.gym.options import Options, resolve
from dspgd.gym.simulation import SimulatedDriver

#: The info keys of a step (:class:`~dspgd.gym.core.StepResult`).
INFO_KEYS = ("strehl", "metric", "realization", "step", "frame")


def _driver(options: Options, batch: int, bench: Any = None):
    if bench is None:
        return SimulatedDriver(
            options.method, options.system, options.aberration, options.episode, batch
        )
    from dspgd.gym.bench import BenchDriver  # the bench extra (python-microscope)

    if batch != 1:
        raise ValueError(f"num_envs={batch}: a bench is one sub-environment")
    return BenchDriver(bench, options.episode)


def _check_options(options: dict | None) -> None:
    if options:
        raise ValueError(
            f"reset(options={options!r}): the environments take no reset options (build a new "
            "environment to change them)"
        )


def _seed_of(seed, name: str) -> int | None:
    if seed is None:
        return None
    if isinstance(seed, bool) or not isinstance(seed, int | np.integer) or seed < 0:
        raise ValueError(f"{name}={seed!r}: a seed is an int >= 0 (or None)")
    return int(seed)


class SensorlessVectorEnv(VectorEnv):
    """``num_envs`` sub-environments stepping as one batch (next-step autoreset).

    Parameters
    ----------
    num_envs : int, default 1
        Sub-environments ``B``.
    method : str, default "spgd"
        The registered method whose plant the environment uses (``"spgd"``: the far-field
        metric alone; ``"dspgd2-pdi"``: with a PDI; ``"dspgd2-sh"``: with a Shack-Hartmann).
    env_ids : sequence of int, optional
        The id of each sub-environment (default ``0 .. B-1``); with the seed it alone sets
        what the sub-environment sees.
    bench : BenchPlant, optional
        Run on this bench instead of the simulated plant (see :func:`bench_env`).
    **fields : Any
        ``system`` (a :class:`~dspgd.methods.System`), ``aberration`` (an
        :class:`~dspgd.config.build.AberrationParameters`), ``episode`` (an
        :class:`~dspgd.gym.parameters.EpisodeParameters`), or single fields of those
        (defaults in :mod:`dspgd.gym.options`; :func:`dspgd.gym.options.resolve`).
    """

    metadata = {"autoreset_mode": AutoresetMode.NEXT_STEP, "render_modes": []}

    def __init__(
        self,
        num_envs: int = 1,
        method: str = "spgd",
        *,
        env_ids: Sequence[int] | None = None,
        bench: Any = None,
        **fields: Any,
    ) -> None:
        self.options = resolve(method, **fields)
        self.num_envs = int(num_envs)
        driver = _driver(self.options, self.num_envs, bench)
        ids = range(self.num_envs) if env_ids is None else env_ids
        self.core = BatchCore(driver, self.options.episode, ids)
        self.single_observation_space = self.core.single_observation_space
        self.single_action_space = self.core.single_action_space
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.action_space = batch_space(self.single_action_space, self.num_envs)

    @property
    def plant(self):
        """The plant (a :class:`~dspgd.plant.simulation.SimulatedPlant` or a bench's)."""
        return self.core.driver.plant

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        """Every sub-environment at the start of an episode.

        Parameters
        ----------
        seed : int, optional
            Sub-environment ``i`` starts episode 0 of stream ``(seed, env_ids[i])``; None:
            each starts its next episode (a random seed when never seeded).
        options : dict, optional
            None or empty.

        Returns
        -------
        observation : dict of str to numpy.ndarray
            Batched observations.
        info : dict of str to numpy.ndarray
            Batched info (:data:`INFO_KEYS`).
        """
        _check_options(options)
        seed = _seed_of(seed, "seed")
        super().reset(seed=seed)
        if seed is None and self.core.seed is None:
            self._np_random, seed = seeding.np_random(None)
        obs, _, _, _, info = self._out(self.core.reset(seed))
        return obs, info

    def step(self, actions):
        """One frame of every sub-environment (next-step autoreset).

        Parameters
        ----------
        actions : numpy.ndarray, shape (B, n)
            Actions in rad.

        Returns
        -------
        tuple
            ``(observation, reward, terminated, truncated, info)``, batched.
        """
        return self._out(self.core.step(actions))

    def _out(self, r: StepResult):
        info = {}
        for key in INFO_KEYS:
            info[key] = r.info[key]
            info[f"_{key}"] = np.ones(self.num_envs, dtype=bool)
        return r.observation, r.reward, r.terminated, r.truncated, info

    def close_extras(self, **kwargs: Any) -> None:
        """Release the driver (a bench goes flat)."""
        self.core.driver.close()


class SensorlessEnv(gymnasium.Env):
    """One environment (the batch of one of :class:`SensorlessVectorEnv`).

    Parameters
    ----------
    method : str, default "spgd"
        The registered method whose plant the environment uses.
    env_id : int, default 0
        Its sub-environment id (the same episodes as sub-environment ``env_id`` of a vector
        env).
    bench : Bench or BenchConfig or str or pathlib.Path, optional
        Run on a bench instead (:class:`~dspgd.gym.bench.BenchDriver`).
    **fields : Any
        ``system``, ``aberration``, ``episode`` or single fields of them
        (:func:`dspgd.gym.options.resolve`).
    """

    metadata = {"render_modes": []}

    def __init__(
        self, method: str = "spgd", *, env_id: int = 0, bench: Any = None, **fields: Any
    ) -> None:
        self.options = resolve(method, **fields)
        self.core = BatchCore(_driver(self.options, 1, bench), self.options.episode, [env_id])
        self.observation_space = self.core.single_observation_space
        self.action_space = self.core.single_action_space

    @property
    def plant(self):
        """The plant (a :class:`~dspgd.plant.simulation.SimulatedPlant` or a bench's)."""
        return self.core.driver.plant

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        """The start of an episode: episode 0 of stream ``(seed, env_id)``; None: the next
        episode (a random seed when never seeded).

        Returns
        -------
        observation : dict of str to numpy.ndarray
            The first observation.
        info : dict
            Scalars (:data:`INFO_KEYS`).
        """
        _check_options(options)
        seed = _seed_of(seed, "seed")
        super().reset(seed=seed)
        if seed is None and self.core.seed is None:
            seed = int(self.np_random_seed) % 2**63
        obs, _, _, _, info = self._one(self.core.reset(seed))
        return obs, info

    def step(self, action):
        """One frame.

        Parameters
        ----------
        action : numpy.ndarray, shape (n,)
            The action (rad).

        Returns
        -------
        tuple
            ``(observation, reward, terminated, truncated, info)``.
        """
        return self._one(self.core.step(np.asarray(action)[None], autoreset=False))

    @staticmethod
    def _one(r: StepResult):
        obs = {key: value[0] for key, value in r.observation.items()}
        info = {key: r.info[key][0].item() for key in INFO_KEYS}
        return (obs, float(r.reward[0]), bool(r.terminated[0]), bool(r.truncated[0]), info)

    def close(self) -> None:
        """Release the driver (a bench goes flat)."""
        self.core.driver.close()


def bench_env(bench: Any, method: str | None = None, **fields: Any) -> SensorlessEnv:
    """The environment over a bench.

    Parameters
    ----------
    bench : Bench or BenchConfig or str or pathlib.Path
        An opened :class:`~dspgd.bench.run.Bench`, or a bench config (opened with its
        ``[control] method``'s local metric and closed with the environment).
    method : str, optional
        The method named in the options (default the config's ``[control] method``, or
        ``"spgd"``).
    **fields : Any
        The episode's options (:class:`~dspgd.gym.parameters.EpisodeParameters` fields).

    Returns
    -------
    SensorlessEnv
        The environment.
    """
    if isinstance(bench, str | Path):
        from dspgd.bench.config import load_bench  # the bench extra

        bench = load_bench(bench)
    if method is None:
        method = getattr(getattr(bench, "control", None), "method", None) or "spgd"
    return SensorlessEnv(method, bench=bench, **fields)
