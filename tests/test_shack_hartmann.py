"""Shack-Hartmann sensor: calibration, tilt response, models, S_r, J2, batching, validity."""

import numpy as np
import pytest

from dspgd.optics.pupil import Pupil
from dspgd.optics.zernike import ZernikeBasis
from dspgd.random import BatchRNG
from dspgd.sensors.detector import Detector
from dspgd.sensors.shack_hartmann import ShackHartmann, ShackHartmannReading

P = 128


@pytest.fixture(scope="module")
def pupil():
    return Pupil(P, 0.8)


def _tilt_gradient(sh, shift_bins):
    """Gradient (rad/m) that moves the spot by ``shift_bins`` FFT bins."""
    return 2 * np.pi * shift_bins / (sh.padding * sh.subaperture_width)


def _full(sh):
    return sh.illumination[sh.valid] == 1.0


@pytest.mark.parametrize("model", ["diffractive", "geometric"])
@pytest.mark.parametrize("n", [8, 16, 32])
def test_flat_wavefront_gives_zero_slopes(pupil, n, model):
    sh = ShackHartmann(pupil, n, model=model)
    # piston changes every number the FFT sees but not the spot
    r = sh.measure(np.full((3, P, P), 0.7, np.float32) * np.arange(3)[:, None, None])
    assert isinstance(r, ShackHartmannReading)
    assert r.centroids.shape == (3, 2, sh.n_valid) and r.centroids.dtype == np.float32
    assert np.abs(r.centroids).max() < 1e-5  # detector pixels
    assert np.abs(r.slopes).max() < 1e-5 * sh.slope_per_pixel / sh.centroid_gain.min()
    assert np.abs(r.sr).max() < 1e-5
    # the flat spot is centred on its image: the raw reference is zero for every subaperture
    assert np.abs(sh.reference).max() < 1e-5


def test_flat_spot_is_centred_and_normalised(pupil):
    sh = ShackHartmann(pupil, 8)
    spots = sh.measure(np.zeros((P, P)), return_spots=True).spots
    assert spots.shape == (sh.n_valid, 32, 32)
    # symmetric about the image centre (a pixel corner for even M), for full and partial ones
    np.testing.assert_allclose(spots, spots[:, ::-1, ::-1], atol=1e-6)
    # Parseval: a full subaperture's spot holds padding^2 (unit on-axis peak normalisation)
    np.testing.assert_allclose(spots[_full(sh)].sum(axis=(1, 2)), 4.0, rtol=1e-5)
    # sampled half a bin off axis in x and y: peak sinc^2 -> (Dirichlet at 1/4 cycle)^2
    m = sh.sub_pixels
    d = abs(np.sum(np.exp(1j * np.pi * (np.arange(m) - (m - 1) / 2) / (2 * m)))) / m
    np.testing.assert_allclose(spots[_full(sh)].max(axis=(1, 2)), d**4, rtol=1e-5)


@pytest.mark.parametrize("axis", [0, 1])
@pytest.mark.parametrize("n, max_shift", [(8, 0.5), (32, 0.25)])
def test_diffractive_tilt_response_is_linear(pupil, n, max_shift, axis):
    """Spot shifts up to ``max_shift`` FFT bins (m = 16: 1/64 of the image; m = 4: 1/32)."""
    sh = ShackHartmann(pupil, n)
    x, y = pupil.xy
    coord = (x, y)[axis]
    shifts = np.linspace(-max_shift, max_shift, 7)
    g = _tilt_gradient(sh, shifts)
    r = sh.measure(g[:, None, None] * coord)
    along, across = r.slopes[:, axis], r.slopes[:, 1 - axis]
    nz = shifts != 0
    ratio = along[nz] / g[nz, None]
    # measured: n=8 ratio in [0.983, 1.000] at 0.5 bin; n=32 in [0.986, 1.014] at 0.25 bin
    assert np.abs(ratio - 1).max() < 0.02
    fit = np.polyfit(g, along.mean(axis=1), 1)
    assert fit[0] == pytest.approx(1.0, abs=0.015)  # measured 0.989 (n=8), 0.990 (n=32)
    assert abs(fit[1]) < 1e-4 * g.max()
    # no cross-talk: a tilt along x leaves the y marginal untouched (Parseval)
    assert np.abs(across).max() < 1e-4 * g.max()


