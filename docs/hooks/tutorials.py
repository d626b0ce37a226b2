"""MkDocs hook: each tutorial script ``docs/tutorials/NAME.py`` (jupytext percent format)
becomes the page ``tutorials/NAME.md``: ``# %% [markdown]`` cells become text, ``# %%`` cells
become Python code blocks. The scripts themselves are executed by ``tests/test_tutorials.py``.
"""

from __future__ import annotations

from pathlib import Path


def percent_to_markdown(source: str, name: str) -> str:
    """Markdown of a percent-format script: text cells unwrapped, code cells fenced."""
    cells: list[tuple[str, list[str]]] = []
    kind, lines = "code", []
    for line in source.splitlines():
        if line.startswith("# %%"):
            cells.append((kind, lines))
            kind = "markdown" if "[markdown]" in line else "code"
            lines = []
        else:
            lines.append(line)
    cells.append((kind, lines))
    out = []
    for kind, lines in cells:
        while lines and not lines[0].strip():
            lines = lines[1:]
        while lines and not lines[-1].strip():
            lines = lines[:-1]
        if not lines:
            continue
        if kind == "markdown":
            out.append("\n".join(ln[2:] if ln.startswith("# ") else ln.lstrip("#") for ln in lines))
        elif lines[0].startswith('"""'):  # the module docstring: the script's own header
            continue
        else:
            out.append("```python\n" + "\n".join(lines) + "\n```")
    out.append(
        f"The script: `docs/tutorials/{name}.py` (run it with `python docs/tutorials/{name}.py`; "
        "the tests run it too)."
    )
    return "\n\n".join(out) + "\n"


def on_files(files, config):
    """Add the generated tutorial pages to the site's files."""
    from mkdocs.structure.files import File

    for script in sorted(Path(config["docs_dir"], "tutorials").glob("*.py")):
        page = percent_to_markdown(script.read_text(), script.stem)
        files.append(File.generated(config, f"tutorials/{script.stem}.md", content=page))
    return files
