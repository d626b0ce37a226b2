"""The simulator's compiled optics kernels give the numpy reference's bits.

``field_into`` (the complex field written into an FFT buffer) and ``transpose_into`` (the
pruned FFT's middle step) have a numba kernel and a numpy reference; both must give the same
bits for any shape, any strides and both amplitude precisions, and the FFT plan that uses
them must still equal an independent FFT (numpy.fft) of the zero-padded field.
"""

from __future__ import annotations

import numpy as np
import pytest

from dspgd import _jit
from dspgd._transpose import _transpose_compiled, _transpose_numpy
from dspgd.optics._kernels import _field_into_compiled, _field_into_numpy
from dspgd.optics.fourier import padded_peak_from_phase, pupil_field

pytestmark = pytest.mark.skipif(not _jit.ENABLED, reason="numba kernels not in use")


@pytest.mark.parametrize("shape", [(1, 128, 256), (3, 13, 29), (2, 8, 8), (1, 5, 3), (4, 16, 40)])
def test_transpose_into_is_the_numpy_copy(shape):
    rng = np.random.default_rng(0)
    k, p, q = shape
    src = (rng.standard_normal(shape) + 1j * rng.standard_normal(shape)).astype(np.complex64)
    big = np.full((k, q, q + 3), np.nan + 1j, np.complex64)  # strided destination
    a, b = big[:, :, :p], big.copy()[:, :, :p]
    _transpose_compiled(src, a)
    _transpose_numpy(src, b)
    np.testing.assert_array_equal(a.view(np.uint64), b.view(np.uint64))
    np.testing.assert_array_equal(a, src.transpose(0, 2, 1))
    assert np.isnan(big[:, :, p:].real).all()  # nothing written beyond the P columns


@pytest.mark.parametrize("amp_dtype", [np.float32, np.float64])
def test_field_into_is_the_numpy_product_bit_for_bit(amp_dtype):
    rng = np.random.default_rng(1)
    k, p, q = 3, 24, 48
    phase = (10 * rng.standard_normal((k, p, p))).astype(np.float32)
    amp = rng.random((p, p)).astype(amp_dtype)
    amp[:3] = 0  # zeros outside an aperture
    c, s = np.cos(phase), np.sin(phase)
    for out1, out2 in (
        (np.ones((k, p, q), np.complex64), np.ones((k, p, q), np.complex64)),  # FFT buffers
        (np.ones((k, p, q), np.complex64)[:, :, :p], np.ones((k, p, q), np.complex64)[:, :, :p]),
    ):
        _field_into_compiled(c, s, amp, out1)
        _field_into_numpy(c, s, amp, out2)
        np.testing.assert_array_equal(out1.view(np.uint64), out2.view(np.uint64))
        # pupil_field's values (the field every other path forms), the padding untouched
        np.testing.assert_array_equal(out1[:, :, :p], pupil_field(phase, amp))
        assert (out1[:, :, p:] == 1).all()


def test_the_peak_from_phase_is_an_independent_fft_peak():
    rng = np.random.default_rng(2)
    p, q = 64, 128
    phase = rng.standard_normal((5, p, p)).astype(np.float32)
    amp = (np.hypot(*np.meshgrid(np.arange(p) - p / 2 + 0.5, np.arange(p) - p / 2 + 0.5))
           < p / 2).astype(np.float32)  # fmt: skip
    peak = padded_peak_from_phase(phase, amp, q)
    field = amp * np.exp(1j * phase.astype(np.float64))
    ref = np.abs(np.fft.fft2(field, s=(q, q))).max(axis=(-2, -1)) ** 2
    np.testing.assert_allclose(peak, ref, rtol=2e-6)
    # batch invariance: each image alone gives the same bits
    for i in (0, 4):
        assert padded_peak_from_phase(phase[i : i + 1], amp, q)[0] == peak[i]


