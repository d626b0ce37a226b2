"""Truncated-SVD against MAP reconstructors for the WFC baseline, on the paper's screens and on
full Kolmogorov screens with tip/tilt.

Run: ``python scripts/wfc_reconstructor.py [--screens 12] [--iterations 30] [--prior 200]
[--kinds fig11b D/r0=5 D/r0=6] [--variants tsvd3 tsvd2 matched default]``.

Setup: default System (WFC on the 9 x 9 Fried mirror, geometric 8 x 8 Shack-Hartmann, gain
0.5, poke 0.1). The MAP reconstructor's two covariances are statistics of the turbulence and
the system, computed from ``--prior`` draws of the same screen statistics with another seed
(never from the test screens, never scored on the metric):

* ``C_u``: covariance of the least-squares mirror fit of the screens (command units^2);
* ``noise_variance``: mean square of the slopes of the fitting residual (what the mirror
  cannot fit but the sensor sees: aliasing), slope units^2; the simulation has no detector
  noise (with one, its slope variance adds here).

The method's default (``wfc.reconstructor = "map"``) uses instead the Kolmogorov prior of
:func:`dspgd.methods.wfc.kolmogorov_prior` for every screen kind (400 draws of seed 0 on
stream ``WFC_PRIOR``, scale-free: the same reconstructor at every D/r0); it is the row
"map, Kolmogorov prior (method default)".

Prints the mean true Strehl at iterations 5, 10 and the last, against the fitting limit.
"""

from __future__ import annotations

import argparse

import numpy as np

from dspgd.loop import run_loop
from dspgd.methods import System, build_controller, build_plant, fitting_limit
from dspgd.optics.turbulence import kolmogorov_screens, zernike_screens
from dspgd.plant.aberrations import StaticAberration
from dspgd.random import BatchRNG


def screens(kind: str, system: System, batch: int, seed: int) -> np.ndarray:
    if kind == "fig11b":
        return zernike_screens(system.pupil, 6.0, batch=batch, seed=seed, target_rms=1.2)[0]
    d_over_r0 = float(kind.split("=")[1])
    rng = BatchRNG(seed, batch, stream=7)
    return kolmogorov_screens(system.pupil, d_over_r0, batch=batch, seed=rng)


def priors(plant, phase: np.ndarray) -> tuple[np.ndarray, float]:
    """``(C_u, noise_variance)`` from screens ``(K, P, P)``: fit covariance, aliasing."""
    dm = plant.mirror
    c = dm.fit(phase).astype(np.float64)  # (K, n)
    cov = c.T @ c / c.shape[0]
    residual = phase - dm.phase(c.astype(np.float32))
    slopes = np.asarray(plant.slopes_sensor.measure(residual, noise=False).slopes)
    return cov, float(np.mean(slopes.astype(np.float64) ** 2))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--screens", type=int, default=12)
    ap.add_argument("--iterations", type=int, default=30)
    ap.add_argument("--prior", type=int, default=200)
    ap.add_argument("--kinds", nargs="*", default=["fig11b", "D/r0=5", "D/r0=6"])
    ap.add_argument("--variants", nargs="*", default=["tsvd3", "tsvd2", "matched", "default"])
    args = ap.parse_args()
    system = System()
    print("| screens | S(0) | fitting limit | reconstructor | S(5) | S(10) | S(end) | flagged |")
    print("|---|---|---|---|---|---|---|---|")
    for kind in args.kinds:
        test = screens(kind, system, args.screens, seed=1)
        prior_screens = screens(kind, system, args.prior, seed=1000)
        plant = build_plant("wfc", StaticAberration(test), system, seed=1)
        cov, sigma2 = priors(plant, prior_screens)
        limit = fitting_limit(test, plant.mirror).mean()
        variants = {
            "tsvd3": ("tsvd rcond 1e-3 (former methods default)", {"rcond": 1e-3}),
            "tsvd2": ("tsvd rcond 1e-2", {"rcond": 1e-2}),
            "matched": (f"map, matched prior (sigma^2 = {sigma2:.3g})", {"map": (cov, sigma2)}),
            "default": ("map, Kolmogorov prior (method default)", {"default": True}),
        }
        for label, opts in (variants[v] for v in args.variants):
            plant = build_plant("wfc", StaticAberration(test), system, seed=1)
            if "map" in opts:
                from dspgd.control import WFC

                ctl = WFC(
                    0.5,
                    0.1,
                    reconstructor="map",
                    command_covariance=opts["map"][0],
                    noise_variance=opts["map"][1],
                )
            elif "default" in opts:
                ctl = build_controller("wfc", plant, system)
            else:
                tsvd = system.with_({"wfc.reconstructor": "tsvd"})
                ctl = build_controller("wfc", plant, tsvd, rcond=opts["rcond"])
            h = run_loop(plant, ctl, args.iterations, seed=1)
            s = h.strehl.mean(axis=0)
            print(
                f"| {kind} | {s[0]:.3f} | {limit:.3f} | {label} | {s[5]:.3f} | {s[10]:.3f} | "
                f"{s[-1]:.3f} | {int(h.diverged.sum())} |",
                flush=True,
            )


if __name__ == "__main__":
    main()
