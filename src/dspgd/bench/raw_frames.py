"""Raw camera frames straight to metrics, in one compiled pass per frame.

What :class:`~dspgd.bench.images.ImagePipeline` followed by a metric of
:mod:`dspgd.bench.images` computes (the ROI, the background, the saturated fraction, the
metric), done by the kernels of :mod:`dspgd.sensors._kernels` on the raw frame itself, in
one pass that also counts the saturated pixels, into buffers kept on the metric object and
overwritten by the next frame: no image is cut, cast or allocated. The numbers are the numpy
path's to float32 rounding (that path sums in float32 or pairwise; the kernels sum in
float64). With ``DSPGD_KERNELS=numpy`` (:mod:`dspgd._jit`), or for a frame that is not 2-D
and real (or whose lenslet grid does not fit in the ROI), the numpy path runs.

What a frame's kernel call needs besides the frame (the ROI, the background, the saturation
level in the frame's dtype, the buffers) is kept on the metric object as a :class:`Plan`,
rebuilt when the frame's shape or dtype or the pipeline changes.

The methods ``evaluate_raw`` / ``measure_raw`` / ``intensities_raw`` of the metrics call these.
"""

from __future__ import annotations

import numpy as np

from dspgd import _jit
from dspgd.sensors import _kernels as sk


def compiled(raw: np.ndarray) -> bool:
    """Whether a raw frame goes through the kernels.

    Parameters
    ----------
    raw : numpy.ndarray
        The camera frame.

    Returns
    -------
    bool
        True for a 2-D real frame (not float16) when the compiled kernels are in use.
    """
    return _jit.ENABLED and raw.ndim == 2 and raw.dtype.kind in "uif" and raw.dtype != np.float16


def roi_background(pipeline, shape: tuple[int, int]) -> np.ndarray | None:
    """The background over the ROI of a raw frame of ``shape``.

    Parameters
    ----------
    pipeline : ImagePipeline
        The camera's pipeline.
    shape : tuple of (int, int)
        ``(H, W)`` of the raw frame.

    Returns
    -------
    numpy.ndarray, shape (height, width), float32, or None
        What ``pipeline.process`` subtracts (C order); None without a background.
    """
    if pipeline.background is None:
        return None
    h, w = pipeline.window(shape)[2:]
    bg = pipeline.background
    if bg.shape[-2:] != (h, w):
        bg = pipeline.crop(bg)
    return np.ascontiguousarray(bg, np.float32)


def level_in(pipeline, dtype: np.dtype) -> tuple[object, bool]:
    """The saturation level for the kernels, in a frame's dtype.

    Parameters
    ----------
    pipeline : ImagePipeline
        The camera's pipeline.
    dtype : numpy.dtype
        The raw frame's dtype.

    Returns
    -------
    level : scalar
        For integer counts the smallest count at or above ``pipeline.saturation`` (so that
        the comparison stays in the frame's type), for floats the level itself; 0 when it
        is not used.
    used : bool
        False without a saturation level, or when no count of ``dtype`` reaches it (the
        fraction is then 0).
    """
    level = pipeline.saturation
    if level is None:
        return dtype.type(0), False
    if dtype.kind in "ui":
        info = np.iinfo(dtype)
        if level > info.max:
            return dtype.type(0), False
        return dtype.type(max(np.ceil(level), info.min)), True
    return level, True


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
    level, used = level_in(pipeline, raw.dtype)
    if not used:
        return 0.0
    cut = pipeline.crop(raw)
    return sk.count_at_or_above(cut, level) / cut.size


class Plan:
    """The constants of one metric's kernel call for frames of one shape and dtype.

    Parameters
    ----------
    pipeline : ImagePipeline
        The camera's pipeline (the plan holds for it as long as its ROI, background and
        saturation level are those it was built with).
    raw : numpy.ndarray, shape (H, W)
        A frame of the camera.

    Attributes
    ----------
    window : tuple of int
        The ROI ``(y0, x0, h, w)``.
    geom : numpy.ndarray, shape (7,), int64
        ``(W, y0, x0, h, w, 0, 0)``: the frame's row length and the ROI (the kernels' layout;
        the last two are set by the metric).
    background : numpy.ndarray, shape (h, w), float32, or None
        The ROI's background.
    level : scalar
        The saturation level in the frame's dtype (:func:`level_in`).
    scale : float
        ``1 / (h * w)`` where the level is used, else 0: the saturated fraction per pixel.
    """

    def __init__(self, pipeline, raw: np.ndarray, inputs: tuple = ()) -> None:
        self.shape, self.dtype = raw.shape, raw.dtype
        self.roi, self.saturation = pipeline.roi, pipeline.saturation
        self.pipeline = pipeline
        self.background_of = pipeline.background
        self.inputs = inputs
        #: Whether the frames go through the kernels (else the numpy path).
        self.kernel = compiled(raw)
        if not self.kernel:
            return
        self.window = tuple(int(v) for v in pipeline.window(raw.shape))
        y0, x0, h, w = self.window
        self.geom = np.array([raw.shape[1], y0, x0, h, w, 0, 0], np.int64)
        self.background = roi_background(pipeline, raw.shape)
        self.level, used = level_in(pipeline, raw.dtype)
        self.scale = 1.0 / (h * w) if used else 0.0
        # a ROI that leaves the frame: the numpy path (it clips the ROI)
        self.kernel = y0 >= 0 and x0 >= 0 and y0 + h <= raw.shape[0] and x0 + w <= raw.shape[1]

    def holds(self, pipeline, raw: np.ndarray, inputs: tuple = ()) -> bool:
        """Whether the plan is still the one for ``raw`` through ``pipeline``, with the
        metric's own ``inputs`` (the same objects it was built from)."""
        return (
            pipeline is self.pipeline
            and pipeline.background is self.background_of
            and raw.shape == self.shape
            and raw.dtype == self.dtype
            and pipeline.roi == self.roi
            and pipeline.saturation == self.saturation
            and len(inputs) == len(self.inputs)
            and all(a is b for a, b in zip(inputs, self.inputs, strict=True))
        )


