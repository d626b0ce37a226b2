"""Figures of an experiment in the paper's layout (matplotlib, Agg backend; PNG, PDF or SVG).

* ``plot = "curves"``: mean over realizations against iteration (or against sensor frames,
  ``x="frames"``) with the 10-90 % band of the realizations, one row per recorded quantity
  (``experiment.quantities``), one panel per method, per configuration or a single panel
  (``experiment.panels``);
* ``plot = "residual-maps"``: the final residual of the saved realizations, one row per method,
  on one shared, robust, symmetric colour scale (the 99th percentile of ``|residual|`` over
  every map inside the pupil, so that one 2 pi-step screen does not wash out the others), in
  radians of phase or, with a ``wavelength``, in metres of OPD; axes in metres on the pupil.

A figure has size limits (:data:`MAX_PANELS` panels, :data:`MAX_CURVES` curves in a panel):
beyond them :func:`plot_experiment` raises :class:`FigureTooLarge` (one line, before any
drawing) and the commands skip that figure with one line, the results being written already;
a title longer than :data:`MAX_TITLE` characters is cut.

Legends use the method registry's labels (:data:`PAPER_NAMES`, each spec's ``label``). A
band or a figure drawn from fewer than :data:`FEW_REALIZATIONS` realizations carries a visible
note. Figures are saved with a tight bounding box and a margin, so nothing is clipped; PNG at
300 dpi by default.
"""

from __future__ import annotations

import warnings
from collections.abc import Iterator, Mapping
from pathlib import Path

import numpy as np
import xarray as xr

from dspgd._compat import tomllib
from dspgd.files import write_with
from dspgd.methods import get_method, method_names
from dspgd.study.experiment import has_steps


class _Labels(Mapping):
    """Read-only live view ``{method id: label}`` of the method registry."""

    def __getitem__(self, method: str) -> str:
        if method not in method_names():
            raise KeyError(method)
        return get_method(method).label

    def __len__(self) -> int:
        return len(method_names())

    def __iter__(self) -> Iterator[str]:
        return iter(method_names())


#: Method ids -> the names legends and titles use: each spec's ``label`` (read-only live view
#: of the registry, plug-ins included).
PAPER_NAMES = _Labels()

#: Fewer realizations than this make a band or a verdict indicative only (noted on the figure
#: and in REPORT.md).
FEW_REALIZATIONS = 10

#: Colours of matplotlib's default cycle; further curves of a panel are dashed.
_COLOURS = 10
#: On the frames axis, curves whose frame budgets differ by more than this factor get a
#: logarithmic axis (symlog, linear below 10 frames).
_LOG_FRAMES = 8

#: Most panels of one figure (quantity rows x panel columns, or residual maps).
MAX_PANELS = 60
#: Most curves in one panel (each has a legend entry).
MAX_CURVES = 60
#: Longest figure title drawn (characters; the config allows no longer ``experiment.title``).
MAX_TITLE = 300


class FigureTooLarge(ValueError):
    """The figure would have more panels or curves than :data:`MAX_PANELS` /
    :data:`MAX_CURVES` (one-line message, raised before anything is drawn)."""


def check_size(panels: int, curves: int, what: str) -> None:
    """Raise :class:`FigureTooLarge` for ``panels`` panels or ``curves`` curves in one panel
    beyond the limits; ``what`` says what the panels are."""
    if panels > MAX_PANELS:
        raise FigureTooLarge(
            f"{panels} panels ({what}), above the limit of {MAX_PANELS} per figure; the "
            "results hold every curve (plot a subset with dspgd.plot_experiment)"
        )
    if curves > MAX_CURVES:
        raise FigureTooLarge(
            f"{curves} curves in one panel ({what}), above the limit of {MAX_CURVES}; set "
            "experiment.panels to split them, or plot a subset"
        )


#: Output formats and their default resolution (dots per inch; vector formats ignore it).
FORMATS = {"png": 300, "pdf": 300, "svg": 300}

_LABELS = {
    "strehl": "Strehl ratio (true)",
    "strehl_on_axis": "on-axis Strehl",
    "metric": "metric seen by the controller",
    "residual_rms": "residual RMS (rad)",
    "eta": "correlation $\\eta_E$ (Eq. 15b)",
    "eta_step": "step correlation",
    "fitting_limit_now": "instantaneous fitting limit",
}


