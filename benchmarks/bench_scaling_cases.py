"""Cost of one realization-iteration of the scaling study's cases (docs/scaling.md, "Cost").

Run: ``python benchmarks/bench_scaling_cases.py [CASE ...] [--screens 10] [--iterations 5]``
(default: the cases of the table in docs/scaling.md). For each case of the built-in study
(``dspgd.paper.scaling.load_plan()``) it builds the plant and controller of one task
(``--screens`` screens as one batch, the study's chunk) on one BLAS thread, and times the
plant's first ``evaluate`` (which builds the fitting limit: the mirror's least-squares
projector), then ``controller.step`` and ``plant.evaluate`` apart, per realization. Writes
``benchmarks/results/scaling_cases.json``.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))

from _timing import write_results  # noqa: E402

CASES = [
    "mirror-spgd-N32",
    "mirror-spgd-N64",
    "mirror-adam-spgd-N32",
    "mirror-dspgd2-pdi-N32",
    "mirror-dspgd2-pdi-N64",
    "mirror-dspgd2-sh-N32",
    "mirror-dspgd2-sh-N64",
    "mirror-dspgd4-N32",
    "mirror-dspgd4-N64",
    "modes-spgd-M33",
    "modes-sspgd-M33",
    "modes-modal-sensorless-M33",
]


def measure(key: str, screens: int, iterations: int) -> dict:
    from dspgd.config.build import aberration_from, system_from
    from dspgd.methods import build
    from dspgd.optics.fourier import single_thread_blas
    from dspgd.paper import scaling
    from dspgd.random import BatchRNG

    plan = scaling.load_plan()
    case = next(c for c in plan.cases if c.key == key)
    cfg = scaling.case_sweep(plan.base, plan.settings, case, {}).points[0].config
    reals = range(screens)
    with single_thread_blas():
        system = system_from(cfg)
        t0 = time.perf_counter()
        plant, ctl = build(case.method, aberration_from(cfg, system, reals), system, seed=1,
                           realizations=reals)  # fmt: skip
        built = time.perf_counter() - t0
        ctl.start(plant, BatchRNG(0, reals))
        t0 = time.perf_counter()
        plant.evaluate(ctl.commands)
        first = time.perf_counter() - t0
        for _ in range(2):
            ctl.step(plant)
        t0 = time.perf_counter()
        for _ in range(iterations):
            ctl.step(plant)
        step = (time.perf_counter() - t0) / iterations / screens
        t0 = time.perf_counter()
        for _ in range(iterations):
            plant.evaluate(ctl.commands)
        evaluate = (time.perf_counter() - t0) / iterations / screens
    return {
        "case": key,
        "every": case.every,
        "budget": case.iterations,
        "build_s": round(built, 2),
        "first_evaluate_s": round(first, 2),
        "step_ms": round(step * 1e3, 2),
        "evaluate_ms": round(evaluate * 1e3, 2),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("cases", nargs="*", default=CASES)
    ap.add_argument("--screens", type=int, default=10)
    ap.add_argument("--iterations", type=int, default=5)
    a = ap.parse_args()
    rows = []
    for key in a.cases:
        r = measure(key, a.screens, a.iterations)
        rows.append(r)
        print(
            f"{key:28s} budget {r['budget']:6d} (every {r['every']:2d}):"
            f" build {r['build_s']:6.2f} s,"
            f" first evaluate {r['first_evaluate_s']:7.2f} s, step {r['step_ms']:6.2f} ms,"
            f" evaluate {r['evaluate_ms']:5.2f} ms per realization",
            flush=True,
        )
    write_results("scaling_cases", rows)


if __name__ == "__main__":
    main()
