"""Iterations per second of the controller loops at P = 128, for B = 1 and B = 50.

Run: ``python benchmarks/bench_control.py`` (writes benchmarks/results/control.json).
Times ``controller.step(plant)`` alone (the frames the method needs and its update; the honest
diagnostics of run_loop are not included) for two-sided SPGD (Strehl from a 2x padded PSF),
DSPGD2-PDI (PDI regions at mirror resolution) and DSPGD2-SH (N x N diffractive Shack-Hartmann,
Fried registration) at N = 8, 16, 32.
"""

from __future__ import annotations

from _timing import median_time, write_results

from dspgd.methods import System, build
from dspgd.optics.turbulence import zernike_screens
from dspgd.plant.aberrations import StaticAberration
from dspgd.random import BatchRNG


def main() -> None:
    rows = []
    base = System()
    screens, _ = zernike_screens(base.pupil, 6.0, batch=50, seed=1, target_rms=1.2)
    for method in ("spgd", "dspgd2-pdi", "dspgd2-sh"):
        for n in (8, 16, 32):
            for b in (1, 50):
                plant, ctl = build(method, StaticAberration(screens[:b]), base.with_(n_actuators=n))
                ctl.start(plant, BatchRNG(0, b))
                t = median_time(lambda ctl=ctl, plant=plant: ctl.step(plant), min_time=0.5)
                rows.append({
                    "method": method, "N": n, "B": b, "ms_per_iteration": t * 1e3,
                    "iterations_per_s": 1 / t, "realization_iterations_per_s": b / t,
                })  # fmt: skip
    write_results("control", rows)


if __name__ == "__main__":
    main()
