"""The distribution: ``python -m build`` makes an sdist and a wheel that ``twine check``
passes (the long description renders), with the configs and type marker inside and the
documentation's address in the metadata. CI also installs the wheel into a fresh venv and runs
the main job (``.ci/run``)."""

from __future__ import annotations

import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.slow  # builds both (about 20 s)
def test_build_gives_an_sdist_and_a_wheel_that_twine_accepts(tmp_path):
    pytest.importorskip("build")
    if shutil.which("twine") is None and not _has_module("twine"):
        pytest.skip("twine is not installed")
    src = tmp_path / "src"  # a clean copy: no build folders or caches of the checkout
    skip = (".git", ".venv*", "build", "dist", "site", "*.egg-info", "__pycache__", "results")
    shutil.copytree(ROOT, src, ignore=shutil.ignore_patterns(*skip))
    dist = tmp_path / "dist"
    done = subprocess.run([sys.executable, "-m", "build", "-o", str(dist), str(src)],
                          capture_output=True, text=True, timeout=600)  # fmt: skip
    assert done.returncode == 0, done.stderr[-3000:]
    wheels, sdists = sorted(dist.glob("*.whl")), sorted(dist.glob("*.tar.gz"))
    assert len(wheels) == 1 and len(sdists) == 1
    check = subprocess.run([sys.executable, "-m", "twine", "check", "--strict", *wheels,
                            *sdists], capture_output=True, text=True, timeout=120)  # fmt: skip
    assert check.returncode == 0, check.stdout + check.stderr
    names = zipfile.ZipFile(wheels[0]).namelist()
    assert "dspgd/configs/fig11b.toml" in names and "dspgd/py.typed" in names
    assert any(n.startswith("dspgd/configs/studies/") for n in names)
    assert not any(n.startswith("tests/") for n in names)
    meta = next(n for n in names if n.endswith(".dist-info/METADATA"))
    text = zipfile.ZipFile(wheels[0]).read(meta).decode()
    assert "Project-URL: Documentation, https://" in text
    assert "Description-Content-Type: text/markdown" in text


def _has_module(name: str) -> bool:
    import importlib.util

    return importlib.util.find_spec(name) is not None
