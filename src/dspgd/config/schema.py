"""The experiment config: its fields, their defaults and limits, and validation.

An experiment config is a TOML file with the sections below (every field optional except
``experiment.name`` and ``experiment.methods``). :func:`resolve` checks a parsed file against
:data:`SCHEMA` and returns the resolved config: a plain nested ``dict`` with every default
filled in. Any problem raises :class:`ConfigError` with one line naming the dotted key, the
value and what is allowed, before anything runs.

Beside the sections, two tables change fields for part of the experiment:

* ``[[configuration]]`` (array of tables, each ``label = "..."`` and ``set = {...}``): the
  *configuration* axis of the results; ``set`` maps dotted keys (``"noise.metric" = 0.1``
  or nested ``set.noise.metric = 0.1``) to values. Every method runs in every
  configuration. Without the table there is one configuration labelled ``"base"``.
* ``[overrides.<method>]``: dotted keys changed for one method in every configuration
  (e.g. a finer mirror for ``m-dspgd1``).

Units: metres (``pupil.diameter``), radians of phase (``aberration.rms``, ``mirror.stroke``,
gains' ``tau``), m/s (``aberration.wind_speed``), Hz (``experiment.frame_rate``),
wavelength/D (``sensor.pinhole_diameter``).

``[diagnostics] every = k`` records the honest diagnostics every k iterations
(:class:`dspgd.loop.DiagnosticsParameters`); like ``[experiment]``, it is the same for every
point.
"""

from __future__ import annotations

import copy
from dataclasses import MISSING, dataclass, fields
from typing import Any

from dspgd._validation import shown
from dspgd.config.build import AberrationParameters, system_from
from dspgd.config.resources import check_memory, check_points, check_work
from dspgd.errors import ConfigError
from dspgd.geometry import max_actuators
from dspgd.loop import DiagnosticsParameters
from dspgd.methods import METHODS, SECTIONS, System, get_method, method_names, violations
from dspgd.parameters import Limits, limits_of, parameter


@dataclass(frozen=True)
class Field:
    """One config field: its type, default and limits, and what it means (with units).

    The experiment's sections are generated from the parameter dataclasses
    (:func:`Field.of`); ``inclusive`` applies to both bounds of a hand-written field, while a
    generated one carries its :class:`~dspgd.parameters.Limits` (both ends set apart)."""

    kind: str  # "int", "float", "str", "bool", "str-list"
    default: Any = None
    help: str = ""
    minimum: float | None = None
    maximum: float | None = None
    inclusive: bool = True
    choices: Any = None
    optional: bool = False  # None allowed (the key may be omitted)
    required: bool = False
    limits: Limits | None = None

    @classmethod
    def of(cls, limits: Limits, default: Any, required: bool = False) -> Field:
        """The field of a parameter with ``limits`` and ``default``."""
        help_ = f"{limits.help} ({limits.units})" if limits.units else limits.help
        return cls(
            limits.kind, default, help_, limits.minimum, limits.maximum,
            not limits.exclusive_min, limits.choices, limits.optional, required, limits,
        )  # fmt: skip

    def allowed(self) -> str:
        if self.limits is not None:
            return self.limits.allowed()
        if self.choices is not None:
            return ", ".join(f"{c}" for c in self.choices)
        parts = []
        if self.minimum is not None:
            parts.append(f"{'>=' if self.inclusive else '>'} {self.minimum:g}")
        if self.maximum is not None:
            parts.append(f"{'<=' if self.inclusive else '<'} {self.maximum:g}")
        return ", ".join(parts)


#: Longest ``experiment.title`` (characters): the figure's one-line heading, wrapped.
MAX_TITLE = 300
#: Longest configuration label and ``experiment.figure`` (characters): a panel title or a
#: legend entry.
MAX_LABEL = 80
#: Largest phase scale (rad) of an aberration or of command noise: the phase is computed in
#: float32, whose spacing at 1e6 rad is 0.06 rad; far beyond, the phase would hold no
#: sub-radian information and, near 3.4e38, overflow to inf.
MAX_PHASE_SCALE = 1e6
#: Largest absolute metric noise (the metric is normalised: a Strehl ratio is at most 1).
MAX_METRIC_NOISE = 1e6
#: Keys bounded by :data:`MAX_PHASE_SCALE` / :data:`MAX_METRIC_NOISE` in :func:`check_point`.
_SCALES = {
    ("aberration", "rms"): (MAX_PHASE_SCALE, "rad; the phase is computed in float32"),
    ("noise", "command_std"): (MAX_PHASE_SCALE, "rad; the phase is computed in float32"),
    ("noise", "metric_std"): (MAX_METRIC_NOISE, "the metric is normalised to at most ~1"),
}
#: Most parts of a dotted key (``gains.<method>.<gain>`` has three).
MAX_KEY_PARTS = 8

