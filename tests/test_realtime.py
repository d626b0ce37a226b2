"""The per-frame path on replay devices: the replay devices, no allocation in a steady-state
iteration, and the compiled bench loop against the numpy one (DSPGD_KERNELS=numpy)."""

from __future__ import annotations

import os
import subprocess
import sys
import tracemalloc
from pathlib import Path

import numpy as np
import pytest

from dspgd import _jit
from dspgd.bench import methods as bench_methods
from dspgd.bench.devices import CallableCamera, CallableMirror, MicroscopeCamera, MicroscopeMirror
from dspgd.bench.images import FocalMetric, ImagePipeline, LensletGrid, PDIImage, ShackHartmannImage
from dspgd.bench.plant import BenchPlant, PDILocal, ShackHartmannLocal
from dspgd.bench.replay import ReplayCamera, ReplayFrames, ReplayMirror
from dspgd.bench.safety import CommandUnits, Watchdog

ROOT = Path(__file__).parents[1]
LENSLET = 8


def _spots(n: int, frames: int, rng) -> np.ndarray:
    """Shack-Hartmann frames: one Gaussian spot near the centre of every lenslet cell."""
    a = np.arange(LENSLET) - (LENSLET - 1) / 2
    out = np.empty((frames, n * LENSLET, n * LENSLET), np.uint16)
    for f in range(frames):
        dx, dy = rng.normal(0, 0.7, (2, n, n))
        gx = np.exp(-((a[None, None, :] - dx[..., None]) ** 2) / 2)
        gy = np.exp(-((a[None, None, :] - dy[..., None]) ** 2) / 2)
        cells = 3000 * gy[..., :, None] * gx[..., None, :] + 100
        out[f] = cells.transpose(0, 2, 1, 3).reshape(n * LENSLET, n * LENSLET)
    return out


def replay_plant(method: str, n: int, seed: int = 0, microscope: bool = False) -> BenchPlant:
    """A :class:`BenchPlant` of ``method`` at ``N = n`` on replayed uint16 frames, with a
    background, a saturation level and the frozen-frame check."""
    rng = np.random.default_rng(seed)
    n_act = n * n
    focal = ReplayFrames((rng.random((6, 70, 70)) * 4000 + 200).astype(np.uint16))
    kind = bench_methods.local_kind(method)
    local = wfs = reg = None
    if kind == "pdi":
        wfs = ReplayFrames((rng.random((6, 8 * n, 8 * n)) * 4000 + 10).astype(np.uint16))
        local, reg = PDILocal(PDIImage(8 * n, n)), np.eye(n_act)
    elif kind is not None:
        wfs = ReplayFrames(_spots(n, 6, rng))
        grid = LensletGrid(n, LENSLET, (0, 0), (LENSLET,) * 2, np.ones(n_act, bool))
        local = ShackHartmannLocal(ShackHartmannImage(grid, 0.1), kind, None)
    if microscope:
        mirror = MicroscopeMirror(ReplayMirror(n_act))
        camera = MicroscopeCamera(ReplayCamera(focal))
    else:
        mirror, camera = CallableMirror(lambda p: None, n_act), CallableCamera(focal.grabber())
    background = np.full((64, 64), 150.0, np.float32)
    return BenchPlant(
        mirror,
        camera,
        CommandUnits(n_act, 0.1, 0.5),
        FocalMetric("strehl", 0.05),
        camera_pipeline=ImagePipeline((3, 4, 64, 64), background, 65000),
        wfs=None if wfs is None else CallableCamera(wfs.grabber(), "wfs"),
        wfs_pipeline=ImagePipeline(None, None, 65000),
        local=local,
        local_to_command=reg,
        watchdog=Watchdog(check_frozen=True),
    )


