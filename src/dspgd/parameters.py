"""Parameters as dataclass fields: one place for each name, type, default, limit and help text.

A model's parameters are the fields of a frozen dataclass, declared with :func:`parameter`,
which stores the limits, choices, units and help text as field metadata. The same metadata
serves three readers:

* the object itself checks its arguments with :func:`check_parameters` (one-line
  ``ValueError``/``TypeError`` naming the field, the value and what is allowed);
* the experiment config (:mod:`dspgd.config.schema`) is generated from these
  dataclasses: a TOML key is the field's name, its limits are the field's limits;
* the docs' key table (``docs/experiments.md``) is printed from the same fields.

This module is the ground floor: it imports nothing from dspgd but :mod:`dspgd._validation`.
"""

from __future__ import annotations

import dataclasses
import math
import numbers
from dataclasses import MISSING, dataclass
from typing import Any

#: Kinds a parameter may have (the config's types).
KINDS = ("int", "float", "str", "bool", "str-list")


@dataclass(frozen=True)
class Limits:
    """What a parameter accepts (the field metadata under the key ``"dspgd"``).

    Attributes
    ----------
    kind : {"int", "float", "str", "bool", "str-list"}
        The type (:data:`KINDS`).
    minimum, maximum : float, optional
        Bounds (inclusive unless ``exclusive_min`` / ``exclusive_max``).
    exclusive_min, exclusive_max : bool
        The bound itself is not allowed.
    choices : tuple of str, optional
        The allowed values of a string (or of the items of a string list).
    optional : bool
        ``None`` is allowed (unset).
    units : str
        Units, for the docs.
    help : str
        One line, for the docs.
    """

    kind: str
    minimum: float | None = None
    maximum: float | None = None
    exclusive_min: bool = False
    exclusive_max: bool = False
    choices: tuple[str, ...] | None = None
    optional: bool = False
    units: str = ""
    help: str = ""

    def allowed(self) -> str:
        """The rule in words.

        Returns
        -------
        str
            E.g. ``"> 0, < 1"`` or ``"diffractive, geometric"`` (empty: anything of the
            kind).
        """
        if self.choices is not None:
            return ", ".join(self.choices)
        parts = []
        if self.minimum is not None:
            parts.append(f"{'>' if self.exclusive_min else '>='} {self.minimum:g}")
        if self.maximum is not None:
            parts.append(f"{'<' if self.exclusive_max else '<='} {self.maximum:g}")
        return ", ".join(parts)

    def check(self, name: str, value: Any) -> Any:
        """A value checked (ints accepted for floats) and returned clean.

        Parameters
        ----------
        name : str
            The key the one-line error starts with (``name=value: ...``).
        value : Any
            The value.

        Returns
        -------
        Any
            The clean value (a float for an int given to a float parameter, a list for a
            string list).

        Raises
        ------
        TypeError
            For a wrong type (or None where a value is required).
        ValueError
            For a value out of range or not among the choices.
        """
        if value is None:
            if self.optional:
                return None
            raise TypeError(f"{name}={value!r}: a value is required ({self.kind})")
        if self.kind == "int":
            if isinstance(value, bool) or not isinstance(value, numbers.Integral):
                raise TypeError(f"{name}={value!r}: must be an integer")
            value = int(value)
        elif self.kind == "float":
            if isinstance(value, bool) or not isinstance(value, numbers.Real):
                raise TypeError(f"{name}={value!r}: must be a number")
            value = float(value)
            if not math.isfinite(value):
                raise ValueError(f"{name}={value!r}: must be finite")
        elif self.kind == "str":
            if not isinstance(value, str):
                raise TypeError(f"{name}={value!r}: must be a string")
        elif self.kind == "bool":
            if not isinstance(value, bool):
                raise TypeError(f"{name}={value!r}: must be true or false")
        elif self.kind == "str-list":
            if (
                not isinstance(value, list | tuple)
                or not value
                or not all(isinstance(v, str) for v in value)
            ):
                raise TypeError(f"{name}={value!r}: must be a non-empty list of strings")
            if self.choices is not None:
                for v in value:
                    if v not in self.choices:
                        raise ValueError(f"{name}={v!r}: not allowed (allowed: {self.allowed()})")
            if len(set(value)) != len(value):
                raise ValueError(f"{name}={list(value)!r}: lists a value twice")
            return list(value)
        if self.choices is not None and value not in self.choices:
            raise ValueError(f"{name}={value!r}: not allowed (allowed: {self.allowed()})")
        if self.minimum is not None:
            ok = value > self.minimum if self.exclusive_min else value >= self.minimum
            if not ok:
                op = ">" if self.exclusive_min else ">="
                raise ValueError(f"{name}={value!r}: must be {op} {self.minimum:g}")
        if self.maximum is not None:
            ok = value < self.maximum if self.exclusive_max else value <= self.maximum
            if not ok:
                op = "<" if self.exclusive_max else "<="
                raise ValueError(f"{name}={value!r}: must be {op} {self.maximum:g}")
        return value


