"""Compiled camera-frame metrics: one pass over the raw frame, no allocation.

What a frame does after the device returns it, fused: the ROI is read straight from the raw
frame, the background subtracted pixel by pixel (in float32, as ``raw.astype(float32) - bg``),
the pixels at or above the saturation level counted (in the frame's dtype) and the metric
accumulated in float64, all in the same pass:

* :func:`focal_metric` -- the far-field metrics J1-J4 of a focal-plane camera ROI (the
  definitions of :mod:`dspgd.optics.far_field` on camera pixels);
* :func:`shack_hartmann_into` (:func:`cell_sweep`, :func:`spot_metrics_into`) -- the lenslet
  gather, the thresholded centre of gravity
  (:func:`dspgd.sensors.centroids.centre_of_gravity`), ``S_r`` (Eq. 18) and the
  per-subaperture ``J2`` (:func:`dspgd.sensors.centroids.spot_sharpness`);
* :func:`block_means_into` (:func:`block_sweep`) -- the block means of a PDI interferogram
  (the region map of :func:`dspgd.sensors.regions.block_regions`, :func:`block_map`).

The Shack-Hartmann and PDI sweeps read the frame as a flat array (``raw.reshape(-1)``) band by
band: one band is one row of lenslets (of blocks), and for each column of the band the
compiler unrolls the loop over the band's rows (a constant trip count: one machine code per
cell size), so that the column loop reads whole image rows (contiguous) and vectorises; the
per-column sums go to a small scratch (``lanes``) and are added up per cell once per band.

The numpy expressions they replace accumulate in float32 (``einsum``, the float32 sparse
product) or pairwise in float64; these kernels accumulate every sum in float64
(reassociated, so that they vectorise: :func:`dspgd._jit.jit_sums`), so they agree with the
numpy path to float32 rounding and with a float64 evaluation of the same formulas to
~1e-12. A background is ``None`` (none) or the ROI's background, float32; the saturation
``level`` is given in the frame's dtype (the caller ignores the count without a level).
"""

from __future__ import annotations

import functools

import numpy as np

from dspgd._jit import jit, jit_inline, jit_sums

#: Metric codes of :func:`focal_metric`.
FOCAL_CODES = {"mean_square_radius": 1, "sharpness": 2, "power_in_bucket": 3, "strehl": 4}

#: Rows of the per-column scratch of :func:`cell_sweep` (``(SH_LANES, n * size)`` float64).
SH_LANES = 6


@jit_sums
def focal_metric(raw, geom, bg, code, x, y, inside, reference, level, lanes):
    """One far-field metric of a focal-plane ROI, and the ROI's saturated pixels.

    Parameters
    ----------
    raw : numpy.ndarray, shape (H, W)
        The raw frame (any real dtype and layout).
    geom : numpy.ndarray, shape (>= 5,), int64
        ``geom[1:5]`` is the ROI ``(y0, x0, h, w)`` in ``raw`` (the layout of
        :func:`count_outside`).
    bg : numpy.ndarray, shape (h, w), float32
        The ROI's background (zeros for none: subtracting 0 changes no value).
    code : int
        The metric (:data:`FOCAL_CODES`).
    x : numpy.ndarray, shape (w,), float64
        Pixel x coordinates (lambda/D) from the axis.
    y : numpy.ndarray, shape (h,), float64
        Pixel y coordinates.
    inside : numpy.ndarray, shape (h, w), float64
        The J3 bucket (0/1).
    reference : float
        The J4 (``code`` 4) or J2 (``code`` 2) normalisation.
    level : scalar of ``raw``'s dtype
        The saturation level.
    lanes : numpy.ndarray, shape (>= w,), float64
        Scratch (the column peaks of J4).

    Returns
    -------
    value : float
        The metric: NaN for a dark frame (``0 / 0``) and for a frame with a NaN pixel
        (through the flux).
    count : int
        ROI pixels at or above ``level``.
    """
    y0, x0, h, w = geom[1], geom[2], geom[3], geom[4]
    count = 0
    tot = 0.0
    a = 0.0
    b = 0.0
    c = 0.0
    d = 0.0
    if code == 4:
        for j in range(w):
            lanes[j] = -np.inf
    for i in range(h):
        row = raw[y0 + i, x0 : x0 + w]
        brow = bg[i]
        t = 0.0
        if code == 4:
            for j in range(w):
                count += row[j] >= level
                p = np.float64(np.float32(row[j]) - brow[j])
                t += p
                lanes[j] = p if p > lanes[j] else lanes[j]  # a NaN stays out of the peak
        elif code == 2:
            for j in range(w):
                count += row[j] >= level
                p = np.float64(np.float32(row[j]) - brow[j])
                t += p
                a += p * p
        elif code == 3:
            for j in range(w):
                count += row[j] >= level
                p = np.float64(np.float32(row[j]) - brow[j])
                t += p
                a += p * inside[i, j]
        else:
            for j in range(w):
                count += row[j] >= level
                p = np.float64(np.float32(row[j]) - brow[j])
                t += p
                a += p * x[j]
                b += p * (x[j] * x[j])
            c += t * y[i]
            d += t * (y[i] * y[i])
        tot += t
    if code == 4:
        peak = -np.inf
        for j in range(w):
            peak = lanes[j] if lanes[j] > peak else peak
        return peak / tot / reference, count
    if code == 2:
        return a / (tot * tot) / reference, count
    if code == 3:
        return a / tot, count
    cx = a / tot
    cy = c / tot
    return (b + d) / tot - cx * cx - cy * cy, count


