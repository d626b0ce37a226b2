"""The command line: run a config, help texts, interruption."""

from __future__ import annotations

import pytest

import dspgd.study.experiment as runner
from dspgd.cli.main import build_parser, main
from dspgd.study.netcdf_store import open_results

CONFIG = """
[experiment]
name = "mini"
methods = ["dspgd2-pdi"]
realizations = 2
iterations = 3
[pupil]
n_pix = 64
"""


def test_run_config_writes_results(tmp_path, capsys):
    cfg = tmp_path / "mini.toml"
    cfg.write_text(CONFIG)
    out = tmp_path / "out"
    assert main(["run", str(cfg), "-o", str(out), "--seed", "5", "--no-progress"]) == 0
    log = capsys.readouterr().out
    assert "mini: dspgd2-pdi [base] Strehl" in log and "REPORT.md" in log
    ds = open_results(out / "mini.nc")
    assert ds.attrs["seed"] == 5 and ds.sizes["realization"] == 2 and ds.sizes["x"] == 64
    assert (out / "mini.png").exists() and (out / "REPORT.md").exists()
    assert main(["run", str(cfg), "-o", str(out), "--seed", "5", "-q"]) == 0
    assert capsys.readouterr().out == ""


def test_interrupt_keeps_parts_and_says_so(tmp_path, capsys, monkeypatch):
    cfg = tmp_path / "mini.toml"
    cfg.write_text(CONFIG)

    def interrupted(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(runner, "run_point", interrupted)
    assert main(["run", str(cfg), "-o", str(tmp_path / "o"), "-q"]) == 130
    err = capsys.readouterr().err
    assert "interrupted" in err and "mini.parts" in err and "resume" in err


@pytest.mark.parametrize("command", ["run", "paper", "list", "config"])
def test_help_for_every_command(command, capsys):
    with pytest.raises(SystemExit) as e:
        main([command, "--help"])
    assert e.value.code == 0
    text = capsys.readouterr().out
    assert "usage: dspgd" in text
    if command in ("run", "paper"):
        for option in ("--outdir", "--screens", "--iterations", "--seed"):
            assert option in text


def test_parser_lists_commands():
    text = build_parser().format_help()
    for command in ("run", "paper", "list", "config"):
        assert command in text
    assert "radians" in text


def test_every_subcommand_module_has_the_one_interface():
    # a new subcommand is a module with add_parser(subparsers) and command(args), listed in
    # COMMANDS (the design page says so): the parser offers exactly those subcommands
    import importlib

    cli_main = importlib.import_module("dspgd.cli.main")  # the module (dspgd.cli.main is main())

    for name, module in cli_main.COMMANDS.items():
        assert callable(getattr(module, "add_parser", None)), name
        assert callable(getattr(module, "command", None)), name
    sub = next(a for a in cli_main.build_parser()._actions if a.dest == "command")
    assert set(sub.choices) == set(cli_main.COMMANDS)
