"""The bandwidth study's plan: the ``[bandwidth]`` config checked, its points and tasks.

A point is one turbulence kind, one method, one displacement per frame ``delta`` (m), one
latency (frames) and one gain factor; it runs ``realizations`` screens in tasks of ``chunk``
screens (:mod:`dspgd.paper.bandwidth.simulate`).
"""

from __future__ import annotations

import copy
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from dspgd.config.io import parse_toml, read_config_text
from dspgd.config.points import Task
from dspgd.config.settings import check_number as _number
from dspgd.config.settings import check_numbers as _numbers
from dspgd.config.settings import setting_error as _fail
from dspgd.errors import ConfigError
from dspgd.methods import get_method, method_names
from dspgd.paper.bandwidth.simulate import TURBULENCE, Setup
from dspgd.paper.registry import study_path as _registry_study_path

#: Keys of ``[quick]``.
QUICK_KEYS = (
    "n_pix", "channels", "methods", "beyond", "kinds", "latencies", "delta_factor",
    "realizations", "chunk", "iterations_scale", "gain_factors", "bootstrap",
)  # fmt: skip

#: Reference displacement per frame (m): 1 m/s at 1 kHz.
DELTA_UNIT = 1e-3


@dataclass(frozen=True)
class Point:
    """One simulated point.

    Attributes
    ----------
    turbulence : str
        One of :data:`~dspgd.paper.bandwidth.simulate.TURBULENCE`.
    method : str
        Registry name of the method.
    k : int
        Displacement index: ``delta = DELTA_UNIT * delta_factor ** k``.
    delta : float
        Displacement per frame ``V T`` (m).
    latency : int
        Dead frames per iteration.
    factor : float
        Step-gain factor.
    """

    turbulence: str
    method: str
    k: int
    delta: float
    latency: int
    factor: float

    @property
    def key(self) -> str:
        """File-name key, e.g. ``ar1-paper-dspgd2-pdi-k+00-L0-g1``."""
        return (f"{self.turbulence}-{self.method}-k{self.k:+03d}-L{self.latency}"
                f"-g{self.factor:g}")  # fmt: skip


@dataclass(frozen=True)
class Plan:
    """A checked bandwidth study.

    Attributes
    ----------
    settings : dict
        The ``[bandwidth]`` table after ``--quick`` and the overrides, checked.
    setup : Setup
        The bench and turbulence.
    points : list of Point
        Every point, in the order they run.
    quick : bool
        Whether this is the ``--quick`` reduction.
    raw : dict
        The study file as read (its identity in the output folder).
    """

    settings: dict = field(repr=False)
    setup: Setup
    points: list[Point]
    quick: bool
    raw: dict = field(repr=False)

    @property
    def name(self) -> str:
        return str(self.raw["experiment"]["name"])

    @property
    def realizations(self) -> int:
        return int(self.settings["realizations"])

    @property
    def cases(self) -> list[Point]:
        """The points (the name the study console uses)."""
        return self.points

    @property
    def skipped(self) -> list:
        return []

    def methods(self) -> list[str]:
        """The paper's methods and the WFC, then the methods beyond the paper."""
        return list(self.settings["methods"]) + list(self.settings["beyond"])

    def iterations(self, method: str) -> int:
        """Iterations of a point of ``method``."""
        s = self.settings
        return max(4, math.ceil(s["iterations"][method] * s["iterations_scale"] - 1e-9))

    def steady_from(self, method: str) -> int:
        """First iteration of the steady-state window of ``method``."""
        n = self.iterations(method)
        return max(1, n - math.floor(self.settings["steady_fraction"] * n) + 1)

    def gains(self, point: Point) -> dict:
        """The gains of ``point``: the method's table, its step gain times the factor."""
        return self.gains_of(point.method, point.factor)

    def gains_of(self, method: str, factor: float) -> dict:
        """The gains of ``method`` (its table, the rest its defaults), the step gain times
        ``factor``."""
        gains = get_method(method).check_gains(self.settings["gains"].get(method, {}))
        name = step_gain(method)
        gains[name] = gains[name] * factor
        return gains

    def tasks(self) -> list[Task]:
        """Every (point, chunk) task, point-major."""
        n, c = self.realizations, int(self.settings["chunk"])
        chunks = [range(i, min(i + c, n)) for i in range(0, n, c)]
        return [
            Task(p * len(chunks) + j, p, j, r)
            for p in range(len(self.points))
            for j, r in enumerate(chunks)
        ]


def step_gain(method: str) -> str:
    """The gain that the gain factors scale: ``gamma``, or ``gain`` (WFC, modal-sensorless)."""
    names = get_method(method).gain_names
    return "gamma" if "gamma" in names else "gain"


