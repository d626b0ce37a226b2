"""What holds DSPGD2-PDI back at 1 m/s in Fig. 13.

Run: ``python scripts/dynamic_gap.py [--realizations 10] [--iterations 100]``.

Fig. 13's DSPGD2-PDI curve at 1 m/s ends near 0.47 while the static screens reach 0.96. Each
row below changes one thing of fig13's 1 m/s point (8 x 8 mirror, 32 x 32 PDI, the printed
AR(1) pole, D/r0 = 6, radial orders up to 11 with tip/tilt, gamma 32, tau 0.2) and measures,
on the experiment's screens (seed 1), the final mean true Strehl, the final mean
*instantaneous fitting limit* (``fitting_limit_now``: the true Strehl of the mirror's
least-squares fit of the current screen) and the gap between them:

* ``fitting limit``: the limit itself (1 - limit is what no controller on this mirror can
  reach, whatever it does);
* ``8 x 8 sensors``: ``sensor.channels = 8``, no 32 x 32 -> 8 x 8 reduction (Eq. 28);
* ``gains``: the best (gamma, tau) of a scan on held-out histories (seed 100, 3
  realizations) scored by the mean over iterations of the metric the controller sees
  (never the true Strehl), then run on the experiment's screens;
* ``no tip/tilt``: the same AR(1) histories with the tip and tilt coefficients set to zero
  in the screen the plant sees (the process itself unchanged);
* ``physical pole``: ``aberration.ar1_form = "physical"`` (the pole with the 2 pi);
* ``frozen screen``: the frame-0 screen of each history held fixed (no dynamics at all).

Prints a Markdown table (the one in docs/experiments.md).
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from dspgd.config.build import aberration_from, system_from
from dspgd.config.io import load_config
from dspgd.config.schema import apply, check_point
from dspgd.control import tune_gains
from dspgd.loop import run_loop
from dspgd.methods import build, build_controller
from dspgd.optics.fourier import single_thread_blas
from dspgd.paper.registry import builtin_path
from dspgd.plant.aberrations import ModalProcess, StaticAberration

METHOD = "dspgd2-pdi"
GAMMAS = (16.0, 32.0, 64.0, 128.0)
TAUS = (0.1, 0.2, 0.4)


class NoTilt(ModalProcess):
    """The AR(1) histories of :class:`ModalProcess` with tip and tilt (Noll 2, 3: the first
    two coefficients) removed from the phase the plant sees."""

    def phase(self, frames: np.ndarray) -> np.ndarray:
        c = self.coefficients(frames).copy()
        c[..., :2] = 0.0
        return self.basis.phase(c)


def point(changes: dict, iterations: int) -> dict:
    """fig13's 1 m/s DSPGD2-PDI point with dotted ``changes``."""
    resolved = load_config(builtin_path("fig13"), {"iterations": iterations})
    c = resolved["configuration"][0]
    assert c["label"] == "1 m/s"
    cfg = apply(resolved, {**c["set"], **changes})
    check_point(METHOD, cfg)
    return cfg


def aberration(cfg: dict, kind: str, realizations: list[int], seed: int):
    system = system_from(cfg)
    cfg = {**cfg, "experiment": {**cfg["experiment"], "seed": seed}}
    ab = aberration_from(cfg, system, realizations)
    if kind == "no-tilt":
        return NoTilt(ab.model, ab.basis, seed, realizations)
    if kind == "frozen":
        return StaticAberration(ab.phase(np.array([0]))[:, 0])
    return ab


def run(cfg: dict, kind: str, realizations: list[int]) -> dict:
    system = system_from(cfg)
    seed = cfg["experiment"]["seed"]
    gains = cfg["gains"].get(METHOD, {})
    ab = aberration(cfg, kind, realizations, seed)
    plant, ctl = build(METHOD, ab, system, seed=seed, realizations=realizations, **gains)
    h = run_loop(plant, ctl, cfg["experiment"]["iterations"], seed=seed)
    final = float(h.strehl[:, -1].mean())
    limit = float(h.fitting_limit_now[:, -1].mean())
    late = slice(-max(1, h.iterations // 5), None)
    return {
        "final": final,
        "limit": limit,
        "gap": limit - final,
        "late": float(h.strehl[:, late].mean()),
        "late_limit": float(h.fitting_limit_now[:, late].mean()),
    }


def scan(iterations: int, realizations: int, seed: int) -> tuple[float, float, np.ndarray]:
    """The (gamma, tau) of :data:`GAMMAS` x :data:`TAUS` with the best seen metric on
    held-out histories."""
    cfg = point({}, iterations)
    system = system_from(cfg)
    reals = list(range(realizations))

    def make_plant():
        ab = aberration(cfg, "ar1", reals, seed)
        return build(METHOD, ab, system, seed=seed, realizations=reals)[0]

    plant = make_plant()
    res = tune_gains(
        make_plant,
        lambda g, t: build_controller(METHOD, plant, system, gamma=g, tau=t),
        GAMMAS, TAUS, iterations, seed=seed, score="mean",
    )  # fmt: skip
    return res.gamma, res.tau, res.scores


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--realizations", type=int, default=10)
    ap.add_argument("--iterations", type=int, default=100)
    ap.add_argument("--tune-realizations", type=int, default=3)
    ap.add_argument("--tune-seed", type=int, default=100)
    args = ap.parse_args()
    reals = list(range(args.realizations))
    t0 = time.perf_counter()
    with single_thread_blas():
        g, t, scores = scan(args.iterations, args.tune_realizations, args.tune_seed)
        print(f"<!-- gain scan (seen metric, gammas {GAMMAS} x taus {TAUS}):\n{scores.round(3)}"
              f"\nbest gamma {g:g}, tau {t:g} -->", flush=True)  # fmt: skip
        rows = [
            ("fig13 1 m/s (baseline: 32 x 32 PDI, gamma 32, tau 0.2)", {}, "ar1"),
            ("8 x 8 sensors (no Eq. 28 reduction)", {"sensor.channels": 8}, "ar1"),
            (f"gains from the seen-metric scan (gamma {g:g}, tau {t:g})",
             {"gains.dspgd2-pdi.gamma": g, "gains.dspgd2-pdi.tau": t}, "ar1"),
            ("no tip/tilt in the screens", {}, "no-tilt"),
            ('physical AR(1) pole (ar1_form = "physical")',
             {"aberration.ar1_form": "physical"}, "ar1"),
            ("frozen screen (frame 0 held, no dynamics)", {}, "frozen"),
            ("8 x 8 sensors, no tip/tilt", {"sensor.channels": 8}, "no-tilt"),
        ]  # fmt: skip
        print(
            "| factor changed | final Strehl | instantaneous fitting limit | gap | "
            "gap change | Strehl, last 20 % | limit, last 20 % |"
        )
        print("|---|---|---|---|---|---|---|")
        base = None
        for name, changes, kind in rows:
            r = run(point(changes, args.iterations), kind, reals)
            base = r["gap"] if base is None else base
            print(
                f"| {name} | {r['final']:.3f} | {r['limit']:.3f} | {r['gap']:.3f} | "
                f"{r['gap'] - base:+.3f} | {r['late']:.3f} | {r['late_limit']:.3f} |",
                flush=True,
            )
    print(f"<!-- {args.realizations} screens (seed 1), {args.iterations} iterations, "
          f"{time.perf_counter() - t0:.0f} s -->")  # fmt: skip


if __name__ == "__main__":
    main()
