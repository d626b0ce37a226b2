"""dspgd.bench in process: camera metrics against the simulation, lenslet-grid registration,
units and safety, anti-windup and warm start, the run log, config validation."""

from __future__ import annotations

import socket

import netCDF4
import numpy as np
import pytest

from dspgd.bench.calibration import Calibration
from dspgd.bench.devices import CallableCamera, CallableMirror
from dspgd.bench.images import (
    FocalMetric,
    LensletGrid,
    PDIImage,
    ShackHartmannImage,
    diffraction_references,
)
from dspgd.bench.plant import BenchPlant
from dspgd.bench.runlog import RunLog, last_commands, save_fits
from dspgd.bench.safety import CommandUnits, Watchdog
from dspgd.control import SPGD
from dspgd.errors import ConfigError, SafetyError
from dspgd.methods import System, build
from dspgd.optics.deformable_mirror import DeformableMirror
from dspgd.optics.far_field import FarField
from dspgd.optics.pupil import Pupil
from dspgd.optics.turbulence import zernike_screens
from dspgd.plant.aberrations import StaticAberration
from dspgd.random import BatchRNG
from dspgd.sensors.point_diffraction import PointDiffractionInterferometer
from dspgd.sensors.regions import block_regions
from dspgd.sensors.shack_hartmann import ShackHartmann


@pytest.fixture(scope="module")
def screens():
    pupil = Pupil(128, 0.8)
    phase, _ = zernike_screens(
        pupil, 6.0, first=4, last=20, batch=3, seed=BatchRNG(1, [0, 1, 2]), target_rms=1.2
    )
    return pupil, phase


