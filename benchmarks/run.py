"""dspgd against HCIPy, OOPAO and plain numpy on the standard workloads, in one process.

Run: ``python benchmarks/run.py`` (``pip install -e ".[peers]"`` first for the peers; a peer
that is not installed is skipped with a printed line). ``--quick`` for a short smoke run.
Writes ``benchmarks/results/peers.json`` and ``peers.md`` (the table in the README).
``--check`` then compares the run's ratios (dspgd over each peer, FFT floor over dspgd; never
absolute times) with the committed ``benchmarks/baseline.json`` and exits 1 when one has
dropped by more than 30 % (``--save-baseline`` writes that file from the run). Not part of the
test suite: the machines are shared and noisy.

Workloads (P = 128, D = 0.8 m, one Kolmogorov screen with D/r0 = 6, seed 1):

* SPGD-128: two-sided SPGD (Bernoulli +-tau, tau = 0.1, gamma = 64) on an N x N Gaussian
  mirror (coupling 0.15), N = 8, 16, 32; one iteration = two mirror shapes, two 2x padded
  PSFs and their Strehl ratios. B = 1.
* SPGD-128 batched: the same on 50 screens advanced together (peers that cannot batch loop
  over 5 screens: the per-realization rate of a loop does not depend on its length).
* DSPGD-PDI / DSPGD-SH: the paper's decoupled loops (``dspgd.methods``), N = 8, 16, 32.
* SH-32: one diffractive Shack-Hartmann reading, 32 x 32 lenslets, centroids included.
* FFT floor: the two 256 x 256 complex64 FFTs of one SPGD iteration alone, with the fastest
  FFT here (scipy.fft and pyfftw, 1 or 2 threads, the best kept). dspgd's SPGD-128 is
  also timed interleaved with the fastest one-thread floor alone (no peer between them):
  at B = 1 against that floor, and at B = 50 as a fraction of the two-core floor rate (two
  cores, each at the one-thread floor: ``2 / floor`` realization-iterations per second).
* bench frame: the software overhead per frame of a bench loop on replay frames (SPGD and
  DSPGD2-SH, benchmarks/bench_realtime.py), the compiled kernels against the numpy path.

Timing: after a warm-up, ``rounds`` rounds; in each round every implementation of a workload
runs one chunk in turn (interleaved), each after one untimed call of its own, and the median
over rounds of the time per iteration is reported, with the ratio of dspgd's rate to each
peer's. Checks: every implementation
starts from the same screen (initial Strehl reported; within 50 % of dspgd's; OOPAO samples
its PSF half a pixel off, see peers/oopao_impl.py) and its Strehl rises over the run.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import sys
import time
import tracemalloc
from pathlib import Path

import numpy as np
import scipy.fft

sys.path.insert(0, str(Path(__file__).parent))
# the package default (FFTW, heuristic plans; docs/benchmarks.md)
os.environ.setdefault("DSPGD_FFT_BACKEND", "auto")

from _timing import machine  # noqa: E402
from peers import dspgd_impl, hcipy_impl, numpy_impl, oopao_impl  # noqa: E402

from dspgd.optics.fourier import fft_backend  # noqa: E402
from dspgd.optics.pupil import Pupil  # noqa: E402
from dspgd.optics.turbulence import kolmogorov_screens  # noqa: E402

BASELINE = Path(__file__).parent / "baseline.json"
#: --check fails when a ratio falls below this fraction of the baseline's
CHECK_FLOOR = 0.7

PEERS = {"dspgd": dspgd_impl, "numpy": numpy_impl, "hcipy": hcipy_impl, "oopao": oopao_impl}
GAMMA, TAU = 64.0, 0.1


def _interleaved(impls: dict, chunk: int, rounds: int, warmup: int) -> dict[str, float]:
    """Median seconds per call of each ``fn`` in ``impls``, interleaved over rounds.

    Each timed chunk follows one untimed call of the same ``fn``: the first call after
    another implementation's chunk (or after any pause) runs cold, 20-25 % slower at B = 1
    (docs/benchmarks.md), whichever implementation it is, and the chunk measures the
    steady state that a long run of that implementation has."""
    for fn in impls.values():
        for _ in range(warmup):
            fn()
    times: dict[str, list[float]] = {k: [] for k in impls}
    for _ in range(rounds):
        for k, fn in impls.items():
            fn()  # the lead call, untimed
            t0 = time.perf_counter()
            for _ in range(chunk):
                fn()
            times[k].append((time.perf_counter() - t0) / chunk)
    return {k: float(np.median(v)) for k, v in times.items()}


def peak_array_mb(fn, calls: int = 2) -> float:
    """Peak memory of the arrays ``fn()`` allocates (tracemalloc, which numpy reports to), MB."""
    tracemalloc.start()
    try:
        for _ in range(calls):
            fn()
        return tracemalloc.get_traced_memory()[1] / 2**20
    finally:
        tracemalloc.stop()


def peak_rss_mb() -> float:
    """Peak resident memory of this process so far, MB (Linux: ru_maxrss in kB)."""
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def fft_floor(rounds: int) -> dict[str, float]:
    """Seconds for the two 256 x 256 complex64 FFTs of one SPGD iteration, per library."""
    x = np.ones((2, 256, 256), np.complex64)
    fns = {f"scipy.fft {w} thread(s)": (lambda w=w: scipy.fft.fft2(x, workers=w)) for w in (1, 2)}
    try:
        import pyfftw  # noqa: F401 - only whether it is installed
    except ImportError:
        print("pyfftw not installed: FFT floor from scipy.fft only")
    else:
        for w in (1, 2):
            fns[f"pyfftw {w} thread(s)"] = fastest_fftw_plan(w)
    return _interleaved(fns, 20, rounds, 5)


def fastest_fftw_plan(threads: int, tries: int = 4):
    """The fastest of ``tries`` FFTW_MEASURE plans of the floor's transform, each planned
    afresh (wisdom forgotten): on a shared machine one measurement often settles on a plan
    1.5x slower than the best (0.40 against 0.61-0.69 ms on one thread, 2026-12-21)."""
    import pyfftw

    best, best_t = None, np.inf
    for _ in range(tries):
        pyfftw.forget_wisdom()
        a = pyfftw.empty_aligned((2, 256, 256), np.complex64)
        b = pyfftw.empty_aligned((2, 256, 256), np.complex64)
        plan = pyfftw.FFTW(a, b, axes=(-2, -1), threads=threads, flags=("FFTW_MEASURE",))
        a[:] = 1
        t = min(_interleaved({"plan": plan}, 20, 3, 5)["plan"] for _ in range(2))
        if t < best_t:
            best, best_t = plan, t
    pyfftw.forget_wisdom()
    return best


def one_thread_floor_fn():
    """The fastest one-thread floor transform (:func:`fastest_fftw_plan`) as a callable."""
    try:
        import pyfftw  # noqa: F401
    except ImportError:
        x = np.ones((2, 256, 256), np.complex64)
        return lambda: scipy.fft.fft2(x, workers=1)
    return fastest_fftw_plan(1)


def floor_rounds(screens, ns, rounds: int) -> list[dict]:
    """dspgd's SPGD-128 against the one-thread FFT floor, interleaved round by round with
    nothing else (no peer's chunk between them, whose memory traffic the lead call of
    :func:`_interleaved` absorbs only in part), so that the ratio to the floor is taken in
    the same conditions for both. B = 1
    (``ms_per_iteration``) and B = ``len(screens)`` (realization rate over the two-core
    floor rate ``2 / floor``)."""
    plan = one_thread_floor_fn()

    def floor() -> None:  # 20 transforms a chunk, as in fft_floor: the floor runs warm
        for _ in range(20):
            plan()

    rows = []
    for n in ns:
        for b, chunk in ((1, 5), (len(screens), 1)):
            loop = dspgd_impl.spgd(screens[:b], n, GAMMA, TAU, seed=0)
            step = (
                loop.step if chunk == 1 else (lambda s=loop.step, c=chunk: [s() for _ in range(c)])
            )
            t = _interleaved({"dspgd": step, "floor": floor}, 1, rounds, 2)
            rows.append({"N": n, "B": b, "ms_per_iteration": t["dspgd"] / chunk * 1e3,
                         "floor_ms": t["floor"] / 20 * 1e3})  # fmt: skip
    return rows


def _available(names: list[str]) -> list[str]:
    out = []
    for name in names:
        if PEERS[name].AVAILABLE:
            out.append(name)
        else:
            print(f"{name} not installed: skipped (pip install -e '.[bench]')")
    return out


def spgd_workload(screens, n, names, rounds, chunk, label, loop_batch=5, apart=()) -> list[dict]:
    """SPGD loops of every implementation in ``names`` on the same screens, interleaved round
    by round; those in ``apart`` are timed after the others, on their own (see the batched
    workload in ``main``)."""
    loops, batch = {}, {}
    for name in names:
        s = screens if name in ("dspgd", "numpy") else screens[:loop_batch]
        batch[name] = len(s)
        loops[name] = PEERS[name].spgd(s, n, GAMMA, TAU, seed=0)
    start = {k: float(np.mean(lp.strehl())) for k, lp in loops.items()}
    t = _interleaved({k: lp.step for k, lp in loops.items() if k not in apart}, chunk, rounds, 3)
    for k in apart:
        if k in loops:
            t |= _interleaved({k: loops[k].step}, chunk, rounds, 3)
    end = {k: float(np.mean(lp.strehl())) for k, lp in loops.items()}
    mem = peak_array_mb(loops["dspgd"].step)
    rows = []
    for k in loops:
        rate = batch[k] / t[k]
        rows.append({
            "workload": label, "N": n, "implementation": k, "B": batch[k],
            "ms_per_iteration": t[k] * 1e3, "realization_iterations_per_s": rate,
            "strehl_start": start[k], "strehl_end": end[k],
            "start_matches": abs(start[k] - start["dspgd"]) <= 0.5 * start["dspgd"],
            "rises": end[k] > start[k],
            "dspgd_peak_array_mb": mem if k == "dspgd" else None,
        })  # fmt: skip
    ref = rows[0]["realization_iterations_per_s"]
    for r in rows:
        r["dspgd_speedup"] = ref / r["realization_iterations_per_s"]
    return rows


def dspgd_loops(screens, names_n, rounds, chunk) -> list[dict]:
    rows = []
    for method, n in names_n:
        for b in (1, len(screens)):
            lp = dspgd_impl.dspgd(method, screens[:b], n)
            s0 = float(np.mean(lp.strehl()))
            t = _interleaved({"dspgd": lp.step}, chunk, rounds, 3)["dspgd"]
            s1 = float(np.mean(lp.strehl()))
            mem = peak_array_mb(lp.step)  # after the end value: it runs two more iterations
            rows.append({
                "workload": method.upper(), "N": n, "implementation": "dspgd", "B": b,
                "ms_per_iteration": t * 1e3, "realization_iterations_per_s": b / t,
                "dspgd_peak_array_mb": mem,
                "strehl_start": s0, "strehl_end": s1,
            })  # fmt: skip
    return rows


def sh_workload(screen, names, rounds) -> list[dict]:
    reads = {k: PEERS[k].shack_hartmann(screen) for k in names}
    t = _interleaved(reads, 10, rounds, 3)
    return [
        {"workload": "SH-32", "implementation": k, "ms_per_reading": t[k] * 1e3,
         "readings_per_s": 1 / t[k], "dspgd_speedup": t[k] / t["dspgd"]}
        for k in names
    ]  # fmt: skip


def bench_frames(ns, rounds: int) -> list[dict]:
    """Software overhead per frame of a bench loop on replay frames (the ``bench`` path of
    benchmarks/bench_realtime.py: BenchPlant with a background, a saturation level and the
    frozen-frame check), the compiled kernels against the numpy path, interleaved in one
    process (``dspgd._jit.ENABLED`` switched around each call)."""
    import bench_realtime as br

    from dspgd import _jit

    if not _jit.ENABLED:
        print("bench frames: numba not in use, skipped")
        return []
    rows = []
    for method in ("spgd", "dspgd2-sh"):
        for n in ns:
            impls = {}
            for label, enabled in (("compiled", True), ("numpy", False)):
                _jit.ENABLED = enabled
                plant = br.bench_plant(method, n, np.random.default_rng(n))
                ctrl = br.bench_methods.build(method, plant, {})
                ctrl.start(plant, 0)

                def step(ctrl=ctrl, plant=plant, enabled=enabled):
                    _jit.ENABLED = enabled
                    ctrl.step(plant)

                impls[label] = step
            try:
                t = _interleaved(impls, 50, rounds, 20)
            finally:
                _jit.ENABLED = True
            rows.append(
                {
                    "workload": "bench frame", "method": method, "N": n,
                    "us_per_frame": {k: v / 2 * 1e6 for k, v in t.items()},
                    "speedup": t["numpy"] / t["compiled"],
                }
            )  # fmt: skip
    return rows


def markdown(res: dict) -> str:
    m = res["machine"]
    lines = [
        f"Measured {m['date']} on {m['processor']}, {m['cores']} cores, Python {m['python']}, "
        f"numpy {m['numpy']}, dspgd FFT backend {m['fft_backend']} "
        f"(`python benchmarks/run.py`).",
        "",
        "| workload | N | B | dspgd it/s | numpy | HCIPy | OOPAO | Strehl start -> end (dspgd) "
        "| dspgd MB |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    spgd = [r for r in res["spgd"]]
    keys = sorted({(r["workload"], r["N"]) for r in spgd}, key=lambda k: (k[0], k[1]))
    for wl, n in keys:
        rs = {r["implementation"]: r for r in spgd if r["workload"] == wl and r["N"] == n}
        d = rs["dspgd"]

        def cell(k, rs=rs):
            if k not in rs:
                return "-"
            r = rs[k]
            flag = "" if r["start_matches"] and r["rises"] else " (!)"
            return f"{r['realization_iterations_per_s']:.0f} ({r['dspgd_speedup']:.1f}x){flag}"

        lines.append(
            f"| {wl} | {n} | {d['B']} | {d['realization_iterations_per_s']:.0f} | "
            f"{cell('numpy')} | {cell('hcipy')} | {cell('oopao')} | "
            f"{d['strehl_start']:.3f} -> {d['strehl_end']:.3f} | {d['dspgd_peak_array_mb']:.0f} |"
        )
    for r in res["dspgd_loops"]:
        lines.append(
            f"| {r['workload']} | {r['N']} | {r['B']} | {r['realization_iterations_per_s']:.0f} "
            f"| - | - | - | {r['strehl_start']:.3f} -> {r['strehl_end']:.3f} "
            f"| {r['dspgd_peak_array_mb']:.0f} |"
        )
    sh = {r["implementation"]: r for r in res["sh"]}
    cells = [
        f"{sh[k]['readings_per_s']:.0f} ({sh[k]['dspgd_speedup']:.1f}x)" if k in sh else "-"
        for k in ("numpy", "hcipy", "oopao")
    ]
    lines.append(
        f"| SH-32 (readings/s) | 32 | 1 | {sh['dspgd']['readings_per_s']:.0f} | "
        + " | ".join(cells)
        + " | - | - |"
    )
    fl = res["fft_floor"]
    best = min(fl, key=fl.get)
    lines += [
        "",
        "Rates are realization-iterations per second; in brackets dspgd's rate over the "
        "peer's. (!) marks a failed start/rise check. dspgd MB: peak memory of the arrays "
        f"one dspgd iteration allocates (tracemalloc); peak resident memory of the whole "
        f"benchmark process, all peers included: {res['peak_rss_mb']:.0f} MB. "
        f"Load average at the start / end: {res['load'][0]} / {res['load'][1]}.",
        f"FFT floor (two 256 x 256 complex64 FFTs, one SPGD iteration): {fl[best] * 1e3:.3f} ms "
        f"({best}); " + ", ".join(f"{k} {v * 1e3:.3f} ms" for k, v in fl.items()) + ".",
    ]
    for r in res.get("floor_rounds", []):
        ratio = r["ms_per_iteration"] / r["floor_ms"]
        if r["B"] == 1:
            lines.append(
                f"SPGD-128 N = {r['N']}, B = 1, interleaved with the one-thread FFT floor "
                f"alone: {r['ms_per_iteration']:.3f} ms per iteration = {ratio:.2f}x the floor "
                f"({r['floor_ms']:.3f} ms)."
            )
        else:
            lines.append(
                f"SPGD-128 batched N = {r['N']}, B = {r['B']}, interleaved with the floor "
                f"alone: {r['B'] / r['ms_per_iteration'] * 1e3:.0f} realization-iterations per "
                f"s = {r['floor_ms'] / r['ms_per_iteration'] * r['B'] / 2:.0%} of the "
                f"two-core floor rate ({2e3 / r['floor_ms']:.0f} per s: two cores, each at "
                "the one-thread floor)."
            )
    for r in res.get("bench_frames", []):
        us = r["us_per_frame"]
        lines.append(
            f"Bench frame, {r['method']} N = {r['N']} (replay frames): {us['compiled']:.1f} us "
            f"compiled, {us['numpy']:.1f} us numpy ({r['speedup']:.1f}x)."
        )
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="one N, few rounds (smoke test)")
    ap.add_argument("--rounds", type=int, default=7)
    ap.add_argument("--out", default=str(Path(__file__).parent / "results"))
    ap.add_argument(
        "--check",
        action="store_true",
        help=f"compare the ratios with {BASELINE.name}; exit 1 on a drop > 30 %%",
    )
    ap.add_argument("--save-baseline", action="store_true", help=f"write {BASELINE.name}")
    args = ap.parse_args(argv)
    rounds = 2 if args.quick else args.rounds
    ns = (8,) if args.quick else (8, 16, 32)
    pupil = Pupil(128, 0.8)
    screens = kolmogorov_screens(pupil, 6.0, batch=50, seed=1).astype(np.float32)
    names = _available(["dspgd", "numpy", "hcipy", "oopao"])
    res = {"machine": machine() | {"date": time.strftime("%Y-%m-%d"), "fft_backend": fft_backend()}}
    load0 = " ".join(f"{x:.1f}" for x in os.getloadavg())
    res["fft_floor"] = fft_floor(rounds)
    res["spgd"] = []
    for n in ns:
        print(f"SPGD-128 N={n} B=1 ...", flush=True)
        res["spgd"] += spgd_workload(screens[:1], n, names, rounds, 5, "SPGD-128")
    for n in ns:
        print(f"SPGD-128 batched N={n} ...", flush=True)
        # OOPAO's loop slows the dspgd rounds interleaved with it: the batched N = 8 rate
        # of dspgd was 518-658 screen-it/s with OOPAO's rounds between its own and 956-979
        # without (HCIPy's: 938), measured in one process (docs/benchmarks.md); so OOPAO's
        # rounds run after the others'
        res["spgd"] += spgd_workload(
            screens, n, [k for k in names if k != "oopao"] if n > 8 else names,
            max(2, rounds // 2), 1, "SPGD-128 batched", apart=("oopao",),
        )  # fmt: skip
    print("DSPGD-PDI / DSPGD-SH ...", flush=True)
    res["dspgd_loops"] = dspgd_loops(
        screens, [(m, n) for m in ("dspgd2-pdi", "dspgd2-sh") for n in ns], max(2, rounds // 2), 2
    )
    print("SPGD-128 against the FFT floor ...", flush=True)
    res["floor_rounds"] = floor_rounds(screens, ns, rounds)
    print("SH-32 ...", flush=True)
    res["sh"] = sh_workload(screens[0], names, rounds)
    print("bench frames ...", flush=True)
    res["bench_frames"] = bench_frames(ns, rounds)
    res["peak_rss_mb"] = peak_rss_mb()
    res["load"] = [load0, " ".join(f"{x:.1f}" for x in os.getloadavg())]
    res["ratios"] = ratios(res)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "peers.json").write_text(json.dumps(res, indent=2))
    md = markdown(res)
    (out / "peers.md").write_text(md)
    print(md)
    print(f"written {out / 'peers.json'} and {out / 'peers.md'}")
    if args.save_baseline:
        BASELINE.write_text(json.dumps(res, indent=2))
        print(f"written {BASELINE}")
    if args.check:
        base = json.loads(BASELINE.read_text())
        failures = check(res["ratios"], base["ratios"])
        for line in failures:
            print(line)
        then = base["machine"].get("cpu", "a CPU it does not name")
        if failures and then != res["machine"]["cpu"]:
            print(
                f"--check: the baseline was measured on {then}, "
                f"this run on {res['machine']['cpu']}: the ratios to the peers depend on the CPU "
                "(their BLAS and FFT kernels), so a drop may be the machine's, not dspgd's; "
                "run --save-baseline on this kind of machine to guard dspgd here"
            )
        print(f"--check: {len(failures)} ratio(s) dropped by more than 30 % against {BASELINE}")
        if failures:
            sys.exit(1)


def ratios(res: dict) -> dict[str, float]:
    """The run's machine-independent numbers: dspgd's rate over each peer's, per workload,
    and the FFT floor's time over dspgd's time per iteration (higher is better for all)."""
    out = {}
    for r in res["spgd"]:
        if r["implementation"] != "dspgd":
            out[f"{r['workload']} N={r['N']} vs {r['implementation']}"] = r["dspgd_speedup"]
    for r in res["sh"]:
        if r["implementation"] != "dspgd":
            out[f"SH-32 vs {r['implementation']}"] = r["dspgd_speedup"]
    for r in res.get("bench_frames", []):
        out[f"bench frame {r['method']} N={r['N']}: numpy / compiled"] = r["speedup"]
    for r in res.get("floor_rounds", []):
        if r["B"] == 1:
            out[f"one-thread FFT floor / SPGD-128 N={r['N']}"] = (
                r["floor_ms"] / r["ms_per_iteration"]
            )
        else:
            out[f"SPGD-128 batched N={r['N']} / two-core FFT floor rate"] = (
                r["floor_ms"] / r["ms_per_iteration"] * r["B"] / 2
            )
    return out


def check(new: dict[str, float], base: dict[str, float]) -> list[str]:
    """Lines naming every ratio of ``base`` that ``new`` has below 70 % of its value."""
    return [
        f"{k}: {new[k]:.2f} against {v:.2f} in the baseline ({new[k] / v - 1:+.0%})"
        for k, v in base.items()
        if k in new and new[k] < CHECK_FLOOR * v
    ]


if __name__ == "__main__":
    main()