def test_centroid_gain_matches_the_dirichlet_kernel(pupil):
    """Full subapertures: the measured small-signal gain is the centre of gravity of the
    sampled, periodic 1-D spot |DFT|^2 (computed here independently in float64)."""
    sh = ShackHartmann(pupil, 8)
    m, mm = sh.sub_pixels, sh.fft_size
    k = np.arange(mm) - (mm - 1) / 2
    r = np.arange(m)

    def cog(shift):
        f = np.exp(2j * np.pi * (shift + (mm - 1) / 2) * r / mm)
        spot = np.abs(np.fft.fft(f, mm)) ** 2
        return (spot * k).sum() / spot.sum()

    s = 0.1  # GAIN_CALIBRATION_SHIFT
    expected = (cog(s) - cog(-s)) / (2 * s)
    assert expected == pytest.approx(1.0169, abs=2e-4)  # over-reads by 1.7 % at m = 16
    np.testing.assert_allclose(sh.centroid_gain[:, _full(sh)], expected, rtol=1e-5)
    # without gain calibration the nominal conversion is used: slopes over-read by that factor
    raw = ShackHartmann(pupil, 8, calibrate_gain=False)
    g = _tilt_gradient(raw, 0.02)
    sl = raw.measure(g * pupil.xy[0]).slopes[0, _full(raw)]
    np.testing.assert_allclose(sl / g, cog(0.02) / 0.02, rtol=1e-4)


def test_nominal_conversion_with_fine_sampling(pupil):
    """padding = 4, m = 16: the bare formula g = 2 pi s / (padding d) holds to 1 % (full
    subapertures), checking the unit conversion without the gain calibration."""
    sh = ShackHartmann(pupil, 8, padding=4, calibrate_gain=False)
    np.testing.assert_array_equal(sh.centroid_gain, 1.0)
    g = _tilt_gradient(sh, np.array([0.1, 0.5, 1.0]))
    r = sh.measure(g[:, None, None] * pupil.xy[0])
    ratio = r.slopes[:, 0, _full(sh)] / g[:, None]
    assert np.abs(ratio - 1).max() < 0.01  # measured 0.991 .. 1.0035


@pytest.mark.parametrize("n", [8, 32])
def test_geometric_tilt_is_exact(pupil, n):
    sh = ShackHartmann(pupil, n, model="geometric")
    x, y = pupil.xy
    gx, gy = 37.0, -12.5  # rad/m
    r = sh.measure(gx * x + gy * y)
    np.testing.assert_allclose(r.slopes[0], gx, rtol=2e-5)
    np.testing.assert_allclose(r.slopes[1], gy, rtol=2e-5)
    # centroids are the slopes in the diffractive model's detector pixels
    np.testing.assert_allclose(r.centroids * sh.slope_per_pixel, r.slopes, rtol=1e-6)
    assert r.j2 is None and r.spots is None


def test_geometric_is_mean_finite_difference_not_least_squares(pupil):
    """The geometric slope of every subaperture equals the mean of the in-block,
    both-illuminated finite differences, computed here with loops; for a cubic phase that
    differs from the least-squares plane fit, so the test tells the two apart."""
    n = 8
    sh = ShackHartmann(pupil, n, model="geometric")
    m, dx = sh.sub_pixels, pupil.pixel_scale
    x, y = pupil.xy
    phase = ((x / 0.4) ** 3 * 40 + np.sin(y * 9.0) * 3).astype(np.float32)
    r = sh.measure(phase)
    mask = pupil.mask
    fd = np.zeros((2, sh.n_valid))
    ls = np.zeros((2, sh.n_valid))
    for k, idx in enumerate(sh.valid_indices):
        i, j = divmod(idx, n)
        sl = np.s_[i * m : (i + 1) * m, j * m : (j + 1) * m]
        ph, mk = phase[sl].astype(np.float64), mask[sl]
        pair_x = mk[:, 1:] & mk[:, :-1]
        pair_y = mk[1:, :] & mk[:-1, :]
        fd[0, k] = np.diff(ph, axis=1)[pair_x].mean() / dx
        fd[1, k] = np.diff(ph, axis=0)[pair_y].mean() / dx
        a = np.stack([np.ones(mk.sum()), x[sl][mk], y[sl][mk]], axis=1)
        ls[:, k] = np.linalg.lstsq(a, ph[mk], rcond=None)[0][1:]
    scale = np.abs(fd).max()
    assert np.abs(r.slopes - fd).max() < 1e-5 * scale
    assert np.abs(r.slopes - ls).max() > 1e-3 * scale  # measured 1.2e-2: not a plane fit
    # an explicit amplitude equal to the aperture gives the same numbers
    r2 = sh.measure(phase, amplitude=pupil.amplitude)
    np.testing.assert_allclose(r2.slopes, r.slopes, rtol=1e-5, atol=1e-6 * scale)


