"""A small TOML schema: every key declared with its kind, default and what is allowed.

:func:`resolve` turns a parsed TOML document into a complete dict of sections, or raises
:class:`~dspgd.errors.ConfigError` with ONE line naming the key, the value and what is
allowed (the style of the experiment configs). Used by the bench and the virtual-bench configs.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from dspgd._compat import tomllib
from dspgd.errors import ConfigError

REQUIRED = object()


@dataclass(frozen=True)
class Key:
    """One config key.

    ``kind``: ``"str"``, ``"int"``, ``"float"``, ``"bool"``, ``"floats"`` (a list of numbers),
    ``"ints"``, ``"table"`` (a table of numbers), or ``"float|str"`` (a number or a file
    name). ``choices``: allowed strings. ``minimum`` / ``maximum`` / ``strict``: bounds of
    numbers (``strict``: the minimum is excluded). ``length``: the length of a list."""

    kind: str
    default: Any = None
    help: str = ""
    choices: tuple[str, ...] | None = None
    minimum: float | None = None
    maximum: float | None = None
    strict: bool = False
    length: int | None = None


def _fail(where: str, value, allowed: str) -> ConfigError:
    return ConfigError(f"{where} = {value!r}: {allowed}")


def _number(where: str, value, key: Key, integer: bool):
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        return None, _fail(where, value, f"expected {'an integer' if integer else 'a number'}")
    if integer and not isinstance(value, int):
        return None, _fail(where, value, "expected an integer")
    if not math.isfinite(value):
        return None, _fail(where, value, "expected a finite number")
    lo, hi = key.minimum, key.maximum
    if lo is not None and (value < lo or (key.strict and value == lo)):
        return None, _fail(where, value, f"must be {'>' if key.strict else '>='} {lo}")
    if hi is not None and value > hi:
        return None, _fail(where, value, f"must be <= {hi}")
    return value, None


def check_value(where: str, value, key: Key):
    """The value checked against ``key`` (raises :class:`ConfigError`)."""
    if value is None:
        return None
    k = key.kind
    if k == "str":
        if not isinstance(value, str):
            raise _fail(where, value, "expected a string")
        if key.choices and value not in key.choices:
            raise _fail(where, value, f"allowed: {', '.join(key.choices)}")
        return value
    if k == "bool":
        if not isinstance(value, bool):
            raise _fail(where, value, "expected true or false")
        return value
    if k in ("int", "float"):
        v, err = _number(where, value, key, k == "int")
        if err:
            raise err
        return float(v) if k == "float" else v
    if k == "float|str":
        if isinstance(value, str):
            return value
        v, err = _number(where, value, key, False)
        if err:
            raise _fail(where, value, "expected a number or a file name")
        return float(v)
    if k in ("floats", "ints"):
        if not isinstance(value, list):
            raise _fail(where, value, "expected a list of numbers")
        if key.length is not None and len(value) != key.length:
            raise _fail(where, value, f"expected a list of {key.length} numbers")
        out = []
        for v in value:
            x, err = _number(where, v, key, k == "ints")
            if err:
                raise _fail(where, value, f"expected a list of {k[:-1]}s ({err.args[0]})")
            out.append(x)
        return out
    if k == "table":
        if not isinstance(value, dict):
            raise _fail(where, value, "expected a table of numbers")
        for name, v in value.items():
            x, err = _number(f"{where}.{name}", v, Key("float"), False)
            if err:
                raise err
        return {n: float(v) for n, v in value.items()}
    raise AssertionError(k)


def resolve(doc: dict, schema: dict[str, dict[str, Key]], source: str) -> dict:
    """Validate ``doc`` against ``schema``; every section and key filled with defaults."""
    out: dict[str, dict] = {}
    for section in doc:
        if section not in schema:
            raise ConfigError(
                f"{source}: unknown section [{section}] (allowed: {', '.join(schema)})"
            )
        if not isinstance(doc[section], dict):
            raise ConfigError(f"{source}: {section} = {doc[section]!r}: expected a [table]")
    for section, keys in schema.items():
        given = doc.get(section, {})
        for name in given:
            if name not in keys:
                raise ConfigError(
                    f"{source}: unknown key [{section}] {name} (allowed: {', '.join(keys)})"
                )
        res = {}
        for name, key in keys.items():
            where = f"{source}: [{section}] {name}"
            if name in given:
                res[name] = check_value(where, given[name], key)
            elif key.default is REQUIRED:
                raise ConfigError(f"{where} is missing: {key.help}")
            else:
                res[name] = key.default
        out[section] = res
    return out


def load(path: str | Path, schema: dict[str, dict[str, Key]]) -> dict:
    """Read and validate a TOML file (one-line :class:`ConfigError` on any problem)."""
    path = Path(path)
    try:
        doc = tomllib.loads(path.read_text())
    except FileNotFoundError:
        raise ConfigError(f"{path}: no such file") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{path}: not valid TOML ({exc})") from None
    return resolve(doc, schema, str(path))
