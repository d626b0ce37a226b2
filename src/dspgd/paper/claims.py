"""The paper's claims, figure by figure, each judged on a :class:`~dspgd.paper.view.View` of
its results by a rule written here before the numbers are seen (the thresholds are in the
claim's text), never by tuning the simulation. All Strehl values are the true peak Strehl of
the noiseless residual, averaged over the realizations.

Every claim that does not hold, or holds only partly, says which way it fails in its
:attr:`Claim.why` (e.g. "slower: DSPGD2-SH converged at iteration 52, the claim says by
30", "faster than the paper (71 Hz against 25 Hz)"); a claim that holds has none.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from dspgd.paper.view import View
from dspgd.study.experiment import STEP_AREA, STEP_WRAPPED_RMS


@dataclass(frozen=True)
class Claim:
    """One claim of the paper and its check: ``where`` (the paper's section and figure, or
    ``"beyond the paper"``), what the ``paper`` says with the rule that decides, the numbers
    ``measured``, the ``verdict`` (``"holds"``, ``"partly"`` or ``"does not hold"``) and
    ``why``: which way the measurement departs from the claim (higher or lower, faster or
    slower, and by how much), empty for a claim that holds."""

    where: str
    paper: str
    measured: str
    verdict: str  # "holds", "does not hold", "partly"
    why: str = ""


def _verdict(ok: bool, partly: bool = False) -> str:
    return "holds" if ok else ("partly" if partly else "does not hold")


def _why(*parts: str) -> str:
    """The non-empty ``parts``, joined: the directions of a claim that does not hold."""
    return "; ".join(p for p in parts if p)


def _unless(ok: bool, direction: str) -> str:
    """``direction`` where the rule fails (``ok`` false), empty where it holds."""
    return "" if ok else direction


def _than(a: float, b: float, up: str, down: str) -> str:
    """``up`` when ``a`` is above ``b``, else ``down`` (a NaN reads ``down``)."""
    return up if a > b else down


def _it(k: int | None, total: int) -> str:
    return f"iteration {k}" if k is not None else f"not within {total} iterations"


def _when(k: int | None, total: int) -> str:
    return f"at iteration {k}" if k is not None else f"not within {total} iterations"


def _converged(k: int | None, total: int) -> str:
    if k is None:
        return f"did not converge in {total} iterations"
    return f"converged at iteration {k}"


def _reaches(k: int | None, level: float, total: int) -> str:
    if k is None:
        return f"does not reach {level:.2f} in {total} iterations"
    return f"reaches {level:.2f} at iteration {k}"


def _fig4(v: View) -> list[Claim]:
    out = []
    if v.has("dspgd2-pdi", "dspgd2-sh", "spgd"):
        kp, ks = v.converged("dspgd2-pdi"), v.converged("dspgd2-sh")
        target = 0.9 * v.final("dspgd2-pdi")
        k_spgd = v.converged("spgd", level=target)
        fast = all(k is not None and k <= 30 for k in (kp, ks))
        nearly = all(k is not None and k <= 40 for k in (kp, ks))
        slow = k_spgd is None or k_spgd >= 100
        late = [
            f"slower: {lab} within 40 but not 30 (converged at iteration {k})"
            if k is not None and k <= 40
            else f"slower: {lab} {_converged(k, v.iterations)}, the claim says by 30"
            for lab, k in (("DSPGD2-PDI", kp), ("DSPGD2-SH", ks))
            if k is None or k > 30
        ]
        quick = _unless(
            slow,
            f"SPGD faster than the paper: reaches {target:.3f} at iteration {k_spgd}, the claim "
            "says it needs 100 or more",
        )
        out.append(Claim(
            "§2.5, Fig. 4",
            "DSPGD converges to the extreme value after 20-30 iterations while SPGD needs "
            "hundreds (rule: DSPGD2 at 95 % of its gain by iteration 30; SPGD needs >= 100 "
            "iterations to reach 90 % of DSPGD2-PDI's final Strehl)",
            f"DSPGD2-PDI converged {_when(kp, v.iterations)} (final {v.final('dspgd2-pdi'):.3f}),"
            f" DSPGD2-SH {_when(ks, v.iterations)} (final {v.final('dspgd2-sh'):.3f}); SPGD "
            f"reaches {target:.3f} {_when(k_spgd, v.iterations)} (final {v.final('spgd'):.3f})",
            _verdict(fast and slow, nearly and slow),
            _why(*late, quick),
        ))  # fmt: skip
    if v.has("dspgd1", "dspgd2-pdi"):
        d1, d2 = v.at("dspgd1", 40), v.at("dspgd2-pdi", 40)
        out.append(Claim(
            "§2.5, Fig. 4",
            "almost identical performance of the soft-decoupled (DSPGD1) and the "
            "hardware-decoupled method (rule: Strehl at iteration 40 within 0.05)",
            f"DSPGD1 {d1:.3f}, DSPGD2-PDI {d2:.3f} at iteration 40",
            _verdict(abs(d1 - d2) <= 0.05),
            _unless(abs(d1 - d2) <= 0.05,
                f"DSPGD1 {_than(d1, d2, 'higher', 'lower')} than DSPGD2-PDI by "
                f"{abs(d1 - d2):.3f} at iteration 40, the rule allows 0.05"
            ),
        ))  # fmt: skip
    if v.has("dspgd3", "dspgd2-pdi"):
        d3, lim = v.final("dspgd3"), v.limit("dspgd3")
        out.append(Claim(
            "§2.5, Fig. 4",
            "the HDC method with metric J2 (DSPGD3) only converges to a local extremum "
            "(rule: final Strehl below 0.8 of the mirror's fitting limit)",
            f"DSPGD3 final {d3:.3f} against a fitting limit of {lim:.3f}",
            _verdict(d3 < 0.8 * lim),
            _unless(d3 < 0.8 * lim,
                f"higher: DSPGD3 ends at {100 * d3 / lim:.0f} % of its fitting limit, not "
                "trapped below 80 %"
            ),
        ))  # fmt: skip
    return out


def _same_limits(v: View, method: str, where: str, what: str, k_early: int) -> Claim:
    finals = [v.final(method, j) for j in range(len(v.labels))]
    early = [v.at(method, k_early, j) for j in range(len(v.labels))]
    spread, spread_e = max(finals) - min(finals), max(early) - min(early)
    text = ", ".join(
        f"{lab}: {e:.3f} / {f:.3f}" for lab, e, f in zip(v.labels, early, finals, strict=True)
    )
    hi, lo = int(np.argmax(finals)), int(np.argmin(finals))
    return Claim(
        where,
        f"{what} (rule: final Strehl within 0.05 across the resolutions)",
        f"{method}, Strehl at iteration {k_early} / final: {text} (spread {spread_e:.3f} / "
        f"{spread:.3f})",
        _verdict(spread <= 0.05, spread <= 0.1),
        _unless(
            spread <= 0.05,
            f"wider spread than the claim: the final Strehl is higher by {spread:.3f} with "
            f"{v.labels[hi]} ({finals[hi]:.3f}) than with {v.labels[lo]} ({finals[lo]:.3f}), "
            f"the rule allows 0.05{' (within 0.1)' if spread <= 0.1 else ''}",
        ),
    )


def _fig6(v: View) -> list[Claim]:
    what = "the convergence limits are almost identical since the aberration is low order"
    return [_same_limits(v, m, "§3.3, Fig. 6", what, 20) for m in v.methods]


def _fig7(v: View) -> list[Claim]:
    out = []
    if v.has("m-dspgd1", "m-dspgd2"):
        a10, b10 = v.at("m-dspgd1", 10), v.at("m-dspgd2", 10)
        af, bf = v.final("m-dspgd1"), v.final("m-dspgd2")
        out.append(Claim(
            "§3.3, Fig. 7",
            "grouping the actuators (M-DSPGD1) accelerates the convergence at the cost of a "
            "lower limit than M-DSPGD2 (rule: higher at iteration 10, lower at the end)",
            f"M-DSPGD1 {a10:.3f} / {af:.3f}, M-DSPGD2 {b10:.3f} / {bf:.3f} "
            "(iteration 10 / final)",
            _verdict(a10 > b10 and af < bf, a10 > b10 or af < bf),
            _why(
                _unless(a10 > b10, f"slower: M-DSPGD1 not above M-DSPGD2 at iteration 10 "
                        f"({a10:.3f} against {b10:.3f})"),
                _unless(af < bf, f"higher limit: M-DSPGD1 not below M-DSPGD2 at the end "
                        f"({af:.3f} against {bf:.3f})"),
            ),
        ))  # fmt: skip
        k2 = v.converged("m-dspgd2")
        ks = v.converged("spgd", level=0.95 * bf) if v.has("spgd") else None
        ok = k2 is not None and 50 <= k2 <= 150 and (ks is None or ks >= 150)
        pace = _unless(
            k2 is not None and 50 <= k2 <= 150,
            f"{'faster' if k2 is not None and k2 < 50 else 'slower'}: M-DSPGD2 "
            f"{_converged(k2, v.iterations)}, the claim says about 100 (rule: 50-150)",
        )
        spgd = _unless(
            ks is None or ks >= 150,
            f"SPGD faster than the paper: reaches {0.95 * bf:.3f} at iteration {ks}, the claim "
            "says not before 150",
        )
        out.append(Claim(
            "§3.3, Fig. 7",
            "M-DSPGD2 needs about 100 iterations to reach its limit; SPGD needs over about "
            "200 (rule: M-DSPGD2 converged between iterations 50 and 150; SPGD not at 95 % of "
            "M-DSPGD2's final Strehl before iteration 150)",
            f"M-DSPGD2 converged {_when(k2, v.iterations)}; SPGD reaches {0.95 * bf:.3f} "
            f"{_when(ks, v.iterations)} (final {v.final('spgd'):.3f})"
            if v.has("spgd") else f"M-DSPGD2 converged {_when(k2, v.iterations)}",
            _verdict(ok),
            _why(pace, spgd),
        ))  # fmt: skip
        lim = v.limit("m-dspgd2")
        lim8 = v.limit("dspgd2-pdi") if v.has("dspgd2-pdi") else np.nan
        out.append(Claim(
            "§3.3, Fig. 7",
            "the convergence limit of Strehl is only about 0.8 because of the limitation of "
            "the DM resolution (rule: final Strehl of the mismatched methods in 0.7-0.9)",
            f"M-DSPGD1 {af:.3f}, M-DSPGD2 {bf:.3f}; fitting limit of the 16 x 16 mirror "
            f"{lim:.3f}, of the 8 x 8 {lim8:.3f}",
            _verdict(0.7 <= af <= 0.9 and 0.7 <= bf <= 0.9),
            _why(*(
                f"{_than(x, 0.9, 'higher', 'lower')}: {lab} ends at {x:.3f}, "
                f"{_than(x, 0.9, 'above 0.9', 'below 0.7')}"
                for lab, x in (("M-DSPGD1", af), ("M-DSPGD2", bf)) if not 0.7 <= x <= 0.9
            )),
        ))  # fmt: skip
    return out


def _fig8(v: View) -> list[Claim]:
    what = "different sensor resolutions show almost identical performance"
    return [_same_limits(v, m, "§3.3, Fig. 8", what, 10) for m in v.methods]


def _fig9(v: View) -> list[Claim]:
    out, drops = [], {}
    levels = [float(lab.split("=")[-1]) for lab in v.labels]
    for m in v.methods:
        finals = np.array([v.final(m, j) for j in range(len(levels))])
        drop = 1 - finals / finals[0]
        drops[m] = drop
        big = [d for lvl, d in zip(levels, drop, strict=True) if lvl > 0.15]
        text = ", ".join(f"R={lvl:g}: {f:.3f}" for lvl, f in zip(levels, finals, strict=True))
        ok = bool(big) and all(0.05 <= d <= 0.15 for d in big)
        off = [
            f"{_than(d, 0.15, 'bigger', 'smaller')} drop than the paper at R={lvl:g}: "
            f"{100 * d:.1f} %, the claim says 5-15 %"
            for lvl, d in zip(levels, drop, strict=True)
            if lvl > 0.15 and not 0.05 <= d <= 0.15
        ]
        out.append(Claim(
            "§4, Fig. 9",
            f"{m}: when R_noise is bigger than 0.15 the ultimate Strehl is reduced by almost "
            "10 % (rule: relative drop of the final Strehl 5-15 % for R_noise > 0.15)",
            f"final Strehl {text}; drop at R > 0.15: "
            + ", ".join(f"{100 * d:.1f} %" for d in big),
            _verdict(ok, bool(big) and all(0.02 <= d <= 0.3 for d in big)),
            _why(*off) if big else "no R_noise above 0.15 in the run",
        ))  # fmt: skip
        mono = bool(np.all(np.diff(finals) <= 0.01))
        rises = [
            f"higher at more noise: R={levels[i]:g} {finals[i]:.3f}, R={levels[i + 1]:g} "
            f"{finals[i + 1]:.3f} (+{finals[i + 1] - finals[i]:.3f}, the rule allows 0.01)"
            for i in range(len(levels) - 1)
            if not finals[i + 1] - finals[i] <= 0.01
        ]
        out.append(Claim(
            "§4, Fig. 9",
            f"{m}: the limit decreases as the noise grows (rule: final Strehl non-increasing "
            "in R_noise, within 0.01)",
            text,
            _verdict(mono),
            _why(*rises),
        ))  # fmt: skip
    if "dspgd2-pdi" in drops and "dspgd2-sh" in drops:
        p, s = drops["dspgd2-pdi"][-1], drops["dspgd2-sh"][-1]
        out.append(Claim(
            "§4, Fig. 9",
            "the S-H decoupled method has a bigger noise tolerance than the interferometer "
            f"(rule: smaller relative drop at R_noise = {levels[-1]:g})",
            f"drop PDI {100 * p:.1f} %, SH {100 * s:.1f} %",
            _verdict(s < p),
            _unless(s < p,
                f"bigger drop with the S-H: SH {100 * s:.1f} % against PDI {100 * p:.1f} %"
            ),
        ))  # fmt: skip
    return out


#: Fig. 10(a): the Strehl the soft-decoupled curve reaches after 30-40 iterations.
FIG10_LEVEL = 0.5


def _fig10(v: View) -> list[Claim]:
    out = []
    if v.has("dspgd1"):
        k = v.converged("dspgd1")
        k50 = v.converged("dspgd1", level=FIG10_LEVEL)
        s40, lim = v.at("dspgd1", 40), v.limit("dspgd1")
        out.append(Claim(
            "§5.2, Fig. 10",
            "the soft-decoupled method converges to the extreme value after 30-40 iterations, "
            f"where Fig. 10(a) shows Strehl {FIG10_LEVEL:.2f} (rule: the mean Strehl reaches "
            f"{FIG10_LEVEL:.2f} by iteration 40; partly by iteration 80). With the paper's "
            "modes 2-10 the ceiling is that of the controlled modes, not the mirror's",
            f"DSPGD1 (variance weights, modes 2-10, gamma from the search until divergence) "
            f"reaches {FIG10_LEVEL:.2f} {_when(k50, v.iterations)}; at iteration 40: "
            f"{s40:.3f}, final {v.final('dspgd1'):.3f} (converged {_when(k, v.iterations)}); "
            f"mirror's fitting limit {lim:.3f}",
            _verdict(k50 is not None and k50 <= 40, k50 is not None and k50 <= 80),
            _unless(k50 is not None and k50 <= 40,
                f"slower: DSPGD1 {_reaches(k50, FIG10_LEVEL, v.iterations)}, the claim says "
                "by 40" + (" (within 80)" if k50 is not None and k50 <= 80 else "")
            ),
        ))  # fmt: skip
    if v.has("dspgd1", "spgd"):
        n = min(40, v.iterations)
        e = {m: float(np.nanmean(np.abs(v.curve(m, q="eta")[1 : n + 1]))) for m in v.methods}
        text = ", ".join(f"{m} {x:.3f}" for m, x in e.items())
        out.append(Claim(
            "§5.2, Fig. 10(b)",
            "the soft-decoupled perturbation is better correlated with the residual wavefront "
            f"than SPGD's, whose correlation is random (rule: larger mean abs(eta_E) over "
            f"iterations 1-{n})",
            f"mean abs(eta_E): {text}",
            _verdict(e["dspgd1"] > e["spgd"]),
            _unless(e["dspgd1"] > e["spgd"],
                f"lower: DSPGD1's mean abs(eta_E) {e['dspgd1']:.3f} is not above SPGD's "
                f"{e['spgd']:.3f}"
            ),
        ))  # fmt: skip
        f = {m: v.final(m) for m in v.methods}
        out.append(Claim(
            "§5.2, Fig. 10(a)",
            "SDSPGD (DSPGD1) converges faster than SPGD and SSPGD (rule: higher Strehl at "
            "iteration 40)",
            ", ".join(f"{m} {v.at(m, 40):.3f} (final {f[m]:.3f})" for m in v.methods),
            _verdict(all(v.at("dspgd1", 40) > v.at(m, 40) for m in v.methods if m != "dspgd1")),
            _why(*(
                f"slower: DSPGD1 {v.at('dspgd1', 40):.3f} at iteration 40, not above {m}'s "
                f"{v.at(m, 40):.3f}"
                for m in v.methods if m != "dspgd1" and not v.at("dspgd1", 40) > v.at(m, 40)
            )),
        ))  # fmt: skip
    return out


def _fig11a(v: View) -> list[Claim]:
    m = v.methods[0]
    s = {lab: v.at(m, 40, lab) for lab in v.labels}
    fine = [lab for lab in v.labels if not lab.startswith("8x")]
    coarse = [lab for lab in v.labels if lab.startswith("8x")]
    ok = all(s[lab] > 0.9 for lab in fine) and all(s[c] < min(s[f] for f in fine) for c in coarse)
    lims = ", ".join(f"{lab} {v.limit(m, lab):.3f}" for lab in v.labels)
    low = [
        f"lower: {lab} {s[lab]:.3f} at iteration 40, the claim says above 0.9"
        for lab in fine
        if not s[lab] > 0.9
    ]
    high = [
        f"higher: {c} {s[c]:.3f} at iteration 40, not below the finer mirrors' "
        f"{min(s[f] for f in fine):.3f}"
        for c in coarse
        if not s[c] < min(s[f] for f in fine)
    ]
    return [Claim(
        "§5.2, Fig. 11(a)",
        "8 x 8 is insufficient while 16 x 16 and 32 x 32 exceed Strehl 0.9 after 30-40 "
        "iterations (rule: Strehl > 0.9 at iteration 40 for the finer mirrors, 8 x 8 below)",
        "at iteration 40: " + ", ".join(f"{k} {x:.3f}" for k, x in s.items())
        + f"; fitting limits {lims}",
        _verdict(ok, all(s[lab] > 0.85 for lab in fine)),
        _why(*low, *high),
    )]  # fmt: skip


def _fig11b(v: View) -> list[Claim]:
    out = []
    if v.has("dspgd4", "dspgd2-sh"):
        a, b = v.final("dspgd4"), v.final("dspgd2-sh")
        out.append(Claim(
            "§5.2, Fig. 11(b)",
            "the mixed method DSPGD4 is superior to the single S-H decoupled method "
            "(rule: higher final Strehl)",
            f"DSPGD4 {a:.3f}, DSPGD2-SH {b:.3f}",
            _verdict(a > b),
            _unless(a > b, f"lower: DSPGD4 {a:.3f} is not above DSPGD2-SH {b:.3f}"),
        ))  # fmt: skip
        sel = v._sel("dspgd2-sh")
        fin = v.ds["strehl"].isel(sel).values[:, -1]
        lim = v.ds["fitting_limit"].isel(sel).values
        trapped = float(np.mean(fin < 0.9 * lim))
        out.append(Claim(
            "§5.2, Fig. 11(b)",
            "with the S-H sensor all repeated runs are trapped in a local extremum (rule: "
            "more than half the realizations end below 0.9 of their fitting limit)",
            f"{100 * trapped:.0f} % of realizations trapped (mean final {b:.3f}); in the "
            "paper's centred registration (sensor.geometry = \"centred\") the S_r metric of "
            "an actuator's own subaperture does not respond to it (the Methods page of the "
            "documentation)",
            _verdict(trapped > 0.5),
            _unless(trapped > 0.5,
                f"fewer trapped than the paper: {100 * trapped:.0f} % of the realizations, the "
                "claim says all (rule: more than half)"
            ),
        ))  # fmt: skip
    if v.has("dspgd2-pdi", "dspgd2-sh"):
        p, s = v.final("dspgd2-pdi"), v.final("dspgd2-sh")
        out.append(Claim(
            "§5.2, §6",
            "the S-H decoupled method is not as good as the PDI decoupled method "
            "(rule: lower final Strehl)",
            f"DSPGD2-PDI {p:.3f}, DSPGD2-SH {s:.3f}",
            _verdict(s < p),
            _unless(s < p, f"higher: DSPGD2-SH {s:.3f} is not below DSPGD2-PDI {p:.3f}"),
        ))  # fmt: skip
    return out


def _fig12(v: View) -> list[Claim]:
    if not v.has("dspgd4", "dspgd2-pdi"):
        return []
    p, s = v.step_fraction("dspgd2-pdi"), v.step_fraction("dspgd4")
    return [Claim(
        "§5.2, Fig. 12",
        "the 2 pi ambiguity exists in most cases with the PDI method (DSPGD2) and does not "
        f"appear with DSPGD4 (rule: a final residual with wrapped RMS < {STEP_WRAPPED_RMS:g} "
        f"rad but over {100 * STEP_AREA:g} % of the aperture more than pi from its median, in "
        "more than half the PDI runs and in none of the DSPGD4 runs)",
        f"2 pi steps in {100 * p:.0f} % of DSPGD2-PDI runs and {100 * s:.0f} % of DSPGD4 runs",
        _verdict(p > 0.5 and s == 0, p > s),
        _why(
            _unless(p > 0.5, "fewer 2 pi steps with DSPGD2-PDI than the paper: "
                    f"{100 * p:.0f} % of the runs, the claim says most"),
            _unless(s == 0, f"more 2 pi steps with DSPGD4 than the paper: {100 * s:.0f} % "
                    "of the runs, the claim says none"),
        ),
    )]  # fmt: skip


def _fig13(v: View) -> list[Claim]:
    out = []
    for m in v.methods:
        plat = [v.plateau(m, j) for j in range(len(v.labels))]
        out.append(Claim(
            "§5.3, Fig. 13",
            f"{m}: the convergence limit decreases as the wind speed increases (rule: mean "
            "Strehl over the last 20 % of iterations decreasing with wind)",
            ", ".join(f"{lab}: {x:.3f}" for lab, x in zip(v.labels, plat, strict=True)),
            _verdict(bool(np.all(np.diff(plat) < 0))),
            _why(*(
                f"not lower at a faster wind: {v.labels[j + 1]} {plat[j + 1]:.3f} against "
                f"{v.labels[j]} {plat[j]:.3f}"
                for j in range(len(plat) - 1) if not plat[j + 1] - plat[j] < 0
            )),
        ))  # fmt: skip
    if v.has("dspgd2-pdi", "dspgd4"):
        pairs = [(v.plateau("dspgd2-pdi", j), v.plateau("dspgd4", j)) for j in range(len(v.labels))]
        out.append(Claim(
            "§5.3, Fig. 13",
            "the correction with the S-H sensor (DSPGD4) is a little worse than with the PDI "
            "(rule: lower late-time Strehl at every wind speed)",
            ", ".join(
                f"{lab}: PDI {a:.3f}, SH {b:.3f}"
                for lab, (a, b) in zip(v.labels, pairs, strict=True)
            ),
            _verdict(all(b < a for a, b in pairs)),
            _why(*(
                f"higher: at {lab} DSPGD4 {b:.3f} is not below DSPGD2-PDI {a:.3f}"
                for lab, (a, b) in zip(v.labels, pairs, strict=True) if not b < a
            )),
        ))  # fmt: skip
        slow = [j for j, lab in enumerate(v.labels) if float(lab.split()[0]) <= 5]
        ks = [v.converged("dspgd2-pdi", j) for j in slow]
        out.append(Claim(
            "§5.3, Fig. 13",
            "for wind speeds up to 5 m/s, 40-60 iterations are needed to reach a stable "
            "correction (rule: DSPGD2-PDI at 95 % of its gain between iterations 20 and 80)",
            ", ".join(
                f"{v.labels[j]}: {_it(k, v.iterations)}" for j, k in zip(slow, ks, strict=True)
            ),
            _verdict(all(k is not None and 20 <= k <= 80 for k in ks),
                     any(k is not None and 20 <= k <= 80 for k in ks)),
            _why(*(
                f"{'faster' if k is not None and k < 20 else 'slower'}: at {v.labels[j]} "
                f"DSPGD2-PDI {_converged(k, v.iterations)}, the claim says 40-60 "
                "(rule: 20-80)"
                for j, k in zip(slow, ks, strict=True) if not (k is not None and 20 <= k <= 80)
            )),
        ))  # fmt: skip
    return out


#: ``tiptilt``: a method handles tip/tilt when it ends within this fraction of its fitting limit.
TIPTILT_FRACTION = 0.8
#: Where the claims of the studies beyond the paper come from.
BEYOND = "beyond the paper"


def _stage_on(configuration_set: str) -> bool:
    changes = json.loads(configuration_set)
    return bool(changes.get("tiptilt.stage", changes.get("tiptilt", {}).get("stage", False)))


def _tiptilt(v: View) -> list[Claim]:
    """Beyond the paper: full Kolmogorov screens with tip/tilt, every method without and with
    the tip/tilt stage (configurations told apart by ``tiptilt.stage``)."""
    on = [_stage_on(str(c)) for c in v.ds["configuration_set"].values]
    if True not in on or False not in on:
        return []
    j_off, j_on = on.index(False), on.index(True)
    out, drops = [], []
    for m in v.methods:
        parts, ok, low = [], [], []
        for j in (j_off, j_on):
            s0, s1, lim = v.at(m, 0, j), v.final(m, j), v.limit(m, j)
            ok.append(s1 >= TIPTILT_FRACTION * lim)
            parts.append(
                f"{v.labels[j]}: {s0:.3f} -> {s1:.3f} against a fitting limit of {lim:.3f} "
                f"({100 * s1 / lim:.0f} %)"
            )
            if not ok[-1]:
                low.append(
                    f"lower: {v.labels[j]} ends at {100 * s1 / lim:.0f} % of its fitting limit, "
                    f"the rule asks {100 * TIPTILT_FRACTION:.0f} %"
                )
        drops.append((m, v.final(m, j_on) - v.final(m, j_off)))
        out.append(Claim(
            BEYOND,
            f"{m} corrects Kolmogorov turbulence with tip/tilt (rule: final Strehl >= "
            f"{TIPTILT_FRACTION:g} of the fitting limit, of its mirror or of mirror and stage "
            "together, in both configurations; partly in one)",
            "; ".join(parts),
            _verdict(all(ok), any(ok)),
            _why(*low),
        ))  # fmt: skip
    worst = min(d for _, d in drops)
    out.append(Claim(
        BEYOND,
        "a separate tip/tilt stage, as real systems have, does not make any method worse "
        "(rule: final Strehl with the stage >= without it - 0.02 for every method)",
        "final Strehl with minus without the stage: "
        + ", ".join(f"{m} {d:+.3f}" for m, d in drops)
        + (
            "; a method whose seen metric is the sampled PSF peak loses where the stage shifts "
            "the image between samples (measured for modal sensorless: no loss at "
            "metric.padding = 4; the Experiments page of the documentation)"
            if worst < -0.02
            else ""
        ),
        _verdict(worst >= -0.02),
        _unless(worst >= -0.02,
            "worse with the stage: "
            + ", ".join(f"{m} {d:+.3f}" for m, d in drops if not d >= -0.02)
            + " (the rule allows -0.02)"
        ),
    ))  # fmt: skip
    return out


#: Claim checks by experiment name.
CLAIMS: dict[str, Callable[[View], list[Claim]]] = {
    "fig4": _fig4, "fig6": _fig6, "fig7": _fig7, "fig8": _fig8, "fig9": _fig9,
    "fig10": _fig10, "fig11a": _fig11a, "fig11b": _fig11b, "fig12": _fig12, "fig13": _fig13,
    "tiptilt": _tiptilt,
}  # fmt: skip


def bandwidth_claims(rows: list[dict], frame_rate: float) -> list[Claim]:
    """§5.2's bandwidth claim, about ``frame_rate / 40`` Hz for DSPGD2-PDI, judged on the
    rows of :func:`dspgd.paper.view.bandwidth_rows`; none without a converged DSPGD2-PDI."""
    by = {r["method"]: r for r in rows}
    if "dspgd2-pdi" not in by or not by["dspgd2-pdi"]["bandwidth_hz"]:
        return []
    bw, frames = by["dspgd2-pdi"]["bandwidth_hz"], by["dspgd2-pdi"]["frames"]
    wfc = by.get("wfc", {}).get("bandwidth_hz")
    paper = frame_rate / 40
    ok = 0.5 * paper <= bw <= 2 * paper
    return [Claim(
        "§5.2",
        f"the DSPGD correction bandwidth is about 1 kHz / 40 = {paper:g} Hz, "
        "against a 1 kHz WFC loop (rule: within a factor 2)",
        f"DSPGD2-PDI {bw:.1f} Hz ({frames:.0f} loop frames to converge, the paper's "
        "estimate 40)"
        + (f"; the WFC baseline converges at {wfc:.1f} Hz (after a one-off calibration)"
           if wfc else ""),
        _verdict(ok),
        _unless(ok, f"{pace(bw, paper)} the paper ({bw:.0f} Hz against {paper:g} Hz)"),
    )]  # fmt: skip


def pace(bandwidth: float, paper: float) -> str:
    """``"faster than"``, ``"slower than"`` or ``"as fast as"``: a measured bandwidth
    against the paper's (Hz)."""
    if bandwidth > paper:
        return "faster than"
    return "slower than" if bandwidth < paper else "as fast as"