_QUANTITIES = (
    "strehl", "strehl_on_axis", "metric", "residual_rms", "eta", "eta_step", "fitting_limit_now",
)  # fmt: skip


@dataclass(frozen=True)
class ExperimentParameters:
    """The ``[experiment]`` section: the study's own keys (not a constructor's)."""

    name: str = parameter(kind="str", help="experiment id (file names)")
    methods: list = parameter(kind="str-list", choices=METHODS, help="methods to run")
    title: str = parameter("", kind="str", max_length=MAX_TITLE, help="one-line description")
    figure: str = parameter(
        "", kind="str", max_length=MAX_LABEL, help="paper figure it reproduces (e.g. '4', '11a')"
    )
    realizations: int = parameter(50, kind="int", minimum=1, help="phase screens / realizations")
    iterations: int = parameter(100, kind="int", minimum=1, help="controller iterations")
    seed: int = parameter(
        1, kind="int", minimum=0, help="master seed (screens, perturbations, noise)"
    )
    frame_rate: float = parameter(
        System.__dataclass_fields__["frame_rate"].default, kind="float", minimum=0.0,
        exclusive_min=True, units="Hz", help="sensor frame rate",
    )  # fmt: skip
    residual_maps: int = parameter(
        1, kind="int", minimum=0, help="realizations whose final residual map is saved"
    )
    quantities: list = parameter(
        kind="str-list", choices=_QUANTITIES, default_factory=lambda: ["strehl"],
        help="recorded quantities to plot",
    )  # fmt: skip
    panels: str = parameter(
        "auto", kind="str", choices=("auto", "method", "configuration", "single"),
        help="one plot panel per method, per configuration, or all curves in one",
    )  # fmt: skip
    plot: str = parameter(
        "curves", kind="str", choices=("curves", "residual-maps"), help="figure layout"
    )
    figure_x: list = parameter(
        kind="str-list", choices=("iteration", "frames"), default_factory=lambda: ["iteration"],
        help="abscissae of the curve figures: the first is <name>.png (or --x), each other "
        "<name>-<axis>.png",
    )  # fmt: skip


def _fields_of(cls: type) -> dict[str, Field]:
    out = {}
    limits = limits_of(cls)
    for f in fields(cls):
        if f.name not in limits:
            continue
        if f.default is not MISSING:
            out[f.name] = Field.of(limits[f.name], f.default)
        elif f.default_factory is not MISSING:
            out[f.name] = Field.of(limits[f.name], f.default_factory())
        else:
            out[f.name] = Field.of(limits[f.name], None, required=True)
    return out


#: The config's sections and the dataclasses they are generated from, in file order.
SECTION_CLASSES: dict[str, type] = {
    "experiment": ExperimentParameters,
    **{k: v for k, v in SECTIONS.items() if k in ("pupil", "mirror", "sensor", "metric", "noise")},
    "aberration": AberrationParameters,
    **{k: v for k, v in SECTIONS.items() if k in ("modal", "wfc", "tiptilt")},
    "diagnostics": DiagnosticsParameters,
}

#: Sections whose fields are the same for every point of an experiment (a configuration, an
#: override or a sweep axis may not set them): they describe how the study is recorded.
PER_STUDY = ("diagnostics",)

#: Every section and field of an experiment config (generated from :data:`SECTION_CLASSES`).
SCHEMA: dict[str, dict[str, Field]] = {s: _fields_of(c) for s, c in SECTION_CLASSES.items()}

#: Tables beside the sections (validated by their own rules).
EXTRA_TABLES = ("gains", "configuration", "overrides")


def _fail(key: str, value: Any, rule: str) -> ConfigError:
    return ConfigError(f"{key} = {shown(value)}: {rule}")


