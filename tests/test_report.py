"""REPORT.md: the user's own experiments without the paper's claims, every failing verdict
with the way it fails, the mirror each method drives, and tables that no label breaks.

The claim checks run on synthetic results whose curves are steps (``s0`` before iteration
``k``, ``s1`` from it on), so that each rule's number (an iteration, a Strehl, a bandwidth) is
known exactly and every claim can be made to fail on either side of its rule. The report
checks run ``dspgd run`` on a tiny config (32-pixel pupil, 4 x 4 mirror, 2 realizations,
3 iterations) and compare the report with the results file and with the plants of the
method registry.
"""

from __future__ import annotations

import json
import re

import numpy as np
import pytest
import xarray as xr

from dspgd.paper.claims import CLAIMS, Claim
from dspgd.paper.report import bandwidth_section, write_report
from dspgd.paper.view import View, md_cell

N = 200  # iterations of the synthetic runs


def step(s0: float, s1: float, k: int | None) -> np.ndarray:
    """A curve at ``s0`` before iteration ``k`` and at ``s1`` from it (never: ``k=None``)."""
    c = np.full(N + 1, float(s0))
    if k is not None:
        c[k:] = s1
    return c


def results(curves, labels=("base",), realizations=2, limit=0.9, **extra) -> xr.Dataset:
    """Synthetic results: ``curves[method]`` is one curve for every configuration and
    realization, a list of one per configuration, or an array ``(C, R, N + 1)``; ``extra``
    holds whole variables ``(method, configuration, realization[, iteration])`` by name
    (``eta``, ``fitting_limit``, ``final_step_fraction``) as dicts of the same kinds."""
    methods, c, r = list(curves), len(labels), realizations

    def full(value, tail):
        a = np.asarray(value, dtype=float)
        if a.ndim == len(tail):  # one for all configurations and realizations
            a = np.broadcast_to(a, (c, r, *tail))
        elif a.ndim == len(tail) + 1:  # one per configuration
            a = np.broadcast_to(a[:, None], (c, r, *tail))
        return np.array(a)

    def var(values, tail=(N + 1,), default=None):
        return np.stack([full(values.get(m, default), tail) for m in methods])

    dims = ("method_name", "configuration", "realization")
    data = {
        "strehl": ((*dims, "iteration"), var(curves)),
        "eta": ((*dims, "iteration"), var(extra.get("eta", {}), default=np.zeros(N + 1))),
        "fitting_limit": (dims, var(extra.get("fitting_limit", {}), (), limit)),
        "final_wrapped_rms": (dims, np.zeros((len(methods), c, r))),
        "final_step_fraction": (dims, var(extra.get("final_step_fraction", {}), (), 0.0)),
        "frames": (
            ("method_name", "configuration", "iteration"),
            np.broadcast_to(np.arange(N + 1.0), (len(methods), c, N + 1)).copy(),
        ),
    }
    coords = {"method_name": methods, "configuration": list(labels), "iteration": np.arange(N + 1)}
    if "configuration_set" in extra:
        coords["configuration_set"] = ("configuration", extra["configuration_set"])
    return xr.Dataset(data, coords=coords)


def judge(name: str, ds: xr.Dataset, index: int) -> Claim:
    return CLAIMS[name](View(ds))[index]


def check(claim: Claim, verdict: str, says: list[str], not_says: tuple[str, ...] = ()) -> None:
    """The verdict, the direction text it must give and the words of the other way it must
    not give; a claim that holds gives none."""
    assert claim.verdict == verdict, (claim.verdict, claim.why, claim.measured)
    assert (claim.why == "") == (verdict == "holds"), claim.why
    for text in says:
        assert text in claim.why, (text, claim.why)
    for word in not_says:
        assert word not in claim.why, (word, claim.why)


# --- Fig. 4 ------------------------------------------------------------------------------


def fig4(pdi=20, sh=25, spgd=150, d1=0.8, d3=0.5) -> xr.Dataset:
    return results(
        {
            "spgd": step(0.2, 0.8, spgd),
            "dspgd1": step(0.2, d1, 5),
            "dspgd2-pdi": step(0.2, 0.8, pdi),
            "dspgd2-sh": step(0.2, 0.8, sh),
            "dspgd3": step(0.2, d3, 5),
        },
        limit=0.8,
    )


