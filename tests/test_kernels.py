"""The compiled kernels give the numpy path's answers: the controllers bit for bit, the frame
metrics to float32 rounding (and a float64 evaluation of the same formulas to ~1e-12), on
random inputs and on frames of the virtual bench; the numpy fallback and the switch."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from toy_plants import ToyPlant, full_rank_slopes

from dspgd import _jit
from dspgd.bench.images import (
    FocalMetric,
    ImagePipeline,
    LensletGrid,
    PDIImage,
    ShackHartmannImage,
)
from dspgd.bench.safety import CommandUnits
from dspgd.control import (
    SPGD,
    WFC,
    AdamSPGD,
    CoolMomentumSPGD,
    DecoupledSPGD,
    MixedDSPGD,
    MomentumSPGD,
    NAdamSPGD,
)
from dspgd.control import _kernels as ck
from dspgd.optics._kernels import device_pattern_into
from dspgd.sensors import _kernels as sk
from dspgd.sensors.centroids import centre_of_gravity, spot_sharpness

ROOT = Path(__file__).parents[1]
pytestmark = pytest.mark.skipif(not _jit.ENABLED, reason="the numba kernels are not in use")
NO_LEVEL = np.uint16(65535)


# ----------------------------------------------------------------------------- controllers
def test_bernoulli_kernel_draws_what_the_generators_draw():
    gens = [np.random.default_rng(s) for s in (3, 4)]
    ref = [np.random.default_rng(s) for s in (3, 4)]
    out = np.empty((2, 1025))
    for _ in range(3):  # odd lengths: the generators' buffered 32-bit halves carry over
        ck.bernoulli_into(*ck.generator_pointers(gens), 0.25, out)
        expect = np.stack([g.integers(0, 2, size=1025) for g in ref]) * 2.0 - 1.0
        np.testing.assert_array_equal(out, expect * 0.25)
    assert [g.standard_normal() for g in gens] == [g.standard_normal() for g in ref]


def _plant(kind: str, batch: int = 3, n: int = 12, limits: bool = True) -> ToyPlant:
    if kind == "local":
        plant = ToyPlant(n, batch, local="pdi")
    elif kind == "dense":
        w = np.abs(np.random.default_rng(1).standard_normal((n + 4, n)))
        plant = ToyPlant(n, batch, local="abs", sample=w, local_to_command=w / w.sum(0))
    elif kind == "slopes":
        plant = ToyPlant(n, batch, metric="error", slopes=full_rank_slopes(n, 10))
    else:
        plant = ToyPlant(n, batch, metric_noise=0.01)
    if limits:  # narrow enough that the range and the step limit both act
        plant.command_range = (-0.3 * np.ones(n), np.linspace(0.02, 1.2, n))
        plant.max_step = 0.05
    return plant


CONTROLLERS = [
    ("spgd", lambda: SPGD(2.0, 0.1), "global"),
    ("spgd-gauss", lambda: SPGD(2.0, 0.1, perturbation="gaussian"), "global"),
    ("spgd-one-sided", lambda: SPGD(2.0, 0.1, scheme="one-sided"), "global"),
    ("spgd-previous", lambda: SPGD(2.0, 0.1, scheme="one-sided", reference="previous"), "global"),
    ("dspgd2", lambda: DecoupledSPGD(1.0, 0.1), "local"),
    ("dspgd2-dense", lambda: DecoupledSPGD(1.0, 0.1), "dense"),
    ("dspgd4", lambda: MixedDSPGD(1.0, 0.1, 0.5), "local"),
    ("dspgd4-eta0", lambda: MixedDSPGD(1.0, 0.1, 0.0), "local"),
    ("momentum", lambda: MomentumSPGD(1.0, 0.1, 0.6), "global"),
    ("adam", lambda: AdamSPGD(0.02, 0.1), "global"),
    ("nadam", lambda: NAdamSPGD(0.02, 0.1), "global"),
    ("adam-sign", lambda: AdamSPGD(0.02, 0.1, 0.0, 0.0, 0.0), "global"),
    ("coolmomentum", lambda: CoolMomentumSPGD(1.0, 0.1, 0.9, 30), "global"),
    ("wfc", lambda: WFC(0.5, 0.05), "slopes"),
]


def _trajectory(make, kind: str, fast: bool, steps: int = 100, limits: bool = True):
    plant = _plant(kind, limits=limits)
    ctrl = make()
    ctrl.start(plant, 7)
    ctrl._fast = fast
    seen, held = [], np.zeros_like(ctrl.held)
    for _ in range(steps):
        info = ctrl.step(plant)
        seen.append(np.array(info.metric))
        held = held | ctrl.held
    return ctrl.commands, held, np.array(seen)


@pytest.mark.parametrize(("label", "make", "kind"), CONTROLLERS, ids=[c[0] for c in CONTROLLERS])
@pytest.mark.parametrize("limits", [True, False])
def test_compiled_laws_give_the_numpy_laws_bits(label, make, kind, limits):
    u_fast, held_fast, seen_fast = _trajectory(make, kind, True, limits=limits)
    u_ref, held_ref, seen_ref = _trajectory(make, kind, False, limits=limits)
    assert np.any(u_ref != 0)
    np.testing.assert_array_equal(u_fast, u_ref)
    np.testing.assert_array_equal(held_fast, held_ref)
    np.testing.assert_array_equal(seen_fast, seen_ref)
    if limits and kind != "slopes":
        assert held_ref.any()  # the range acted: the anti-windup was exercised


def test_a_subclass_with_its_own_law_runs_it():
    class Halved(DecoupledSPGD):
        def _update(self, du, dj, d_global):
            return 0.5 * super()._update(du, dj, d_global)

    plant = _plant("local", limits=False)
    a, b = Halved(1.0, 0.1), DecoupledSPGD(0.5, 0.1)
    for c in (a, b):
        c.start(plant, 1)
        c.step(plant)
    np.testing.assert_allclose(a.commands, b.commands, rtol=1e-15)


# ----------------------------------------------------------------------------- frames
def _focal_frames(rng):
    raw = (rng.random((3, 80, 90)) * 1000).astype(np.uint16)
    raw[0, 30, 40] = 60000  # one bright pixel: the J4 peak and a saturated pixel
    return raw


def _geom(raw, roi, origin=(0, 0)):
    """The kernels' frame geometry: ``(W, y0, x0, h, w, gy, gx)``."""
    return np.array([raw.shape[1], *roi, *origin], np.int64)


