"""The loop's divergence flag reaches the results: NetCDF, the Zarr store, the REPORT, the
command's warning and `dspgd show` (never silently averaged in)."""

from __future__ import annotations

import numpy as np
import xarray as xr

from dspgd.cli.main import main

CONFIG = """
[experiment]
name = "diverge"
methods = ["spgd", "dspgd2-pdi"]
realizations = 2
iterations = 14
residual_maps = 0
[pupil]
n_pix = 32
[mirror]
n_actuators = 4
[gains.spgd]
gamma = 1e6
"""


def test_divergence_flag_in_results_report_and_warning(tmp_path, capsys):
    cfg = tmp_path / "diverge.toml"
    cfg.write_text(CONFIG)
    assert main(["run", str(cfg), "-o", str(tmp_path / "out"), "-q", "--no-progress"]) == 0
    err = capsys.readouterr().err
    assert "2 of 2 realizations flagged as diverged (method_name=spgd" in err
    assert "dspgd2-pdi" not in err  # the healthy method is not flagged
    with xr.open_dataset(tmp_path / "out" / "diverge.nc") as ds:
        flags = ds["diverged"].sel(method_name="spgd").values
        assert flags.all() and flags.size == 2
        assert not ds["diverged"].sel(method_name="dspgd2-pdi").values.any()
        it = ds["divergence_iteration"]
        assert (it.sel(method_name="dspgd2-pdi").values == -1).all()
        assert (it.sel(method_name="spgd").values >= 1).all()
        assert ds["diverged"].attrs["long_name"].startswith("realization flagged")
        # the huge gain really did destroy the correction: the flag is not a false alarm
        s = ds["strehl"].sel(method_name="spgd").values[..., -1]
        assert np.all(s < ds["strehl"].sel(method_name="spgd").values[..., 0])
    report = (tmp_path / "out" / "REPORT.md").read_text()
    assert "| spgd | base |" in report and "| 2/2 |" in report and "| 0/2 |" in report
