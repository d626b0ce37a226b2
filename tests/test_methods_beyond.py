"""The methods beyond the paper on the simulated bench: Booth's modal method against the
theory of its fit on the real far-field Strehl, and every new method on the Fig. 11(b) setup.

Setup: default System (128 x 128 pupil, 8 x 8 mirror, coupling 0.15, Strehl metric of a 2x
padded PSF); Fig. 11(b) screens (Noll 4-20, Kolmogorov D/r0 = 6, scaled to 1.2 rad RMS).
"""

from __future__ import annotations

import numpy as np
import pytest

from dspgd.aberrations import StaticAberration
from dspgd.control import ModalSensorless
from dspgd.loop import run_loop
from dspgd.methods import System, mirror
from dspgd.methods_beyond import (
    DEFAULT_GAINS,
    LABELS,
    METHODS,
    REFERENCES,
    build,
    build_controller,
    build_plant,
    modal_matrix,
)
from dspgd.optics.turbulence import zernike_screens

SYSTEM = System()


@pytest.fixture(scope="module")
def defocus_setup():
    """Modes Noll 2-10 through the 8 x 8 mirror and the mirror's defocus mode."""
    system = SYSTEM.with_(modal_first=2, modal_modes=9)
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
    per_iteration = 2 * SYSTEM.modal_modes + 1 if method == "modal-sensorless" else 2
    assert np.all(np.diff(h.frames) == per_iteration)


def test_registry_tables_are_complete():
    for table in (LABELS, REFERENCES, DEFAULT_GAINS):
        assert set(table) == set(METHODS)
    plant = build_plant("adam-spgd", StaticAberration(np.zeros((1, 128, 128))), SYSTEM)
    with pytest.raises(ValueError, match="not parameters of adam-spgd"):
        build_controller("adam-spgd", plant, SYSTEM, rho0=0.5)
    with pytest.raises(ValueError, match="method"):
        build_plant("lion-spgd", StaticAberration(np.zeros((1, 128, 128))), SYSTEM)


@pytest.mark.slow
def test_wfc_map_reconstructor_reaches_the_fitting_limit(screens):
    """MAP reconstructor with priors from 40 other draws of the same statistics: within 1 %
    of the Fried mirror's fitting limit (measured on 12 screens: 0.994 against 0.997, where the
    truncated SVD of the methods' default rcond = 1e-3 reaches 0.987 and rcond = 1e-2 0.970)."""
    from dspgd.control import WFC
    from dspgd.methods import build_plant as paper_plant
    from dspgd.methods import fitting_limit
    from dspgd.methods_beyond import wfc_map_priors

    prior = zernike_screens(SYSTEM.pupil, 6.0, batch=40, seed=1000, target_rms=1.2)[0]
    plant = paper_plant("wfc", StaticAberration(screens), SYSTEM, seed=1)
    cov, sigma2 = wfc_map_priors(plant, prior)
    ctl = WFC(0.5, 0.1, reconstructor="map", command_covariance=cov, noise_variance=sigma2)
    h = run_loop(plant, ctl, 15, seed=1)
    limit = fitting_limit(screens, plant.mirror)
    assert np.all(h.strehl[:, -1] > limit - 0.01), (h.strehl[:, -1], limit)
