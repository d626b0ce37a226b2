"""The array backend: the one place where the array library and the FFT library are chosen.

Everything that transforms a field (:mod:`dspgd.optics.fourier`, and through it the far field,
the Shack-Hartmann and the PDI) takes its array namespace and its FFTs from here:

``xp``
    The array namespace (NumPy). A GPU backend (CuPy) would replace it here and in
    :func:`array_namespace`; the physics code calls ``xp`` functions that CuPy mirrors
    (``matmul``, ``cos``/``sin`` with ``out=``, ``abs``, ``max``, ``take``, ``einsum``).
``fft`` / ``ifft``
    1-D transforms along one axis with scipy.fft's signature (pocketfft, complex64 kept).
:func:`fft_backend`
    Which library does the zero-padded 2-D FFTs of the far field (``DSPGD_FFT_BACKEND``):

    ``"auto"`` (default)
        ``"pyfftw"`` when it is installed (it is a core dependency), else ``"scipy"``.
    ``"pyfftw"``
        FFTW through pyfftw, on fixed-shape blocks of images (:class:`FFTWBlockPlan`), with
        plans made by FFTW's heuristic planner (``FFTW_ESTIMATE``, no wisdom): the same plan
        and the same bits in every process, nothing measured, no file written. About 2.5x
        faster than scipy.fft at 256 x 256 (docs/benchmarks.md).
    ``"scipy"``
        scipy.fft (pocketfft). Plans cached per shape; bit-reproducible from process to
        process. The stored paper reference (tests/test_paper_reference.py) was made with
        it and is checked with it: FFTW's other rounding (~1e-7 of the peak) is amplified
        by the SPGD loops to up to ~1e-2 in the Strehl of one screen over 30 iterations.

BLAS threads are set here too (:class:`single_thread_blas`).
"""

from __future__ import annotations

import contextlib
import functools
import os
import threading

import numpy
import scipy.fft

from dspgd._transpose import transpose_into

#: The array namespace of the physics code (NumPy).
xp = numpy

BACKENDS = ("auto", "scipy", "pyfftw")

#: FFT backend when ``DSPGD_FFT_BACKEND`` is not set.
DEFAULT_FFT_BACKEND = "auto"


def array_namespace(*arrays) -> object:
    """The array namespace for ``arrays`` (NumPy for every input).

    Parameters
    ----------
    *arrays : numpy.ndarray
        The arrays an operation works on.

    Returns
    -------
    module
        ``numpy``.
    """
    return xp


# --- threads --------------------------------------------------------------------------------


_SERIAL = threading.local()


class serial_section:  # noqa: N801 - used as a context manager, like contextlib's
    """Context manager: inside it, on this thread, :func:`default_workers` is 1.

    A realization block that already runs on one of several threads (the plant's blocks of
    rows, :meth:`~dspgd.plant.simulation.SimulatedPlant.measure`) transforms its own images
    on its own thread, so that no call waits on the pool it runs in. Nested uses are fine.
    """

    def __enter__(self) -> serial_section:
        _SERIAL.depth = getattr(_SERIAL, "depth", 0) + 1
        return self

    def __exit__(self, *exc) -> None:
        _SERIAL.depth -= 1


def in_serial_section() -> bool:
    """Whether this thread is inside a :class:`serial_section`.

    Returns
    -------
    bool
        True inside one.
    """
    return getattr(_SERIAL, "depth", 0) > 0


def default_workers() -> int:
    """Threads per FFT call: 1 inside a :class:`serial_section`, else ``DSPGD_FFT_WORKERS`` if
    set, else the number of usable cores."""
    if in_serial_section():
        return 1
    env = os.environ.get("DSPGD_FFT_WORKERS")
    if env:
        return max(1, int(env))
    return _usable_cores()


def call_workers(workers: int | None) -> int:
    """Threads one FFT call may use: 1 inside a :class:`serial_section` whatever was asked,
    else ``workers``, or :func:`default_workers` when it is None.

    Parameters
    ----------
    workers : int or None
        The threads the caller asks for.

    Returns
    -------
    int
        The threads to use.
    """
    return default_workers() if workers is None or in_serial_section() else workers


