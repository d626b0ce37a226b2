"""Centres of gravity and sharpness of Shack-Hartmann spot images.

The one implementation, shared by the simulated sensor
(:class:`~dspgd.sensors.shack_hartmann.ShackHartmann`) and the bench's camera-based one
(:mod:`dspgd.bench.images`), so that the same spots give the same numbers in both.

The sums run through ``einsum``'s own loops (no BLAS), so each spot's result is independent
of the batch size. A single ``(S, L^2) @ (L^2, 3)`` matrix product per frame would be faster,
but its rounding differs (by up to ~1e-6 in the Strehl of a closed loop), so the stored paper
results are kept by the ``einsum`` sums.

* :func:`centre_of_gravity` -- ``(sum I x, sum I y) / sum I`` per spot.
* :func:`spot_sharpness` -- ``sum I^2 / (sum I)^2`` per spot (the paper's J2 per subaperture,
  unnormalised).
"""

from __future__ import annotations

import numpy as np


def centre_of_gravity(
    spots: np.ndarray, wx: np.ndarray, wy: np.ndarray, threshold: float = 0.0
) -> np.ndarray:
    """Centres of gravity of spot images.

    Parameters
    ----------
    spots : numpy.ndarray, shape (..., S, L*L), float32
        Spot images, flattened; the leading axes are frames.
    wx, wy : numpy.ndarray, shape (L*L,), float32
        Pixel coordinates along x and y (detector pixels from the optical axis).
    threshold : float, default 0.0
        In [0, 1): pixels below that fraction of each spot's maximum count as 0.

    Returns
    -------
    numpy.ndarray, shape (..., 2, S), float32
        Centroids in pixels (row 0: x, row 1: y); 0 for a dark spot.
    """
    flat = spots
    if threshold > 0.0:
        peak = flat.max(axis=-1, keepdims=True)
        flat = np.where(flat >= np.float32(threshold) * peak, flat, np.float32(0.0))
    tot = np.einsum("...k->...", flat)
    sx = np.einsum("...k,k->...", flat, wx)
    sy = np.einsum("...k,k->...", flat, wy)
    inv = np.divide(np.float32(1.0), tot, out=np.zeros_like(tot), where=tot > 0)
    return np.stack([sx * inv, sy * inv], axis=-2)


def spot_sharpness(spots: np.ndarray) -> np.ndarray:
    """``sum I^2 / (sum I)^2`` per spot.

    Parameters
    ----------
    spots : numpy.ndarray, shape (..., S, L*L)
        Spot images, flattened.

    Returns
    -------
    numpy.ndarray, shape (..., S)
        The sharpness (0 for a dark spot).
    """
    s1 = np.einsum("...k->...", spots)
    s2 = np.einsum("...k,...k->...", spots, spots)
    den = np.square(s1)
    return np.divide(s2, den, out=np.zeros_like(s2), where=den > 0)