TRAJECTORY = """
import numpy as np
import dspgd.kernels
from dspgd.loop import run_loop
from dspgd.methods import System, build
from dspgd.optics.pupil import Pupil
from dspgd.optics.turbulence import kolmogorov_screens
from dspgd.plant.aberrations import StaticAberration
out = [dspgd.kernels.backend()]
for method in ("spgd", "dspgd2-pdi", "dspgd2-sh"):
    screens = kolmogorov_screens(Pupil(64, 0.8), 6.0, batch=3, seed=4).astype(np.float32)
    system = System().with_(n_actuators=8, n_pix=64)
    plant, ctl = build(method, StaticAberration(screens), system, seed=2)
    hist = run_loop(plant, ctl, 100, seed=3)
    out.append(ctl.commands.tobytes().hex())
    out.append(np.asarray(hist.strehl).tobytes().hex())
print(" ".join(out))
"""


@pytest.mark.slow
def test_a_100_iteration_trajectory_is_the_numpy_paths_bit_for_bit():
    """The simulator with every compiled kernel (field, transpose, controller updates) and
    with the numpy reference (``DSPGD_KERNELS=numpy``): the same commands and the same true
    Strehl ratios after 100 iterations of three methods, bit for bit."""
    import os
    import subprocess
    import sys

    runs = {}
    for kernels in ("numba", "numpy"):
        env = dict(os.environ, DSPGD_KERNELS=kernels)
        res = subprocess.run([sys.executable, "-c", TRAJECTORY], env=env, capture_output=True,
                             text=True, timeout=600)  # fmt: skip
        assert res.returncode == 0, res.stderr
        runs[kernels] = res.stdout.split()
    assert runs["numba"][0] == "numba" and runs["numpy"][0] == "numpy"
    assert runs["numba"][1:] == runs["numpy"][1:]


def _misordered_pairs(rng, n):
    """Pairs ``(z, w)`` of complex64 values, ``w`` a few ulp from ``z``, with ``|z| < |w|``
    and float32 ``re^2 + im^2`` of ``z`` above that of ``w`` but numpy's ``abs`` of ``z``
    below that of ``w`` (numpy's complex64 ``abs`` is within a few ulp, not correctly
    rounded): an element whose square is not the largest holds numpy's maximum."""
    z = (rng.standard_normal(400_000) + 1j * rng.standard_normal(400_000)).astype(np.complex64)
    step = rng.integers(-3, 4, (2, z.size)).astype(np.float32)
    w = (z.real + step[0] * np.spacing(z.real)) + 1j * (z.imag + step[1] * np.spacing(z.imag))
    w = w.astype(np.complex64)
    square = lambda v: v.real * v.real + v.imag * v.imag  # noqa: E731  (float32, as compiled)
    bad = (square(z) > square(w)) & (np.abs(z) < np.abs(w))
    idx = np.flatnonzero(bad)[:n]
    assert idx.size == n
    return z[idx], w[idx]


@pytest.mark.parametrize("transposed", [False, True])
def test_abs_peak_is_numpys_maximum_bit_for_bit(transposed):
    from dspgd.optics._kernels import _abs_peak_compiled, abs_peak_numpy

    rng = np.random.default_rng(3)
    spectra = []
    for shape in ((256, 256), (37, 53)):
        s = (rng.standard_normal((6, *shape)) + 1j * rng.standard_normal((6, *shape))).astype(
            np.complex64
        )
        z, w = _misordered_pairs(rng, 4)
        top = np.abs(s).max()
        for i in range(4):  # a near-tie above the rest, where numpy's abs reverses the order
            scale = np.float32(2.0 ** np.ceil(np.log2(2 * top / abs(z[i]))))  # exact
            s[i, 1, 2], s[i, -3, -5] = z[i] * scale, w[i] * scale
        # the near-ties are at the top: the abs of the largest float32 square alone (the
        # kernel without its margin) is not numpy's maximum there
        square = (s.real * s.real + s.imag * s.imag).reshape(6, -1)
        alone = np.abs(s.reshape(6, -1)[np.arange(6), square.argmax(axis=1)])
        assert (alone[:4] != abs_peak_numpy(s)[:4]).all()
        s[4, :, :] = s[4, 0, 0]  # a flat spectrum: more candidates than slots
        s[5] *= np.float32(1e-25)  # squares below float32's normal range
        spectra.append(s)
    spectra.append(np.zeros((2, 16, 16), np.complex64))
    huge = np.full((1, 8, 8), 3e20 + 1e20j, np.complex64)  # |F|^2 overflows float32
    special = np.ones((3, 8, 8), np.complex64)
    special[0, 2, 2], special[1, 3, 3], special[2, 4, 4] = np.nan, np.inf, -np.inf * 1j
    spectra += [huge, special]
    for s in spectra:
        s = np.ascontiguousarray(s.transpose(0, 2, 1)).transpose(0, 2, 1) if transposed else s
        got, want = _abs_peak_compiled(s), abs_peak_numpy(s)
        assert got.dtype == want.dtype == np.float32
        np.testing.assert_array_equal(got.view(np.uint32), want.view(np.uint32))


