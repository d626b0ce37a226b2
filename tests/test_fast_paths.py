"""Fast paths against their reference paths, to stated tolerances (no optional packages)."""

from __future__ import annotations

import numpy as np
import pytest

from dspgd.optics import fourier
from dspgd.optics.far_field import FarField, evaluate_metric
from dspgd.optics.pupil import Pupil
from dspgd.optics.turbulence import kolmogorov_screens
from dspgd.sensors.shack_hartmann import ShackHartmann


@pytest.fixture(scope="module")
def setup():
    pupil = Pupil(64, 0.8)
    return pupil, kolmogorov_screens(pupil, 6.0, batch=3, seed=4).astype(np.float32)


def _backends():
    out = ["scipy"]
    try:
        import pyfftw  # noqa: F401
    except ImportError:
        pass
    else:
        out.append("pyfftw")
    return out


@pytest.mark.parametrize("backend", _backends())
def test_pruned_padded_fft_matches_float64_dft(setup, backend):
    pupil, screens = setup
    field = fourier.pupil_field(screens, pupil.amplitude)
    ref = np.fft.fft2(field.astype(np.complex128), s=(128, 128))
    out = fourier.fft2_padded(field, 128, backend=backend)
    assert out.dtype == np.complex64
    assert np.abs(out - ref).max() <= 1e-6 * np.abs(ref).max()
    # a realization alone gives the same bits as inside the batch
    np.testing.assert_array_equal(fourier.fft2_padded(field[1:2], 128, backend=backend)[0], out[1])


def test_strehl_fast_path_matches_psf_maximum(setup):
    pupil, screens = setup
    ff = FarField(pupil, padding=2)
    psf64 = np.abs(np.fft.fft2(pupil.amplitude * np.exp(1j * screens.astype(np.float64)),
                               s=(128, 128))) ** 2 / pupil.amplitude.sum() ** 2  # fmt: skip
    ref = psf64.max(axis=(-2, -1))
    fast = evaluate_metric(ff, "strehl", screens)
    np.testing.assert_allclose(fast, ref, rtol=1e-6)
    np.testing.assert_allclose(fast, ff.strehl(ff.psf(screens)), rtol=1e-6)
    np.testing.assert_array_equal(ff.strehl_from_phase(screens[2:3])[0], fast[2])


@pytest.mark.parametrize("n", [16, 8])
def test_shack_hartmann_matrix_transform_matches_fft(setup, n):
    pupil, screens = setup
    mft = ShackHartmann(pupil, n)
    fft = ShackHartmann(pupil, n)
    fft.transform = "fft"
    fft.calibrate()
    assert mft.transform == "mft"  # M = 2 P / n <= 16
    a, b = mft.measure(screens, return_spots=True), fft.measure(screens, return_spots=True)
    assert np.abs(a.spots - b.spots).max() <= 1e-6 * b.spots.max()
    np.testing.assert_allclose(a.slopes, b.slopes, atol=1e-5 * np.abs(b.slopes).max())
    np.testing.assert_allclose(a.j2, b.j2, atol=1e-6)
    np.testing.assert_array_equal(mft.measure(screens[1]).slopes, a.slopes[1])


def test_single_thread_blas_nests_and_restores():
    with fourier.single_thread_blas():
        with fourier.single_thread_blas():
            x = np.ones((8, 4), np.complex64) @ np.ones((4, 8), np.complex64)
    assert x[0, 0] == 4


def test_backend_choice(monkeypatch):
    monkeypatch.setenv("DSPGD_FFT_BACKEND", "scipy")
    assert fourier.fft_backend() == "scipy"
    monkeypatch.setenv("DSPGD_FFT_BACKEND", "cuda")
    with pytest.raises(ValueError, match="DSPGD_FFT_BACKEND"):
        fourier.fft_backend()


def test_large_stacks_go_through_in_chunks_with_the_same_bits(setup, monkeypatch):
    pupil, screens = setup
    ff = FarField(pupil, padding=2)
    stack = np.concatenate([screens * s for s in (0.5, 1.0, 1.5)])  # 9 images
    whole_fft = fourier.fft2_padded(fourier.pupil_field(stack, pupil.mask), 128, backend="scipy")
    whole_strehl = ff.strehl_from_phase(stack)
    monkeypatch.setattr(fourier.fft, "CHUNK_IMAGES", 2)  # the module that reads it
    chunked = fourier.fft2_padded(fourier.pupil_field(stack, pupil.mask), 128, backend="scipy")
    np.testing.assert_array_equal(chunked, whole_fft)
    np.testing.assert_array_equal(ff.strehl_from_phase(stack), whole_strehl)
    np.testing.assert_array_equal(ff.strehl_from_phase(stack.reshape(3, 3, 64, 64)).ravel(),
                                  whole_strehl)  # fmt: skip