def study_path() -> Path:
    """The built-in config of the bandwidth study."""
    return _registry_study_path("bandwidth")


def load_plan(
    path: str | Path | None = None,
    quick: bool = False,
    screens: int | None = None,
    iterations: int | None = None,
    seed: int | None = None,
) -> Plan:
    """Read and check the bandwidth study at ``path`` (default: the built-in one).

    Parameters
    ----------
    path : str or Path, optional
        The study config (TOML); default :func:`study_path`.
    quick : bool
        Apply the ``[quick]`` reduction.
    screens : int, optional
        Screens per point (replaces ``bandwidth.realizations``).
    iterations : int, optional
        One iteration budget for every method (replaces ``[bandwidth.iterations]``).
    seed : int, optional
        Master seed (replaces ``experiment.seed``).

    Returns
    -------
    Plan
        The checked plan.

    Raises
    ------
    ConfigError
        One line naming the key, the value and what is allowed.
    """
    path = Path(path) if path is not None else study_path()
    raw = parse_toml(read_config_text(path), str(path))  # bounded, one line on any problem
    s = copy.deepcopy(raw.get("bandwidth"))
    if not isinstance(s, dict):
        raise _fail("bandwidth", s, "the study needs a [bandwidth] table")
    bench = dict(raw.get("bench", {}))
    turb = dict(raw.get("turbulence", {}))
    exp = dict(raw.get("experiment", {}))
    if quick:
        _apply_quick(raw.get("quick"), s, bench, turb)
    if screens is not None:
        s["realizations"] = screens
    if iterations is not None:
        _number("--iterations", iterations, 4, True)
        s["iterations"] = {m: iterations for m in s.get("iterations", {})}
        s["iterations_scale"] = 1.0
    if seed is not None:
        exp["seed"] = seed
    _check(s, turb)
    setup = _setup(bench, turb, exp)
    points = _points(s, turb["kinds"])
    raw = copy.deepcopy(raw)
    raw["experiment"] = exp
    return Plan(s, setup, points, quick, raw)


def _apply_quick(q: Any, s: dict, bench: dict, turb: dict) -> None:
    if not isinstance(q, dict) or not q:
        raise _fail("quick", q, "--quick needs a [quick] table in the study")
    for key, value in q.items():
        if key not in QUICK_KEYS:
            raise _fail(f"quick.{key}", value, f"unknown key (allowed: {', '.join(QUICK_KEYS)})")
        if key in ("n_pix", "channels"):
            bench[key] = value
        elif key == "kinds":
            turb[key] = value
        else:
            s[key] = value
    s.setdefault("iterations_scale", 1.0)


def _check(s: dict, turb: dict) -> None:
    names = method_names()
    for key in ("methods", "beyond"):
        ms = s.get(key, [])
        if not isinstance(ms, list) or any(m not in names for m in ms):
            raise _fail(f"bandwidth.{key}", ms, f"must be a list of methods ({', '.join(names)})")
    if not s.get("methods") and not s.get("beyond"):
        raise _fail("bandwidth.methods", s.get("methods"), "no method to run")
    kinds = turb.get("kinds", list(TURBULENCE))
    if not isinstance(kinds, list) or not kinds or any(k not in TURBULENCE for k in kinds):
        raise _fail("turbulence.kinds", kinds, f"must be a list of {', '.join(TURBULENCE)}")
    turb["kinds"] = kinds
    s["wind_speeds"] = _numbers("bandwidth.wind_speeds", s.get("wind_speeds"), 1e-9)
    s["rates"] = _numbers("bandwidth.rates", s.get("rates"), 1e-9)
    s["latencies"] = _numbers("bandwidth.latencies", s.get("latencies", [0]), 0, True)
    s["levels"] = sorted(_numbers("bandwidth.levels", s.get("levels", [0.8, 0.5]), 1e-9),
                         reverse=True)  # fmt: skip
    if max(s["levels"]) > 1:
        raise _fail("bandwidth.levels", s["levels"], "must be fractions in (0, 1]")
    s["gain_factors"] = _numbers("bandwidth.gain_factors", s.get("gain_factors", [1.0]), 1e-9)
    s["delta_factor"] = float(_number("bandwidth.delta_factor", s.get("delta_factor", 2.0),
                                      1.01, maximum=100.0))  # fmt: skip
    s["realizations"] = int(_number("bandwidth.realizations", s.get("realizations"), 2, True))
    s["chunk"] = int(_number("bandwidth.chunk", s.get("chunk", s["realizations"]), 1, True))
    s["steady_fraction"] = float(
        _number("bandwidth.steady_fraction", s.get("steady_fraction", 0.5), 0.05, maximum=1.0)
    )
    s["bootstrap"] = int(_number("bandwidth.bootstrap", s.get("bootstrap", 1000), 10, True))
    s["bootstrap_seed"] = int(_number("bandwidth.bootstrap_seed", s.get("bootstrap_seed", 0),
                                      0, True))  # fmt: skip
    s["iterations_scale"] = float(
        _number("quick.iterations_scale", s.get("iterations_scale", 1.0), 1e-6)
    )
    methods = list(s.get("methods", [])) + list(s.get("beyond", []))
    for table, minimum in (("iterations", 4), ("overhead_us", 0)):
        t = s.get(table, {})
        for m in methods:
            _number(f"bandwidth.{table}.{m}", t.get(m) if isinstance(t, dict) else None,
                    minimum, integer=table == "iterations")  # fmt: skip
    gains = s.setdefault("gains", {})
    for m, g in gains.items():
        if m in methods:
            try:
                get_method(m).check_gains(g, prefix=f"bandwidth.gains.{m}.")
            except (TypeError, ValueError) as err:
                raise ConfigError(str(err)) from None
    _check_fig13(s)