@functools.cache
def _usable_cores() -> int:
    """The cores this process may run on (found once per process, a hot path asks often;
    a forked child finds them again)."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # pragma: no cover - non-Linux
        return max(1, os.cpu_count() or 1)


if hasattr(os, "register_at_fork"):
    os.register_at_fork(after_in_child=_usable_cores.cache_clear)


def fftw_threads() -> int:
    """Threads per FFTW plan: ``DSPGD_FFTW_THREADS`` if set, else 1.

    Not :func:`default_workers`: FFTW's threads wait for each other at every pass, and when
    other processes share the cores a 2-thread 256 x 256 transform was measured ~80x slower
    than a 1-thread one (0.1 ms -> 8-17 ms on 2 shared cores of an x86_64 machine under
    load, 2026-12), while scipy's workers degrade gracefully."""
    env = os.environ.get("DSPGD_FFTW_THREADS")
    return max(1, int(env)) if env else 1


# --- FFT library choice ---------------------------------------------------------------------


@functools.cache
def _pyfftw_available() -> bool:  # found once: fft_backend() asks at every call
    try:
        import pyfftw  # noqa: F401
    except ImportError:
        return False
    return True


def fft_backend() -> str:
    """The FFT backend in use: ``"scipy"`` or ``"pyfftw"`` (see the module notes).

    Read from ``DSPGD_FFT_BACKEND`` (``auto``, ``scipy`` or ``pyfftw``; default
    :data:`DEFAULT_FFT_BACKEND`) at every call, so a test or a benchmark can switch it;
    ``pyfftw`` asked for but not installed raises."""
    name = os.environ.get("DSPGD_FFT_BACKEND", "").strip().lower() or DEFAULT_FFT_BACKEND
    if name not in BACKENDS:
        raise ValueError(f"DSPGD_FFT_BACKEND={name!r}: expected one of {', '.join(BACKENDS)}")
    if name == "auto":
        return "pyfftw" if _pyfftw_available() else "scipy"
    if name == "pyfftw" and not _pyfftw_available():
        raise ImportError("DSPGD_FFT_BACKEND=pyfftw but pyfftw is not installed")
    return name


def fft(x, n: int | None = None, axis: int = -1, workers: int | None = None, overwrite_x=False):
    """1-D FFT along ``axis``, zero-padded to ``n`` (scipy.fft semantics, complex64 kept).

    Parameters
    ----------
    x : numpy.ndarray
        Input array.
    n : int, optional
        Transform length (zero padding or cropping; default ``x.shape[axis]``).
    axis : int, default -1
        The transformed axis.
    workers : int, optional
        Threads (None: scipy's default).
    overwrite_x : bool, default False
        ``x`` may be destroyed.

    Returns
    -------
    numpy.ndarray, complex
        The transform (complex64 for complex64 input).
    """
    return scipy.fft.fft(x, n=n, axis=axis, workers=workers, overwrite_x=overwrite_x)


def ifft(x, n: int | None = None, axis: int = -1, workers: int | None = None, overwrite_x=False):
    """1-D inverse FFT along ``axis`` (scipy.fft semantics: ``1/n`` normalisation).

    Parameters
    ----------
    x : numpy.ndarray
        Input array.
    n : int, optional
        Transform length (zero padding or cropping; default ``x.shape[axis]``).
    axis : int, default -1
        The transformed axis.
    workers : int, optional
        Threads (None: scipy's default).
    overwrite_x : bool, default False
        ``x`` may be destroyed.

    Returns
    -------
    numpy.ndarray, complex
        The transform (complex64 for complex64 input).
    """
    return scipy.fft.ifft(x, n=n, axis=axis, workers=workers, overwrite_x=overwrite_x)


def fftfreq(n: int, d: float = 1.0):
    """Sample frequencies of an ``n``-point FFT (scipy.fft.fftfreq).

    Parameters
    ----------
    n : int
        Transform length.
    d : float, default 1.0
        Sample spacing.

    Returns
    -------
    numpy.ndarray, shape (n,), float64
        Frequencies in cycles per unit of ``d``, FFT order.
    """
    return scipy.fft.fftfreq(n, d=d)


def fftshift(x, axes=None):
    """Zero frequency to the centre (``numpy.fft.fftshift``).

    Parameters
    ----------
    x : numpy.ndarray
        Input array.
    axes : int or tuple of int, optional
        Axes to shift (default all).

    Returns
    -------
    numpy.ndarray
        The shifted array.
    """
    return xp.fft.fftshift(x, axes=axes)


def ifftshift(x, axes=None):
    """Inverse of :func:`fftshift` (``numpy.fft.ifftshift``).

    Parameters
    ----------
    x : numpy.ndarray
        Input array.
    axes : int or tuple of int, optional
        Axes to shift (default all).

    Returns
    -------
    numpy.ndarray
        The shifted array.
    """
    return xp.fft.ifftshift(x, axes=axes)


# --- FFTW: fixed-shape block plans, planned without timing ---------------------------------