def test_fig4_speed_says_slower_or_faster():
    check(judge("fig4", fig4(), 0), "holds", [])
    check(
        judge("fig4", fig4(sh=35), 0),
        "partly",
        ["slower: DSPGD2-SH within 40 but not 30 (converged at iteration 35)"],
        ("faster", "DSPGD2-PDI"),
    )
    check(
        judge("fig4", fig4(pdi=52), 0),
        "does not hold",
        ["slower: DSPGD2-PDI converged at iteration 52, the claim says by 30"],
        ("faster", "DSPGD2-SH"),
    )
    check(
        judge("fig4", fig4(pdi=None), 0),
        "does not hold",
        ["slower: DSPGD2-PDI did not converge in 200 iterations, the claim says by 30"],
    )
    # SPGD reaches 0.9 x 0.8 = 0.72 at iteration 60, the paper says it needs hundreds
    check(
        judge("fig4", fig4(spgd=60), 0),
        "does not hold",
        ["SPGD faster than the paper: reaches 0.720 at iteration 60"],
        ("slower",),
    )


def test_fig4_soft_and_hard_decoupling_says_higher_or_lower():
    check(judge("fig4", fig4(), 1), "holds", [])
    check(
        judge("fig4", fig4(d1=0.9), 1),
        "does not hold",
        ["DSPGD1 higher than DSPGD2-PDI by 0.100"],
        ("lower",),
    )
    check(
        judge("fig4", fig4(d1=0.7), 1),
        "does not hold",
        ["DSPGD1 lower than DSPGD2-PDI by 0.100"],
        ("higher",),
    )


def test_fig4_dspgd3_says_higher_than_a_local_extremum():
    check(judge("fig4", fig4(d3=0.6), 2), "holds", [])  # 75 % of the limit 0.8
    check(
        judge("fig4", fig4(d3=0.7), 2),
        "does not hold",
        ["higher: DSPGD3 ends at 88 % of its fitting limit"],
    )


# --- Fig. 6 and 8: the same limit across resolutions ---------------------------------------


@pytest.mark.parametrize("name", ["fig6", "fig8"])
def test_same_limits_name_the_higher_configuration(name):
    labels = ("8x8", "16x16", "32x32")

    def run(finals):
        return results({"dspgd2-pdi": [step(0.2, f, 5) for f in finals]}, labels)

    check(judge(name, run([0.80, 0.82, 0.83]), 0), "holds", [])
    check(
        judge(name, run([0.80, 0.88, 0.85]), 0),
        "partly",
        ["higher by 0.080 with 16x16 (0.880) than with 8x8 (0.800)", "(within 0.1)"],
    )
    check(
        judge(name, run([0.90, 0.70, 0.85]), 0),
        "does not hold",
        ["higher by 0.200 with 8x8 (0.900) than with 16x16 (0.700)"],
        ("within 0.1",),
    )


# --- Fig. 7 --------------------------------------------------------------------------------


def fig7(m1=(0.75, 5), m2=(0.85, 100), spgd=(0.5, 10)) -> xr.Dataset:
    return results(
        {
            "m-dspgd1": step(0.2, *m1),
            "m-dspgd2": step(0.2, *m2),
            "spgd": step(0.2, *spgd),
            "dspgd2-pdi": step(0.2, 0.8, 10),
        }
    )


def test_fig7_grouping_says_slower_or_higher():
    check(judge("fig7", fig7(), 0), "holds", [])
    check(
        judge("fig7", fig7(m1=(0.75, 50)), 0),
        "partly",
        ["slower: M-DSPGD1 not above M-DSPGD2 at iteration 10 (0.200 against 0.200)"],
        ("higher",),
    )
    check(
        judge("fig7", fig7(m1=(0.9, 5)), 0),
        "partly",
        ["higher limit: M-DSPGD1 not below M-DSPGD2 at the end (0.900 against 0.850)"],
        ("slower",),
    )


