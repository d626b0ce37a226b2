"""The compiled-kernel switch: whether the per-frame kernels run compiled (numba) or as numpy.

Every kernel of the per-frame path (the controllers' updates in
:mod:`dspgd.control._kernels`, the image metrics in :mod:`dspgd.sensors._kernels`, the field
and the far-field values in :mod:`dspgd.optics._kernels`) has two implementations: a numpy
reference, written with the package's original numpy expressions, and a numba kernel that
does the same arithmetic in the same order, in one pass, into preallocated buffers. Which one
runs is chosen here:

``DSPGD_KERNELS``
    ``numba`` (default) or ``numpy``. Read once, at import.

When numba is asked for but cannot be imported, the numpy path runs and one line is printed
on stderr (``pip install numba``); numba is a core dependency, so this happens only in an
install that skipped it.

The numba kernels are compiled with ``cache=True`` (the machine code is stored beside the
module in ``__pycache__`` and loaded by the next process), ``nogil=True`` (they release the
GIL, so two threads run two realization blocks on two cores) and without ``fastmath``
(IEEE arithmetic in the written order: the compiled path gives the numpy path's bits). The
cache is keyed by each kernel module's source: a change of the flags here alone does not
invalidate it (delete the ``*.nbi`` / ``*.nbc`` files beside the kernel modules after one).
"""

from __future__ import annotations

import os
import sys
from collections.abc import Callable
from typing import Any

#: Accepted values of ``DSPGD_KERNELS``.
KERNELS = ("numba", "numpy")


def _requested() -> str:
    name = os.environ.get("DSPGD_KERNELS", "").strip().lower() or "numba"
    if name not in KERNELS:
        raise ValueError(f"DSPGD_KERNELS={name!r}: expected one of {', '.join(KERNELS)}")
    return name


def _numba_module():
    try:
        import numba
    except ImportError:
        return None
    return numba


REQUESTED = _requested()
_NUMBA = _numba_module() if REQUESTED == "numba" else None
if REQUESTED == "numba" and _NUMBA is None:  # pragma: no cover - numba is a core dependency
    print(
        "dspgd: numba is not installed, the per-frame kernels run as numpy "
        "(pip install numba for the compiled path)",
        file=sys.stderr,
    )

#: True when the compiled kernels are in use.
ENABLED: bool = _NUMBA is not None


def backend() -> str:
    """The kernels in use.

    Returns
    -------
    str
        ``"numba"`` or ``"numpy"``.
    """
    return "numba" if ENABLED else "numpy"


#: LLVM flags of the reduction kernels (:func:`jit_sums`): sums may be reassociated (so they
#: vectorise) and multiply-adds fused; NaN and inf keep their IEEE meaning (a dark frame's
#: ``0 / 0`` stays NaN).
SUM_FLAGS = frozenset({"reassoc", "nsz", "contract"})


def jit(function: Callable[..., Any]) -> Callable[..., Any]:
    """Compile ``function`` with numba (``cache=True, nogil=True``), or return it unchanged.

    IEEE arithmetic in the written order: the numpy expressions' bits.

    Parameters
    ----------
    function : callable
        A function written in the numba subset of Python (loops over numpy arrays).

    Returns
    -------
    callable
        The compiled dispatcher, or ``function`` itself when the numpy kernels are in use.
    """
    return _compiled(function)


def jit_inline(function: Callable[..., Any]) -> Callable[..., Any]:
    """As :func:`jit`, for a helper that the kernels calling it inline (its body compiled
    into theirs, so that their loops stay one loop).

    Parameters
    ----------
    function : callable
        A function written in the numba subset of Python.

    Returns
    -------
    callable
        The compiled dispatcher, or ``function`` itself when the numpy kernels are in use.
    """
    return _compiled(function, inline="always")


def jit_sums(function: Callable[..., Any]) -> Callable[..., Any]:
    """As :func:`jit`, with the sums free to vectorise (:data:`SUM_FLAGS`).

    For the image metrics, whose numpy reference sums in another order anyway (pairwise, or
    in float32): every frame is still reduced by the same machine code, so a realization's
    value does not depend on the batch it is in.

    Parameters
    ----------
    function : callable
        A function written in the numba subset of Python.

    Returns
    -------
    callable
        The compiled dispatcher, or ``function`` itself when the numpy kernels are in use.
    """
    return _compiled(function, fastmath=set(SUM_FLAGS))


def _compiled(function: Callable[..., Any], **flags: Any) -> Callable[..., Any]:
    """``function`` compiled with the flags every kernel has (on-disk cache, no GIL, numpy's
    error model) and ``flags``; ``function`` itself when the numpy kernels are in use."""
    if not ENABLED:
        return function
    return _NUMBA.njit(cache=True, nogil=True, error_model="numpy", **flags)(function)


def pick(compiled: Callable[..., Any], reference: Callable[..., Any]) -> Callable[..., Any]:
    """``compiled`` when the numba kernels are in use, else ``reference``.

    Parameters
    ----------
    compiled : callable
        The kernel (a :func:`jit` dispatcher).
    reference : callable
        The numpy implementation of the same arithmetic.

    Returns
    -------
    callable
        The one to call.
    """
    return compiled if ENABLED else reference
