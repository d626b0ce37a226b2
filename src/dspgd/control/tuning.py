"""Grid search of a controller's gains on the metric a bench would see.

:func:`tune_gains` runs a fresh controller for every ``(gamma, tau)`` of a small grid against a
fresh (reset) plant, all the plant's ``B`` realizations at once, and scores each pair by the
global metric the controller itself saw (``StepInfo.metric``): what a bench can measure, never
a hidden true Strehl. Every grid point uses the same seed, so the pairs are compared on the
same perturbation sequences (common random numbers) and the same realizations.

The perturbations come from the streams :func:`dspgd.loop.run_loop` uses
(:attr:`dspgd.random.Stream.LOOP`, one per ``plant.realizations`` entry), so the run of the
best pair is the run ``run_loop(plant, controller, iterations, seed)`` makes with those gains.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from dspgd._validation import check_choice, check_int
from dspgd.control.base import Controller, check_gain
from dspgd.plant.protocol import Plant
from dspgd.random import BatchRNG, Stream

#: Accepted values of ``tune_gains(score=...)``.
SCORES = ("final", "mean")


@dataclass
class TuningResult:
    """Outcome of :func:`tune_gains`.

    Attributes
    ----------
    gamma, tau : float
        The best pair (``tau`` in the controller's perturbation units, rad for SPGD).
    score : float
        Its score (metric units).
    scores : numpy.ndarray, shape (len(gammas), len(taus)), float64
        Score of every pair; NaN where the run diverged (non-finite metric).
    gammas : numpy.ndarray, shape (len(gammas),)
        The grid of ``gamma``.
    taus : numpy.ndarray, shape (len(taus),)
        The grid of ``tau``.
    curves : numpy.ndarray, shape (len(gammas), len(taus), iterations), float64
        Metric seen per iteration, averaged over realizations.
    maximize : bool
        Whether a higher score is better (``plant.metric_maximize``).
    """

    gamma: float
    tau: float
    score: float
    scores: np.ndarray
    gammas: np.ndarray
    taus: np.ndarray
    curves: np.ndarray
    maximize: bool


def _grid(name: str, values: Sequence[float]) -> np.ndarray:
    values = list(np.atleast_1d(np.asarray(values, dtype=object)))
    if not values:
        raise ValueError(f"{name}=[]: give at least one value")
    return np.array([check_gain(f"{name}[{i}]", v) for i, v in enumerate(values)])


def tune_gains(
    make_plant: Callable[[], Plant],
    make_controller: Callable[[float, float], Controller],
    gammas: Sequence[float],
    taus: Sequence[float],
    iterations: int,
    seed: int = 0,
    score: str = "final",
) -> TuningResult:
    """Pick the ``(gamma, tau)`` whose runs reach the best seen metric.

    Parameters
    ----------
    make_plant : callable
        ``() -> Plant``: returns the plant to tune on (``B`` realizations, the "few
        realizations" of the search); called once per grid point and ``reset()`` before
        each run, so every pair starts from the same aberration.
    make_controller : callable
        ``(gamma, tau) -> Controller``; map the two numbers onto whatever the controller
        calls them (e.g. ``lambda g, t: WFC(gain=g, poke=t)``).
    gammas : sequence of float
        Grid values of the gradient gain, each > 0.
    taus : sequence of float
        Grid values of the perturbation amplitude, each > 0.
    iterations : int
        Iterations per run (>= 1).
    seed : int, default 0
        Seed of the controllers' perturbations (realizations ``plant.realizations``, or
        ``0 .. B-1``, on sub-stream :attr:`dspgd.random.Stream.LOOP`, as in
        :func:`dspgd.loop.run_loop`); the same for every grid point.
    score : {"final", "mean"}, default "final"
        ``"final"``: mean over realizations of the metric seen at the last
        iteration; ``"mean"``: mean over all iterations and realizations (rewards speed).

    Returns
    -------
    TuningResult
        The best pair maximises the score when ``plant.metric_maximize`` (default True),
        else minimises it; diverged runs (non-finite metric) never win.

    Raises
    ------
    RuntimeError
        If every pair diverged.
    """
    gammas = _grid("gammas", gammas)
    taus = _grid("taus", taus)
    iterations = check_int("iterations", iterations, minimum=1)
    seed = check_int("seed", seed)
    check_choice("score", score, SCORES)
    scores = np.full((gammas.size, taus.size), np.nan)
    curves = np.full((gammas.size, taus.size, iterations), np.nan)
    maximize = True
    for i, gamma in enumerate(gammas):
        for k, tau in enumerate(taus):
            plant = make_plant()
            plant.reset()
            maximize = bool(getattr(plant, "metric_maximize", True))
            controller = make_controller(float(gamma), float(tau))
            realizations = getattr(plant, "realizations", range(plant.batch))
            controller.start(plant, BatchRNG(seed, realizations, stream=Stream.LOOP))
            history = np.empty((plant.batch, iterations))
            with np.errstate(over="ignore", invalid="ignore"):
                for it in range(iterations):
                    history[:, it] = controller.step(plant).metric
                    if not np.all(np.isfinite(history[:, it])):
                        history[:, it:] = np.nan
                        break
            curves[i, k] = history.mean(axis=0)
            value = history[:, -1].mean() if score == "final" else history.mean()
            scores[i, k] = value if np.isfinite(value) else np.nan
    if not np.any(np.isfinite(scores)):
        raise RuntimeError("tune_gains: every (gamma, tau) pair diverged (non-finite metric)")
    ranked = np.where(np.isfinite(scores), scores if maximize else -scores, -np.inf)
    i, k = np.unravel_index(int(np.argmax(ranked)), ranked.shape)
    return TuningResult(
        gamma=float(gammas[i]),
        tau=float(taus[k]),
        score=float(scores[i, k]),
        scores=scores,
        gammas=gammas,
        taus=taus,
        curves=curves,
        maximize=maximize,
    )