def test_fig7_m_dspgd2_pace_says_faster_or_slower():
    check(judge("fig7", fig7(), 1), "holds", [])
    check(
        judge("fig7", fig7(m2=(0.85, 20)), 1),
        "does not hold",
        ["faster: M-DSPGD2 converged at iteration 20"],
        ("slower",),
    )
    check(
        judge("fig7", fig7(m2=(0.85, 180)), 1),
        "does not hold",
        ["slower: M-DSPGD2 converged at iteration 180"],
        ("faster",),
    )
    check(
        judge("fig7", fig7(spgd=(0.9, 60)), 1),
        "does not hold",
        ["SPGD faster than the paper: reaches 0.807 at iteration 60"],
        ("slower",),
    )


def test_fig7_limit_says_higher_or_lower():
    check(judge("fig7", fig7(), 2), "holds", [])
    check(
        judge("fig7", fig7(m2=(0.95, 100)), 2),
        "does not hold",
        ["higher: M-DSPGD2 ends at 0.950, above 0.9"],
        ("lower", "M-DSPGD1"),
    )
    check(
        judge("fig7", fig7(m1=(0.6, 5)), 2),
        "does not hold",
        ["lower: M-DSPGD1 ends at 0.600, below 0.7"],
        ("higher", "M-DSPGD2"),
    )


# --- Fig. 9 --------------------------------------------------------------------------------

NOISE = ("R_noise = 0", "R_noise = 0.1", "R_noise = 0.2", "R_noise = 0.3")


def fig9(pdi, sh) -> xr.Dataset:
    return results(
        {
            "dspgd2-pdi": [step(0.2, f, 5) for f in pdi],
            "dspgd2-sh": [step(0.2, f, 5) for f in sh],
        },
        NOISE,
    )


GOOD = (0.9, 0.88, 0.81, 0.8)  # drops of 10 % and 11 %


def test_fig9_drop_says_smaller_or_bigger():
    check(judge("fig9", fig9(GOOD, GOOD), 0), "holds", [])
    check(
        judge("fig9", fig9((0.9, 0.9, 0.89, 0.88), GOOD), 0),
        "does not hold",
        ["smaller drop than the paper at R=0.2: 1.1 %", "at R=0.3: 2.2 %"],
        ("bigger",),
    )
    check(
        judge("fig9", fig9(GOOD, (0.9, 0.8, 0.5, 0.4)), 2),
        "does not hold",
        ["bigger drop than the paper at R=0.2: 44.4 %", "at R=0.3: 55.6 %"],
        ("smaller",),
    )
    check(
        judge("fig9", fig9(GOOD, (0.9, 0.85, 0.72, 0.7)), 2),
        "partly",
        ["bigger drop than the paper at R=0.2: 20.0 %", "at R=0.3: 22.2 %"],
    )


def test_fig9_monotony_says_higher_at_more_noise():
    check(judge("fig9", fig9(GOOD, GOOD), 1), "holds", [])
    check(
        judge("fig9", fig9((0.9, 0.88, 0.9, 0.8), GOOD), 1),
        "does not hold",
        ["higher at more noise: R=0.1 0.880, R=0.2 0.900 (+0.020"],
    )


def test_fig9_tolerance_says_which_drops_more():
    check(judge("fig9", fig9(GOOD, (0.9, 0.89, 0.85, 0.84)), 4), "holds", [])
    check(
        judge("fig9", fig9((0.9, 0.89, 0.85, 0.84), GOOD), 4),
        "does not hold",
        ["bigger drop with the S-H: SH 11.1 % against PDI 6.7 %"],
    )


# --- Fig. 10 -------------------------------------------------------------------------------


def fig10(k=30, s1=0.6, eta=(0.5, 0.1), sspgd=0.4) -> xr.Dataset:
    return results(
        {"dspgd1": step(0.2, s1, k), "spgd": step(0.2, 0.4, 30), "sspgd": step(0.2, sspgd, 30)},
        eta={"dspgd1": np.full(N + 1, eta[0]), "spgd": np.full(N + 1, eta[1])},
    )


def test_fig10_half_strehl_says_slower():
    check(judge("fig10", fig10(), 0), "holds", [])
    check(
        judge("fig10", fig10(k=60), 0),
        "partly",
        ["slower: DSPGD1 reaches 0.50 at iteration 60, the claim says by 40 (within 80)"],
    )
    check(
        judge("fig10", fig10(k=120), 0),
        "does not hold",
        ["slower: DSPGD1 reaches 0.50 at iteration 120"],
        ("within 80",),
    )
    check(
        judge("fig10", fig10(s1=0.45), 0),
        "does not hold",
        ["slower: DSPGD1 does not reach 0.50 in 200 iterations, the claim says by 40"],
    )