def paper_name(method: str) -> str:
    """The registry label of the method id ``method`` (the id itself for an unknown method,
    e.g. a plug-in's results plotted without the plug-in installed)."""
    return PAPER_NAMES.get(method, method)


def few_note(n: int) -> str | None:
    """The caveat for results from ``n`` realizations, or None when there are enough."""
    if n >= FEW_REALIZATIONS:
        return None
    return f"only {n} realization{'s' if n != 1 else ''} (< {FEW_REALIZATIONS}): indicative"


def _dims(ds: xr.Dataset) -> tuple[str, str]:
    """Names of the method and configuration dimensions (the first two of ``strehl``), so that
    both old (``method``) and renamed files plot."""
    dims = ds["strehl"].dims
    return dims[0], dims[1]


def _mirrors(ds: xr.Dataset) -> list[list[str]]:
    """The mirror each curve drives (``"8 x 8"``, ``"9 x 9 Fried"``; "" where the results do
    not say), by method and configuration (:meth:`dspgd.paper.view.View.mirror`)."""
    from dspgd.paper.view import View

    mdim, cdim = _dims(ds)
    nm, nc = ds.sizes[mdim], ds.sizes[cdim]
    try:
        v = View(ds)
        out = [[v.mirror(str(m), j) for j in range(nc)] for m in ds[mdim].values]
    except (KeyError, ValueError, IndexError):  # results of another layout: no mirror named
        return [[""] * nc for _ in range(nm)]
    return [["" if x == "-" else x for x in row] for row in out]


def _panels(ds: xr.Dataset, mode: str) -> list[tuple[str, list[tuple[str, int, int]]]]:
    """``[(panel title, [(curve label, method index, configuration index), ...]), ...]``;
    each curve's label names the mirror it drives (``DSPGD2-SH (9 x 9 Fried)``)."""
    mdim, cdim = _dims(ds)
    methods = [paper_name(str(m)) for m in ds[mdim].values]
    confs = [str(c) for c in ds[cdim].values]
    mirrors = _mirrors(ds)

    def on(text: str, i: int, j: int) -> str:
        return f"{text} ({mirrors[i][j]})" if mirrors[i][j] else text

    nm, nc = len(methods), len(confs)
    if mode == "auto":
        mode = "method" if nm > 1 and nc > 1 else "single"
    if mode == "method":
        return [(m, [(on(c, i, j), i, j) for j, c in enumerate(confs)])
                for i, m in enumerate(methods)]  # fmt: skip
    if mode == "configuration":
        return [(c, [(on(m, i, j), i, j) for i, m in enumerate(methods)])
                for j, c in enumerate(confs)]  # fmt: skip
    curves = []
    for i, m in enumerate(methods):
        for j, c in enumerate(confs):
            curves.append((on(m, i, j) if nc == 1 else f"{on(m, i, j)} [{c}]", i, j))
    return [("", curves)]


def _fitting_limit(ds: xr.Dataset, sel: dict) -> float:
    """The mean static fitting limit of one curve (NaN where there is none: dynamic
    turbulence, or results without it)."""
    if "fitting_limit" not in ds:
        return float("nan")
    values = np.asarray(ds["fitting_limit"].isel(sel).values, dtype=float)
    return float(values.mean()) if values.size and np.isfinite(values).all() else float("nan")


def _format(path: Path, format: str | None) -> str:
    fmt = (format or path.suffix.lstrip(".") or "png").lower()
    if fmt not in FORMATS:
        raise ValueError(f"format = {fmt!r}: must be one of {', '.join(FORMATS)}")
    return fmt