# ----------------------------------------------------------------------------- devices
def test_replay_devices_answer_with_the_stored_frames(tmp_path):
    rng = np.random.default_rng(1)
    frames = ReplayFrames((rng.random((3, 20, 30)) * 100).astype(np.uint16))
    path = frames.save(tmp_path / "frames.npz")
    loaded = ReplayFrames.load(path)
    np.testing.assert_array_equal(loaded.frames, frames.frames)
    camera = MicroscopeCamera(ReplayCamera(loaded), "camera")
    mirror = MicroscopeMirror(ReplayMirror(5))
    try:
        assert camera.frame_shape == (20, 30)
        got = ReplayFrames.record(camera, 7, between=lambda k: mirror.apply(np.full(5, k / 10)))
    finally:
        camera.close()
    np.testing.assert_array_equal(got.frames, frames.frames[np.arange(7) % 3])
    assert mirror.device.count == 7
    np.testing.assert_array_equal(mirror.device.pattern, np.full(5, 0.6))
    grab = frames.grabber()
    stamps = [grab()[1] for _ in range(100)]
    assert np.all(np.diff(stamps) > 0)  # the watchdog's stale check never fires


def test_bench_loop_on_python_microscope_replay_devices():
    plant = replay_plant("spgd", 4, microscope=True)
    try:
        ctrl = bench_methods.build("spgd", plant, {})
        ctrl.start(plant, 0)
        for _ in range(10):
            ctrl.step(plant)
    finally:
        plant.camera.close()
    assert plant.frames == 20 and plant.mirror.device.count == 20
    assert plant.statistics()["frames"] == 20


def test_bench_readings_are_the_numpy_metrics_of_the_frames():
    plant = replay_plant("dspgd2-sh", 6)
    focal = ReplayFrames(
        (np.random.default_rng(0).random((6, 70, 70)) * 4000 + 200).astype(np.uint16)
    )
    ctrl = bench_methods.build("dspgd2-sh", plant, {})
    ctrl.start(plant, 0)
    ctrl.step(plant)  # frames 0 and 1 of both cameras
    r = plant.measure(np.zeros((1, 2, 36)))  # frames 2 and 3
    pipe, metric = plant.camera_pipeline, plant.metric
    for f in range(2):
        image, _ = pipe.process(focal.frames[2 + f])
        assert r.metric[0, f] == pytest.approx(float(metric.evaluate(image)), rel=1e-12)
    assert r.local.shape == (1, 2, 36) and r.slopes.shape == (1, 2, 2, 36)
    assert np.all(np.isfinite(r.local)) and np.all(r.local > 0)


# ----------------------------------------------------------------------------- allocation
def _step_bytes(ctrl, plant, steps: int = 20) -> int:
    """Largest traced peak (bytes above the start) of one steady-state iteration."""
    for _ in range(30):  # warm up: buffers, caches, compiled kernels
        ctrl.step(plant)
    tracemalloc.start()
    try:
        worst = 0
        for _ in range(steps):
            base = tracemalloc.get_traced_memory()[0]
            tracemalloc.reset_peak()
            ctrl.step(plant)
            worst = max(worst, tracemalloc.get_traced_memory()[1] - base)
    finally:
        tracemalloc.stop()
    return worst


@pytest.mark.skipif(not _jit.ENABLED, reason="the numba kernels are not in use")
@pytest.mark.parametrize("method", ["spgd", "dspgd2-pdi", "dspgd2-sh", "dspgd3", "dspgd4", "wfc"])
def test_a_steady_state_iteration_allocates_no_array(method):
    # N = 32: one command vector is 8 kB; an iteration may allocate only Python's small
    # objects (the step's result, views, the frame's floats)
    plant = replay_plant(method, 32)
    ctrl = bench_methods.build(method, plant, {})
    ctrl.start(plant, 0)
    assert _step_bytes(ctrl, plant) < 4096


def test_the_numpy_path_allocates_per_frame():
    # the bound above can fail: the numpy reference allocates arrays every frame
    code = (
        "import sys; sys.path.insert(0, {tests!r}); import test_realtime as t; "
        "from dspgd.bench import methods as m; p = t.replay_plant('dspgd2-sh', 32); "
        "c = m.build('dspgd2-sh', p, {{}}); c.start(p, 0); print(t._step_bytes(c, p))"
    ).format(tests=str(ROOT / "tests"))
    env = dict(os.environ, DSPGD_KERNELS="numpy")
    res = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True)
    assert res.returncode == 0, res.stderr
    assert int(res.stdout.split()[-1]) > 8 * 32 * 32


