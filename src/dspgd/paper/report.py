"""``REPORT.md``: per figure, the paper's claims beside what the simulation measured.

Every claim is judged by a rule written before the numbers are seen (the thresholds are in the
claim's text; :mod:`dspgd.paper.claims`), never by tuning the simulation. All Strehl values are
the true peak Strehl of the noiseless residual, averaged over the realizations (the summaries
of :mod:`dspgd.paper.view`). "Converged at iteration k" means the mean curve first reaches
95 % of its total gain (``S0 + 0.95 (S_end - S0)``).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import xarray as xr

from dspgd._compat import tomllib
from dspgd.paper.claims import (  # noqa: F401 - the report's names, importable from here
    CLAIMS,
    FIG10_LEVEL,
    TIPTILT_FRACTION,
    Claim,
    bandwidth_rows,
    bandwidth_section,
)
from dspgd.paper.figures import few_note
from dspgd.paper.ranking import LEVELS, ranking_lines
from dspgd.paper.registry import figure_order
from dspgd.paper.view import View
from dspgd.study.netcdf_store import open_results

#: The report's title and the paragraph that says how it judges.
HEAD = [
    "# dspgd: the paper's claims against the simulation",
    "",
    "Fu, Pott, Shen, Rao, Li: SPGD based on decoupling of the software and hardware. "
    "Strehl is the true peak Strehl of the noiseless residual, mean over realizations; "
    '"converged" = 95 % of the curve\'s total gain. The rule that decides each verdict is '
    "in the claim's text; the simulation was not tuned to any claim.",
    "",
]

__all__ = [
    "CLAIMS",
    "FIG10_LEVEL",
    "TIPTILT_FRACTION",
    "Claim",
    "View",
    "bandwidth_rows",
    "experiment_section",
    "summary_lines",
    "write_report",
]


def write_report(outdir: str | Path) -> Path:
    """Write ``outdir/REPORT.md`` from every results file ``outdir/*.nc``; returns its path."""
    out = Path(outdir)
    body: list[str] = []
    verdicts: list[str] = []
    few = 0
    for path in sorted(out.glob("*.nc"), key=lambda p: figure_order(p.stem)):
        ds = open_results(path)
        if "config" not in ds.attrs:
            continue
        lines, claims, indicative = experiment_section(path, ds)
        body += lines
        verdicts += [c.verdict for c in claims]
        few += indicative
    path = out / "REPORT.md"
    path.write_text("\n".join(HEAD + _tally(verdicts, few) + body) + "\n")
    return path


def _tally(verdicts: list[str], few: int) -> list[str]:
    """The count of each verdict, and a warning when ``few`` figures are from fewer than 10
    realizations."""
    counts = {"holds": 0, "partly": 0, "does not hold": 0}
    for verdict in verdicts:
        counts[verdict] += 1
    return [
        f"Verdicts: {counts['holds']} hold, {counts['partly']} partly, "
        f"{counts['does not hold']} do not hold."
        + (
            f" **{few} figure(s) from fewer than 10 realizations: their verdicts are "
            "indicative only.**"
            if few
            else ""
        ),
        "",
    ]


def experiment_section(path: Path, ds: xr.Dataset) -> tuple[list[str], list[Claim], bool]:
    """The section of one results file: its heading and run, its figures, the summary table,
    the experiment's own tables and its claims with their verdicts.

    Parameters
    ----------
    path : Path
        The results file (``NAME.nc``; its figures ``NAME.png``, ``NAME-X.png`` beside it).
    ds : xarray.Dataset
        Its results, with the run's ``config`` attribute.

    Returns
    -------
    tuple of (list of str, list of Claim, bool)
        The Markdown lines, the claims judged, and whether the run has too few realizations
        for its verdicts to be more than indicative.
    """
    exp = tomllib.loads(ds.attrs["config"])["experiment"]
    v = View(ds)
    head = f"Fig. {exp['figure']}: " if exp["figure"] else ""
    lines = [
        f"## {head}{exp['title']} (`{exp['name']}`)",
        "",
        f"{v.realizations} realizations, {v.iterations} iterations, seed {exp['seed']}, "
        f"dspgd {ds.attrs.get('dspgd_version', '?')}. Results: `{path.name}`.",
        "",
    ]
    if v.every > 1:
        lines += [
            f"Diagnostics every {v.every} iterations (`[diagnostics] every`): the Strehl "
            f"S(i) is that of the last evaluated iteration up to i, and convergence "
            f"iterations are resolved to {v.every}.",
            "",
        ]
    note = few_note(v.realizations)
    if note:
        lines += [
            f"> **Caveat:** {note}. The verdicts below and the 10-90 % bands of the figure "
            f"are from {v.realizations} realizations; rerun with `--screens 10` or more "
            "(the paper's 50 by default) before drawing conclusions.",
            "",
        ]
    lines += _figure_lines(path, exp) + summary_lines(v) + [""]
    if exp["name"] == "beyond":
        lines += _beyond(v)
    if exp["name"] == "fig13":
        lines += _fig13_gap(v)
    claims = CLAIMS.get(exp["name"], lambda _v: [])(v)
    if exp["name"] == "fig11b":
        table, extra = bandwidth_section(v, exp["frame_rate"])
        lines += ["Bandwidth estimate of §5.2 (frames until converged):", ""]
        lines += table + [""]
        claims = claims + extra
    tag = f" ({v.realizations} realizations: indicative)" if note else ""
    return lines + _claim_lines(claims, tag), claims, bool(note)


def _figure_lines(path: Path, exp: dict) -> list[str]:
    """The figures of the experiment that exist beside ``path`` (its PNG, then one per
    ``figure_x``), as Markdown images."""
    pngs = [path.with_suffix(".png")] + [
        path.with_name(f"{path.stem}-{x}.png") for x in exp.get("figure_x", [])
    ]
    lines = []
    for png in (p for p in pngs if p.exists()):
        lines += [f"![{png.stem}]({png.name})", ""]
    return lines


def _claim_lines(claims: list[Claim], tag: str) -> list[str]:
    """The table of ``claims`` with their verdicts (``tag`` after each verdict); none without
    a claim."""
    if not claims:
        return []
    lines = ["| where | the paper says | measured | verdict |", "|---|---|---|---|"]
    for c in claims:
        lines.append(f"| {c.where} | {c.paper} | {c.measured} | **{c.verdict}**{tag} |")
    return lines + [""]


def _fig13_gap(v: View) -> list[str]:
    """The gap between the final mean true Strehl and the final mean instantaneous fitting
    limit, per method and wind speed (what holds the dynamic loop back: docs/experiments.md,
    ``scripts/dynamic_gap.py``)."""
    if "fitting_limit_now" not in v.ds:
        return []
    lines = [
        "Gap to the instantaneous fitting limit (the true Strehl of the least-squares fit of "
        "the current AR(1) screen by the method's mirror: 8 x 8 for DSPGD2-PDI, the Fried "
        "9 x 9 for the Shack-Hartmann methods), at the last iteration, mean over "
        "realizations. On 10 screens at 1 m/s, DSPGD2-PDI's gap is unchanged with the "
        "screen frozen, with 8 x 8 sensors or with scanned gains, and halves without "
        "tip/tilt in the screens (docs/experiments.md, `scripts/dynamic_gap.py`):",
        "",
        "| method | configuration | final Strehl | instantaneous fitting limit | gap |",
        "|---|---|---|---|---|",
    ]
    for m in v.methods:
        for j, lab in enumerate(v.labels):
            final, lim, gap = v.gap(m, j)
            lines.append(f"| {m} | {lab} | {final:.3f} | {lim:.3f} | {gap:.3f} |")
    return lines + [""]


def _beyond(v: View) -> list[str]:
    """The ranking tables of ``beyond`` (:mod:`dspgd.paper.ranking`)."""
    lv = " and ".join(f"{100 * x:.0f} %" for x in LEVELS)
    lines = [
        f"Ranking by sensor frames (the fair axis) to reach {lv} of the fitting limit "
        "(per realization the first iteration with a true Strehl at or above that fraction of "
        "its instantaneous fitting limit; frames include calibration). Each cell: median over "
        "realizations [bootstrap 95 % interval]; a realization that never gets there counts "
        'as beyond the run, so "not reached" means over half of them (or, for an interval '
        "end, too many in a resample) did not. The Strehl at the common frame budget is the "
        "mean true Strehl at each method's last iteration within the smallest final frame "
        "count of the configuration.",
        "",
    ]
    for j, lab in enumerate(v.labels):
        lines += [f"**{lab}**", ""] + ranking_lines(v.ds, j) + [""]
    return lines


def summary_lines(v: View) -> list[str]:
    """Markdown table: mean Strehl at iterations 0, 10, 40 and the end, the fitting limit, the
    realizations the loop flagged as diverged (they are in the means: counted here so that
    none is averaged in silently; ``-`` for results written before the flag existed) and the
    peak resident memory of the process that ran the point (MB = 1e6 bytes; ``-`` where not
    recorded)."""
    end = v.iterations
    lines = [
        f"| method | configuration | S(0) | S(10) | S(40) | S({end}) | worst S({end}) | "
        "fitting limit | diverged | peak memory (MB) |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for m in v.methods:
        for j, lab in enumerate(v.labels):
            worst = float(np.nanmin(v.ds["strehl"].isel(v._sel(m, j)).values[:, -1]))
            lim = v.limit(m, j)
            if "diverged" in v.ds:
                flags = np.asarray(v.ds["diverged"].isel(v._sel(m, j)).values, dtype=bool)
                diverged = f"{int(flags.sum())}/{flags.size}"
            else:
                diverged = "-"
            rss = v.peak_rss(m, j)
            lines.append(
                f"| {m} | {lab} | {v.at(m, 0, j):.3f} | {v.at(m, 10, j):.3f} | "
                f"{v.at(m, 40, j):.3f} | {v.final(m, j):.3f} | {worst:.3f} | "
                f"{'-' if np.isnan(lim) else f'{lim:.3f}'} | {diverged} | "
                f"{'-' if np.isnan(rss) else f'{rss / 1e6:.0f}'} |"
            )
    return lines