def test_fig10_correlation_says_lower():
    check(judge("fig10", fig10(), 1), "holds", [])
    check(
        judge("fig10", fig10(eta=(0.1, 0.5)), 1),
        "does not hold",
        ["lower: DSPGD1's mean abs(eta_E) 0.100 is not above SPGD's 0.500"],
    )


def test_fig10_speed_says_slower_than_which_method():
    check(judge("fig10", fig10(), 2), "holds", [])
    check(
        judge("fig10", fig10(sspgd=0.7), 2),
        "does not hold",
        ["slower: DSPGD1 0.600 at iteration 40, not above sspgd's 0.700"],
        ("above spgd's",),
    )


# --- Fig. 11 -------------------------------------------------------------------------------


def test_fig11a_says_lower_or_higher():
    labels = ("8x8", "16x16", "32x32")

    def run(s):
        return results({"dspgd1": [step(0.2, x, 20) for x in s]}, labels)

    check(judge("fig11a", run((0.7, 0.92, 0.95)), 0), "holds", [])
    check(
        judge("fig11a", run((0.7, 0.87, 0.95)), 0),
        "partly",
        ["lower: 16x16 0.870 at iteration 40, the claim says above 0.9"],
        ("higher",),
    )
    check(
        judge("fig11a", run((0.96, 0.92, 0.95)), 0),
        "partly",
        ["higher: 8x8 0.960 at iteration 40, not below the finer mirrors' 0.920"],
        ("lower",),
    )
    check(
        judge("fig11a", run((0.96, 0.8, 0.95)), 0),
        "does not hold",
        [
            "lower: 16x16 0.800",
            "higher: 8x8 0.960 at iteration 40, not below the finer mirrors' 0.800",
        ],
    )


def fig11b(pdi=0.8, sh=0.5, d4=0.7, k=40) -> xr.Dataset:
    return results(
        {
            "dspgd1": step(0.2, 0.6, 30),
            "dspgd2-pdi": step(0.2, pdi, k),
            "dspgd2-sh": step(0.2, sh, 10),
            "dspgd4": step(0.2, d4, 10),
            "wfc": step(0.2, 0.9, 3),
        },
        realizations=4,
    )


def test_fig11b_claims_say_lower_higher_or_fewer_trapped():
    for j in range(3):
        check(judge("fig11b", fig11b(), j), "holds", [])
    check(
        judge("fig11b", fig11b(d4=0.4), 0),
        "does not hold",
        ["lower: DSPGD4 0.400 is not above DSPGD2-SH 0.500"],
    )
    # 0.85 >= 0.9 x 0.9: no realization is trapped
    check(
        judge("fig11b", fig11b(sh=0.85, d4=0.86), 1),
        "does not hold",
        ["fewer trapped than the paper: 0 % of the realizations"],
    )
    check(
        judge("fig11b", fig11b(sh=0.85, pdi=0.8, d4=0.86), 2),
        "does not hold",
        ["higher: DSPGD2-SH 0.850 is not below DSPGD2-PDI 0.800"],
    )


@pytest.mark.parametrize(
    ("k", "verdict", "says", "other"),
    [
        (40, "holds", [], "slower"),  # 40 frames: 25 Hz, the paper's estimate
        (14, "does not hold", ["faster than the paper (71 Hz against 25 Hz)"], "slower"),
        (100, "does not hold", ["slower than the paper (10 Hz against 25 Hz)"], "faster"),
    ],
)
def test_bandwidth_says_faster_or_slower_than_the_paper(k, verdict, says, other):
    """One frame per iteration: converged at iteration k is k loop frames, 1000 / k Hz."""
    lines, claims = bandwidth_section(View(fig11b(k=k)), 1000.0)
    (claim,) = claims
    check(claim, verdict, says, (other,))
    assert f"{1000 / k:.1f} Hz" in claim.measured and f"{k} loop frames" in claim.measured
    note = lines[-1]
    assert note.startswith(f"DSPGD2-PDI converges in {k} loop frames, {1000 / k:.1f} Hz")
    pace = {40: "as fast as", 14: "faster than", 100: "slower than"}[k]
    assert f"{pace} the paper's estimate of 1 kHz / 40 = 25 Hz" in note


