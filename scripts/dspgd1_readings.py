"""The three readings of DSPGD1 (soft decoupling) on the Fig. 10 setup, gains searched until
they diverge.

Run: ``python scripts/dspgd1_readings.py [--test-screens 12] [--iterations 100]
[--min-log2 0] [--modes 2-10 4-10]``.

Readings (``SoftDecoupledSPGD(weighting=...)``): ``variance`` (jr = rho_j^2, Table 1),
``rms`` (jr = rho_j), ``perturbation`` (jr = 1, da_j = +-tau rho_j / max rho). Controlled
modes Noll 2-10 (the paper's) and 4-10 (no tip/tilt, which the screens lack and the Strehl
metric cannot see). For each, gamma runs over powers of two from 1 until the tuning score
(mean seen metric over the iterations, 4 screens of seed 100) falls below the starting
metric or turns non-finite (divergence seen on the grid), tau = 0.1 rad. The best gamma is
then run on held-out screens (seed 1) and the mean true Strehl is reported at iterations
10/20/40/100, with the first iteration at which it reaches 0.50 (the paper's Fig. 10 level,
reached there in 30-40 iterations).
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from dspgd.control import SoftDecoupledSPGD, tune_gains
from dspgd.loop import run_loop
from dspgd.methods import System, build_plant
from dspgd.optics.turbulence import zernike_screens
from dspgd.optics.zernike import ZernikeBasis, noll_variances
from dspgd.plant.aberrations import StaticAberration

READINGS = ("variance", "rms", "perturbation")
MODES = {"2-10": (2, 9), "4-10": (4, 7)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--test-screens", type=int, default=12)
    ap.add_argument("--iterations", type=int, default=100)
    ap.add_argument("--min-log2", type=int, default=0)
    ap.add_argument("--max-log2", type=int, default=16)
    ap.add_argument("--modes", nargs="*", default=list(MODES))
    ap.add_argument("--readings", nargs="*", default=list(READINGS))
    args = ap.parse_args()
    base = System()
    tune, _ = zernike_screens(base.pupil, 6.0, batch=4, seed=100, target_rms=1.2)
    test, _ = zernike_screens(base.pupil, 6.0, batch=args.test_screens, seed=1, target_rms=1.2)
    print(
        "| reading | modes | gammas searched | diverged at | best gamma (score) "
        "| S(0) | S(10) | S(20) | S(40) | S(end) | first it. >= 0.50 | flagged |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|---|---|")
    for modes in args.modes:
        first, count = MODES[modes]
        for reading in args.readings:
            system = base.with_(modal_first=first, modal_modes=count)
            t0 = time.perf_counter()

            def make_plant(system=system):
                return build_plant("dspgd1", StaticAberration(tune), system, seed=100)

            pl = make_plant()
            modal = pl.mirror.modal_matrix(ZernikeBasis(system.pupil, count, first=first))
            var = noll_variances(count, first=first)

            def make_controller(g, t, modal=modal, var=var, reading=reading):
                return SoftDecoupledSPGD(modal, g, t, mode_variances=var, weighting=reading)

            gammas, scores, diverged_at = [], [], None
            for k in range(args.min_log2, args.max_log2 + 1):
                g = 2.0**k
                try:
                    res = tune_gains(
                        make_plant,
                        make_controller,
                        [g],
                        [0.1],
                        args.iterations,
                        seed=100,
                        score="mean",
                    )
                    sc = res.score
                    start = res.curves[0, 0, 0]
                except RuntimeError:
                    sc, start = np.nan, np.inf
                gammas.append(g)
                scores.append(sc)
                if not np.isfinite(sc) or sc < start:
                    diverged_at = g
                    break
            scores = np.array(scores)
            best = gammas[int(np.nanargmax(scores))]
            plant = build_plant("dspgd1", StaticAberration(test), system, seed=1)
            ctl = make_controller(best, 0.1)
            h = run_loop(plant, ctl, args.iterations, seed=1)
            s = h.strehl.mean(axis=0)
            reach = np.flatnonzero(s >= 0.5)
            first_it = int(reach[0]) if reach.size else "never"
            cols = " | ".join(f"{s[i]:.3f}" for i in (0, 10, 20, 40, args.iterations))
            # diverged_at None: no divergence up to 2^max_log2
            print(
                f"| {reading} | {modes} | {gammas[0]:g}..{gammas[-1]:g} | {diverged_at} | {best:g} "
                f"({np.nanmax(scores):.3f}) | {cols} | {first_it} | {int(h.diverged.sum())} |"
                f"  <!-- {time.perf_counter() - t0:.0f} s -->",
                flush=True,
            )


if __name__ == "__main__":
    main()
