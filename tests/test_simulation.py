"""The simulated plant: clock, readings against independent computations, noise, batching."""

import numpy as np
import pytest

from dspgd.optics.deformable_mirror import DeformableMirror
from dspgd.optics.far_field import FarField, evaluate_metric
from dspgd.optics.pupil import Pupil
from dspgd.optics.turbulence import ZernikeAR1, zernike_screens
from dspgd.optics.zernike import ZernikeBasis
from dspgd.plant.aberrations import ModalProcess, StaticAberration
from dspgd.plant.protocol import Plant
from dspgd.plant.simulation import (
    NoiseModel,
    PDIIntensity,
    SimulatedPlant,
    SubapertureRadius,
    registration_matrix,
)
from dspgd.sensors.point_diffraction import PointDiffractionInterferometer
from dspgd.sensors.regions import block_regions
from dspgd.sensors.shack_hartmann import ShackHartmann

PUPIL = Pupil(64, 0.8)
DM = DeformableMirror(PUPIL, 8)


def screens(batch, seed=1):
    return zernike_screens(PUPIL, 6.0, batch=batch, seed=seed, target_rms=1.0)[0]


def test_registration_matrix_cases():
    np.testing.assert_array_equal(registration_matrix(8, 8), np.eye(64))
    coarse = registration_matrix(8, 16)  # sensor coarser: 0/1 groups of 2x2 actuators
    np.testing.assert_array_equal(coarse, DeformableMirror(PUPIL, 16).group_matrix(2).T)
    fine = registration_matrix(32, 8)  # sensor finer: each actuator averages 4x4 cells
    np.testing.assert_allclose(fine.sum(axis=0), 1.0)
    assert fine.max() == pytest.approx(1 / 16)
    # non-integer ratio: area fractions, columns still sum to one
    np.testing.assert_allclose(registration_matrix(12, 8).sum(axis=0), 1.0)


def test_plant_protocol_and_clock():
    plant = SimulatedPlant(StaticAberration(screens(2)), DM)
    assert isinstance(plant, Plant)
    assert plant.n_commands == 64 and plant.batch == 2 and plant.local_size is None
    u = np.zeros((2, 3, 64))
    r = plant.measure(u)
    assert r.metric.shape == (2, 3) and plant.frame == 3
    assert plant.time == pytest.approx(3e-3)
    plant.reset()
    assert plant.frame == 0
    with pytest.raises(ValueError, match="commands has shape"):
        plant.measure(np.zeros((2, 64)))


def test_metric_is_that_of_the_residual_wavefront():
    ph = screens(3)
    plant = SimulatedPlant(StaticAberration(ph), DM, metric="sharpness")
    u = np.random.default_rng(0).normal(0, 0.3, (3, 2, 64)).astype(np.float32)
    r = plant.measure(u)
    residual = ph[:, None] + DM.phase(u)
    expected = evaluate_metric(FarField(PUPIL, 2), "sharpness", residual)
    np.testing.assert_allclose(r.metric, expected, rtol=1e-6)
    assert plant.metric_maximize


def test_evaluate_true_strehl():
    flat = SimulatedPlant(StaticAberration(np.zeros((1, 64, 64))), DM)
    d = flat.evaluate(np.zeros((1, 64)))
    assert d["strehl"][0] == pytest.approx(1.0, abs=2e-3)  # peak search: within 0.2 %
    assert d["strehl_on_axis"][0] == pytest.approx(1.0)
    ph = screens(4)
    plant = SimulatedPlant(StaticAberration(ph), DM)
    d = plant.evaluate(np.zeros((4, 64)))
    # an 8x oversampled PSF maximum as the independent reference: the exact peak is never
    # below it and exceeds it by less than the 1/16 lambda/D sampling loss (measured 0.9 %)
    ff = FarField(PUPIL, 8)
    sampled = ff.strehl(ff.psf(ph))
    assert np.all(d["strehl"] >= sampled - 1e-5)
    np.testing.assert_allclose(d["strehl"], sampled, rtol=1.5e-2)
    np.testing.assert_allclose(d["residual_rms"], PUPIL.rms(ph), rtol=1e-6)


def test_local_metrics_and_registration():
    ph = screens(2)
    pdi = PointDiffractionInterferometer(PUPIL, regions=block_regions(PUPIL, 16))
    plant = SimulatedPlant(StaticAberration(ph), DM, local=PDIIntensity(pdi, 16, 8))
    assert plant.local_size == 256 and plant.local_maximize
    assert plant.local_to_command.shape == (256, 64)
    r = plant.measure(np.zeros((2, 1, 64)))
    np.testing.assert_array_equal(r.local[:, 0], pdi.measure(ph).intensity)
    sh = ShackHartmann(PUPIL, 8)
    sr = SimulatedPlant(StaticAberration(ph), DM, local=SubapertureRadius(sh, 8))
    assert not sr.local_maximize and sr.local_size == 64
    r = sr.measure(np.zeros((2, 1, 64)))
    # matched sensor: root-sum-square over one subaperture is S_r itself (Eq. 29 -> Eq. 18)
    direct = np.zeros((2, 64))
    direct[:, sh.valid] = sh.measure(ph).sr
    np.testing.assert_allclose(r.local[:, 0], direct, rtol=1e-6)


