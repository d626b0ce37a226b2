"""One ``dspgd run`` of a fig11b-like config with the diagnostics every iteration and every k.

Run: ``python benchmarks/bench_diagnostics_every.py [--screens 8] [--iterations 40]
[--every 10] [--rounds 3]``. The built-in fig11b (DSPGD1, DSPGD2-PDI, DSPGD2-SH, DSPGD4 and
the WFC baseline on turbulence screens) with ``[diagnostics] every = 1`` and ``= k``, each a
fresh ``python -m dspgd run`` process, interleaved round by round (k = 1 first in rounds 0,
2, ..., second in the others). Reports the wall time and the CPU time (user + system, of the child
process) of each run and their medians, and checks that the metric the controllers saw, the
frames, the final commands (where the results hold them) and the divergence flags are
bit-identical in both results. Writes ``benchmarks/results/diagnostics_every.json``.
"""

from __future__ import annotations

import argparse
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).parent))

from _timing import write_results  # noqa: E402


def _config(every: int, screens: int, iterations: int) -> str:
    from dspgd.paper.registry import builtin_path

    text = builtin_path("fig11b").read_text()
    text = text.replace('name = "fig11b"', f'name = "fig11b_every{every}"')
    text = text.replace("realizations = 50", f"realizations = {screens}")
    text = text.replace("iterations = 100", f"iterations = {iterations}")
    return text + f"\n[diagnostics]\nevery = {every}\n"


def _run(config: Path, out: Path) -> tuple[float, float]:
    """Wall and CPU time (s) of one ``dspgd run`` in a fresh process."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    cmd = [sys.executable, "-m", "dspgd", "run", str(config), "-o", str(out), "-q",
           "--no-progress"]  # fmt: skip
    subprocess.run(cmd, check=True)
    wall = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    return wall, cpu


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--screens", type=int, default=8)
    p.add_argument("--iterations", type=int, default=40)
    p.add_argument("--every", type=int, default=10)
    p.add_argument("--rounds", type=int, default=3)
    args = p.parse_args()
    import xarray as xr

    ks = (1, args.every)
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        times: dict[int, list[tuple[float, float]]] = {k: [] for k in ks}
        for r in range(args.rounds):
            for k in ks if r % 2 == 0 else ks[::-1]:
                cfg = tmp / f"every{k}.toml"
                cfg.write_text(_config(k, args.screens, args.iterations))
                out = tmp / f"out{r}-{k}"
                times[k].append(_run(cfg, out))
                print(f"round {r}: every = {k}: wall {times[k][-1][0]:.1f} s, "
                      f"CPU {times[k][-1][1]:.1f} s", flush=True)  # fmt: skip
        a = xr.open_dataset(tmp / "out0-1/fig11b_every1.nc").load()
        b = xr.open_dataset(tmp / f"out0-{args.every}/fig11b_every{args.every}.nc").load()
        same = all(  # metric is NaN at iteration 0 (nothing seen yet)
            np.array_equal(a[q].values, b[q].values, equal_nan=True)
            for q in ("metric", "frames", "final_commands", "diverged")
            if q in a
        )
    rows = []
    for k in ks:
        wall = [w for w, _ in times[k]]
        cpu = [c for _, c in times[k]]
        rows.append({
            "every": k, "screens": args.screens, "iterations": args.iterations,
            "wall_median_s": float(np.median(wall)), "cpu_median_s": float(np.median(cpu)),
            "wall_s": [round(w, 2) for w in wall], "cpu_s": [round(c, 2) for c in cpu],
            "seen_and_commands_bit_identical": same,
        })  # fmt: skip
    write_results("diagnostics_every", rows)
    w1, wk = rows[0]["wall_median_s"], rows[1]["wall_median_s"]
    c1, ck = rows[0]["cpu_median_s"], rows[1]["cpu_median_s"]
    print(f"every = {args.every} against every = 1: wall {wk / w1:.2f}x, CPU {ck / c1:.2f}x; "
          f"metric, frames, final commands, flags bit-identical: {same}")  # fmt: skip


if __name__ == "__main__":
    main()
