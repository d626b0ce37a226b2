"""Raw camera frames straight to metrics, in one compiled pass per frame.

What :class:`~dspgd.bench.images.ImagePipeline` followed by a metric of
:mod:`dspgd.bench.images` computes (the ROI, the background, the saturated fraction, the
metric), done by the kernels of :mod:`dspgd.sensors._kernels` on the raw frame itself, into
buffers kept on the metric object and overwritten by the next frame: no image is cut, cast
or allocated. The numbers are the numpy path's to float32 rounding (that path sums in float32
or pairwise; the kernels sum in float64). With ``DSPGD_KERNELS=numpy`` (:mod:`dspgd._jit`), or
for a frame that is not 2-D and real, the numpy path runs.

The methods ``evaluate_raw`` / ``measure_raw`` / ``intensities_raw`` of the metrics call these.
"""

from __future__ import annotations

import functools

import numpy as np

from dspgd import _jit
from dspgd.sensors import _kernels as sk

#: No background / no reference: the kernels' empty arrays.
NO_IMAGE = np.zeros((0, 0), np.float32)
NO_VECTOR = np.zeros(0)


def compiled(raw: np.ndarray) -> bool:
    """Whether a raw frame goes through the kernels.

    Parameters
    ----------
    raw : numpy.ndarray
        The camera frame.

    Returns
    -------
    bool
        True for a 2-D real frame when the compiled kernels are in use.
    """
    return _jit.ENABLED and raw.ndim == 2 and raw.dtype.kind in "uif"


def roi_background(pipeline, shape: tuple[int, int]) -> np.ndarray:
    """The background over the ROI of a raw frame of ``shape``, cached on the pipeline.

    Parameters
    ----------
    pipeline : ImagePipeline
        The camera's pipeline.
    shape : tuple of (int, int)
        ``(H, W)`` of the raw frame.

    Returns
    -------
    numpy.ndarray, shape (height, width) or (0, 0), float32
        What ``pipeline.process`` subtracts (C order), or an empty array without a
        background.
    """
    if pipeline.background is None:
        return NO_IMAGE
    cached = getattr(pipeline, "_bg_cache", None)
    if cached is None or cached[0] != shape or cached[1] is not pipeline.background:
        h, w = pipeline.window(shape)[2:]
        bg = pipeline.background
        if bg.shape[-2:] != (h, w):
            bg = pipeline.crop(bg)
        cached = (shape, pipeline.background, np.ascontiguousarray(bg, np.float32))
        pipeline._bg_cache = cached
    return cached[2]


def level(pipeline) -> float:
    """The saturation level for the kernels.

    Parameters
    ----------
    pipeline : ImagePipeline
        The camera's pipeline.

    Returns
    -------
    float
        ``pipeline.saturation``, or ``inf`` without one.
    """
    return np.inf if pipeline.saturation is None else pipeline.saturation


def saturated(pipeline, raw: np.ndarray) -> float:
    """Fraction of the ROI pixels of a raw 2-D frame at or above the saturation level.

    Parameters
    ----------
    pipeline : ImagePipeline
        The camera's pipeline.
    raw : numpy.ndarray, shape (H, W)
        The raw frame.

    Returns
    -------
    float
        As ``pipeline.process`` reports it (0 without a saturation level).
    """
    if pipeline.saturation is None:
        return 0.0
    cut = pipeline.crop(raw)
    threshold = _level_in(pipeline, cut.dtype)
    if threshold is None:
        return 0.0
    return sk.count_at_or_above(cut, threshold) / cut.size


def _level_in(pipeline, dtype: np.dtype):
    """The saturation level in a frame's dtype (cached on the pipeline): for integer counts
    the smallest count at or above it (None when no count reaches it), so that the
    comparison stays in the frame's type."""
    cached = getattr(pipeline, "_level_cache", None)
    if cached is not None and cached[0] == (dtype, pipeline.saturation):
        return cached[1]
    level = pipeline.saturation
    if dtype.kind in "ui":
        info = np.iinfo(dtype)
        level = None if level > info.max else dtype.type(max(np.ceil(level), info.min))
    pipeline._level_cache = ((dtype, pipeline.saturation), level)
    return level


def focal_metric(metric, raw: np.ndarray, pipeline) -> tuple[float, float]:
    """A :class:`~dspgd.bench.images.FocalMetric` of a raw frame, and its saturation.

    Parameters
    ----------
    metric : FocalMetric
        The metric.
    raw : numpy.ndarray, shape (H, W)
        The camera's frame (counts).
    pipeline : ImagePipeline
        Its ROI, background and saturation level.

    Returns
    -------
    value : float
        ``metric.evaluate(pipeline.process(raw))`` (NaN for a dark frame).
    saturated : float
        The fraction ``pipeline.process`` reports.
    """
    raw = np.asarray(raw)
    if not compiled(raw):
        image, sat = pipeline.process(raw)
        return float(metric.evaluate(image)), sat
    y0, x0, h, w = pipeline.window(raw.shape)
    x, y, inside = metric._coords((h, w))
    ref = metric.strehl_reference if metric.name == "strehl" else metric.sharpness_reference
    bg = roi_background(pipeline, raw.shape)
    if not bg.size:
        bg = _zeros((h, w))
    roi = raw[y0 : y0 + h, x0 : x0 + w]
    value = sk.focal_metric(roi, bg, sk.FOCAL_CODES[metric.name], x, y, inside, ref)
    return float(value), saturated(pipeline, raw)


