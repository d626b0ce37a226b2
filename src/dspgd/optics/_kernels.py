"""Compiled optics kernels: one pass each, into the caller's buffers.

* :func:`field_into` -- the complex field ``A cos(phi) + i A sin(phi)`` written into an
  FFT input buffer from the cosines and sines (numpy's, so the same bits), with the
  products of :func:`~dspgd.optics.fourier.pupil_field` (``A`` in its own precision, the
  product rounded to float32): one interleaved pass instead of two strided ones.
* :func:`abs_peak` -- the maximum of ``|F|`` over each spectrum, numpy's value
  (``np.abs(F).max()``) bit for bit: one compiled pass finds the few elements within
  ``2^-16`` of the largest ``|F|^2``, and numpy's ``abs`` is taken of those alone (the one
  kernel here that allocates: a few small arrays per call).
* :func:`subharmonic_sum_into` -- the subharmonics of a phase screen on a grid,
  ``sum Re(g exp(2 pi i fx u))`` over the levels and frequencies, accumulated per pixel in
  the numpy reference's order (one multiply, then one add or subtract, per term), so the
  same bits, in one pass instead of eighteen.
* :func:`window_columns_into` -- a window of ``P`` consecutive columns (modulo the strip's
  length) of each realization's strip, each realization from a column of its own: the
  frozen-flow frame of realizations at different frames, copied in one pass.
* :func:`subtract_modes_into` -- ``screens -= float32(c_k * mode_k)`` for every mode ``k`` in
  turn, the numpy expression's roundings in its order, in one pass.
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


#: Candidate elements kept per spectrum by :func:`abs_peak` (more: numpy's pass instead).
PEAK_CANDIDATES = 8
#: Relative margin below the largest float32 ``re^2 + im^2`` within which an element is a
#: candidate for numpy's maximum of ``|F|``: numpy's ``abs`` of complex64 is within ~3 ulp
#: (2e-7 relative) of the modulus, and float32 ``re^2 + im^2`` within 2.4e-7 of the square,
#: so an element further below than ``2^-16`` (1.5e-5) cannot hold numpy's maximum.
PEAK_MARGIN = 2.0**-16
# |F|^2 range (float32) in which the squares lose nothing that matters to the margin; a
# spectrum whose largest square is outside it (tiny, huge, inf, NaN) goes to numpy's pass
_PEAK_LOW, _PEAK_HIGH = 2.0**-100, 2.0**100


@jit
def _peak_candidates(spectra, candidates, counts):
    k, a, b = spectra.shape
    c = candidates.shape[1]
    row = np.empty(b, np.float32)
    bits = row.view(np.int32)  # the order of non-negative floats is their bits' order
    row_max = np.empty(a, np.int32)
    peak = np.empty(1, np.int32)
    peak_value = peak.view(np.float32)
    for i in range(k):
        m = np.int32(0)
        for y in range(a):
            for x in range(b):
                v = spectra[i, y, x]
                row[x] = v.real * v.real + v.imag * v.imag
            r = np.int32(0)
            for x in range(b):
                t = bits[x] & np.int32(0x7FFFFFFF)  # a NaN's bits lie above inf's
                r = t if t > r else r
            row_max[y] = r
            m = r if r > m else m
        peak[0] = m
        top = np.float64(peak_value[0])
        if not (_PEAK_LOW <= top <= _PEAK_HIGH):  # also NaN
            counts[i] = -1
            continue
        threshold = np.float32(top * (1.0 - PEAK_MARGIN))
        peak_value[0] = threshold
        floor = peak[0]
        n = 0
        for y in range(a):
            if row_max[y] < floor:
                continue
            for x in range(b):
                v = spectra[i, y, x]
                if v.real * v.real + v.imag * v.imag >= threshold:
                    if n < c:
                        candidates[i, n] = v
                    n += 1
        counts[i] = n if n <= c else -1


def abs_peak_numpy(spectra: np.ndarray) -> np.ndarray:
    """``np.abs(spectra).max(axis=(-2, -1))``: the reference of :func:`abs_peak`."""
    return np.abs(spectra).max(axis=(-2, -1))


def _abs_peak_compiled(spectra: np.ndarray) -> np.ndarray:
    flat = spectra if spectra.flags.c_contiguous else np.swapaxes(spectra, -1, -2)
    if not flat.flags.c_contiguous or flat.dtype != np.complex64:
        return abs_peak_numpy(spectra)
    k = flat.shape[0]
    candidates = np.zeros((k, PEAK_CANDIDATES), np.complex64)
    counts = np.empty(k, np.int64)
    _peak_candidates(flat, candidates, counts)
    out = np.abs(candidates).max(axis=1)  # numpy's |F| of the candidates; 0 in empty slots
    if counts.min() < 0:
        for i in np.flatnonzero(counts < 0):
            out[i] = np.abs(flat[i]).max()
    return out


def abs_peak(spectra: np.ndarray) -> np.ndarray:
    """The largest ``|F|`` of each spectrum: ``np.abs(spectra).max(axis=(-2, -1))``, bit
    for bit.

    The compiled pass forms float32 ``re^2 + im^2`` row by row (the maximum through the
    floats' bits, so that it vectorises), then gathers the elements within
    :data:`PEAK_MARGIN` of the largest; numpy's ``abs`` of those gives the maximum, the
    same element-wise ``abs`` as over the whole spectrum. A spectrum whose largest square
    is outside ``[2^-100, 2^100]`` (or NaN), or with more than :data:`PEAK_CANDIDATES`
    candidates (a flat spectrum), is reduced by numpy's pass.

    Parameters
    ----------
    spectra : numpy.ndarray, shape (k, Q, Q), complex64
        Spectra, C-contiguous or a transposed view of a C-contiguous buffer (any other
        layout or dtype: numpy's pass).

    Returns
    -------
    numpy.ndarray, shape (k,), float32
        The maximum of ``|F|`` of each spectrum.
    """
    return _ABS_PEAK(spectra)


_ABS_PEAK = pick(_abs_peak_compiled, abs_peak_numpy)


@jit
def _subharmonic_sum_compiled(gr, gi, exr, exi, out):
    nb, levels, nk, nv = gr.shape
    nu = exr.shape[3]
    for b in range(nb):
        bx = b if exr.shape[0] > 1 else 0
        for y in range(nv):
            row = out[b, y]
            for x in range(nu):
                row[x] = 0.0
            for lev in range(levels):
                for kx in range(nk):
                    a = gr[b, lev, kx, y]
                    c = gi[b, lev, kx, y]
                    er = exr[bx, lev, kx]
                    ei = exi[bx, lev, kx]
                    for x in range(nu):
                        row[x] = row[x] + a * er[x]
                    for x in range(nu):
                        row[x] = row[x] - c * ei[x]


def _subharmonic_sum_numpy(gr, gi, exr, exi, out):
    out[...] = 0.0
    for lev in range(gr.shape[1]):
        for kx in range(gr.shape[2]):
            out += gr[:, lev, kx, :, None] * exr[:, lev, kx, None, :]
            out -= gi[:, lev, kx, :, None] * exi[:, lev, kx, None, :]


def subharmonic_sum_into(
    gr: np.ndarray, gi: np.ndarray, exr: np.ndarray, exi: np.ndarray, out: np.ndarray
) -> None:
    """``out[b, v, u] = sum over (level, kx) of gr[b, level, kx, v] exr[b, level, kx, u] -
    gi[b, level, kx, v] exi[b, level, kx, u]``, term after term from 0 (levels outer,
    ``kx`` inner; each product rounded, then added or subtracted): the bits of the numpy
    expression ``out += gr[..., None] * exr; out -= gi[..., None] * exi`` on both paths.

    Parameters
    ----------
    gr, gi : numpy.ndarray, shape (B, L, K, V), float64
        Real and imaginary parts of the coefficients summed over ``ky`` on the rows.
    exr, exi : numpy.ndarray, shape (B, L, K, U) or (1, L, K, U), float64
        Real and imaginary parts of ``exp(2 pi i fx u)`` on the columns of each realization
        (one set for all with a first axis of 1).
    out : numpy.ndarray, shape (B, V, U), float64
        Overwritten with the sum.
    """
    _SUBHARMONIC_SUM(gr, gi, exr, exi, out)


_SUBHARMONIC_SUM = pick(_subharmonic_sum_compiled, _subharmonic_sum_numpy)


@jit
def _window_columns_compiled(strips, rows, starts, out):
    n, p, w = out.shape
    length = strips.shape[2]
    for r in range(n):
        src = strips[rows[r]]
        start = starts[r] % length
        first = min(w, length - start)  # the columns before the strip wraps around
        for y in range(p):
            line = src[y]
            dst = out[r, y]
            for x in range(first):
                dst[x] = line[start + x]
            for x in range(first, w):
                dst[x] = line[start + x - length]


def _window_columns_numpy(strips, rows, starts, out):
    w = out.shape[2]
    index = (starts[:, None] + np.arange(w)) % strips.shape[2]
    out[...] = np.take_along_axis(strips[rows], index[:, None, :], axis=-1)


def window_columns_into(
    strips: np.ndarray, rows: np.ndarray, starts: np.ndarray, out: np.ndarray
) -> None:
    """``out[r, y, x] = strips[rows[r], y, (starts[r] + x) % L]``: a copy, the same values on
    both paths.

    Parameters
    ----------
    strips : numpy.ndarray, shape (B, P, L)
        The strips (any real dtype; ``out``'s dtype is kept).
    rows : numpy.ndarray, shape (R,), int64
        The strip of each output row.
    starts : numpy.ndarray, shape (R,), int64
        The first column of each window (any integer: taken modulo ``L``).
    out : numpy.ndarray, shape (R, P, W)
        Overwritten with the windows.
    """
    _WINDOW_COLUMNS(strips, rows, starts, out)


_WINDOW_COLUMNS = pick(_window_columns_compiled, _window_columns_numpy)


@jit
def _subtract_modes_compiled(screens, coefficients, modes):
    nb, p, q = screens.shape
    nk = modes.shape[0]
    for b in range(nb):
        for k in range(nk):
            c = coefficients[b, k]
            for y in range(p):
                row = screens[b, y]
                mode = modes[k, y]
                for x in range(q):
                    row[x] = row[x] - np.float32(c * mode[x])


def _subtract_modes_numpy(screens, coefficients, modes):
    for k in range(modes.shape[0]):
        screens -= (coefficients[:, k, None, None] * modes[k]).astype(np.float32)


def subtract_modes_into(screens: np.ndarray, coefficients: np.ndarray, modes: np.ndarray) -> None:
    """``screens -= (coefficients[:, k, None, None] * modes[k]).astype(float32)`` for
    ``k = 0, 1, ...`` in turn, in place: the product in float64, rounded to float32, then
    subtracted in float32, as numpy does (the same bits on both paths).

    Parameters
    ----------
    screens : numpy.ndarray, shape (B, P, Q), float32
        Modified in place.
    coefficients : numpy.ndarray, shape (B, K), float64
        The coefficient of each mode in each screen.
    modes : numpy.ndarray, shape (K, P, Q), float64
        The modes on the grid.
    """
    _SUBTRACT_MODES(screens, coefficients, modes)


_SUBTRACT_MODES = pick(_subtract_modes_compiled, _subtract_modes_numpy)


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
