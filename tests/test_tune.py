"""``dspgd tune``: each method's gain tuned on held-out screens (never the run's), scored by
the metric the controller sees, and written into a new config as ``[gains.<method>]``."""

from __future__ import annotations

import numpy as np
import pytest

from dspgd._compat import tomllib
from dspgd.cli.main import main
from dspgd.config.build import aberration_from, system_from
from dspgd.config.io import load_config
from dspgd.config.points import experiment_points
from dspgd.control import tune_gains
from dspgd.methods import build, build_controller
from dspgd.study.tune import SEED_OFFSET, tune_config

TINY = """[experiment]
name = "tiny"
methods = ["spgd", "dspgd2-pdi"]
realizations = 3
iterations = 12
seed = 3
[pupil]
n_pix = 32
[mirror]
n_actuators = 4
"""


@pytest.fixture
def tiny(tmp_path):
    path = tmp_path / "tiny.toml"
    path.write_text(TINY)
    return path


def test_the_tuned_gain_is_the_best_seen_metric_on_held_out_screens(tiny):
    resolved = load_config(tiny)
    tuned = {t.method: t for t in tune_config(resolved, factors=(0.5, 1.0, 2.0), realizations=2)}
    # an independent computation: tune_gains on the screens of seed + SEED_OFFSET
    pt = next(p for p in experiment_points(resolved) if p.method == "spgd")
    cfg = dict(pt.config, experiment=dict(pt.config["experiment"], seed=3 + SEED_OFFSET))
    system = system_from(cfg)
    plant = build("spgd", aberration_from(cfg, system, range(2)), system, seed=3 + SEED_OFFSET,
                  realizations=range(2))[0]  # fmt: skip
    res = tune_gains(lambda: plant,
                     lambda g, t: build_controller("spgd", plant, system, gamma=g, tau=t),
                     [32.0, 64.0, 128.0], [0.1], 12, seed=3 + SEED_OFFSET,
                     score="mean")  # fmt: skip
    spgd = tuned["spgd"]
    assert spgd.gain == "gamma" and spgd.values == (32.0, 64.0, 128.0)
    assert spgd.value == res.gamma
    np.testing.assert_allclose([s for s in spgd.scores], res.scores[:, 0], rtol=0, atol=0)
    # the best is at least as good as the default (which is on the grid)
    assert max(spgd.scores) >= spgd.scores[spgd.values.index(64.0)]
    # held out: the run's own screens (seed 3) give other scores
    plant_run = build("spgd", aberration_from(pt.config, system, range(2)), system, seed=3,
                      realizations=range(2))[0]  # fmt: skip
    run = tune_gains(lambda: plant_run,
                     lambda g, t: build_controller("spgd", plant_run, system, gamma=g, tau=t),
                     [32.0, 64.0, 128.0], [0.1], 12, seed=3, score="mean")  # fmt: skip
    assert not np.array_equal(run.scores[:, 0], res.scores[:, 0])


def test_dspgd_tune_writes_a_new_config_that_loads(tiny, tmp_path, capsys):
    out = tmp_path / "tuned.toml"
    assert main(["tune", str(tiny), "-o", str(out), "--screens", "2", "--factors", "0.5", "1",
                 "2", "--no-progress", "-q"]) == 0  # fmt: skip
    last = capsys.readouterr().out.strip().splitlines()[-1]
    assert last.startswith("dspgd tune: 2 methods tuned on 2 held-out screens") and str(out) in last
    raw = tomllib.loads(out.read_text())
    assert set(raw["gains"]) == {"spgd", "dspgd2-pdi"}
    resolved = load_config(out)  # a valid config, with the tuned gains in force
    assert resolved["gains"]["spgd"]["gamma"] == raw["gains"]["spgd"]["gamma"]
    assert raw["experiment"] == tomllib.loads(TINY)["experiment"]  # the rest is unchanged
    # -o exists: refused without --force, in one line, before any work
    assert main(["tune", str(tiny), "-o", str(out), "--no-progress", "-q"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "exists" in err[0]


@pytest.mark.parametrize("extra", [["--factors", "0"], ["--factors", "nan"], ["--screens", "0"]])
def test_bad_options_stop_the_parser(tiny, tmp_path, extra, capsys):
    with pytest.raises(SystemExit) as exc:
        main(["tune", str(tiny), "-o", str(tmp_path / "t.toml"), *extra])
    assert exc.value.code == 2 and extra[1] in capsys.readouterr().err


def test_a_tuned_config_must_be_toml(tiny, tmp_path, capsys):
    assert main(["tune", str(tiny), "-o", str(tmp_path / "t.txt")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and ".toml" in err[0]
