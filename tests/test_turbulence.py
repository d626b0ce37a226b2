"""Physics checks of dspgd.optics.turbulence against Kolmogorov / von Karman theory.

Statistical tolerances are set from the measured standard errors at the realization counts used
here (noted next to each check) plus the model's known bias; every check also has a
counterpart showing that a wrong model would fail it.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.integrate import quad
from scipy.special import jv

from dspgd.optics.pupil import Pupil
from dspgd.optics.turbulence import (
    KOLMOGOROV_PSD_CONSTANT,
    KOLMOGOROV_STRUCTURE_CONSTANT,
    FrozenFlow,
    ZernikeAR1,
    kolmogorov_screens,
    kolmogorov_structure_function,
    phase_psd,
    von_karman_screens,
    zernike_screens,
)
from dspgd.optics.zernike import (
    ZernikeBasis,
    noll_covariance,
    noll_residual,
    noll_variances,
    radial_orders,
)
from dspgd.random import BatchRNG

D_OVER_R0 = 10.0


def structure_function(screens: np.ndarray, lags) -> np.ndarray:
    """Per-screen structure function along x and y (averaged), shape ``(len(lags), B)``."""
    out = []
    for lag in lags:
        dx = ((screens[..., lag:] - screens[..., :-lag]) ** 2).mean(axis=(-2, -1))
        dy = ((screens[..., lag:, :] - screens[..., :-lag, :]) ** 2).mean(axis=(-2, -1))
        out.append(0.5 * (dx + dy))
    return np.array(out, dtype=np.float64)


def tilt_filter_variance(diameter: float, r0: float, outer_scale: float | None) -> float:
    """Variance (rad^2) of one Noll tilt coefficient (Z2 or Z3) by direct integration.

    Noll (1976): the Fourier transform of the Noll-normalised Z_j weighted by the aperture and
    divided by its area is sqrt(n+1) J_{n+1}(2 pi R f) / (pi R f) times sqrt(2) cos(m phi)
    (R = D/2, f in cycles/m). For tilt (n = m = 1) and averaged over phi (<2 cos^2> = 1):
    |Q|^2 = 2 [J2(pi D f) / (pi D f / 2)]^2 = 8 [J2(pi D f) / (pi D f)]^2 per axis (16 for both
    axes together). Variance = int Phi(f) |Q(f)|^2 2 pi f df; substituted x = pi D f."""
    s = np.pi * diameter

    def integrand(x):
        return phase_psd(x / s, r0, outer_scale) * 8 * (jv(2, x) / x) ** 2 * 2 * np.pi * x / s**2

    edges = [0.0, 1e-6, 1.0, 5.0, 20.0, 100.0, 400.0, np.inf]
    return sum(
        quad(integrand, a, b, limit=400)[0] for a, b in zip(edges[:-1], edges[1:], strict=True)
    )


# --- constants --------------------------------------------------------------------------------


def test_constants_are_consistent():
    # 0.022896 r0^-5/3 f^-11/3 must give D(r) = 6.88 (r/r0)^5/3: check the numbers and the
    # integral D(r) = 2 int Phi(f) (1 - J0(2 pi f r)) 2 pi f df numerically at r = r0.
    assert KOLMOGOROV_PSD_CONSTANT == pytest.approx(0.022896, abs=1e-6)
    assert KOLMOGOROV_STRUCTURE_CONSTANT == pytest.approx(6.8839, abs=1e-4)

    def integrand(f):
        return 2 * phase_psd(f, 1.0) * (1 - jv(0, 2 * np.pi * f)) * 2 * np.pi * f

    edges = np.concatenate([[1e-3], np.arange(1.0, 1001.0, 1.0)])
    d = sum(quad(integrand, a, b)[0] for a, b in zip(edges[:-1], edges[1:], strict=True))
    d += 12 * np.pi**3 * KOLMOGOROV_PSD_CONSTANT * 1e-3 ** (1 / 3)  # f < 1e-3: 1-J0 ~ (pi f)^2
    d += 4 * np.pi * KOLMOGOROV_PSD_CONSTANT * 0.6 * 1000.0 ** (-5 / 3)  # f > 1000: J0 -> 0
    assert d == pytest.approx(KOLMOGOROV_STRUCTURE_CONSTANT, rel=1e-5)
    assert kolmogorov_structure_function(0.5, 0.25) == pytest.approx(6.8839 * 2 ** (5 / 3), 1e-4)


def test_tilt_filter_reproduces_noll():
    # The filter derivation above must give Noll's tilt variance 0.4489 (D/r0)^5/3 for
    # Kolmogorov; the von Karman comparison below relies on it.
    v = tilt_filter_variance(0.8, 0.8 / D_OVER_R0, None) / D_OVER_R0 ** (5 / 3)
    assert v == pytest.approx(noll_variances(1, 2)[0], rel=1e-4)
    assert v == pytest.approx(0.4489, abs=2e-4)


# --- FFT screens ------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def screens_128():
    """1000 Kolmogorov screens on P = 128 (default 256-pixel FFT grid), with and without
    subharmonics from the same seed (same FFT part)."""
    pupil = Pupil(128, 0.8)
    with_sub = kolmogorov_screens(pupil, D_OVER_R0, batch=1000, seed=11)
    without = kolmogorov_screens(pupil, D_OVER_R0, batch=1000, seed=11, subharmonics=False)
    return pupil, with_sub, without


@pytest.mark.slow
def test_structure_function_matches_kolmogorov(screens_128):
    pupil, with_sub, without = screens_128
    lags = np.array([2, 4, 8, 16, 32, 64])  # pixels, up to D/2
    theory = kolmogorov_structure_function(lags * pupil.pixel_scale, pupil.diameter / D_OVER_R0)
    d = structure_function(with_sub, lags)
    ratio = d.mean(axis=1) / theory
    stderr = d.std(axis=1) / np.sqrt(d.shape[1]) / theory
    # Measured (seed 11): ratios ~ [0.98, 1.00, 1.01, 1.01, 1.01, 1.00]; standard errors with
    # 1000 screens ~ [0.8, 1.0, 1.3, 1.6, 2.1, 2.6] %. The model's ensemble bias is <= 1.5 %
    # plus the band-limit loss at 2 px (-2 %). Tolerances ~ 4 sigma + bias:
    tolerance = np.array([0.05, 0.05, 0.06, 0.07, 0.09, 0.12])
    assert np.all(stderr < tolerance / 3.5), stderr
    np.testing.assert_array_less(np.abs(ratio - 1), tolerance)
    # Without subharmonics the same screens lose 25 % (2 px) to 65 % (D/2) of D(r).
    ratio_no_sub = structure_function(without, lags).mean(axis=1) / theory
    assert np.all(ratio_no_sub < 0.8)
    assert ratio_no_sub[-1] < 0.45


@pytest.mark.slow
def test_tilt_variance_needs_subharmonics(screens_128):
    pupil, with_sub, without = screens_128
    basis = ZernikeBasis(pupil, 2, first=2)
    theory = noll_variances(2, 2, D_OVER_R0)  # 0.4489 (D/r0)^5/3 per axis
    var = (basis.coefficients(with_sub).astype(np.float64) ** 2).mean(axis=0)
    # 1000 screens: standard error of a variance sqrt(2/1000) = 4.5 % per axis; the model's
    # ensemble bias is -2.4 % (exact sum over the sampled spectrum). Measured ~0.96, 0.97.
    np.testing.assert_allclose(var / theory, 1.0, atol=0.15)
    assert var.mean() / theory[0] == pytest.approx(1.0, abs=0.10)
    var_no_sub = (basis.coefficients(without).astype(np.float64) ** 2).mean(axis=0)
    # The FFT grid alone (1.6 m for a 0.8 m pupil) holds only ~22 % of the tilt.
    assert np.all(var_no_sub / theory < 0.4)


@pytest.mark.parametrize("outer_scale", [2.0, 20.0])
def test_von_karman_tilt_against_integral(outer_scale):
    pupil = Pupil(64, 0.8)
    r0 = pupil.diameter / D_OVER_R0
    basis = ZernikeBasis(pupil, 2, first=2)
    screens = von_karman_screens(pupil, D_OVER_R0, outer_scale, batch=1500, seed=3)
    var = (basis.coefficients(screens).astype(np.float64) ** 2).mean()
    theory = tilt_filter_variance(pupil.diameter, r0, outer_scale)
    kolmogorov = noll_variances(1, 2, D_OVER_R0)[0]
    # L0 = 2 m: 0.106 of Kolmogorov; L0 = 20 m: 0.517 (Winker 1991 gives 0.52 for D/L0=0.04).
    assert theory < (0.15 if outer_scale == 2.0 else 0.6) * kolmogorov
    # 1500 screens x 2 axes: standard error 2.6 %; ensemble bias of the sampled spectrum
    # -3 % (L0 = 2 m) / -4.4 % (L0 = 20 m). Measured ratios ~0.96 and ~0.94.
    assert var / theory == pytest.approx(1.0, abs=0.12)


def test_remove_tiptilt_and_piston():
    pupil = Pupil(32, 0.8)
    basis = ZernikeBasis(pupil, 3, first=1)
    s = kolmogorov_screens(pupil, D_OVER_R0, batch=8, seed=1, remove_tiptilt=True)
    c = basis.coefficients(s)
    assert np.abs(c).max() < 1e-4 * pupil.rms(s).min()
    raw = kolmogorov_screens(pupil, D_OVER_R0, batch=8, seed=1, remove_piston=False)
    piston = kolmogorov_screens(pupil, D_OVER_R0, batch=8, seed=1)
    assert np.abs(pupil.aperture_mean(piston)).max() < 1e-5
    assert np.abs(pupil.aperture_mean(raw)).max() > 0.1
    # piston removal only subtracts a constant
    diff = raw - piston
    np.testing.assert_allclose(diff, diff[:, :1, :1] * np.ones_like(diff), atol=1e-4)


def test_screen_shape_dtype_and_grid_size():
    pupil = Pupil(32, 0.8)
    for n in (32, 100, 101):
        s = kolmogorov_screens(pupil, 5.0, batch=3, seed=0, screen_pixels=n)
        assert s.shape == (3, 32, 32) and s.dtype == np.float32
        assert np.all(np.isfinite(s)) and np.all(pupil.rms(s) > 0)


# --- seeds ------------------------------------------------------------------------------------


def test_fft_screen_seeds():
    pupil = Pupil(32, 0.8)
    a = kolmogorov_screens(pupil, 8.0, batch=5, seed=7)
    np.testing.assert_array_equal(a, kolmogorov_screens(pupil, 8.0, batch=5, seed=7))
    assert not np.allclose(a, kolmogorov_screens(pupil, 8.0, batch=5, seed=8))
    assert not np.allclose(a[0], a[1])
    # realization i alone == row i of a batch (also across FFT chunks of a large batch)
    big = kolmogorov_screens(pupil, 8.0, batch=300, seed=7, remove_tiptilt=True)
    for i in (0, 3, 299):
        one = kolmogorov_screens(pupil, 8.0, seed=BatchRNG(7, [i]), remove_tiptilt=True)
        np.testing.assert_array_equal(one[0], big[i])
    np.testing.assert_array_equal(kolmogorov_screens(pupil, 8.0, batch=5, seed=BatchRNG(7, 5)), a)


def test_zernike_screens_span_the_noll_modes_first_to_last():
    """first and last are Noll indices: modes 5..11 give 7 coefficients, and the screens are
    exactly that combination of Z5..Z11 (the least-squares fit recovers the coefficients)."""
    pupil = Pupil(32, 0.8)
    phase, c = zernike_screens(pupil, 6.0, first=5, last=11, batch=3, seed=2)
    assert c.shape == (3, 7)
    basis = ZernikeBasis(pupil, 7, first=5)
    assert list(basis.indices) == list(range(5, 12))
    np.testing.assert_allclose(basis.fit(phase), c, rtol=0, atol=1e-5 * np.abs(c).max())
    # a mode outside the range is absent: fitted jointly with Z5..Z11, Z4 carries nothing
    wider = ZernikeBasis(pupil, 8, first=4).fit(phase)
    assert np.abs(wider[:, 0]).max() < 1e-5 * np.abs(c).max()
    _, one = zernike_screens(pupil, 6.0, first=4, last=4, seed=2)
    assert one.shape == (1, 1)


def test_zernike_and_ar_seeds():
    pupil = Pupil(32, 0.8)
    ph, c = zernike_screens(pupil, 8.0, batch=6, seed=4)
    ph1, c1 = zernike_screens(pupil, 8.0, seed=BatchRNG(4, [5]))
    np.testing.assert_array_equal(c1[0], c[5])
    np.testing.assert_array_equal(ph1[0], ph[5])
    assert not np.allclose(c, zernike_screens(pupil, 8.0, batch=6, seed=5)[1])
    model = ZernikeAR1(wind_speed=10.0)
    run = model.run(50, batch=4, seed=9)
    np.testing.assert_array_equal(run, model.run(50, batch=4, seed=9))
    np.testing.assert_array_equal(model.run(50, seed=BatchRNG(9, [2]))[0], run[2])
    # run == initial + step loop on the same rng
    rng = BatchRNG(9, 4)
    coeffs = [model.initial(4, rng)]
    for _ in range(49):
        coeffs.append(model.step(coeffs[-1], rng))
    np.testing.assert_array_equal(np.stack(coeffs, axis=1), run)
    assert not np.allclose(run, model.run(50, batch=4, seed=10))


def test_frozen_flow_seeds():
    pupil = Pupil(32, 0.8)
    kw = dict(d_over_r0=8.0, wind_speed=7.0, frame_rate=1000.0)
    a = FrozenFlow(pupil, batch=4, seed=3, **kw)
    one = FrozenFlow(pupil, batch=1, seed=BatchRNG(3, [2]), **kw)
    for k in (0, 5, 37):
        np.testing.assert_array_equal(one.phase(k)[0], a.phase(k)[2])
    b = FrozenFlow(pupil, batch=4, seed=4, **kw)
    assert not np.allclose(a.phase(0), b.phase(0))


# --- Zernike-statistics screens ---------------------------------------------------------------


def test_zernike_coefficient_covariance():
    pupil = Pupil(32, 0.8)
    batch = 20000
    _, c = zernike_screens(pupil, D_OVER_R0, batch=batch, seed=2)
    assert c.shape == (batch, 17)
    cov = noll_covariance(17, 4, D_OVER_R0)
    sample = c.T @ c / batch
    norm = np.sqrt(np.outer(np.diag(cov), np.diag(cov)))
    # Normalised sample covariance has standard error <= sqrt(2 / B) = 1.0 %; max over 153
    # entries measured 2.2 %; 5 sigma:
    assert np.abs(sample - cov).max() / norm.max() < 0.05
    assert np.max(np.abs(sample - cov) / norm) < 0.05
    # the Z4-Z11 correlation (-0.514, Noll) is really drawn, not an independent model
    assert cov[0, 7] / norm[0, 7] == pytest.approx(-0.514, abs=1e-3)
    assert sample[0, 7] / norm[0, 7] == pytest.approx(-0.514, abs=0.03)


def test_zernike_phase_variance():
    pupil = Pupil(64, 0.8)
    batch = 4000
    phase, c = zernike_screens(pupil, D_OVER_R0, batch=batch, seed=1)
    theory = (noll_residual(3) - noll_residual(20)) * D_OVER_R0 ** (5 / 3)  # modes 4..20
    assert theory == pytest.approx(noll_variances(17, 4, D_OVER_R0).sum(), rel=1e-10)
    var = pupil.rms(phase) ** 2
    # standard error of the mean measured 0.9 %; the sampled modes on P = 64 are orthonormal
    # to ~0.5 %. Measured ratio 1.004.
    assert var.mean() / theory == pytest.approx(1.0, abs=0.04)
    # the phase is the coefficients' sum of modes
    basis = ZernikeBasis(pupil, 17, first=4)
    np.testing.assert_allclose(basis.coefficients(phase[:20]), c[:20], rtol=0, atol=2e-4)
    # no piston, tip, tilt (sampled-mode leakage measured <= 0.9 % of the RMS on P = 64)
    low = ZernikeBasis(pupil, 3, first=1).coefficients(phase)
    assert np.max(np.abs(low) / pupil.rms(phase)[:, None]) < 0.02
    assert np.all(phase[:, ~pupil.mask] == 0)


def test_zernike_target_rms():
    pupil = Pupil(64, 0.8)
    phase, c = zernike_screens(pupil, D_OVER_R0, batch=10, seed=3, target_rms=1.2)
    np.testing.assert_allclose(pupil.rms(phase), 1.2, rtol=1e-6)
    raw_phase, raw_c = zernike_screens(pupil, D_OVER_R0, batch=10, seed=3)
    scale = c[:, 0] / raw_c[:, 0]
    np.testing.assert_allclose(c, raw_c * scale[:, None], rtol=1e-12)
    np.testing.assert_allclose(scale, 1.2 / pupil.rms(raw_phase), rtol=1e-6)
    basis = ZernikeBasis(pupil, 17, first=4)
    _, c2 = zernike_screens(pupil, D_OVER_R0, batch=10, seed=3, target_rms=1.2, basis=basis)
    np.testing.assert_array_equal(c2, c)


# --- AR(1) dynamics ---------------------------------------------------------------------------


def test_ar1_coefficients_and_covariances():
    n = radial_orders(77, first=2)
    paper = ZernikeAR1(wind_speed=10.0)
    physical = ZernikeAR1(wind_speed=10.0, form="physical")
    assert paper.n_modes == 77 and list(paper.noll_indices[[0, -1]]) == [2, 78]
    np.testing.assert_allclose(paper.correlation, np.exp(-0.3 * (n + 1) * 10.0 / (1000 * 0.8)))
    np.testing.assert_allclose(
        physical.correlation, np.exp(-2 * np.pi * 0.3 * (n + 1) * 10.0 / (1000 * 0.8))
    )
    assert paper.correlation[0] == pytest.approx(np.exp(-0.0075))  # tip, n = 1
    assert physical.correlation[-1] == pytest.approx(np.exp(-2 * np.pi * 0.045))  # n = 11
    cov = noll_covariance(77, 2, 6.0)
    np.testing.assert_allclose(paper.covariance, cov)
    a = paper.correlation
    # C_w = C - A C A^T (stationary), positive definite
    np.testing.assert_allclose(paper.noise_covariance, cov - np.diag(a) @ cov @ np.diag(a))
    np.testing.assert_allclose(
        np.diag(a) @ paper.covariance @ np.diag(a) + paper.noise_covariance, cov, atol=1e-15
    )
    assert np.linalg.eigvalsh(paper.noise_covariance).min() > 0
    assert np.all(np.diag(paper.noise_covariance) < np.diag(cov))


@pytest.mark.parametrize(("form", "wind_speed"), [("physical", 20.0), ("paper", 50.0)])
def test_ar1_long_run_statistics(form, wind_speed):
    model = ZernikeAR1(wind_speed=wind_speed, form=form)
    batch, frames = 4, 20000
    run = model.run(frames, batch=batch, seed=5)
    a = model.correlation
    var_theory = np.diag(model.covariance)
    var = (run**2).mean(axis=(0, 1))
    lag1 = (run[:, 1:] * run[:, :-1]).mean(axis=(0, 1)) / var
    n_samples = batch * frames
    # AR(1) sampling theory: var of a variance estimate 2 s^4 (1 + a^2) / (1 - a^2) / N, of a
    # lag-1 autocorrelation (1 - a^2) / N. Tolerance 5 sigma per mode (77 modes).
    sigma_var = np.sqrt(2 * (1 + a**2) / (1 - a**2) / n_samples)
    sigma_lag = np.sqrt((1 - a**2) / n_samples)
    np.testing.assert_array_less(np.abs(var / var_theory - 1), 5 * sigma_var)
    np.testing.assert_array_less(np.abs(lag1 - a), 5 * sigma_lag)
    # the correlated pair Z2-Z8 (same m = 1, corr ~ -0.5 in Noll) keeps its covariance
    cross = (run[..., 0] * run[..., 6]).mean() / np.sqrt(var_theory[0] * var_theory[6])
    theory = model.covariance[0, 6] / np.sqrt(var_theory[0] * var_theory[6])
    assert theory < -0.2  # -0.27
    assert cross == pytest.approx(theory, abs=5 * sigma_var[0])
    # the tolerance is meaningful: the paper's printed sign, C_w = A C A^T - C, is negative
    # definite (no such noise exists), and the other form's a_i lie far outside it
    wrong = np.diag(a) @ model.covariance @ np.diag(a) - model.covariance
    assert np.linalg.eigvalsh(wrong).max() < 0
    other = ZernikeAR1(wind_speed=wind_speed, form="paper" if form == "physical" else "physical")
    assert np.all(np.abs(other.correlation - a) > 10 * sigma_lag)


def test_ar1_phase_on_pupil():
    model = ZernikeAR1(wind_speed=10.0, max_radial_order=3)
    assert model.n_modes == 9
    pupil = Pupil(32, 0.8)
    c = model.initial(3, seed=1)
    phase = model.phase(c, pupil)
    np.testing.assert_array_equal(phase, ZernikeBasis(pupil, 9, first=2).phase(c))
    with pytest.raises(ValueError, match="diameter"):
        model.phase(c, Pupil(32, 1.0))
    with pytest.raises(TypeError, match="rng"):
        model.step(c, 3)


# --- frozen flow ------------------------------------------------------------------------------


def test_frozen_flow_integer_shift_is_exact():
    pupil = Pupil(32, 1.0)  # dx = 1/32 m exactly
    dx = pupil.pixel_scale
    ff = FrozenFlow(
        pupil, 8.0, wind_speed=2 * dx * 500, frame_rate=500.0, batch=3, seed=1,
        remove_piston=False,
    )  # fmt: skip
    assert ff.pixels_per_frame == 2.0
    strip = ff.screen
    L, P = ff.length_pixels, pupil.n_pix
    assert strip.shape == (3, P, L)
    for k in (0, 1, 7, 30):
        s = 2 * k
        np.testing.assert_array_equal(ff.phase(k), strip[..., L - P - s : L - s])
    # features move towards +x: column j at frame 0 is column j + 2 at frame 1
    np.testing.assert_array_equal(ff.phase(1)[..., 2:], ff.phase(0)[..., :-2])
    # other directions are flips / transposes of the same motion
    kw = dict(wind_speed=2 * dx * 500, frame_rate=500.0, batch=3, seed=1, remove_piston=False)
    for direction, axis, sign in ((90, -2, 1), (180, -1, -1), (270, -2, -1)):
        f2 = FrozenFlow(pupil, 8.0, direction_deg=direction, **kw)
        ahead, behind = np.arange(2, P), np.arange(P - 2)
        if sign < 0:
            ahead, behind = behind, ahead
        p0, p1 = f2.phase(0), f2.phase(1)
        np.testing.assert_array_equal(np.take(p1, ahead, axis), np.take(p0, behind, axis))
        assert not np.array_equal(np.take(p1, behind, axis), np.take(p0, ahead, axis))
    # with the default piston removal, frames differ from the raw windows by a constant only
    fp = FrozenFlow(pupil, 8.0, **{**kw, "remove_piston": True})
    d = ff.phase(3) - fp.phase(3)
    np.testing.assert_allclose(d, d[:, :1, :1] * np.ones_like(d), atol=1e-4)


def test_frozen_flow_wraps_periodically_without_subharmonics():
    pupil = Pupil(32, 1.0)
    dx = pupil.pixel_scale
    ff = FrozenFlow(
        pupil, 8.0, wind_speed=dx * 100, frame_rate=100.0, batch=2, seed=4,
        length_pixels=64, subharmonics=False, remove_piston=False,
    )  # fmt: skip
    # one pixel per frame, period 64 pixels: frame 64 is frame 0 again, seamlessly
    np.testing.assert_array_equal(ff.phase(64), ff.phase(0))
    np.testing.assert_array_equal(ff.phase(40)[..., 8:], ff.phase(32)[..., :-8])


def test_frozen_flow_subpixel_shift_is_fourier_exact():
    pupil = Pupil(32, 1.0)
    dx = pupil.pixel_scale
    ff = FrozenFlow(
        pupil, 8.0, wind_speed=0.3 * dx * 1000, frame_rate=1000.0, batch=2, seed=2,
        subharmonics=False, remove_piston=False,
    )  # fmt: skip
    strip = ff.screen.astype(np.float64)
    L, P = ff.length_pixels, pupil.n_pix
    spec = np.fft.rfft(strip, axis=-1)
    freq = np.fft.rfftfreq(L)
    for k in (1, 3, 7, 250):
        s = ff.shift(k)
        assert s == pytest.approx(0.3 * k, rel=1e-12)
        shifted = np.fft.irfft(spec * np.exp(-2j * np.pi * freq * s), n=L, axis=-1)
        expected = np.take(shifted, np.arange(L - P, L), axis=-1)
        np.testing.assert_allclose(ff.phase(k), expected, rtol=0, atol=1e-5 * strip.std())


def test_frozen_flow_window_statistics():
    pupil = Pupil(64, 0.8)
    dx = pupil.pixel_scale
    # 0.5 pixel per frame: even frames are integer shifts, odd ones half-pixel shifts
    ff = FrozenFlow(pupil, D_OVER_R0, wind_speed=0.5 * dx * 1000, frame_rate=1000.0,
                    batch=250, seed=6, length_pixels=256)  # fmt: skip
    lags = np.array([1, 2, 8, 32])
    theory = kolmogorov_structure_function(lags * dx, pupil.diameter / D_OVER_R0)
    whole = ff.phase(0)
    half = ff.phase(1)  # shifted by 0.5 px: needs exact interpolation
    far = ff.phase(301)  # 150.5 px later: mostly new turbulence
    d_whole = structure_function(whole, lags).mean(axis=1)
    d_half = structure_function(half, lags).mean(axis=1)
    d_far = structure_function(far, lags).mean(axis=1)
    # Windows at any shift have the screen's statistics. Band-limit factor at 1 px 0.93.
    # 250 screens: standard errors ~1.2 % (1 px) to 3.5 % (32 px); tolerance ~4 sigma.
    band = np.array([0.927, 0.980, 1.0, 1.0])
    for d in (d_whole, d_half, d_far):
        np.testing.assert_allclose(d / (theory * band), 1.0, atol=0.12)
    # Fourier shift keeps the small-scale power of the same screen (measured < 0.3 %);
    # bilinear interpolation at half a pixel would lose ~20 % of D(1 px).
    assert d_half[0] / d_whole[0] == pytest.approx(1.0, abs=0.01)
    bilinear = 0.5 * (whole[..., 1:] + whole[..., :-1])
    assert structure_function(bilinear, lags[:1]).mean() / d_whole[0] < 0.9


# --- bad input --------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("call", "exc", "name"),
    [
        (lambda p: kolmogorov_screens(p, -1.0), ValueError, "d_over_r0"),
        (lambda p: kolmogorov_screens(p, 0.0), ValueError, "d_over_r0"),
        (lambda p: kolmogorov_screens(p, 5.0, batch=0), ValueError, "batch"),
        (lambda p: kolmogorov_screens(p, 5.0, batch=1.5), TypeError, "batch"),
        (lambda p: kolmogorov_screens(p, 5.0, outer_scale=0.0), ValueError, "outer_scale"),
        (lambda p: kolmogorov_screens(p, 5.0, outer_scale=-3.0), ValueError, "outer_scale"),
        (lambda p: kolmogorov_screens(p, 5.0, screen_pixels=8), ValueError, "screen_pixels"),
        (lambda p: kolmogorov_screens(p, 5.0, batch=2, seed=BatchRNG(0, 3)), ValueError, "rng"),
        (lambda p: kolmogorov_screens(p, 5.0, seed=1.5), TypeError, "seed"),
        (lambda p: kolmogorov_screens("pupil", 5.0), TypeError, "pupil"),
        (lambda p: von_karman_screens(p, 5.0, None), ValueError, "outer_scale"),
        (lambda p: zernike_screens(p, 5.0, first=1), ValueError, "first"),
        (lambda p: zernike_screens(p, 5.0, last=3), ValueError, "last"),
        (lambda p: zernike_screens(p, 5.0, n_modes=20), TypeError, "last"),
        (lambda p: zernike_screens(p, 5.0, first=5, last=4), ValueError, "last"),
        (lambda p: zernike_screens(p, -5.0), ValueError, "d_over_r0"),
        (lambda p: zernike_screens(p, 5.0, target_rms=0.0), ValueError, "target_rms"),
        (lambda p: zernike_screens(p, 5.0, basis=ZernikeBasis(p, 5, 4)), ValueError, "basis"),
        (lambda p: ZernikeAR1(wind_speed=10.0, form="exact"), ValueError, "form"),
        (lambda p: ZernikeAR1(wind_speed=0.0), ValueError, "wind_speed"),
        (lambda p: ZernikeAR1(wind_speed=5.0, d_over_r0=-6.0), ValueError, "d_over_r0"),
        (lambda p: ZernikeAR1(wind_speed=5.0, frame_rate=0.0), ValueError, "frame_rate"),
        (lambda p: ZernikeAR1(wind_speed=5.0, max_radial_order=0), ValueError, "max_radial"),
        (lambda p: ZernikeAR1(wind_speed=5.0).run(0), ValueError, "n_frames"),
        (lambda p: ZernikeAR1(wind_speed=5.0).initial(0), ValueError, "batch"),
        (
            lambda p: ZernikeAR1(wind_speed=5.0).step(np.zeros((2, 3)), BatchRNG(0, 2)),
            ValueError,
            "coefficients",
        ),  # fmt: skip
        (lambda p: FrozenFlow(p, 5.0, 10.0, 1000.0, direction_deg=45), ValueError, "direction"),
        (lambda p: FrozenFlow(p, 5.0, -1.0, 1000.0), ValueError, "wind_speed"),
        (lambda p: FrozenFlow(p, 5.0, 1.0, 0.0), ValueError, "frame_rate"),
        (lambda p: FrozenFlow(p, 5.0, 1.0, 100.0, length_pixels=20), ValueError, "length"),
        (lambda p: FrozenFlow(p, 5.0, 1.0, 100.0, batch=0), ValueError, "batch"),
        (lambda p: FrozenFlow(p, 5.0, 1.0, 100.0, outer_scale=0), ValueError, "outer_scale"),
        (lambda p: FrozenFlow(p, 5.0, 1.0, 100.0).phase(1.5), TypeError, "frame"),
    ],
)
def test_bad_input_names_the_argument(call, exc, name):
    with pytest.raises(exc, match=name):
        call(Pupil(16, 0.8))


@pytest.mark.parametrize("direction", [0, 90, 180, 270])
@pytest.mark.parametrize("subharmonics", [True, False])
def test_frozen_flow_rows_at_their_own_frames_are_each_alone(direction, subharmonics):
    """``phase_rows``: each realization at a frame of its own (integer and sub-pixel shifts
    in one batch) is ``phase(frame)`` of that realization, bit for bit; ``replace_rows``
    gives a row another flow's realization, the other rows untouched."""
    pupil = Pupil(32, 0.8)
    kw = dict(wind_speed=3.3, frame_rate=1000.0, direction_deg=direction,
              subharmonics=subharmonics)  # fmt: skip
    ff = FrozenFlow(pupil, 6.0, batch=4, seed=BatchRNG(2, [0, 1, 2, 3]), **kw)
    frames = np.array([0, 7, 3, 40])  # 0, 0.924, 0.396 and 5.28 px at 0.132 px per frame
    assert (frames * ff.pixels_per_frame % 1 == 0).any()
    assert (frames * ff.pixels_per_frame % 1 != 0).any()
    rows = ff.phase_rows(frames)
    assert rows.dtype == np.float32 and rows.shape == (4, 32, 32)
    for b, k in enumerate(frames):
        np.testing.assert_array_equal(rows[b].view(np.uint32), ff.phase(int(k))[b].view(np.uint32))
    some = ff.phase_rows(frames[[3, 1]], np.array([3, 1]))
    np.testing.assert_array_equal(some, rows[[3, 1]])
    other = FrozenFlow(pupil, 6.0, batch=2, seed=BatchRNG(2, [10, 11]), **kw)
    ff.replace_rows(np.array([2, 0]), other)
    after = ff.phase_rows(frames)
    np.testing.assert_array_equal(after[[2, 0]], other.phase_rows(frames[[2, 0]]))
    np.testing.assert_array_equal(after[[1, 3]], rows[[1, 3]])
    with pytest.raises(ValueError, match="replace_rows"):
        ff.replace_rows(np.array([1]), FrozenFlow(pupil, 5.0, batch=1, **kw))
    with pytest.raises(ValueError, match="frames"):
        ff.phase_rows(frames[:2])