# --- Fig. 12 and 13 ------------------------------------------------------------------------


def test_fig12_says_fewer_or_more_steps():
    def run(pdi, d4):
        return results(
            {"dspgd2-pdi": step(0.2, 0.8, 10), "dspgd4": step(0.2, 0.8, 10)},
            final_step_fraction={"dspgd2-pdi": pdi, "dspgd4": d4},
        )

    check(judge("fig12", run(0.5, 0.0), 0), "holds", [])
    check(
        judge("fig12", run(0.0, 0.0), 0),
        "does not hold",
        ["fewer 2 pi steps with DSPGD2-PDI than the paper: 0 % of the runs"],
        ("DSPGD4",),
    )
    check(
        judge("fig12", run(0.5, [[0.5, 0.0]]), 0),
        "partly",
        ["more 2 pi steps with DSPGD4 than the paper: 50 % of the runs"],
        ("fewer",),
    )
    check(
        judge("fig12", run(0.5, 0.5), 0),
        "does not hold",
        ["more 2 pi steps with DSPGD4 than the paper: 100 % of the runs"],
        ("fewer",),
    )


WIND = ("1 m/s", "5 m/s", "10 m/s")


def fig13(pdi=(0.6, 0.5, 0.4), d4=(0.55, 0.45, 0.35), k=(50, 50, 50)) -> xr.Dataset:
    return results(
        {
            "dspgd2-pdi": [step(0.1, s, kk) for s, kk in zip(pdi, k, strict=True)],
            "dspgd4": [step(0.1, s, 50) for s in d4],
        },
        WIND,
    )


def test_fig13_claims_say_which_way():
    for j in range(4):
        check(judge("fig13", fig13(), j), "holds", [])
    check(
        judge("fig13", fig13(pdi=(0.5, 0.6, 0.4), d4=(0.45, 0.44, 0.35)), 0),
        "does not hold",
        ["not lower at a faster wind: 5 m/s 0.600 against 1 m/s 0.500"],
    )
    check(
        judge("fig13", fig13(d4=(0.55, 0.65, 0.35)), 2),
        "does not hold",
        ["higher: at 5 m/s DSPGD4 0.650 is not below DSPGD2-PDI 0.500"],
        ("1 m/s",),
    )
    check(
        judge("fig13", fig13(k=(10, 50, 50)), 3),
        "partly",
        ["faster: at 1 m/s DSPGD2-PDI converged at iteration 10"],
        ("slower", "5 m/s"),
    )
    check(
        judge("fig13", fig13(k=(120, 150, 50)), 3),
        "does not hold",
        [
            "slower: at 1 m/s DSPGD2-PDI converged at iteration 120",
            "slower: at 5 m/s DSPGD2-PDI converged at iteration 150",
        ],
        ("faster",),
    )


# --- beyond the paper: tip/tilt ------------------------------------------------------------


def test_tiptilt_says_lower_or_worse_with_the_stage():
    stage = [json.dumps({"tiptilt.stage": False}), json.dumps({"tiptilt.stage": True})]

    def run(off, on):
        return results(
            {"spgd": [step(0.2, off, 10), step(0.2, on, 10)], "wfc": step(0.2, 0.85, 3)},
            ("DM only", "TT stage + DM"),
            limit=0.9,
            configuration_set=stage,
        )

    for j in range(3):
        check(judge("tiptilt", run(0.8, 0.85), j), "holds", [])
    claim = judge("tiptilt", run(0.5, 0.85), 0)
    check(
        claim,
        "partly",
        ["lower: DM only ends at 56 % of its fitting limit, the rule asks 80 %"],
        ("TT stage",),
    )
    assert claim.where == "beyond the paper"
    check(
        judge("tiptilt", run(0.85, 0.75), 2),
        "does not hold",
        ["worse with the stage: spgd -0.100"],
        ("wfc",),
    )


def test_every_claim_function_is_walked():
    """Each claim function of the registry has its failing cases above."""
    assert set(CLAIMS) == {
        "fig4",
        "fig6",
        "fig7",
        "fig8",
        "fig9",
        "fig10",
        "fig11a",
        "fig11b",
        "fig12",
        "fig13",
        "tiptilt",
    }