def test_grouped_commands():
    dm16 = DeformableMirror(PUPIL, 16)
    g = dm16.group_matrix(2)
    plant = SimulatedPlant(StaticAberration(screens(1)), dm16, command_matrix=g)
    assert plant.n_commands == 64
    v = np.random.default_rng(1).normal(size=(1, 1, 64)).astype(np.float32)
    np.testing.assert_allclose(
        plant.residual_phase(v, np.array([0])),
        plant.aberration.phase([0]) + dm16.phase(v @ g.T),
        atol=1e-6,
    )


def test_metric_noise_level_follows_r_noise():
    """R_noise = Var_noise / Var_initial (§4): noise std = sqrt(R) |J0| on the global metric,
    sqrt(R) std_n(j_n(0)) on the local metrics."""
    ph = screens(2)
    pdi = PointDiffractionInterferometer(PUPIL, regions=block_regions(PUPIL, 8))
    clean = SimulatedPlant(StaticAberration(ph), DM, local=PDIIntensity(pdi, 8, 8))
    noisy = SimulatedPlant(
        StaticAberration(ph), DM, local=PDIIntensity(pdi, 8, 8), noise=NoiseModel(metric=0.1)
    )
    u = np.zeros((2, 400, 64))
    c, n = clean.measure(u), noisy.measure(u)
    j0 = c.metric[:, 0]
    std = (n.metric - c.metric).std(axis=1)
    np.testing.assert_allclose(std, np.sqrt(0.1) * np.abs(j0), rtol=0.1)  # 400 samples: 3.5 %
    local_std = (n.local - c.local).std(axis=(1, 2))
    np.testing.assert_allclose(local_std, np.sqrt(0.1) * c.local[:, 0].std(axis=-1), rtol=0.05)


def test_command_noise_lowers_strehl_as_gaussian_theory():
    """Per-frame Gaussian actuator noise of std sigma on a flat wavefront: the mean on-axis
    Strehl is exactly (1/N^2) sum_xy exp(-sigma^2 |h(x) - h(y)|^2 / 2) for jointly Gaussian
    phase errors (h(x): influence values at pixel x), computed here from the influence matrix."""
    sigma = 0.4
    plant = SimulatedPlant(
        StaticAberration(np.zeros((1, 64, 64))), DM, metric="on_axis_strehl",
        noise=NoiseModel(command_std=sigma),
    )  # fmt: skip
    s = plant.measure(np.zeros((1, 2000, 64))).metric[0]
    h = DM.influence_matrix  # (n_valid, n_act)
    g = h @ h.T
    d2 = np.diag(g)[:, None] + np.diag(g)[None, :] - 2 * g
    expected = np.exp(-0.5 * sigma**2 * d2).mean()  # 0.884
    assert s.mean() == pytest.approx(expected, abs=4 * s.std() / np.sqrt(s.size))
    assert expected < 0.9  # the noise is large enough to be seen
    rel = SimulatedPlant(StaticAberration(screens(1)), DM, noise=NoiseModel(command=0.01))
    assert rel._command_std[0] == pytest.approx(0.1 * PUPIL.rms(screens(1))[0])
    with pytest.raises(ValueError, match="noise.metric"):
        NoiseModel(metric=-1)


def test_batch_equals_one_by_one_with_noise_and_detector():
    from dspgd.sensors.detector import Detector

    ph = screens(3)
    sh = ShackHartmann(PUPIL, 8, detector=Detector(photons=1e4, read_noise=1.0))
    u = np.random.default_rng(2).normal(0, 0.2, (3, 2, 64)).astype(np.float32)
    noise = NoiseModel(metric=0.05, command=0.01)
    full = SimulatedPlant(StaticAberration(ph), DM, local=SubapertureRadius(sh, 8), noise=noise,
                          seed=5).measure(u)  # fmt: skip
    for i in range(3):
        one = SimulatedPlant(
            StaticAberration(ph[i : i + 1]), DM, local=SubapertureRadius(sh, 8), noise=noise,
            seed=5, realizations=[i],
        ).measure(u[i : i + 1])  # fmt: skip
        np.testing.assert_array_equal(one.metric[0], full.metric[i])
        np.testing.assert_array_equal(one.local[0], full.local[i])


