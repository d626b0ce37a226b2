"""Argument checks that fail early, naming the field, the value and what is allowed."""

from __future__ import annotations

import math
import numbers
import os

import numpy as np

#: Largest integer any integer argument or parameter takes: what a NetCDF/Zarr int64
#: attribute holds (seeds are written as attributes).
INT_MAX = 2**63 - 1
#: Smallest integer any integer argument or parameter takes.
INT_MIN = -(2**63)
#: Largest magnitude of a float parameter: phases and amplitudes are computed in float32,
#: and a larger value would turn into ``inf`` there.
FLOAT32_MAX = float(np.finfo(np.float32).max)
#: Longest ``repr`` shown in an error message before it is cut.
SHOWN = 60

#: Environment variable overriding the memory limit (GB = 1e9 bytes).
MEMORY_ENV = "DSPGD_MEMORY_LIMIT_GB"
#: Default memory limit: this fraction of the physical memory.
MEMORY_FRACTION = 0.8


def shown(value) -> str:
    """``repr(value)`` for a one-line message, cut to about :data:`SHOWN` characters: a huge
    integer as its leading digits and its number of digits, a long string or list as its
    start and its length."""
    if isinstance(value, numbers.Integral) and not isinstance(value, bool):
        text = str(int(value))
        digits = len(text.lstrip("-"))
        if digits > 24:
            return f"{text[:12]}...({digits} digits)"
        return text
    text = repr(value)
    if len(text) <= SHOWN:
        return text
    size = f"{len(value)} characters" if isinstance(value, str) else "cut"
    if isinstance(value, list | tuple | dict):
        size = f"{len(value)} items"
    return f"{text[:SHOWN]}...({size})"


def check_int(name: str, value, minimum: int | None = None, maximum: int | None = None) -> int:
    """Check that ``value`` is an integer within ``[minimum, maximum]`` and return it.

    Without a ``maximum`` (``minimum``) the bound is :data:`INT_MAX` (:data:`INT_MIN`): no
    integer argument is larger than a signed 64-bit integer."""
    if isinstance(value, bool) or not isinstance(value, numbers.Integral):
        raise TypeError(f"{name}={shown(value)}: expected an integer")
    if minimum is not None and value < minimum:
        raise ValueError(f"{name}={shown(value)}: must be >= {minimum}")
    if value < INT_MIN:
        raise ValueError(f"{name}={shown(value)}: must be >= -2**63 (a 64-bit integer)")
    if maximum is not None and value > maximum:
        raise ValueError(f"{name}={shown(value)}: must be <= {maximum}")
    if value > INT_MAX:
        raise ValueError(f"{name}={shown(value)}: must be <= 2**63 - 1 (a 64-bit integer)")
    return int(value)


def as_float(name: str, value) -> float:
    """``value`` (a real number, not a bool) as a finite float64, else one line naming
    ``name`` (an integer too large for a float64 included: no ``OverflowError``)."""
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise TypeError(f"{name}={shown(value)}: expected a real number")
    try:
        out = float(value)
    except OverflowError:
        out = math.inf
    if not math.isfinite(out):
        raise ValueError(f"{name}={shown(value)}: must be finite (|x| < 1.8e308)")
    return out


def memory_limit() -> tuple[float, str]:
    """``(limit in bytes, where it comes from)``: :data:`MEMORY_ENV` (GB) when set, else
    :data:`MEMORY_FRACTION` of the physical memory.

    Raises
    ------
    ValueError
        One line, when :data:`MEMORY_ENV` is not a positive number.
    """
    text = os.environ.get(MEMORY_ENV)
    if text:
        try:
            value = float(text)
        except ValueError:
            value = -1.0
        if not (value > 0 and math.isfinite(value)):
            raise ValueError(f"{MEMORY_ENV} = {text!r}: must be a positive number of GB")
        return value * 1e9, f"{MEMORY_ENV} = {text}"
    physical = os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    return MEMORY_FRACTION * physical, f"{MEMORY_FRACTION:.0%} of physical memory"


