"""The Fourier seam (dspgd.optics.fourier) and the backend shim (dspgd.backend), against
float64 DFTs computed independently, with stated tolerances."""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from dspgd import backend
from dspgd.optics import fourier

SRC = Path(__file__).parents[1] / "src" / "dspgd"


def _fields(shape, seed=0):
    rng = np.random.default_rng(seed)
    return (rng.normal(size=shape) + 1j * rng.normal(size=shape)).astype(np.complex64)


def _has_pyfftw() -> bool:
    try:
        import pyfftw  # noqa: F401
    except ImportError:
        return False
    return True


def _backends():
    return ["scipy", "pyfftw"] if _has_pyfftw() else ["scipy"]


def test_dft_matrix_is_the_padded_dft_and_exact_at_multiples_of_the_period():
    w = fourier.dft_matrix(6, 16)
    x = _fields((6,)).astype(np.complex128)
    np.testing.assert_allclose(w @ x, np.fft.fft(x, n=16), rtol=0, atol=1e-6 * np.abs(x).sum())
    # k x = 0 mod Q gives exactly 1 (the phase is reduced in integers, no sin(2 pi) residue)
    w = fourier.dft_matrix(16, 8)
    k, xx = np.meshgrid(np.arange(8), np.arange(16), indexing="ij")
    assert np.all(w[(k * xx) % 8 == 0] == 1)


@pytest.mark.parametrize("shape", [(3, 12, 12), (2, 5, 12, 12)])
def test_mft_forward_matches_the_float64_padded_fft_on_selected_bins(shape):
    x = _fields(shape)
    rows, cols = np.array([0, 1, -1, 5]), np.array([2, -3, 0])
    op = fourier.MatrixFourierTransform.padded_fft_bins(12, 24, rows, cols)
    full = np.fft.fft2(x.astype(np.complex128), s=(24, 24))
    ref = full[..., rows % 24, :][..., cols % 24]
    out = op.forward(x)
    assert out.shape == shape[:-2] + (4, 3) and out.dtype == np.complex64
    assert np.abs(out - ref).max() <= 1e-6 * np.abs(full).max()
    # a frame alone gives the same bits as inside the batch
    np.testing.assert_array_equal(op.forward(x[1:2])[0], out[1])
    if x.ndim == 3:  # the other contraction order: the same transform to float32 rounding
        other = op.forward(x, contract_first="y")
        assert np.abs(other - ref).max() <= 1e-6 * np.abs(full).max()


@pytest.mark.parametrize("ratio", [0.0, np.inf])
def test_mft_stacks_by_kron_or_separably_give_the_same_transform(monkeypatch, ratio):
    """Stacks of small images (the Shack-Hartmann's spots: 4 x 4 pixels onto 8 x 8) by one
    product with kron(Wy, Wx) or by the two separable products: both the float64 FFT's bins
    to 1e-6 of the peak, each frame's bits the same alone and in a batch."""
    monkeypatch.setattr(fourier.mft, "KRON_MAX_FLOP_RATIO", ratio)
    x = _fields((3, 40, 4, 4))
    b = np.arange(-4, 4)
    op = fourier.MatrixFourierTransform.padded_fft_bins(4, 16, b, b)
    assert op.stacked_by_kron == (ratio > 0)
    full = np.fft.fft2(x.astype(np.complex128), s=(16, 16))
    ref = full[..., b % 16, :][..., b % 16]
    out = op.forward(x)
    assert out.shape == (3, 40, 8, 8) and out.dtype == np.complex64 and out.flags.c_contiguous
    assert np.abs(out - ref).max() <= 1e-6 * np.abs(full).max()
    np.testing.assert_array_equal(op.forward(x[2:3])[0], out[2])