def _check_fig13(s: dict) -> None:
    f = s.get("fig13")
    if not isinstance(f, dict) or set(f) != {"turbulence", "wind_speed", "rate", "latency"}:
        raise _fail("bandwidth.fig13", f, "needs { turbulence, wind_speed, rate, latency }")
    if f["turbulence"] not in TURBULENCE:
        raise _fail("bandwidth.fig13.turbulence", f["turbulence"], f"one of {TURBULENCE}")
    _number("bandwidth.fig13.wind_speed", f["wind_speed"], 1e-9)
    _number("bandwidth.fig13.rate", f["rate"], 1e-9)
    _number("bandwidth.fig13.latency", f["latency"], 0, True)


def _setup(bench: dict, turb: dict, exp: dict) -> Setup:
    known = {"n_pix", "diameter", "n_actuators", "channels", "wfc_channels"}
    for key in bench:
        if key not in known:
            raise _fail(f"bench.{key}", bench[key], f"unknown key (allowed: {sorted(known)})")
    layers = turb.get("layers", [[0.6, 1.0, 0.0], [0.4, 0.5, 90.0]])
    ok = (
        isinstance(layers, list)
        and layers
        and all(isinstance(x, list) and len(x) == 3 and x[0] > 0 and x[1] > 0 for x in layers)
    )
    if not ok or not math.isclose(sum(x[0] for x in layers), 1.0, rel_tol=1e-6):
        raise _fail(
            "turbulence.layers",
            layers,
            "must be [weight > 0, speed factor > 0, direction] rows, weights summing to 1",
        )
    modes = _numbers("turbulence.modes", turb.get("modes", [2, 3, 4, 7]), 2, True)
    return Setup(
        **bench, d_over_r0=float(_number("turbulence.d_over_r0", turb.get("d_over_r0", 6.0), 1e-9)),
        max_radial_order=int(turb.get("max_radial_order", 11)),
        layers=tuple(tuple(float(v) for v in x) for x in layers), modes=tuple(modes),
        seed=int(_number("experiment.seed", exp.get("seed", 1), 0, True)),
    )  # fmt: skip


def delta_grid(s: dict) -> list[tuple[int, float]]:
    """The simulated displacements ``(k, delta)``: ``DELTA_UNIT * factor ** k`` from the
    whole ``k`` at or below the smallest ``V / rate`` to the one at or above the largest
    ``V (1 / rate + overhead)``."""
    f = s["delta_factor"]
    most = max(s["overhead_us"][m] for m in list(s["methods"]) + list(s["beyond"])) * 1e-6
    lo = min(s["wind_speeds"]) / max(s["rates"])
    hi = max(s["wind_speeds"]) * (1 / min(s["rates"]) + most)
    k_lo = math.floor(math.log(lo / DELTA_UNIT, f) + 1e-9)
    k_hi = math.ceil(math.log(hi / DELTA_UNIT, f) - 1e-9)
    return [(k, DELTA_UNIT * f**k) for k in range(k_lo, k_hi + 1)]


def _points(s: dict, kinds: list[str]) -> list[Point]:
    out = []
    for turbulence in kinds:
        for method in list(s["methods"]) + list(s["beyond"]):
            for k, delta in delta_grid(s):
                for latency in s["latencies"]:
                    for factor in s["gain_factors"]:
                        out.append(Point(turbulence, method, k, delta, int(latency), factor))
    return out