@pytest.mark.parametrize("shape", [(1, 3, 3, 128, 128), (3, 3, 3, 128, 512), (2, 2, 3, 7, 13)])
def test_subharmonic_sum_is_the_numpy_expression_bit_for_bit(shape):
    from dspgd.optics._kernels import _subharmonic_sum_compiled, _subharmonic_sum_numpy

    rng = np.random.default_rng(4)
    b, levels, k, nv, nu = shape
    gr, gi = 50 * rng.standard_normal((2, b, levels, k, nv))
    exr, exi = rng.standard_normal((2, b, levels, k, nu))
    gr[0, 0, 0, 1] = np.nan  # propagates to its row, as in numpy
    exi[:, -1, -1, 2] = np.inf
    got, want = np.full((b, nv, nu), 7.0), np.full((b, nv, nu), 7.0)
    _subharmonic_sum_compiled(gr, gi, exr, exi, got)
    _subharmonic_sum_numpy(gr, gi, exr, exi, want)
    finite = np.isfinite(want)
    np.testing.assert_array_equal(np.isfinite(got), finite)
    np.testing.assert_array_equal(got[finite].view(np.uint64), want[finite].view(np.uint64))
    assert np.isnan(want[0, 1]).all()
    # against the sum written out term by term in float64
    exact = np.einsum("blkv,blku->bvu", gr, exr) - np.einsum("blkv,blku->bvu", gi, exi)
    np.testing.assert_allclose(got[finite], exact[finite], rtol=1e-9, atol=1e-9)
    # one set of columns for every realization: the same as that set repeated
    one = np.empty_like(got)
    _subharmonic_sum_compiled(gr, gi, exr[:1], exi[:1], one)
    _subharmonic_sum_compiled(gr, gi, np.repeat(exr[:1], b, 0), np.repeat(exi[:1], b, 0), got)
    np.testing.assert_array_equal(one, got)


def test_window_columns_are_the_strip_columns_modulo_its_length():
    from dspgd.optics._kernels import _window_columns_compiled, _window_columns_numpy

    rng = np.random.default_rng(5)
    strips = rng.standard_normal((3, 4, 11)).astype(np.float32)
    rows = np.array([2, 0, 2, 1])
    starts = np.array([0, 9, -3, 25])  # no wrap, a wrap, negative, several lengths on
    got, want = np.empty((4, 4, 5), np.float32), np.empty((4, 4, 5), np.float32)
    _window_columns_compiled(strips, rows, starts, got)
    _window_columns_numpy(strips, rows, starts, want)
    np.testing.assert_array_equal(got, want)
    for r, (b, s) in enumerate(zip(rows, starts, strict=True)):  # written out
        np.testing.assert_array_equal(got[r], strips[b][:, [(s + x) % 11 for x in range(5)]])


def test_subtract_modes_is_the_numpy_expression_bit_for_bit():
    from dspgd.optics._kernels import _subtract_modes_compiled, _subtract_modes_numpy

    rng = np.random.default_rng(6)
    screens = (30 * rng.standard_normal((4, 16, 24))).astype(np.float32)
    c = 10 * rng.standard_normal((4, 3))
    modes = rng.standard_normal((3, 16, 24))
    a, b = screens.copy(), screens.copy()
    _subtract_modes_compiled(a, c, modes)
    _subtract_modes_numpy(b, c, modes)
    np.testing.assert_array_equal(a.view(np.uint32), b.view(np.uint32))
    np.testing.assert_allclose(a, screens - np.einsum("bk,kyx->byx", c, modes), atol=1e-4)
