"""The planner of the Fourier seam: FFT or MFT, whichever costs less (as hcipy's
``make_fourier_transform``)."""

from __future__ import annotations

import math
from dataclasses import dataclass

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
