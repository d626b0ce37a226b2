"""The scaling study, ``dspgd paper scaling`` (issue #12, item 1).

The paper's introduction says that SPGD's convergence velocity falls as sqrt(N) with the
number N of control channels. This study measures, per method, the iterations K (and sensor
frames) that each screen needs to reach 80 % and 90 % of its own fitting limit, against the
channel count, and fits ``K = c n^alpha``.

Design (the built-in config ``dspgd/configs/studies/scaling.toml`` says it key by key):

* **Cases.** A case is one method at one grid value: on the *mirror* axis an ``N x N`` mirror
  (``n = N^2`` channels, matched sensors) on the paper's screens (Noll 4-20, 1.2 rad RMS, the
  same at every N: only the mirror changes); on the *modes* axis one fixed mirror and screens
  of Noll modes ``4..last`` at a fixed D/r0 (``M = last - 3`` modes, not rescaled), with the
  modal methods controlling those ``M`` modes and spgd all actuators (only the aberration
  changes for spgd; aberration and channels together for the modal methods).
* **One sweep per case** on the study path (:func:`dspgd.study.sweep.run_sweep`: Dask, in
  process, resumable Zarr store ``OUT/stores/<case>.zarr``), each with its own iteration
  budget (a rule per method and axis) and its own tuned gains, which the store's config
  records.
* **Gains re-tuned per case** on held-out screens (seed ``experiment.seed + seed_offset``)
  with :func:`dspgd.control.tune_gains`, scored by the mean over the tuning horizon of the
  metric the controller sees (never the true Strehl). The result is cached in
  ``OUT/tuning.json`` (keyed by a digest of everything the tuning depends on), so a rerun does
  not retune.
* **Levels and censoring** (:func:`first_reach`, :func:`censored_median`): K of a screen is
  the first iteration whose true Strehl reaches ``level x`` its fitting limit; a screen that
  never does within the budget is censored at the budget (K = +inf). The median over screens
  orders the censored screens above every observed K, which is exact for a median: it is
  finite when its middle order statistic(s) are observed, i.e. when fewer than half of the
  screens are censored (for an even count, when the two middle ones are observed), and is
  reported as "> budget" otherwise.
* **Intervals**: percentile bootstrap over screens (the same resampled screens at every grid
  value, since realization ``r`` is the same screen at every N: common random numbers), lower
  and upper 2.5 % order statistics (no interpolation, so a censored bound stays "> budget").
* **Exponent** (:func:`fit_exponent`): least squares of ``log K`` on ``log n`` over the grid
  values whose median is finite; its interval from the same bootstrap (replicates in which a
  used median is censored are left out and counted).
* **Verdict** (:func:`verdict`): the rule is written into the report with the numbers.

Outputs in ``OUT``: ``stores/`` (one Zarr store per case), ``tuning.json``, ``scaling.json``
(every number of the report), ``SCALING.md`` and ``scaling.png``.
"""

from __future__ import annotations

import copy
import itertools
import json
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import tomli_w

from dspgd._compat import tomllib
from dspgd.errors import ConfigError
from dspgd.paper.censored import (  # noqa: F401 - re-exported for the study's users
    bootstrap_indices,
    censored_median,
    first_reach,
    interval,
)

#: Version of ``tuning.json`` and ``scaling.json``.
FORMAT = 1

#: Methods of the modes axis that control ``M`` modes (the others drive every actuator).
MODAL = ("sspgd", "dspgd1", "modal-sensorless")

#: Reference grid value of each axis (budget rule ``iterations * (x / x0) ** exponent``).
X0 = {"mirror": 8, "modes": 3}


# --------------------------------------------------------------------------------------------
# the plan: which cases run, with which budgets
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Case:
    """One method at one grid value (one sweep, one store).

    Attributes
    ----------
    axis : str
        ``"mirror"`` (``x`` = N actuators across) or ``"modes"`` (``x`` = M Zernike modes).
    method : str
        Registry name of the method.
    n_actuators : int
        Mirror actuators across, N.
    modes : int or None
        Zernike modes M of the aberration and of the modal controllers (modes axis only).
    iterations : int
        The iteration budget of the case.
    every : int, default 1
        The honest diagnostics (the true Strehl that K is read from) are evaluated every
        ``every`` iterations (``[diagnostics] every`` of the case's sweep), so K is resolved to
        ``every`` iterations: ``max(1, iterations // scaling.evaluations)``.
    """

    axis: str
    method: str
    n_actuators: int
    modes: int | None
    iterations: int
    every: int = 1

    @property
    def x(self) -> int:
        """The grid value: N (mirror axis) or M (modes axis)."""
        return self.n_actuators if self.axis == "mirror" else int(self.modes)

    @property
    def channels(self) -> int:
        """Control channels of the plan: N^2 commands, or M modes of a modal method on the
        modes axis (the analysis uses the plant's own command count where it differs, e.g.
        (N+1)^2 on the Fried mirror of the Shack-Hartmann methods)."""
        if self.axis == "modes" and self.method in MODAL:
            return int(self.modes)
        return self.n_actuators**2

    @property
    def key(self) -> str:
        """File-name key, e.g. ``mirror-spgd-N08`` or ``modes-sspgd-M12``."""
        tag = f"N{self.n_actuators:02d}" if self.axis == "mirror" else f"M{self.modes:02d}"
        return f"{self.axis}-{self.method}-{tag}"


@dataclass(frozen=True)
class Plan:
    """A checked scaling study: the base sections, the settings and the cases.

    Attributes
    ----------
    base : dict
        The sweep-config tables shared by every case (``experiment``, ``pupil``,
        ``aberration``, ``sweep``, ...), as read.
    settings : dict
        The ``[scaling]`` table after ``--quick`` and the command-line overrides.
    cases : list of Case
        The cases that run, mirror axis first.
    skipped : list of tuple
        ``(axis, method, x, reason)`` of the grid values where a method cannot run.
    quick : bool
        Whether this is the ``--quick`` reduction.
    """

    base: dict = field(repr=False)
    settings: dict = field(repr=False)
    cases: list[Case]
    skipped: list[tuple[str, str, int, str]]
    quick: bool

    @property
    def seed(self) -> int:
        return int(self.base["experiment"]["seed"])

    @property
    def realizations(self) -> int:
        return int(self.base["sweep"]["realizations"])

    @property
    def name(self) -> str:
        return str(self.base["experiment"]["name"])


def _fail(key: str, value: Any, rule: str) -> ConfigError:
    return ConfigError(f"{key} = {value!r}: {rule}")


def _int_list(key: str, value: Any, minimum: int) -> list[int]:
    ok = isinstance(value, list) and value and all(isinstance(v, int) for v in value)
    if not ok or min(value) < minimum or len(set(value)) != len(value):
        raise _fail(key, value, f"must be a non-empty list of distinct whole numbers >= {minimum}")
    return sorted(value)


def _number(key: str, value: Any, minimum: float, integer: bool = False) -> float:
    kinds = (int,) if integer else (int, float)
    if isinstance(value, bool) or not isinstance(value, kinds) or not value >= minimum:
        what = "a whole number" if integer else "a number"
        raise _fail(key, value, f"must be {what} >= {minimum:g}")
    return value


def study_path() -> Path:
    """The built-in config of the scaling study."""
    from dspgd.paper.registry import study_path as path_of

    return path_of("scaling")


def budget(rule: dict, x: int, axis: str, scale: float, most: int) -> int:
    """Iterations of a case: ``ceil(scale * iterations * (x / x0) ** exponent)``, in
    ``[1, most]`` (``x0``: :data:`X0` of ``axis``)."""
    value = scale * rule["iterations"] * (x / X0[axis]) ** rule["exponent"]
    return int(min(most, max(1, math.ceil(value - 1e-9))))


