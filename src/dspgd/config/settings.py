"""Checked values of a study's own settings tables (``[scaling]``, ``[bandwidth]``): numbers
and lists of numbers, bounded as every other config value is (finite, 64-bit integers), with
the same one-line :class:`~dspgd.errors.ConfigError` naming the key, the value (a huge one cut)
and what is allowed."""

from __future__ import annotations

import math
from typing import Any

from dspgd._validation import INT_MAX, shown
from dspgd.errors import ConfigError


def setting_error(key: str, value: Any, rule: str) -> ConfigError:
    """The one-line error of a setting: ``key = value: rule``."""
    return ConfigError(f"{key} = {shown(value)}: {rule}")


def _is_number(value: Any, integer: bool) -> bool:
    kinds = (int,) if integer else (int, float)
    if isinstance(value, bool) or not isinstance(value, kinds):
        return False
    return abs(value) <= INT_MAX if isinstance(value, int) else math.isfinite(value)


def check_number(
    key: str, value: Any, minimum: float, integer: bool = False, maximum: float = math.inf
) -> float:
    """``value``, a finite number (a whole number with ``integer``) in ``[minimum, maximum]``.

    Parameters
    ----------
    key : str
        The dotted key, for the message.
    value : Any
        The value read.
    minimum, maximum : float
        The allowed range (both ends included).
    integer : bool, default False
        Only whole numbers.

    Returns
    -------
    float or int
        ``value`` unchanged.
    """
    if not _is_number(value, integer) or not minimum <= value <= maximum:
        what = "a whole number" if integer else "a number"
        bound = f" <= {maximum:g}" if maximum < math.inf else ""
        raise setting_error(key, value, f"must be {what} >= {minimum:g}{bound}")
    return value


def check_numbers(key: str, value: Any, minimum: float, integer: bool = False) -> list:
    """``value``, a non-empty list of distinct finite numbers >= ``minimum``, sorted.

    Parameters
    ----------
    key : str
        The dotted key, for the message.
    value : Any
        The value read.
    minimum : float
        The smallest allowed item.
    integer : bool, default False
        Only whole numbers.

    Returns
    -------
    list
        The items, sorted.
    """
    ok = (
        isinstance(value, list)
        and bool(value)
        and all(_is_number(v, integer) and v >= minimum for v in value)
    )
    if not ok or len(set(value)) != len(value):
        what = "whole numbers" if integer else "numbers"
        raise setting_error(
            key, value, f"must be a non-empty list of distinct {what} >= {minimum:g}"
        )
    return sorted(value)