# --- Markdown cells -----------------------------------------------------------------------


def cells(row: str) -> list[str]:
    """The cells of a Markdown table row, split at the pipes no backslash escapes (a pair of
    backslashes is a literal one)."""
    out, cur, i = [], "", 0
    while i < len(row):
        ch = row[i]
        if ch == "\\" and i + 1 < len(row):
            cur, i = cur + row[i : i + 2], i + 2
            continue
        if ch == "|":
            out.append(cur)
            cur = ""
        else:
            cur += ch
        i += 1
    return [c.strip() for c in out[1:]]  # the text before the first pipe is empty


def test_md_cell_keeps_one_cell_on_one_line():
    assert md_cell("a|b") == "a\\|b"
    assert md_cell("two\nlines\r\u2028and\ttab") == "two lines  and tab"
    escaped = md_cell("x\\|y")  # a backslash before the pipe stays text
    assert escaped == "x\\\\\\|y" and cells(f"| {escaped} | z |") == [escaped, "z"]
    assert cells("| a | b\\|c |") == ["a", "b\\|c"]  # the splitter sees escapes


def tables(text: str) -> list[list[str]]:
    """Every Markdown table of ``text`` as its rows."""
    blocks, cur = [], []
    for line in text.splitlines():
        if line.startswith("|"):
            cur.append(line)
        elif cur:
            blocks.append(cur)
            cur = []
    return blocks + ([cur] if cur else [])


def assert_tables_whole(text: str) -> None:
    for rows in tables(text):
        width = len(cells(rows[0]))
        assert re.fullmatch(r"\|(---\|)+", rows[1]) and rows[1].count("|") == width + 1, rows[:2]
        for row in rows[2:]:
            assert len(cells(row)) == width, (row, rows[0])


# --- a real run ----------------------------------------------------------------------------

OWN = """
[experiment]
name = "mine"
title = "my | own\\nstudy"
methods = ["spgd", "dspgd2-sh"]
realizations = 2
iterations = 3
[pupil]
n_pix = 32
[mirror]
n_actuators = 4
[[configuration]]
label = "a|b"
set = {}
[[configuration]]
label = "c \\\\| d"
set = { "noise.metric" = 0.1 }
"""


@pytest.fixture(scope="module")
def own(tmp_path_factory):
    """``dspgd run`` of a config of the user's own, with ``|`` in its labels and title."""
    from dspgd.cli.main import main

    folder = tmp_path_factory.mktemp("own")
    (folder / "mine.toml").write_text(OWN)
    out = folder / "out"
    assert main(["run", str(folder / "mine.toml"), "-o", str(out), "-q", "--no-progress"]) == 0
    return out


def summary(text: str, section: str) -> dict[tuple[str, str], dict[str, str]]:
    """The summary table of the section whose heading holds ``section``: by (method,
    configuration), the cells by column name."""
    part = text.split(section, 1)[1].split("\n## ", 1)[0]
    rows = next(t for t in tables(part) if cells(t[0])[:3] == ["method", "configuration", "mirror"])
    head = cells(rows[0])
    return {(c[0], c[1]): dict(zip(head, c, strict=True)) for c in (cells(r) for r in rows[2:])}


def test_own_experiment_report_has_its_numbers_and_no_claims(own):
    text = (own / "REPORT.md").read_text()
    assert text.startswith("# dspgd: results\n")
    assert "the paper's claims" not in text and "Verdicts:" not in text
    assert "| where |" not in text and "holds" not in text
    assert "## my | own study (`mine`)" in text  # the title's line break is a space
    assert "The numbers below" in text and "the paper's 50" not in text
    assert_tables_whole(text)
    rows = summary(text, "(`mine`)")
    with xr.open_dataset(own / "mine.nc") as ds:
        labels = [str(x) for x in ds.configuration.values]
        assert labels == ["a|b", "c \\| d"]
        assert set(rows) == {(m, md_cell(lab)) for m in ("spgd", "dspgd2-sh") for lab in labels}
        for i, m in enumerate(ds.method_name.values):
            for j, lab in enumerate(labels):
                row = rows[(str(m), md_cell(lab))]
                lim = float(ds.fitting_limit.values[i, j].mean())
                assert row["fitting limit"] == f"{lim:.3f}"
                flags = ds.diverged.values[i, j]
                assert row["diverged"] == f"{int(flags.sum())}/{flags.size}"
                final = float(ds.strehl.values[i, j, :, -1].mean())
                assert row["S(3)"] == f"{final:.3f}"


