"""The experiment config: its fields, their defaults and limits, and validation.

An experiment config is a TOML file with the sections below (every field optional except
``experiment.name`` and ``experiment.methods``). :func:`resolve` checks a parsed file against
:data:`SCHEMA` and returns the resolved config: a plain nested ``dict`` with every default
filled in. Any problem raises :class:`ConfigError` with one line naming the dotted key, the
value and what is allowed, before anything runs.

Beside the sections, two tables change fields for part of the experiment:

* ``[[configuration]]`` (array of tables, each ``label = "..."`` and ``set = {...}``): the
  *configuration* axis of the results; ``set`` maps dotted keys (``"noise.r_noise" = 0.1``
  or nested ``set.noise.r_noise = 0.1``) to values. Every method runs in every
  configuration. Without the table there is one configuration labelled ``"base"``.
* ``[overrides.<method>]``: dotted keys changed for one method in every configuration
  (e.g. a finer mirror for ``m-dspgd1``).

Units: metres (``pupil.diameter``), radians of phase (``aberration.rms``, ``mirror.stroke``,
gains' ``tau``), m/s (``aberration.wind_speed``), Hz (``experiment.frame_rate``),
wavelength/D (``sensor.pinhole_diameter``).
"""

from __future__ import annotations

import copy
import math
from dataclasses import dataclass
from typing import Any

from dspgd.methods import DEFAULT_GAINS, METHODS
from dspgd.optics.far_field import METRICS


class ConfigError(ValueError):
    """A config value that is not allowed; the message names the key, value and rule."""


@dataclass(frozen=True)
class Field:
    """One config field: its type, default and limits, and what it means (with units)."""

    kind: str  # "int", "float", "str", "bool", "str-list", "table"
    default: Any = None
    help: str = ""
    minimum: float | None = None
    maximum: float | None = None
    inclusive: bool = True
    choices: tuple[str, ...] | None = None
    optional: bool = False  # None allowed (the key may be omitted)
    required: bool = False


_QUANTITIES = ("strehl", "strehl_on_axis", "metric", "residual_rms", "eta", "eta_step")