def _focal(raw, roi, bg, code, coords, ref, level=NO_LEVEL):
    x, y, inside = coords
    lanes = np.zeros(roi[3])
    return sk.focal_metric(raw, _geom(raw, roi), bg, code, x, y, inside, ref, level, lanes)


@pytest.mark.parametrize("name", ["strehl", "sharpness", "power_in_bucket", "mean_square_radius"])
def test_focal_metric_kernel_matches_the_pipeline_and_metric(name):
    rng = np.random.default_rng(0)
    bg = (rng.random((64, 64)) * 50).astype(np.float32)
    pipe = ImagePipeline((5, 7, 64, 64), bg, 900)
    fm = FocalMetric(name, 0.2, 0.01, 0.5, 6.0, axis=(30.0, 33.5))
    coords = fm._coords((64, 64))
    ref = fm.strehl_reference if name == "strehl" else fm.sharpness_reference
    zeros = np.zeros((64, 64), np.float32)
    code = sk.FOCAL_CODES[name]
    for raw in _focal_frames(rng):
        img, sat = pipe.process(raw)
        expect = float(fm.evaluate(img))
        got, count = _focal(raw, (5, 7, 64, 64), bg, code, coords, ref, np.uint16(900))
        assert got == pytest.approx(expect, rel=1e-12)
        assert count == np.count_nonzero(raw[5:69, 7:71] >= 900)
        # the pipeline's path: the same value and saturation
        assert fm.evaluate_raw(raw, pipe) == (pytest.approx(expect, rel=1e-12), sat)
        assert sat > 0  # the bright pixel of the first frame, and the counts >= 900
        # no background
        got, _ = _focal(raw, (5, 7, 64, 64), zeros, code, coords, ref)
        assert got == pytest.approx(float(fm.evaluate(pipe.crop(raw).astype(np.float32))))


def test_focal_metric_of_a_dark_frame_or_a_nan_pixel_is_nan():
    x = np.arange(8.0)
    for frame in (np.zeros((8, 8), np.float32), np.where(np.eye(8) > 0, np.nan, 1.0)):
        raw = frame.astype(np.float32)
        for code in (1, 2, 3, 4):
            coords = (x, x, np.ones((8, 8)))
            v, _ = _focal(raw, (0, 0, 8, 8), np.zeros((8, 8), np.float32), code, coords, 1.0, 1e9)
            assert np.isnan(v)


