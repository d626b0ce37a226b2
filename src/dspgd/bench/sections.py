"""TOML files whose sections are parameter dataclasses (the bench and virtual-bench configs).

Each ``[section]`` of the file is one frozen dataclass whose fields are declared with
:func:`dspgd.parameters.parameter` (kind, limits, units and help in the field's metadata) and
checked in ``__post_init__`` by :func:`dspgd.parameters.check_parameters`. A key that is not a
single value is declared with :func:`listed` (a list of ``length`` values), :func:`or_file` (a
number or a file name) or :func:`table` (a table of numbers): its items are checked against
the same :class:`~dspgd.parameters.Limits` by :func:`check_shaped`.

:func:`read_sections` turns a file into one instance per section, or raises
:class:`~dspgd.errors.ConfigError` with one line naming the file, the key, the value and what
is allowed: an unknown section or key, a renamed key (naming the new one), a missing required
key, a wrong type or a value out of range.
"""

from __future__ import annotations

import dataclasses
from dataclasses import MISSING
from pathlib import Path
from typing import Any

import numpy as np

from dspgd.config.io import parse_toml, read_config_text
from dspgd.errors import ConfigError
from dspgd.parameters import Limits, check_parameters, parameter

#: Field metadata key of the non-scalar forms (``"list"``, ``"or-file"``, ``"table"``).
SHAPE = "dspgd.bench.shape"


def _shaped(form: str, length: int | None, default: Any = MISSING, **limits) -> Any:
    f = parameter(default, **limits)
    meta = {SHAPE: (form, length), "limits": f.metadata["dspgd"]}
    return dataclasses.field(default=f.default, default_factory=f.default_factory, metadata=meta)


def listed(default: Any = MISSING, *, length: int, **limits) -> Any:
    """A field holding a list of ``length`` values, each checked against ``limits``.

    Parameters
    ----------
    default : tuple, optional
        The default (None with ``optional=True``).
    length : int
        How many values the list holds.
    **limits : dict
        The arguments of :func:`dspgd.parameters.parameter` for each item (``kind``,
        ``minimum``, ...; ``optional`` applies to the list).

    Returns
    -------
    dataclasses.Field
        The field; the clean value is a tuple.
    """
    return _shaped("list", length, default, **limits)


def or_file(default: Any = MISSING, **limits) -> Any:
    """A field holding a number (checked against ``limits``) or the name of a file.

    Parameters
    ----------
    default : float or str, optional
        The default.
    **limits : dict
        The arguments of :func:`dspgd.parameters.parameter` for the number.

    Returns
    -------
    dataclasses.Field
        The field; the clean value is a float, a file name or a float64 array read from it.
    """
    return _shaped("or-file", None, default, **limits)


def table(**limits) -> Any:
    """A field holding a table of numbers (default empty), each checked against ``limits``.

    Parameters
    ----------
    **limits : dict
        The arguments of :func:`dspgd.parameters.parameter` for each entry.

    Returns
    -------
    dataclasses.Field
        The field; the clean value is a dict of str to float.
    """
    return _shaped("table", None, default_factory=dict, **limits)


def limits_of_field(f: dataclasses.Field) -> Limits | None:
    """The :class:`~dspgd.parameters.Limits` of a field, scalar or shaped (None: neither)."""
    return f.metadata.get("dspgd") or f.metadata.get("limits")


def _shaped_value(name: str, form: str, length: int | None, lim: Limits, value: Any) -> Any:
    if value is None and lim.optional:
        return None
    if form == "list":
        if not isinstance(value, list | tuple) or len(value) != length:
            raise ValueError(f"{name}={value!r}: expected a list of {length} {lim.kind}s")
        return tuple(lim.check(f"{name}[{i}]", v) for i, v in enumerate(value))
    if form == "or-file":
        if isinstance(value, str | np.ndarray):
            return value
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise TypeError(f"{name}={value!r}: expected a number or a file name")
        return lim.check(name, value)
    if not isinstance(value, dict):
        raise TypeError(f"{name}={value!r}: expected a table of numbers")
    return {str(k): lim.check(f"{name}.{k}", v) for k, v in value.items()}


def check_shaped(obj: Any) -> None:
    """Check the non-scalar fields of a dataclass instance (call from ``__post_init__``,
    after :func:`~dspgd.parameters.check_parameters`); clean values are written back.

    Parameters
    ----------
    obj : object
        The dataclass instance.

    Raises
    ------
    TypeError, ValueError
        One line, ``name=value: what is allowed``.
    """
    for f in dataclasses.fields(obj):
        if SHAPE in f.metadata:
            form, length = f.metadata[SHAPE]
            clean = _shaped_value(f.name, form, length, f.metadata["limits"], getattr(obj, f.name))
            object.__setattr__(obj, f.name, clean)


