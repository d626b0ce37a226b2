"""The tip/tilt stage as a config option (``tiptilt.stage``): DSPGD2-PDI gains from it on
Kolmogorov screens with tilt, and the stage's ``"sh"`` sensor is refused in one line where its
lenslets cannot sample the pupil grid."""

from __future__ import annotations

import numpy as np
import xarray as xr

from dspgd.cli.main import main

#: DSPGD2-PDI on 4 Kolmogorov screens with their tilt (D/r0 = 6, the ``tiptilt`` experiment's
#: turbulence) on a 64 x 64 grid, the default 8 x 8 system, 40 iterations, default gains.
CONFIG = """
[experiment]
name = "pdi-tiptilt"
methods = ["dspgd2-pdi"]
realizations = 4
iterations = 40
seed = 1

[pupil]
n_pix = 64

[aberration]
kind = "kolmogorov"
d_over_r0 = 6.0

[[configuration]]
label = "DM only"
set = {}

[[configuration]]
label = "TT stage + DM"
set = { "tiptilt.stage" = true }
"""


def test_stage_raises_the_pdi_final_strehl_on_screens_with_tilt(tmp_path):
    """Without the stage the PDI ends at 0.35 (mean of 4 screens), with it at 0.65 (measured;
    the joint fitting limit is 0.86, the mirror's 0.78). The test asks for a gain of at least
    0.15 in the mean, on at least 3 of the 4 screens, and that the stage costs no frame. The
    check can fail: a stage that did nothing (or a tilt-blind PDI) gives a gain of 0."""
    config = tmp_path / "pdi.toml"
    config.write_text(CONFIG)
    out = tmp_path / "out"
    assert main(["run", str(config), "-o", str(out), "-q", "--no-progress", "-j", "1"]) == 0
    with xr.open_dataset(out / "pdi-tiptilt.nc") as ds:
        p = ds.sel(method_name="dspgd2-pdi")
        assert list(p.configuration.values) == ["DM only", "TT stage + DM"]
        final = p.strehl.isel(iteration=-1).values  # (configuration, realization)
        start = p.strehl.isel(iteration=0).values
        frames = p.frames.values
    np.testing.assert_array_equal(start[0], start[1])  # the same screens
    np.testing.assert_array_equal(frames[0], frames[1])  # its camera is not the loop's
    gain = final[1] - final[0]
    assert gain.mean() > 0.15, final
    assert (gain > 0).sum() >= 3, final


def test_sh_sensor_of_the_stage_is_refused_in_one_line(tmp_path, capsys):
    """``tiptilt.sensor = "sh"`` reads ``channels`` lenslets across (here the 12 of a matched
    12 x 12 mirror), which must divide the 64-pixel grid: exit status 2 and one line naming the
    key, the value and what is allowed, before anything runs."""
    text = CONFIG.replace("[pupil]", '[tiptilt]\nstage = true\nsensor = "sh"\n\n[pupil]')
    text = text.replace('methods = ["dspgd2-pdi"]', 'methods = ["spgd"]')
    text = text.replace("[aberration]", "[mirror]\nn_actuators = 12\n\n[aberration]")
    config = tmp_path / "sh.toml"
    config.write_text(text)
    assert main(["run", str(config), "-o", str(tmp_path / "out"), "-q", "--no-progress"]) == 2
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == 1, lines
    assert "tiptilt.sensor = 'sh'" in lines[0] and "12 lenslets" in lines[0]
    assert "allowed: [1, 2, 4, 8, 16, 32]" in lines[0] and "'centroid'" in lines[0]
    assert not (tmp_path / "out").exists() or not any((tmp_path / "out").glob("*.nc"))
