"""``[diagnostics] every = k``: the honest diagnostics every k iterations leave
what the controller sees bit-identical and equal those of k = 1 where they are evaluated;
the peak resident memory recorded per point."""

from __future__ import annotations

import numpy as np
import pytest

from dspgd.config.io import parse_config
from dspgd.config.schema import point_config
from dspgd.errors import ConfigError
from dspgd.loop import diagnosed_iterations, run_loop
from dspgd.study.compute import run_point

#: Dynamic turbulence (AR(1) modes advance every frame) and a method with a perturbation, so
#: that the state evaluated before a step must be the one at the last measured frame.
TOML = """
[experiment]
name = "every"
methods = ["dspgd2-pdi", "spgd"]
realizations = 2
iterations = 12
seed = 3

[pupil]
n_pix = 64

[aberration]
kind = "ar1"
max_radial_order = 4
"""

DIAGNOSTICS = ("strehl", "strehl_on_axis", "residual_rms", "eta", "eta_step")


def test_evaluated_iterations_are_the_multiples_the_first_and_the_last():
    assert np.flatnonzero(diagnosed_iterations(12, 5)).tolist() == [0, 5, 10, 12]
    assert np.flatnonzero(diagnosed_iterations(10, 5)).tolist() == [0, 5, 10]
    assert diagnosed_iterations(7, 1).all() and diagnosed_iterations(0, 3).tolist() == [True]
    assert np.flatnonzero(diagnosed_iterations(4, 100)).tolist() == [0, 4]


@pytest.fixture(scope="module")
def every_1_and_5():
    """The dspgd2-pdi point of :data:`TOML` run with every = 1 and every = 5."""
    return tuple(
        run_point("dspgd2-pdi", point_config(parse_config(text), "dspgd2-pdi", 0), [0, 1])
        for text in (TOML, TOML + "\n[diagnostics]\nevery = 5\n")
    )


def test_every_5_sees_and_commands_bit_identically_to_every_1(every_1_and_5):
    a, b = every_1_and_5
    assert a.attrs["diagnostics_every"] == 1 and b.attrs["diagnostics_every"] == 5
    # what feeds the controller, and what it did, do not depend on k
    for q in ("metric", "frames", "diverged", "divergence_iteration", "fitting_limit",
              "final_wrapped_rms", "final_step_fraction", "residual"):  # fmt: skip
        np.testing.assert_array_equal(a[q].values, b[q].values, err_msg=q)
    on = diagnosed_iterations(12, 5)
    assert np.flatnonzero(on).tolist() == [0, 5, 10, 12]
    for q in DIAGNOSTICS:
        # evaluated: the same bits as every = 1 (eta included, whose residual before the step
        # was not recorded at iterations 4, 9 and 11); the others NaN
        np.testing.assert_array_equal(a[q].values[:, on], b[q].values[:, on], err_msg=q)
        assert np.isnan(b[q].values[:, ~on]).all(), q
    assert np.isfinite(b["strehl"].values[:, on]).all()
    assert np.isfinite(b["eta"].values[:, on][:, 1:]).all()  # iteration 0 has no step


def test_final_commands_peak_strehl_and_history_attribute(tmp_path):
    from dspgd.loop import History
    from dspgd.methods import System, build
    from dspgd.optics.pupil import Pupil
    from dspgd.optics.turbulence import zernike_screens
    from dspgd.plant.aberrations import StaticAberration

    system = System(pupil=Pupil(n_pix=64))
    screens = zernike_screens(system.pupil, 6.0, batch=2, seed=1, target_rms=1.2)[0]
    plant, ctl = build("spgd", StaticAberration(screens), system, seed=3)
    out = {}
    for k in (1, 4):  # run_loop resets the plant and restarts the controller
        out[k] = run_loop(plant, ctl, 9, seed=3, diagnostics_every=k, peak_strehl=True)
    np.testing.assert_array_equal(out[1].final_commands, out[4].final_commands)
    np.testing.assert_array_equal(out[1].metric, out[4].metric)
    on = diagnosed_iterations(9, 4)
    for q in ("strehl_peak", "strehl", "eta"):
        np.testing.assert_array_equal(getattr(out[1], q)[:, on], getattr(out[4], q)[:, on])
        assert np.isnan(getattr(out[4], q)[:, ~on]).all()
    assert out[4].attrs["diagnostics_every"] == 4
    out[4].save(tmp_path / "h.nc")
    back = History.load(tmp_path / "h.nc")
    assert back.attrs["diagnostics_every"] == 4
    np.testing.assert_array_equal(back.strehl, out[4].strehl)  # NaN where not evaluated


@pytest.mark.parametrize(
    ("value", "message"),
    [(0, "diagnostics.every = 0: must be >= 1"), (2.5, "diagnostics.every = 2.5: must be an "
     "integer"), (True, "diagnostics.every = True: must be an integer")],
)  # fmt: skip
def test_bad_every_is_one_line(value, message):
    with pytest.raises(ConfigError) as err:
        parse_config(TOML + f"\n[diagnostics]\nevery = {str(value).lower()}\n")
    assert str(err.value) == message


def test_every_is_the_same_for_every_point():
    bad = TOML + '\n[[configuration]]\nlabel = "a"\nset = {"diagnostics.every" = 2}\n'
    with pytest.raises(ConfigError, match=r"diagnostics\.every = 2: \[diagnostics\] fields are "
                       "the same for every point"):  # fmt: skip
        parse_config(bad)


def test_run_loop_rejects_bad_every():
    from toy_plants import ToyPlant

    from dspgd.control import SPGD

    with pytest.raises(ValueError, match="diagnostics_every=0: must be >= 1"):
        run_loop(ToyPlant(4, batch=1), SPGD(1.0, 0.1), 3, diagnostics_every=0)
