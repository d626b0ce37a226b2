"""Argument checks that fail early, naming the field, the value and what is allowed."""

from __future__ import annotations

import numbers

import numpy as np


def check_int(name: str, value, minimum: int | None = None, maximum: int | None = None) -> int:
    """Check that ``value`` is an integer within ``[minimum, maximum]`` and return it."""
    if isinstance(value, bool) or not isinstance(value, numbers.Integral):
        raise TypeError(f"{name}={value!r}: expected an integer")
    if minimum is not None and value < minimum:
        raise ValueError(f"{name}={value!r}: must be >= {minimum}")
    if maximum is not None and value > maximum:
        raise ValueError(f"{name}={value!r}: must be <= {maximum}")
    return int(value)


def check_real(
    name: str,
    value,
    minimum: float | None = None,
    maximum: float | None = None,
    inclusive: bool = True,
    inclusive_max: bool = True,
) -> float:
    """Check that ``value`` is a finite real number within the given bounds and return it."""
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise TypeError(f"{name}={value!r}: expected a real number")
    value = float(value)
    if value != value or value in (float("inf"), float("-inf")):
        raise ValueError(f"{name}={value!r}: must be finite")
    if minimum is not None:
        if inclusive and value < minimum:
            raise ValueError(f"{name}={value!r}: must be >= {minimum}")
        if not inclusive and value <= minimum:
            raise ValueError(f"{name}={value!r}: must be > {minimum}")
    if maximum is not None:
        if inclusive_max and value > maximum:
            raise ValueError(f"{name}={value!r}: must be <= {maximum}")
        if not inclusive_max and value >= maximum:
            raise ValueError(f"{name}={value!r}: must be < {maximum}")
    return value


def check_choice(name: str, value, choices) -> str:
    """Check that ``value`` is one of ``choices`` and return it."""
    if value not in choices:
        allowed = ", ".join(repr(c) for c in choices)
        raise ValueError(f"{name}={value!r}: must be one of {allowed}")
    return value


def check_shape(name: str, array, trailing: tuple[int, ...]) -> None:
    """Check that ``array`` ends with the axes ``trailing`` (batch axes before them are free)."""
    shape = getattr(array, "shape", None)
    if (
        shape is None
        or tuple(shape[len(shape) - len(trailing) :]) != tuple(trailing)
        or len(shape) < len(trailing)
    ):
        raise ValueError(
            f"{name} has shape {shape}: expected (..., {', '.join(map(str, trailing))})"
        )


def check_finite(name: str, array) -> None:
    """Refuse an array holding NaN or infinity, naming the index of the first one."""
    a = np.asarray(array)
    if a.dtype.kind not in "fc":
        return
    bad = ~np.isfinite(a)
    if bad.any():
        first = tuple(int(i) for i in np.argwhere(bad)[0])
        value = complex(a[first]) if a.dtype.kind == "c" else float(a[first])
        raise ValueError(
            f"{name}[{', '.join(map(str, first))}] = {value!r}: must be finite "
            f"({int(bad.sum())} non-finite value(s))"
        )


def finite_outside(array, mask) -> np.ndarray:
    """``array`` (``(..., P, P)``) with its non-finite values outside ``mask`` (``(P, P)``)
    set to 0: pixels outside the aperture reach no result, so they never carry a NaN on."""
    a = np.asarray(array)
    if a.dtype.kind not in "fc":
        return a
    outside = ~np.asarray(mask, dtype=bool)
    bad = outside & ~np.isfinite(a)
    if not bad.any():
        return a
    return np.where(bad, np.zeros((), a.dtype), a)


def check_batch(name: str, array, batch: int, trailing: tuple[int, ...]) -> np.ndarray:
    """``array`` as an ndarray of shape ``(batch, *trailing)``: a real array of the expected
    batch size and pixel shape, else one line naming ``name`` and the expected shape."""
    a = np.asarray(array)
    expected = (batch, *trailing)
    if a.dtype.kind == "c":
        raise TypeError(f"{name} has dtype {a.dtype}: expected a real array (phase in rad)")
    if a.dtype.kind not in "fiub":
        raise TypeError(f"{name} has dtype {a.dtype}: expected a real array")
    if a.shape != expected:
        raise ValueError(f"{name} has shape {a.shape}: expected {expected}")
    return a


def check_reading(reading, batch: int, k: int) -> None:
    """Check a plant's :class:`~dspgd.plant.Reading` for ``k`` frames of ``batch``
    realizations: ``metric`` of shape ``(batch, k)``, every field finite. Call it in
    :func:`dspgd.loop.run_loop` (or a controller) on what a user's plant returns; raises one
    line naming the field and the first non-finite entry."""
    metric = np.asarray(reading.metric)
    if metric.shape != (batch, k):
        raise ValueError(
            f"reading.metric has shape {metric.shape}: expected ({batch}, {k}) "
            "(realizations, frames)"
        )
    for field in ("metric", "local", "slopes"):
        value = getattr(reading, field, None)
        if value is not None:
            check_finite(f"reading.{field}", value)
