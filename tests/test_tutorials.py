"""Every tutorial in docs/tutorials/ runs as a script (a real subprocess, as a user runs it),
and each becomes a documentation page with its text and code."""

from __future__ import annotations

import importlib.util
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
TUTORIALS = sorted((ROOT / "docs" / "tutorials").glob("*.py"))
#: the ones that run a paper experiment or a Dask cluster (> 10 s on 2 cores)
SLOW = {"paper_figure", "dask_sweep"}
NEEDS = {"hcipy_users": ("hcipy",), "dask_sweep": ("distributed", "zarr")}


def _load_hook():
    spec = importlib.util.spec_from_file_location(
        "tutorials_hook", ROOT / "docs/hooks/tutorials.py"
    )
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_the_five_tutorials_are_there():
    assert {p.stem for p in TUTORIALS} == {
        "first_loop", "hcipy_users", "paper_figure", "dask_sweep", "tune_gains",
    }  # fmt: skip


@pytest.mark.parametrize(
    "script",
    [
        pytest.param(p, id=p.stem, marks=[pytest.mark.slow] if p.stem in SLOW else [])
        for p in TUTORIALS
    ],
)
def test_tutorial_runs(script, tmp_path):
    for module in NEEDS.get(script.stem, ()):
        pytest.importorskip(module)
    env = {
        **os.environ,
        "PYTHONPATH": os.pathsep.join([str(ROOT / "src"), os.environ.get("PYTHONPATH", "")]),
        "MPLBACKEND": "Agg",
        "TMPDIR": str(tmp_path),  # everything the tutorial writes stays in the test's folder
    }
    proc = subprocess.run(
        [sys.executable, str(script)], cwd=tmp_path, env=env, capture_output=True, text=True,
        timeout=600,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert proc.stdout.strip()  # it shows its results


@pytest.mark.parametrize("script", TUTORIALS, ids=lambda p: p.stem)
def test_tutorial_becomes_a_page(script):
    page = _load_hook().percent_to_markdown(script.read_text(), script.stem)
    assert page.lstrip().startswith("# ")  # the title is the first text cell
    assert "```python" in page and '"""Tutorial' not in page
    assert "# %%" not in page