def check_value(key: str, f: Field, value: Any) -> Any:
    """``value`` of the dotted ``key`` checked against ``f`` (ints accepted for floats);
    returns the clean value or raises :class:`ConfigError`."""
    limits = f.limits
    if limits is None:  # a hand-written field: the same rule, one bound flag for both ends
        limits = Limits(
            f.kind, f.minimum, f.maximum, not f.inclusive, not f.inclusive,
            None if f.choices is None else tuple(f.choices), f.optional,
        )  # fmt: skip
    try:
        return limits.check(key, value)
    except (TypeError, ValueError) as err:
        msg = str(err)
        raise ConfigError(msg.replace(f"{key}=", f"{key} = ", 1)) from None


def check_sections(raw: dict, where: str = "") -> dict:
    """Sections of ``raw`` checked and filled with defaults, ``gains`` included (no
    cross-field rules: :func:`check_point` applies those per point)."""
    out: dict[str, Any] = {}
    for name in raw:
        if name not in SCHEMA and name not in EXTRA_TABLES:
            allowed = ", ".join([*SCHEMA, *EXTRA_TABLES])
            raise _fail(f"{where}{name}", "...", f"unknown section (allowed: {allowed})")
    for section, fields_ in SCHEMA.items():
        given = raw.get(section, {})
        if not isinstance(given, dict):
            raise _fail(f"{where}{section}", given, "must be a table")
        for key in given:
            if key not in fields_:
                raise _fail(
                    f"{where}{section}.{key}", given[key],
                    f"unknown key (allowed in [{section}]: {', '.join(fields_)})",
                )  # fmt: skip
        resolved = {}
        for key, f in fields_.items():
            full = f"{where}{section}.{key}"
            if key not in given:
                if f.required:
                    raise _fail(full, None, "is required")
                resolved[key] = copy.deepcopy(f.default)
            else:
                resolved[key] = check_value(full, f, given[key])
        out[section] = resolved
    out["gains"] = _check_gains(raw.get("gains", {}), f"{where}gains")
    return out


def gains_in_force(method: str, config: dict) -> dict[str, float]:
    """Every gain of ``method`` under ``config`` (a resolved or point config): its
    ``[gains.<method>]`` table completed by the method's defaults."""
    spec = get_method(method)
    return spec.check_gains(config.get("gains", {}).get(method, {}), prefix=f"gains.{method}.")


def _check_gains(gains: Any, where: str) -> dict:
    if not isinstance(gains, dict):
        raise _fail(where, gains, "must be a table of [gains.<method>] tables")
    out = {}
    names = method_names()
    for method, table in gains.items():
        if method not in names:
            raise _fail(f"{where}.{method}", "...", f"unknown method (allowed: {', '.join(names)})")
        if not isinstance(table, dict):
            raise _fail(f"{where}.{method}", table, "must be a table of gain = number")
        spec = get_method(method)
        clean = {}
        for name, value in table.items():
            key = f"{where}.{method}.{name}"
            if name not in spec.gain_names:
                raise _fail(
                    key, value, f"not a gain of {method} (allowed: {', '.join(spec.gain_names)})"
                )
            clean[name] = check_value(key, Field.of(spec.gain(name).limits, None), value)
        out[method] = clean
    return out


def flatten(table: dict, prefix: str = "", where: str = "") -> dict[str, Any]:
    """Nested ``{"noise": {"metric": 0.1}}`` as dotted keys ``{"noise.metric": 0.1}``;
    already dotted keys are kept. A key of more than :data:`MAX_KEY_PARTS` parts (no
    settable key has more than three) is one :class:`ConfigError` naming ``where``; the walk
    is iterative, so no nesting depth reaches Python's recursion limit."""
    out: dict[str, Any] = {}
    stack: list[tuple[str, Any]] = [(f"{prefix}{k}", v) for k, v in reversed(table.items())]
    while stack:
        full, value = stack.pop()
        if full.count(".") + 1 > MAX_KEY_PARTS:
            head = ".".join(full.split(".")[:3])
            raise _fail(
                f"{where}{head}...", "...",
                f"a dotted key of more than {MAX_KEY_PARTS} parts (allowed: <section>.<field> "
                "or gains.<method>.<gain>)",
            )  # fmt: skip
        if isinstance(value, dict):
            stack.extend((f"{full}.{k}", v) for k, v in reversed(value.items()))
        else:
            out[full] = value
    return out


