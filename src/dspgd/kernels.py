"""Which per-frame kernels run: compiled (numba, the default) or the numpy reference.

The public face of :mod:`dspgd._jit`. Set ``DSPGD_KERNELS=numpy`` before ``import dspgd`` to
run the numpy reference everywhere (the compiled path gives the same commands bit for bit
and the same image metrics to float32 rounding); without numba installed the numpy path runs
and one line on stderr says ``pip install numba``.

Example::

    >>> import dspgd.kernels
    >>> dspgd.kernels.backend()  # doctest: +SKIP
    'numba'
"""

from __future__ import annotations

from dspgd._jit import ENABLED, KERNELS, REQUESTED, backend

__all__ = ["ENABLED", "KERNELS", "REQUESTED", "backend"]
