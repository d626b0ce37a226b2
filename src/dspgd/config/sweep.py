"""The sweep config: a base experiment, the axes to vary and how to split the work.

A sweep config is an experiment config (docs/experiments.md) without ``[[configuration]]``
tables, plus a ``[sweep]`` table::

    [sweep]
    realizations = 200   # realizations per grid point (default: experiment.realizations)
    chunk = 25           # realizations per task (default 25)
    retries = 2          # extra tries of a failing task (default 2)

    [sweep.axes]         # grid: the Cartesian product, in the order written
    method = ["dspgd2-pdi", "dspgd2-sh"]      # default: experiment.methods
    "mirror.n_actuators" = [8, 16, 32]
    "noise.metric" = [0.0, 0.05, 0.15]

An axis is ``method`` or any key of :func:`dspgd.config.schema.settable_keys` that may
change between points (``experiment.*`` fields other than ``frame_rate`` may not). ``method``
is always an axis (the first, when it is not listed). :func:`parse_sweep` checks everything,
every grid point with the cross-field rules of its method included, before anything runs; a
problem raises :class:`~dspgd.errors.ConfigError` with one line naming the axis,
the value and the rule.

Each point's config is the base, then the point's axis values, then
``[overrides.<method>]`` (which may not set an axis key).
"""

from __future__ import annotations

import hashlib
import itertools
import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import tomli_w

from dspgd._validation import shown
from dspgd.config.io import drop_none, parse_toml, read_config_text
from dspgd.config.names import check_name
from dspgd.config.points import PRESENTATION, Task, chunked, default_diagnostics
from dspgd.config.resources import check_points, check_work
from dspgd.config.schema import (
    Field,
    apply,
    check_overrides,
    check_point,
    check_sections,
    check_value,
    settable_keys,
)
from dspgd.errors import ConfigError
from dspgd.methods import METHODS

#: Version of the sweep layout; part of :meth:`Sweep.digest`, so a change starts a new study.
SWEEP_FORMAT = 1

#: Fields of the ``[sweep]`` table (``axes`` is checked on its own).
SWEEP_FIELDS: dict[str, Field] = {
    "realizations": Field("int", None, minimum=1, optional=True,
                          help="realizations per grid point (default: experiment.realizations)"),
    "chunk": Field("int", 25, minimum=1, maximum=2**31 - 1, help="realizations per task"),
    "retries": Field("int", 2, minimum=0, maximum=100, help="extra tries of a task that raised"),
}  # fmt: skip

#: Experiment fields that do not change a result (left out of :meth:`Sweep.identity`; the
#: list of methods stays in it: it is the method axis).
_PRESENTATION = tuple(k for k in PRESENTATION if k != "methods")

#: Overrides that :func:`parse_sweep` accepts beside the file (command-line options).
OVERRIDABLE = ("realizations", "chunk", "retries", "iterations", "seed")


@dataclass(frozen=True)
class Axis:
    """One swept config key and its values (checked and cleaned: floats for float fields).

    Attributes
    ----------
    key : str
        Dotted config key (``"mirror.n_actuators"``) or ``"method"``.
    values : tuple
        The values, in order.
    """

    key: str
    values: tuple[Any, ...]

    @property
    def size(self) -> int:
        """int: number of values."""
        return len(self.values)


@dataclass(frozen=True)
class GridPoint:
    """One point of the grid.

    Attributes
    ----------
    index : tuple of int
        Its position along every axis.
    method : str
        The method.
    changes : dict of str to Any
        The other axis values (dotted key -> value).
    config : dict
        Its checked point config.
    """

    index: tuple[int, ...]
    method: str
    changes: dict[str, Any]
    config: dict = field(repr=False)

    def label(self, axes: tuple[Axis, ...]) -> str:
        """The point's axis values in one line.

        Parameters
        ----------
        axes : tuple of Axis
            The sweep's axes.

        Returns
        -------
        str
            E.g. ``method='spgd', mirror.n_actuators=16``.
        """
        return ", ".join(f"{a.key}={a.values[i]!r}" for a, i in zip(axes, self.index, strict=True))