def parameter(
    default: Any = MISSING,
    *,
    kind: str,
    minimum: float | None = None,
    maximum: float | None = None,
    exclusive_min: bool = False,
    exclusive_max: bool = False,
    choices: tuple[str, ...] | None = None,
    optional: bool = False,
    units: str = "",
    help: str = "",
    default_factory: Any = MISSING,
) -> Any:
    """A dataclass field carrying its :class:`Limits` (see the module docstring).

    A mutable default (a list) is given as ``default_factory``.

    Parameters
    ----------
    default : Any, optional
        The default value.
    kind : {"int", "float", "str", "bool", "str-list"}
        The type.
    minimum, maximum : float, optional
        Bounds.
    exclusive_min, exclusive_max : bool, default False
        The bound itself is not allowed.
    choices : tuple of str, optional
        Allowed values.
    optional : bool, default False
        ``None`` is allowed.
    units : str, default ""
        Units, for the docs.
    help : str, default ""
        One line, for the docs.
    default_factory : callable, optional
        Makes a mutable default.

    Returns
    -------
    dataclasses.Field
        The field, its :class:`Limits` in ``metadata["dspgd"]``.
    """
    if kind not in KINDS:
        raise ValueError(f"kind={kind!r}: must be one of {', '.join(KINDS)}")
    limits = Limits(
        kind, minimum, maximum, exclusive_min, exclusive_max,
        None if choices is None else tuple(choices), optional, units, help,
    )  # fmt: skip
    return dataclasses.field(
        default=default, default_factory=default_factory, metadata={"dspgd": limits}
    )


def limits_of(cls_or_obj: Any) -> dict[str, Limits]:
    """The limits of the parameters of a dataclass.

    Parameters
    ----------
    cls_or_obj : type or object
        A dataclass or an instance of one.

    Returns
    -------
    dict of str to Limits
        ``{field name: Limits}`` in declaration order.
    """
    return {
        f.name: f.metadata["dspgd"] for f in dataclasses.fields(cls_or_obj) if "dspgd" in f.metadata
    }


def default_of(cls: Any, name: str) -> Any:
    """The declared default of one parameter of a dataclass.

    Parameters
    ----------
    cls : type
        The dataclass.
    name : str
        The parameter.

    Returns
    -------
    Any
        Its default (a fresh one from ``default_factory``).

    Raises
    ------
    KeyError
        If there is no such parameter or it has no default.
    """
    for f in dataclasses.fields(cls):
        if f.name == name:
            if f.default is not MISSING:
                return f.default
            if f.default_factory is not MISSING:
                return f.default_factory()
            raise KeyError(f"{cls.__name__}.{name} has no default")
    raise KeyError(f"{cls.__name__} has no parameter {name!r}")


def check_parameter(cls: Any, name: str, value: Any, label: str | None = None) -> Any:
    """A value checked against the limits of one parameter of a dataclass.

    Parameters
    ----------
    cls : type
        The dataclass.
    name : str
        The parameter.
    value : Any
        The value.
    label : str, optional
        The key the error names (default ``name``).

    Returns
    -------
    Any
        The clean value (see :meth:`Limits.check`).
    """
    return limits_of(cls)[name].check(name if label is None else label, value)


def check_parameters(obj: Any, prefix: str = "") -> None:
    """Check every parameter of a dataclass instance (call from ``__post_init__``); clean
    values (ints given for floats) are written back.

    Parameters
    ----------
    obj : object
        The dataclass instance.
    prefix : str, default ""
        Prefix of the keys in error messages (e.g. ``"noise."``).
    """
    for name, lim in limits_of(obj).items():
        value = getattr(obj, name)
        clean = lim.check(f"{prefix}{name}", value)
        if clean is not value and type(clean) is not type(value):
            object.__setattr__(obj, name, clean)
