"""The array backend: the one place where the array library and the FFT library are chosen.

Everything that transforms a field (:mod:`dspgd.optics.fourier`, and through it the far field,
the Shack-Hartmann and the PDI) takes its array namespace and its FFTs from here:

``xp``
    The array namespace (NumPy today). A GPU backend (issue #16, CuPy) replaces it here and in
    :func:`array_namespace`; the physics code calls ``xp`` functions that CuPy mirrors
    (``matmul``, ``cos``/``sin`` with ``out=``, ``abs``, ``max``, ``take``, ``einsum``).
``fft`` / ``ifft``
    1-D transforms along one axis with scipy.fft's signature (pocketfft, complex64 kept).
:func:`fft_backend`
    Which library does the zero-padded 2-D FFTs of the far field (``DSPGD_FFT_BACKEND``):

    ``"scipy"`` (default)
        scipy.fft (pocketfft). Plans cached per shape; bit-reproducible from process to
        process; about 2x slower than FFTW at 256 x 256 (docs/benchmarks.md). It stays the
        default because the stored paper reference was made with it: FFTW's other rounding
        (~1e-7) is amplified by the SPGD loops to up to 1e-2 in Strehl over 30 iterations.
    ``"pyfftw"``
        FFTW through pyfftw, on fixed-shape blocks of images (:class:`FFTWBlockPlan`), with
        plans measured once per machine and kept as FFTW *wisdom* in a file
        (:func:`wisdom_path`): every later process (and every Dask worker) plans from the
        same wisdom, so it gets the same plan and the same bits.
    ``"auto"``
        ``"pyfftw"`` when it is installed, else ``"scipy"``.

BLAS threads are set here too (:class:`single_thread_blas`).
"""

from __future__ import annotations

import contextlib
import os
import tempfile
from pathlib import Path

import numpy
import scipy.fft

#: The array namespace of the physics code (NumPy).
xp = numpy

BACKENDS = ("auto", "scipy", "pyfftw")

#: FFT backend when ``DSPGD_FFT_BACKEND`` is not set.
DEFAULT_FFT_BACKEND = "scipy"


