"""The documentation site builds with warnings as errors (mkdocs --strict: broken links and
docstrings that do not parse fail), and holds the tutorials and the API reference."""

from __future__ import annotations

import re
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
    for script in sorted((ROOT / "docs" / "tutorials").glob("*.py")):
        html = (site / "tutorials" / script.stem / "index.html").read_text()
        assert "highlight" in html, script.stem  # the code
        # every tutorial page shows what its cells printed (mkdocs-jupyter ran them)
        assert html.count("jp-OutputArea-output") >= 2, script.stem
    figure = (site / "tutorials" / "first_loop" / "index.html").read_text()
    assert "data:image/png;base64" in figure  # and the figures they drew
    api = (site / "api" / "index.html").read_text()
    for name in (
        "Pupil",
        "ZernikeBasis",
        "DeformableMirror",
        "FarField",
        "run_loop",
        "phase_to_opd",
        "load_config",
        "run_experiment",
        "run_sweep",
        "open_results",
        "plot_experiment",
        "ConfigError",
    ):
        assert name in api
    # the docstrings' Sphinx roles render as code, not as ":class:<code>...</code>"
    assert re.search(r":(class|meth|func|mod|attr|data|exc):<code>", api) is None
    assert "<code>Regions</code>" in api and "<code>~dspgd." not in api
    assert (site / "experiments" / "index.html").exists()  # the existing pages are pages


def test_readme_links_the_site_and_shows_the_build_command():
    readme = (ROOT / "README.md").read_text()
    assert "mkdocs build --strict" in readme
    for page in ("docs/tutorials/first_loop.py", "docs/api.md", "docs/index.md"):
        assert page in readme and (ROOT / page).exists()


# --- numpydoc: every documented parameter carries a type -------------------------------------

_TYPED_SECTIONS = ("Parameters", "Other Parameters", "Attributes")


def _public_docstrings():
    """Yield ``(qualified name, docstring)`` of every public function, class, method and
    property defined in the ``dspgd`` sources (private modules and names, starting with ``_``,
    skipped). Read with :mod:`ast`, so no module is imported: optional extras need not be
    installed, and the walk costs no import time."""
    import ast

    src = ROOT / "src" / "dspgd"
    for path in sorted(src.rglob("*.py")):
        parts = path.relative_to(src).with_suffix("").parts
        if any(part.startswith("_") for part in parts):
            continue
        module = ".".join(("dspgd", *parts))
        tree = ast.parse(path.read_text(encoding="utf-8"))
        for node in tree.body:
            if not isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef | ast.ClassDef):
                continue
            if node.name.startswith("_"):
                continue
            yield f"{module}.{node.name}", ast.get_docstring(node)
            if isinstance(node, ast.ClassDef):
                for member in node.body:
                    if isinstance(member, ast.FunctionDef | ast.AsyncFunctionDef):
                        if not member.name.startswith("_"):
                            name = f"{module}.{node.name}.{member.name}"
                            yield name, ast.get_docstring(member)


def test_numpydoc_parameters_have_types():
    """numpydoc's own parser reads every public docstring; a Parameters, Other Parameters or
    Attributes entry written ``name:`` (or a prose line that fell into the section) has no type,
    and the API reference would render none. A Returns entry ``name:`` (the type missing) is
    caught too."""
    import warnings

    from numpydoc.docscrape import NumpyDocString

    missing = []
    checked = 0
    for qualname, doc in _public_docstrings():
        if not doc:
            continue
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # unknown prose section titles are not our concern
            parsed = NumpyDocString(doc)
        checked += 1
        for section in _TYPED_SECTIONS:
            for entry in parsed[section]:
                if not entry.type.strip() or entry.name.rstrip().endswith(":"):
                    missing.append(f"{qualname}: {section} {entry.name!r}")
        for section in ("Returns", "Yields"):
            for entry in parsed[section]:
                if entry.type.rstrip().endswith(":"):
                    missing.append(f"{qualname}: {section} {entry.type!r} has no type")
    assert checked > 300  # the walk found the package
    assert not missing, "numpydoc entries without ' : type':\n" + "\n".join(missing)


def test_numpydoc_check_catches_an_untyped_parameter():
    """The check above can fail: the same parser finds the type of ``a : int`` and none for the
    old ``b:`` form."""
    from numpydoc.docscrape import NumpyDocString

    params = NumpyDocString("Summary.\n\nParameters\n----------\na : int\n    A.\nb:\n    B.\n")
    types = {p.name: p.type for p in params["Parameters"]}
    assert types == {"a": "int", "b:": ""}
