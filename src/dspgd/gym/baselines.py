"""The registered methods as policies: :class:`MethodPolicy` runs a controller over an
environment frame for frame, and :func:`rollout` runs any policy.

A controller drives a plant through ``plant.measure`` (``K`` frames per call); a policy is
asked for one action per frame. :class:`MethodPolicy` turns one into the other: the controller
runs in a worker thread against a plant stand-in whose ``measure`` hands each of its ``K``
frames out as an action and takes the reading of that frame back from the next observation.
The hand-over is strictly alternating, so the controller sees exactly the numbers the plant
gave: on an environment built with ``reset_frame=False`` (its frames fall where
:func:`dspgd.loop.run_loop` puts them) its seen metrics, its commands and their true Strehl
ratio equal ``run_loop``'s on the same seeds and realizations, bit for bit; with the reset
frame, the frames are one later (the same numbers on static noiseless screens).

The controller starts at the first action of an episode (:meth:`MethodPolicy.reset` after
each ``env.reset``; after a vector env's episodes end, the policy restarts by itself at its
autoreset) with the perturbation streams of ``run_loop``
(``BatchRNG(seed, realizations, stream=Stream.LOOP)``). The environment's actions must be
absolute; a vector env's sub-environments restart together (no ``target``).
"""

from __future__ import annotations

import queue
import threading
from collections.abc import Callable
from typing import Any

import numpy as np

from dspgd.backend import single_thread_blas
from dspgd.control.base import Controller, StepInfo
from dspgd.plant.protocol import Reading
from dspgd.random import BatchRNG, Stream

#: The plant attributes a controller may read, forwarded by the stand-in.
PLANT_ATTRIBUTES = (
    "batch", "n_commands", "local_size", "metric_maximize", "local_maximize",
    "local_to_command", "command_range", "max_step", "mirror",
)  # fmt: skip


class _Stopped(Exception):
    """Raised inside the worker when the policy is closed."""


class _StandIn:
    """The plant as the controller sees it: every frame goes out as an action."""

    def __init__(self, plant, policy: MethodPolicy) -> None:
        for name in PLANT_ATTRIBUTES:
            if hasattr(plant, name):
                setattr(self, name, getattr(plant, name))
        if hasattr(plant, "calibration_source"):
            self.calibration_source = plant.calibration_source
        self._policy = policy

    def reset(self) -> None:
        """The environment resets the plant."""

    def measure(self, commands: np.ndarray) -> Reading:
        c = np.asarray(commands, dtype=np.float64)
        frames = [self._policy._exchange(c[:, k]) for k in range(c.shape[1])]
        local = None if frames[0].local is None else np.stack([f.local for f in frames], 1)
        slopes = None if frames[0].slopes is None else np.stack([f.slopes for f in frames], 1)
        metric = np.stack([f.metric for f in frames], axis=1)
        return Reading(metric=metric, local=local, slopes=slopes)


def _core_of(env):
    core = getattr(env, "core", None) or getattr(getattr(env, "unwrapped", None), "core", None)
    if core is None:
        raise TypeError(f"env={env!r}: not a dspgd.gym environment")
    return core


