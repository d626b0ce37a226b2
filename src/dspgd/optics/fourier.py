"""FFT helpers shared by the far field and the sensors (single precision kept).

Backends (:func:`fft_backend`, environment variable ``DSPGD_FFT_BACKEND``):

``"scipy"`` (default)
    scipy.fft (pocketfft). It keeps complex64 in single precision and caches its plans, so a
    repeated transform of the same shape costs one FFT; results are bit-reproducible from
    run to run and process to process (what seeded studies and Dask sweeps rely on).
``"pyfftw"``
    FFTW through pyfftw (optional, ``pip install dspgd[bench]``): plans measured once per
    shape (``FFTW_MEASURE``) and applied one realization at a time, so a realization's result
    does not depend on the batch it is in. FFTW picks its plan by timing it, so the last bits
    of a result may differ from one process to the next (~1e-7 relative; measured: 1 run in 4
    gave other bits), which is why it is opt-in. About 2x faster per transform than scipy.fft
    on this project's machine (docs/benchmarks.md).
``"auto"``
    ``"pyfftw"`` when it is installed, else ``"scipy"``.

``workers`` follows scipy's convention (threads per call); the default comes from
:func:`default_workers`. FFTW plans use :func:`fftw_threads` (1 unless
``DSPGD_FFTW_THREADS`` is set).

Zero-padded 2-D transforms (:func:`fft2_padded`) are *pruned*: the ``P`` non-zero rows of the
``Q x Q`` padded field are transformed first (``P`` row FFTs instead of ``Q``), then all the
columns, 3/4 of the work of a full 2-D FFT at ``Q = 2P``. The result is the same DFT (it
differs from ``scipy.fft.fft2(field, s=(Q, Q))`` only by rounding, ~1e-7 relative).

All array code here takes and returns NumPy arrays; :mod:`dspgd.optics.far_field` and the
sensors reach the transforms only through this module, which is the seam where a GPU array
library would plug in (docs/design.md, "Array backend").
"""

from __future__ import annotations

import os

import numpy as np
import scipy.fft

BACKENDS = ("auto", "scipy", "pyfftw")


def default_workers() -> int:
    """Threads per FFT call: ``DSPGD_FFT_WORKERS`` if set, else the number of usable cores."""
    env = os.environ.get("DSPGD_FFT_WORKERS")
    if env:
        return max(1, int(env))
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # pragma: no cover - non-Linux
        return max(1, os.cpu_count() or 1)


def _pyfftw_available() -> bool:
    try:
        import pyfftw  # noqa: F401
    except ImportError:
        return False
    return True


def fft_backend() -> str:
    """The FFT backend in use: ``"scipy"`` or ``"pyfftw"`` (see the module notes).

    Read from ``DSPGD_FFT_BACKEND`` (``auto``, ``scipy`` or ``pyfftw``) at every call, so a
    test or a benchmark can switch it; ``pyfftw`` asked for but not installed raises."""
    name = os.environ.get("DSPGD_FFT_BACKEND", "scipy").strip().lower() or "scipy"
    if name not in BACKENDS:
        raise ValueError(f"DSPGD_FFT_BACKEND={name!r}: expected one of {', '.join(BACKENDS)}")
    if name == "auto":
        return "pyfftw" if _pyfftw_available() else "scipy"
    if name == "pyfftw" and not _pyfftw_available():
        raise ImportError("DSPGD_FFT_BACKEND=pyfftw but pyfftw is not installed")
    return name


def fftw_threads() -> int:
    """Threads per FFTW plan: ``DSPGD_FFTW_THREADS`` if set, else 1.

    Not :func:`default_workers`: FFTW's threads wait for each other at every pass, and when
    other processes share the cores a 2-thread 256 x 256 transform was measured ~80x slower
    than a 1-thread one (0.1 ms -> 8-17 ms on the project's 2-core machine under load),
    while scipy's workers degrade gracefully."""
    env = os.environ.get("DSPGD_FFTW_THREADS")
    return max(1, int(env)) if env else 1


def pupil_field(phase: np.ndarray, amplitude: np.ndarray) -> np.ndarray:
    """Complex field ``A exp(i phase)`` as complex64, shape of ``phase`` (``(..., P, P)``)."""
    ph = np.asarray(phase, dtype=np.float32)
    field = np.empty(ph.shape, dtype=np.complex64)
    np.cos(ph, out=field.real)
    np.sin(ph, out=field.imag)
    field *= amplitude
    return field