def settable_keys() -> list[str]:
    """Every dotted key a configuration, an override or a sweep axis may set."""
    keys = [f"{s}.{k}" for s, fields in SCHEMA.items() for k in fields]
    keys += [f"gains.{m}.{g}" for m in method_names() for g in get_method(m).gain_names]
    return keys


def set_dotted(config: dict, key: str, value: Any, where: str = "") -> None:
    """Set the dotted ``key`` in a nested config (in place); unknown keys raise."""
    parts = key.split(".")
    if parts[0] == "gains" and len(parts) == 3:
        if parts[1] not in method_names() or parts[2] not in get_method(parts[1]).gain_names:
            raise _fail(f"{where}{key}", value, "unknown gain (allowed: gains.<method>.<gain>, "
                        "e.g. gains.spgd.gamma)")  # fmt: skip
        config.setdefault("gains", {}).setdefault(parts[1], {})[parts[2]] = value
        return
    if len(parts) != 2 or parts[0] not in SCHEMA or parts[1] not in SCHEMA[parts[0]]:
        raise _fail(
            f"{where}{key}", value,
            "unknown key (allowed: <section>.<field> of the config, e.g. mirror.n_actuators, "
            "noise.metric, gains.<method>.<gain>)",
        )  # fmt: skip
    if parts[0] == "experiment" and parts[1] != "frame_rate":
        raise _fail(
            f"{where}{key}", value,
            "experiment fields (except frame_rate) are the same for every point",
        )  # fmt: skip
    if parts[0] in PER_STUDY:
        raise _fail(
            f"{where}{key}", value,
            f"[{parts[0]}] fields are the same for every point (set them in [{parts[0]}])",
        )  # fmt: skip
    config.setdefault(parts[0], {})[parts[1]] = value


def _check_configurations(raw: Any) -> list[dict]:
    if raw is None:
        return [{"label": "base", "set": {}}]
    if not isinstance(raw, list) or not raw:
        raise _fail("configuration", raw, "must be a non-empty array of [[configuration]] tables")
    out, labels = [], set()
    for i, c in enumerate(raw):
        where = f"configuration[{i}]"
        if not isinstance(c, dict):
            raise _fail(where, c, "must be a table with label and set")
        for key in c:
            if key not in ("label", "set"):
                raise _fail(f"{where}.{key}", c[key], "unknown key (allowed: label, set)")
        label = c.get("label")
        if not isinstance(label, str) or not label:
            raise _fail(f"{where}.label", label, "must be a non-empty string")
        if len(label) > MAX_LABEL or not label.isprintable():
            raise ConfigError(
                f"{where}.label = {shown(label)}: must be at most {MAX_LABEL} printable "
                f"characters on one line (it titles a panel; it has {len(label)})"
            )
        if label in labels:
            raise _fail(f"{where}.label", label, "is used by another configuration")
        labels.add(label)
        changes = c.get("set", {})
        if not isinstance(changes, dict):
            raise _fail(f"{where}.set", changes, "must be a table of dotted keys")
        out.append({"label": label, "set": flatten(changes, where=f"{where}.set.")})
    return out


def check_overrides(raw: Any, methods: list[str]) -> dict[str, dict]:
    """``[overrides.<method>]`` tables as dotted keys, for methods of the experiment only."""
    if not isinstance(raw, dict):
        raise _fail("overrides", raw, "must be a table of [overrides.<method>] tables")
    out = {}
    for method, changes in raw.items():
        if method not in methods:
            raise _fail(
                f"overrides.{method}",
                "...",
                f"not a method of this experiment (experiment.methods: {methods})",
            )
        if not isinstance(changes, dict):
            raise _fail(f"overrides.{method}", changes, "must be a table of dotted keys")
        out[method] = flatten(changes, where=f"overrides.{method}.")
    return out


