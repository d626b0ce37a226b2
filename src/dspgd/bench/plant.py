"""The bench as a :class:`dspgd.plant.Plant`: one mirror, one focal-plane camera, optionally
one wavefront-sensor camera.

One frame = clip the command vector into the range, convert it to device units, apply it,
wait the settle time, grab the focal-plane camera (and the wavefront-sensor camera), check the
frames (:class:`~dspgd.bench.safety.Watchdog`) and turn them into the global metric and the
local metrics; a metric that is not finite (a frame with no light: 0 / 0) raises
:class:`~dspgd.errors.SafetyError` at once. Every frame is timestamped;
:meth:`BenchPlant.statistics` reports the loop rate and the latency (apply to last image
received).

Local metrics (``local``): a :class:`PDILocal` (region intensities, maximised) or a
:class:`ShackHartmannLocal` (``S_r`` minimised or ``J2`` maximised, per subaperture or, with a
membership matrix from the calibration, combined per actuator as the simulation's ``"rss"``
reduction). With a Shack-Hartmann the plant also returns the slopes (spot displacements in
pixels, for the wavefront-conjugation baseline).
"""

from __future__ import annotations

import math
import time

import numpy as np
import scipy.sparse as sparse

from dspgd import _jit
from dspgd.bench.images import FocalMetric, ImagePipeline, PDIImage, ShackHartmannImage
from dspgd.bench.safety import CommandUnits, Watchdog
from dspgd.errors import SafetyError
from dspgd.optics._kernels import device_pattern_into
from dspgd.plant.protocol import Reading
from dspgd.sensors import _kernels as sk


class PDILocal:
    """PDI region intensities as local metrics (maximised).

    Parameters
    ----------
    pdi : PDIImage
        The region map of the interferogram.
    """

    maximize = True

    def __init__(self, pdi: PDIImage) -> None:
        self.pdi = pdi
        self.size = pdi.size

    def evaluate(self, image: np.ndarray) -> tuple[np.ndarray, None]:
        """Local metrics of one interferogram.

        Parameters
        ----------
        image : numpy.ndarray
            The processed wavefront-sensor frame.

        Returns
        -------
        values : numpy.ndarray, shape (size,), float64
            The local metrics.
        centroids : None
            A PDI has no slopes.
        """
        return self.pdi.intensities(image), None

    def evaluate_raw(self, raw: np.ndarray, pipeline: ImagePipeline):
        """:meth:`evaluate` of ``pipeline.process(raw)`` in one pass, and the saturation.

        Parameters
        ----------
        raw : numpy.ndarray
            The raw wavefront-sensor frame.
        pipeline : ImagePipeline
            Its ROI, background and saturation level.

        Returns
        -------
        values : numpy.ndarray, shape (size,), float64
            The local metrics (a buffer the next frame overwrites).
        centroids : None
            A PDI has no slopes.
        saturated : float
            Fraction of saturated ROI pixels.
        """
        values, sat = self.pdi.intensities_raw(raw, pipeline)
        return values, None, sat


