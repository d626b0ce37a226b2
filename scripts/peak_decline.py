"""Why a static, noise-free loop loses Strehl after its peak (WFC and DSPGD2-SH).

The screens come from HCIPy (``InfiniteAtmosphericLayer``, seeded, tip/tilt included, held
static). Each method runs ``--iterations`` iterations on an 8 x 8 system (9 x 9 Fried mirror)
and the script prints, at the peak and at a few later iterations: the true Strehl, the metric,
the command norm, the Fried waffle and piston of the commands, and for the WFC the commands'
component in the modes its reconstructor weights least (the eigenvectors of ``R D`` with gain
below 0.5: the sensor's null space, piston and waffle, and the weakly seen edge modes).

Run: ``python scripts/peak_decline.py [--iterations 1000] [--seeds 0 1 2]``.
"""

from __future__ import annotations

import argparse

import numpy as np

import dspgd

N_PIX, DIAMETER = 64, 0.8


def hcipy_screen(seed: int, d_over_r0: float) -> np.ndarray:
    """A static HCIPy screen, rad at 500 nm, piston removed, shape (1, N_PIX, N_PIX)."""
    import hcipy

    grid = hcipy.make_pupil_grid(N_PIX, DIAMETER)
    cn2 = hcipy.Cn_squared_from_fried_parameter(DIAMETER / d_over_r0, 500e-9)
    layer = hcipy.InfiniteAtmosphericLayer(grid, cn2, L0=20.0, velocity=0.0, seed=seed)
    phase = np.asarray(layer.phase_for(500e-9)).reshape(1, N_PIX, N_PIX)
    return phase - dspgd.Pupil(N_PIX, DIAMETER).aperture_mean(phase)[:, None, None]


def weak_modes(controller, min_gain: float = 0.5) -> np.ndarray | None:
    """Rows: the dual basis of the modes of ``R D`` with gain below ``min_gain`` (WFC only)."""
    r, d = (
        getattr(controller, "reconstructor", None),
        getattr(controller, "interaction_matrix", None),
    )
    if r is None or d is None:
        return None
    w, x = np.linalg.eig(r[0] @ d[0])
    return np.linalg.inv(x)[w.real < min_gain]  # coefficient of each weak mode in u


def run(method: str, screen: np.ndarray, iterations: int, min_mode_gain: float = 0.0) -> None:
    system = dspgd.System().with_(n_pix=N_PIX, diameter=DIAMETER, n_actuators=8)
    plant, controller = dspgd.build(method, dspgd.StaticAberration(screen), system)
    if min_mode_gain:
        controller.min_mode_gain = min_mode_gain
    commands: list[np.ndarray] = []
    history = dspgd.run_loop(
        plant, controller, iterations=iterations, seed=0,
        callback=lambda i, record: commands.append(np.array(controller.commands[0])),
    )  # fmt: skip
    strehl, metric = history.strehl[0], history.metric[0]
    n = int(round(np.sqrt(plant.n_commands)))
    waffle = np.array([(-1.0) ** (i + j) for i in range(n) for j in range(n)]) / n
    weak = weak_modes(controller)
    best = int(np.argmax(strehl))
    label = method + (f" (min_mode_gain={min_mode_gain})" if min_mode_gain else "")
    print(f"{label}: best {strehl[best]:.4f} at {best}, final {strehl[-1]:.4f} "
          f"({100 * (strehl[-1] / strehl[best] - 1):+.1f} %), "
          f"fitting limit {np.nanmax(history.fitting_limit_now[0]):.4f}")  # fmt: skip
    for it in sorted({max(best, 1), 20, 100, iterations // 2, iterations}):
        u = commands[it - 1]
        seen = np.nanmean(metric[max(1, it - 9) : it + 1])
        text = (f"  it {it:5d}: Strehl {strehl[it]:.4f}  metric(10-mean) {seen:.4f}  "
                f"|u| {np.linalg.norm(u):7.2f}  waffle {waffle @ u:+7.3f}  "
                f"piston {u.mean() * n:+7.3f}")  # fmt: skip
        if weak is not None:
            text += f"  |weak modes| {np.linalg.norm((weak @ u).real):7.2f} ({len(weak)})"
        print(text)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--iterations", type=int, default=1000)
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1])
    args = parser.parse_args()
    for seed in args.seeds:
        print(f"--- HCIPy screen seed {seed}, D/r0 = 5 at 500 nm")
        screen = hcipy_screen(seed, 5.0)
        run("wfc", screen, args.iterations)
        run("wfc", screen, args.iterations, min_mode_gain=0.5)
        run("dspgd2-sh", screen, args.iterations)
    print("--- HCIPy screen seed 3, D/r0 = 1.92 (r0 = 0.10 m at 500 nm, D = 0.8 m, H band)")
    run("dspgd2-sh", hcipy_screen(3, 1.92), args.iterations)


if __name__ == "__main__":
    main()