@dataclass(frozen=True)
class Sweep:
    """A checked sweep: the resolved base config, the axes, the grid and the task split.

    Attributes
    ----------
    base : dict
        The resolved base config.
    axes : tuple of Axis
        The swept keys.
    realizations : int
        Realizations per grid point.
    chunk : int
        Realizations per task.
    retries : int
        Retries of a failed task.
    points : tuple of GridPoint
        The grid, C order of the axes.
    """

    base: dict = field(repr=False)
    axes: tuple[Axis, ...]
    realizations: int
    chunk: int
    retries: int
    points: tuple[GridPoint, ...] = field(repr=False)

    @property
    def name(self) -> str:
        """str: ``experiment.name``."""
        return self.base["experiment"]["name"]

    @property
    def seed(self) -> int:
        """int: ``experiment.seed``."""
        return self.base["experiment"]["seed"]

    @property
    def iterations(self) -> int:
        """int: ``experiment.iterations``."""
        return self.base["experiment"]["iterations"]

    @property
    def shape(self) -> tuple[int, ...]:
        """tuple of int: sizes of the axes, in order."""
        return tuple(a.size for a in self.axes)

    @property
    def n_chunks(self) -> int:
        """int: tasks per grid point, ``ceil(realizations / chunk)``."""
        return -(-self.realizations // self.chunk)

    def tasks(self) -> list[Task]:
        """Every task, point-major; chunk ``k`` holds realizations ``k*chunk ..``.

        Returns
        -------
        list of Task
            The tasks.
        """
        return chunked(len(self.points), self.realizations, self.chunk)

    def describe(self, task: Task) -> str:
        """A task's parameters in one line (for logs and failure reports).

        Parameters
        ----------
        task : Task
            One of :meth:`tasks`.

        Returns
        -------
        str
            Its id, point and realizations.
        """
        r = task.realizations
        return f"task {task.id} ({self.points[task.point].label(self.axes)}; realizations " \
               f"{r.start}-{r.stop - 1})"  # fmt: skip

    def to_dict(self) -> dict:
        """The resolved sweep as a nested dict (every default filled in; unset fields left out).

        Returns
        -------
        dict
            The config sections and ``[sweep]``.
        """
        doc = {k: v for k, v in self.base.items() if k != "overrides" or v}
        doc = drop_none(doc)
        doc["sweep"] = {
            "realizations": self.realizations,
            "chunk": self.chunk,
            "retries": self.retries,
            "axes": {a.key: list(a.values) for a in self.axes},
        }
        return doc

    def to_toml(self) -> str:
        """The resolved sweep as TOML; it loads back with :func:`parse_sweep`.

        Returns
        -------
        str
            The TOML text.
        """
        return tomli_w.dumps(self.to_dict())

    def identity(self) -> dict:
        """What the results depend on: not ``retries`` (an execution setting), nor the
        experiment's name, title and plot fields.

        Returns
        -------
        dict
            :meth:`to_dict` without those fields, with the store format.
        """
        doc = self.to_dict()
        doc["sweep"] = {k: v for k, v in doc["sweep"].items() if k != "retries"}
        doc["experiment"] = {k: v for k, v in doc["experiment"].items() if k not in _PRESENTATION}
        if doc.get("diagnostics") == default_diagnostics():  # stores made before it existed
            del doc["diagnostics"]
        doc["format"] = SWEEP_FORMAT
        return doc

    def digest(self) -> str:
        """A digest of :meth:`identity`: a store holds one study, a rerun must match it.

        Returns
        -------
        str
            16 hex digits of the SHA-256 of the identity.
        """
        text = json.dumps(self.identity(), sort_keys=True, default=str)
        return hashlib.sha256(text.encode()).hexdigest()[:16]


def _fail(key: str, value: Any, rule: str) -> ConfigError:
    return ConfigError(f"{key} = {shown(value)}: {rule}")


def _read_dotted(sections: dict, key: str) -> Any:
    table = sections
    for part in key.split("."):
        table = table[part]
    return table


def _check_sweep_table(raw: Any) -> tuple[dict, dict]:
    """``[sweep]`` checked: its plain fields (defaults in) and the raw ``axes`` table."""
    if raw is None:
        raise ConfigError("sweep = None: a sweep config needs a [sweep] table (with [sweep.axes])")
    if not isinstance(raw, dict):
        raise _fail("sweep", raw, "must be a table")
    allowed = [*SWEEP_FIELDS, "axes"]
    for key in raw:
        if key not in allowed:
            raise _fail(f"sweep.{key}", raw[key], f"unknown key (allowed: {', '.join(allowed)})")
    out = {}
    for key, f in SWEEP_FIELDS.items():
        out[key] = check_value(f"sweep.{key}", f, raw[key]) if key in raw else f.default
    axes = raw.get("axes", {})
    if not isinstance(axes, dict):
        raise _fail("sweep.axes", axes, "must be a table of key = [values]")
    return out, axes


def _check_axis_values(key: str, values: Any) -> list:
    where = f"sweep.axes.{key}"
    if not isinstance(values, list) or not values:
        raise _fail(where, values, "must be a non-empty list of values")
    for v in values:
        if isinstance(v, dict | list):
            raise _fail(where, v, "each value must be a number or a string")
    if len({json.dumps(v) for v in values}) != len(values):
        raise _fail(where, values, "lists a value twice")
    return values


def _check_axis_key(key: str, keys: list[str]) -> None:
    if key == "method":
        return
    where = f"sweep.axes.{key}"
    if key not in keys:
        raise _fail(where, "...", "unknown axis (allowed: method or a config key such as "
                    "mirror.n_actuators, noise.metric, gains.<method>.<gain>)")  # fmt: skip
    if key.startswith("experiment.") and key != "experiment.frame_rate":
        raise _fail(where, "...", "experiment fields (except frame_rate) are the same for every "
                    "point (the number of realizations is sweep.realizations)")  # fmt: skip


def parse_sweep(
    text: str,
    source: str = "<sweep>",
    overrides: dict | None = None,
    max_points: int | None = None,
) -> Sweep:
    """Check the sweep TOML ``text`` and return the :class:`Sweep`.

    ``source`` names the file in errors (its stem is the default ``experiment.name``);
    ``overrides`` replaces settings first, keys of :data:`OVERRIDABLE` (``realizations``,
    ``chunk``, ``retries`` of ``[sweep]``; ``iterations``, ``seed`` of ``[experiment]``).

    Parameters
    ----------
    text : str
        The sweep TOML.
    source : str, default "<sweep>"
        The file's name, for errors and the default ``experiment.name``.
    overrides : dict, optional
        Settings to replace (keys of :data:`OVERRIDABLE`).
    max_points : int, optional
        Largest grid (default: ``DSPGD_MAX_POINTS``, else 10000;
        :func:`dspgd.config.resources.points_limit`), checked with the cost
        (:func:`dspgd.config.resources.check_work`) before any point is validated.

    Returns
    -------
    Sweep
        The checked sweep.

    Raises
    ------
    ConfigError
        One line, on any problem, before anything runs.
    """
    raw = parse_toml(text, source)
    overrides = dict(overrides or {})
    for key in overrides:
        if key not in OVERRIDABLE:
            raise _fail(key, overrides[key], f"not overridable (allowed: {', '.join(OVERRIDABLE)})")
    if "configuration" in raw:
        raise ConfigError("configuration = [...]: [[configuration]] tables are not used in a "
                          "sweep (list the values to vary in [sweep.axes])")  # fmt: skip
    sweep_raw = raw.pop("sweep", None)
    if isinstance(sweep_raw, dict):
        sweep_raw = dict(sweep_raw)
        for key in ("realizations", "chunk", "retries"):
            if key in overrides:
                sweep_raw[key] = overrides.pop(key)
    settings, axes_raw = _check_sweep_table(sweep_raw)
    exp = raw.setdefault("experiment", {})
    if not isinstance(exp, dict):
        raise _fail("experiment", exp, "must be a table")
    exp.update(overrides)  # iterations, seed
    exp.setdefault("name", Path(source).stem if source != "<sweep>" else "sweep")
    check_name("experiment.name", exp["name"])

    keys = settable_keys()
    for key in axes_raw:
        _check_axis_key(key, keys)
        _check_axis_values(key, axes_raw[key])
    _merge_experiment(exp, settings, axes_raw)

    base = check_sections(raw)
    _check_size(base, axes_raw, max_points)
    base["overrides"] = check_overrides(raw.get("overrides", {}), base["experiment"]["methods"])
    for method, changes in base["overrides"].items():
        for key in changes:
            if key in axes_raw:
                raise _fail(
                    f"overrides.{method}.{key}",
                    changes[key],
                    "is also a sweep axis (the override would replace the axis value)",
                )
    axes_t = _axes(base, axes_raw)
    realizations = base["experiment"]["realizations"]
    points = _grid(base, axes_t)
    return Sweep(base, axes_t, realizations, settings["chunk"], settings["retries"], points)


def _merge_experiment(exp: dict, settings: dict, axes_raw: dict) -> None:
    """Fold the sweep's method axis and realizations into ``[experiment]`` (each given in one
    place only), and refuse residual maps (a sweep stores none)."""
    if "method" in axes_raw:
        methods = axes_raw["method"]
        for m in methods:
            if not isinstance(m, str) or m not in METHODS:
                raise _fail("sweep.axes.method", m, f"not allowed (allowed: {', '.join(METHODS)})")
        if "methods" in exp and exp["methods"] != methods:
            raise _fail("experiment.methods", exp["methods"], "differs from sweep.axes.method "
                        f"= {methods} (give the methods in one place)")  # fmt: skip
        exp["methods"] = methods
    n_real = settings["realizations"]
    if n_real is not None and "realizations" in exp and exp["realizations"] != n_real:
        raise _fail(
            "experiment.realizations",
            exp["realizations"],
            f"differs from sweep.realizations = {n_real} (give it in one place)",
        )
    if n_real is not None:
        exp["realizations"] = n_real
    maps = exp.get("residual_maps", 0)
    if maps != 0:
        raise _fail(
            "experiment.residual_maps", maps, "a sweep stores no residual maps (omit it or set 0)"
        )
    exp["residual_maps"] = 0


def _axes(base: dict, axes_raw: dict) -> tuple[Axis, ...]:
    """The grid's axes, each value checked as the config would take it (method first, unless
    the methods are an axis of their own)."""
    axes = [Axis("method", tuple(base["experiment"]["methods"]))]
    if "method" in axes_raw:
        axes = []
    for key, values in axes_raw.items():
        if key == "method":
            axes.append(Axis("method", tuple(values)))
            continue
        clean = []
        for v in values:
            sections = apply(base, {key: v}, f"sweep.axes.{key}: ")
            clean.append(_read_dotted(sections, key))
        if len(set(clean)) != len(clean):
            raise _fail(f"sweep.axes.{key}", values, "lists a value twice")
        axes.append(Axis(key, tuple(clean)))
    return tuple(axes)


def _check_size(base: dict, axes_raw: dict, max_points: int | None) -> None:
    """The grid's number of points and its cost checked from the lengths of the axes, before
    any value is cleaned or any point validated
    (:func:`dspgd.config.resources.check_points`, :func:`~dspgd.config.resources.check_work`)."""
    sizes = [len(v) for v in axes_raw.values()]
    if "method" not in axes_raw:
        sizes.insert(0, len(base["experiment"]["methods"]))
    n_points = math.prod(sizes)
    check_points("sweep.axes", " x ".join(map(str, sizes)), n_points, max_points)
    check_work(n_points, base["experiment"]["realizations"], base["experiment"]["iterations"])


def _grid(base: dict, axes: tuple[Axis, ...]) -> tuple[GridPoint, ...]:
    """Every grid point, C order of the axes, each checked with its method's rules."""
    out = []
    for index in itertools.product(*(range(a.size) for a in axes)):
        values = {a.key: a.values[i] for a, i in zip(axes, index, strict=True)}
        method = values.pop("method")
        label = ", ".join(f"{k}={v!r}" for k, v in [("method", method), *values.items()])
        where = f"sweep point ({label}): "
        sections = apply(base, values, where)
        over = base["overrides"].get(method, {})
        if over:
            sections = apply(sections, over, f"{where}overrides.{method}: ")
        check_point(method, sections, where)
        out.append(GridPoint(tuple(index), method, values, sections))
    return tuple(out)


def load_sweep(
    path: str | Path, overrides: dict | None = None, max_points: int | None = None
) -> Sweep:
    """Read and check the sweep config at ``path`` (see :func:`parse_sweep`).

    Parameters
    ----------
    path : str or pathlib.Path
        The sweep TOML file.
    overrides : dict, optional
        Settings to replace (keys of :data:`OVERRIDABLE`).
    max_points : int, optional
        Largest grid (see :func:`parse_sweep`).

    Returns
    -------
    Sweep
        The checked sweep.
    """
    return parse_sweep(read_config_text(path), str(path), overrides, max_points)
