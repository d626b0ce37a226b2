"""The documentation site builds with warnings as errors (mkdocs --strict: broken links and
docstrings that do not parse fail), and holds the tutorials and the API reference."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.slow
def test_docs_build_strict(tmp_path):
    for module in ("mkdocs", "material", "mkdocstrings_handlers.python"):
        pytest.importorskip(module)
    site = tmp_path / "site"
    proc = subprocess.run(
        [sys.executable, "-m", "mkdocs", "build", "--strict", "-d", str(site)],
        cwd=ROOT, capture_output=True, text=True, timeout=600,
        env={"NO_MKDOCS_2_WARNING": "1", "PATH": "/usr/bin:/bin", "HOME": str(tmp_path)},
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr[-3000:]
    for name in ("first_loop", "hcipy_users", "paper_figure", "dask_sweep", "tune_gains"):
        html = (site / "tutorials" / name / "index.html").read_text()
        assert "language-python" in html or "highlight" in html
    api = (site / "api" / "index.html").read_text()
    for name in (
        "Pupil",
        "ZernikeBasis",
        "DeformableMirror",
        "FarField",
        "run_loop",
        "phase_to_opd",
    ):
        assert name in api
    assert (site / "experiments" / "index.html").exists()  # the existing pages are pages


def test_readme_links_the_site_and_shows_the_build_command():
    readme = (ROOT / "README.md").read_text()
    assert "mkdocs build --strict" in readme
    for page in ("docs/tutorials/first_loop.py", "docs/api.md", "docs/index.md"):
        assert page in readme and (ROOT / page).exists()
