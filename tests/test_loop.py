"""run_loop: the per-realization divergence flag, held commands, and the partial history of a
run interrupted by a failing plant."""

from __future__ import annotations

import numpy as np
import pytest
from toy_plants import ToyPlant

from dspgd.control import SPGD
from dspgd.control.base import Controller, StepInfo, measure
from dspgd.loop import LoopInterrupted, run_loop
from dspgd.methods import System, build
from dspgd.optics.turbulence import zernike_screens
from dspgd.plant.aberrations import StaticAberration


class ScaledToy(ToyPlant):
    """A toy plant whose metric is multiplied per realization by ``scale[realization]``."""

    def __init__(self, *args, scale, **kwargs):
        super().__init__(*args, **kwargs)
        self.scale = np.array([scale[r] for r in self.realizations], dtype=np.float64)

    def measure(self, commands):
        r = super().measure(commands)
        return type(r)(metric=r.metric * self.scale[:, None], local=r.local, slopes=r.slopes)


class WalkAway(Controller):
    """Moves every command by ``+step`` per iteration, whatever it sees (finite, harmful)."""

    name = "walk-away"
    frames_per_iteration = 1

    def __init__(self, step: float) -> None:
        super().__init__()
        self.step_size = step

    def step(self, plant):
        self._check_plant(plant)
        reading = measure(plant, self._u[:, None, :], self.name)
        self._u = self._u + self.step_size
        self.iteration += 1
        return StepInfo(metric=reading.metric[:, 0], perturbation=None, frames=1)


class FailingPlant(ToyPlant):
    """Raises on the ``fail_at``-th call of ``measure``."""

    def __init__(self, *args, fail_at: int, **kwargs):
        super().__init__(*args, **kwargs)
        self.fail_at = fail_at

    def measure(self, commands):
        if self.calls + 1 >= self.fail_at:
            raise OSError("camera lost")
        return super().measure(commands)


def test_healthy_loop_is_not_flagged():
    h = run_loop(ToyPlant(10, batch=4, seed=1), SPGD(2.0, 0.1), 80)
    assert not h.diverged.any()
    np.testing.assert_array_equal(h.divergence_iteration, -1)
    assert h.diverged.shape == (4,) and h.divergence_iteration.dtype == np.int64


def test_huge_gain_is_flagged_and_commands_are_held_finite():
    # quadratic metric: a gain of 1e8 overshoots by a growing factor every iteration until
    # the metric overflows; the loop flags it and never sends non-finite commands
    plant = ToyPlant(10, batch=3, seed=1, metric="quadratic")
    h = run_loop(plant, SPGD(1e8, 0.1), 60)
    assert h.diverged.all()
    assert np.all(h.divergence_iteration >= 1)
    assert np.all(np.isfinite(h.final_commands))
    assert np.all(np.isfinite(h.metric[:, 1:]))  # the plant only ever saw finite commands


def test_a_diverged_realization_does_not_poison_the_others():
    # realization 1 sees its metric scaled by 1e9: the same gain drives it into divergence
    scale = {0: 1.0, 1: 1e9, 2: 1.0}
    batch = run_loop(ScaledToy(8, batch=[0, 1, 2], seed=4, scale=scale), SPGD(2.0, 0.1), 40)
    alone = run_loop(ScaledToy(8, batch=[2], seed=4, scale=scale), SPGD(2.0, 0.1), 40)
    np.testing.assert_array_equal(batch.diverged, [False, True, False])
    np.testing.assert_array_equal(batch.metric[2], alone.metric[0])
    np.testing.assert_array_equal(batch.final_commands[2], alone.final_commands[0])


