"""FFTs of the Fourier seam: zero-padded 2-D transforms of pupil fields, their intensities and
peaks, the cropped inverse, and the real transforms of the phase screens.

* :func:`pupil_field` -- the complex field ``A exp(i phi)`` (complex64), built one way.
* :func:`fft2_padded` -- 2-D FFT of a field zero-padded to ``Q x Q``, zero frequency at
  ``[0, 0]``. *Pruned*: the ``P`` non-zero rows are transformed first (``P`` row FFTs
  instead of ``Q``), then all the columns, 3/4 of the work of a full 2-D FFT at ``Q = 2P``.
  The same DFT as ``scipy.fft.fft2(field, s=(Q, Q))`` up to rounding (~1e-7 relative).
* :func:`ifft2_cropped` -- the inverse, cropped back to the ``P x P`` pupil grid.
* :func:`padded_intensity`, :func:`padded_peak_intensity`, :func:`padded_peak_from_phase`,
  :func:`padded_intensity_argmax` -- ``|FFT|^2``, its maximum and the maximum's index without
  keeping the focal fields (the Shack-Hartmann's spots, the Strehl metric's path).
* :func:`rfft`, :func:`irfft`, :func:`rfft2`, :func:`irfft2` -- real transforms (scipy.fft
  semantics) of the turbulence screens.

Backends of :func:`fft2_padded` (:func:`~dspgd.backend.fft_backend`, ``DSPGD_FFT_BACKEND``):
``"scipy"`` (pocketfft) or ``"pyfftw"`` (FFTW, fixed-shape blocks of :func:`fftw_block`
images, plans by FFTW's heuristic planner; :class:`~dspgd.backend.FFTWBlockPlan`). Both keep a
realization's bits independent of the batch it is in.
"""

from __future__ import annotations

import numpy as np
import scipy.fft

import dspgd.backend as _be
from dspgd.backend import call_workers, fft_backend
from dspgd.optics._kernels import abs_peak, field_into

xp = _be.xp

#: Images per scipy.fft call in :func:`fft2_padded`: larger stacks (e.g. the 2 x 81 pokes of
#: 50 realizations of a WFC calibration, 8100 images) are transformed in chunks, so the
#: temporaries stay at ~34 MB instead of gigabytes. Each image is transformed on its own, so
#: the result does not depend on the chunking.
CHUNK_IMAGES = 64

#: Spectrum pixels per FFTW block (:class:`~dspgd.backend.FFTWBlockPlan`; :func:`fftw_block`).
#: A block's shape is fixed by the image size alone, so that every image sees the same plan
#: whatever the stack's length. From ``Q = 128`` up a block is one image: the buffers of a
#: 256 x 256 block (2.5 MB) then stay near a core's L2 cache, and more images per block buy
#: nothing (the transforms are bound by memory, not by per-call overhead). Smaller spectra
#: (the 32 x 32 spots of an 8 x 8 Shack-Hartmann on 128 x 128) go ``128^2 / Q^2`` to a block,
#: so that a block is not one Python call per image.
FFTW_BLOCK_PIXELS = 128 * 128


