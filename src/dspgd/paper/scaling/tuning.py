"""Gains re-tuned per case, on held-out screens, and cached in ``OUT/tuning.json``.

The tuned gain of a method (:func:`tuned_gain_name`) is searched over the method's default
times the study's factors (:func:`tuning_grid`) with :func:`dspgd.control.tune_gains`, on the
screens of seed ``experiment.seed + seed_offset``, scored by the mean over the tuning horizon
of the metric the controller sees (never the true Strehl). A best value on an edge of the grid
is followed by further values beyond it (:func:`next_gain`), scored on the same screens and
perturbations, so the scores merge. The cache is keyed by a digest of everything the tuning
depends on (:func:`tuning_identity`), so a rerun does not retune.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from dspgd.config.points import Task, digest, numbers_config
from dspgd.errors import ConfigError
from dspgd.methods import get_method
from dspgd.paper.scaling.files import FORMAT, read_json, write_json
from dspgd.paper.scaling.plan import Case, Plan, case_sweep
from dspgd.study.tune import _at_edge, tune_task, tuned_gain_name, tuning_grid


def best_gain(values: Sequence[float], scores: Sequence[float | None], maximize: bool = True):
    """The value of the best finite score (the lowest value on a tie), or None when every
    score is None (diverged); as :func:`dspgd.control.tune_gains` ranks them."""
    best, top = None, -math.inf
    for v, sc in sorted(zip(values, scores, strict=True)):
        if sc is None:
            continue
        r = sc if maximize else -sc
        if r > top:
            best, top = float(v), r
    return best


def next_gain(
    method: str,
    grid: Sequence[float],
    values: Sequence[float],
    scores: Sequence[float | None],
    limit: int,
    maximize: bool = True,
) -> float | None:
    """The value to add to a tuning whose best value is at an edge of ``values``, or None.

    The grid ``grid`` is extended beyond its end by its own end ratio (e.g. x4 above its
    largest value, /4 below its smallest) while the best value sits on the edge, at most
    ``limit`` times on each side, and never past the gain's declared limits: a best gain on
    the edge of the searched range is otherwise an untested guess of the optimum. A
    diverged value (score None) ends the extension on its side, being the divergence the
    search looks for."""
    best = best_gain(values, scores, maximize)
    if best is None or len(grid) < 2 or not _at_edge(values, best):
        return None
    g = get_method(method).gain(tuned_gain_name(method)[0])
    lo, hi = sorted(grid)[:2], sorted(grid)[-2:]
    if best == max(values):
        if sum(v > max(grid) for v in values) >= limit:
            return None
        v = best * hi[1] / hi[0]
        if g.maximum is not None and v >= float(g.maximum):
            if g.exclusive_max:
                return None
            v = float(g.maximum)
    else:
        if sum(v < min(grid) for v in values) >= limit:
            return None
        v = best * lo[0] / lo[1]  # > 0: never below a lower limit of 0
    return None if v in values else float(v)


def extended_tuning(
    method: str, grid: Sequence[float], record: dict, limit: int
) -> tuple[list[float], list[float]]:
    """Replay the tuning procedure (``grid``, then :func:`next_gain` while at an edge) on
    the scores already in ``record`` (``values``, ``scores``): ``(values reached, values
    that still need a score)``. A record extended further than ``limit`` allows is cut back
    to what the procedure reaches, so the outcome depends only on ``grid`` and ``limit``."""
    known = dict(zip(record.get("values", []), record.get("scores", []), strict=False))
    maximize = bool(record.get("maximize", True))
    values = [float(v) for v in grid]
    while True:
        missing = [v for v in values if v not in known]
        if missing:
            return values, missing
        nxt = next_gain(method, grid, values, [known[v] for v in values], limit, maximize)
        if nxt is None:
            return sorted(values), []
        values.append(nxt)


def _tuning_inputs(plan: Plan, case: Case) -> tuple[dict, list[float], int, int]:
    """``(point config, grid, iterations, realizations)`` of the tuning of ``case``."""
    t = plan.settings["tuning"]
    seed = plan.seed + t["seed_offset"]
    # the tuning scores the seen metric only: the case's diagnostics rate is not an input
    sweep = case_sweep(plan.base, plan.settings, case, {}, seed=seed, diagnostics=False)
    cfg = sweep.points[0].config
    grid = tuning_grid(case.method, t["factors"])
    its = max(1, math.ceil(t["horizon"] * case.iterations - 1e-9))
    return cfg, grid, its, t["realizations"]


#: The cost of one iteration's step relative to spgd's (two frames), per method, on the full
#: study's 192 x 192 pupil at N = 32 (``benchmarks/bench_scaling_cases.py``, docs/scaling.md:
#: spgd 2.8-3.1 ms, dspgd2-pdi 5.3-5.8 ms, dspgd2-sh and dspgd4 12.6-12.9 ms per
#: realization-iteration); the Shack-Hartmann ones grow about as N beyond N = 32 (24-25 ms at
#: N = 64). Only orders work: no result depends on it.
STEP_WEIGHT = {"dspgd2-pdi": 1.9, "dspgd2-sh": 4.2, "dspgd4": 4.2}
#: One evaluation of the honest diagnostics relative to spgd's step (5.5-6.0 ms, same source).
EVALUATION_WEIGHT = 2.0


def tuning_cost(case: Case, iterations: int, evaluations: bool = False) -> float:
    """A proxy of the cost of running ``case`` for ``iterations``, in spgd steps: sensor
    frames per iteration (2, or 2M + 1 per modal-sensorless sweep) over spgd's 2, times the
    method's :data:`STEP_WEIGHT`; with ``evaluations``, plus the honest diagnostics every
    ``case.every`` iterations (:data:`EVALUATION_WEIGHT` each). Only orders the tuning
    tasks (longest first) and the case sweeps (shortest first)."""
    frames = 2 * (case.modes or 0) + 1 if case.method == "modal-sensorless" else 2
    weight = STEP_WEIGHT.get(case.method, 1.0)
    if case.method in ("dspgd2-sh", "dspgd4"):
        weight *= max(1.0, case.n_actuators / 32)
    cost = iterations * frames / 2 * weight
    if evaluations:
        cost += math.ceil(iterations / case.every) * EVALUATION_WEIGHT
    return float(cost)


def tuning_identity(plan: Plan, case: Case) -> str:
    """Digest of everything the tuning of ``case`` depends on (the cache key)."""
    cfg, grid, its, reals = _tuning_inputs(plan, case)
    return digest(
        {
            "format": FORMAT,
            "method": case.method,
            "grid": grid,
            "iterations": its,
            "realizations": reals,
            "config": numbers_config(case.method, cfg),
        }
    )


def tune_all(plan: Plan, out: Path, ex: Any, log: Callable[[str], None]) -> dict[str, dict]:
    """The tuned gain of every case: read from ``out/tuning.json`` where its identity
    matches, else tuned on the executor ``ex`` (and written there as each one finishes).

    A best value on an edge of the grid is followed by further values beyond that edge
    (:func:`next_gain`, ``scaling.tuning.extend`` times at most per side), each scored on
    the same held-out screens and perturbations, so the scores merge with the grid's; a
    cached record is continued the same way (:func:`extended_tuning`), without rerunning
    the values it holds."""
    path = out / "tuning.json"
    doc = read_json(path)
    cache = doc.get("cases", {})
    runs = list(doc.get("runs", []))  # wall time of every run that tuned (the measured cost)
    limit = int(plan.settings["tuning"]["extend"])
    result: dict[str, dict] = {}
    inputs = {case.key: _tuning_inputs(plan, case) for case in plan.cases}
    for case in plan.cases:
        ident = tuning_identity(plan, case)
        hit = cache.get(case.key)
        result[case.key] = (
            hit if isinstance(hit, dict) and hit.get("identity") == ident else {"identity": ident}
        )
    t0, tuned_here, extended_here, read, ran = time.perf_counter(), 0, 0, None, False
    while True:
        calls = []
        for i, case in enumerate(plan.cases):
            cfg, grid, its, reals = inputs[case.key]
            values, missing = extended_tuning(case.method, grid, result[case.key], limit)
            if missing:
                calls.append((Task(i, i, 0, range(reals)), (case.method, cfg, missing, its, reals)))
            else:
                _settle(result[case.key], case, grid, values)
        if read is None:
            read = len(plan.cases) - len(calls)
            if read:
                log(f"{plan.name}: {read} tuned gains read from {path}")
        if not calls:
            break
        ran = True
        # longest first (iterations x frames per iteration, a cost proxy), so that the last
        # tunings to finish are short ones and no worker idles at the end; the results do
        # not depend on the order
        calls.sort(key=lambda c: -tuning_cost(plan.cases[c[0].point], c[1][3]) * len(c[1][2]))
        for outcome in ex.run(calls, tune_task):
            case = plan.cases[outcome.task.point]
            if outcome.error is not None:
                raise ConfigError(f"scaling: tuning of {case.key} failed: {outcome.error}")
            r, rec = outcome.result, result[case.key]
            first = "values" not in rec
            known = dict(zip(rec.get("values", []), rec.get("scores", []), strict=False))
            known.update(zip(r["values"], r["scores"], strict=True))
            rec.update(
                {k: r[k] for k in ("gain", "maximize", "commands")},
                values=sorted(known),
                scores=[known[v] for v in sorted(known)],
                seconds=round(float(rec.get("seconds", 0.0)) + r["seconds"], 2),
            )
            best = best_gain(rec["values"], rec["scores"], rec["maximize"])
            if best is None:
                raise ConfigError(
                    f"scaling: tuning of {case.key} failed: every {r['gain']} of "
                    f"{rec['values']} diverged"
                )
            rec["value"] = best
            tried = ", ".join(f"{v:.4g}" for v in r["values"])
            log(
                f"{plan.name}: tuned {case.key}: {r['gain']} = {best:.4g}"
                + ("" if first else f" (grid extended by {tried})")
                + f" ({r['seconds']:.0f} s)"
            )
            tuned_here += first
            extended_here += not first
            cache = {k: v for k, v in result.items() if "value" in v}
            now = {"tuned": tuned_here, "seconds": round(time.perf_counter() - t0, 3)}
            if extended_here:
                now["extended"] = extended_here
            write_json(path, {"format": FORMAT, "cases": cache, "runs": [*runs, now]})
    if ran:  # the records as settled (edge flags, extensions), with this run's time
        now["seconds"] = round(time.perf_counter() - t0, 3)
        cache = {k: v for k, v in result.items() if "value" in v}
        write_json(path, {"format": FORMAT, "cases": cache, "runs": [*runs, now]})
    return result


def _settle(rec: dict, case: Case, grid: Sequence[float], values: Sequence[float]) -> None:
    """Set the outcome of a finished tuning record from its scores over ``values`` (the
    values the procedure reached; a record extended further is cut back to them)."""
    known = dict(zip(rec["values"], rec["scores"], strict=True))
    rec["values"] = sorted(values)
    rec["scores"] = [known[v] for v in rec["values"]]
    rec["value"] = best_gain(rec["values"], rec["scores"], rec.get("maximize", True))
    rec["edge"] = _at_edge(rec["values"], rec["value"])
    rec["extended"] = [v for v in rec["values"] if v not in grid]