def test_a_roi_outside_the_frame_takes_the_numpy_path():
    # the kernels would read past the frame: the numpy path's clipped ROI instead
    raw = (np.random.default_rng(7).random((40, 40)) * 100).astype(np.uint16)
    pipe = ImagePipeline((30, 30, 16, 16), None, 50)
    fm = FocalMetric("strehl")
    image, sat = pipe.process(raw)
    assert image.shape == (10, 10) and sat > 0
    assert fm.evaluate_raw(raw, pipe) == (float(fm.evaluate(image)), sat)


def _sh_reference64(image, grid, sh):
    """The numpy formulas in float64 (threshold product in float32, as the kernel)."""
    spots = sh.spots(image).astype(np.float64)
    peak = spots.max(axis=-1, keepdims=True)
    cut = (np.float32(sh.threshold) * peak.astype(np.float32)).astype(np.float64)
    flat = np.where(spots >= cut, spots, 0.0) if sh.threshold > 0 else spots
    cent = centre_of_gravity(flat, sh._wx.astype(np.float64), sh._wy.astype(np.float64))
    cent = cent - sh.reference
    j2 = spot_sharpness(spots) / (1.0 if sh.j2_reference is None else sh.j2_reference)
    return cent, np.hypot(cent[0], cent[1]), j2


def _sh_kernel(image, grid, sh, level=None):
    """The kernel on a whole frame (ROI = frame): centroids, S_r, J2 and the count."""
    n, size = grid.n_lenslets, grid.pixels
    s = sh.n_valid
    refs = np.ones((3, s))
    refs[:2] = sh.reference
    if sh.j2_reference is not None:
        refs[2] = sh.j2_reference
    out = np.zeros((4, s))
    image = np.ascontiguousarray(image)
    level = image.dtype.type(0) if level is None else level
    count = sk.shack_hartmann_into(
        image.reshape(-1), None, _geom(image, (0, 0, *image.shape), grid.origin), n, size,
        sh.threshold, level, np.zeros((sk.SH_LANES, n * size)), np.zeros((6, n * n)),
        sh.valid_indices.astype(np.int64), refs, out,
    )  # fmt: skip
    return (out[:2], out[2], out[3]), count


def _assert_sh_agrees(image, grid, sh):
    got, _ = _sh_kernel(image, grid, sh)
    numpy_path = sh.measure(image)
    exact = _sh_reference64(np.asarray(image, np.float32), grid, sh)
    for g, key, e in zip(got, ("centroids", "sr", "j2"), exact, strict=True):
        scale = np.abs(e).max()
        np.testing.assert_allclose(g, e, rtol=0, atol=1e-12 * scale)
        # the numpy path sums in float32: agreement to its rounding
        np.testing.assert_allclose(g, numpy_path[key], rtol=0, atol=1e-6 * scale)


@pytest.mark.parametrize("threshold", [0.0, 0.3])
def test_shack_hartmann_kernel_on_random_frames(threshold):
    rng = np.random.default_rng(2)
    n, size = 12, 6
    grid = LensletGrid(n, size, (3, 2), (size, size), rng.random(n * n) > 0.2)
    s = int(grid.valid.sum())
    sh = ShackHartmannImage(
        grid, threshold, (rng.random((2, s)) * 0.2).astype(np.float32),
        (rng.random(s) + 0.5).astype(np.float32),
    )  # fmt: skip
    for _ in range(3):
        _assert_sh_agrees(
            (rng.random((n * size + 7, n * size + 5)) * 100).astype(np.float32), grid, sh
        )


