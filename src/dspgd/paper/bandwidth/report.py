"""The text of ``BANDWIDTH.md``: the rates needed per method and wind speed, the Fig. 13
point, the verdict on the paper's "1k/40 Hz", the rejection bandwidths and the cost."""

from __future__ import annotations

import math
from pathlib import Path

from dspgd.files import write_text
from dspgd.methods import get_method


def rate_text(value: float, censored: str | None, bound: float) -> str:
    """A rate in frames per second for the tables: ``1.2 k``, ``unreachable`` (inf),
    ``> X`` / ``< X`` where ``delta*`` is censored by the grid."""
    if censored == "low":
        return f"> {_k(bound)}"
    if censored == "high":
        return f"< {_k(bound)}"
    if math.isnan(value):
        return "n/a"
    return "unreachable" if math.isinf(value) else _k(value)


def _k(value: float) -> str:
    if math.isinf(value):
        return "inf"
    if value >= 1e6:
        return f"{value / 1e6:.3g} M"
    return f"{value / 1e3:.3g} k" if value >= 1e3 else f"{value:.3g}"


def _interval(iv: list) -> str:
    return f"[{_k(iv[0])}, {_k(iv[1])}]" if not any(map(math.isnan, iv)) else ""


def _label(method: str) -> str:
    return get_method(method).label


def _shown(results: dict) -> list[str]:
    """The methods a table shows: the study's own and the best beyond the paper."""
    return list(results["methods"]) + ([results["best_beyond"]] if results["best_beyond"] else [])


def _needed_table(results: dict, turbulence: str, level: float, latency: int) -> list[str]:
    winds = results["wind_speeds"]
    head = "| method | delta* (mm/frame) | " + " | ".join(f"{v:g} m/s" for v in winds) + " |"
    lines = [head, "|" + "---|" * (len(winds) + 2)]
    shown = _shown(results)
    for n in results["needed"]:
        if (n["turbulence"], n["level"], n["latency"]) != (turbulence, level, latency):
            continue
        if n["method"] not in shown:
            continue
        lo, hi = n["bounds"]
        star = n["delta_star"]
        dtext = (
            "< %.3g" % (1e3 * lo)
            if n["censored"] == "low"
            else "> %.3g" % (1e3 * hi)
            if n["censored"] == "high"
            else "%.3g" % (1e3 * star)
        )
        cells = []
        for r in n["rates"]:
            v = r["wind_speed"]
            bound = v / lo if n["censored"] == "low" else v / hi
            ideal = rate_text(r["ideal"], n["censored"], bound)
            over = rate_text(r["overhead"], n["censored"] if n["censored"] == "high" else None,
                             bound) if n["censored"] != "low" else ideal  # fmt: skip
            cells.append(f"{ideal} ({over})")
        lines.append(f"| {_label(n['method'])} | {dtext} | " + " | ".join(cells) + " |")
    return lines


def report_text(results: dict) -> str:
    """The whole ``BANDWIDTH.md``."""
    quick = " (--quick)" if results["quick"] else ""
    out = [
        f"# Bandwidth study{quick}",
        "",
        "Loop rate (sensor frames per second) each method needs to hold a fraction of the "
        "instantaneous fitting limit in steady state, per wind speed. A cell is the rate "
        "with no software overhead (ideal) and, in brackets, with the overhead per frame of "
        "the method (`unreachable`: the overhead alone lets the turbulence move too far). "
        "`>`/`<`: outside the simulated displacements. Definitions: docs/bandwidth.md.",
        "",
        f"Screens per point: {results['realizations']}; iterations per point: "
        + ", ".join(f"{_label(m)} {k}" for m, k in results["iterations"].items())
        + "; overhead per frame (us): "
        + ", ".join(f"{_label(m)} {v:g}" for m, v in results["overhead_us"].items())
        + ".",
        "",
    ]
    kinds = sorted({n["turbulence"] for n in results["needed"]})
    for turbulence in kinds:
        for level in results["levels"]:
            for latency in results["latencies"]:
                out += [f"## {turbulence}: {100 * level:.0f} % of the fitting limit, "
                        f"latency {latency}", ""]  # fmt: skip
                out += _needed_table(results, turbulence, level, latency) + [""]
        out += _strehl_table(results, turbulence, 0)
    out += _fig13_text(results) + _grid_text(results)
    out += _bandwidth_text(results) + _verdict_text(results) + _rejection_text(results)
    c = results["cost"]
    out += [
        "## Cost",
        "",
        f"{c['cpu_seconds']:g} CPU s for {c['screen_iterations']} screen-iterations "
        f"({c['cpu_per_screen_iteration_ms']:g} ms each); the full study is "
        f"{c['full_screen_iterations']} screen-iterations: {c['full_cpu_hours_low']:g} CPU "
        f"hours at this cost per screen-iteration, {c['full_cpu_hours_estimate']:g} with it "
        f"scaled by the pupil's pixel count ({c['full_pixel_scale']:g} x, an upper estimate).",
        "",
    ]
    return "\n".join(out)