@functools.cache
def _zeros(shape: tuple[int, int]) -> np.ndarray:
    """A read-only float32 zero background of ``shape`` (one per shape)."""
    z = np.zeros(shape, np.float32)
    z.setflags(write=False)
    return z


def _sh_buffers(sh) -> dict:
    """Output buffers and the references in float64 (re-read when they are replaced)."""
    b = getattr(sh, "_kernel_buffers", None)
    if b is None or b["ref_of"] is not sh.reference or b["j2_of"] is not sh.j2_reference:
        s, n = sh.n_valid, sh.grid.n_lenslets
        cent, sr, j2 = np.zeros((2, s)), np.zeros(s), np.zeros(s)
        j2ref = NO_VECTOR
        if sh.j2_reference is not None:
            j2ref = np.ascontiguousarray(sh.j2_reference, np.float64)
        b = {
            "ref_of": sh.reference,
            "j2_of": sh.j2_reference,
            "ref": np.ascontiguousarray(sh.reference, np.float64).reshape(2, s),
            "j2ref": j2ref,
            "valid": np.ascontiguousarray(sh.valid_indices, np.int64),
            "work": np.zeros((6, n * n)),
            "out": {"centroids": cent, "sr": sr, "j2": j2},
        }
        sh._kernel_buffers = b
    return b


def shack_hartmann(sh, raw: np.ndarray, pipeline) -> tuple[dict[str, np.ndarray], float]:
    """:class:`~dspgd.bench.images.ShackHartmannImage` metrics of a raw frame.

    Parameters
    ----------
    sh : ShackHartmannImage
        The registered grid, threshold and references.
    raw : numpy.ndarray, shape (H, W)
        The camera's frame (counts).
    pipeline : ImagePipeline
        Its ROI, background and saturation level.

    Returns
    -------
    metrics : dict of str to numpy.ndarray
        As ``sh.measure(pipeline.process(raw))``, float64: ``sh``'s buffers, overwritten by
        the next call.
    saturated : float
        The fraction ``pipeline.process`` reports.
    """
    raw = np.asarray(raw)
    if not compiled(raw):
        image, sat = pipeline.process(raw)
        return sh.measure(image), sat
    b = _sh_buffers(sh)
    y0, x0 = pipeline.window(raw.shape)[:2]
    gy, gx = sh.grid.origin
    size = sh.grid.pixels
    span = sh.grid.n_lenslets * size
    bg = roi_background(pipeline, raw.shape)
    if bg.size:
        bg = bg[gy : gy + span, gx : gx + span]
    cells = raw[y0 + gy : y0 + gy + span, x0 + gx : x0 + gx + span]
    out = b["out"]
    sk.shack_hartmann_into(
        cells, bg, sh.grid.n_lenslets, size, b["valid"], sh.threshold, b["ref"], b["j2ref"],
        b["work"], out["centroids"], out["sr"], out["j2"],
    )  # fmt: skip
    return out, saturated(pipeline, raw)


def pdi(image_map, raw: np.ndarray, pipeline) -> tuple[np.ndarray, float]:
    """:class:`~dspgd.bench.images.PDIImage` region intensities of a raw interferogram.

    Parameters
    ----------
    image_map : PDIImage
        The region map.
    raw : numpy.ndarray, shape (H, W)
        The camera's frame (counts).
    pipeline : ImagePipeline
        Its ROI (``P x P``), background and saturation level.

    Returns
    -------
    intensities : numpy.ndarray, shape (n_regions,), float64
        ``image_map.intensities(pipeline.process(raw))``: a buffer the next call overwrites.
    saturated : float
        The fraction ``pipeline.process`` reports.
    """
    raw = np.asarray(raw)
    p = image_map.pupil.n_pix
    y0, x0, h, w = pipeline.window(raw.shape)
    if not compiled(raw) or (h, w) != (p, p):
        image, sat = pipeline.process(raw)
        return image_map.intensities(image), sat
    if getattr(image_map, "_weights", None) is None:
        image_map._weights = sk.block_map(image_map.regions.matrix, p)
        image_map._out = np.zeros(image_map.size)
    n = image_map.regions.grid[0]
    bg = roi_background(pipeline, raw.shape)
    sk.block_means_into(raw, y0, x0, bg, n, p // n, image_map._weights, image_map._out)
    return image_map._out, saturated(pipeline, raw)