@pytest.mark.parametrize("threshold", [0.0, 0.2])
@pytest.mark.parametrize("origin", [(0, 0), (3, 5)])
def test_shack_hartmann_of_raw_frames_with_a_roi_background_and_saturation(threshold, origin):
    # the ROI inside a larger frame, the grid on the ROI's edge (origin 0: the first row and
    # column of cells touch it; origin (3, 5): the last ones do), a background, saturated
    # pixels inside the cells and outside them: the pipeline and numpy metrics
    from dspgd.bench import raw_frames

    rng = np.random.default_rng(8)
    n, size = 6, 8
    span = n * size
    roi = (4, 9, span + origin[0], span + origin[1])
    raw = (rng.random((roi[0] + roi[2] + 6, roi[1] + roi[3] + 3)) * 900 + 100).astype(np.uint16)
    raw[roi[0] + origin[0] + 2, roi[1] + origin[1] + 3] = 4095  # in the first cell
    raw[roi[0] + roi[2] - 1, roi[1] + roi[3] - 1] = 4095  # the ROI's last pixel
    raw[roi[0], roi[1] + roi[3] - 1] = 4095  # its first row, last column
    raw[0, 0] = 4095  # outside the ROI: not counted
    bg = (rng.random(roi[2:]) * 60).astype(np.float32)
    pipe = ImagePipeline(roi, bg, 4000)
    grid = LensletGrid(n, size, origin, (size, size), rng.random(n * n) > 0.1)
    sh = ShackHartmannImage(grid, threshold, j2_reference=np.full(grid.valid.sum(), 0.5))
    image, sat = pipe.process(raw)
    got, got_sat = raw_frames.shack_hartmann(sh, raw, pipe)
    assert got_sat == sat == pytest.approx(3 / (roi[2] * roi[3]))
    expect = sh.measure(image)
    exact = _sh_reference64(image, grid, sh)
    for key, e in zip(("centroids", "sr", "j2"), exact, strict=True):
        scale = np.abs(e).max()
        np.testing.assert_allclose(got[key], e, rtol=0, atol=1e-12 * scale)
        np.testing.assert_allclose(got[key], expect[key], rtol=0, atol=1e-6 * scale)


def test_new_references_reach_the_kernel_plan():
    """A calibration replaces ``sh.reference`` and ``sh.j2_reference`` (new arrays): the next
    raw frame is measured against them, as the numpy path measures it."""
    from dspgd.bench import raw_frames

    rng = np.random.default_rng(10)
    n, size = 4, 8
    grid = LensletGrid(n, size, (0, 0), (size, size), np.ones(n * n, bool))
    pipe = ImagePipeline(None, None, None)
    raw = (rng.random((n * size, n * size)) * 900 + 100).astype(np.uint16)
    sh = ShackHartmannImage(grid, 0.1)
    first = {k: v.copy() for k, v in raw_frames.shack_hartmann(sh, raw, pipe)[0].items()}
    shift = (rng.random((2, n * n)) * 0.3).astype(np.float32)
    sh.reference = sh.reference + shift
    sh.j2_reference = np.full(n * n, 0.25, np.float32)
    got = raw_frames.shack_hartmann(sh, raw, pipe)[0]
    expect = sh.measure(raw.astype(np.float32))
    for key in ("centroids", "sr", "j2"):
        scale = np.abs(expect[key]).max()
        np.testing.assert_allclose(got[key], expect[key], rtol=0, atol=1e-6 * scale)
    np.testing.assert_allclose(got["centroids"], first["centroids"] - shift, atol=1e-6)
    np.testing.assert_allclose(got["j2"], first["j2"] * 4, rtol=1e-6)


def test_a_non_finite_pixel_makes_its_cell_nan_and_only_it():
    rng = np.random.default_rng(9)
    n, size = 4, 8
    grid = LensletGrid(n, size, (0, 0), (size, size), np.ones(n * n, bool))
    image = (rng.random((n * size, n * size)) * 100 + 1).astype(np.float32)
    image[size + 2, 2 * size + 5] = np.nan  # cell (1, 2)
    image[3 * size, 3 * size] = np.inf  # cell (3, 3)
    for threshold in (0.0, 0.3):
        (cent, sr, j2), _ = _sh_kernel(image, grid, ShackHartmannImage(grid, threshold))
        bad = np.zeros(n * n, bool)
        bad[[1 * n + 2, 3 * n + 3]] = True
        for row in (cent[0], cent[1], sr, j2):
            np.testing.assert_array_equal(np.isnan(row), bad)
        assert not sk.all_finite(sr) and not sk.all_finite(j2)
        assert sk.all_finite(sr[~bad]) and sk.all_finite(j2[~bad])