def test_geometric_amplitude_weights_pairs(pupil):
    """Dark pixels drop out of the geometric mean gradient (intensity-weighted pairs)."""
    sh = ShackHartmann(pupil, 8, model="geometric")
    x, y = pupil.xy
    phase = 20 * x + 60 * x * (x > 0)  # gradient 20 on x < 0, 80 on x > 0
    amp = pupil.amplitude * (x < 0)
    left = sh.subaperture_centres()[:, 0] < 0
    r = sh.measure(phase, amplitude=amp)
    np.testing.assert_allclose(r.slopes[0, left], 20.0, rtol=1e-4)
    r_all = sh.measure(phase)
    right = sh.subaperture_centres()[:, 0] > 0
    np.testing.assert_allclose(r_all.slopes[0, right], 80.0, rtol=1e-4)


@pytest.mark.parametrize("n", [8, 16])
def test_diffractive_and_geometric_agree_on_low_order_aberrations(pupil, n):
    """0.5 rad RMS of defocus / coma / trefoil moves the spots by at most 0.55 bin (n = 8) or
    0.35 bin (n = 16), where the gain-calibrated centre of gravity is linear to 1.7 % (the
    tilt test); the curvature inside a subaperture enters at second order only. So the two
    models must agree to 2.5 % of the largest slope (measured: 0.1 - 1.7 %)."""
    basis = ZernikeBasis(pupil, 6, first=4)  # Noll 4..9
    coef = np.zeros((4, 6), np.float32)
    coef[0, 0] = 0.5  # defocus
    coef[1, 3] = 0.5  # coma y
    coef[2, 4] = 0.5  # coma x
    coef[3, :] = [0.2, 0.1, -0.15, 0.2, 0.1, -0.2]  # a mixture
    phase = basis.phase(coef)
    sh = ShackHartmann(pupil, n)
    d = sh.measure(phase).slopes
    g = ShackHartmann(pupil, n, model="geometric").measure(phase).slopes
    scale = np.abs(g).max(axis=(1, 2), keepdims=True)
    shift_bins = scale.ravel() * sh.padding * sh.subaperture_width / (2 * np.pi)
    assert shift_bins.min() > 0.1 and shift_bins.max() < 0.6  # the regime described above
    assert (np.abs(d - g) / scale).max() < 0.025


def test_sr_is_centroid_radius_and_zero_at_flat(pupil):
    sh = ShackHartmann(pupil, 16)
    basis = ZernikeBasis(pupil, 3, first=4)
    a = np.array([0.0, 0.1, 0.3, 0.6], np.float32)
    phase = basis.phase(a[:, None] * np.array([1.0, 0.5, -0.5], np.float32))
    r = sh.measure(phase)
    np.testing.assert_allclose(r.sr, np.hypot(r.centroids[:, 0], r.centroids[:, 1]), rtol=1e-6)
    assert r.sr.shape == (4, sh.n_valid)
    assert r.sr[0].max() < 1e-5
    mean_sr = r.sr.mean(axis=1)
    assert np.all(np.diff(mean_sr) > 0)  # grows with the aberration; minimal (0) at flat
    assert mean_sr[1] > 1e-3


