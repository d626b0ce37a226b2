"""The scaling study's plan: the ``[scaling]`` config checked, its cases and their budgets.

A case is one method at one grid value: on the *mirror* axis an ``N x N`` mirror (``n = N^2``
channels, matched sensors) on the study's screens (only the mirror changes); on the *modes*
axis one fixed mirror and screens of Noll modes ``4..last`` at a fixed D/r0 (``M = last - 3``
modes, not rescaled), with the modal methods (:data:`MODAL`) controlling those ``M`` modes and
the others all actuators. Each case is one sweep (:func:`case_sweep`) with its own iteration
budget (:func:`budget`) and its own tuned gains.
"""

from __future__ import annotations

import copy
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import tomli_w

from dspgd.config.io import parse_toml, read_config_text
from dspgd.config.settings import check_number as _number
from dspgd.config.settings import check_numbers
from dspgd.config.settings import setting_error as _fail
from dspgd.config.sweep import Sweep, parse_sweep
from dspgd.errors import ConfigError
from dspgd.methods import method_names
from dspgd.paper.registry import study_path as _registry_study_path

#: Methods of the modes axis that control ``M`` modes (the others drive every actuator).
MODAL = ("sspgd", "dspgd1", "modal-sensorless")

#: Reference grid value of each axis (budget rule ``iterations * (x / x0) ** exponent``).
X0 = {"mirror": 8, "modes": 3}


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


def _int_list(key: str, value: Any, minimum: int) -> list[int]:
    return check_numbers(key, value, minimum, integer=True)


def study_path() -> Path:
    """The built-in config of the scaling study."""
    return _registry_study_path("scaling")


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
    path = Path(path) if path is not None else study_path()
    raw = parse_toml(read_config_text(path), str(path))  # bounded, one line on any problem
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


def case_sweep(base: dict, settings: dict, case: Case, gains: dict, **options: Any) -> Sweep:
    """The checked :class:`~dspgd.config.sweep.Sweep` of ``case`` (one line
    :class:`ConfigError` if its method cannot run there); ``options`` (``seed``,
    ``diagnostics``) as in :func:`case_raw`."""
    raw = case_raw(base, settings, case, gains, **options)
    return parse_sweep(tomli_w.dumps(raw), f"scaling:{case.key}")
