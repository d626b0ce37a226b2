"""Controllers: update laws, convergence on toy plants, frames, batch invariance, errors."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest
from toy_plants import ToyPlant, full_rank_slopes, group_matrix

from dspgd.control import (
    SPGD,
    WFC,
    Controller,
    DecoupledSPGD,
    MismatchedDSPGD1,
    MismatchedDSPGD2,
    MixedDSPGD,
    ModalSPGD,
    SoftDecoupledSPGD,
    draw_perturbation,
    dspgd2_pdi,
    dspgd2_sh,
    dspgd3,
    group_index,
    mode_weights,
    tune_gains,
)
from dspgd.plant.protocol import Reading
from dspgd.random import BatchRNG

# Kolmogorov proportions of the paper's Table 1 (Noll modes 2..10).
TABLE1 = np.array([0.448, 0.448, 0.0232, 0.0232, 0.0232, 0.0062, 0.0062, 0.0062, 0.0062])


def run(controller: Controller, plant: ToyPlant, iterations: int, seed: int = 0) -> np.ndarray:
    """True metric after each iteration, shape ``(iterations, B)``."""
    plant.reset()
    controller.start(plant, BatchRNG(seed, plant.realizations))
    history = np.empty((iterations, plant.batch))
    for it in range(iterations):
        controller.step(plant)
        history[it] = plant.true_metric(controller.commands)
    return history


def first_reaching(history: np.ndarray, level: float) -> int | None:
    """First iteration (1-based) at which every realization has metric >= level."""
    ok = np.all(history >= level, axis=1)
    return int(np.argmax(ok)) + 1 if ok.any() else None


def orthonormal_modes(n: int, n_modes: int, seed: int = 5) -> np.ndarray:
    """``sqrt(n) Q``: a modal matrix for which ``||M a||^2 / n = ||a||^2``."""
    q, _ = np.linalg.qr(np.random.default_rng(seed).standard_normal((n, n_modes)))
    return np.sqrt(n) * q


class Recorder:
    """Wraps a plant and keeps the last commands and reading (to check update laws)."""

    def __init__(self, plant: ToyPlant) -> None:
        self.plant = plant
        for name in ("batch", "n_commands", "local_size", "metric_maximize", "local_maximize"):
            setattr(self, name, getattr(plant, name))
        self.local_to_command = plant.local_to_command

    def reset(self) -> None:
        self.plant.reset()

    def measure(self, commands: np.ndarray) -> Reading:
        self.commands = np.array(commands)
        self.reading = self.plant.measure(commands)
        return self.reading


# --------------------------------------------------------------------------- perturbations
def test_perturbation_distributions():
    rng = BatchRNG(1, 400)
    b = draw_perturbation(rng, 50, 0.3, "bernoulli")
    assert b.shape == (400, 50)
    assert set(np.unique(b)) == {-0.3, 0.3}
    assert abs(b.mean()) < 0.01 and np.isclose(np.mean(b * b), 0.09)
    g = draw_perturbation(rng, 50, 0.3, "gaussian")
    assert abs(g.mean()) < 0.01 and abs(g.std() - 0.3) < 0.005
    scaled = draw_perturbation(BatchRNG(1, 3), 4, 0.5, scale=np.array([1.0, 2.0, 0.0, 0.5]))
    assert np.allclose(np.abs(scaled), [0.5, 1.0, 0.0, 0.25])
    # realization 7 draws the same numbers alone or in a batch
    batch = draw_perturbation(BatchRNG(2, range(10)), 6, 0.1)
    alone = draw_perturbation(BatchRNG(2, [7]), 6, 0.1)
    assert np.array_equal(batch[7], alone[0])


# --------------------------------------------------------------------------- SPGD estimate
@pytest.mark.parametrize(("kind", "metric"), [("bernoulli", "quadratic"), ("gaussian", "error")])
@pytest.mark.parametrize(
    ("scheme", "reference", "factor", "steps"),
    [
        ("two-sided", "current", 2.0, 1),
        ("one-sided", "current", 1.0, 1),
        ("one-sided", "previous", 1.0, 2),
    ],
)
def test_spgd_update_is_gradient_estimate(kind, metric, scheme, reference, factor, steps):
    """Monte Carlo over 20000 realizations: E[dJ du] = factor * tau^2 * grad J, with factor 2
    for the two-sided Eq. 30b and 1 for one-sided (Eq. 30a 'previous' included)."""
    n, batch, tau, gamma = 6, 20000, 0.1, 0.7
    target = np.array([0.5, -1.0, 0.75, 2.0, 0.0, -0.75])
    plant = ToyPlant(n, batch=batch, target=target, metric=metric)
    ctrl = SPGD(gamma, tau, perturbation=kind, scheme=scheme, reference=reference)
    ctrl.start(plant, BatchRNG(11, batch))
    for _ in range(steps):  # 'previous': iteration 1 only measures J^0
        ctrl.step(plant)
    s = 1.0 if plant.metric_maximize else -1.0
    samples = ctrl.commands / (s * gamma)  # dJ * du of each realization, (B, n)
    grad = -2 * (0 - target) * (1.0 if metric == "quadratic" else -1.0)  # grad J at u = 0
    mean = samples.mean(axis=0)
    se = samples.std(axis=0) / np.sqrt(batch)
    expected = factor * tau**2 * grad
    assert np.all(np.abs(mean - expected) < 5 * se + 1e-12)
    # the test has power: a factor off by 30% (e.g. 2 instead of 1) would fail it
    nonzero = grad != 0
    assert np.all(5 * se[nonzero] < 0.3 * np.abs(expected[nonzero]))


def test_spgd_estimate_on_strehl_metric():
    """Non-quadratic Strehl-like metric: two-sided estimate = 2 tau^2 grad J + O(tau^4)."""
    n, batch, tau, gamma = 8, 20000, 0.02, 1.0
    target = np.linspace(-0.5, 0.5, n)
    plant = ToyPlant(n, batch=batch, target=target)
    ctrl = SPGD(gamma, tau)
    ctrl.start(plant, BatchRNG(3, batch))
    ctrl.step(plant)
    samples = ctrl.commands / gamma
    j0 = np.exp(-np.sum(target**2) / n)
    grad = 2 * target / n * j0
    se = samples.std(axis=0) / np.sqrt(batch)
    assert np.all(np.abs(samples.mean(axis=0) - 2 * tau**2 * grad) < 5 * se)


def test_spgd_previous_reference_first_iteration_only_measures():
    plant = ToyPlant(5, batch=3)
    ctrl = SPGD(1.0, 0.1, scheme="one-sided", reference="previous")
    ctrl.start(plant, 0)
    info = ctrl.step(plant)
    assert np.array_equal(ctrl.commands, np.zeros((3, 5)))
    assert info.frames == 1 and plant.frames == 1
    assert np.allclose(info.metric, plant.true_metric(info.perturbation))
    ctrl.step(plant)
    assert not np.array_equal(ctrl.commands, np.zeros((3, 5)))


# --------------------------------------------------------------------------- update laws
def _check_law(ctrl, plant, expected_update, steps=3):
    """Run ``steps`` iterations; after each, the command change equals expected_update(...)."""
    rec = Recorder(plant)
    ctrl.start(rec, BatchRNG(4, plant.batch))
    for _ in range(steps):
        u0 = ctrl.commands
        info = ctrl.step(rec)
        r = rec.reading
        assert rec.commands.shape == (plant.batch, 2, plant.n_commands)
        assert np.allclose(rec.commands[:, 0], u0 + info.perturbation, atol=1e-14)
        assert np.allclose(rec.commands[:, 1], u0 - info.perturbation, atol=1e-14)
        assert np.allclose(info.metric, r.metric.mean(axis=1))
        du_expected = expected_update(ctrl, info, r)
        assert np.allclose(ctrl.commands - u0, du_expected, rtol=1e-12, atol=1e-15)


def test_law_spgd_two_sided():
    plant = ToyPlant(10, batch=4, metric="error")  # minimised: s = -1

    def law(c, info, r):
        return -1.0 * c.gamma * (r.metric[:, 0] - r.metric[:, 1])[:, None] * info.perturbation

    _check_law(SPGD(0.3, 0.1), plant, law)


def test_law_modal_and_soft_decoupled():
    n, m = 12, 5
    modes = orthonormal_modes(n, m)
    var = np.array([1.0, 0.5, 0.1, 0.1, 0.02])
    plant = ToyPlant(n, batch=3, target_rms=0.3)
    for ctrl, jr in [
        (ModalSPGD(modes, 0.4, 0.05), np.ones(m)),
        (SoftDecoupledSPGD(modes, 0.4, 0.05, mode_variances=var), var / var.max()),
        (
            SoftDecoupledSPGD(modes, 0.4, 0.05, mode_variances=var, weighting="rms"),
            np.sqrt(var / var.max()),
        ),
        (SoftDecoupledSPGD(modes, 0.4, 0.05, weights=2 * var), 2 * var),
    ]:

        def law(c, info, r, jr=jr):
            da = np.linalg.lstsq(modes, info.perturbation.T, rcond=None)[0].T  # du = M da
            assert np.allclose(np.abs(da), c.tau, atol=1e-12)
            dj = r.metric[:, 0] - r.metric[:, 1]
            return (c.gamma * dj[:, None] * jr * da) @ modes.T

        _check_law(ctrl, plant, law)
        assert np.allclose(ctrl.commands, ctrl.coefficients @ modes.T)


def test_law_dspgd1_perturbation_reading():
    """weighting='perturbation': da_i = +-tau rho_i / max(rho), metric not split (jr = 1)."""
    n, m = 12, 5
    modes = orthonormal_modes(n, m)
    var = np.array([1.0, 0.5, 0.1, 0.1, 0.02])
    rho = np.sqrt(var / var.max())
    plant = ToyPlant(n, batch=3, target_rms=0.3)
    ctrl = SoftDecoupledSPGD(modes, 0.4, 0.05, mode_variances=var, weighting="perturbation")
    np.testing.assert_array_equal(ctrl.weights, np.ones(m))
    np.testing.assert_allclose(ctrl.perturbation_weights, rho, rtol=1e-15)

    def law(c, info, r):
        da = np.linalg.lstsq(modes, info.perturbation.T, rcond=None)[0].T
        assert np.allclose(np.abs(da), c.tau * rho, atol=1e-12)
        dj = r.metric[:, 0] - r.metric[:, 1]
        return (c.gamma * dj[:, None] * da) @ modes.T

    _check_law(ctrl, plant, law)
    with pytest.raises(ValueError, match="perturbation_weights"):
        SoftDecoupledSPGD(
            modes,
            0.4,
            0.05,
            mode_variances=var,
            weighting="perturbation",
            perturbation_weights=np.ones(m),
        )


def test_law_decoupled_dense_registration_and_mixed():
    n, n_local = 6, 9
    w = np.random.default_rng(8).random((n_local, n))
    reg = w / w.sum(axis=0)  # dense, non-0/1 a_nk (Eq. 28)
    plant = ToyPlant(
        n, batch=3, local="pdi", sample=w / w.sum(1, keepdims=True), local_to_command=reg
    )

    def law2(c, info, r):
        dj = r.local[:, 0] - r.local[:, 1]
        return c.gamma * (dj @ reg) * info.perturbation  # PDI maximised: s_local = +1

    _check_law(DecoupledSPGD(0.5, 0.1), plant, law2)

    def law4(c, info, r):
        dj = r.local[:, 0] - r.local[:, 1]
        d_global = (r.metric[:, 0] - r.metric[:, 1])[:, None]
        return c.gamma * (dj @ reg) * info.perturbation + c.eta * c.gamma * d_global * (
            info.perturbation
        )

    _check_law(MixedDSPGD(0.5, 0.1, eta=0.3), plant, law4)
    # DSPGD2-SH sense: S_r-like local metrics are minimised
    sh = ToyPlant(n, batch=2, local="abs", metric="error")

    def law_sh(c, info, r):
        dj = r.local[:, 0] - r.local[:, 1]
        d_global = (r.metric[:, 0] - r.metric[:, 1])[:, None]
        return -c.gamma * dj * info.perturbation - c.eta * c.gamma * d_global * info.perturbation

    _check_law(MixedDSPGD(0.5, 0.1, eta=0.7), sh, law_sh)


def test_mixed_with_eta_zero_is_dspgd2():
    plant = ToyPlant(16, batch=3, local="abs")
    a, b = run(MixedDSPGD(0.8, 0.2, eta=0.0), plant, 10), run(DecoupledSPGD(0.8, 0.2), plant, 10)
    assert np.array_equal(a, b)


def test_group_matrix_with_rounding_is_accepted():
    """A group matrix computed from overlap fractions (entries 1 - 1e-16 etc.) is accepted."""
    groups = group_matrix(12, 3)
    noisy = groups * (1 - 3e-16) + 1e-17 * (groups == 0)
    assert np.array_equal(group_index(noisy), np.arange(12) // 3)
    with pytest.raises(ValueError, match="0 and 1"):
        group_index(groups * 0.9)


def test_law_mismatched():
    n, factor = 12, 3
    groups = group_matrix(n, factor)
    idx = np.arange(n) // factor
    plant = ToyPlant(n, batch=3, local="pdi", aggregate=groups, local_to_command=groups)

    def law1(c, info, r):
        dg = info.perturbation[:, ::factor]  # one perturbation per group
        assert np.array_equal(info.perturbation, dg[:, idx])
        dj = r.local[:, 0] - r.local[:, 1]
        return c.gamma * ((dj * dg) @ groups)

    _check_law(MismatchedDSPGD1(0.7, 0.2), plant, law1)

    ctrl = MismatchedDSPGD2(0.7, 0.2, 0.4, 0.05)
    rec = Recorder(plant)
    ctrl.start(rec, BatchRNG(4, 3))
    u0 = ctrl.commands
    info = ctrl.step(rec)
    # reproduce the draws: dg then dv from the same generators
    rng = BatchRNG(4, 3)
    dg = draw_perturbation(rng, n // factor, 0.2)
    dv = draw_perturbation(rng, n, 0.05)
    assert np.array_equal(info.perturbation, dg @ groups + dv)
    dj = rec.reading.local[:, 0] - rec.reading.local[:, 1]
    expected = 0.7 * ((dj * dg) @ groups) + 0.4 * (dj @ groups) * dv
    assert np.allclose(ctrl.commands - u0, expected, rtol=1e-12, atol=1e-15)


# --------------------------------------------------------------------------- convergence
def _methods_on_plants():
    n = 16
    modes = orthonormal_modes(n, 9)
    target_modal = BatchRNG(0, 4, stream=1).standard_normal((9,)) * np.sqrt(TABLE1 / 0.448) * 0.4
    groups = group_matrix(n, 4)
    target_groups = BatchRNG(0, 4, stream=1).standard_normal((n // 4,)) * 0.5
    return [
        ("SPGD", SPGD(3.0, 0.2), ToyPlant(n, batch=4, target_rms=0.5), 150),
        ("SPGD-1s", SPGD(6.0, 0.2, scheme="one-sided"), ToyPlant(n, batch=4, target_rms=0.5), 150),
        (
            "SPGD-prev",
            SPGD(3.0, 0.2, scheme="one-sided", reference="previous"),
            ToyPlant(n, batch=4, target_rms=0.5),
            150,
        ),
        ("SPGD-gauss", SPGD(3.0, 0.2, "gaussian"), ToyPlant(n, batch=4, target_rms=0.5), 150),
        (
            "SSPGD",
            ModalSPGD(modes, 3.0, 0.1),
            ToyPlant(n, batch=4, target=target_modal @ modes.T),
            60,
        ),
        (
            "DSPGD1",
            SoftDecoupledSPGD(modes, 10.0, 0.1, mode_variances=TABLE1, weighting="rms"),
            ToyPlant(n, batch=4, target=target_modal @ modes.T),
            60,
        ),
        ("DSPGD2-PDI", dspgd2_pdi(2.0, 0.3), ToyPlant(n, 4, target_rms=0.5, local="pdi"), 20),
        ("DSPGD2-SH", dspgd2_sh(1.0, 0.3), ToyPlant(n, 4, local="abs"), 20),
        ("DSPGD3", dspgd3(2.0, 0.3), ToyPlant(n, 4, target_rms=0.5, local="pdi"), 20),
        ("DSPGD4", MixedDSPGD(1.0, 0.3, eta=0.5), ToyPlant(n, 4, local="abs"), 20),
        (
            "M-DSPGD1",  # a target constant within groups: reachable by grouped commands
            MismatchedDSPGD1(1.0, 0.3),
            ToyPlant(
                n,
                4,
                target=np.repeat(target_groups, 4, axis=1),
                local="pdi",
                aggregate=groups,
                local_to_command=groups,
            ),
            30,
        ),
        (
            "M-DSPGD2",
            MismatchedDSPGD2(1.0, 0.3, 1.0, 0.2),
            ToyPlant(n, 4, target_rms=0.5, local="pdi", aggregate=groups, local_to_command=groups),
            100,
        ),
        ("WFC", WFC(0.5, 0.1), ToyPlant(n, 4, slopes=full_rank_slopes(n, 12)), 30),
    ]


@pytest.mark.parametrize(
    ("label", "ctrl", "plant", "iterations"),
    _methods_on_plants(),
    ids=[m[0] for m in _methods_on_plants()],
)
def test_every_method_raises_the_metric(label, ctrl, plant, iterations):
    initial = plant.true_metric(np.zeros((plant.batch, plant.n_commands)))
    final = run(ctrl, plant, iterations)[-1]
    gap = 1.0 - initial  # every toy optimum is J = 1
    assert np.all(final > initial + 0.5 * gap), (label, initial, final)
    assert ctrl.iteration == iterations


def test_dspgd2_converges_far_faster_than_spgd():
    """n = 64, target rms 1 (initial Strehl-like J ~ 0.37): DSPGD2 with S_r-like local metrics
    reaches 99% of the optimum (every realization) in < 30 iterations; SPGD at any gain of a
    grid does not reach it on average in 200."""
    n = 64
    plant = ToyPlant(n, batch=8, local="abs")
    reached = first_reaching(run(dspgd2_sh(1.0, 0.3), plant, 30), 0.99)
    assert reached is not None and reached < 30
    best = 0.0
    for tau in (0.05, 0.1, 0.2):
        for gamma in (3.0, 10.0, 30.0, 100.0):
            mean = run(SPGD(gamma, tau), ToyPlant(n, batch=8), 200).mean(axis=1)
            best = max(best, mean.max())
    assert 0.8 < best < 0.99  # SPGD does progress, just not that far


def test_dense_registration_finer_sensor():
    """Eq. 28: a sensor 4x finer than the mirror; R = normalised overlap weights (dense)."""
    n, over = 16, 4
    x = (np.arange(n * over) + 0.5) / over - 0.5  # sample positions, actuator pitch units
    w = np.clip(1 - np.abs(x[:, None] - np.arange(n)[None, :]), 0, None)
    w /= w.sum(axis=1, keepdims=True)  # the sample reads the interpolated wavefront
    reg = w / w.sum(axis=0)  # a_nk: each actuator averages its samples
    assert not np.all((reg == 0) | (reg == 1))
    plant = ToyPlant(n, batch=4, target_rms=0.5, local="pdi", sample=w, local_to_command=reg)
    history = run(DecoupledSPGD(4.0, 0.3), plant, 60)
    assert np.all(history[-1] > 0.995)


def test_mismatched_dspgd1_is_dspgd2_on_the_coarse_problem():
    n, factor, batch = 32, 4, 6
    groups = group_matrix(n, factor)
    idx = np.arange(n) // factor
    coarse_target = BatchRNG(0, batch, stream=1).standard_normal((n // factor,)) * 0.5
    fine = ToyPlant(
        n,
        batch,
        target=coarse_target[:, idx],
        local="pdi",
        aggregate=groups,
        local_to_command=groups,
    )
    coarse = ToyPlant(
        n // factor,
        batch,
        target=coarse_target,
        local="pdi",
        aggregate=factor * np.eye(n // factor),
    )
    m1, d2 = MismatchedDSPGD1(1.0, 0.3), DecoupledSPGD(1.0, 0.3)
    m1.start(fine, BatchRNG(5, batch))
    d2.start(coarse, BatchRNG(5, batch))
    for _ in range(25):
        i1, i2 = m1.step(fine), d2.step(coarse)
        assert np.allclose(m1.commands, d2.commands[:, idx], rtol=0, atol=1e-12)
        assert np.allclose(i1.metric, i2.metric, rtol=1e-12)
    assert np.all(fine.true_metric(m1.commands) > 0.999)


def test_mismatched_dspgd2_beats_dspgd1_when_target_varies_within_groups():
    n, factor, batch = 32, 4, 8
    groups = group_matrix(n, factor)
    plant = ToyPlant(
        n, batch, target_rms=0.5, local="pdi", aggregate=groups, local_to_command=groups
    )
    # the best any grouped command can do: the group means of the target
    t = plant.target
    grouped_best = plant.true_metric(((t @ groups.T) / factor)[:, np.arange(n) // factor])
    m1 = run(MismatchedDSPGD1(0.5, 0.3), plant, 100)[-1]
    m2 = run(MismatchedDSPGD2(0.5, 0.3, 1.0, 0.2), plant, 100)[-1]
    assert np.all(m1 <= grouped_best + 1e-12)  # M-DSPGD1 is limited to the grouped optimum
    assert np.all(m1 > grouped_best - 0.05)  # ... and reaches it
    assert np.all(m2 > 0.99) and np.all(m2 > grouped_best + 0.1)


def test_soft_decoupling_speeds_up_high_variance_modes():
    """Table 1 variances (tip/tilt 0.448, defocus-astig 0.0232, coma-trefoil 0.0062): DSPGD1 at
    its best gain reduces the tip/tilt residual after 10 iterations at least 2x more than
    SSPGD at its best gain; the low-variance modes (weights ~ 0.05 and 0.014) barely move."""
    n, m, batch = 16, TABLE1.size, 32
    modes = orthonormal_modes(n, m)
    a_star = BatchRNG(0, batch, stream=1).standard_normal((m,)) * np.sqrt(TABLE1)
    plant = ToyPlant(n, batch, target=a_star @ modes.T)  # J = exp(-||a - a*||^2)

    def residuals(ctrl):
        run(ctrl, plant, 10)
        r = ctrl.coefficients - a_star
        return np.mean(np.sum(r[:, :2] ** 2, 1)), np.mean(np.sum(r[:, 2:] ** 2, 1))

    gammas = (1.0, 3.0, 10.0, 30.0)
    sspgd = min(residuals(ModalSPGD(modes, g, 0.1))[0] for g in gammas)
    dspgd1 = [residuals(SoftDecoupledSPGD(modes, g, 0.1, mode_variances=TABLE1)) for g in gammas]
    best = min(dspgd1)
    initial_hi = np.mean(np.sum(a_star[:, :2] ** 2, 1))
    initial_lo = np.mean(np.sum(a_star[:, 2:] ** 2, 1))
    assert best[0] < 0.5 * sspgd < 0.5 * initial_hi
    assert best[1] > 0.5 * initial_lo  # the paper's weighting starves the small modes


def test_mode_weights_normalisation():
    jr = mode_weights(TABLE1)
    assert jr.max() == 1.0 and np.allclose(jr, TABLE1 / 0.448)
    assert np.allclose(mode_weights(TABLE1, "rms"), np.sqrt(TABLE1 / 0.448))
    assert np.isclose(jr[2], 0.0232 / 0.448)


# --------------------------------------------------------------------------- WFC
def test_wfc_calibration_and_geometric_convergence():
    n, n_sub, batch, gain = 10, 8, 3, 0.3
    g = full_rank_slopes(n, n_sub)
    plant = ToyPlant(n, batch, slopes=g, metric="error")
    ctrl = WFC(gain, poke=0.05)
    ctrl.start(plant, 0)
    assert ctrl.calibration_frames == 2 * n and plant.frames == 2 * n and plant.calls == 1
    assert ctrl.interaction_matrix.shape == (batch, 2 * n_sub, n)
    assert np.max(np.abs(ctrl.interaction_matrix - g)) < 1e-9
    e0 = np.linalg.norm(plant.target, axis=1)
    for k in range(1, 16):
        info = ctrl.step(plant)
        assert info.frames == 1 and info.perturbation is None
        e = np.linalg.norm(ctrl.commands - plant.target, axis=1)
        assert np.allclose(e, (1 - gain) ** k * e0, rtol=1e-9)
    # the metric reported is that of the frame at u (before the update)
    assert np.allclose(info.metric, ((1 - gain) ** 14 * e0) ** 2, rtol=1e-9)
    assert plant.frames == 2 * n + 15


def test_wfc_modal_reconstructor():
    n, n_modes, gain = 12, 5, 0.5
    modes = orthonormal_modes(n, n_modes)
    a_star = BatchRNG(0, 2, stream=1).standard_normal((n_modes,))
    plant = ToyPlant(n, 2, target=a_star @ modes.T, slopes=full_rank_slopes(n, 10))
    ctrl = WFC(gain, 0.1, modal_matrix=modes)
    ctrl.start(plant, 0)
    assert ctrl.reconstructor.shape == (2, n, 20)
    e0 = np.linalg.norm(plant.target, axis=1)
    for _ in range(10):
        ctrl.step(plant)
    e = np.linalg.norm(ctrl.commands - plant.target, axis=1)
    assert np.allclose(e, 0.5**10 * e0, rtol=1e-9)


def test_wfc_truncates_unseen_modes():
    """A command direction the sensor barely sees (singular value 1e-8 of the largest) is
    dropped by the truncated SVD: the integrator never drives it."""
    n = 8
    u_mat, _, vt = np.linalg.svd(full_rank_slopes(n, 6), full_matrices=False)
    sv = np.linspace(1.0, 0.5, n)
    sv[-1] = 1e-8
    g = u_mat @ np.diag(sv) @ vt
    plant = ToyPlant(n, 1, slopes=g)
    ctrl = WFC(0.5, 0.1, rcond=1e-3)
    ctrl.start(plant, 0)
    assert np.linalg.matrix_rank(ctrl.reconstructor[0], tol=1e-6) == n - 1
    for _ in range(30):
        ctrl.step(plant)
    assert abs(ctrl.commands[0] @ vt[-1]) < 1e-9
    seen = ctrl.commands[0] - (ctrl.commands[0] @ vt[-1]) * vt[-1]
    t = plant.target[0] - (plant.target[0] @ vt[-1]) * vt[-1]
    assert np.allclose(seen, t, atol=1e-6)


def test_wfc_map_is_the_wiener_filter_of_the_svd():
    """C_u = c I, C_n = sigma^2 I: R = V diag(c s / (c s^2 + sigma^2)) U^T (the filter
    factor of each mode follows its visibility s and the noise), and the prior form equals the
    information form (D^T C_n^-1 D + C_u^-1)^-1 D^T C_n^-1 for a general C_u."""
    n = 8
    u_mat, _, vt = np.linalg.svd(full_rank_slopes(n, 6), full_matrices=False)
    sv = np.geomspace(1.0, 1e-4, n)
    g = u_mat @ np.diag(sv) @ vt
    plant = ToyPlant(n, 2, slopes=g)
    c, sigma2 = 2.0, 1e-3
    ctrl = WFC(
        0.5, 0.1, reconstructor="map", command_covariance=c * np.eye(n), noise_variance=sigma2
    )
    ctrl.start(plant, 0)
    d = ctrl.interaction_matrix[0]
    np.testing.assert_allclose(d, g, atol=1e-10)  # linear plant: push-pull D = G
    u2, s2, vt2 = np.linalg.svd(d, full_matrices=False)
    wiener = vt2.T @ np.diag(c * s2 / (c * s2**2 + sigma2)) @ u2.T
    np.testing.assert_allclose(ctrl.reconstructor[0], wiener, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(ctrl.reconstructor[0], ctrl.reconstructor[1], rtol=1e-9)
    # a mode seen 1e4 times less than the best gets weight ~ c s^2 / sigma^2 = 2e-5, not 1/s
    filt = np.abs(vt2[-1] @ ctrl.reconstructor[0] @ u2[:, -1]) * s2[-1]
    assert filt < 1e-4
    # general prior: information form
    a = np.random.default_rng(2).standard_normal((n, n))
    cov = a @ a.T + 0.1 * np.eye(n)
    noise = np.linspace(1e-3, 3e-3, 12)
    ctrl = WFC(0.5, 0.1, reconstructor="map", command_covariance=cov, noise_variance=noise)
    ctrl.start(plant, 0)
    ni = np.diag(1 / noise)
    info_form = np.linalg.solve(d.T @ ni @ d + np.linalg.inv(cov), d.T @ ni)
    np.testing.assert_allclose(ctrl.reconstructor[0], info_form, rtol=1e-8, atol=1e-10)


def test_wfc_map_converges_where_the_noise_is_small():
    # sigma^2 -> 0 with a well-conditioned D: MAP -> least squares, the loop reaches u*
    n = 6
    plant = ToyPlant(n, 2, slopes=full_rank_slopes(n, 8))
    ctrl = WFC(0.5, 0.1, reconstructor="map", noise_variance=1e-12)
    ctrl.start(plant, 0)
    for _ in range(60):
        ctrl.step(plant)
    np.testing.assert_allclose(ctrl.commands, plant.target, atol=1e-8)


def test_wfc_reconstructor_options_are_checked():
    with pytest.raises(ValueError, match="reconstructor"):
        WFC(0.5, 0.1, reconstructor="lsq")
    with pytest.raises(ValueError, match="noise_variance"):
        WFC(0.5, 0.1, reconstructor="map")
    with pytest.raises(ValueError, match="noise_variance"):
        WFC(0.5, 0.1, reconstructor="map", noise_variance=0.0)
    with pytest.raises(ValueError, match="only used with"):
        WFC(0.5, 0.1, noise_variance=1.0)
    with pytest.raises(ValueError, match="symmetric"):
        WFC(
            0.5,
            0.1,
            reconstructor="map",
            noise_variance=1.0,
            command_covariance=[[1.0, 0.5], [0.0, 1.0]],
        )


# --------------------------------------------------------------------------- frames
@pytest.mark.parametrize(
    ("ctrl", "plant", "frames"),
    [
        (SPGD(1.0, 0.1), ToyPlant(8, 2), 2),
        (SPGD(1.0, 0.1, scheme="one-sided"), ToyPlant(8, 2), 2),
        (SPGD(1.0, 0.1, scheme="one-sided", reference="previous"), ToyPlant(8, 2), 1),
        (ModalSPGD(np.eye(8)[:, :3], 1.0, 0.1), ToyPlant(8, 2), 2),
        (SoftDecoupledSPGD(np.eye(8)[:, :3], 1.0, 0.1, weights=[1, 1, 0.5]), ToyPlant(8, 2), 2),
        (DecoupledSPGD(1.0, 0.1), ToyPlant(8, 2, local="pdi"), 2),
        (MixedDSPGD(1.0, 0.1, 0.5), ToyPlant(8, 2, local="abs"), 2),
        (
            MismatchedDSPGD1(1.0, 0.1),
            ToyPlant(
                8, 2, local="pdi", aggregate=group_matrix(8, 2), local_to_command=group_matrix(8, 2)
            ),
            2,
        ),
        (
            MismatchedDSPGD2(1.0, 0.1, 1.0),
            ToyPlant(
                8, 2, local="pdi", aggregate=group_matrix(8, 2), local_to_command=group_matrix(8, 2)
            ),
            2,
        ),
        (WFC(0.5, 0.1), ToyPlant(8, 2, slopes=full_rank_slopes(8, 5)), 1),
    ],
    ids=lambda p: getattr(p, "name", None),
)
def test_frames_counted(ctrl, plant, frames):
    ctrl.start(plant, 0)
    calibration = plant.frames
    assert calibration == ctrl.calibration_frames == (16 if isinstance(ctrl, WFC) else 0)
    for it in range(1, 5):
        calls = plant.calls
        info = ctrl.step(plant)
        assert plant.calls == calls + 1  # one measure call per iteration
        assert info.frames == ctrl.frames_per_iteration == frames
        assert plant.frames == calibration + it * frames
        assert info.metric.shape == (2,)
        if info.perturbation is not None:
            assert info.perturbation.shape == (2, 8)


# --------------------------------------------------------------------------- batch invariance
def _factories():
    n = 8
    groups = group_matrix(n, 2)
    modes = orthonormal_modes(n, 4)
    return [
        (lambda: SPGD(2.0, 0.2), {}),
        (lambda: SPGD(2.0, 0.2, "gaussian", "one-sided", "previous"), {}),
        (lambda: ModalSPGD(modes, 2.0, 0.1), {}),
        (lambda: SoftDecoupledSPGD(modes, 2.0, 0.1, mode_variances=[1, 0.5, 0.2, 0.1]), {}),
        (lambda: DecoupledSPGD(1.0, 0.2), {"local": "pdi"}),
        (lambda: MixedDSPGD(1.0, 0.2, 0.3), {"local": "abs", "metric_noise": 0.01}),
        (
            lambda: DecoupledSPGD(1.0, 0.2),
            {
                "local": "pdi",
                "sample": np.random.default_rng(1).random((12, n)),
                "local_to_command": np.random.default_rng(2).random((12, n)) / 6,
            },
        ),
        (
            lambda: MismatchedDSPGD2(1.0, 0.2, 0.5, 0.1),
            {"local": "pdi", "aggregate": groups, "local_to_command": groups},
        ),
        (lambda: WFC(0.4, 0.1), {"slopes": full_rank_slopes(n, 6)}),
        (lambda: WFC(0.4, 0.1, modal_matrix=modes), {"slopes": full_rank_slopes(n, 6)}),
    ]


@pytest.mark.parametrize(("factory", "kwargs"), _factories())
def test_batch_equals_one_at_a_time(factory, kwargs):
    n, seed, realizations = 8, 21, [0, 1, 2, 3, 4]
    batch_plant = ToyPlant(n, realizations, seed=3, **kwargs)
    ctrl = factory()
    ctrl.start(batch_plant, BatchRNG(seed, realizations))
    batch_hist = [(ctrl.step(batch_plant).metric, ctrl.commands) for _ in range(6)]
    for b, r in enumerate(realizations):
        plant = ToyPlant(n, [r], seed=3, **kwargs)
        single = factory()
        single.start(plant, BatchRNG(seed, [r]))
        for metric, commands in batch_hist:
            info = single.step(plant)
            assert np.array_equal(info.metric[0], metric[b])
            assert np.array_equal(single.commands[0], commands[b])


# --------------------------------------------------------------------------- noise
def test_noisy_readings_still_improve():
    n = 16
    for ctrl, kwargs in [
        (SPGD(3.0, 0.2), {}),
        (DecoupledSPGD(1.0, 0.3), {"local": "abs"}),
        (
            MismatchedDSPGD2(0.5, 0.3, 0.5, 0.2),
            {
                "local": "pdi",
                "aggregate": group_matrix(n, 4),
                "local_to_command": group_matrix(n, 4),
            },
        ),
    ]:
        plant = ToyPlant(n, 4, target_rms=0.5, metric_noise=0.02, **kwargs)
        history = run(ctrl, plant, 100)
        initial = plant.true_metric(np.zeros((4, n)))
        assert np.all(np.isfinite(history))
        assert np.all(history[-20:].mean(axis=0) > initial + 0.08)


# --------------------------------------------------------------------------- tuning
def test_tune_gains_picks_a_converging_pair():
    gammas, taus = (0.3, 3.0, 30.0, 300.0), (0.05, 0.2)
    result = tune_gains(
        lambda: ToyPlant(8, 4, target_rms=0.5),
        lambda g, t: SPGD(g, t),
        gammas,
        taus,
        iterations=60,
        seed=1,
    )
    assert result.scores.shape == (4, 2) and result.curves.shape == (4, 2, 60)
    assert result.maximize
    assert result.score == np.nanmax(result.scores)
    assert result.score > 0.95 and result.score > np.nanmin(result.scores) + 0.3
    assert result.gamma in (3.0, 30.0)
    # the tuned pair converges on fresh realizations
    final = run(SPGD(result.gamma, result.tau), ToyPlant(8, range(10, 14), target_rms=0.5), 60)
    assert np.all(final[-1] > 0.9)


class _FragilePlant(ToyPlant):
    """Returns NaN metrics once a command leaves [-3, 3] (a run that blew up)."""

    def measure(self, commands):
        reading = super().measure(commands)
        reading.metric[np.any(np.abs(commands) > 3, axis=-1)] = np.nan
        return reading


def test_tune_gains_minimised_metric_and_divergence():
    """A minimised metric picks the lowest score; diverged pairs (NaN) never win."""
    result = tune_gains(
        lambda: _FragilePlant(8, 3, metric="error", target_rms=0.5),
        lambda g, t: SPGD(g, t),
        [0.01, 0.1, 1e4],
        [0.1],
        iterations=40,
        score="mean",
    )
    assert not result.maximize
    assert np.isnan(result.scores[2, 0])
    assert result.score == np.nanmin(result.scores) == result.scores[1, 0]
    assert result.gamma == 0.1 and result.score < 0.9 * result.scores[0, 0]
    with pytest.raises(RuntimeError, match="diverged"):
        tune_gains(
            lambda: _FragilePlant(8, 3, target_rms=0.5),
            lambda g, t: SPGD(g, t),
            [1e4],
            [0.1],
            iterations=10,
        )


def test_tune_gains_wfc_mapping():
    result = tune_gains(
        lambda: ToyPlant(6, 2, slopes=full_rank_slopes(6, 4)),
        lambda g, t: WFC(gain=min(g, 1.9), poke=t),
        [0.1, 1.0],
        [0.05],
        iterations=3,
    )
    assert result.gamma == 1.0  # deadbeat on a linear plant


# --------------------------------------------------------------------------- errors
@pytest.mark.parametrize(
    ("make", "name"),
    [
        (lambda: SPGD(0.0, 0.1), "gamma"),
        (lambda: SPGD(-1.0, 0.1), "gamma"),
        (lambda: SPGD(float("nan"), 0.1), "gamma"),
        (lambda: SPGD("1", 0.1), "gamma"),
        (lambda: SPGD(1.0, 0.0), "tau"),
        (lambda: SPGD(1.0, 0.1, perturbation="poisson"), "perturbation"),
        (lambda: SPGD(1.0, 0.1, scheme="three-sided"), "scheme"),
        (lambda: SPGD(1.0, 0.1, reference="previous"), "reference"),
        (lambda: MixedDSPGD(1.0, 0.1, eta=-0.1), "eta"),
        (lambda: DecoupledSPGD(1.0, -0.1), "tau"),
        (lambda: MismatchedDSPGD2(0.0, 0.1, 1.0), "gamma1"),
        (lambda: MismatchedDSPGD2(1.0, 0.1, 0.0), "gamma2"),
        (lambda: MismatchedDSPGD2(1.0, 0.1, 1.0, tau2=-1), "tau2"),
        (lambda: ModalSPGD(np.ones(4), 1.0, 0.1), "modal_matrix"),
        (lambda: ModalSPGD(np.ones((4, 2)), 1.0, 0.1, perturbation_weights=[1]), "perturbation_w"),
        (lambda: SoftDecoupledSPGD(np.ones((4, 2)), 1.0, 0.1), "mode_variances"),
        (lambda: SoftDecoupledSPGD(np.ones((4, 2)), 1.0, 0.1, [1, 0]), "mode_variances"),
        (lambda: SoftDecoupledSPGD(np.ones((4, 2)), 1.0, 0.1, [1, 1, 1]), "mode_variances"),
        (lambda: SoftDecoupledSPGD(np.ones((4, 2)), 1.0, 0.1, [1, 1], "std"), "weighting"),
        (lambda: SoftDecoupledSPGD(np.ones((4, 2)), 1, 0.1, weights=[-1, 1]), "weights"),
        (lambda: WFC(2.0, 0.1), "gain"),
        (lambda: WFC(0.5, 0.0), "poke"),
        (lambda: WFC(0.5, 0.1, rcond=1.0), "rcond"),
    ],
)
def test_bad_arguments_name_themselves(make, name):
    with pytest.raises((TypeError, ValueError), match=name):
        make()


@pytest.mark.parametrize(
    ("ctrl", "plant", "name"),
    [
        (DecoupledSPGD(1.0, 0.1), ToyPlant(8), "local_size"),
        (MixedDSPGD(1.0, 0.1, 0.1), ToyPlant(8), "local_size"),
        (MismatchedDSPGD1(1.0, 0.1), ToyPlant(8), "local_size"),
        (
            DecoupledSPGD(1.0, 0.1),
            ToyPlant(8, local="pdi", aggregate=group_matrix(8, 2)),
            "local_to_command",
        ),
        (
            DecoupledSPGD(1.0, 0.1, registration=np.ones((3, 8))),
            ToyPlant(8, local="pdi"),
            "registration",
        ),
        (MismatchedDSPGD1(1.0, 0.1), ToyPlant(8, local="pdi"), "local_to_command"),
        (
            MismatchedDSPGD1(1.0, 0.1, groups=np.full((4, 8), 0.5)),
            ToyPlant(8, local="pdi", aggregate=group_matrix(8, 2)),
            "groups",
        ),
        (
            MismatchedDSPGD1(1.0, 0.1, groups=np.ones((4, 8))),
            ToyPlant(8, local="pdi", aggregate=group_matrix(8, 2)),
            "exactly one group",
        ),
        (ModalSPGD(np.ones((6, 2)), 1.0, 0.1), ToyPlant(8), "modal_matrix"),
        (WFC(0.5, 0.1), ToyPlant(8), "slopes"),
        (
            WFC(0.5, 0.1, modal_matrix=np.ones((6, 2))),
            ToyPlant(8, slopes=np.eye(8)),
            "modal_matrix",
        ),
    ],
)
def test_plant_lacking_what_the_method_needs(ctrl, plant, name):
    with pytest.raises(ValueError, match=name):
        ctrl.start(plant, 0)


def test_misuse_errors():
    with pytest.raises(RuntimeError, match="start"):
        SPGD(1.0, 0.1).step(ToyPlant(4))
    with pytest.raises(RuntimeError, match="start"):
        SPGD(1.0, 0.1).commands  # noqa: B018
    ctrl = SPGD(1.0, 0.1)
    ctrl.start(ToyPlant(4, 2), 0)
    with pytest.raises(ValueError, match="batch"):
        ctrl.step(ToyPlant(4, 3))
    with pytest.raises(ValueError, match="rng"):
        SPGD(1.0, 0.1).start(ToyPlant(4, 2), BatchRNG(0, 3))
    with pytest.raises(ValueError, match="gammas"):
        tune_gains(lambda: ToyPlant(4), lambda g, t: SPGD(g, t), [], [0.1], 5)
    with pytest.raises(ValueError, match=r"taus\[1\]"):
        tune_gains(lambda: ToyPlant(4), lambda g, t: SPGD(g, t), [1.0], [0.1, -1.0], 5)
    with pytest.raises(ValueError, match="score"):
        tune_gains(lambda: ToyPlant(4), lambda g, t: SPGD(g, t), [1.0], [0.1], 5, score="best")
    with pytest.raises(ValueError, match="iterations"):
        tune_gains(lambda: ToyPlant(4), lambda g, t: SPGD(g, t), [1.0], [0.1], 0)


def test_commands_is_a_copy():
    ctrl = SPGD(1.0, 0.1)
    ctrl.start(ToyPlant(4, 2), 0)
    ctrl.commands[:] = 5.0
    assert np.array_equal(ctrl.commands, np.zeros((2, 4)))


def test_control_imports_no_optics_or_sensors():
    code = (
        "import sys, dspgd.control; "
        "bad = [m for m in sys.modules if m.startswith(('dspgd.optics', 'dspgd.sensors'))]; "
        "assert not bad, bad"
    )
    subprocess.run([sys.executable, "-c", code], check=True)