def test_all_finite_and_frames_equal():
    v = np.ones(1001)
    assert sk.all_finite(v) and sk.all_finite(np.zeros(0))
    for at in (0, 500, 1000):
        for bad in (np.nan, np.inf, -np.inf):
            w = v.copy()
            w[at] = bad
            assert not sk.all_finite(w)
    a = (np.random.default_rng(10).random((64, 70)) * 1000).astype(np.uint16)
    assert sk.frames_equal(a, a.copy())
    for y, x in ((0, 0), (31, 17), (63, 69)):  # first, middle, last pixel
        b = a.copy()
        b[y, x] += 1
        assert not sk.frames_equal(a, b)
    f = a.astype(np.float32)
    f[5, 5] = np.nan
    assert not sk.frames_equal(f, f.copy())  # NaN is unequal: never a frozen frame


def _pdi_kernel(raw, pdi, n, bg=None, level=NO_LEVEL, corner=(0, 0)):
    p = pdi.pupil.n_pix
    out = np.zeros(pdi.size)
    count = sk.block_means_into(
        raw.reshape(-1), bg, _geom(raw, (*corner, p, p)), n, p // n,
        sk.block_map(pdi.regions.matrix, p), level, np.zeros(p), out,
    )  # fmt: skip
    return out, count


def test_pdi_block_kernel_on_random_frames():
    rng = np.random.default_rng(3)
    pdi = PDIImage(96, 12, obstruction=0.2)
    for _ in range(3):
        raw = (rng.random((96, 96)) * 4000).astype(np.uint16)
        out, count = _pdi_kernel(raw, pdi, 12, level=np.uint16(3900))
        assert count == np.count_nonzero(raw >= 3900) > 0
        exact = pdi.regions.matrix.astype(np.float64) @ raw.astype(np.float64).ravel()
        np.testing.assert_allclose(out, exact, rtol=1e-12, atol=1e-12 * exact.max())
        np.testing.assert_allclose(out, pdi.intensities(raw), rtol=0, atol=1e-6 * exact.max())
    assert out[0] == 0.0 and np.count_nonzero(out) < pdi.size  # corners outside the pupil


def test_pdi_of_raw_frames_with_a_roi_and_background_is_the_pipelines():
    from dspgd.bench import raw_frames

    rng = np.random.default_rng(11)
    pdi = PDIImage(64, 8)
    raw = (rng.random((75, 70)) * 4000).astype(np.uint16)
    raw[5, 3] = raw[5 + 63, 3 + 63] = 4095
    pipe = ImagePipeline((5, 3, 64, 64), (rng.random((64, 64)) * 30).astype(np.float32), 4095)
    image, sat = pipe.process(raw)
    got, got_sat = raw_frames.pdi(pdi, raw, pipe)
    assert got_sat == sat == 2 / 64**2
    ref = pdi.intensities(image)
    np.testing.assert_allclose(got, ref, rtol=0, atol=1e-6 * ref.max())
    exact = pdi.regions.matrix.astype(np.float64) @ image.astype(np.float64).ravel()
    np.testing.assert_allclose(got, exact, rtol=1e-12, atol=1e-12 * exact.max())


VIRTUAL = """
[wfs]
kind = "{kind}"
channels = 8
"""


def _virtual_frames(tmp_path, kind: str, frames: int = 3):
    from dspgd.bench.virtual import VirtualOptics, load_virtual

    path = tmp_path / f"{kind}.toml"
    path.write_text(VIRTUAL.format(kind=kind))
    optics = VirtualOptics(load_virtual(str(path)))
    rng = np.random.default_rng(4)
    out = []
    for _ in range(frames):
        optics.apply(optics.flat + 0.02 * rng.standard_normal(optics.n_actuators))
        optics.next_frame()
        out.append((optics.focal_image(), optics.wfs_image()))
    return out


def test_kernels_on_virtual_bench_frames(tmp_path):
    sh_frames = _virtual_frames(tmp_path, "shack-hartmann")
    grid = LensletGrid.find(sh_frames[0][1], 8)
    sh = ShackHartmannImage(grid, 0.1)
    fm = FocalMetric("strehl", 0.2)
    shape = sh_frames[0][0].shape
    coords = fm._coords(shape)
    zeros = np.zeros(shape, np.float32)
    for focal, wfs in sh_frames:
        _assert_sh_agrees(wfs, grid, sh)
        got, _ = _focal(focal, (0, 0, *shape), zeros, 4, coords, 0.2, 1e30)
        assert got == pytest.approx(float(fm.evaluate(focal)), rel=1e-12)
    pdi_frames = _virtual_frames(tmp_path, "pdi")
    p = pdi_frames[0][1].shape[0]
    pdi = PDIImage(p, 8)
    for _, wfs in pdi_frames:
        res, _ = _pdi_kernel(np.ascontiguousarray(wfs), pdi, 8, level=1e30)
        ref = pdi.intensities(wfs)
        np.testing.assert_allclose(res, ref, rtol=0, atol=1e-6 * ref.max())


