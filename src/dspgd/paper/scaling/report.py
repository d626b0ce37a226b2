"""``SCALING.md``: the scaling study's report, from the document of ``scaling.json``.

One helper per section, in the report's order: the introduction (:func:`_intro`), the verdicts
on the paper's statement (:func:`_verdicts`), the exponents (:func:`_exponents`) and those at a
held gain (:func:`_held_gain`), a note on the axes (:func:`_axes_note`), one table per axis
(:func:`_axis_table`, its rows :func:`_case_cells`), the cases left out (:func:`_left_out`) and
the measured cost (:func:`_cost`, :func:`_wall_time`).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from dspgd.study.netcdf_store import atomic_write_text

#: The axes in the report's order, with the titles of their tables.
AXES = (
    ("mirror", "Mirror axis: N x N actuators, paper's screens"),
    ("modes", "Modes axis: fixed mirror, Noll 4..M+3 at fixed D/r0"),
)


def _fmt_k(v: float, ci: Sequence[float] | None = None, budget: int | None = None) -> str:
    def one(x: float) -> str:
        if math.isnan(x):
            return "-"
        return f"> {budget}" if math.isinf(x) else f"{x:.0f}" if x >= 10 else f"{x:.1f}"

    text = one(v)
    if ci is not None and not math.isnan(ci[0]):
        text += f" [{one(ci[0])}, {one(ci[1])}]"
    return text


def _fmt_alpha(f: dict) -> str:
    if not np.isfinite(f["alpha"]):
        return "-"
    lo, hi = f["alpha_ci"]
    ci = f" [{lo:.2f}, {hi:.2f}]" if np.isfinite(lo) else ""
    return f"{f['alpha']:.2f}{ci}"


def report_text(results: dict) -> str:
    """The Markdown of ``SCALING.md``.

    Parameters
    ----------
    results : dict
        The document of ``scaling.json`` (:func:`~dspgd.paper.scaling.analysis.analyse`,
        with ``cost`` and ``seconds`` where known).

    Returns
    -------
    str
        The report (no final newline).
    """
    lines = _intro(results) + _verdicts(results) + _exponents(results) + _held_gain(results)
    lines += _axes_note()
    for axis, title in AXES:
        lines += _axis_table(results, axis, title)
    lines += _left_out(results) + _cost(results) + _wall_time(results)
    return "\n".join(lines)


def write_report(results: dict, out: Path) -> Path:
    """Write ``out/SCALING.md``."""
    path = out / "SCALING.md"
    atomic_write_text(path, report_text(results))
    return path


def _intro(results: dict) -> list[str]:
    """The title and the paragraph on the screens, the tuning and what K is."""
    return [
        "# Scaling study: iterations to the fitting limit against the control channels",
        "",
        f"Study `{results['study']}`{' (--quick reduction)' if results['quick'] else ''}: "
        f"{results['screens']} screens per case (seed {results['seed']}), gains tuned per "
        f"case on held-out screens (seed {results['tuning_seed']}) by the seen metric, pupil "
        f"{results['pupil_n_pix']} x {results['pupil_n_pix']}. K: first iteration whose true "
        "Strehl reaches the level times the screen's own fitting limit (the least-squares "
        "mirror fit); median over screens with the bootstrap 95 % interval "
        f"({results['bootstrap']} replicates); a screen that never reaches it is censored "
        "at the budget, and a median over at least half censored screens reads '> budget'. "
        "A budget marked '(every k)': the true Strehl was evaluated every k iterations (and at "
        "the last), so K is the first evaluated iteration at the level: never below the "
        "first iteration that reached it, and at most k - 1 above it where the curve stays "
        "there.",
        "",
    ]


def _verdicts(results: dict) -> list[str]:
    """The rule and the verdict of every mirror-axis fit on the paper's sqrt(N) statement."""
    lines = [
        "## Verdict on the paper's statement (§1: convergence velocity falls as √N)",
        "",
        results["rule"],
        "",
    ]
    for f in results["fits"]:
        if f["axis"] == "mirror":
            lines.append(
                f"* **{f['method']}**, {100 * f['level']:.0f} % of the fitting limit: "
                f"{f['verdict']}."
            )
    return lines


def _exponents(results: dict) -> list[str]:
    """The table of the fitted exponents, one row per axis, method and level."""
    lines = [
        "",
        "## Exponents",
        "",
        "alpha of K = c n^alpha (mirror axis: n = the commands the controller drives, N^2, "
        "or (N+1)^2 on the Fried mirror of the Shack-Hartmann methods; modes axis: n = M "
        "modes); `across` is about the exponent against N (2 alpha).",
        "",
        "| axis | method | level | alpha [95 %] | across | fitted on | left out |",
        "|---|---|---|---|---|---|---|",
    ]
    for f in results["fits"]:
        across = (
            f"{f['alpha_across']:.2f}"
            if f["alpha_across"] is not None and np.isfinite(f["alpha"])
            else "-"
        )
        lines.append(
            f"| {f['axis']} | {f['method']} | {f['level']:g} | {_fmt_alpha(f)} | "
            f"{across} | {f['used']} | {f['dropped']} |"
        )
    return lines + [
        "",
        "(*left out*: bootstrap replicates in which a fitted median was censored.)",
        "",
    ]


