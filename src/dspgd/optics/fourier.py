"""The Fourier seam: every transform of a field in dspgd goes through this module.

The far field (:mod:`dspgd.optics.far_field`), the Shack-Hartmann
(:mod:`dspgd.sensors.shack_hartmann`) and the PDI (:mod:`dspgd.sensors.point_diffraction`)
use only these functions; the array and FFT libraries come from :mod:`dspgd.backend`.

* :func:`pupil_field` -- the complex field ``A exp(i phi)`` (complex64), built one way.
* :func:`fft2_padded` -- 2-D FFT of a field zero-padded to ``Q x Q``, zero frequency at
  ``[0, 0]``. *Pruned*: the ``P`` non-zero rows are transformed first (``P`` row FFTs
  instead of ``Q``), then all the columns, 3/4 of the work of a full 2-D FFT at ``Q = 2P``.
  The same DFT as ``scipy.fft.fft2(field, s=(Q, Q))`` up to rounding (~1e-7 relative).
* :func:`ifft2_cropped` -- the inverse, cropped back to the ``P x P`` pupil grid.
* :func:`padded_peak_intensity` -- ``max |FFT|^2`` of padded fields without keeping the
  focal fields (the Strehl metric's path).
* :class:`MatrixFourierTransform` -- a separable DFT ``F = Wy X Wx^T`` onto chosen output
  samples by two matrix products, its matrices built once and cached (as prysm's
  ``fttools.MDFT`` and hcipy's ``MatrixFourierTransform``).
* :func:`plan_transform` -- the planner: FFT or MFT, whichever costs less (as hcipy's
  ``make_fourier_transform``).

Backends of :func:`fft2_padded` (:func:`~dspgd.backend.fft_backend`, ``DSPGD_FFT_BACKEND``):
``"scipy"`` (pocketfft) or ``"pyfftw"`` (FFTW, fixed-shape blocks of :func:`fftw_block`
images, plans by FFTW's heuristic planner; :class:`~dspgd.backend.FFTWBlockPlan`). Both keep a
realization's bits independent of the batch it is in.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

import dspgd.backend as _be
from dspgd.backend import (  # noqa: F401 - re-exported: the seam's public names
    BACKENDS,
    default_workers,
    fft_backend,
    fftw_threads,
    single_thread_blas,
)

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
#: a second core costs ~0.1 ms on the project's VM, as much as the transform of one image
#: saves (measured: the two frames of one SPGD iteration, 630 against 597 us per image on
#: one and two threads; 100 images, 843 against 430 us).
MIN_BLOCKS_PER_THREAD = 8

#: :meth:`MatrixFourierTransform.forward` transforms stacks of small images by one product
#: with ``kron(Wy, Wx)`` when that costs at most this many times the multiplications of the
#: two separable products (measured faster up to a ratio of 5.3, docs/benchmarks.md).
KRON_MAX_FLOP_RATIO = 6.0


def pupil_field(phase: np.ndarray, amplitude: np.ndarray) -> np.ndarray:
    """Complex field ``A exp(i phase)``.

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
    xp.cos(ph, out=field.real)
    xp.sin(ph, out=field.imag)
    field *= amplitude
    return field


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
    w = default_workers() if workers is None else workers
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
    w = default_workers() if workers is None else workers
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
            peak[start : start + CHUNK_IMAGES] = _abs_max(f)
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

    amp = xp.asarray(amplitude)  # float64 A: the products in float64, as in pupil_field

    def fill(images, start, k):
        # cos, sin into a contiguous temporary (numpy's SIMD loops), times A into the
        # strided real and imaginary views: the field's values, in fewer passes than
        # writing cos/sin strided and multiplying the complex buffer (one temporary per
        # call: calls may run on several threads)
        t = xp.empty((k,) + ph.shape[-2:], dtype=np.float32)
        xp.cos(stack[start : start + k], out=t)
        xp.multiply(t, amp, out=images.real)
        xp.sin(stack[start : start + k], out=t)
        xp.multiply(t, amp, out=images.imag)

    square = ph.shape[-2] == p and xp.ndim(amplitude) <= 2
    peak = _fftw_peaks(stack.shape[0], p, size, fill, backend, workers) if square else None
    if peak is None:
        peak = xp.empty(stack.shape[0])
        for start in range(0, stack.shape[0], CHUNK_IMAGES):
            field = pupil_field(stack[start : start + CHUNK_IMAGES], amplitude)
            f = fft2_padded(field, size, workers, "scipy")
            peak[start : start + CHUNK_IMAGES] = _abs_max(f)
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

    def fill(images, start, k):
        images[...] = stack[start : start + k]

    return fill


