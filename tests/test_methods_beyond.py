"""The methods beyond the paper on the simulated bench: Booth's modal method against the
theory of its fit on the real far-field Strehl, and every new method on the Fig. 11(b) setup.

Setup: default System (128 x 128 pupil, 8 x 8 mirror, coupling 0.15, Strehl metric of a 2x
padded PSF); Fig. 11(b) screens (Noll 4-20, Kolmogorov D/r0 = 6, scaled to 1.2 rad RMS).
"""

from __future__ import annotations

import numpy as np
import pytest

from dspgd.control import ModalSensorless
from dspgd.loop import run_loop
from dspgd.methods import (
    DEFAULT_GAINS,
    System,
    build,
    build_controller,
    build_plant,
    get_method,
    method_names,
    mirror,
    modal_matrix,
)
from dspgd.optics.turbulence import zernike_screens
from dspgd.plant.aberrations import StaticAberration

SYSTEM = System()
#: The methods beyond the paper, in registry order (after the paper's ten).
METHODS = ("momentum-spgd", "adam-spgd", "nadam-spgd", "coolmomentum-spgd", "modal-sensorless")


@pytest.fixture(scope="module")
def defocus_setup():
    """Modes Noll 2-10 through the 8 x 8 mirror and the mirror's defocus mode."""
    system = SYSTEM.with_({"modal.first": 2, "modal.modes": 9})
    dm = mirror(system)
    plant0 = build_plant("modal-sensorless", StaticAberration(np.zeros((1, 128, 128))), system)
    m = modal_matrix(plant0, system)
    mode = dm.phase(m[:, 2][None].astype(np.float32))[0]  # the mirror's defocus, unit coeff.
    v = mode[system.pupil.mask].astype(np.float64)
    v = v - v.mean()
    r2 = np.mean(v**2)  # ~1: the mode is rad RMS
    mu4 = np.mean(v**4) / r2**2  # 9/5 for an exact Z4
    return system, dm, m, r2, mu4


def one_sweep(system, dm, m, c, index=2, **kwargs):
    """Coefficients after one sweep on an aberration of ``c`` rad of mode ``index`` of ``m``."""
    a = np.zeros(m.shape[1])
    a[index] = c
    phase = -dm.phase((m @ a)[None].astype(np.float32))  # corrected exactly by a = c e_4
    plant = build_plant("modal-sensorless", StaticAberration(phase), system)
    ctl = ModalSensorless(m, **kwargs)
    plant.reset()
    ctl.start(plant, 0)
    info = ctl.step(plant)
    return ctl.coefficients[0], info.frames


@pytest.mark.parametrize(
    ("fit", "bias"), [("quadratic", 0.3), ("quadratic", 0.5), ("gaussian", 0.5)]
)
def test_booth_finds_a_single_mode_in_2n_plus_1_frames(defocus_setup, fit, bias):
    """Theory of the three-point fit on the real Strehl ratio.

    For one mode of RMS ``r`` (unit coefficient) and residual coefficient ``x``,
    ``S(x) = |<exp(i x phi)>|^2 = 1 - r^2 x^2 + k r^4 x^4 + O(x^6)`` with
    ``k = 1/4 + mu4/12`` (``mu4 = <phi^4>/<phi^2>^2``, 9/5 for Z4: k = 0.4), and
    ``ln S = -r^2 x^2 + (k - 1/2) r^4 x^4``. The parabola through ``x - b, x, x + b`` then
    puts the vertex at ``a*`` with the error ``-x k' r^2 (4 x^2 - b^2)`` to leading order
    (``k' = k`` on S, ``k - 1/2`` on ln S). The measured error must match it within 30 % of
    itself + 2e-3 rad (the O(x^5) terms: measured about 12 %), and the other 8 modes must stay
    within 2e-3 rad of 0 (S is even in each of them about this optimum).
    """
    system, dm, m, r2, mu4 = defocus_setup
    c = 0.3
    a, frames = one_sweep(system, dm, m, c, bias=bias, fit=fit, max_step=2.0)
    assert frames == 2 * 9 + 1
    k = 0.25 + mu4 / 12
    kp = k if fit == "quadratic" else k - 0.5
    x = -c  # residual coefficient before the sweep
    predicted = -x * kp * r2 * (4 * x**2 * r2 - bias**2 * r2)
    err = a[2] - c
    assert abs(err - predicted) < 0.3 * abs(predicted) + 2e-3, (err, predicted)
    assert np.all(np.abs(np.delete(a, 2)) < 2e-3)
    if fit == "gaussian":
        assert abs(err) < 0.01  # the ln fit: within 0.01 rad (3 % of the coefficient)