def test_mft_adjoint_is_the_adjoint_and_each_call_builds_its_own_transform():
    op = fourier.MatrixFourierTransform.padded_fft_bins(10, 20, np.arange(-3, 4), np.arange(5))
    again = fourier.MatrixFourierTransform.padded_fft_bins(10, 20, np.arange(-3, 4), np.arange(5))
    # no module-level cache: the caller holds its transform, equal matrices in a new object
    assert again is not op and again.wy is not op.wy
    np.testing.assert_array_equal(again.wy, op.wy)
    np.testing.assert_array_equal(again.wx, op.wx)
    assert not hasattr(fourier, "_MFT_CACHE") and not hasattr(fourier.mft, "_MFT_CACHE")
    x, y = _fields((1, 10, 10), 1), _fields((1, 7, 5), 2)
    lhs = np.vdot(op.forward(x).astype(np.complex128), y)
    rhs = np.vdot(x.astype(np.complex128), op.adjoint(y))
    assert abs(lhs - rhs) <= 1e-5 * abs(lhs)


def test_inverse_of_the_padded_fft_crops_back_to_the_field():
    x = _fields((2, 16, 16))
    back = fourier.ifft2_cropped(fourier.fft2_padded(x, 32, backend="scipy"), 16)
    assert np.abs(back - x).max() <= 1e-6 * np.abs(x).max()


@pytest.mark.parametrize("name", _backends())
def test_padded_peak_intensity_is_the_maximum_of_the_padded_fft(name):
    x = _fields((5, 32, 32))
    f = fourier.fft2_padded(x, 64, backend=name)
    ref = np.fft.fft2(x.astype(np.complex128), s=(64, 64))
    assert np.abs(f - ref).max() <= 1e-6 * np.abs(ref).max()
    peak = fourier.padded_peak_intensity(x, 64, backend=name)
    np.testing.assert_array_equal(peak, np.abs(f).reshape(5, -1).max(axis=-1).astype(float) ** 2)
    # batch invariance across the fixed FFTW blocks: alone, first, last of an odd stack
    for i in (0, 4):
        np.testing.assert_array_equal(fourier.fft2_padded(x[i : i + 1], 64, backend=name)[0], f[i])


@pytest.mark.parametrize("name", _backends())
def test_fused_peak_from_phase_equals_the_peak_of_the_field_bit_for_bit(name):
    rng = np.random.default_rng(3)
    phase = rng.normal(size=(2, 3, 32, 32)).astype(np.float32)
    amp = (rng.random((32, 32)) > 0.2).astype(np.float32)
    fused = fourier.padded_peak_from_phase(phase, amp, 64, backend=name)
    assert fused.shape == (2, 3) and fused.dtype == np.float64
    field = fourier.pupil_field(phase, amp)
    np.testing.assert_array_equal(fused, fourier.padded_peak_intensity(field, 64, backend=name))
    ref = np.abs(np.fft.fft2(amp * np.exp(1j * phase.astype(np.float64)), s=(64, 64))) ** 2
    np.testing.assert_allclose(fused, ref.max(axis=(-2, -1)), rtol=1e-6)


def _strided_field(phase, amplitude):
    # the field as two strided writes and a complex product (the reference arithmetic)
    ph = np.asarray(phase, dtype=np.float32)
    field = np.empty(np.broadcast_shapes(ph.shape, np.shape(amplitude)), dtype=np.complex64)
    np.cos(ph, out=field.real)
    np.sin(ph, out=field.imag)
    field *= amplitude
    return field


