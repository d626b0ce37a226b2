"""Close the loop: :func:`run_loop` runs a controller on a plant and records its
:class:`~dspgd.loop.history.History` (the rules are in :mod:`dspgd.loop`)."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from dspgd._validation import NonFiniteReadingError, check_bytes, check_int, check_real
from dspgd.backend import single_thread_blas
from dspgd.loop.faults import LoopInterrupted, NonFiniteReading, _HeldRows
from dspgd.loop.history import DiagnosticsParameters, History, diagnosed_iterations
from dspgd.parameters import default_of
from dspgd.random import BatchRNG, Stream


def correlation(b: np.ndarray, a: np.ndarray) -> np.ndarray:
    """Normalised correlation ``sum(b a) / (|b| |a|)`` over the last axis (Eq. 15b).

    Parameters
    ----------
    b, a : numpy.ndarray, shape (..., n)
        The two vectors (e.g. ``(B, n_modes)`` Zernike coefficients).

    Returns
    -------
    numpy.ndarray, shape (...)
        The correlation in [-1, 1]; 0 where a norm vanishes.
    """
    num = np.sum(a * b, axis=-1)
    den = np.linalg.norm(a, axis=-1) * np.linalg.norm(b, axis=-1)
    return np.divide(num, den, out=np.zeros_like(num), where=den > 0)


#: Float64 arrays of shape ``(B, iterations + 1)`` a run's trace holds at most.
TRACE_ARRAYS = 8


class _Trace:
    """The arrays a run fills, ``(B, iterations + 1)`` (``frames``: ``(iterations + 1,)``),
    NaN where nothing was evaluated."""

    def __init__(self, b: int, iterations: int, peak: bool, calibration_frames: int) -> None:
        shape = (b, iterations + 1)
        self.strehl = np.full(shape, np.nan)
        self.on_axis = np.full(shape, np.nan)
        self.resid = np.full(shape, np.nan)
        self.metric = np.full(shape, np.nan)
        self.eta = np.full(shape, np.nan)
        self.eta_step = np.full(shape, np.nan)
        self.fit_now = np.full(shape, np.nan)
        self.peak = np.full(shape, np.nan) if peak else None
        self.frames = np.zeros(iterations + 1, dtype=np.int64)
        self.frames[0] = calibration_frames

    def record(self, plant, i: int, u: np.ndarray) -> dict:
        """The plant's honest diagnostics of commands ``u`` into column ``i``."""
        d = plant.evaluate(u, peak_strehl=self.peak is not None)
        self.strehl[:, i] = d["strehl"]
        self.on_axis[:, i] = d["strehl_on_axis"]
        self.resid[:, i] = d["residual_rms"]
        if "fitting_limit_now" in d:
            self.fit_now[:, i] = d["fitting_limit_now"]
        if self.peak is not None:
            self.peak[:, i] = d["strehl_peak"]
        return d

    def history(self, done: int, **kwargs) -> History:
        """Columns ``0 .. done`` as a :class:`History` (``kwargs``: its other fields)."""
        cut = slice(0, done + 1)
        return History(
            strehl=self.strehl[:, cut],
            strehl_on_axis=self.on_axis[:, cut],
            metric=self.metric[:, cut],
            residual_rms=self.resid[:, cut],
            eta=self.eta[:, cut],
            eta_step=self.eta_step[:, cut],
            frames=self.frames[cut],
            fitting_limit_now=self.fit_now[:, cut],
            strehl_peak=None if self.peak is None else self.peak[:, cut],
            **kwargs,
        )


def collapsed_since(
    metric: np.ndarray, done: int, sense: float, window: int, drop: float
) -> tuple[np.ndarray, np.ndarray]:
    """The collapse test of :mod:`dspgd.loop` on the seen metric, iterations ``2 .. done``
    against iteration 1.

    Parameters
    ----------
    metric : numpy.ndarray, shape (B, >= done + 1)
        The seen metric (column 0 unused).
    done : int
        The last completed iteration.
    sense : float
        +1 where the metric is maximized, -1 where minimized.
    window, drop : int, float
        Flag a realization whose last ``window`` or more iterations are all worse than
        iteration 1 by more than ``drop * |m_1|``.

    Returns
    -------
    collapsed : numpy.ndarray, shape (B,), bool
        Realizations whose run ends collapsed.
    first : numpy.ndarray, shape (B,), int64
        The first iteration of the final collapsed stretch (meaningful where collapsed).
    """
    seen = metric[:, 2 : done + 1]
    start = metric[:, 1:2]
    with np.errstate(invalid="ignore"):
        below = sense * (seen - start) < -drop * np.abs(start)
    trailing = np.cumprod(below[:, ::-1], axis=1).sum(axis=1)  # run ending at `done`
    return trailing >= window, done - trailing + 1