# ----------------------------------------------------------------------------- metrics
def test_focal_metrics_equal_the_simulation_on_its_psf(screens):
    pupil, phase = screens
    ff = FarField(pupil, padding=2)
    psf = ff.psf(phase, centred=True)
    s_ref, j2_ref = diffraction_references(ff.diffraction_limited_psf)
    q = psf.shape[-1]
    kw = dict(
        strehl_reference=s_ref, sharpness_reference=j2_ref, pixel_scale=0.5, axis=(q // 2, q // 2)
    )
    # peak / flux over the diffraction-limited ratio is the Strehl (flux is conserved)
    np.testing.assert_allclose(FocalMetric("J4", **kw).evaluate(psf), ff.strehl(psf), rtol=1e-5)
    np.testing.assert_allclose(FocalMetric("J2", **kw).evaluate(psf), ff.sharpness(psf), rtol=1e-5)
    np.testing.assert_allclose(
        FocalMetric("J3", **kw).evaluate(psf),
        ff.power_in_bucket(psf, 1.22, centred=True),
        rtol=1e-5,
    )
    np.testing.assert_allclose(
        FocalMetric("J1", **kw).evaluate(psf), ff.mean_square_radius(psf, centred=True), rtol=1e-5
    )
    assert FocalMetric("J1").maximize is False and FocalMetric("J4").maximize is True
    # a camera's exposure does not change a flux-normalised metric
    np.testing.assert_allclose(
        FocalMetric("J4", **kw).evaluate(37.0 * psf), ff.strehl(psf), rtol=1e-5
    )


def test_shack_hartmann_image_finds_the_grid_and_reproduces_sr(screens):
    pupil, phase = screens
    sh = ShackHartmann(pupil, 8)
    rd = sh.measure(phase, return_spots=True)
    mosaic = sh.mosaic(rd.spots)
    image = np.pad(mosaic, ((0, 0), (9, 3), (5, 7)))  # the grid is not at the frame corner
    grid = LensletGrid.find(image[0], 8)
    assert grid.origin == (9, 5) and grid.pixels == sh.pixels_per_lenslet
    np.testing.assert_array_equal(grid.valid, sh.valid)  # same valid set as the simulation
    m = ShackHartmannImage(grid).measure(image)
    np.testing.assert_allclose(m["sr"], rd.sr, atol=2e-4)  # pixels
    np.testing.assert_allclose(m["centroids"], rd.centroids, atol=2e-4)
    ratio = m["j2"] / rd.j2  # the simulation normalises by a flat full subaperture's J2
    assert np.ptp(ratio) / ratio.mean() < 1e-4


def test_lenslet_grid_refuses_a_fractional_pitch():
    rng = np.random.default_rng(0)
    image = np.zeros((200, 200), np.float32)
    centres = 10 + 22.5 * np.arange(8)  # 22.5 px pitch
    for cy in centres:
        for cx in centres:
            image[int(cy), int(cx)] = 1.0 + rng.random()
    with pytest.raises(ValueError, match="not a whole number of pixels"):
        LensletGrid.find(image, 8)


def test_pdi_image_intensities_equal_the_simulation(screens):
    pupil, phase = screens
    pdi = PointDiffractionInterferometer(
        pupil, pinhole_diameter=1.0, regions=block_regions(pupil, 8)
    )
    rd = pdi.measure(phase, return_image=True)
    got = PDIImage(128, 8).intensities(rd.interferogram)
    np.testing.assert_allclose(got, rd.intensity, rtol=1e-5, atol=1e-7)


# ----------------------------------------------------------------------------- toy bench
class ToyBench:
    """A small physical bench behind two callables: a 6 x 6 mirror (device units
    ``0.5 + 0.05 * rad``) and a focal-plane camera (the PSF of a static aberration)."""

    def __init__(self, repeat_timestamp: bool = False, saturate: float | None = None):
        self.pupil = Pupil(32, 0.8)
        self.dm = DeformableMirror(self.pupil, 6, 0.15)
        phase, _ = zernike_screens(
            self.pupil, 6.0, first=4, last=10, batch=1, seed=3, target_rms=0.8
        )
        self.phase = phase
        self.ff = FarField(self.pupil, padding=2)
        self.patterns: list[np.ndarray] = []
        self.pattern = np.full(36, 0.5)
        self.t = 0.0
        self.repeat = repeat_timestamp
        self.saturate = saturate

    def apply(self, pattern):
        self.pattern = np.array(pattern)
        self.patterns.append(self.pattern)

    def rad(self):
        return (self.pattern - 0.5) / 0.05

    def grab(self):
        self.t += 0.0 if self.repeat else 1e-3
        img = self.ff.psf(self.phase + self.dm.phase(self.rad()[None].astype(np.float32)))[0]
        if self.saturate is not None:
            img = np.minimum(img * 1000, self.saturate)
        return img, self.t

    def true_strehl(self):
        return float(
            self.ff.peak_strehl(self.phase + self.dm.phase(self.rad()[None].astype(np.float32)))[0]
        )

    def plant(self, device_range=(0.0, 1.0), **kw) -> BenchPlant:
        s_ref, _ = diffraction_references(self.ff.diffraction_limited_psf)
        units = CommandUnits(36, gain=0.05, offset=0.5, device_range=device_range)
        return BenchPlant(
            CallableMirror(self.apply, 36),
            CallableCamera(self.grab),
            units,
            FocalMetric("strehl", s_ref),
            **kw,
        )


def test_bench_plant_closes_the_loop_with_spgd_on_callables():
    bench = ToyBench()
    plant = bench.plant()
    s0 = bench.true_strehl()
    ctrl = SPGD(gamma=8.0, tau=0.1)
    ctrl.start(plant, 0)
    for _ in range(150):
        ctrl.step(plant)
    plant.apply(ctrl.commands[0])
    assert s0 < 0.6 and bench.true_strehl() > s0 + 0.25
    # radians inside, device units outside
    np.testing.assert_allclose(bench.patterns[-1], 0.5 + 0.05 * ctrl.commands[0])
    st = plant.statistics()
    assert st["frames"] == 300 and st["rate"] > 0 and st["latency_max"] >= st["latency_median"]


def test_clipping_keeps_device_range_and_state_inside():
    bench = ToyBench()
    lo, hi = 0.49, 0.51  # +-0.2 rad: far smaller than the aberration
    plant = bench.plant(device_range=(lo, hi))
    ctrl = SPGD(gamma=64.0, tau=0.1)
    ctrl.start(plant, 0)
    for _ in range(60):
        ctrl.step(plant)
        assert np.all(np.abs(ctrl.commands) <= 0.2 + 1e-12)  # the integrator never leaves
    pats = np.array(bench.patterns)
    assert pats.min() >= lo and pats.max() <= hi  # nor does any frame
    assert plant.clipped > 0 and ctrl.held.any()


def test_non_finite_commands_are_refused_before_the_device():
    bench = ToyBench()
    plant = bench.plant()
    with pytest.raises(SafetyError, match="NaN"):
        plant.measure(np.full((1, 1, 36), np.nan))
    assert bench.patterns == []


def test_watchdog_stops_on_stale_and_saturated_frames():
    plant = ToyBench(repeat_timestamp=True).plant(watchdog=Watchdog(max_bad_frames=3))
    with pytest.raises(SafetyError, match="stale"):
        plant.measure(np.zeros((1, 4, 36)))
    from dspgd.bench.images import ImagePipeline

    bench = ToyBench(saturate=5.0)
    plant = bench.plant(camera_pipeline=ImagePipeline(saturation=5.0), watchdog=Watchdog(1, 1e-3))
    with pytest.raises(SafetyError, match="saturated"):
        plant.measure(np.zeros((1, 1, 36)))


def test_dry_run_exercises_devices_but_keeps_the_mirror_flat():
    bench = ToyBench()
    plant = bench.plant(dry_run=True, watchdog=Watchdog(check_frozen=False))
    ctrl = SPGD(gamma=8.0, tau=0.1)
    ctrl.start(plant, 0)
    for _ in range(5):
        ctrl.step(plant)
    assert len(bench.patterns) == 10
    np.testing.assert_array_equal(np.array(bench.patterns), 0.5)


# ----------------------------------------------------------------------------- anti-windup
def _strehl_curve(plant, ctrl, iterations):
    out = []
    for _ in range(iterations):
        ctrl.step(plant)
        out.append(plant.evaluate(ctrl.commands)["strehl"])
    return np.array(out)


@pytest.mark.slow
def test_anti_windup_on_the_simulated_stroke_limit(screens):
    """Stroke 0.15 rad against a 1.2 rad RMS screen: the state stays in range (it would wind
    up to several radians without the clamp), and once the stroke is lifted the loop converges
    as fast as a fresh start."""
    pupil, phase = screens
    ab = StaticAberration(phase[:2])
    plant, ctrl = build("dspgd2-pdi", ab, System().with_(stroke=0.15), seed=1)
    assert plant.command_range == (-0.15, 0.15)
    ctrl.start(plant, 7)
    for _ in range(80):
        ctrl.step(plant)
        assert np.abs(ctrl.commands).max() <= 0.15 + 1e-12
    assert ctrl.held.mean() > 0.2
    # the same loop with the clamp hidden from the controller winds up
    plant_w, ctrl_w = build("dspgd2-pdi", ab, System().with_(stroke=0.15), seed=1)
    plant_w.command_range = None
    ctrl_w.start(plant_w, 7)
    for _ in range(80):
        ctrl_w.step(plant_w)
    assert np.abs(ctrl_w.commands).max() > 3 * 0.15
    # restore the range: compare with a fresh start on the unlimited mirror
    plant.mirror.stroke = None
    plant.command_range = None
    ctrl.update_limits(plant)
    restored = _strehl_curve(plant, ctrl, 100)
    fresh_plant, fresh = build("dspgd2-pdi", ab, System(), seed=1)
    fresh.start(fresh_plant, 7)
    new = _strehl_curve(fresh_plant, fresh, 100)
    for k in (30, 60, 99):  # mean over the two screens, iteration k
        assert restored[k].mean() >= new[k].mean() - 0.05, (k, restored[k], new[k])
    assert restored[-1].min() > 0.8


def test_warm_start_and_clipped_initial_commands():
    bench = ToyBench()
    plant = bench.plant(device_range=(0.45, 0.55))  # +-1 rad
    ctrl = SPGD(gamma=8.0, tau=0.1)
    u0 = np.linspace(-2, 2, 36)
    ctrl.start(plant, 0, initial=u0)
    np.testing.assert_allclose(ctrl.commands[0], np.clip(u0, -1, 1))
    with pytest.raises(ValueError, match="initial"):
        ctrl.start(plant, 0, initial=np.zeros(5))


def test_max_step_limits_each_update():
    bench = ToyBench()
    plant = bench.plant(max_step=0.01)
    ctrl = SPGD(gamma=500.0, tau=0.1)
    ctrl.start(plant, 0)
    prev = ctrl.commands
    for _ in range(10):
        ctrl.step(plant)
        assert np.abs(ctrl.commands - prev).max() <= 0.01 + 1e-12
        prev = ctrl.commands


# ----------------------------------------------------------------------------- files
def test_run_log_is_flushed_per_iteration_and_resumes(tmp_path):
    path = tmp_path / "run.nc"
    log = RunLog(path, 4, 3, {"method": "spgd", "config": {"a": 1}})
    for i in range(3):
        log.write(i, np.full(4, i), 0.1 * i, np.ones(3), 1.0, 2.0, 2, 0)
    # read by another handle while the writer is still open: every finished iteration is there
    n, last, clipped = last_commands(path)
    assert n == 3 and np.array_equal(last, np.full(4, 2.0)) and clipped == 0
    log.close()
    log = RunLog(path, 4, 3, {}, resume=True)
    log.write(3, np.full(4, 3.0), 0.3, None, 1.0, 2.0, 2, 1)
    log.close()
    with netCDF4.Dataset(path) as ds:
        assert ds.dimensions["iteration"].size == 4 and ds.method == "spgd"
        np.testing.assert_array_equal(ds["iteration"][:], [0, 1, 2, 3])
    from astropy.io import fits

    save_fits(tmp_path / "final.fits", np.arange(4.0), 0.5 + np.arange(4.0), {"METHOD": "spgd"})
    with fits.open(tmp_path / "final.fits") as h:
        np.testing.assert_array_equal(h[0].data, np.arange(4.0))
        assert h[0].header["BUNIT"] == "rad" and h["PATTERN"].data[1] == 1.5


def test_calibration_round_trip_and_mismatch(tmp_path):
    cal = Calibration(
        "pdi", 64, local_to_command=np.eye(64), metadata={"channels": 8, "roi": None, "poke": 0.3}
    )
    cal.save(tmp_path / "c.npz")
    back = Calibration.load(tmp_path / "c.npz")
    assert back.kind == "pdi" and back.metadata["poke"] == 0.3
    np.testing.assert_array_equal(back.local_to_command, np.eye(64))
    from dspgd.bench.config import load_bench

    path = tmp_path / "b.toml"
    text = BENCH.format(port=1, extra="").replace("n_commands = 64", "n_commands = {n}")
    text += '[wfs]\nkind = "pdi"\n[control]\nmethod = "dspgd2-pdi"\n'
    path.write_text(text.format(n=64).replace("[mirror]", 'wfs = "PYRO:wfs@127.0.0.1:1"\n[mirror]'))
    back.check(load_bench(path))  # made for this bench
    path.write_text(text.format(n=81).replace("[mirror]", 'wfs = "PYRO:wfs@127.0.0.1:1"\n[mirror]'))
    with pytest.raises(ConfigError, match="n_actuators = 64, the config 81"):
        back.check(load_bench(path))


# ----------------------------------------------------------------------------- config / CLI
def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


BENCH = """
[devices]
mirror = "PYRO:mirror@127.0.0.1:{port}"
camera = "PYRO:camera@127.0.0.1:{port}"
[mirror]
n_commands = 64
{extra}
"""


@pytest.mark.parametrize(
    "extra, match",
    [
        ("colour = 1", "unknown key [mirror] colour"),
        ("actuators = 64", "[mirror] actuators = 64: renamed, write n_commands = 64 (the "),
        ("n_actuators = 64", "[mirror] n_actuators = 64: renamed, write n_commands = 64 (the "),
        ("range = [0.0, 'x']", "[mirror] range[1] = 'x': must be a number"),
        ("[control]\ngains = { tau = -1 }", "gains.tau = -1"),
        ("gain = 'nofile.txt'", "no such file"),
        ("range = [1.0, 0.0]", "need lo < hi"),
        ("[control]\nmethod = 'dspgd2-pdi'", "needs 'pdi'"),
        ("[camera]\nroi = [0, 0, 10]", "list of 4"),
    ],
)
def test_bad_bench_configs_exit_2_in_one_line(tmp_path, capsys, extra, match):
    from dspgd.cli.main import main

    path = tmp_path / "b.toml"
    path.write_text(BENCH.format(port=_free_port(), extra=extra))
    assert main(["bench", "run", str(path), "-o", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err.strip()
    assert match in err and len(err.splitlines()) == 1
    assert not (tmp_path / "out").exists()


def test_unreachable_uri_exits_2_naming_the_device(tmp_path, capsys):
    from dspgd.cli.main import main

    path = tmp_path / "b.toml"
    port = _free_port()  # nothing listens there
    path.write_text(BENCH.format(port=port, extra=""))
    assert main(["bench", "flat", str(path)]) == 2
    err = capsys.readouterr().err.strip()
    assert f"mirror PYRO:mirror@127.0.0.1:{port}" in err and len(err.splitlines()) == 1


def test_the_virtual_bench_config_names_its_renamed_key(tmp_path):
    from dspgd.bench.virtual import load_virtual

    path = tmp_path / "v.toml"
    path.write_text("[mirror]\nactuators = 8\n")
    with pytest.raises(ConfigError, match="actuators = 8: renamed, write n_actuators = 8") as err:
        load_virtual(path)
    assert len(str(err.value).splitlines()) == 1
    path.write_text("[mirror]\nn_actuators = 6\ngeometry = 'fried'\n")
    assert load_virtual(path)["mirror"].n_actuators == 6


def test_the_docs_key_tables_are_the_config_fields():
    """docs/bench.md shows every key of both configs as the dataclasses declare it."""
    pytest.importorskip("microscope")
    from pathlib import Path

    from dspgd.bench import config, virtual
    from dspgd.bench.sections import key_table

    text = (Path(__file__).resolve().parents[1] / "docs" / "bench.md").read_text()
    for sections in (config.SECTIONS, virtual.SECTIONS):
        table = key_table(sections)
        assert table in text, table
        assert table.count("\n") == sum(len(c.__dataclass_fields__) for c in sections.values()) + 1