def test_booth_n_plus_1_on_a_single_mode(defocus_setup):
    """N + 1 frames with the Marechal curvature kappa = r^2 of ln S.

    The one-sided difference keeps the quartic term of ln S: the vertex lands at
    ``a* + k' r^2 ((x + b)^4 - x^4) / (2 b)`` (``k' = mu4/12 - 1/4``, about -0.1 for Z4), to
    within 30 % of itself + 2e-3 rad (measured: 2e-3 and -0.02 rad for the two signs below).
    """
    system, dm, m, r2, mu4 = defocus_setup
    single = m[:, [2]]
    kp = mu4 / 12 - 0.25
    b = 0.3
    for c in (0.3, -0.3):
        a, frames = one_sweep(
            system, dm, single, c, index=0, bias=b, scheme="n+1", curvature=r2, max_step=2.0
        )
        assert frames == 2
        x = -c
        predicted = kp * r2 * ((x + b) ** 4 - x**4) * r2 / (2 * b)
        assert abs(a[0] - c - predicted) < 0.3 * abs(predicted) + 2e-3, (c, a[0], predicted)


@pytest.fixture(scope="module")
def screens():
    return zernike_screens(SYSTEM.pupil, 6.0, batch=3, seed=1, target_rms=1.2)[0]


ITERATIONS = {"modal-sensorless": 8}


@pytest.mark.slow
@pytest.mark.parametrize("method", METHODS)
def test_every_new_method_raises_the_true_strehl(method, screens):
    plant, ctl = build(method, StaticAberration(screens), SYSTEM, seed=2)
    h = run_loop(plant, ctl, ITERATIONS.get(method, 40), seed=2)
    gain = h.strehl[:, -1] - h.strehl[:, 0]
    assert np.all(gain > 0.05), (method, h.strehl[:, [0, -1]])
    assert not h.diverged.any()
    per_iteration = 2 * SYSTEM.modal.modes + 1 if method == "modal-sensorless" else 2
    assert np.all(np.diff(h.frames) == per_iteration)
    assert get_method(method).frames(SYSTEM) == per_iteration


def test_new_methods_are_registry_specs_after_the_papers():
    assert method_names()[10:15] == METHODS
    for name in METHODS:
        spec = get_method(name)
        assert spec.label and spec.summary and spec.sensors(SYSTEM) == ()
        assert DEFAULT_GAINS[name] == spec.default_gains
    assert "10.1364/AO.428465" in get_method("adam-spgd").reference
    assert "Photonics 10, 102" in get_method("coolmomentum-spgd").reference
    assert "Booth" in get_method("modal-sensorless").reference
    # the tuned defaults (docs/methods.md, scripts/tune_beyond.py)
    assert DEFAULT_GAINS["momentum-spgd"] == {"gamma": 32.0, "tau": 0.1, "beta": 0.5}
    assert DEFAULT_GAINS["adam-spgd"] == {
        "gamma": 0.08, "tau": 0.1, "beta1": 0.9, "beta2": 0.999, "eps": 1e-8
    }  # fmt: skip
    assert DEFAULT_GAINS["nadam-spgd"] == DEFAULT_GAINS["adam-spgd"]
    assert DEFAULT_GAINS["coolmomentum-spgd"] == {
        "gamma": 16.0, "tau": 0.1, "rho0": 0.9, "cooling_iterations": 100
    }  # fmt: skip
    assert DEFAULT_GAINS["modal-sensorless"] == {"gain": 0.25, "bias": 1.0}
    assert get_method("modal-sensorless").frames(SYSTEM.with_(modes=5)) == 11


def test_new_methods_build_their_controllers_by_name():
    from dspgd.control import AdamSPGD, CoolMomentumSPGD, MomentumSPGD, NAdamSPGD

    system = System().with_(n_pix=32, n_actuators=4)
    aberration = StaticAberration(np.zeros((2, 32, 32)))
    classes = (MomentumSPGD, AdamSPGD, NAdamSPGD, CoolMomentumSPGD, ModalSensorless)
    for name, cls in zip(METHODS, classes, strict=True):
        plant, ctl = build(name, aberration, system, seed=1)
        assert type(ctl) is cls and plant.local is None and plant.slopes_sensor is None
    _, ctl = build("adam-spgd", aberration, system, gamma=0.02, beta2=0.99)
    assert (ctl.gamma, ctl.beta2, ctl.beta1) == (0.02, 0.99, 0.9)
    _, ctl = build("coolmomentum-spgd", aberration, system, cooling_iterations=7)
    assert ctl.cooling_iterations == 7
    _, ctl = build("modal-sensorless", aberration, system.with_(modes=5), bias=0.5)
    assert ctl.frames_per_iteration == 11 and ctl.bias == 0.5 and ctl.gain == 0.25


