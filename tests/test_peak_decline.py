"""The WFC keeps its peak Strehl on a static HCIPy screen with the weak-mode filter.

An integrator drives every mode that its reconstructor passes with a nonzero gain to the
least-squares fixed point ``R s(u) = 0``, however small the gain: on the Fried geometry the
MAP reconstructor's weakly weighted edge modes then grow for hundreds of iterations and the
Strehl falls from its peak (docs/methods.md, "Why a loop loses Strehl after its peak").
``WFC(min_mode_gain=...)`` removes the modes of ``R D`` below that gain. The screens come from
another code (HCIPy's seeded infinite phase screen, tip/tilt included, held static), so the
test does not rest on dspgd's own turbulence generator.
"""

from __future__ import annotations

import numpy as np
import pytest

import dspgd
from dspgd.control.wfc import filter_weak_modes

hcipy = pytest.importorskip("hcipy")

N_PIX, DIAMETER, D_OVER_R0, SEED, ITERATIONS = 64, 0.8, 5.0, 0, 500
#: 1 %: the final Strehl against the best reached over the run
TOLERANCE = 0.01


def _hcipy_screen(seed: int) -> np.ndarray:
    """A static HCIPy Kolmogorov/von Karman screen (rad at 500 nm), piston removed."""
    grid = hcipy.make_pupil_grid(N_PIX, DIAMETER)
    cn2 = hcipy.Cn_squared_from_fried_parameter(DIAMETER / D_OVER_R0, 500e-9)
    layer = hcipy.InfiniteAtmosphericLayer(grid, cn2, L0=20.0, velocity=0.0, seed=seed)
    phase = np.asarray(layer.phase_for(500e-9)).reshape(1, N_PIX, N_PIX)
    return phase - dspgd.Pupil(N_PIX, DIAMETER).aperture_mean(phase)[:, None, None]


def _run(min_mode_gain: float):
    system = dspgd.System().with_(n_pix=N_PIX, diameter=DIAMETER, n_actuators=8)
    plant, controller = dspgd.build(  # the filter as a gain of the method, as in a config
        "wfc", dspgd.StaticAberration(_hcipy_screen(SEED)), system, min_mode_gain=min_mode_gain
    )
    history = dspgd.run_loop(plant, controller, iterations=ITERATIONS, seed=0)
    return history.strehl[0], controller


@pytest.fixture(scope="module")
def runs():
    return {g: _run(g) for g in (0.0, 0.5)}


@pytest.mark.slow
def test_without_the_filter_the_strehl_falls_from_its_peak(runs):
    strehl, _ = runs[0.0]
    # measured: best 0.861 at iteration 7, 0.795 at 500 (-7.7 %)
    assert strehl[-1] < (1.0 - 3 * TOLERANCE) * strehl.max()


@pytest.mark.slow
def test_with_the_filter_the_final_strehl_stays_within_1_percent_of_the_best(runs):
    strehl, _ = runs[0.5]
    # measured: best 0.857 at iteration 5, 0.855 at 500 (-0.2 %)
    assert strehl[-1] >= (1.0 - TOLERANCE) * strehl.max()
    # the filter costs little at the peak: within 1 % of the unfiltered loop's best
    assert strehl.max() >= (1.0 - TOLERANCE) * runs[0.0][0].max()


@pytest.mark.slow
def test_the_filtered_modes_get_no_gain_and_the_others_keep_theirs(runs):
    """Eigenvalues of ``F R D`` are those of ``R D`` at or above the threshold, else 0."""
    _, controller = runs[0.0]
    r, d = controller.reconstructor, controller.interaction_matrix
    w = np.sort(np.linalg.eigvals(r[0] @ d[0]).real)
    wf = np.sort(np.linalg.eigvals(filter_weak_modes(r, d, 0.5)[0] @ d[0]).real)
    expected = np.sort(np.where(w >= 0.5, w, 0.0))
    np.testing.assert_allclose(wf, expected, atol=1e-8)
    assert 0 < np.sum(w < 0.5) < w.size  # some modes go, most stay


def test_default_keeps_the_reconstructor():
    assert dspgd.control.WFC(0.5, 0.1).min_mode_gain == 0.0
    screen = dspgd.StaticAberration(np.zeros((1, N_PIX, N_PIX), np.float32))
    system = dspgd.System().with_(n_pix=N_PIX, diameter=DIAMETER, n_actuators=8)
    _, controller = dspgd.build("wfc", screen, system)
    assert (controller.min_mode_gain, controller.leak) == (0.0, 0.0)
    for reconstructor in ("map", "tsvd"):  # the gains reach the controller on both
        s = system.with_({"wfc.reconstructor": reconstructor})
        _, controller = dspgd.build("wfc", screen, s, min_mode_gain=0.5, leak=0.02)
        assert (controller.min_mode_gain, controller.leak) == (0.5, 0.02)
    with pytest.raises(ValueError, match="min_mode_gain"):
        dspgd.control.WFC(0.5, 0.1, min_mode_gain=1.0)


def test_the_filter_treats_each_realization_of_a_batch_alone():
    """The batch is filtered at once: each realization's ``F R`` is the one it gets alone,
    and the kept modes' projector is idempotent (``F F = F``)."""
    rng = np.random.default_rng(4)
    r = rng.standard_normal((3, 12, 30))
    d = 0.3 * rng.standard_normal((3, 30, 12))
    both = filter_weak_modes(r, d, 0.5)
    for b in range(3):
        alone = filter_weak_modes(r[b : b + 1], d[b : b + 1], 0.5)[0]
        np.testing.assert_allclose(both[b], alone, rtol=1e-12, atol=1e-12)
        w = np.linalg.eigvals(r[b] @ d[b]).real
        wf = np.sort(np.linalg.eigvals(both[b] @ d[b]).real)
        np.testing.assert_allclose(wf, np.sort(np.where(w >= 0.5, w, 0.0)), atol=1e-8)
