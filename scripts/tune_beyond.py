"""Tune the default gains of the methods beyond the paper on the Fig. 11(b) setup.

Run: ``python scripts/tune_beyond.py [--realizations 4] [--seed 100] [--methods ...]``.
As scripts/tune_defaults.py: :func:`dspgd.control.tune_gains` on 4 screens of seed 100 (Noll
4-20 at 1.2 rad RMS, 8 x 8 mirror, default System), scored by the mean over iterations of
the metric the controller sees. The SPGD variants search gamma at tau = 0.1 with their other
coefficients at the defaults; the modal method searches (gain, bias). Prints a Markdown table.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from dspgd.control import tune_gains
from dspgd.methods import DEFAULT_GAINS, System, build, build_controller
from dspgd.optics.turbulence import zernike_screens
from dspgd.plant.aberrations import StaticAberration

G = (4, 8, 16, 32, 64, 128, 256, 512)
A = (0.005, 0.01, 0.02, 0.04, 0.08, 0.16)
GRIDS = {
    "momentum-spgd": (G, (0.1,), 100, ("gamma", "tau")),
    "adam-spgd": (A, (0.1,), 100, ("gamma", "tau")),
    "nadam-spgd": (A, (0.1,), 100, ("gamma", "tau")),
    "coolmomentum-spgd": (G, (0.1,), 100, ("gamma", "tau")),
    "modal-sensorless": ((0.25, 0.5, 1.0), (0.25, 0.5, 1.0), 10, ("gain", "bias")),
}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--realizations", type=int, default=4)
    ap.add_argument("--seed", type=int, default=100)
    ap.add_argument("--methods", nargs="*", default=list(GRIDS))
    args = ap.parse_args()
    system = System()
    screens, _ = zernike_screens(
        system.pupil, 6.0, batch=args.realizations, seed=args.seed, target_rms=1.2
    )
    print("| method | grid (first) | grid (second) | iterations | best | score | scores |")
    print("|---|---|---|---|---|---|---|")
    for method in args.methods:
        firsts, seconds, its, (n1, n2) = GRIDS[method]

        def make_plant(method=method):
            return build(method, StaticAberration(screens), system, seed=args.seed)[0]

        pl = make_plant()

        def make_controller(a, b, method=method, pl=pl, n1=n1, n2=n2):
            return build_controller(method, pl, system, **{n1: a, n2: b})

        t0 = time.perf_counter()
        res = tune_gains(
            make_plant, make_controller, firsts, seconds, its, seed=args.seed, score="mean"
        )
        scores = np.array2string(res.scores.T, precision=3, separator=" ").replace("\n", "")
        print(
            f"| {method} | {n1} {list(firsts)} | {n2} {list(seconds)} | {its} | "
            f"{n1} {res.gamma:g}, {n2} {res.tau:g} | {res.score:.3f} | {scores} |"
            f"  <!-- {time.perf_counter() - t0:.0f} s; default "
            f"{DEFAULT_GAINS[method][n1]:g}, {DEFAULT_GAINS[method][n2]:g} -->",
            flush=True,
        )


if __name__ == "__main__":
    main()