def plot_experiment(
    ds: xr.Dataset,
    path: str | Path,
    format: str | None = None,
    dpi: int | None = None,
    x: str = "iteration",
    wavelength: float | None = None,
) -> Path:
    """Draw the figure of the results ``ds`` into ``path``; returns the path written.

    Parameters
    ----------
    ds : xarray.Dataset
        Results of :func:`dspgd.run_experiment` (or read by ``open_results``).
    path : str or pathlib.Path
        Output file. Its suffix is replaced by the format's (``fig9.png`` -> ``fig9.pdf``).
    format : {"png", "pdf", "svg"}, optional
        Output format (default: from the suffix of ``path``, else PNG).
    dpi : int, optional
        Resolution (default 300 dpi; vector formats keep text and lines as vectors).
    x : {"iteration", "frames"}, optional
        Horizontal axis of the curves: controller iterations (default) or sensor frames
        consumed, calibration included (the paper's bandwidth argument is in frames).
    wavelength : float, optional
        Wavelength in metres: residual maps in metres of OPD instead of radians of phase.

    Returns
    -------
    pathlib.Path
        The file written.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    path = Path(path)
    fmt = _format(path, format)
    path = path.with_suffix(f".{fmt}")
    if x not in ("iteration", "frames"):
        raise ValueError(f"x = {x!r}: must be 'iteration' or 'frames'")
    exp = tomllib.loads(ds.attrs["config"])["experiment"]
    if exp["plot"] == "residual-maps":
        fig = _residual_maps(ds, plt, wavelength)
    else:
        fig = _curves(ds, exp["quantities"], exp["panels"], plt, x)
    title = f"Fig. {exp['figure']}: {exp['title']}" if exp["figure"] else exp["title"]
    if len(title) > MAX_TITLE:
        title = title[: MAX_TITLE - 3] + "..."
    fig.suptitle(title, fontsize=10, wrap=True)
    path.parent.mkdir(parents=True, exist_ok=True)
    try:  # whole, never through a link planted at the figure's name
        write_with(path, lambda tmp: fig.savefig(
            tmp, format=fmt, dpi=dpi or FORMATS[fmt], bbox_inches="tight", pad_inches=0.12,
            facecolor="white",
        ), root=path.parent)  # fmt: skip
    finally:
        plt.close(fig)
    return path


def _curves(ds: xr.Dataset, quantities: list[str], mode: str, plt, x: str):
    mdim, cdim = _dims(ds)
    panels = _panels(ds, mode)
    rows, cols = len(quantities), len(panels)
    check_size(rows * cols, max(len(c) for _, c in panels),
               f"{rows} quantities x {cols} panels, experiment.panels = {mode!r}")  # fmt: skip
    fig, axes = plt.subplots(
        rows, cols, figsize=(4.6 * cols + 0.6, 3.4 * rows + 0.9), squeeze=False,
        constrained_layout=True,
    )  # fmt: skip
    it = ds["iteration"].values if "iteration" in ds.coords else np.arange(ds.sizes["iteration"])
    n_real = ds.sizes["realization"]
    every = int(ds.attrs.get("diagnostics_every", 1))
    marked = False
    for r, q in enumerate(quantities):
        for c, (title, curves) in enumerate(panels):
            ax = axes[r, c]
            ends = []
            for k, (label, i, j) in enumerate(curves):
                sel = {mdim: i, cdim: j}
                y = ds[q].isel(sel).values
                t = ds["frames"].isel(sel).values if x == "frames" else it
                ends.append(float(t[-1]))
                with warnings.catch_warnings():  # eta is undefined (NaN) at iteration 0
                    warnings.simplefilter("ignore", RuntimeWarning)
                    mean = np.nanmean(y, axis=0)
                    lo, hi = np.nanpercentile(y, [10, 90], axis=0)
                if every > 1:  # the diagnostics hold NaN between the evaluated iterations
                    keep = np.isfinite(mean)
                    t, mean, lo, hi = t[keep], mean[keep], lo[keep], hi[keep]
                # past the 10 colours of the cycle, the same colours again, dashed
                style = "-" if k < _COLOURS else "--"
                (line,) = ax.plot(t, mean, label=label, lw=1.4, ls=style)
                if n_real > 1:
                    ax.fill_between(t, lo, hi, color=line.get_color(), alpha=0.15, lw=0)
                lim = _fitting_limit(ds, sel) if q.startswith("strehl") else float("nan")
                if np.isfinite(lim):  # the curve's fitting limit, dotted in its colour
                    ax.axhline(lim, color=line.get_color(), ls=":", lw=0.9)
                    marked = True
            log = x == "frames" and min(ends) > 0 and max(ends) > _LOG_FRAMES * min(ends)
            if log:  # frame budgets an order of magnitude apart: a log axis shows them all
                ax.set_xscale("symlog", linthresh=10)
            ax.set_xlabel(
                ("sensor frames (calibration included)" + (", log scale above 10" if log else ""))
                if x == "frames"
                else "iteration"
            )
            ax.set_ylabel(_LABELS.get(q, q))
            if q.startswith("strehl"):
                ax.set_ylim(0, 1)
            ax.grid(alpha=0.3)
            ax.set_title(title, fontsize=9)
            ax.legend(fontsize=7, loc="best")
    band = "mean and 10-90 % band of" if n_real > 1 else "one realization,"
    note = few_note(n_real)
    text = f"{band} {n_real} realizations" + (f"; {note}" if note else "")
    if marked:
        text += "; dotted: each curve's fitting limit (its mirror's best fit of the screens)"
    fig.supxlabel(text, fontsize=8, color="firebrick" if note else "0.35")
    return fig


def _residual_maps(ds: xr.Dataset, plt, wavelength: float | None):
    mdim, cdim = _dims(ds)
    methods = [str(m) for m in ds[mdim].values]
    map_dim = next(d for d in ds["residual"].dims if d not in (mdim, cdim, "y", "x"))
    maps = ds.sizes[map_dim]
    if maps == 0:
        raise ValueError("no residual maps saved (experiment.residual_maps = 0)")
    check_size(len(methods) * maps, 1, f"{len(methods)} methods x {maps} residual maps")
    cfg = tomllib.loads(ds.attrs["config"])
    diameter = float(cfg.get("pupil", {}).get("diameter", 0.8))
    res = ds["residual"].isel({cdim: 0}).values.astype(np.float64)  # (method, map, y, x)
    if wavelength is None:
        scale, unit, what = 1.0, "rad", "residual phase"
    else:
        from dspgd.units import Wavelength

        scale, unit, what = Wavelength(wavelength).phase_to_opd(1.0), "m", "residual OPD"
    res = res * scale
    finite = np.abs(res[np.isfinite(res)])
    vmax = float(np.percentile(finite, 99)) if finite.size else 1.0
    vmax = vmax if vmax > 0 else 1.0
    fig, axes = plt.subplots(
        len(methods), maps, figsize=(2.9 * maps + 1.2, 2.9 * len(methods) + 0.9),
        squeeze=False, constrained_layout=True,
    )  # fmt: skip
    half = diameter / 2
    im = None
    for i, m in enumerate(methods):
        for k in range(maps):
            r = int(ds[map_dim].values[k])
            ax = axes[i, k]
            im = ax.imshow(
                res[i, k], cmap="RdBu_r", vmin=-vmax, vmax=vmax, origin="lower",
                extent=(-half, half, -half, half),
            )  # fmt: skip
            sel = {mdim: i, cdim: 0}
            strehl = float(ds["strehl"].isel(sel).sel(realization=r).values[-1])
            rms = float(ds["residual_rms"].isel(sel).sel(realization=r).values[-1])
            wrapped = ds["final_wrapped_rms"].isel(sel).sel(realization=r).values
            area = ds["final_step_fraction"].isel(sel).sel(realization=r).values
            steps = f", 2$\\pi$ steps {100 * float(area):.0f} %" if has_steps(wrapped, area) else ""
            ax.set_title(
                f"{paper_name(m)}, screen {r}\nS={strehl:.2f}, RMS {rms:.2f} rad{steps}", fontsize=8
            )
            ax.set_xlabel("x (m)", fontsize=7)
            ax.set_ylabel("y (m)", fontsize=7)
            ax.tick_params(labelsize=6)
    fig.colorbar(
        im, ax=axes.ravel().tolist(), shrink=0.8,
        label=f"{what} ({unit}); shared scale, 99th percentile of |residual|",
    )  # fmt: skip
    n_real = ds.sizes["realization"]
    note = few_note(n_real)
    if note:
        fig.supxlabel(f"maps of {maps} screens; statistics from {note}", fontsize=8,
                      color="firebrick")  # fmt: skip
    return fig
