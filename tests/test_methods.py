"""The SPGD family on the paper's static setup (§2.5, §5.1-5.2), with the honest diagnostics.

Setup: 128 x 128 pupil, D = 0.8 m, 8 x 8 mirror (coupling 0.15), 12 screens of Noll modes
4..20 with Kolmogorov statistics scaled to 1.2 rad RMS (initial Strehl about 0.27, §5.1),
default gains of :mod:`dspgd.methods`.
"""

import numpy as np
import pytest

from dspgd.control import SPGD, DecoupledSPGD
from dspgd.loop import correlation, run_loop
from dspgd.methods import METHODS, System, build, fitting_limit, mirror
from dspgd.optics.far_field import FarField
from dspgd.optics.turbulence import zernike_screens
from dspgd.plant.aberrations import StaticAberration
from dspgd.plant.protocol import Reading
from dspgd.plant.simulation import NoiseModel

SYSTEM = System()
ITERATIONS = {"spgd": 200, "sspgd": 100, "dspgd1": 100, "m-dspgd2": 100}


@pytest.fixture(scope="module")
def screens():
    return zernike_screens(SYSTEM.pupil, 6.0, batch=12, seed=1, target_rms=1.2)[0]


def run(method, screens, system=SYSTEM, iterations=None, seed=2, **gains):
    plant, ctl = build(method, StaticAberration(screens), system, seed=seed, **gains)
    return run_loop(plant, ctl, iterations or ITERATIONS.get(method, 40), seed=seed)


def test_paper_initial_strehl(screens):
    s0 = FarField(SYSTEM.pupil).peak_strehl(screens)
    assert 0.22 < s0.mean() < 0.32  # paper §5.1: "around 0.27"
    np.testing.assert_allclose(SYSTEM.pupil.rms(screens), 1.2, rtol=1e-5)


#: The paper's methods (the methods beyond it have their own test in test_methods_beyond.py).
PAPER_METHODS = ("spgd", "sspgd", "dspgd1", "dspgd2-pdi", "dspgd2-sh", "dspgd3", "dspgd4",
                 "m-dspgd1", "m-dspgd2", "wfc")  # fmt: skip


def test_paper_methods_come_first_in_the_registry():
    assert tuple(METHODS[: len(PAPER_METHODS)]) == PAPER_METHODS


@pytest.mark.slow
@pytest.mark.parametrize("method", PAPER_METHODS)
def test_every_method_raises_mean_strehl(method, screens):
    system = SYSTEM.with_(n_actuators=16, channels=8) if method[:2] == "m-" else SYSTEM
    h = run(method, screens, system)
    gain = h.strehl[:, -1] - h.strehl[:, 0]
    # paired over the 12 realizations: the mean gain is at least 3 standard errors above 0
    assert gain.mean() > 3 * gain.std(ddof=1) / np.sqrt(gain.size), method
    assert np.all(np.isfinite(h.strehl))
    per_iteration = {"wfc": 1}.get(method, 2)
    assert np.all(np.diff(h.frames) == per_iteration)


@pytest.mark.slow
def test_pdi_decoupling_in_40_beats_spgd_in_200(screens):
    pdi = run("dspgd2-pdi", screens, iterations=40)
    spgd = run("spgd", screens, iterations=200)
    assert pdi.strehl[:, -1].mean() > spgd.strehl[:, -1].mean()
    # measured: 0.964 after 40 (0.958 after 10) against 0.850 after 200
    assert pdi.strehl[:, 10].mean() > 0.9
    # PDI decoupling reaches the mirror's fitting limit (least-squares fit: 0.970)
    limit = fitting_limit(screens, mirror(SYSTEM))
    assert pdi.strehl[:, -1].mean() > limit.mean() - 0.02


@pytest.mark.slow
def test_noise_lowers_final_strehl_monotonically(screens):
    finals = []
    for r in (0.0, 0.1, 0.3, 1.0):
        system = SYSTEM.with_(noise=NoiseModel(metric=r))
        finals.append(run("dspgd2-pdi", screens, system, iterations=40).strehl[:, -1].mean())
    # measured: 0.964, 0.957, 0.930, 0.84
    assert np.all(np.diff(finals) < 0), finals


@pytest.mark.slow
def test_wfc_reaches_fitting_limit(screens):
    h = run("wfc", screens, iterations=20)
    plant, _ = build("wfc", StaticAberration(screens), SYSTEM)
    limit = fitting_limit(screens, plant.mirror)  # the (N+1)^2 Fried mirror: 0.997
    # slope-space least squares lands within 1.5 % of the phase-space fit (measured 1.0 %)
    np.testing.assert_allclose(h.strehl[:, -1].mean(), limit.mean(), rtol=0.015)
    assert h.frames[0] == 2 * plant.n_commands  # push-pull calibration frames


