"""``bandwidth.png``: the rate each method needs against wind speed, log-log, one curve per
method (solid: no overhead; dashed: with the method's overhead per frame), one panel per
turbulence kind and level at latency 0, the Fig. 13 setting marked.

matplotlib is imported when a figure is drawn (the Agg backend, no display).
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

from dspgd.files import write_with
from dspgd.methods import get_method


def plot(results: dict, path: Path, latency: int = 0) -> Path:
    """Draw the figure into ``path`` (its suffix names the format: png, pdf or svg)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    kinds = sorted({n["turbulence"] for n in results["needed"]})
    levels = results["levels"]
    fig, axes = plt.subplots(len(levels), max(1, len(kinds)), squeeze=False,
                             figsize=(4.2 * max(1, len(kinds)), 3.6 * len(levels)),
                             constrained_layout=True)  # fmt: skip
    shown = list(results["methods"]) + ([results["best_beyond"]] if results["best_beyond"] else [])
    colors = {m: f"C{i % 10}" for i, m in enumerate(shown)}
    for i, level in enumerate(levels):
        for j, turbulence in enumerate(kinds):
            _panel(axes[i][j], results, turbulence, level, latency, colors)
    axes[0][0].legend(fontsize=7, loc="upper left")
    fig.suptitle(
        f"Rate needed{' (quick)' if results['quick'] else ''}, latency {latency}: solid "
        "without overhead, dashed with it\nstar: Fig. 13 (a curve below it holds the level)",
        fontsize=10,
    )
    write_with(path, lambda tmp: fig.savefig(tmp, format=path.suffix.lstrip("."), dpi=110),
               root=path.parent)  # fmt: skip
    plt.close(fig)
    return path


def _lowest(results: dict) -> float:
    """The smallest finite rate of the figure, or the study's smallest rate."""
    rates = [r[k] for n in results["needed"] for r in n["rates"] for k in ("ideal", "overhead")]
    finite = [v for v in rates if math.isfinite(v) and v > 0]
    return min([min(results["rates"]), *finite])


def _panel(ax: Any, results: dict, turbulence: str, level: float, latency: int,
           colors: dict) -> None:  # fmt: skip
    for n in results["needed"]:
        key = (n["turbulence"], n["level"], n["latency"])
        if key != (turbulence, level, latency) or n["method"] not in colors:
            continue
        winds = [r["wind_speed"] for r in n["rates"]]
        for name, style in (("ideal", "-"), ("overhead", "--")):
            ys = [r[name] if math.isfinite(r[name]) and r[name] > 0 else math.nan
                  for r in n["rates"]]  # fmt: skip
            label = get_method(n["method"]).label if name == "ideal" else None
            ax.plot(winds, ys, style, color=colors[n["method"]], label=label, lw=1.2,
                    marker="o" if name == "ideal" else None, ms=3)  # fmt: skip
    f = results["fig13"]["setting"]
    if f["turbulence"] == turbulence and f["latency"] == latency:
        ax.plot([f["wind_speed"]], [f["rate"]], "k*", ms=10)
    for r in results["rates"]:
        ax.axhline(r, color="0.9", lw=0.6, zorder=0)
    ax.set_xscale("log")
    ax.set_yscale("log")
    winds = results["wind_speeds"]
    ax.set_xlim(min(winds) / 1.3, max(winds) * 1.3)
    ax.set_ylim(_lowest(results) / 2, max(results["rates"]) * 4)
    ax.set_xlabel("wind speed (m/s)")
    ax.set_ylabel("frames per second needed")
    ax.set_title(f"{turbulence}, {100 * level:.0f} % of the fitting limit", fontsize=9)