def test_the_mirror_column_is_the_mirror_the_registry_builds(own):
    """spgd drives the 4 x 4 mirror, dspgd2-sh (Fried registration, the default) the 5 x 5
    mirror on the corners of the 4 x 4 grid: as :func:`dspgd.methods.build_plant` builds
    them."""
    from dspgd.config.build import static_screens, system_from
    from dspgd.config.io import load_config
    from dspgd.config.schema import point_config
    from dspgd.methods import build_plant
    from dspgd.plant.aberrations import StaticAberration

    rows = summary((own / "REPORT.md").read_text(), "(`mine`)")
    cfg = load_config(own.parent / "mine.toml")
    expect = {"spgd": "4 x 4", "dspgd2-sh": "5 x 5 Fried"}
    for (method, label), row in rows.items():
        j = [md_cell(c["label"]) for c in cfg["configuration"]].index(label)
        point = point_config(cfg, method, j)
        system = system_from(point)
        plant = build_plant(method, StaticAberration(static_screens(point, system, [0])), system)
        n, pitch = plant.mirror.n_actuators, plant.mirror.pitch
        fried = n == 5 and pitch == pytest.approx(system.pupil.diameter / 4)
        assert row["mirror"] == f"{n} x {n}" + (" Fried" if fried else "")
        assert row["mirror"] == expect[method]


def test_a_folder_with_built_in_and_own_experiments(own, tmp_path):
    """The paper's header and tally count the built-in experiment only (its claims, one
    per claim row); the own one keeps its section without claims."""
    from dspgd.study.netcdf_store import open_results, write_results

    ds = open_results(own / "mine.nc").load()
    fig = ds.copy()
    config = ds.attrs["config"].replace('name = "mine"', 'name = "fig11a"')
    fig.attrs = {**ds.attrs, "config": config}
    write_results(tmp_path / "fig11a.nc", fig)
    write_results(tmp_path / "mine.nc", ds)
    text = write_report(tmp_path).read_text()
    assert text.startswith("# dspgd: the paper's claims against the simulation")
    claims = CLAIMS["fig11a"](View(fig))
    counts = {v: sum(c.verdict == v for c in claims) for v in ("holds", "partly", "does not hold")}
    assert (
        f"Verdicts: {counts['holds']} hold, {counts['partly']} partly, "
        f"{counts['does not hold']} do not hold." in text
    )
    assert "1 figure(s) from fewer than 10 realizations" in text  # fig11a only, not mine
    assert "Experiments of your own, without claims: `mine`." in text
    fig_part = text.split("(`fig11a`)", 1)[1].split("\n## ", 1)[0]
    own_part = text.split("(`mine`)", 1)[1].split("\n## ", 1)[0]
    rows = [r for r in fig_part.splitlines() if r.startswith("| §5.2, Fig. 11(a) |")]
    assert len(rows) == len(claims) == 1
    # spgd after 3 iterations is far below Strehl 0.9 on both "finer" mirrors
    assert claims[0].verdict == "does not hold" and claims[0].why.startswith("lower: a|b ")
    tag = " (2 realizations: indicative)"
    assert rows[0].endswith(f"**does not hold**{tag}: {md_cell(claims[0].why)} |")
    assert "| where |" not in own_part and "| method | configuration | mirror |" in own_part
    assert_tables_whole(text)


def test_report_refuses_to_write_through_a_link(own, tmp_path):
    """REPORT.md goes through dspgd.files: a link planted in its place is refused, and the
    file it points at is left alone."""
    from dspgd.errors import ConfigError

    target = tmp_path / "elsewhere.md"
    target.write_text("kept")
    folder = tmp_path / "out"
    folder.mkdir()
    (folder / "mine.nc").write_bytes((own / "mine.nc").read_bytes())
    (folder / "REPORT.md").symlink_to(target)
    with pytest.raises(ConfigError, match="symbolic link"):
        write_report(folder)
    assert target.read_text() == "kept"