def _abs_max(f: np.ndarray) -> np.ndarray:
    # over both axes, not a reshape: an FFTW spectrum is a transposed view (no copy)
    return xp.abs(f).max(axis=(-2, -1))


def _fftw_peaks(
    n: int, p: int, q: int, fill, backend: str | None, workers: int | None = None
) -> np.ndarray | None:
    return _fftw_map(n, p, q, fill, _abs_max, backend, np.float64, workers)


def _fftw_map(
    n: int, p: int, q: int, fill, reduce, backend: str | None, dtype=np.int64,
    workers: int | None = None, shape: tuple[int, ...] = (),
):  # fmt: skip
    """``reduce(spectra)`` over ``n`` images through FFTW blocks, ``fill(slots, start, k)``
    writing images ``start .. start + k`` into the plan's input slots (``fill`` may run on
    several threads at once, each with its own slots): ``(n, *shape)`` of ``dtype`` (``shape``
    what ``reduce`` gives per image); None when FFTW is not in use (scipy backend, or an
    image larger than the grid)."""
    if (backend or fft_backend()) != "pyfftw" or p > q:
        return None
    out = xp.empty((n, *shape), dtype=dtype)

    def body(plan, start, k):
        fill(plan.images(k), start, k)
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
    w = default_workers() if workers is None else workers
    u = _be.ifft(f, axis=-2, workers=w, overwrite_x=True)[..., :p, :]  # (..., p, Q)
    return _be.ifft(u, axis=-1, workers=w, overwrite_x=True)[..., :p]


# --- matrix Fourier transform ---------------------------------------------------------------


def dft_matrix(
    n_in: int, n_fft: int, bins: np.ndarray | None = None, scale: float = 1.0
) -> np.ndarray:
    """Rows of the ``n_fft``-point DFT matrix applied to ``n_in`` samples (zero-padded):
    ``W[k, x] = scale * exp(-2 pi i (bins[k] x mod n_fft) / n_fft)``, ``(len(bins), n_in)``
    complex64 (``bins`` default ``0 .. n_fft - 1``). The phase is reduced modulo ``n_fft``
    in integers, so the matrix is exact to complex64 rounding.

    Parameters
    ----------
    n_in : int
        Input samples (before zero padding).
    n_fft : int
        DFT length.
    bins : numpy.ndarray of int, optional
        Frequency bins (rows) to keep (default all, ``0 .. n_fft - 1``).
    scale : float, default 1.0
        Factor on every entry.

    Returns
    -------
    numpy.ndarray, shape (len(bins), n_in), complex64
        The matrix ``W``.
    """
    k = np.arange(n_fft) if bins is None else np.asarray(bins, dtype=np.int64)
    x = np.arange(n_in)
    return (scale * np.exp(-2j * np.pi * (np.outer(k, x) % n_fft) / n_fft)).astype(np.complex64)