# ----------------------------------------------------------------------------- answers
TRAJECTORY = (
    "import sys; sys.path.insert(0, {tests!r}); import numpy as np; import test_realtime as t; "
    "from dspgd.bench import methods as m; p = t.replay_plant({method!r}, 8, seed=3); "
    "c = m.build({method!r}, p, {{}}); c.start(p, 5)\n"
    "for _ in range({steps}): c.step(p)\n"
    "np.save({out!r}, c.commands)"
)


@pytest.mark.parametrize("method", ["spgd", "dspgd2-pdi", "dspgd2-sh", "dspgd4"])
def test_a_100_frame_bench_trajectory_is_the_numpy_one(method, tmp_path):
    u = {}
    for kernels in ("numba", "numpy"):
        out = tmp_path / f"{kernels}.npy"
        code = TRAJECTORY.format(tests=str(ROOT / "tests"), method=method, steps=50, out=str(out))
        env = dict(os.environ, DSPGD_KERNELS=kernels)
        res = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True)
        assert res.returncode == 0, res.stderr
        u[kernels] = np.load(out)
    scale = np.abs(u["numpy"]).max()
    assert scale > 0
    # the metrics agree to float32 rounding, the commands to float32 rounding of the state
    np.testing.assert_allclose(u["numba"], u["numpy"], rtol=0, atol=1e-6 * scale)


# ----------------------------------------------------------------------------- checks
def _with_wfs_frames(plant, change):
    """``plant`` with its wavefront-sensor camera replaying ``change(frames)`` instead."""
    first = plant.wfs.grab()[0]
    frames = np.stack([first] + [plant.wfs.grab()[0] for _ in range(5)])
    plant.wfs = CallableCamera(ReplayFrames(change(frames.copy())).grabber(), "wfs")
    return plant


@pytest.mark.parametrize("method", ["dspgd2-pdi", "dspgd2-sh"])
def test_a_saturated_or_frozen_wfs_frame_counts_as_bad(method):
    def change(frames):
        frames[2, 5:9, 5:9] = 65535  # 16 px of 4096 >= 65000: 0.39 % > 0.1 %
        frames[3] = frames[2]  # the next one identical: frozen
        return frames

    plant = _with_wfs_frames(replay_plant(method, 8), change)
    u = np.zeros((1, 2, 64))
    plant.measure(u)  # frames 0, 1: good
    assert plant.watchdog.bad_total == 0
    plant.measure(u)  # frames 2 (saturated), 3 (frozen); the focal frames between are good
    assert plant.watchdog.bad_total == 2 and plant.watchdog.bad_in_row == 1
    plant.measure(u)  # frames 4, 5: good again
    assert plant.watchdog.bad_total == 2 and plant.watchdog.bad_in_row == 0


@pytest.mark.parametrize("method", ["dspgd2-pdi", "dspgd2-sh", "dspgd4"])
def test_a_nan_pixel_of_the_wfs_stops_the_bench(method):
    from dspgd.errors import SafetyError

    def change(frames):
        frames = frames.astype(np.float32)
        frames[1, 20, 30] = np.nan  # inside a lenslet cell / the PDI aperture
        return frames

    plant = _with_wfs_frames(replay_plant(method, 8), change)
    plant.measure(np.zeros((1, 1, 64)))
    with pytest.raises(SafetyError, match="not finite"):
        plant.measure(np.zeros((1, 1, 64)))


@pytest.mark.parametrize("k", [1, 2, 3])
def test_the_mean_local_metrics_are_numpys_mean(k):
    plant = replay_plant("dspgd2-sh", 8)
    rng = np.random.default_rng(12)
    r = plant.measure(rng.standard_normal((1, k, 64)) * 0.05)
    np.testing.assert_array_equal(plant.last_local, r.local[0].mean(axis=0))