def array_namespace(*arrays) -> object:
    """The array namespace for ``arrays`` (NumPy for every input today).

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


def default_workers() -> int:
    """Threads per FFT call: ``DSPGD_FFT_WORKERS`` if set, else the number of usable cores."""
    env = os.environ.get("DSPGD_FFT_WORKERS")
    if env:
        return max(1, int(env))
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # pragma: no cover - non-Linux
        return max(1, os.cpu_count() or 1)


def fftw_threads() -> int:
    """Threads per FFTW plan: ``DSPGD_FFTW_THREADS`` if set, else 1.

    Not :func:`default_workers`: FFTW's threads wait for each other at every pass, and when
    other processes share the cores a 2-thread 256 x 256 transform was measured ~80x slower
    than a 1-thread one (0.1 ms -> 8-17 ms on the project's 2-core machine under load),
    while scipy's workers degrade gracefully."""
    env = os.environ.get("DSPGD_FFTW_THREADS")
    return max(1, int(env)) if env else 1


# --- FFT library choice ---------------------------------------------------------------------


def _pyfftw_available() -> bool:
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


# --- FFTW: fixed-shape block plans from shared wisdom ---------------------------------------


def wisdom_path() -> Path:
    """File holding this machine's FFTW wisdom: ``DSPGD_FFTW_WISDOM`` if set, else
    ``$XDG_CACHE_HOME/dspgd/fftw-wisdom`` (``~/.cache/dspgd/fftw-wisdom``).

    Point ``DSPGD_FFTW_WISDOM`` at one shared file to give several machines the same plans."""
    env = os.environ.get("DSPGD_FFTW_WISDOM")
    if env:
        return Path(env)
    cache = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(cache) / "dspgd" / "fftw-wisdom"


_WISDOM_LOADED: list[Path] = []


@contextlib.contextmanager
def _wisdom_lock(path: Path):
    """Exclusive lock on ``path``'s lock file (one process plans at a time)."""
    import fcntl

    path.parent.mkdir(parents=True, exist_ok=True)
    with open(str(path) + ".lock", "a") as fh:
        fcntl.flock(fh, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(fh, fcntl.LOCK_UN)


def _read_wisdom(path: Path) -> tuple[bytes, ...] | None:
    try:
        parts = path.read_bytes().split(b"\n--dspgd-wisdom--\n")
    except OSError:
        return None
    return tuple(parts) if len(parts) == 3 else None


def _plan_with_wisdom(build):
    """Run ``build(flags)`` under the machine's wisdom: import it, plan (measuring only what
    the wisdom does not know), export the enlarged wisdom atomically, all under a file lock
    so that concurrent processes never measure the same shape twice."""
    import pyfftw

    path = wisdom_path()
    with _wisdom_lock(path):
        stored = _read_wisdom(path)
        if stored is not None:
            pyfftw.import_wisdom(stored)
        plans = build(("FFTW_MEASURE",))
        new = pyfftw.export_wisdom()
        if new != stored:
            fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=".wisdom-")
            with os.fdopen(fd, "wb") as fh:
                fh.write(b"\n--dspgd-wisdom--\n".join(new))
            os.replace(tmp, path)
    return plans


class FFTWBlockPlan:
    """Pruned zero-padded 2-D FFT of ``block`` images ``(P, P)`` -> ``(Q, Q)`` with FFTW.

    Three aligned ``(block, Q, Q)`` complex64 buffers and two out-of-place plans: the ``P``
    non-zero rows of every image along x (``input -> middle``), then all the columns along y
    (``middle -> output``). The zero padding is written once: nothing ever writes the
    input's columns ``P:`` or the middle's rows ``P:`` (out-of-place c2c plans preserve
    their input), so a block costs no zeroing pass. A stack of any length goes through in
    blocks of this fixed shape, so an image sees the same plan and the same arithmetic
    whatever the stack's length: results are batch-invariant (measured: an image gives the
    same bits at every position of a block, and alone, tests/test_fourier.py). Plans come
    from the machine's wisdom (:func:`_plan_with_wisdom`), so they are the same in every
    process.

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
        shape = (block, q, q)
        self.input = pyfftw.zeros_aligned(shape, dtype=numpy.complex64)
        self._middle = pyfftw.zeros_aligned(shape, dtype=numpy.complex64)
        self.output = pyfftw.zeros_aligned(shape, dtype=numpy.complex64)
        src, mid, out = self.input, self._middle, self.output

        def build(flags):
            rows = pyfftw.FFTW(src[:, :p], mid[:, :p], axes=(-1,), threads=threads, flags=flags)
            cols = pyfftw.FFTW(mid, out, axes=(-2,), threads=threads, flags=flags)
            return rows, cols

        self._rows, self._cols = _plan_with_wisdom(build)
        src[:] = 0  # planning with FFTW_MEASURE scribbles on the buffers
        mid[:] = 0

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
        return self.input[:k, : self.p, : self.p]

    def execute(self) -> numpy.ndarray:
        """Transform the images in the input slots.

        Returns
        -------
        numpy.ndarray, shape (block, Q, Q), complex64
            The output buffer (slots beyond those written hold stale values).
        """
        self._rows.execute()
        self._cols.execute()
        return self.output


_FFTW_PLANS: dict[tuple[int, int, int, int], FFTWBlockPlan | None] = {}


def fftw_block_plan(p: int, q: int, block: int, threads: int | None = None):
    """The cached :class:`FFTWBlockPlan` for ``(P, Q, block, threads)`` (built once per
    process).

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
    FFTWBlockPlan or None
        None when the wisdom file cannot be read and written (the caller then uses
        scipy.fft: plans measured in one process only would not be bit-reproducible).
    """
    t = fftw_threads() if threads is None else threads
    key = (p, q, block, t)
    if key not in _FFTW_PLANS:
        try:
            _FFTW_PLANS[key] = FFTWBlockPlan(p, q, block, t)
        except OSError:
            _FFTW_PLANS[key] = None
    return _FFTW_PLANS[key]


# --- BLAS threads ---------------------------------------------------------------------------

_BLAS: list | None = None
_BLAS_DEPTH = [0]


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


class single_thread_blas:  # noqa: N801 - used as a context manager, like contextlib's
    """Context manager: BLAS runs on one thread inside (no-op without ``threadpoolctl``).

    The small stacked products of the mirror and the matrix Fourier transforms are bound by
    memory, not arithmetic; OpenBLAS's threads add nothing there and, when other processes
    load the cores, their spin-waiting makes such a product up to ~100x slower. Nested uses
    set the threads once."""

    def __enter__(self) -> single_thread_blas:
        if _BLAS_DEPTH[0] == 0:
            self._saved = [(c, c.num_threads) for c in _blas_controllers()]
            for c, n in self._saved:
                if n != 1:
                    c.set_num_threads(1)
        _BLAS_DEPTH[0] += 1
        return self

    def __exit__(self, *exc) -> None:
        _BLAS_DEPTH[0] -= 1
        if _BLAS_DEPTH[0] == 0:
            for c, n in self._saved:
                if n != 1:
                    c.set_num_threads(n)
