"""The API reference lists every dspgd name a tutorial uses (imported, or reached as an
attribute of ``dspgd`` or of an imported dspgd module), under the module that defines it."""

from __future__ import annotations

import ast
import importlib
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
API = (ROOT / "docs" / "api.md").read_text()
TUTORIALS = sorted((ROOT / "docs" / "tutorials").glob("*.py"))


def names_used(path: Path) -> set[str]:
    """Dotted names of the dspgd objects a script uses (``dspgd.gym.MethodPolicy``, ...)."""
    tree = ast.parse(path.read_text())
    aliases: dict[str, str] = {}
    used: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for a in node.names:
                if a.name.startswith("dspgd"):
                    aliases[a.asname or a.name] = a.name
        elif isinstance(node, ast.ImportFrom) and (node.module or "").startswith("dspgd"):
            for a in node.names:
                used.add(f"{node.module}.{a.name}")
    for node in ast.walk(tree):
        if isinstance(node, ast.Attribute):
            base = node.value
            parts = [node.attr]
            while isinstance(base, ast.Attribute):
                parts.insert(0, base.attr)
                base = base.value
            if isinstance(base, ast.Name) and base.id in aliases:
                used.add(".".join([aliases[base.id], *parts[:1]]))
    return used


def places(dotted: str) -> set[str] | None:
    """The dotted paths under which the API page may list a dspgd function or class (where
    it is used from, where it is defined, and for a top-level name the module ``dspgd``
    takes it from); None for a module or a constant."""
    import dspgd

    module, _, name = dotted.rpartition(".")
    try:
        obj = getattr(importlib.import_module(module), name)
    except (ImportError, AttributeError):
        return None
    if not (isinstance(obj, type) or callable(obj)) or isinstance(obj, type(importlib)):
        return None
    out = {dotted, f"{obj.__module__}.{name}"}
    if module == "dspgd" and name in dspgd._API:
        out.add(f"{dspgd._API[name]}.{name}")
    return out


@pytest.mark.parametrize("script", TUTORIALS, ids=lambda p: p.stem)
def test_the_api_page_lists_every_name_a_tutorial_uses(script):
    missing = []
    for dotted in sorted(names_used(script)):
        paths = places(dotted)
        if paths is None:
            continue
        modules = {p.rpartition(".")[0] for p in paths}
        if not any(f"::: {p}\n" in API + "\n" for p in paths | modules):
            missing.append(dotted)
    assert not missing, f"{script.name} uses names the API page does not list: {missing}"


def test_the_walker_sees_imports_and_attributes(tmp_path):
    script = tmp_path / "t.py"
    script.write_text(
        "import dspgd\nimport dspgd.gym as dg\nfrom dspgd.control import SPGD\n"
        "dspgd.run_loop\ndg.MethodPolicy\n"
    )
    assert names_used(script) == {"dspgd.run_loop", "dspgd.gym.MethodPolicy",
                                  "dspgd.control.SPGD"}  # fmt: skip
    assert "dspgd.control.spgd.SPGD" in places("dspgd.control.SPGD")
    assert places("dspgd.gym") is None
