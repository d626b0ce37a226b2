"""The controller interface and the helpers every controller shares.

A controller drives a :class:`dspgd.plant.Plant` through ``plant.measure`` only. Its state is
a batch of command vectors ``u`` of shape ``(B, n_commands)``, one row per realization, and one
call of :meth:`Controller.step` is one iteration of its update law. Every sensor frame the
iteration needs is sent in ONE ``plant.measure`` call (``K`` frames), so a two-sided
perturbation ``[u + du, u - du]`` is one call with ``K = 2``.

Conventions
-----------
* The sense of a metric is ``s = +1`` when it is maximised and ``s = -1`` when it is minimised
  (``plant.metric_maximize`` / ``plant.local_maximize``, both default True when the plant
  does not define them). Every update law is written as ``u <- u + s * gamma * ...`` so the
  same gain sign works for either sense.
* Commands, perturbations and metrics are handled in float64, whatever dtype the plant returns.
* Batch invariance: realization ``b`` evolves exactly (bit for bit) as it would in a batch of
  one with ``BatchRNG(seed, [b])``. Perturbations come from the per-realization generators of a
  :class:`dspgd.random.BatchRNG`, and products with calibration matrices are computed row by
  row (:func:`rowwise_matmul`), because a BLAS matrix product of a ``(B, L)`` block does not
  round the same way as the product of one of its rows.

Command limits and anti-windup
------------------------------
A plant may expose ``command_range = (lo, hi)`` (scalars or ``(n_commands,)`` arrays, command
units) and ``max_step`` (largest change of any command in one iteration, command units).
The controller then keeps its integrator state ``u`` inside the range: every update is
limited to ``+-max_step`` per command and the result clipped to ``[lo, hi]``. Clamping the
*state*, not only the applied command, is the anti-windup: an actuator held at its limit
stops integrating (an update that pushes it further out is dropped, one that pulls it back in
acts at once), so when the range is widened again the loop resumes from the limit instead of
unwinding an integral that grew while the actuator could not follow. ``held`` says which
commands sat at a limit after the last update. Perturbed frames ``u +- du`` may still reach
past the range by ``tau``: the plant clips what it applies (a bench always does).

Compiled path: with the compiled kernels (:mod:`dspgd._jit`, the default) the controllers
draw the perturbation, build the command stack and apply the update law with its limits in
preallocated buffers (:mod:`dspgd.control._kernels`), the same arithmetic as their numpy
expressions, so a steady-state iteration allocates no array. The arrays of a
:class:`StepInfo` are then the controller's buffers: valid until the next :meth:`step`.

Warm start: :meth:`Controller.start` accepts ``initial`` commands (e.g. the last commands of
a previous run), clipped into the range.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass

import numpy as np

from dspgd import _jit
from dspgd._linalg import rowwise_matmul  # noqa: F401 - re-exported for the controllers
from dspgd._validation import check_choice, check_int, check_real
from dspgd.control import _kernels
from dspgd.control.perturbations import PERTURBATION_KINDS, draw_perturbation
from dspgd.plant.protocol import Plant, Reading
from dspgd.random import BatchRNG, Stream, as_batch_rng

#: Sub-stream used when :meth:`Controller.start` is given an integer seed instead of a
#: :class:`BatchRNG`, so that the controller's perturbations never share numbers with the
#: plant's screens or noise drawn from the same seed.
CONTROLLER_STREAM = int(Stream.CONTROLLER)


@dataclass
class StepInfo:
    """What one controller iteration saw and did.

    Attributes
    ----------
    metric : numpy.ndarray, shape (B,)
        Global metric the controller saw this iteration, shape ``(B,)``: the mean of ``J+``
        and ``J-`` for a two-sided perturbation, ``J(u)`` for a one-sided one measured
        against the current commands, ``J(u + du)`` for the one-sided ``"previous"``
        reference (Eq. 30a), ``J(u)`` for the wavefront-conjugation baseline.
    perturbation : numpy.ndarray, shape (B, n_commands), or None
        Command-space perturbation ``du`` applied this iteration, shape ``(B, n_commands)``
        (None for controllers that do not perturb, e.g. WFC).
    frames : int
        Sensor frames consumed this iteration.
    """

    metric: np.ndarray
    perturbation: np.ndarray | None
    frames: int


class Controller(ABC):
    """Base class of every controller.

    Subclasses set ``name`` and ``frames_per_iteration``, implement :meth:`_setup` (checks of
    the plant, allocation, calibration) and :meth:`step`. After :meth:`start`:

    * ``batch`` (``B``), ``n_commands`` (``n``) copied from the plant;
    * ``rng``: the :class:`BatchRNG` the perturbations are drawn from;
    * ``calibration_frames``: frames ``start`` spent measuring (0 unless it calibrates);
    * ``iteration``: number of :meth:`step` calls since ``start``.
    """

    name: str = "controller"
    #: Sensor frames one :meth:`step` consumes.
    frames_per_iteration: int = 2

    def __init__(self) -> None:
        self.batch: int | None = None
        self.n_commands: int | None = None
        self.rng: BatchRNG | None = None
        self.calibration_frames: int = 0
        self.iteration: int = 0
        #: Lower / upper command limits ``(n_commands,)`` and the largest step per iteration
        #: (None: unlimited), from the plant at :meth:`start`.
        self.command_lo: np.ndarray | None = None
        self.command_hi: np.ndarray | None = None
        self.max_step: float | None = None
        #: Commands held at a limit after the last update, ``(B, n_commands)`` bool.
        self.held: np.ndarray | None = None
        self._state_u: np.ndarray | None = None
        #: Whether :meth:`step` runs the compiled kernels (set by :meth:`start`).
        self._fast = False

    # The integrator state. Every assignment (``self._u = ...`` in the update laws) goes
    # through the step limit and the range (anti-windup; see the module docstring).
    @property
    def _u(self) -> np.ndarray | None:
        return self._state_u

    @_u.setter
    def _u(self, value: np.ndarray | None) -> None:
        if value is None or (self.command_lo is None and self.max_step is None):
            self._state_u = value
            return
        u = np.asarray(value, dtype=np.float64)
        old = self._state_u
        if self.max_step is not None and old is not None and old.shape == u.shape:
            u = old + np.clip(u - old, -self.max_step, self.max_step)
        if self.command_lo is not None:
            u = np.clip(u, self.command_lo, self.command_hi)
            self.held = (u <= self.command_lo) | (u >= self.command_hi)
        self._state_u = u

    # ------------------------------------------------------------------ public interface
    def start(self, plant: Plant, rng: int | BatchRNG, initial: np.ndarray | None = None) -> None:
        """Bind to ``plant``: commands ``u = 0`` (or ``initial``) of shape ``(B, n_commands)``.

        Parameters
        ----------
        plant : Plant
            The system to correct; only its attributes and ``measure`` are used. Its optional
            ``command_range`` and ``max_step`` set the limits of the integrator state.
        rng : int or BatchRNG
            Per-realization generators with ``plant.batch`` rows, or an integer seed (then
            realizations ``0 .. B-1`` on sub-stream :data:`CONTROLLER_STREAM`).
        initial : numpy.ndarray, shape (B, n_commands) or (n_commands,), optional
            Warm start: initial commands ``(B, n_commands)`` or ``(n_commands,)`` (broadcast
            to every realization), clipped into ``command_range``; default zeros.

        Raises
        ------
        ValueError, TypeError
            When the plant lacks what the method needs.
        """
        self.batch = check_int("plant.batch", getattr(plant, "batch", None), minimum=1)
        self.n_commands = check_int("plant.n_commands", getattr(plant, "n_commands", None), 1)
        self.rng = as_batch_rng(rng, self.batch, stream=CONTROLLER_STREAM)
        self.calibration_frames = 0
        self.iteration = 0
        self._state_u = None
        self.command_lo, self.command_hi = command_limits(plant, self.n_commands)
        step = getattr(plant, "max_step", None)
        self.max_step = None if step is None else check_gain("plant.max_step", step)
        self.held = np.zeros((self.batch, self.n_commands), dtype=bool)
        self._u = np.zeros((self.batch, self.n_commands))
        self._setup(plant)
        self._kernel_setup()
        if initial is not None:
            self.warm_start(initial)

    def update_limits(self, plant: Plant) -> None:
        """Re-read ``plant.command_range`` / ``plant.max_step`` (after the range changed); the
        commands are clipped into the new range.

        Parameters
        ----------
        plant : Plant
            The plant the controller was started on.
        """
        self._state()
        self.command_lo, self.command_hi = command_limits(plant, self.n_commands)
        step = getattr(plant, "max_step", None)
        self.max_step = None if step is None else check_gain("plant.max_step", step)
        u, self._state_u = self._state_u, None
        self._u = u
        self._limits = _kernels.Limits(self.command_lo, self.command_hi, self.max_step)

    def warm_start(self, initial: np.ndarray) -> None:
        """Set the commands, clipped into the range.

        Called by :meth:`start`; the step limit does not apply to this jump.

        Parameters
        ----------
        initial : numpy.ndarray, shape (B, n_commands) or (n_commands,)
            Commands in rad (a vector is broadcast to every realization).
        """
        self._state()
        if getattr(self, "_a", None) is not None:
            raise ValueError(
                f"{self.name}: integrates mode coefficients, not commands; a warm start from "
                "commands is only offered to the controllers whose state is the commands"
            )
        u = np.asarray(initial, dtype=np.float64)
        if u.shape == (self.n_commands,):
            u = np.broadcast_to(u, (self.batch, self.n_commands))
        u = _finite_array("initial", u, (self.batch, self.n_commands))
        self._state_u = None  # no step limit for the warm start itself
        self._u = u

    @property
    def commands(self) -> np.ndarray:
        """numpy.ndarray, shape (B, n_commands), float64: current unperturbed commands
        ``u`` (a copy)."""
        return self._state().copy()

    @abstractmethod
    def step(self, plant: Plant) -> StepInfo:
        """Run one iteration against ``plant`` and return what it saw.

        Parameters
        ----------
        plant : Plant
            The plant the controller was started on.

        Returns
        -------
        StepInfo
            The metric seen, the perturbation applied and the frames consumed.
        """

    def __repr__(self) -> str:
        return f"{type(self).__name__}(name={self.name!r})"

    # ------------------------------------------------------------------ for subclasses
    def _setup(self, plant: Plant) -> None:  # noqa: B027 - optional hook
        """Check the plant and allocate method-specific state (``self._u`` already zero)."""

    def _kernel_setup(self) -> None:
        """Limits, buffers and generator entry points of the compiled path (after ``_setup``)."""
        self._fast = _jit.ENABLED
        self._limits = _kernels.Limits(self.command_lo, self.command_hi, self.max_step)
        b, n = self.batch, self.n_commands
        self._du = np.zeros((b, n))
        self._stack = np.zeros((b, 2, n))
        self._pointers = None
        if self._fast and type(self.rng.generators[0].bit_generator).__name__ == "PCG64":
            self._pointers = _kernels.generator_pointers(self.rng.generators)

    def _perturb(self) -> np.ndarray:
        """The perturbation ``du`` ``(B, n_commands)`` of this iteration, in ``self._du``: the
        numbers :func:`~dspgd.control.perturbations.draw_perturbation` draws."""
        du = self._du
        if self.perturbation == "bernoulli" and self._pointers is not None:
            _kernels.bernoulli_into(*self._pointers, float(self.tau), du)
        elif self.perturbation == "bernoulli":
            du[...] = draw_perturbation(self.rng, self.n_commands, self.tau, self.perturbation)
        else:
            for row, g in zip(du, self.rng.generators, strict=True):
                g.standard_normal(out=row)
            du *= self.tau
        return du

    def _plus_minus(self, u: np.ndarray, du: np.ndarray, zero: bool = False) -> np.ndarray:
        """``[u + du, u - du]`` (``[u + du, u]`` with ``zero``) in ``self._stack``
        ``(B, 2, n)``."""
        (_kernels.pz_into if zero else _kernels.pm_into)(u, du, self._stack)
        return self._stack

    def _set_gains(self, gamma: float, tau: float, perturbation: str) -> None:
        """Validate and store the gain ``gamma``, perturbation amplitude ``tau`` and kind."""
        self.gamma = check_gain("gamma", gamma)
        self.tau = check_gain("tau", tau)
        self.perturbation = check_choice("perturbation", perturbation, PERTURBATION_KINDS)

    def _state(self) -> np.ndarray:
        if self._u is None:
            raise RuntimeError(f"{self.name}: call start(plant, rng) before using the controller")
        return self._u

    def _check_plant(self, plant: Plant) -> None:
        """Called at the top of ``step``: the controller is started and the plant matches."""
        self._state()
        if (
            getattr(plant, "batch", None) != self.batch
            or getattr(plant, "n_commands", None) != self.n_commands
        ):
            raise ValueError(
                f"{self.name}: plant has batch={getattr(plant, 'batch', None)}, "
                f"n_commands={getattr(plant, 'n_commands', None)}: the controller was started "
                f"with batch={self.batch}, n_commands={self.n_commands}"
            )


# ---------------------------------------------------------------------- shared helpers
def command_limits(plant: Plant, n_commands: int) -> tuple[np.ndarray | None, np.ndarray | None]:
    """The plant's command range as two arrays.

    Parameters
    ----------
    plant : Plant
        The plant; its optional ``command_range`` is ``(lo, hi)``, scalars or arrays.
    n_commands : int
        Length of the command vector.

    Returns
    -------
    lo, hi : numpy.ndarray, shape (n_commands,), float64, or None
        The limits (``lo < hi``), or ``(None, None)`` when the plant has no range.
    """
    rng = getattr(plant, "command_range", None)
    if rng is None:
        return None, None
    try:
        lo, hi = rng
    except (TypeError, ValueError):
        raise ValueError(
            f"plant.command_range={rng!r}: expected (lo, hi), scalars or arrays of length "
            f"{n_commands}"
        ) from None
    lo = np.broadcast_to(np.asarray(lo, dtype=np.float64), (n_commands,)).copy()
    hi = np.broadcast_to(np.asarray(hi, dtype=np.float64), (n_commands,)).copy()
    if not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi)) and np.all(lo < hi)):
        raise ValueError("plant.command_range: lo and hi must be finite with lo < hi everywhere")
    return lo, hi


def check_gain(name: str, value, allow_zero: bool = False) -> float:
    """A gain: finite real ``> 0`` (``>= 0`` with ``allow_zero``).

    Parameters
    ----------
    name : str
        The name a one-line error gives.
    value : float
        The gain.
    allow_zero : bool, default False
        Allow 0.

    Returns
    -------
    float
        The checked gain.
    """
    return check_real(name, value, minimum=0.0, inclusive=allow_zero)


def sense(maximize: bool) -> float:
    """``+1.0`` for a maximised metric, ``-1.0`` for a minimised one.

    Parameters
    ----------
    maximize : bool
        Whether the metric is maximised.

    Returns
    -------
    float
        The sign.
    """
    return 1.0 if bool(maximize) else -1.0


def metric_sense(plant: Plant) -> float:
    """Sense of the plant's global metric (``metric_maximize``; True when absent or None).

    Parameters
    ----------
    plant : Plant
        The plant.

    Returns
    -------
    float
        ``+1.0`` (maximised) or ``-1.0`` (minimised).
    """
    value = getattr(plant, "metric_maximize", None)
    return sense(True if value is None else value)


def local_sense(plant: Plant) -> float:
    """Sense of the plant's local metrics (``local_maximize``; True when absent or None).

    Parameters
    ----------
    plant : Plant
        The plant.

    Returns
    -------
    float
        ``+1.0`` (maximised) or ``-1.0`` (minimised).
    """
    value = getattr(plant, "local_maximize", None)
    return sense(True if value is None else value)


def require_local(plant: Plant, method: str) -> int:
    """``plant.local_size`` as an int; a clear error when the plant has no local metrics.

    Parameters
    ----------
    plant : Plant
        The plant.
    method : str
        The controller's name, for the message.

    Returns
    -------
    int
        The number of local metrics ``L``.
    """
    size = getattr(plant, "local_size", None)
    if size is None:
        raise ValueError(
            f"{method} needs local metrics j_n from a wavefront sensor: plant.local_size is "
            "None (a plant without a sensor); use SPGD/SSPGD/DSPGD1 on it instead"
        )
    return check_int("plant.local_size", size, minimum=1)


def as_matrix(name: str, value: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    """A finite float64 matrix of exactly ``shape`` (a calibration passed as a plain array).

    Parameters
    ----------
    name : str
        The name a one-line error gives.
    value : numpy.ndarray
        The matrix (array-like).
    shape : tuple of (int, int)
        The required shape.

    Returns
    -------
    numpy.ndarray, shape ``shape``, float64
        A read-only copy.
    """
    array = _finite_array(name, value, tuple(shape))
    array.setflags(write=False)
    return array


def _finite_array(name: str, value, shape: tuple[int, ...]) -> np.ndarray:
    """``value`` as a new finite float64 array of exactly ``shape``, or a clear error."""
    try:
        array = np.array(value, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise TypeError(f"{name}: expected a real array of shape {shape}") from exc
    if array.shape != shape:
        raise ValueError(f"{name} has shape {array.shape}: expected {shape}")
    if not np.all(np.isfinite(array)):
        raise ValueError(f"{name}: must be finite (contains NaN or inf)")
    return array


def as_weights(name: str, value: np.ndarray, size: int, positive: bool = False) -> np.ndarray:
    """A finite float64 vector of length ``size`` with entries ``>= 0`` (``> 0`` if positive),
    not all zero.

    Parameters
    ----------
    name : str
        The name a one-line error gives.
    value : numpy.ndarray
        The weights (array-like).
    size : int
        The required length.
    positive : bool, default False
        Require every entry ``> 0``.

    Returns
    -------
    numpy.ndarray, shape (size,), float64
        A read-only copy.
    """
    array = _finite_array(name, value, (size,))
    if positive and np.any(array <= 0):
        raise ValueError(f"{name}={array!r}: every entry must be > 0")
    if np.any(array < 0) or not np.any(array > 0):
        raise ValueError(f"{name}={array!r}: entries must be >= 0 and not all zero")
    array.setflags(write=False)
    return array


def measure(
    plant: Plant,
    commands: np.ndarray,
    method: str,
    local: bool = False,
    slopes: bool = False,
) -> Reading:
    """Call ``plant.measure(commands)`` and check what it returns.

    Parameters
    ----------
    plant : Plant
        The plant.
    commands : numpy.ndarray, shape (B, K, n)
        ``K`` command vectors per realization (rad), one frame each.
    method : str
        The controller's name, for the messages.
    local : bool, default False
        Require local metrics.
    slopes : bool, default False
        Require slopes.

    Returns
    -------
    Reading
        float64 arrays: ``metric`` ``(B, K)``, ``local`` ``(B, K, L)`` (required when
        ``local``), ``slopes`` ``(B, K, 2, S)`` (required when ``slopes``).

    Raises
    ------
    ValueError
        Naming what the plant got wrong.
    """
    batch, k = commands.shape[:2]
    reading = plant.measure(commands)
    metric = np.asarray(reading.metric, dtype=np.float64)
    if metric.shape != (batch, k):
        raise ValueError(
            f"{method}: plant.measure returned metric of shape {metric.shape}: expected "
            f"({batch}, {k}) for commands of shape {commands.shape}"
        )
    loc = reading.local
    if local:
        if loc is None:
            raise ValueError(f"{method}: plant.measure returned no local metrics (local=None)")
        loc = np.asarray(loc, dtype=np.float64)
        if loc.ndim != 3 or loc.shape[:2] != (batch, k):
            raise ValueError(
                f"{method}: plant.measure returned local of shape {loc.shape}: expected "
                f"({batch}, {k}, local_size)"
            )
    slo = reading.slopes
    if slopes:
        if slo is None:
            raise ValueError(f"{method}: plant.measure returned no slopes (slopes=None)")
        slo = np.asarray(slo, dtype=np.float64)
        if slo.ndim != 4 or slo.shape[:3] != (batch, k, 2):
            raise ValueError(
                f"{method}: plant.measure returned slopes of shape {slo.shape}: expected "
                f"({batch}, {k}, 2, n_subapertures)"
            )
    return Reading(metric=metric, local=loc, slopes=slo)
