"""The top-level API: every documented name resolves to the object of its module, lazily, and
``import dspgd`` imports neither the optics nor Dask."""

from __future__ import annotations

import importlib
import os
import subprocess
import sys

import pytest

import dspgd


@pytest.mark.parametrize("name", sorted(dspgd._API))
def test_top_level_name_is_the_module_object(name):
    module = importlib.import_module(dspgd._API[name])
    assert getattr(dspgd, name) is getattr(module, name)
    assert name in dir(dspgd) and name in dspgd.__all__


def test_unknown_name_raises_attribute_error():
    with pytest.raises(AttributeError, match="no attribute 'nope'"):
        dspgd.nope  # noqa: B018


def test_import_is_cheap_and_never_imports_dask():
    code = (
        "import sys, dspgd; heavy = [m for m in ('dask', 'distributed', 'zarr', 'xarray', "
        "'scipy', 'dspgd.optics.pupil', 'matplotlib') if m in sys.modules]; print(heavy); "
        "dspgd.Pupil; print('dspgd.optics.pupil' in sys.modules, 'dask' in sys.modules)"
    )
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(sys.path)}
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, env=env, check=True
    ).stdout.split("\n")
    assert out[0] == "[]"
    assert out[1] == "True False"


def test_first_closed_loop_from_the_top_level():
    """The README's ten lines, with top-level names only: DSPGD2-PDI lifts the true Strehl."""
    pupil = dspgd.Pupil(n_pix=64)
    static, _ = dspgd.zernike_screens(pupil, 6.0, batch=2, seed=1, target_rms=1.0)
    plant, controller = dspgd.build(
        "dspgd2-pdi", dspgd.StaticAberration(static), dspgd.System().with_(n_pix=64, n_actuators=8)
    )
    history = dspgd.run_loop(plant, controller, iterations=20, seed=0)
    assert isinstance(history, dspgd.History)
    s = history.strehl.mean(axis=0)
    assert s[0] < 0.5 and s[-1] > s[0] + 0.3
