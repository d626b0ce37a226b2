"""The tip/tilt stage (dspgd.plant.tiptilt) against known answers, the tilt of the ``tiptilt``
experiment's screens against Noll (1976), and the experiment run reduced through the CLI."""

from __future__ import annotations

import re

import numpy as np
import pytest

from dspgd.methods import System, build, fitting_limit
from dspgd.optics.zernike import ZernikeBasis
from dspgd.plant.aberrations import StaticAberration
from dspgd.plant.tiptilt import TipTiltParameters, TipTiltStage

SMALL = System().with_({"pupil.n_pix": 32, "mirror.n_actuators": 4})


def _plant(phase, sensor="centroid", gain=1.0, method="spgd"):
    system = SMALL.with_({"tiptilt.stage": True, "tiptilt.sensor": sensor, "tiptilt.gain": gain})
    plant, _ = build(method, StaticAberration(phase), system)
    return plant


def _flat(plant, k=2):
    return np.zeros((plant.batch, k, plant.n_commands), dtype=np.float32)


def _zernike(coeffs: dict[int, float], pupil) -> np.ndarray:
    basis = ZernikeBasis(pupil, max(coeffs) - 1, first=2)
    a = np.zeros(basis.n_modes)
    for j, c in coeffs.items():
        a[j - 2] = c
    return basis.phase(a[None]).astype(np.float32)


@pytest.mark.parametrize("sensor", ["centroid", "sh"])
def test_stage_removes_a_pure_tilt_exactly(sensor):
    """gain 1: one update takes the plane off exactly (the sensor reads a plane without error);
    the frames of that call already see the corrected residual."""
    x, y = SMALL.pupil.xy
    tilt = np.array([[3.0, -5.0], [-20.0, 0.0]])  # rad/m, x then y
    phase = (tilt[:, 0, None, None] * x + tilt[:, 1, None, None] * y).astype(np.float32)
    plant = _plant(phase, sensor)
    plant.measure(_flat(plant))
    np.testing.assert_allclose(plant.tiptilt.tilt, -tilt, rtol=1e-6, atol=1e-5)
    true = plant.evaluate(np.zeros((2, plant.n_commands)))
    assert np.all(true["residual_rms"] < 1e-5)  # rad; the tilts were 0.8-6 rad RMS
    np.testing.assert_allclose(true["strehl_on_axis"], 1.0, atol=1e-9)


def test_stage_converges_geometrically_at_gain_below_one():
    """Integrator: after k updates the residual tilt is (1 - g)^k of the initial one."""
    x, _ = SMALL.pupil.xy
    phase = (10.0 * x)[None].astype(np.float32)
    plant = _plant(phase, gain=0.5)
    for k in range(1, 5):
        plant.measure(_flat(plant))
        np.testing.assert_allclose(plant.tiptilt.tilt[0, 0], -10.0 * (1 - 0.5**k), rtol=1e-6)


def test_stage_does_not_touch_a_screen_without_mean_gradient():
    """Defocus, astigmatism and spherical are symmetric: no mean gradient, so the stage stays
    at 0 and the frames are those of a plant without it. Coma (G-tilt without Z-tilt) does
    move it: the check can fail."""
    even = _zernike({4: 1.0, 5: 0.7, 6: -0.5, 11: 0.4}, SMALL.pupil)
    plant = _plant(even)
    bare, _ = build("spgd", StaticAberration(even), SMALL)
    u = np.random.default_rng(0).normal(0, 0.1, (1, 2, plant.n_commands)).astype(np.float32)
    u[:, 1] = -u[:, 0]  # the two-sided frames u +- du (u = 0): their mean has no gradient
    a, b = plant.measure(u), bare.measure(u)
    assert np.abs(plant.tiptilt.tilt).max() < 1e-4  # rad/m (1e-6 rad across the pupil)
    np.testing.assert_allclose(a.metric, b.metric, rtol=1e-6)
    coma = _plant(_zernike({7: 1.0}, SMALL.pupil))
    coma.measure(_flat(coma))
    assert np.abs(coma.tiptilt.tilt[0, 1]) > 1.0