#: Every section and field of an experiment config.
SCHEMA: dict[str, dict[str, Field]] = {
    "experiment": {
        "name": Field("str", required=True, help="experiment id (file names)"),
        "title": Field("str", "", help="one-line description"),
        "figure": Field("str", "", help="paper figure it reproduces (e.g. '4', '11a')"),
        "methods": Field("str-list", required=True, choices=METHODS, help="methods to run"),
        "realizations": Field("int", 50, minimum=1, help="phase screens / realizations"),
        "iterations": Field("int", 100, minimum=1, help="controller iterations"),
        "seed": Field("int", 1, minimum=0, help="master seed (screens, perturbations, noise)"),
        "frame_rate": Field("float", 1000.0, minimum=0, inclusive=False, help="sensor Hz"),
        "residual_maps": Field(
            "int", 1, minimum=0, help="realizations whose final residual map is saved"
        ),
        "quantities": Field(
            "str-list", ["strehl"], choices=_QUANTITIES, help="recorded quantities to plot"
        ),
        "panels": Field(
            "str", "auto", choices=("auto", "method", "configuration", "single"),
            help="one plot panel per method, per configuration, or all curves in one",
        ),
        "plot": Field(
            "str", "curves", choices=("curves", "residual-maps"), help="figure layout"
        ),
    },
    "pupil": {
        "n_pix": Field("int", 128, minimum=8, help="pupil grid samples across"),
        "diameter": Field("float", 0.8, minimum=0, inclusive=False, help="aperture D (m)"),
    },
    "mirror": {
        "actuators": Field("int", 8, minimum=2, help="actuators across (N)"),
        "coupling": Field(
            "float", 0.15, minimum=0, maximum=1, inclusive=False,
            help="Gaussian influence at the neighbouring actuator",
        ),
        "stroke": Field(
            "float", None, minimum=0, inclusive=False, optional=True,
            help="actuator stroke limit (rad of phase); omitted: unlimited",
        ),
    },
    "sensor": {
        "channels": Field(
            "int", None, minimum=1, optional=True,
            help="PDI regions / Shack-Hartmann lenslets across; omitted: matched (N)",
        ),
        "model": Field("str", "diffractive", choices=("diffractive", "geometric"),
                       help="Shack-Hartmann model"),
        "padding": Field("int", 2, minimum=1, help="Shack-Hartmann spot FFT padding"),
        "reduction": Field("str", "rss", choices=("rss", "weighted"),
                           help="how a finer SH's subapertures combine per actuator (Eq. 28-29)"),
        "geometry": Field("str", "fried", choices=("fried", "centred"),
                          help="SH registration of dspgd2-sh/dspgd3/dspgd4 (docs/methods.md)"),
        "pinhole_diameter": Field("float", 1.0, minimum=0, inclusive=False,
                                  help="PDI pinhole diameter (lambda/D)"),
        "mismatch": Field("str", "pdi", choices=("pdi", "sh"),
                          help="local sensor of m-dspgd1/m-dspgd2"),
        "photons": Field("float", None, minimum=0, inclusive=False, optional=True,
                         help="photo-electrons per frame; omitted: noiseless detector"),
        "read_noise": Field("float", 0.0, minimum=0, help="read noise (e- RMS per pixel)"),
    },
    "metric": {
        "name": Field("str", "strehl", choices=tuple(METRICS), help="global far-field metric"),
        "padding": Field("int", 2, minimum=1, help="PSF zero-padding factor"),
        "bucket_radius": Field("float", 1.22, minimum=0, inclusive=False,
                               help="power-in-bucket radius (lambda/D)"),
    },
    "noise": {
        "r_noise": Field("float", 0.0, minimum=0, help="metric noise R_noise = Var/Var_initial"),
        "command_r_noise": Field("float", 0.0, minimum=0, help="command noise ratio"),
        "metric_std": Field("float", None, minimum=0, optional=True,
                            help="absolute metric noise std (metric units)"),
        "command_std": Field("float", None, minimum=0, optional=True,
                             help="absolute command noise std (rad)"),
    },
    "aberration": {
        "kind": Field("str", "zernike", choices=("zernike", "kolmogorov", "von-karman", "ar1"),
                      help="static Zernike-statistics, FFT screens, or the AR(1) model (§5.3)"),
        "d_over_r0": Field("float", 6.0, minimum=0, inclusive=False, help="D / r0"),
        "first_mode": Field("int", 4, minimum=2, help="first Noll mode (zernike)"),
        "last_mode": Field("int", 20, minimum=2, help="last Noll mode (zernike)"),
        "rms": Field("float", None, minimum=0, inclusive=False, optional=True,
                     help="rescale every static screen to this RMS (rad)"),
        "outer_scale": Field("float", 20.0, minimum=0, inclusive=False,
                             help="von Karman outer scale (m)"),
        "wind_speed": Field("float", 1.0, minimum=0, inclusive=False, help="ar1 wind (m/s)"),
        "max_radial_order": Field("int", 11, minimum=1, help="ar1 highest radial order"),
        "ar1_form": Field("str", "paper", choices=("paper", "physical"),
                          help="ar1 pole: as printed, or with the 2 pi"),
    },
    "modal": {
        "modes": Field("int", 19, minimum=1, help="Zernike modes of sspgd/dspgd1"),
        "first": Field("int", 2, minimum=2, help="first Noll index of those modes"),
        "weighting": Field("str", "variance", choices=("variance", "rms"),
                           help="dspgd1 weights: Noll variances or their square roots"),
    },
    "wfc": {
        "geometry": Field("str", "fried", choices=("fried", "matched"),
                          help="WFC baseline mirror layout"),
    },
}  # fmt: skip

#: Tables beside the sections (validated by their own rules).
EXTRA_TABLES = ("gains", "configuration", "overrides")


def _fail(key: str, value: Any, rule: str) -> ConfigError:
    return ConfigError(f"{key} = {value!r}: {rule}")


