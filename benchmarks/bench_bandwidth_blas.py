"""Task CPU of a bandwidth-study point with its BLAS on one thread (what a point runs on)
against BLAS on every core of the process.

Run: ``python benchmarks/bench_bandwidth_blas.py [--turbulence frozen-1] [--fraction 0.25]``
(writes ``benchmarks/results/bandwidth_blas.json``). One point per method of the built-in
study: the full bench, ``delta`` = 2 mm, latency 0, 8 screens, ``fraction`` of each method's
iteration budget (the steady state over its last half), the two ways alternated in one
process, the lower of two timings each. OpenBLAS's threads spin while they wait for work, so
a process that lets BLAS use every core spends CPU on them between the diagnostics' small
products; with two processes on two cores (``-j 2``) they take the other process's core.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from threadpoolctl import threadpool_limits

sys.path.insert(0, str(Path(__file__).parent))

from _timing import write_results  # noqa: E402

from dspgd.backend import default_workers  # noqa: E402
from dspgd.paper.bandwidth import simulate  # noqa: E402
from dspgd.paper.bandwidth.plan import load_plan  # noqa: E402


def _timed(fn) -> tuple[float, float]:
    cpu, wall = time.process_time(), time.perf_counter()
    fn()
    return time.process_time() - cpu, time.perf_counter() - wall


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--turbulence", default="frozen-1", choices=simulate.TURBULENCE)
    ap.add_argument("--fraction", type=float, default=0.25)
    args = ap.parse_args(argv)
    plan = load_plan()
    cores = default_workers()
    rows = []
    for method in plan.methods():
        its = max(8, int(plan.iterations(method) * args.fraction))
        gains = plan.gains_of(method, 1.0)

        def point(m=method, its=its, gains=gains):
            # the point's body without its one-thread BLAS context
            simulate.run_point.__wrapped__(plan.setup, args.turbulence, m, 2e-3, 0, gains, its,
                                its // 2, list(range(8)))  # fmt: skip

        point()  # warm: plans, compiled kernels, calibrations' caches
        best = {}
        for _ in range(2):
            for name, threads in (("all cores", cores), ("one thread", 1)):
                with threadpool_limits(limits=threads, user_api="blas"):
                    cpu, wall = _timed(point)
                b = best.setdefault(name, [cpu, wall])
                best[name] = [min(b[0], cpu), min(b[1], wall)]
        rows.append({
            "method": method, "iterations": its,
            "cpu_s_all_cores": best["all cores"][0], "cpu_s_one_thread": best["one thread"][0],
            "cpu_ratio": best["all cores"][0] / best["one thread"][0],
            "wall_s_all_cores": best["all cores"][1], "wall_s_one_thread": best["one thread"][1],
        })  # fmt: skip
    total = [sum(r[k] for r in rows) for k in ("cpu_s_all_cores", "cpu_s_one_thread")]
    rows.append({"method": "all", "iterations": 0, "cpu_s_all_cores": total[0],
                 "cpu_s_one_thread": total[1], "cpu_ratio": total[0] / total[1],
                 "wall_s_all_cores": sum(r["wall_s_all_cores"] for r in rows),
                 "wall_s_one_thread": sum(r["wall_s_one_thread"] for r in rows)})  # fmt: skip
    write_results("bandwidth_blas", rows)


if __name__ == "__main__":
    main()