def _fig13_text(results: dict) -> list[str]:
    f = results["fig13"]["setting"]
    out = [
        f"## The Fig. 13 setting ({f['turbulence']}, {f['wind_speed']:g} m/s, "
        f"{f['rate']:g} frames/s, latency {f['latency']})",
        "",
        "| method | Strehl | fitting limit | ratio | 95 % interval | ratio with overhead |",
        "|---|---|---|---|---|---|",
    ]
    for r in results["fig13"]["methods"]:
        iv = r["ratio_interval"]
        s = "" if r["strehl"] is None else f"{r['strehl']:.3f}"
        lim = "" if r["limit"] is None else f"{r['limit']:.3f}"
        ivt = "" if iv is None else f"[{iv[0]:.3f}, {iv[1]:.3f}]"
        out.append(f"| {_label(r['method'])} | {s} | {lim} | {r['ratio']:.3f} | {ivt} | "
                   f"{r['ratio_overhead']:.3f} |")  # fmt: skip
    best = results["best_beyond"]
    name = _label(best) if best else "none"
    out += ["", f"Best method beyond the paper at this setting: {name}.", ""]
    return out


def _grid_text(results: dict) -> list[str]:
    """The ratio at every (wind speed, loop rate) with the overhead, for DSPGD2-PDI and the
    WFC on the Fig. 13 turbulence at its latency; the Fig. 13 cell in bold."""
    f = results["fig13"]["setting"]
    out = []
    for c in results["curves"]:
        if c["method"] not in ("dspgd2-pdi", "wfc"):
            continue
        if (c["turbulence"], c["latency"]) != (f["turbulence"], f["latency"]):
            continue
        rates = results["rates"]
        out += [
            f"### {_label(c['method'])}: ratio to the fitting limit with its overhead, "
            f"{f['turbulence']}, latency {f['latency']}",
            "",
            "| wind speed | " + " | ".join(f"{_k(r)} fps" for r in rates) + " |",
            "|" + "---|" * (len(rates) + 1),
        ]
        for v in results["wind_speeds"]:
            cells = []
            for r in rates:
                g = next(x for x in c["grid"] if (x["wind_speed"], x["rate"]) == (v, r))
                text = "" if math.isnan(g["overhead"]) else f"{g['overhead']:.2f}"
                mark = (v, r) == (f["wind_speed"], f["rate"]) and text
                cells.append(f"**{text}**" if mark else text)
            out.append(f"| {v:g} m/s | " + " | ".join(cells) + " |")
        out.append("")
    return out


def _bandwidth_text(results: dict) -> list[str]:
    rows = results.get("bandwidths", [])
    if not rows:
        return []
    lats = results["latencies"]
    out = [
        "## Correction bandwidth: half of each method's own ceiling",
        "",
        "delta½: the displacement per frame (mm) at which the method's ratio to the fitting "
        "limit, past its peak, falls to half of its largest value (its ceiling, in "
        "brackets), with its 95 % interval; the frames per second it needs to keep that "
        "half are V / delta½ at wind V (the figure given: per m/s, no overhead). `>`: "
        "above half of the ceiling at every displacement simulated.",
        "",
        "| turbulence | method | " + " | ".join(f"latency {k}" for k in lats) + " |",
        "|---|---|" + "---|" * len(lats),
    ]
    by = {(h["turbulence"], h["method"], h["latency"]): h for h in rows}
    for turbulence in sorted({h["turbulence"] for h in rows}):
        for method in _shown(results):
            cells = []
            for k in lats:
                h = by.get((turbulence, method, k))
                if h is None:
                    cells.append("")
                elif h["censored"] == "high":
                    cells.append(f"> {1e3 * h['bounds'][1]:.3g} mm (ceiling {h['ceiling']:.2f})")
                elif math.isnan(h["delta_half"]):
                    cells.append("n/a")
                else:
                    lo, hi = h["delta_interval"]
                    cells.append(f"{1e3 * h['delta_half']:.3g} mm [{1e3 * lo:.3g}, {1e3 * hi:.3g}]"
                                 f" (ceiling {h['ceiling']:.2f}): "
                                 f"{_k(h['rate_per_wind'])} frames/s per m/s")  # fmt: skip
            if any(cells):
                out.append(f"| {turbulence} | {_label(method)} | " + " | ".join(cells) + " |")
    return out + [""]


