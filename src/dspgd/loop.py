"""Run a controller against a plant and record the history, batched over realizations.

Per iteration and realization :func:`run_loop` records

* ``strehl``: the true Strehl of the corrected, noiseless wavefront at the image peak
  (no PSF sampling error; see ``SimulatedPlant.evaluate``),
* ``strehl_on_axis``: the exact on-axis Strehl, tilt included,
* ``strehl_peak``: the PSF-maximum Strehl (J4 on the sampled PSF), if asked,
* ``metric``: the global metric the controller saw (noisy if the plant is noisy),
* ``residual_rms``: RMS residual phase (rad, piston removed),
* ``eta``: the correlation coefficient eta_E (Eq. 15b) between the perturbation and the
  residual wavefront in Zernike space (modes from tip),
* ``eta_step``: the same between the update actually taken and the negative residual
  (positive = a step towards the flat wavefront),
* ``frames``: sensor frames consumed since the start, calibration included,
* ``fitting_limit_now``: the instantaneous fitting limit, the true Strehl of the mirror's
  least-squares fit of the incident phase at the frame the Strehl is taken at (for a static
  aberration the static fitting limit at every iteration; NaN for a plant that does not
  report it).

The honest quantities come from the plant's ``evaluate`` (only simulated plants have it); a
plant without it (a bench) gets only ``metric`` and ``frames``. Index 0 is the state before
the first iteration.

Diagnostics every k iterations
------------------------------
``run_loop(..., diagnostics_every=k)`` (the config's ``[diagnostics] every``,
:class:`DiagnosticsParameters`; default 1) evaluates the honest quantities (``strehl``,
``strehl_on_axis``, ``strehl_peak``, ``residual_rms``, ``eta``, ``eta_step``) only at the
iterations :func:`diagnosed_iterations` marks: 0, k, 2k, ... and always the last one. The
other iterations hold NaN for them (the arrays keep their ``(B, iterations + 1)`` shape, so
an iteration index means the same at every k). ``metric`` and ``frames`` are recorded at
every iteration, and what the controller sees does not depend on k: the diagnostics cost no
frame and draw no random number, so ``metric``, the commands and the divergence flags are
bit-identical to those of k = 1, and so are the diagnostics at the evaluated iterations
(``eta`` at iteration i needs the residual before it: when iteration i - 1 was not evaluated,
its residual's Zernike modes, a cheap projection, are computed just before step i).
``History.attrs["diagnostics_every"]`` records k.

Divergence and failure, per realization
---------------------------------------
Realization ``b`` is flagged (``History.diverged[b]``, first flagged iteration in
``History.divergence_iteration[b]``, -1 where healthy) at iteration ``i`` when

* its commands after the step, or the metric it saw, are not finite (NaN or inf), or
* its seen metric is worse than its starting value ``m_1`` (the metric of iteration 1, the
  first the loop sees) by more than ``divergence_drop * |m_1|``, in the metric's sense
  (``plant.metric_maximize``), in every one of the last iterations of the run, for at least
  ``divergence_window`` of them (default 20 % over 10 iterations; ``divergence_window=0``
  turns this test off): the run ends collapsed. ``divergence_iteration`` is then the first
  iteration of that final stretch. A dip the loop recovers from (a transient of dynamic
  turbulence, say) is not a failure and is not flagged.

A realization whose commands or metric turned non-finite has its commands held at their last
finite value (those before the step that failed) from then on: the plant only ever receives
those held commands for it, whatever the controller computes, and its recorded diagnostics
stay those of the held commands (``eta`` and ``eta_step`` are NaN). A collapse changes
nothing in the run: it is only flagged. Rows of a batch never mix (batch invariance), so a
diverged realization cannot change the others. The flag is recorded, never averaged away:
whoever reduces a History must count or exclude flagged realizations explicitly.

A plant or controller that raises midway does not lose the run: :func:`run_loop` raises
:class:`LoopInterrupted` (chained to the original exception) carrying the History of the
iterations completed before it.

Readings enter checked
----------------------
Every reading the plant returns (``metric``, ``local``, ``slopes``; the controller's
calibration in ``start`` included) is checked where it enters, at one
``np.isfinite(...).all()`` per field. The plant only ever receives finite commands from
:func:`run_loop` (a non-finite row is replaced by the held commands before ``measure``), so a
non-finite reading always answers finite commands: it is a **plant fault** (a user's plant
returning NaN, a bench camera delivering garbage), never a divergence of the controller, and
:func:`run_loop` stops with :class:`NonFiniteReading` (a :class:`LoopInterrupted`) naming
the field, the first non-finite index, the realization and the frame, and carrying the
History of the iterations completed before it. A reading "produced by a non-finite command"
cannot occur for that reason; a plant that overflows internally on huge but finite commands
(a simulated plant driven by an absurd gain through the API; configs bound the gains) is
reported the same way. During ``start`` the fault raises
:class:`~dspgd._validation.NonFiniteReadingError` (a ``ValueError``; no history yet).
The divergence flag above is unchanged: it concerns the commands the controller computes and
the metric it reports, not the plant's readings.

The diagnostics cost about one PSF and one small matrix Fourier transform
per realization and iteration (24 ms for B = 50 on 2 cores), beside the controller's own
frames.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from dspgd._validation import NonFiniteReadingError, check_int, check_reading, check_real
from dspgd.parameters import check_parameter, check_parameters, default_of, parameter
from dspgd.random import BatchRNG, Stream

#: ``units`` and ``long_name`` of what :class:`History` holds beyond the recorded quantities
#: of :data:`dspgd.quantities.TABLE` (which names the others, once for every store)
_EXTRA_ATTRS = {
    "strehl_peak": {"long_name": "Strehl ratio at the sampled PSF maximum (J4)", "units": "1"},
}


@dataclass(frozen=True)
class DiagnosticsParameters:
    """The ``[diagnostics]`` section of a config: how often :func:`run_loop` evaluates the
    honest diagnostics (see the module docstring).

    Attributes
    ----------
    every : int, default 1
        Evaluate them at iterations 0, k, 2k, ... and at the last one (k >= 1).
    """

    every: int = parameter(
        1, kind="int", minimum=1,
        help="evaluate the true Strehl, residual and eta every k iterations (the first and "
        "the last always; NaN at the others)",
    )  # fmt: skip

    def __post_init__(self) -> None:
        check_parameters(self, prefix="diagnostics.")


def diagnosed_iterations(iterations: int, every: int) -> np.ndarray:
    """Which iterations ``0 .. iterations`` get the honest diagnostics at ``every`` = k.

    Parameters
    ----------
    iterations : int
        Iterations of the run (>= 0).
    every : int
        k (>= 1).

    Returns
    -------
    numpy.ndarray
        Boolean, shape ``(iterations + 1,)``: True at 0, k, 2k, ... and at ``iterations``.
    """
    i = np.arange(check_int("iterations", iterations, minimum=0) + 1)
    k = check_parameter(DiagnosticsParameters, "every", every, "diagnostics_every")
    return (i % k == 0) | (i == iterations)


def _attrs(name: str) -> dict[str, str]:
    """CF ``units`` and ``long_name`` of the History field ``name`` (empty if unknown)."""
    from dspgd.quantities import BY_NAME

    return dict(BY_NAME[name].attrs) if name in BY_NAME else dict(_EXTRA_ATTRS.get(name, {}))


@dataclass
class History:
    """Recorded run of :func:`run_loop`: one column per iteration, index 0 the state before
    the first iteration (see the module docstring for what each quantity is).

    A plant without ``evaluate`` (a bench) leaves NaN in the honest quantities (``strehl``,
    ``strehl_on_axis``, ``residual_rms``, ``eta``, ``eta_step``).

    Attributes
    ----------
    strehl : numpy.ndarray, shape (B, iterations + 1), float64
        True Strehl ratio at the image peak of the corrected, noiseless wavefront.
    strehl_on_axis : numpy.ndarray, shape (B, iterations + 1), float64
        Exact on-axis Strehl ratio, tilt included.
    metric : numpy.ndarray, shape (B, iterations + 1), float64
        The global metric the controller saw (NaN at index 0).
    residual_rms : numpy.ndarray, shape (B, iterations + 1), float64
        RMS residual phase in rad, piston removed.
    eta : numpy.ndarray, shape (B, iterations + 1), float64
        Correlation eta_E (Eq. 15b) of the perturbation and the residual (NaN where none).
    eta_step : numpy.ndarray, shape (B, iterations + 1), float64
        Correlation of the step taken and the negative residual.
    frames : numpy.ndarray, shape (iterations + 1,), int64
        Sensor frames consumed since the start, calibration included.
    strehl_peak : numpy.ndarray, shape (B, iterations + 1), float64, or None
        PSF-maximum Strehl (J4 on the sampled PSF), if asked for.
    final_commands : numpy.ndarray, shape (B, n_commands), float64, or None
        The commands after the last iteration (rad), held where a realization diverged.
    diverged : numpy.ndarray, shape (B,), bool
        Realizations flagged as diverged or collapsed.
    divergence_iteration : numpy.ndarray, shape (B,), int64
        First flagged iteration of each realization, -1 where healthy.
    attrs : dict
        Run metadata (``controller``, ``seed``, ``divergence_window``, ``divergence_drop``).
    """

    strehl: np.ndarray
    strehl_on_axis: np.ndarray
    metric: np.ndarray
    residual_rms: np.ndarray
    eta: np.ndarray
    eta_step: np.ndarray
    frames: np.ndarray
    fitting_limit_now: np.ndarray | None = None
    strehl_peak: np.ndarray | None = None
    final_commands: np.ndarray | None = None
    diverged: np.ndarray | None = None
    divergence_iteration: np.ndarray | None = None
    attrs: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        b = self.strehl.shape[0]
        if self.diverged is None:
            self.diverged = np.zeros(b, dtype=bool)
        if self.divergence_iteration is None:
            self.divergence_iteration = np.where(self.diverged, 0, -1).astype(np.int64)
        if self.fitting_limit_now is None:  # a History saved before the quantity existed
            self.fitting_limit_now = np.full(self.strehl.shape, np.nan)

    @property
    def iterations(self) -> int:
        """int: number of iterations recorded (``frames`` has one entry more)."""
        return self.frames.shape[0] - 1

    def arrays(self) -> dict[str, np.ndarray]:
        """The per-iteration arrays by name.

        Returns
        -------
        dict of str to numpy.ndarray
            ``strehl``, ``strehl_on_axis``, ``metric``, ``residual_rms``, ``eta``,
            ``eta_step`` (and ``strehl_peak`` if recorded), each ``(B, iterations + 1)``.
        """
        out = {
            "strehl": self.strehl,
            "strehl_on_axis": self.strehl_on_axis,
            "metric": self.metric,
            "residual_rms": self.residual_rms,
            "eta": self.eta,
            "eta_step": self.eta_step,
            "fitting_limit_now": self.fitting_limit_now,
        }
        if self.strehl_peak is not None:
            out["strehl_peak"] = self.strehl_peak
        return out

    def to_xarray(self):
        """The history as an :class:`xarray.Dataset` with CF-style ``units`` and ``long_name``.

        Returns
        -------
        xarray.Dataset
            Per-iteration quantities on ``(realization, iteration)``, ``frames`` on
            ``(iteration,)``, ``final_commands`` on ``(realization, actuator)`` (in the
            controller's command units: radians of phase at the mirror's peak response), any
            other per-realization array on ``(realization,)``; :attr:`attrs` as dataset
            attributes, ``Conventions = "CF-1.10"``.
        """
        import dataclasses

        import xarray as xr

        b, n_it = self.strehl.shape
        data = {}
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            if f.name == "attrs" or value is None:
                continue
            a = np.asarray(value)
            if a.shape == (b, n_it):
                dims = ("realization", "iteration")
            elif a.shape == (n_it,):
                dims = ("iteration",)
            elif a.shape == (b,):
                dims = ("realization",)
            elif a.ndim == 2 and a.shape[0] == b and f.name == "final_commands":
                dims = ("realization", "actuator")
            else:
                dims = ("realization",) + tuple(f"{f.name}_{k}" for k in range(1, a.ndim))
            if a.dtype == bool:
                a = a.astype(np.int8)  # NetCDF has no boolean type
            data[f.name] = xr.Variable(dims, a, attrs=_attrs(f.name))
        coords = {
            "realization": ("realization", np.arange(b), {"long_name": "realization index"}),
            "iteration": (
                "iteration", np.arange(n_it), {"long_name": "controller iteration", "units": "1"}
            ),
        }  # fmt: skip
        attrs = {"Conventions": "CF-1.10", "title": "dspgd closed-loop history"}
        for k, v in self.attrs.items():
            attrs[k] = v if isinstance(v, (str, int, float, np.integer, np.floating)) else str(v)
        return xr.Dataset(data, coords=coords, attrs=attrs)

    def save(self, path) -> None:
        """Write the history to ``path`` as NetCDF-4 (through :meth:`to_xarray`); read it back
        with :meth:`load`.

        Parameters
        ----------
        path : str or pathlib.Path
            Output file (``.nc``); its folder must exist.
        """
        self.to_xarray().to_netcdf(path, engine="netcdf4")

    @classmethod
    def load(cls, path) -> History:
        """Read a history written by :meth:`save`.

        Parameters
        ----------
        path : str or pathlib.Path
            A NetCDF file written by :meth:`save`.

        Returns
        -------
        History
            The same arrays (float64 and int64 as saved) and attributes.
        """
        import dataclasses

        import xarray as xr

        with xr.open_dataset(path, engine="netcdf4") as ds:
            ds = ds.load()
        names = {f.name for f in dataclasses.fields(cls)} - {"attrs"}
        kwargs = {n: ds[n].values for n in names if n in ds}
        attrs = {k: v for k, v in ds.attrs.items() if k not in ("Conventions", "title")}
        return cls(**kwargs, attrs=attrs)

    def plot(self, quantity: str = "strehl", ax=None, x: str = "iteration", label=None):
        """Plot the mean of ``quantity`` over realizations with its 10-90 % band.

        Parameters
        ----------
        quantity : str, optional
            One of :meth:`arrays` (default ``"strehl"``, the true Strehl).
        ax : matplotlib.axes.Axes, optional
            Axes to draw on (default: a new figure).
        x : {"iteration", "frames"}, optional
            Horizontal axis: controller iterations or sensor frames consumed.
        label : str, optional
            Legend label (default: the controller's name).

        Returns
        -------
        matplotlib.axes.Axes
            The axes drawn on. With fewer than 10 realizations the band is labelled as such.
        """
        import warnings

        import matplotlib.pyplot as plt

        arrays = self.arrays()
        if quantity not in arrays:
            raise ValueError(f"quantity = {quantity!r}: must be one of {sorted(arrays)}")
        if x not in ("iteration", "frames"):
            raise ValueError(f"x = {x!r}: must be 'iteration' or 'frames'")
        if ax is None:
            _, ax = plt.subplots(figsize=(5, 3.5), constrained_layout=True)
        y = arrays[quantity]
        t = self.frames if x == "frames" else np.arange(y.shape[1])
        with warnings.catch_warnings():  # eta is NaN at iteration 0
            warnings.simplefilter("ignore", RuntimeWarning)
            mean = np.nanmean(y, axis=0)
            lo, hi = np.nanpercentile(y, [10, 90], axis=0)
        if int(self.attrs.get("diagnostics_every", 1)) > 1:  # NaN between evaluated iterations
            keep = np.isfinite(mean)
            t, mean, lo, hi = t[keep], mean[keep], lo[keep], hi[keep]
        name = label if label is not None else str(self.attrs.get("controller", ""))
        (line,) = ax.plot(t, mean, label=name or None, lw=1.4)
        b = y.shape[0]
        if b > 1:
            few = " (fewer than 10: indicative)" if b < 10 else ""
            ax.fill_between(
                t, lo, hi, color=line.get_color(), alpha=0.15, lw=0,
                label=f"10-90 % of {b} realizations{few}",
            )  # fmt: skip
        meta = _attrs(quantity)
        unit = meta.get("units", "1")
        ax.set_xlabel("sensor frames" if x == "frames" else "iteration")
        ax.set_ylabel(meta.get("long_name", quantity) + ("" if unit == "1" else f" ({unit})"))
        if quantity.startswith("strehl"):
            ax.set_ylim(0, 1)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
        return ax


class LoopInterrupted(RuntimeError):
    """A plant or controller raised during :func:`run_loop`; ``history`` holds what was done.

    Attributes
    ----------
    history : History
        The iterations ``0 .. iteration`` (arrays ``(B, iteration + 1)``).
    iteration : int
        Number of iterations completed before the failure.
    """

    def __init__(self, message: str, history: History, iteration: int) -> None:
        super().__init__(message)
        self.history = history
        self.iteration = iteration

    def __reduce__(self):  # picklable: raised in a -j or Dask worker, re-raised here
        return type(self), (str(self), self.history, self.iteration)


class NonFiniteReading(LoopInterrupted):
    """The plant returned a non-finite reading (NaN or infinity) for finite commands: a plant
    fault (a user's plant, a bench), not a divergence of the controller.

    Attributes
    ----------
    history : History
        The iterations completed before the faulty reading (arrays ``(B, iteration + 1)``).
    iteration : int
        Number of iterations completed before it.
    field : str
        The reading's field: ``"metric"``, ``"local"`` or ``"slopes"``.
    realization : int
        The realization whose reading was non-finite (``plant.realizations[row]``).
    index : tuple of int
        Index of the first non-finite entry in ``reading.<field>``: ``(row, frame, ...)``.
    """

    def __init__(
        self,
        message: str,
        history: History,
        iteration: int,
        field: str,
        realization: int,
        index: tuple[int, ...],
    ) -> None:
        super().__init__(message, history, iteration)
        self.field, self.realization, self.index = field, realization, index

    def __reduce__(self):
        args = (str(self), self.history, self.iteration, self.field, self.realization)
        return type(self), (*args, self.index)


class _HeldRows:
    """The plant as the controller sees it: rows of flagged realizations (and any non-finite
    row) are replaced by that realization's held commands before ``measure``, and every
    reading is checked where it enters (:func:`~dspgd._validation.check_reading`: one
    ``np.isfinite(...).all()`` per field); every other attribute is the plant's. Before
    ``held`` is set (the controller's ``start``) commands pass unchanged."""

    def __init__(self, plant, realizations) -> None:
        self._plant = plant
        self._realizations = realizations
        self.held: np.ndarray | None = None  # (B, n) last finite commands, set by run_loop
        self.frozen: np.ndarray | None = None  # (B,) bool

    def __getattr__(self, name):
        return getattr(self._plant, name)

    def measure(self, commands):
        c = np.asarray(commands)
        if self.held is not None:
            bad = self.frozen | ~np.all(np.isfinite(c.reshape(c.shape[0], -1)), axis=1)
            if bad.any():
                c = np.array(c, dtype=np.float64, copy=True)
                c[bad] = self.held[bad][:, None, :]
        reading = self._plant.measure(c)
        if c.ndim >= 2:
            check_reading(reading, c.shape[0], c.shape[1], self._realizations, shape=False)
        return reading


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
        magnitude.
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
    evaluated = diagnosed_iterations(iterations, diagnostics_every)
    every = int(diagnostics_every)
    b = plant.batch
    realizations = getattr(plant, "realizations", range(b))
    rng = BatchRNG(seed, realizations, stream=Stream.LOOP)
    plant.reset()
    guarded = _HeldRows(plant, realizations)
    controller.start(guarded, rng)  # a calibration's readings are checked too
    n = controller.commands.shape[1]
    held = np.zeros((b, n))
    diverged = np.zeros(b, dtype=bool)
    div_iter = np.full(b, -1, dtype=np.int64)
    guarded.held, guarded.frozen = held, diverged
    maximize = getattr(plant, "metric_maximize", None)
    sense = 1.0 if maximize is None or maximize else -1.0
    honest = hasattr(plant, "evaluate")
    shape = (b, iterations + 1)
    strehl = np.full(shape, np.nan)
    on_axis = np.full(shape, np.nan)
    resid = np.full(shape, np.nan)
    metric = np.full(shape, np.nan)
    eta = np.full(shape, np.nan)
    eta_step = np.full(shape, np.nan)
    fit_now = np.full(shape, np.nan)
    peak = np.full(shape, np.nan) if peak_strehl and honest else None
    frames = np.zeros(iterations + 1, dtype=np.int64)
    frames[0] = getattr(controller, "calibration_frames", 0)

    def applied() -> np.ndarray:
        """The commands the plant holds: the controller's, held where flagged."""
        u = np.array(controller.commands, dtype=np.float64, copy=True)
        u[diverged] = held[diverged]
        return u

    def record(i: int, u: np.ndarray) -> dict | None:
        if not honest:
            return None
        d = plant.evaluate(u, peak_strehl=peak is not None)
        strehl[:, i] = d["strehl"]
        on_axis[:, i] = d["strehl_on_axis"]
        resid[:, i] = d["residual_rms"]
        if "fitting_limit_now" in d:
            fit_now[:, i] = d["fitting_limit_now"]
        if peak is not None:
            peak[:, i] = d["strehl_peak"]
        return d

    def modes_before(u: np.ndarray) -> dict:
        """The residual's Zernike modes for ``u`` at the last measured frame (what
        ``record`` gives as ``residual_modes``), for eta after an iteration not evaluated."""
        if hasattr(plant, "residual_modes"):
            return {"residual_modes": plant.residual_modes(u)}
        return {"residual_modes": plant.evaluate(u)["residual_modes"]}

    def history(done: int) -> History:
        cut = slice(0, done + 1)
        flagged, first = diverged.copy(), div_iter.copy()
        if window and done > window:
            seen = metric[:, 2 : done + 1]  # iterations 2 .. done against iteration 1
            start = metric[:, 1:2]
            with np.errstate(invalid="ignore"):
                below = sense * (seen - start) < -drop * np.abs(start)
            trailing = np.cumprod(below[:, ::-1], axis=1).sum(axis=1)  # run ending at `done`
            collapsed = ~flagged & (trailing >= window)
            first[collapsed] = done - trailing[collapsed] + 1
            flagged |= collapsed
        return History(
            strehl=strehl[:, cut],
            strehl_on_axis=on_axis[:, cut],
            metric=metric[:, cut],
            residual_rms=resid[:, cut],
            eta=eta[:, cut],
            eta_step=eta_step[:, cut],
            frames=frames[cut],
            fitting_limit_now=fit_now[:, cut],
            strehl_peak=None if peak is None else peak[:, cut],
            final_commands=applied(),
            diverged=flagged,
            divergence_iteration=first,
            attrs={
                "controller": getattr(controller, "name", type(controller).__name__),
                "seed": seed,
                "divergence_window": window,
                "divergence_drop": drop,
                "diagnostics_every": every,
            },
        )

    u0 = applied()
    held[:] = np.where(np.isfinite(u0), u0, 0.0)
    state = record(0, held.copy())
    done = 0
    try:
        for i in range(1, iterations + 1):
            if honest and evaluated[i] and state is None:  # iteration i - 1 not evaluated
                state = modes_before(held.copy())
            u_before = held.copy()
            with np.errstate(over="ignore", invalid="ignore"):
                info = controller.step(guarded)
            seen = np.asarray(info.metric, dtype=np.float64)
            u_new = np.asarray(controller.commands, dtype=np.float64)
            bad = ~diverged & ~(np.all(np.isfinite(u_new), axis=1) & np.isfinite(seen))
            ok = ~diverged & ~bad
            held[ok] = u_new[ok]
            div_iter[bad] = i
            diverged |= bad
            metric[:, i] = seen
            frames[i] = frames[i - 1] + info.frames
            new_state = record(i, held.copy()) if evaluated[i] else None
            if honest and evaluated[i]:
                res_before = state["residual_modes"]
                with np.errstate(over="ignore", invalid="ignore"):
                    if info.perturbation is not None:
                        du = np.where(diverged[:, None], 0.0, info.perturbation)
                        eta[:, i] = correlation(plant.command_modes(du), res_before)
                    eta_step[:, i] = correlation(plant.command_modes(held - u_before), -res_before)
                eta[diverged, i] = np.nan
                eta_step[diverged, i] = np.nan
            state = new_state
            done = i
            if callback is not None:
                callback(i, {"strehl": strehl[:, i], "metric": metric[:, i], "frames": frames[i]})
    except NonFiniteReadingError as exc:
        raise NonFiniteReading(
            f"run_loop stopped at iteration {done + 1} of {iterations}: the plant returned a "
            f"non-finite reading for finite commands (a plant fault): {exc}; the History of "
            f"iterations 0..{done} is in LoopInterrupted.history",
            history(done),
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
            history(done),
            done,
        ) from exc
    return history(iterations)
