"""The shipped text speaks about the package only.

The README, the documentation pages, the changelog, the citation file, the results' READMEs,
every docstring and string literal under ``src/dspgd``, the built-in configs and the help of
every command-line subcommand must not narrate how the package was built: no work rounds, no
issue numbers (``#12``, ``issue 12``), no sessions, no "machine of the day", no commit hashes,
no scripts in a temporary folder. Each check greps for the patterns below and reports every
offence as ``file:line: text``.
"""

from __future__ import annotations

import argparse
import ast
import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SRC = ROOT / "src" / "dspgd"

_ORDINALS = r"(first|second|third|fourth|fifth|sixth|seventh|eighth|ninth|tenth|\d+(st|nd|rd|th))"

#: (name, pattern) of what narrates the work instead of describing the package
PATTERNS: list[tuple[str, re.Pattern[str]]] = [
    ("issue number", re.compile(r"(?<![\w&])#\d{1,4}(?![\w-])")),
    ("issue number", re.compile(r"\b(issues?|PR|pull request|tickets?)\s*#?\d+", re.I)),
    ("the issue", re.compile(r"\bthe issue('s)?\b|\bissues?'s\b", re.I)),
    ("session", re.compile(r"\bsessions?\b", re.I)),
    ("work round", re.compile(rf"\b{_ORDINALS}(\s+(to|and)\s+{_ORDINALS})?\s+rounds?\b", re.I)),
    (
        "work round",
        re.compile(r"\b(this|that|next|previous|earlier|later|work(ing)?)\s+round\b", re.I),
    ),
    ("work round", re.compile(r"\bround\s+\d+\b", re.I)),
    ("machine of the day", re.compile(r"\bmachine of the day\b", re.I)),
    ("today", re.compile(r"\btoday('s)?\b", re.I)),
    ("the project's own runs", re.compile(r"\bthis project\b|\bthe project's\b", re.I)),
    ("the lead", re.compile(r"\bLead's\b|\bthe lead\b")),
    ("commit hash", re.compile(r"\b(base )?commit\s+[0-9a-f]{7,40}\b", re.I)),
    ("temporary folder", re.compile(r"`/tmp`|/tmp/")),
    (
        "history",
        re.compile(r"\b(before|after|since) the fix\b|\bon main\b|\buntil this change\b", re.I),
    ),
]

#: commit hashes standing alone, in prose (``(d6dd734)``); not applied to code, where hex
#: digests and colours are data
HASH = re.compile(r"(?<![\w/.#-])(?=[0-9a-f]*[a-f])(?=[0-9a-f]*\d)[0-9a-f]{7,12}(?![\w/.-])")


def offences(name: str, lines: list[tuple[int, str]], *, hashes: bool) -> list[str]:
    """``name:line: [kind] text`` for every line of ``lines`` that matches a pattern.

    Parameters
    ----------
    name : str
        The file (or help page) the lines come from, as reported.
    lines : list of (int, str)
        Line numbers and their text.
    hashes : bool
        Also look for bare commit hashes (prose only).

    Returns
    -------
    list of str
        One entry per offending line.
    """
    found = []
    for number, text in lines:
        kinds = [kind for kind, pattern in PATTERNS if pattern.search(text)]
        if hashes and HASH.search(text):
            kinds.append("commit hash")
        if kinds:
            found.append(f"{name}:{number}: [{', '.join(dict.fromkeys(kinds))}] {text.strip()}")
    return found


def _file_lines(path: Path) -> list[tuple[int, str]]:
    return list(enumerate(path.read_text(encoding="utf-8").splitlines(), start=1))


def _rel(path: Path) -> str:
    return str(path.relative_to(ROOT))


def _text_files() -> list[Path]:
    files = [ROOT / "README.md", ROOT / "CHANGELOG.md", ROOT / "CITATION.cff"]
    files += sorted((ROOT / "docs").rglob("*.md"))
    files += sorted((ROOT / "docs" / "tutorials").glob("*.py"))
    files += sorted((ROOT / "results").glob("*/README.md"))
    return files