def test_j2_is_one_on_flat_full_subapertures_and_drops_with_aberration(pupil):
    sh = ShackHartmann(pupil, 8)
    full = _full(sh)
    basis = ZernikeBasis(pupil, 1, first=4)
    a = np.array([0.0, 0.3, 0.6, 1.2], np.float32)
    r = sh.measure(basis.phase(a[:, None]))
    np.testing.assert_allclose(r.j2[0, full], 1.0, rtol=1e-5)
    np.testing.assert_allclose(r.j2[0], sh.j2_flat, rtol=1e-6)
    assert np.all(sh.j2_flat[~full] < 1.0) and np.all(sh.j2_flat[~full] > 0.3)
    # every subaperture loses sharpness, more for larger defocus (tilt + curvature)
    assert np.all(r.j2[1:] < r.j2[0] * (1 - 2e-5))  # smallest drop: 8e-5, central subaperture
    assert np.all(np.diff(r.j2.mean(axis=1)) < 0)
    # a pure tilt of a whole number of bins leaves J2 unchanged (periodic spot shift)
    g = _tilt_gradient(sh, 1.0)
    r_tilt = sh.measure(g * pupil.xy[0])
    np.testing.assert_allclose(r_tilt.j2, sh.j2_flat, rtol=1e-4)


@pytest.mark.parametrize("model", ["diffractive", "geometric"])
def test_batch_equals_one_by_one(pupil, model):
    detector = Detector(photons=2e5, read_noise=1.0) if model == "diffractive" else None
    sh = ShackHartmann(pupil, 16, model=model, detector=detector, threshold=0.0)
    basis = ZernikeBasis(pupil, 10, first=2)
    coef = np.random.default_rng(4).normal(0.0, 0.4, (5, 10)).astype(np.float32)
    phase = basis.phase(coef)
    batch = sh.measure(phase, rng=BatchRNG(21, 5), return_spots=True)
    for b in range(5):
        one = sh.measure(phase[b : b + 1], rng=BatchRNG(21, [b]), return_spots=True)
        np.testing.assert_array_equal(batch.centroids[b : b + 1], one.centroids)
        np.testing.assert_array_equal(batch.slopes[b : b + 1], one.slopes)
        np.testing.assert_array_equal(batch.sr[b : b + 1], one.sr)
        if model == "diffractive":
            np.testing.assert_array_equal(batch.j2[b : b + 1], one.j2)
            np.testing.assert_array_equal(batch.spots[b : b + 1], one.spots)


def test_leading_axes(pupil):
    sh = ShackHartmann(pupil, 8)
    phase = np.random.default_rng(0).normal(0, 0.1, (2, 3, P, P)).astype(np.float32)
    r = sh.measure(phase, return_spots=True)
    assert r.centroids.shape == (2, 3, 2, sh.n_valid)
    assert r.sr.shape == r.j2.shape == (2, 3, sh.n_valid)
    assert r.spots.shape == (2, 3, sh.n_valid, 32, 32)
    np.testing.assert_array_equal(r.slopes[1, 2], sh.measure(phase[1, 2]).slopes)
    # with a detector, axis 0 is the realization axis and axis 1 its frames
    shd = ShackHartmann(pupil, 8, detector=Detector(photons=1e5))
    rd = shd.measure(phase, rng=BatchRNG(1, 2))
    one = shd.measure(phase[1:], rng=BatchRNG(1, [1]))
    np.testing.assert_array_equal(rd.centroids[1:], one.centroids)


def test_valid_subapertures_by_illumination(pupil):
    n, m = 8, P // 8
    mask = pupil.mask
    frac = np.array(
        [
            [mask[i * m : (i + 1) * m, j * m : (j + 1) * m].mean() for j in range(n)]
            for i in range(n)
        ]
    ).ravel()
    for min_ill in (0.5, 0.9, 1.0, 0.01):
        sh = ShackHartmann(pupil, n, min_illumination=min_ill)
        expected = np.flatnonzero(frac >= min_ill)
        assert sh.n_valid == len(expected)
        np.testing.assert_array_equal(sh.valid_indices, expected)
        assert sh.valid.shape == (n * n,)
        assert sh.measure(np.zeros((P, P))).centroids.shape == (2, len(expected))
    assert ShackHartmann(pupil, n).n_valid == 52  # default 0.5 on the 0.8 m, 128 px disc
    assert ShackHartmann(pupil, n, min_illumination=1.0).n_valid == 32