def test_device_pattern_kernel_matches_command_units():
    units = CommandUnits(50, gain=np.linspace(-0.2, 0.3, 50) + 0.01, offset=0.5, stroke=2.0)
    rng = np.random.default_rng(5)
    applied, pattern = np.zeros(50), np.zeros(50)
    lo, hi = units.range
    for scale in (0.5, 5.0):
        u = rng.standard_normal(50) * scale
        n_out = device_pattern_into(
            u, lo, hi, units.gain, units.offset, *units.device_range, applied, pattern
        )
        c, expect_out = units.clip(u)
        np.testing.assert_array_equal(applied, c)
        np.testing.assert_array_equal(pattern, np.clip(units.to_device(c), *units.device_range))
        assert n_out == expect_out
    u[3] = np.nan
    before = pattern.copy()
    assert (
        device_pattern_into(u, lo, hi, units.gain, units.offset, 0.0, 1.0, applied, pattern) == -1
    )
    np.testing.assert_array_equal(pattern, before)  # nothing written


# ----------------------------------------------------------------------------- the switch
SCRIPT = """
import numpy as np, sys
sys.path.insert(0, {tests!r})
from toy_plants import ToyPlant
import dspgd.kernels
from dspgd.control import MixedDSPGD
plant = ToyPlant(9, 2, local="pdi")
plant.command_range, plant.max_step = (-0.5, 0.5), 0.05
c = MixedDSPGD(1.0, 0.1, 0.3)
c.start(plant, 3)
for _ in range(50):
    c.step(plant)
print(dspgd.kernels.backend(), c.commands.tobytes().hex())
"""


def _run(env: dict, extra_path: str | None = None) -> subprocess.CompletedProcess:
    full = dict(os.environ, **env)
    if extra_path:
        full["PYTHONPATH"] = extra_path + os.pathsep + full.get("PYTHONPATH", "")
    code = SCRIPT.format(tests=str(ROOT / "tests"))
    return subprocess.run([sys.executable, "-c", code], env=full, capture_output=True, text=True)


def test_numpy_kernels_by_switch_and_as_fallback(tmp_path):
    fast = _run({"DSPGD_KERNELS": "numba"})
    ref = _run({"DSPGD_KERNELS": "numpy"})
    assert fast.returncode == 0 and ref.returncode == 0, fast.stderr + ref.stderr
    kind_fast, bits_fast = fast.stdout.split()
    kind_ref, bits_ref = ref.stdout.split()
    assert (kind_fast, kind_ref) == ("numba", "numpy")
    assert bits_fast == bits_ref  # the same commands, bit for bit
    # numba not importable: the numpy path, and one line saying how to get the compiled one
    fake = tmp_path / "fake" / "numba"
    fake.mkdir(parents=True)
    (fake / "__init__.py").write_text("raise ImportError('no numba here')\n")
    missing = _run({"DSPGD_KERNELS": ""}, str(tmp_path / "fake"))
    assert missing.returncode == 0, missing.stderr
    assert missing.stdout.split() == ["numpy", bits_ref]
    lines = [line for line in missing.stderr.splitlines() if "numba" in line]
    assert len(lines) == 1 and "pip install numba" in lines[0]


def test_a_bad_switch_value_names_itself():
    res = _run({"DSPGD_KERNELS": "fortran"})
    assert res.returncode != 0
    assert "DSPGD_KERNELS='fortran'" in res.stderr and "numba, numpy" in res.stderr


@pytest.mark.parametrize("level", [-3.0, 0.0, 900.0, 900.5, 999.0, 70000.0])
@pytest.mark.parametrize("dtype", [np.uint16, np.int32, np.float32])
def test_saturated_fraction_of_raw_frames_is_the_pipelines(level, dtype):
    from dspgd.bench import raw_frames

    raw = (np.random.default_rng(6).random((40, 50)) * 1000).astype(dtype)
    raw[3, 4] = 900
    pipe = ImagePipeline((2, 3, 30, 40), None, level)
    assert raw_frames.saturated(pipe, raw) == pipe.process(raw)[1]