#: A realization whose commands exceed this many times its command scale is flagged (module
#: docstring of :mod:`dspgd.loop`).
EXPLODE_FACTOR = 100.0
#: Smallest command scale (rad): one wave of phase.
MIN_COMMAND_SCALE = 2 * np.pi


def command_bound(residual_rms: np.ndarray) -> np.ndarray:
    """The command magnitude (rad) beyond which a realization is flagged as exploding:
    :data:`EXPLODE_FACTOR` times the larger of its starting residual RMS and one wave.

    Parameters
    ----------
    residual_rms : numpy.ndarray, shape (B,)
        The residual RMS phase at iteration 0 (rad); NaN where unknown.

    Returns
    -------
    numpy.ndarray, shape (B,)
        The bound (rad).
    """
    scale = np.where(np.isfinite(residual_rms), residual_rms, 0.0)
    return EXPLODE_FACTOR * np.maximum(scale, MIN_COMMAND_SCALE)


def window_of(window: int, done: int) -> int:
    """The collapse test's window after ``done`` iterations: ``window``, or every iteration
    after the first (``done - 1``) for a run shorter than it; 0 (no test) when off or when
    fewer than two iterations are done."""
    if not window or done < 2:
        return 0
    return min(window, done - 1)


class _Loop:
    """One run of :func:`run_loop`: the plant behind its guard, the controller, the held
    commands and flags of each realization, and the trace."""

    def __init__(self, plant, controller, seed, iterations, peak_strehl, window, drop, every):
        b = plant.batch
        realizations = getattr(plant, "realizations", range(b))
        rng = BatchRNG(seed, realizations, stream=Stream.LOOP)
        plant.reset()
        self.plant, self.controller = plant, controller
        self.guarded = _HeldRows(plant, realizations)
        controller.start(self.guarded, rng)  # a calibration's readings are checked too
        n = controller.commands.shape[1]
        self.held = np.zeros((b, n))
        self.diverged = np.zeros(b, dtype=bool)
        self.exploded = np.zeros(b, dtype=bool)
        self.bound = np.full(b, np.inf)
        self.div_iter = np.full(b, -1, dtype=np.int64)
        self.guarded.held, self.guarded.frozen = self.held, self.diverged
        maximize = getattr(plant, "metric_maximize", None)
        self.sense = 1.0 if maximize is None or maximize else -1.0
        self.honest = hasattr(plant, "evaluate")
        self.trace = _Trace(b, iterations, peak_strehl and self.honest,
                            getattr(controller, "calibration_frames", 0))  # fmt: skip
        self.evaluated = diagnosed_iterations(iterations, every)
        self.attrs = {
            "controller": getattr(controller, "name", type(controller).__name__),
            "seed": seed,
            "divergence_window": window,
            "divergence_drop": drop,
            "diagnostics_every": int(every),
        }
        self.window, self.drop = window, drop

    def applied(self) -> np.ndarray:
        """The commands the plant holds: the controller's, held where flagged."""
        u = np.array(self.controller.commands, dtype=np.float64, copy=True)
        u[self.diverged] = self.held[self.diverged]
        return u

    def record(self, i: int, u: np.ndarray) -> dict | None:
        """The honest diagnostics at iteration ``i`` (None for a plant without them)."""
        return self.trace.record(self.plant, i, u) if self.honest else None

    def modes_before(self, u: np.ndarray) -> dict:
        """The residual's Zernike modes for ``u`` at the last measured frame (what
        ``record`` gives as ``residual_modes``), for eta after an iteration not evaluated."""
        if hasattr(self.plant, "residual_modes"):
            return {"residual_modes": self.plant.residual_modes(u)}
        return {"residual_modes": self.plant.evaluate(u)["residual_modes"]}

    def begin(self) -> dict | None:
        """Hold the starting commands and record iteration 0."""
        u0 = self.applied()
        self.held[:] = np.where(np.isfinite(u0), u0, 0.0)
        state = self.record(0, self.held.copy())
        if self.honest:
            self.bound = command_bound(self.trace.resid[:, 0])
        return state

    def step(self, i: int, state: dict | None) -> dict | None:
        """Iteration ``i``: the controller's step, the flags, the trace; the new state."""
        tr, held, diverged = self.trace, self.held, self.diverged
        if self.honest and self.evaluated[i] and state is None:  # i - 1 not evaluated
            state = self.modes_before(held.copy())
        u_before = held.copy()
        with np.errstate(over="ignore", invalid="ignore"):
            info = self.controller.step(self.guarded)
        seen = np.asarray(info.metric, dtype=np.float64)
        u_new = np.asarray(self.controller.commands, dtype=np.float64)
        bad = ~diverged & ~(np.all(np.isfinite(u_new), axis=1) & np.isfinite(seen))
        ok = ~diverged & ~bad
        held[ok] = u_new[ok]
        self.div_iter[bad & (self.div_iter < 0)] = i
        diverged |= bad
        with np.errstate(invalid="ignore"):
            top = np.max(np.abs(u_new), axis=1) if u_new.shape[1] else np.zeros(len(ok))
            big = ok & ~self.exploded & (top > self.bound)
        self.div_iter[big & (self.div_iter < 0)] = i
        self.exploded |= big
        tr.metric[:, i] = seen
        tr.frames[i] = tr.frames[i - 1] + info.frames
        new_state = self.record(i, held.copy()) if self.evaluated[i] else None
        if self.honest and self.evaluated[i]:
            self.correlations(i, info, state["residual_modes"], u_before)
        return new_state

    def correlations(self, i: int, info, res_before: np.ndarray, u_before: np.ndarray) -> None:
        """eta (the perturbation against the residual before the step) and eta_step (the
        step taken against the negative residual) at iteration ``i``."""
        plant, tr, diverged = self.plant, self.trace, self.diverged
        with np.errstate(over="ignore", invalid="ignore"):
            if info.perturbation is not None:
                du = np.where(diverged[:, None], 0.0, info.perturbation)
                tr.eta[:, i] = correlation(plant.command_modes(du), res_before)
            tr.eta_step[:, i] = correlation(plant.command_modes(self.held - u_before),
                                            -res_before)  # fmt: skip
        tr.eta[diverged, i] = np.nan
        tr.eta_step[diverged, i] = np.nan

    def history(self, done: int) -> History:
        """The History of iterations ``0 .. done``, with the collapse test applied."""
        flagged, first = self.diverged | self.exploded, self.div_iter.copy()
        window = window_of(self.window, done)
        if window:
            collapsed, since = collapsed_since(self.trace.metric, done, self.sense,
                                               window, self.drop)  # fmt: skip
            collapsed &= ~flagged
            first[collapsed] = since[collapsed]
            flagged |= collapsed
        return self.trace.history(done, final_commands=self.applied(), diverged=flagged,
                                  divergence_iteration=first, attrs=dict(self.attrs))  # fmt: skip


