"""Bad input refused where it enters, in one line (issues #10 and #15): one limit per field,
non-finite and mis-shaped data, physically meaningless config values, resource limits."""

from __future__ import annotations

import dataclasses
import pickle

import numpy as np
import pytest
from toy_plants import ToyPlant, full_rank_slopes

from dspgd._validation import NonFiniteReadingError, check_reading
from dspgd.config.io import parse_config
from dspgd.config.schema import SCHEMA, SECTION_CLASSES
from dspgd.control import SPGD, WFC, DecoupledSPGD
from dspgd.errors import ConfigError
from dspgd.loop import LoopInterrupted, NonFiniteReading, run_loop
from dspgd.methods import System, build
from dspgd.optics.deformable_mirror import DeformableMirror
from dspgd.optics.pupil import Pupil
from dspgd.plant.aberrations import StaticAberration
from dspgd.plant.protocol import Reading
from dspgd.plant.simulation import NoiseModel

BASE = '[experiment]\nname = "t"\nmethods = ["spgd"]\nrealizations = 2\niterations = 3\n'


def refused(text: str) -> str:
    with pytest.raises(ConfigError) as err:
        parse_config(BASE + text)
    msg = str(err.value)
    assert "\n" not in msg
    return msg


def test_config_limits_are_the_dataclass_limits():
    """One limit per field: every generated config field carries the very Limits object of
    its dataclass field (no copy that could drift)."""
    for section, cls in SECTION_CLASSES.items():
        for f in dataclasses.fields(cls):
            if "dspgd" in f.metadata:
                assert SCHEMA[section][f.name].limits is f.metadata["dspgd"], (section, f.name)


def test_one_actuator_limit_for_objects_and_configs():
    with pytest.raises(ValueError) as err:
        DeformableMirror(Pupil(64), n_actuators=100)
    assert str(err.value) == (
        "n_actuators=100: must be <= pupil.n_pix / 2 = 32 (2 pixels per actuator pitch)"
    )
    assert DeformableMirror(Pupil(64), n_actuators=32).pitch == pytest.approx(0.8 / 32)
    msg = refused("[pupil]\nn_pix = 64\n[mirror]\nn_actuators = 33\n")
    assert msg.startswith("mirror.n_actuators = 33: must be <= pupil.n_pix / 2 = 32")
    # the same lower limits in both places
    with pytest.raises(ValueError, match="n_actuators=1: must be >= 2"):
        DeformableMirror(Pupil(64), n_actuators=1)
    assert refused("[mirror]\nn_actuators = 1\n").startswith("mirror.n_actuators = 1: must be >= 2")
    with pytest.raises(ValueError, match="n_pix=4: must be >= 8"):
        Pupil(4)
    assert refused("[pupil]\nn_pix = 4\n").startswith("pupil.n_pix = 4: must be >= 8")


def _screens(n_pix=32, batch=2):
    rng = np.random.default_rng(0)
    return (rng.standard_normal((batch, n_pix, n_pix)) * 0.3).astype(np.float32)


SMALL = System().with_({"pupil.n_pix": 32, "mirror.n_actuators": 4})


def test_nan_outside_the_pupil_changes_nothing_inside_is_refused():
    clean = _screens()
    dirty = clean.copy()
    dirty[:, 0, 0] = np.nan  # a corner pixel: outside the circular aperture
    assert not SMALL.pupil.mask[0, 0]
    results = []
    for screens in (clean, dirty):
        plant, ctl = build("spgd", StaticAberration(screens), SMALL, seed=1)
        from dspgd.loop import run_loop

        results.append(run_loop(plant, ctl, 3, seed=1))
    np.testing.assert_array_equal(results[0].strehl, results[1].strehl)
    np.testing.assert_array_equal(results[0].metric, results[1].metric)
    inside = clean.copy()
    inside[1, 16, 16] = np.inf
    with pytest.raises(ValueError, match=r"^phase\[1, 16, 16\] = inf: must be finite"):
        build("spgd", StaticAberration(inside), SMALL)


def test_screens_of_the_wrong_kind_are_refused():
    with pytest.raises(TypeError, match="phase has dtype complex64: expected a real phase"):
        StaticAberration(_screens().astype(np.complex64))
    with pytest.raises(ValueError, match=r"phase has shape \(2, 30, 30\): expected \(2, 32, 32\)"):
        build("spgd", StaticAberration(_screens(30)), SMALL)


def test_commands_of_another_batch_are_refused():
    plant, _ = build("spgd", StaticAberration(_screens()), SMALL)
    plant.measure(np.zeros((2, 1, 16)))
    with pytest.raises(ValueError, match=r"commands has shape \(1, 1, 16\): expected \(2, K, 16\)"):
        plant.measure(np.zeros((1, 1, 16)))  # the batch changes from 2 to 1 midway
    with pytest.raises(TypeError, match="expected real"):
        plant.measure(np.zeros((2, 1, 16), np.complex64))


