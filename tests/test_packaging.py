"""Packaging: LICENSE and CITATION.cff agree with pyproject and the package, the optional
dependencies are extras, and a command whose extra is missing says in one line what to
install."""

from __future__ import annotations

import importlib.util
import sys
import types
from pathlib import Path

import pytest

import dspgd
from dspgd._compat import missing_extra, tomllib
from dspgd.cli.main import main

ROOT = Path(__file__).resolve().parents[1]
PYPROJECT = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]


def test_license_and_citation_match_the_package():
    assert "BSD 3-Clause License" in (ROOT / "LICENSE").read_text()
    assert PYPROJECT["license"] == "BSD-3-Clause" and PYPROJECT["license-files"] == ["LICENSE"]
    yaml = pytest.importorskip("yaml")
    cff = yaml.safe_load((ROOT / "CITATION.cff").read_text())
    assert cff["cff-version"] == "1.2.0" and cff["license"] == "BSD-3-Clause"
    assert cff["version"] == dspgd.__version__
    paper = cff["preferred-citation"]
    assert paper["title"] == (
        "Stochastic parallel gradient descent optimization based on decoupling of the "
        "software and hardware"
    )
    assert [a["family-names"] for a in paper["authors"]] == ["Fu", "Pott", "Shen", "Rao", "Li"]
    assert (ROOT / "src" / "dspgd" / "py.typed").exists()
    assert "## [Unreleased]" in (ROOT / "CHANGELOG.md").read_text()


def test_dask_and_zarr_are_an_extra_that_test_installs():
    deps = " ".join(PYPROJECT["dependencies"])
    assert "dask" not in deps and "zarr" not in deps
    extras = PYPROJECT["optional-dependencies"]
    assert any(d.startswith("dask[distributed]") for d in extras["sweep"])
    assert any(d.startswith("zarr") for d in extras["sweep"])
    assert any("sweep" in d and "docs" in d and "fits" in d for d in extras["test"])
    assert PYPROJECT["requires-python"] == ">=3.10"
    assert any("tomli" in d and "3.11" in d for d in PYPROJECT["dependencies"])


def test_missing_extra_is_one_line_naming_the_install(monkeypatch, capsys, tmp_path):
    real = importlib.util.find_spec

    def find_spec(name, *args):
        return None if name in ("zarr", "dask") else real(name, *args)

    monkeypatch.setattr(importlib.util, "find_spec", find_spec)
    assert missing_extra("run") is None
    line = missing_extra("sweep")
    # below Python 3.11 no install helps: zarr 3 needs 3.11 (the [sweep] extra has no zarr)
    hint = "Python >= 3.11" if sys.version_info < (3, 11) else "pip install 'dspgd[sweep]'"
    if sys.version_info < (3, 11):
        assert line.startswith("dspgd sweep needs zarr >= 3, which needs Python >= 3.11")
    else:
        assert line.startswith("dspgd sweep needs dask, zarr: pip install 'dspgd[sweep]'")
    cfg = tmp_path / "s.toml"
    cfg.write_text("[experiment]\nname = 'x'\n")
    assert main(["sweep", str(cfg), "-o", str(tmp_path / "s.zarr")]) == 1
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and hint in err
    assert not (tmp_path / "s.zarr").exists()  # nothing ran


def test_missing_zarr_below_python_3_11_says_which_python(monkeypatch):
    import collections

    import dspgd._compat as compat

    real = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec",
                        lambda name, *a: None if name == "zarr" else real(name, *a))  # fmt: skip
    version = collections.namedtuple("version", "major minor micro releaselevel serial")
    monkeypatch.setattr(
        compat, "sys", types.SimpleNamespace(version_info=version(3, 10, 13, "final", 0))
    )
    line = missing_extra("sweep")
    assert line == (
        "dspgd sweep needs zarr >= 3, which needs Python >= 3.11 (this is 3.10): run sweeps "
        "with Python 3.11 or newer"
    )
