"""Figures of an experiment in the paper's layout (matplotlib, Agg backend, PNG).

* ``plot = "curves"``: mean over realizations against iteration with the 10-90 % band of the
  realizations, one row per recorded quantity (``experiment.quantities``), one panel per
  method, per configuration or a single panel (``experiment.panels``);
* ``plot = "residual-maps"``: the final residual phase of the saved realizations, one row per
  method, colour bar in radians.
"""

from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np
import xarray as xr

from dspgd._compat import tomllib
from dspgd.experiments.runner import has_steps

_LABELS = {
    "strehl": "Strehl ratio (true)",
    "strehl_on_axis": "on-axis Strehl",
    "metric": "metric seen by the controller",
    "residual_rms": "residual RMS (rad)",
    "eta": "correlation $\\eta_E$ (Eq. 15b)",
    "eta_step": "step correlation",
}


def _panels(ds: xr.Dataset, mode: str) -> list[tuple[str, list[tuple[str, int, int]]]]:
    """``[(panel title, [(curve label, method index, configuration index), ...]), ...]``."""
    methods = [str(m) for m in ds.method.values]
    confs = [str(c) for c in ds.configuration.values]
    nm, nc = len(methods), len(confs)
    if mode == "auto":
        mode = "method" if nm > 1 and nc > 1 else "single"
    if mode == "method":
        return [(m, [(c, i, j) for j, c in enumerate(confs)]) for i, m in enumerate(methods)]
    if mode == "configuration":
        return [(c, [(m, i, j) for i, m in enumerate(methods)]) for j, c in enumerate(confs)]
    curves = []
    for i, m in enumerate(methods):
        for j, c in enumerate(confs):
            curves.append((m if nc == 1 else f"{m} [{c}]", i, j))
    return [("", curves)]


def plot_experiment(ds: xr.Dataset, path: str | Path) -> Path:
    """Draw the figure of the results ``ds`` into ``path`` (PNG); returns the path."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    exp = tomllib.loads(ds.attrs["config"])["experiment"]
    path = Path(path)
    if exp["plot"] == "residual-maps":
        fig = _residual_maps(ds, plt)
    else:
        fig = _curves(ds, exp["quantities"], exp["panels"], plt)
    title = f"Fig. {exp['figure']}: {exp['title']}" if exp["figure"] else exp["title"]
    fig.suptitle(title, fontsize=10)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def _curves(ds: xr.Dataset, quantities: list[str], mode: str, plt):
    panels = _panels(ds, mode)
    rows, cols = len(quantities), len(panels)
    fig, axes = plt.subplots(
        rows, cols, figsize=(4.6 * cols + 0.6, 3.4 * rows + 0.6), squeeze=False,
        constrained_layout=True,
    )  # fmt: skip
    it = ds.iteration.values
    n_real = ds.sizes["realization"]
    for r, q in enumerate(quantities):
        for c, (title, curves) in enumerate(panels):
            ax = axes[r, c]
            for label, i, j in curves:
                y = ds[q].isel(method=i, configuration=j).values
                with warnings.catch_warnings():  # eta is undefined (NaN) at iteration 0
                    warnings.simplefilter("ignore", RuntimeWarning)
                    mean = np.nanmean(y, axis=0)
                    lo, hi = np.nanpercentile(y, [10, 90], axis=0)
                (line,) = ax.plot(it, mean, label=label, lw=1.4)
                if n_real > 1:
                    ax.fill_between(it, lo, hi, color=line.get_color(), alpha=0.15, lw=0)
            ax.set_xlabel("iteration")
            ax.set_ylabel(_LABELS[q])
            if q.startswith("strehl"):
                ax.set_ylim(0, 1)
            ax.grid(alpha=0.3)
            ax.set_title(title, fontsize=9)
            ax.legend(fontsize=7, loc="best")
    band = "mean and 10-90 % of" if n_real > 1 else ""
    fig.text(0.005, 0.005, f"{band} {n_real} realizations", fontsize=7, color="0.4")
    return fig


def _residual_maps(ds: xr.Dataset, plt):
    methods = [str(m) for m in ds.method.values]
    maps = ds.sizes["map_realization"]
    if maps == 0:
        raise ValueError("no residual maps saved (experiment.residual_maps = 0)")
    fig, axes = plt.subplots(
        len(methods), maps, figsize=(2.9 * maps + 0.8, 2.8 * len(methods) + 0.6),
        squeeze=False, constrained_layout=True,
    )  # fmt: skip
    for i, m in enumerate(methods):
        res = ds["residual"].isel(method=i, configuration=0).values
        vmax = float(np.nanmax(np.abs(res)))
        for k in range(maps):
            r = int(ds["map_realization"].values[k])
            ax = axes[i, k]
            im = ax.imshow(res[k], cmap="RdBu_r", vmin=-vmax, vmax=vmax, origin="lower")
            sel = {"method": i, "configuration": 0}
            strehl = float(ds["strehl"].isel(sel).sel(realization=r).values[-1])
            rms = float(ds["residual_rms"].isel(sel).sel(realization=r).values[-1])
            wrapped = ds["final_wrapped_rms"].isel(sel).sel(realization=r).values
            area = ds["final_step_fraction"].isel(sel).sel(realization=r).values
            steps = (
                f", 2$\\pi$ steps on {100 * float(area):.0f} %" if has_steps(wrapped, area) else ""
            )
            ax.set_title(f"{m}, screen {r}\nS={strehl:.2f}, RMS {rms:.2f} rad{steps}", fontsize=8)
            ax.set_xlabel("x (pixels)", fontsize=7)
            ax.set_ylabel("y (pixels)", fontsize=7)
            ax.tick_params(labelsize=6)
        fig.colorbar(im, ax=axes[i, :].tolist(), shrink=0.8, label="residual phase (rad)")
    return fig
