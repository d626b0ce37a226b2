"""Steps per second of the focal-metric environment (``dspgd/Sensorless-v0``) against an
equivalent single environment written on HCIPy, in one process.

Run: ``python benchmarks/bench_gym.py`` (``--quick`` for a smoke run). Writes
``benchmarks/results/gym.json`` and prints the table, the machine and its load (``uptime``:
the cores may be shared). Not part of the test suite.

The same optics on both sides: a 128 x 128 pupil (D = 0.8 m), an N x N Gaussian mirror
(coupling 0.15) for N = 8, 16, 32, one static screen, and per step the mirror shape, the 2x
padded PSF and its maximum over the diffraction-limited peak (the Strehl metric J4), returned
as the observation and the reward. HCIPy is written as its tutorials do (a Wavefront through
a DeformableMirror and a FraunhoferPropagator to a q = 2 focal grid), one frame per
``step`` (as the public HCIPy-based Gymnasium environments). dspgd runs at B = 1
(:class:`dspgd.gym.SensorlessEnv`) and at B = 64 (:class:`dspgd.gym.SensorlessVectorEnv`, the
rate per realization: B frames per step), with ``strehl="none"`` (the observation alone, as
HCIPy's) and with the default on-axis true Strehl in ``info``.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import time
from pathlib import Path

import gymnasium
import numpy as np

sys.path.insert(0, str(Path(__file__).parent))

from _timing import machine, write_results  # noqa: E402

import dspgd.gym as dg  # noqa: E402

P, D, WL = 128, 0.8, 1.0


class HcipyEnv(gymnasium.Env):
    """One HCIPy AO environment: action = mirror commands (rad), observation = reward = the
    Strehl metric of the 2x padded PSF."""

    def __init__(self, n: int, screen: np.ndarray) -> None:
        import hcipy as hp

        self.hp = hp
        grid = hp.make_pupil_grid(P, D)
        aperture = hp.evaluate_supersampled(hp.make_circular_aperture(D), grid, 1)
        focal = hp.make_focal_grid(q=2, num_airy=P // 2, spatial_resolution=WL / D)
        self.prop = hp.FraunhoferPropagator(grid, focal)
        self.dm = hp.DeformableMirror(
            hp.make_gaussian_influence_functions(grid, n, D / n, crosstalk=0.15)
        )
        self.peak = self.prop(hp.Wavefront(aperture, WL)).power.max()
        self.wf = hp.Wavefront(aperture * np.exp(1j * screen.ravel()), WL)
        self.action_space = gymnasium.spaces.Box(-5.0, 5.0, (n * n,), np.float32)
        self.observation_space = gymnasium.spaces.Box(0.0, np.inf, (1,), np.float64)

    def _metric(self) -> float:
        return float(self.prop(self.dm(self.wf)).power.max() / self.peak)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.dm.actuators = np.zeros(self.dm.num_actuators)
        return np.array([self._metric()]), {}

    def step(self, action):
        self.dm.actuators = np.asarray(action, np.float64) * WL / (4 * np.pi)  # reflection
        j = self._metric()
        return np.array([j]), j, False, False, {}


def rate(env, actions: np.ndarray, min_time: float) -> float:
    """Steps per second: median over rounds of ``len(actions)`` steps, after a warm-up."""
    env.reset(seed=1)
    for a in actions[:2]:
        env.step(a)
    times = []
    start = time.perf_counter()
    while time.perf_counter() - start < min_time or len(times) < 3:
        t0 = time.perf_counter()
        for a in actions:
            env.step(a)
        times.append((time.perf_counter() - t0) / len(actions))
    return 1.0 / float(np.median(times))


def run(quick: bool) -> list[dict]:
    rows = []
    steps, batch, min_time = (4, 8, 0.2) if quick else (20, 64, 2.0)
    for n in (8, 16, 32):
        rng = np.random.default_rng(0)
        single = dg.SensorlessEnv(n_actuators=n, strehl="none", steps=10**6)
        j_dspgd = single.reset(seed=1)[0]["metric"][0]
        screen = single.core.driver.source.initial_phase([0])[0]
        acts1 = rng.uniform(-0.3, 0.3, (steps, n * n))
        hcipy_env = HcipyEnv(n, screen)
        j_hcipy = hcipy_env.reset()[0][0]
        hc = rate(hcipy_env, acts1, min_time)
        d1 = rate(single, acts1, min_time)
        d1s = rate(dg.SensorlessEnv(n_actuators=n, steps=10**6), acts1, min_time)
        vec = dg.SensorlessVectorEnv(batch, n_actuators=n, strehl="none", steps=10**6)
        actsb = rng.uniform(-0.3, 0.3, (steps, batch, n * n))
        db = rate(vec, actsb, min_time) * batch
        vecs = dg.SensorlessVectorEnv(batch, n_actuators=n, steps=10**6)
        dbs = rate(vecs, actsb, min_time) * batch
        rows.append({
            "N": n, "hcipy_steps_s": hc, "dspgd_B1_steps_s": d1, "ratio_B1": d1 / hc,
            "dspgd_B1_strehl_steps_s": d1s, f"dspgd_B{batch}_frames_s": db,
            f"ratio_B{batch}_per_realization": db / hc, f"dspgd_B{batch}_strehl_frames_s": dbs,
            "J0_dspgd": j_dspgd, "J0_hcipy": j_hcipy,
        })  # fmt: skip
    return rows


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="a short smoke run")
    args = parser.parse_args(argv)
    load_before = subprocess.run(["uptime"], capture_output=True, text=True).stdout.strip()
    rows = run(args.quick)
    load_after = subprocess.run(["uptime"], capture_output=True, text=True).stdout.strip()
    write_results("gym", rows)
    print(f"machine: {machine()}")
    print(f"load before: {load_before}")
    print(f"load after:  {load_after}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