def test_large_calls_run_in_row_blocks_with_the_same_bits(monkeypatch):
    """A call whose phase stack exceeds MAX_STACK_BYTES runs in blocks of realizations: the
    metric (with noise), the noisy-detector local metric and the slopes are bit-identical to
    one block, and the clock advances alike."""
    import dspgd.plant.realization_blocks as realization_blocks
    from dspgd.sensors.detector import Detector

    ph = screens(3)
    sh = ShackHartmann(PUPIL, 8, detector=Detector(photons=1e4, read_noise=1.0))
    u = np.random.default_rng(3).normal(0, 0.2, (3, 4, 64)).astype(np.float32)
    noise = NoiseModel(metric=0.05, command=0.01)

    def plant():
        return SimulatedPlant(StaticAberration(ph), DM, local=SubapertureRadius(sh, 8),
                              slopes=ShackHartmann(PUPIL, 8), noise=noise, seed=5)  # fmt: skip

    whole = plant()
    assert whole._row_blocks(3, 4) == [slice(0, 3)]
    ref = [whole.measure(u), whole.measure(u[:, :1])]
    # one row per block (the blocks then run on the thread pool where there are 2 cores)
    monkeypatch.setattr(realization_blocks, "MAX_STACK_BYTES", 4 * 64 * 64 * 4)
    blocks = plant()
    assert blocks._row_blocks(3, 4) == [slice(0, 1), slice(1, 2), slice(2, 3)]
    got = [blocks.measure(u), blocks.measure(u[:, :1])]
    assert blocks.frame == whole.frame == 5
    for a, b in zip(ref, got, strict=True):
        for field in ("metric", "local", "slopes"):
            np.testing.assert_array_equal(getattr(a, field), getattr(b, field))


def test_dynamic_aberration_advances_per_frame():
    basis = ZernikeBasis(PUPIL, 20, first=2)
    model = ZernikeAR1(d_over_r0=6.0, diameter=0.8, frame_rate=1000.0, wind_speed=10.0,
                       max_radial_order=5)  # fmt: skip
    src = ModalProcess(model, basis, seed=3, realizations=[0, 1])
    plant = SimulatedPlant(src, DM)
    a = plant.measure(np.zeros((2, 2, 64))).metric
    b = plant.measure(np.zeros((2, 1, 64))).metric
    # a static mirror sees a different wavefront every frame
    assert len(np.unique(np.concatenate([a, b], axis=1)[0])) == 3
    plant.reset()
    np.testing.assert_array_equal(plant.measure(np.zeros((2, 2, 64))).metric, a)


def test_frozen_flow_through_the_plant():
    from dspgd.optics.turbulence import FrozenFlow
    from dspgd.plant.aberrations import FrameFunction

    flow = FrozenFlow(PUPIL, d_over_r0=6.0, wind_speed=10.0, frame_rate=1000.0, batch=2, seed=4)
    plant = SimulatedPlant(FrameFunction(flow.phase, 2), DM, metric="on_axis_strehl")
    r = plant.measure(np.zeros((2, 3, 64)))
    expected = FarField(PUPIL).on_axis_strehl(np.stack([flow.phase(f) for f in range(3)], 1))
    np.testing.assert_allclose(r.metric, expected, rtol=1e-6)
    assert plant.frame == 3


@pytest.mark.slow
def test_decoupled_control_tracks_ar1_turbulence():
    """Paper §5.3: D/r0 = 6, 1 kHz, 8x8 mirror with a 32x32 PDI, default gains: the correction
    lifts the Strehl well above the uncorrected level at 1 m/s (measured 0.18 -> 0.41 after 40
    iterations) and holds less of it at 10 m/s."""
    from dspgd.loop import run_loop
    from dspgd.methods import System, build

    system = System().with_(channels=32)
    finals = []
    for wind in (1.0, 10.0):
        model = ZernikeAR1(wind_speed=wind, d_over_r0=6.0, max_radial_order=11)
        src = ModalProcess(model, model.basis(system.pupil), seed=7, realizations=range(4))
        plant, ctl = build("dspgd2-pdi", src, system, seed=7)
        h = run_loop(plant, ctl, 60, seed=7)
        finals.append(np.nanmean(h.strehl[:, 40:]))
    assert finals[0] > np.nanmean(h.strehl[:, 0]) + 0.15
    assert finals[0] > finals[1]


def test_command_modes_are_the_fit_of_the_mirror_phase():
    """``command_modes`` (one product with the per-actuator mode matrix) against an
    independent least-squares Zernike fit of the mirror phase in float64, and against the
    projection of the float32 phase (the former per-call path), with a stroke limit that
    clips some commands."""
    dm = DeformableMirror(PUPIL, 8, stroke=0.8)
    plant = SimulatedPlant(StaticAberration(screens(3)), dm)
    rng = np.random.default_rng(4)
    u = rng.normal(scale=0.5, size=(3, 64))
    assert (np.abs(u) > 0.8).any()
    modes = plant.command_modes(u)
    basis = plant.diagnostic_basis
    clipped = np.clip(u.astype(np.float32), -0.8, 0.8).astype(np.float64)  # commands: float32
    ifs = dm.influence_functions().astype(np.float64)[:, PUPIL.mask]  # (64, n_valid)
    phase = clipped @ ifs
    exact = np.linalg.lstsq(basis.matrix, phase.T, rcond=None)[0].T
    assert modes.shape == (3, basis.n_modes) and modes.dtype == np.float64
    np.testing.assert_allclose(modes, exact, rtol=0, atol=1e-9 * np.abs(exact).max())
    former = basis.coefficients(dm.phase(u)).astype(np.float64)
    np.testing.assert_allclose(modes, former, rtol=0, atol=2e-6 * np.abs(exact).max())
    # one realization alone gives the same bits as in the batch
    np.testing.assert_array_equal(plant.command_modes(u[1:2])[0], modes[1])