@pytest.mark.parametrize(
    ("phase_shape", "amp_shape", "dtype"),
    [
        ((3, 32, 32), (32, 32), np.float32),  # a stack of pupils
        ((2, 5, 8, 8), (5, 8, 8), np.float64),  # lenslet blocks, amplitude per block
        ((4, 700), (700,), np.float32),  # aperture pixels
        ((1, 700), (1, 700), np.float64),
        ((3, 8, 8), (8,), np.float32),  # amplitude along the last axis only
        ((3, 8, 8), (), np.float32),  # a scalar (the strided path)
        ((3, 8, 8), (3, 1, 8), np.float32),  # a broadcast amplitude (the strided path)
    ],
)
def test_pupil_field_is_the_field_of_the_strided_products(phase_shape, amp_shape, dtype):
    rng = np.random.default_rng(11)
    phase = (3 * rng.normal(size=phase_shape)).astype(np.float32)
    phase.flat[:4] = [0.0, -0.0, 1e30, -7.5]
    amp = np.asarray(rng.uniform(0.0, 2.0, amp_shape), dtype=dtype)
    if amp.ndim:
        amp.flat[:3] = 0.0  # pixels outside the aperture
    field = fourier.pupil_field(phase, amp)
    ref = _strided_field(phase, amp)
    assert field.dtype == np.complex64 and field.shape == ref.shape
    np.testing.assert_array_equal(field, ref)  # the same values ...
    parts, ref_parts = field.view(np.float32), ref.view(np.float32)
    nonzero = ref_parts != 0
    # ... bit for bit, up to the sign of an exact zero (0 * A against A * 0 - s * 0)
    bits, ref_bits = parts.view(np.uint32), ref_parts.view(np.uint32)
    np.testing.assert_array_equal(bits[nonzero], ref_bits[nonzero])
    np.testing.assert_allclose(field, amp * np.exp(1j * phase.astype(np.float64)), atol=1e-6)


@pytest.mark.parametrize("name", _backends())
def test_intensity_argmax_is_the_brightest_focal_pixel(name):
    rng = np.random.default_rng(5)
    x = fourier.pupil_field(rng.normal(size=(5, 32, 32)).astype(np.float32), np.float32(1.0))
    x[2] = np.exp(2j * np.pi * 3 * np.arange(32) / 64).astype(np.complex64)  # a tilt: bin 3
    idx = fourier.padded_intensity_argmax(x, 64, backend=name)
    f = fourier.fft2_padded(x, 64, backend=name)
    np.testing.assert_array_equal(idx, (np.abs(f) ** 2).reshape(5, -1).argmax(axis=-1))
    assert np.unravel_index(idx[2], (64, 64)) == (0, 3)


def test_planner_chooses_by_cost():
    # Shack-Hartmann spots at padding 2: MFT up to M = 16 (measured 2-3x faster), FFT beyond
    for m, method in ((2, "mft"), (4, "mft"), (8, "mft"), (16, "fft"), (32, "fft")):
        assert fourier.plan_transform(m, 2 * m, 2 * m, 2 * m).method == method, m
    # PDI at P = 128, Q = 256: a pinhole of a few focal pixels by MFT, the whole plane by FFT
    small = fourier.plan_transform(128, 256, 5, 5)
    assert small.method == "mft" and small.mft_cost < 0.2 * small.fft_cost
    assert fourier.plan_transform(128, 256, 256, 256).method == "fft"


def test_physics_modules_reach_fft_libraries_only_through_the_seam():
    pattern = re.compile(r"^\s*(import|from)\s+(scipy\.fft|scipy\s+import\s+fft|numpy\.fft|pyfftw)")
    for path in [SRC / "optics" / "far_field.py", *sorted((SRC / "sensors").glob("*.py"))]:
        text = path.read_text()
        assert not any(pattern.match(line) for line in text.splitlines()), path
        assert "np.fft." not in text and "scipy.fft." not in text, path


def test_backend_is_chosen_in_one_place(monkeypatch):
    assert backend.array_namespace(np.ones(2)) is np
    monkeypatch.setenv("DSPGD_FFT_BACKEND", "scipy")
    assert fourier.fft_backend() == "scipy"
    monkeypatch.delenv("DSPGD_FFT_BACKEND")
    # the default is FFTW when installed (a core dependency), else scipy.fft
    assert backend.DEFAULT_FFT_BACKEND == "auto"
    assert backend.fft_backend() == ("pyfftw" if _has_pyfftw() else "scipy")
    monkeypatch.setenv("DSPGD_FFT_BACKEND", "auto")
    assert backend.fft_backend() == ("pyfftw" if _has_pyfftw() else "scipy")
    monkeypatch.setenv("DSPGD_FFT_BACKEND", "cuda")
    with pytest.raises(ValueError, match="DSPGD_FFT_BACKEND='cuda'"):
        backend.fft_backend()