def test_influence_cube_checked():
    pupil = Pupil(32)
    cube = DeformableMirror(pupil, 4).influence_functions()
    outside = cube.copy()
    outside[:, 0, 0] = np.nan
    dm = DeformableMirror(pupil, 4, influence=outside)
    u = np.random.default_rng(1).standard_normal((3, 16)).astype(np.float32)
    ref = DeformableMirror(pupil, 4, influence=cube)
    np.testing.assert_array_equal(dm.phase(u)[:, pupil.mask], ref.phase(u)[:, pupil.mask])
    assert np.all(np.isfinite(dm.phase(u)))
    cube[5, 16, 16] = np.nan
    with pytest.raises(ValueError, match=r"^influence\[5, 16, 16\] = nan: must be finite"):
        DeformableMirror(pupil, 4, influence=cube)


def test_user_plant_readings_checked():
    check_reading(Reading(metric=np.ones((2, 3))), 2, 3)
    with pytest.raises(ValueError, match=r"reading.metric has shape \(2,\): expected \(2, 3\)"):
        check_reading(Reading(metric=np.ones(2)), 2, 3)
    bad = np.ones((2, 3, 4))
    bad[1, 2, 0] = np.nan
    with pytest.raises(ValueError, match=r"^reading.local\[1, 2, 0\] = nan"):
        check_reading(Reading(metric=np.ones((2, 3)), local=bad), 2, 3)


class GarbagePlant(ToyPlant):
    """A user's plant whose ``field`` reading turns NaN for one realization on its
    ``at``-th ``measure`` call (a camera delivering garbage), whatever the commands."""

    def __init__(self, *args, field: str, at: int, realization: int, **kwargs):
        super().__init__(*args, **kwargs)
        self.field, self.at, self.row = field, at, self.realizations.index(realization)

    def measure(self, commands):
        reading = super().measure(commands)
        if self.calls == self.at:
            getattr(reading, self.field)[self.row, 1, ...] = np.nan
        return reading


@pytest.mark.parametrize("field", ["metric", "local"])
def test_a_non_finite_reading_stops_the_loop_naming_it_with_the_partial_history(field):
    """Finite commands, a NaN reading: a plant fault (the simulated divergence flag is for
    commands), stopped at the reading with the history so far; main flagged and went on."""
    plant = GarbagePlant(6, batch=[3, 5, 7], seed=1, local="square", field=field, at=5,
                         realization=5)  # fmt: skip
    ctl = DecoupledSPGD(0.5, 0.1) if field == "local" else SPGD(2.0, 0.1)
    with pytest.raises(NonFiniteReading) as info:
        run_loop(plant, ctl, 20, seed=2)
    err = info.value
    msg = str(err)
    assert "\n" not in msg and msg.startswith("run_loop stopped at iteration 5 of 20")
    assert f"reading.{field}[1, 1" in msg and "= nan" in msg
    assert "(realization 5, frame 1 of 2" in msg
    assert "plant fault" in msg
    assert (err.field, err.realization, err.index[:2], err.iteration) == (field, 5, (1, 1), 4)
    assert isinstance(err, LoopInterrupted) and isinstance(err.__cause__, NonFiniteReadingError)
    h = err.history
    assert h.metric.shape == (3, 5) and np.all(np.isfinite(h.metric[:, 1:]))
    assert not h.diverged.any()  # a plant fault is not a divergence of the controller
    # the iterations before the fault are those of a healthy run, bit for bit
    ctl = DecoupledSPGD(0.5, 0.1) if field == "local" else SPGD(2.0, 0.1)
    ok = run_loop(ToyPlant(6, batch=[3, 5, 7], seed=1, local="square"), ctl, 4, seed=2)
    np.testing.assert_array_equal(h.metric, ok.metric)
    again = pickle.loads(pickle.dumps(err))  # crosses a -j or Dask worker boundary intact
    assert type(again) is NonFiniteReading and str(again) == msg and again.index == err.index
    np.testing.assert_array_equal(again.history.metric, h.metric)


def test_a_non_finite_calibration_reading_is_refused():
    """The readings of a controller's calibration (``start``) enter checked too."""
    plant = GarbagePlant(4, batch=2, slopes=full_rank_slopes(4, 3), field="slopes", at=1,
                         realization=1)  # fmt: skip
    with pytest.raises(NonFiniteReadingError, match=r"^reading.slopes\[1, 1, 0, 0\] = nan"):
        run_loop(plant, WFC(gain=0.5, poke=0.1), 3)


@pytest.mark.parametrize(
    ("text", "start"),
    [
        ("[noise]\nmetric = 1.5\n", "noise.metric = 1.5: must be <= 1"),
        ("[noise]\ncommand = 2.0\n", "noise.command = 2.0: must be <= 1"),
        ("[noise]\nmetric = 1e300\n", "noise.metric = 1e+300: must be <= 1"),
        ("[gains.spgd]\ngamma = 1e12\n", "gains.spgd.gamma = 1000000000000.0: must be <= 1e+06"),
        ("[aberration]\nlast_mode = 100000\n", "aberration.last_mode = 100000: must be <= 210"),
        ("[aberration]\nlast_mode = 300\n", "aberration.last_mode = 300: must be <= 210"),
        ("[aberration]\nmax_radial_order = 40\n",
         "aberration.max_radial_order = 40: must be <= 18"),
    ],
)  # fmt: skip
def test_meaningless_values_refused(text, start):
    assert refused(text).startswith(start)


