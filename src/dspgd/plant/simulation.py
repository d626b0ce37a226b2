"""The simulated plant: turbulence + deformable mirror + far-field detector + wavefront sensors.

:class:`SimulatedPlant` implements the :class:`dspgd.plant.Plant` interface for ``B``
realizations at once. The residual wavefront of a frame is
``phi_turbulence(frame) + phi_mirror(u)``; the controller learns ``u`` such that the mirror
cancels the turbulence.

What the controller gets per frame: the global far-field metric (any of
:data:`dspgd.optics.far_field.METRICS`), optionally local metrics from a sensor adapter
(:mod:`dspgd.plant.local_metrics`) and the
Shack-Hartmann slopes, all with the measurement noise of :class:`NoiseModel` added.
What the controller never gets: :meth:`SimulatedPlant.evaluate` computes the honest
diagnostics (true Strehl of the residual wavefront, residual RMS, its Zernike content) for the
run recorder, without costing a frame.
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np

from dspgd._linalg import rowwise_matmul
from dspgd._validation import check_int, check_real
from dspgd.geometry import normalize_columns, registration_matrix
from dspgd.optics.deformable_mirror import DeformableMirror
from dspgd.optics.far_field import FarField, get_metric
from dspgd.optics.fourier import single_thread_blas
from dspgd.optics.zernike import ZernikeBasis
from dspgd.parameters import check_parameters, parameter
from dspgd.plant.aberrations import AberrationSource, StaticAberration
from dspgd.plant.local_metrics import PDIIntensity, SubapertureRadius, SubapertureSharpness
from dspgd.plant.protocol import Reading
from dspgd.plant.realization_blocks import map_blocks, row_blocks
from dspgd.random import BatchRNG, Stream

#: Largest noise ratio R_noise of :class:`NoiseModel` (noise std = the initial signal).
MAX_NOISE_RATIO = 1.0

__all__ = [
    "NoiseModel",
    "PDIIntensity",
    "SimulatedPlant",
    "SubapertureRadius",
    "SubapertureSharpness",
    "registration_matrix",
]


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
    rad). Both ratios are bounded by :data:`MAX_NOISE_RATIO` = 1: at R_noise = 1 the noise
    standard deviation already equals the whole initial signal (the initial metric, the spread
    of the local metrics, or the initial wavefront RMS), so a measurement at the start holds no
    more signal than noise and a larger ratio describes no bench worth simulating (the paper's
    largest is 0.3, Fig. 9). Command noise is per frame (actuator jitter on the applied
    voltage): the paper's Eq. 31 adds it to the stored control vector instead; per frame is
    the physical reading and the noise the controller cannot see.
    """

    metric: float = parameter(
        0.0, kind="float", minimum=0.0, maximum=MAX_NOISE_RATIO,
        help="metric noise ratio R_noise = Var_noise / Var_initial (Eq. 32)",
    )  # fmt: skip
    command: float = parameter(
        0.0, kind="float", minimum=0.0, maximum=MAX_NOISE_RATIO,
        help="command noise ratio (Var_noise / initial wavefront variance, Eq. 31)",
    )  # fmt: skip
    metric_std: float | None = parameter(
        None, kind="float", minimum=0.0, optional=True,
        help="absolute metric noise std (metric units); replaces the ratio",
    )  # fmt: skip
    command_std: float | None = parameter(
        None, kind="float", minimum=0.0, optional=True, units="rad",
        help="absolute command noise std; replaces the ratio",
    )  # fmt: skip

    def __post_init__(self) -> None:
        check_parameters(self, prefix="noise.")

    @property
    def active(self) -> bool:
        """bool: whether any noise is set."""
        return bool(self.metric or self.command or self.metric_std or self.command_std)