_CHILD = """
import hashlib, sys, numpy as np
if sys.argv[1] == "foreign":  # another FFTW user measured plans of the same shapes first
    import pyfftw
    a = pyfftw.empty_aligned((2, 64, 128), dtype=np.complex64)
    pyfftw.FFTW(a, a.copy(), axes=(-1,), flags=("FFTW_PATIENT",))
    b = pyfftw.empty_aligned((2, 128, 128), dtype=np.complex64)
    pyfftw.FFTW(b, b.copy(), axes=(-1,), flags=("FFTW_PATIENT",))
    lines = lambda w: [sorted(part.splitlines()) for part in w]
    held = lines(pyfftw.export_wisdom())
from dspgd.optics import fourier
rng = np.random.default_rng(7)
x = (rng.normal(size=(3, 64, 64)) + 1j * rng.normal(size=(3, 64, 64))).astype(np.complex64)
print(hashlib.sha256(fourier.fft2_padded(x, 128, backend="pyfftw").tobytes()).hexdigest())
if sys.argv[1] == "foreign":  # and keeps its wisdom
    assert lines(pyfftw.export_wisdom()) == held
"""


@pytest.mark.skipif(not _has_pyfftw(), reason="pyfftw not installed")
def test_fftw_plans_give_the_same_bits_in_every_process(tmp_path):
    """FFTW_ESTIMATE plans without wisdom: no timing, so every process (fresh, or one where
    other code measured plans of the same shapes) gets the same bits; nothing is written."""
    path = os.pathsep.join([str(SRC.parent), os.environ.get("PYTHONPATH", "")])
    env = dict(os.environ, PYTHONPATH=path, HOME=str(tmp_path), XDG_CACHE_HOME=str(tmp_path))
    runs = [
        subprocess.run([sys.executable, "-c", _CHILD, mode], env=env, capture_output=True,
                       text=True, timeout=120, check=True, cwd=tmp_path).stdout.strip()
        for mode in ("fresh", "fresh", "foreign", "fresh")
    ]  # fmt: skip
    assert len(set(runs)) == 1 and len(runs[0]) == 64
    assert list(tmp_path.iterdir()) == []  # no wisdom file, no cache


@pytest.mark.skipif(not _has_pyfftw(), reason="pyfftw not installed")
def test_fftw_threads_do_not_change_the_bits():
    """The FFTW blocks of a stack shared among 1, 2 or 3 Python threads (each with its own
    buffers and the same heuristic plan): the same bits for every image, as a stack and
    alone, for the spectra, the fused peak from phases and the intensity argmax."""
    rng = np.random.default_rng(11)
    n = 3 * fourier.MIN_BLOCKS_PER_THREAD * fourier.fftw_block(96) + 1  # 3 threads' worth, odd
    phase = rng.normal(scale=2.0, size=(n, 48, 48)).astype(np.float32)
    amp = (np.hypot(*np.mgrid[-24:24, -24:24]) < 22).astype(np.float32)
    field = fourier.pupil_field(phase, amp)
    ref = {
        "fft": fourier.fft2_padded(field, 96, 1, "pyfftw"),
        "peak": fourier.padded_peak_from_phase(phase, amp, 96, 1, "pyfftw"),
        "argmax": fourier.padded_intensity_argmax(field, 96, 1, "pyfftw"),
    }
    for w in (2, 3):
        np.testing.assert_array_equal(fourier.fft2_padded(field, 96, w, "pyfftw"), ref["fft"])
        peak = fourier.padded_peak_from_phase(phase, amp, 96, w, "pyfftw")
        np.testing.assert_array_equal(peak, ref["peak"])
        idx = fourier.padded_intensity_argmax(field, 96, w, "pyfftw")
        np.testing.assert_array_equal(idx, ref["argmax"])
    alone = np.stack([fourier.padded_peak_from_phase(phase[i], amp, 96, 2, "pyfftw")
                      for i in range(n)])  # fmt: skip
    np.testing.assert_array_equal(alone, ref["peak"])
    # and the spectra are the padded DFT (float64 check)
    exact = np.fft.fft2(field.astype(np.complex128), s=(96, 96))
    assert np.abs(ref["fft"] - exact).max() <= 1e-6 * np.abs(exact).max()