def fftw_block(q: int) -> int:
    """Images per FFTW block for ``Q x Q`` spectra: ``max(1, FFTW_BLOCK_PIXELS // Q^2)``.

    Parameters
    ----------
    q : int
        Padded FFT side ``Q``.

    Returns
    -------
    int
        Images per block (1 for ``Q >= 128``; 16 for ``Q = 32``).
    """
    return max(1, FFTW_BLOCK_PIXELS // (q * q))


#: A stack is shared among threads only when each gets at least this many FFTW blocks: waking
#: a second core costs about as much as the transform of one image saves, so small stacks stay
#: on one thread (docs/benchmarks.md).
MIN_BLOCKS_PER_THREAD = 8

#: :meth:`MatrixFourierTransform.forward` transforms stacks of small images by one product
#: with ``kron(Wy, Wx)`` when that costs at most this many times the multiplications of the
#: two separable products (measured faster up to a ratio of 5.3, docs/benchmarks.md).


def pupil_field(phase: np.ndarray, amplitude: np.ndarray) -> np.ndarray:
    """Complex field ``A exp(i phase)``.

    Each part is numpy's float32 cosine (or sine) times ``A``, rounded to float32. A real
    float amplitude over the trailing axes of ``phase`` (a pupil ``(P, P)``, lenslet blocks,
    aperture pixels) goes by one interleaved pass (:func:`~dspgd.optics._kernels.field_into`);
    any other (a scalar, a mask, a broadcast) by the complex product: the same values.

    Parameters
    ----------
    phase : numpy.ndarray, shape (..., P, P)
        Phase in rad.
    amplitude : numpy.ndarray, shape broadcastable with ``phase``
        Real field amplitude (e.g. the pupil's, ``(P, P)``).

    Returns
    -------
    numpy.ndarray, shape of ``phase`` broadcast with ``amplitude``, complex64
        The field.
    """
    ph = xp.asarray(phase, dtype=np.float32)
    field = xp.empty(xp.broadcast_shapes(ph.shape, xp.shape(amplitude)), dtype=np.complex64)
    amp = _trailing_amplitude(amplitude, ph.shape)
    if amp is not None and field.shape == ph.shape and ph.size:
        # cos and sin into contiguous temporaries (numpy's SIMD loops: the values of the
        # strided writes below), then A cos + i A sin in one interleaved pass
        flat = ph.reshape(-1, 1, amp.shape[-1])
        c, s = xp.cos(flat), xp.sin(flat)
        field_into(c, s, amp, field.reshape(flat.shape))
        return field
    xp.cos(ph, out=field.real)
    xp.sin(ph, out=field.imag)
    field *= amplitude
    return field


def _trailing_amplitude(amplitude, shape: tuple[int, ...]) -> np.ndarray | None:
    """A real float amplitude that spans the trailing axes of ``shape`` (leading axes of
    length 1 dropped), as ``(1, m)``; None for any other (scalars, masks, broadcasts)."""
    if not isinstance(amplitude, np.ndarray) or amplitude.dtype not in (np.float32, np.float64):
        return None
    lead = 0
    while lead < amplitude.ndim and amplitude.shape[lead] == 1:
        lead += 1
    a = amplitude.reshape(amplitude.shape[lead:])
    if a.ndim == 0 or a.ndim > len(shape) or shape[len(shape) - a.ndim :] != a.shape:
        return None
    return np.ascontiguousarray(a).reshape(1, -1)


# --- FFTs -----------------------------------------------------------------------------------


def _fftw_usable(field: np.ndarray, size: int) -> bool:
    return field.dtype == np.complex64 and field.shape[-2] == field.shape[-1] <= size


def fft2_padded(
    field: np.ndarray, size: int, workers: int | None = None, backend: str | None = None
) -> np.ndarray:
    """2-D FFT of ``field`` (``(..., P, P)``) zero-padded to ``size x size`` over the last axes.

    Pruned (non-zero rows first, then columns); the zero frequency stays at index ``[0, 0]``
    (no shift). complex64 in, complex64 out (complex128 stays complex128 on the scipy
    backend).

    Parameters
    ----------
    field : numpy.ndarray, shape (..., P, P), complex64
        Pupil fields; any leading axes (e.g. ``B``).
    size : int
        Side ``Q`` of the zero-padded FFT grid (>= P).
    workers : int, optional
        FFT threads (None: all usable cores).
    backend : {"scipy", "pyfftw"}, optional
        FFT backend (default :func:`~dspgd.backend.fft_backend`).

    Returns
    -------
    numpy.ndarray, shape (..., Q, Q), complex64
        The spectra, zero frequency at ``[0, 0]``.
    """
    name = backend or fft_backend()
    field = xp.asarray(field)
    if name == "pyfftw" and _fftw_usable(field, size):
        return _fftw_padded(field, size, workers)
    w = call_workers(workers)
    src = field.reshape((-1,) + field.shape[-2:])
    if src.shape[0] <= CHUNK_IMAGES:
        return _scipy_padded(field, size, w)
    out = xp.empty((src.shape[0], size, size), dtype=np.result_type(field.dtype, np.complex64))
    for start in range(0, src.shape[0], CHUNK_IMAGES):
        stop = start + CHUNK_IMAGES
        out[start:stop] = _scipy_padded(src[start:stop], size, w)
    return out.reshape(field.shape[:-2] + (size, size))


def _scipy_padded(field: np.ndarray, size: int, workers: int) -> np.ndarray:
    f = _be.fft(field, n=size, axis=-1, workers=workers)  # (..., P, Q): non-zero rows
    return _be.fft(f, n=size, axis=-2, workers=workers, overwrite_x=True)


def _fftw_padded(field: np.ndarray, q: int, workers: int | None = None) -> np.ndarray:
    p = field.shape[-1]
    src = field.reshape((-1, p, p))
    out = xp.empty((src.shape[0], q, q), dtype=np.complex64)

    def body(plan, start, k):
        plan.images(k)[...] = src[start : start + k]
        out[start : start + k] = plan.execute()[:k]

    _fftw_blocks(src.shape[0], p, q, body, workers)
    return out.reshape(field.shape[:-2] + (q, q))


def _fftw_blocks(n: int, p: int, q: int, body, workers: int | None) -> None:
    """Run ``body(plan, start, k)`` over the FFTW blocks of ``n`` images, on up to
    ``workers`` threads (default :func:`~dspgd.backend.default_workers`: ``DSPGD_FFT_WORKERS``
    or the usable cores; 1 in the workers of ``-j`` and of Dask), each with at least
    :data:`MIN_BLOCKS_PER_THREAD` blocks.

    Each thread takes a contiguous share of the blocks and uses its own plan of the same
    shape (:func:`~dspgd.backend.fftw_block_plan` keeps one per thread): every image goes
    through the same heuristic plan, on one FFTW thread, whichever thread runs it, so the
    bits do not depend on the number of threads nor on the batch, and callers on several
    threads (a Dask worker with several) never share buffers. FFTW and numpy release the GIL
    in their loops; the threads block (never spin) while they wait, so a machine shared with
    other processes slows them down gracefully, unlike FFTW's own threads
    (docs/benchmarks.md)."""
    size = fftw_block(q)
    blocks = range(0, n, size)
    w = call_workers(workers)
    w = max(1, min(w, len(blocks) // MIN_BLOCKS_PER_THREAD))

    def run(share) -> None:
        plan = _be.fftw_block_plan(p, q, size)  # this thread's own buffers
        for start in share:
            body(plan, start, min(size, n - start))

    if w == 1:
        run(blocks)
        return
    shares = [blocks[len(blocks) * t // w : len(blocks) * (t + 1) // w] for t in range(w)]
    futures = [_be.thread_pool().submit(run, share) for share in shares[1:]]
    run(shares[0])
    for f in futures:
        f.result()


def padded_intensity(
    field: np.ndarray, size: int, workers: int | None = None, backend: str | None = None
) -> np.ndarray:
    """``|F|^2`` of the ``size x size`` zero-padded FFT ``F`` of each field ``(..., P, P)``:
    ``(..., Q, Q)`` float32, ``re^2 + im^2`` (the Shack-Hartmann's spot images).

    Bit-identical to ``f = fft2_padded(field); f.real**2 + f.imag**2``; on FFTW the intensity
    is formed from each block's output buffer, so the complex spectra (8 bytes a bin) are
    never copied out.

    Parameters
    ----------
    field : numpy.ndarray, shape (..., P, P), complex64
        Pupil fields; any leading axes (e.g. ``B``).
    size : int
        Side ``Q`` of the zero-padded FFT grid (>= P).
    workers : int, optional
        FFT threads (None: all usable cores).
    backend : {"scipy", "pyfftw"}, optional
        FFT backend (default :func:`~dspgd.backend.fft_backend`).

    Returns
    -------
    numpy.ndarray, shape (..., Q, Q), float32
        The intensities, zero frequency at ``[0, 0]``.
    """
    field = xp.asarray(field)
    lead, p = field.shape[:-2], field.shape[-1]
    stack = field.reshape((-1,) + field.shape[-2:])
    img = None
    if _fftw_usable(stack, size):
        fill = _copy_fill(stack)
        img = _fftw_map(stack.shape[0], p, size, fill, _intensity, backend, np.float32, workers,
                        shape=(size, size))  # fmt: skip
    if img is None:
        img = _intensity(fft2_padded(stack, size, workers, "scipy"))
    return img.reshape(lead + (size, size))


def padded_peak_intensity(
    field: np.ndarray, size: int, workers: int | None = None, backend: str | None = None
) -> np.ndarray:
    """``max |F|^2`` over the ``size x size`` zero-padded FFT ``F`` of each field
    ``(..., P, P)``: shape ``(...)`` float64 (the maximum of ``|F|``, complex64, squared).
    Bit-identical to ``abs(fft2_padded(field)).max() ** 2``; see
    :func:`padded_peak_from_phase` for the fused path from phases.

    Parameters
    ----------
    field : numpy.ndarray, shape (..., P, P), complex64
        Pupil fields; any leading axes (e.g. ``B``).
    size : int
        Side ``Q`` of the zero-padded FFT grid (>= P).
    workers : int, optional
        FFT threads (None: all usable cores).
    backend : {"scipy", "pyfftw"}, optional
        FFT backend (default :func:`~dspgd.backend.fft_backend`).

    Returns
    -------
    numpy.ndarray, shape (...), float64
        The peak intensity of each spectrum.
    """
    field = xp.asarray(field)
    lead, p = field.shape[:-2], field.shape[-1]
    stack = field.reshape((-1,) + field.shape[-2:])
    fill = _copy_fill(stack)
    usable = _fftw_usable(stack, size)
    peak = _fftw_peaks(stack.shape[0], p, size, fill, backend, workers) if usable else None
    if peak is None:
        peak = xp.empty(stack.shape[0])
        for start in range(0, stack.shape[0], CHUNK_IMAGES):
            f = fft2_padded(stack[start : start + CHUNK_IMAGES], size, workers, "scipy")
            peak[start : start + CHUNK_IMAGES] = abs_peak(f)
    return xp.square(peak).reshape(lead)


def padded_peak_from_phase(
    phase: np.ndarray,
    amplitude: np.ndarray,
    size: int,
    workers: int | None = None,
    backend: str | None = None,
) -> np.ndarray:
    """``max |F|^2`` of the ``size x size`` padded FFT of ``amplitude * exp(i phase)``, for
    phases ``(..., P, P)`` (amplitude ``(P, P)``): ``(...)`` float64.

    The same numbers as ``padded_peak_intensity(pupil_field(phase, amplitude), size)``, bit
    for bit, in fewer passes: on the FFTW backend the field is written straight into the
    plan's aligned input buffer, block by block, and the maximum read from its output
    buffer, so no ``(..., P, P)`` field nor ``(..., Q, Q)`` spectrum is ever allocated.

    Parameters
    ----------
    phase : numpy.ndarray, shape (..., P, P)
        Phase in rad; any leading axes (e.g. ``B``).
    amplitude : numpy.ndarray, shape (P, P)
        Real field amplitude.
    size : int
        Side ``Q`` of the zero-padded FFT grid (>= P).
    workers : int, optional
        FFT threads (None: all usable cores).
    backend : {"scipy", "pyfftw"}, optional
        FFT backend (default :func:`~dspgd.backend.fft_backend`).

    Returns
    -------
    numpy.ndarray, shape (...), float64
        The peak intensity of each spectrum.
    """
    ph = xp.asarray(phase, dtype=np.float32)
    lead, p = ph.shape[:-2], ph.shape[-1]
    stack = ph.reshape((-1,) + ph.shape[-2:])

    amp = xp.asarray(amplitude)  # A in its own precision: the products as in pupil_field
    fused = amp.dtype in (np.float32, np.float64) and amp.ndim <= 2
    if fused and amp.shape != ph.shape[-2:]:
        amp = np.broadcast_to(amp, ph.shape[-2:])

    def fill(rows, start, k):
        # cos, sin into contiguous temporaries (numpy's SIMD loops), then A cos + i A sin
        # into the plan's buffer in one interleaved pass (optics._kernels.field_into): the
        # field's values, bit for bit (temporaries per call: calls may run on several
        # threads)
        c = xp.empty((k,) + ph.shape[-2:], dtype=np.float32)
        xp.cos(stack[start : start + k], out=c)
        if fused:
            s = xp.empty_like(c)
            xp.sin(stack[start : start + k], out=s)
            field_into(c, s, amp, rows)
            return
        images = rows[:, :, :p]
        xp.multiply(c, amp, out=images.real)
        xp.sin(stack[start : start + k], out=c)
        xp.multiply(c, amp, out=images.imag)

    square = ph.shape[-2] == p and xp.ndim(amplitude) <= 2
    peak = _fftw_peaks(stack.shape[0], p, size, fill, backend, workers) if square else None
    if peak is None:
        peak = xp.empty(stack.shape[0])
        for start in range(0, stack.shape[0], CHUNK_IMAGES):
            field = pupil_field(stack[start : start + CHUNK_IMAGES], amplitude)
            f = fft2_padded(field, size, workers, "scipy")
            peak[start : start + CHUNK_IMAGES] = abs_peak(f)
    return xp.square(peak).reshape(lead)


def padded_intensity_argmax(
    field: np.ndarray, size: int, workers: int | None = None, backend: str | None = None
) -> np.ndarray:
    """Flat index (``iy * size + ix``) of the maximum of ``|F|^2`` over the ``size x size``
    zero-padded FFT of each field ``(..., P, P)``: ``(...)`` int64 (first maximum on ties).

    The same index as ``argmax(|fft2_padded(field)|^2)`` (the intensity formed the same way,
    ``re^2 + im^2`` in complex64's precision), without keeping the spectra: FFTW blocks, or
    :data:`CHUNK_IMAGES` images at a time on scipy.

    Parameters
    ----------
    field : numpy.ndarray, shape (..., P, P), complex64
        Pupil fields; any leading axes (e.g. ``B``).
    size : int
        Side ``Q`` of the zero-padded FFT grid (>= P).
    workers : int, optional
        FFT threads (None: all usable cores).
    backend : {"scipy", "pyfftw"}, optional
        FFT backend (default :func:`~dspgd.backend.fft_backend`).

    Returns
    -------
    numpy.ndarray, shape (...), int64
        Flat index ``iy * size + ix`` of each maximum (FFT order).
    """
    field = xp.asarray(field)
    lead, p = field.shape[:-2], field.shape[-1]
    stack = field.reshape((-1,) + field.shape[-2:])

    def argmax(f):
        return _intensity(f).reshape(len(f), -1).argmax(axis=-1)

    usable = _fftw_usable(stack, size)
    idx = (
        _fftw_map(stack.shape[0], p, size, _copy_fill(stack), argmax, backend, np.int64, workers)
        if usable
        else None
    )
    if idx is None:
        idx = xp.empty(stack.shape[0], dtype=np.int64)
        for start in range(0, stack.shape[0], CHUNK_IMAGES):
            f = fft2_padded(stack[start : start + CHUNK_IMAGES], size, workers, "scipy")
            idx[start : start + CHUNK_IMAGES] = argmax(f)
    return idx.reshape(lead)


def _intensity(f: np.ndarray) -> np.ndarray:
    """``re^2 + im^2`` of spectra (complex64 -> float32): every intensity of this module."""
    img = xp.square(f.real)
    img += xp.square(f.imag)
    return img


def _copy_fill(stack: np.ndarray):
    """The ``fill`` of :func:`_fftw_map` that copies images of ``stack`` ``(n, P, P)``."""

    def fill(rows, start, k):
        rows[:, :, : stack.shape[-1]] = stack[start : start + k]

    return fill


def _fftw_peaks(
    n: int, p: int, q: int, fill, backend: str | None, workers: int | None = None
) -> np.ndarray | None:
    return _fftw_map(n, p, q, fill, abs_peak, backend, np.float64, workers)


def _fftw_map(
    n: int, p: int, q: int, fill, reduce, backend: str | None, dtype=np.int64,
    workers: int | None = None, shape: tuple[int, ...] = (),
):  # fmt: skip
    """``reduce(spectra)`` over ``n`` images through FFTW blocks, ``fill(rows, start, k)``
    writing images ``start .. start + k`` into the first ``P`` columns of the plan's input
    buffer ``rows`` ``(k, P, Q)`` (C-contiguous; ``fill`` may run on several threads at
    once, each with its own buffer): ``(n, *shape)`` of ``dtype`` (``shape``
    what ``reduce`` gives per image); None when FFTW is not in use (scipy backend, or an
    image larger than the grid)."""
    if (backend or fft_backend()) != "pyfftw" or p > q:
        return None
    out = xp.empty((n, *shape), dtype=dtype)

    def body(plan, start, k):
        fill(plan.input[:k], start, k)
        out[start : start + k] = reduce(plan.execute()[:k])

    _fftw_blocks(n, p, q, body, workers)
    return out


def ifft2_cropped(f: np.ndarray, p: int, workers: int | None = None) -> np.ndarray:
    """Inverse 2-D FFT of ``(..., Q, Q)`` spectra, cropped to the first ``p x p`` samples
    (the pupil grid of :func:`fft2_padded`): ``(..., p, p)``, ``1/Q^2`` normalised. The
    column transforms run first and only the ``p`` kept rows go through the row transforms.
    ``f`` is overwritten.

    Parameters
    ----------
    f : numpy.ndarray, shape (..., Q, Q), complex
        Spectra in FFT order (overwritten).
    p : int
        Side of the kept pupil grid.
    workers : int, optional
        FFT threads (None: all usable cores).

    Returns
    -------
    numpy.ndarray, shape (..., p, p), complex
        The cropped inverse transforms.
    """
    w = call_workers(workers)
    u = _be.ifft(f, axis=-2, workers=w, overwrite_x=True)[..., :p, :]  # (..., p, Q)
    return _be.ifft(u, axis=-1, workers=w, overwrite_x=True)[..., :p]


# --- real transforms (turbulence screens) ---------------------------------------------------


def rfft(x: np.ndarray, axis: int = -1) -> np.ndarray:
    """1-D FFT of real input along ``axis``, the ``n // 2 + 1`` non-negative frequencies
    (``scipy.fft.rfft``; float32 in, complex64 out).

    Parameters
    ----------
    x : numpy.ndarray
        Real input.
    axis : int, default -1
        The transformed axis.

    Returns
    -------
    numpy.ndarray, complex
        The half spectrum.
    """
    return scipy.fft.rfft(x, axis=axis)


def irfft(x: np.ndarray, n: int | None = None, axis: int = -1) -> np.ndarray:
    """Inverse of :func:`rfft`: ``n`` real samples along ``axis`` (``scipy.fft.irfft``,
    ``1/n`` normalised).

    Parameters
    ----------
    x : numpy.ndarray
        Half spectrum.
    n : int, optional
        Output length (default ``2 (m - 1)``).
    axis : int, default -1
        The transformed axis.

    Returns
    -------
    numpy.ndarray, real
        The inverse transform.
    """
    return scipy.fft.irfft(x, n=n, axis=axis)


def rfft2(x: np.ndarray) -> np.ndarray:
    """2-D FFT of real input over the last two axes, half spectrum along the last
    (``scipy.fft.rfft2``; float32 in, complex64 out).

    Parameters
    ----------
    x : numpy.ndarray, shape (..., N, M)
        Real input.

    Returns
    -------
    numpy.ndarray, shape (..., N, M // 2 + 1), complex
        The half spectrum.
    """
    return scipy.fft.rfft2(x)


def irfft2(x: np.ndarray, s: tuple[int, int], overwrite_x: bool = False) -> np.ndarray:
    """Inverse of :func:`rfft2` to real ``s`` samples over the last two axes
    (``scipy.fft.irfft2``, ``1 / (N M)`` normalised).

    Parameters
    ----------
    x : numpy.ndarray, shape (..., N, M // 2 + 1)
        Half spectrum.
    s : tuple of (int, int)
        Output shape ``(N, M)``.
    overwrite_x : bool, default False
        ``x`` may be destroyed.

    Returns
    -------
    numpy.ndarray, shape (..., N, M), real
        The inverse transform.
    """
    return scipy.fft.irfft2(x, s=s, overwrite_x=overwrite_x)
