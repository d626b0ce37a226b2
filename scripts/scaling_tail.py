"""The censored tail of the scaling study, rerun with a longer budget and classified.

For each case named, the screens that the committed summary
(``results/scaling-full/cases/<case>.json``) leaves short of a level, and two screens it
resolved (a check), run again in this process (:func:`dspgd.study.compute.run_point` of the
case's own sweep point: the study's config, the tuned gain of
``results/scaling-full/tuning.json``) with ``--scale`` times the case's iteration budget, the
true Strehl evaluated at the study's rule for that budget. Each screen still short of a level
is classified:

* ``budget``: it reaches the level within the longer budget (its K is given);
* ``slow``: it does not, but its seen metric still gains more than ``--flat`` (relative) over
  the second half of the longer run: the budget is still too short;
* ``stall``: it does not, and the seen metric gains less than ``--flat`` over that half (or
  falls): a plateau or local maximum of the update at this gain.

Every screen draws from its own streams, so a screen run alone is the study's screen: the
script checks that the K the summary holds is found again (within the resolution of the
evaluations). ``--refit METHOD LEVEL`` refits the study's mirror axis with the K of the
results in ``--out`` in place of the committed ones (the study's bootstrap and verdict rule).

Run: ``python scripts/scaling_tail.py mirror-spgd-N08 --scale 4 -o scaling-tail``, then
``python scripts/scaling_tail.py --refit spgd 0.9 -o scaling-tail``.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import time
from pathlib import Path

import numpy as np

from dspgd.paper.censored import bootstrap_indices, censored_median
from dspgd.paper.scaling.fits import fit_with_interval, verdict
from dspgd.paper.scaling.plan import case_sweep, load_plan
from dspgd.paper.scaling.summary import per_screen_k, summarize
from dspgd.study.compute import run_point

RESULTS = Path(__file__).resolve().parents[1] / "results" / "scaling-full"


def _arrays(sweep, screens: list[int]) -> dict[str, np.ndarray]:
    """Run the sweep's one point on ``screens`` only (in this process; each screen draws from
    its own streams, so it is the same screen as in the whole study) and return its Strehl and
    seen metric ``(R, I+1)``, fitting limit ``(R,)`` and frames ``(I+1,)``."""
    point = sweep.points[0]
    ds = run_point(point.method, point.config, screens)
    out = {k: np.asarray(ds[k].values) for k in ("strehl", "metric", "fitting_limit", "frames")}
    out["frames"] = out["frames"].reshape(-1)
    return out


def _trend(metric: np.ndarray) -> float:
    """Relative gain of the seen metric over the last half of the run (NaN-free rows)."""
    i = metric.shape[-1]
    half, end = metric[: i // 2 + 1], metric[-1]
    mid = half[-1] if np.isfinite(half[-1]) else np.nanmax(half)
    return float((end - mid) / abs(mid)) if mid else float("inf")


def classify(
    case_key: str, scale: float, flat: float, screens: int | None, only: list[int] | None
) -> dict:
    """Rerun ``case_key`` at ``scale`` times its budget and classify its censored screens."""
    plan = load_plan()
    case = next(c for c in plan.cases if c.key == case_key)
    tuned = json.loads((RESULTS / "tuning.json").read_text())["cases"][case_key]
    its = int(round(scale * case.iterations))
    every = max(1, its // int(plan.settings["evaluations"]))  # the study's rule
    longer = dataclasses.replace(case, iterations=its, every=every)
    sweep = case_sweep(plan.base, plan.settings, longer, {tuned["gain"]: tuned["value"]})
    committed = json.loads((RESULTS / "cases" / f"{case_key}.json").read_text())
    levels = committed["levels"]
    n = committed["screens"] if screens is None else screens
    late = sorted(
        {r for lv in levels.values() for r, k in enumerate(lv["iterations"][:n]) if k is None}
    )
    if only is not None:
        late = [r for r in late if r in only]
    check = [r for r in range(n) if r not in late][:2]  # two screens the summary resolved
    t0 = time.perf_counter()
    a = _arrays(sweep, check + late)
    seconds = time.perf_counter() - t0
    doc = summarize(a["strehl"], a["fitting_limit"], a["frames"], plan.settings["levels"])
    ids = check + late
    result: dict = {
        "case": case_key,
        "gain": {tuned["gain"]: tuned["value"]},
        "iterations": longer.iterations,
        "committed_iterations": case.iterations,
        "every": longer.every,
        "screens_run": ids,
        "seconds": round(seconds, 1),
        "levels": {},
    }
    for level, lv in doc["levels"].items():
        old = per_screen_k([levels[level]["iterations"][r] for r in ids])
        new = per_screen_k(lv["iterations"])
        early = np.isfinite(old)
        # the committed K at resolution `case.every`, the longer run's at `longer.every`
        agree = bool(np.all(np.abs(new[early] - old[early]) <= max(case.every, longer.every)))
        merged = per_screen_k(levels[level]["iterations"][:n])
        merged[[ids[i] for i in np.flatnonzero(~early)]] = new[~early]
        rows = []
        for r in np.flatnonzero(~early):
            target = float(level) * a["fitting_limit"][r]
            s, m = a["strehl"][r], a["metric"][r]
            kind = "budget" if np.isfinite(new[r]) else "stall"
            trend = _trend(m)
            if kind == "stall" and trend > flat:
                kind = "slow"
            rows.append(
                {
                    "screen": int(ids[r]),
                    "class": kind,
                    "K": None if np.isinf(new[r]) else int(new[r]),
                    "strehl_committed_end": float(s[min(case.iterations, len(s) - 1)]),
                    "strehl_end": float(s[-1]),
                    "fraction_end": float(s[-1] / a["fitting_limit"][r]),
                    "target": target,
                    "metric_trend_last_half": trend,
                }
            )
        result["levels"][level] = {
            "censored_committed": int((~early).sum()),
            "censored_now": int(np.isinf(new[~early]).sum()),
            "committed_K_found_again": agree,
            "K_per_screen": [None if np.isinf(v) else int(v) for v in merged],
            "median_K": float(np.median(merged)),
            "screens": rows,
        }
    return result


def refit(method: str, level: str, results: list[dict]) -> dict:
    """The mirror-axis fit and verdict of ``method`` at ``level`` from the committed summaries,
    with the K of the screens in ``results`` (outputs of :func:`classify` of that method's
    cases) replaced by those of the longer runs; the same bootstrap as the study's report."""
    plan = load_plan()
    s = plan.settings
    idx = bootstrap_indices(plan.realizations, s["bootstrap"], s["bootstrap_seed"])
    cases = [c for c in plan.cases if c.axis == "mirror" and c.method == method]
    xs, ks, medians = [], [], {}
    for c in cases:
        doc = json.loads((RESULTS / "cases" / f"{c.key}.json").read_text())
        k = per_screen_k(doc["levels"][level]["iterations"])
        for res in (r for r in results if r["case"] == c.key):
            for row in res["levels"][level]["screens"]:
                k[row["screen"]] = np.inf if row["K"] is None else row["K"]
        xs.append(c.n_actuators**2)
        ks.append(k)
        medians[c.key] = float(censored_median(k))
    f = fit_with_interval(xs, ks, idx)
    return {
        "method": method,
        "level": level,
        "alpha": f.alpha,
        "interval": [f.low, f.high],
        "dropped": f.dropped,
        "medians": medians,
        "verdict": verdict(f),
    }