def test_subaperture_centres_match_pixel_blocks(pupil):
    n, m = 16, P // 16
    sh = ShackHartmann(pupil, n)
    x, y = pupil.xy
    allc = sh.subaperture_centres(valid_only=False)
    assert allc.shape == (n * n, 2)
    for idx in (0, 17, 100, 255):
        i, j = divmod(idx, n)
        block = np.s_[i * m : (i + 1) * m, j * m : (j + 1) * m]
        np.testing.assert_allclose(allc[idx], [x[block].mean(), y[block].mean()], atol=1e-12)
    np.testing.assert_array_equal(sh.subaperture_centres(), allc[sh.valid_indices])


def test_binning_keeps_slopes_in_rad_per_metre(pupil):
    sh = ShackHartmann(pupil, 8)
    binned = ShackHartmann(pupil, 8, pixels_per_lenslet=16)
    assert binned.binning == 2 and binned.slope_per_pixel == pytest.approx(2 * sh.slope_per_pixel)
    g = _tilt_gradient(sh, np.array([0.1, 0.3]))
    phase = g[:, None, None] * pupil.xy[1]
    a, b = sh.measure(phase, return_spots=True), binned.measure(phase, return_spots=True)
    assert b.spots.shape == (2, binned.n_valid, 16, 16)
    np.testing.assert_allclose(b.spots.sum(axis=(-2, -1)), a.spots.sum(axis=(-2, -1)), rtol=1e-5)
    assert np.abs(b.slopes[:, 1] / g[:, None] - 1).max() < 0.02  # measured 0.994 .. 1.0000
    # half as many detector pixels of shift
    np.testing.assert_allclose(b.centroids[:, 1], a.centroids[:, 1] / 2, rtol=0.02)


def test_threshold_zeroes_faint_pixels(pupil):
    sh = ShackHartmann(pupil, 8, threshold=0.2)
    assert np.abs(sh.measure(np.full((P, P), 0.3)).centroids).max() < 1e-5
    g = _tilt_gradient(sh, 0.05)
    r = sh.measure(g * pupil.xy[0], return_spots=True)
    full = _full(sh)
    # full subapertures, small shift: no pixel crosses the threshold, the calibrated gain holds
    np.testing.assert_allclose(r.slopes[0, full], g, rtol=1e-3)
    # partial ones have pixels near the threshold that switch: the response is not linear
    assert np.abs(r.slopes[0, ~full] / g - 1).max() > 0.1
    # the threshold changes the gain: only the bright core is weighed (1.59 vs 1.017)
    plain = ShackHartmann(pupil, 8)
    assert np.all(np.abs(sh.centroid_gain / plain.centroid_gain - 1) > 0.05)
    # the centroid is the centre of gravity of the returned spots with pixels below
    # 0.2 x max set to zero, in pixels from the image centre, minus the reference
    for sensor, thr in ((sh, 0.2), (plain, 0.0)):
        rr = sensor.measure(g * pupil.xy[0] + 3 * g * pupil.xy[1], return_spots=True)
        spots = rr.spots.astype(np.float64)
        spots[spots < thr * spots.max(axis=(1, 2), keepdims=True)] = 0.0
        u = np.arange(32) - 15.5
        tot = spots.sum(axis=(1, 2))
        cx = (spots.sum(axis=1) * u).sum(axis=1) / tot - sensor.reference[0]
        cy = (spots.sum(axis=2) * u).sum(axis=1) / tot - sensor.reference[1]
        np.testing.assert_allclose(rr.centroids, np.stack([cx, cy]), atol=2e-6)


