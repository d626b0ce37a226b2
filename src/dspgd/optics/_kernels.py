"""Compiled mirror kernels: commands to a device pattern in one pass, no allocation.

* :func:`device_pattern_into` -- radian commands checked (finite), clipped into the range,
  converted to device units (``offset + gain * u``) and clipped into the device range: what a
  bench does to a command vector before the mirror gets it, with the numpy expressions'
  arithmetic (``np.clip``, then ``offset + gain * c``, then ``np.clip``), so the same bits.
"""

from __future__ import annotations

import numpy as np

from dspgd._jit import jit


@jit
def device_pattern_into(u, lo, hi, gain, offset, device_lo, device_hi, applied, pattern):
    """Commands ``u`` ``(n,)`` (rad) to the device pattern.

    Writes ``applied`` = ``clip(u, lo, hi)`` and ``pattern`` =
    ``clip(offset + gain * applied, device_lo, device_hi)`` (``lo``, ``hi``, ``gain``,
    ``offset`` ``(n,)``). Returns the number of commands that were outside ``[lo, hi]``, or
    ``-1`` (nothing written) when a command is NaN or infinite.
    """
    n = u.shape[0]
    for i in range(n):
        if not np.isfinite(u[i]):
            return -1
    clipped = 0
    for i in range(n):
        c = u[i]
        if c < lo[i]:
            c = lo[i]
        elif c > hi[i]:
            c = hi[i]
        clipped += c != u[i]
        applied[i] = c
        p = offset[i] + gain[i] * c
        if p < device_lo:
            p = device_lo
        elif p > device_hi:
            p = device_hi
        pattern[i] = p
    return clipped
