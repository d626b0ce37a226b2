"""The record of a closed-loop run (:class:`History`) and how often it is diagnosed
(:class:`DiagnosticsParameters`, :func:`diagnosed_iterations`)."""

from __future__ import annotations

import textwrap
from dataclasses import dataclass, field

import numpy as np

from dspgd._validation import check_int
from dspgd.parameters import check_parameter, check_parameters, parameter
from dspgd.quantities import BY_NAME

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
        ylabel = meta.get("long_name", quantity) + ("" if unit == "1" else f" ({unit})")
        # wrapped to the axes' height, so that a long name is never clipped
        ax.set_ylabel(textwrap.fill(ylabel, width=_label_width(ax)), fontsize=9)
        if quantity.startswith("strehl"):
            ax.set_ylim(0, 1)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
        return ax


def _label_width(ax) -> int:
    """Characters of a 9-point y-label line that fit along the height of ``ax``."""
    height_in = ax.get_position().height * ax.figure.get_figheight()
    return max(12, int(height_in * 72 / (9 * 0.6)) - 2)  # ~0.6 em per character