def test_mismatched_sensor_coarser_than_mirror(screens):
    system = SYSTEM.with_(n_actuators=16, channels=8)
    g1 = run("m-dspgd1", screens[:4], system, iterations=30)
    g2 = run("m-dspgd2", screens[:4], system, iterations=30)
    # grouping accelerates (paper §3.3): M-DSPGD1 is ahead after 5 iterations
    assert g1.strehl[:, 5].mean() > g2.strehl[:, 5].mean() - 0.05
    assert g1.strehl[:, -1].mean() > 0.85 and g2.strehl[:, -1].mean() > 0.85
    with pytest.raises(ValueError, match="channels=8"):
        build("m-dspgd1", StaticAberration(screens[:1]), SYSTEM.with_(channels=8))


def test_batch_equals_one_by_one(screens):
    """Realization i gives the same history alone as inside a batch: what the controller sees
    and does is bit-identical; the float64 diagnostics agree to rounding (numpy's reductions
    over a (B, n) array round differently from those over a (1, n) one)."""
    idx = [0, 3, 7]
    for method in ("dspgd2-pdi", "spgd", "dspgd4"):
        plant, ctl = build(method, StaticAberration(screens[idx]), SYSTEM, seed=4,
                           realizations=idx)  # fmt: skip
        full = run_loop(plant, ctl, 5, seed=4)
        for k, i in enumerate(idx):
            plant, ctl = build(method, StaticAberration(screens[i : i + 1]), SYSTEM, seed=4,
                               realizations=[i])  # fmt: skip
            one = run_loop(plant, ctl, 5, seed=4)
            np.testing.assert_array_equal(one.metric[0], full.metric[k])
            np.testing.assert_array_equal(one.final_commands[0], full.final_commands[k])
            for name, arr in one.arrays().items():
                np.testing.assert_allclose(
                    arr[0], full.arrays()[name][k], rtol=1e-12, atol=1e-14, err_msg=name
                )


def test_same_seed_same_run(screens):
    a = run("spgd", screens[:2], iterations=5, seed=9)
    b = run("spgd", screens[:2], iterations=5, seed=9)
    c = run("spgd", screens[:2], iterations=5, seed=10)
    np.testing.assert_array_equal(a.strehl, b.strehl)
    assert not np.array_equal(a.strehl, c.strehl)


def test_eta_diagnostics(screens):
    """eta_E (Eq. 15b) of random SPGD perturbations is centred on 0 (paper Fig. 10b: "random");
    the decoupled PDI step points towards the flat wavefront (eta_step > 0)."""
    spgd = run("spgd", screens, iterations=20)
    assert abs(np.nanmean(spgd.eta[:, 1:])) < 0.1
    pdi = run("dspgd2-pdi", screens, iterations=5)
    assert np.nanmean(pdi.eta_step[:, 1:3]) > 0.5
    assert correlation(np.array([1.0, 2.0]), np.array([2.0, 4.0])) == pytest.approx(1.0)


def test_true_strehl_is_not_the_noisy_metric(screens):
    system = SYSTEM.with_(noise=NoiseModel(metric=0.5))
    h = run("spgd", screens[:3], system, iterations=10)
    clean = run("spgd", screens[:3], iterations=0)
    np.testing.assert_array_equal(h.strehl[:, 0], clean.strehl[:, 0])
    # the metric the controller saw is noisy: it differs from the noiseless PSF peak
    assert np.nanstd(h.metric[:, 1:] - h.strehl[:, 1:]) > 0.02


class MiniBench:
    """A plant written outside the package: a numpy-only far field and per-actuator
    'interferometer' signal, as a lab driver would expose them."""

    def __init__(self, phase, influence):
        self.phase0 = phase  # (P, P)
        self.influence = influence  # (n, P, P)
        self.batch, self.n_commands = 1, influence.shape[0]
        self.local_size = self.n_commands
        self.metric_maximize = self.local_maximize = True
        self.mask = phase != 0
        self.cells = (influence > 0.5 * influence.max(axis=(1, 2), keepdims=True)) & self.mask

    def reset(self):
        pass

    def measure(self, commands):
        ph = self.phase0 + np.einsum("bkn,nij->bkij", commands, self.influence)
        field = np.where(self.mask, np.exp(1j * ph), 0)
        strehl = np.abs(np.fft.fft2(field, s=(256, 256))).max(axis=(-2, -1)) ** 2
        strehl /= self.mask.sum() ** 2
        fringe = np.abs(field + np.where(self.mask, 1.0, 0)) ** 2  # plane-wave reference
        count = np.maximum(self.cells.sum(axis=(1, 2)), 1)
        local = np.einsum("bkij,nij->bkn", fringe, self.cells) / count
        return Reading(metric=strehl, local=local)


def test_external_plant_drives_the_controllers(screens):
    dm = mirror(SYSTEM)
    bench = MiniBench(np.where(SYSTEM.pupil.mask, 0.5 * screens[0], 0.0), dm.influence_functions())
    s0 = bench.measure(np.zeros((1, 1, 64))).metric[0, 0]
    for ctl, its in ((DecoupledSPGD(gamma=16, tau=0.1), 20), (SPGD(64, 0.1), 30)):
        h = run_loop(bench, ctl, its, seed=1)
        assert np.isnan(h.strehl).all()  # a bench has no hidden truth to report
        assert h.metric[0, -1] > s0 + 0.05, ctl.name
