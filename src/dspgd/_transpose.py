"""Transposed copy of a stack of complex images in 8 x 8 tiles (the pruned FFT's middle step).

:func:`transpose_into` writes ``dst[b, y, x] = src[b, x, y]``: the step between the two
passes of :class:`~dspgd.backend.FFTWBlockPlan`. numpy copies a transposed view element by
element along the destination, reading the source ``Q`` elements apart; the kernel reads and
writes 8 x 8 tiles (one cache line each way per tile row), about twice as fast on a
``128 x 256`` complex64 image. A copy: the same bits on both paths (``DSPGD_KERNELS``).
"""

from __future__ import annotations

import numpy as np

from dspgd._jit import jit, pick

#: Side of the square tiles of :func:`transpose_into` (8 complex64 values: one 64-byte line).
TILE = 8


@jit
def _transpose_compiled(src, dst):
    k, p, q = src.shape
    pt, qt = p - p % TILE, q - q % TILE
    for b in range(k):
        for x0 in range(0, pt, TILE):
            for y0 in range(0, qt, TILE):
                for i in range(TILE):
                    for j in range(TILE):
                        dst[b, y0 + j, x0 + i] = src[b, x0 + i, y0 + j]
        for x in range(pt, p):  # the edges that do not fill a tile
            for y in range(q):
                dst[b, y, x] = src[b, x, y]
        for x in range(pt):
            for y in range(qt, q):
                dst[b, y, x] = src[b, x, y]


def _transpose_numpy(src, dst):
    np.copyto(dst, src.transpose(0, 2, 1))


_TRANSPOSE = pick(_transpose_compiled, _transpose_numpy)


def transpose_into(src: np.ndarray, dst: np.ndarray) -> None:
    """Copy ``src`` transposed over its last two axes into ``dst``.

    Parameters
    ----------
    src : numpy.ndarray, shape (k, P, Q)
        Source images (any strides).
    dst : numpy.ndarray, shape (k, Q, P), same dtype
        Destination (any strides, e.g. the left ``P`` columns of a ``(k, Q, Q)`` buffer);
        overwritten.
    """
    _TRANSPOSE(src, dst)
