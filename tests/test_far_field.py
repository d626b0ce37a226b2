"""Far field: PSF against the Airy pattern, Maréchal, and the metrics J1..J4."""

import numpy as np
import pytest
from scipy.special import j0, j1

from dspgd.optics.far_field import METRICS, FarField, evaluate_metric, get_metric
from dspgd.optics.pupil import Pupil
from dspgd.optics.zernike import ZernikeBasis

PUPIL = Pupil(128, 0.8)
FF = FarField(PUPIL, padding=2)


def test_diffraction_limited_psf_is_airy():
    psf = FF.diffraction_limited_psf
    c = FF.size // 2
    assert psf[c, c] == pytest.approx(1.0, abs=1e-6)
    assert psf.max() == pytest.approx(1.0, abs=1e-6)
    r = FF.coords[c : c + 24]  # lambda/D along +x
    x = np.pi * r
    airy = np.where(x == 0, 1.0, (2 * j1(np.where(x == 0, 1, x)) / np.where(x == 0, 1, x)) ** 2)
    # pixelated 128-sample disc: agreement to 3e-3 of the peak out to 12 lambda/D
    np.testing.assert_allclose(psf[c, c : c + 24], airy, atol=3e-3)


def test_energy_conservation():
    ph = ZernikeBasis(PUPIL, 10, first=2).phase(np.ones(10) * 0.3)
    psf = FF.psf(ph)
    # Parseval: sum |FFT|^2 = Q^2 sum |E|^2, normalised by (sum A)^2
    expected = FF.size**2 * PUPIL.n_valid / PUPIL.n_valid**2
    assert psf.sum(dtype=np.float64) == pytest.approx(expected, rel=1e-5)


def test_marechal():
    rng = np.random.default_rng(4)
    basis = ZernikeBasis(PUPIL, 20, first=4)
    for sigma in (0.05, 0.1, 0.2, 0.3):
        a = rng.normal(size=(8, 20))
        a *= sigma / np.sqrt((a**2).sum(axis=1, keepdims=True))
        ph = basis.phase(a)
        s = FF.on_axis_strehl(ph)
        rms = PUPIL.rms(ph)
        # exp(-sigma^2) holds to O(sigma^4): within 0.5 % of S at 0.3 rad
        np.testing.assert_allclose(s, np.exp(-(rms**2)), rtol=5e-3)
        np.testing.assert_allclose(FF.strehl(FF.psf(ph)), s, rtol=2e-2)


def test_on_axis_equals_psf_axis_value():
    ph = ZernikeBasis(PUPIL, 20, first=2).phase(np.random.default_rng(5).normal(0, 0.4, (3, 20)))
    np.testing.assert_allclose(FF.axis_value(FF.psf(ph)), FF.on_axis_strehl(ph), rtol=1e-5)


def test_power_in_bucket_airy_encircled_energy():
    dl = FF.diffraction_limited_psf
    for r in (1.22, 2.23):
        x = np.pi * r
        ee = 1 - j0(x) ** 2 - j1(x) ** 2  # Rayleigh's encircled energy of the Airy pattern
        assert FF.power_in_bucket(dl, r) == pytest.approx(ee, abs=0.01)


def test_metric_senses_and_response_to_defocus():
    basis = ZernikeBasis(PUPIL, 1, first=4)
    ph = basis.phase(np.array([[0.0], [0.5], [1.0]]))
    psf = FF.psf(ph)
    for name in ("sharpness", "power_in_bucket", "strehl", "on_axis_strehl"):
        v = evaluate_metric(FF, name, ph)
        assert get_metric(name).maximize
        assert v[0] > v[1] > v[2], name
    j1v = FF.mean_square_radius(psf)
    assert not get_metric("J1").maximize
    assert j1v[0] < j1v[1] < j1v[2]
    assert np.all(FF.mean_square_radius(psf, power=1) < np.sqrt(j1v) + 1e-9)
    assert FF.sharpness(FF.diffraction_limited_psf[None])[0] == pytest.approx(1.0)
    assert set(("J1", "J2", "J3", "J4")) <= set(METRICS)


def test_centroid_about_tilt():
    """J1 is taken about the centroid: a pure tilt does not change it."""
    basis = ZernikeBasis(PUPIL, 2, first=2)
    tilt = basis.phase(np.array([[0.0, 0.0], [2.0, 0.0]]))
    j1v = FF.mean_square_radius(FF.psf(tilt))
    assert j1v[1] == pytest.approx(j1v[0], rel=0.02)


def test_batched_equals_one_by_one():
    ph = ZernikeBasis(PUPIL, 20, first=2).phase(np.random.default_rng(6).normal(0, 0.5, (5, 20)))
    np.testing.assert_array_equal(FF.psf(ph), np.stack([FF.psf(x) for x in ph]))


def test_bad_metric_name():
    with pytest.raises(ValueError, match="metric='J5'"):
        get_metric("J5")


def test_peak_strehl_ignores_tilt_and_two_pi_steps():
    basis = ZernikeBasis(PUPIL, 2, first=2)
    tilt = basis.phase(np.array([[3.3, -1.7]]))
    assert FF.peak_strehl(tilt)[0] == pytest.approx(1.0, abs=2e-3)
    assert FF.on_axis_strehl(tilt)[0] < 0.01
    ph = ZernikeBasis(PUPIL, 10, first=4).phase(np.random.default_rng(7).normal(0, 0.2, (1, 10)))
    stepped = ph + np.where(PUPIL.xy[0] > 0.1, 2 * np.pi, 0.0).astype(np.float32)
    np.testing.assert_allclose(FF.peak_strehl(stepped), FF.peak_strehl(ph), rtol=1e-5)
    # the exact peak bounds the sampled one from above, and by little (2x padding: < 5 %)
    s = FF.strehl(FF.psf(ph))
    assert FF.peak_strehl(ph)[0] >= s[0] - 1e-6
    assert FF.peak_strehl(ph)[0] == pytest.approx(s[0], rel=0.05)


def test_peak_and_on_axis_share_one_field():
    """The diagnostics' pair: the peak bit for bit that of ``peak_strehl``; the on-axis value
    against the float64 sum ``|sum A exp(i phi)|^2 / (sum A)^2`` (and ``on_axis_strehl``),
    from a nearly flat wavefront to one whose on-axis Strehl is ~2e-4."""
    from dspgd.optics.turbulence import kolmogorov_screens

    base = kolmogorov_screens(PUPIL, 6.0, batch=6, seed=2)
    mask = PUPIL.mask
    for scale in (0.1, 1.0, 3.0):
        ph = (base * scale).astype(np.float32)
        peak, on_axis = FF.peak_and_on_axis_strehl(ph)
        np.testing.assert_array_equal(peak, FF.peak_strehl(ph))
        exact = np.abs(np.exp(1j * ph[:, mask].astype(np.float64)).sum(axis=-1)) ** 2
        exact /= mask.sum() ** 2
        np.testing.assert_allclose(on_axis, exact, rtol=2e-7, atol=1e-10)
        np.testing.assert_allclose(on_axis, FF.on_axis_strehl(ph), rtol=2e-7, atol=1e-10)
        assert on_axis.shape == (6,) and peak.shape == (6,)
    assert on_axis.min() < 1e-3  # the strongest case does reach a faint axis