def check_value(key: str, f: Field, value: Any) -> Any:
    """``value`` of the dotted ``key`` checked against ``f`` (ints accepted for floats);
    returns the clean value or raises :class:`ConfigError`."""
    if value is None:
        if f.optional:
            return None
        raise _fail(key, value, f"a value is required ({f.kind})")
    if f.kind == "int":
        if isinstance(value, bool) or not isinstance(value, int):
            raise _fail(key, value, "must be an integer")
    elif f.kind == "float":
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise _fail(key, value, "must be a number")
        value = float(value)
        if not math.isfinite(value):
            raise _fail(key, value, "must be finite")
    elif f.kind == "str":
        if not isinstance(value, str):
            raise _fail(key, value, "must be a string")
    elif f.kind == "bool":
        if not isinstance(value, bool):
            raise _fail(key, value, "must be true or false")
    elif f.kind == "str-list":
        if not isinstance(value, list) or not value or not all(isinstance(v, str) for v in value):
            raise _fail(key, value, "must be a non-empty list of strings")
        if f.choices is not None:
            for v in value:
                if v not in f.choices:
                    raise _fail(key, v, f"not allowed (allowed: {', '.join(f.choices)})")
        if len(set(value)) != len(value):
            raise _fail(key, value, "lists a value twice")
        return list(value)
    if f.choices is not None and value not in f.choices:
        raise _fail(key, value, f"not allowed (allowed: {', '.join(f.choices)})")
    if f.minimum is not None:
        ok = value >= f.minimum if f.inclusive else value > f.minimum
        if not ok:
            op = ">=" if f.inclusive else ">"
            raise _fail(key, value, f"must be {op} {f.minimum:g}")
    if f.maximum is not None:
        ok = value <= f.maximum if f.inclusive else value < f.maximum
        if not ok:
            op = "<=" if f.inclusive else "<"
            raise _fail(key, value, f"must be {op} {f.maximum:g}")
    return value


def check_sections(raw: dict, where: str = "") -> dict:
    """Sections of ``raw`` checked and filled with defaults, ``gains`` included (no
    cross-field rules: :func:`check_point` applies those per point)."""
    out: dict[str, Any] = {}
    for name in raw:
        if name not in SCHEMA and name not in EXTRA_TABLES:
            allowed = ", ".join([*SCHEMA, *EXTRA_TABLES])
            raise _fail(f"{where}{name}", "...", f"unknown section (allowed: {allowed})")
    for section, fields in SCHEMA.items():
        given = raw.get(section, {})
        if not isinstance(given, dict):
            raise _fail(f"{where}{section}", given, "must be a table")
        for key in given:
            if key not in fields:
                raise _fail(
                    f"{where}{section}.{key}", given[key],
                    f"unknown key (allowed in [{section}]: {', '.join(fields)})",
                )  # fmt: skip
        resolved = {}
        for key, f in fields.items():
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


def _check_gains(gains: Any, where: str) -> dict:
    if not isinstance(gains, dict):
        raise _fail(where, gains, "must be a table of [gains.<method>] tables")
    out = {}
    for method, table in gains.items():
        if method not in DEFAULT_GAINS:
            raise _fail(
                f"{where}.{method}", "...", f"unknown method (allowed: {', '.join(METHODS)})"
            )
        if not isinstance(table, dict):
            raise _fail(f"{where}.{method}", table, "must be a table of gain = number")
        allowed = DEFAULT_GAINS[method]
        clean = {}
        for name, value in table.items():
            key = f"{where}.{method}.{name}"
            if name not in allowed:
                raise _fail(key, value, f"not a gain of {method} (allowed: {', '.join(allowed)})")
            minimum, inclusive = (0.0, True) if name == "rcond" else (0.0, False)
            clean[name] = check_value(key, Field("float", minimum=minimum, inclusive=inclusive),
                                       value)  # fmt: skip
        out[method] = clean
    return out


def flatten(table: dict, prefix: str = "") -> dict[str, Any]:
    """Nested ``{"noise": {"r_noise": 0.1}}`` as dotted keys ``{"noise.r_noise": 0.1}``;
    already dotted keys are kept."""
    out: dict[str, Any] = {}
    for key, value in table.items():
        full = f"{prefix}{key}"
        if isinstance(value, dict):
            out.update(flatten(value, full + "."))
        else:
            out[full] = value
    return out


def settable_keys() -> list[str]:
    """Every dotted key a configuration, an override or a sweep axis may set."""
    keys = [f"{s}.{k}" for s, fields in SCHEMA.items() for k in fields]
    keys += [f"gains.{m}.{g}" for m, gains in DEFAULT_GAINS.items() for g in gains]
    return keys


