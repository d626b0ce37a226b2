"""Parameters as dataclass fields: one place for each name, type, default, limit and help text.

A model's parameters are the fields of a frozen dataclass, declared with :func:`parameter`,
which stores the limits, choices, units and help text as field metadata. The same metadata
serves three readers:

* the object itself checks its arguments with :func:`check_parameters` (one-line
  ``ValueError``/``TypeError`` naming the field, the value and what is allowed);
* the experiment config (:mod:`dspgd.config.schema`) is generated from these
  dataclasses: a TOML key is the field's name, its limits are the field's limits;
* the docs' key table (``docs/experiments.md``) is printed from the same fields.

Beside a parameter's own limits, every value is bounded where it is used, so that no value
reaches a computation or a store that cannot hold it: an integer is at most
:data:`~dspgd._validation.INT_MAX` (a signed 64-bit integer, what a results file's attribute
holds) and at least :data:`~dspgd._validation.INT_MIN`; a float is finite and at most
:data:`~dspgd._validation.FLOAT32_MAX` in magnitude (phases are computed in float32); a string
is at most ``max_length`` characters (default :data:`MAX_STR_LENGTH`). These bounds are the
same for a config file, the command line and the Python API, and an error shows a huge value
cut short (:func:`~dspgd._validation.shown`).

This module is the ground floor: it imports nothing from dspgd but :mod:`dspgd._validation`.
"""

from __future__ import annotations

import dataclasses
import math
import numbers
from dataclasses import MISSING, dataclass
from typing import Any

from dspgd._validation import FLOAT32_MAX, INT_MAX, INT_MIN, shown

#: Longest string parameter (characters) when the parameter sets no ``max_length``.
MAX_STR_LENGTH = 1000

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
    max_length : int, optional
        Longest string (or string-list item), characters (default :data:`MAX_STR_LENGTH`).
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
    max_length: int | None = None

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
            value = self._int(name, value)
        elif self.kind == "float":
            value = self._float(name, value)
        elif self.kind == "str":
            if not isinstance(value, str):
                raise TypeError(f"{name}={shown(value)}: must be a string")
            self._length(name, value)
        elif self.kind == "bool":
            if not isinstance(value, bool):
                raise TypeError(f"{name}={shown(value)}: must be true or false")
        elif self.kind == "str-list":
            return self._str_list(name, value)
        if self.choices is not None and value not in self.choices:
            raise ValueError(f"{name}={shown(value)}: not allowed (allowed: {self.allowed()})")
        if self.minimum is not None:
            ok = value > self.minimum if self.exclusive_min else value >= self.minimum
            if not ok:
                op = ">" if self.exclusive_min else ">="
                raise ValueError(f"{name}={shown(value)}: must be {op} {_num(self.minimum)}")
        if self.maximum is not None:
            ok = value < self.maximum if self.exclusive_max else value <= self.maximum
            if not ok:
                op = "<" if self.exclusive_max else "<="
                raise ValueError(f"{name}={shown(value)}: must be {op} {_num(self.maximum)}")
        if self.kind == "float" and abs(value) > FLOAT32_MAX:  # after the field's own bounds
            raise ValueError(
                f"{name}={shown(value)}: must be within +-{FLOAT32_MAX:.4g} (it is computed "
                "in float32)"
            )
        return value

    def _int(self, name: str, value: Any) -> int:
        """An integer within the 64-bit bounds (the field's own bounds come after)."""
        if isinstance(value, bool) or not isinstance(value, numbers.Integral):
            raise TypeError(f"{name}={shown(value)}: must be an integer")
        value = int(value)
        if value > INT_MAX and (self.maximum is None or self.maximum >= INT_MAX):
            raise ValueError(f"{name}={shown(value)}: must be <= 2**63 - 1 (a 64-bit integer)")
        if value < INT_MIN and (self.minimum is None or self.minimum <= INT_MIN):
            raise ValueError(f"{name}={shown(value)}: must be >= -2**63 (a 64-bit integer)")
        return value

    def _float(self, name: str, value: Any) -> float:
        """A finite float (no ``OverflowError`` for a huge integer)."""
        if isinstance(value, bool) or not isinstance(value, numbers.Real):
            raise TypeError(f"{name}={shown(value)}: must be a number")
        try:
            clean = float(value)
        except OverflowError:
            clean = math.inf
        if not math.isfinite(clean):
            raise ValueError(f"{name}={shown(value)}: must be finite")
        return clean

    def _length(self, name: str, value: str) -> None:
        """A string no longer than ``max_length``."""
        longest = MAX_STR_LENGTH if self.max_length is None else self.max_length
        if len(value) > longest:
            raise ValueError(
                f"{name}={shown(value)}: must be at most {longest} characters (it has {len(value)})"
            )

    def _str_list(self, name: str, value: Any) -> list:
        """A non-empty list of distinct strings, each among the choices."""
        if (
            not isinstance(value, list | tuple)
            or not value
            or not all(isinstance(v, str) for v in value)
        ):
            raise TypeError(f"{name}={shown(value)}: must be a non-empty list of strings")
        for v in value:
            self._length(name, v)
            if self.choices is not None and v not in self.choices:
                raise ValueError(f"{name}={shown(v)}: not allowed (allowed: {self.allowed()})")
        if len(set(value)) != len(value):
            raise ValueError(f"{name}={shown(list(value))}: lists a value twice")
        return list(value)


def _num(x: float) -> str:
    """A bound in words: an integer in full, a float with ``:g``."""
    return str(x) if isinstance(x, int) else f"{x:g}"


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
    max_length: int | None = None,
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
    max_length : int, optional
        Longest string, characters (default :data:`MAX_STR_LENGTH`).

    Returns
    -------
    dataclasses.Field
        The field, its :class:`Limits` in ``metadata["dspgd"]``.
    """
    if kind not in KINDS:
        raise ValueError(f"kind={kind!r}: must be one of {', '.join(KINDS)}")
    limits = Limits(
        kind, minimum, maximum, exclusive_min, exclusive_max,
        None if choices is None else tuple(choices), optional, units, help, max_length,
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
