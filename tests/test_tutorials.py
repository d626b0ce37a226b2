"""Every tutorial in docs/tutorials/ runs as a script (a real subprocess, as a user runs it),
and each is a notebook (jupytext percent format) that mkdocs-jupyter executes into a page with
its text, code, printed output and figures (the built pages: tests/test_docs.py)."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
TUTORIALS = sorted((ROOT / "docs" / "tutorials").glob("*.py"))
#: the ones that run a paper experiment or a Dask cluster (> 10 s on 2 cores)
SLOW = {"paper_figure", "dask_sweep", "gym_policy"}
NEEDS = {
    "hcipy_users": ("hcipy",),
    "dask_sweep": ("distributed", "zarr"),
    "gym_policy": ("gymnasium", "cma", "microscope", "Pyro4"),
}


def test_the_six_tutorials_are_there():
    assert {p.stem for p in TUTORIALS} == {
        "first_loop", "hcipy_users", "paper_figure", "dask_sweep", "tune_gains", "gym_policy",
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
def test_tutorial_is_a_notebook_with_a_title(script):
    jupytext = pytest.importorskip("jupytext")
    nb = jupytext.read(script)
    kinds = [c.cell_type for c in nb.cells]
    assert kinds.count("markdown") >= 1 and kinds.count("code") >= 1
    title = next(c for c in nb.cells if c.cell_type == "markdown")
    assert title.source.lstrip().startswith("# ")  # the page's title is its first text cell
    # the site lists it under its own file name (mkdocs-jupyter renders the script itself)
    nav = (ROOT / "mkdocs.yml").read_text()
    assert f"tutorials/{script.name}" in nav
