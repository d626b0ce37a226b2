"""Where the time of one SPGD-128 iteration goes: each stage timed on its own.

Run: ``python benchmarks/profile_spgd.py [--batch B ...] [--actuators N ...]`` (writes
``benchmarks/results/profile_spgd.json``). One iteration of two-sided SPGD at P = 128 is two
frames per realization: the mirror phase of the two command vectors, the residual phase
(aberration + mirror), the complex field, the pruned 256 x 256 FFT and the maximum of
``|F|^2``. Each stage is timed alone (median of repeated calls), the whole
``controller.step(plant)`` too; "rest" is what the whole step costs beyond the stages (the
controller's own arithmetic, random draws, Python). Uses only long-standing functions of
``dspgd.optics.fourier``, so the same script profiles an older tree too.
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).parent))
os.environ.setdefault("DSPGD_FFT_BACKEND", "auto")

from _timing import median_time, write_results  # noqa: E402

from dspgd.methods import System, build  # noqa: E402
from dspgd.optics import fourier  # noqa: E402
from dspgd.optics.turbulence import kolmogorov_screens  # noqa: E402
from dspgd.plant.aberrations import StaticAberration  # noqa: E402
from dspgd.random import BatchRNG  # noqa: E402


def profile(b: int, n: int) -> list[dict]:
    system = System().with_(n_actuators=n)
    screens = kolmogorov_screens(system.pupil, 6.0, batch=b, seed=1).astype(np.float32)
    plant, ctl = build("spgd", StaticAberration(screens), system, gamma=64.0, tau=0.1)
    ctl.start(plant, BatchRNG(0, b))
    ff = plant.farfield
    rng = np.random.default_rng(0)
    cmd = (0.1 * rng.standard_normal((b, 2, n * n))).astype(np.float32)
    act = plant._actuator_commands(cmd)
    mirror = plant.mirror.phase(act)
    phase = (plant.aberration.phase(np.array([0, 1])) + mirror).reshape(2 * b, *mirror.shape[2:])
    field = fourier.pupil_field(phase, ff._amp_scaled)
    spectrum = fourier.fft2_padded(field, ff.size, ff.workers)
    stages = {
        "mirror phase": lambda: plant.mirror.phase(act),
        "residual phase": lambda: plant.aberration.phase(np.array([0, 1])) + mirror,
        "complex field": lambda: fourier.pupil_field(phase, ff._amp_scaled),
        "pruned FFT": lambda: fourier.fft2_padded(field, ff.size, ff.workers),
        "max |F|^2": lambda: np.abs(spectrum).reshape(2 * b, -1).max(axis=-1),
        "metric (field + FFT + max)": lambda: ff.strehl_from_phase(phase),
        "plant.measure": lambda: plant.measure(cmd),
        "controller.step (whole iteration)": lambda: ctl.step(plant),
    }
    t = {k: median_time(fn, min_time=0.5) for k, fn in stages.items()}
    t["rest of the step"] = t["controller.step (whole iteration)"] - t["plant.measure"]
    return [
        {"B": b, "N": n, "stage": k, "us_per_iteration": v * 1e6,
         "us_per_realization": v * 1e6 / b, "backend": fourier.fft_backend()}
        for k, v in t.items()
    ]  # fmt: skip


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--batch", type=int, nargs="+", default=[1, 50])
    ap.add_argument("--actuators", type=int, nargs="+", default=[8, 32])
    ap.add_argument("--out", default=None, help="results folder (default benchmarks/results)")
    ap.add_argument("--name", default="profile_spgd")
    args = ap.parse_args(argv)
    rows = [r for b in args.batch for n in args.actuators for r in profile(b, n)]
    write_results(args.name, rows, args.out)


if __name__ == "__main__":
    main()
