"""Frequency-domain checks of the bandwidth study against theory: the WFC's closed-loop
rejection against the classical integrator, the AR(1) process's steady-state variance
against its stationary value, and frozen-flow temporal PSDs against Conan's asymptotes."""

from __future__ import annotations

import numpy as np
import pytest

from dspgd.optics.pupil import Pupil
from dspgd.optics.turbulence import FrozenFlow, ZernikeAR1
from dspgd.optics.zernike import ZernikeBasis
from dspgd.paper.bandwidth import (
    Setup,
    conan_cutoff,
    crossing_0db,
    integrator_crossing,
    integrator_rejection,
    log_slope,
    psd,
    rejection,
    run_point,
)
from dspgd.paper.bandwidth.rejection import smooth
from dspgd.plant.aberrations import ModalProcess
from dspgd.random import BatchRNG


def _wfc_rejection(latency: int, gain: float, iterations: int):
    """The WFC on AR(1) turbulence of radial orders 1-3 (within reach of its 8 x 8
    Shack-Hartmann and 9 x 9 Fried mirror: no aliasing, so the loop is the integrator)."""
    setup = Setup(n_pix=32, channels=8, wfc_channels=8, modes=(2, 3, 4, 7), max_radial_order=3)
    return run_point(setup, "ar1-physical", "wfc", 8e-3, latency, {"gain": gain},
                     iterations + 64, 65, range(4))  # fmt: skip


@pytest.mark.parametrize(
    ("latency", "gain"), [(0, 0.5), pytest.param(1, 0.3, marks=pytest.mark.slow)]
)
def test_wfc_rejection_is_the_integrators(latency, gain):
    """|E|^2 = PSD(residual) / PSD(open loop) of tip, tilt, defocus and coma against
    |1 / (1 + g z^-1 / (1 - z^-1))|^2 per iteration (d = 1: the command computed from a
    sample acts at the next; a latency of L dead frames makes a sample 1 + L frames):
    within 1.5 dB from 0.01 to 0.45 cycles per iteration (measured: 0.7 dB), and the 0 dB
    crossing within 5 % of theory (measured: 2 %)."""
    got = _wfc_rejection(latency, gain, 512)
    assert int(got["frames_per_iteration"]) == 1 + latency
    for j in range(4):
        nu, ratio = rejection(got["residual"][:, :, j], got["incident"][:, :, j])
        centres, measured = smooth(nu, ratio, 2)
        band = (centres >= 0.01) & (centres <= 0.45)
        db = 10 * np.log10(measured[band] / integrator_rejection(centres[band], gain, 1))
        assert np.all(np.abs(db) < 1.5), (j, np.round(db, 2))
        assert crossing_0db(nu, ratio) == pytest.approx(integrator_crossing(gain, 1), rel=0.05)


def test_ar1_steady_state_variance_is_the_stationary_one():
    """The sample variance of each AR(1) mode over 4000 frames of 8 histories (from the
    stationary start) against the diagonal of C_phi: within 4 standard deviations of a
    variance estimate from N = 32000 samples of lag-1 correlation a, sqrt(2 (1 + a^2) /
    (1 - a^2) / N): 15 % at the slowest modes (a = 0.97), 9 % at the fastest; the variance
    also stays there over the run (first half against the second, within 20 %). Measured:
    at most 1.7 standard deviations (5 %)."""
    pupil = Pupil(n_pix=32, diameter=0.8)
    model = ZernikeAR1(10.0, max_radial_order=4, form="physical")
    process = ModalProcess(model, model.basis(pupil), 5, range(8))
    c = process.coefficients(np.arange(4000))  # (8, 4000, M)
    expected = np.diag(model.covariance)
    a = model.correlation
    sd = np.sqrt(2 * (1 + a**2) / (1 - a**2) / c[:, :, 0].size)
    assert a.max() < 0.975
    rel = c.var(axis=(0, 1)) / expected - 1
    assert np.all(np.abs(rel) < 4 * sd), np.round(rel / sd, 2)
    assert 4 * sd.max() < 0.15
    halves = c[:, :2000].var(axis=(0, 1)) / c[:, 2000:].var(axis=(0, 1))
    assert np.all(np.abs(halves - 1) < 0.2)


@pytest.mark.slow
def test_frozen_flow_psd_follows_conan():
    """Temporal PSDs of Zernike modes under one frozen Kolmogorov layer (V / f = one pixel
    per frame, a periodic strip of 64 D and exactly one period of frames: no leakage)
    against Conan et al. (1995), cut-off f_c = 0.3 (n + 1) V / D: above 3 f_c the slope is
    -17/3 within 0.35 for n = 1, 2, 3 (tip, tilt, defocus, coma; measured -5.46 to -5.75);
    below f_c / 3 tip and tilt go as f^(-2/3) (measured -0.87 to -0.89: within 0.35) and
    defocus and the coma along the wind as f^0 (measured 0.03 and 0.00: within 0.35)."""
    p, d, b = 32, 0.8, 6
    length = 64 * p
    pupil = Pupil(n_pix=p, diameter=d)
    rate = 100.0
    wind = pupil.pixel_scale * rate  # one pixel per frame: integer shifts, exact
    flow = FrozenFlow(pupil, 6.0, wind, rate, batch=b, seed=BatchRNG(3, range(b)),
                      length_pixels=length, subharmonics=False)  # fmt: skip
    basis = ZernikeBasis(pupil, 6, first=2)
    frames = np.stack([flow.phase(k) for k in range(length)], axis=1)  # (B, T, P, P)
    coeffs = basis.coefficients(frames)  # (B, T, 6): Noll 2..7
    for noll, n, low in ((2, 1, -2 / 3), (3, 1, -2 / 3), (4, 2, 0.0), (7, 3, 0.0)):
        nu, power = psd(coeffs[:, :, noll - 2], window=False)
        cut = conan_cutoff(n, wind, d) / rate  # cycles per frame
        assert log_slope(nu, power, 3 * cut, 0.2) == pytest.approx(-17 / 3, abs=0.35)
        assert log_slope(nu, power, 2 / length, cut / 3) == pytest.approx(low, abs=0.35)