def set_dotted(config: dict, key: str, value: Any, where: str = "") -> None:
    """Set the dotted ``key`` in a nested config (in place); unknown keys raise."""
    parts = key.split(".")
    if parts[0] == "gains" and len(parts) == 3:
        if parts[1] not in DEFAULT_GAINS or parts[2] not in DEFAULT_GAINS[parts[1]]:
            raise _fail(f"{where}{key}", value, "unknown gain (allowed: gains.<method>.<gain>, "
                        "e.g. gains.spgd.gamma)")  # fmt: skip
        config.setdefault("gains", {}).setdefault(parts[1], {})[parts[2]] = value
        return
    if len(parts) != 2 or parts[0] not in SCHEMA or parts[1] not in SCHEMA[parts[0]]:
        raise _fail(
            f"{where}{key}", value,
            "unknown key (allowed: <section>.<field> of the config, e.g. mirror.actuators, "
            "noise.r_noise, gains.<method>.<gain>)",
        )  # fmt: skip
    if parts[0] == "experiment" and parts[1] != "frame_rate":
        raise _fail(
            f"{where}{key}", value,
            "experiment fields (except frame_rate) are the same for every point",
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
        if label in labels:
            raise _fail(f"{where}.label", label, "is used by another configuration")
        labels.add(label)
        changes = c.get("set", {})
        if not isinstance(changes, dict):
            raise _fail(f"{where}.set", changes, "must be a table of dotted keys")
        out.append({"label": label, "set": flatten(changes)})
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
        out[method] = flatten(changes)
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


def _divisors(n: int) -> list[int]:
    return [k for k in range(1, n // 2 + 1) if n % k == 0]


def check_point(method: str, cfg: dict, where: str = "") -> None:
    """Cross-field rules of one point (raises :class:`ConfigError`)."""
    p = cfg["pupil"]["n_pix"]
    n = cfg["mirror"]["actuators"]
    channels = cfg["sensor"]["channels"]
    c = n if channels is None else channels
    ckey = "mirror.actuators (matched sensor)" if channels is None else "sensor.channels"
    if n > p // 2:
        raise _fail(
            f"{where}mirror.actuators",
            n,
            f"must be <= pupil.n_pix / 2 = {p // 2} (2 pixels per actuator pitch)",
        )
    ab = cfg["aberration"]
    if ab["last_mode"] < ab["first_mode"]:
        raise _fail(
            f"{where}aberration.last_mode",
            ab["last_mode"],
            f"must be >= aberration.first_mode = {ab['first_mode']}",
        )
    uses_sh = method in ("dspgd2-sh", "dspgd3", "dspgd4", "wfc") or (
        method in ("m-dspgd1", "m-dspgd2") and cfg["sensor"]["mismatch"] == "sh"
    )
    uses_pdi = method == "dspgd2-pdi" or (
        method in ("m-dspgd1", "m-dspgd2") and cfg["sensor"]["mismatch"] == "pdi"
    )
    if (uses_sh or uses_pdi) and p % c:
        raise _fail(
            f"{where}{ckey}",
            c,
            f"must divide pupil.n_pix = {p} for {method} (allowed: {_divisors(p)})",
        )
    if uses_sh and p // c < 2:
        raise _fail(
            f"{where}{ckey}",
            c,
            f"{method}: each lenslet needs >= 2 x 2 pixels (<= {p // 2} for n_pix {p})",
        )
    if method in ("m-dspgd1", "m-dspgd2") and (c >= n or n % c):
        raise _fail(
            f"{where}{ckey}",
            c,
            f"{method} needs a sensor coarser than the mirror whose channel count "
            f"divides mirror.actuators = {n}",
        )


def schema_markdown() -> str:
    """The config reference as a Markdown table (docs/experiments.md embeds it)."""
    lines = ["| key | type | default | allowed | meaning |", "|---|---|---|---|---|"]
    for section, fields in SCHEMA.items():
        for key, f in fields.items():
            if f.required:
                default = "(required)"
            elif f.default is None:
                default = "(unset)"
            else:
                default = f"`{f.default!r}`".replace("'", '"')
            if f.choices is not None:
                allowed = ", ".join(f"`{c}`" for c in f.choices)
            else:
                parts = []
                if f.minimum is not None:
                    parts.append(f"{'>=' if f.inclusive else '>'} {f.minimum:g}")
                if f.maximum is not None:
                    parts.append(f"{'<=' if f.inclusive else '<'} {f.maximum:g}")
                allowed = ", ".join(parts)
            lines.append(f"| `{section}.{key}` | {f.kind} | {default} | {allowed} | {f.help} |")
    return "\n".join(lines)