class MatrixFourierTransform:
    """Separable discrete Fourier transform ``F = Wy X Wx^T`` by two matrix products.

    Parameters
    ----------
    wy, wx : numpy.ndarray, shapes (Sy, Py) and (Sx, Px), complex64
        The 1-D transform matrices along y and x (e.g. from :func:`dft_matrix`); stored
        once, with the transposes and conjugates the products need.

    Notes
    -----
    The products run per *frame* (the first axis of the input; a frame holds one image
    ``(Py, Px)`` or a stack ``(n, Py, Px)``), each frame one fixed-shape BLAS call, so a
    frame's result does not depend on how many frames are transformed together (batch
    invariance). :meth:`forward` contracts x first (``X Wx^T``, all the frame's rows at once),
    then y: by ``Wy @`` for single images, by one product over the transposed stack for
    stacks of small images (one call per frame instead of one per image). :meth:`adjoint`
    runs the same steps in reverse order with the conjugate matrices.
    """

    def __init__(self, wy: np.ndarray, wx: np.ndarray) -> None:
        self.wy = xp.ascontiguousarray(wy, dtype=np.complex64)
        self.wx = xp.ascontiguousarray(wx, dtype=np.complex64)
        self._wx_t = xp.ascontiguousarray(self.wx.T)  # (Px, Sx)
        self._wy_t = xp.ascontiguousarray(self.wy.T)  # (Py, Sy)
        self._wy_h = xp.ascontiguousarray(self.wy.conj().T)  # (Py, Sy)
        self._wx_c = xp.ascontiguousarray(self.wx.conj())  # (Sx, Px)
        self._kron: np.ndarray | None = None

    @property
    def input_shape(self) -> tuple[int, int]:
        """tuple of (int, int): ``(Py, Px)``, the input image shape."""
        return self.wy.shape[1], self.wx.shape[1]

    @property
    def output_shape(self) -> tuple[int, int]:
        """tuple of (int, int): ``(Sy, Sx)``, the output shape."""
        return self.wy.shape[0], self.wx.shape[0]

    @classmethod
    def padded_fft_bins(
        cls,
        n_in: int,
        n_fft: int,
        rows: np.ndarray | None = None,
        cols: np.ndarray | None = None,
        scale: float = 1.0,
    ) -> MatrixFourierTransform:
        """The bins ``rows`` (y) x ``cols`` (x) of the ``n_fft x n_fft`` zero-padded FFT of an
        ``n_in x n_in`` image, times ``scale``; cached per arguments.

        Parameters
        ----------
        n_in : int
            Image side (before zero padding).
        n_fft : int
            DFT length per axis.
        rows : numpy.ndarray of int, optional
            Frequency bins along y (default all).
        cols : numpy.ndarray of int, optional
            Frequency bins along x (default all).
        scale : float, default 1.0
            Factor on the y matrix ``Wy``. When ``rows`` and ``cols`` are the same bins,
            ``Wx`` is the same matrix and carries it too (the transform is then scaled by
            ``scale**2``); every caller in the package uses 1.

        Returns
        -------
        MatrixFourierTransform
            The transform (shared from the cache).
        """
        key = (n_in, n_fft, _key(rows), _key(cols), float(scale))
        if key not in _MFT_CACHE:
            wy = dft_matrix(n_in, n_fft, rows, scale)
            wx = wy if _key(rows) == _key(cols) else dft_matrix(n_in, n_fft, cols)
            _MFT_CACHE[key] = cls(wy, wx)
        return _MFT_CACHE[key]

    def forward(self, x: np.ndarray, first: str = "x") -> np.ndarray:
        """``Wy X Wx^T`` of a stack of frames.

        Parameters
        ----------
        x : numpy.ndarray, shape (F, Py, Px) or (F, n, Py, Px)
            Frames of single images or of stacks of ``n`` images.
        first : {"x", "y"}, default "x"
            The axis contracted first for single-image frames; the two orders round
            differently (~1e-7 relative), so a caller keeps one.

        Returns
        -------
        numpy.ndarray, shape (F, Sy, Sx) or (F, n, Sy, Sx), complex64
            The transforms.
        """
        py, px = self.input_shape
        sy, sx = self.output_shape
        x = xp.asarray(x, dtype=np.complex64)
        if x.ndim == 3:
            if first == "y":
                return xp.matmul(xp.matmul(self.wy, x), self._wx_t)
            return xp.matmul(self.wy, xp.matmul(x, self._wx_t))
        f, n = x.shape[0], x.shape[1]
        if self.stacked_by_kron:  # one (n, Py Px) @ (Py Px, Sy Sx) product per frame
            return xp.matmul(x.reshape(f, n, py * px), self._kron_t()).reshape(f, n, sy, sx)
        t = xp.matmul(x.reshape(f, n * py, px), self._wx_t)  # (F, n Py, Sx): x bins
        t = t.reshape(f, n, py, sx).transpose(0, 1, 3, 2).reshape(f, n * sx, py)
        out = xp.matmul(t, self._wy_t)  # (F, n Sx, Sy)
        return xp.ascontiguousarray(out.reshape(f, n, sx, sy).transpose(0, 1, 3, 2))

    @property
    def stacked_by_kron(self) -> bool:
        """bool: stacks of images (:meth:`forward` of ``(F, n, Py, Px)``) are transformed by
        one product with the 2-D DFT matrix ``kron(Wy, Wx)`` instead of two separable ones.

        True when the Kronecker product costs at most :data:`KRON_MAX_FLOP_RATIO` times the
        multiplications of the separable pair: it does more arithmetic, but as one
        well-shaped matrix product per frame, without the two transposed copies of the
        separable route (measured for the Shack-Hartmann's spots, one frame, 2-core machine:
        4 x 4 -> 8 x 8 pixels, 812 spots, 548 -> 159 us; 3 x 3 -> 6 x 6, 3228 spots, 1082 ->
        205 us; 8 x 8 -> 16 x 16, 208 spots, flop ratio 5.3, 488 -> 392 us)."""
        py, px = self.input_shape
        sy, sx = self.output_shape
        return py * px * sy * sx <= KRON_MAX_FLOP_RATIO * (py * px * sx + sx * py * sy)

    def _kron_t(self) -> np.ndarray:
        """``kron(Wy, Wx).T`` ``(Py Px, Sy Sx)`` complex64, built once."""
        if self._kron is None:
            k = xp.kron(self.wy.astype(np.complex128), self.wx.astype(np.complex128))
            self._kron = xp.ascontiguousarray(k.T.astype(np.complex64))
        return self._kron

    def adjoint(self, f: np.ndarray) -> np.ndarray:
        """``Wy^H F conj(Wx)``: the adjoint of :meth:`forward` (the inverse up to scale for a
        complete DFT).

        Parameters
        ----------
        f : numpy.ndarray, shape (F, Sy, Sx)
            Single-image frames of spectra.

        Returns
        -------
        numpy.ndarray, shape (F, Py, Px), complex64
            The adjoint transforms.
        """
        return xp.matmul(xp.matmul(self._wy_h, f), self._wx_c)

    def cost(self) -> float:
        """Complex multiply-adds of one forward transform of one image (x first).

        Returns
        -------
        float
            The operation count.
        """
        py, px = self.input_shape
        sy, sx = self.output_shape
        return float(py * px * sx + sy * py * sx)