def test_new_methods_gains_are_checked_by_their_specs():
    aberration = StaticAberration(np.zeros((1, 128, 128)))
    plant = build_plant("adam-spgd", aberration, SYSTEM)
    with pytest.raises(ValueError, match="rho0=0.5: not a gain of adam-spgd"):
        build_controller("adam-spgd", plant, SYSTEM, rho0=0.5)
    with pytest.raises(ValueError, match="beta1=1.0: must be < 1"):
        build("adam-spgd", aberration, SYSTEM, beta1=1.0)
    with pytest.raises(TypeError, match="cooling_iterations=10.5: must be an integer"):
        build("coolmomentum-spgd", aberration, SYSTEM, cooling_iterations=10.5)
    with pytest.raises(ValueError, match="gain=3.0: must be <= 2"):
        build("modal-sensorless", aberration, SYSTEM, gain=3.0)
    with pytest.raises(ValueError, match="method"):
        build_plant("lion-spgd", aberration, SYSTEM)


@pytest.mark.slow
def test_wfc_map_reconstructor_reaches_the_fitting_limit(screens):
    """MAP reconstructor with priors from 40 other draws of the same statistics: within 1 %
    of the Fried mirror's fitting limit (measured on 12 screens: 0.994 against 0.997, where the
    truncated SVD of the methods' default rcond = 1e-3 reaches 0.987 and rcond = 1e-2 0.970)."""
    from dspgd.control import WFC
    from dspgd.methods import fitting_limit, wfc_map_priors

    prior = zernike_screens(SYSTEM.pupil, 6.0, batch=40, seed=1000, target_rms=1.2)[0]
    plant = build_plant("wfc", StaticAberration(screens), SYSTEM, seed=1)
    cov, sigma2 = wfc_map_priors(plant, prior)
    ctl = WFC(0.5, 0.1, reconstructor="map", command_covariance=cov, noise_variance=sigma2)
    h = run_loop(plant, ctl, 15, seed=1)
    limit = fitting_limit(screens, plant.mirror)
    assert np.all(h.strehl[:, -1] > limit - 0.01), (h.strehl[:, -1], limit)


TINY = """
[experiment]
name = "new-methods"
methods = ["momentum-spgd", "adam-spgd", "nadam-spgd", "coolmomentum-spgd", "modal-sensorless"]
realizations = 2
iterations = 3
seed = 4
[pupil]
n_pix = 32
[mirror]
n_actuators = 4
[modal]
modes = 5
[gains.adam-spgd]
gamma = 0.04
[gains.coolmomentum-spgd]
cooling_iterations = 2
"""


def test_new_methods_run_through_dspgd_run(tmp_path):
    """A tiny ``dspgd run`` of every new method by name, gains from ``[gains.<method>]``."""
    import xarray as xr

    from dspgd.cli.main import main

    config = tmp_path / "beyond.toml"
    config.write_text(TINY)
    out = tmp_path / "out"
    assert main(["run", str(config), "-o", str(out), "-q", "--no-progress"]) == 0
    with xr.open_dataset(out / "new-methods.nc") as ds:
        assert list(ds.method_name.values) == list(METHODS)
        assert np.all(np.isfinite(ds.strehl.values))
        frames = np.diff(ds.frames.values, axis=-1)  # (method, configuration, realization, it)
        assert np.all(frames[:4] == 2) and np.all(frames[4] == 2 * 5 + 1)


