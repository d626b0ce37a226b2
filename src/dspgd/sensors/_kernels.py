"""Compiled camera-frame metrics: one pass over the raw frame, no allocation.

What a frame does after the device returns it, fused: the ROI is read straight from the raw
frame, the background subtracted pixel by pixel (in float32, as ``raw.astype(float32) - bg``),
the saturated pixels counted, and the metric accumulated in float64:

* :func:`focal_metric` -- the far-field metrics J1-J4 of a focal-plane camera ROI (the
  definitions of :mod:`dspgd.optics.far_field` on camera pixels);
* :func:`shack_hartmann_into` (:func:`cell_sweep`, :func:`spot_metrics_into`) -- the lenslet
  gather, the thresholded centre of gravity
  (:func:`dspgd.sensors.centroids.centre_of_gravity`), ``S_r`` (Eq. 18) and the
  per-subaperture ``J2`` (:func:`dspgd.sensors.centroids.spot_sharpness`);
* :func:`block_means_into` (:func:`block_sweep`) -- the block means of a PDI interferogram
  (the region map of :func:`dspgd.sensors.regions.block_regions`, :func:`block_map`).

The numpy expressions they replace accumulate in float32 (``einsum``, the float32 sparse
product) or pairwise in float64; these kernels accumulate every sum in float64
(reassociated, so that they vectorise: :func:`dspgd._jit.jit_sums`), so they agree with the
numpy path to float32 rounding and with a float64 evaluation of the same formulas to
~1e-12. ``bg`` is an empty ``(0, 0)`` float32 array for no background, ``saturation`` is
``inf`` for no saturation check.
"""

from __future__ import annotations

import functools

import numpy as np

from dspgd._jit import jit, jit_sums

#: Metric codes of :func:`focal_metric`.
FOCAL_CODES = {"mean_square_radius": 1, "sharpness": 2, "power_in_bucket": 3, "strehl": 4}


@jit
def _pixel(raw, bg, y, x, by, bx):
    """``float32(raw[y, x]) - bg[by, bx]`` (float32), or the raw value without a background."""
    v = np.float32(raw[y, x])
    if bg.size > 0:
        v = v - bg[by, bx]
    return v


@jit_sums
def focal_metric(roi, bg, code, x, y, inside, reference):
    """One far-field metric of a focal-plane ROI.

    ``roi`` ``(h, w)``: the ROI of the raw frame (a view, any real dtype and layout); ``bg``
    ``(h, w)`` float32, its background (zeros for none: subtracting 0 changes no value);
    ``x`` ``(w,)``, ``y`` ``(h,)`` pixel coordinates (lambda/D) from the axis; ``inside``
    ``(h, w)`` the J3 bucket (float64, 0/1); ``reference`` the J4 (``code`` 4) or J2
    (``code`` 2) normalisation. Returns the metric: NaN for a dark frame (``0 / 0``) and for
    a frame with a NaN pixel (through the flux). One loop per metric, each with only the
    sums it needs.
    """
    h, w = roi.shape
    tot = 0.0
    a = 0.0
    b = 0.0
    c = 0.0
    d = 0.0
    peak = -np.inf
    for i in range(h):
        t = 0.0
        if code == 4:
            pk = -np.inf
            for j in range(w):
                p = np.float64(np.float32(roi[i, j]) - bg[i, j])
                t += p
                pk = p if p > pk else pk
            peak = pk if pk > peak else peak
        elif code == 2:
            for j in range(w):
                p = np.float64(np.float32(roi[i, j]) - bg[i, j])
                t += p
                a += p * p
        elif code == 3:
            for j in range(w):
                p = np.float64(np.float32(roi[i, j]) - bg[i, j])
                t += p
                a += p * inside[i, j]
        else:
            for j in range(w):
                p = np.float64(np.float32(roi[i, j]) - bg[i, j])
                t += p
                a += p * x[j]
                b += p * (x[j] * x[j])
            c += t * y[i]
            d += t * (y[i] * y[i])
        tot += t
    if code == 4:
        return peak / tot / reference
    if code == 2:
        return a / (tot * tot) / reference
    if code == 3:
        return a / tot
    cx = a / tot
    cy = c / tot
    return (b + d) / tot - cx * cx - cy * cy


