"""The HCIPy tutorial prints numbers that HCIPy itself reproduces.

The tutorial (docs/tutorials/hcipy_users.py) runs as a user runs it; its printed on-axis
Strehl ratios, before and after the dspgd loop, are compared with HCIPy's
``get_strehl_from_focal`` computed here on its own focal grid from HCIPy's own seeded screen.
Tolerance: 2e-5 absolute, the printed 5 decimals (5e-6) plus float32 rounding of dspgd's field
(~1e-7 relative) and the sampling of HCIPy's focal grid (the origin is a pixel, so none).
"""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

hcipy = pytest.importorskip("hcipy")

ROOT = Path(__file__).resolve().parents[1]
SCRIPT = ROOT / "docs" / "tutorials" / "hcipy_users.py"
#: the tutorial's setup, stated again here on purpose: a changed tutorial must fail this test
N_PIX, DIAMETER, R0_500, SEED, WAVELENGTH = 64, 0.8, 0.10, 3, 600e-9
TOLERANCE = 2e-5


def _run_tutorial(tmp_path: Path) -> str:
    env = {
        **os.environ,
        "PYTHONPATH": os.pathsep.join([str(ROOT / "src"), os.environ.get("PYTHONPATH", "")]),
        "MPLBACKEND": "Agg",
        "TMPDIR": str(tmp_path),
    }
    proc = subprocess.run(
        [sys.executable, str(SCRIPT)], cwd=tmp_path, env=env, capture_output=True, text=True,
        timeout=600,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr[-3000:]
    return proc.stdout


def _hcipy_screen() -> np.ndarray:
    grid = hcipy.make_pupil_grid(N_PIX, DIAMETER)
    cn2 = hcipy.Cn_squared_from_fried_parameter(R0_500, 500e-9)
    layer = hcipy.InfiniteAtmosphericLayer(grid, cn2, L0=20.0, velocity=0.0, seed=SEED)
    return np.asarray(layer.phase_for(WAVELENGTH), dtype=np.float64)


def _hcipy_on_axis_strehl(phase: np.ndarray) -> float:
    """HCIPy's ``get_strehl_from_focal`` of ``phase`` (rad, flat or (P, P)), on a focal grid
    other than the tutorial's (q = 2 over 16 lambda/D)."""
    grid = hcipy.make_pupil_grid(N_PIX, DIAMETER)
    aperture = hcipy.evaluate_supersampled(hcipy.make_circular_aperture(DIAMETER), grid, 1)
    focal = hcipy.make_focal_grid(q=2, num_airy=16, spatial_resolution=WAVELENGTH / DIAMETER)
    prop = hcipy.FraunhoferPropagator(grid, focal)
    reference = prop(hcipy.Wavefront(aperture, WAVELENGTH)).power
    field = aperture * np.exp(1j * np.asarray(phase, dtype=np.float64).ravel())
    return float(
        hcipy.get_strehl_from_focal(prop(hcipy.Wavefront(field, WAVELENGTH)).power, reference)
    )


def _printed(pattern: str, out: str) -> tuple[float, ...]:
    match = re.search(pattern, out)
    assert match, f"{pattern!r} not in the tutorial's output:\n{out}"
    return tuple(float(g) for g in match.groups())


def test_the_hcipy_tutorial_prints_what_hcipy_computes(tmp_path):
    import dspgd

    out = _run_tutorial(tmp_path)
    hcipy_before, dspgd_before = _printed(r"on-axis Strehl: HCIPy ([\d.]+), dspgd ([\d.]+)", out)
    loop_before, loop_after = _printed(r"on-axis Strehl: ([\d.]+) -> ([\d.]+)", out)
    (commands,) = _printed(r"commands: (\d+)", out)

    screen = _hcipy_screen()
    expected_before = _hcipy_on_axis_strehl(screen)
    assert abs(dspgd_before - expected_before) < TOLERANCE
    assert abs(hcipy_before - expected_before) < TOLERANCE
    assert abs(loop_before - expected_before) < TOLERANCE  # the loop starts from that screen
    assert expected_before < 0.1  # strong enough to show a correction

    # the loop's final residual, formed again here and measured by HCIPy
    phase = screen.reshape(1, N_PIX, N_PIX)
    pupil = dspgd.Pupil(N_PIX, DIAMETER)
    phase = phase - pupil.aperture_mean(phase)[:, None, None]
    system = dspgd.System().with_(n_pix=N_PIX, diameter=DIAMETER, n_actuators=8)
    plant, controller = dspgd.build("dspgd2-sh", dspgd.StaticAberration(phase), system)
    history = dspgd.run_loop(plant, controller, iterations=60, seed=0)
    residual = plant.residual_phase(history.final_commands[:, None], np.array([0]))[0, 0]
    expected_after = _hcipy_on_axis_strehl(residual)
    assert abs(loop_after - expected_after) < TOLERANCE
    assert expected_after > 0.5 > expected_before
    assert commands == 81 == (8 + 1) ** 2  # the Fried mirror of n_actuators = 8


def test_the_hcipy_screen_is_seeded():
    """HCIPy 0.7 draws its screen from ``default_rng(seed)``: the same seed, the same screen;
    another seed, another screen (so the tutorial's output is reproducible)."""
    assert np.array_equal(_hcipy_screen(), _hcipy_screen())
    grid = hcipy.make_pupil_grid(N_PIX, DIAMETER)
    cn2 = hcipy.Cn_squared_from_fried_parameter(R0_500, 500e-9)
    other = hcipy.InfiniteAtmosphericLayer(grid, cn2, L0=20.0, velocity=0.0, seed=SEED + 1)
    assert not np.allclose(np.asarray(other.phase_for(WAVELENGTH)), _hcipy_screen())