def test_noise_model_shares_the_bound():
    with pytest.raises(ValueError, match="noise.metric=1.5: must be <= 1"):
        NoiseModel(metric=1.5)


def test_largest_allowed_modes_are_computable():
    """The bounds sit below where the covariances fail (measured: Noll J = 229, AR(1) radial
    order 20): the largest allowed values build."""
    from dspgd.config.build import MAX_AR1_RADIAL_ORDER, MAX_NOLL_MODE
    from dspgd.optics.turbulence import ZernikeAR1, zernike_screens

    zernike_screens(Pupil(16), 6.0, first=4, last=MAX_NOLL_MODE, batch=1, seed=0)
    ZernikeAR1(1.0, d_over_r0=6.0, max_radial_order=MAX_AR1_RADIAL_ORDER)


def test_memory_limit(monkeypatch):
    assert refused("[pupil]\nn_pix = 100000\n").startswith("pupil.n_pix = 100000: spgd needs")
    with pytest.raises(ConfigError) as err:
        parse_config('[experiment]\nname = "t"\nmethods = ["spgd"]\nrealizations = 1000000\n')
    msg = str(err.value)
    assert msg.startswith("experiment.realizations = 1000000: spgd needs about")
    assert "of physical memory" in msg
    monkeypatch.setenv("DSPGD_MEMORY_LIMIT_GB", "0.01")
    with pytest.raises(ConfigError, match=r"DSPGD_MEMORY_LIMIT_GB = 0.01"):
        parse_config(BASE)
    monkeypatch.setenv("DSPGD_MEMORY_LIMIT_GB", "lots")
    with pytest.raises(ConfigError, match="DSPGD_MEMORY_LIMIT_GB = 'lots'"):
        parse_config(BASE)


@pytest.mark.parametrize(
    ("text", "start"),
    [
        ("iterations = 1000000000", "experiment.iterations = 1000000000: spgd needs"),
        ("[metric]\npadding = 1000\n", "metric.padding = 1000: spgd needs"),
        ("[pupil]\nn_pix = 100000\n", "pupil.n_pix = 100000: spgd needs"),
    ],
)
def test_an_absurd_size_is_refused_naming_its_key(text, start, monkeypatch):
    """The memory refusal names the key that makes one realization too big (main named
    ``pupil.n_pix = 128`` for 10^9 iterations and for a padding of 1000); the cost limit is
    raised so that the memory check is the one that refuses."""
    monkeypatch.setenv("DSPGD_MAX_WORK", "1e15")
    doc = BASE.replace("iterations = 3", text) if text.startswith("it") else BASE + text
    with pytest.raises(ConfigError) as err:
        parse_config(doc)
    assert str(err.value).startswith(start) and "GB at peak, above the limit" in str(err.value)


def test_residual_maps_of_the_results_fed_back_in_run_finite():
    """The results' own ``residual`` maps (NaN outside the pupil, float32) used as screens:
    the NaN outside are zeroed by rule, the run is finite and equals the zero-filled maps'."""
    from dspgd.study.compute import run_point

    cfg = parse_config(BASE + "[pupil]\nn_pix = 32\n[mirror]\nn_actuators = 4\n")
    maps = run_point("spgd", cfg, [0, 1])["residual"].values  # (2, 32, 32)
    assert maps.dtype == np.float32 and np.isnan(maps[:, ~SMALL.pupil.mask]).all()
    assert np.isfinite(maps[:, SMALL.pupil.mask]).all()
    runs = []
    for screens in (maps, np.where(SMALL.pupil.mask, maps, 0).astype(np.float32)):
        plant, ctl = build("spgd", StaticAberration(screens), SMALL, seed=1)
        runs.append(run_loop(plant, ctl, 3, seed=1))
    assert np.isfinite(runs[0].strehl).all() and not runs[0].diverged.any()
    np.testing.assert_array_equal(runs[0].strehl, runs[1].strehl)
    np.testing.assert_array_equal(runs[0].metric, runs[1].metric)


def test_memory_estimate_is_linear_in_realizations():
    from dspgd.config.build import system_from
    from dspgd.config.resources import per_realization_bytes, point_memory

    cfg = parse_config(BASE)
    system = system_from(cfg)
    cfg["experiment"] = dict(cfg["experiment"], realizations=1)
    one = point_memory("spgd", cfg, system)
    cfg["experiment"] = dict(cfg["experiment"], realizations=3)
    three = point_memory("spgd", cfg, system)
    assert three - one == pytest.approx(2 * per_realization_bytes("spgd", cfg, system))
    # P = 128, K = 2 frames, padding 2: the padded far field dominates: 2 * 20 B * 256^2
    assert per_realization_bytes("spgd", cfg, system) > 2 * 20 * 256**2