def main(argv: list[str] | None = None) -> int:
    """Command line: the cases to rerun, the budget scale and the output folder."""
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("cases", nargs="*", help="case keys, e.g. mirror-spgd-N08")
    p.add_argument(
        "--refit",
        nargs=2,
        metavar=("METHOD", "LEVEL"),
        default=None,
        help="refit the mirror axis of METHOD at LEVEL (e.g. spgd 0.9) from the results in -o",
    )
    p.add_argument("--scale", type=float, default=4.0, help="budget factor (default 4)")
    p.add_argument("--screens", type=int, default=None, help="of the first screens only")
    p.add_argument(
        "--only",
        type=lambda t: [int(v) for v in t.split(",")],
        default=None,
        help="of these screens only (comma-separated ids)",
    )
    p.add_argument("--flat", type=float, default=0.005, help="seen-metric gain called flat")
    p.add_argument("-o", "--out", type=Path, default=Path("scaling-tail"))
    args = p.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    if args.refit:
        results = [json.loads(p.read_text()) for p in sorted(args.out.glob("*-x*.json"))]
        results = [r for r in results if "screens_run" in r or "screens" in r]
        print(json.dumps(refit(*args.refit, results), indent=1))
    for key in args.cases:
        res = classify(key, args.scale, args.flat, args.screens, args.only)
        tag = "" if args.only is None else "-" + "-".join(map(str, args.only[:1]))
        (args.out / f"{key}-x{args.scale:g}{tag}.json").write_text(json.dumps(res, indent=1))
        print(json.dumps(res, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
