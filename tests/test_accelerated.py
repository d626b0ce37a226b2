"""Accelerated SPGD (momentum, Adam, NAdam, CoolMomentum) and Booth's modal sensorless method:
known-answer reductions, the cooling schedule, fits exact on their models, batch invariance."""

from __future__ import annotations

import numpy as np
import pytest
from toy_plants import ToyPlant

from dspgd.control import (
    SPGD,
    AdamSPGD,
    CoolMomentumSPGD,
    ModalSensorless,
    MomentumSPGD,
    NAdamSPGD,
    cooling_schedule,
    draw_perturbation,
)
from dspgd.control.modal_sensorless import bias_pattern
from dspgd.random import BatchRNG


def trajectory(controller, plant, iterations, seed=0):
    """Commands after each iteration, shape ``(iterations, B, n)``."""
    plant.reset()
    controller.start(plant, BatchRNG(seed, plant.realizations))
    out = []
    for _ in range(iterations):
        controller.step(plant)
        out.append(controller.commands)
    return np.array(out)


def orthonormal_modes(n, n_modes, scale, seed=5):
    q, _ = np.linalg.qr(np.random.default_rng(seed).standard_normal((n, n_modes)))
    return scale * q


# ---------------------------------------------------------------- accelerated SPGD
def test_momentum_with_zero_beta_is_spgd_bit_for_bit():
    plant = ToyPlant(12, batch=3, seed=2)
    ref = trajectory(SPGD(0.8, 0.1), plant, 40)
    got = trajectory(MomentumSPGD(0.8, 0.1, beta=0.0), plant, 40)
    np.testing.assert_array_equal(got, ref)


def sign_spgd(plant, gamma, tau, iterations, seed=0):
    """Reference sign-SPGD written out: ``u += gamma sign((J+ - J-) du)``."""
    plant.reset()
    rng = BatchRNG(seed, plant.realizations)
    u = np.zeros((plant.batch, plant.n_commands))
    out = []
    for _ in range(iterations):
        du = draw_perturbation(rng, plant.n_commands, tau)
        j = plant.measure(np.stack([u + du, u - du], axis=1)).metric
        u = u + gamma * np.sign((j[:, 0] - j[:, 1])[:, None] * du)
        out.append(u.copy())
    return np.array(out)


@pytest.mark.parametrize("cls", [AdamSPGD, NAdamSPGD])
def test_adam_with_zero_betas_is_sign_spgd_bit_for_bit(cls):
    # beta1 = beta2 = eps = 0: m_hat = g, v_hat = g^2, sqrt(g^2) = |g| exactly in IEEE
    # arithmetic, so the step is gamma * g / |g| = gamma * sign(g) to the last bit
    plant = ToyPlant(10, batch=3, seed=4)
    ref = sign_spgd(plant, 0.05, 0.1, 30, seed=7)
    got = trajectory(cls(0.05, 0.1, beta1=0.0, beta2=0.0, eps=0.0), plant, 30, seed=7)
    np.testing.assert_array_equal(got, ref)


def test_adam_step_is_gamma_on_the_first_iteration():
    # bias correction: m_hat = g, v_hat = g^2 at n = 1 whatever beta1, beta2
    plant = ToyPlant(8, batch=2, seed=1)
    u = trajectory(AdamSPGD(0.03, 0.1, eps=0.0), plant, 1)[0]
    np.testing.assert_allclose(np.abs(u), 0.03, rtol=1e-12)


def test_nadam_with_zero_beta1_is_adam_with_zero_beta1():
    plant = ToyPlant(10, batch=2, seed=3)
    a = trajectory(AdamSPGD(0.02, 0.1, beta1=0.0, beta2=0.9), plant, 25)
    b = trajectory(NAdamSPGD(0.02, 0.1, beta1=0.0, beta2=0.9), plant, 25)
    np.testing.assert_allclose(b, a, rtol=0, atol=1e-15)


