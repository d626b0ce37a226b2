"""Compiled optics kernels: one pass each, into the caller's buffers, no allocation.

* :func:`field_into` -- the complex field ``A cos(phi) + i A sin(phi)`` written into an
  FFT input buffer from the cosines and sines (numpy's, so the same bits), with the
  products of :func:`~dspgd.optics.fourier.pupil_field` (``A`` in its own precision, the
  product rounded to float32): one interleaved pass instead of two strided ones.
* :func:`device_pattern_into` -- radian commands checked (finite), clipped into the range,
  converted to device units (``offset + gain * u``) and clipped into the device range: what a
  bench does to a command vector before the mirror gets it, with the numpy expressions'
  arithmetic (``np.clip``, then ``offset + gain * c``, then ``np.clip``), so the same bits.
"""

from __future__ import annotations

import numpy as np

from dspgd._jit import jit, pick


@jit
def _field_into_compiled(cos_phase, sin_phase, amplitude, out):
    k, p, q = cos_phase.shape
    for i in range(k):
        for y in range(p):
            for x in range(q):
                a = amplitude[y, x]
                out[i, y, x] = complex(cos_phase[i, y, x] * a, sin_phase[i, y, x] * a)


def _field_into_numpy(cos_phase, sin_phase, amplitude, out):
    images = out[..., : cos_phase.shape[-1]]
    np.multiply(cos_phase, amplitude, out=images.real)
    np.multiply(sin_phase, amplitude, out=images.imag)


def field_into(
    cos_phase: np.ndarray, sin_phase: np.ndarray, amplitude: np.ndarray, out: np.ndarray
) -> None:
    """Write ``amplitude * (cos_phase + i sin_phase)`` into the first ``P`` columns of ``out``.

    Each part is the product of a float32 cosine (or sine) and the amplitude, computed in
    the amplitude's precision and rounded to float32, as numpy's
    ``np.multiply(cos_phase, amplitude, out=out.real)`` does: the same bits on both paths.

    Parameters
    ----------
    cos_phase, sin_phase : numpy.ndarray, shape (k, P, P), float32
        ``cos(phi)`` and ``sin(phi)`` of ``k`` phase maps.
    amplitude : numpy.ndarray, shape (P, P), float32 or float64
        Real field amplitude.
    out : numpy.ndarray, shape (k, P, Q), complex64, Q >= P
        The field's buffer, e.g. an FFT input buffer whose columns ``P:`` hold the zero
        padding (left as they are); its first ``P`` columns are overwritten. A C-contiguous
        buffer is written at full speed (any strides work).
    """
    _FIELD_INTO(cos_phase, sin_phase, amplitude, out)


_FIELD_INTO = pick(_field_into_compiled, _field_into_numpy)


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
