"""The simulated plant: turbulence + deformable mirror + far-field detector + wavefront sensors.

:class:`SimulatedPlant` implements the :mod:`dspgd.plant` interface for ``B`` realizations at
once. The residual wavefront of a frame is ``phi_turbulence(frame) + phi_mirror(u)``; the
controller learns ``u`` such that the mirror cancels the turbulence.

What the controller gets per frame: the global far-field metric (any of
:data:`dspgd.optics.far_field.METRICS`), optionally local metrics from a sensor adapter
(:class:`PDIIntensity`, :class:`SubapertureRadius`, :class:`SubapertureSharpness`) and the
Shack-Hartmann slopes, all with the measurement noise of :class:`NoiseModel` added.
What the controller never gets: :meth:`SimulatedPlant.evaluate` computes the honest
diagnostics (true Strehl of the residual wavefront, residual RMS, its Zernike content) for the
run recorder, without costing a frame.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from dspgd._linalg import rowwise_matmul
from dspgd._validation import check_choice, check_real
from dspgd.aberrations import AberrationSource
from dspgd.optics.deformable_mirror import DeformableMirror
from dspgd.optics.far_field import FarField, get_metric
from dspgd.optics.fourier import single_thread_blas
from dspgd.optics.zernike import ZernikeBasis
from dspgd.plant import Reading
from dspgd.random import BatchRNG


def _cell_overlap(n_sensor: int, n_mirror: int, geometry: str) -> np.ndarray:
    """1-D overlap of sensor cells with actuator cells on the unit pupil width, divided by the
    in-pupil width of each actuator cell: shape ``(n_sensor, n_mirror)``."""
    s = np.arange(n_sensor + 1) / n_sensor
    if geometry == "centred":  # actuator m at the centre of cell [m, m+1] / n_mirror
        lo, hi = np.arange(n_mirror) / n_mirror, np.arange(1, n_mirror + 1) / n_mirror
    else:  # "fried": n_mirror = N + 1 actuators on the corners m / N of an N-cell grid
        c = np.arange(n_mirror) / (n_mirror - 1)
        half = 0.5 / (n_mirror - 1)
        lo, hi = np.clip(c - half, 0, 1), np.clip(c + half, 0, 1)
    overlap = np.clip(np.minimum(s[1:, None], hi) - np.maximum(s[:-1, None], lo), 0, None)
    return overlap / (hi - lo)


def registration_matrix(n_sensor: int, n_mirror: int, geometry: str = "centred") -> np.ndarray:
    """Registration of an ``n_sensor x n_sensor`` sensor on an ``n_mirror x n_mirror`` mirror.

    Entry ``(l, c)`` is the fraction of the cell of actuator ``c`` covered by sensor cell ``l``
    (row-major grids over the pupil square), shape ``(n_sensor**2, n_mirror**2)``; each column
    sums to 1.

    ``geometry="centred"``: actuator ``c`` sits at the centre of cell ``c`` of a regular
    ``n_mirror`` split (the paper's matched layout). A matched pair gives the identity; a
    sensor finer than the mirror averages the sensor cells inside each actuator cell (the
    weights ``a_nk`` of Eq. 28); a coarser sensor gives the 0/1 groups of Eq. 26.

    ``geometry="fried"``: ``n_mirror = N + 1`` actuators on the corners of an ``N x N`` cell
    grid (Fried geometry); each actuator's cell is centred on its corner, so with an
    ``N x N`` sensor it averages the (up to) four subapertures around it."""
    check_choice("geometry", geometry, ("centred", "fried"))
    if geometry == "fried" and n_mirror < 2:
        raise ValueError(f"n_mirror={n_mirror}: the Fried geometry needs >= 2 actuators across")
    o = _cell_overlap(n_sensor, n_mirror, geometry)
    return np.kron(o, o)


def _normalize_columns(matrix: np.ndarray) -> np.ndarray:
    total = matrix.sum(axis=0, keepdims=True)
    return np.divide(matrix, total, out=np.zeros_like(matrix), where=total > 0)


class PDIIntensity:
    """Local metrics from a point-diffraction interferometer: per-region fringe intensity
    (DSPGD2-PDI, maximised). The PDI's regions are an ``n_sensor x n_sensor`` block split."""

    maximize = True

    def __init__(self, pdi, n_sensor: int, n_mirror: int) -> None:
        self.pdi = pdi
        self.n_sensor = n_sensor
        self.size = n_sensor**2
        self.registration = registration_matrix(n_sensor, n_mirror)

    def evaluate(
        self, phase: np.ndarray, rng: BatchRNG | None = None, noise: bool = True
    ) -> np.ndarray:
        return self.pdi.measure(phase, rng=rng, noise=noise).intensity


class _ShackHartmannLocal:
    """A per-subaperture Shack-Hartmann quantity as local metrics (see the subclasses)."""

    maximize: bool

    def __init__(
        self, sh, n_mirror: int, reduction: str = "rss", geometry: str = "centred"
    ) -> None:
        check_choice("reduction", reduction, ("rss", "weighted"))
        self.sh = sh
        n = sh.n_lenslets
        valid = np.asarray(sh.valid)
        # only illuminated subapertures report: each actuator averages those it has
        reg = _normalize_columns(registration_matrix(n, n_mirror, geometry)[valid])
        self.geometry = geometry
        if reduction == "weighted":
            self.size = int(valid.sum())
            self.registration = reg
            self._membership = None
        else:  # "rss": combine subapertures inside each actuator cell before the metric
            member = (reg > 0).T.astype(np.float32)  # (n_act, n_valid_sub)
            self.size = n_mirror**2
            self.registration = np.eye(self.size)
            self._membership = member
        self.reduction = reduction

    def evaluate(
        self, phase: np.ndarray, rng: BatchRNG | None = None, noise: bool = True
    ) -> np.ndarray:
        values = self._values(self.sh.measure(phase, rng=rng, noise=noise))
        if self._membership is None:
            return values
        return self._combine(values.astype(np.float32))


class SubapertureRadius(_ShackHartmannLocal):
    """Local metrics from a Shack-Hartmann: centroid displacement ``S_r`` (Eq. 18, minimised).

    ``reduction="rss"`` gives each actuator the root sum of squares of the centroid
    displacements of the subapertures in its cell (Eq. 29; for a matched centred sensor this
    is ``S_r`` itself); ``"weighted"`` passes the per-subaperture ``S_r`` and lets the
    registration average them (Eq. 28).

    ``geometry`` is the registration of mirror and lenslets (:func:`registration_matrix`):
    ``"centred"`` (actuators at subaperture centres, the paper's matched layout) or
    ``"fried"`` (an (N+1) x (N+1) mirror with actuators on the subaperture corners). In the
    centred layout an actuator's symmetric bump adds no mean slope to its own subaperture, so
    its ``S_r`` does not respond to it at first order and DSPGD2-SH stalls; in the Fried
    layout every actuator tilts the four subapertures around it (docs/methods.md)."""

    maximize = False

    def _values(self, reading) -> np.ndarray:
        return reading.sr

    def _combine(self, sr: np.ndarray) -> np.ndarray:
        return np.sqrt(rowwise_matmul(sr**2, self._membership.T))


class SubapertureSharpness(_ShackHartmannLocal):
    """Local metrics from a Shack-Hartmann: per-subaperture ``J2`` of the spot (DSPGD3,
    maximised); with a finer sensor, summed over the subapertures of each actuator cell."""

    maximize = True

    def _values(self, reading) -> np.ndarray:
        return reading.j2

    def _combine(self, j2: np.ndarray) -> np.ndarray:
        return rowwise_matmul(j2, self._membership.T)


@dataclass(frozen=True)
class NoiseModel:
    """Additive Gaussian noise of §4 (Eq. 31-33), per frame, seeded per realization.

    ``metric`` and ``command`` are noise ratios ``R_noise = Var_noise / Var_initial``:

    * metric noise on each local metric: ``Var_initial`` is the variance over channels of the
      noiseless local metrics at the initial aberration (flat mirror), per realization; on the
      global metric it is the square of its initial value (a scalar has no spread);
    * command (voltage) noise: ``Var_initial`` is the variance of the initial wavefront over
      the aperture (rad^2), since commands are in radians of mirror phase.

    ``metric_std`` / ``command_std`` give absolute standard deviations instead (metric units,
    rad). Command noise is per frame (actuator jitter on the applied voltage): the paper's
    Eq. 31 adds it to the stored control vector instead; per frame is the physical reading
    and the noise the controller cannot see.
    """

    metric: float = 0.0
    command: float = 0.0
    metric_std: float | None = None
    command_std: float | None = None

    def __post_init__(self) -> None:
        for name in ("metric", "command"):
            check_real(f"noise.{name}", getattr(self, name), minimum=0.0)
        for name in ("metric_std", "command_std"):
            if getattr(self, name) is not None:
                check_real(f"noise.{name}", getattr(self, name), minimum=0.0)

    @property
    def active(self) -> bool:
        return bool(self.metric or self.command or self.metric_std or self.command_std)


class SimulatedPlant:
    """Batched simulated AO bench.

    Parameters
    ----------
    aberration:
        Incident phase source with ``batch`` realizations (:mod:`dspgd.aberrations`).
    mirror:
        The deformable mirror.
    metric:
        Global far-field metric the controller sees (name in ``METRICS``; default the
        Strehl ratio J4 from a ``padding``-times zero-padded PSF).
    metric_options:
        Keyword options of the metric (e.g. ``{"radius": 1.22}`` for the power in bucket).
    local:
        Local-metric adapter or None.
    slopes:
        A Shack-Hartmann whose slopes are returned (for the WFC baseline), or None.
    command_matrix:
        ``(N*N, n_commands)`` map from controller commands to actuator commands (e.g. the
        mirror's :meth:`~DeformableMirror.group_matrix`); default identity.
    noise:
        Measurement and command noise.
    frame_rate:
        Sensor frame rate (Hz); the plant clock counts frames.
    seed, realizations:
        Noise streams of realization ``i`` are derived from ``(seed, i)``.
    padding:
        PSF zero-padding factor for the far-field metric.
    diagnostic_modes:
        Number of Zernike modes (from tip, j = 2) in which the residual is decomposed by
        :meth:`evaluate` (for the correlation coefficient eta_E, Eq. 15b).
    """

    def __init__(
        self,
        aberration: AberrationSource,
        mirror: DeformableMirror,
        *,
        metric: str = "strehl",
        metric_options: dict | None = None,
        local=None,
        slopes=None,
        command_matrix: np.ndarray | None = None,
        noise: NoiseModel | None = None,
        frame_rate: float = 1000.0,
        seed: int = 0,
        realizations=None,
        padding: int = 2,
        diagnostic_modes: int = 20,
    ) -> None:
        self.aberration = aberration
        self.mirror = mirror
        self.pupil = mirror.pupil
        self.batch = aberration.batch
        self.realizations = (
            list(range(self.batch)) if realizations is None else [int(r) for r in realizations]
        )
        if len(self.realizations) != self.batch:
            raise ValueError(
                f"realizations has {len(self.realizations)} entries: expected {self.batch}"
            )
        self._metric = get_metric(metric)
        self.metric_name = metric
        self.metric_options = dict(metric_options or {})
        self.metric_maximize = self._metric.maximize
        self.farfield = FarField(self.pupil, padding=padding)
        self.local = local
        self.local_size = None if local is None else local.size
        self.local_maximize = None if local is None else local.maximize
        self.slopes_sensor = slopes
        n_act = mirror.n_commands
        if command_matrix is None:
            self.command_matrix = None
            self.n_commands = n_act
        else:
            cm = np.asarray(command_matrix, dtype=np.float32)
            if cm.ndim != 2 or cm.shape[0] != n_act:
                raise ValueError(
                    f"command_matrix has shape {cm.shape}: expected ({n_act}, n_commands)"
                )
            self.command_matrix = cm
            self.n_commands = cm.shape[1]
        self.local_to_command = None
        if local is not None:
            reg = np.asarray(local.registration, dtype=np.float64)
            if self.command_matrix is not None:
                reg = _normalize_columns(reg @ self.command_matrix)
            self.local_to_command = reg
        #: The mirror's stroke as the controllers' command range (anti-windup), or None.
        self.command_range = None if mirror.stroke is None else (-mirror.stroke, mirror.stroke)
        self.noise = noise or NoiseModel()
        self.frame_rate = check_real("frame_rate", frame_rate, minimum=0.0, inclusive=False)
        self.seed = int(seed)
        self.diagnostic_basis = ZernikeBasis(self.pupil, diagnostic_modes, first=2)
        self.reset()

    # --- clock ---

    def reset(self) -> None:
        """Back to frame 0; re-seeds the noise streams."""
        self.aberration.reset()
        self.frame = 0
        self._last_frame = 0
        self._noise_rng = BatchRNG(self.seed, self.realizations, stream=21)
        self._sensor_rng = BatchRNG(self.seed, self.realizations, stream=22)
        self._slopes_rng = BatchRNG(self.seed, self.realizations, stream=23)
        self._calibrate_noise()

    @property
    def time(self) -> float:
        """Time since reset (s)."""
        return self.frame / self.frame_rate

    def _actuator_commands(self, commands: np.ndarray) -> np.ndarray:
        c = np.asarray(commands, dtype=np.float32)
        if self.command_matrix is not None:
            c = rowwise_matmul(c, self.command_matrix.T)
        return c

    def residual_phase(self, commands: np.ndarray, frames: np.ndarray) -> np.ndarray:
        """Residual phase for commands ``(B, K, n_commands)`` at ``frames`` ``(K,)``:
        ``(B, K, P, P)``, noiseless."""
        return self.aberration.phase(frames) + self.mirror.phase(self._actuator_commands(commands))

    def _calibrate_noise(self) -> None:
        """Noise levels relative to the initial (flat-mirror) signals (noiseless, no frame)."""
        nz = self.noise
        b = self.batch
        self._metric_std = np.zeros(b)
        self._local_std = np.zeros(b)
        self._command_std = np.zeros(b)
        if not nz.active:
            return
        phi0 = self.aberration.phase(np.array([0]))[:, 0]
        if nz.command_std is not None:
            self._command_std[:] = nz.command_std
        elif nz.command:
            self._command_std = np.sqrt(nz.command) * self.pupil.rms(phi0)
        if nz.metric_std is not None:
            self._metric_std[:] = nz.metric_std
            self._local_std[:] = nz.metric_std
        elif nz.metric:
            j0 = self._global_metric(phi0)
            self._metric_std = np.sqrt(nz.metric) * np.abs(j0)
            if self.local is not None:
                loc = np.asarray(self.local.evaluate(phi0, None, noise=False), dtype=np.float64)
                self._local_std = np.sqrt(nz.metric * loc.var(axis=-1))

    # --- measurement ---

    def _global_metric(self, phase: np.ndarray) -> np.ndarray:
        return self._metric.evaluate(self.farfield, phase, **self.metric_options)

    def measure(self, commands: np.ndarray) -> Reading:
        """Apply ``K`` command vectors ``(B, K, n_commands)``, one frame each; see
        :mod:`dspgd.plant`.

        The small matrix products of a frame (mirror, sensors) run with BLAS on one thread
        (:class:`~dspgd.optics.fourier.single_thread_blas`); FFTs keep their workers."""
        with single_thread_blas():
            return self._measure(commands)

    def _measure(self, commands: np.ndarray) -> Reading:
        c = np.asarray(commands, dtype=np.float32)
        if c.ndim != 3 or c.shape[0] != self.batch or c.shape[2] != self.n_commands:
            raise ValueError(
                f"commands has shape {c.shape}: expected ({self.batch}, K, {self.n_commands})"
            )
        b, k = c.shape[:2]
        frames = self.frame + np.arange(k)
        act = self._actuator_commands(c)
        if self._command_std.any():
            act = act + (
                self._noise_rng.standard_normal((k, act.shape[-1]))
                * self._command_std[:, None, None]
            ).astype(np.float32)
        phase = self.aberration.phase(frames) + self.mirror.phase(act)
        flat = phase.reshape((b * k,) + phase.shape[2:])
        metric = self._global_metric(flat).reshape(b, k)
        if self._metric_std.any():
            metric = metric + self._noise_rng.standard_normal((k,)) * self._metric_std[:, None]
        local = None
        if self.local is not None:
            # the sensors draw from the streams only when they have a noisy detector
            local = np.asarray(self.local.evaluate(flat, self._sensor_rng.repeat(k)), np.float64)
            local = local.reshape(b, k, -1)
            if self._local_std.any():
                local = local + (
                    self._noise_rng.standard_normal((k, local.shape[-1]))
                    * self._local_std[:, None, None]
                )
        slopes = None
        if self.slopes_sensor is not None:
            rd = self.slopes_sensor.measure(flat, rng=self._slopes_rng.repeat(k))
            slopes = np.asarray(rd.slopes, np.float64).reshape(b, k, 2, -1)
        self.frame += k
        self._last_frame = int(frames[-1])
        return Reading(metric=metric, local=local, slopes=slopes)

    # --- honest diagnostics (not available to controllers; cost no frame) ---

    def evaluate(self, commands: np.ndarray, peak_strehl: bool = False) -> dict[str, np.ndarray]:
        """True state for commands ``(B, n_commands)`` at the last measured frame.

        Returns

        * ``strehl``: the Strehl ratio of the noiseless residual wavefront at the image peak
          (the paper's J4, peak over diffraction-limited peak), free of PSF sampling error
          (:meth:`FarField.peak_strehl`): a tilt only moves the image;
        * ``strehl_on_axis``: the exact on-axis Strehl, tilt included (what a fixed pinhole
          or fibre receives);
        * ``residual_rms`` (rad, piston removed), ``residual_modes`` ``(B, M)`` (Zernike
          coefficients from tip, rad);
        * if asked, ``strehl_peak``: the maximum of the sampled PSF (J4 as a camera sees it)."""
        c = np.asarray(commands, dtype=np.float32)[:, None]
        phase = self.residual_phase(c, np.array([self._last_frame]))[:, 0]
        out = {
            "strehl": self.farfield.peak_strehl(phase),
            "strehl_on_axis": self.farfield.on_axis_strehl(phase),
            "residual_rms": self.pupil.rms(phase),
            "residual_modes": self.diagnostic_basis.coefficients(phase).astype(np.float64),
        }
        if peak_strehl:
            out["strehl_peak"] = self.farfield.strehl(self.farfield.psf(phase))
        return out

    def command_modes(self, commands: np.ndarray) -> np.ndarray:
        """Zernike coefficients ``(B, M)`` of the mirror phase of commands ``(B, n_commands)``."""
        ph = self.mirror.phase(self._actuator_commands(commands))
        return self.diagnostic_basis.coefficients(ph).astype(np.float64)