def _string_lines(path: Path) -> list[tuple[int, str]]:
    """The lines of every string literal (docstrings included) in a Python file."""
    tree = ast.parse(path.read_text(encoding="utf-8"))
    lines = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Constant) and isinstance(node.value, str):
            for offset, text in enumerate(node.value.splitlines()):
                lines.append((node.lineno + offset, text))
    return sorted(lines)


def _help_pages() -> dict[str, str]:
    """The ``--help`` text of the ``dspgd`` command and of every subcommand, nested ones
    included, keyed by the command line (``dspgd bench run``)."""
    from dspgd.cli.main import build_parser

    pages: dict[str, str] = {}

    def walk(parser: argparse.ArgumentParser, prefix: str) -> None:
        pages[prefix] = parser.format_help()
        for action in parser._actions:  # argparse keeps its subparsers here
            if isinstance(action, argparse._SubParsersAction):
                for name, child in action.choices.items():
                    walk(child, f"{prefix} {name}")

    walk(build_parser(), "dspgd")
    return pages


# --- the rule can fail -----------------------------------------------------------------------


@pytest.mark.parametrize(
    "text",
    [
        "Measured in session 10 on the VM.",
        "the targets of #13 and their bounds",
        "Issue 12 questions the value.",
        "## [Unreleased] — issues #12 and #13, sixth to ninth rounds",
        "run on the machine of the day",
        "the code of today (commit 9cadac8)",
        "+ aperture gathers by index (d6dd734)",
        "`/tmp` script, median of 5 x 200",
        "the copy this project works from",
        "A fuzz run after the fix: on main the command printed a traceback.",
    ],
)
def test_the_patterns_catch_narration(text):
    assert offences("x", [(1, text)], hashes=True)


@pytest.mark.parametrize(
    "text",
    [
        "`--rounds R`, default 7: every implementation runs once per round",
        "a pickle round trip; FITS counts axes the other way round",
        "side = int(round(n**0.5))",
        "Noll modes 2..21; Eq. 28; fig11b.nc; SHA-256 digests",
        "colour #1f77b4 and the 0.1.0 release of 2026-12-21",
        "## 1. The first closed loop",
        "The format follows Keep a Changelog, and the project uses Semantic Versioning.",
    ],
)
def test_the_patterns_spare_product_text(text):
    assert not offences("x", [(1, text)], hashes=True)


# --- the rule ----------------------------------------------------------------------------------


@pytest.mark.parametrize("path", _text_files(), ids=_rel)
def test_docs_readme_changelog_and_citation_speak_about_the_package(path):
    found = offences(_rel(path), _file_lines(path), hashes=True)
    assert not found, "narration in the shipped text:\n" + "\n".join(found)


def test_the_shipped_text_is_all_checked():
    names = {_rel(path) for path in _text_files()}
    assert {"README.md", "CHANGELOG.md", "CITATION.cff", "docs/index.md"} <= names
    assert "results/scaling-full/README.md" in names and len(names) > 15


def test_builtin_configs_speak_about_the_package():
    found = []
    for path in sorted((SRC / "configs").rglob("*.toml")):
        found += offences(_rel(path), _file_lines(path), hashes=False)
    assert not found, "narration in the built-in configs:\n" + "\n".join(found)


def test_source_strings_speak_about_the_package():
    found = []
    for path in sorted(SRC.rglob("*.py")):
        found += offences(_rel(path), _string_lines(path), hashes=False)
    assert not found, "narration in docstrings and strings:\n" + "\n".join(found)


def test_command_line_help_speaks_about_the_package():
    found = []
    for command, page in _help_pages().items():
        found += offences(command, list(enumerate(page.splitlines(), 1)), hashes=False)
    assert len(_help_pages()) > 10  # the walk found the subcommands
    assert not found, "narration in the command-line help:\n" + "\n".join(found)