class ShackHartmannLocal:
    """Shack-Hartmann local metrics from camera images.

    Parameters
    ----------
    sh : ShackHartmannImage
        The :class:`ShackHartmannImage` (registered grid, threshold, reference).
    kind : {"sr", "j2"}, default "sr"
        ``"sr"`` (Eq. 18, minimised) or ``"j2"`` (maximised).
    membership : numpy.ndarray, shape (n_actuators, n_valid), optional
        Optional ``(n_actuators, n_valid)`` 0/1 matrix from the calibration: actuator ``c``
        gets the root sum of squares of the ``S_r`` (or the sum of the ``J2``) of the
        subapertures it moves (the simulation's ``"rss"`` reduction, Eq. 29). None: one
        metric per valid subaperture.
    """

    def __init__(
        self, sh: ShackHartmannImage, kind: str = "sr", membership: np.ndarray | None = None
    ) -> None:
        if kind not in ("sr", "j2"):
            raise ValueError(f"kind={kind!r}: allowed 'sr', 'j2'")
        self.sh = sh
        self.kind = kind
        self.maximize = kind == "j2"
        self.membership = None if membership is None else np.asarray(membership, np.float64)
        self.size = sh.n_valid if membership is None else self.membership.shape[0]
        # sparse: an actuator touches at most a few subapertures (O(nnz), no BLAS threads)
        self._member = None if membership is None else sparse.csr_matrix(self.membership)

    def evaluate(self, image: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Local metrics and centroids of one Shack-Hartmann frame.

        Parameters
        ----------
        image : numpy.ndarray
            The processed wavefront-sensor frame.

        Returns
        -------
        values : numpy.ndarray, shape (size,), float64
            The local metrics.
        centroids : numpy.ndarray, shape (2, n_valid), float64
            Centroids in pixels from the reference.
        """
        return self._reduce(self.sh.measure(image))

    def _reduce(self, m: dict[str, np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
        values = np.asarray(m[self.kind], np.float64)
        if self.membership is not None:
            if self.kind == "sr":
                values = np.sqrt(self._member @ np.square(values))
            else:
                values = self._member @ values
        return values, np.asarray(m["centroids"], np.float64)

    def evaluate_raw(self, raw: np.ndarray, pipeline: ImagePipeline):
        """:meth:`evaluate` of ``pipeline.process(raw)`` in one pass, and the saturation.

        Parameters
        ----------
        raw : numpy.ndarray
            The raw wavefront-sensor frame.
        pipeline : ImagePipeline
            Its ROI, background and saturation level.

        Returns
        -------
        values : numpy.ndarray, shape (size,), float64
            The local metrics (without a membership matrix, a buffer the next frame
            overwrites).
        centroids : numpy.ndarray, shape (2, n_valid), float64
            Centroids in pixels from the reference (a buffer, likewise).
        saturated : float
            Fraction of saturated ROI pixels.
        """
        m, sat = self.sh.measure_raw(raw, pipeline)
        values, cent = self._reduce(m)
        return values, cent, sat


#: Frames whose latencies :meth:`BenchPlant.statistics` keeps for the median and the p99.
LATENCY_WINDOW = 1 << 16


class FrameTimes:
    """Frame latencies in a fixed ring (no allocation per frame): the count, the total and
    the largest of all frames, the latencies of the last :data:`LATENCY_WINDOW` frames."""

    def __init__(self) -> None:
        self._ring = np.zeros(LATENCY_WINDOW)
        self.count = 0
        self.total = 0.0
        self.largest = 0.0
        self.last = 0.0

    def add(self, latency: float, stamp: float) -> None:
        """Record one frame: its latency (s) and when it ended (``perf_counter`` s)."""
        self._ring[self.count % LATENCY_WINDOW] = latency
        self.count += 1
        self.total += latency
        self.largest = max(self.largest, latency)
        self.last = stamp

    def window(self) -> np.ndarray:
        """The latencies of the last ``min(count, LATENCY_WINDOW)`` frames (s)."""
        return self._ring[: min(self.count, LATENCY_WINDOW)]


class BenchPlant:
    """A lab bench behind the :class:`dspgd.plant.Plant` interface (``batch = 1``).

    Parameters
    ----------
    mirror : MicroscopeMirror
        Device with ``name``, ``n_actuators``, ``apply(pattern)`` (:mod:`dspgd.bench.devices`).
    camera : MicroscopeCamera
        Focal-plane camera (``name``, ``grab() -> (image, timestamp)``): the global metric.
    units : CommandUnits
        :class:`CommandUnits` of the mirror (gain, flat offset, range, stroke).
    metric : FocalMetric, optional
        :class:`FocalMetric` computed on the processed focal-plane frame.
    camera_pipeline : ImagePipeline, optional
        :class:`ImagePipeline` (ROI, background, saturation) of the focal-plane camera.
    wfs : MicroscopeCamera, optional
        Wavefront-sensor camera (``name``, ``grab() -> (image, timestamp)``).
    wfs_pipeline : ImagePipeline, optional
        Its :class:`ImagePipeline`.
    local : PDILocal or ShackHartmannLocal, optional
        Its local-metric adapter (:class:`PDILocal` or :class:`ShackHartmannLocal`).
    local_to_command : numpy.ndarray, shape (local_size, n_commands), optional
        Registration ``(local_size, n_commands)`` from the calibration (None: identity).
    settle_time : float, default 0.0
        Seconds between applying a pattern and triggering the cameras.
    max_step : float, optional
        Largest change of a command per controller iteration (rad), passed to the
        controllers as ``plant.max_step``; None: unlimited.
    watchdog : Watchdog, optional
        :class:`Watchdog` (stale / frozen / saturated frames).
    dry_run : bool, default False
        Exercise the devices without closing the loop: every frame applies the flat pattern,
        triggers and grabs the cameras and computes the metrics; the controller's commands are
        checked and clipped but never sent.
    """

    batch = 1

    def __init__(
        self,
        mirror,
        camera,
        units: CommandUnits,
        metric: FocalMetric | None = None,
        camera_pipeline: ImagePipeline | None = None,
        wfs=None,
        wfs_pipeline: ImagePipeline | None = None,
        local=None,
        local_to_command: np.ndarray | None = None,
        settle_time: float = 0.0,
        max_step: float | None = None,
        watchdog: Watchdog | None = None,
        dry_run: bool = False,
    ) -> None:
        self.mirror = mirror
        self.camera = camera
        self.n_commands = int(mirror.n_actuators)
        if units.n != self.n_commands:
            raise ValueError(f"units are for {units.n} actuators: the mirror has {self.n_commands}")
        self.units = units
        self.metric = metric or FocalMetric()
        self.metric_maximize = self.metric.maximize
        self.camera_pipeline = camera_pipeline or ImagePipeline()
        self.wfs = wfs
        self.wfs_pipeline = wfs_pipeline or ImagePipeline()
        self.local = local
        self.local_size = None if local is None else int(local.size)
        self.local_maximize = None if local is None else bool(local.maximize)
        self.local_to_command = local_to_command
        self.settle_time = float(settle_time)
        self.max_step = max_step
        self.watchdog = watchdog or Watchdog()
        self.dry_run = bool(dry_run)
        #: ``(lo, hi)`` in radians, ``(n_commands,)`` each: the controllers' range.
        self.command_range = units.range
        self.clipped = 0
        self.frames = 0
        self.last_applied = np.zeros(self.n_commands)
        self._applied = np.zeros(self.n_commands)
        self._pattern = np.zeros(self.n_commands)
        self._readings: dict[int, Reading] = {}
        self._timing = FrameTimes()
        #: Per frame of the last :meth:`measure` call: camera timestamps (s).
        self.last_timestamps: list[float] = []
        #: Mean local metrics of the frames of the last :meth:`measure` call (or None).
        self.last_local: np.ndarray | None = None
        self._t0: float | None = None

    # ------------------------------------------------------------------ device actions
    def apply(self, u: np.ndarray) -> np.ndarray:
        """Check, clip and apply radian commands.

        Parameters
        ----------
        u : numpy.ndarray, shape (n_commands,)
            Commands in rad.

        Returns
        -------
        numpy.ndarray, shape (n_commands,), float64
            What was applied (rad): clipped, zero in a dry run.

        Raises
        ------
        SafetyError
            When a command is NaN or infinite (nothing is applied).
        """
        u = np.asarray(u, dtype=np.float64).reshape(self.n_commands)
        if not np.all(np.isfinite(u)):
            raise SafetyError("commands contain NaN or inf: not applied")
        c, n_out = self.units.clip(u)
        self.clipped += n_out
        if self.dry_run:
            c = np.zeros(self.n_commands)
        pattern = np.clip(self.units.to_device(c), *self.units.device_range)
        self.mirror.apply(pattern)
        self.last_applied = c
        return c

    def flat(self) -> None:
        """Apply the flat pattern (``u = 0``, the offset)."""
        self.mirror.apply(np.clip(self.units.offset, *self.units.device_range))
        self.last_applied = np.zeros(self.n_commands)

    def reset(self) -> None:
        """Apply the flat pattern (see :meth:`flat`)."""
        self.flat()

    def grab(self, camera, pipeline: ImagePipeline) -> tuple[np.ndarray, float]:
        """Grab, process and check one frame of a camera.

        Parameters
        ----------
        camera : MicroscopeCamera or CallableCamera
            Any camera with ``name`` and ``grab() -> (image, timestamp)``.
        pipeline : ImagePipeline
            Its ROI, background and saturation level.

        Returns
        -------
        image : numpy.ndarray, float32
            The processed frame.
        timestamp : float
            The camera's time stamp (s).
        """
        raw, stamp = camera.grab()
        image, sat = pipeline.process(raw)
        self.watchdog.check(camera.name, image, stamp, sat)
        return image, stamp

    # ------------------------------------------------------------------ Plant interface
    def frame(self, u: np.ndarray) -> tuple[float, np.ndarray | None, np.ndarray | None, float]:
        """One frame: apply ``u``, wait ``settle_time``, grab and evaluate the cameras.

        Parameters
        ----------
        u : numpy.ndarray, shape (n_commands,)
            Commands in rad.

        Returns
        -------
        metric : float
            The global metric of the focal-plane frame (finite).
        local : numpy.ndarray or None
            The local metrics (None without a wavefront sensor).
        centroids : numpy.ndarray or None
            Shack-Hartmann centroids (None without one).
        timestamp : float
            The focal-plane camera's time stamp (s).

        Raises
        ------
        SafetyError
            For a non-finite command, a metric or a local metric that is not finite, or
            ``max_bad_frames`` bad frames in a row.
        """
        start = time.perf_counter()
        if self._t0 is None:
            self._t0 = start
        self._apply_frame(u)
        if self.settle_time > 0:
            while time.perf_counter() - start < self.settle_time:
                pass
        raw, stamp = self.camera.grab()
        metric, sat = self.metric.evaluate_raw(raw, self.camera_pipeline)
        self.watchdog.check(self.camera.name, raw, stamp, sat)
        if not math.isfinite(metric):
            raise SafetyError(
                f"{self.camera.name}: metric {self.metric.name} = {metric} (a frame with no "
                "light, or a background above the signal)"
            )
        local = cent = None
        if self.local is not None:
            wraw, wstamp = self.wfs.grab()
            local, cent, wsat = self.local.evaluate_raw(wraw, self.wfs_pipeline)
            self.watchdog.check(self.wfs.name, wraw, wstamp, wsat)
            if not (sk.all_finite(local) if _jit.ENABLED else np.all(np.isfinite(local))):
                raise SafetyError(
                    f"{self.wfs.name}: {np.count_nonzero(~np.isfinite(local))} local metrics are "
                    "not finite (a frame with no light on the sensor)"
                )
        end = time.perf_counter()
        self._timing.add(end - start, end)
        self.frames += 1
        return metric, local, cent, stamp

    def _apply_frame(self, u: np.ndarray) -> None:
        """:meth:`apply` into the plant's buffers (the kernel
        :func:`~dspgd.optics._kernels.device_pattern_into`; the numpy :meth:`apply` without
        the compiled kernels). The pattern handed to the mirror is rewritten every frame: a
        mirror that keeps it must copy it (over Pyro it is a copy)."""
        if not _jit.ENABLED or self.dry_run:
            self.apply(u)
            return
        units = self.units
        lo, hi = units.range
        n_out = device_pattern_into(
            u, lo, hi, units.gain, units.offset, *units.device_range, self._applied,
            self._pattern,
        )  # fmt: skip
        if n_out < 0:
            raise SafetyError("commands contain NaN or inf: not applied")
        self.clipped += n_out
        self.mirror.apply(self._pattern)
        self.last_applied = self._applied

    def _reading(self, k: int) -> Reading:
        """The :class:`Reading` of a ``K``-frame call: kept and refilled for ``K <= 2`` (the
        steady state), new for a longer call (a calibration)."""
        r = self._readings.get(k)
        if r is None:
            r = Reading(metric=np.zeros((1, k)))
            if self.local is not None:
                r.local = np.zeros((1, k, self.local_size))
                if isinstance(self.local, ShackHartmannLocal):
                    r.slopes = np.zeros((1, k, 2, self.local.sh.n_valid))
            if k <= 2:
                self._readings[k] = r
        return r

    def measure(self, commands: np.ndarray) -> Reading:
        """Apply ``K`` command vectors, one frame each (the :class:`dspgd.plant.Plant` call).

        Parameters
        ----------
        commands : numpy.ndarray, shape (1, K, n_commands)
            Commands in rad.

        Returns
        -------
        Reading
            ``metric`` ``(1, K)``, ``local`` ``(1, K, local_size)`` and ``slopes`` (the
            Shack-Hartmann centroids, pixels) where the bench has them. For ``K <= 2`` its
            arrays are the plant's buffers, refilled by the next call.
        """
        c = np.asarray(commands, dtype=np.float64)
        if c.ndim != 3 or c.shape[0] != 1 or c.shape[2] != self.n_commands:
            raise ValueError(f"commands has shape {c.shape}: expected (1, K, {self.n_commands})")
        k = c.shape[1]
        reading = self._reading(k)
        stamps = self.last_timestamps
        stamps.clear()
        for f in range(k):
            j, loc, ce, t = self.frame(c[0, f])
            reading.metric[0, f] = j
            if loc is not None:
                reading.local[0, f] = loc
                if reading.slopes is not None:
                    reading.slopes[0, f] = ce
            stamps.append(t)
        if self.local is not None:
            if self.last_local is None or self.last_local.shape != (self.local_size,):
                self.last_local = np.zeros(self.local_size)
            _mean_of_rows(reading.local[0], self.last_local)
        return reading

    # ------------------------------------------------------------------ diagnostics
    def statistics(self) -> dict[str, float]:
        """Loop rate and frame latency so far.

        Returns
        -------
        dict of str to float
            ``frames``, ``rate`` (frames/s) and the latency in s: ``latency_mean``,
            ``latency_median``, ``latency_p99``, ``latency_max`` (only ``frames`` before the
            first frame).
        """
        t = self._timing
        if t.count == 0:
            return {"frames": 0}
        lat = t.window()
        span = t.last - self._t0
        return {
            "frames": int(t.count),
            "rate": float(t.count / span) if span > 0 else float("nan"),
            "latency_mean": float(t.total / t.count),
            "latency_median": float(np.median(lat)),
            "latency_p99": float(np.percentile(lat, 99)),
            "latency_max": float(t.largest),
            "clipped": int(self.clipped),
            "bad_frames": int(self.watchdog.bad_total),
        }


def _mean_rows_numpy(rows: np.ndarray, out: np.ndarray) -> np.ndarray:
    """``rows.mean(axis=0)`` into ``out`` without a temporary (older numpy's mean with ``out``
    of another dtype allocates one): the rows added in order, then divided by their count,
    as numpy's reduction over the first axis does."""
    np.copyto(out, rows[0])
    for row in rows[1:]:
        np.add(out, row, out=out)
    np.divide(out, rows.shape[0], out=out)
    return out


@_jit.jit
def _mean_rows_compiled(rows, out):
    """:func:`_mean_rows_numpy` in one compiled pass (the same additions in the same order,
    then the same division: the same bits)."""
    k = rows.shape[0]
    for i in range(rows.shape[1]):
        acc = rows[0, i]
        for r in range(1, k):
            acc += rows[r, i]
        out[i] = acc / k
    return out


#: ``rows.mean(axis=0)`` into ``out`` (``rows`` ``(K, n)``, ``out`` ``(n,)``, float64).
_mean_of_rows = _jit.pick(_mean_rows_compiled, _mean_rows_numpy)