def basis_text(v: dict) -> str:
    """What a verdict row compares: ``"50 % of its own ceiling"`` or ``"... of the fitting
    limit"``."""
    if v["basis"] == "ceiling":
        return f"{100 * v['level']:.0f} % of its own ceiling"
    return f"{100 * v['level']:.0f} % of the fitting limit"


def _verdict_text(results: dict) -> list[str]:
    out = [
        '## Verdict: the paper\'s "1k/40 Hz" (§5.2)',
        "",
        "Rate DSPGD needs over the rate the WFC needs, latency 0, no overhead (the same at "
        "every wind speed); consistent when the 95 % interval meets [20, 80], a factor 2 "
        "around 40. The verdict proper compares bandwidths: where each method's Strehl "
        "ratio, past its peak, falls to half of its own ceiling (its largest ratio over the "
        "displacements per frame). The rows on the fitting limit also compare the ceilings: "
        "a method that never reaches a level there has no rate for it.",
        "",
        "| turbulence | basis | method | ratio | 95 % interval | verdict |",
        "|---|---|---|---|---|---|",
    ]
    for v in results["verdict"]:
        lo, hi = v["interval"]
        out.append(f"| {v['turbulence']} | {basis_text(v)} | {_label(v['method'])} | "
                   f"{v['ratio']:.3g} | [{lo:.3g}, {hi:.3g}] | {v['verdict']} |")  # fmt: skip
    return out + [""]


def _rejection_text(results: dict) -> list[str]:
    rows = results["rejection"]
    if not rows:
        return []
    modes = list(rows[0]["modes"])
    out = [
        "## Rejection bandwidth on one-layer frozen flow (1 m/s, latency 0)",
        "",
        "0 dB crossing of PSD(residual) / PSD(open loop) per Noll mode, in Hz at the loop "
        "rate (n/a: below 0 dB up to the iteration Nyquist frequency; none: at or above "
        "0 dB at the lowest frequency, no rejection); WFC theory: the classical integrator "
        "at its gain, d = 1.",
        "",
        "| method | rate (frames/s) | "
        + " | ".join(f"Z{m} (Hz)" for m in modes)
        + " | theory (Hz) |",
        "|" + "---|" * (len(modes) + 3),
    ]
    for r in rows:
        cells = [_hz(r["modes"][m]["hz"]) for m in modes]
        th = f"{r['theory']['hz']:.3g}" if "theory" in r else ""
        out.append(
            f"| {_label(r['method'])} | {_k(r['rate'])} | " + " | ".join(cells) + f" | {th} |"
        )
    return out + [""]


def _hz(value: float) -> str:
    if math.isnan(value):
        return "n/a"
    return "none" if value == 0 else f"{value:.3g}"


def _strehl_table(results: dict, turbulence: str, latency: int) -> list[str]:
    """Steady-state Strehl (mean over screens and window, +- its spread over screens) per
    method and displacement; ``~``: not settled."""
    curves = [c for c in results["curves"]
              if (c["turbulence"], c["latency"]) == (turbulence, latency)]  # fmt: skip
    shown = list(results["methods"]) + ([results["best_beyond"]] if results["best_beyond"] else [])
    curves = [c for c in curves if c["method"] in shown]
    if not curves:
        return []
    deltas = curves[0]["deltas"]
    out = [
        f"### {turbulence}: steady-state Strehl, latency {latency}",
        "",
        "Mean true Strehl +- its standard deviation over screens; last row: the "
        "instantaneous fitting limit of the 8 x 8 mirror; `~`: not settled.",
        "",
        "| method | " + " | ".join(f"{1e3 * d:.3g} mm" for d in deltas) + " |",
        "|" + "---|" * (len(deltas) + 1),
    ]
    for c in curves:
        cells = [
            f"{'~' if not ok else ''}{m:.3f} +- {sd:.3f}"
            for m, sd, ok in zip(c["strehl"], c["strehl_sd"], c["settled"], strict=True)
        ]
        out.append(f"| {_label(c['method'])} | " + " | ".join(cells) + " |")
    limit = next((c for c in curves if c["method"] != "wfc"), curves[0])["limit"]
    out.append("| fitting limit | " + " | ".join(f"{v:.3f}" for v in limit) + " |")
    return out + [""]


def write_report(results: dict, out: Path) -> Path:
    """Write ``out/BANDWIDTH.md``."""
    return write_text(out / "BANDWIDTH.md", report_text(results), root=out)
