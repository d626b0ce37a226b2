"""``scaling.png``: the median K against the channels, log-log, per method, with the
intervals, the fitted lines and the sqrt(n) and n guides; the modes axis in frames against M.

matplotlib is imported when a figure is drawn (the Agg backend, no display).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from dspgd.files import write_with


def plot(results: dict, path: Path) -> Path:
    """Log-log plot of the median K (with intervals and fitted lines) per method: the
    mirror axis against n = N^2 at every level, and the modes axis against M (frames)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    levels = [f"{v:g}" for v in results["levels"]]
    has_modes = any(c["axis"] == "modes" for c in results["cases"])
    ncol = len(levels) + (1 if has_modes else 0)
    fig, axes = plt.subplots(
        1, ncol, figsize=(4.6 * ncol, 4.0), squeeze=False, constrained_layout=True
    )
    panels = [("mirror", lv, "iterations") for lv in levels]
    if has_modes:
        panels.append(("modes", levels[0], "frames"))
    for ax, (axis, lv, what) in zip(axes[0], panels, strict=True):
        _panel(ax, results, axis, lv, what)
    fig.suptitle(
        f"{results['study']}{' (quick)' if results['quick'] else ''}: "
        "open triangles = censored at the budget",
        fontsize=10,
    )
    fmt = Path(path).suffix.lstrip(".") or "png"
    try:  # whole, never through a link planted at the figure's name
        write_with(path, lambda tmp: fig.savefig(tmp, format=fmt, dpi=110))
    finally:
        plt.close(fig)
    return path


def _panel(ax: Any, results: dict, axis: str, lv: str, what: str) -> None:
    """One panel: every method of ``axis`` at level ``lv`` (e.g. ``"0.8"``), ``what``
    (``"iterations"`` or ``"frames"``) against the channels (mirror) or M (modes)."""
    from matplotlib.ticker import NullFormatter

    rows = [c for c in results["cases"] if c["axis"] == axis]
    for method in dict.fromkeys(c["method"] for c in rows):
        fit = next(
            (
                f
                for f in results["fits"]
                if f["axis"] == axis and f["method"] == method and f"{f['level']:g}" == lv
            ),
            None,
        )
        _method_curve(ax, [c for c in rows if c["method"] == method], fit, axis, lv, what)
    if axis == "mirror" and rows:
        x0 = min(c["channels"] for c in rows)
        xs = np.array([x0, max(c["channels"] for c in rows)], float)
        ref = np.nanmin([c["levels"][lv]["iterations"] for c in rows if c["channels"] == x0] or [1])
        for a, st in ((0.5, "--"), (1.0, "-.")) if np.isfinite(ref) else ():
            ax.plot(xs, ref * (xs / x0) ** a, st, color="grey", lw=0.8, label=f"∝ n^{a:g}")
    if ax.has_data():  # every case censored and no budget known: nothing on a log axis
        ax.set_xscale("log")
        ax.set_yscale("log")
        if axis == "modes":  # a decade at most: label the grid's own M, not 3 x 10^0
            ms = sorted({c["modes"] for c in rows})
            ax.set_xticks(ms, [str(m) for m in ms])
            ax.xaxis.set_minor_formatter(NullFormatter())
    ax.grid(alpha=0.3, which="both")
    ax.set_xlabel("control channels n (commands)" if axis == "mirror" else "corrected modes M")
    ax.set_ylabel(f"median {what} to {float(lv) * 100:.0f} % of the fitting limit")
    ax.set_title(f"{axis} axis, {float(lv) * 100:.0f} %", fontsize=10)
    ax.legend(fontsize=7)


def _method_curve(
    ax: Any, mine: list[dict], fit: dict | None, axis: str, lv: str, what: str
) -> None:
    """One method's cases ``mine`` on a panel: the finite medians with their intervals, the
    censored ones as open triangles at the budget, and the fitted line ``fit`` (iterations
    only)."""
    x = np.array([c["channels"] if axis == "mirror" else c["modes"] for c in mine], float)
    d = [c["levels"][lv] for c in mine]
    y = np.array([v[what] for v in d])
    lo = np.array([v[f"{what}_ci"][0] for v in d])
    hi = np.array([v[f"{what}_ci"][1] for v in d])
    fin = np.isfinite(y)
    (line,) = ax.plot(x[fin], y[fin], "o-", lw=1.2, ms=4, label=mine[0]["method"])
    ok = fin & np.isfinite(lo) & np.isfinite(hi)
    ax.errorbar(
        x[ok],
        y[ok],
        yerr=[y[ok] - lo[ok], hi[ok] - y[ok]],
        fmt="none",
        ecolor=line.get_color(),
        capsize=2,
        lw=0.8,
    )
    cens = ~fin
    if cens.any():
        budget_key = "budget" if what == "iterations" else "frames_budget"
        top = np.array([c[budget_key] for c in mine], float)
        ax.plot(x[cens], top[cens], "^", color=line.get_color(), ms=6, mfc="none")
    if fit and what == "iterations" and np.isfinite(fit["alpha"]):
        xs = np.array([min(fit["used"]), max(fit["used"])], float)
        ax.plot(xs, fit["c"] * xs ** fit["alpha"], ":", color=line.get_color(), lw=1)