def _plan(owner, pipeline, raw: np.ndarray, build, inputs: tuple = ()) -> Plan:
    """``owner``'s plan for ``raw``: the kept one while it holds, else a new one that
    ``build(owner, plan)`` completes (it returns False where the frames take the numpy
    path). ``inputs``: the owner's arrays the plan copies (a new object, a new plan)."""
    plan = getattr(owner, "_raw_plan", None)
    if plan is None or not plan.holds(pipeline, raw, inputs):
        plan = Plan(pipeline, raw, inputs)
        plan.kernel = plan.kernel and build(owner, plan)
        owner._raw_plan = plan
    return plan


def _flat(raw: np.ndarray) -> np.ndarray:
    """The frame as the sweeps read it: flattened (a view of a C-ordered frame)."""
    return raw.reshape(-1)


def _focal_plan(metric, plan: Plan) -> bool:
    """Complete a focal-metric plan: the pixel coordinates, a zero background for none,
    the scratch."""
    h, w = plan.window[2:]
    plan.coords = metric._coords((h, w))
    if plan.background is None:
        plan.background = np.zeros((h, w), np.float32)
    plan.lanes = np.zeros(w)
    plan.code = sk.FOCAL_CODES[metric.name]
    return True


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
    p = _plan(metric, pipeline, raw, _focal_plan)
    if not p.kernel:
        image, sat = pipeline.process(raw)
        return float(metric.evaluate(image)), sat
    x, y, inside = p.coords
    ref = metric.strehl_reference if p.code == 4 else metric.sharpness_reference
    value, count = sk.focal_metric(
        raw, p.geom, p.background, p.code, x, y, inside, ref, p.level, p.lanes
    )
    return value, count * p.scale


def _sh_plan(sh, plan: Plan) -> bool:
    """Complete a Shack-Hartmann plan: the grid's square in the ROI, the references in
    float64, the buffers (False when the square does not fit in the ROI)."""
    gy, gx = (int(v) for v in sh.grid.origin)
    n, size = int(sh.grid.n_lenslets), int(sh.grid.pixels)
    span = n * size
    h, w = plan.window[2:]
    if gy < 0 or gx < 0 or gy + span > h or gx + span > w:
        return False
    s = sh.n_valid
    plan.geom[5:] = gy, gx
    plan.n, plan.size = n, size
    plan.sweep = sk.cell_sweep(size)
    if plan.background is not None:
        plan.background = plan.background.reshape(-1)
    refs = np.ones((3, s))
    refs[:2] = np.asarray(sh.reference, np.float64).reshape(2, s)
    if sh.j2_reference is not None:
        refs[2] = np.asarray(sh.j2_reference, np.float64)
    plan.refs = refs
    plan.valid = np.ascontiguousarray(sh.valid_indices, np.int64)
    plan.lanes = np.zeros((sk.SH_LANES, span))
    plan.work = np.zeros((6, n * n))
    plan.buffer = np.zeros((4, s))
    plan.out = {"centroids": plan.buffer[:2], "sr": plan.buffer[2], "j2": plan.buffer[3]}
    return True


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
    p = _plan(sh, pipeline, raw, _sh_plan, (sh.reference, sh.j2_reference))
    if not p.kernel:
        image, sat = pipeline.process(raw)
        return sh.measure(image), sat
    count = p.sweep(
        _flat(raw), p.background, p.geom, p.n, sh.threshold, p.level, p.lanes, p.work,
        p.valid, p.refs, p.buffer,
    )  # fmt: skip
    return p.out, count * p.scale


def _pdi_plan(image_map, plan: Plan) -> bool:
    """Complete a PDI plan: the block size, the aperture mask and weights, the buffers
    (False when the ROI is not the map's ``P x P``)."""
    n_pix = image_map.pupil.n_pix
    if plan.window[2:] != (n_pix, n_pix):
        return False
    plan.n = int(image_map.regions.grid[0])
    plan.sweep = sk.block_sweep(n_pix // plan.n)
    plan.mask, plan.weights = sk.block_map(image_map.regions.matrix, n_pix)
    if plan.background is not None:
        plan.background = plan.background.reshape(-1)
    plan.lanes = np.zeros(n_pix)
    plan.out = np.zeros(image_map.size)
    return True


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
    p = _plan(image_map, pipeline, raw, _pdi_plan)
    if not p.kernel:
        image, sat = pipeline.process(raw)
        return image_map.intensities(image), sat
    count = p.sweep(
        _flat(raw), p.background, p.geom, p.n, p.mask, p.weights, p.level, p.lanes, p.out
    )
    return p.out, count * p.scale