def resolve(raw: dict) -> dict:
    """Validate a parsed config and fill in the defaults.

    Every (method, configuration) point is checked, cross-field rules included, so a bad
    value anywhere stops here. Returns a nested dict: the sections of :data:`SCHEMA`,
    ``gains``, ``configuration`` (list of ``{"label", "set"}``) and ``overrides``.
    """
    if not isinstance(raw, dict):
        raise ConfigError(f"config = {raw!r}: must be a table")
    base = check_sections(raw)
    exp = base["experiment"]
    if exp["plot"] == "residual-maps" and exp["residual_maps"] < 1:
        raise _fail(
            "experiment.residual_maps", exp["residual_maps"],
            'must be >= 1 with experiment.plot = "residual-maps"',
        )  # fmt: skip
    configurations = _check_configurations(raw.get("configuration"))
    overrides = check_overrides(raw.get("overrides", {}), base["experiment"]["methods"])
    resolved = base | {"configuration": configurations, "overrides": overrides}
    n_points = len(exp["methods"]) * len(configurations)
    check_points("configuration", f"[{len(configurations)} tables]", n_points)
    check_work(n_points, exp["realizations"], exp["iterations"])
    for method in base["experiment"]["methods"]:
        for i in range(len(configurations)):
            point_config(resolved, method, i)
    return resolved


def apply(config: dict, changes: dict[str, Any], where: str = "") -> dict:
    """A copy of the sections of ``config`` with dotted ``changes`` applied and re-checked
    (errors are prefixed with ``where``)."""
    sections = {k: copy.deepcopy(config[k]) for k in (*SCHEMA, "gains")}
    for key, value in changes.items():
        set_dotted(sections, key, value, where)
    try:
        return check_sections(sections)
    except ConfigError as err:
        raise ConfigError(f"{where}{err}") from None


def point_config(resolved: dict, method: str, configuration: int) -> dict:
    """The sections (and gains) of one point: the base, the configuration's ``set``, then the
    method's overrides, checked with the cross-field rules of ``method``."""
    c = resolved["configuration"][configuration]
    where = f"configuration[{configuration}] ({c['label']!r}): " if c["set"] else ""
    sections = apply(resolved, c["set"], where)
    over = resolved["overrides"].get(method, {})
    if over:
        sections = apply(sections, over, f"overrides.{method}: ")
    check_point(method, sections, where)
    return sections


def check_point(method: str, cfg: dict, where: str = "") -> None:
    """Cross-field rules of one point (raises :class:`ConfigError`): the mirror's pitch on
    the pupil grid, the aberration's mode range, the rules of ``method``'s spec
    (:func:`dspgd.methods.violations`) and the point's estimated peak memory
    (:func:`dspgd.config.resources.check_memory`)."""
    p = cfg["pupil"]["n_pix"]
    n = cfg["mirror"]["n_actuators"]
    if n > max_actuators(p):
        raise _fail(
            f"{where}mirror.n_actuators", n,
            f"must be <= pupil.n_pix / 2 = {max_actuators(p)} (2 pixels per actuator pitch)",
        )  # fmt: skip
    for (section, key), (top, why) in _SCALES.items():
        value = cfg[section][key]
        if value is not None and value > top:
            raise _fail(f"{where}{section}.{key}", value, f"must be <= {top:g} ({why})")
    ab = cfg["aberration"]
    if ab["last_mode"] < ab["first_mode"]:
        raise _fail(
            f"{where}aberration.last_mode", ab["last_mode"],
            f"must be >= aberration.first_mode = {ab['first_mode']}",
        )  # fmt: skip
    try:
        system = system_from(cfg)
    except (TypeError, ValueError) as err:  # a rule of the model objects themselves
        raise ConfigError(f"{where}{err}") from None
    for v in violations(method, system):
        raise _fail(f"{where}{v.key}", v.value, v.rule)
    check_memory(method, cfg, system, where)


def schema_markdown() -> str:
    """The config reference as a Markdown table (docs/experiments.md embeds it), generated
    from the same parameter dataclasses as the schema; gains follow, from the registry."""
    lines = ["| key | type | default | allowed | meaning |", "|---|---|---|---|---|"]
    for section, fields_ in SCHEMA.items():
        for key, f in fields_.items():
            if f.required:
                default = "(required)"
            elif f.default is None:
                default = "(unset)"
            else:
                default = f"`{f.default!r}`".replace("'", '"')
            allowed = f.allowed()
            if f.choices is not None:
                allowed = ", ".join(f"`{c}`" for c in f.choices)
            lines.append(f"| `{section}.{key}` | {f.kind} | {default} | {allowed} | {f.help} |")
    for method in method_names():
        for g in get_method(method).gains:
            help_ = f"{g.help} ({g.units})" if g.units else g.help
            lines.append(
                f"| `gains.{method}.{g.name}` | {g.kind} | `{g.default!r}` | "
                f"{g.limits.allowed()} | {help_} |"
            )
    return "\n".join(lines)