@pytest.mark.parametrize("window", [3, 10])
def test_a_run_that_ends_collapsed_is_flagged_and_left_unchanged(window):
    # J = exp(-|e|^2 / n) falls for ever as the commands walk away from the target; with a
    # step of 0.5 per command it is worse than J(iteration 1) by far more than 20 % from
    # iteration 2 to the end: flagged, from iteration 2; the run itself is not altered
    plant = ToyPlant(6, batch=2, seed=2, target=np.zeros(6))
    h = run_loop(plant, WalkAway(0.5), 30, divergence_window=window)
    np.testing.assert_array_equal(h.diverged, True)
    np.testing.assert_array_equal(h.divergence_iteration, 2)
    assert np.all(np.diff(h.metric[:, 1:], axis=1) < 0)
    np.testing.assert_allclose(h.final_commands, 0.5 * 30)
    # a run no longer than the window is judged over what there is: every iteration after
    # the first is that much worse, so it is flagged from iteration 2 as well
    short = run_loop(plant, WalkAway(0.5), window, divergence_window=window)
    np.testing.assert_array_equal(short.diverged, True)
    np.testing.assert_array_equal(short.divergence_iteration, 2)
    one = run_loop(plant, WalkAway(0.5), 1, divergence_window=window)
    assert not one.diverged.any()  # one iteration: nothing to compare m_1 with


def test_collapse_test_can_be_turned_off():
    plant = ToyPlant(6, batch=2, seed=2, target=np.zeros(6))
    h = run_loop(plant, WalkAway(0.5), 30, divergence_window=0)
    assert not h.diverged.any()


def test_a_dip_the_loop_recovers_from_is_not_a_collapse():
    # walk away for 15 iterations (more than the window), then come back to the target
    class DipAndBack(WalkAway):
        def step(self, plant):
            info = super().step(plant)
            if self.iteration == 15:
                self._u = self._u * 0.0
            return info

    h = run_loop(ToyPlant(6, batch=1, target=np.zeros(6)), DipAndBack(0.5), 25)
    assert not h.diverged.any()
    ended_low = run_loop(ToyPlant(6, batch=1, target=np.zeros(6)), DipAndBack(0.5), 15)
    np.testing.assert_array_equal(ended_low.divergence_iteration, 2)


def test_failing_plant_keeps_the_partial_history():
    plant = FailingPlant(6, batch=2, seed=1, fail_at=6)
    with pytest.raises(LoopInterrupted, match="iteration 6 of 20") as info:
        run_loop(plant, SPGD(2.0, 0.1), 20)
    h = info.value.history
    assert info.value.iteration == 5 and isinstance(info.value.__cause__, OSError)
    assert h.metric.shape == (2, 6) and h.frames.shape == (6,)
    assert np.all(np.isfinite(h.metric[:, 1:]))
    ok = run_loop(ToyPlant(6, batch=2, seed=1), SPGD(2.0, 0.1), 5)
    np.testing.assert_array_equal(h.metric, ok.metric)


@pytest.fixture(scope="module")
def screens():
    return zernike_screens(System().pupil, 6.0, batch=2, seed=1, target_rms=1.2)[0]


def test_real_plant_huge_gain_flagged_default_healthy(screens):
    plant, _ = build("spgd", StaticAberration(screens), System())
    wild = run_loop(plant, SPGD(1e7, 0.1), 15, seed=2)
    assert wild.diverged.all()
    assert np.all(np.isfinite(wild.strehl))  # held commands: the true Strehl stays defined
    plant, ctl = build("spgd", StaticAberration(screens), System())
    sane = run_loop(plant, ctl, 15, seed=2)
    assert not sane.diverged.any()


def test_run_loop_does_not_depend_on_the_blas_threads():
    """run_loop (with the controller's calibration), build and the matrices built once (mode
    fits, the AR(1) covariance factor) run their BLAS on one thread: the WFC with its MAP
    reconstructor on the AR(1) process of 77 Zernike modes (P = 128) gives other bits with
    two BLAS threads otherwise (the reconstructor's solve and the incident phase's products
    round differently)."""
    from threadpoolctl import threadpool_limits

    from dspgd.methods import System, build
    from dspgd.optics.turbulence import ZernikeAR1
    from dspgd.plant.aberrations import ModalProcess

    system = System()
    histories = []
    for threads in (1, 2):
        with threadpool_limits(limits=threads, user_api="blas"):
            model = ZernikeAR1(2.0, form="physical")
            src = ModalProcess(model, model.basis(system.pupil), 1, [0, 1])
            plant, ctl = build("wfc", src, system, seed=1, realizations=[0, 1])
            histories.append(run_loop(plant, ctl, 6, seed=1))
    for key in ("strehl", "strehl_on_axis", "metric", "residual_rms", "final_commands"):
        a, b = (getattr(h, key) for h in histories)
        np.testing.assert_array_equal(a, b, err_msg=key)