class SimulatedPlant:
    """Batched simulated AO bench.

    Parameters
    ----------
    aberration : AberrationSource
        Incident phase source with ``batch`` realizations (:mod:`dspgd.plant.aberrations`).
    mirror : DeformableMirror
        The deformable mirror.
    metric : str, default "strehl"
        Global far-field metric the controller sees (name in ``METRICS``; default the
        Strehl ratio J4 from a ``padding``-times zero-padded PSF).
    metric_options : dict, optional
        Keyword options of the metric (e.g. ``{"radius": 1.22}`` for the power in bucket).
    local : PDIIntensity or SubapertureRadius or SubapertureSharpness, optional
        Local-metric adapter or None.
    slopes : ShackHartmann, optional
        A Shack-Hartmann whose slopes are returned (for the WFC baseline), or None.
    command_matrix : numpy.ndarray, shape (N*N, n_commands), optional
        ``(N*N, n_commands)`` map from controller commands to actuator commands (e.g. the
        mirror's :meth:`~DeformableMirror.group_matrix`); default identity.
    noise : NoiseModel, optional
        Measurement and command noise.
    frame_rate : float, default 1000.0
        Sensor frame rate (Hz); the plant clock counts frames.
    seed : int, default 0
        Seed of the noise streams; those of realization ``i`` are derived from ``(seed, i)``.
    realizations : sequence of int, optional
        Realization ids of the ``B`` batch rows (default ``0 .. B-1``).
    padding : int, default 2
        PSF zero-padding factor for the far-field metric.
    diagnostic_modes : int, default 20
        Number of Zernike modes (from tip, j = 2) in which the residual is decomposed by
        :meth:`evaluate` (for the correlation coefficient eta_E, Eq. 15b).
    tiptilt : TipTiltStage, optional
        A :class:`~dspgd.plant.tiptilt.TipTiltStage` in front of the mirror loop, or None. Each
        :meth:`measure` call first lets it correct the tilt of the residual averaged over the
        call's frames, then forms the frames with its new tilt; its phase is part of every
        residual (:meth:`residual_phase`, :meth:`evaluate`). Its sensor costs no frame.
    latency : int, default 0
        Dead frames before the frames of each :meth:`measure` call: the commands of a call
        reach the mirror ``latency`` frames after the call (the readout, computation and
        transport of the loop); the turbulence moves on during them and they are not read.
        The plant clock counts them: a call of ``K`` frames advances it by ``K + latency``.
        0 (the default) is the loop without dead time of every experiment. Settable.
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
        tiptilt=None,
        latency: int = 0,
    ) -> None:
        self.aberration = aberration
        self.latency = latency
        self.tiptilt = tiptilt
        self.mirror = mirror
        self.pupil = mirror.pupil
        if hasattr(aberration, "on_pupil"):  # screens checked where they enter the plant
            aberration.on_pupil(self.pupil)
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
                reg = normalize_columns(reg @ self.command_matrix)
            self.local_to_command = reg
        #: The mirror's stroke as the controllers' command range (anti-windup), or None.
        self.command_range = None if mirror.stroke is None else (-mirror.stroke, mirror.stroke)
        self.noise = noise or NoiseModel()
        self.frame_rate = check_real("frame_rate", frame_rate, minimum=0.0, inclusive=False)
        self.seed = int(seed)
        self.diagnostic_basis = ZernikeBasis(self.pupil, diagnostic_modes, first=2)
        self._static_limit: np.ndarray | None = None
        self._mode_matrix: np.ndarray | None = None
        self.reset()

    # --- clock ---

    #: True inside :meth:`calibration_source`.
    _calibrating: bool = False

    @contextlib.contextmanager
    def calibration_source(self) -> Iterator[SimulatedPlant]:
        """Frames taken inside are of the calibration source: the incident phase is zero
        (no turbulence), everything else as usual (mirror, tip/tilt stage, sensors, noise;
        the frame counter and a dynamic screen's clock keep running).

        AO systems measure their interaction matrix on an internal source; on an evolving
        screen a push-pull calibration would otherwise see the turbulence's change between
        the push and the pull (an AR(1) screen at 1 m/s moves 0.17 rad RMS per frame, more
        than a 0.1 rad poke's signal). Used by the WFC baseline (:mod:`dspgd.control.wfc`).

        Yields
        ------
        SimulatedPlant
            This plant.
        """
        self._calibrating = True
        try:
            yield self
        finally:
            self._calibrating = False

    def reset(self) -> None:
        """Back to frame 0; re-seeds the noise streams."""
        self.aberration.reset()
        if self.tiptilt is not None:
            self.tiptilt.reset(self.batch)
        self.frame = 0
        self._last_frame = 0
        self._noise_rng = BatchRNG(self.seed, self.realizations, stream=Stream.PLANT_NOISE)
        self._sensor_rng = BatchRNG(self.seed, self.realizations, stream=Stream.SENSOR)
        self._slopes_rng = BatchRNG(self.seed, self.realizations, stream=Stream.SLOPES)
        self._calibrate_noise()

    @property
    def latency(self) -> int:
        """int: dead frames before the frames of each :meth:`measure` call (>= 0)."""
        return self._latency

    @latency.setter
    def latency(self, value: int) -> None:
        self._latency = check_int("latency", value, minimum=0)

    @property
    def time(self) -> float:
        """float: time since reset, in s (frames over ``frame_rate``)."""
        return self.frame / self.frame_rate

    def _actuator_commands(self, commands: np.ndarray) -> np.ndarray:
        c = np.asarray(commands, dtype=np.float32)
        if self.command_matrix is not None:
            c = rowwise_matmul(c, self.command_matrix.T)
        return c

    def actuator_commands(self, commands: np.ndarray) -> np.ndarray:
        """The actuator commands the mirror holds for controller commands ``commands``.

        Parameters
        ----------
        commands : numpy.ndarray
            Controller commands ``(..., n_commands)``.

        Returns
        -------
        numpy.ndarray
            ``(..., N*N)`` float64, rad of mirror phase per actuator: through
            ``command_matrix`` where the plant has one, the mirror's stroke limit applied, so
            that ``mirror.phase`` of them is the mirror phase of ``commands``.
        """
        c = np.asarray(commands, dtype=np.float64)
        if self.command_matrix is not None:
            c = c @ self.command_matrix.T.astype(np.float64)
        if self.mirror.stroke is not None:
            c = np.clip(c, -self.mirror.stroke, self.mirror.stroke)
        return c

    def residual_phase(self, commands: np.ndarray, frames: np.ndarray) -> np.ndarray:
        """Noiseless residual phase (incident plus mirror) for a sequence of commands.

        Parameters
        ----------
        commands : numpy.ndarray, shape (B, K, n_commands)
            Controller commands (rad), one vector per frame.
        frames : numpy.ndarray, shape (K,), int
            Sensor frames of the aberration.

        Returns
        -------
        numpy.ndarray, shape (B, K, P, P), float32
            Residual phase in rad, noiseless (the tip/tilt stage at its current tilt included).
        """
        return self._residual(self.aberration.phase(frames), commands)

    def _residual(self, incident: np.ndarray, commands: np.ndarray) -> np.ndarray:
        """``incident`` ``(B, K, P, P)`` plus the mirror phase of ``commands``
        ``(B, K, n_commands)`` and the tip/tilt stage's current tilt."""
        phase = incident + self.mirror.phase(self._actuator_commands(commands))
        if self.tiptilt is not None:
            phase = phase + self.tiptilt.phase()[:, None]
        return phase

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
        """Apply ``K`` command vectors, one frame each; see :mod:`dspgd.plant.protocol`.

        The small matrix products of a frame (mirror, sensors) run with BLAS on one thread
        (:class:`~dspgd.optics.fourier.single_thread_blas`); FFTs keep their workers.

        Parameters
        ----------
        commands : numpy.ndarray, shape (B, K, n_commands)
            Real controller commands (rad).

        Returns
        -------
        Reading
            ``metric`` ``(B, K)``, ``local`` ``(B, K, local_size)`` or None, ``slopes``
            ``(B, K, 2, n_valid)`` (rad/m) or None; float64.
        """
        with single_thread_blas():
            return self._measure(commands)

    def _measure(self, commands: np.ndarray) -> Reading:
        if np.iscomplexobj(commands):
            raise TypeError(f"commands has dtype {np.asarray(commands).dtype}: expected real")
        c = np.asarray(commands, dtype=np.float32)
        if c.ndim != 3 or c.shape[0] != self.batch or c.shape[2] != self.n_commands:
            raise ValueError(
                f"commands has shape {c.shape}: expected ({self.batch}, K, {self.n_commands})"
            )
        b, k = c.shape[:2]
        frames = self.frame + self._latency + np.arange(k)
        act = self._actuator_commands(c)
        if self._command_std.any():
            act = act + (
                self._noise_rng.standard_normal((k, act.shape[-1]))
                * self._command_std[:, None, None]
            ).astype(np.float32)
        if self._calibrating:  # the calibration source: no turbulence, the clock still runs
            p = self.pupil.n_pix
            incident = np.broadcast_to(np.zeros((1, 1, p, p), np.float32), (b, k, p, p))
        else:
            incident = self.aberration.phase(frames)  # (B, K, P, P); a view if static
        metric, local, slopes = self._blocks_of_rows(incident, act)
        metric = np.concatenate(metric)
        if self._metric_std.any():
            metric = metric + self._noise_rng.standard_normal((k,)) * self._metric_std[:, None]
        local = None if self.local is None else np.concatenate(local)
        if local is not None and self._local_std.any():
            local = local + (
                self._noise_rng.standard_normal((k, local.shape[-1]))
                * self._local_std[:, None, None]
            )
        slopes = None if self.slopes_sensor is None else np.concatenate(slopes)
        self.frame += k + self._latency
        self._last_frame = int(frames[-1])
        return Reading(metric=metric, local=local, slopes=slopes)

    def _blocks_of_rows(self, incident: np.ndarray, act: np.ndarray) -> tuple[list, list, list]:
        """Metric, local metric and slopes of every block of rows (:meth:`_row_blocks`), in
        order (:func:`~dspgd.plant.realization_blocks.map_blocks`: on several threads when
        there are several blocks)."""

        def frames(rows: slice) -> tuple:
            ph = self.mirror.phase(act[rows])  # the residual phase ...
            if ph.dtype != np.result_type(ph, incident) or ph.shape != incident[rows].shape:
                return self._frames_of_rows(rows, incident[rows] + ph)
            ph += incident[rows]  # ... in the mirror's array: the same sums, one array fewer
            return self._frames_of_rows(rows, ph)

        parts = map_blocks(frames, self._row_blocks(*act.shape[:2]))
        metric, local, slopes = (list(x) for x in zip(*parts, strict=True))
        return metric, local, slopes

    def _row_blocks(self, b: int, k: int) -> list[slice]:
        """Realization blocks of one ``measure`` call
        (:func:`~dspgd.plant.realization_blocks.row_blocks`; one block with a tip/tilt stage,
        which updates from all rows' mean residual at once)."""
        return row_blocks(b, k, self.pupil.n_pix, together=self.tiptilt is not None)

    def _frames_of_rows(
        self, rows: slice, phase: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray | None, np.ndarray | None]:
        """Noiseless metric, local metric and slopes of the frames ``phase`` ``(b, K, P, P)``
        of the realizations ``rows`` (the tip/tilt stage acts first, on all rows)."""
        b, k = phase.shape[:2]
        if self.tiptilt is not None:
            tt = self.tiptilt
            tt.update(phase.mean(axis=1) + tt.phase())  # the stage acts before the frames
            phase = phase + tt.phase()[:, None]
        flat = phase.reshape((b * k,) + phase.shape[2:])
        metric = self._global_metric(flat).reshape(b, k)
        local = None
        if self.local is not None:
            # the sensors draw from the streams only when they have a noisy detector
            rng = self._sensor_rng.rows(rows).repeat(k)
            local = np.asarray(self.local.evaluate(flat, rng), np.float64).reshape(b, k, -1)
        slopes = None
        if self.slopes_sensor is not None:
            rd = self.slopes_sensor.measure(flat, rng=self._slopes_rng.rows(rows).repeat(k))
            slopes = np.asarray(rd.slopes, np.float64).reshape(b, k, 2, -1)
        return metric, local, slopes

    # --- honest diagnostics (not available to controllers; cost no frame) ---

    def evaluate(self, commands: np.ndarray, peak_strehl: bool = False) -> dict[str, np.ndarray]:
        """True state for commands at the last measured frame (costs no frame).

        Parameters
        ----------
        commands : numpy.ndarray, shape (B, n_commands)
            Controller commands (rad).
        peak_strehl : bool, default False
            Also compute ``strehl_peak`` (one PSF per realization).

        Returns
        -------
        dict of str to numpy.ndarray
            Arrays of shape ``(B,)`` unless said, float64:

            * ``strehl``: the Strehl ratio of the noiseless residual wavefront at the image
              peak (the paper's J4, peak over diffraction-limited peak), free of PSF
              sampling error (:meth:`FarField.peak_strehl`): a tilt only moves the image;
            * ``strehl_on_axis``: the exact on-axis Strehl, tilt included (what a fixed
              pinhole or fibre receives);
            * ``residual_rms`` (rad, piston removed), ``residual_modes`` ``(B, M)``
              (Zernike coefficients from tip, rad);
            * ``fitting_limit_now``: the Strehl of the mirror's least-squares fit of the
              incident phase at that frame (the instantaneous fitting limit,
              :meth:`fitting_limit_now`);
            * if asked, ``strehl_peak``: the maximum of the sampled PSF (J4 as a camera
              sees it).
        """
        incident = self.aberration.phase(np.array([self._last_frame]))  # once: AR(1) costs
        phase = self._last_residual(commands, incident)
        peak, on_axis = self.farfield.peak_and_on_axis_strehl(phase)  # one field for both
        out = {
            "strehl": peak,
            "strehl_on_axis": on_axis,
            "residual_rms": self.pupil.rms(phase),
            "residual_modes": self.diagnostic_basis.coefficients(phase).astype(np.float64),
            "fitting_limit_now": self._fitting_limit_now(incident[:, 0]),
        }
        if peak_strehl:
            out["strehl_peak"] = self.farfield.strehl(self.farfield.psf(phase))
        return out

    def residual_modes(self, commands: np.ndarray) -> np.ndarray:
        """``evaluate(commands)["residual_modes"]`` alone (the same values), without the
        Strehl (costs no frame).

        Parameters
        ----------
        commands : numpy.ndarray, shape (B, n_commands)
            Controller commands (rad).

        Returns
        -------
        numpy.ndarray, shape (B, M), float64
            Zernike coefficients (rad, modes from tip) of the noiseless residual at the last
            measured frame.
        """
        phase = self._last_residual(commands)
        return self.diagnostic_basis.coefficients(phase).astype(np.float64)

    def _last_residual(
        self, commands: np.ndarray, incident: np.ndarray | None = None
    ) -> np.ndarray:
        """Noiseless residual phase ``(B, P, P)`` of commands ``(B, n_commands)`` at the last
        measured frame (:meth:`residual_phase`); ``incident`` ``(B, 1, P, P)``: that frame's
        incident phase when the caller already has it."""
        c = np.asarray(commands, dtype=np.float32)[:, None]
        if incident is None:
            incident = self.aberration.phase(np.array([self._last_frame]))
        return self._residual(incident, c)[:, 0]

    def fitting_limit_now(self) -> np.ndarray:
        """The instantaneous fitting limit at the last measured frame (costs no frame).

        Returns
        -------
        numpy.ndarray, shape (B,), float64
            The true peak Strehl of ``phi - M fit(phi)``, ``phi`` the incident phase of that
            frame and ``fit`` the mirror's least-squares fit
            (:meth:`~dspgd.optics.deformable_mirror.DeformableMirror.fit`, truncated SVD at
            ``rcond = 1e-3``): the best any controller could hold at this instant with this
            mirror (the tip/tilt stage not counted). For a static aberration it is the static
            fitting limit, computed once.
        """
        return self._fitting_limit_now(self.aberration.phase(np.array([self._last_frame]))[:, 0])

    def _fitting_limit_now(self, incident: np.ndarray) -> np.ndarray:
        # the projector (the mirror's pseudo-inverse) is built once per mirror and cached
        # there; a frozen screen's limit is computed once per plant
        static = isinstance(self.aberration, StaticAberration)
        if static and self._static_limit is not None:
            return self._static_limit
        limit = self.farfield.peak_strehl(self.mirror.fitting_residual(incident))
        if static:
            self._static_limit = limit
        return limit

    def command_modes(self, commands: np.ndarray) -> np.ndarray:
        """Zernike coefficients of the mirror phase of commands (modes from tip).

        Parameters
        ----------
        commands : numpy.ndarray, shape (B, n_commands)
            Controller commands (rad).

        Returns
        -------
        numpy.ndarray, shape (B, M), float64
            Coefficients in rad RMS, ``M = diagnostic_modes``.
        """
        act, _ = self.mirror.clip(self._actuator_commands(commands))
        return rowwise_matmul(act.astype(np.float64), self._command_mode_matrix())

    def _command_mode_matrix(self) -> np.ndarray:
        """``(n_actuators, M)`` float64: the Zernike coefficients of each actuator's influence
        function, so that the modes of a mirror phase are one small product of its commands
        (the mirror is linear after its stroke limit); built once per plant from the mirror's
        ``influence_matrix`` (the phase and its projection formed per call agreed with it to
        float32 rounding: 2 x 4 ms per iteration at B = 50, N = 8, for eta)."""
        if self._mode_matrix is None:
            h = self.mirror.influence_matrix  # (n_valid, N^2) float64, cached by the mirror
            self._mode_matrix = h.T @ self.diagnostic_basis.projector.T
        return self._mode_matrix