def test_cooling_schedule_against_its_formula():
    rho0, s = 0.9, 50
    rho = cooling_schedule(rho0, s, 80)
    alpha = (1 - rho0) ** (1 / s)
    n = np.arange(1, 81)
    expected = np.maximum(0.0, 1 - (1 - rho0) / alpha ** (n - 1))
    np.testing.assert_allclose(rho, expected, rtol=0, atol=1e-12)
    assert rho[0] == pytest.approx(rho0, abs=1e-15)
    assert np.all(np.diff(rho[:s]) < 0)  # cooled monotonically
    assert np.all(rho[s:] <= 1e-12)  # rho_{S+1} = 1 - (1-rho0)/(1-rho0) = 0, then clipped
    assert np.all(cooling_schedule(0.0, 10, 20) == 0.0)


def test_coolmomentum_with_zero_rho0_is_spgd_at_half_gain():
    plant = ToyPlant(12, batch=2, seed=6)
    ref = trajectory(SPGD(0.4, 0.1), plant, 30)
    got = trajectory(CoolMomentumSPGD(0.8, 0.1, rho0=0.0), plant, 30)
    np.testing.assert_allclose(got, ref, rtol=1e-12, atol=1e-15)


def test_coolmomentum_uses_the_scheduled_coefficient():
    plant = ToyPlant(6, batch=1, seed=6)
    ctl = CoolMomentumSPGD(0.5, 0.1, rho0=0.8, cooling_iterations=5)
    plant.reset()
    ctl.start(plant, BatchRNG(0, plant.realizations))
    expected = cooling_schedule(0.8, 5, 8)
    for n in range(8):
        ctl.step(plant)
        assert ctl.rho == pytest.approx(expected[n], abs=1e-15)


@pytest.mark.parametrize(
    "controller",
    [
        MomentumSPGD(5.0, 0.1, beta=0.6),
        AdamSPGD(0.02, 0.1),
        NAdamSPGD(0.02, 0.1),
        CoolMomentumSPGD(20.0, 0.1, rho0=0.8, cooling_iterations=60),
    ],
    ids=lambda c: c.name,
)
def test_accelerated_converge_on_toy_plant(controller):
    # exp(-|e|^2 / n) with n = 16 and unit-RMS targets: J starts near exp(-1) = 0.37
    plant = ToyPlant(16, batch=4, seed=8)
    u = trajectory(controller, plant, 300)[-1]
    assert np.all(plant.true_metric(u) > 0.95), plant.true_metric(u)


@pytest.mark.parametrize(
    "make",
    [
        lambda: MomentumSPGD(0.3, 0.1, beta=0.6),
        lambda: AdamSPGD(0.02, 0.1),
        lambda: NAdamSPGD(0.02, 0.1),
        lambda: CoolMomentumSPGD(0.6, 0.1, rho0=0.8, cooling_iterations=20),
        lambda: ModalSensorless(orthonormal_modes(9, 4, 3.0), 0.3),
    ],
)
def test_batch_invariance(make):
    batch = trajectory(make(), ToyPlant(9, batch=[0, 1, 2, 3], seed=2), 15)
    alone = trajectory(make(), ToyPlant(9, batch=[2], seed=2), 15)
    np.testing.assert_array_equal(batch[:, 2], alone[:, 0])


def test_minimised_metric_uses_the_sense():
    plant = ToyPlant(8, batch=2, seed=3, metric="error")
    u = trajectory(AdamSPGD(0.02, 0.1), plant, 300)[-1]
    assert np.all(plant.true_metric(u) < 0.05 * plant.true_metric(np.zeros_like(u)))


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"beta": 1.0}, "beta"),
        ({"beta": -0.1}, "beta"),
    ],
)
def test_momentum_rejects_bad_coefficients(kwargs, match):
    with pytest.raises(ValueError, match=match):
        MomentumSPGD(1.0, 0.1, **kwargs)


def test_adam_and_cool_reject_bad_input():
    with pytest.raises(ValueError, match="beta2"):
        AdamSPGD(1.0, 0.1, beta2=1.0)
    with pytest.raises(ValueError, match="eps"):
        AdamSPGD(1.0, 0.1, eps=-1.0)
    with pytest.raises(ValueError, match="cooling_iterations"):
        CoolMomentumSPGD(1.0, 0.1, cooling_iterations=0)


