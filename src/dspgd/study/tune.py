"""Gains tuned on held-out screens: one method's gain over a grid (:func:`tune_task`), and
every method of an experiment config (:func:`tune_config`, ``dspgd tune``).

The tuned gain of a method (:func:`tuned_gain_name`: ``gamma`` where it has one, else its
first gain) is searched over the method's default times a set of factors
(:func:`tuning_grid`) with :func:`dspgd.control.tune_gains`, on the screens of seed
``experiment.seed + seed_offset`` (never the screens a run is judged on), scored by the mean
over the tuning horizon of the metric the controller sees (never the true Strehl: only what a
bench could measure). Its second gain (``tau``) stays at its default.
"""

from __future__ import annotations

import copy
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from dspgd.config.build import aberration_from, system_from
from dspgd.config.points import experiment_points
from dspgd.control import tune_gains
from dspgd.errors import ConfigError
from dspgd.methods import build, build_controller, get_method
from dspgd.optics.fourier import single_thread_blas

#: The default factors of ``dspgd tune`` on each method's default gain.
FACTORS = (0.25, 0.5, 1.0, 2.0, 4.0)
#: The held-out screens' seed is the experiment's seed plus this (as the scaling study's).
SEED_OFFSET = 1000


def tuned_gain_name(method: str) -> tuple[str, str]:
    """``(tuned gain, second gain passed to tune_gains at its default)`` of ``method``."""
    names = get_method(method).gain_names
    first = "gamma" if "gamma" in names else names[0]
    second = "tau" if "tau" in names else next((n for n in names if n != first), first)
    return first, second


def tuning_grid(method: str, factors: Sequence[float]) -> list[float]:
    """The values of the tuned gain: ``default * factors``, clipped into the gain's limits.

    The same factors at every channel count: a step growing with the channels (as ``dJ/du``
    per channel falls as 1/n) diverged, measured: spgd on 8 x 8 reached 80 % of the fitting
    limit with gamma = 64 and not with 256; on 16 x 16 gamma = 256 and 1024 diverged and
    64 converged (2 screens of seed 7, 128 x 128 pupil)."""
    spec = get_method(method)
    name, _ = tuned_gain_name(method)
    g = spec.gain(name)
    out = []
    for f in factors:
        v = float(g.default) * f
        if g.maximum is not None:
            v = min(v, float(g.maximum))
        if v not in out:
            out.append(v)
    return out


def tune_task(
    method: str, cfg: dict, values: Sequence[float], iterations: int, realizations: int
) -> dict:
    """Tune the gain of ``method`` on the point config ``cfg`` (its seed is the held-out
    one): :func:`dspgd.control.tune_gains` over ``values``, score ``"mean"`` of the seen
    metric over ``iterations``. Returns ``{"gain", "value", "values", "scores", "edge",
    "commands", "seconds"}`` (``edge``: the best value is the first or last of the grid;
    ``commands``: the plant's command count, e.g. (N+1)^2 on the Fried mirror of the
    Shack-Hartmann methods)."""
    t0 = time.perf_counter()
    name, second = tuned_gain_name(method)
    other = float(get_method(method).gain(second).default)
    seed = int(cfg["experiment"]["seed"])
    with single_thread_blas():
        system = system_from(cfg)
        reals = range(realizations)
        plant = build(
            method, aberration_from(cfg, system, reals), system, seed=seed, realizations=reals
        )[0]

        def make_controller(a: float, b: float):  # noqa: ANN202
            gains = {name: a} if name == second else {name: a, second: b}
            return build_controller(method, plant, system, **gains)

        try:
            res = tune_gains(
                lambda: plant,
                make_controller,
                list(values),
                [other],
                iterations,
                seed=seed,
                score="mean",
            )
        except RuntimeError as exc:  # every value diverged
            if "diverged" not in str(exc):
                raise
            res = None
    if res is None:  # every value diverged (an extension of the grid may only see that)
        scores: list[float | None] = [None] * len(values)
        value = None
    else:
        scores = [None if not np.isfinite(v) else float(v) for v in res.scores[:, 0]]
        value = float(res.gamma)
    return {
        "gain": name,
        "value": value,
        "values": [float(v) for v in values],
        "scores": scores,
        "edge": value is not None and _at_edge(list(values), value),
        "maximize": bool(getattr(plant, "metric_maximize", True)),
        "commands": int(plant.n_commands),
        "seconds": round(time.perf_counter() - t0, 2),
    }