def check_section(obj: Any) -> None:
    """Every field of a section checked: scalars by
    :func:`~dspgd.parameters.check_parameters`, the others by :func:`check_shaped`."""
    check_parameters(obj)
    check_shaped(obj)


def key_table(classes: dict[str, type]) -> str:
    """The Markdown table of every key of ``classes`` (the docs' key tables).

    Parameters
    ----------
    classes : dict of str to type
        ``{section: dataclass}``.

    Returns
    -------
    str
        One row per key: the key, its default, what is allowed, its units and its meaning.
    """
    rows = ["| key | default | allowed | units | meaning |", "|---|---|---|---|---|"]
    for name, cls in classes.items():
        for f in dataclasses.fields(cls):
            lim = limits_of_field(f)
            if lim is None:
                continue
            if f.default is not MISSING:
                default = "unset" if f.default is None else f.default
            else:
                default = "{}" if f.default_factory is not MISSING else "required"
            default = list(default) if isinstance(default, tuple) else default
            allowed = lim.allowed() or lim.kind
            if SHAPE in f.metadata:
                form, length = f.metadata[SHAPE]
                each = f", each {lim.allowed()}" if lim.allowed() else ""
                allowed = {
                    "list": f"{length} {lim.kind}s{each}",
                    "or-file": f"a {lim.kind} or a file",
                    "table": f"{lim.kind}s",
                }[form]
            meaning = lim.help.replace("|", "\\|")
            rows.append(
                f"| `[{name}] {f.name}` | {default} | {allowed} | {lim.units} | {meaning} |"
            )
    return "\n".join(rows)


def read_toml(path: str | Path) -> dict:
    """A TOML file parsed (one-line :class:`ConfigError` when missing, not a regular file of at
    most 1 MiB, or not TOML)."""
    path = Path(path)
    # the config loader's bounded read: a regular file of at most 1 MiB, nesting bounded
    return parse_toml(read_config_text(path), str(path))


def _section(source: str, name: str, cls: type, given: dict, renamed: dict[str, str]) -> Any:
    where = f"{source}: [{name}]"
    limits = {f.name: limits_of_field(f) for f in dataclasses.fields(cls)}
    names = [n for n, lim in limits.items() if lim is not None]
    for key, value in given.items():
        if key in renamed:
            new = renamed[key]
            raise ConfigError(
                f"{where} {key} = {value!r}: renamed, write {new} = {value!r} ({limits[new].help})"
            )
        if key not in names:
            raise ConfigError(
                f"{source}: unknown key [{name}] {key} = {value!r} (allowed: {', '.join(names)})"
            )
    for f in dataclasses.fields(cls):
        if f.name in names and f.name not in given:
            if f.default is MISSING and f.default_factory is MISSING:
                help_ = limits_of_field(f).help
                raise ConfigError(f"{where} {f.name} is missing: {help_}")
    try:
        return cls(**given)
    except (TypeError, ValueError) as exc:
        msg = str(exc)
        key, sep, rest = msg.partition("=")
        raise ConfigError(f"{where} {key} = {rest}" if sep else f"{where} {msg}") from None


def read_sections(
    path: str | Path,
    classes: dict[str, type],
    renamed: dict[tuple[str, str], str] | None = None,
) -> dict[str, Any]:
    """The sections of a TOML file as instances of their dataclasses (defaults filled in).

    Parameters
    ----------
    path : str or pathlib.Path
        The TOML file.
    classes : dict of str to type
        ``{section: dataclass}`` in file order.
    renamed : dict, optional
        ``{(section, old key): new key}``: an old key is refused with one line naming the
        new one.

    Returns
    -------
    dict of str to object
        ``{section: instance}`` for every section of ``classes``.

    Raises
    ------
    ConfigError
        One line naming the file, the key, the value and what is allowed.
    """
    source = str(path)
    doc = read_toml(path)
    for name, value in doc.items():
        if name not in classes:
            raise ConfigError(f"{source}: unknown section [{name}] (allowed: {', '.join(classes)})")
        if not isinstance(value, dict):
            raise ConfigError(f"{source}: {name} = {value!r}: expected a [table]")
    renamed = renamed or {}
    return {
        name: _section(
            source,
            name,
            cls,
            doc.get(name, {}),
            {old: new for (s, old), new in renamed.items() if s == name},
        )
        for name, cls in classes.items()
    }