def _held_gain(results: dict) -> list[str]:
    """The table of the exponents over the runs of grid values at one tuned gain (none when
    no such fit is finite)."""
    held = [h for h in results.get("held_gain_fits", []) if np.isfinite(h["alpha"])]
    if not held:
        return []
    lines = [
        "### Exponents at a held gain",
        "",
        "The tuned gain moves in steps of the tuning grid (a factor of 4). Where it "
        "switches between neighbouring grid values, K jumps with it and the exponent "
        "above carries the jump. These fits are over the runs of consecutive grid values "
        "that kept the same tuned gain (two values or more), and are free of it.",
        "",
        "| axis | method | level | gain | alpha [95 %] | fitted on | left out |",
        "|---|---|---|---|---|---|---|",
    ]
    for h in held:
        ((g, v),) = h["gain"].items()
        lines.append(
            f"| {h['axis']} | {h['method']} | {h['level']:g} | {g} {v:.4g} | "
            f"{_fmt_alpha(h)} | {h['used']} | {h['dropped']} |"
        )
    return lines + [""]


def _axes_note() -> list[str]:
    """What changes along each axis."""
    return [
        "On the mirror axis only the mirror changes (the same 17-mode screens at every N). On "
        "the modes axis the mirror is fixed: spgd drives all its actuators whatever M, so its "
        "exponent is the effect of the aberration alone; the modal methods control the M "
        "modes, so theirs is that of the aberration and their channels together.",
        "",
    ]


def _axis_table(results: dict, axis: str, title: str) -> list[str]:
    """The table of the cases of ``axis`` (none without a case on it): per case the budget,
    the tuned gain, the Strehl, the fitting limit, and per level K in iterations and frames
    with the censored count."""
    rows = [c for c in results["cases"] if c["axis"] == axis]
    if not rows:
        return []
    levels = [f"{v:g}" for v in results["levels"]]
    lines = [
        f"## {title}",
        "",
        "| method | "
        + ("N | channels" if axis == "mirror" else "N | M")
        + " | budget | tuned gain | S start -> end | fit limit | "
        + " | ".join(f"K{lv} iterations | K{lv} frames | censored {lv}" for lv in levels)
        + " |",
        "|" + "---|" * (7 + 3 * len(levels)),
    ]
    for c in rows:
        lines.append("| " + " | ".join(_case_cells(c, axis, levels)) + " |")
    return lines + [""]


def _case_cells(c: dict, axis: str, levels: Sequence[str]) -> list[str]:
    """The cells of one case's row in :func:`_axis_table` (``levels`` as in ``scaling.json``,
    e.g. ``"0.8"``)."""
    ((g, v),) = c["gain"].items()
    edge = " (edge)" if c["gain_at_grid_edge"] else ""
    if c.get("gain_grid_extended"):
        edge += " (grid extended)"
    cells = [
        c["method"],
        str(c["n_actuators"]),
        str(c["channels"] if axis == "mirror" else c["modes"]),
        str(c["budget"]) + (f" (every {c['every']})" if c.get("every", 1) > 1 else ""),
        f"{g} {v:.4g}{edge}",
        f"{c['strehl_start']:.3f} -> {c['strehl_final']:.3f}",
        f"{c['fitting_limit']:.3f}",
    ]
    for lv in levels:
        d = c["levels"][lv]
        cells += [
            _fmt_k(d["iterations"], d["iterations_ci"], c["budget"]),
            _fmt_k(d["frames"], d["frames_ci"], c["frames_budget"]),
            f"{d['censored']}/{c['screens']}",
        ]
    return cells


def _left_out(results: dict) -> list[str]:
    """The grid values where a method cannot run, with the reason."""
    if not results["skipped"]:
        return []
    lines = ["## Left out", ""]
    for axis, method, x, reason in results["skipped"]:
        lines.append(f"* {method} at {'N' if axis == 'mirror' else 'M'} = {x}: {reason}")
    return lines + [""]


def _cost(results: dict) -> list[str]:
    """The measured wall time of the whole study (``cost``), over every run that computed a
    part of it; none without it."""
    cost = results.get("cost")
    if not cost:
        return []
    hours = cost["total_seconds"] / 3600
    text = (
        f"Measured duration of the whole study: {cost['total_seconds']:.0f} s ({hours:.2f} h)"
        f" of wall time, summed over the runs that computed it: the tuning"
        f" {cost['tuning_seconds']:.0f} s in {cost['tuning_runs']} run(s), the case sweeps"
        f" {cost['sweep_seconds']:.0f} s (each case in the run that finished it)."
    )
    if cost["partial"]:
        text += (
            f" {len(cost['partial'])} case(s) were finished from tasks of an earlier run"
            f" whose time is not counted: {', '.join(cost['partial'])}."
        )
    if cost["not_timed"]:
        text += (
            f" Not timed (no summary recording the run that finished the case):"
            f" {len(cost['not_timed'])} case(s)."
        )
    return [text, ""]


def _wall_time(results: dict) -> list[str]:
    """The wall time of this run (``seconds``); none without it."""
    sec = results.get("seconds", {})
    if not sec:
        return []
    return [
        f"Wall time of this run: {sec['total']:.0f} s (the tuning and sweeps it computed; "
        "a rerun on a complete folder computes none; per case in scaling.json).",
        "",
    ]