def load_plan(
    path: str | Path | None = None,
    quick: bool = False,
    screens: int | None = None,
    iterations: int | None = None,
    seed: int | None = None,
) -> Plan:
    """Read and check the scaling study at ``path`` (default: the built-in one).

    Parameters
    ----------
    path : str or Path, optional
        The study config (TOML); default :func:`study_path`.
    quick : bool
        Apply the ``[quick]`` reduction.
    screens : int, optional
        Screens per case (replaces ``sweep.realizations``).
    iterations : int, optional
        One iteration budget for every case (replaces the budget rules).
    seed : int, optional
        Master seed (replaces ``experiment.seed``; the tuning screens follow it).

    Returns
    -------
    Plan
        Every case checked as a sweep (its method's rules at its grid value); a method that
        cannot run at a value is in ``skipped`` with the reason.

    Raises
    ------
    ConfigError
        One line naming the key, the value and what is allowed.
    """
    from dspgd.methods import method_names

    path = Path(path) if path is not None else study_path()
    try:
        raw = tomllib.loads(path.read_text())
    except (OSError, tomllib.TOMLDecodeError) as err:
        raise ConfigError(f"study {str(path)!r}: cannot read ({err})") from None
    settings = copy.deepcopy(raw.pop("scaling", None))
    reduction = raw.pop("quick", {})
    if not isinstance(settings, dict):
        raise _fail("scaling", settings, "the study needs a [scaling] table")
    base = raw
    for key in ("experiment", "sweep", "aberration"):
        if not isinstance(base.get(key), dict):
            raise _fail(key, base.get(key), "must be a table")
    if quick:
        if not isinstance(reduction, dict) or not reduction:
            raise _fail("quick", reduction, "--quick needs a [quick] table in the study")
        _apply_quick(base, settings, reduction)
    if screens is not None:
        base["sweep"]["realizations"] = screens
    if seed is not None:
        base["experiment"]["seed"] = seed
    settings["iterations_override"] = iterations
    _check_settings(settings, method_names())
    cases, skipped = _cases(base, settings)
    if not cases:
        raise ConfigError("scaling: no case can run (every method is ruled out at every value)")
    return Plan(base, settings, cases, skipped, quick)


def _apply_quick(base: dict, s: dict, q: dict) -> None:
    """The ``[quick]`` reduction, key by key."""
    known = {
        "pupil_n_pix",
        "realizations",
        "chunk",
        "mirror_n_actuators",
        "modes_last_modes",
        "budget_scale",
        "max_iterations",
        "tuning_realizations",
        "tuning_factors",
        "tuning_horizon",
        "bootstrap",
    }
    for key in q:
        if key not in known:
            raise _fail(
                f"quick.{key}", q[key], f"unknown key (allowed: {', '.join(sorted(known))})"
            )
    if "pupil_n_pix" in q:
        base.setdefault("pupil", {})["n_pix"] = q["pupil_n_pix"]
    for key in ("realizations", "chunk"):
        if key in q:
            base["sweep"][key] = q[key]
    if "mirror_n_actuators" in q:
        s.setdefault("mirror", {})["n_actuators"] = q["mirror_n_actuators"]
    if "modes_last_modes" in q:
        s.setdefault("modes", {})["last_modes"] = q["modes_last_modes"]
    for key in ("budget_scale", "max_iterations", "bootstrap"):
        if key in q:
            s[key] = q[key]
    tuning = s.setdefault("tuning", {})
    for key in ("realizations", "factors", "horizon"):
        if f"tuning_{key}" in q:
            tuning[key] = q[f"tuning_{key}"]


def _check_settings(s: dict, names: Sequence[str]) -> None:
    levels = s.get("levels", [0.8, 0.9])
    if (
        not isinstance(levels, list)
        or not levels
        or not all(isinstance(v, int | float) and 0 < v <= 1 for v in levels)
    ):
        raise _fail("scaling.levels", levels, "must be a non-empty list of fractions in (0, 1]")
    s["levels"] = [float(v) for v in levels]
    s["bootstrap"] = int(_number("scaling.bootstrap", s.get("bootstrap", 1000), 10, True))
    s["bootstrap_seed"] = int(
        _number("scaling.bootstrap_seed", s.get("bootstrap_seed", 0), 0, True)
    )
    s["max_iterations"] = int(
        _number("scaling.max_iterations", s.get("max_iterations", 20000), 1, True)
    )
    s["budget_scale"] = float(_number("quick.budget_scale", s.get("budget_scale", 1.0), 1e-6))
    s["evaluations"] = int(_number("scaling.evaluations", s.get("evaluations", 1000), 1, True))
    t = s.setdefault("tuning", {})
    t["realizations"] = int(
        _number("scaling.tuning.realizations", t.get("realizations", 4), 1, True)
    )
    t["seed_offset"] = int(
        _number("scaling.tuning.seed_offset", t.get("seed_offset", 1000), 1, True)
    )
    t["horizon"] = float(_number("scaling.tuning.horizon", t.get("horizon", 1.0), 1e-6))
    t["extend"] = int(_number("scaling.tuning.extend", t.get("extend", 2), 0, True))
    factors = t.get("factors", [0.25, 1.0, 4.0])
    if (
        not isinstance(factors, list)
        or not factors
        or not all(isinstance(v, int | float) and v > 0 for v in factors)
    ):
        raise _fail("scaling.tuning.factors", factors, "must be a non-empty list of numbers > 0")
    t["factors"] = sorted(float(v) for v in factors)
    for axis in ("mirror", "modes"):
        a = s.get(axis)
        if a is None:
            continue
        if not isinstance(a, dict):
            raise _fail(f"scaling.{axis}", a, "must be a table")
        methods = a.get("methods", [])
        if not isinstance(methods, list) or not methods:
            raise _fail(f"scaling.{axis}.methods", methods, "must be a non-empty list of methods")
        for m in methods:
            if m not in names:
                raise _fail(
                    f"scaling.{axis}.methods", m, f"unknown method (allowed: {', '.join(names)})"
                )
        rules = a.get("budget", {})
        for m in methods:
            rule = rules.get(m)
            if not isinstance(rule, dict) or set(rule) != {"iterations", "exponent"}:
                raise _fail(
                    f"scaling.{axis}.budget.{m}",
                    rule,
                    "needs { iterations = whole number >= 1, exponent = number >= 0 }",
                )
            _number(f"scaling.{axis}.budget.{m}.iterations", rule["iterations"], 1, True)
            _number(f"scaling.{axis}.budget.{m}.exponent", rule["exponent"], 0)
        if axis == "mirror":
            a["n_actuators"] = _int_list("scaling.mirror.n_actuators", a.get("n_actuators"), 2)
        else:
            _number("scaling.modes.n_actuators", a.get("n_actuators"), 2, True)
            a["last_modes"] = _int_list("scaling.modes.last_modes", a.get("last_modes"), 4)
            _number("scaling.modes.d_over_r0", a.get("d_over_r0", 6.0), 1e-9)


