"""The bench's files (run log, final commands as FITS and .npy, calibration) are written whole
and never through a link planted in the output folder."""

from __future__ import annotations

import numpy as np
import pytest

from dspgd.errors import ConfigError

pytest.importorskip("astropy")


@pytest.fixture
def victim(tmp_path):
    v = tmp_path / "victim"
    v.write_text("precious\n")
    out = tmp_path / "out"
    out.mkdir()
    return v, out


def test_the_run_log_refuses_a_planted_link(victim):
    from dspgd.bench.runlog import RunLog

    v, out = victim
    (out / "run.nc").symlink_to(v)
    with pytest.raises(ConfigError, match="link"):
        RunLog(out / "run.nc", 4, None, {})
    assert v.read_text() == "precious\n"


def test_final_commands_refuse_a_planted_link_and_are_written_whole(victim):
    from astropy.io import fits

    from dspgd.bench.runlog import save_fits

    v, out = victim
    (out / "final.fits").symlink_to(v)
    with pytest.raises(ConfigError, match="link"):
        save_fits(out / "final.fits", np.zeros(4), np.full(4, 0.5), {"method": "spgd"})
    assert v.read_text() == "precious\n"
    save_fits(out / "ok.fits", np.arange(4.0), np.full(4, 0.5), {"method": "spgd"})
    with fits.open(out / "ok.fits") as hdul:
        np.testing.assert_array_equal(hdul[0].data, np.arange(4.0))
        assert hdul["PATTERN"].header["BUNIT"] == "device units"
    assert sorted(p.name for p in out.iterdir()) == ["final.fits", "ok.fits"]  # no temporary


def test_a_calibration_refuses_a_planted_link_and_reloads(victim):
    from dspgd.bench.calibration import Calibration

    v, out = victim
    cal = Calibration("pdi", 4, local_to_command=np.eye(4), metadata={"poke": 0.3})
    (out / "cal.npz").symlink_to(v)
    with pytest.raises(ConfigError, match="link"):
        cal.save(out / "cal.npz")
    assert v.read_text() == "precious\n"
    cal.save(out / "good.npz")
    back = Calibration.load(out / "good.npz")
    np.testing.assert_array_equal(back.local_to_command, np.eye(4))
    assert back.n_actuators == 4 and back.metadata["poke"] == 0.3
