"""``REPORT.md``: per figure, the paper's claims beside what the simulation measured.

Every claim is judged by a rule written before the numbers are seen (the thresholds are in the
claim's text; :mod:`dspgd.paper.claims`), never by tuning the simulation; a claim that does
not hold says which way it fails. All Strehl values are the true peak Strehl of the noiseless
residual, averaged over the realizations (the summaries of :mod:`dspgd.paper.view`).
"Converged at iteration k" means the mean curve first reaches 95 % of its total gain
(``S0 + 0.95 (S_end - S0)``).

An experiment of the user's own (an ``experiment.name`` that is not one of
:func:`dspgd.paper.registry.builtin_names`) gets its section without claims; a folder of own
experiments only gets the title :data:`OWN_HEAD` and no verdict count. Every table cell goes
through :func:`~dspgd.paper.view.md_cell`, so a label with ``|`` keeps its table whole.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import xarray as xr

from dspgd._compat import tomllib
from dspgd.files import write_text
from dspgd.paper.claims import (
    CLAIMS,
    FIG10_LEVEL,
    TIPTILT_FRACTION,
    Claim,
    bandwidth_claims,
    pace,
)
from dspgd.paper.figures import few_note
from dspgd.paper.ranking import LEVELS, ranking_lines
from dspgd.paper.registry import builtin_names, figure_order
from dspgd.paper.view import View, bandwidth_rows, md_cell, md_line
from dspgd.study.netcdf_store import open_results

#: What the summary tables' mirror column means.
MIRRORS = (
    'The summary tables name the mirror each method drives: "N x N", or "N+1 x N+1 Fried" '
    "for a mirror whose actuators sit on the corners of the N x N subapertures (by default "
    "the Shack-Hartmann methods, in the Fried registration, and the WFC baseline)."
)
#: The report's title and the paragraph that says how it judges (a folder with a built-in
#: experiment).
HEAD = [
    "# dspgd: the paper's claims against the simulation",
    "",
    "Fu, Pott, Shen, Rao, Li: SPGD based on decoupling of the software and hardware. "
    "Strehl is the true peak Strehl of the noiseless residual, mean over realizations; "
    '"converged" = 95 % of the curve\'s total gain. The rule that decides each verdict is '
    "in the claim's text; the simulation was not tuned to any claim. A verdict other than "
    '"holds" says which way the measurement departs from the claim. ' + MIRRORS,
    "",
]
#: The title and paragraph of a folder of the user's own experiments only.
OWN_HEAD = [
    "# dspgd: results",
    "",
    "Strehl is the true peak Strehl of the noiseless residual, mean over realizations; "
    "the fitting limit is that of the mirror each method drives (the least-squares fit of the "
    "screen); diverged counts the realizations the loop flagged (they are in the means). "
    + MIRRORS,
    "",
]

__all__ = [
    "CLAIMS",
    "FIG10_LEVEL",
    "TIPTILT_FRACTION",
    "HEAD",
    "OWN_HEAD",
    "Claim",
    "View",
    "bandwidth_rows",
    "bandwidth_section",
    "experiment_section",
    "summary_lines",
    "write_report",
]


def write_report(outdir: str | Path) -> Path:
    """Write ``outdir/REPORT.md`` from every results file ``outdir/*.nc``; returns its path.

    With a built-in experiment among them the report opens with :data:`HEAD` and the count of
    the verdicts of the built-in experiments' claims; the user's own experiments get their
    sections without claims (and, with none built in, the title :data:`OWN_HEAD`). The file
    is written whole, never through a link (:func:`dspgd.files.write_text`).
    """
    out = Path(outdir)
    body: list[str] = []
    verdicts: list[str] = []
    few, builtin, own = 0, 0, []
    names = set(builtin_names())
    for path in sorted(out.glob("*.nc"), key=lambda p: figure_order(p.stem)):
        ds = open_results(path)
        if "config" not in ds.attrs:
            continue
        name = tomllib.loads(ds.attrs["config"])["experiment"]["name"]
        ours = name in names
        lines, claims, indicative = experiment_section(path, ds, builtin=ours)
        body += lines
        verdicts += [c.verdict for c in claims]
        few += indicative and ours
        builtin += ours
        own += [] if ours else [name]
    if builtin:
        head = HEAD + _tally(verdicts, few)
        if own:
            head += [f"Experiments of your own, without claims: {_names(own)}.", ""]
    else:
        head = OWN_HEAD
    path = out / "REPORT.md"
    text = "\n".join(head + body) + "\n"
    return write_text(path, text, root=out, kept="the results and figures are kept")


def _names(names: list[str]) -> str:
    return ", ".join(f"`{md_line(n)}`" for n in names)


def _tally(verdicts: list[str], few: int) -> list[str]:
    """The count of each verdict (of the built-in experiments' claims), and a warning when
    ``few`` of them are from fewer than 10 realizations."""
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


def experiment_section(
    path: Path, ds: xr.Dataset, builtin: bool | None = None
) -> tuple[list[str], list[Claim], bool]:
    """The section of one results file: its heading and run, its figures, the summary table,
    the experiment's own tables and, for a built-in experiment, its claims with their
    verdicts.

    Parameters
    ----------
    path : Path
        The results file (``NAME.nc``; its figures ``NAME.png``, ``NAME-X.png`` beside it).
    ds : xarray.Dataset
        Its results, with the run's ``config`` attribute.
    builtin : bool, optional
        Whether it is a built-in experiment, judged by the paper's claims (default: whether
        its name is one of :func:`~dspgd.paper.registry.builtin_names`).

    Returns
    -------
    tuple of (list of str, list of Claim, bool)
        The Markdown lines, the claims judged (none for an own experiment), and whether the
        run has too few realizations for its numbers to be more than indicative.
    """
    exp = tomllib.loads(ds.attrs["config"])["experiment"]
    if builtin is None:
        builtin = exp["name"] in builtin_names()
    v = View(ds)
    head = f"Fig. {md_line(exp['figure'])}: " if exp["figure"] else ""
    lines = [
        f"## {head}{md_line(exp['title'])} (`{md_line(exp['name'])}`)",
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
            f"> **Caveat:** {note}. The {'verdicts' if builtin else 'numbers'} below and the "
            f"10-90 % bands of the figure are from {v.realizations} realizations; rerun with "
            "`--screens 10` or more"
            + (" (the paper's 50 by default)" if builtin else "")
            + " before drawing conclusions.",
            "",
        ]
    lines += _figure_lines(path, exp) + summary_lines(v) + [""]
    if not builtin:
        return lines, [], bool(note)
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


def bandwidth_section(v: View, frame_rate: float) -> tuple[list[str], list[Claim]]:
    """§5.2's bandwidth estimate (:func:`~dspgd.paper.view.bandwidth_rows`) as a Markdown
    table, with a note that says whether DSPGD2-PDI converges faster or slower than the
    paper's estimate of ``frame_rate / 40`` Hz, and its claim
    (:func:`~dspgd.paper.claims.bandwidth_claims`).

    Parameters
    ----------
    v : View
        The results of ``fig11b``.
    frame_rate : float
        Sensor frames per second (Hz).

    Returns
    -------
    tuple of (list of str, list of Claim)
        The table's lines (and note) and the claim (none without a converged DSPGD2-PDI).
    """
    rows = bandwidth_rows(v, frame_rate)
    lines = [
        "| method | iterations to converge | frames / iteration | loop frames to converge | "
        f"time at {frame_rate:g} Hz (ms) | bandwidth (Hz) | calibration frames | final Strehl |",
        "|---|---|---|---|---|---|---|---|",
    ]

    def fmt(x, spec):
        return "-" if x is None else format(x, spec)

    for r in rows:
        lines.append(
            f"| {md_cell(r['method'])} | {fmt(r['iterations'], 'd')} | "
            f"{r['frames_per_iteration']:.0f} | {fmt(r['frames'], '.0f')} | "
            f"{fmt(r['time_ms'], '.0f')} | {fmt(r['bandwidth_hz'], '.1f')} | "
            f"{r['calibration']:.0f} | {r['final']:.3f} |"
        )
    claims = bandwidth_claims(rows, frame_rate)
    pdi = next((r for r in rows if r["method"] == "dspgd2-pdi" and r["bandwidth_hz"]), None)
    if pdi is not None:
        paper = frame_rate / 40
        lines += [
            "",
            f"DSPGD2-PDI converges in {pdi['frames']:.0f} loop frames, {pdi['bandwidth_hz']:.1f}"
            f" Hz at {frame_rate:g} Hz frames: {pace(pdi['bandwidth_hz'], paper)} the paper's "
            f"estimate of 1 kHz / 40 = {paper:g} Hz (one correction every 40 frames).",
        ]
    return lines, claims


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
    """The table of ``claims`` with their verdicts (``tag`` after each verdict, then the way
    it fails); none without a claim."""
    if not claims:
        return []
    lines = ["| where | the paper says | measured | verdict |", "|---|---|---|---|"]
    for c in claims:
        why = f": {c.why}" if c.why else ""
        cells = [c.where, c.paper, c.measured]
        lines.append(
            "| " + " | ".join(map(md_cell, cells)) + f" | **{c.verdict}**{tag}{md_cell(why)} |"
        )
    return lines + [""]


def _fig13_gap(v: View) -> list[str]:
    """The gap between the final mean true Strehl and the final mean instantaneous fitting
    limit, per method and wind speed (what holds the dynamic loop back: the Experiments page
    of the documentation)."""
    if "fitting_limit_now" not in v.ds:
        return []
    lines = [
        "Gap to the instantaneous fitting limit (the true Strehl of the least-squares fit of "
        "the current AR(1) screen by the mirror the method drives), at the last iteration, "
        "mean over realizations. On 10 screens at 1 m/s, DSPGD2-PDI's gap is unchanged with "
        "the screen frozen, with 8 x 8 sensors or with scanned gains, and halves without "
        "tip/tilt in the screens (the Experiments page of the documentation):",
        "",
        "| method | configuration | mirror | final Strehl | instantaneous fitting limit | gap |",
        "|---|---|---|---|---|---|",
    ]
    for m in v.methods:
        for j, lab in enumerate(v.labels):
            final, lim, gap = v.gap(m, j)
            cells = " | ".join(map(md_cell, (m, lab, v.mirror(m, j))))
            lines.append(f"| {cells} | {final:.3f} | {lim:.3f} | {gap:.3f} |")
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
        lines += [f"**{md_line(lab)}**", ""] + ranking_lines(v.ds, j) + [""]
    return lines


def summary_lines(v: View) -> list[str]:
    """Markdown table: per method and configuration the mirror the method drives
    (:meth:`~dspgd.paper.view.View.mirror`: ``N x N``, or ``N+1 x N+1 Fried`` for the
    Shack-Hartmann methods' Fried registration and the WFC), mean Strehl at iterations 0,
    10, 40 and the end, the fitting limit (of that mirror), the realizations the loop flagged
    as diverged (they are in the means: counted here so that none is averaged in silently;
    ``-`` for results written before the flag existed) and the peak resident memory of the
    process that ran the point (MB = 1e6 bytes; ``-`` where not recorded)."""
    end = v.iterations
    lines = [
        f"| method | configuration | mirror | S(0) | S(10) | S(40) | S({end}) | "
        f"worst S({end}) | fitting limit | diverged | peak memory (MB) |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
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
            cells = " | ".join(map(md_cell, (m, lab, v.mirror(m, j))))
            lines.append(
                f"| {cells} | {v.at(m, 0, j):.3f} | {v.at(m, 10, j):.3f} | "
                f"{v.at(m, 40, j):.3f} | {v.final(m, j):.3f} | {worst:.3f} | "
                f"{'-' if np.isnan(lim) else f'{lim:.3f}'} | {diverged} | "
                f"{'-' if np.isnan(rss) else f'{rss / 1e6:.0f}'} |"
            )
    return lines