# ---------------------------------------------------------------- Booth's modal method
def modal_toy(metric, n_modes=5, n=12, seed=3):
    """A toy plant whose optimum is ``u* = M a*``; returns (plant, M, a*)."""
    scale = np.sqrt(n) if metric == "strehl" else 1.0
    m = orthonormal_modes(n, n_modes, scale)
    a_star = np.random.default_rng(seed).uniform(-0.6, 0.6, (2, n_modes))
    target = a_star @ m.T
    return ToyPlant(n, batch=2, target=target, metric=metric), m, a_star


@pytest.mark.parametrize("fit", ["quadratic", "gaussian"])
def test_booth_2n_plus_1_exact_in_one_sweep_on_its_model(fit):
    # "quadratic": J = -|a - a*|^2 (M^T M = I); "gaussian": J = exp(-|a - a*|^2) (the
    # Marechal law, M^T M = n I): the three-point parabola (on J or ln J) is exact
    plant, m, a_star = modal_toy("quadratic" if fit == "quadratic" else "strehl")
    ctl = ModalSensorless(m, bias=0.5, fit=fit, max_step=10.0)
    plant.reset()
    ctl.start(plant, 0)
    info = ctl.step(plant)
    assert info.frames == 2 * 5 + 1 == ctl.frames_per_iteration == plant.frames
    np.testing.assert_allclose(ctl.coefficients, a_star, rtol=0, atol=1e-9)


@pytest.mark.parametrize("fit", ["quadratic", "gaussian"])
def test_booth_n_plus_1_exact_in_one_sweep_with_known_curvature(fit):
    plant, m, a_star = modal_toy("quadratic" if fit == "quadratic" else "strehl")
    ctl = ModalSensorless(m, bias=0.4, scheme="n+1", fit=fit, curvature=1.0, max_step=10.0)
    plant.reset()
    ctl.start(plant, 0)
    info = ctl.step(plant)
    assert info.frames == 5 + 1 == plant.frames
    np.testing.assert_allclose(ctl.coefficients, a_star, rtol=0, atol=1e-9)


def test_booth_clips_and_falls_back_when_not_concave():
    # J = -|e|^2 seen as minimised: every mode looks convex -> max_step towards the larger J
    plant, m, _ = modal_toy("quadratic", n_modes=3)
    ctl = ModalSensorless(m, bias=0.2, max_step=0.25)
    metric = np.array([[0.0, 1.0, 1.0, 1.0, 0.5, 2.0, 1.0]])  # curvatures 1.5, 3, 2 > 0
    ctl.start(ToyPlant(12, batch=1), 0)
    np.testing.assert_allclose(ctl.estimate(metric), [[0.25, -0.25, 0.0]])


def test_bias_pattern_order():
    p = bias_pattern(2, 0.5, "2n+1")
    np.testing.assert_array_equal(p, [[0, 0], [0.5, 0], [0, 0.5], [-0.5, 0], [0, -0.5]])
    assert bias_pattern(3, 1.0, "n+1").shape == (4, 3)


def test_booth_rejects_bad_input():
    m = orthonormal_modes(6, 2, 1.0)
    with pytest.raises(ValueError, match="scheme"):
        ModalSensorless(m, 0.5, scheme="3n")
    with pytest.raises(ValueError, match="curvature"):
        ModalSensorless(m, 0.5, curvature=2.0)  # curvature needs n+1
    with pytest.raises(ValueError, match="curvature"):
        ModalSensorless(m, 0.5, scheme="n+1", curvature=[1.0, 0.0])
    with pytest.raises(ValueError, match="bias"):
        ModalSensorless(m, 0.0)
    ctl = ModalSensorless(m, 0.5)
    with pytest.raises(ValueError, match="modal_matrix"):
        ctl.start(ToyPlant(7, batch=1), 0)