def _estimate_plans(build):
    """Run ``build(flags)`` with FFTW_ESTIMATE and no wisdom in force, so that the plans (and
    the bits of every transform) follow from the shapes alone: the same in every process on
    a machine, however much the process has planned before and whatever other code (HCIPy,
    a user's script) taught FFTW. The process's wisdom is exported first and imported back
    after: other users of FFTW keep theirs."""
    import pyfftw

    saved = pyfftw.export_wisdom()
    pyfftw.forget_wisdom()
    try:
        plans = build(("FFTW_ESTIMATE",))
    finally:
        pyfftw.forget_wisdom()
        pyfftw.import_wisdom(saved)
    return plans


class FFTWBlockPlan:
    """Pruned zero-padded 2-D FFT of ``block`` images ``(P, P)`` -> ``(Q, Q)`` with FFTW.

    Both passes are batches of contiguous 1-D transforms, the layout FFTW's heuristic planner
    does best (a pass along strided columns costs about 3x one along rows):

    1. the ``P`` rows of every image, in the input buffer ``(block, P, Q)`` whose columns
       ``P:`` stay zero, are transformed along x (``P`` length-``Q`` transforms) into the
       first ``P`` rows of the output buffer;
    2. that result is copied transposed (:func:`~dspgd._transpose.transpose_into`, 8 x 8
       tiles) into the middle buffer ``(block, Q, Q)`` (its
       columns ``P:`` stay zero), whose ``Q`` rows are then transformed along y into the
       output buffer.

    The output buffer thus holds the spectrum transposed (``[kx, ky]``); :meth:`execute`
    returns it as a view in the natural orientation (``[ky, kx]``). ``P + Q`` transforms
    instead of ``2 Q``: 3/4 of a full 2-D FFT at ``Q = 2 P``. The zero padding is written
    once (out-of-place c2c plans preserve their input).

    Reproducibility: the plans are made with ``FFTW_ESTIMATE`` and no wisdom
    (:func:`_estimate_plans`), so they depend on nothing but the shapes and the CPU: every
    process gets the same plan and the same bits, nothing is measured, and no wisdom file is
    written. A stack of any length goes through in blocks of this fixed shape, so an image
    sees the same plan and the same arithmetic whatever the stack's length: results are
    batch-invariant (an image gives the same bits alone and at any position of a block,
    tests/test_fourier.py). Measured interleaved on 2 cores of an x86_64 machine, 2026-12
    (P = 128, Q = 256, complex64, one thread; field from the phase, FFT and ``max |F|``):
    0.77-0.89 ms per image, against 0.88-1.10 ms for a measured rows-then-columns plan (the
    Benchmarks page); at one image per block the three buffers (2.5 MB) stay within
    the 2 MB L2 cache of a core, ~10 % less again.

    Parameters
    ----------
    p : int
        Image side ``P``.
    q : int
        Padded FFT side ``Q``.
    block : int
        Images per block.
    threads : int, default 1
        FFTW threads.
    """

    def __init__(self, p: int, q: int, block: int, threads: int = 1) -> None:
        import pyfftw

        self.p, self.q, self.block = p, q, block
        self.input = pyfftw.zeros_aligned((block, p, q), dtype=numpy.complex64)
        mid = pyfftw.zeros_aligned((block, q, q), dtype=numpy.complex64)
        self.output = pyfftw.zeros_aligned((block, q, q), dtype=numpy.complex64)
        src, out = self.input, self.output
        rows = out[:, :p, :]  # the first pass's result lives in the output buffer until the
        # second pass overwrites it: 3 buffers of 0.5 + 1 + 1 MB per image, within L2

        def build(flags):
            first = pyfftw.FFTW(src, rows, axes=(-1,), threads=threads, flags=flags)
            second = pyfftw.FFTW(mid, out, axes=(-1,), threads=threads, flags=flags)
            return first, second

        self._first, self._second = _estimate_plans(build)
        src[:] = 0
        mid[:] = 0
        self._rows = rows  # (block, P, Q): the first pass, copied transposed into mid
        self._mid_left = mid[:, :, :p]
        self._spectrum = self.output.transpose(0, 2, 1)  # (block, Q, Q) as [ky, kx]

    def images(self, k: int) -> numpy.ndarray:
        """The writable image slots of the input buffer.

        Parameters
        ----------
        k : int
            Number of slots (``k <= block``).

        Returns
        -------
        numpy.ndarray, shape (k, P, P), complex64
            A view into the input buffer.
        """
        return self.input[:k, :, : self.p]

    def execute(self) -> numpy.ndarray:
        """Transform the images in the input slots.

        Returns
        -------
        numpy.ndarray, shape (block, Q, Q), complex64
            The spectra, zero frequency at ``[0, 0]``, indexed ``[ky, kx]``: a transposed
            view of the output buffer (slots beyond those written hold stale values).
        """
        self._first.execute()
        transpose_into(self._rows, self._mid_left)
        self._second.execute()
        return self._spectrum


