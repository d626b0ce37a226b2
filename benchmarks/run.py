"""dspgd against HCIPy, OOPAO and plain numpy on the standard workloads, in one process.

Run: ``python benchmarks/run.py`` (``pip install -e ".[bench]"`` first for the peers; a peer
that is not installed is skipped with a printed line). ``--quick`` for a short smoke run.
Writes ``benchmarks/results/peers.json`` and ``peers.md`` (the table in the README).

Workloads (P = 128, D = 0.8 m, one Kolmogorov screen with D/r0 = 6, seed 1):

* SPGD-128: two-sided SPGD (Bernoulli +-tau, tau = 0.1, gamma = 64) on an N x N Gaussian
  mirror (coupling 0.15), N = 8, 16, 32; one iteration = two mirror shapes, two 2x padded
  PSFs and their Strehl ratios. B = 1.
* SPGD-128 batched: the same on 50 screens advanced together (peers that cannot batch loop
  over 5 screens: the per-realization rate of a loop does not depend on its length).
* DSPGD-PDI / DSPGD-SH: the paper's decoupled loops (``dspgd.methods``), N = 8, 16, 32.
* SH-32: one diffractive Shack-Hartmann reading, 32 x 32 lenslets, centroids included.
* FFT floor: the two 256 x 256 complex64 FFTs of one SPGD iteration alone, with the fastest
  FFT here (scipy.fft and pyfftw, 1 or 2 threads, the best kept).

Timing: after a warm-up, ``rounds`` rounds; in each round every implementation of a workload
runs one chunk in turn (interleaved), and the median over rounds of the time per iteration
is reported, with the ratio of dspgd's rate to each peer's. Checks: every implementation
starts from the same screen (initial Strehl reported; within 50 % of dspgd's; OOPAO samples
its PSF half a pixel off, see peers/oopao_impl.py) and its Strehl rises over the run.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import numpy as np
import scipy.fft

sys.path.insert(0, str(Path(__file__).parent))
# the fastest FFT dspgd has: FFTW when installed (opt-in in the package, where the default,
# scipy.fft, is bit-reproducible across processes; docs/benchmarks.md)
os.environ.setdefault("DSPGD_FFT_BACKEND", "auto")

from _timing import machine  # noqa: E402
from peers import dspgd_impl, hcipy_impl, numpy_impl, oopao_impl  # noqa: E402

from dspgd.optics.fourier import fft_backend  # noqa: E402
from dspgd.optics.pupil import Pupil  # noqa: E402
from dspgd.optics.turbulence import kolmogorov_screens  # noqa: E402

PEERS = {"dspgd": dspgd_impl, "numpy": numpy_impl, "hcipy": hcipy_impl, "oopao": oopao_impl}
GAMMA, TAU = 64.0, 0.1


def _interleaved(impls: dict, chunk: int, rounds: int, warmup: int) -> dict[str, float]:
    """Median seconds per call of each ``fn`` in ``impls``, interleaved over rounds."""
    for fn in impls.values():
        for _ in range(warmup):
            fn()
    times: dict[str, list[float]] = {k: [] for k in impls}
    for _ in range(rounds):
        for k, fn in impls.items():
            t0 = time.perf_counter()
            for _ in range(chunk):
                fn()
            times[k].append((time.perf_counter() - t0) / chunk)
    return {k: float(np.median(v)) for k, v in times.items()}


def fft_floor(rounds: int) -> dict[str, float]:
    """Seconds for the two 256 x 256 complex64 FFTs of one SPGD iteration, per library."""
    x = np.ones((2, 256, 256), np.complex64)
    fns = {f"scipy.fft {w} thread(s)": (lambda w=w: scipy.fft.fft2(x, workers=w)) for w in (1, 2)}
    try:
        import pyfftw
    except ImportError:
        print("pyfftw not installed: FFT floor from scipy.fft only")
    else:
        for w in (1, 2):
            a = pyfftw.empty_aligned((2, 256, 256), np.complex64)
            b = pyfftw.empty_aligned((2, 256, 256), np.complex64)
            plan = pyfftw.FFTW(a, b, axes=(-2, -1), threads=w, flags=("FFTW_MEASURE",))
            a[:] = 1
            fns[f"pyfftw {w} thread(s)"] = plan
    return _interleaved(fns, 20, rounds, 5)


def _available(names: list[str]) -> list[str]:
    out = []
    for name in names:
        if PEERS[name].AVAILABLE:
            out.append(name)
        else:
            print(f"{name} not installed: skipped (pip install -e '.[bench]')")
    return out


def spgd_workload(screens, n, names, rounds, chunk, label, loop_batch=5) -> list[dict]:
    loops, batch = {}, {}
    for name in names:
        s = screens if name in ("dspgd", "numpy") else screens[:loop_batch]
        batch[name] = len(s)
        loops[name] = PEERS[name].spgd(s, n, GAMMA, TAU, seed=0)
    start = {k: float(np.mean(lp.strehl())) for k, lp in loops.items()}
    t = _interleaved({k: lp.step for k, lp in loops.items()}, chunk, rounds, 3)
    end = {k: float(np.mean(lp.strehl())) for k, lp in loops.items()}
    rows = []
    for k in loops:
        rate = batch[k] / t[k]
        rows.append({
            "workload": label, "N": n, "implementation": k, "B": batch[k],
            "ms_per_iteration": t[k] * 1e3, "realization_iterations_per_s": rate,
            "strehl_start": start[k], "strehl_end": end[k],
            "start_matches": abs(start[k] - start["dspgd"]) <= 0.5 * start["dspgd"],
            "rises": end[k] > start[k],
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
            rows.append({
                "workload": method.upper(), "N": n, "implementation": "dspgd", "B": b,
                "ms_per_iteration": t * 1e3, "realization_iterations_per_s": b / t,
                "strehl_start": s0, "strehl_end": float(np.mean(lp.strehl())),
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


def markdown(res: dict) -> str:
    m = res["machine"]
    lines = [
        f"Measured {m['date']} on {m['processor']}, {m['cores']} cores, Python {m['python']}, "
        f"numpy {m['numpy']}, dspgd FFT backend {m['fft_backend']} "
        f"(`python benchmarks/run.py`).",
        "",
        "| workload | N | B | dspgd it/s | numpy | HCIPy | OOPAO | Strehl start -> end (dspgd) |",
        "|---|---|---|---|---|---|---|---|",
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
            f"{d['strehl_start']:.3f} -> {d['strehl_end']:.3f} |"
        )
    for r in res["dspgd_loops"]:
        lines.append(
            f"| {r['workload']} | {r['N']} | {r['B']} | {r['realization_iterations_per_s']:.0f} "
            f"| - | - | - | {r['strehl_start']:.3f} -> {r['strehl_end']:.3f} |"
        )
    sh = {r["implementation"]: r for r in res["sh"]}
    cells = [
        f"{sh[k]['readings_per_s']:.0f} ({sh[k]['dspgd_speedup']:.1f}x)" if k in sh else "-"
        for k in ("numpy", "hcipy", "oopao")
    ]
    lines.append(
        f"| SH-32 (readings/s) | 32 | 1 | {sh['dspgd']['readings_per_s']:.0f} | "
        + " | ".join(cells)
        + " | - |"
    )
    fl = res["fft_floor"]
    best = min(fl, key=fl.get)
    lines += [
        "",
        "Rates are realization-iterations per second; in brackets dspgd's rate over the "
        "peer's. (!) marks a failed start/rise check.",
        f"FFT floor (two 256 x 256 complex64 FFTs, one SPGD iteration): {fl[best] * 1e3:.3f} ms "
        f"({best}); " + ", ".join(f"{k} {v * 1e3:.3f} ms" for k, v in fl.items()) + ".",
    ]
    for r in res["spgd"]:
        if r["implementation"] == "dspgd" and r["B"] == 1:
            lines.append(
                f"SPGD-128 N = {r['N']}, B = 1: dspgd {r['ms_per_iteration']:.3f} ms per "
                f"iteration = {r['ms_per_iteration'] / (fl[best] * 1e3):.2f}x the FFT floor."
            )
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="one N, few rounds (smoke test)")
    ap.add_argument("--rounds", type=int, default=7)
    ap.add_argument("--out", default=str(Path(__file__).parent / "results"))
    args = ap.parse_args(argv)
    rounds = 2 if args.quick else args.rounds
    ns = (8,) if args.quick else (8, 16, 32)
    pupil = Pupil(128, 0.8)
    screens = kolmogorov_screens(pupil, 6.0, batch=50, seed=1).astype(np.float32)
    names = _available(["dspgd", "numpy", "hcipy", "oopao"])
    res = {"machine": machine() | {"date": time.strftime("%Y-%m-%d"), "fft_backend": fft_backend()}}
    res["fft_floor"] = fft_floor(rounds)
    res["spgd"] = []
    for n in ns:
        print(f"SPGD-128 N={n} B=1 ...", flush=True)
        res["spgd"] += spgd_workload(screens[:1], n, names, rounds, 5, "SPGD-128")
    for n in ns:
        print(f"SPGD-128 batched N={n} ...", flush=True)
        res["spgd"] += spgd_workload(
            screens, n, [k for k in names if k != "oopao"] if n > 8 else names,
            max(2, rounds // 2), 1, "SPGD-128 batched",
        )  # fmt: skip
    print("DSPGD-PDI / DSPGD-SH ...", flush=True)
    res["dspgd_loops"] = dspgd_loops(
        screens, [(m, n) for m in ("dspgd2-pdi", "dspgd2-sh") for n in ns], max(2, rounds // 2), 2
    )
    print("SH-32 ...", flush=True)
    res["sh"] = sh_workload(screens[0], names, rounds)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "peers.json").write_text(json.dumps(res, indent=2))
    md = markdown(res)
    (out / "peers.md").write_text(md)
    print(md)
    print(f"written {out / 'peers.json'} and {out / 'peers.md'}")


if __name__ == "__main__":
    main()
