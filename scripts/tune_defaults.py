"""Re-derive the default gains of dspgd.methods on the paper's static setup.

Run: ``python scripts/tune_defaults.py [--realizations 4] [--seed 100] [--methods ...]``.
For each method the gain gamma is searched on a grid of powers of two at a fixed perturbation
tau = 0.1 rad (the step scales as gamma tau^2; a small tau keeps the two-sided difference in
its linear range) with :func:`dspgd.control.tune_gains`, scored by the mean over iterations of
the global metric the controller sees (rewards fast convergence); the other gains stay at
their defaults. Prints a Markdown table (the one in docs/methods.md).
"""

from __future__ import annotations

import argparse
import time

from dspgd.control import tune_gains
from dspgd.methods import DEFAULT_GAINS, System, build, build_controller
from dspgd.optics.turbulence import zernike_screens
from dspgd.plant.aberrations import StaticAberration

G = (1, 2, 4, 8, 16, 32, 64, 128, 256)
GRIDS = {
    "spgd": (G, (0.1,), 200),
    "sspgd": (G, (0.1,), 100),
    "dspgd1": (G, (0.1,), 100),
    "dspgd2-pdi": (G, (0.1,), 40),
    "dspgd2-sh": (G, (0.1,), 40),
    "dspgd3": (G, (0.1,), 40),
    "dspgd4": (G, (0.1,), 40),
    "m-dspgd1": (G, (0.1,), 40),
    "m-dspgd2": (G, (0.1,), 100),
}
#: which two gains the grid's (gamma, tau) map to
NAMES = {"m-dspgd2": ("gamma1", "tau1")}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--realizations", type=int, default=4)
    ap.add_argument("--seed", type=int, default=100)
    ap.add_argument("--methods", nargs="*", default=list(GRIDS))
    args = ap.parse_args()
    base = System()
    screens, _ = zernike_screens(
        base.pupil, 6.0, batch=args.realizations, seed=args.seed, target_rms=1.2
    )
    print(
        "| method | grid gamma | grid tau | iterations | best gamma | best tau | score | default |"
    )
    print("|---|---|---|---|---|---|---|---|")
    for method in args.methods:
        gammas, taus, its = GRIDS[method]
        system = base.with_(n_actuators=16, channels=8) if method[:2] == "m-" else base
        gname, tname = NAMES.get(method, ("gamma", "tau"))

        def make_plant(method=method, system=system):
            return build(method, StaticAberration(screens), system, seed=args.seed)[0]

        dm_plant = make_plant()

        def make_controller(g, t, method=method, pl=dm_plant, system=system, gn=gname, tn=tname):
            return build_controller(method, pl, system, **{gn: g, tn: t})

        t0 = time.perf_counter()
        res = tune_gains(
            make_plant, make_controller, gammas, taus, its, seed=args.seed, score="mean"
        )
        d = DEFAULT_GAINS[method]
        print(
            f"| {method} | {list(gammas)} | {list(taus)} | {its} | {res.gamma:g} | "
            f"{res.tau:g} | {res.score:.3f} | {d[gname]:g}, {d[tname]:g} |"
            f"  <!-- {time.perf_counter() - t0:.0f} s -->",
            flush=True,
        )


if __name__ == "__main__":
    main()