class MethodPolicy:
    """A registered method as a policy (see the module docstring).

    Parameters
    ----------
    method : str
        A registered method (:func:`dspgd.methods.method_names`) whose plant is the
        environment's (its sensors: e.g. ``spgd`` and ``modal-sensorless`` on any, ``dspgd2-pdi``
        on a PDI environment).
    env : SensorlessVectorEnv or SensorlessEnv
        The environment (``action="absolute"``); ``observe_local`` / ``observe_slopes`` where
        the method reads them.
    seed : int, default 0
        Seed of the perturbations (``run_loop``'s ``seed``).
    **gains : float
        The method's gains (default: the registry's).

    Attributes
    ----------
    controller : Controller
        The controller.
    metrics : list of numpy.ndarray
        Per completed iteration, the metric the controller saw, ``(B,)``.
    iterates : list of numpy.ndarray
        Per completed iteration, the controller's commands after it, ``(B, n)``.
    """

    def __init__(self, method: str, env, seed: int = 0, **gains: float) -> None:
        self.core = _core_of(env)
        if self.core.episode.action != "absolute":
            raise ValueError(
                f"{method}: runs on absolute actions (episode.action={self.core.episode.action!r})"
            )
        self.method, self.seed = method, int(seed)
        self.controller = self._controller(method, env, gains)
        self.metrics: list[np.ndarray] = []
        self.iterates: list[np.ndarray] = []
        self._thread: threading.Thread | None = None
        self._blas = single_thread_blas()

    def _controller(self, method: str, env, gains: dict) -> Controller:
        plant = self.core.driver.plant
        if hasattr(plant, "evaluate"):  # simulated
            from dspgd.methods import build_controller

            options = getattr(env, "options", None) or env.unwrapped.options
            return build_controller(method, plant, options.system, **gains)
        from dspgd.bench.methods import build

        return build(method, plant, gains)

    # ------------------------------------------------------------------ episodes
    def reset(self) -> None:
        """A new episode: the controller restarts at the next action."""
        self.close()
        self.metrics, self.iterates = [], []

    def _start(self) -> None:
        self._to_worker: queue.Queue = queue.Queue(maxsize=1)
        self._to_main: queue.Queue = queue.Queue(maxsize=1)
        rng = BatchRNG(self.seed, self.core.realizations(), stream=Stream.LOOP)
        stand_in = _StandIn(self.core.driver.plant, self)
        self._thread = threading.Thread(target=self._work, args=(stand_in, rng), daemon=True)
        self._thread.start()

    def _work(self, stand_in: _StandIn, rng: BatchRNG) -> None:
        try:
            # BLAS on one thread while the controller computes, as in run_loop (the same bits
            # whatever the machine's cores); released while it waits for the environment
            with self._blas:
                self.controller.start(stand_in, rng)
                while True:
                    with np.errstate(over="ignore", invalid="ignore"):
                        info: StepInfo = self.controller.step(stand_in)
                    self.metrics.append(np.asarray(info.metric, dtype=np.float64).copy())
                    self.iterates.append(self.controller.commands)
        except _Stopped:
            return
        except BaseException as exc:  # noqa: BLE001 - handed to the main thread
            self._to_main.put(("error", exc))

    def _exchange(self, commands: np.ndarray) -> Reading:
        """Worker side: send one frame's commands, wait for its reading (BLAS released
        meanwhile: a policy left open holds no thread setting)."""
        sent = commands.copy()
        self._blas.__exit__(None, None, None)
        try:
            self._to_main.put(("frame", sent))
            item = self._to_worker.get()
        finally:
            self._blas.__enter__()
        if item is None:
            raise _Stopped
        return item

    # ------------------------------------------------------------------ acting
    def _next(self) -> np.ndarray:
        kind, payload = self._to_main.get()
        if kind == "error":
            self._thread = None
            raise payload
        return payload

    def _deliver(self, observation: dict[str, np.ndarray]) -> None:
        one = not _batched(observation)
        obs = {k: np.asarray(v)[None] if one else np.asarray(v) for k, v in observation.items()}
        self._to_worker.put(
            Reading(metric=obs["metric"][:, 0], local=obs.get("local"), slopes=obs.get("slopes"))
        )

    def __call__(self, observation: dict[str, np.ndarray]) -> np.ndarray:
        """The action after ``observation`` (the reading of the last action's frame).

        Parameters
        ----------
        observation : dict of str to numpy.ndarray
            The environment's last observation (single or batched).

        Returns
        -------
        numpy.ndarray, shape (B, n) or (n,), float64
            The next frame's commands (rad).
        """
        pending = self.core.pending
        if pending.any():  # the episodes ended: the next step restarts them
            if not pending.all():
                raise ValueError(
                    f"{self.method}: sub-environments {np.flatnonzero(pending).tolist()} ended "
                    "alone; a method policy needs the sub-environments to restart together "
                    "(no episode.target)"
                )
            self.finish(observation)
            self.reset()
            action = np.zeros((self.core.batch, self.core.n))
            return action if _batched(observation) else action[0]
        if self._thread is None:
            self._start()
        else:
            self._deliver(observation)
        action = self._next()
        return action if _batched(observation) else action[0]

    def finish(self, observation: dict[str, np.ndarray]) -> None:
        """Hand over the last observation (so its iteration completes), then stop."""
        if self._thread is not None:
            self._deliver(observation)
            self._next()
        self.close()

    @property
    def commands(self) -> np.ndarray:
        """numpy.ndarray, shape (B, n): the controller's commands after its last iteration."""
        return self.controller.commands

    def close(self) -> None:
        """Stop the worker (idempotent)."""
        thread, self._thread = self._thread, None
        if thread is not None and thread.is_alive():
            while not self._to_main.empty():
                self._to_main.get_nowait()
            self._to_worker.put(None)
            thread.join(timeout=10)


def _batched(observation: dict[str, np.ndarray]) -> bool:
    """Whether ``observation`` is a vector env's (a leading batch axis)."""
    return np.ndim(observation["metric"]) == 2


def rollout(
    env,
    policy: Callable[[dict[str, np.ndarray]], np.ndarray],
    steps: int,
    seed: int | None = None,
) -> dict[str, np.ndarray]:
    """Run ``policy`` on ``env`` for ``steps`` frames from a reset.

    Parameters
    ----------
    env : SensorlessVectorEnv or SensorlessEnv
        The environment.
    policy : callable
        ``policy(observation) -> action``; its ``reset()`` (if any) is called after the reset
        and its ``finish(observation)`` (if any) at the end.
    steps : int
        Frames.
    seed : int, optional
        The reset's seed.

    Returns
    -------
    dict of str to numpy.ndarray
        ``reward``, ``strehl``, ``metric``: ``(steps, B)`` (``(steps,)`` for a single env).
    """
    obs, _ = env.reset(seed=seed)
    if hasattr(policy, "reset"):
        policy.reset()
    out: dict[str, list[Any]] = {"reward": [], "strehl": [], "metric": []}
    for _ in range(steps):
        obs, reward, _, _, info = env.step(policy(obs))
        out["reward"].append(reward)
        out["strehl"].append(info["strehl"])
        out["metric"].append(info["metric"])
    if hasattr(policy, "finish"):
        policy.finish(obs)
    return {k: np.asarray(v, dtype=np.float64) for k, v in out.items()}
