"""A batched Gymnasium environment for sensorless adaptive optics (the ``gym`` extra).

The environment is the simulated plant of a registered method (mirror, far-field metric and,
for the decoupled methods, a PDI or a Shack-Hartmann) or a lab bench: one step is one sensor
frame, an action the mirror commands (rad), the observation what the controllers see (the
seen metric, optionally the local metrics, slopes, focal image and last commands), the reward
the seen metric or its change. The true Strehl ratio is in ``info`` only. ``B`` sub-environments
step as one batch, each with its own random streams, so a sub-environment gives the same
episodes alone or in any batch; any registered method runs over it as a policy
(:class:`MethodPolicy`), frame for frame as :func:`dspgd.loop.run_loop` runs it.

=================  ===============================================================
module             what it holds
=================  ===============================================================
``parameters``     :class:`EpisodeParameters` (length, actions, observations, reward)
``options``        the defaults and the options of an environment
``screens``        per-episode turbulence rows (static, AR(1), frozen flow)
``simulation``     the simulated plant whose rows restart one by one
``bench``          the same over a :class:`~dspgd.bench.plant.BenchPlant`
``core``           the batched engine: spaces, observations, rewards, autoreset
``envs``           :class:`SensorlessVectorEnv`, :class:`SensorlessEnv`, :func:`bench_env`
``baselines``      :class:`MethodPolicy`: a registered method as a policy
``registry``       the registered ids (``dspgd/Sensorless-v0``, ...)
=================  ===============================================================

Importing :mod:`dspgd.gym` registers the ids; ``gymnasium.make("dspgd.gym:dspgd/PDI-v0")``
imports it first. See docs/gym.md.
"""

from __future__ import annotations

import importlib.util

if importlib.util.find_spec("gymnasium") is None:  # one line naming the install
    raise ImportError(
        "dspgd.gym needs gymnasium: pip install 'dspgd[gym]' (or, from a checkout, "
        "pip install '.[gym]')"
    )

from dspgd.gym.baselines import MethodPolicy, rollout
from dspgd.gym.envs import SensorlessEnv, SensorlessVectorEnv, bench_env
from dspgd.gym.options import default_aberration, default_system, resolve
from dspgd.gym.parameters import DEFAULT_STROKE, EpisodeParameters
from dspgd.gym.registry import env_ids, register_envs
from dspgd.gym.screens import EPISODE_STRIDE, episode_realization

register_envs()

__all__ = [
    "DEFAULT_STROKE",
    "EPISODE_STRIDE",
    "EpisodeParameters",
    "MethodPolicy",
    "SensorlessEnv",
    "SensorlessVectorEnv",
    "bench_env",
    "default_aberration",
    "default_system",
    "env_ids",
    "episode_realization",
    "register_envs",
    "resolve",
    "rollout",
]