def test_detector_noise_on_centroids(pupil):
    frames = 20
    stds = []
    for photons in (1e4, 1e6):
        sh = ShackHartmann(pupil, 8, detector=Detector(photons=photons))
        r = sh.measure(np.zeros((frames, P, P)), rng=BatchRNG(3, frames))
        stds.append(r.centroids.std())
    # shot-noise-limited centroid error scales as 1 / sqrt(photons): ratio 10
    assert stds[0] / stds[1] == pytest.approx(10.0, rel=0.15)
    with pytest.raises(ValueError, match="rng"):
        sh.measure(np.zeros((P, P)))
    # noise=False: the deterministic detector response, equal to the noiseless sensor here
    quiet = sh.measure(np.zeros((2, P, P)), noise=False)
    np.testing.assert_allclose(quiet.centroids, 0.0, atol=1e-5)
    ideal = ShackHartmann(pupil, 8)
    np.testing.assert_allclose(quiet.j2, ideal.measure(np.zeros((2, P, P))).j2, rtol=1e-5)


def test_quantised_detector_calibration(pupil):
    cam = Detector(photons=1e6, read_noise=3.0, bit_depth=8, full_scale=2000.0)
    sh = ShackHartmann(pupil, 32, detector=cam)
    r = sh.measure(np.zeros((2, P, P)), rng=BatchRNG(0, 2), return_spots=True)
    assert len(np.unique(r.spots)) <= 256
    assert np.isfinite(r.slopes).all()


def test_mosaic(pupil):
    sh = ShackHartmann(pupil, 8)
    spots = sh.measure(np.zeros((2, P, P)), return_spots=True).spots
    full = sh.mosaic(spots)
    assert full.shape == (2, 8 * 32, 8 * 32)
    k = sh.valid_indices[5]
    i, j = divmod(k, 8)
    np.testing.assert_array_equal(
        full[1, i * 32 : (i + 1) * 32, j * 32 : (j + 1) * 32], spots[1, 5]
    )
    assert full[:, :32, :32].max() == 0  # corner subaperture is invalid


@pytest.mark.parametrize(
    "kwargs, name",
    [
        ({"n_lenslets": 5}, "n_lenslets"),
        ({"n_lenslets": 128}, "n_lenslets"),
        ({"n_lenslets": 0}, "n_lenslets"),
        ({"n_lenslets": 8.0}, "n_lenslets"),
        ({"padding": 0}, "padding"),
        ({"model": "ray"}, "model"),
        ({"threshold": 1.0}, "threshold"),
        ({"threshold": -0.1}, "threshold"),
        ({"min_illumination": 0.0}, "min_illumination"),
        ({"min_illumination": 1.5}, "min_illumination"),
        ({"pixels_per_lenslet": 5}, "pixels_per_lenslet"),
        ({"detector": "camera"}, "detector"),
        ({"model": "geometric", "detector": Detector()}, "detector"),
    ],
)
def test_bad_parameters_name_the_argument(pupil, kwargs, name):
    kwargs = {"n_lenslets": 8, **kwargs}
    with pytest.raises((ValueError, TypeError), match=name):
        ShackHartmann(pupil, **kwargs)


def test_bad_measure_arguments(pupil):
    sh = ShackHartmann(pupil, 8)
    with pytest.raises(ValueError, match="phase"):
        sh.measure(np.zeros((64, 64)))
    with pytest.raises(ValueError, match="amplitude"):
        sh.measure(np.zeros((2, P, P)), amplitude=np.ones((3, P, P)))
    with pytest.raises(ValueError, match="amplitude"):
        sh.measure(np.zeros((P, P)), amplitude=np.ones((P, 64)))
    with pytest.raises(TypeError, match="pupil"):
        ShackHartmann("pupil", 8)


def test_each_sensor_owns_its_spot_transform(pupil):
    """The spot MFT is held by the sensor (no module-level cache): two sensors of the same
    geometry hold equal matrices in distinct transforms, and the transform's spots are the
    zero-padded FFT's (float64 reference, 1e-6 of the brightest bin)."""
    a, b = ShackHartmann(pupil, 16), ShackHartmann(pupil, 16)
    assert a.transform == "mft" and a._mft_op is not b._mft_op
    np.testing.assert_array_equal(a._mft_op.wy, b._mft_op.wy)
    m, mm = a.sub_pixels, a.fft_size
    field = np.exp(1j * np.random.default_rng(1).normal(size=(1, 3, m, m))).astype(np.complex64)
    ref = np.fft.fft2(field.astype(np.complex128), s=(mm, mm))
    assert np.abs(a._mft_op.forward(field) - ref).max() <= 1e-6 * np.abs(ref).max()