@jit_sums
def count_outside(flat, geom, span, level):
    """Pixels at or above ``level`` of a ROI outside a square of cells in it.

    ``flat`` is the raw frame flattened (``W`` = ``geom[0]`` pixels a row), the ROI is
    ``geom[1:5]`` = ``(y0, x0, h, w)`` and the square ``span x span`` pixels at ``geom[5:7]``
    = ``(gy, gx)`` from the ROI's corner.
    """
    ww, y0, x0, h, w, gy, gx = geom[0], geom[1], geom[2], geom[3], geom[4], geom[5], geom[6]
    count = 0
    for y in range(h):
        o = (y0 + y) * ww + x0
        band = gy <= y < gy + span
        lo = gx if band else w
        hi = gx + span if band else w
        for x in range(lo):
            count += flat[np.uint64(o + x)] >= level
        for x in range(hi, w):
            count += flat[np.uint64(o + x)] >= level
    return count


@jit
def spot_metrics_into(work, valid, refs, out):
    """Centroids, ``S_r`` and ``J2`` of the valid cells from the sums of :func:`cell_sweep`.

    ``valid`` ``(S,)`` int64: the valid cells' row-major indices; ``refs`` ``(3, S)``: the
    reference centroids (x, y) and the ``J2`` reference (ones for none); ``out`` ``(4, S)``:
    rows 0-1 the centroids minus the reference, row 2 ``S_r`` = their ``hypot``, row 3
    ``J2`` = ``sum I^2 / (sum I)^2`` over its reference. A dark spot has centroid 0 (before
    the reference) and ``J2`` 0; a cell with a pixel that is not finite gets NaN in all
    four rows. Three loops, so that the arithmetic runs on contiguous rows (it vectorises):
    the per-cell quotients of every cell (into ``work[0..2]``, overwritten), the valid
    cells' gather, their ``S_r`` and ``J2``.
    """
    for s in range(work.shape[1]):
        tot = work[0, s]
        flux = work[3, s]
        inv = 1.0 / tot if tot > 0.0 else 0.0
        den = flux * flux
        q = work[4, s] / den if den > 0.0 else 0.0
        bad = not np.isfinite(flux)
        work[0, s] = np.nan if bad else work[1, s] * inv
        work[1, s] = np.nan if bad else work[2, s] * inv
        work[2, s] = np.nan if bad else q
    for k in range(valid.size):
        s = valid[k]
        out[0, k] = work[0, s] - refs[0, k]
        out[1, k] = work[1, s] - refs[1, k]
        out[3, k] = work[2, s]
    for k in range(valid.size):
        cx = out[0, k]
        cy = out[1, k]
        out[2, k] = np.sqrt(cx * cx + cy * cy)
        out[3, k] = out[3, k] / refs[2, k]