@pytest.mark.parametrize(
    ("table", "key", "rule"),
    [
        ("[gains.momentum-spgd]\nbeta = 1.0\n", "gains.momentum-spgd.beta = 1.0", "must be < 1"),
        ("[gains.adam-spgd]\ngamma = 4.0\n", "gains.adam-spgd.gamma = 4.0", "must be <= 3.14159"),
        ("[gains.nadam-spgd]\neps = -1e-8\n", "gains.nadam-spgd.eps = -1e-08", "must be >= 0"),
        ("[gains.coolmomentum-spgd]\ncooling_iterations = 0\n",
         "gains.coolmomentum-spgd.cooling_iterations = 0", "must be >= 1"),
        ("[gains.coolmomentum-spgd]\ncooling_iterations = 2.5\n",
         "gains.coolmomentum-spgd.cooling_iterations = 2.5", "must be an integer"),
        ("[gains.modal-sensorless]\ngain = 2.5\n", "gains.modal-sensorless.gain = 2.5",
         "must be <= 2"),
        ("[gains.modal-sensorless]\nbias = 0.0\n", "gains.modal-sensorless.bias = 0.0",
         "must be > 0"),
    ],
)  # fmt: skip
def test_new_methods_gains_are_refused_by_the_schema(table, key, rule):
    from dspgd._compat import tomllib
    from dspgd.config.schema import resolve
    from dspgd.errors import ConfigError

    text = '[experiment]\nname = "t"\nmethods = ["spgd"]\nrealizations = 2\niterations = 3\n'
    with pytest.raises(ConfigError) as err:
        resolve(tomllib.loads(text + table))
    msg = str(err.value)
    assert msg.startswith(key) and rule in msg and "\n" not in msg, msg


def test_dspgd1_perturbation_reading_from_a_config():
    """``modal.weighting = "perturbation"``: the config accepts it and dspgd1 is built with
    unsplit updates (jr = 1) and perturbations weighted by rho_j / max(rho)."""
    from dspgd.config.build import system_from
    from dspgd.config.io import parse_config
    from dspgd.config.schema import point_config
    from dspgd.optics.zernike import noll_variances

    cfg = parse_config(
        '[experiment]\nname = "t"\nmethods = ["dspgd1"]\nrealizations = 2\niterations = 3\n'
        "[pupil]\nn_pix = 32\n[mirror]\nn_actuators = 4\n[modal]\nmodes = 5\nfirst = 4\n"
        'weighting = "perturbation"\n'
    )
    assert cfg["modal"]["weighting"] == "perturbation"
    system = system_from(point_config(cfg, "dspgd1", 0))
    assert system.modal.weighting == "perturbation"
    _, ctl = build("dspgd1", StaticAberration(np.zeros((2, 32, 32))), system)
    rho = np.sqrt(noll_variances(5, first=4))
    assert ctl.weighting == "perturbation"
    np.testing.assert_array_equal(ctl.update_weights, np.ones(5))
    np.testing.assert_allclose(ctl.perturbation_weights, rho / rho.max())


def _ar1(realizations=(0, 1)):
    from dspgd.optics.turbulence import ZernikeAR1
    from dspgd.plant.aberrations import ModalProcess

    model = ZernikeAR1(1.0, d_over_r0=6.0, diameter=SYSTEM.pupil.diameter, frame_rate=1000.0,
                       max_radial_order=11, form="paper")  # fmt: skip
    return ModalProcess(model, model.basis(SYSTEM.pupil), 1, list(realizations))


def test_calibration_source_frames_see_no_turbulence_and_the_clock_runs():
    """Inside ``calibration_source`` a frame is that of a plant without aberration (same
    slopes, same metric), and the dynamic screen's clock advances as outside."""
    plant = build_plant("wfc", _ar1(), SYSTEM, seed=3)
    flat = build_plant("wfc", StaticAberration(np.zeros((2, 128, 128), np.float32)), SYSTEM)
    u = np.random.default_rng(0).normal(scale=0.2, size=(2, 3, plant.n_commands))
    with plant.calibration_source():
        inside = plant.measure(u)
    np.testing.assert_array_equal(inside.slopes, flat.measure(u).slopes)
    np.testing.assert_array_equal(inside.metric, flat.measure(u).metric)
    assert plant.frame == 3
    after = plant.measure(u[:, :1])  # the turbulence is back, at frame 3
    again = build_plant("wfc", _ar1(), SYSTEM, seed=3)
    again.measure(u)
    np.testing.assert_array_equal(after.slopes, again.measure(u[:, :1]).slopes)
    assert np.abs(after.slopes - flat.measure(u[:, :1]).slopes).max() > 1.0


@pytest.mark.slow
def test_wfc_corrects_ar1_turbulence():
    """The WFC baseline on the AR(1) screens of Fig. 13 at 1 m/s (radial orders <= 11, tilt
    included): with its interaction matrix from the calibration source it reaches > 0.9 in
    10 frames (measured on 4 screens: 0.93-0.95 after 10 iterations, against a start of 0.16;
    calibrated on the turbulence instead, every screen diverged to ~0.001)."""
    plant, ctl = build("wfc", _ar1(), SYSTEM)
    h = run_loop(plant, ctl, 10, seed=1)
    assert np.all(h.strehl[:, 0] < 0.3) and np.all(h.strehl[:, -1] > 0.9), h.strehl[:, [0, -1]]
