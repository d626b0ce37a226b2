"""Experiment configs: validation (each error names its key), defaults, round trip."""

from __future__ import annotations

import pytest

from dspgd.cli.main import main
from dspgd.config.io import config_to_toml, parse_config
from dspgd.errors import ConfigError
from dspgd.paper.registry import (
    builtin_names,
    builtin_path,
    paper_names,
    select,
    study_names,
)

BASE = """
[experiment]
name = "t"
methods = ["dspgd2-pdi", "dspgd2-sh"]
realizations = 2
iterations = 3
"""


def check(text: str, key: str, rule: str = "") -> str:
    with pytest.raises(ConfigError) as err:
        parse_config(BASE + text if not text.startswith("[experiment]") else text)
    msg = str(err.value)
    assert key in msg, msg
    assert rule in msg, msg
    assert "\n" not in msg
    return msg


@pytest.mark.parametrize(
    ("text", "key", "rule"),
    [
        ("[aberration]\nd_over_r0 = -1.0\n", "aberration.d_over_r0 = -1.0", "must be > 0"),
        ("[mirror]\nn_actuators = 0\n", "mirror.n_actuators = 0", "must be >= 2"),
        ("[mirror]\nn_actuators = 8.5\n", "mirror.n_actuators = 8.5", "must be an integer"),
        ("[mirror]\nactuator = 8\n", "mirror.actuator", "unknown key"),
        ("[mirrors]\nactuators = 8\n", "mirrors", "unknown section"),
        ("[sensor]\nchannels = 7\n", "sensor.channels = 7", "must divide pupil.n_pix = 128"),
        ("[sensor]\nmodel = \"ray\"\n", "sensor.model = 'ray'", "allowed: diffractive, geometric"),
        ("[noise]\nmetric = -0.1\n", "noise.metric = -0.1", "must be >= 0"),
        ("[aberration]\nkind = \"kolmo\"\n", "aberration.kind", "allowed: zernike"),
        ("[aberration]\nfirst_mode = 8\nlast_mode = 5\n", "aberration.last_mode = 5", ">= aber"),
        ("[mirror]\ncoupling = 1.5\n", "mirror.coupling = 1.5", "must be < 1"),
        ("[pupil]\nn_pix = \"128\"\n", "pupil.n_pix = '128'", "must be an integer"),
        ("[mirror]\nn_actuators = 80\n", "mirror.n_actuators = 80", "<= pupil.n_pix / 2 = 64"),
        ("[gains.spgd9]\ngamma = 1.0\n", "gains.spgd9", "unknown method"),
        ("[gains.dspgd2-pdi]\ngama = 1.0\n", "gains.dspgd2-pdi.gama", "allowed: gamma, tau"),
        ("[gains.dspgd2-pdi]\ngamma = -1.0\n", "gains.dspgd2-pdi.gamma = -1.0", "must be > 0"),
        ("[[configuration]]\nlabel = \"a\"\nset = { \"mirror.actuatorz\" = 8 }\n",
         "configuration[0] ('a'): mirror.actuatorz", "unknown key"),
        ("[[configuration]]\nlabel = \"a\"\nset = { \"mirror.n_actuators\" = 0 }\n",
         "configuration[0] ('a'): mirror.n_actuators = 0", "must be >= 2"),
        ("[[configuration]]\nlabel = \"a\"\nset = { \"sensor.channels\" = 6 }\n",
         "configuration[0] ('a'): sensor.channels = 6", "must divide"),
        ("[[configuration]]\nlabel = \"a\"\n[[configuration]]\nlabel = \"a\"\n",
         "configuration[1].label = 'a'", "used by another"),
        ("[[configuration]]\nlabel = \"a\"\nset = { \"experiment.iterations\" = 5 }\n",
         "experiment.iterations = 5", "same for every point"),
        ("[overrides.spgd]\n\"mirror.n_actuators\" = 16\n", "overrides.spgd", "not a method"),
    ],
)  # fmt: skip
def test_errors_name_the_key(text, key, rule):
    check(text, key, rule)


