"""The method registry: one spec per paper method, gains checked up front, and a third-party
method (tests/plugins/toy_method.py) registered through a real ``dspgd.methods`` entry point
and run by ``dspgd run`` in a subprocess."""

from __future__ import annotations

import inspect
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import xarray as xr

from dspgd.config.io import parse_config
from dspgd.control import WFC
from dspgd.errors import ConfigError
from dspgd.methods import DEFAULT_GAINS, METHODS, get_method, method_names

ROOT = Path(__file__).parents[1]
PAPER = ("spgd", "sspgd", "dspgd1", "dspgd2-pdi", "dspgd2-sh", "dspgd3", "dspgd4",
         "m-dspgd1", "m-dspgd2", "wfc")  # fmt: skip
BASE = '[experiment]\nname = "t"\nmethods = ["wfc", "spgd"]\nrealizations = 2\niterations = 3\n'


def test_every_paper_method_has_one_spec():
    assert tuple(METHODS)[: len(PAPER)] == PAPER
    for name in PAPER:
        spec = get_method(name)
        assert spec.name == name and spec.label and "§" in spec.reference
        assert DEFAULT_GAINS[name] == {g.name: g.default for g in spec.gains}
    assert get_method("dspgd2-pdi").label == "DSPGD2-PDI"
    with pytest.raises(ValueError, match="method='dspgd9': must be one of 'spgd'"):
        get_method("dspgd9")


def test_wfc_rcond_has_one_default():
    # one default: the spec reads WFC's own (the two places once said 1e-3 and 1e-2)
    assert get_method("wfc").gain("rcond").default == 1e-3
    assert inspect.signature(WFC).parameters["rcond"].default == 1e-3


@pytest.mark.parametrize(
    ("table", "key", "rule"),
    [
        ("[gains.wfc]\ngain = 2.5\n", "gains.wfc.gain = 2.5", "must be < 2"),
        ("[gains.spgd]\ngamma = 1e30\n", "gains.spgd.gamma = 1e+30", "must be <= 1e+06"),
        ("[gains.spgd]\ntau = 4.0\n", "gains.spgd.tau = 4.0", "must be <= 3.14159"),
        ("[gains.wfc]\nrcond = 1.0\n", "gains.wfc.rcond = 1.0", "must be < 1"),
        ("[gains.wfc]\nleak = 1.0\n", "gains.wfc.leak = 1.0", "must be < 1"),
        ("[gains.wfc]\nmin_mode_gain = -0.1\n", "gains.wfc.min_mode_gain = -0.1", "must be >= 0"),
        ("[[configuration]]\nlabel = \"a\"\nset = { \"gains.wfc.gain\" = 3.0 }\n",
         "configuration[0] ('a'): gains.wfc.gain = 3.0", "must be < 2"),
    ],
)  # fmt: skip
def test_gains_are_refused_before_anything_runs(table, key, rule):
    with pytest.raises(ConfigError) as err:
        parse_config(BASE + table)
    msg = str(err.value)
    assert msg.startswith(key) and rule in msg and "\n" not in msg, msg


def test_spec_rules_and_sensors_come_from_the_spec():
    from dspgd.methods import System, violations

    system = System().with_(n_actuators=16, channels=8)
    assert get_method("m-dspgd1").sensors(system) == ("pdi",)
    assert get_method("m-dspgd1").sensors(system.with_(mismatch="sh")) == ("sh",)
    assert violations("m-dspgd1", system) == []
    bad = violations("m-dspgd2", System().with_(channels=8))
    assert [v.key for v in bad] == ["sensor.channels"] and "coarser" in bad[0].rule


def _plugin_env(tmp_path: Path) -> dict:
    """A real installed distribution: ``*.dist-info`` with an entry point, on PYTHONPATH."""
    dist = tmp_path / "site" / "toy_dspgd_plugin-0.1.dist-info"
    dist.mkdir(parents=True)
    (dist / "METADATA").write_text("Metadata-Version: 2.1\nName: toy-dspgd-plugin\nVersion: 0.1\n")
    (dist / "entry_points.txt").write_text("[dspgd.methods]\ntoy-spgd = toy_method:SPEC\n")
    paths = [str(ROOT / "src"), str(ROOT / "tests" / "plugins"), str(tmp_path / "site")]
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join(paths + [env.get("PYTHONPATH", "")])
    return env


@pytest.mark.slow  # two CLI runs in subprocesses (about 20 s)
def test_third_party_method_runs_through_dspgd_run(tmp_path):
    assert "toy-spgd" not in method_names()  # not installed in this process
    config = tmp_path / "toy.toml"
    config.write_text(
        '[experiment]\nname = "toy"\nmethods = ["toy-spgd", "spgd"]\nrealizations = 2\n'
        "iterations = 4\nseed = 3\n[pupil]\nn_pix = 32\n[mirror]\nn_actuators = 4\n"
        "[gains.toy-spgd]\ngamma = 32.0\n"
    )
    out = tmp_path / "out"
    cmd = [sys.executable, "-c", "import sys; from dspgd.cli.main import main; sys.exit(main())",
           "run", str(config), "-o", str(out), "-q", "--no-progress"]  # fmt: skip
    env = _plugin_env(tmp_path)
    done = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    with xr.open_dataset(out / "toy.nc") as ds:
        assert list(ds["method_name"].values) == ["toy-spgd", "spgd"]
        toy = ds.sel(method_name="toy-spgd")
        assert np.all(np.isfinite(toy.strehl.values))
        # one-sided SPGD: two frames per iteration (J(u + du) and J(u)), as the spec says
        assert np.all(np.diff(ds.frames.sel(method_name="toy-spgd").values, axis=-1) == 2)
    # a bad gain of the plug-in is refused by its own GainSpec, in one line, exit 2
    config.write_text(config.read_text().replace("gamma = 32.0", "gamma = -1.0"))
    done = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=300)
    assert done.returncode == 2
    assert done.stderr.strip().endswith("gains.toy-spgd.gamma = -1.0: must be > 0")