@jit_inline
def _less_background(raw_value, bg, at):
    """``float32(raw_value) - bg[at]`` in float32, as ``raw.astype(float32) - bg``; the
    value itself without a background (``bg`` None)."""
    v = np.float32(raw_value)
    if bg is not None:
        v = v - bg[np.uint64(at)]
    return v


@functools.cache
def cell_sweep(size: int):
    """The per-cell sums of ``n x n`` lenslet cells of ``size`` pixels, compiled for that
    ``size`` (one cached machine code per size), with the saturation count of the ROI.

    The returned ``sweep(flat, bg, geom, n, threshold, level, lanes, work, valid, refs,
    out)`` reads the raw
    frame ``flat`` (flattened, any dtype; ``geom`` as :func:`count_outside`: the cells'
    square of ``n * size`` pixels at ``(gy, gx)`` of the ROI) minus ``bg`` (the ROI's
    background flattened, float32, or ``None``) band by band, and writes ``work[0..4]`` =
    thresholded flux, its x and y moments (pixels from the cell centre ``(size - 1) / 2``),
    the flux and the sum of squares, and with ``threshold > 0`` ``work[5]`` = each spot's
    maximum (pixels below ``threshold`` times it, a float32 product, count as 0 in the
    thresholded sums; a NaN pixel is left out of the maximum and makes the flux NaN), then
    the valid cells' metrics into ``out`` (:func:`spot_metrics_into`, which takes ``valid``,
    ``refs`` and ``out``). It returns the ROI's pixels at or above ``level``. ``lanes`` is a
    ``(SH_LANES, n * size)`` float64 scratch.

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

    def sweep(flat, bg, geom, n, threshold, level, lanes, work, valid, refs, out):
        ww, y0, x0, w, gy, gx = geom[0], geom[1], geom[2], geom[4], geom[5], geom[6]
        span = n * size
        count = count_outside(flat, geom, span, level)
        pk, cut, s1, s2, st, sy = lanes[0], lanes[1], lanes[2], lanes[3], lanes[4], lanes[5]
        t32 = np.float32(threshold)
        for x in range(span):
            cut[x] = -np.inf
        for r in range(n):
            ro = (y0 + gy + r * size) * ww + x0 + gx  # the band's first pixel in the frame
            bo = (gy + r * size) * w + gx  # and in the background
            if threshold > 0.0:
                for x in range(span):
                    m = np.float32(-np.inf)
                    for yy in range(size):
                        v = _less_background(flat[np.uint64(ro + yy * ww + x)], bg, bo + yy * w + x)
                        m = v if v > m else m  # a select: it vectorises; NaN stays out
                    pk[x] = m
                for c in range(n):
                    m = np.float32(-np.inf)
                    for b in range(size):
                        q = np.float32(pk[c * size + b])
                        m = q if q > m else m
                    work[5, r * n + c] = m
                    k = np.float64(t32 * m)
                    for b in range(size):
                        cut[c * size + b] = k
            for x in range(span):
                a1 = 0.0
                a2 = 0.0
                at = 0.0
                ay = 0.0
                k = cut[x]
                for yy in range(size):
                    rv = flat[np.uint64(ro + yy * ww + x)]
                    count += rv >= level
                    p = np.float64(_less_background(rv, bg, bo + yy * w + x))
                    a1 += p
                    a2 += p * p
                    q = p if p >= k else 0.0
                    at += q
                    ay += q * (yy - half)
                s1[x] = a1
                s2[x] = a2
                st[x] = at
                sy[x] = ay
            for c in range(n):
                f0 = 0.0
                f1 = 0.0
                f2 = 0.0
                f3 = 0.0
                f4 = 0.0
                for b in range(size):
                    x = c * size + b
                    f0 += st[x]
                    f1 += st[x] * (b - half)
                    f2 += sy[x]
                    f3 += s1[x]
                    f4 += s2[x]
                s = r * n + c
                work[0, s] = f0
                work[1, s] = f1
                work[2, s] = f2
                work[3, s] = f3
                work[4, s] = f4
        spot_metrics_into(work, valid, refs, out)
        return count

    return jit_sums(sweep)


def shack_hartmann_into(flat, bg, geom, n, size, threshold, level, lanes, work, valid, refs, out):
    """Shack-Hartmann metrics of one frame: :func:`cell_sweep` for cells of ``size`` pixels
    (arguments as its sweep's).

    Returns
    -------
    int
        The ROI's pixels at or above ``level``.
    """
    return cell_sweep(size)(flat, bg, geom, n, threshold, level, lanes, work, valid, refs, out)


@jit_sums
def count_at_or_above(raw, level):
    """Pixels of ``raw`` (2-D, any dtype and layout) at or above ``level`` (give ``level`` in
    ``raw``'s dtype: the comparison then vectorises)."""
    count = 0
    for y in range(raw.shape[0]):
        row = raw[y]
        for x in range(raw.shape[1]):
            count += row[x] >= level
    return count


@jit_sums
def all_finite(values):
    """Whether every entry of a 1-D array is finite (``sum(values * 0) == 0``: a NaN or an
    inf makes the sum NaN; no branch, so the loop vectorises)."""
    acc = 0.0
    for i in range(values.size):
        acc += values[i] * 0.0
    return acc == 0.0


@functools.cache
def block_sweep(block: int):
    """The masked block means of a PDI interferogram, compiled for blocks of ``block``
    pixels (a constant trip count the compiler unrolls), with the saturation count.

    The returned ``sweep(flat, bg, geom, n, mask, weights, level, lanes, out)`` writes
    ``out[row * n + col]`` = ``weights[row * n + col]`` times the sum of ``float32(raw) -
    bg`` over the pixels of block ``(row, col)`` where ``mask`` is 1, and returns the ROI's
    pixels at or above ``level``: ``flat`` the raw frame flattened (``geom`` = ``(W, y0,
    x0)``, its row length and the ``(n * block)^2`` ROI's corner), ``bg`` the ROI's
    background flattened (float32) or ``None``, ``mask`` the ROI's aperture mask flattened
    (uint8), ``lanes`` a ``(n * block,)`` float64 scratch.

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

    def sweep(flat, bg, geom, n, mask, weights, level, lanes, out):
        ww, y0, x0 = geom[0], geom[1], geom[2]
        side = n * block
        count = 0
        for r in range(n):
            ro = (y0 + r * block) * ww + x0
            mo = r * block * side
            for x in range(side):
                a = 0.0
                for yy in range(block):
                    rv = flat[np.uint64(ro + yy * ww + x)]
                    count += rv >= level
                    v = _less_background(rv, bg, mo + yy * side + x)
                    a += np.float64(v) * mask[np.uint64(mo + yy * side + x)]
                lanes[x] = a
            for c in range(n):
                t = 0.0
                for b in range(block):
                    t += lanes[c * block + b]
                out[r * n + c] = t * weights[r * n + c]
        return count

    return jit_sums(sweep)


def block_means_into(flat, bg, geom, n, block, regions, level, lanes, out):
    """PDI block means of one frame (:func:`block_sweep`; ``regions`` is ``(mask, weights)``
    of :func:`block_map`, the mask flattened).

    Returns
    -------
    int
        The ROI's pixels at or above ``level``.
    """
    mask, weights = regions
    return block_sweep(block)(flat, bg, geom, n, mask, weights, level, lanes, out)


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
    mask : numpy.ndarray, shape (P*P,), uint8
        1 on the pixels of a region (row-major).
    weights : numpy.ndarray, shape (n_regions,), float64
        Each region's pixel weight (its float32 ``1 / count``, widened; 0 for an empty one).
    """
    m = matrix.tocsr()
    mask = np.zeros(n_pix * n_pix, np.uint8)
    mask[m.indices] = 1
    weights = np.zeros(m.shape[0])
    rows = np.repeat(np.arange(m.shape[0]), np.diff(m.indptr))
    weights[rows] = m.data.astype(np.float64)
    return mask, weights


@jit
def frames_equal(a, b):
    """Whether two frames of one shape are bit-identical (``a == b`` everywhere; NaN is
    unequal), stopping at the first row with a difference (each row compared without a
    branch, so that it vectorises)."""
    for y in range(a.shape[0]):
        ra = a[y]
        rb = b[y]
        differ = False
        for x in range(a.shape[1]):
            differ |= ra[x] != rb[x]
        if differ:
            return False
    return True