_PLANS = threading.local()  # each thread its own plans: a plan's buffers serve one caller
_PLAN_LOCK = threading.Lock()


def fftw_block_plan(p: int, q: int, block: int, threads: int | None = None) -> FFTWBlockPlan:
    """The calling thread's cached :class:`FFTWBlockPlan` for ``(P, Q, block, threads)``.

    Built once per thread: a plan's buffers can serve one transform at a time, so every
    thread that transforms (dspgd's pool threads, the threads of a Dask worker with several,
    a user's) has its own copy, all with the same plan and the same bits.

    Parameters
    ----------
    p : int
        Image side ``P``.
    q : int
        Padded FFT side ``Q``.
    block : int
        Images per block.
    threads : int, optional
        FFTW threads (default :func:`fftw_threads`).

    Returns
    -------
    FFTWBlockPlan
        The plan.
    """
    t = fftw_threads() if threads is None else threads
    key = (p, q, block, t)
    cache = getattr(_PLANS, "plans", None)
    if cache is None:
        cache = _PLANS.plans = {}
    plan = cache.get(key)
    if plan is None:
        with _PLAN_LOCK:  # FFTW's planner is not thread-safe
            plan = cache[key] = FFTWBlockPlan(p, q, block, t)
    return plan


_POOL: list = []


def thread_pool():
    """The process's thread pool for transforms on several cores (created on first use,
    :func:`default_workers` threads; see :func:`dspgd.optics.fourier.fft._fftw_blocks`).

    Returns
    -------
    concurrent.futures.ThreadPoolExecutor
        The pool.
    """
    if not _POOL or _POOL[0] != os.getpid():  # none yet, or a forked child's copy
        with _PLAN_LOCK:
            if not _POOL or _POOL[0] != os.getpid():
                from concurrent.futures import ThreadPoolExecutor

                pool = ThreadPoolExecutor(max(1, default_workers()), "dspgd-fft")
                _POOL[:] = [os.getpid(), pool]
    return _POOL[1]


# --- BLAS threads ---------------------------------------------------------------------------

_BLAS: list | None = None
_BLAS_DEPTH = [0]
_BLAS_SAVED: list = []  # the thread counts to restore when the outermost use ends
_BLAS_LOCK = threading.Lock()


def _blas_controllers() -> list:
    global _BLAS
    if _BLAS is None:
        try:
            from threadpoolctl import ThreadpoolController
        except ImportError:
            _BLAS = []
        else:
            _BLAS = [c for c in ThreadpoolController().lib_controllers if c.user_api == "blas"]
    return _BLAS


class single_thread_blas(contextlib.ContextDecorator):  # noqa: N801 - a context manager
    """Context manager (or decorator): BLAS runs on one thread inside (no-op without
    ``threadpoolctl``).

    The small stacked products of the mirror and the matrix Fourier transforms are bound by
    memory, not arithmetic; OpenBLAS's threads add nothing there and, when other processes
    load the cores, their spin-waiting makes such a product up to ~100x slower. A threaded
    product also rounds differently, so the package's entry points (``run_loop``, ``build``,
    every study's point, the matrices built once) run inside one, and their numbers do not
    depend on the machine's cores. Every entry sets one thread; uses on several threads at
    once (a plant's realization blocks) share one count under a lock, and the outermost exit
    restores the threads."""

    def __enter__(self) -> single_thread_blas:
        with _BLAS_LOCK:  # the realization blocks of a plant enter it from several threads
            if _BLAS_DEPTH[0] == 0:
                _BLAS_SAVED[:] = [(c, c.num_threads) for c in _blas_controllers()]
            # every entry sets one thread (not only the outermost): a use that stays open on
            # another thread (a baseline policy's controller) must not leave a count that
            # was changed meanwhile
            for c, _ in _BLAS_SAVED:
                if c.num_threads != 1:
                    c.set_num_threads(1)
            _BLAS_DEPTH[0] += 1
        return self

    def __exit__(self, *exc) -> None:
        with _BLAS_LOCK:
            _BLAS_DEPTH[0] -= 1
            if _BLAS_DEPTH[0] == 0:
                for c, n in _BLAS_SAVED:
                    if n != 1:
                        c.set_num_threads(n)