def test_experiment_fields_checked():
    text = '[experiment]\nname = "t"\nmethods = ["spgd", "dspgd9"]\n'
    check(text, "experiment.methods = 'dspgd9'", "allowed: spgd")
    check('[experiment]\nmethods = ["spgd"]\n', "experiment.name", "is required")
    check('[experiment]\nname = "t"\nmethods = ["spgd"]\nrealizations = 0\n',
          "experiment.realizations = 0", "must be >= 1")  # fmt: skip
    check('[experiment]\nname = "t"\nmethods = ["spgd"]\nseed = -3\n', "experiment.seed = -3")
    text = '[experiment]\nname = "t"\nmethods = ["spgd"]\nplot = "residual-maps"\n'
    text += "residual_maps = 0\n"
    check(text, "experiment.residual_maps = 0", "residual-maps")


def test_mismatch_rule_names_the_sensor_key():
    text = '[experiment]\nname = "t"\nmethods = ["m-dspgd1"]\n[mirror]\nn_actuators = 16\n'
    check(text + "[sensor]\nchannels = 6\n", "sensor.channels = 6", "divide")
    check(text, "mirror.n_actuators (matched sensor) = 16", "coarser than the mirror")
    assert parse_config(text + "[sensor]\nchannels = 8\n")["sensor"]["channels"] == 8


def test_invalid_toml_is_one_line():
    with pytest.raises(ConfigError, match="not valid TOML"):
        parse_config("[experiment\nname = 1", "bad.toml")


def test_defaults_filled_and_round_trip():
    cfg = parse_config(BASE)
    assert cfg["mirror"] == {"n_actuators": 8, "coupling": 0.15, "stroke": None}
    assert cfg["pupil"]["n_pix"] == 128 and cfg["aberration"]["kind"] == "zernike"
    assert cfg["configuration"] == [{"label": "base", "set": {}}]
    assert parse_config(config_to_toml(cfg)) == cfg
    for name in builtin_names():
        cfg = parse_config(builtin_path(name).read_text())
        assert parse_config(config_to_toml(cfg)) == cfg, name


def test_nested_and_dotted_sets_agree():
    a = parse_config(BASE + '[[configuration]]\nlabel = "x"\nset = { "noise.metric" = 0.1 }\n')
    b = parse_config(BASE + '[[configuration]]\nlabel = "x"\nset.noise.metric = 0.1\n')
    assert a == b and a["configuration"][0]["set"] == {"noise.metric": 0.1}


def test_builtin_selection():
    assert select("11") == ["fig11a", "fig11b"]
    assert select("fig4") == ["fig4"] and select("4") == ["fig4"] and select("11a") == ["fig11a"]
    assert select("all") == paper_names() and paper_names()[0] == "fig4"
    assert select("scaling") == ["scaling"] and "scaling" not in select("all")
    with pytest.raises(ConfigError, match="figure = '5'"):
        select("5")


def test_cli_rejects_bad_config_before_running(tmp_path, capsys):
    bad = tmp_path / "bad.toml"
    bad.write_text(BASE + "[sensor]\nchannels = 7\n")
    assert main(["run", str(bad), "-o", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("dspgd: error: sensor.channels = 7") and "\n" not in err
    assert not (tmp_path / "out").exists()
    assert main(["run", str(tmp_path / "missing.toml"), "-o", str(tmp_path / "o")]) == 2
    assert main(["paper", "5", "-o", str(tmp_path / "o")]) == 2
    with pytest.raises(SystemExit):
        main(["paper", "4", "-o", str(tmp_path / "o"), "--screens", "0"])


def test_cli_list_and_config(capsys):
    assert main(["list"]) == 0
    lines = capsys.readouterr().out.strip().splitlines()
    assert len(lines) == len(builtin_names()) + len(study_names()) and lines[0].startswith("fig4")
    assert lines[-1].startswith("scaling")  # the studies beyond the paper come last
    assert main(["config", "fig9"]) == 0
    assert 'name = "fig9"' in capsys.readouterr().out
    assert main(["config", "scaling"]) == 0
    assert "[scaling.mirror]" in capsys.readouterr().out


def test_docs_list_every_key():
    from pathlib import Path

    from dspgd.config.schema import schema_markdown

    doc = (Path(__file__).parent.parent / "docs" / "experiments.md").read_text()
    start, end = doc.index("<!-- schema:start -->\n"), doc.index("\n<!-- schema:end -->")
    assert doc[start + len("<!-- schema:start -->\n") : end] == schema_markdown()