def _cases(base: dict, s: dict) -> tuple[list[Case], list[tuple[str, str, int, str]]]:
    cases, skipped = [], []
    override = s.get("iterations_override")
    for axis in ("mirror", "modes"):
        a = s.get(axis)
        if a is None:
            continue
        first = int(base["aberration"].get("first_mode", 4))
        values = a["n_actuators"] if axis == "mirror" else a["last_modes"]
        for method in a["methods"]:
            for v in values:
                n = v if axis == "mirror" else int(a["n_actuators"])
                modes = None if axis == "mirror" else v - first + 1
                x = n if axis == "mirror" else modes
                its = override or budget(
                    a["budget"][method], x, axis, s["budget_scale"], s["max_iterations"]
                )
                case = Case(axis, method, n, modes, its, max(1, its // s["evaluations"]))
                try:
                    case_sweep(base, s, case, {})
                except ConfigError as err:
                    skipped.append((axis, method, x, str(err)))
                    continue
                cases.append(case)
    return cases, skipped


def case_raw(
    base: dict,
    settings: dict,
    case: Case,
    gains: dict,
    seed: int | None = None,
    diagnostics: bool = True,
) -> dict:
    """The sweep config (as a TOML-ready dict) of ``case`` with ``gains`` of its method;
    ``diagnostics``: with the case's ``[diagnostics] every`` (False: the base's, for the
    tuning, which never evaluates them)."""
    raw = copy.deepcopy(base)
    if diagnostics and case.every > 1:
        raw["diagnostics"] = dict(raw.get("diagnostics", {}), every=case.every)
    exp = raw["experiment"]
    exp.update(name=f"scaling-{case.key}", methods=[case.method], iterations=case.iterations)
    exp.pop("figure", None)
    if seed is not None:
        exp["seed"] = seed
    raw.setdefault("mirror", {})["n_actuators"] = case.n_actuators
    if case.axis == "modes":
        ab = raw["aberration"]
        ab["last_mode"] = ab.get("first_mode", 4) + case.modes - 1
        ab["d_over_r0"] = float(settings["modes"].get("d_over_r0", 6.0))
        ab.pop("rms", None)  # the Kolmogorov amplitude of D/r0, not rescaled
        raw.setdefault("modal", {}).update(modes=case.modes, first=ab.get("first_mode", 4))
    raw["gains"] = {case.method: dict(gains)} if gains else {}
    raw["sweep"] = dict(raw["sweep"])
    raw["sweep"]["axes"] = {"method": [case.method]}
    return raw


def case_sweep(base: dict, settings: dict, case: Case, gains: dict, **options: Any):
    """The checked :class:`~dspgd.config.sweep.Sweep` of ``case`` (one line
    :class:`ConfigError` if its method cannot run there); ``options`` (``seed``,
    ``diagnostics``) as in :func:`case_raw`."""
    from dspgd.config.sweep import parse_sweep

    raw = case_raw(base, settings, case, gains, **options)
    return parse_sweep(tomli_w.dumps(raw), f"scaling:{case.key}")


# --------------------------------------------------------------------------------------------
# tuning
# --------------------------------------------------------------------------------------------


def tuned_gain_name(method: str) -> tuple[str, str]:
    """``(tuned gain, second gain passed to tune_gains at its default)`` of ``method``."""
    from dspgd.methods import get_method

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
    from dspgd.methods import get_method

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
    from dspgd.config.build import aberration_from, system_from
    from dspgd.control import tune_gains
    from dspgd.methods import build, build_controller, get_method
    from dspgd.optics.fourier import single_thread_blas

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


def best_gain(values: Sequence[float], scores: Sequence[float | None], maximize: bool = True):
    """The value of the best finite score (the lowest value on a tie), or None when every
    score is None (diverged); as :func:`dspgd.control.tune_gains` ranks them."""
    best, top = None, -math.inf
    for v, sc in sorted(zip(values, scores, strict=True)):
        if sc is None:
            continue
        r = sc if maximize else -sc
        if r > top:
            best, top = float(v), r
    return best


def next_gain(
    method: str,
    grid: Sequence[float],
    values: Sequence[float],
    scores: Sequence[float | None],
    limit: int,
    maximize: bool = True,
) -> float | None:
    """The value to add to a tuning whose best value is at an edge of ``values``, or None.

    The grid ``grid`` is extended beyond its end by its own end ratio (e.g. x4 above its
    largest value, /4 below its smallest) while the best value sits on the edge, at most
    ``limit`` times on each side, and never past the gain's declared limits: a best gain on
    the edge of the searched range is otherwise an untested guess of the optimum. A
    diverged value (score None) ends the extension on its side, being the divergence the
    search looks for."""
    from dspgd.methods import get_method

    best = best_gain(values, scores, maximize)
    if best is None or len(grid) < 2 or not _at_edge(values, best):
        return None
    g = get_method(method).gain(tuned_gain_name(method)[0])
    lo, hi = sorted(grid)[:2], sorted(grid)[-2:]
    if best == max(values):
        if sum(v > max(grid) for v in values) >= limit:
            return None
        v = best * hi[1] / hi[0]
        if g.maximum is not None and v >= float(g.maximum):
            if g.exclusive_max:
                return None
            v = float(g.maximum)
    else:
        if sum(v < min(grid) for v in values) >= limit:
            return None
        v = best * lo[0] / lo[1]  # > 0: never below a lower limit of 0
    return None if v in values else float(v)


def extended_tuning(
    method: str, grid: Sequence[float], record: dict, limit: int
) -> tuple[list[float], list[float]]:
    """Replay the tuning procedure (``grid``, then :func:`next_gain` while at an edge) on
    the scores already in ``record`` (``values``, ``scores``): ``(values reached, values
    that still need a score)``. A record extended further than ``limit`` allows is cut back
    to what the procedure reaches, so the outcome depends only on ``grid`` and ``limit``."""
    known = dict(zip(record.get("values", []), record.get("scores", []), strict=False))
    maximize = bool(record.get("maximize", True))
    values = [float(v) for v in grid]
    while True:
        missing = [v for v in values if v not in known]
        if missing:
            return values, missing
        nxt = next_gain(method, grid, values, [known[v] for v in values], limit, maximize)
        if nxt is None:
            return sorted(values), []
        values.append(nxt)


def _tuning_inputs(plan: Plan, case: Case) -> tuple[dict, list[float], int, int]:
    """``(point config, grid, iterations, realizations)`` of the tuning of ``case``."""
    t = plan.settings["tuning"]
    seed = plan.seed + t["seed_offset"]
    # the tuning scores the seen metric only: the case's diagnostics rate is not an input
    sweep = case_sweep(plan.base, plan.settings, case, {}, seed=seed, diagnostics=False)
    cfg = sweep.points[0].config
    grid = tuning_grid(case.method, t["factors"])
    its = max(1, math.ceil(t["horizon"] * case.iterations - 1e-9))
    return cfg, grid, its, t["realizations"]


#: The cost of one iteration's step relative to spgd's (two frames), per method, on the full
#: study's 192 x 192 pupil at N = 32 (``benchmarks/bench_scaling_cases.py``, docs/scaling.md:
#: spgd 2.8-3.1 ms, dspgd2-pdi 5.3-5.8 ms, dspgd2-sh and dspgd4 12.6-12.9 ms per
#: realization-iteration); the Shack-Hartmann ones grow about as N beyond N = 32 (24-25 ms at
#: N = 64). Only orders work: no result depends on it.
STEP_WEIGHT = {"dspgd2-pdi": 1.9, "dspgd2-sh": 4.2, "dspgd4": 4.2}
#: One evaluation of the honest diagnostics relative to spgd's step (5.5-6.0 ms, same source).
EVALUATION_WEIGHT = 2.0


def tuning_cost(case: Case, iterations: int, evaluations: bool = False) -> float:
    """A proxy of the cost of running ``case`` for ``iterations``, in spgd steps: sensor
    frames per iteration (2, or 2M + 1 per modal-sensorless sweep) over spgd's 2, times the
    method's :data:`STEP_WEIGHT`; with ``evaluations``, plus the honest diagnostics every
    ``case.every`` iterations (:data:`EVALUATION_WEIGHT` each). Only orders the tuning
    tasks (longest first) and the case sweeps (shortest first)."""
    frames = 2 * (case.modes or 0) + 1 if case.method == "modal-sensorless" else 2
    weight = STEP_WEIGHT.get(case.method, 1.0)
    if case.method in ("dspgd2-sh", "dspgd4"):
        weight *= max(1.0, case.n_actuators / 32)
    cost = iterations * frames / 2 * weight
    if evaluations:
        cost += math.ceil(iterations / case.every) * EVALUATION_WEIGHT
    return float(cost)


def tuning_identity(plan: Plan, case: Case) -> str:
    """Digest of everything the tuning of ``case`` depends on (the cache key)."""
    from dspgd.config.points import digest, numbers_config

    cfg, grid, its, reals = _tuning_inputs(plan, case)
    return digest(
        {
            "format": FORMAT,
            "method": case.method,
            "grid": grid,
            "iterations": its,
            "realizations": reals,
            "config": numbers_config(case.method, cfg),
        }
    )


def _read_json(path: Path) -> dict:
    try:
        doc = json.loads(path.read_text())
    except (OSError, ValueError):
        return {}
    return doc if isinstance(doc, dict) and doc.get("format") == FORMAT else {}


def _write_json(path: Path, doc: dict) -> None:
    from dspgd.study.netcdf_store import atomic_write_text

    atomic_write_text(path, json.dumps(doc, indent=1, sort_keys=True) + "\n")


def tune_all(plan: Plan, out: Path, ex: Any, log: Callable[[str], None]) -> dict[str, dict]:
    """The tuned gain of every case: read from ``out/tuning.json`` where its identity
    matches, else tuned on the executor ``ex`` (and written there as each one finishes).

    A best value on an edge of the grid is followed by further values beyond that edge
    (:func:`next_gain`, ``scaling.tuning.extend`` times at most per side), each scored on
    the same held-out screens and perturbations, so the scores merge with the grid's; a
    cached record is continued the same way (:func:`extended_tuning`), without rerunning
    the values it holds."""
    from dspgd.config.points import Task

    path = out / "tuning.json"
    doc = _read_json(path)
    cache = doc.get("cases", {})
    runs = list(doc.get("runs", []))  # wall time of every run that tuned (the measured cost)
    limit = int(plan.settings["tuning"]["extend"])
    result: dict[str, dict] = {}
    inputs = {case.key: _tuning_inputs(plan, case) for case in plan.cases}
    for case in plan.cases:
        ident = tuning_identity(plan, case)
        hit = cache.get(case.key)
        result[case.key] = (
            hit if isinstance(hit, dict) and hit.get("identity") == ident else {"identity": ident}
        )
    t0, tuned_here, extended_here, read, ran = time.perf_counter(), 0, 0, None, False
    while True:
        calls = []
        for i, case in enumerate(plan.cases):
            cfg, grid, its, reals = inputs[case.key]
            values, missing = extended_tuning(case.method, grid, result[case.key], limit)
            if missing:
                calls.append((Task(i, i, 0, range(reals)), (case.method, cfg, missing, its, reals)))
            else:
                _settle(result[case.key], case, grid, values)
        if read is None:
            read = len(plan.cases) - len(calls)
            if read:
                log(f"{plan.name}: {read} tuned gains read from {path}")
        if not calls:
            break
        ran = True
        # longest first (iterations x frames per iteration, a cost proxy), so that the last
        # tunings to finish are short ones and no worker idles at the end; the results do
        # not depend on the order
        calls.sort(key=lambda c: -tuning_cost(plan.cases[c[0].point], c[1][3]) * len(c[1][2]))
        for outcome in ex.run(calls, tune_task):
            case = plan.cases[outcome.task.point]
            if outcome.error is not None:
                raise ConfigError(f"scaling: tuning of {case.key} failed: {outcome.error}")
            r, rec = outcome.result, result[case.key]
            first = "values" not in rec
            known = dict(zip(rec.get("values", []), rec.get("scores", []), strict=False))
            known.update(zip(r["values"], r["scores"], strict=True))
            rec.update(
                {k: r[k] for k in ("gain", "maximize", "commands")},
                values=sorted(known),
                scores=[known[v] for v in sorted(known)],
                seconds=round(float(rec.get("seconds", 0.0)) + r["seconds"], 2),
            )
            best = best_gain(rec["values"], rec["scores"], rec["maximize"])
            if best is None:
                raise ConfigError(
                    f"scaling: tuning of {case.key} failed: every {r['gain']} of "
                    f"{rec['values']} diverged"
                )
            rec["value"] = best
            tried = ", ".join(f"{v:.4g}" for v in r["values"])
            log(
                f"{plan.name}: tuned {case.key}: {r['gain']} = {best:.4g}"
                + ("" if first else f" (grid extended by {tried})")
                + f" ({r['seconds']:.0f} s)"
            )
            tuned_here += first
            extended_here += not first
            cache = {k: v for k, v in result.items() if "value" in v}
            now = {"tuned": tuned_here, "seconds": round(time.perf_counter() - t0, 3)}
            if extended_here:
                now["extended"] = extended_here
            _write_json(path, {"format": FORMAT, "cases": cache, "runs": [*runs, now]})
    if ran:  # the records as settled (edge flags, extensions), with this run's time
        now["seconds"] = round(time.perf_counter() - t0, 3)
        cache = {k: v for k, v in result.items() if "value" in v}
        _write_json(path, {"format": FORMAT, "cases": cache, "runs": [*runs, now]})
    return result


def _settle(rec: dict, case: Case, grid: Sequence[float], values: Sequence[float]) -> None:
    """Set the outcome of a finished tuning record from its scores over ``values`` (the
    values the procedure reached; a record extended further is cut back to them)."""
    known = dict(zip(rec["values"], rec["scores"], strict=True))
    rec["values"] = sorted(values)
    rec["scores"] = [known[v] for v in rec["values"]]
    rec["value"] = best_gain(rec["values"], rec["scores"], rec.get("maximize", True))
    rec["edge"] = _at_edge(rec["values"], rec["value"])
    rec["extended"] = [v for v in rec["values"] if v not in grid]


# --------------------------------------------------------------------------------------------
# the statistics: first reach, censored medians, bootstrap, exponent, verdict
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Fit:
    """``K = c x^alpha`` fitted by least squares in log-log.

    Attributes
    ----------
    alpha, c : float
        Exponent and prefactor (NaN with fewer than two usable points).
    low, high : float
        Bootstrap 95 % interval of ``alpha`` (NaN without a bootstrap).
    used : list of int
        The grid values (x) that entered the fit.
    dropped : int
        Bootstrap replicates left out because a used median was censored in them.
    replicates : int
        Bootstrap replicates drawn (0: no bootstrap).
    """

    alpha: float
    c: float
    low: float = math.nan
    high: float = math.nan
    used: list = field(default_factory=list)
    dropped: int = 0
    replicates: int = 0


def fit_exponent(x: Sequence[float], k: Sequence[float]) -> tuple[float, float]:
    """``(alpha, c)`` of ``k = c x^alpha``: least squares of ``log k`` on ``log x`` over the
    pairs with finite ``k > 0`` (NaN, NaN with fewer than two)."""
    x = np.asarray(x, dtype=float)
    k = np.asarray(k, dtype=float)
    ok = np.isfinite(k) & (k > 0) & (x > 0)
    if ok.sum() < 2 or np.unique(x[ok]).size < 2:
        return (math.nan, math.nan)
    alpha, logc = np.polyfit(np.log(x[ok]), np.log(k[ok]), 1)
    return float(alpha), float(np.exp(logc))


def fit_with_interval(x: Sequence[float], ks: Sequence[np.ndarray], idx: np.ndarray) -> Fit:
    """Fit ``median K = c x^alpha`` over the grid values ``x`` (``ks[i]``: the per-screen K
    at ``x[i]``, ``inf`` censored) with the bootstrap interval from the resampled screen
    indices ``idx`` ``(replicates, R)``, the same for every grid value (paired)."""
    x = np.asarray(x, dtype=float)
    med = np.array([float(censored_median(k)) for k in ks])
    used = np.isfinite(med) & (med > 0)
    alpha, c = fit_exponent(x[used], med[used])
    if not np.isfinite(alpha) or idx is None:
        return Fit(alpha, c, used=[int(v) for v in x[used]])
    boot = np.stack(
        [censored_median(np.asarray(k)[idx]) for k, u in zip(ks, used, strict=True) if u]
    )
    lx = np.log(x[used])
    ok = np.all(np.isfinite(boot) & (boot > 0), axis=0)
    slopes = np.full(boot.shape[1], np.nan)
    if ok.any():
        ly = np.log(boot[:, ok])
        xm = lx - lx.mean()
        slopes[ok] = (xm[:, None] * (ly - ly.mean(axis=0))).sum(axis=0) / (xm**2).sum()
    low, high = interval(slopes)
    return Fit(alpha, c, low, high, [int(v) for v in x[used]], int((~ok).sum()), len(ok))


def held_gain_fits(
    x: Sequence[float],
    gains: Sequence[float],
    ks: Sequence[np.ndarray],
    idx: np.ndarray | None,
) -> list[tuple[float, Fit]]:
    """The fit of :func:`fit_with_interval` over each run of consecutive grid values that
    share one tuned gain, the runs of at least two values only.

    The tuned gain moves in grid steps (a factor of 4); where it switches between two
    neighbouring grid values, K jumps with it and the fit over the whole axis carries the
    jump. Over a run of values at one gain the exponent is free of it.

    Parameters
    ----------
    x : sequence of float, length G
        The grid values (channels or modes), in the order of the axis.
    gains : sequence of float, length G
        The tuned gain at each value.
    ks : sequence of numpy.ndarray, each shape (R,)
        Per-screen K at each value (``inf`` censored).
    idx : numpy.ndarray, shape (replicates, R), or None
        The bootstrap's resampled screen indices (None: no interval).

    Returns
    -------
    list of (float, Fit)
        ``(gain, fit)`` per run of two or more values, in axis order.
    """
    out, start = [], 0
    for gain, run in itertools.groupby(gains):
        stop = start + len(list(run))
        if stop - start >= 2:
            out.append((float(gain), fit_with_interval(x[start:stop], ks[start:stop], idx)))
        start = stop
    return out


def verdict(fit: Fit, claim: float = 0.5, other: float = 1.0) -> str:
    """The verdict on ``K ∝ n^claim`` against ``K ∝ n^other`` (the rule is in the text)."""
    if not np.isfinite(fit.alpha):
        return "no verdict: fewer than two channel counts with a finite median"
    if not (np.isfinite(fit.low) and np.isfinite(fit.high)):
        return f"no verdict: alpha = {fit.alpha:.2f} without a bootstrap interval"
    if fit.dropped > 0.025 * fit.replicates:
        return (
            f"no verdict: alpha = {fit.alpha:.2f}, but a fitted median is censored in "
            f"{fit.dropped} of {fit.replicates} bootstrap replicates (more than 2.5 %: the "
            "interval is not trusted; raise the budget)"
        )
    a = fit.low <= claim <= fit.high
    b = fit.low <= other <= fit.high
    where = f"alpha = {fit.alpha:.2f} [{fit.low:.2f}, {fit.high:.2f}]"
    if a and not b:
        return (
            f"consistent with sqrt(n) (alpha = {claim:g}), not with n (alpha = {other:g}): {where}"
        )
    if b and not a:
        return (
            f"consistent with n (alpha = {other:g}), not with sqrt(n) (alpha = {claim:g}): {where}"
        )
    if a and b:
        return f"undecided: both alpha = {claim:g} and {other:g} lie in {where}"
    side = "slower" if fit.low > other else ("between" if fit.low > claim else "faster")
    detail = {
        "slower": f"K grows faster than n^{other:g}",
        "between": f"K grows faster than n^{claim:g} and slower than n^{other:g}",
        "faster": f"K grows slower than n^{claim:g}",
    }[side]
    return f"neither alpha = {claim:g} nor {other:g}: {detail} ({where})"


VERDICT_RULE = (
    "Rule: the paper's sqrt(N) statement (K ∝ n^0.5, n the control channels) is *supported* "
    "when 0.5 lies in the bootstrap 95 % interval of alpha and 1 does not, *refuted in favour "
    "of n* when 1 lies in it and 0.5 does not, *undecided* when both do, and refuted by "
    "either when neither does; no verdict when a fitted median is censored in more than "
    "2.5 % of the bootstrap replicates."
)


# --------------------------------------------------------------------------------------------
# running and analysing the study
# --------------------------------------------------------------------------------------------


def store_path(out: Path, case: Case) -> Path:
    """The Zarr store of ``case`` under ``out``."""
    return out / "stores" / f"{case.key}.zarr"


def run_study(
    plan: Plan,
    out: str | Path,
    scheduler: Any = "local",
    workers: int | None = None,
    progress: bool | None = None,
    log: Callable[[str], None] | None = None,
    figure_format: str = "png",
) -> tuple[dict, list]:
    """Tune, run and analyse ``plan`` into ``out``; returns ``(results, failures)``.

    ``scheduler``: ``"local"`` (an embedded Dask cluster of ``workers`` processes), a
    scheduler address, ``"none"`` (in this process) or a ``distributed.Client``. Every case
    is one sweep into its store (resumed on a rerun); the tuned gains are cached in
    ``out/tuning.json``. Writes ``scaling.json``, ``SCALING.md`` and ``scaling.<figure_format>``
    (png, pdf or svg)."""
    from dspgd.study.engine import executor
    from dspgd.study.executors import IN_PROCESS, dask_client
    from dspgd.study.integrity import check_writable_folder
    from dspgd.study.sweep import run_sweep

    log = log or (lambda msg: None)
    out = Path(out)
    check_writable_folder(out, "-o")
    (out / "stores").mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    for axis, method, x, reason in plan.skipped:
        log(f"{plan.name}: {method} left out at {'N' if axis == 'mirror' else 'M'} = {x}: {reason}")
    failures: list = []
    seconds: dict[str, float] = {}

    def body(sched: Any) -> dict:
        with executor(sched, name=plan.name, log=log) as ex:
            tuned = tune_all(plan, out, ex, log)
        kept = 0
        # shortest first (a cost proxy): an interrupted run has finished the most cases, and
        # the long ones start where there is time for them; the results do not depend on it
        for case in sorted(plan.cases, key=lambda c: tuning_cost(c, c.iterations, True)):
            if read_summary(plan, out, case, tuned) is not None:
                kept += 1
                continue
            t = tuned[case.key]
            sweep = case_sweep(plan.base, plan.settings, case, {t["gain"]: t["value"]})
            tc = time.perf_counter()
            done = run_sweep(
                sweep,
                store_path(out, case),
                scheduler=sched,
                workers=workers,
                progress=progress,
                log=log,
            )
            seconds[case.key] = round(time.perf_counter() - tc, 2)
            failures.extend(done.failed)
            if done.written:
                log(
                    f"{plan.name}: {case.key}: {len(done.written)} tasks written "
                    f"({case.iterations} iterations, {seconds[case.key]:.0f} s)"
                )
            if not done.failed:
                write_summary(
                    plan,
                    out,
                    case,
                    tuned,
                    run={
                        "seconds": seconds[case.key],
                        "tasks_written": len(done.written),
                        "tasks": len(sweep.tasks()),
                    },
                )
        if kept:
            log(f"{plan.name}: {kept} cases read from their summaries in {out / 'cases'}")
        return tuned

    if isinstance(scheduler, str) and scheduler not in IN_PROCESS:
        with dask_client(scheduler, workers) as client:
            tuned = body(client)
    else:
        tuned = body(scheduler)
    summaries = read_summaries(plan, out, tuned)
    results = analyse(plan, out, tuned, summaries)
    results["seconds"] = {"total": round(time.perf_counter() - t0, 1), "cases": seconds}
    results["cost"] = study_cost(plan, out, summaries)
    _write_json(out / "scaling.json", results)
    write_report(results, out)
    plot(results, out / f"scaling.{figure_format}")
    return results, failures


def _case_arrays(path: Path) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(strehl (R, I+1), fitting limit (R,), frames (I+1,))`` of a one-method store, only
    the realizations written."""
    from dspgd.study.zarr_store import METHOD_DIM, open_store, realization_mask

    ds = open_store(path)
    try:
        mask = np.asarray(realization_mask(ds).isel({METHOD_DIM: 0}).values, dtype=bool)
        s = np.asarray(ds["strehl"].isel({METHOD_DIM: 0}).values)[mask]
        fl = np.asarray(ds["fitting_limit"].isel({METHOD_DIM: 0}).values)[mask]
        frames = np.asarray(ds["frames"].isel({METHOD_DIM: 0}).values)
    finally:
        ds.close()
    return s, fl, frames


def summarize(
    strehl: np.ndarray, fl: np.ndarray, frames: np.ndarray, levels: Sequence[float]
) -> dict:
    """The numbers of one case that the report needs, per screen: the true Strehl at the
    first and last iteration, the fitting limit, and per level the first iteration reaching
    ``level x`` the fitting limit and the frames consumed up to it (None: censored).

    Parameters
    ----------
    strehl : ndarray, shape (R, I+1)
        True Strehl per screen and iteration (NaN where not evaluated).
    fl : ndarray, shape (R,)
        Fitting limit (Strehl) of each screen.
    frames : ndarray, shape (I+1,)
        Sensor frames consumed up to each iteration, calibration included.
    levels : sequence of float
        Fractions of the fitting limit.

    Returns
    -------
    dict
        JSON-ready: ``screens``, ``dtype`` (of the Strehl values), ``strehl_start`` and
        ``strehl_final`` (R,), ``fitting_limit`` (R,) with ``fitting_limit_dtype``,
        ``frames_budget``, and ``levels[f"{level:g}"]`` with ``iterations`` and ``frames``
        (R,) (None where censored). Floats are exact (JSON keeps every float64 bit), so a
        report from summaries equals one from the stores.
    """
    doc: dict = {
        "screens": int(len(strehl)),
        "dtype": str(strehl.dtype),
        "strehl_start": [float(v) for v in strehl[:, 0]],
        "strehl_final": [float(v) for v in strehl[:, -1]],
        "fitting_limit": [float(v) for v in fl],
        "fitting_limit_dtype": str(fl.dtype),
        "frames_budget": int(frames[-1]),
        "levels": {},
    }
    for level in levels:
        k = first_reach(strehl, level * fl)
        fr = np.where(np.isfinite(k), frames[np.minimum(k, len(frames) - 1).astype(int)], np.inf)
        doc["levels"][f"{level:g}"] = {
            "iterations": [None if np.isinf(v) else int(v) for v in k],
            "frames": [None if np.isinf(v) else int(v) for v in fr],
        }
    return doc


def _reached(values: Sequence[int | None]) -> np.ndarray:
    """A summary's per-screen K (None: censored) as floats, +inf where censored."""
    return np.array([np.inf if v is None else float(v) for v in values])


def summary_path(out: Path, case: Case) -> Path:
    """The summary of ``case`` under ``out`` (``cases/<case>.json``)."""
    return out / "cases" / f"{case.key}.json"


def summary_identity(plan: Plan, case: Case, tuned: dict) -> str:
    """Digest of everything the summary of ``case`` depends on: its sweep's numbers (tuned
    gain, budget, diagnostics rate, seed, screens) and the levels."""
    from dspgd.config.points import digest, numbers_config

    t = tuned[case.key]
    point = case_sweep(plan.base, plan.settings, case, {t["gain"]: t["value"]}).points[0]
    return digest(
        {
            "format": FORMAT,
            "method": case.method,
            "config": numbers_config(case.method, point.config),
            "realizations": plan.realizations,
            "levels": [float(v) for v in plan.settings["levels"]],
        }
    )


def _checksum(doc: dict) -> str:
    from dspgd.config.points import digest

    return digest({k: v for k, v in doc.items() if k != "checksum"})


def write_summary(plan: Plan, out: Path, case: Case, tuned: dict, run: dict) -> dict | None:
    """Summarize the store of ``case`` into ``out/cases/<case>.json`` (atomically, with its
    identity and a checksum) when every screen is in it; ``run`` (seconds, tasks written)
    is recorded beside the numbers. Returns the summary, or None (store incomplete)."""
    strehl, fl, frames = _case_arrays(store_path(out, case))
    if len(strehl) != plan.realizations:
        return None
    doc = summarize(strehl, fl, frames, plan.settings["levels"])
    doc |= {
        "format": FORMAT,
        "case": case.key,
        "identity": summary_identity(plan, case, tuned),
        "run": run,
    }
    doc["checksum"] = _checksum(doc)
    path = summary_path(out, case)
    path.parent.mkdir(parents=True, exist_ok=True)
    _write_json(path, doc)
    return doc


def read_summary(plan: Plan, out: Path, case: Case, tuned: dict) -> dict | None:
    """The summary of ``case`` when it is intact (checksum) and of this case (identity),
    else None: the case is then computed, or resumed from its store."""
    doc = _read_json(summary_path(out, case))
    if not doc or doc.get("checksum") != _checksum(doc):
        return None
    if doc.get("identity") != summary_identity(plan, case, tuned):
        return None
    return doc


def read_summaries(plan: Plan, out: Path, tuned: dict) -> dict[str, dict]:
    """The intact, current summary of every case that has one (:func:`read_summary`), by
    case key: read once per run, for :func:`analyse` and :func:`study_cost`."""
    found = {c.key: read_summary(plan, out, c, tuned) for c in plan.cases}
    return {k: v for k, v in found.items() if v is not None}


def study_cost(plan: Plan, out: Path, summaries: dict[str, dict]) -> dict:
    """The measured wall time of the whole study, over every run that computed part of it:
    the tuning runs (``tuning.json``) and the sweep of each case in the run that finished it
    (its summary in ``summaries``, from :func:`read_summaries`). ``partial``: cases whose
    sweep was finished from tasks written by an earlier run, whose earlier part is not
    counted; ``not_timed``: cases without a summary that records its run."""
    runs = _read_json(out / "tuning.json").get("runs", [])
    sweeps, partial, missing = 0.0, [], []
    for case in plan.cases:
        run = summaries.get(case.key, {}).get("run", {})
        if "seconds" not in run:
            missing.append(case.key)
            continue
        sweeps += float(run["seconds"])
        if run.get("tasks_written", 0) < run.get("tasks", 0):
            partial.append(case.key)
    tuning = sum(float(r.get("seconds", 0.0)) for r in runs)
    return {
        "tuning_seconds": round(tuning, 1),
        "tuning_runs": len(runs),
        "sweep_seconds": round(sweeps, 1),
        "total_seconds": round(tuning + sweeps, 1),
        "partial": partial,
        "not_timed": missing,
    }


def _channels(plan: Plan, case: Case, tuned: dict) -> int:
    """The control channels of ``case``: M modes for a modal method on the modes axis, else
    the plant's command count (from the tuning, or from a plant built on a flat screen)."""
    if case.axis == "modes" and case.method in MODAL:
        return int(case.modes)
    if "commands" in tuned:
        return int(tuned["commands"])
    from dspgd.config.build import system_from
    from dspgd.methods import build_plant
    from dspgd.plant.aberrations import StaticAberration

    system = system_from(case_sweep(plan.base, plan.settings, case, {}).points[0].config)
    flat = np.zeros((1, system.n_pix, system.n_pix), dtype=np.float32)
    return int(build_plant(case.method, StaticAberration(flat), system).n_commands)


def _fit_row(f: Fit) -> dict:
    """The numbers of a fit as ``scaling.json`` holds them."""
    return {"alpha": f.alpha, "alpha_ci": [f.low, f.high], "used": f.used, "dropped": f.dropped}


def analyse(plan: Plan, out: Path, tuned: dict, summaries: dict | None = None) -> dict:
    """Per case and level the median iterations and frames with their bootstrap intervals
    and censored counts; per axis, method and level the fitted exponent and the verdict."""
    s = plan.settings
    levels = s["levels"]
    n = plan.realizations
    idx = bootstrap_indices(n, s["bootstrap"], s["bootstrap_seed"])
    cases, per_k, channels = [], {}, {}
    for case in plan.cases:
        summ = (summaries or {}).get(case.key) or summarize(
            *_case_arrays(store_path(out, case)), levels
        )
        strehl_start, strehl_final = (
            np.asarray(summ[k], dtype=summ["dtype"]) for k in ("strehl_start", "strehl_final")
        )
        fl = np.asarray(summ["fitting_limit"], dtype=summ["fitting_limit_dtype"])
        channels[case.key] = _channels(plan, case, tuned[case.key])
        row = {
            "key": case.key,
            "axis": case.axis,
            "method": case.method,
            "x": case.x,
            "n_actuators": case.n_actuators,
            "modes": case.modes,
            "channels": channels[case.key],
            "budget": case.iterations,
            "every": case.every,
            "screens": int(summ["screens"]),
            "gain": {tuned[case.key]["gain"]: tuned[case.key]["value"]},
            "gain_grid": tuned[case.key]["values"],
            "gain_scores": tuned[case.key]["scores"],
            "gain_at_grid_edge": tuned[case.key]["edge"],
            "gain_grid_extended": tuned[case.key].get("extended", []),
            "strehl_start": float(np.mean(strehl_start)),
            "strehl_final": float(np.mean(strehl_final)),
            "fitting_limit": float(np.mean(fl)),
            "frames_budget": int(summ["frames_budget"]),
            "levels": {},
        }
        complete = summ["screens"] == n
        for level in levels:
            k, fr = (_reached(summ["levels"][f"{level:g}"][q]) for q in ("iterations", "frames"))
            per_k[case.key, level] = (k, fr, complete)
            med = float(censored_median(k))
            boot = censored_median(k[idx]) if complete else np.array([np.nan])
            fmed = float(censored_median(fr))
            fboot = censored_median(fr[idx]) if complete else np.array([np.nan])
            row["levels"][f"{level:g}"] = {
                "iterations": med,
                "iterations_ci": interval(boot),
                "frames": fmed,
                "frames_ci": interval(fboot),
                "censored": int(np.isinf(k).sum()),
            }
        cases.append(row)
    fits, held = [], []
    for axis in ("mirror", "modes"):
        methods = list(dict.fromkeys(c.method for c in plan.cases if c.axis == axis))
        for method in methods:
            mine = [c for c in plan.cases if c.axis == axis and c.method == method]
            xs = [channels[c.key] if axis == "mirror" else c.x for c in mine]
            for level in levels:
                ks = [per_k[c.key, level][0] for c in mine]
                ok = all(per_k[c.key, level][2] for c in mine)
                where = {"axis": axis, "method": method, "level": level}
                f = fit_with_interval(xs, ks, idx if ok else None)
                fits.append(
                    where
                    | _fit_row(f)
                    | {
                        "x": "channels n (commands)" if axis == "mirror" else "modes M",
                        "c": f.c,
                        "alpha_across": 2 * f.alpha if axis == "mirror" else None,
                        "verdict": verdict(f) if axis == "mirror" else None,
                    }
                )
                name = tuned[mine[0].key]["gain"]
                gains = [tuned[c.key]["value"] for c in mine]
                for gain, h in held_gain_fits(xs, gains, ks, idx if ok else None):
                    held.append(where | {"gain": {name: gain}} | _fit_row(h))
    return {
        "format": FORMAT,
        "study": plan.name,
        "quick": plan.quick,
        "seed": plan.seed,
        "tuning_seed": plan.seed + s["tuning"]["seed_offset"],
        "screens": n,
        "pupil_n_pix": int(plan.base.get("pupil", {}).get("n_pix", 128)),
        "levels": levels,
        "bootstrap": s["bootstrap"],
        "cases": cases,
        "fits": fits,
        "held_gain_fits": held,
        "skipped": [list(v) for v in plan.skipped],
        "rule": VERDICT_RULE,
    }


def _fmt_k(v: float, ci: Sequence[float] | None = None, budget: int | None = None) -> str:
    def one(x: float) -> str:
        if math.isnan(x):
            return "-"
        return f"> {budget}" if math.isinf(x) else f"{x:.0f}" if x >= 10 else f"{x:.1f}"

    text = one(v)
    if ci is not None and not math.isnan(ci[0]):
        text += f" [{one(ci[0])}, {one(ci[1])}]"
    return text


def _fmt_alpha(f: dict) -> str:
    if not np.isfinite(f["alpha"]):
        return "-"
    lo, hi = f["alpha_ci"]
    ci = f" [{lo:.2f}, {hi:.2f}]" if np.isfinite(lo) else ""
    return f"{f['alpha']:.2f}{ci}"


def report_text(results: dict) -> str:
    """The Markdown of ``SCALING.md``."""
    levels = [f"{v:g}" for v in results["levels"]]
    lines = [
        "# Scaling study: iterations to the fitting limit against the control channels",
        "",
        f"Study `{results['study']}`{' (--quick reduction)' if results['quick'] else ''}: "
        f"{results['screens']} screens per case (seed {results['seed']}), gains tuned per "
        f"case on held-out screens (seed {results['tuning_seed']}) by the seen metric, pupil "
        f"{results['pupil_n_pix']} x {results['pupil_n_pix']}. K: first iteration whose true "
        "Strehl reaches the level times the screen's own fitting limit (the least-squares "
        "mirror fit); median over screens with the bootstrap 95 % interval "
        f"({results['bootstrap']} replicates); a screen that never reaches it is censored "
        "at the budget, and a median over at least half censored screens reads '> budget'. "
        "A budget marked '(every k)': the true Strehl was evaluated every k iterations (and at "
        "the last), so K is the first evaluated iteration at the level: never below the "
        "first iteration that reached it, and at most k - 1 above it where the curve stays "
        "there.",
        "",
        "## Verdict on the paper's statement (§1: convergence velocity falls as √N)",
        "",
        results["rule"],
        "",
    ]
    for f in results["fits"]:
        if f["axis"] == "mirror":
            lines.append(
                f"* **{f['method']}**, {100 * f['level']:.0f} % of the fitting limit: "
                f"{f['verdict']}."
            )
    lines += [
        "",
        "## Exponents",
        "",
        "alpha of K = c n^alpha (mirror axis: n = the commands the controller drives, N^2, "
        "or (N+1)^2 on the Fried mirror of the Shack-Hartmann methods; modes axis: n = M "
        "modes); `across` is about the exponent against N (2 alpha).",
        "",
        "| axis | method | level | alpha [95 %] | across | fitted on | left out |",
        "|---|---|---|---|---|---|---|",
    ]
    for f in results["fits"]:
        across = (
            f"{f['alpha_across']:.2f}"
            if f["alpha_across"] is not None and np.isfinite(f["alpha"])
            else "-"
        )
        lines.append(
            f"| {f['axis']} | {f['method']} | {f['level']:g} | {_fmt_alpha(f)} | "
            f"{across} | {f['used']} | {f['dropped']} |"
        )
    lines += ["", "(*left out*: bootstrap replicates in which a fitted median was censored.)", ""]
    held = [h for h in results.get("held_gain_fits", []) if np.isfinite(h["alpha"])]
    if held:
        lines += [
            "### Exponents at a held gain",
            "",
            "The tuned gain moves in steps of the tuning grid (a factor of 4). Where it "
            "switches between neighbouring grid values, K jumps with it and the exponent "
            "above carries the jump. These fits are over the runs of consecutive grid values "
            "that kept the same tuned gain (two values or more), and are free of it.",
            "",
            "| axis | method | level | gain | alpha [95 %] | fitted on | left out |",
            "|---|---|---|---|---|---|---|",
        ]
        for h in held:
            ((g, v),) = h["gain"].items()
            lines.append(
                f"| {h['axis']} | {h['method']} | {h['level']:g} | {g} {v:.4g} | "
                f"{_fmt_alpha(h)} | {h['used']} | {h['dropped']} |"
            )
        lines.append("")
    lines += [
        "On the mirror axis only the mirror changes (the same 17-mode screens at every N). On "
        "the modes axis the mirror is fixed: spgd drives all its actuators whatever M, so its "
        "exponent is the effect of the aberration alone; the modal methods control the M "
        "modes, so theirs is that of the aberration and their channels together.",
        "",
    ]
    for axis, title in (
        ("mirror", "Mirror axis: N x N actuators, paper's screens"),
        ("modes", "Modes axis: fixed mirror, Noll 4..M+3 at fixed D/r0"),
    ):
        rows = [c for c in results["cases"] if c["axis"] == axis]
        if not rows:
            continue
        lines += [
            f"## {title}",
            "",
            "| method | "
            + ("N | channels" if axis == "mirror" else "N | M")
            + " | budget | tuned gain | S start -> end | fit limit | "
            + " | ".join(f"K{lv} iterations | K{lv} frames | censored {lv}" for lv in levels)
            + " |",
            "|" + "---|" * (7 + 3 * len(levels)),
        ]
        for c in rows:
            ((g, v),) = c["gain"].items()
            edge = " (edge)" if c["gain_at_grid_edge"] else ""
            if c.get("gain_grid_extended"):
                edge += " (grid extended)"
            cells = [
                c["method"],
                str(c["n_actuators"]),
                str(c["channels"] if axis == "mirror" else c["modes"]),
                str(c["budget"]) + (f" (every {c['every']})" if c.get("every", 1) > 1 else ""),
                f"{g} {v:.4g}{edge}",
                f"{c['strehl_start']:.3f} -> {c['strehl_final']:.3f}",
                f"{c['fitting_limit']:.3f}",
            ]
            for lv in levels:
                d = c["levels"][lv]
                cells += [
                    _fmt_k(d["iterations"], d["iterations_ci"], c["budget"]),
                    _fmt_k(d["frames"], d["frames_ci"], c["frames_budget"]),
                    f"{d['censored']}/{c['screens']}",
                ]
            lines.append("| " + " | ".join(cells) + " |")
        lines.append("")
    if results["skipped"]:
        lines += ["## Left out", ""]
        for axis, method, x, reason in results["skipped"]:
            lines.append(f"* {method} at {'N' if axis == 'mirror' else 'M'} = {x}: {reason}")
        lines.append("")
    cost = results.get("cost")
    if cost:
        hours = cost["total_seconds"] / 3600
        text = (
            f"Measured duration of the whole study: {cost['total_seconds']:.0f} s ({hours:.2f} h)"
            f" of wall time, summed over the runs that computed it: the tuning"
            f" {cost['tuning_seconds']:.0f} s in {cost['tuning_runs']} run(s), the case sweeps"
            f" {cost['sweep_seconds']:.0f} s (each case in the run that finished it)."
        )
        if cost["partial"]:
            text += (
                f" {len(cost['partial'])} case(s) were finished from tasks of an earlier run"
                f" whose time is not counted: {', '.join(cost['partial'])}."
            )
        if cost["not_timed"]:
            text += (
                f" Not timed (no summary recording the run that finished the case):"
                f" {len(cost['not_timed'])} case(s)."
            )
        lines += [text, ""]
    sec = results.get("seconds", {})
    if sec:
        lines += [
            f"Wall time of this run: {sec['total']:.0f} s (the tuning and sweeps it computed; "
            "a rerun on a complete folder computes none; per case in scaling.json).",
            "",
        ]
    return "\n".join(lines)


def write_report(results: dict, out: Path) -> Path:
    """Write ``out/SCALING.md``."""
    from dspgd.study.netcdf_store import atomic_write_text

    path = out / "SCALING.md"
    atomic_write_text(path, report_text(results))
    return path


def plot(results: dict, path: Path) -> Path:
    """Log-log plot of the median K (with intervals and fitted lines) per method: the
    mirror axis against n = N^2 at every level, and the modes axis against M (frames)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.ticker import NullFormatter

    levels = [f"{v:g}" for v in results["levels"]]
    has_modes = any(c["axis"] == "modes" for c in results["cases"])
    ncol = len(levels) + (1 if has_modes else 0)
    fig, axes = plt.subplots(
        1, ncol, figsize=(4.6 * ncol, 4.0), squeeze=False, constrained_layout=True
    )
    panels = [("mirror", lv, "iterations") for lv in levels]
    if has_modes:
        panels.append(("modes", levels[0], "frames"))
    for ax, (axis, lv, what) in zip(axes[0], panels, strict=True):
        rows = [c for c in results["cases"] if c["axis"] == axis]
        for method in dict.fromkeys(c["method"] for c in rows):
            mine = [c for c in rows if c["method"] == method]
            x = np.array([c["channels"] if axis == "mirror" else c["modes"] for c in mine], float)
            d = [c["levels"][lv] for c in mine]
            y = np.array([v[what] for v in d])
            lo = np.array([v[f"{what}_ci"][0] for v in d])
            hi = np.array([v[f"{what}_ci"][1] for v in d])
            fin = np.isfinite(y)
            (line,) = ax.plot(x[fin], y[fin], "o-", lw=1.2, ms=4, label=method)
            ok = fin & np.isfinite(lo) & np.isfinite(hi)
            ax.errorbar(
                x[ok],
                y[ok],
                yerr=[y[ok] - lo[ok], hi[ok] - y[ok]],
                fmt="none",
                ecolor=line.get_color(),
                capsize=2,
                lw=0.8,
            )
            cens = ~fin
            if cens.any():
                budget_key = "budget" if what == "iterations" else "frames_budget"
                top = np.array([c[budget_key] for c in mine], float)
                ax.plot(x[cens], top[cens], "^", color=line.get_color(), ms=6, mfc="none")
            f = next(
                (
                    f
                    for f in results["fits"]
                    if f["axis"] == axis and f["method"] == method and f"{f['level']:g}" == lv
                ),
                None,
            )
            if f and what == "iterations" and np.isfinite(f["alpha"]):
                xs = np.array([min(f["used"]), max(f["used"])], float)
                ax.plot(xs, f["c"] * xs ** f["alpha"], ":", color=line.get_color(), lw=1)
        if axis == "mirror" and rows:
            x0 = min(c["channels"] for c in rows)
            xs = np.array([x0, max(c["channels"] for c in rows)], float)
            ref = np.nanmin(
                [c["levels"][lv]["iterations"] for c in rows if c["channels"] == x0] or [1]
            )
            for a, st in ((0.5, "--"), (1.0, "-.")) if np.isfinite(ref) else ():
                ax.plot(xs, ref * (xs / x0) ** a, st, color="grey", lw=0.8, label=f"∝ n^{a:g}")
        if ax.has_data():  # every case censored and no budget known: nothing on a log axis
            ax.set_xscale("log")
            ax.set_yscale("log")
            if axis == "modes":  # a decade at most: label the grid's own M, not 3 x 10^0
                ms = sorted({c["modes"] for c in rows})
                ax.set_xticks(ms, [str(m) for m in ms])
                ax.xaxis.set_minor_formatter(NullFormatter())
        ax.grid(alpha=0.3, which="both")
        ax.set_xlabel("control channels n (commands)" if axis == "mirror" else "corrected modes M")
        ax.set_ylabel(f"median {what} to {float(lv) * 100:.0f} % of the fitting limit")
        ax.set_title(f"{axis} axis, {float(lv) * 100:.0f} %", fontsize=10)
        ax.legend(fontsize=7)
    fig.suptitle(
        f"{results['study']}{' (quick)' if results['quick'] else ''}: "
        "open triangles = censored at the budget",
        fontsize=10,
    )
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
