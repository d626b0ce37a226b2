"""``dspgd methods``: every registered method with its reference, sensors and gains, plug-ins
of the ``dspgd.methods`` entry-point group included."""

from __future__ import annotations

import subprocess
import sys

from test_registry import _plugin_env

from dspgd.cli.main import main
from dspgd.methods import get_method, method_names


def test_every_method_is_listed_with_its_gains(capsys):
    assert main(["methods"]) == 0
    out = capsys.readouterr().out
    heads = [line.split()[0] for line in out.splitlines() if not line.startswith(" ")]
    assert heads == list(method_names())
    spec = get_method("dspgd2-pdi")
    block = out.split("dspgd2-pdi  ")[1].split("\n\n")[0]
    assert spec.reference in block and "point-diffraction interferometer" in block
    for g in spec.gains:
        assert f"gain {g.name} = {g.default:g}" in block
    assert "gain tau = 0.1 rad" in out  # units where the spec gives them


def test_one_method_and_an_unknown_one(capsys):
    assert main(["methods", "spgd"]) == 0
    out = capsys.readouterr().out
    assert out.startswith("spgd  SPGD") and "far-field detector only" in out
    assert main(["methods", "no-such"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "'no-such'" in err[0] and "spgd" in err[0]


def test_a_plugin_method_is_listed(tmp_path):
    cmd = [sys.executable, "-c", "import sys; from dspgd.cli.main import main; sys.exit(main())",
           "methods"]  # fmt: skip
    done = subprocess.run(cmd, env=_plugin_env(tmp_path), capture_output=True, text=True,
                          timeout=120)  # fmt: skip
    assert done.returncode == 0, done.stderr
    assert any(line.startswith("toy-spgd ") for line in done.stdout.splitlines())
