"""Choose the gains of built-in experiment points on held-out screens.

Run: ``python scripts/tune_configs.py fig9 [--methods dspgd2-pdi] [--labels "R_noise=0.1"]``
(``--taus`` and ``--steps`` change the grid below).
For every (method, configuration) point of the experiment, the controller is run with
``tau`` in {0.1, 0.2, 0.4} rad and step sizes ``K = gamma tau^2`` of {4, 1, 1/4, 1/16} times
the noiseless default's, on 4 realizations of seed 100 (not the experiment's seed), with
:func:`dspgd.control.tune_gains`, scored by the mean over the iterations of the global metric
the controller sees (what a bench measures; never the hidden true Strehl). Under metric noise
the two-sided difference carries the noise whatever ``tau`` while the step scales as
``gamma tau^2``, so a larger ``tau`` at a smaller ``gamma`` keeps the step and lowers the noise
in it; under dynamic turbulence the best step trades tracking against noise. Prints a
Markdown table and the TOML ``set`` entries for the config.
"""

from __future__ import annotations

import argparse

from dspgd.config.build import aberration_from, system_from
from dspgd.config.io import load_config
from dspgd.control import tune_gains
from dspgd.methods import DEFAULT_GAINS, build, build_controller
from dspgd.paper.registry import builtin_path
from dspgd.study.experiment import points

TAUS = (0.1, 0.2, 0.4)
STEPS = (4.0, 1.0, 0.25, 0.0625)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("experiment")
    ap.add_argument("--methods", nargs="*", default=None)
    ap.add_argument("--labels", nargs="*", default=None)
    ap.add_argument("--realizations", type=int, default=4)
    ap.add_argument("--seed", type=int, default=100)
    ap.add_argument("--iterations", type=int, default=None)
    ap.add_argument("--taus", type=float, nargs="*", default=list(TAUS), help="tau grid (rad)")
    ap.add_argument(
        "--steps", type=float, nargs="*", default=list(STEPS),
        help="step sizes gamma tau^2 as multiples of the default's (must include 1)",
    )  # fmt: skip
    args = ap.parse_args()
    changes = {"realizations": args.realizations, "seed": args.seed}
    if args.iterations:
        changes["iterations"] = args.iterations
    cfg = load_config(builtin_path(args.experiment), changes)
    print("| method | configuration | best gamma | best tau | score | default score |")
    print("|---|---|---|---|---|---|")
    for pt in points(cfg):
        if args.methods and pt.method not in args.methods:
            continue
        if args.labels and pt.label not in args.labels:
            continue
        g0 = DEFAULT_GAINS[pt.method]
        if "gamma" not in g0:
            continue
        k0 = g0["gamma"] * g0["tau"] ** 2
        system = system_from(pt.config)
        realizations = range(args.realizations)

        def make_plant(pt=pt, system=system, realizations=realizations):
            ab = aberration_from(pt.config, system, realizations)
            return build(pt.method, ab, system, seed=args.seed, realizations=realizations)[0]

        plant = make_plant()
        best, default = None, None
        for tau in args.taus:
            gammas = [k0 * s / tau**2 for s in args.steps]
            res = tune_gains(
                make_plant,
                lambda gamma, tau, plant=plant, pt=pt, system=system: build_controller(
                    pt.method, plant, system, gamma=gamma, tau=tau
                ),
                gammas,
                [tau],
                pt.config["experiment"]["iterations"],
                seed=args.seed,
                score="mean",
            )
            if best is None or res.score * (1 if res.maximize else -1) > best.score * (
                1 if best.maximize else -1
            ):
                best = res
            if tau == g0["tau"]:
                default = res.scores[args.steps.index(1.0), 0]
        print(
            f"| {pt.method} | {pt.label} | {best.gamma:.4g} | {best.tau:g} | {best.score:.3f} "
            f"| {default:.3f} |",
            flush=True,
        )


if __name__ == "__main__":
    main()
