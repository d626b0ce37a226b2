"""Tests of the point-diffraction interferometer against an independent float64 model."""

from __future__ import annotations

import numpy as np
import pytest

from dspgd.optics.pupil import Pupil
from dspgd.optics.zernike import ZernikeBasis
from dspgd.random import as_batch_rng
from dspgd.sensors.point_diffraction import (
    PINHOLE_OVERSAMPLING,
    PDIReading,
    PointDiffractionInterferometer,
    pinhole_transmission,
)
from dspgd.sensors.regions import block_regions

# --- independent reference implementation (float64, numpy.fft, centred layout) ----------


def _centred_pinhole(p: int, q: int, diameter: float) -> np.ndarray:
    """Pinhole transmission on the centred (fftshifted) Q x Q focal grid by brute force: the
    fraction of the s x s sub-pixel centres of every pixel inside the disc."""
    s = PINHOLE_OVERSAMPLING
    pix = p / q  # lambda/D
    sub = ((np.arange(q * s) + 0.5) / s - 0.5 - q // 2) * pix  # sub-sample coordinates
    inside = (sub[:, None] ** 2 + sub[None, :] ** 2) <= (diameter / 2) ** 2
    return inside.reshape(q, s, q, s).mean(axis=(1, 3))


def _filter(field: np.ndarray, mask: np.ndarray, pinhole: np.ndarray) -> np.ndarray:
    """E_ref = IFFT[pinhole * FFT[E]] with E centred in the padded grid, cropped, masked."""
    p, q = field.shape[-1], pinhole.shape[-1]
    o = (q - p) // 2
    pad = np.zeros(field.shape[:-2] + (q, q), dtype=np.complex128)
    pad[..., o : o + p, o : o + p] = field
    spec = np.fft.fftshift(np.fft.fft2(pad), axes=(-2, -1))
    back = np.fft.ifft2(np.fft.ifftshift(spec * pinhole, axes=(-2, -1)))
    return back[..., o : o + p, o : o + p] * mask


def _reference_image(phase, amplitude, mask, diameter, padding, t, g=1.0):
    p = mask.shape[0]
    q = int(round(padding * p))
    pinhole = _centred_pinhole(p, q, diameter)
    e = amplitude * mask * np.exp(1j * np.asarray(phase, dtype=np.float64))
    ref = _filter(e, mask, pinhole)
    return np.abs(t * e + g * ref) ** 2


# --- fixtures -------------------------------------------------------------------------


@pytest.fixture(scope="module")
def pupil64():
    return Pupil(64)


@pytest.fixture(scope="module")
def pupil128():
    return Pupil(128)


def _aberrations(pupil: Pupil, batch: int, rms: float, seed: int, n_modes: int = 35):
    """Random Zernike phases (modes 2..n_modes+1), each scaled to ``rms`` rad RMS."""
    zb = ZernikeBasis(pupil, n_modes, first=2)
    c = np.random.default_rng(seed).standard_normal((batch, n_modes))
    c *= rms / np.linalg.norm(c, axis=1, keepdims=True)
    return zb.phase(c)


def _tilt(pupil: Pupil, cycles: float) -> np.ndarray:
    """x tilt of ``cycles`` waves across D (moves the spot by ``cycles`` lambda/D)."""
    x, _ = pupil.xy
    return (2 * np.pi * cycles * x / pupil.diameter).astype(np.float32)[None]


# --- comparisons with the independent model ---------------------------------------------


@pytest.mark.parametrize("method", ["fft", "mft"])
@pytest.mark.parametrize(("diameter", "padding"), [(1.0, 2), (2.5, 2), (1.7, 3), (1.0, 2.5)])
def test_matches_independent_float64(pupil64, method, diameter, padding):
    pupil = pupil64
    t = 0.45
    pdi = PointDiffractionInterferometer(
        pupil, pinhole_diameter=diameter, padding=padding, transmission=t, method=method
    )
    phase = np.concatenate(
        [_aberrations(pupil, 2, 1.0, seed=4), _tilt(pupil, 0.3), _tilt(pupil, 3.0)]
    )
    rng = np.random.default_rng(5)
    amplitude = (0.8 + 0.4 * rng.random((4, 64, 64))).astype(np.float32)
    got = pdi.interferogram(phase, amplitude)
    assert got.shape == (4, 64, 64) and got.dtype == np.float32
    want = _reference_image(phase, amplitude, pupil.mask, diameter, padding, t)
    scale = want.max()
    np.testing.assert_allclose(got, want, rtol=1e-4, atol=1e-5 * scale)
    assert np.all(got[:, ~pupil.mask] == 0)


def test_pinhole_transmission_matches_brute_force():
    p, q = 64, 128
    for d in (1.0, 3.3, 10.0):
        mine = np.fft.fftshift(pinhole_transmission(q, p / q, d))
        np.testing.assert_allclose(mine, _centred_pinhole(p, q, d), atol=1e-7)
        # total transmission = disc area in focal pixels (edge supersampled: < 1 %)
        area = np.pi * d**2 / 4 / (p / q) ** 2
        tol = 0.01 if d >= 3 else 0.1
        assert abs(mine.sum() / area - 1) < tol


def test_matched_transmission(pupil64):
    pupil = pupil64
    pdi = PointDiffractionInterferometer(pupil)  # transmission="matched", gain 1
    q = 2 * 64
    ref_flat = _filter(pupil.mask.astype(complex), pupil.mask, _centred_pinhole(64, q, 1.0))
    mean_ref = np.abs(ref_flat[pupil.mask]).mean()
    assert pdi.reference_gain == 1.0
    assert pdi.transmission == pytest.approx(mean_ref, rel=1e-5)
    assert 0.2 < pdi.transmission < 0.6  # a 1 lambda/D pinhole passes about half
    np.testing.assert_allclose(pdi.reference_flat, ref_flat, atol=1e-5)
    # gain matched to a given t instead
    g = PointDiffractionInterferometer(pupil, transmission=0.3, reference_gain="matched")
    assert g.reference_gain * mean_ref == pytest.approx(0.3, rel=1e-5)


# --- physics -----------------------------------------------------------------------------


@pytest.mark.parametrize("method", ["fft", "mft"])
def test_piston_invariance(pupil64, method):
    pdi = PointDiffractionInterferometer(pupil64, method=method, transmission=0.5)
    phase = _aberrations(pupil64, 3, 1.0, seed=7)
    a = pdi.interferogram(phase)
    b = pdi.interferogram(phase + np.float32(1.3))
    np.testing.assert_allclose(b, a, rtol=2e-5, atol=2e-6 * a.max())


@pytest.mark.parametrize("t", [0.3, 1.0])
def test_huge_pinhole_gives_flat_field(pupil64, t):
    # a pinhole wider than the whole focal grid (+-P/2 lambda/D) passes everything: E_ref = E
    pdi = PointDiffractionInterferometer(pupil64, pinhole_diameter=200.0, transmission=t)
    assert np.all(pdi.pinhole == 1.0)
    phase = _aberrations(pupil64, 2, 1.5, seed=1)
    amp = (0.5 + np.random.default_rng(0).random((64, 64))).astype(np.float32)
    img = pdi.interferogram(phase, amp)
    want = np.broadcast_to((t + 1) ** 2 * (amp * pupil64.mask) ** 2, img.shape)
    np.testing.assert_allclose(img, want, rtol=1e-5, atol=1e-6)
    # with transmission="matched" the plate then matches the full beam: t = 1
    assert PointDiffractionInterferometer(pupil64, pinhole_diameter=200.0).transmission == (
        pytest.approx(1.0, rel=1e-6)
    )


def test_large_pinhole_approaches_flat_field(pupil128):
    # 64 lambda/D >> PSF: only the hard-edge diffraction ringing is cut (~1 % of the light)
    t = 0.3
    pdi = PointDiffractionInterferometer(pupil128, pinhole_diameter=64.0, transmission=t)
    zb = ZernikeBasis(pupil128, 3, first=4)
    img = pdi.interferogram(zb.phase(np.array([[1.0, 0.5, -0.5]])))[0][pupil128.mask]
    assert img.mean() == pytest.approx((1 + t) ** 2, rel=0.015)
    assert np.median(img) == pytest.approx((1 + t) ** 2, rel=0.005)


def test_flat_wavefront_maximises_every_region(pupil128):
    pupil = pupil128
    regions = block_regions(pupil, 32)
    pdi = PointDiffractionInterferometer(pupil, regions=regions)
    flat = pdi.measure(np.zeros((1, 128, 128), np.float32), return_image=True)
    zb = ZernikeBasis(pupil, 10, first=2)
    singles = zb.phase(np.eye(10)[[2, 4, 6]])  # 1 rad RMS defocus, astigmatism, coma
    phase = np.concatenate([_aberrations(pupil, 6, 1.0, seed=11), singles])
    got = pdi.measure(phase, return_image=True)
    valid = regions.valid
    # every (illuminated) region and every pixel is darker than for the flat wavefront
    assert np.all(got.intensity[:, valid] < flat.intensity[:, valid])
    assert np.all(got.interferogram <= flat.interferogram * (1 + 1e-5) + 1e-7)
    # and substantially so in total: 1 rad RMS costs 30-50 % of the light
    ratio = got.total / flat.total
    assert np.all(ratio < 0.7) and np.all(ratio > 0.4)
    # small aberrations lose less than large ones (monotone along a ray)
    totals = [pdi.measure(s * phase[:1]).total[0] for s in (0.0, 0.25, 0.5, 1.0)]
    assert np.all(np.diff(totals) < 0)


def test_small_phase_is_quadratic(pupil64):
    """For small phi, dI = (tA phi + g psi)^2 - (tA + g R0)(tA phi^2 + g chi) + O(phi^4), with
    R0, psi, chi the pinhole-filtered A, A phi, A phi^2 (real: the pinhole is symmetric)."""
    pupil = pupil64
    t = 0.4
    regions = block_regions(pupil, 8)
    pdi = PointDiffractionInterferometer(pupil, transmission=t, regions=regions)
    zb = ZernikeBasis(pupil, 10, first=2)
    shape = zb.phase(np.array([[0.3, -0.2, 0.6, 0.0, 0.4, -0.5, 0.2, 0.0, 0.3, 0.1]]))[0]
    eps = 0.03
    base = pdi.measure(np.zeros((1, 64, 64), np.float32)).intensity[0]
    plus = pdi.measure(eps * shape[None]).intensity[0] - base
    minus = pdi.measure(-eps * shape[None]).intensity[0] - base
    # the same to float32 noise: no linear term
    np.testing.assert_allclose(plus, minus, atol=2e-3 * np.abs(plus).max())
    # independent second-order prediction
    a = pupil.mask.astype(np.float64)
    pin = _centred_pinhole(64, 128, 1.0)
    r0, psi, chi = (_filter(a * f, pupil.mask, pin).real for f in (1.0, shape, shape**2))
    d2 = (t * a * shape + psi) ** 2 - (t * a + r0) * (t * a * shape**2 + chi)
    predicted = regions.apply(eps**2 * d2[None])[0]
    valid = regions.valid
    np.testing.assert_allclose(plus[valid], predicted[valid], atol=5e-3 * np.abs(predicted).max())
    assert predicted[valid].sum() < 0 and plus[valid].sum() < 0


def test_tilt_fringes_plane_reference(pupil128):
    # a 0.5 lambda/D pinhole sits inside the central focal pixel: the reference is a plane
    # wave, so a tilt of m lambda/D gives exactly straight cos fringes with m periods across D
    pupil = pupil128
    t = 0.5
    pdi = PointDiffractionInterferometer(pupil, pinhole_diameter=0.5, transmission=t)
    assert np.count_nonzero(pdi.pinhole) == 1
    x, _ = pupil.xy
    m = pupil.mask
    img = pdi.interferogram(_tilt(pupil, 4.0))[0][m].astype(np.float64)
    ref = _filter(np.exp(1j * _tilt(pupil, 4.0)[0]) * m, m, _centred_pinhole(128, 256, 0.5))
    c_ref = ref[m].mean()  # constant over the aperture
    assert np.abs(ref[m] - c_ref).max() < 1e-12
    k = 2 * np.pi * 4.0 * x[m] / pupil.diameter
    design = np.stack([np.ones_like(k), np.cos(k), np.sin(k)], axis=1)
    coef, *_ = np.linalg.lstsq(design, img, rcond=None)
    residual = img - design @ coef
    amp = np.hypot(coef[1], coef[2])
    assert residual.std() < 1e-4 * amp
    # I = t^2 + |E_ref|^2 + 2 t |E_ref| cos(phi - arg E_ref)
    assert coef[0] == pytest.approx(t**2 + abs(c_ref) ** 2, rel=1e-5)
    assert amp == pytest.approx(2 * t * abs(c_ref), rel=1e-4)
    assert abs((coef[1] + 1j * coef[2]) / amp - c_ref / abs(c_ref)) < 1e-3
    # a neighbouring fringe frequency does not fit
    k3 = 2 * np.pi * 3.0 * x[m] / pupil.diameter
    d3 = np.stack([np.ones_like(k3), np.cos(k3), np.sin(k3)], axis=1)
    res3 = img - d3 @ np.linalg.lstsq(d3, img, rcond=None)[0]
    assert res3.std() > 0.3 * amp


def test_small_tilt_fringe_identity(pupil64):
    # I = t^2 A^2 + |E_ref|^2 + 2 t A |E_ref| cos(phi - arg E_ref), E_ref from the
    # independent model, for a tilt smaller than the pinhole (0.3 lambda/D, 1 lambda/D hole)
    pupil = pupil64
    t = 0.4
    pdi = PointDiffractionInterferometer(pupil, transmission=t)
    phi = _tilt(pupil, 0.3)[0].astype(np.float64)
    m = pupil.mask
    ref = _filter(np.exp(1j * phi) * m, m, _centred_pinhole(64, 128, 1.0))
    expected = t**2 * m + np.abs(ref) ** 2 + 2 * t * m * np.abs(ref) * np.cos(phi - np.angle(ref))
    img = pdi.interferogram(phi[None])[0]
    np.testing.assert_allclose(img[m], expected[m], rtol=1e-4)
    # the reference follows the small tilt only partly: the fringe term varies across x
    assert np.ptp(np.cos(phi - np.angle(ref))[m]) > 0.1


# --- batching, detector, reading -------------------------------------------------------


class _GaussianDetector:
    """Stand-in for sensors.detector.Detector: additive Gaussian noise, one stream per row."""

    def read(self, image, rng, **exposure):
        r = as_batch_rng(rng, image.shape[0], stream=3)
        return image + 0.01 * r.standard_normal(image.shape[1:], dtype=np.float32)


@pytest.mark.parametrize("method", ["fft", "mft"])
def test_batched_equals_one_by_one(pupil64, method):
    regions = block_regions(pupil64, 8)
    pdi = PointDiffractionInterferometer(pupil64, regions=regions, method=method)
    phase = _aberrations(pupil64, 5, 1.0, seed=3)
    batch = pdi.measure(phase, return_image=True)
    for b in range(5):
        one = pdi.measure(phase[b : b + 1], return_image=True)
        np.testing.assert_array_equal(one.interferogram[0], batch.interferogram[b])
        np.testing.assert_array_equal(one.intensity[0], batch.intensity[b])
        np.testing.assert_array_equal(one.total[0], batch.total[b])


def test_detector_applied_before_regions(pupil64):
    from dspgd.random import BatchRNG

    regions = block_regions(pupil64, 8)
    noisy = PointDiffractionInterferometer(
        pupil64, regions=regions, detector=_GaussianDetector(), transmission=0.4
    )
    clean = PointDiffractionInterferometer(pupil64, regions=regions, transmission=0.4)
    phase = _aberrations(pupil64, 3, 0.5, seed=9)
    r = noisy.measure(phase, rng=BatchRNG(42, 3), return_image=True)
    np.testing.assert_allclose(r.intensity, regions.apply(r.interferogram), rtol=1e-6)
    diff = r.interferogram - clean.interferogram(phase)
    assert 0.008 < diff.std() < 0.012  # the detector's noise is in the image
    # realization 2 alone sees the same noise as inside the batch
    alone = noisy.measure(phase[2:], rng=BatchRNG(42, [2]), return_image=True)
    np.testing.assert_allclose(alone.interferogram[0], r.interferogram[2], rtol=1e-5, atol=1e-6)


def test_with_package_detector(pupil64):
    detector_mod = pytest.importorskip("dspgd.sensors.detector")
    from dspgd.random import BatchRNG

    regions = block_regions(pupil64, 8)
    det = detector_mod.Detector(read_noise=0.02)
    pdi = PointDiffractionInterferometer(pupil64, regions=regions, detector=det)
    phase = _aberrations(pupil64, 4, 0.7, seed=2)
    r = pdi.measure(phase, rng=BatchRNG(5, 4), return_image=True)
    np.testing.assert_allclose(r.intensity, regions.apply(r.interferogram), rtol=1e-6)
    assert 0.017 < (r.interferogram - pdi.interferogram(phase)).std() < 0.023
    one = pdi.measure(phase[1:2], rng=BatchRNG(5, [1]), return_image=True)
    np.testing.assert_allclose(one.intensity[0], r.intensity[1], rtol=1e-5, atol=1e-6)
    # (B, K, P, P): frames of the same realization
    rk = pdi.measure(np.stack([phase[:2], phase[2:]], axis=1), rng=BatchRNG(5, 2))
    assert rk.intensity.shape == (2, 2, 64) and rk.total.shape == (2, 2)


def test_photon_budget_is_a_fixed_exposure(pupil64):
    """An aberrated frame passes less light through the fringes: with a photon budget the
    detector keeps that drop (fixed exposure), it does not renormalise each frame."""
    from dspgd.random import BatchRNG
    from dspgd.sensors.detector import Detector

    regions = block_regions(pupil64, 8)
    photons = 1e7
    pdi = PointDiffractionInterferometer(pupil64, regions=regions, detector=Detector(photons))
    phase = np.concatenate([np.zeros((1, 64, 64)), _aberrations(pupil64, 3, 1.0, seed=4)])
    r = pdi.measure(phase, rng=BatchRNG(8, 4), return_image=True)
    counted = r.interferogram.sum(axis=(-2, -1), dtype=np.float64)
    expected = photons * pdi.interferogram(phase).sum(axis=(-2, -1)) / pdi.flat_total
    # Poisson: relative spread 1/sqrt(1e7) = 3e-4
    np.testing.assert_allclose(counted, expected, rtol=2e-3)
    assert counted[0] == pytest.approx(photons, rel=2e-3)
    assert np.all(counted[1:] < 0.9 * counted[0])


def test_reading_fields(pupil64):
    pdi = PointDiffractionInterferometer(pupil64)
    r = pdi.measure(np.zeros((2, 64, 64)))
    assert isinstance(r, PDIReading) and r.intensity is None
    assert r.interferogram.shape == (2, 64, 64) and r.total.shape == (2,)
    np.testing.assert_allclose(r.total, r.interferogram[:, pupil64.mask].mean(-1), rtol=1e-5)
    with_regions = PointDiffractionInterferometer(pupil64, regions=block_regions(pupil64, 4))
    r = with_regions.measure(np.zeros((2, 64, 64)))
    assert r.interferogram is None and r.intensity.shape == (2, 16)
    assert r.intensity.dtype == np.float32
    assert with_regions.method == "mft"
    assert PointDiffractionInterferometer(pupil64, pinhole_diameter=60.0).method == "fft"


# --- errors ------------------------------------------------------------------------------


def test_errors_name_the_argument(pupil64):
    P = PointDiffractionInterferometer
    with pytest.raises(ValueError, match=r"pinhole_diameter=0\.0.*> 0"):
        P(pupil64, pinhole_diameter=0.0)
    with pytest.raises(ValueError, match="pinhole_diameter=-1"):
        P(pupil64, pinhole_diameter=-1.0)
    with pytest.raises(ValueError, match=r"padding=0\.5.*>= 1"):
        P(pupil64, padding=0.5)
    with pytest.raises(ValueError, match=r"transmission=1\.5.*<= 1"):
        P(pupil64, transmission=1.5)
    with pytest.raises(ValueError, match="transmission='auto'"):
        P(pupil64, transmission="auto")
    with pytest.raises(ValueError, match="at most one of them"):
        P(pupil64, reference_gain="matched")
    with pytest.raises(ValueError, match="reference_gain=-1"):
        P(pupil64, reference_gain=-1.0)
    with pytest.raises(ValueError, match="method='dft'"):
        P(pupil64, method="dft")
    with pytest.raises(ValueError, match=r"regions.n_pix=128.*P=64"):
        P(pupil64, regions=block_regions(Pupil(128), 8))
    with pytest.raises(TypeError, match="detector=object"):
        P(pupil64, detector=object())
    with pytest.raises(TypeError, match="pupil="):
        P(64)
    pdi = P(pupil64)
    with pytest.raises(ValueError, match=r"phase has shape \(2, 32, 32\)"):
        pdi.measure(np.zeros((2, 32, 32)))
    with pytest.raises(ValueError, match="amplitude has shape"):
        pdi.measure(np.zeros((2, 64, 64)), amplitude=np.ones((3, 64, 64)))


def test_each_interferometer_owns_its_transforms(pupil64):
    """The pinhole-support MFTs are held by the sensor: two sensors hold distinct transforms
    and give the same reference wave as the zero-padded FFT route (1e-5 of its peak)."""
    a = PointDiffractionInterferometer(pupil64, method="mft")
    b = PointDiffractionInterferometer(pupil64, method="mft")
    fft = PointDiffractionInterferometer(pupil64, method="fft")
    assert a._mft is not b._mft and a._imft is not b._imft
    peak = np.abs(fft.reference_flat).max()
    assert np.abs(a.reference_flat - fft.reference_flat).max() <= 1e-5 * peak