def _at_edge(values: Sequence[float], value: float) -> bool:
    return len(values) > 1 and value in (min(values), max(values))


def _at_edge(values: Sequence[float], value: float) -> bool:
    return len(values) > 1 and value in (min(values), max(values))


@dataclass(frozen=True)
class TunedGain:
    """The outcome of tuning one method of a config.

    Attributes
    ----------
    method : str
        The method.
    gain : str
        The tuned gain's name.
    default : float
        Its default.
    value : float or None
        The best value (None: every value diverged).
    values : tuple of float
        The values tried.
    scores : tuple of float or None
        The score of each (the mean seen metric; None where the run diverged).
    edge : bool
        The best value is the first or last tried: widen the factors.
    """

    method: str
    gain: str
    default: float
    value: float | None
    values: tuple[float, ...]
    scores: tuple[float | None, ...]
    edge: bool

    def line(self) -> str:
        """The one-line summary of this tuning."""
        if self.value is None:
            return f"{self.method}: every {self.gain} in {list(self.values)} diverged; kept " \
                f"the default {self.default:g}"  # fmt: skip
        edge = " (at the edge of the grid: widen --factors)" if self.edge else ""
        return f"{self.method}: {self.gain} = {self.value:g} (default {self.default:g}){edge}"


def tune_config(
    resolved: dict,
    factors: Sequence[float] = FACTORS,
    realizations: int = 10,
    iterations: int | None = None,
    seed_offset: int = SEED_OFFSET,
    progress: bool | None = None,
    log: Callable[[str], None] | None = None,
) -> list[TunedGain]:
    """Tune the main gain of every method of a resolved experiment config.

    Parameters
    ----------
    resolved : dict
        A resolved config (:func:`dspgd.config.io.load_config`); its first configuration is
        the system tuned on.
    factors : sequence of float, default :data:`FACTORS`
        The values tried are the method's default gain times these (clipped to its limits).
    realizations : int, default 10
        Held-out screens per value.
    iterations : int, optional
        The tuning horizon (default: the config's ``experiment.iterations``).
    seed_offset : int, default :data:`SEED_OFFSET`
        The held-out screens are those of seed ``experiment.seed + seed_offset``.
    progress : bool, optional
        A progress bar over methods (None: only when stderr is a terminal).
    log : callable, optional
        Receives one line per tuned method.

    Returns
    -------
    list of TunedGain
        One per method, in the config's order.
    """
    from tqdm.auto import tqdm

    log = log or (lambda msg: None)
    if not factors or any(not (f > 0 and np.isfinite(f)) for f in factors):
        raise ConfigError(f"--factors = {list(factors)}: must be positive, finite numbers")
    exp = resolved["experiment"]
    its = int(exp["iterations"] if iterations is None else iterations)
    points = [p for p in experiment_points(resolved) if p.configuration == 0]
    out = []
    disable = (not sys.stderr.isatty()) if progress is None else not progress
    for pt in tqdm(points, desc="tune", unit="method", disable=disable):
        cfg = copy.deepcopy(pt.config)
        cfg["experiment"]["seed"] = int(exp["seed"]) + int(seed_offset)
        name, _ = tuned_gain_name(pt.method)
        values = tuning_grid(pt.method, factors)
        rec = tune_task(pt.method, cfg, values, its, realizations)
        tuned = TunedGain(pt.method, name, float(get_method(pt.method).gain(name).default),
                          rec["value"], tuple(rec["values"]), tuple(rec["scores"]),
                          bool(rec["edge"]))  # fmt: skip
        log(tuned.line())
        out.append(tuned)
    return out


def tuned_config(raw: dict, tuned: Sequence[TunedGain]) -> dict:
    """``raw`` (a config as read from TOML, not resolved) with ``[gains.<method>]`` holding
    the tuned values (methods that diverged at every value keep what they had)."""
    new = copy.deepcopy(raw)
    gains = new.setdefault("gains", {})
    for t in tuned:
        if t.value is not None:
            gains.setdefault(t.method, {})[t.gain] = t.value
    return new


def write_tuned_config(path: Path, raw: dict, tuned: Sequence[TunedGain]) -> Path:
    """Write :func:`tuned_config` as TOML to ``path`` (a new file) and return it."""
    import tomli_w

    text = tomli_w.dumps(tuned_config(raw, tuned))
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_text(text)
    tmp.replace(path)
    return path