def run_loop(
    plant,
    controller,
    iterations: int,
    seed: int = 0,
    peak_strehl: bool = False,
    callback: Callable[[int, dict], None] | None = None,
    divergence_window: int = 10,
    divergence_drop: float = 0.2,
    diagnostics_every: int = default_of(DiagnosticsParameters, "every"),
) -> History:
    """Run ``controller`` on ``plant`` for ``iterations`` iterations.

    BLAS runs on one thread for the whole run (the callback included), so the numbers do not
    depend on the machine's cores; FFTs keep their workers.

    Parameters
    ----------
    plant : Plant
        A :class:`dspgd.plant.Plant` with ``B`` realizations (``reset()`` is called first).
    controller : Controller
        A :class:`dspgd.control.base.Controller`.
    iterations : int
        Number of iterations (>= 0).
    seed : int, default 0
        Seed of the controller's perturbations; realization ``i`` (``plant.realizations[i]``
        if the plant has them) draws from its own stream, so a batch reproduces the same
        realizations run one by one.
    peak_strehl : bool, default False
        Also record the PSF-maximum Strehl (one extra PSF per iteration).
    callback : callable, optional
        Called as ``callback(iteration, record)`` after each iteration (progress, logging);
        ``record`` holds ``strehl`` and ``metric`` (``(B,)``) and ``frames`` (int).
    divergence_window : int, default 10
        Iterations of the collapse test (>= 0; 0 = off), see ``divergence_drop``.
    divergence_drop : float, default 0.2
        The collapse test of the module docstring: flagged when the last
        ``divergence_window`` (>= 0; 0 = off) or more iterations all have the seen metric
        worse than the first seen one by more than ``divergence_drop`` (>= 0) times its
        magnitude (a shorter run: every iteration after the first). Independently of both,
        a realization whose commands exceed :func:`command_bound` is flagged.
    diagnostics_every : int, default 1
        Evaluate the honest diagnostics every k iterations (>= 1), the first and the last
        always; NaN at the others (module docstring; the config's ``[diagnostics] every``).
        ``metric``, ``frames``, the commands and the divergence flags do not depend on it.

    Returns
    -------
    History
        Arrays of shape ``(B, iterations + 1)``, index 0 the state before the first
        iteration.

    Raises
    ------
    ValueError
        Before anything runs, when the History would need more memory than the limit
        (``DSPGD_MEMORY_LIMIT_GB``, else 80 % of the physical memory): one line naming
        ``iterations``.
    NonFiniteReading
        When the plant returns a non-finite reading after ``start`` (a plant fault: the
        commands it received were finite); names the field, index and realization, and
        carries the History of the completed iterations.
    LoopInterrupted
        When the plant or the controller raises after ``start``; it carries the History of
        the completed iterations.
    dspgd._validation.NonFiniteReadingError
        When a reading taken during the controller's ``start`` (a calibration) is not finite.
    """
    iterations = check_int("iterations", iterations, minimum=0)
    window = check_int("divergence_window", divergence_window, minimum=0)
    drop = check_real("divergence_drop", divergence_drop, minimum=0.0)
    # the trace: TRACE_ARRAYS float64 arrays of (B, iterations + 1) and the frame counts and
    # diagnosed iterations (int64, bool) of (iterations + 1,), before any is allocated
    need = (TRACE_ARRAYS * 8 * int(plant.batch) + 17) * (iterations + 1)
    check_bytes("iterations", iterations, need, f"the history of {plant.batch} realization(s)")
    diagnosed_iterations(iterations, diagnostics_every)  # checks k before anything runs
    # BLAS on one thread for the whole run (the controller's start, a calibration, included),
    # as every study's point: the bits do not depend on the machine's cores (a threaded
    # product rounds differently)
    with single_thread_blas():
        loop = _Loop(plant, controller, seed, iterations, peak_strehl, window, drop,
                     diagnostics_every)  # fmt: skip
        return _iterate(loop, iterations, callback)


def _iterate(loop: _Loop, iterations: int, callback) -> History:
    """:func:`run_loop`'s iterations of ``loop``, its History (faults: its exceptions)."""
    state = loop.begin()
    done = 0
    try:
        for i in range(1, iterations + 1):
            state = loop.step(i, state)
            done = i
            if callback is not None:
                tr = loop.trace
                callback(i, {"strehl": tr.strehl[:, i], "metric": tr.metric[:, i],
                             "frames": tr.frames[i]})  # fmt: skip
    except NonFiniteReadingError as exc:
        raise NonFiniteReading(
            f"run_loop stopped at iteration {done + 1} of {iterations}: the plant returned a "
            f"non-finite reading for finite commands (a plant fault): {exc}; the History of "
            f"iterations 0..{done} is in LoopInterrupted.history",
            loop.history(done),
            done,
            exc.field,
            exc.realization,
            exc.index,
        ) from exc
    except Exception as exc:
        raise LoopInterrupted(
            f"run_loop stopped at iteration {done + 1} of {iterations}: "
            f"{type(exc).__name__}: {exc} (the History of iterations 0..{done} is in "
            "LoopInterrupted.history)",
            loop.history(done),
            done,
        ) from exc
    return loop.history(iterations)