_MFT_CACHE: dict[tuple, MatrixFourierTransform] = {}


def _key(bins) -> tuple | None:
    return None if bins is None else tuple(int(b) for b in np.asarray(bins).ravel())


# --- planner --------------------------------------------------------------------------------

#: Speed of a BLAS complex multiply-add relative to one FFT "flop" (``5 N log2 N`` per
#: length-``N`` transform), measured at the project's sizes: a Shack-Hartmann spot grid of
#: ``M = 16`` is 2-3x faster by MFT (cost ratio 3.2), ``M = 32`` faster by FFT (ratio 5.1);
#: the PDI's pinhole support is faster by MFT up to ~Q/4 across (ratio 3.2).
MFT_EFFICIENCY = 4.0


@dataclass(frozen=True)
class TransformPlan:
    """What :func:`plan_transform` chose.

    Attributes
    ----------
    method : {"fft", "mft"}
        The cheaper transform.
    fft_cost : float
        Estimated FFT flops.
    mft_cost : float
        Estimated MFT multiply-adds scaled by :data:`MFT_EFFICIENCY`.
    """

    method: str
    fft_cost: float
    mft_cost: float


def fft_cost(n_in: int, n_fft: int) -> float:
    """Flops of the pruned zero-padded 2-D FFT of an ``n_in x n_in`` image to ``n_fft``:
    ``n_in + n_fft`` transforms of length ``n_fft`` at ``5 N log2 N``.

    Parameters
    ----------
    n_in : int
        Image side.
    n_fft : int
        Padded FFT length.

    Returns
    -------
    float
        The flop count.
    """
    return 5.0 * n_fft * math.log2(max(n_fft, 2)) * (n_in + n_fft)


def plan_transform(n_in: int, n_fft: int, n_rows: int, n_cols: int) -> TransformPlan:
    """FFT or MFT for ``n_rows x n_cols`` bins of the ``n_fft``-point padded 2-D DFT of an
    ``n_in x n_in`` image, whichever the cost model says is cheaper (ties go to the FFT).

    Parameters
    ----------
    n_in : int
        Image side.
    n_fft : int
        Padded DFT length per axis.
    n_rows, n_cols : int
        Bins wanted along y and x.

    Returns
    -------
    TransformPlan
        The choice and both cost estimates.
    """
    fc = fft_cost(n_in, n_fft)
    mc = 8.0 * (n_in * n_in * n_cols + n_rows * n_in * n_cols) / MFT_EFFICIENCY
    return TransformPlan("mft" if mc < fc else "fft", fc, mc)