def test_fitting_limit_with_the_stage():
    """A plane is fitted exactly by the stage (limit 1), not by a 4 x 4 mirror alone."""
    x, y = SMALL.pupil.xy
    phase = (16.0 * x - 8.0 * y)[None].astype(np.float32)
    plant = _plant(phase)
    with_stage = fitting_limit(phase, plant.mirror, tiptilt=True)
    np.testing.assert_allclose(with_stage, 1.0, atol=1e-9)
    assert fitting_limit(phase, plant.mirror)[0] < 0.9


def test_stage_parameters_are_checked():
    with pytest.raises(ValueError, match="tiptilt.gain=2.0: must be < 2"):
        TipTiltParameters(gain=2.0)
    with pytest.raises(ValueError, match="tiptilt.sensor"):
        TipTiltParameters(sensor="quad-cell")
    assert TipTiltStage.from_parameters(TipTiltParameters(), SMALL.pupil, 4) is None


@pytest.mark.slow
def test_tiptilt_screens_carry_noll_tilt():
    """The screens of the ``tiptilt`` experiment (the config's own path, D/r0 = 6) hold the
    Kolmogorov tip/tilt: Z2 + Z3 variance = Delta_1 - Delta_3 = 0.896 (D/r0)^(5/3) rad^2
    (Noll 1976). 600 screens (on P = 64, same D/r0): standard error of the summed variance
    1/sqrt(600) = 4.1 %; the FFT model's ensemble bias is -2.4 %
    (tests/test_turbulence.py). Tolerance 15 % (3 sigma + bias). The paper's screens
    (Noll 4-20) carry none."""
    from dspgd._compat import tomllib
    from dspgd.config.build import static_screens, system_from
    from dspgd.config.schema import point_config, resolve
    from dspgd.paper.registry import builtin_path

    raw = tomllib.loads(builtin_path("tiptilt").read_text())
    raw["pupil"] = {"n_pix": 64}
    cfg = point_config(resolve(raw), "wfc", 0)
    system = system_from(cfg)
    phase = static_screens(cfg, system, range(600))
    basis = ZernikeBasis(system.pupil, 2, first=2)
    var = float((basis.coefficients(phase).astype(np.float64) ** 2).sum(axis=1).mean())
    theory = 0.896 * cfg["aberration"]["d_over_r0"] ** (5 / 3)
    assert var / theory == pytest.approx(1.0, abs=0.15), var / theory


@pytest.mark.slow
def test_tiptilt_experiment_runs_reduced_through_the_cli(tmp_path):
    """The built-in config on a 32 x 32 grid with a 4 x 4 mirror, 2 screens, 2 iterations,
    three of its methods (a sensorless one, the PDI, the WFC with its MAP prior; all 13 cost
    minutes with the figure), by ``dspgd run``: both configurations; the stage costs no frame
    and the joint fitting limit is not below the mirror's."""
    import xarray as xr

    from dspgd.cli.main import main
    from dspgd.paper.registry import builtin_path, select

    assert select("tiptilt") == ["tiptilt"] and "tiptilt" not in select("all")
    text = builtin_path("tiptilt").read_text()
    text = re.sub(r"realizations = \d+", "realizations = 2", text)
    text = re.sub(r"iterations = \d+", "iterations = 2", text)
    text = re.sub(r"methods = \[[^\]]*\]", 'methods = ["spgd", "dspgd2-pdi", "wfc"]', text)
    text += "\n[pupil]\nn_pix = 32\n\n[mirror]\nn_actuators = 4\n\n[modal]\nmodes = 5\n"
    config = tmp_path / "tiptilt.toml"
    config.write_text(text)
    out = tmp_path / "out"
    assert main(["run", str(config), "-o", str(out), "-q", "--no-progress"]) == 0
    with xr.open_dataset(out / "tiptilt.nc") as ds:
        assert list(ds.method_name.values) == ["spgd", "dspgd2-pdi", "wfc"]
        assert list(ds.configuration.values) == ["DM only", "TT stage + DM"]
        assert np.all(np.isfinite(ds.strehl.values))
        frames = ds.frames.values  # (method, configuration, iteration)
        np.testing.assert_array_equal(frames[:, 0], frames[:, 1])
        lim = ds.fitting_limit.values  # (method, configuration, realization)
        assert np.all(lim[:, 1] >= lim[:, 0] - 1e-9)
    report = (out / "REPORT.md").read_text()  # the tiptilt section: a claim per method + 1
    assert report.count("| beyond the paper |") == 4