def check_bytes(name: str, value, need: float, what: str) -> None:
    """Refuse (one-line ``ValueError`` naming ``name`` and ``value``) work whose arrays need
    ``need`` bytes, above :func:`memory_limit`; ``what`` says what they are."""
    limit, source = memory_limit()
    if need > limit:
        raise ValueError(
            f"{name}={shown(value)}: {what} needs about {need / 1e9:.3g} GB, above the "
            f"limit of {limit / 1e9:.3g} GB ({source})"
        )


def check_real(
    name: str,
    value,
    minimum: float | None = None,
    maximum: float | None = None,
    inclusive: bool = True,
    inclusive_max: bool = True,
) -> float:
    """Check that ``value`` is a finite real number within the given bounds and return it."""
    value = as_float(name, value)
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
    """Refuse an array holding NaN or infinity, naming the index of the first one.

    Costs one ``np.isfinite(array).all()`` when the array is finite (the usual case); only a
    failing array is searched for its first non-finite entry."""
    found = _first_non_finite(array)
    if found is None:
        return
    first, value, count = found
    raise ValueError(
        f"{name}[{', '.join(map(str, first))}] = {value!r}: must be finite "
        f"({count} non-finite value(s))"
    )


def _first_non_finite(array) -> tuple[tuple[int, ...], float | complex, int] | None:
    """``(index, value, count)`` of the first non-finite entry of a float or complex array
    and the number of them; None when there is none (one ``np.isfinite(a).all()``)."""
    a = np.asarray(array)
    if a.dtype.kind not in "fc" or np.isfinite(a).all():
        return None
    bad = ~np.isfinite(a)
    first = tuple(int(i) for i in np.argwhere(bad)[0])
    value = complex(a[first]) if a.dtype.kind == "c" else float(a[first])
    return first, value, int(bad.sum())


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


class NonFiniteReadingError(ValueError):
    """A plant's reading holds NaN or infinity (raised by :func:`check_reading`).

    Attributes
    ----------
    field : str
        ``"metric"``, ``"local"`` or ``"slopes"``.
    index : tuple of int
        Index of the first non-finite entry in that field (row, frame, ...).
    row : int
        Batch row of that entry (``index[0]``).
    realization : int
        Realization index of that row (``realizations[row]``; the row when none are given).
    """

    def __init__(self, message: str, field: str, index: tuple[int, ...], realization: int):
        super().__init__(message)
        self.field, self.index, self.realization = field, index, realization
        self.row = index[0]

    def __reduce__(self):  # picklable across processes (a -j worker, a Dask worker)
        return type(self), (str(self), self.field, self.index, self.realization)


def check_reading(reading, batch: int, k: int, realizations=None, shape: bool = True) -> None:
    """Check a plant's :class:`~dspgd.plant.Reading` for ``k`` frames of ``batch``
    realizations: ``metric`` of shape ``(batch, k)``, every field finite.

    :func:`dspgd.loop.run_loop` calls it on every reading a plant returns (one
    ``np.isfinite(...).all()`` per field when the reading is finite).

    Parameters
    ----------
    reading : dspgd.plant.protocol.Reading
        What ``plant.measure`` returned.
    batch, k : int
        Rows (realizations) and frames the commands held.
    realizations : sequence of int, optional
        Realization index of each row (named in the message; default the row).
    shape : bool, optional
        Also check the shape of ``metric`` (default True; :func:`~dspgd.loop.run_loop`
        leaves that to the controller, whose message names the method).

    Raises
    ------
    ValueError
        ``metric`` of another shape (one line).
    NonFiniteReadingError
        A non-finite entry: one line naming the field, its first non-finite index, the
        realization and the frame.
    """
    metric = np.asarray(reading.metric)
    if shape and metric.shape != (batch, k):
        raise ValueError(
            f"reading.metric has shape {metric.shape}: expected ({batch}, {k}) "
            "(realizations, frames)"
        )
    for field in ("metric", "local", "slopes"):
        value = getattr(reading, field, None)
        found = None if value is None else _first_non_finite(value)
        if found is None:
            continue
        first, v, count = found
        r = int(realizations[first[0]]) if realizations is not None else first[0]
        frame = f", frame {first[1]} of {k}" if len(first) > 1 else ""
        raise NonFiniteReadingError(
            f"reading.{field}[{', '.join(map(str, first))}] = {v!r}: must be finite "
            f"(realization {r}{frame}; {count} non-finite value(s))",
            field,
            first,
            r,
        )