def fft2_padded(
    field: np.ndarray, size: int, workers: int | None = None, backend: str | None = None
) -> np.ndarray:
    """2-D FFT of ``field`` (``(..., P, P)``) zero-padded to ``size x size`` over the last axes.

    Pruned (non-zero rows first, then columns); the zero frequency stays at index ``[0, 0]``
    (no shift). ``backend``: ``"scipy"`` or ``"pyfftw"`` (default :func:`fft_backend`).
    complex64 in, complex64 out (complex128 stays complex128 on the scipy backend)."""
    w = default_workers() if workers is None else workers
    backend = fft_backend() if backend is None else backend
    field = np.asarray(field)
    p = field.shape[-1]
    if backend == "pyfftw" and field.dtype == np.complex64 and field.shape[-2] == p <= size:
        return _fftw_padded(field, size, fftw_threads())
    src = field.reshape((-1,) + field.shape[-2:])
    if src.shape[0] <= CHUNK_IMAGES:
        return _scipy_padded(field, size, w)
    out = np.empty((src.shape[0], size, size), dtype=np.result_type(field.dtype, np.complex64))
    for start in range(0, src.shape[0], CHUNK_IMAGES):
        stop = start + CHUNK_IMAGES
        out[start:stop] = _scipy_padded(src[start:stop], size, w)
    return out.reshape(field.shape[:-2] + (size, size))


#: Images per scipy.fft call in :func:`fft2_padded`: larger stacks (e.g. the 2 x 81 pokes of
#: 50 realizations of a WFC calibration, 8100 images) are transformed in chunks, so the
#: temporaries stay at ~34 MB instead of gigabytes. Each image is transformed on its own, so
#: the result does not depend on the chunking.
CHUNK_IMAGES = 64


def _scipy_padded(field: np.ndarray, size: int, workers: int) -> np.ndarray:
    f = scipy.fft.fft(field, n=size, axis=-1, workers=workers)  # (..., P, Q): non-zero rows
    return scipy.fft.fft(f, n=size, axis=-2, workers=workers, overwrite_x=True)


# --- pyfftw backend -------------------------------------------------------------------------

_FFTW_PLANS: dict[tuple[int, int, int], tuple] = {}


def _fftw_plans(p: int, q: int, workers: int) -> tuple:
    """In-place FFTW plans on one ``(Q, Q)`` complex64 buffer: the first ``P`` rows along x,
    then all columns along y. Built once per ``(P, Q, workers)`` in this process."""
    key = (p, q, workers)
    if key not in _FFTW_PLANS:
        import pyfftw

        buf = pyfftw.empty_aligned((q, q), dtype=np.complex64)
        flags = ("FFTW_MEASURE",)
        rows = pyfftw.FFTW(buf[:p], buf[:p], axes=(-1,), threads=workers, flags=flags)
        cols = pyfftw.FFTW(buf, buf, axes=(-2,), threads=workers, flags=flags)
        _FFTW_PLANS[key] = (buf, rows, cols)
    return _FFTW_PLANS[key]


def _fftw_padded(field: np.ndarray, q: int, workers: int) -> np.ndarray:
    """The pruned padded FFT with FFTW, one realization at a time through fixed plans."""
    import pyfftw

    p = field.shape[-1]
    lead = field.shape[:-2]
    src = field.reshape((-1, p, p))
    _, rows, cols = _fftw_plans(p, q, workers)
    out = pyfftw.zeros_aligned((src.shape[0], q, q), dtype=np.complex64)
    for i in range(src.shape[0]):
        o = out[i]
        o[:p, :p] = src[i]
        rows.update_arrays(o[:p], o[:p])
        rows.execute()
        cols.update_arrays(o, o)
        cols.execute()
    return out.reshape(lead + (q, q))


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

    The small stacked products of the mirror and the Shack-Hartmann matrix transform are
    bound by memory, not arithmetic; OpenBLAS's threads add nothing there and, when other
    processes load the cores, their spin-waiting makes such a product up to ~100x slower.
    Nested uses set the threads once."""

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
