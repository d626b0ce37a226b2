"""The bandwidth study's numbers: steady-state Strehl against the displacement per frame,
the rate each method needs per wind speed (with bootstrap intervals), the Fig. 13 point,
the best method beyond the paper and the verdict on the paper's "1k/40 Hz".

Definitions (docs/bandwidth.md):

* the **ratio** of a point is the mean over screens and the steady-state window of the true
  Strehl over the mean of the instantaneous fitting limit (the ratio of the means);
* a point is **settled** when the screen-mean Strehl of the two halves of its window differ
  by at most :data:`SETTLE_TOLERANCE`;
* ``delta*`` of a level is the displacement per frame where the ratio, falling with
  ``delta``, first crosses the level (linear in ``log delta`` between grid values);
  below the grid's smallest ``delta`` it is censored low (the level is never held), above
  its largest censored high (held everywhere);
* the **rate needed** at wind ``V`` with overhead ``o`` per frame is ``1 / (delta* / V - o)``
  frames per second, unreachable (inf) when ``delta* / V <= o`` (the overhead alone lets
  the turbulence move ``delta*``); with ``o = 0`` it is ``V / delta*`` ("ideal");
* the **correction bandwidth** ``delta½`` of a curve is where its ratio, past its peak,
  falls to half of its largest value (its ceiling): the verdict compares these, and also
  the ``delta*`` of each level;
* intervals: percentile bootstrap over screens (the same resampled screens at every
  ``delta`` and, for the verdict, for both methods), lower and upper 2.5 % order statistics.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from dspgd.paper.bandwidth.plan import Plan, step_gain
from dspgd.paper.bandwidth.rejection import crossing_0db, integrator_crossing, rejection
from dspgd.paper.bandwidth.store import read_point
from dspgd.paper.censored import bootstrap_indices, interval

#: Largest change of the screen-mean Strehl between the halves of a settled window.
SETTLE_TOLERANCE = 0.03

#: The paper's §5.2 ratio of the WFC's bandwidth to DSPGD's ("1k/40 Hz"), and the band
#: (a factor 2 either side) that the verdict calls consistent with it.
PAPER_RATIO = 40.0
PAPER_BAND = (20.0, 80.0)

#: The fraction of a method's ceiling (its largest ratio over the displacements per frame)
#: that defines its correction bandwidth: half the Strehl ratio, the temporal error adding
#: ln 2 rad^2 to the residual of either method.
CEILING_FRACTION = 0.5


def crossing(deltas: np.ndarray, ratio: np.ndarray, level: float) -> float:
    """``delta*`` of ``level`` on one curve: 0.0 when censored low (below the level at the
    smallest delta), inf when censored high (never below it), NaN for a NaN curve."""
    r = np.asarray(ratio, dtype=float)
    if np.isnan(r).any():
        return math.nan
    below = np.nonzero(r < level)[0]
    if below.size == 0:
        return math.inf
    j = int(below[0])
    if j == 0:
        return 0.0
    x0, x1 = math.log(deltas[j - 1]), math.log(deltas[j])
    t = (r[j - 1] - level) / (r[j - 1] - r[j])
    return math.exp(x0 + t * (x1 - x0))


def rate_needed(delta_star: float, wind: float, overhead: float) -> float:
    """Frames per second needed at ``wind`` (m/s) with ``overhead`` s per frame: inf when
    unreachable, 0 when ``delta*`` is censored high (any rate of the grid holds it)."""
    if math.isnan(delta_star):
        return math.nan
    if delta_star == 0.0:
        return math.inf
    period = delta_star / wind - overhead
    return 1.0 / period if period > 0 else math.inf


def ratio_at(deltas: np.ndarray, ratio: np.ndarray, delta: float) -> float:
    """The ratio at ``delta``, linear in ``log delta`` (NaN outside the grid)."""
    if not deltas[0] <= delta <= deltas[-1]:
        return math.nan
    return float(np.interp(math.log(delta), np.log(deltas), ratio))


def _curve(plan: Plan, out: Path, turbulence: str, method: str, latency: int) -> dict | None:
    """Per k: the best gain factor by the seen metric and its per-screen steady means."""
    ks = sorted({p.k for p in plan.points})
    rows = {"deltas": [], "factor": [], "strehl": [], "limit": [], "settled": [],
            "cpu": 0.0, "raw": []}  # fmt: skip
    for k in ks:
        best = None
        for i, p in enumerate(plan.points):
            if (p.turbulence, p.method, p.k, p.latency) != (turbulence, method, k, latency):
                continue
            got = read_point(plan, out, i)
            if got is None:
                return None
            rows["cpu"] += float(got["cpu_seconds"])
            seen = float(np.nanmean(got["seen"]))
            if best is None or seen > best[0]:
                best = (seen, p, got)
        _, p, got = best
        w = got["strehl"].shape[1]
        half = np.nanmean(got["strehl"][:, w // 2 :]) - np.nanmean(got["strehl"][:, : w // 2])
        rows["deltas"].append(p.delta)
        rows["factor"].append(p.factor)
        rows["strehl"].append(np.nanmean(got["strehl"], axis=1))
        rows["limit"].append(np.mean(got["limit"], axis=1))
        rows["settled"].append(bool(abs(half) <= SETTLE_TOLERANCE))
        rows["raw"].append(got)
    return rows


def _curves(plan: Plan, out: Path) -> list[dict]:
    s = plan.settings
    boot = bootstrap_indices(plan.realizations, s["bootstrap"], s["bootstrap_seed"])
    curves = []
    for turbulence in sorted({p.turbulence for p in plan.points}, key=str):
        for method in plan.methods():
            for latency in s["latencies"]:
                rows = _curve(plan, out, turbulence, method, latency)
                if rows is None:
                    continue
                strehl, limit = np.array(rows["strehl"]), np.array(rows["limit"])  # (n_k, R)
                ratio = strehl.mean(axis=1) / limit.mean(axis=1)
                rb = strehl[:, boot].mean(axis=2) / limit[:, boot].mean(axis=2)  # (n_k, n_boot)
                curves.append({
                    "turbulence": turbulence, "method": method, "latency": latency,
                    "deltas": rows["deltas"], "factor": rows["factor"],
                    "ratio": ratio.tolist(),
                    "ratio_interval": [list(interval(r)) for r in rb],
                    "strehl": strehl.mean(axis=1).tolist(),
                    "strehl_sd": strehl.std(axis=1, ddof=1).tolist(),
                    "limit": limit.mean(axis=1).tolist(),
                    "settled": rows["settled"], "cpu_seconds": round(rows["cpu"], 2),
                    "_boot": rb, "_raw": rows["raw"],
                })  # fmt: skip
    return curves


def _needed(plan: Plan, curves: list[dict]) -> list[dict]:
    s = plan.settings
    out = []
    for c in curves:
        d = np.asarray(c["deltas"])
        over = s["overhead_us"][c["method"]] * 1e-6
        for level in s["levels"]:
            star = crossing(d, np.asarray(c["ratio"]), level)
            boot = np.array([crossing(d, rb, level) for rb in c["_boot"].T])
            rates = []
            for v in s["wind_speeds"]:
                row = {"wind_speed": v}
                for name, o in (("ideal", 0.0), ("overhead", over)):
                    row[name] = rate_needed(star, v, o)
                    row[f"{name}_interval"] = list(
                        interval(np.array([rate_needed(b, v, o) for b in boot]))
                    )
                rates.append(row)
            censor = "low" if star == 0.0 else "high" if math.isinf(star) else None
            out.append({
                "turbulence": c["turbulence"], "method": c["method"], "latency": c["latency"],
                "level": level, "delta_star": star, "censored": censor,
                "delta_interval": list(interval(boot)), "bounds": [d[0], d[-1]],
                "overhead_us": s["overhead_us"][c["method"]], "rates": rates, "_boot": boot,
            })  # fmt: skip
    return out


def grid(plan: Plan, curve: dict) -> list[dict]:
    """The ratio of one curve at every (wind speed, loop rate) of the study, read at
    ``delta = V (1 / rate + overhead)`` (``ideal``: no overhead)."""
    d, r = np.asarray(curve["deltas"]), np.asarray(curve["ratio"])
    o = plan.settings["overhead_us"][curve["method"]] * 1e-6
    return [{"wind_speed": v, "rate": f, "ideal": ratio_at(d, r, v / f),
             "overhead": ratio_at(d, r, v * (1 / f + o))}
            for v in plan.settings["wind_speeds"] for f in plan.settings["rates"]]  # fmt: skip


def _fig13(plan: Plan, curves: list[dict]) -> dict:
    f = plan.settings["fig13"]
    rows = []
    for c in curves:
        if (c["turbulence"], c["latency"]) != (f["turbulence"], f["latency"]):
            continue
        d = np.asarray(c["deltas"])
        o = plan.settings["overhead_us"][c["method"]] * 1e-6
        ideal = f["wind_speed"] / f["rate"]
        k = int(np.argmin(np.abs(np.log(d / ideal))))
        rows.append({
            "method": c["method"], "ratio": ratio_at(d, np.asarray(c["ratio"]), ideal),
            "ratio_interval": c["ratio_interval"][k] if math.isclose(d[k], ideal) else None,
            "strehl": c["strehl"][k] if math.isclose(d[k], ideal) else None,
            "limit": c["limit"][k] if math.isclose(d[k], ideal) else None,
            "ratio_overhead": ratio_at(d, np.asarray(c["ratio"]),
                                       f["wind_speed"] * (1 / f["rate"] + o)),
        })  # fmt: skip
    return {"setting": dict(f), "methods": rows}


def best_beyond(plan: Plan, fig13: dict) -> str | None:
    """The method beyond the paper with the largest ratio at the Fig. 13 setting."""
    rows = [r for r in fig13["methods"] if r["method"] in plan.settings["beyond"]]
    rows = [r for r in rows if not math.isnan(r["ratio"])]
    return max(rows, key=lambda r: r["ratio"])["method"] if rows else None


def _half_of_peak(deltas: np.ndarray, ratio: np.ndarray) -> tuple[float, float]:
    """``(delta½, ceiling)`` of one curve: the ceiling is its largest ratio, and ``delta½``
    where the ratio, after that peak, first falls to :data:`CEILING_FRACTION` of it (inf:
    never; NaN for a curve with NaN or no positive ratio)."""
    known = ratio[~np.isnan(ratio)]
    peak = float(known.max()) if known.size else math.nan
    if known.size < ratio.size or not peak > 0:
        return math.nan, peak
    j = int(np.argmax(ratio))
    return crossing(deltas[j:], ratio[j:] / peak, CEILING_FRACTION), peak


def half_ceiling(deltas: np.ndarray, ratio: np.ndarray, boot: np.ndarray) -> dict:
    """The correction bandwidth of one curve as a displacement per frame: where the ratio,
    past its peak, falls to :data:`CEILING_FRACTION` of its largest value (the method's
    ceiling: for most methods its ratio at the slowest turbulence), with the same reading
    for every bootstrap replicate.

    Parameters
    ----------
    deltas : numpy.ndarray, shape (n_k,)
        Displacements per frame (m), increasing.
    ratio : numpy.ndarray, shape (n_k,)
        The curve's ratio at each ``delta``.
    boot : numpy.ndarray, shape (n_k, n_boot)
        The ratio of each bootstrap replicate (the same resampled screens at every delta).

    Returns
    -------
    dict
        ``delta_star`` (m; inf when the curve never falls that far), ``ceiling`` (the
        largest ratio), ``censored`` ("high" or None) and ``_boot`` (shape (n_boot,)).
    """
    d, r, rb = np.asarray(deltas), np.asarray(ratio, dtype=float), np.asarray(boot, dtype=float)
    star, ceiling = _half_of_peak(d, r)
    stars = np.array([_half_of_peak(d, rb[:, b])[0] for b in range(rb.shape[1])])
    return {"delta_star": star, "ceiling": ceiling, "_boot": stars,
            "censored": "high" if math.isinf(star) else None}  # fmt: skip


def _ratio_row(turbulence: str, basis: str, level: float, method: str,
               dspgd: dict, wfc: dict) -> dict:  # fmt: skip
    """One verdict row: ``delta*_WFC / delta*_DSPGD`` with its bootstrap interval."""
    with np.errstate(divide="ignore", invalid="ignore"):
        boot = wfc["_boot"] / dspgd["_boot"]
        value = wfc["delta_star"] / dspgd["delta_star"] if dspgd["delta_star"] else math.inf
    lo, hi = interval(boot)
    censored = bool(dspgd["censored"] == "low" or wfc["censored"] == "low"
                    or (dspgd["censored"] and wfc["censored"]))  # fmt: skip
    text = verdict_text(value, lo, hi, censored)
    return {"turbulence": turbulence, "basis": basis, "level": level, "method": method,
            "ratio": value, "interval": [lo, hi], "verdict": text}  # fmt: skip


def bandwidths(curves: list[dict]) -> list[dict]:
    """The correction bandwidth of every curve (:func:`half_ceiling`): per turbulence,
    method and latency, ``delta½`` (m per frame) with its bootstrap interval, the ceiling,
    and ``rate_per_wind``, the frames per second needed per m/s of wind to keep half of the
    ceiling (``1 / delta½``, no overhead; the rate at wind ``V`` is ``V`` times it)."""
    out = []
    for c in curves:
        h = half_ceiling(c["deltas"], c["ratio"], c["_boot"])
        star = h["delta_star"]
        out.append({
            "turbulence": c["turbulence"], "method": c["method"], "latency": c["latency"],
            "ceiling": h["ceiling"], "delta_half": star, "censored": h["censored"],
            "delta_interval": list(interval(h["_boot"])), "bounds": [c["deltas"][0],
                                                                     c["deltas"][-1]],
            "rate_per_wind": 1.0 / star if star > 0 else math.nan, "_boot": h["_boot"],
        })  # fmt: skip
    return out


def verdict(plan: Plan, needed: list[dict], bands: list[dict] | None = None) -> list[dict]:
    """The rate DSPGD2 needs over the rate the WFC needs (ideal, latency 0:
    ``delta*_WFC / delta*_DSPGD``, the same at every wind speed), its interval and the
    verdict on the paper's ratio of about :data:`PAPER_RATIO`.

    Two bases per turbulence (docs/bandwidth.md): ``"ceiling"``, each method's correction
    bandwidth (the ratio falls to :data:`CEILING_FRACTION` of its own ceiling:
    the temporal error then adds the same ln 2 rad^2 to either method's residual), the
    verdict proper; and ``"limit"``, each level of the fitting limit, which also compares
    the ceilings (a method whose ceiling is below a level never holds it).

    ``needed`` are the rates needed per level and ``bands`` the correction bandwidths of
    :func:`bandwidths` (with their bootstrap replicates)."""
    dspgd = next((m for m in ("dspgd2-pdi", "dspgd4", "dspgd2-sh") if m in plan.methods()), None)
    out = []
    if dspgd is None or "wfc" not in plan.methods():
        return out
    half = {(h["turbulence"], h["method"], h["latency"]): h for h in bands or []}
    for turbulence in sorted({h[0] for h in half}, key=str):
        ours, theirs = half.get((turbulence, dspgd, 0)), half.get((turbulence, "wfc", 0))
        if ours is None or theirs is None:
            continue
        d, w = ({"delta_star": h["delta_half"], "censored": h["censored"], "_boot": h["_boot"]}
                for h in (ours, theirs))  # fmt: skip
        out.append(_ratio_row(turbulence, "ceiling", CEILING_FRACTION, dspgd, d, w))
    by = {(n["turbulence"], n["method"], n["latency"], n["level"]): n for n in needed}
    for (turbulence, method, latency, level), n in sorted(by.items(), key=str):
        if method != dspgd or latency != 0 or (turbulence, "wfc", 0, level) not in by:
            continue
        w = by[(turbulence, "wfc", 0, level)]
        out.append(_ratio_row(turbulence, "limit", level, dspgd, n, w))
    return out


def verdict_text(value: float, lo: float, hi: float, censored: bool) -> str:
    """The verdict on a rate ratio ``value`` with 95 % interval ``[lo, hi]``: consistent
    with the paper when the interval is finite and meets :data:`PAPER_BAND`; smaller or
    larger when it lies wholly below or above it (an open end allowed); otherwise not
    decided (the interval is open: some replicates are censored by the grid)."""
    if censored:
        return "not measurable on this grid (a delta* is censored)"
    if hi < PAPER_BAND[0]:
        return f"the WFC's advantage is smaller than the paper's {PAPER_RATIO:g}"
    if lo > PAPER_BAND[1]:
        return f"the WFC's advantage is larger than the paper's {PAPER_RATIO:g}"
    if math.isfinite(lo) and math.isfinite(hi) and lo > 0:
        return f"consistent with the paper's {PAPER_RATIO:g}"
    return f"not decided: the interval is open (point estimate {value:.3g})"


def rejection_table(plan: Plan, curves: list[dict], wind: float = 1.0) -> list[dict]:
    """Per method on one-layer frozen flow (latency 0) and per simulated ``delta`` whose
    rate at ``wind`` is in the study's range: the 0 dB crossing of each recorded mode's
    rejection (cycles per iteration and Hz at the rate ``wind / delta``), and for the WFC
    the classical integrator's crossing at its gain."""
    rows = []
    lo, hi = min(plan.settings["rates"]), max(plan.settings["rates"])
    for c in curves:
        if c["turbulence"] != "frozen-1" or c["latency"] != 0:
            continue
        for delta, factor, got in zip(c["deltas"], c["factor"], c["_raw"], strict=True):
            rate = wind / delta
            if not lo / 1.001 <= rate <= hi * 1.001:
                continue
            per = int(got["frames_per_iteration"])
            modes = {}
            for j, noll in enumerate(plan.setup.modes):
                nu, r = rejection(got["residual"][:, :, j], got["incident"][:, :, j])
                x = crossing_0db(nu, r)
                modes[str(noll)] = {"cycles": x, "hz": x * rate / per}
            row = {"method": c["method"], "delta": delta, "rate": rate, "modes": modes,
                   "frames_per_iteration": per}  # fmt: skip
            if c["method"] == "wfc":
                g = plan.gains_of("wfc", factor)[step_gain("wfc")]
                x = integrator_crossing(g, 1)
                row["theory"] = {"gain": g, "cycles": x, "hz": x * rate / per}
            rows.append(row)
    return rows


def analyse(plan: Plan, out: Path) -> dict:
    """Every number of the report (JSON-ready)."""
    curves = _curves(plan, out)
    for c in curves:
        c["grid"] = grid(plan, c)
    needed = _needed(plan, curves)
    fig13 = _fig13(plan, curves)
    bands = bandwidths(curves)
    results = {
        "name": plan.name, "quick": plan.quick,
        "levels": plan.settings["levels"], "wind_speeds": plan.settings["wind_speeds"],
        "rates": plan.settings["rates"], "latencies": plan.settings["latencies"],
        "overhead_us": {m: plan.settings["overhead_us"][m] for m in plan.methods()},
        "methods": plan.settings["methods"], "beyond": plan.settings["beyond"],
        "realizations": plan.realizations,
        "iterations": {m: plan.iterations(m) for m in plan.methods()},
        "fig13": fig13, "best_beyond": best_beyond(plan, fig13),
        "verdict": verdict(plan, needed, bands),
        "bandwidths": [{k: v for k, v in h.items() if not k.startswith("_")} for h in bands],
        "rejection": rejection_table(plan, curves),
        "curves": [{k: v for k, v in c.items() if not k.startswith("_")} for c in curves],
        "needed": [{k: v for k, v in n.items() if not k.startswith("_")} for n in needed],
    }  # fmt: skip
    results["cost"] = cost(plan, curves)
    return results


def cost(plan: Plan, curves: list[dict]) -> dict:
    """CPU seconds per point and per screen-iteration, measured, and the estimated CPU time
    of the full study (the built-in config without ``--quick``): between the same cost per
    screen-iteration (``full_cpu_hours_low``) and that cost scaled by the pupil's pixel
    count (``full_cpu_hours_estimate``, an upper estimate: the per-iteration Python path
    does not grow with the pixels)."""
    from dspgd.paper.bandwidth.plan import load_plan

    cpu = sum(c["cpu_seconds"] for c in curves)
    work = sum(plan.iterations(p.method) for p in plan.points) * plan.realizations
    per = cpu / work if work else math.nan
    full = load_plan()
    full_work = sum(full.iterations(p.method) for p in full.points) * full.realizations
    scale = (full.setup.n_pix / plan.setup.n_pix) ** 2  # the pupil's pixels
    return {
        "cpu_seconds": round(cpu, 1), "screen_iterations": work,
        "cpu_per_screen_iteration_ms": round(1e3 * per, 3),
        "full_screen_iterations": full_work, "full_pixel_scale": scale,
        "full_cpu_hours_low": round(per * full_work / 3600, 1),
        "full_cpu_hours_estimate": round(per * full_work * scale / 3600, 1),
    }  # fmt: skip