def test_frozen_flow_rows_against_an_independent_fourier_shift():
    """Each row of ``phase_rows`` (integer and sub-pixel shifts in one batch) against the
    strip shifted by numpy.fft in float64: ``S(i, L - P + j - s_k)``, the class's definition."""
    pupil = Pupil(32, 0.8)
    ff = FrozenFlow(pupil, 6.0, wind_speed=3.3, frame_rate=1000.0, batch=3,
                    seed=BatchRNG(4, [0, 1, 2]), subharmonics=False,
                    remove_piston=False)  # fmt: skip
    frames = np.array([0, 25, 7])  # 0, 3.3 and 0.924 px at 0.132 px per frame
    rows = ff.phase_rows(frames)
    strip = ff.screen.astype(np.float64)  # (B, P, L), periodic along x
    p, length = 32, ff.length_pixels
    freq = np.fft.rfftfreq(length)
    for b, k in enumerate(frames):
        s = k * 3.3 / (1000.0 * pupil.pixel_scale)
        n, frac = int(np.floor(s)), s - np.floor(s)
        shifted = np.fft.irfft(np.fft.rfft(strip[b]) * np.exp(-2j * np.pi * freq * frac), n=length)
        want = shifted[:, (length - p - n + np.arange(p)) % length]
        np.testing.assert_allclose(rows[b], want, rtol=0, atol=2e-5 * np.abs(want).max())