@functools.cache
def cell_sweep(size: int):
    """The per-cell sums of ``n x n`` lenslet cells of ``size`` pixels, compiled for that
    ``size`` (a constant trip count the compiler unrolls and vectorises; one cached machine
    code per size).

    The returned ``sweep(raw, bg, n, threshold, work)`` sweeps ``raw`` (the cells' pixels,
    ``(n * size, n * size)``, any dtype and layout) minus ``bg`` (the same shape, float32,
    or empty) row by row and writes ``work[0..4]`` = thresholded flux, its x and y moments
    (pixels from the cell centre ``(size - 1) / 2``), the flux and the sum of squares, and
    with ``threshold > 0`` ``work[5]`` = each spot's maximum (pixels below ``threshold``
    times it, a float32 product, count as 0 in the thresholded sums; a NaN pixel is left out
    of the maximum, and makes the flux and ``J2`` NaN).

    Parameters
    ----------
    size : int
        Pixels across one cell.

    Returns
    -------
    callable
        The compiled sweep.
    """
    size = int(size)
    half = (size - 1) / 2.0

    def sweep(raw, bg, n, threshold, work):
        has_bg = bg.size > 0
        work[:, :] = 0.0
        if threshold > 0.0:
            work[5, :] = -np.inf
            for y in range(n * size):
                row = (y // size) * n
                for c in range(n):
                    peak = np.float32(-np.inf)
                    if has_bg:  # two loops: the branch stays out of the pixel loop
                        for b in range(size):
                            v = np.float32(raw[y, c * size + b]) - bg[y, c * size + b]
                            peak = v if v > peak else peak  # a select: it vectorises
                    else:
                        for b in range(size):
                            v = np.float32(raw[y, c * size + b])
                            peak = v if v > peak else peak
                    if peak > work[5, row + c]:
                        work[5, row + c] = peak
        for y in range(n * size):
            row = (y // size) * n
            wy = (y % size) - half
            for c in range(n):
                cut = np.float32(-np.inf)
                if threshold > 0.0:
                    cut = np.float32(threshold) * np.float32(work[5, row + c])
                rt = 0.0
                rx = 0.0
                r1 = 0.0
                r2 = 0.0
                if has_bg:  # two loops: no load under a condition in the pixel loop
                    for b in range(size):
                        v = np.float32(raw[y, c * size + b]) - bg[y, c * size + b]
                        p = np.float64(v)
                        r1 += p
                        r2 += p * p
                        q = p * np.float64(v >= cut)  # arithmetic, not a branch: it vectorises
                        rt += q
                        rx += q * (b - half)
                else:
                    for b in range(size):
                        v = np.float32(raw[y, c * size + b])
                        p = np.float64(v)
                        r1 += p
                        r2 += p * p
                        q = p * np.float64(v >= cut)
                        rt += q
                        rx += q * (b - half)
                s = row + c
                work[0, s] += rt
                work[1, s] += rx
                work[2, s] += rt * wy
                work[3, s] += r1
                work[4, s] += r2

    return jit_sums(sweep)


@jit
def spot_metrics_into(work, valid, ref, j2ref, cent, sr, j2):
    """Centroids, ``S_r`` and ``J2`` of the valid cells from the sums of :func:`cell_sweep`:
    ``cent`` ``(2, S)`` (x, y, minus ``ref`` ``(2, S)``), ``sr`` ``(S,)`` = ``hypot`` of the
    two, ``j2`` ``(S,)`` = ``sum I^2 / (sum I)^2`` divided by ``j2ref`` (empty: 1); a dark
    spot gives 0. ``valid`` ``(S,)`` int64: the valid cells' row-major indices."""
    for k in range(valid.size):
        s = valid[k]
        tot = work[0, s]
        inv = 1.0 / tot if tot > 0.0 else 0.0
        cx = work[1, s] * inv - ref[0, k]
        cy = work[2, s] * inv - ref[1, k]
        cent[0, k] = cx
        cent[1, k] = cy
        sr[k] = np.sqrt(cx * cx + cy * cy)
        den = work[3, s] * work[3, s]
        q = work[4, s] / den if den > 0.0 else 0.0
        j2[k] = q / j2ref[k] if j2ref.size > 0 else q


def shack_hartmann_into(raw, bg, n, size, valid, threshold, ref, j2ref, work, cent, sr, j2):
    """Shack-Hartmann metrics of one frame: :func:`cell_sweep` then
    :func:`spot_metrics_into`.

    ``raw`` ``(n * size, n * size)``: the pixels of the ``n x n`` lenslet cells (a view of the
    raw frame, any dtype and layout), ``bg`` their background (float32, same shape) or an
    empty array; ``valid`` ``(S,)`` int64 the valid cells (row-major index); ``work`` a
    ``(6, n * n)`` float64 scratch array; outputs as :func:`spot_metrics_into`.
    """
    cell_sweep(size)(raw, bg, n, threshold, work)
    spot_metrics_into(work, valid, ref, j2ref, cent, sr, j2)


@jit_sums
def count_at_or_above(raw, level):
    """Pixels of ``raw`` (2-D, any dtype and layout) at or above ``level`` (give ``level`` in
    ``raw``'s dtype: the comparison then vectorises)."""
    count = 0
    for y in range(raw.shape[0]):
        for x in range(raw.shape[1]):
            count += raw[y, x] >= level
    return count


@jit
def all_finite(values):
    """Whether every entry of a 1-D array is finite."""
    for i in range(values.size):
        if not np.isfinite(values[i]):
            return False
    return True


@functools.cache
def block_sweep(block: int):
    """The masked block sums of a PDI interferogram, compiled for blocks of ``block`` pixels
    (a constant trip count the compiler unrolls and vectorises).

    The returned ``sweep(roi, bg, n, mask, out)`` writes ``out[row * n + col]`` = the sum of
    ``float32(roi) - bg`` over the pixels of block ``(row, col)`` of the ``(n * block)^2``
    ``roi`` (a view of the raw frame, any dtype and layout) where ``mask`` (``uint8``, the
    ROI's shape) is 1 (``bg`` the ROI's background, float32, or empty).

    Parameters
    ----------
    block : int
        Pixels across one block.

    Returns
    -------
    callable
        The compiled sweep.
    """
    block = int(block)

    def sweep(roi, bg, n, mask, out):
        out[:] = 0.0
        has_bg = bg.size > 0
        for y in range(n * block):
            row = (y // block) * n
            for c in range(n):
                acc = 0.0
                if has_bg:  # two loops: no load under a condition in the pixel loop
                    for b in range(block):
                        x = c * block + b
                        v = np.float32(roi[y, x]) - bg[y, x]
                        acc += np.float64(v) * mask[y, x]
                else:
                    for b in range(block):
                        x = c * block + b
                        acc += np.float64(np.float32(roi[y, x])) * mask[y, x]
                out[row + c] += acc

    return jit_sums(sweep)


@jit
def scale_into(values, factors):
    """``values *= factors`` (1-D)."""
    for i in range(values.size):
        values[i] *= factors[i]


def block_means_into(raw, y0, x0, bg, n, block, regions, out):
    """PDI block means: ``out[row * n + col]`` = the mean of ``float32(raw) - bg`` over the
    aperture pixels of block ``(row, col)`` (``block x block`` pixels) of the
    ``(n * block)^2`` ROI at ``(y0, x0)`` of ``raw``: :func:`block_sweep`, then each sum
    times its region's weight. ``regions`` is ``(mask, weights)`` of :func:`block_map`."""
    mask, weights = regions
    side = n * block
    block_sweep(block)(raw[y0 : y0 + side, x0 : x0 + side], bg, n, mask, out)
    scale_into(out, weights)


def block_map(matrix, n_pix: int) -> tuple[np.ndarray, np.ndarray]:
    """The aperture mask and the region weights of a block
    :class:`~dspgd.sensors.regions.Regions` (:func:`~dspgd.sensors.regions.block_regions`).

    Parameters
    ----------
    matrix : scipy.sparse.csr_matrix, shape (n_regions, P*P)
        The region weights (``1 / count`` on each region's aperture pixels).
    n_pix : int
        ``P``.

    Returns
    -------
    mask : numpy.ndarray, shape (P, P), uint8
        1 on the pixels of a region.
    weights : numpy.ndarray, shape (n_regions,), float64
        Each region's pixel weight (its float32 ``1 / count``, widened; 0 for an empty one).
    """
    m = matrix.tocsr()
    mask = np.zeros(n_pix * n_pix, np.uint8)
    mask[m.indices] = 1
    weights = np.zeros(m.shape[0])
    rows = np.repeat(np.arange(m.shape[0]), np.diff(m.indptr))
    weights[rows] = m.data.astype(np.float64)
    return mask.reshape(n_pix, n_pix), weights


@jit
def frames_equal(a, b):
    """Whether two frames of one shape are bit-identical (``a == b`` everywhere; NaN is
    unequal), stopping at the first difference."""
    for y in range(a.shape[0]):
        for x in range(a.shape[1]):
            if a[y, x] != b[y, x]:
                return False
    return True