@pytest.mark.skipif(not _has_pyfftw(), reason="pyfftw not installed")
def test_fftw_callers_on_several_threads_do_not_share_buffers():
    """Four threads (as in a Dask worker with several) transform different stacks at the same
    time, repeatedly: each gets exactly what it gets alone."""
    from concurrent.futures import ThreadPoolExecutor

    rng = np.random.default_rng(5)
    phases = rng.normal(scale=2.0, size=(4, 3, 32, 32)).astype(np.float32)
    amp = np.ones((32, 32), np.float32)
    alone = [fourier.padded_peak_from_phase(ph, amp, 64, 1, "pyfftw") for ph in phases]

    def work(i):
        return [fourier.padded_peak_from_phase(phases[i], amp, 64, 1, "pyfftw")
                for _ in range(50)]  # fmt: skip

    with ThreadPoolExecutor(4) as pool:
        results = list(pool.map(work, range(4)))
    for i, runs in enumerate(results):
        for r in runs:
            np.testing.assert_array_equal(r, alone[i])


@pytest.mark.parametrize("backend", ["scipy", "pyfftw"])
def test_padded_intensity_is_the_spectra_squared(backend):
    """``padded_intensity`` (the Shack-Hartmann's spots; on FFTW formed from each block's
    output): the same bits as ``re^2 + im^2`` of ``fft2_padded``, on 1 and 2 threads, for a
    stack and for each image alone, and the float64 padded DFT's intensity within 1e-6 of
    the brightest bin."""
    if backend == "pyfftw" and not _has_pyfftw():
        pytest.skip("pyfftw not installed")
    rng = np.random.default_rng(8)
    field = fourier.pupil_field(rng.normal(scale=2.0, size=(2, 70, 16, 16)).astype(np.float32),
                                np.ones((16, 16), np.float32))  # fmt: skip
    f = fourier.fft2_padded(field, 32, 1, backend)
    ref = np.square(f.real)
    ref += np.square(f.imag)
    for w in (1, 2):
        img = fourier.padded_intensity(field, 32, w, backend)
        assert img.shape == (2, 70, 32, 32) and img.dtype == np.float32
        np.testing.assert_array_equal(img, ref)
    for i in (0, 33, 69):
        np.testing.assert_array_equal(fourier.padded_intensity(field[1, i], 32, 1, backend),
                                      ref[1, i])  # fmt: skip
    exact = np.abs(np.fft.fft2(field.astype(np.complex128), s=(32, 32))) ** 2
    assert np.abs(ref - exact).max() <= 1e-6 * exact.max()


def test_the_turbulence_screens_transform_through_the_fourier_seam():
    """No module of dspgd.optics.turbulence imports an FFT library itself: the screens' FFTs
    are the seam's (dspgd.optics.fourier), so a backend change reaches them."""
    import ast
    import importlib
    import pkgutil

    import dspgd.optics.turbulence as turbulence

    names = [m.name for m in pkgutil.iter_modules(turbulence.__path__)]
    assert {"kolmogorov", "noll", "frozen_flow", "spectra"} <= set(names)
    for name in ["__init__", *names]:
        module = (
            turbulence
            if name == "__init__"
            else importlib.import_module(f"dspgd.optics.turbulence.{name}")
        )
        tree = ast.parse(open(module.__file__, encoding="utf-8").read())
        for node in ast.walk(tree):
            if isinstance(node, ast.Import):
                mods = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                mods = [node.module or ""]
            else:
                continue
            for mod in mods:
                assert not mod.startswith(("scipy.fft", "numpy.fft", "pyfftw")), (name, mod)
